"""Stage 2 end to end: synthesis, Storm's re-verification, the verified mask and the report.

The command line (``assured-marl synthesise``) and the notebooks both call :func:`run_stage2`
(joint model) or :func:`stage2_for` (joint or compositional, whichever fits), so the numbers
they show are the same. Both paths' results are written by one writer,
:func:`~assured_marl.synthesis.files.write_stage2`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP, build_amdp
from assured_marl.abstraction.prism import DEFAULT_MAX_STATES, estimated_states
from assured_marl.domain import Domain
from assured_marl.synthesis.column_generation import Synthesis, SynthesisConfig, synthesise
from assured_marl.synthesis.composition import compose
from assured_marl.synthesis.files import guarantee, write_stage2
from assured_marl.synthesis.masks import DEFAULT_MODE, Mask, derive_mask, expected_visits, mask_to_json
from assured_marl.synthesis.policy_files import policy_to_json, rin_rto_lines


@dataclass
class Stage2:
    """Everything stage 2 produces.

    Attributes:
        synthesis: The synthesised policy and its values.
        mask: The verified mask (None when no feasible plan was found).
        partition: Expected visits of each robot to each room under the plan the mask grew from.
        seconds: Wall time of stage 2 (synthesis, verification, mask), not counting the build.
        amdp: The joint AMDP it was synthesised on.
    """

    synthesis: Synthesis
    mask: Mask | None = None
    partition: dict = field(default_factory=dict)
    seconds: float = 0.0
    amdp: AMDP | None = None

    @property
    def feasible(self) -> bool:
        """Whether a policy meeting C1 to C3 was found."""
        return self.synthesis.feasible

    @property
    def guarantee(self) -> dict | None:
        """The mask's worst case (Storm) and whether it meets C1 to C3; None without a mask."""
        return guarantee(self.mask.worst.as_dict(), self.mask.worst.meets(self.domain)) if self.mask else None

    def mask_json(self) -> dict | None:
        """``mask.json``: the mask, with its :attr:`guarantee`."""
        return {**mask_to_json(self.amdp, self.mask), "guarantee": self.guarantee} if self.mask else None

    @property
    def domain(self) -> Domain:
        """The domain stage 2 ran on."""
        return self.synthesis.domain

    def table(self) -> pd.DataFrame:
        """C1 to C3: bound, the policy's value (Storm), the mask's worst case, pass or fail."""
        d = self.domain
        v = self.synthesis.verified
        w = self.mask.worst if self.mask else None
        c = d.constraints
        rows = [
            (
                "C1",
                vocab.at_least_reach(f"{c.c1_finished:g}"),
                ">=",
                c.c1_finished,
                v.finished if v else None,
                w.finished if w else None,
            )
        ]
        readings = (
            ("expected", "energy_per_robot", vocab.at_most_total),
            ("every run", "energy_per_run", vocab.at_most_every_run),
        )
        for i in range(d.robots):
            for reading, field_name, pctl in readings:
                values = [getattr(x, field_name)[i] if x else None for x in (v, w)]
                rows.append(
                    (
                        f"C2 robot {i + 1} ({reading})",
                        pctl(vocab.energy_reward(i + 1), f"{d.energy_budget:g}"),
                        "<=",
                        d.energy_budget,
                        *values,
                    )
                )
        rows.append(
            (
                "C3",
                vocab.at_most_total(vocab.RISK, f"{c.c3_risk:g}"),
                "<=",
                c.c3_risk,
                v.risk if v else None,
                w.risk if w else None,
            )
        )

        def ok(x, op, bound):
            return None if x is None else (vocab.at_least(x, bound) if op == ">=" else vocab.at_most(x, bound))

        out = []
        for name, pctl, op, bound, pol, worst in rows:
            out.append(
                {
                    "constraint": name,
                    "PCTL": pctl,
                    "bound": bound,
                    "policy": pol,
                    "policy ok": ok(pol, op, bound),
                    "mask worst case": worst,
                    "mask ok": ok(worst, op, bound),
                }
            )
        return pd.DataFrame(out)

    def report(self) -> dict:
        """``report.json``: bounds; model size; status, method and column-generation iterations;
        the values predicted by the LP and verified by Storm; the relaxation with C2 in
        expectation (and Storm's ``multi(...)`` when asked); each plan of the mix with its weight
        and values; the deterministic plan; why it is infeasible, when it is; timings in seconds;
        and the mask's mode, worst case, freedom and refinement rounds, with the partition."""
        s = self.synthesis
        rep = {
            "domain": self.domain.name,
            "bounds": {
                "c1_finished": self.domain.constraints.c1_finished,
                "c2_battery": self.domain.constraints.c2_battery,
                "c3_risk": self.domain.constraints.c3_risk,
                "energy_budget": self.domain.energy_budget,
            },
            "model": self.amdp.summary(),
            "status": s.status,
            "method": s.method,
            "iterations": s.iterations,
            "predicted": s.predicted,
            "verified": s.verified.as_dict() if s.verified else None,
            "relaxation_expected_c2": s.relaxation,
            "storm_multi": s.storm_multi,
            "components": [
                {"weight": c.weight, "deterministic": c.deterministic, "values": c.values.as_dict()}
                for c in s.components
            ],
            "deterministic": s.deterministic.values.as_dict() if s.deterministic else None,
            "infeasibility": s.infeasibility,
            "timings": {**s.timings, "stage2_total": self.seconds},
        }
        if self.mask:
            rep["mask"] = {
                "mode": self.mask.mode,
                "worst_case": self.mask.worst.as_dict(),
                "freedom": self.mask.freedom,
                "refinement_rounds": self.mask.rounds,
                "timings": self.mask.timings,
            }
            rep["partition"] = self.partition
        return rep

    def files(self) -> dict[str, dict | str]:
        """policy.json, policy.txt and plan.json when feasible; mask.json when there is a mask."""
        s, amdp, out = self.synthesis, self.amdp, {}
        if s.feasible:
            out["policy.json"] = policy_to_json(amdp, [(c.weight, c.probs) for c in s.components])
            heaviest = max(s.components, key=lambda c: c.weight)
            out["policy.txt"] = "\n".join(rin_rto_lines(amdp, heaviest.probs)) + "\n"
            if s.deterministic:
                out["plan.json"] = policy_to_json(amdp, [(1.0, s.deterministic.probs)])
        if self.mask:
            out["mask.json"] = self.mask_json()
        return out

    def write(self, outdir: str | Path, *, force: bool = False) -> Path:
        """:func:`~assured_marl.synthesis.files.write_stage2` of this result."""
        return write_stage2(self, outdir, force=force)


