"""Stage 2's output folder: the one writer and the one reader, for both stage-2 paths.

``assured-marl synthesise -o DIR`` writes, all or nothing:

==============  ==========================================================================
file            what it holds
==============  ==========================================================================
policy.json     the synthesised policy (a mix of plans; per robot on the compositional path)
policy.txt      the heaviest plan as the paper's ``rin_rto_id`` lines (joint path only)
plan.json       the deterministic plan the mask grew from (joint path only)
mask.json       the verified mask, with its ``guarantee``: Storm's worst case and C1 to C3
report.json     everything measured: bounds, model size, values, freedom, timings
==============  ==========================================================================

The writer takes any result with ``feasible``, ``files()`` and ``report()``
(:class:`~assured_marl.synthesis.pipeline.Stage2` and
:class:`~assured_marl.synthesis.composition.Composition`). The reader imports no Storm, so the
simulator can use it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from assured_marl.atomic import check_output_directory, replaced_directory, write_json, write_text


class Stage2Result(Protocol):
    """What both stage-2 paths return."""

    feasible: bool

    def files(self) -> dict[str, dict | str]:
        """The folder's files other than ``report.json``, by name (JSON as dicts)."""

    def report(self) -> dict:
        """``report.json``."""


class Stage2FileError(ValueError):
    """A stage-2 file that cannot be read (one line, naming the file)."""


def write_stage2(result: Stage2Result, outdir: str | Path, *, force: bool = False) -> Path:
    """Write ``result`` into ``outdir``; returns the path of its report.

    The folder is replaced atomically, and only if it holds nothing but an earlier stage-2
    result (or ``force``). An infeasible result never replaces a feasible one: its report goes
    beside the folder, as ``<outdir>.infeasible.json``, and the folder is left as it was.
    """
    outdir = Path(outdir)
    if not result.feasible and (outdir / "policy.json").exists():
        check_output_directory(outdir, force=force)
        return write_json(outdir.with_name(outdir.name + ".infeasible.json"), result.report())
    with replaced_directory(outdir, command="synthesise", force=force) as tmp:
        for name, content in result.files().items():
            if isinstance(content, str):
                write_text(tmp / name, content)
            else:
                write_json(tmp / name, content)
        write_json(tmp / "report.json", result.report())
    return outdir / "report.json"


def read_json(path: str | Path, what: str) -> dict:
    """A JSON object from ``path``, or a one-line :class:`Stage2FileError`."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise Stage2FileError(f"{path}: cannot read {what} ({str(exc).splitlines()[0][:100]})") from None
    except RecursionError:
        raise Stage2FileError(f"{path}: cannot read {what} (nested too deep)") from None
    if not isinstance(data, dict):
        raise Stage2FileError(f"{path}: not a {what} file (got {type(data).__name__})")
    return data


def read_mask(path: str | Path) -> dict:
    """A ``mask.json`` (or the stage-2 folder holding one), checked to be a mask, not a policy."""
    path = Path(path)
    if path.is_dir():
        path = path / "mask.json"
    data = read_json(path, "mask")
    if "components" in data or any(isinstance(r, dict) and "actions" in r for r in data.get("states", [])):
        raise Stage2FileError(
            f"{path}: not a mask file: it is a policy (states carry 'actions', a mask's carry 'allowed')"
        )
    if data.get("mode") == "composition":
        if not isinstance(data.get("robots"), list):
            raise Stage2FileError(f"{path}: robots: expected a list of per-robot masks")
        return data
    if not isinstance(data.get("states"), list) or not all(
        isinstance(r, dict) and "allowed" in r for r in data["states"]
    ):
        raise Stage2FileError(f"{path}: states: not a mask file (every state needs an 'allowed' list)")
    return data


@dataclass
class Stage2Files:
    """A stage-2 folder as read back.

    Attributes:
        folder: The folder.
        report: ``report.json``.
        policy: ``policy.json`` (None for an infeasible result).
        mask: ``mask.json`` (None for an infeasible result).
    """

    folder: Path
    report: dict
    policy: dict | None
    mask: dict | None

    @property
    def feasible(self) -> bool:
        """Whether stage 2 found a policy."""
        return self.policy is not None

    @property
    def guarantee(self) -> dict | None:
        """The mask's worst case and whether it meets C1 to C3, as stage 2 checked it."""
        return (self.mask or {}).get("guarantee")


def read_stage2(folder: str | Path) -> Stage2Files:
    """Read a folder written by :func:`write_stage2`."""
    folder = Path(folder)
    report = read_json(folder / "report.json", "stage-2 report")
    policy = read_json(folder / "policy.json", "policy") if (folder / "policy.json").exists() else None
    mask = read_mask(folder / "mask.json") if (folder / "mask.json").exists() else None
    return Stage2Files(folder, report, policy, mask)


def guarantee(worst: dict, meets: dict[str, bool]) -> dict:
    """The ``guarantee`` a mask file carries: Storm's worst case inside the mask and C1 to C3."""
    keep = ("finished", "risk", "energy_per_run")
    return {**{k: worst[k] for k in keep if k in worst}, "meets": dict(meets)}
