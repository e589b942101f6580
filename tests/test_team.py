"""Teams at scale: the lower bound on the team from C2, the makespan objective of the
assignment, and sub-models that pass through rooms their robot does not serve, all by hand."""

from __future__ import annotations

import math

import pytest
from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import build_amdp
from assured_marl.domain_loader import load_domain, parse_domain
from assured_marl.generator import generate_plant, team_bound, team_comment
from assured_marl.synthesis.assignment import Option, assign
from assured_marl.synthesis.sub_domains import sub_domain
from hypothesis import given
from hypothesis import strategies as st

from .conftest import DATA, example

pytestmark = pytest.mark.guard


def test_pass_through_by_hand():
    # the triangle: 0-1 costs 1, 1-2 costs 2, 0-2 costs 4, no faults (see the YAML's comment)
    d = example("two_robots_three_rooms")
    alone = build_amdp(sub_domain(d, {0: 1}))
    assert alone.check(vocab.reach(vocab.FINISHED, "max")) == 0.0  # room 0 only: it can never re-enter it
    assert alone.check(vocab.total(vocab.FAIL, "min")) == 1.0  # so it is stuck, and stuck is a failure
    through = build_amdp(sub_domain(d, {0: 1}, through=True))
    assert through.check(vocab.reach(vocab.FINISHED, "max")) == 1.0
    assert through.check(vocab.total(vocab.ENERGY, "min")) == pytest.approx(2.0)  # 0 -> 1 -> 0, passing 1
    assert build_amdp(sub_domain(d, {2: 1})).check(vocab.total(vocab.ENERGY, "min")) == pytest.approx(4.0)
    assert build_amdp(sub_domain(d, {2: 1}, through=True)).check(vocab.total(vocab.ENERGY, "min")) == pytest.approx(
        3.0
    )  # 0 -> 1 -> 2 beats the direct hallway once room 1 may be crossed


def _option(quota: dict, energy: float) -> Option:
    return Option(tuple(sorted(quota.items())), 1.0, 0.0, energy, energy, {})


def test_makespan_weight_moves_the_assignment_by_hand():
    # one robot doing all three rooms for 5, or two robots for 3 + 3: total 5 against 6, largest 5 against 3
    d = example("two_robots_three_rooms")
    one = _option({0: 1, 1: 1, 2: 1}, 5.0)
    pair = [_option({0: 1, 1: 1}, 3.0), _option({2: 1}, 3.0)]
    for w, want in [(0.0, [one]), (1.0, pair), (0.5, pair), (0.2, [one])]:  # at 0.5: 5 against 0.5 x 6 + 0.5 x 3
        assert sorted(assign(d, [one, *pair], makespan_weight=w), key=lambda o: o.quota) == sorted(
            want, key=lambda o: o.quota
        ), w
    from assured_marl.synthesis.team_columns import team_objective

    assert team_objective([one], 0.5) == 5.0 and team_objective(pair, 0.5) == 4.5  # polishing compares these
    assert team_objective(pair, 0.0) == 6.0 and team_objective(pair, 1.0) == 3.0
    with pytest.raises(ValueError, match=r"makespan_weight: must be in \[0, 1\] \(got 1.5\)"):
        assign(d, [one], makespan_weight=1.5)


def test_polishing_finds_the_share_next_to_the_chosen_team():
    """On the triangle (1 visit a room, 2 robots, 6.5 of battery on a run) every one- or
    two-room share costs 3 and the whole triangle 1. The first shares are the singles and
    neighbouring pairs, so the team they give is a pair and a single (6). Polishing prices the
    shares next to the chosen ones, which include the whole triangle (a pair with its third room
    added): the team becomes that one robot (1), and the next round has nothing new to price."""
    from assured_marl.synthesis.team_columns import generate

    d = example("two_robots_three_rooms")

    def price(quotas):
        return [[_option(dict(q), 1.0 if len(q) == 3 else 3.0)] for q in quotas]

    def team(pool):
        return assign(d, pool)

    pool, stats = generate(d, price, max_rounds=0)
    assert sum(o.energy for o in team(pool)) == 6.0 and stats["polish_rounds"] == 0
    pool, stats = generate(d, price, max_rounds=0, choose=team)
    assert [o.quota for o in team(pool)] == [((0, 1), (1, 1), (2, 1))] and stats["polish_rounds"] == 1


