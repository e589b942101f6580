"""The lower-level world's time parameters, the patrolling measures, the baselines, the
post-shield and coverage: values worked out by hand on small examples."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest
from assured_marl.domain import DomainError
from assured_marl.learning.baselines import HandRule, RandomAllowed
from assured_marl.learning.env import PatrolEnv, make_env
from assured_marl.learning.mask_table import MaskTable
from assured_marl.learning.patrol_measures import (
    average_idleness,
    idleness_samples,
    numpy_sum,
    patrol_measures,
    worst_idleness,
)
from assured_marl.learning.q_learning import run_episode
from assured_marl.learning.shield import ShieldedPolicy, coverage_share, shield_choice
from hypothesis import given, settings
from hypothesis import strategies as st

from .conftest import domain_from, example


def _corridor(**simulator):
    """Two rooms joined by one hallway D of 10 m; speed 1 m/s, no noise, nothing fails."""
    return domain_from(
        {
            "name": "corridor",
            "rooms": [{"id": 0, "name": "dock", "x": 0.0, "y": 0.0}, {"id": 1, "name": "lab", "x": 10.0, "y": 0.0}],
            "routes": [{"from": 0, "to": 1, "via": "D", "length": 10.0, "energy": 1.0}],
            "robots": {"count": 2, "start": 0, "battery": 10.0},
            "mission": {"visits": 2},
            "faults": {"navigation_per_metre": 0.0, "damage_per_risk": 0.0},
            "constraints": {"c1_finished": 0.5, "c2_battery": 0.1, "c3_risk": 0.2},
            "simulator": {
                "speed": 1.0,
                "travel_sigma": 0.0,
                "energy_sigma": 0.0,
                "energy_mean_fraction": 1.0,
                **simulator,
            },
        }
    )


def _move(env, src, dst):
    return 1 + next(k for k, m in enumerate(env.moves) if (m.src, m.dst) == (src, dst))


@pytest.mark.guard
def test_two_robots_queue_at_one_single_file_door_by_hand():
    # D: 10 m at 1 m/s plus a 5 s door, one robot at a time; the lab takes 7 s to inspect.
    d = _corridor(hallway_delay={"D": 5}, single_file=["D"], inspection={1: 7})
    env = PatrolEnv(d)
    obs, infos = env.reset(seed=0)
    to_lab, to_dock = _move(env, 0, 1), _move(env, 1, 0)
    env.step({"robot_1": to_lab})  # robot 1 holds D from 0 to 15 s
    assert env.time == 0.0 and env._decider() == 1
    env.step({"robot_2": to_lab})  # robot 2 waits for D until 15 s, then holds it to 30 s
    # robot 1 arrives at 15 s, inspects 7 s: its visit counts at 22 s, when it decides again
    assert env.time == 22.0 and env._decider() == 0
    assert env.queued == [0.0, 15.0]
    assert env.visit_times[1] == [0.0, 22.0]
    env.step({"robot_1": to_dock})  # D is robot 2's until 30 s: robot 1 waits 8 s, arrives at 45 s
    assert env.time == 37.0  # robot 2 arrived at 30 s and inspected until 37 s
    assert env.visit_times[1] == [0.0, 22.0, 37.0]
    env.step({"robot_2": to_dock})  # D is robot 1's until 45 s: robot 2 waits 8 s
    assert env.time == 45.0 and env.visit_times[0] == [0.0, 45.0]
    assert env.queued == [8.0, 23.0]
    while env.agents:  # robot 1 idles at the dock (10 s at a time) until robot 2 is back
        env.step({})
    assert env.time == 60.0 and env.success  # robot 2: 45 + 10 + 5, the dock's second visit
    m = patrol_measures(env)
    assert m["mission_time"] == 60.0
    assert m["queue_seconds"] == 31.0
    # lab: gaps 22 and 15; dock: gaps 45 and 15 -> average (18.5 + 30) / 2, worst 45
    assert m["avg_idleness"] == pytest.approx(24.25)
    assert m["worst_idleness"] == 45.0
    assert env.battery == [8.0, 8.0]


@pytest.mark.guard
def test_a_robot_leaving_a_radioactive_room_holds_the_single_file_hallway_only_while_in_it():
    # the lab is radioactive: leaving it, a robot spends its 20 s exposure in the lab, then 10 s
    # in D; another robot wanting D waits for those 10 s to end, not for the 20 s as well
    raw = {
        "name": "corridor",
        "rooms": [
            {"id": 0, "name": "dock", "x": 0.0, "y": 0.0},
            {"id": 1, "name": "lab", "x": 10.0, "y": 0.0, "radioactive": True,
             "exposure": [{"entry": "D", "exit": "D", "time": 20, "risk": 0.01}]},
        ],
        "routes": [{"from": 0, "to": 1, "via": "D", "length": 10.0, "energy": 1.0}],
        "robots": {"count": 2, "start": 0, "battery": 10.0},
        "mission": {"visits": 2},
        "faults": {"navigation_per_metre": 0.0, "damage_per_risk": 0.0},
        "constraints": {"c1_finished": 0.5, "c2_battery": 0.1, "c3_risk": 0.2},
        "simulator": {"speed": 1.0, "travel_sigma": 0.0, "energy_sigma": 0.0, "exposure_sigma": 0.0,
                      "energy_mean_fraction": 1.0, "single_file": ["D"]},
    }  # fmt: skip
    env = PatrolEnv(domain_from(raw))
    env.reset(seed=0)
    to_lab, to_dock = _move(env, 0, 1), _move(env, 1, 0)
    env.step({"robot_1": to_lab})  # robot 1 holds D from 0 to 10 s
    env.step({})  # robot 2 idles at the dock until 10 s
    assert env.time == 10.0 and env._decider() == 0  # robot 1 is in the lab
    env.step({"robot_1": to_dock})  # 20 s in the lab, then D from 30 to 40 s
    assert env._hall_free["D"] == 40.0
    env.step({"robot_2": to_lab})  # robot 2 waits from 10 to 40 s, then holds D until 50 s
    assert env.queued == [0.0, 30.0] and env._hall_free["D"] == 50.0
    assert env.time == 40.0 and env._decider() == 0  # robot 1 back at the dock at 40 s
    env.step({})
    while env._decider() != 1:
        env.step({})
    assert env.time == 50.0  # robot 2 reaches the lab at 40 + 10 s


@pytest.mark.guard
def test_a_hallway_speed_replaces_the_speed_there():
    d = _corridor(hallway_speed={"D": 0.25})
    env = PatrolEnv(d)
    env.reset(seed=0)
    env.step({"robot_1": _move(env, 0, 1)})
    while env._decider() != 0:  # robot 2 idles at the dock, 10 s at a time
        env.step({})
    assert env.time == 40.0  # robot 1's 10 m at 0.25 m/s


def test_idleness_follows_portugal_and_rocha_by_hand():
    times = {0: [0.0, 10.0, 30.0], 1: [0.0, 40.0]}
    assert average_idleness(times) == pytest.approx((15.0 + 40.0) / 2)
    assert worst_idleness(times) == 40.0
    assert math.isnan(average_idleness({0: [0.0]}))


@settings(max_examples=300, deadline=None)
@given(values=st.lists(st.floats(-1e12, 1e12, allow_nan=False, allow_subnormal=False), max_size=20))
def test_numpy_sum_is_numpys_own_sum_bit_for_bit(values):
    """Short lists are summed in Python with NumPy's own rounding (it adds fewer than 8 values one
    after another), so an episode's measures are the same numbers as NumPy gives."""
    assert numpy_sum(values) == float(np.add.reduce(np.asarray(values, dtype=float)))


