"""Calibration, the interval MDP and robust checks, against values worked out by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest
import stormpy
from assured_marl.abstraction.intervals import build_interval_model, pessimistic_domain, to_interval_prism
from assured_marl.abstraction.model import build_amdp
from assured_marl.domain_loader import load_domain
from assured_marl.learning.calibration import (
    CalibrationConfig,
    calibrate,
    clopper_pearson,
    read_calibration,
    write_calibration,
)
from assured_marl.synthesis.masks import derive_mask
from assured_marl.synthesis.pipeline import plan_choices, run_stage2
from assured_marl.synthesis.robust import (
    best_robust,
    robust_models,
    robust_policy_values,
    robust_stage2,
    robust_worst_case,
    transfer,
)
from assured_marl.synthesis.verification import worst_case

from tests.conftest import EXAMPLES, run_cli

EXAMPLE = EXAMPLES / "interval_reactor.yaml"
EXAMPLE_CAL = EXAMPLES / "interval_reactor.cal.json"
SMALL = ["one_robot_two_rooms", "reactor_corridor", "two_hallways", "junction", "two_robots_three_rooms"]


@pytest.fixture(scope="module")
def example():
    d = load_domain(EXAMPLE)
    return d, read_calibration(EXAMPLE_CAL, d)


def test_hand_solved_interval_example(example):
    """interval_reactor.yaml's comments: robust P 0.98 x 0.83, risk 0.995 x 0.12, energy 1.995."""
    d, cal = example
    rm = robust_models(d, cal)
    everything = np.ones(rm.point.model.nr_choices, dtype=bool)
    v = robust_worst_case(rm, everything)
    assert v.finished == pytest.approx(0.98 * 0.83, abs=1e-9)
    assert v.risk == pytest.approx(0.995 * 0.12, abs=1e-9)
    assert v.energy == pytest.approx(1 + 0.995, abs=1e-9)
    assert v.energy_per_run == [pytest.approx(2.0)]
    best = rm.check('Pmax=? [F "finished"]', rm.interval.model, stormpy.UncertaintyResolutionMode.COOPERATIVE)
    assert best == pytest.approx(0.995 * (1 - 0.05475), abs=1e-9)
    # the pessimistic point model: the worst case for P(finished), not for risk
    point = worst_case(rm.point, everything)
    assert point.finished == pytest.approx(0.8134, abs=1e-9)
    assert point.risk == pytest.approx(0.98 * 0.12, abs=1e-9)
    nominal = worst_case(build_amdp(d), everything)
    assert (nominal.finished, nominal.risk) == (pytest.approx(0.99 * 0.89), pytest.approx(0.099))
    assert best_robust(rm) == {"finished_max": pytest.approx(0.8134), "risk_min": pytest.approx(0.1194)}


def test_interval_text_names_its_features_and_intervals(example):
    d, cal = example
    text = to_interval_prism(d, cal)
    assert "Storm features needed" in text
    assert "[1/200,1/50]:(failed'=true) + [49/50,199/200]:(r1'=1)" in text  # 0 -> 1: [0.005, 0.02]
    assert "[219/4000,17/100]:(failed'=true)" in text  # leaving: [0.05475, 0.17]
    im = build_interval_model(d, cal)
    assert type(im.model).__name__ == "_SparseMdp_Interval" and im.model.nr_states == 5


def test_robust_synthesis_of_the_example_and_its_infeasible_bound(example):
    d, cal = example
    res = robust_stage2(d, cal)
    assert res.feasible and res.rounds == 1
    assert res.policy.risk == pytest.approx(0.1194) and res.nominal.synthesis.verified.risk == pytest.approx(0.099)
    assert res.report()["price_of_robustness"]["price_energy"] == pytest.approx(0.0, abs=1e-9)
    tight = robust_stage2(d.with_constraints(c3=0.119), cal)
    assert not tight.feasible and tight.failing == ["C3"]
    assert tight.report()["infeasibility"]["best_robust"]["risk_min"] == pytest.approx(0.1194)


def test_cli_robust_infeasible_names_the_bound(tmp_path):
    r = run_cli("synthesise", str(EXAMPLE), "--robust", str(EXAMPLE_CAL), "--c3", "0.119", "-o", str(tmp_path / "s"))
    assert r.returncode == 2, r.stderr
    assert "C3 cannot be met" in r.stdout and "best robust risk 0.1194" in r.stdout
    r = run_cli("synthesise", str(EXAMPLE), "--robust", str(EXAMPLE_CAL), "-o", str(tmp_path / "ok"))
    assert r.returncode == 0, r.stderr
    mask = json.loads((tmp_path / "ok" / "mask.json").read_text())
    assert mask["guarantee"]["finished"] == pytest.approx(0.8134) and mask["guarantee"]["robust"]["confidence"] == 0.99
    r = run_cli("verify", str(EXAMPLE), "--mask", str(tmp_path / "ok" / "mask.json"), "--robust", str(EXAMPLE_CAL))
    assert r.returncode == 0 and "finished: 0.8134" in r.stdout, r.stdout


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c.update(domain="nuclear_plant"), 'domain: calibrated for "nuclear_plant"'),
        (lambda c: c["moves"][0].update(fault_interval=[0.3, 0.1]), "moves[0].fault_interval"),
        (lambda c: c["passes"][0].update(risk_upper=-1), "passes[0].risk_upper"),
        (lambda c: c.update(format="x"), "format: expected"),
        (lambda c: c["moves"].pop(), "moves: do not match"),
    ],
)
def test_bad_calibration_files_are_one_line_errors(tmp_path, edit, message):
    cal = json.loads(EXAMPLE_CAL.read_text())
    edit(cal)
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(cal))
    r = run_cli("abstract", str(EXAMPLE), "--intervals", str(p), "-o", str(tmp_path / "m.prism"))
    assert r.returncode == 1 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert str(p) in r.stderr and not (tmp_path / "m.prism").exists()


