"""Adapting to drift: a constrained run whose world leaves its calibration recalibrates,
re-synthesises a robust mask with Storm, and goes on learning inside it.

The world is drift_corridor at C1 = 0.2: its robust mask is the 8-move round trip (see the
file), whose nominal P(finished) is 0.95 ** 8 = 0.663; at 3x the fault rate it is
0.85 ** 8 = 0.272, which C1 = 0.2 still allows, so a robust mask for the drifted world exists
and its robust lower bound must lie between C1 and that true value."""

from __future__ import annotations

import copy
import dataclasses

import pytest
import yaml
from assured_marl.learning.adaptation import adapt
from assured_marl.learning.calibration import CalibrationConfig, calibrate, check_calibration, write_calibration
from assured_marl.learning.experiments import ExperimentConfig, run_experiment
from assured_marl.learning.q_learning import QConfig
from assured_marl.synthesis.robust import robust_stage2

from .conftest import EXAMPLES, domain_from, run_cli

RAW = yaml.safe_load((EXAMPLES / "drift_corridor.yaml").read_text())
ADAPT = CalibrationConfig(episodes=1500, seed=11)


def _corridor(c1: float):
    raw = copy.deepcopy(RAW)
    raw["constraints"]["c1_finished"] = c1
    return domain_from(raw)


@pytest.fixture(scope="module")
def nominal():
    """The calibrated corridor at C1 = 0.2, its calibration and its robust mask."""
    d = _corridor(0.2)
    cal = calibrate(d, CalibrationConfig(episodes=2000, seed=5))
    rs = robust_stage2(d, check_calibration(cal, d, "cal"), with_nominal=False)
    assert rs.feasible
    return d, cal, rs.files()["mask.json"]


def _adapting(cal, seeds: int, evaluation_episodes: int = 0) -> ExperimentConfig:
    """80 constrained learning episodes per seed, monitored against ``cal``, adapting."""
    return ExperimentConfig(
        conditions=("constrained",),
        seeds=seeds,
        q=QConfig(episodes=80),
        evaluation_episodes=evaluation_episodes,
        greedy_rollouts=0,
        calibration=cal,
        adapt=ADAPT,
    )


def _drifted(d, factor=3.0):
    return d.with_(simulator=dataclasses.replace(d.simulator, fault_factor=factor))


def test_a_drifted_run_adapts_and_then_conforms_to_its_new_intervals(nominal):
    d, cal, mask = nominal
    rows = run_experiment(_drifted(d), _adapting(cal, seeds=3), mask, workers=1)[0]
    for _seed, g in rows.groupby("seed"):
        assert len(g) == 80, "learning went on after the adaptation"
        flagged = int(g.episode[~g.conforms].min())
        assert flagged < 50
        assert (g.adaptations[g.episode < flagged] == 0).all() and (g.adaptations[g.episode >= flagged] == 1).all()
        assert not g.stopped.any()
        assert g.conforms[g.episode > flagged].all(), "the drifted world left the intervals it was recalibrated in"


def test_the_adapted_mask_is_robust_for_the_drifted_world_and_no_more(nominal):
    d, _, _ = nominal
    a = adapt(_drifted(d), ADAPT)
    g = a.guarantee
    assert g["meets"] == {"C1": True, "C3": True, "C2_1": True}
    assert 0.2 <= g["finished"] <= 0.85**8  # a lower bound on the drifted world's true value
    assert g["energy_per_run"] == [8.0]
    assert "C1-C3 met" in a.line(10)


def test_with_no_robust_mask_for_the_drifted_world_learning_stops(nominal):
    """At C1 = 0.3 the drifted world's best is 0.272: no mask meets C1, and the run stops."""
    d, cal, _ = nominal
    d3 = _corridor(0.3)
    rs = robust_stage2(d3, check_calibration(cal, d3, "cal"), with_nominal=False)
    cfg = _adapting(cal, seeds=2, evaluation_episodes=10)
    rows, evaluation = run_experiment(_drifted(d3), cfg, rs.files()["mask.json"], workers=1)
    for _seed, g in rows.groupby("seed"):
        assert len(g) == int(g.episode[~g.conforms].min()) + 1  # the flagged episode is the last
        assert g.stopped.iloc[-1] and not g.stopped.iloc[:-1].any() and (g.adaptations == 0).all()
    assert len(evaluation) == 0  # a stopped run is not evaluated as "constrained"
    assert "no robust mask meets C1" in adapt(_drifted(d3), ADAPT).line()


def test_learn_adapt_writes_the_adapted_mask_and_says_so(nominal, tmp_path):
    d, cal, mask = nominal
    write_calibration(tmp_path / "cal.json", cal)
    raw = copy.deepcopy(RAW)
    raw["constraints"]["c1_finished"] = 0.2
    raw.setdefault("simulator", {})["fault_factor"] = 3.0
    world = tmp_path / "drifted.yaml"
    world.write_text(yaml.safe_dump(raw))
    out = tmp_path / "results.csv"
    args = ("learn", world, "--conditions", "constrained", "--episodes", 60, "--seeds", 2, "--quiet", "--workers", 1)
    r = run_cli(*args, "--evaluate", 0, "--monitor", tmp_path / "cal.json", "--adapt", "-o", out)
    assert r.returncode == 0, r.stderr
    line = [x for x in r.stdout.splitlines() if x.startswith("adapted:")]
    assert len(line) == 1 and "C1-C3 met" in line[0] and "(2 of 2 constrained runs adapted 1 time)" in line[0]
    folder = tmp_path / "results.policies"
    v = run_cli("verify", world, "--mask", folder / "adapted_1_mask.json", "--robust", folder / "adapted_1_cal.json")
    assert v.returncode == 0, v.stdout + v.stderr
    # the policies folder is one unit with the results: certify reads it whole
    c = run_cli("certify", world, out)
    assert c.returncode == 0, c.stdout + c.stderr


def test_adapt_needs_a_monitor(tmp_path):
    r = run_cli("learn", EXAMPLES / "drift_corridor.yaml", "--adapt", "--quiet", "-o", tmp_path / "r.csv")
    assert r.returncode != 0 and "--adapt" in r.stderr and "--monitor" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_a_run_that_has_adapted_as_often_as_allowed_stops(nominal):
    from assured_marl.learning.adaptation import MAX_ADAPTATIONS, adapt_run
    from assured_marl.learning.calibration import RecordingEnv

    d, _, _ = nominal
    env = RecordingEnv(_drifted(d))
    assert adapt_run(env, ADAPT, MAX_ADAPTATIONS) == (None, MAX_ADAPTATIONS)