def test_surplus_trimmed_by_hand():
    """Three visits a room of the triangle: a team visiting room 1 five times and room 2 four
    times has a surplus of 2 and 1 there. Each member serving a surplus room loses one to all of
    the surplus there (never more than its own visits), and a member serving both loses both
    surpluses at once."""
    from assured_marl.synthesis.team_columns import surplus_trimmed

    d = example("two_robots_three_rooms").with_(visits=3)
    team = [_option({0: 3, 1: 2, 2: 1}, 1.0), _option({1: 3, 2: 3}, 1.0)]
    assert surplus_trimmed(d, team) == {
        ((0, 3), (1, 1), (2, 1)),  # the first: one of room 1's surplus
        ((0, 3), (2, 1)),  # both of it (its two visits there)
        ((0, 3), (1, 2)),  # room 2's surplus (its one visit)
        ((0, 3),),  # both rooms' surplus at once
        ((1, 2), (2, 3)),  # the second: the same cuts
        ((1, 1), (2, 3)),
        ((1, 3), (2, 2)),
        ((1, 1), (2, 2)),
    }
    assert surplus_trimmed(d, [_option({0: 3, 1: 3}, 1.0), _option({2: 3}, 1.0)]) == set()  # exact: nothing


def test_repair_finds_an_exact_team_when_only_a_surplus_one_is_priced():
    """The triangle with two visits a room and two robots; only shares of exactly two rooms have
    a plan, at 1 a visit plus 0.5 a room served. The first shares' two-room ones make four visits
    each, so two robots make 8 of the 6 visits: no exact team. The MILP that lets a room be
    visited more often than it needs picks two of them; trimming the room both visit gives shares of three visits,
    two of which cover every room exactly (3 + 1 + 3 + 1 = 8)."""
    from assured_marl.synthesis.team_columns import generate, master

    d = example("two_robots_three_rooms").with_(visits=2)

    def price(quotas):
        return [[_option(dict(q), sum(v for _, v in q) + 0.5 * len(q))] if len(q) == 2 else [] for q in quotas]

    def team(pool):
        return assign(d, pool)

    def covering(pool):
        return assign(d, pool, at_least=True)

    pool, stats = generate(d, price, max_rounds=0, choose=team)
    assert team(pool) is None and stats["repair_rounds"] == 0
    surplus = covering(pool)
    assert len(surplus) == 2 and sum(o.energy for o in surplus) == 10.0  # 8 visits for 6
    pool, stats = generate(d, price, max_rounds=0, choose=team, cover=covering)
    chosen = team(pool)
    assert stats["repair_rounds"] == 1 and sum(o.energy for o in chosen) == 8.0
    assert {r: sum(o.visits(r) for o in chosen) for r in d.room_ids} == {0: 2, 1: 2, 2: 2}
    assert sorted(sum(q for _, q in o.quota) for o in chosen) == [3, 3]
    # the LP bound is over every share priced, the repaired ones included; it mixes 1.5 of the
    # four-visit shares (6 visits for 7.5), below the whole team's 8
    assert stats["lp_value"] == pytest.approx(master(d, pool).value) == pytest.approx(7.5)
    assert stats["lp_value"] <= sum(o.energy for o in chosen)


def test_repair_stops_when_trimming_gives_nothing_new():
    """As above, but the trimmed three-visit shares have no plan either: one repair round
    prices them, the covering team is the same, nothing new is left to trim, and no team is
    found (a covering team is never the answer)."""
    from assured_marl.synthesis.team_columns import generate

    d = example("two_robots_three_rooms").with_(visits=2)
    calls = []

    def price(quotas):
        return [[_option(dict(q), 5.0)] if len(q) == 2 and sum(v for _, v in q) == 4 else [] for q in quotas]

    def covering(pool):
        calls.append(len(pool))
        return assign(d, pool, at_least=True)

    pool, stats = generate(d, price, max_rounds=0, choose=lambda pool: assign(d, pool), cover=covering)
    assert stats["repair_rounds"] == 1 and len(calls) == 2 and calls[0] == calls[1]
    assert assign(d, pool) is None


