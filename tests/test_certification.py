"""Learned policies certified by Storm on the AMDP: values worked out by hand, constrained
learners always certified, a bad table caught."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from assured_marl.abstraction.model import build_amdp
from assured_marl.learning.baselines import BASELINES
from assured_marl.learning.certification import (
    certify_mask,
    certify_tables,
    greedy_mask,
    observations,
)
from assured_marl.learning.env import make_env
from assured_marl.learning.experiments import ExperimentConfig, run_experiment
from assured_marl.learning.q_learning import QConfig
from assured_marl.output_set import certificates_path, policies_folder
from assured_marl.paths import DATA, PAPER_DOMAIN, ROOT

from .conftest import TINY_LEARN, example, run_cli, trained_on_two_routes


def test_a_learned_policy_certified_by_hand():
    d, _, learner = trained_on_two_routes()
    a = build_amdp(d)
    mask = greedy_mask(a, [learner.q])
    # Q prefers A both ways (test_learning works the values out): 0 -> 1 -> 0 by A, energy 1 + 1
    assert [(r["state"]["r1"], r["allowed"]) for r in mask["states"]] == [(0, ["visit0_1A_1"]), (1, ["visit1_0A_1"])]
    cert = certify_mask(a, mask)
    assert (
        cert["P(finished)"] == pytest.approx(1.0)
        and cert["risk"] == 0.0
        and cert["battery_robot_1"] == pytest.approx(2.0)
    )
    assert cert["certified"]


def test_a_bad_table_is_caught():
    # two_hallways: a table that prefers hallway A both ways settles on A/A, risk 0.2 > 0.15
    d = example("two_hallways")
    a = build_amdp(d)
    env = make_env(d)
    k = {m.stem: i + 1 for i, m in enumerate(env.moves)}
    q = {}
    for obs in observations(d, {"r1": 0, "v0": 0, "v1": 0, "e1": 0}, 0):
        q[obs] = np.zeros(env.n_actions)
        q[obs][k["0_1A"]] = 1.0
    for e in (1, 2):
        for obs in observations(d, {"r1": 1, "v0": 0, "v1": 1, "e1": e}, 0):
            q[obs] = np.zeros(env.n_actions)
            q[obs][k["1_0A"]] = 1.0
    cert = certify_mask(a, greedy_mask(a, [q]))
    assert cert["risk"] == pytest.approx(0.2) and cert["P(finished)"] == pytest.approx(0.8)
    assert not cert["C3"] and cert["C1"] and not cert["certified"]


def test_constrained_learned_policies_are_certified(paper_amdp, paper_mask_json):
    cfg = ExperimentConfig(
        conditions=("constrained",), seeds=2, q=QConfig(episodes=5), evaluation_episodes=4, greedy_rollouts=1
    )
    learning, evaluation, tables = run_experiment(PAPER_DOMAIN, cfg, paper_mask_json, workers=1, keep_tables=True)
    certs = certify_tables(paper_amdp, tables, paper_mask_json, evaluation)
    assert len(certs) == 2 and certs.certified.all()  # inside a verified mask, whatever was learned
    assert (certs["P(finished)"] >= 0.8).all() and (certs["risk"] <= 0.2 + 1e-9).all()
    assert {"simulated P(finished) 95% low", "simulated P(finished) 95% high"} <= set(certs.columns)


def test_certifying_tables_equals_certifying_each_policy_file(paper_amdp, paper_mask_json):
    """certify_tables walks every policy with shared state views and reads its choices without
    JSON; each of its rows (constrained, unconstrained, shielded) equals what certifying that
    policy's own mask file gives, and its coverage the file walk's."""
    from assured_marl.learning.shield import coverage_share

    cfg = ExperimentConfig(
        conditions=("constrained", "unconstrained"),
        seeds=1,
        q=QConfig(episodes=8),
        evaluation_episodes=0,
        greedy_rollouts=0,
    )
    _, _, tables = run_experiment(PAPER_DOMAIN, cfg, paper_mask_json, workers=1, keep_tables=True)
    rows = certify_tables(paper_amdp, tables, paper_mask_json, workers=1).set_index(["condition", "seed"])
    assert len(rows) == 3
    for (condition, seed), row in rows.iterrows():
        q = tables[("unconstrained" if condition == "shielded" else condition, seed)]
        counts = {}
        data = greedy_mask(
            paper_amdp,
            q,
            None if condition == "unconstrained" else paper_mask_json,
            shield=condition == "shielded",
            coverage=counts,
        )
        want = {"states": len(data["states"]), **coverage_share(counts), **certify_mask(paper_amdp, data)}
        assert {k: row[k] for k in want} == want, (condition, seed)


def test_cli_learn_with_baselines_then_certify(tmp_path):
    """One ``learn`` run (learners and every baseline) on the paper's plant, its outputs read,
    then ``certify`` and ``verify --mask`` on its policies: the real entry points, tiny budgets."""
    out = tmp_path / "results.csv"
    r = run_cli(
        "learn",
        DATA / "nuclear_plant.yaml",
        *TINY_LEARN,
        "--evaluate",
        4,
        "--greedy-rollouts",
        1,
        "--baselines",
        "-o",
        out,
    )
    assert r.returncode == 0, r.stderr
    df = pd.read_csv(out)
    assert len(df) == 7 * 2 * 3  # two learner conditions and five baselines, 2 seeds x 3 episodes
    assert set(df.condition) == {"constrained", "unconstrained", *BASELINES}
    ev = pd.read_csv(out.with_name("results_evaluation.csv"))
    assert "shielded" in set(ev.condition)
    # the baselines inside the mask keep C2, as the mask guarantees
    assert not df[df.condition.str.endswith("_constrained")].c2_ok.eq(False).any()
    expected = {
        "condition",
        "seed",
        "episode",
        "battery_robot_1",
        "battery_robot_2",
        "battery_min",
        "joint_risk",
        "exposure_robot_1",
        "visits_room_4",
        "c1_ok",
        "c2_ok",
        "c3_ok",
        "failure",
        "decisions",
        "sim_time",
        "idleness_mean",
        "idleness_max",
        "mission_time",
        "avg_idleness",
        "worst_idleness",
        "queue_seconds",
    }
    assert expected <= set(df.columns)
    files = sorted(p.name for p in policies_folder(out).glob("*_seed*.json"))
    assert files == [
        "constrained_seed0.json",
        "constrained_seed1.json",
        "shielded_seed0.json",
        "shielded_seed1.json",
        "unconstrained_seed0.json",
        "unconstrained_seed1.json",
    ]
    r = subprocess.run(
        [sys.executable, "-m", "assured_marl.cli", "certify", str(DATA / "nuclear_plant.yaml"), str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr
    table = pd.read_csv(certificates_path(out))
    assert len(table) == 6 and table[table.condition.isin(["constrained", "shielded"])].certified.all()
    # verify --mask takes the same files unchanged
    r = run_cli(
        "verify", str(DATA / "nuclear_plant.yaml"), "--mask", str(policies_folder(out) / "constrained_seed0.json")
    )
    assert r.returncode == 0, r.stderr


def test_certify_without_policies_is_one_line(tmp_path):
    r = run_cli("certify", str(DATA / "nuclear_plant.yaml"), str(tmp_path / "none.csv"))
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "no learned policies" in r.stderr


def test_the_mask_not_the_domain_size_says_whether_joint_policies_are_saved(tmp_path):
    # a compositional mask of a plant small enough for the joint model: its learners are per
    # robot, so no joint greedy policy is written (the mask's form decides, not the size)
    plant = DATA / "examples" / "two_robots_three_rooms.yaml"
    r = run_cli("synthesise", plant, "--compositional", "-o", tmp_path / "comp")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "comp_run.csv"
    r = run_cli("learn", plant, "--mask", tmp_path / "comp" / "mask.json", "--conditions", "constrained", *TINY_LEARN, "-o", out)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in policies_folder(out).iterdir()) == [".assured-marl.json", "run.json"]
    assert "learned policies" not in r.stdout
    # with no mask, --max-states decides: below the plant's size, no joint model is built
    out = tmp_path / "small.csv"
    r = run_cli("learn", plant, "--conditions", "unconstrained", "--max-states", 2, *TINY_LEARN, "-o", out)
    assert r.returncode == 0, r.stderr
    assert (policies_folder(out) / "run.json").exists() and not list(policies_folder(out).glob("*_seed*.json"))
    r = run_cli("learn", plant, "--conditions", "unconstrained", *TINY_LEARN, "-o", tmp_path / "big.csv")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in policies_folder(tmp_path / "big.csv").glob("*_seed*.json")) == [
        "unconstrained_seed0.json",
        "unconstrained_seed1.json",
    ]


def test_learners_inside_per_robot_masks_are_not_certified_on_the_joint_walk():
    """A compositional mask is refused in one line: the walk is over the joint AMDP's states, and
    a learner inside per-robot masks observes its own work order, which the walk does not model."""
    from assured_marl.learning.certification import greedy_mask

    d = example("two_robots_three_rooms")
    amdp = build_amdp(d)
    mask = {"domain": d.name, "mode": "composition", "robots": []}
    for call in (lambda: greedy_mask(amdp, [{}, {}], mask), lambda: certify_tables(amdp, {}, mask)):
        with pytest.raises(
            ValueError, match=r"^mask: certifying learned tables needs a joint mask; .*\(got mode 'composition'\)$"
        ):
            call()


def test_adapting_from_a_compositional_mask_is_refused():
    from assured_marl.learning.calibration import CalibrationConfig

    d = example("two_robots_three_rooms")
    mask = {"domain": d.name, "mode": "composition", "robots": []}
    cfg = ExperimentConfig(conditions=("constrained",), q=QConfig(episodes=1), seeds=1, adapt=CalibrationConfig())
    with pytest.raises(ValueError, match=r"^adapt: adapting swaps in a joint robust mask"):
        run_experiment(d, cfg, mask)