def plan_choices(probs: np.ndarray) -> np.ndarray:
    """The global choice indices of a deterministic plan."""
    return np.flatnonzero(probs > 0.5)


def run_stage2(
    amdp: AMDP,
    domain: Domain | None = None,
    config: SynthesisConfig | None = None,
    *,
    mask_mode: str = DEFAULT_MODE,
    compare_with_storm: bool = True,
) -> Stage2:
    """Synthesise, re-verify with Storm, and derive and verify the mask."""
    t0 = time.perf_counter()
    syn = synthesise(amdp, config, domain=domain, compare_with_storm=compare_with_storm)
    out = Stage2(syn, amdp=amdp)
    if syn.feasible and syn.deterministic is not None:
        plan = plan_choices(syn.deterministic.probs)
        comps = [plan_choices(c.probs) for c in syn.components if c.deterministic]
        out.mask = derive_mask(amdp, plan, mask_mode, comps + [plan], domain=syn.domain)
        t = time.perf_counter()
        out.partition = expected_visits(amdp, plan)
        out.mask.timings["partition"] = time.perf_counter() - t
    out.seconds = time.perf_counter() - t0 - syn.timings.get("storm_multi", 0.0)
    return out


def partition_summary(partition: dict, threshold: float = 0.5) -> dict:
    """Which rooms each robot serves alone and which it shares (expected visits > threshold)."""
    serves = {r: {k for k, v in rooms.items() if v > threshold} for r, rooms in partition.items()}
    robots = list(serves)
    shared = set.intersection(*serves.values()) if serves else set()
    return {
        "sole": {r: sorted(serves[r] - set().union(*(serves[o] for o in robots if o != r))) for r in robots},
        "shared": sorted(shared),
    }


def needs_composition(domain: Domain, max_states: int | None = DEFAULT_MAX_STATES) -> bool:
    """Whether the joint model is too large to build here: its estimated state count is above
    ``max_states`` (see README, "Scale")."""
    return max_states is not None and estimated_states(domain) > max_states


def stage2_for(
    domain: Domain,
    *,
    compositional: bool | None = None,
    mask_mode: str = DEFAULT_MODE,
    max_states: int | None = DEFAULT_MAX_STATES,
):
    """Stage 2 on whichever path fits: the joint model when it can be built here, otherwise the
    compositional one. Both results have ``feasible``, ``guarantee``, ``mask_json()``,
    ``files()`` and ``report()``."""
    if compositional is None:
        compositional = needs_composition(domain)
    if compositional:
        return compose(domain, workers=2, **composition_limits(domain))

    return run_stage2(build_amdp(domain, max_states=None), domain, mask_mode=mask_mode, compare_with_storm=False)


def mask_for_learning(
    domain: Domain, *, compositional: bool | None = None, max_states: int | None = DEFAULT_MAX_STATES
) -> dict | None:
    """The verified mask, with its guarantee, for constrained learners: joint when the joint
    model fits, otherwise per robot. None when stage 2 is infeasible."""
    result = stage2_for(domain, compositional=compositional, max_states=max_states)
    return result.mask_json() if result.feasible else None


def composition_limits(domain: Domain) -> dict:
    """How the compositional path finds the robots' shares: on up to 6 rooms every room set is
    priced, with one room shared in part (the joint model can replay these plans, so the
    composition is checked against it); on larger maps the shares come from column generation,
    and a robot may pass through rooms it does not serve."""
    if len(domain.rooms) <= 6:
        return {"share": True}
    return {"columns": "generate", "through": True}