def test_only_the_covering_milp_takes_a_solution_found_at_its_limit(monkeypatch):
    """HiGHS stopped at a limit with a team in hand: the covering MILP takes that
    team, since the repair trims it anyway, while the exact MILP, whose team is the answer,
    refuses it."""
    import assured_marl.synthesis.assignment as assignment
    import scipy.optimize

    d = example("two_robots_three_rooms")
    options = [_option({0: 1, 1: 1}, 3.0), _option({2: 1}, 3.0)]

    for status in (1, 4):  # a time limit; a node limit (HiGHS's code that scipy does not name)

        def stopped(*args, status=status, **kwargs):
            res = scipy.optimize.milp(*args, **kwargs)
            res.status = status
            return res

        monkeypatch.setattr(assignment, "milp", stopped)
        assert assign(d, options) is None
        assert sorted(o.quota for o in assign(d, options, at_least=True)) == sorted(o.quota for o in options)


def test_binding_bounds_by_hand():
    """C1 = 0.9 and C3 = 0.2 on the triangle. One robot for every room costs 5 but finishes
    with 0.85 only; a safer one-robot plan finishes with 0.95 for 5.5 but risks 0.25; two
    robots cost 3 + 3 with P 0.95 x 1 and risk 0.15. So the pair is chosen (6), dropping C1
    gives 5 and dropping C3 gives 5.5: both bind. A plan of 4.9 that meets both binds neither."""
    from assured_marl.synthesis.assignment import binding_bounds

    d = example("two_robots_three_rooms")
    every = ((0, 1), (1, 1), (2, 1))
    cheap = Option(every, 0.85, 0.0, 5.0, 5.0, {})
    risky = Option(every, 0.95, 0.25, 5.5, 5.5, {})
    pair = [Option(((0, 1), (1, 1)), 0.95, 0.15, 3.0, 3.0, {}), Option(((2, 1),), 1.0, 0.0, 3.0, 3.0, {})]
    options = [cheap, risky, *pair]
    chosen = assign(d, options)
    assert sorted(o.quota for o in chosen) == sorted(o.quota for o in pair)
    b = binding_bounds(d, options, chosen)
    assert b["objective"] == 6.0
    assert b["C1"] == {"objective_without": 5.0, "binds": True}
    assert b["C3"] == {"objective_without": 5.5, "binds": True}
    best = Option(every, 1.0, 0.0, 4.9, 4.9, {})
    b = binding_bounds(d, [*options, best], [best])
    assert b["C1"] == b["C3"] == {"objective_without": 4.9, "binds": False}


def test_a_composition_with_c1_zero_asks_nothing_of_its_masks():
    from assured_marl.synthesis.composition import compose

    comp = compose(example("two_robots_three_rooms").with_constraints(c1=0.0))
    assert comp.feasible and comp.worst["meets"]["C1"]
    assert [p.bounds["c1_finished"] for p in comp.parts] == [0.0] * len(comp.parts)
    assert comp.binding["C1"]["binds"] is False  # nothing to drop


def test_team_bound_by_hand():
    # a 12-room ring of radius 12: neighbours are 2 x 12 x sin(15 deg) = 6.21 m apart, and the
    # generator writes each hallway's energy, 0.25 per metre, rounded to 1.552
    d = parse_domain(generate_plant(4, 12, battery=28.0), "gen.yaml")
    b = team_bound(d)
    assert 24 * math.sin(math.pi / 12) == pytest.approx(6.21, abs=0.005)
    assert b["cheapest_entry"] == 1.552
    assert b["budget"] == pytest.approx(0.65 * 28.0)
    assert b["max_visits_per_robot"] == 11  # floor(18.2 / 1.552)
    assert b["total_visits"] == 36 and b["robots_needed"] == 4  # ceil(36 / 11)


