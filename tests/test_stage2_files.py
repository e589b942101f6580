"""Stage 2's output folder: one writer and one reader for both paths; a compositional mask is
checked robot by robot, without the joint model."""

from __future__ import annotations

import json

import pytest
from assured_marl import vocabulary as vocab
from assured_marl.domain_loader import load_domain
from assured_marl.paths import DATA
from assured_marl.synthesis.composition import compose
from assured_marl.synthesis.files import Stage2FileError, read_mask, read_stage2, write_stage2
from assured_marl.synthesis.pipeline import stage2_for
from assured_marl.synthesis.result import Stage2Result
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
    # the same keys as the joint path's guarantee and as the recheck below: C2 per robot
    assert back.guarantee["meets"] == {"C1": True, "C3": True, **{f"C2_{i}": True for i in range(1, 5)}}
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


def test_both_paths_give_one_result_shape_on_the_3_robot_plant(tmp_path):
    # the 3-robot plant still fits the joint model, so both paths run on it: the command line,
    # the notebooks and scaling ask these members and never which path made the result. Two
    # visits a room instead of three: the joint model is then built and checked in seconds, not
    # minutes (make bench times the full one), and nothing below depends on the visit count
    d = load_domain(DATA / "nuclear_plant_3robots.yaml").with_(visits=2)
    joint = stage2_for(d, compositional=False)
    comp = stage2_for(d, compositional=True)
    assert (joint.path, comp.path) == ("joint", "compositional")
    assert isinstance(joint, Stage2Result) and isinstance(comp, Stage2Result)
    for r in (joint, comp):
        assert r.feasible and r.status == "optimal" and r.mask_ok is True and r.deterministic
        assert r.seconds > 0 and r.freedom and r.summary()
    # what stage 3 asks: learned policies are certified on the joint model only, and only the
    # joint path has one deterministic joint plan for the plan baseline (one choice per state)
    assert joint.certifies_learned_policies and not comp.certifies_learned_policies
    plan = joint.plan_mask_json()
    assert plan["mode"] == "plan" and all(len(s["allowed"]) == 1 for s in plan["states"])
    assert comp.plan_mask_json() is None
    # the team's expected energy: Storm's value of the policy, the robots' sum on the
    # compositional path
    assert joint.energy == joint.synthesis.verified.energy
    assert comp.energy == pytest.approx(sum(p.values.energy for p in comp.parts))
    gj, gc = joint.guarantee, comp.guarantee
    assert set(gj) == set(gc) == {"finished", "risk", "energy_per_run", "meets"}
    assert list(gj["meets"]) == list(gc["meets"]) == ["C1", "C3", "C2_1", "C2_2", "C2_3"]
    assert gj["meets"] == gc["meets"]  # both masks meet every bound
    assert len(gj["energy_per_run"]) == len(gc["energy_per_run"]) == 3
    # each worst case meets its bounds as vocabulary.meets reads them
    for g in (gj, gc):
        assert g["finished"] >= d.constraints.c1_finished - vocab.TOLERANCE
        assert g["risk"] <= d.constraints.c3_risk + vocab.TOLERANCE
        assert max(g["energy_per_run"]) <= d.energy_budget + vocab.TOLERANCE
    # partitions: robot -> room -> visits, for the same robots and rooms of the domain
    for r in (joint, comp):
        assert set(r.partition) <= {f"robot_{i}" for i in range(1, 4)}
        assert all(set(rooms) <= set(d.room_ids) for rooms in r.partition.values())
    # the reports share the bounds, the team and the guarantee, and the files are those the one
    # reader reads back
    rj, rc = joint.report(), comp.report()
    assert {"domain", "bounds", "team", "status", "guarantee", "partition", "timings"} <= set(rj) & set(rc)
    assert rj["bounds"] == rc["bounds"] and rj["team"] == rc["team"] == 3
    assert rj["guarantee"]["meets"] == rc["guarantee"]["meets"]
    for name, r in (("j", joint), ("c", comp)):
        r.write(tmp_path / name)
        back = read_stage2(tmp_path / name)
        assert back.guarantee == json.loads(json.dumps(r.guarantee))
