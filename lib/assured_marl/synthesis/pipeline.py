"""Stage 2 end to end: synthesis, Storm's re-verification, the verified mask and the report.

The command line (``assured-marl synthesise``) and the notebooks both call :func:`run_stage2`
(joint model) or :func:`stage2_for` (joint or compositional, whichever fits), so the numbers
they show are the same. Both paths' results are written by one writer,
:func:`~assured_marl.synthesis.files.write_stage2`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import pandas as pd

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP, build_amdp, storm_environment
from assured_marl.abstraction.prism import DEFAULT_MAX_STATES, estimated_states
from assured_marl.domain import Domain
from assured_marl.synthesis import files
from assured_marl.synthesis.column_generation import Synthesis, synthesise
from assured_marl.synthesis.composition import WORKERS, compose
from assured_marl.synthesis.config import SynthesisConfig
from assured_marl.synthesis.masks import DEFAULT_MODE, Mask, derive_mask, expected_visits, mask_from_json, mask_to_json
from assured_marl.synthesis.policy_files import policy_to_json, rin_rto_lines
from assured_marl.synthesis.result import Stage2Result
from assured_marl.synthesis.robot_masks import check_composition_mask, verify_on_monolithic
from assured_marl.synthesis.verification import worst_case


def _shown(x: float) -> str:
    """A value as a user reads it: what the solvers leave below 1e-12 (2e-321 for a risk that is
    0) is 0, not a number that looks positive."""
    return "0" if abs(x) < 1e-12 else f"{x:.6g}"


def best_line(key: str, v: dict, robots: int) -> str:
    """What the infeasibility report says of one bound: its best value alone, and while C1 holds."""
    given = f", {_shown(v['best_given_C1'])} while C1 holds" if "best_given_C1" in v else ""
    if "least_on_a_finishing_run" not in v:
        return f"best alone {_shown(v['best'])}{given}"
    team, least = v["team_least_on_a_finishing_run"], v["least_on_a_finishing_run"]
    if team == float("inf"):
        return f"no run finishes the mission{given} (expected)"
    team_part = (
        f" (the team's least {_shown(team)}, so the busiest of {robots} robots uses at least {_shown(team / robots)})"
        if robots > 1
        else ""
    )
    return f"least on a run that finishes {_shown(least)}{team_part}{given} (expected)"


@dataclass
class Stage2(Stage2Result):
    """Everything stage 2 produces on the joint model: the joint path's :class:`~.result.Stage2Result`.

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

    path: ClassVar[str] = "joint"

    @property
    def feasible(self) -> bool:
        """Whether a policy meeting C1 to C3 was found."""
        return self.synthesis.feasible

    @property
    def status(self) -> str:
        """The solver's status (``"optimal"`` when feasible)."""
        return self.synthesis.status

    @property
    def timings(self) -> dict:
        """Seconds per step of synthesis, and stage 2's total."""
        return {**self.synthesis.timings, "stage2_total": self.seconds}

    @property
    def freedom(self) -> list[dict]:
        """The mask's freedom (one mask on this path)."""
        return [self.mask.freedom] if self.mask else []

    @property
    def guarantee(self) -> dict | None:
        """The mask's worst case (Storm) and whether it meets C1 to C3; None without a mask."""
        return files.worst_case_guarantee(self.domain, self.mask.worst) if self.mask else None

    def mask_json(self) -> dict | None:
        """``mask.json``: the mask, with its :attr:`guarantee`."""
        return {**mask_to_json(self.amdp, self.mask), "guarantee": self.guarantee} if self.mask else None

    @property
    def energy(self) -> float | None:
        """The policy's expected battery use by the team (Storm); None when infeasible."""
        return self.synthesis.verified.energy if self.synthesis.verified else None

    def plan_mask_json(self) -> dict | None:
        """The synthesised deterministic plan as a mask (one choice per state), in the
        ``mask.json`` format: executed under it, the simulator follows the plan exactly. None
        without a plan."""
        syn = self.synthesis
        if not syn.feasible or syn.deterministic is None or self.amdp is None:
            return None
        allowed = np.zeros(self.amdp.model.nr_choices, dtype=bool)
        allowed[plan_choices(syn.deterministic.probs)] = True
        return {**mask_to_json(self.amdp, Mask(allowed, "plan")), "mode": "plan"}

    @property
    def domain(self) -> Domain:
        """The domain stage 2 ran on."""
        return self.synthesis.domain

    @property
    def deterministic(self) -> bool:
        """Whether a deterministic plan meeting every bound was found (the plan the mask grew from)."""
        return self.synthesis.deterministic is not None

    def summary(self, deterministic: bool = False) -> list[str]:
        """What ``assured-marl synthesise`` prints on this path; with ``deterministic``, also the
        deterministic plan's energy against the randomised optimum."""
        syn = self.synthesis
        if not syn.feasible:
            info = syn.infeasibility or {}
            lines = [
                f"infeasible: no policy meets the bounds ({', '.join(info.get('failing', []))} cannot be met {info.get('kind', '')})"
            ]
            robots = sum(k.startswith("C2_") for k in info.get("best", {}))
            for k, v in info.get("best", {}).items():
                lines.append(f"  {k}: bound {_shown(v['bound'])}, {best_line(k, v, robots)}   [{v['query']}]")
            return lines
        lines = []
        if deterministic and syn.deterministic:
            lines.append(
                f"deterministic plan: energy {syn.deterministic.values.energy:.6g} against the randomised optimum {syn.verified.energy:.6g}"
            )
        check = (
            f"Storm's multi(...): {syn.storm_multi:.6g}"
            if syn.storm_multi is not None
            else "--storm-multi also asks Storm's multi(...)"
        )
        lines.append(
            f"policy: {len(syn.components)} plan(s) mixed at the start, P(finished) of each {[round(c.values.finished, 4) for c in syn.components]}; energy {syn.verified.energy:.6g} ({check})"
        )
        lines += _table_lines(self.table())
        if self.mask:
            f = self.mask.freedom
            lines.append(
                f"mask ({self.mask.mode}): {f['states']} states, {f['with_choice']} with a choice, mean {f['mean_actions']:.2f} actions, 10^{f['log10_plans']:.1f} plans inside"
            )
            lines.append(f"partition: {partition_summary(self.partition)}")
        return lines

    def table(self) -> pd.DataFrame:
        """C1 to C3: bound, the policy's value (Storm), the mask's worst case, pass or fail."""
        d = self.domain
        v = self.synthesis.verified
        w = self.mask.worst if self.mask else None
        readings = (
            ("expected", "energy_per_robot", vocab.at_most_total),
            ("every run", "energy_per_run", vocab.at_most_every_run),
        )
        rows = []  # (name, PCTL, bound record, bound, the policy's value, the mask's worst case)
        for b in vocab.BOUNDS:
            bound = b.bound(d)
            if b is vocab.C1:
                rows.append(
                    (b.name, vocab.at_least_reach(f"{bound:g}"), b, bound, *(x.finished if x else None for x in (v, w)))
                )
            elif b is vocab.C3:
                pctl = vocab.at_most_total(vocab.RISK, f"{bound:g}")
                rows.append((b.name, pctl, b, bound, *(x.risk if x else None for x in (v, w))))
            else:
                for i in range(d.robots):
                    for reading, field_name, pctl in readings:
                        values = [getattr(x, field_name)[i] if x else None for x in (v, w)]
                        name = f"{b.name} robot {i + 1} ({reading})"
                        rows.append((name, pctl(vocab.energy_reward(i + 1), f"{bound:g}"), b, bound, *values))

        def ok(x, b, bound):
            return None if x is None else bool(b.holds(x, bound))

        out = []
        for name, pctl, b, bound, pol, worst in rows:
            out.append(
                {
                    "constraint": name,
                    "PCTL": pctl,
                    "bound": bound,
                    "policy": pol,
                    "policy ok": ok(pol, b, bound),
                    "mask worst case": worst,
                    "mask ok": ok(worst, b, bound),
                }
            )
        return pd.DataFrame(out)

    def report(self) -> dict:
        """``report.json``: :func:`~.files.joint_report`."""
        return files.joint_report(self)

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


