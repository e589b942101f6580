"""The scaling measurement of record: ``make bench`` writes it, notebook 05 plots it.

Stage 2's time on the larger plants is a benchmark, so it is measured where nothing else runs:
``make bench`` runs each row in a fresh process on a quiet machine and writes the table here, with
the commit, the date and the CPUs it measured on, and the SHA-256 of each row's domain file.
Notebook 05 draws the ``scaling`` figure from this file instead of measuring the same rows again
beside the other notebooks (which made them 1.4-1.8x slower than alone); ``measure_scaling=True``
measures them in the notebook instead.
"""

from __future__ import annotations

import datetime
import hashlib
import io
import math
import os
import re
import subprocess
from pathlib import Path

import pandas as pd

from assured_marl.atomic import write_text
from assured_marl.paths import DATA, ROOT, anchored

RECORD: Path = ROOT / "benchmarks" / "measured" / "scaling.csv"
"""Where ``make bench`` keeps the table (committed with the figures drawn from it)."""

PROVENANCE = ("measured_commit", "measured_on", "cpus")
"""Columns that say where the times come from: the commit, the UTC date and the machine's CPUs,
the same in every row (one bench run)."""

REQUIRED = ("domain", "domain_sha256", "path", "robots", "rooms", "states", "stage2_s")
"""The columns :func:`assured_marl.plots.figure_scaling` and the notebook read."""

PATHS = ("monolithic", "symbolic (dd)", "compositional")
MAX_STATES, MAX_SECONDS = 1e12, 1e7
"""Beyond these a row is not a measurement of this machine (and a log axis would lose its points)."""

_TEXT = ("domain", "domain_sha256", "path", *PROVENANCE)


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


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def write_record(table: pd.DataFrame, path: str | Path = RECORD, *, commit: str | None = None) -> Path:
    """Write ``table`` (the bench's scaling rows, ``domain`` a file name under ``data/``)
    atomically, each row stamped with :data:`PROVENANCE` and its domain file's SHA-256. What is
    written is first checked as :func:`read_record` checks it, so a bench run never leaves a
    record the notebook refuses."""
    path = Path(path)
    stamped = table.assign(
        domain_sha256=[file_sha256(DATA / str(name)) for name in table["domain"]],
        measured_commit=commit or current_commit(),
        measured_on=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
        cpus=os.cpu_count() or 1,
    )
    text = stamped.to_csv(index=False, float_format="%.6g")
    _checked(_parse(io.StringIO(text), path), path)
    return write_text(path, text)