@pytest.mark.parametrize(
    "rooms, radioactive, doors", [(12, 1, {"R5": 120.0}), (10, 2, {"R2": 120.0, "R6": 120.0}), (8, 0, {})]
)
def test_the_generator_puts_an_airlock_on_the_ring_hallway_into_each_radioactive_room(rooms, radioactive, doors):
    """Room ``k`` radioactive: its ring hallway in, ``R{k-1}``, takes 120 s more in the simulator,
    its longer hallway ``L{k}`` none. Time only: the AMDP, and so every bound Storm verifies,
    is the same with the airlock, without it, and at any delay."""
    from assured_marl.abstraction.prism import to_prism

    made = parse_domain(generate_plant(3, rooms, radioactive=radioactive), "gen.yaml")
    assert dict(made.simulator.hallway_delay) == doors
    assert {f"R{k - 1}" for k in made.radioactive} == set(doors)
    closed = parse_domain(generate_plant(3, rooms, radioactive=radioactive, airlock=0.0), "gen.yaml")
    slow = parse_domain(generate_plant(3, rooms, radioactive=radioactive, airlock=600.0), "gen.yaml")
    assert closed.simulator.hallway_delay == ()
    assert to_prism(made) == to_prism(closed) == to_prism(slow)


@pytest.mark.parametrize(
    "name", ["plant_10rooms", "plant_12rooms_4robots", "plant_24rooms_8robots", "plant_48rooms_16robots"]
)
def test_the_shipped_plants_are_the_generators(name):
    """Each shipped plant is what its header's `assured-marl generate` command writes, simulator
    included: the command line is read back from the file's first line. Names and comments are
    not compared: ``plant_10rooms`` keeps its older name (``generate`` would name it
    ``plant_2robots_10rooms``) and has no team comment, as one robot could make every visit."""
    import shlex

    from assured_marl.cli import parser

    path = DATA / f"{name}.yaml"
    command = path.read_text().splitlines()[0].split("`")[1]
    args = parser().parse_args(shlex.split(command)[1:] + ["-o", "unused.yaml"])
    kwargs = {
        k: getattr(args, k) for k in ("battery", "radius", "airlock", "c1", "c2", "c3") if getattr(args, k) is not None
    }
    made = parse_domain(generate_plant(args.robots, args.rooms, radioactive=args.radioactive, **kwargs), "made.yaml")
    d = load_domain(path)
    assert (made.rooms, made.moves, made.battery, made.robots) == (d.rooms, d.moves, d.battery, d.robots)
    assert (made.constraints, made.simulator) == (d.constraints, d.simulator)


def test_the_48_room_plant_team_bound_by_hand():
    # a 48-room ring of radius 16: neighbours are 2 x 16 x sin(3.75 deg) = 2.09 m apart, 0.522
    # battery; C2 leaves 0.65 x 20 = 13, so at most floor(13 / 0.522) = 24 visits a robot
    # (25 x 0.522 = 13.05) and ceil(144 / 24) = 6 robots at least
    path = DATA / "plant_48rooms_16robots.yaml"
    d = load_domain(path)
    b = team_bound(d)
    assert 32 * math.sin(math.pi / 48) == pytest.approx(2.09, abs=0.005)
    assert b["cheapest_entry"] == 0.522 and b["budget"] == pytest.approx(13.0)
    assert b["max_visits_per_robot"] == 24 and b["total_visits"] == 144 and b["robots_needed"] == 6
    assert d.robots == 16 and len(d.rooms) == 48
    # the file is the generator's, and its comment gives these numbers
    assert team_comment(d) in path.read_text()
    made = parse_domain(generate_plant(16, 48, radius=16.0, battery=20.0), "made.yaml")
    assert (made.rooms, made.moves, made.battery, made.constraints) == (d.rooms, d.moves, d.battery, d.constraints)


def test_column_generation_never_prices_a_share_that_does_not_fit():
    """Only shares that ``fit`` reach Storm; the rest are counted. On the triangle (1 visit a
    room), with shares of one room only, room 1 costs 1, room 0 costs 2 (0 -> 1 -> 0) and room 2
    costs 3 (0 -> 1 -> 2, passing 1): two robots take the two cheapest and one visit stays
    uncovered in the master."""
    from assured_marl.synthesis.assignment import options_for
    from assured_marl.synthesis.team_columns import UNCOVERED, generate

    d = example("two_robots_three_rooms")
    asked = []

    def price(quotas):
        asked.extend(quotas)
        return [options_for(d, q, True) for q in quotas]

    pool, stats = generate(d, price, fits=lambda quota: len(quota) == 1)
    assert asked and all(len(q) == 1 for q in asked)
    assert stats["shares_too_large"] > 0 and stats["shares_priced"] == len(asked) == 3
    # the two cheapest single rooms, room 1 (1) and room 0 (2), and room 2 left uncovered
    assert stats["lp_value"] == pytest.approx(1 + 2 + UNCOVERED) and stats["lp_uncovered"] == pytest.approx(1.0)


