"""Scale: the compositional path against the joint model, the generator, and resumable sweeps
on a local pool and on a Dask LocalCluster."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pandas as pd
import pytest
from assured_marl import vocabulary as vocab
from assured_marl.domain_loader import load_domain, parse_domain
from assured_marl.generator import generate_plant, team_bound
from assured_marl.paths import DATA, anchored
from assured_marl.sweep import load_config, run_sweep
from assured_marl.synthesis.composition import compose
from assured_marl.synthesis.pipeline import composition_limits
from assured_marl.synthesis.robot_masks import check_composition_mask, verify_on_monolithic
from assured_marl.synthesis.sub_domains import reachable_through

from .conftest import TINY_LEARN, run_cli


def collect(config_path) -> pd.DataFrame:
    """All finished cells of a sweep as one table, in grid order."""
    conf, cells = load_config(config_path)
    cell_dir = anchored(conf["output"]) / "cells"
    frames = [
        pd.read_csv(cell_dir / f"{c.id}.csv").assign(cell=c.id) for c in cells if (cell_dir / f"{c.id}.csv").exists()
    ]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


pytestmark = (
    pytest.mark.slow
)  # the compositional path on the paper's and the 4-robot plant, and sweeps on pools and Dask: `make test-slow`


@pytest.mark.parametrize("share", [False, True])
def test_composition_agrees_with_the_joint_model(paper_amdp, share):
    comp = compose(paper_amdp.domain, share=share, workers=2 if share else None)
    assert comp.feasible
    v = comp.values
    joint, unmapped = verify_on_monolithic(paper_amdp, comp)
    assert unmapped == 0
    # P(all finish) is the product of the robots' own probabilities, exactly
    assert joint.finished == pytest.approx(v["finished"], abs=1e-9)
    # the joint model stops at the first failure, so a later robot's costs are weighted by the
    # earlier robots' success: the sequential sums agree; the plain sums are an upper bound
    assert joint.risk == pytest.approx(v["sequential"]["risk"], abs=1e-9)
    assert joint.energy == pytest.approx(v["sequential"]["energy"], abs=1e-9)
    assert joint.risk <= v["risk"] + 1e-12 and joint.energy <= v["energy"] + 1e-12
    assert joint.energy_per_run == pytest.approx(v["energy_per_run"], abs=1e-9)
    # every robot's mask holds, and the composed worst case meets the team's bounds
    assert all(comp.worst["meets"].values())
    # every room's visits are made exactly once between the robots
    for k in paper_amdp.domain.room_ids:
        assert sum(p.option.visits(k) for p in comp.parts) == paper_amdp.domain.visits


def test_four_robots_compose_and_meet_the_bounds():
    d = load_domain(DATA / "nuclear_plant_4robots.yaml")
    comp = compose(d)
    assert comp.feasible and all(comp.worst["meets"].values())
    owned = sorted(k for p in comp.parts for k in p.option.rooms)
    assert owned == d.room_ids  # each room owned exactly once


def test_reachable_through_own_rooms(paper_domain):
    assert reachable_through(paper_domain, frozenset({3, 4, 5}))
    assert not reachable_through(paper_domain, frozenset({4, 5}))  # room 3 is the way in


@pytest.mark.parametrize("robots,rooms,rad", [(2, 10, 2), (3, 7, 1), (1, 4, 0)])
def test_generated_plants_are_valid(robots, rooms, rad):
    d = parse_domain(generate_plant(robots, rooms, radioactive=rad), "gen.yaml")
    assert d.robots == robots and len(d.rooms) == rooms and len(d.radioactive) == rad
    for e in d.exposures:  # on the line that fits the paper's Table 1
        assert e.risk == pytest.approx((e.time - 18) / 400, abs=1e-4)


def test_cli_synthesise_switches_to_composition(tmp_path):
    r = run_cli("synthesise", "data/nuclear_plant_4robots.yaml", "-o", str(tmp_path / "s"))
    assert r.returncode == 0, r.stderr
    assert "compositional" in r.stdout
    assert {"report.json", "policy.json", "mask.json"} <= {p.name for p in (tmp_path / "s").iterdir()}


# -------------------------------------------------------------------------------- sweeps


def _config(tmp_path, name, seeds=(0, 1), episodes=15):
    p = tmp_path / f"{name}.yaml"
    p.write_text(
        f"output: {tmp_path / name}\ndomains: [{DATA / 'nuclear_plant.yaml'}]\nbounds: [{{}}, {{c3: 0.15}}]\nepsilon: [0.5, 0.2]\nseeds: {list(seeds)}\nepisodes: {episodes}\ngreedy_rollouts: 1\n"
    )
    return p


def test_sweep_config_errors(tmp_path):
    from assured_marl.sweep import SweepError

    p = tmp_path / "bad.yaml"
    p.write_text("domains: [data/nope.yaml]\n")
    with pytest.raises(SweepError, match=r"bad.yaml: domains: no such file \(got 'data/nope.yaml', looked in "):
        load_config(p)
    p.write_text(f"domains: [{DATA / 'nuclear_plant.yaml'}]\nalpha: [fast]\n")
    with pytest.raises(SweepError, match=r"alpha: expected numbers \(got 'fast'\)"):
        load_config(p)


def test_sweep_resumes_and_dask_matches_local_pool(tmp_path):
    distributed = pytest.importorskip("distributed")
    local = _config(tmp_path, "local")
    res = run_sweep(local, workers=2)
    assert res["ran"] == 8 and res["failed"] == 0
    again = run_sweep(local, workers=2)
    assert again["done_before"] == 8 and again["ran"] == 0  # a rerun skips finished cells

    remote = _config(tmp_path, "dask")
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        distributed.Client(cluster) as client,
    ):
        res = run_sweep(remote, executor=client.get_executor())
    assert res["ran"] == 8
    a, b = collect(local), collect(remote)
    pd.testing.assert_frame_equal(a, b)


def test_killing_a_worker_loses_no_finished_cell(tmp_path):
    distributed = pytest.importorskip("distributed")
    # 12 cells, enough that most are still to run when the first is written and a worker dies
    cfg = _config(tmp_path, "kill", seeds=tuple(range(3)), episodes=20)
    cells = tmp_path / "kill" / "cells"
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        distributed.Client(cluster) as client,
    ):
        result = {}
        t = threading.Thread(target=lambda: result.update(run_sweep(cfg, executor=client.get_executor())))
        t.start()
        deadline = time.time() + 120
        while time.time() < deadline and not (cells.exists() and any(cells.glob("*.csv"))):
            time.sleep(0.05)
        finished_before = {p.name: p.read_bytes() for p in cells.glob("*.csv")}
        assert finished_before, "no cell finished before the kill"
        pids = client.run(os.getpid)
        os.kill(next(iter(pids.values())), signal.SIGKILL)  # a worker dies mid-sweep
        t.join(timeout=300)
    # every cell finished before the kill is intact, and none is half-written
    for name, data in finished_before.items():
        assert (cells / name).read_bytes() == data
    assert not list(cells.glob(".*.tmp"))
    # a rerun (locally) completes the rest and matches a clean local run
    rerun = run_sweep(cfg, workers=2)
    assert rerun["done_before"] + rerun["ran"] == 12 and rerun["failed"] == 0
    clean = _config(tmp_path, "clean", seeds=tuple(range(3)), episodes=20)
    run_sweep(clean, workers=2)
    pd.testing.assert_frame_equal(collect(cfg).drop(columns=[]), collect(clean))


def test_a_dask_cluster_without_workers_fails_instead_of_hanging(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    import assured_marl.sweep as sweep

    monkeypatch.setattr(sweep, "WORKERLESS_SECONDS", 2.0)
    cfg = _config(tmp_path, "orphan", seeds=tuple(range(3)), episodes=20)
    with (
        distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        distributed.Client(cluster) as client,
    ):
        cluster.scale(0)  # every worker gone before the sweep starts
        deadline = time.time() + 60
        while client.scheduler_info()["workers"] and time.time() < deadline:
            time.sleep(0.1)
        t0 = time.time()
        with pytest.raises(sweep.SweepError, match="every Dask worker is gone and 12 cell"):
            run_sweep(cfg, executor=client.get_executor())
        assert (
            time.time() - t0 < 300
        )  # fails instead of hanging: stage 2 on the submitter plus WORKERLESS_SECONDS, with room for a loaded machine


# -------------------------------------------------------------------------------- teams at work


@pytest.fixture(scope="module")
def plant_12():
    d = load_domain(DATA / "plant_12rooms_4robots.yaml")
    return d, compose(d, workers=2, **composition_limits(d))


def test_the_12_room_plant_needs_and_uses_its_whole_team(plant_12):
    d, comp = plant_12
    assert team_bound(d)["robots_needed"] == d.robots == 4  # C2 alone rules out 3 robots
    assert comp.feasible and len(comp.parts) == 4
    cg = comp.column_generation
    assert cg["stalled_at"] == cg["rounds"] < 30  # its LP stalled, and the team came from the shares found by then
    visits = {k: sum(p.option.visits(k) for p in comp.parts) for k in d.room_ids}
    assert visits == {k: 3 for k in d.room_ids}  # the shares add up to every room's visits
    rep = comp.report()
    meets = {"C1": True, "C3": True, **{f"C2_{i}": True for i in range(1, 5)}}
    assert rep["working_robots"] == 4 and rep["guarantee"]["meets"] == meets
    for r in rep["robots"]:
        assert r["energy_per_run"] <= d.energy_budget + 1e-9 and 0 < r["finished"] <= 1
    assert rep["values"]["energy_max"] == max(rep["values"]["energy_per_robot"])
    # the composed worst case, rechecked by Storm from the mask file alone, robot by robot
    values, meets = check_composition_mask(d, comp.mask_json())
    assert all(meets.values())
    assert values["finished"] == pytest.approx(comp.worst["finished"], abs=1e-9)
    assert values["risk"] == pytest.approx(comp.worst["risk"], abs=1e-9)


def test_the_12_room_plant_splits_its_slack_by_need(plant_12):
    """Each team bound's slack goes to the robots that can use it (max-min fair by need), the
    shares add up to it, and no robot gets less than an equal part of what it needs."""
    d, comp = plant_12
    split = comp.worst["slack_split"]
    for b in vocab.TEAM_BOUNDS:
        slack = b.team_bound(d) - sum(b.team_value(p.values.value_for(b)) for p in comp.parts)
        need, share = split[b.name]["need"], split[b.name]["share"]
        assert sum(share) == pytest.approx(slack, abs=1e-9)
        for n, s in zip(need, share):
            assert abs(s) >= min(abs(n), abs(slack) / len(need)) - 1e-12
        for p, s in zip(comp.parts, share):  # each mask's worst case within its own share
            assert b.holds(p.mask.worst.value_for(b), b.share(p.values.value_for(b), s, 1))


def test_c3_binds_on_the_12_room_plant_and_c1_binds_when_it_is_the_tighter(plant_12):
    """Dropping C3 from the MILP over the same shares gives a cheaper team, so C3 shapes the
    answer. On this map a cheaper team is always riskier and less reliable at once (damage
    grows with risk, faults with metres, which energy already counts), so C1 does not bind with
    C3 = 0.15, and binds instead when it is the tighter bound (0.88, with the paper's C3)."""
    d, comp = plant_12
    b = comp.report()["binding"]
    assert b["C3"]["binds"] and b["C3"]["objective_without"] < b["objective"] == pytest.approx(comp.values["energy"])
    assert b["C1"]["binds"] is False
    tighter_c1 = compose(d.with_constraints(c1=0.88, c3=0.2), workers=2, **composition_limits(d))
    assert tighter_c1.binding["C1"]["binds"] and not tighter_c1.binding["C3"]["binds"]
    assert tighter_c1.values["finished"] >= 0.88


def test_four_learners_on_the_12_room_plant_keep_c2(plant_12, tmp_path):
    d, comp = plant_12
    (tmp_path / "mask.json").write_text(json.dumps(comp.mask_json()))
    out = tmp_path / "l.csv"
    r = run_cli(
        "learn",
        DATA / "plant_12rooms_4robots.yaml",
        "--mask",
        tmp_path / "mask.json",
        "-o",
        out,
        *TINY_LEARN,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    df = pd.read_csv(out)
    con = df[df.condition == "constrained"]
    assert len(con) == 6 and con.c2_ok.all()  # (b), C3 in expectation, is measured in notebook 05
    assert {f"battery_robot_{i}" for i in range(1, 5)} <= set(df.columns)


def test_a_dask_sweep_over_the_team_plant_matches_the_local_pool(tmp_path):
    distributed = pytest.importorskip("distributed")

    def config(name):
        p = tmp_path / f"{name}.yaml"
        p.write_text(
            f"output: {tmp_path / name}\ndomains: [{DATA / 'plant_12rooms_4robots.yaml'}]\nseeds: [0, 1]\nepisodes: 4\ngreedy_rollouts: 1\n"
        )
        return p

    local = config("local")
    assert run_sweep(local, workers=2)["failed"] == 0
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        distributed.Client(cluster) as client,
    ):
        assert run_sweep(config("dask"), executor=client.get_executor())["failed"] == 0
    a, b = collect(local), collect(tmp_path / "dask.yaml")
    assert len(a) == 2 * 2 * 4 and a[a.condition == "constrained"].c2_ok.all()
    pd.testing.assert_frame_equal(a, b)
