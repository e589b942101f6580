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

The writer takes a :class:`~assured_marl.synthesis.result.Stage2Result` (either path), whose
JSON is built here too: :func:`guarantee` (both paths), :func:`joint_report`, and the
compositional :func:`composition_mask_json`, :func:`composition_policy_json` and
:func:`composition_report`. :func:`read_mask` is the one reader of ``mask.json`` and
:func:`read_policy_file` of ``policy.json``, with their checks. The readers import no Storm, so
the simulator can use them.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from assured_marl import vocabulary as vocab
from assured_marl.atomic import check_output_directory, replaced_directory, write_json, write_text

if TYPE_CHECKING:
    from assured_marl.domain import Domain
    from assured_marl.synthesis.composition import Composition
    from assured_marl.synthesis.pipeline import Stage2
    from assured_marl.synthesis.result import Stage2Result
    from assured_marl.synthesis.verification import Values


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


def read_mask(path: str | Path, domain: Domain | None = None) -> dict:
    """A ``mask.json`` (or the stage-2 folder holding one): the one reader of mask files.

    Checked to be a mask, not a policy, of either path's form, and, given the ``domain``, a mask
    of that domain as a whole (:func:`check_mask`)."""
    path = Path(path)
    if path.is_dir():
        path = path / "mask.json"
    return check_mask_data(read_json(path, "mask"), path, domain)


def check_mask_data(data: dict, source: str | Path = "<mask>", domain: Domain | None = None) -> dict:
    """The checks of :func:`read_mask` on a mask already parsed (a notebook's dict); given the
    ``domain``, also :func:`~assured_marl.synthesis.mask_checks.check_mask`, the mask checked
    whole against it."""
    if not isinstance(data, dict):
        raise Stage2FileError(f"{source}: not a mask file (got {type(data).__name__})")
    if "components" in data or any(isinstance(r, dict) and "actions" in r for r in data.get("states", [])):
        raise Stage2FileError(
            f"{source}: not a mask file: it is a policy (states carry 'actions', a mask's carry 'allowed')"
        )
    if data.get("mode") == "composition":
        if not isinstance(data.get("robots"), list):
            raise Stage2FileError(f"{source}: robots: expected a list of per-robot masks")
    elif not isinstance(data.get("states"), list) or not all(
        isinstance(r, dict) and "allowed" in r for r in data["states"]
    ):
        raise Stage2FileError(f"{source}: states: not a mask file (every state needs an 'allowed' list)")
    if domain is not None:
        # the mask as a whole against its domain, after parsing, before any use
        from assured_marl.synthesis.mask_checks import check_mask

        check_mask(data, domain, str(source))
    return data


def read_policy_file(path: str | Path) -> dict:
    """A ``policy.json`` (or the stage-2 folder holding one), checked to be a policy, not a mask:
    the one reader of policy files (:func:`~assured_marl.synthesis.policy_files.load_policy`
    turns it into choices on a model)."""
    path = Path(path)
    if path.is_dir():
        path = path / "policy.json"
    data = read_json(path, "policy")
    if "components" not in data and "robots" not in data:
        if any(isinstance(r, dict) and "allowed" in r for r in data.get("states", [])):
            raise Stage2FileError(
                f"{path}: not a policy file: it is a mask (states carry 'allowed', a policy's carry 'actions')"
            )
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
    policy = read_policy_file(folder / "policy.json") if (folder / "policy.json").exists() else None
    mask = read_mask(folder / "mask.json") if (folder / "mask.json").exists() else None
    return Stage2Files(folder, report, policy, mask)


def guarantee(
    domain: Domain,
    *,
    finished: float,
    risk: float,
    energy_per_run: Sequence[float],
    energy_expected: Sequence[float] | None = None,
) -> dict:
    """The ``guarantee`` a mask file carries, on either path: Storm's worst case inside the mask
    and ``meets`` of it, from :func:`~assured_marl.vocabulary.meets` (``C1``, ``C2_1``..``C2_n``
    and ``C3``; C2 also in expectation when ``energy_expected`` is given)."""
    meets = vocab.meets(
        domain, finished=finished, risk=risk, energy_expected=energy_expected, energy_per_run=energy_per_run
    )
    return {"finished": finished, "risk": risk, "energy_per_run": list(energy_per_run), "meets": meets}


def worst_case_guarantee(domain: Domain, worst: Values | None) -> dict | None:
    """:func:`guarantee` of a joint mask's worst case (C2 read both ways); None without one."""
    if not worst:
        return None
    return guarantee(
        domain,
        finished=worst.finished,
        risk=worst.risk,
        energy_per_run=worst.energy_per_run,
        energy_expected=worst.energy_per_robot,
    )


# ------------------------------------------------------------------------------------ the joint path's JSON


def bounds(domain: Domain) -> dict:
    """The bounds as ``report.json`` gives them, on either path: C1 to C3 and C2's budget."""
    return {
        **{b.field: getattr(domain.constraints, b.field) for b in vocab.BOUNDS},
        "energy_budget": vocab.C2.bound(domain),
    }


