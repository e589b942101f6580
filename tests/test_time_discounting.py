"""Semi-Markov discounting: gamma discounts per ``discount_seconds`` of simulated time, so a
quicker route is worth more. Every value is worked out by hand on the q_two_routes example
(one robot, 0 -> 1 -> 0, no noise; see its file)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml
from assured_marl.learning.q_learning import QConfig, QLearner
from assured_marl.paths import DATA

from .conftest import domain_from, trained_on_two_routes

START, ROOM1 = (0, 0, 1, 1, 1), (1, 0, 1, 0, 1)


def _keys(env):
    return {m.stem: i + 1 for i, m in enumerate(env.moves)}


def test_time_discounted_q_values_by_hand():
    """Each move takes 20 s; at 30 s per discount a move is worth d = 0.7 ** (20 / 30) of what
    follows it, and the reward that ends it is discounted by d too."""
    _, env, learner = trained_on_two_routes(discount_seconds=30.0)
    k, d = _keys(env), 0.7 ** (20 / 30)
    back_a, back_b = d * 1.25, d * 1.0
    assert learner.q[ROOM1][k["1_0A"]] == pytest.approx(back_a, abs=1e-9)
    assert learner.q[ROOM1][k["1_0B"]] == pytest.approx(back_b, abs=1e-9)
    assert learner.q[START][k["0_1A"]] == pytest.approx(d * 1.25 + d * back_a, abs=1e-9)
    assert learner.q[START][k["0_1B"]] == pytest.approx(d * 1.0 + d * back_a, abs=1e-9)


def _two_equal_routes_one_slow():
    """q_two_routes with both routes at energy 1 (so the reward is 1 on each arrival, the
    battery term being 0 for the dearest move) and route B at 0.25 m/s: 40 s against A's 20 s."""
    raw = copy.deepcopy(yaml.safe_load((DATA / "examples" / "q_two_routes.yaml").read_text()))
    raw["routes"][1]["energy"] = 1.0
    raw["simulator"]["hallway_speed"] = {"B": 0.25}
    return domain_from(raw)


def test_per_decision_discounting_cannot_tell_a_slow_route_from_a_quick_one():
    _, env, learner = trained_on_two_routes(domain=_two_equal_routes_one_slow(), discount_seconds=0.0)
    k = _keys(env)
    assert learner.q[START][k["0_1A"]] == pytest.approx(1.7, abs=1e-9)
    assert learner.q[START][k["0_1B"]] == pytest.approx(1.7, abs=1e-9)


def test_time_discounting_prefers_the_quicker_of_two_equal_routes():
    _, env, learner = trained_on_two_routes(domain=_two_equal_routes_one_slow(), discount_seconds=30.0)
    k = _keys(env)
    quick, slow = 0.7 ** (20 / 30), 0.7 ** (40 / 30)
    assert learner.q[ROOM1][k["1_0A"]] == pytest.approx(quick, abs=1e-9)
    assert learner.q[ROOM1][k["1_0B"]] == pytest.approx(slow, abs=1e-9)
    assert learner.q[START][k["0_1A"]] == pytest.approx(quick + quick * quick, abs=1e-9)
    assert learner.q[START][k["0_1B"]] == pytest.approx(slow + slow * quick, abs=1e-9)
    assert learner.greedy(START, np.array([k["0_1A"], k["0_1B"]])) == k["0_1A"]


def test_one_update_by_hand():
    """Decide at 0 s, a reward of 1 at 10 s, decide again at 20 s where the best value is 2:
    the target is 1 x 0.5 + 2 x 0.5 ** 2 = 1.0 at 10 s per discount, and 1 + 0.5 x 2 = 2.0
    per decision."""
    for seconds, target in ((10.0, 1.0), (0.0, 2.0)):
        lr = QLearner(2, QConfig(alpha=0.5, gamma=0.5, epsilon=0.0, discount_seconds=seconds), np.random.default_rng(0))
        lr.q[("s1",)] = np.array([0.0, 2.0])
        a = lr.decide(("s0",), np.array([1]), now=0.0)
        lr.collect(1.0, now=10.0)
        lr.decide(("s1",), np.array([0, 1]), now=20.0)
        assert lr.q[("s0",)][a] == pytest.approx(0.5 * target)


def test_each_reward_comes_with_the_time_it_was_earned(paper_mask_json, paper_domain):
    """One step can run through several events: each reward's time lies within its step, and the
    rewards of a step add up to what the step returns."""
    from assured_marl.learning.env import PatrolEnv
    from assured_marl.learning.mask_table import MaskTable

    env = PatrolEnv(paper_domain, MaskTable(paper_domain, paper_mask_json))
    rng = np.random.default_rng(4)
    for seed in range(3):
        obs, infos = env.reset(seed=seed)
        before = env.time
        while env.agents:
            acts = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
            obs, rewards, _, _, infos = env.step(acts)
            for a in env.possible_agents:
                earned = infos[a]["earned"]
                assert sum(r for _, r in earned) == pytest.approx(rewards[a])
                assert all(before <= t <= env.time for t, _ in earned)
            before = env.time


def test_a_learner_refuses_a_time_before_its_last_decision():
    lr = QLearner(2, QConfig(discount_seconds=10.0), np.random.default_rng(0))
    lr.decide(("s0",), np.array([1]), now=30.0)
    with pytest.raises(ValueError, match="before the last decision"):
        lr.collect(1.0, now=20.0)


@pytest.mark.parametrize(
    "field,value", [("discount_seconds", float("nan")), ("discount_seconds", -5.0), ("gamma", 1.5)]
)
def test_qconfig_refuses_values_that_would_silently_misbehave(field, value):
    with pytest.raises(ValueError, match=f"QConfig.{field}"):
        QConfig(**{field: value})
