"""Independent Q-learning: hand-computed Q-values, masks respected, reproducible experiments."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from assured_marl.learning.analysis import abstraction_gap, claims
from assured_marl.learning.env import make_env
from assured_marl.learning.experiments import ExperimentConfig, run_experiment, save_results
from assured_marl.learning.q_learning import QConfig, QLearner, run_episode
from assured_marl.paths import PAPER_DOMAIN
from hypothesis import given, settings
from hypothesis import strategies as st

from .conftest import example, run_cli, trained_on_two_routes


def test_q_values_converge_to_hand_computed_values():
    _, env, learner = trained_on_two_routes()
    k = {m.stem: i + 1 for i, m in enumerate(env.moves)}
    start, room1 = (0, 0, 1, 1, 1), (1, 0, 1, 0, 1)
    back_a, back_b = 1.25, 1.0
    assert learner.q[room1][k["1_0A"]] == pytest.approx(back_a, abs=1e-9)
    assert learner.q[room1][k["1_0B"]] == pytest.approx(back_b, abs=1e-9)
    assert learner.q[start][k["0_1A"]] == pytest.approx(1.25 + 0.7 * back_a, abs=1e-9)
    assert learner.q[start][k["0_1B"]] == pytest.approx(1.0 + 0.7 * back_a, abs=1e-9)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_masked_learner_never_leaves_the_mask(paper_mask_json, paper_domain, seed):
    from assured_marl.learning.mask_table import MaskTable

    table = MaskTable(paper_domain, paper_mask_json)
    env = make_env(paper_domain, mask=table)
    learners = [QLearner(env.n_actions, QConfig(epsilon=0.9), np.random.default_rng(seed + i)) for i in range(2)]
    advance = env.advance
    moves = []

    def checked(action):
        i = env.deciding_robot()
        if action != 0:
            assert action in table.table[env.abstract_key()][i + 1]
            moves.append(action)
        return advance(action)

    env.advance = checked
    for ep in range(5):
        run_episode(env, learners, seed=seed + ep)
    assert len(moves) >= 5 * 2 * paper_domain.visits  # every move of every episode went through the check


def _episode_through_step(env, learners, seed, learn=True):
    """run_episode as the PettingZoo API has it: observations, masks, rewards and infos from
    step()'s dictionaries (what run_episode computed before it read the simulator directly)."""
    obs, infos = env.reset(seed=seed)
    total, steps = 0.0, 0
    while env.agents:
        actions = {}
        for i, a in enumerate(env.possible_agents):
            if infos[a]["deciding"]:
                allowed = np.flatnonzero(obs[a]["action_mask"])
                actions[a] = learners[i].decide(tuple(obs[a]["observation"]), allowed, explore=learn, now=env.time)
            else:
                actions[a] = 0
        obs, rewards, _, _, infos = env.step(actions)
        steps += 1
        for i, a in enumerate(env.possible_agents):
            for t, r in infos[a]["earned"]:
                learners[i].collect(r, t)
            total += rewards[a]
    for lr in learners:
        lr.end_episode(learn)
    return total, steps, env.time, dict(env.visits), list(env.battery), env.failure


@pytest.mark.parametrize("masked", [False, True])
def test_run_episode_is_the_parallel_api_loop(paper_domain, paper_mask_json, masked):
    """The learning loop reads the simulator directly; it must learn exactly what the same
    learners learn through step()'s dictionaries: same rewards, times, outcomes and Q-tables."""
    mask = paper_mask_json if masked else None
    fast_env, api_env = make_env(paper_domain, mask=mask), make_env(paper_domain, mask=mask)
    fast = [QLearner(fast_env.n_actions, QConfig(), np.random.default_rng(i)) for i in range(2)]
    api = [QLearner(api_env.n_actions, QConfig(), np.random.default_rng(i)) for i in range(2)]
    for ep in range(40):
        learn = ep % 4 != 3
        row = run_episode(fast_env, fast, seed=ep, learn=learn)
        total, steps, time, visits, battery, failure = _episode_through_step(api_env, api, ep, learn)
        assert (row["return"], row["steps"], row["sim_time"]) == (total, steps, time)
        assert (dict(fast_env.visits), list(fast_env.battery), fast_env.failure) == (visits, battery, failure)
    for f, a in zip(fast, api):
        assert f.q.keys() == a.q.keys() and all(np.array_equal(f.q[k], a.q[k]) for k in f.q)
        assert f.epsilon == a.epsilon