def read_record(path: str | Path = RECORD) -> pd.DataFrame:
    """The record, checked (see :func:`_checked`).

    Raises:
        ValueError: one line naming the file, the row (its line in the file), the column and
            the value.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no scaling record (make bench writes it; or set measure_scaling=True)")
    return _checked(_parse(path, path), path)


def _parse(source, path: Path) -> pd.DataFrame:
    try:
        # every cell as text, and blank lines kept (and refused), so that "row N" is line N
        return pd.read_csv(source, skip_blank_lines=False, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a CSV table ({str(e).splitlines()[0]})") from None


def _checked(raw: pd.DataFrame, path: Path) -> pd.DataFrame:
    """Every :data:`REQUIRED` and :data:`PROVENANCE` column present. In each row: a plain
    ``.yaml`` file name under ``data/`` and a SHA-256, a path of :data:`PATHS`, robots and rooms
    whole numbers from 1, states a whole number from 1 to :data:`MAX_STATES`, stage 2's seconds
    above 0 and at most :data:`MAX_SECONDS` (empty only on a dd row, which times no stage 2), and
    a feasible result whose masks passed Storm where the row has one. One row per (domain, path,
    robots), and one commit, date and CPU count in every row."""
    missing = [c for c in (*REQUIRED, *PROVENANCE) if c not in raw.columns]
    if missing:
        raise ValueError(f"{path}: column {missing[0]!r} is missing")
    if raw.empty:
        raise ValueError(f"{path}: the record has no rows")
    table = raw.astype(object)
    seen: dict[tuple, int] = {}
    for i, row in raw.iterrows():
        where = f"{path}: row {i + 2}"  # line 1 is the header
        name = row["domain"]
        if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]*\.yaml", name):
            raise ValueError(f"{where}: domain: {name!r} is not a file name under data/ (e.g. plant_10rooms.yaml)")
        if not re.fullmatch(r"[0-9a-f]{64}", row["domain_sha256"]):
            raise ValueError(f"{where}: domain_sha256: {row['domain_sha256']!r} is not a SHA-256")
        if row["path"] not in PATHS:
            raise ValueError(f"{where}: path: {row['path']!r} is not one of {', '.join(PATHS)}")
        for column in ("robots", "rooms"):
            table.at[i, column] = _number(row[column], where, column, whole=True, low=1, high=100_000)
        table.at[i, "states"] = _number(row["states"], where, "states", whole=True, low=1, high=MAX_STATES)
        if row["path"] == "symbolic (dd)" and row["stage2_s"] == "":
            table.at[i, "stage2_s"] = math.nan
        else:
            table.at[i, "stage2_s"] = _number(row["stage2_s"], where, "stage2_s", whole=False, low=0, high=MAX_SECONDS)
            if table.at[i, "stage2_s"] <= 0:
                raise ValueError(f"{where}: stage2_s: {row['stage2_s']!r} is not above 0")
        for column in ("feasible", "mask_ok"):
            if row["path"] != "symbolic (dd)" and column in raw.columns and row[column] != "True":
                raise ValueError(
                    f"{where}: {column}: {row[column]!r} (the record holds feasible, checked results only)"
                )
        key = (name, row["path"], table.at[i, "robots"])
        if key in seen:
            raise ValueError(
                f"{where}: a second {key[1]} row of {name} with {key[2]} robots (the first is row {seen[key]})"
            )
        seen[key] = i + 2
    for column in PROVENANCE:
        values = raw[column].unique()
        if len(values) != 1:
            raise ValueError(f"{path}: {column}: rows of different bench runs ({values[0]!r}, {values[1]!r})")
    commit, date, cpus = (raw[c].iat[0] for c in PROVENANCE)
    if not re.fullmatch(r"[0-9a-f]{7,40}(\+changes)?|unknown", commit):
        raise ValueError(f"{path}: measured_commit: {commit!r} is not a commit")
    try:
        datetime.date.fromisoformat(date)
    except ValueError:
        raise ValueError(f"{path}: measured_on: {date!r} is not a date (YYYY-MM-DD)") from None
    _number(cpus, str(path), "cpus", whole=True, low=1, high=100_000)
    return _typed(table)


def _typed(table: pd.DataFrame) -> pd.DataFrame:
    """The checked table with numeric columns as numbers and the flags as booleans."""
    out = table.copy()
    for column in out.columns:
        if column in _TEXT:
            continue
        if column in ("feasible", "mask_ok"):
            out[column] = out[column].map({"True": True, "False": False}).astype(object)
            continue
        converted = pd.to_numeric(out[column].replace("", math.nan), errors="coerce")
        if converted.notna().sum() == (out[column].astype(str) != "").sum():  # a column of numbers
            out[column] = converted
    for column in ("robots", "rooms", "states", "cpus"):
        out[column] = out[column].astype(int)
    out["stage2_s"] = out["stage2_s"].astype(float)
    return out


def _number(text: str, where: str, column: str, *, whole: bool, low: float, high: float):
    try:
        v = float(text)
    except (TypeError, ValueError):
        v = math.nan
    if not (low <= v <= high) or (whole and v != int(v)):
        kind = "a whole number" if whole else "a number"
        raise ValueError(f"{where}: {column}: {text!r} is not {kind} from {low:g} to {high:g}")
    return int(v) if whole else v


def rows_for(
    table: pd.DataFrame, source: str | Path, *, base: str | Path, robots: list[int], symbolic: list, larger: list
) -> pd.DataFrame:
    """The record's rows for notebook 05's parameters: the joint model of ``base`` for each team
    size in ``robots``, the dd build of each of ``symbolic`` and the compositional path of
    ``base`` and each of ``larger`` (paths from the repository root, as the notebook resolves
    them).

    A row counts only for the very file the notebook names, unchanged since it was measured (its
    SHA-256), with that file's rooms and robots.

    Raises:
        ValueError: naming the record and the first requested row it does not hold.
    """
    from assured_marl.domain_loader import load_domain

    wanted = [("monolithic", base, n) for n in robots]
    wanted += [("symbolic (dd)", f, None) for f in symbolic]
    wanted += [("compositional", f, None) for f in [base, *larger]]
    picked = []
    for path, f, n in wanted:
        file = anchored(f).resolve()
        what = f"{path} row of {f}" + (f" with {n} robots" if n is not None else "")
        hits = [
            i
            for i, name in enumerate(table["domain"])
            if (DATA / name).resolve() == file
            and table["path"].iat[i] == path
            and (n is None or table["robots"].iat[i] == n)
        ]
        if not hits:
            raise ValueError(f"{source}: no {what} (run make bench, or set measure_scaling=True)")
        i = hits[0]  # the record holds one per (domain, path, robots)
        if table["domain_sha256"].iat[i] != file_sha256(file):
            raise ValueError(
                f"{source}: the {what} was measured on another version of the file (run make bench, or set measure_scaling=True)"
            )
        d = load_domain(file)
        want = (n if n is not None else d.robots, len(d.rooms))
        have = (int(table["robots"].iat[i]), int(table["rooms"].iat[i]))
        if have != want:
            raise ValueError(
                f"{source}: the {what} is of {have[0]} robots x {have[1]} rooms; the file has {want[0]} x {want[1]}"
            )
        picked.append(i)
    return table.iloc[picked].reset_index(drop=True)
