"""The conformance monitor: a drifted simulator is flagged quickly, a conforming one is not."""

from __future__ import annotations

import dataclasses
import math

import pandas as pd
import pytest
from assured_marl.domain_loader import load_domain
from assured_marl.learning.calibration import CalibrationConfig, calibrate, write_calibration
from assured_marl.learning.conformance import ConformanceMonitor, _log_tail
from assured_marl.learning.experiments import ExperimentConfig, run_experiment
from assured_marl.learning.q_learning import QConfig

from tests.conftest import EXAMPLES, run_cli

DRIFT = EXAMPLES / "drift_corridor.yaml"


@pytest.fixture(scope="module")
def calibrated():
    d = load_domain(DRIFT)
    return d, calibrate(d, CalibrationConfig(episodes=3000, seed=5))


def _learn(d, cal, episodes, seeds=3):
    cfg = ExperimentConfig(
        conditions=("unconstrained",),
        seeds=seeds,
        q=QConfig(episodes=episodes),
        evaluation_episodes=0,
        greedy_rollouts=0,
        calibration=cal,
    )
    return run_experiment(d, cfg, workers=1)[0]


def test_binomial_tail_by_hand():
    # 4 trials of mean 1 in all (p = 1/4): P(X >= 4) = (1/4)^4, P(X <= 0) = (3/4)^4 for mean 2... by hand
    assert _log_tail(4, 1.0, 4) == pytest.approx(4 * math.log(0.25))
    assert _log_tail(0, 2.0, 4) == pytest.approx(4 * math.log(0.5))
    assert _log_tail(2, 2.0, 4) == 0.0 and _log_tail(0, 0.0, 0) == 0.0


def test_three_times_the_fault_rate_is_flagged_within_50_episodes(calibrated):
    d, cal = calibrated
    drifted = d.with_(simulator=dataclasses.replace(d.simulator, fault_factor=3.0))
    rows = _learn(drifted, cal, 50)
    for _seed, g in rows.groupby("seed"):
        assert not g.conforms.iloc[-1], "a 3x fault rate went unflagged for 50 episodes"
        first = int(g.episode[~g.conforms].min())
        assert (g.conforms[g.episode < first]).all() and not g.conforms[g.episode >= first].any()


def test_the_calibrated_world_conforms(calibrated):
    d, cal = calibrated
    rows = _learn(d, cal, 150)
    assert rows.conforms.all()


def test_monitor_counts_fewer_failures_than_the_intervals_allow(calibrated):
    """A world with no faults at all leaves the intervals from below."""
    d, cal = calibrated
    calm = d.with_(simulator=dataclasses.replace(d.simulator, fault_factor=0.0))
    rows = _learn(calm, cal, 100, seeds=1)
    assert not rows.conforms.iloc[-1]
    m = ConformanceMonitor(cal)
    assert m.alpha == 0.05 and m.left_at is None


def test_learn_says_in_one_line_when_the_simulator_leaves_the_intervals(calibrated, tmp_path):
    d, cal = calibrated
    write_calibration(tmp_path / "cal.json", cal)
    drifted = tmp_path / "drifted.yaml"
    drifted.write_text(DRIFT.read_text() + "simulator: {fault_factor: 3.0}\n")
    out = tmp_path / "results.csv"
    args = ("learn", drifted, "--conditions", "unconstrained", "--episodes", 50, "--seeds", 2, "--quiet")
    r = run_cli(*args, "--evaluate", 0, "--greedy-rollouts", 0, "--monitor", tmp_path / "cal.json", "-o", out)
    assert r.returncode == 0, r.stderr
    lines = [x for x in r.stdout.splitlines() if x.startswith("conformance:")]
    assert len(lines) == 1 and "left the intervals" in lines[0] and "in 2 of 2 runs" in lines[0], r.stdout
    assert "conforms" in pd.read_csv(out).columns