def _tiny(conditions=("unconstrained", "constrained")):
    return ExperimentConfig(conditions=conditions, seeds=2, q=QConfig(episodes=6), evaluation_episodes=4)


def test_same_seed_same_csv(paper_mask_json, tmp_path):
    a, ea = run_experiment(PAPER_DOMAIN, _tiny(), paper_mask_json, workers=1)
    b, eb = run_experiment(PAPER_DOMAIN, _tiny(), paper_mask_json, workers=2)
    pa, pb = save_results(a, tmp_path / "a.csv", {}), save_results(b, tmp_path / "b.csv", {})
    assert pa.read_text() == pb.read_text()
    pd.testing.assert_frame_equal(ea, eb)
    assert len(a) == 2 * 2 * 6 and set(a.condition) == {"unconstrained", "constrained"}
    assert (tmp_path / "a.config.json").exists()


def test_constrained_learners_keep_c2(paper_mask_json, paper_domain):
    learning, _ = run_experiment(PAPER_DOMAIN, _tiny(("constrained",)), paper_mask_json, workers=1)
    # battery: the mask bounds every run by the AMDP's worst case, which the simulator never exceeds
    assert learning.c2_ok.all()
    assert (learning.battery_min >= paper_domain.constraints.c2_battery).all()


def test_claims_and_gap_tables(paper_mask_json, paper_domain, paper_stage2):
    learning, evaluation = run_experiment(PAPER_DOMAIN, _tiny(), paper_mask_json, workers=1)
    c = claims(learning, paper_domain, run=2)
    assert list(c.condition) == ["unconstrained", "constrained"]
    gap = abstraction_gap(evaluation, paper_domain, paper_stage2.mask.worst.as_dict())
    row = gap[(gap.condition == "constrained") & (gap.quantity == "P(finished)")].iloc[0]
    assert row.guarantee == pytest.approx(paper_stage2.mask.worst.finished)
    assert 0 <= row.ci_low <= row.estimate <= row.ci_high <= 1


def test_cli_learn_bad_condition(tmp_path):
    r = run_cli("learn", "data/nuclear_plant.yaml", "--conditions", "safe", "--quiet", "-o", str(tmp_path / "r.csv"))
    assert r.returncode == 1
    assert r.stderr.strip() == (
        "error: conditions: unknown condition (got 'safe'; use unconstrained, constrained, random_constrained,"
        " random_unconstrained, plan, hand_rule_constrained, hand_rule_unconstrained)"
    )
    assert not (tmp_path / "r.csv").exists()


def test_results_gain_greedy_and_choice_columns(paper_mask_json):
    learning, _ = run_experiment(PAPER_DOMAIN, _tiny(), paper_mask_json, workers=1)
    for col in (
        "greedy_finished",
        "greedy_finished_c2",
        "greedy_return",
        "choice_share",
        "choice_share_robot_1",
        "robots_out",
    ):
        assert col in learning
    rolled = learning.greedy_finished.notna()
    assert sorted(set(learning.episode[rolled])) == [0, 5]  # episode 0, every 5th, and the last of 6
    g = learning[rolled]
    assert g.greedy_finished.between(0, 1).all() and (g.greedy_finished_c2 <= g.greedy_finished).all()
    by = learning.groupby("condition").choice_share.mean()
    assert by["unconstrained"] == 1.0  # every physical move is allowed: always a choice from any room
    assert 0.3 <= by["constrained"] < 1.0