def test_freedom_keeps_a_share_of_every_battery_out_of_the_assignment():
    from assured_marl.synthesis.composition import compose
    from assured_marl.synthesis.robot_masks import check_composition_mask

    d = example("two_robots_three_rooms")  # budget 6.5 a run; hallways 0-1 cost 1, 1-2 cost 2, 0-2 cost 4
    alone = compose(d)
    assert alone.partition == {"robot_1": {0: 1, 1: 1, 2: 1}}
    assert alone.values["energy_per_run"] == pytest.approx([6.0, 0.0])
    split = compose(d, freedom=0.2)  # 6 > 0.8 x 6.5 = 5.2: the triangle goes to two robots, 2 + 4, as much in all
    assert split.partition == {"robot_1": {0: 1, 1: 1}, "robot_2": {2: 1}}
    assert split.values["energy_per_run"] == pytest.approx([2.0, 4.0]) and split.energy == pytest.approx(6.0)
    assert split.report()["battery_reserve"] == 0.2
    assert split.report()["assignment_energy_budget"] == pytest.approx(5.2)
    assert "20% of each robot's battery budget kept out of the assignment" in split.summary()[-1]
    none = compose(d, freedom=0.4)  # room 2 alone costs 4 > 0.6 x 6.5 = 3.9
    assert not none.feasible and "40% of each robot's battery budget" in none.summary()[0]
    from assured_marl.synthesis.pipeline import stage2_for

    with pytest.raises(ValueError, match="freedom: splits a team's budgets on the compositional path"):
        stage2_for(d, compositional=False, freedom=0.2)
    _, meets = check_composition_mask(d, split.mask_json(), "mask.json")  # Storm, from the file, the whole budget
    assert all(meets.values())
    for bad in (1.0, -0.1):
        with pytest.raises(ValueError, match=r"freedom: must be a fraction of the battery budget in \[0, 1\)"):
            compose(d, freedom=bad)


def test_fair_shares_by_hand():
    from assured_marl.synthesis.robot_masks import fair_shares

    assert fair_shares([1.0, 2.0, 10.0], 6.0) == pytest.approx([1.0, 2.0, 3.0])  # the level is 3
    assert fair_shares([1.0, 1.0], 4.0) == pytest.approx([2.0, 2.0])  # needs met, the rest split equally
    # C1's scale: log P, the slack and the needs negative
    assert fair_shares([-0.1, 0.0], -0.3) == pytest.approx([-0.2, -0.1])
    assert fair_shares([-0.5, -0.5, -0.5], -0.3) == pytest.approx([-0.1, -0.1, -0.1])
    assert fair_shares([0.2, 0.0], math.inf) == [math.inf, math.inf]
    assert fair_shares([], 1.0) == []
    # the needs add up to a hair above the slack in floating point: still each its need, no more in all
    tight = fair_shares([0.2, 0.4, 0.06], 0.66)
    assert tight == pytest.approx([0.2, 0.4, 0.06]) and sum(tight) <= 0.66


@given(
    st.lists(st.floats(0.0, 1.0), min_size=1, max_size=8),
    st.floats(0.0, 2.0),
    st.sampled_from([1.0, -1.0]),
)
def test_fair_shares_use_the_whole_slack_and_beat_an_equal_split_where_it_is_needed(need, slack, sign):
    from assured_marl.synthesis.robot_masks import fair_shares

    shares = fair_shares([sign * x for x in need], sign * slack)
    assert sum(shares) == pytest.approx(sign * slack, abs=1e-9)
    for x, got in zip(need, shares):
        assert sign * got >= min(x, slack / len(need)) - 1e-12  # never less than an equal part of what it needs


def _ring_and_its_prices():
    """Eight rooms in a ring, three visits each; a share costs 1 for its robot plus, per visit,
    1 and 5 % more for each room it serves: the LP falls fast from the single rooms, then slowly."""
    d = parse_domain(generate_plant(3, 8, radioactive=0), "ring.yaml")

    def price(quotas):
        return [[_option(dict(q), 1.0 + sum(v for _, v in q) * (1 + 0.05 * len(q)))] for q in quotas]

    return d, price


