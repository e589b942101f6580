"""The patrol simulator: PettingZoo's API checks, its noise against its configuration, and the
abstraction function against the AMDP."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from assured_marl.learning.analysis import clopper_pearson
from assured_marl.learning.env import RewardConfig, draw_move, make_env
from assured_marl.paths import PAPER_DOMAIN
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test, parallel_seed_test
from scipy.stats import norm

from .conftest import example

pytestmark = pytest.mark.guard  # in-process: `make mutants` runs these


def test_parallel_api_without_mask():
    parallel_api_test(make_env(PAPER_DOMAIN), num_cycles=400)


def test_parallel_api_with_mask(paper_mask_json):
    parallel_api_test(make_env(PAPER_DOMAIN, mask=paper_mask_json), num_cycles=400)


def test_parallel_seed():
    parallel_seed_test(lambda: make_env(PAPER_DOMAIN), num_cycles=200)


def test_observation_and_infos(paper_domain):
    env = make_env(paper_domain)
    obs, infos = env.reset(seed=1)
    o = obs["robot_1"]
    assert set(o) == {"observation", "action_mask"}
    assert env.observation_space("robot_1").contains(o)
    # robot 1 decides first; from room 0 the physical moves are to 1, 2 and 3
    allowed = [env.moves[k - 1].stem for k in np.flatnonzero(o["action_mask"])]
    assert sorted(allowed) == ["0_1", "0_2", "0_3"]
    assert obs["robot_2"]["action_mask"].tolist() == [1] + [0] * (env.n_actions - 1)
    assert {"battery", "exposure", "idleness", "abstract_state"} <= set(infos["robot_1"])


def _expected_energy_fraction(a: float, sigma: float) -> float:
    """E[min(1, a X)] for X log-normal with mean 1 and log-sd sigma."""
    mu = -(sigma**2) / 2
    c = np.log(1 / a)
    return a * norm.cdf((c - mu - sigma**2) / sigma) + (1 - norm.cdf((c - mu) / sigma))


def test_mean_battery_use_matches_configuration(paper_domain):
    rng = np.random.default_rng(7)
    m = next(mv for mv in paper_domain.moves if mv.stem == "0_1")
    n = 20000
    use = np.array([draw_move(rng, paper_domain, m)[1] for _ in range(n)]) / m.energy
    sim = paper_domain.simulator
    expected = _expected_energy_fraction(sim.energy_mean_fraction, sim.energy_sigma)
    assert abs(use.mean() - expected) < 4 * use.std(ddof=1) / np.sqrt(n)
    assert use.max() <= 1.0  # never more than the AMDP's worst case


@pytest.mark.parametrize("entry,exit_", [("A", "A"), ("A", "D"), ("D", "D"), ("D", "A")])
def test_damage_hazard_matches_table_1(paper_domain, entry, exit_):
    rng = np.random.default_rng(11)
    row = paper_domain.exposure(4, entry, exit_)
    m = next(mv for mv in paper_domain.moves if mv.src == 4 and mv.via == exit_)
    n = 20000
    draws = [draw_move(rng, paper_domain, m, row, fault=0.0) for _ in range(n)]
    risk = np.array([d[3] for d in draws])
    assert abs(risk.mean() - row.risk) < 4 * risk.std(ddof=1) / np.sqrt(n)  # Table 1's risk
    damaged = sum(d[4] == "damage" for d in draws)
    lo, hi = clopper_pearson(damaged, n, 0.999)
    assert lo <= paper_domain.damage_per_risk * row.risk <= hi  # the AMDP's damage probability


def test_abstract_states_are_states_of_the_amdp(paper_amdp, paper_mask_json):
    env = make_env(paper_amdp.domain, mask=paper_mask_json)
    rng = np.random.default_rng(3)
    for ep in range(30):
        obs, infos = env.reset(seed=ep)
        while env.agents:
            assert paper_amdp.find_state(infos["robot_1"]["abstract_state"]) is not None
            acts = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
            obs, _, _, _, infos = env.step(acts)


def test_an_empty_battery_stops_only_its_robot():

    # no noise: 20 s a move, battery use equal to the AMDP's. Robot 1 goes 0 -> 1 by B (2) and
    # back by A (1): 3 > 2.5, so it stops short of room 0 and is out; robot 2 goes by A both
    # ways and makes the last visit, so the mission finishes without robot 1
    d = example("q_two_routes").with_(robots=2, battery=2.5)
    env = make_env(d)
    k = {m.stem: i + 1 for i, m in enumerate(env.moves)}
    plans = {"robot_1": [k["0_1B"], k["1_0A"]], "robot_2": [k["0_1A"], k["1_0A"]]}
    obs, infos = env.reset(seed=0)
    rewards = {a: 0.0 for a in env.possible_agents}
    while env.agents:
        actions = {a: plans[a].pop(0) if infos[a]["deciding"] else 0 for a in env.possible_agents}
        obs, r, _, _, infos = env.step(actions)
        rewards = {a: rewards[a] + r[a] for a in r}
        assert not (env.out[0] and infos["robot_1"]["deciding"])  # a robot that is out never decides
    assert env.success and env.failure is None
    assert not any(i["deciding"] for i in infos.values())  # robot 2 is ready in room 0, but it is over
    assert all(o["action_mask"].tolist() == [1] + [0] * (env.n_actions - 1) for o in obs.values())
    assert env.out == [True, False] and env.battery[0] == pytest.approx(-0.5)
    # robot 1: room 1 first (relative idleness 1, 0.5 x (1 - 2/2) = 0), then the penalty
    assert rewards["robot_1"] == pytest.approx(1.0 - 10.0)
    # robot 2: passes room 1 (charged 0.5 x 1/2), then room 0 at 40 s, the most idle: 1 + 0.25
    assert rewards["robot_2"] == pytest.approx(-0.25 + 1.25)


@pytest.mark.parametrize("agent", ["masked", "any action"])
@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_every_committed_move_is_one_the_mask_allows(paper_mask_json, paper_domain, agent, seed):
    """A masked learner's moves, and those of an agent that sends any action at all, are only ever
    moves the mask allows in that abstract state: the env enforces the mask against any learner."""
    from assured_marl.learning.mask_table import MaskTable

    table = MaskTable(paper_domain, paper_mask_json)
    env = make_env(paper_domain, mask=table)
    rng = np.random.default_rng(seed)
    for _ in range(2):
        obs, infos = env.reset(seed=int(rng.integers(2**31)))
        while env.agents:
            key, dest = env.abstract_key(), list(env.dest)
            allowed = {i: table.table.get(key, {}).get(i + 1) for i in range(paper_domain.robots)}
            if agent == "masked":
                actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
            else:
                actions = {a: int(rng.integers(env.n_actions)) for a in env.possible_agents}
            obs, _, _, _, infos = env.step(actions)
            # the key the mask is looked up by is the abstract state, in Storm's variable order
            assert env.abstract_key() == tuple(infos["robot_1"]["abstract_state"][v] for v in table.order)
            for i, a in enumerate(env.possible_agents):
                if env.dest[i] != dest[i]:  # robot i committed a move this step
                    assert allowed[i] is not None and actions[a] in allowed[i]
                    assert env.moves[actions[a] - 1].dst == env.dest[i]


def test_step_rewards_faults_and_the_time_limit_by_hand():
    # q_two_routes (see its YAML): 0 -> 1 via A takes 20 s and is rewarded 1.25
    d = example("q_two_routes")
    env = make_env(d)
    env.reset(seed=0)
    _, r, term, trunc, info = env.step({"robot_1": 1})
    assert r == {"robot_1": 1.25} and term == {"robot_1": False} and trunc == {"robot_1": False}
    assert all(type(x["robot_1"]) is bool for x in (term, trunc)) and info["robot_1"]["illegal_action"] is False
    assert info["robot_1"]["time"] == 20.0 and info["robot_1"]["failure"] is None and env.decisions == 1
    # a 10 m move with a fault rate of 0.1 per metre always fails: the penalty alone, and the episode ends
    env = make_env(d.with_(navigation_fault_per_metre=0.1))
    env.reset(seed=0)
    _, r, term, trunc, info = env.step({"robot_1": 1})
    assert r == {"robot_1": RewardConfig().failure_penalty} == {"robot_1": -10.0}
    assert term["robot_1"] and not trunc["robot_1"] and info["robot_1"]["failure"] == "fault" and env.agents == []
    with pytest.raises(RuntimeError, match=r"^step\(\) called on a finished episode; call reset\(\)$"):
        env.step({"robot_1": 1})
    # past the time limit the episode is truncated, not failed: the move's reward, no penalty
    env = make_env(d.with_(simulator=dataclasses.replace(d.simulator, time_limit=5.0)))
    env.reset(seed=0)
    _, r, term, trunc, info = env.step({"robot_1": 1})
    assert r == {"robot_1": 1.25} and trunc["robot_1"] and not term["robot_1"] and info["robot_1"]["failure"] == "time"


def test_an_action_from_a_robot_that_is_not_deciding_is_flagged_and_ignored():
    env = make_env(example("two_robots_three_rooms"))
    obs, infos = env.reset(seed=0)
    decider = next(a for a in env.possible_agents if infos[a]["deciding"])
    other = next(a for a in env.possible_agents if a != decider)
    allowed = int(np.flatnonzero(obs[decider]["action_mask"])[0])
    _, _, _, _, infos = env.step({decider: allowed, other: 0})
    assert infos[decider]["illegal_action"] is False
    before = env.abstract_state()
    deciding = [a for a in env.possible_agents if infos[a]["deciding"]]
    idle = next(a for a in env.possible_agents if a not in deciding)
    obs, _, _, _, infos = env.step({deciding[0]: 0, idle: 1})  # the decider waits; the other's move is not made
    assert all(infos[a]["illegal_action"] for a in env.possible_agents)
    room = f"r{env.possible_agents.index(idle) + 1}"
    assert env.decisions == 2 and env.abstract_state()[room] == before[room]
    # the decider's move is made and the other's ignored, and that alone is flagged
    decider = next(a for a in env.possible_agents if infos[a]["deciding"])
    other = next(a for a in env.possible_agents if a != decider)
    moves = sum(map(sum, (v.values() for v in env.own_visits)))
    _, _, _, _, infos = env.step({decider: int(np.flatnonzero(obs[decider]["action_mask"])[-1]), other: 1})
    assert sum(map(sum, (v.values() for v in env.own_visits))) == moves + 1 and env.decisions == 3
    assert all(infos[a]["illegal_action"] is True for a in env.possible_agents)


def test_the_deciding_robot_is_offered_exactly_its_mask_row(paper_domain, paper_mask_json):
    env = make_env(paper_domain, mask=paper_mask_json)
    stems = {i + 1: m.stem for i, m in enumerate(env.moves)}
    rows = {tuple(sorted(r["state"].items())): set(r["allowed"]) for r in paper_mask_json["states"]}
    obs, infos = env.reset(seed=0)
    for _ in range(5):  # the first decisions of an episode
        a = next(a for a in env.possible_agents if infos[a]["deciding"])
        i = env.possible_agents.index(a) + 1
        state = tuple(sorted(infos[a]["abstract_state"].items()))
        want = {lab for lab in rows[state] if lab.endswith(f"_{i}")}
        offered = {f"visit{stems[k]}_{i}" for k in np.flatnonzero(obs[a]["action_mask"]) if k > 0}
        assert offered == want and offered  # its own row: every label, no other robot's, never empty
        obs, _, _, _, infos = env.step({a: int(np.flatnonzero(obs[a]["action_mask"])[-1])})
        if not env.agents:
            break


def _composition_mask(robots: list[tuple[dict[int, int], list[tuple[dict, list[str]]]]]) -> dict:
    """A compositional mask by hand: per robot, its quota and its rows (sub-model state, labels)."""
    return {
        "domain": "two_robots_three_rooms",
        "mode": "composition",
        "robots": [
            {
                "robot": i,
                "rooms": sorted(quota),
                "quota": {str(r): q for r, q in quota.items()},
                "states": [{"state": {"failed": False, **s}, "allowed": labels} for s, labels in rows],
            }
            for i, (quota, rows) in enumerate(robots, start=1)
        ],
    }


# robot 1 serves room 1 (0 -> 1); robot 2 serves rooms 2 and 0 (0 -> 2 -> 0): each row is one move
SPLIT = [
    ({1: 1}, [({"r1": 0, "v1": 0}, ["visit0_1_1"])]),
    ({0: 1, 2: 1}, [({"r1": 0, "v0": 0, "v2": 0}, ["visit0_2_1"]), ({"r1": 2, "v0": 0, "v2": 1}, ["visit2_0_1"])]),
]
# robot 1 serves every room (0 -> 1 -> 2 -> 0); robot 2 serves none and must never move
ALONE = [
    (
        {0: 1, 1: 1, 2: 1},
        [
            ({"r1": 0, "v0": 0, "v1": 0, "v2": 0}, ["visit0_1_1"]),
            ({"r1": 1, "v0": 0, "v1": 1, "v2": 0}, ["visit1_2_1"]),
            ({"r1": 2, "v0": 0, "v1": 1, "v2": 1}, ["visit2_0_1"]),
        ],
    ),
    ({}, []),
]


@pytest.mark.parametrize(
    "robots, paths",
    [
        (SPLIT, {"robot_1": ["0_1"], "robot_2": ["0_2", "2_0"]}),
        (ALONE, {"robot_1": ["0_1", "1_2", "2_0"], "robot_2": []}),
    ],
    ids=["split", "one robot alone"],
)
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_a_compositional_mask_is_enforced_robot_by_robot(robots, paths, seed):
    """Under a per-robot mask an agent sending any action moves each robot along its own mask's
    rows only: one move per row, none once its own rooms are done, none at all for an idle robot;
    and the deciding robot is offered exactly its row."""
    env = make_env(example("two_robots_three_rooms"), mask=_composition_mask(robots))
    stems = {i + 1: m.stem for i, m in enumerate(env.moves)}
    rng = np.random.default_rng(seed)
    obs, infos = env.reset(seed=seed)
    made = {a: [] for a in env.possible_agents}
    while env.agents:
        for a in env.possible_agents:
            offered = [stems[k] for k in np.flatnonzero(obs[a]["action_mask"]) if k > 0]
            if infos[a]["deciding"]:
                assert offered == [paths[a][len(made[a])]]  # its next row, and nothing else
            else:
                assert offered == []
        actions = {a: int(rng.integers(env.n_actions)) for a in env.possible_agents}
        committed = [sum(v.values()) for v in env.own_visits]
        obs, _, _, _, infos = env.step(actions)
        for i, a in enumerate(env.possible_agents):
            if sum(env.own_visits[i].values()) != committed[i]:  # robot i committed a move this step
                made[a].append(stems[actions[a]])
    assert made == paths
    assert env.success and env.failure is None


@pytest.fixture(scope="module")
def two_robot_reactor():
    """two_hallways with 2 robots and 2 visits a room: entries by A and by B, shared rooms."""
    from assured_marl.abstraction.model import build_amdp

    return build_amdp(example("two_hallways").with_(robots=2, visits=2))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_every_commit_is_a_transition_of_the_amdp(two_robot_reactor, seed):
    """The abstraction function is a simulation: each committed move takes the abstract state to
    a successor of the AMDP under that robot's action label (its room, its entry hallway into the
    reactor and the capped visit counters all as the AMDP has them), and nothing else moves it."""
    amdp = two_robot_reactor
    labels, rows, matrix = amdp.choice_labels, amdp.row_groups, amdp.matrix
    env = make_env(amdp.domain)
    rng = np.random.default_rng(seed)
    finished = amdp.state_mask("finished")
    obs, infos = env.reset(seed=seed)
    counted = [{k: 0 for k in amdp.domain.room_ids} for _ in range(2)]
    assert amdp.find_state(env.abstract_state()) == amdp.initial_state
    while env.agents:
        s = amdp.find_state(env.abstract_state())
        if finished[s]:
            break  # the AMDP's mission is over; without a mask the robots still move until they arrive
        actions = {a: int(rng.integers(env.n_actions)) for a in env.possible_agents}
        committed = [sum(v.values()) for v in env.own_visits]
        obs, _, _, _, infos = env.step(actions)
        t = amdp.find_state(env.abstract_state())
        assert t is not None
        movers = [i for i in range(2) if sum(env.own_visits[i].values()) != committed[i]]
        if not movers:
            assert t == s
            continue
        (i,) = movers
        move = env.moves[actions[env.possible_agents[i]] - 1]
        counted[i][move.dst] += 1
        assert env.own_visits == counted  # each robot's own commits, room by room
        label = f"visit{move.stem}_{i + 1}"
        choice = next(c for c in range(rows[s], rows[s + 1]) if labels[c] == label)
        assert matrix[choice, t] > 0


def _noiseless(name: str):
    d = example(name)
    sim = dataclasses.replace(d.simulator, travel_sigma=0.0, energy_mean_fraction=1.0, energy_sigma=0.0)
    return d.with_(simulator=sim)


def test_a_mask_that_allows_nothing_at_the_start_is_a_deadlock_at_once():
    start = {"failed": False, "r1": 0, "r2": 0, "v0": 0, "v1": 0, "v2": 0}
    mask = {"domain": "two_robots_three_rooms", "states": [{"state": start, "allowed": []}]}
    env = make_env(example("two_robots_three_rooms"), mask=mask)
    obs, infos = env.reset(seed=0)
    assert not any(i["deciding"] for i in infos.values())
    assert all(o["action_mask"].tolist() == [1] + [0] * (env.n_actions - 1) for o in obs.values())
    _, r, term, trunc, infos = env.step({"robot_1": 1, "robot_2": 1})
    assert infos["robot_1"]["failure"] == "deadlock" and env.agents == [] and env.decisions == 0
    assert r == {"robot_1": -10.0, "robot_2": -10.0} and all(term.values()) and not any(trunc.values())
    assert env.abstract_state() == {**start, "failed": 0} and env.time == 0.0


def test_robots_whose_own_rooms_are_done_before_the_mission_is_a_deadlock_by_hand():
    # robot 1 serves room 1 only (0 -> 1, 4 m: 8 s, energy 1), robot 2 room 2 only (0 -> 2, 16 m:
    # 32 s, energy 4): nobody serves room 0, so once both arrive no one can move
    mask = _composition_mask(
        [({1: 1}, [({"r1": 0, "v1": 0}, ["visit0_1_1"])]), ({2: 1}, [({"r1": 0, "v2": 0}, ["visit0_2_1"])])]
    )
    env = make_env(_noiseless("two_robots_three_rooms"), mask=mask)
    k = {m.stem: i + 1 for i, m in enumerate(env.moves)}
    env.reset(seed=0)
    _, r, term, _, infos = env.step({"robot_1": k["0_1"]})  # an agent left out of the actions waits
    assert r == {"robot_1": 0.0, "robot_2": 0.0} and not any(term.values()) and infos["robot_2"]["deciding"]
    assert not infos["robot_1"]["illegal_action"]
    assert env.time == 0.0
    _, r, term, trunc, infos = env.step({"robot_1": 0, "robot_2": k["0_2"]})
    # robot 1 at 8 s: idleness 8 / 8, plus 0.5 x (1 - 1/4); robot 2 at 32 s: 32 / 32 + 0.5 x (1 - 4/4)
    assert r == {"robot_1": pytest.approx(1.375 - 10.0), "robot_2": pytest.approx(1.0 - 10.0)}
    assert infos["robot_1"]["failure"] == "deadlock" and env.time == 32.0 and env.decisions == 2
    assert all(term.values()) and not any(trunc.values()) and env.battery == [9.0, 6.0]
    assert env.own_visits == [{0: 0, 1: 1, 2: 0}, {0: 0, 1: 0, 2: 1}]


def test_the_time_limit_is_reached_at_exactly_its_value():
    d = example("q_two_routes")
    env = make_env(d.with_(simulator=dataclasses.replace(d.simulator, time_limit=20.0)))  # 0 -> 1 via A: 20 s
    env.reset(seed=0)
    _, r, term, trunc, info = env.step({"robot_1": 1})
    assert info["robot_1"]["time"] == 20.0 and trunc["robot_1"] and not term["robot_1"]
    assert info["robot_1"]["failure"] == "time" and r == {"robot_1": 1.25}


def test_a_joint_mask_leaves_unlisted_states_free_and_makes_robots_wait_once_the_mission_is_committed():
    # noiseless triangle (see its YAML): robot 1 takes 0 -> 2 (32 s); robot 2 takes 0 -> 1 and
    # 1 -> 0 (8 s each). Its second commit finishes the mission in the abstract state, which the
    # mask does not list: robot 2 then waits for robot 1 instead of moving on
    def state(r1, r2, v0, v1, v2):
        return {"failed": False, "r1": r1, "r2": r2, "v0": v0, "v1": v1, "v2": v2}

    rows = [
        (state(0, 0, 0, 0, 0), ["visit0_2_1"]),
        (state(2, 0, 0, 0, 1), ["visit0_1_2"]),
        (state(2, 1, 0, 1, 1), ["visit1_0_2"]),
    ]
    mask = {"domain": "two_robots_three_rooms", "states": [{"state": s, "allowed": a} for s, a in rows]}
    env = make_env(_noiseless("two_robots_three_rooms"), mask=mask)
    stems = {i + 1: m.stem for i, m in enumerate(env.moves)}
    k = {s: i for i, s in stems.items()}
    obs, infos = env.reset(seed=0)
    for agent, move in [("robot_1", "0_2"), ("robot_2", "0_1"), ("robot_2", "1_0")]:
        assert infos[agent]["deciding"] and [stems[j] for j in np.flatnonzero(obs[agent]["action_mask"]) if j] == [move]
        obs, r, term, _, infos = env.step({agent: k[move]})
    assert env.success and env.time == 32.0 and env.decisions == 3 and all(term.values())
    # a mask that lists the start only: after it, the deciding robot is offered its physical moves
    env = make_env(_noiseless("two_robots_three_rooms"), mask={**mask, "states": mask["states"][:1]})
    env.reset(seed=0)
    obs, _, _, _, infos = env.step({"robot_1": k["0_2"]})
    assert infos["robot_2"]["deciding"]
    assert sorted(stems[j] for j in np.flatnonzero(obs["robot_2"]["action_mask"]) if j) == ["0_1", "0_2"]


def test_a_joint_mask_of_a_domain_where_nothing_fails_is_read_without_its_failed_variable():
    """Storm drops ``failed`` where no move can fail (the triangle has no faults and no reactor),
    so stage 2's mask has no such variable; the simulator reads it and enforces it."""
    from assured_marl.abstraction.model import build_amdp
    from assured_marl.synthesis.masks import mask_to_json
    from assured_marl.synthesis.pipeline import run_stage2

    amdp = build_amdp(example("two_robots_three_rooms"))
    data = mask_to_json(amdp, run_stage2(amdp, compare_with_storm=False).mask)
    assert all("failed" not in row["state"] for row in data["states"])
    rows = {tuple(sorted({"failed": False, **r["state"]}.items())): set(r["allowed"]) for r in data["states"]}
    env = make_env(amdp.domain, mask=data)
    stems = {i + 1: m.stem for i, m in enumerate(env.moves)}
    rng = np.random.default_rng(5)
    for ep in range(5):
        obs, infos = env.reset(seed=ep)
        while env.agents:
            a = next(a for a in env.possible_agents if infos[a]["deciding"])
            i = env.possible_agents.index(a) + 1
            state = tuple(sorted({**infos[a]["abstract_state"], "failed": False}.items()))
            offered = {f"visit{stems[k]}_{i}" for k in np.flatnonzero(obs[a]["action_mask"]) if k}
            assert offered == {lab for lab in rows[state] if lab.endswith(f"_{i}")} and offered
            obs, _, _, _, infos = env.step({a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"])))})
        assert env.success


def test_a_robot_on_its_way_reports_its_last_room_and_no_entry_until_it_arrives():
    # noiseless two_hallways with 2 robots: robot 1 enters the reactor by B (30 m: 60 s) while
    # robot 2 decides; it reports room 0 and no entry hallway until it is inside, then B (2)
    d = _noiseless("two_hallways").with_(robots=2)
    env = make_env(d)
    k = {m.stem: i + 1 for i, m in enumerate(env.moves)}
    obs, _ = env.reset(seed=0)
    obs, _, _, _, infos = env.step({"robot_1": k["0_1B"]})
    assert infos["robot_2"]["deciding"] and env.travelling == [True, False]
    assert obs["robot_1"]["observation"][:2].tolist() == [0, 0] and env.abstract_state()["e1"] == 2
    obs, _, _, _, infos = env.step({"robot_2": k["0_1A"]})  # 10 m: 20 s, so robot 2 arrives first
    assert env.time == 20.0 and obs["robot_2"]["observation"][:2].tolist() == [1, 1]
    assert obs["robot_1"]["observation"][:2].tolist() == [0, 0]


def test_leaving_the_reactor_draws_table_1s_risk_and_damage():
    """reactor_corridor (see its YAML): 0 -> 1 -> 0, the pass A->A has risk 0.1 and damages with
    probability 0.1: over many episodes the simulator's risk and damage match them."""
    env = make_env(example("reactor_corridor"))
    n, damaged, risk = 3000, 0, []
    for ep in range(n):
        env.reset(seed=ep)
        env.step({"robot_1": 1})
        _, _, _, _, infos = env.step({"robot_1": 2})
        damaged += infos["robot_1"]["failure"] == "damage"
        risk.append(infos["robot_1"]["risk"])
    lo, hi = clopper_pearson(damaged, n, 0.999)
    assert lo <= 0.1 <= hi
    assert abs(np.mean(risk) - 0.1) < 4 * np.std(risk, ddof=1) / np.sqrt(n)


def test_a_robot_that_visits_one_room_twice_counts_both_visits_under_its_mask():
    # two visits a room; robot 1 owns both visits of room 1 (0 -> 1 -> 0 -> 1), and only its
    # mask row for "in room 1 with 2 visits made" allows 1 -> 2: the counter must read 2 there
    d = _noiseless("two_robots_three_rooms").with_(visits=2)
    mask = _composition_mask(
        [
            (
                {1: 2},
                [
                    ({"r1": 0, "v1": 0}, ["visit0_1_1"]),
                    ({"r1": 1, "v1": 1}, ["visit1_0_1"]),
                    ({"r1": 0, "v1": 1}, ["visit0_1_1"]),
                    ({"r1": 1, "v1": 2}, ["visit1_2_1"]),
                ],
            ),
            ({0: 2, 2: 2}, []),
        ]
    )
    env = make_env(d, mask=mask)
    k = {m.stem: i + 1 for i, m in enumerate(env.moves)}
    only = lambda stem: [int(a == k[stem]) for a in range(env.n_actions)]  # noqa: E731
    obs, _ = env.reset(seed=0)
    assert obs["robot_1"]["action_mask"].tolist() == only("0_1")
    for stem, then in (("0_1", "1_0"), ("1_0", "0_1"), ("0_1", "1_2")):
        obs, _, term, _, _ = env.step({"robot_1": k[stem]})
        assert not any(term.values())
        assert obs["robot_1"]["action_mask"].tolist() == only(then), stem
    assert env.own_visits[0] == {0: 1, 1: 2, 2: 0}


def test_the_learning_loop_refuses_what_step_refuses(paper_domain):
    env = make_env(paper_domain)
    with pytest.raises(RuntimeError, match="call reset"):
        env.advance(1)  # before any episode
    from assured_marl.learning.q_learning import QConfig, QLearner, run_episode

    learners = [QLearner(env.n_actions, QConfig(), np.random.default_rng(i)) for i in range(2)]
    run_episode(env, learners, seed=3)
    with pytest.raises(RuntimeError, match=r"^advance\(\) called on a finished episode; call reset\(\)$"):
        env.advance(1)  # after it: no second failure penalty, no endless loop
    with pytest.raises(ValueError, match=r"learners: one per robot \(2\), got 1"):
        run_episode(env, learners[:1], seed=3)
    env.reset(seed=3)
    allowed = env.allowed_actions(env.deciding_robot())
    allowed[:] = allowed[::-1]  # the caller's own copy: the next call is unchanged
    assert list(env.allowed_actions(env.deciding_robot())) == sorted(allowed)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_a_robot_s_sub_model_key_is_its_own_state_with_counts_capped_at_its_quota(paper_domain, data):
    """A compositional mask is looked up by the robot's destination, entry hallway and its own
    rooms' committed visits capped at its quota, in the file's variable order: for random
    sub-models (with and without an entry hallway) and random robot states, the row found is the
    one whose state is that, and a state the file does not list allows nothing."""
    from types import SimpleNamespace

    from assured_marl.learning.mask_table import MaskTable

    d = paper_domain
    own_rooms = data.draw(st.lists(st.sampled_from(d.room_ids), min_size=1, max_size=4, unique=True))
    quota = {r: data.draw(st.integers(1, d.visits)) for r in own_rooms}
    with_entry = data.draw(st.booleans())
    moves = list(enumerate(d.moves, start=1))

    def sub_state(dest: int, entry: int, counts: dict[int, int]) -> dict:
        return {
            "r1": dest,
            **({"e1": entry} if with_entry else {}),
            "failed": False,
            **{f"v{r}": counts[r] for r in own_rooms},
        }

    def draw_counts(top: dict[int, int]) -> dict[int, int]:
        return {r: data.draw(st.integers(0, top[r])) for r in own_rooms}

    listed = []
    for _ in range(data.draw(st.integers(1, 6))):
        state = sub_state(data.draw(st.sampled_from(d.room_ids)), data.draw(st.integers(0, 2)), draw_counts(quota))
        picked = data.draw(st.lists(st.sampled_from(moves), max_size=3, unique=True))
        listed.append((state, sorted(k for k, _ in picked), [f"visit{m.stem}_1" for _, m in picked]))
    mask = {
        "domain": d.name,
        "mode": "composition",
        "robots": [
            {
                "robot": 2,
                "rooms": sorted(own_rooms),
                "quota": {str(r): q for r, q in quota.items()},
                "states": [{"state": s, "allowed": lab} for s, _, lab in listed],
            }
        ],
    }
    table = MaskTable(d, mask)
    for _ in range(5):
        dest, entry = data.draw(st.sampled_from(d.room_ids)), data.draw(st.integers(0, 2))
        own = {r: 0 for r in d.room_ids} | draw_counts({r: d.visits + 2 for r in own_rooms})
        env = SimpleNamespace(dest=[0, dest], entry=[0, entry], own_visits=[{}, own])
        want = sub_state(dest, entry if with_entry else 0, {r: min(own[r], quota[r]) for r in own_rooms})
        rows = [k for s, k, _ in listed if s == want]
        got = table.allowed_for(1, env)
        assert sorted(got) == (rows[-1] if rows else [])  # a state listed twice keeps its last row
    assert (
        table.allowed_for(0, SimpleNamespace(dest=[0, 0], entry=[0, 0], own_visits=[{}, {}])) == ()
    )  # no rooms: waits


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_begin_starts_the_same_episode_as_reset(paper_mask_json, paper_domain, seed):
    """``begin`` (what run_episode calls) is ``reset`` without its dictionaries: the same actions
    from the same seed give the same decisions, observations, rewards and end."""
    from assured_marl.learning.mask_table import MaskTable
    from assured_marl.learning.q_learning import episode_summary

    table = MaskTable(paper_domain, paper_mask_json)
    runs = []
    for start in ("reset", "begin"):
        env = make_env(paper_domain, mask=table)
        getattr(env, start)(seed=seed)
        rng, trace, steps = np.random.default_rng(seed), [], 0
        while env.agents:
            i = env.deciding_robot()
            allowed = env.allowed_actions(i) if i is not None else np.array([0])
            trace.append((i, env.observe(i) if i is not None else None, allowed.tolist(), env.time))
            env.advance(int(allowed[rng.integers(len(allowed))]))
            trace.append((list(env.step_rewards), env.rewards_earned))
            steps += 1
        runs.append((trace, episode_summary(env, steps)))
    assert runs[0][0] == runs[1][0]
    assert repr(runs[0][1]) == repr(runs[1][1])  # NaN mission times compare by their text


@pytest.mark.parametrize("variable", ["battery", "v99", "v²", "r2"])
def test_a_compositional_mask_with_a_variable_no_sub_model_has_is_refused_in_one_line(variable):
    """A robot's rows may hold its room, its entry hallway, ``failed`` and its rooms' counters;
    anything else is refused when the mask is loaded, naming the field and the value."""
    rows = [({"r1": 0, "v1": 0, variable: 0}, ["visit0_1_1"])]
    with pytest.raises(ValueError) as err:
        make_env(example("two_robots_three_rooms"), mask=_composition_mask([({1: 1}, rows), ({0: 1, 2: 1}, [])]))
    assert str(err.value) == (
        f"<mask>: robots[0].states[0].state: not a variable of a robot's sub-model (got {variable!r})"
    )


def test_under_a_compositional_mask_a_robot_observes_its_own_work_order():
    """Under per-robot masks the flags say which rooms still need visits *from this robot*: its
    share's rooms below its quota, counted from its own committed moves; the most idle room is
    among those. With no mask (or a joint one) they are the team's. By hand on the triangle
    (1 visit a room): robot 1 owns room 1, robot 2 rooms 0 and 2; at the start every room was
    last visited at 0 s, so the most idle is the lowest id that needs visits."""
    d = _noiseless("two_robots_three_rooms")
    team = make_env(d)
    team.reset(seed=0)
    assert team.observe(0) == team.observe(1) == (0, 0, 1, 1, 1, 1)
    env = make_env(d, mask=_composition_mask(SPLIT))
    env.reset(seed=0)
    assert env.observe(0) == (0, 0, 0, 1, 0, 2)  # room 1 only: most idle 1 + 1
    assert env.observe(1) == (0, 0, 1, 0, 1, 1)  # rooms 0 and 2, tied at 0 s: room 0
    k = {m.stem: i + 1 for i, m in enumerate(env.moves)}
    env.step({"robot_1": k["0_1"]})  # committed: its own order is done, the team's is not
    assert env.observe(0) == (0, 0, 0, 0, 0, 0)
    assert env.observe(1) == (0, 0, 1, 0, 1, 1)
    alone = make_env(d, mask=_composition_mask(ALONE))
    alone.reset(seed=0)
    assert alone.observe(0) == (0, 0, 1, 1, 1, 1) and alone.observe(1) == (0, 0, 0, 0, 0, 0)  # robot 2 owns nothing


@pytest.mark.parametrize(
    "credit, first, want",
    [
        ("team", "robot_1", {"robot_1": -10.0, "robot_2": -10.0}),
        ("robot", "robot_1", {"robot_1": -10.0, "robot_2": 0.0}),
        ("team", "robot_2", {"robot_1": -10.0, "robot_2": -10.0}),
        ("robot", "robot_2", {"robot_1": 0.0, "robot_2": -10.0}),
    ],
)
def test_the_mission_failure_penalty_goes_to_the_team_or_to_the_robot_that_failed(credit, first, want):
    # the triangle with 0.3 faults a metre: every move fails. Robot 1 commits first, robot 2
    # second; whichever takes 0 -> 1 (4 m, 8 s) rather than 0 -> 2 (16 m, 32 s) arrives first,
    # and its fault ends the mission
    d = _noiseless("two_robots_three_rooms").with_(navigation_fault_per_metre=0.3)
    env = make_env(d, reward=RewardConfig(failure_credit=credit))
    k = {m.stem: i + 1 for i, m in enumerate(env.moves)}
    env.reset(seed=0)
    one, two = (k["0_1"], k["0_2"]) if first == "robot_1" else (k["0_2"], k["0_1"])
    env.step({"robot_1": one})
    _, r, term, _, infos = env.step({"robot_2": two})
    assert infos["robot_1"]["failure"] == "fault" and env.time == 8.0 and all(term.values())
    assert r == want


@pytest.mark.parametrize("credit, mission", [("team", -10.0), ("robot", 0.0)])
def test_a_deadlock_after_a_battery_ran_out_is_charged_to_that_robot(credit, mission):
    # robot 1 serves room 1 (0 -> 1, battery 1), robot 2 room 2 (0 -> 2, battery 4) with 3 of
    # battery: it runs out on the way (its own -10) and room 2 can never be served; robot 1 then
    # has nothing left to do, a deadlock charged to robot 2 alone under "robot"
    mask = _composition_mask(
        [({1: 1}, [({"r1": 0, "v1": 0}, ["visit0_1_1"])]), ({2: 1}, [({"r1": 0, "v2": 0}, ["visit0_2_1"])])]
    )
    d = _noiseless("two_robots_three_rooms").with_(battery=3.0)
    env = make_env(d, mask=mask, reward=RewardConfig(failure_credit=credit))
    k = {m.stem: i + 1 for i, m in enumerate(env.moves)}
    env.reset(seed=0)
    env.step({"robot_1": k["0_1"]})
    _, r, *_, infos = env.step({"robot_2": k["0_2"]})
    assert infos["robot_1"]["failure"] == "deadlock" and env.out == [False, True]
    # robot 1: its visit, 8 / 8 + 0.5 x (1 - 1/4), and the mission's penalty or none; robot 2:
    # its own -10 and the mission's
    assert r == {"robot_1": pytest.approx(1.375 + mission), "robot_2": pytest.approx(-20.0)}


def test_a_failure_no_move_caused_is_the_teams_under_either_credit():
    mask = _composition_mask(
        [({1: 1}, [({"r1": 0, "v1": 0}, ["visit0_1_1"])]), ({2: 1}, [({"r1": 0, "v2": 0}, ["visit0_2_1"])])]
    )
    env = make_env(_noiseless("two_robots_three_rooms"), mask=mask, reward=RewardConfig(failure_credit="robot"))
    k = {m.stem: i + 1 for i, m in enumerate(env.moves)}
    env.reset(seed=0)
    env.step({"robot_1": k["0_1"]})
    _, r, *_, infos = env.step({"robot_2": k["0_2"]})
    assert infos["robot_1"]["failure"] == "deadlock"  # nobody serves room 0
    assert r == {"robot_1": pytest.approx(1.375 - 10.0), "robot_2": pytest.approx(1.0 - 10.0)}


def test_a_reward_credit_that_does_not_exist_is_refused_in_one_line():
    with pytest.raises(ValueError, match=r"^RewardConfig.failure_credit: must be one of team, robot \(got 'robots'\)$"):
        RewardConfig(failure_credit="robots")


def test_a_table_learned_on_the_teams_flags_is_looked_up_on_them_under_a_compositional_mask():
    """``work_order=False`` (the shield's, for unconstrained tables) keeps the team's flags."""
    d = _noiseless("two_robots_three_rooms")
    env = make_env(d, mask=_composition_mask(SPLIT), work_order=False)
    env.reset(seed=0)
    assert env.observe(0) == env.observe(1) == (0, 0, 1, 1, 1, 1)
    with pytest.raises(TypeError, match=r"^make_env: unknown option 'work_orders'"):
        make_env(d, work_orders=False)