def test_clopper_pearson_by_hand():
    # k = 0 of n: the upper end solves (1 - p)^n = alpha / 2
    lo, hi = clopper_pearson(0, 100, 0.05)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 100))
    lo, hi = clopper_pearson(100, 100, 0.05)
    assert hi == 1.0 and lo == pytest.approx(0.025 ** (1 / 100))


def test_calibration_is_seeded_and_counts_what_the_simulator_drew():
    d = load_domain(EXAMPLES / "reactor_corridor.yaml")
    a = calibrate(d, CalibrationConfig(episodes=50, seed=3))
    assert a == calibrate(d, CalibrationConfig(episodes=50, seed=3))
    assert a != calibrate(d, CalibrationConfig(episodes=50, seed=4))
    # no faults in this domain, one pass per episode unless the episode failed before it
    assert all(m["faults"] == 0 for m in a["moves"]) and a["passes"][0]["passes"] == 50
    assert a["battery"]["within_worst_case"] and a["intervals"] == 4


def test_calibration_intervals_cover_the_true_rates():
    """Seeded coverage check: 20 calibrations of 300 episodes each at simultaneous confidence
    0.9; the true fault and damage rates (the domain's) lie in every interval of at least 18."""
    d = load_domain(EXAMPLES / "interval_reactor.yaml")
    covered = 0
    for seed in range(20):
        cal = calibrate(d, CalibrationConfig(episodes=300, confidence=0.9, seed=seed))
        ok = all(m["fault_interval"][0] <= m["fault_model"] <= m["fault_interval"][1] for m in cal["moves"])
        ok &= all(r["damage_interval"][0] <= r["damage_model"] <= r["damage_interval"][1] for r in cal["passes"])
        ok &= all(r["risk_upper"] >= r["risk_model"] for r in cal["passes"])
        covered += ok
    assert covered >= 18


@pytest.mark.parametrize("name", SMALL)
def test_robust_is_at_most_nominal_on_every_small_domain(name, tmp_path):
    """Robust P(finished) <= nominal, for the best scheduler and for the nominal mask's worst case."""
    d = load_domain(EXAMPLES / f"{name}.yaml")
    path = write_calibration(tmp_path / "cal.json", calibrate(d, CalibrationConfig(episodes=200, seed=1)))
    cal = read_calibration(path, d)
    rm = robust_models(d, cal)
    amdp = build_amdp(d)
    assert best_robust(rm)["finished_max"] <= amdp.check('Pmax=? [F "finished"]') + 1e-9
    st = run_stage2(amdp, d, compare_with_storm=False)
    if st.feasible:
        mask = derive_mask(amdp, plan_choices(st.synthesis.deterministic.probs), domain=d)
        # indices differ where a failure branch appears (a move with no faults in the model)
        robust = robust_worst_case(rm, transfer(amdp, rm.point, mask.allowed))
        nominal = mask.worst
        assert robust.finished <= nominal.finished + 1e-9
        assert robust.energy_per_run == pytest.approx(nominal.energy_per_run)
        comps = [(c.weight, transfer(amdp, rm.point, c.probs)) for c in st.synthesis.components]
        assert robust_policy_values(rm, comps)[0].finished <= st.synthesis.verified.finished + 1e-9
    # the pessimistic point model is the interval MDP's worst model for P(finished)
    point = build_amdp(pessimistic_domain(d, cal))
    assert best_robust(rm)["finished_max"] == pytest.approx(point.check('Pmax=? [F "finished"]'), abs=1e-9)


@pytest.mark.slow
def test_robust_is_at_most_nominal_on_the_paper_plant(paper_domain, paper_amdp, paper_stage2, tmp_path):
    """The paper's plant, calibrated from 2,000 episodes: robust P(finished) <= nominal, for the
    best scheduler and inside the nominal mask; the battery bound on every run is unchanged."""
    cal = calibrate(paper_domain, CalibrationConfig(episodes=2000))
    rm = robust_models(paper_domain, read_calibration(write_calibration(tmp_path / "cal.json", cal), paper_domain))
    assert best_robust(rm)["finished_max"] <= paper_amdp.check('Pmax=? [F "finished"]')
    robust = robust_worst_case(rm, transfer(paper_amdp, rm.point, paper_stage2.mask.allowed))
    assert robust.finished <= paper_stage2.mask.worst.finished
    assert robust.energy_per_run == pytest.approx(paper_stage2.mask.worst.energy_per_run)