def _recording_master(monkeypatch) -> list[float]:
    from assured_marl.synthesis import team_columns

    values, solve = [], team_columns.master

    def master(*args, **kwargs):
        m = solve(*args, **kwargs)
        values.append(m.value)
        return m

    monkeypatch.setattr(team_columns, "master", master)
    return values


def test_column_generation_stops_where_the_lp_stalls(monkeypatch):
    """The search stops at the first round whose LP covers every visit and is within ``stall``
    of the LP ``patience`` rounds before, and not earlier; then the team is chosen and polished."""
    from assured_marl.synthesis.team_columns import STALL, generate

    d, price = _ring_and_its_prices()
    lp = _recording_master(monkeypatch)
    pool, stats = generate(d, price, choose=lambda pool: assign(d, pool))
    k = stats["stalled_at"]
    assert k is not None and stats["rounds"] == k  # the LP of round k + 1 was solved, and nothing priced for it
    assert lp[k] > (1 - STALL) * lp[k - 3]
    covered = [j for j in range(3, k) if lp[j] < 100]  # an uncovered visit costs 1,000 in the LP
    assert covered and all(lp[j] <= (1 - STALL) * lp[j - 3] for j in covered)
    lp.clear()
    _, never = generate(d, price, choose=lambda pool: assign(d, pool), stall=0.0)
    assert never["stalled_at"] is None and never["rounds"] > k


def test_a_paused_search_goes_on_while_it_has_no_team_or_one_far_above_the_lp(monkeypatch):
    """With ``stall=1`` every covered LP pauses the search, at round 3 here, and three rounds
    after each time it goes on. A ``choose`` that finds no team at the first pause sends it on;
    a team within ``gap`` of the LP ends it; with ``gap=-1`` no team does, and it runs to its end."""
    from assured_marl.synthesis.team_columns import generate

    d, price = _ring_and_its_prices()
    _recording_master(monkeypatch)
    pools = []

    def choose(pool):
        pools.append(len(pool))
        return None if len(pools) == 1 else assign(d, pool)

    _, on = generate(d, price, choose=choose, stall=1.0, gap=math.inf)
    assert on["stalled_at"] == 3 and on["resumed"] == 1 and on["rounds"] == 6
    assert pools[0] < pools[1] and len(pools) == 2 + on["polish_rounds"]  # chose again on a larger pool, then polished
    assert on["polish_rounds"] >= 1
    _, done = generate(d, price, choose=lambda pool: assign(d, pool), stall=1.0, gap=math.inf)
    assert done["stalled_at"] == 3 and done["resumed"] == 0 and done["rounds"] == 3
    _, never = generate(d, price, choose=lambda pool: assign(d, pool), stall=0.0)
    _, far = generate(d, price, choose=lambda pool: assign(d, pool), stall=1.0, gap=-1.0)
    assert far["resumed"] >= 1 and far["rounds"] > 3 and never["stalled_at"] is None


def test_an_lp_with_a_visit_uncovered_never_pauses():
    """A room no priced share can serve keeps the LP paying for its visits: no pause, however
    little the LP falls (``stall=1``)."""
    from assured_marl.synthesis.team_columns import generate

    d, price = _ring_and_its_prices()
    room = d.room_ids[-1]
    fits = lambda q: all(r != room for r, _ in q)  # noqa: E731
    _, stats = generate(d, price, choose=lambda pool: assign(d, pool), stall=1.0, fits=fits, max_rounds=8)
    assert stats["lp_uncovered"] > 0 and stats["stalled_at"] is None and stats["resumed"] == 0


