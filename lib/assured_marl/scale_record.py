"""The scaling measurement of record: ``make bench`` writes it, notebook 05 plots it.

Stage 2's time on the larger plants is a benchmark, so it is measured where nothing else runs:
``make bench`` runs each row in a fresh process on a quiet machine and writes the table here, with
the commit and the date it measured. Notebook 05 draws the ``scaling`` figure from this file
instead of measuring the same rows again beside the other notebooks (which made them 1.4-1.8x
slower than alone); ``measure_scaling=True`` measures them in the notebook instead.
"""

from __future__ import annotations

import datetime
import math
import numbers
import os
import subprocess
from pathlib import Path

import pandas as pd

from assured_marl.atomic import write_text
from assured_marl.paths import DATA, ROOT

RECORD: Path = ROOT / "benchmarks" / "measured" / "scaling.csv"
"""Where ``make bench`` keeps the table (committed with the figures drawn from it)."""

PROVENANCE = ("measured_commit", "measured_on", "cpus")
"""Columns that say where the times come from: the commit, the UTC date and the machine's CPUs."""

REQUIRED = {"domain": str, "path": str, "robots": int, "rooms": int, "states": float, "stage2_s": float}
"""The columns :func:`assured_marl.plots.figure_scaling` and the notebook read, with their types."""

PATHS = ("monolithic", "symbolic (dd)", "compositional")


def current_commit(root: Path = ROOT) -> str:
    """The checkout's commit, with ``+changes`` when tracked files differ from it; ``unknown``
    outside a git checkout."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        changed = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("+changes" if changed else "")


def write_record(table: pd.DataFrame, path: str | Path = RECORD, *, commit: str | None = None) -> Path:
    """Write ``table`` (the bench's scaling rows) atomically, each row stamped with
    :data:`PROVENANCE`."""
    stamped = table.assign(
        measured_commit=commit or current_commit(),
        measured_on=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
        cpus=os.cpu_count() or 1,
    )
    return write_text(path, stamped.to_csv(index=False, float_format="%.6g"))


def read_record(path: str | Path = RECORD) -> pd.DataFrame:
    """The record, checked: every :data:`REQUIRED` and :data:`PROVENANCE` column present, each
    row's path one of :data:`PATHS`, sizes positive integers and times finite and non-negative.

    Raises:
        ValueError: one line naming the file, the column and the value (or the row).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no scaling record (make bench writes it; or set measure_scaling=True)")
    try:
        table = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a CSV table ({str(e).splitlines()[0]})") from None
    missing = [c for c in (*REQUIRED, *PROVENANCE) if c not in table.columns]
    if missing:
        raise ValueError(f"{path}: column {missing[0]!r} is missing")
    if table.empty:
        raise ValueError(f"{path}: the record has no rows")
    for column in ("robots", "rooms", "states", "stage2_s"):
        numbers_ = pd.to_numeric(table[column], errors="coerce")
        bad = numbers_.isna() & table[column].notna()
        if bad.any():
            i = int(bad.to_numpy().argmax())
            raise ValueError(f"{path}: row {i + 2}: {column}: {table[column].iat[i]!r} is not a number")
        table[column] = numbers_
    for i, row in table.iterrows():
        where = f"{path}: row {i + 2}"  # the header is line 1
        if row["path"] not in PATHS:
            raise ValueError(f"{where}: path: {row['path']!r} is not one of {', '.join(PATHS)}")
        for column in ("robots", "rooms"):
            v = row[column]
            if not _is_number(v) or v != int(v) or v < 1:
                raise ValueError(f"{where}: {column}: {v!r} is not a positive whole number")
        for column in ("states", "stage2_s"):
            v = row[column]
            if _is_number(v) and math.isnan(v) and not (column == "stage2_s" and row["path"] == "symbolic (dd)"):
                raise ValueError(f"{where}: {column}: is empty")
            if not _is_number(v) or v < 0 or math.isinf(v):
                raise ValueError(f"{where}: {column}: {v!r} is not a finite non-negative number")
    return table


def rows_for(
    table: pd.DataFrame, source: str | Path, *, base: str | Path, robots: list[int], symbolic: list, larger: list
):
    """The record's rows for notebook 05's parameters: the joint model of ``base`` for each team
    size in ``robots``, the dd build of each of ``symbolic`` and the compositional path of
    ``base`` and each of ``larger`` (domain paths relative to the repository root).

    Raises:
        ValueError: naming the record and the first requested row it does not hold.
    """
    wanted = [("monolithic", base, n) for n in robots]
    wanted += [("symbolic (dd)", f, None) for f in symbolic]
    wanted += [("compositional", f, None) for f in [base, *larger]]
    keys = [_domain_key(d) for d in table["domain"]]
    picked = []
    for path, f, n in wanted:
        hit = [
            i
            for i, k in enumerate(keys)
            if k == _domain_key(f) and table["path"].iat[i] == path and (n is None or table["robots"].iat[i] == n)
        ]
        if not hit:
            what = f"{path} row of {f}" + (f" with {n} robots" if n is not None else "")
            raise ValueError(f"{source}: no {what} (run make bench, or set measure_scaling=True)")
        picked.append(hit[-1])
    return table.iloc[picked].reset_index(drop=True)


def _domain_key(name: str | Path) -> Path:
    """A record's ``domain`` is a file name under ``data/``; the notebook's are paths from the
    root. Both resolve to one file."""
    p = Path(name)
    return ((DATA / p) if len(p.parts) == 1 else (p if p.is_absolute() else ROOT / p)).resolve()


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)