@settings(max_examples=100, deadline=None)
@given(
    gaps=st.dictionaries(
        st.integers(0, 30),
        st.lists(st.floats(0.0, 5e3, allow_nan=False, allow_subnormal=False), max_size=12),
        min_size=1,
    )
)
def test_idleness_measures_are_numpys_to_the_last_bit(gaps):
    """average and worst idleness equal NumPy's mean of means and max over the same gaps."""
    times = {r: [0.0, *np.cumsum(g).tolist()] for r, g in gaps.items()}
    samples = idleness_samples(times).values()
    means = [g.mean() if len(g) else math.nan for g in samples]
    want = float(np.mean(means))
    assert average_idleness(times) == want or (math.isnan(want) and math.isnan(average_idleness(times)))
    tops = [g.max() for g in samples if len(g)]
    if tops:
        assert worst_idleness(times) == float(max(tops))
    else:
        assert math.isnan(worst_idleness(times))


def _fixed_routes(env, routes, seed):
    """Each robot takes its own fixed list of moves; returns the episode's env."""
    env.reset(seed=seed)
    todo = [list(r) for r in routes]
    for _ in range(1000):
        if not env.agents:
            break
        i = env._decider()
        if i is None or not todo[i]:
            if not any(todo) and not any(env.travelling) and all(c is None for c in env.current):
                break
            env.step({})
            continue
        env.step({env.possible_agents[i]: _move(env, *todo[i].pop(0))})
    return env


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_time_parameters_change_time_only(paper_domain, seed):
    # Same seed and the same moves per robot: battery, exposure and risk are identical with and
    # without delays, speeds, inspections and queues; only the clock differs. Hazards are off so
    # that every move of both lists is made.
    base = paper_domain.with_(navigation_fault_per_metre=0.0, damage_per_risk=0.0)
    bare = base.with_(
        simulator=dataclasses.replace(base.simulator, hallway_delay=(), hallway_speed=(), inspection=(), single_file=())
    )
    assert base.simulator.single_file and base.simulator.inspection  # the shipped plant has them
    routes = [[(0, 3), (3, 4), (4, 5), (5, 4), (4, 3), (3, 0)], [(0, 3), (3, 1), (1, 2), (2, 0), (0, 3)]]
    a = _fixed_routes(PatrolEnv(base), routes, seed)
    b = _fixed_routes(PatrolEnv(bare), routes, seed)
    assert a.battery == b.battery
    assert a.exposure == b.exposure and a.risk == b.risk
    assert a.time > b.time + 100  # inspections alone add over 100 s to these routes