def test_greedy_rollouts_of_an_episode_do_not_depend_on_how_often_they_run(paper_mask_json):
    from assured_marl.learning.configs import rolled_out, rolled_out_episodes

    every = [ExperimentConfig(**{**_tiny().__dict__, "greedy_every": k}) for k in (1, 5)]
    dense, _ = run_experiment(PAPER_DOMAIN, every[0], paper_mask_json, workers=1)
    sparse, _ = run_experiment(PAPER_DOMAIN, every[1], paper_mask_json, workers=1)
    greedy = [c for c in dense if c.startswith("greedy_")]
    own = [c for c in dense if c not in greedy]
    pd.testing.assert_frame_equal(dense[own], sparse[own])  # learning never depends on the rollouts
    rolled = sparse.episode.map(lambda e: rolled_out(e, 6, 5))
    pd.testing.assert_frame_equal(dense.loc[rolled, greedy], sparse.loc[rolled, greedy], check_dtype=False)
    assert sparse.loc[~rolled, greedy].isna().all().all() and dense[greedy].notna().all().all()
    assert [rolled_out_episodes(n, 5) for n in (1, 5, 6, 200)] == [1, 2, 2, 41]
    assert ExperimentConfig(greedy_every=np.int64(3)).greedy_every == 3  # a NumPy integer is a whole number
    for bad in (0, True, 2.0):
        with pytest.raises(ValueError, match=f"greedy_every: must be a whole number >= 1 .got {bad}"):
            ExperimentConfig(greedy_every=bad)


def test_the_tables_hold_only_what_the_learners_learned_from(paper_mask_json):
    # learning never depends on the rollouts or the evaluation, and they add no observation to
    # the tables (coverage counts the tables' observations as met)
    base = dict(conditions=("unconstrained", "constrained"), seeds=2, q=QConfig(episodes=6))
    *_, watched = run_experiment(
        PAPER_DOMAIN,
        ExperimentConfig(**base, evaluation_episodes=20, greedy_rollouts=3, greedy_every=1),
        paper_mask_json,
        workers=1,
        keep_tables=True,
    )
    *_, alone = run_experiment(
        PAPER_DOMAIN,
        ExperimentConfig(**base, evaluation_episodes=0, greedy_rollouts=0, shield=False),
        paper_mask_json,
        workers=1,
        keep_tables=True,
    )
    assert watched.keys() == alone.keys()
    for run in watched:
        for mine, other in zip(watched[run], alone[run]):
            assert mine.keys() == other.keys()
            assert all(np.array_equal(mine[o], other[o]) for o in mine)


def test_the_default_mask_leaves_every_robot_a_choice(paper_mask_json, paper_domain):
    from assured_marl.learning.analysis import mask_freedom_in_simulator

    f = mask_freedom_in_simulator(paper_domain, paper_mask_json, episodes=60, seed=1)
    assert (f["choice share"] >= 0.3).all()  # the stage-3 goal: a real choice at 30 % of each robot's decisions
    assert (f["room orders"] > 10).all()


