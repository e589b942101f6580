"""Robust checks of compositional masks: each robot's sub-model as an interval MDP."""

from __future__ import annotations

import copy
import json

import pytest
import yaml
from assured_marl.learning.calibration import CalibrationConfig, calibrate, check_calibration
from assured_marl.synthesis.robot_masks import check_composition_mask
from assured_marl.synthesis.robust_composition import robust_composition_worst_case

from .conftest import EXAMPLES, domain_from, run_cli

THREE_ROOMS = EXAMPLES / "two_robots_three_rooms.yaml"


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    """The triangle of two_robots_three_rooms with faults (0.002 per metre), its compositional
    mask from ``synthesise --compositional``, and a calibration of its simulator."""
    tmp = tmp_path_factory.mktemp("robust_comp")
    raw = yaml.safe_load(THREE_ROOMS.read_text())
    raw["faults"]["navigation_per_metre"] = 0.002
    path = tmp / "faulty.yaml"
    path.write_text(yaml.safe_dump(raw))
    r = run_cli("synthesise", path, "--compositional", "-o", tmp / "comp")
    assert r.returncode == 0, r.stdout + r.stderr
    d = domain_from(raw, str(path))
    cal = calibrate(d, CalibrationConfig(episodes=800, seed=3))
    return d, path, json.loads((tmp / "comp" / "mask.json").read_text()), cal, tmp


def _point(cal: dict) -> dict:
    """The calibration with every interval shrunk to the model's own value."""
    out = copy.deepcopy(cal)
    for m in out["moves"]:
        m["fault_interval"] = [m["fault_model"], m["fault_model"]]
    for row in out["passes"]:
        row["damage_interval"] = [row["damage_model"], row["damage_model"]]
        row["risk_upper"] = row["risk_model"]
    return out


def test_point_intervals_give_the_nominal_worst_case(faulty):
    d, _, mask, cal, _ = faulty
    nominal, _ = check_composition_mask(d, mask, "mask.json")
    robust, _ = robust_composition_worst_case(d, check_calibration(_point(cal), d, "point"), mask, "mask.json")
    assert nominal["finished"] < 1.0  # faults make it a real check
    assert robust["finished"] == pytest.approx(nominal["finished"], abs=1e-9)
    assert robust["risk"] == pytest.approx(nominal["risk"], abs=1e-9)
    assert robust["energy_per_run"] == nominal["energy_per_run"]


def test_the_calibrated_intervals_give_a_lower_p_and_no_lower_risk(faulty):
    d, _, mask, cal, _ = faulty
    nominal, _ = check_composition_mask(d, mask, "mask.json")
    robust, meets = robust_composition_worst_case(d, check_calibration(cal, d, "cal"), mask, "mask.json")
    assert robust["finished"] < nominal["finished"] and robust["risk"] >= nominal["risk"] - 1e-12
    assert set(meets) == {"C1", "C3", "C2_1", "C2_2"}


def test_verify_robust_checks_a_compositional_mask(faulty):
    d, path, _, cal, tmp = faulty
    (tmp / "cal.json").write_text(json.dumps(cal))
    mask = tmp / "comp" / "mask.json"
    assert run_cli("verify", path, "--mask", mask).returncode == 0  # nominally C1 holds
    r = run_cli("verify", path, "--mask", mask, "--robust", tmp / "cal.json")
    assert "robot by robot, robust over every model" in r.stdout and "Traceback" not in r.stderr
    # 800 episodes leave wide intervals: robustly P(finished) falls under C1's 0.9, and verify says so
    assert r.returncode == 2 and "C1: FAIL" in r.stdout, r.stdout + r.stderr


def test_verify_robust_refuses_a_mask_that_leaves_a_reachable_state_out(faulty):
    """Storm would count an unlisted state as unrestricted, but the robot would be stuck there:
    the nominal whole-mask check runs first, and refuses it."""
    d, path, mask, cal, tmp = faulty
    cut = copy.deepcopy(mask)
    del cut["robots"][0]["states"][2]
    (tmp / "cut.json").write_text(json.dumps(cut))
    (tmp / "cal.json").write_text(json.dumps(cal))
    r = run_cli("verify", path, "--mask", tmp / "cut.json", "--robust", tmp / "cal.json")
    assert r.returncode == 1 and "not listed" in r.stderr and "Traceback" not in r.stderr, r.stdout + r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