def test_a_radioactive_room_takes_no_inspection(paper_raw):
    paper_raw["simulator"]["inspection"] = {4: 10}
    with pytest.raises(DomainError, match=r"simulator\.inspection\.4: a radioactive room"):
        domain_from(paper_raw)
    paper_raw["simulator"]["inspection"] = {}
    paper_raw["simulator"]["single_file"] = ["Q"]
    with pytest.raises(DomainError, match=r"simulator\.single_file\[0\]: unknown hallway"):
        domain_from(paper_raw)


def test_the_hand_rule_goes_to_the_most_idle_room_that_needs_visits(paper_domain):
    env = make_env(paper_domain)
    env.reset(seed=0)
    rule = HandRule(env, np.random.default_rng(0))
    env.last_visit = {0: 0.0, 1: -50.0, 2: -10.0, 3: -20.0, 4: 0.0, 5: 0.0}  # room 1 waited longest
    allowed = np.array(env._from[0])
    assert env.moves[rule.decide((), allowed) - 1].dst == 1
    env.visits[1] = env.abstract_visits[1] = paper_domain.visits  # room 1 done: room 3 is next
    assert env.moves[rule.decide((), allowed) - 1].dst == 3


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_the_shield_never_executes_an_action_outside_the_mask(paper_domain, paper_mask_json, seed):
    # An unconstrained "learner" with arbitrary Q-values, half its observations unseen.
    rng = np.random.default_rng(seed)
    env = PatrolEnv(paper_domain, MaskTable(paper_domain, paper_mask_json))

    class Table:
        q: dict = {}

    table = Table()
    shield = [ShieldedPolicy(table, env, np.random.default_rng(seed)) for _ in range(2)]
    obs, infos = env.reset(seed=seed)
    while env.agents:
        actions = {}
        for i, a in enumerate(env.possible_agents):
            actions[a] = 0
            if infos[a]["deciding"]:
                o = tuple(obs[a]["observation"])
                if o not in table.q and rng.random() < 0.5:
                    table.q[o] = rng.normal(size=env.n_actions)
                allowed = np.flatnonzero(obs[a]["action_mask"])
                actions[a] = shield[i].decide(o, allowed)
                assert actions[a] in set(allowed.tolist())
        obs, _, _, _, infos = env.step(actions)
        assert not infos["robot_1"]["illegal_action"]


def test_shield_choice_by_hand():
    q = {("o",): np.array([0.0, 5.0, 1.0, 3.0])}
    physical, allowed = np.array([1, 2, 3]), np.array([2, 3])
    assert shield_choice(q, ("o",), allowed, physical) == {3}  # greedy 1 is outside: best allowed
    assert shield_choice(q, ("unseen",), allowed, physical) == {2, 3}
    q = {("o",): np.array([0.0, 5.0, 5.0, 3.0])}  # a tie between 1 (outside) and 2 (inside)
    assert shield_choice(q, ("o",), allowed, physical) == {2}


def test_coverage_on_a_hand_made_table():
    from assured_marl.abstraction.model import build_amdp
    from assured_marl.learning.certification import greedy_mask

    d = example("one_robot_two_rooms")
    amdp = build_amdp(d)
    # Two decisions: at the dock with both rooms to visit (observation: dock, no entry, both
    # flags, most idle room 0 -> 1), then at the lab with the dock to visit.
    start, lab = (0, 0, 1, 1, 1), (1, 0, 1, 0, 1)
    counts: dict = {}
    greedy_mask(amdp, [{start: np.zeros(3)}], coverage=counts)
    assert counts == {"decisions": 2, "covered": 1, "observations": 2, "seen": 1}
    assert coverage_share(counts) == {"coverage": 0.5, "observation_coverage": 0.5}
    counts = {}
    greedy_mask(amdp, [{start: np.zeros(3), lab: np.zeros(3)}], coverage=counts)
    assert coverage_share(counts)["coverage"] == 1.0