def test_claims_by_hand():
    from assured_marl.learning.analysis import claims, first_consistent_episode

    assert first_consistent_episode(np.array([0.9, 0.7, 0.8, 0.8, 0.9]), 0.8, run=3) == 2
    assert first_consistent_episode(np.array([0.9, 0.7]), 0.8, run=3) is None
    # rolled out at episodes 0, 5, 10, 15 only: the run counts rolled-out episodes
    sparse = pd.Series([0.9, 0.7, 0.8, 0.9], index=[0, 5, 10, 15])
    assert first_consistent_episode(sparse, 0.8, run=2) == 10  # 10 and 15; the runs from 0 and 5 hold 5's 0.7
    assert first_consistent_episode(sparse.reindex(range(16)), 0.8, run=2) == 10  # NaN rows are no rollout
    assert first_consistent_episode(sparse, 0.8, run=3) is None
    rows = []
    for seed in range(2):
        for ep in range(4):
            rows.append(
                {
                    "condition": "constrained",
                    "seed": seed,
                    "episode": ep,
                    "c2_ok": True,
                    "c3_ok": True,
                    "c1_ok": True,
                    "joint_risk": 0.1 + 0.1 * seed,
                    "greedy_finished": 1.0,
                    "greedy_return": ep + seed,
                    "choice_share": 0.5,
                }
            )
    c = claims(pd.DataFrame(rows), example("q_two_routes"), run=2, window=2).iloc[0]
    assert c["(a/b) mean joint risk"] == pytest.approx(0.15)  # seeds' means 0.1 and 0.2
    assert c["(d) gain"] == pytest.approx(2.0)  # (2.5 - 0.5) for each seed
    assert c["(d) gain, 95% low"] == pytest.approx(2.0)  # no spread between seeds


@pytest.mark.parametrize(
    "baselines, title", [((), "95 % bands over seeds"), (("random_unconstrained",), "bands: baselines")]
)
def test_the_learning_figure_says_what_its_bands_are(baselines, title):
    import matplotlib

    matplotlib.use("Agg")
    from assured_marl import plots

    d = example("q_two_routes")
    cfg = ExperimentConfig(
        conditions=("unconstrained", *baselines),
        seeds=2,
        q=QConfig(episodes=3),
        evaluation_episodes=0,
        greedy_rollouts=1,
    )
    learning, _ = run_experiment(d, cfg, None, workers=1)
    axes = plots.figure_learning(learning, d)
    fig = axes[0].figure
    assert title in fig._suptitle.get_text()
    bands = [p for ax in axes for p in ax.patches]  # axhspan: one per baseline and panel
    assert len(bands) == (4 * len(baselines))
    plots.plt.close(fig)


def test_triangles_mark_only_what_they_distinguish():
    import matplotlib

    matplotlib.use("Agg")
    from assured_marl import plots

    rows = []
    for cond in ("unconstrained", "constrained"):
        for seed in range(2):
            for ep in range(11):
                row = {"condition": cond, "seed": seed, "episode": ep, "joint_risk": 0.1}
                if ep % 5 == 0:  # rolled out at 0, 5 and 10
                    met = cond == "constrained" or ep == 10
                    row.update(greedy_joint_risk=0.1, greedy_meets_c1_c3=met)
                rows.append(row)
    axes = plots.figure_4_risk(pd.DataFrame(rows), example("q_two_routes"))
    greedy = axes[1]
    marks = [ln for ln in greedy.lines if ln.get_marker() == "^"]
    assert [list(ln.get_xdata()) for ln in marks] == [[10]]  # unconstrained, met at its last rollout only
    assert [t.get_text() for t in greedy.texts] == ["constrained: meets C1-C3 at every rolled-out episode"]
    assert [list(ln.get_xdata()) for ln in greedy.lines if ln.get_label() == "constrained"] == [[0, 5, 10]]
    plots.plt.close(axes[0].figure)


def test_cli_learn_records_the_failure_credit_it_was_given(tmp_path):
    """``learn --failure-credit robot`` learns with it and says so in the run's config.json."""
    out = tmp_path / "r.csv"
    r = run_cli(
        "learn", "data/examples/two_robots_three_rooms.yaml", "--conditions", "unconstrained",
        "--episodes", 2, "--seeds", 1, "--quiet", "--failure-credit", "robot", "-o", out,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert json.loads(out.with_suffix(".config.json").read_text())["reward"]["failure_credit"] == "robot"
    bad = run_cli(
        "learn", "data/examples/two_robots_three_rooms.yaml", "--failure-credit", "robots", "-o", tmp_path / "b.csv"
    )
    assert bad.returncode == 2 and "--failure-credit: invalid choice: 'robots'" in bad.stderr