def joint_report(st: Stage2) -> dict:
    """``report.json`` of the joint path: bounds, team size and the mask's guarantee (as on the
    compositional path); model size; status, method and
    column-generation iterations; the values predicted by the LP and verified by Storm; the
    relaxation with C2 in expectation (and Storm's ``multi(...)`` when asked); each plan of the
    mix with its weight and values; the deterministic plan; why it is infeasible, when it is;
    timings in seconds; and the mask's mode, worst case, freedom and refinement rounds, with
    the partition."""
    s, d = st.synthesis, st.domain
    rep = {
        "domain": d.name,
        "bounds": bounds(d),
        "team": d.robots,
        "guarantee": st.guarantee,
        "model": st.amdp.summary(),
        "status": s.status,
        "method": s.method,
        "iterations": s.iterations,
        "predicted": s.predicted,
        "verified": s.verified.as_dict() if s.verified else None,
        "relaxation_expected_c2": s.relaxation,
        "storm_multi": s.storm_multi,
        "components": [
            {"weight": c.weight, "deterministic": c.deterministic, "values": c.values.as_dict()} for c in s.components
        ],
        "deterministic": s.deterministic.values.as_dict() if s.deterministic else None,
        "infeasibility": s.infeasibility,
        "timings": {**s.timings, "stage2_total": st.seconds},
    }
    if st.mask:
        rep["mask"] = {
            "mode": st.mask.mode,
            "worst_case": st.mask.worst.as_dict(),
            "freedom": st.mask.freedom,
            "refinement_rounds": st.mask.rounds,
            "timings": st.mask.timings,
        }
        rep["partition"] = st.partition
    return rep


# ------------------------------------------------------------------------------------ the compositional path's JSON


def composition_mask_json(comp: Composition) -> dict:
    """The per-robot masks in one file: ``{"domain", "mode": "composition", "robots": [{"robot",
    "rooms", "states": [{"state": {<sub-model variable>: value}, "allowed": [label]}]}]}``.
    Robot ``i``'s sub-model is single-robot, so its labels end in ``_1`` and its state uses
    ``r1``, ``e1`` and the counters of its own rooms."""
    from assured_marl.synthesis.masks import mask_to_json

    robots = []
    for p in comp.parts:
        robots.append(
            {
                "robot": p.robot,
                "rooms": sorted(p.option.rooms),
                "quota": {str(k): q for k, q in p.option.quota},
                "pass_through": p.option.through,
                "states": mask_to_json(p.amdp, p.mask)["states"],
            }
        )
    for r in range(len(comp.parts) + 1, comp.domain.robots + 1):
        robots.append({"robot": r, "rooms": [], "quota": {}, "states": []})
    from assured_marl.synthesis.mask_checks import model_fingerprint

    return {
        "domain": comp.domain.name,
        "domain_sha256": model_fingerprint(comp.domain),
        "mode": "composition",
        "robots": robots,
    }


def composition_policy_json(comp: Composition) -> dict:
    """``{"domain", "robots": [{"robot", "quota", "states": [...]}]}``: each robot's plan on its
    own sub-model, in ``policy.json``'s form."""
    from assured_marl.synthesis.column_generation import plan_probs
    from assured_marl.synthesis.policy_files import policy_to_json

    return {
        "domain": comp.domain.name,
        "robots": [
            {
                "robot": p.robot,
                "quota": {str(k): q for k, q in p.option.quota},
                **policy_to_json(p.amdp, [(1.0, plan_probs(p.amdp, p.plan))]),
            }
            for p in comp.parts
        ],
    }


def composition_report(comp: Composition, monolithic: dict | None = None) -> dict:
    """``report.json`` of the compositional path: status, the working robots, partition, composed
    values (total energy and the busiest robot's) and worst case with the composed guarantee,
    each robot's rooms and quota, values (P(finished), risk, expected energy and energy on every
    run), slack bounds, mask worst case, freedom and sub-model size, the number of room sets and
    plans priced, whether C1 and C3 bind (:func:`binding_bounds`, at the assignment's battery
    budget), the fraction of each budget kept out of the assignment (``compose``'s ``freedom``)
    and that budget, the check on the joint model, and timings."""
    return {
        "domain": comp.domain.name,
        "bounds": bounds(comp.domain),
        "team": comp.domain.robots,
        "status": comp.status,
        "working_robots": len(comp.parts),
        "guarantee": comp.guarantee,
        "partition": comp.partition,
        "values": comp.values,
        "worst_case": comp.worst,
        "robots": [
            {
                "robot": p.robot,
                "rooms": sorted(p.option.rooms),
                "quota": {str(k): q for k, q in p.option.quota},
                "finished": p.values.finished,
                "risk": p.values.risk,
                "energy": p.values.energy,
                "energy_per_run": p.values.energy_per_run[0],
                "values": p.values.as_dict(),
                "bounds": p.bounds,
                "mask_worst_case": p.mask.worst.as_dict() if p.mask else None,
                "freedom": p.mask.freedom if p.mask else None,
                "sub_model": p.amdp.summary(),
            }
            for p in comp.parts
        ],
        "sets": comp.sets,
        "options": comp.options,
        "column_generation": comp.column_generation,
        "binding": comp.binding,  # at the assignment's budget, below
        "battery_reserve": comp.battery_reserve,
        "assignment_energy_budget": (1.0 - comp.battery_reserve) * comp.domain.energy_budget,
        "monolithic_check": monolithic,
        "timings": comp.timings,
        # the search's result came from build/stage2-cache/ (its plans, values and masks are Storm's of this run)
        **({"search_cache": comp.cached_search} if getattr(comp, "cached_search", None) else {}),
    }