def _table_lines(df: pd.DataFrame) -> list[str]:
    """:meth:`Stage2.table` as aligned text."""

    def fmt(x):
        if x is None:
            return "-"
        if isinstance(x, bool):
            return "pass" if x else "FAIL"
        return f"{x:.6g}" if isinstance(x, float) else str(x)

    cols = ["constraint", "bound", "policy", "policy ok", "mask worst case", "mask ok"]
    rows = [[fmt(r[c]) for c in cols] for r in df.to_dict("records")]
    widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(cols)]
    return ["  ".join(c.ljust(w) for c, w in zip(cols, widths))] + [
        "  ".join(x.ljust(w) for x, w in zip(r, widths)) for r in rows
    ]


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
    config: SynthesisConfig | None = None,
    compare_with_storm: bool = False,
    makespan_weight: float = 0.0,
    freedom: float = 0.0,
    check_monolithic: bool = False,
    workers: int = WORKERS,
    cache: bool = True,
) -> Stage2Result:
    """Stage 2 on whichever path fits: the joint model when it can be built here (at most
    ``max_states`` estimated states), otherwise the compositional one.

    ``config``, ``mask_mode`` and ``compare_with_storm`` are the joint path's;
    ``makespan_weight``, ``freedom`` (:func:`~.composition.compose`) and ``check_monolithic`` (replay the composed plans on the joint model,
    :func:`~.robot_masks.verify_on_monolithic`) the compositional one's. ``cache`` lets the
    compositional path take column generation's result from ``build/stage2-cache/``
    (:mod:`.search_cache`; plans, values and masks are Storm's of this run either way).
    """
    if compositional is None:
        compositional = needs_composition(domain, max_states)
    if freedom and not compositional:
        raise ValueError(
            f"freedom: splits a team's budgets on the compositional path; {domain.name} takes the joint path"
        )
    if compositional:
        comp = compose(
            domain,
            workers=workers,
            makespan_weight=makespan_weight,
            freedom=freedom,
            cache=cache,
            **composition_limits(domain),
        )
        if comp.feasible and check_monolithic:
            amdp = build_amdp(domain, max_states=max_states)
            values, unmapped = verify_on_monolithic(amdp, comp)
            comp.monolithic_check = {"values": values.as_dict(), "unmapped_states": unmapped, "model": amdp.summary()}
        return comp
    amdp = build_amdp(domain, max_states=None)
    return run_stage2(amdp, domain, config, mask_mode=mask_mode, compare_with_storm=compare_with_storm)


def mask_worst_case(
    domain: Domain,
    data: dict,
    source: str = "<mask>",
    *,
    max_states: int | None = DEFAULT_MAX_STATES,
    sound: bool = False,
    exact: bool = False,
    amdp: AMDP | None = None,
) -> tuple[dict, dict[str, bool], str]:
    """Storm's worst case of a mask file read by :func:`~.files.read_mask`, on either path's
    form: a joint mask on the joint model (``amdp``, built if not given, with Storm's ``sound``
    or ``exact`` solvers if asked),
    a compositional one robot by robot (:func:`~.robot_masks.check_composition_mask`).

    Returns the worst case, :func:`~assured_marl.vocabulary.meets` of it, and what was checked
    (``"mask"`` or ``"compositional mask"``)."""
    if data.get("mode") == "composition":
        values, meets = check_composition_mask(domain, data, source)
        return values, meets, "compositional mask"
    if amdp is None:
        amdp = build_amdp(domain, max_states=max_states)
    if sound or exact:
        amdp.env = storm_environment(sound=sound, exact=exact)
    worst = worst_case(amdp, mask_from_json(amdp, data, source).allowed)
    return worst.as_dict(), worst.meets(domain), "mask"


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