def test_after_a_pause_the_lp_is_over_every_share_priced_and_judged_after_the_polish():
    """At the pause (round 3, ``stall=1``) the LP is 30.525; polishing prices shares that bring
    it to 30.283 and the team to 30.3. The reported LP is the one over the final pool, and the
    gap is judged on it: with a gap of -0.3 % the team (30.3) is above 0.997 x 30.283 = 30.19, so
    the search goes on; judged on the LP at the pause (0.997 x 30.525 = 30.43) it would stop."""
    from assured_marl.synthesis.team_columns import generate, master

    d, price = _ring_and_its_prices()
    pool, stats = generate(d, price, choose=lambda pool: assign(d, pool), stall=1.0, gap=math.inf)
    assert stats["stalled_at"] == 3 and stats["polish_rounds"] >= 1 and stats["resumed"] == 0
    assert stats["lp_value"] == pytest.approx(master(d, pool).value, rel=1e-12) == pytest.approx(30.2833, abs=1e-4)
    _, on = generate(d, price, choose=lambda pool: assign(d, pool), stall=1.0, gap=-0.003)
    assert on["stalled_at"] == 3 and on["resumed"] >= 1


def test_a_makespan_weight_never_pauses():
    """The LP leaves the makespan term out, so it bounds the MILP's objective only at weight 0:
    with any other weight the search never pauses on it."""
    from assured_marl.synthesis.team_columns import generate

    d, price = _ring_and_its_prices()
    for w in (0.5, 1.0):
        _, stats = generate(d, price, choose=lambda pool, w=w: assign(d, pool, w), stall=1.0, makespan_weight=w)
        assert stats["stalled_at"] is None and stats["resumed"] == 0


def test_polishing_keeps_its_budget_over_every_pause():
    """``max_polish`` counts polish rounds in all: a search that pauses and goes on three times
    (``gap=-1``: no team is ever close enough) still polishes at most once."""
    from assured_marl.synthesis.team_columns import generate

    d, price = _ring_and_its_prices()
    _, stats = generate(d, price, choose=lambda pool: assign(d, pool), stall=1.0, gap=-1.0, patience=1, max_polish=1)
    assert stats["resumed"] >= 2 and stats["polish_rounds"] == 1


def test_each_search_for_a_team_gets_its_own_repair_rounds(monkeypatch):
    """An exact team can be made only of a share that a repair round prices once the master has
    been solved 6 times. The first pause (round 3, ``stall=1``) spends its 3 repair rounds in
    vain; the search goes on and the repair on the larger pool, with 3 rounds of its own, finds it."""
    from assured_marl.synthesis import team_columns
    from assured_marl.synthesis.team_columns import generate, surplus_trimmed

    d, price_ring = _ring_and_its_prices()
    state = {"masters": 0, "repairing": False, "good": False}
    solve = team_columns.master

    def master(*args, **kwargs):
        state["masters"] += 1
        state["repairing"] = False
        return solve(*args, **kwargs)

    monkeypatch.setattr(team_columns, "master", master)
    priced: set = set()

    def price(quotas):
        quotas = list(quotas)
        priced.update(quotas)
        state["good"] |= state["repairing"] and state["masters"] >= 6
        return price_ring(quotas)

    def cover(pool):
        state["repairing"] = True
        for i, a in enumerate(pool):
            for b in pool[i + 1 :]:
                if set(dict(a.quota)) & set(dict(b.quota)) and surplus_trimmed(d, [a, b]) - priced:
                    return [a, b]
        return None

    def choose(pool):
        return assign(d, pool) if state["good"] else None

    pool, stats = generate(d, price, choose=choose, cover=cover, max_repair=3, stall=1.0)
    assert stats["stalled_at"] == 3 and stats["resumed"] >= 1 and stats["repair_rounds"] > 3
    assert choose(pool) is not None


def test_a_team_found_is_kept_when_a_later_milp_finds_none(monkeypatch):
    """HiGHS may stop a MILP at its time limit without a team. On the paper's plant the search
    pauses and goes on (its first team is more than 2 % above the LP); with every MILP after the
    first team returning none, the composition still delivers that first team, checked whole."""
    from assured_marl.synthesis import composition

    d = load_domain(DATA / "nuclear_plant.yaml")
    teams, solve = [], composition.assign

    def assign_once(*args, **kwargs):
        team = None if teams else solve(*args, **kwargs)
        if team is not None:
            teams.append(team)
        return team

    monkeypatch.setattr(composition, "assign", assign_once)
    comp = composition.compose(d, columns="generate", through=True, workers=1)
    assert comp.column_generation["resumed"] >= 1 and len(teams) == 1
    assert comp.feasible and comp.mask_ok
    assert sorted(p.option.quota for p in comp.parts) == sorted(o.quota for o in teams[0])
