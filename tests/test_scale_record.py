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
    path = write_record(_table(), tmp_path / "m" / "scaling.csv", commit="abc1234")
    back = read_record(path)
    assert set(PROVENANCE) <= set(back.columns)
    assert (back.measured_commit == "abc1234").all() and (back.cpus >= 1).all()
    assert back.measured_on.str.fullmatch(r"\d{4}-\d{2}-\d{2}").all()
    pd.testing.assert_frame_equal(back[_table().columns], _table(), check_dtype=False)
    assert [p.name for p in path.parent.iterdir()] == ["scaling.csv"]  # no temporary file left


def test_rows_for_picks_the_notebooks_rows_in_its_order(tmp_path):
    table = read_record(write_record(_table(), tmp_path / "s.csv", commit="c0ffee0"))
    picked = _wanted(table)
    assert list(zip(picked.path, picked.robots, picked.stage2_s.fillna(-1))) == [
        ("monolithic", 2, 4.8),
        ("monolithic", 3, 55.2),
        ("symbolic (dd)", 2, -1),
        ("compositional", 2, 5.75),
        ("compositional", 2, 151.3),
    ]


def test_a_row_the_record_lacks_is_named(tmp_path):
    table = read_record(write_record(_table().drop(index=1), tmp_path / "s.csv", commit="c0ffee0"))
    with pytest.raises(ValueError) as e:
        _wanted(table)
    assert (
        str(e.value)
        == "r.csv: no monolithic row of data/nuclear_plant.yaml with 3 robots (run make bench, or set measure_scaling=True)"
    )


def _stamped(tmp_path):
    path = tmp_path / "scaling.csv"
    write_record(_table(), path, commit="c0ffee0")
    return path, pd.read_csv(path, dtype=str, keep_default_na=False)


def _set(column, row, value):
    def edit(t):
        t.loc[row, column] = value
        return t

    return edit


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda t: t.drop(columns="stage2_s"), "column 'stage2_s' is missing"),
        (lambda t: t.drop(columns="measured_commit"), "column 'measured_commit' is missing"),
        (lambda t: t.drop(columns="domain_sha256"), "column 'domain_sha256' is missing"),
        (_set("path", 1, "joint"), "row 3: path: 'joint' is not one of"),
        (_set("robots", 1, "0"), "row 3: robots: '0' is not a whole number from 1"),
        (_set("robots", 1, ""), "row 3: robots: '' is not a whole number from 1"),
        (_set("robots", 1, "1e400"), "row 3: robots: '1e400' is not a whole number"),
        (_set("rooms", 1, "6.5"), "row 3: rooms: '6.5' is not a whole number"),
        (_set("states", 1, "0"), "row 3: states: '0' is not a whole number from 1"),
        (_set("states", 1, "1e300"), "row 3: states: '1e300' is not a whole number from 1 to 1e+12"),
        (_set("stage2_s", 1, "-1.0"), "row 3: stage2_s: '-1.0' is not a number from 0"),
        (_set("stage2_s", 1, "slow"), "row 3: stage2_s: 'slow' is not a number"),
        (_set("stage2_s", 1, ""), "row 3: stage2_s: '' is not a number"),
        (_set("stage2_s", 3, "0"), "row 5: stage2_s: '0' is not above 0"),
        (_set("domain", 1, ""), "row 3: domain: '' is not a file name under data/"),
        (_set("domain", 1, "../x.yaml"), "row 3: domain: '../x.yaml' is not a file name under data/"),
        (_set("domain_sha256", 1, "abc"), "row 3: domain_sha256: 'abc' is not a SHA-256"),
        (_set("measured_commit", 4, "deadbeef"), "measured_commit: rows of different bench runs"),
        (_set("cpus", 0, "64"), "cpus: rows of different bench runs"),
        (lambda t: t.assign(measured_on="yesterday"), "measured_on: 'yesterday' is not a date"),
        (lambda t: t.assign(cpus="lots"), "cpus: 'lots' is not a whole number"),
        (lambda t: t.assign(measured_commit="nan"), "measured_commit: 'nan' is not a commit"),
        (
            lambda t: pd.concat([t, t.iloc[[3]]]).reset_index(drop=True),
            "row 7: a second compositional row of nuclear_plant.yaml with 2 robots (the first is row 5)",
        ),
        (lambda t: t.iloc[:0], "the record has no rows"),
    ],
)
def test_a_bad_record_is_refused_in_one_line(tmp_path, edit, words):
    path, raw = _stamped(tmp_path)
    edit(raw).to_csv(path, index=False)
    with pytest.raises(ValueError) as e:
        read_record(path)
    message = str(e.value)
    assert message.startswith(f"{path}: ") and words in message and "\n" not in message


def test_an_infeasible_or_unchecked_row_is_refused(tmp_path):
    path, raw = _stamped(tmp_path)
    raw.assign(feasible=["True", "True", "", "True", "False"]).to_csv(path, index=False)
    with pytest.raises(
        ValueError, match=r"row 6: feasible: 'False' \(the record holds feasible, checked results only\)"
    ):
        read_record(path)


def test_row_numbers_are_lines_of_the_file(tmp_path):
    path, _ = _stamped(tmp_path)
    lines = path.read_text().splitlines()
    path.write_text("\n".join([*lines[:3], "", *lines[3:]]) + "\n")  # a blank line 4
    with pytest.raises(ValueError, match=r"row 4: domain: '' is not a file name"):
        read_record(path)


def test_a_row_of_an_edited_domain_file_or_another_size_is_not_used(tmp_path):
    path, raw = _stamped(tmp_path)
    raw.loc[0, "domain_sha256"] = "0" * 64
    raw.to_csv(path, index=False)
    with pytest.raises(
        ValueError,
        match="monolithic row of data/nuclear_plant.yaml with 2 robots was measured on another version of the file",
    ):
        _wanted(read_record(path))
    path, raw = _stamped(tmp_path)
    raw.loc[2, "robots"] = "9"  # the dd row of the 2-robot, 10-room plant, relabelled
    raw.to_csv(path, index=False)
    with pytest.raises(ValueError, match="is of 9 robots x 10 rooms; the file has 2 x 10"):
        _wanted(read_record(path))


def test_a_bare_file_name_is_not_read_as_a_file_under_data(tmp_path):
    """The notebook resolves its paths from the repository root; ``plant_10rooms.yaml`` there is
    not ``data/plant_10rooms.yaml``."""
    table = read_record(_stamped(tmp_path)[0])
    with pytest.raises(ValueError, match="no symbolic \\(dd\\) row of plant_10rooms.yaml"):
        rows_for(table, "r.csv", base="data/nuclear_plant.yaml", robots=[2], symbolic=["plant_10rooms.yaml"], larger=[])


def test_a_record_the_notebook_would_refuse_is_never_written(tmp_path):
    bad = _table().assign(stage2_s=[4.8, 55.2, float("nan"), 5.75, 0.0])
    with pytest.raises(ValueError, match="stage2_s: '0' is not above 0"):
        write_record(bad, tmp_path / "s.csv", commit="c0ffee0")
    assert not list(tmp_path.iterdir())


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
