"""Stage 2's output folder: one writer and one reader for both paths; a compositional mask is
checked robot by robot, without the joint model."""

from __future__ import annotations

import json

import pytest
from assured_marl.domain_loader import load_domain
from assured_marl.paths import DATA
from assured_marl.synthesis.composition import compose
from assured_marl.synthesis.files import Stage2FileError, read_mask, read_stage2, write_stage2
from assured_marl.synthesis.robot_masks import check_composition_mask

from .conftest import run_cli

pytestmark = pytest.mark.slow  # the 4-robot compositional round trip: `make test-slow`


def test_joint_result_round_trips(paper_stage2, tmp_path):
    report = paper_stage2.write(tmp_path / "s")
    back = read_stage2(report.parent)
    assert back.feasible and back.report["status"] == paper_stage2.synthesis.status
    g = back.guarantee
    assert g == json.loads(json.dumps(paper_stage2.guarantee))
    assert g["finished"] == pytest.approx(paper_stage2.mask.worst.finished, abs=0)
    assert all(g["meets"].values())
    assert {"policy.json", "policy.txt", "plan.json", "mask.json", "report.json"} <= {
        p.name for p in (tmp_path / "s").iterdir()
    }
    # policy files carry PRISM's types: the bool `failed` is false, not 0
    assert back.policy["components"][0]["states"][0]["state"]["failed"] is False


def test_compositional_result_uses_the_same_writer_and_its_mask_checks_without_the_joint_model(tmp_path):
    d = load_domain(DATA / "nuclear_plant_4robots.yaml")
    comp = compose(d)
    write_stage2(comp, tmp_path / "c")
    back = read_stage2(tmp_path / "c")
    assert back.guarantee["meets"] == {"C1": True, "C3": True, "C2": True}
    values, meets = check_composition_mask(d, back.mask, "mask.json")
    # Storm on each robot's sub-model again gives the composed worst case stage 2 wrote
    assert values["finished"] == pytest.approx(back.guarantee["finished"], abs=1e-9)
    assert values["risk"] == pytest.approx(back.guarantee["risk"], abs=1e-9)
    assert values["energy_per_run"] == pytest.approx(back.guarantee["energy_per_run"], abs=1e-9)
    assert all(meets.values()) and set(meets) == {"C1", "C3", *(f"C2_{i}" for i in range(1, 5))}
    r = run_cli("verify", str(DATA / "nuclear_plant_4robots.yaml"), "--mask", str(tmp_path / "c"), timeout=300)
    assert r.returncode == 0, r.stderr
    assert "each robot on its sub-model" in r.stdout and "C1: pass" in r.stdout


def test_a_tightened_bound_fails_the_compositional_check(tmp_path):
    d = load_domain(DATA / "nuclear_plant_4robots.yaml")
    comp = compose(d)
    values, _ = check_composition_mask(d, comp.mask_json())
    tighter = d.with_constraints(c3=values["risk"] / 2)
    _, meets = check_composition_mask(tighter, comp.mask_json())
    assert meets["C1"] and not meets["C3"]


def test_the_reader_refuses_a_policy_and_junk(tmp_path, paper_stage2):
    paper_stage2.write(tmp_path / "s")
    with pytest.raises(Stage2FileError, match="it is a policy"):
        read_mask(tmp_path / "s" / "policy.json")
    (tmp_path / "junk.json").write_text("[1, 2]")
    with pytest.raises(Stage2FileError, match="junk.json: not a mask file"):
        read_mask(tmp_path / "junk.json")
