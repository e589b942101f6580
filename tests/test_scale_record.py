"""The scaling record: ``make bench`` writes it, notebook 05 plots it, and a bad record is refused
in one line that names the file, the column and the value."""

from __future__ import annotations

import numpy as np
import pandas as pd
import papermill as pm
import pytest
from assured_marl.paths import NOTEBOOKS, ROOT
from assured_marl.scale_record import PROVENANCE, RECORD, current_commit, read_record, rows_for, write_record


def _table() -> pd.DataFrame:
    return pd.DataFrame(
        [
            {
                "domain": "nuclear_plant.yaml",
                "path": "monolithic",
                "robots": 2,
                "rooms": 6,
                "states": 106065,
                "stage2_s": 4.8,
            },
            {
                "domain": "nuclear_plant.yaml",
                "path": "monolithic",
                "robots": 3,
                "rooms": 6,
                "states": 594941,
                "stage2_s": 55.2,
            },
            {
                "domain": "plant_10rooms.yaml",
                "path": "symbolic (dd)",
                "robots": 2,
                "rooms": 10,
                "states": 26699462,
                "stage2_s": np.nan,
            },
            {
                "domain": "nuclear_plant.yaml",
                "path": "compositional",
                "robots": 2,
                "rooms": 6,
                "states": 10412,
                "stage2_s": 5.75,
            },
            {
                "domain": "plant_10rooms.yaml",
                "path": "compositional",
                "robots": 2,
                "rooms": 10,
                "states": 73881,
                "stage2_s": 151.3,
            },
        ]
    )


def _wanted(table):
    return rows_for(
        table,
        "r.csv",
        base="data/nuclear_plant.yaml",
        robots=[2, 3],
        symbolic=["data/plant_10rooms.yaml"],
        larger=["data/plant_10rooms.yaml"],
    )


def test_a_written_record_reads_back_with_its_provenance(tmp_path):
    path = write_record(_table(), tmp_path / "m" / "scaling.csv", commit="abc123")
    back = read_record(path)
    assert set(PROVENANCE) <= set(back.columns)
    assert (back.measured_commit == "abc123").all() and (back.cpus >= 1).all()
    assert back.measured_on.str.fullmatch(r"\d{4}-\d{2}-\d{2}").all()
    pd.testing.assert_frame_equal(back[_table().columns], _table(), check_dtype=False)
    assert [p.name for p in path.parent.iterdir()] == ["scaling.csv"]  # no temporary file left


def test_rows_for_picks_the_notebooks_rows_in_its_order(tmp_path):
    table = read_record(write_record(_table(), tmp_path / "s.csv", commit="c"))
    picked = _wanted(table)
    assert list(zip(picked.path, picked.robots, picked.stage2_s.fillna(-1))) == [
        ("monolithic", 2, 4.8),
        ("monolithic", 3, 55.2),
        ("symbolic (dd)", 2, -1),
        ("compositional", 2, 5.75),
        ("compositional", 2, 151.3),
    ]


def test_a_row_the_record_lacks_is_named(tmp_path):
    table = read_record(write_record(_table().drop(index=1), tmp_path / "s.csv", commit="c"))
    with pytest.raises(ValueError) as e:
        _wanted(table)
    assert (
        str(e.value)
        == "r.csv: no monolithic row of data/nuclear_plant.yaml with 3 robots (run make bench, or set measure_scaling=True)"
    )


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda t: t.drop(columns="stage2_s"), "column 'stage2_s' is missing"),
        (lambda t: t.drop(columns="measured_commit"), "column 'measured_commit' is missing"),
        (lambda t: t.assign(path=["monolithic", "joint", *t.path[2:]]), "row 3: path: 'joint' is not one of"),
        (lambda t: t.assign(robots=[2, 0, 2, 2, 2]), "row 3: robots: 0 is not a positive whole number"),
        (lambda t: t.assign(rooms=[6, 6.5, 10, 6, 10]), "row 3: rooms: 6.5 is not a positive whole number"),
        (
            lambda t: t.assign(stage2_s=[4.8, -1.0, np.nan, 5.75, 151.3]),
            "row 3: stage2_s: -1.0 is not a finite non-negative",
        ),
        (
            lambda t: t.assign(stage2_s=[4.8, "slow", np.nan, 5.75, 151.3]),
            "row 3: stage2_s: 'slow' is not a number",
        ),
        (lambda t: t.assign(stage2_s=[4.8, np.nan, np.nan, 5.75, 151.3]), "row 3: stage2_s: is empty"),
        (lambda t: t.assign(states=[1, 2, 3, np.inf, 5]), "row 5: states: inf is not a finite non-negative"),
        (lambda t: t.iloc[:0], "the record has no rows"),
    ],
)
def test_a_bad_record_is_refused_in_one_line(tmp_path, edit, words):
    path = tmp_path / "scaling.csv"
    write_record(_table(), path, commit="c")
    edit(pd.read_csv(path)).to_csv(path, index=False)
    with pytest.raises(ValueError) as e:
        read_record(path)
    message = str(e.value)
    assert message.startswith(f"{path}: ") and words in message and "\n" not in message


def test_a_missing_or_unreadable_record_is_one_line(tmp_path):
    with pytest.raises(ValueError, match=r"no scaling record \(make bench writes it"):
        read_record(tmp_path / "none.csv")
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ValueError, match="bin.csv: "):
        read_record(tmp_path / "bin.csv")


def test_the_commit_is_unknown_outside_a_checkout(tmp_path):
    assert current_commit(tmp_path) == "unknown"
    here = current_commit(ROOT)
    assert here == "unknown" or len(here.split("+")[0]) == 12


def test_the_committed_record_holds_every_row_notebook_05_plots_by_default():
    """``make figures`` plots the record: it must hold each row the notebook's defaults ask for,
    each compositional one feasible with its masks passed by Storm."""
    params = {k: eval(v["default"]) for k, v in pm.inspect_notebook(str(NOTEBOOKS / "05_scaling.ipynb")).items()}  # noqa: S307
    assert params["measure_scaling"] is False and (ROOT / params["scaling_record"]).resolve() == RECORD.resolve()
    picked = rows_for(
        read_record(RECORD),
        RECORD,
        base=params["domain"],
        robots=params["robots"],
        symbolic=params["symbolic_domains"],
        larger=params["larger"],
    )
    assert len(picked) == len(params["robots"]) + len(params["symbolic_domains"]) + 1 + len(params["larger"])
    comp = picked[picked.path == "compositional"]
    assert comp.feasible.all() and comp.mask_ok.all()
    assert picked.measured_commit.nunique() == 1  # one bench run, not rows of different code