def test_a_shielded_policy_is_certified_and_stays_inside_the_mask():
    from assured_marl.abstraction.model import build_amdp
    from assured_marl.learning.certification import certify_tables, greedy_mask
    from assured_marl.learning.experiments import ExperimentConfig, run_experiment
    from assured_marl.learning.q_learning import QConfig
    from assured_marl.synthesis.pipeline import run_stage2

    d = example("two_robots_three_rooms")
    amdp = build_amdp(d)
    st2 = run_stage2(amdp, d, compare_with_storm=False)
    mask = st2.mask_json()
    cfg = ExperimentConfig(
        conditions=("unconstrained",), seeds=2, q=QConfig(episodes=5), evaluation_episodes=4, greedy_rollouts=0
    )
    _, evaluation, tables = run_experiment(d, cfg, mask, workers=1, keep_tables=True)
    assert set(evaluation.condition) == {"unconstrained", "shielded"}
    certs = certify_tables(amdp, tables, mask, evaluation)
    shielded = certs[certs.condition == "shielded"]
    assert len(shielded) == 2 and shielded.certified.all()
    assert (shielded["P(finished)"] >= st2.mask.worst.finished - 1e-9).all()
    allowed = {tuple(sorted(r["state"].items())): set(r["allowed"]) for r in mask["states"]}
    for q in tables.values():
        for row in greedy_mask(amdp, q, mask, shield=True)["states"]:
            assert set(row["allowed"]) <= allowed[tuple(sorted(row["state"].items()))]


def test_certifying_in_forked_workers_gives_the_rows_of_one_process():
    from assured_marl.abstraction.model import build_amdp
    from assured_marl.learning.certification import certify_tables, greedy_mask, greedy_masks
    from assured_marl.learning.experiments import ExperimentConfig, run_experiment
    from assured_marl.learning.q_learning import QConfig
    from assured_marl.synthesis.pipeline import run_stage2

    d = example("two_robots_three_rooms")
    amdp = build_amdp(d)
    mask = run_stage2(amdp, d, compare_with_storm=False).mask_json()
    cfg = ExperimentConfig(
        conditions=("constrained", "unconstrained"),
        seeds=2,
        q=QConfig(episodes=8),
        evaluation_episodes=4,
        greedy_rollouts=0,
    )
    _, evaluation, tables = run_experiment(d, cfg, mask, workers=1, keep_tables=True)
    one = certify_tables(amdp, tables, mask, evaluation)
    assert list(one.condition) == [
        "constrained",
        "constrained",
        "unconstrained",
        "shielded",
        "unconstrained",
        "shielded",
    ]
    pd.testing.assert_frame_equal(certify_tables(amdp, tables, mask, evaluation, workers=2), one)
    jobs = [(q, mask if c == "constrained" else None, False) for (c, _), q in sorted(tables.items())]
    jobs += [(tables["unconstrained", 0], mask, True)]
    assert list(greedy_masks(amdp, jobs, workers=2)) == [greedy_mask(amdp, q, m, shield=sh) for q, m, sh in jobs]


def _fails_first(job):
    import time

    k, folder = job
    if k == 0:
        raise ValueError("job 0 fails")
    time.sleep(0.5)
    (folder / f"done{k}").touch()
    return k


def test_a_failing_walk_ends_the_forked_workers_at_once(tmp_path):
    from assured_marl.abstraction.model import build_amdp
    from assured_marl.learning.certification import _FORKED, _in_workers

    amdp = build_amdp(example("two_robots_three_rooms"))
    with pytest.raises(ValueError, match="job 0 fails"):
        list(_in_workers(_fails_first, [(k, tmp_path) for k in range(9)], 2, amdp, [None]))
    assert len(list(tmp_path.glob("done*"))) <= 2  # the rest were cancelled, not run to the end
    assert _FORKED == {}


def test_baselines_run_on_the_learners_seeds(paper_domain, paper_mask_json):
    env = PatrolEnv(paper_domain, MaskTable(paper_domain, paper_mask_json))
    a = run_episode(env, [RandomAllowed(np.random.default_rng(1)) for _ in range(2)], seed=7, learn=False)
    b = run_episode(env, [RandomAllowed(np.random.default_rng(1)) for _ in range(2)], seed=7, learn=False)
    assert a == b or (
        math.isnan(a["mission_time"])
        and {k: v for k, v in a.items() if k != "mission_time"} == {k: v for k, v in b.items() if k != "mission_time"}
    )
