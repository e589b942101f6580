"""Every notebook runs top to bottom through papermill with quick=True, and what it produces is
checked: its figures exist and its key numbers are in range. The explorer's widgets are driven
headless."""

from __future__ import annotations

import json
import subprocess
import sys

import papermill as pm
import pytest
from assured_marl.paths import NOTEBOOKS, ROOT

pytestmark = pytest.mark.slow  # every notebook end to end: `make test-slow`

NOTEBOOK_TIMEOUT = 1800  # seconds: a hang fails the test instead of blocking the suite
NAMES = ["01_abstraction", "02_synthesis", "03_assured_learning", "04_explorer", "05_scaling"]


def _run(name, tmp_path, **params):
    """Run notebook ``name`` with quick=True as ``make figures`` runs each notebook: in a process of
    its own, through :mod:`assured_marl.run_notebook`. (A second papermill run in one process, after
    notebook 03's, has hung for ever after notebook 04's last cell, the kernel idle and its summary
    written; run one per process, as ``make figures`` does, it has not.)"""
    out = tmp_path / "out"
    figs = tmp_path / "figs"
    values = {"quick": True, "output_dir": str(out), "figures_dir": str(figs), **params}
    cmd = [sys.executable, "-m", "assured_marl.run_notebook", str(NOTEBOOKS / f"{name}.ipynb")]
    cmd += ["--output-dir", str(tmp_path / "executed")]
    for key, value in values.items():
        cmd += ["-p", key, repr(value) if not isinstance(value, str) else value]
    # run from another folder, to show that paths are anchored to the repository root
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=NOTEBOOK_TIMEOUT)
    assert done.returncode == 0, done.stdout + done.stderr
    return out, figs


def _summary(path):
    return json.loads(path.read_text())


def test_a_notebook_run_with_its_defaults_writes_no_tracked_file():
    """Figures are written only by ``make figures``: a notebook's own default is build/figures."""
    for name in NAMES:
        params = pm.inspect_notebook(str(NOTEBOOKS / f"{name}.ipynb"))
        assert params["figures_dir"]["default"].strip("'\"").startswith("build/"), name
        assert params["output_dir"]["default"].strip("'\"").startswith("build"), name


def test_every_notebook_has_a_documented_parameters_cell():
    import nbformat

    for name in NAMES:
        nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
        cells = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
        assert len(cells) == 1, name
        assert "quick" in cells[0].source and "#" in cells[0].source
        assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), f"{name} is committed with outputs"
        params = pm.inspect_notebook(str(NOTEBOOKS / f"{name}.ipynb"))
        assert "quick" in params and all(p["help"] for p in params.values()), name


def test_01_abstraction(tmp_path):
    out, figs = _run("01_abstraction", tmp_path)
    s = _summary(out / "01_abstraction_summary.json")
    assert s["states"] == 106065
    assert 0.96 < s["Pmax(F finished)"] < 0.975
    assert (out / "model.prism").read_text() == (ROOT / "data" / "nuclear_plant.prism").read_text()
    assert (figs / "figure_1_map.png").exists() and (figs / "figure_1_map.pdf").exists()


def test_02_synthesis(tmp_path):
    out, figs = _run("02_synthesis", tmp_path, output_dir=str(tmp_path / "out" / "synthesis"))
    s = _summary(tmp_path / "out" / "02_synthesis_summary.json")
    assert s["feasible"] and all(s["meets"].values()) and all(s["mask_meets"].values())
    assert s["energy"] == pytest.approx(s["relaxation"], abs=1e-9)
    assert s["storm_multi"] == pytest.approx(s["relaxation"], abs=1e-5)
    assert s["infeasible_case"] == "infeasible"
    assert s["freedom"]["with_choice"] > 0
    for f in ("policy.json", "policy.txt", "mask.json", "report.json"):
        assert (tmp_path / "out" / "synthesis" / f).exists()
    for name in ("table_2_constraints", "pareto_front"):
        assert (figs / f"{name}.png").exists() and (figs / f"{name}.pdf").exists()


def test_03_assured_learning(tmp_path):
    out, figs = _run("03_assured_learning", tmp_path, workers=1)
    s = _summary(out / "03_assured_learning_summary.json")
    assert s["constrained_breaks_c2"] == 0.0
    assert s["constrained_mean_risk"] <= 0.2  # two seeds in a quick run: the interval is wide
    assert all(r["choice share"] > 0 for r in s["freedom"])
    assert (out / "results.csv").exists() and (out / "results.config.json").exists()
    assert s["certified"]["constrained"] == s["seeds"]  # every constrained learned policy is certified
    assert s["certified"]["shielded"] == s["seeds"]  # and so is every shielded one
    final = {r["condition"]: r for r in s["final"]}
    assert set(final) >= {"constrained", "unconstrained", "shielded", "random_constrained", "plan"}
    assert final["shielded"]["breaks C2"] == 0.0 and final["random_constrained"]["breaks C2"] == 0.0
    assert all(0.0 <= v <= 1.0 for v in s["coverage"].values())
    for name in ("figure_3_battery", "figure_4_risk", "figure_learning", "figure_certificates"):
        assert (figs / f"{name}.png").exists() and (figs / f"{name}.pdf").exists()


def test_04_explorer(tmp_path):
    out, _ = _run("04_explorer", tmp_path)
    s = _summary(out / "04_explorer_summary.json")
    assert s["energy"] > 0 and s["episodes"] > 0


def test_05_scaling(tmp_path):
    out, figs = _run("05_scaling", tmp_path)
    rows = _summary(out / "05_scaling_summary.json")["rows"]
    mono = [r for r in rows if r["path"] == "monolithic"]
    assert [r["robots"] for r in mono] == [1, 2]
    assert mono[1]["states"] == 106065 and mono[1]["states"] > mono[0]["states"]
    comp = [r for r in rows if r["path"] == "compositional"]
    assert comp and comp[0]["feasible"] and comp[0]["mask_ok"]
    assert (figs / "scaling.png").exists()


def test_explorer_widgets_headless(paper_amdp):
    from assured_marl.explorer import Explorer

    ex = Explorer(paper_amdp, None, seeds=1)
    first = ex.on_synthesise()
    assert first is not None
    ex.c3.value = 0.15  # tighter risk: a dearer policy
    second = ex.on_synthesise()
    assert second.synthesis.verified.risk <= 0.15 + 1e-9
    assert second.synthesis.verified.energy > first.synthesis.verified.energy
    ex.c3.value = 0.05  # infeasible: the panel says so instead of raising
    assert ex.on_synthesise() is None
    assert ex.status.value.startswith("infeasible: C3 cannot be met")
    ex.c3.value = 0.2
    ex.episodes.value = 5
    learning = ex.on_learn()
    assert learning is not None and len(learning) == 2 * 1 * 5


def _tiny_notebook(path, *cells):
    import nbformat

    nb = nbformat.v4.new_notebook()
    params = nbformat.v4.new_code_cell("x = 1  # a parameter")
    params.metadata["tags"] = ["parameters"]
    nb.cells = [params, *(nbformat.v4.new_code_cell(c) for c in cells)]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, path)
    return path


def test_the_figures_runner_prints_one_line_and_replaces_a_copy_only_when_the_run_is_whole(tmp_path):
    """``make figures`` runs each notebook through ``assured_marl.run_notebook``: one line with the
    time and no kernel transport warning; a failing notebook leaves the previous executed copy
    byte-identical and keeps its own copy beside it as ``.failed.ipynb``."""
    import nbformat

    out = tmp_path / "executed"
    good = _tiny_notebook(tmp_path / "tiny.ipynb", "y = x * 7")
    cmd = [sys.executable, "-m", "assured_marl.run_notebook", str(good), "--output-dir", str(out), "-p", "x", "6"]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    mine = [line for line in r.stdout.splitlines() if line.startswith("tiny")]
    assert len(mine) == 1 and " ok " in mine[0], r.stdout
    assert "TCP" not in r.stderr + r.stdout and "Traceback" not in r.stderr, r.stderr
    executed = nbformat.read(out / "tiny.ipynb", as_version=4)
    assert "x = 6" in executed.cells[1].source  # papermill's injected parameters
    before = (out / "tiny.ipynb").read_bytes()

    _tiny_notebook(good, "raise ValueError(f'bad x {x}')")
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 1
    mine = [line for line in r.stdout.splitlines() if line.startswith("tiny")]
    assert len(mine) == 1 and "FAILED" in mine[0] and "ValueError: bad x 6" in mine[0], r.stdout
    assert (out / "tiny.ipynb").read_bytes() == before
    assert (out / "tiny.failed.ipynb").exists()
    assert sorted(p.name for p in out.iterdir()) == ["tiny.failed.ipynb", "tiny.ipynb"]
