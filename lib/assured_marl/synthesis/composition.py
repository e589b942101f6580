"""Compositional synthesis for larger teams and maps: partition the work, then verify the parts.

The joint AMDP grows exponentially with the team (see :mod:`.scaling`). The paper partitions
responsibilities between robots; here that partition is decided first, and each robot gets an
MDP of its own, so the cost grows with the number of candidate room sets, not with the joint
state space:

1. **Options.** For every set ``S`` of rooms a robot could own (reachable from the start
   through rooms of ``S``), build the robot's sub-model: the AMDP with one robot whose visit
   targets are 3 for the rooms of ``S`` and 0 elsewhere, and which may enter *only* the rooms of
   ``S``. Storm prices a few deterministic plans on it (weights on energy, risk and failure) and
   checks each: ``P(finished)``, expected risk, expected battery and battery on every run.
2. **Assignment.** A small MILP on HiGHS picks one option per robot so that the sets partition
   the rooms, minimising expected energy subject to: battery on every run within C2 for each
   robot, ``sum of risks <= C3`` and ``sum of log P(finished) >= log C1``.
3. **Guarantees compose exactly**, because a robot only ever touches the counters of its own
   rooms: energy and risk add, and ``P(all finish)`` is the product, since the robots' faults are
   independent and no robot's moves change what another can do. A robot may not pass through a
   room it does not own (that would spend another robot's visits); this is the explicit
   assumption that replaces a joint check of shared rooms, and it is why the compositional
   optimum can cost more than the monolithic one.
4. **Masks** are derived per robot on its sub-model (:func:`assured_marl.synthesis.masks.derive_mask`),
   with C1's and C3's slack split between the robots, and checked by Storm in the worst case;
   the composed worst case is ``prod Pmin_i`` and ``sum Rmax_i``.

Where the monolithic model still fits (2 and 3 robots), :func:`verify_on_monolithic` runs the
composed plans one robot after another on it and checks them with Storm: the numbers agree.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from assured_marl.abstraction.model import AMDP, build_amdp
from assured_marl.abstraction.prism import estimated_states
from assured_marl.domain import Domain
from assured_marl.synthesis.assignment import SHARE_MAX_STATES, Option, _price_all, assign, binding_bounds
from assured_marl.synthesis.column_generation import _Pricer, plan_probs
from assured_marl.synthesis.files import guarantee
from assured_marl.synthesis.masks import Mask, mask_to_json
from assured_marl.synthesis.policy_files import policy_to_json
from assured_marl.synthesis.robot_masks import derive_robot_masks
from assured_marl.synthesis.sub_domains import candidate_sets, quota_variants, sub_domain
from assured_marl.synthesis.team_columns import generate as generate_shares
from assured_marl.synthesis.verification import Values, verify_plan


@dataclass
class RobotPart:
    """A robot's share: its rooms, plan, values, and its verified mask."""

    robot: int
    option: Option
    amdp: AMDP | None = None
    plan: np.ndarray | None = None
    values: Values | None = None
    mask: Mask | None = None
    bounds: dict = field(default_factory=dict)


@dataclass
class Composition:
    """The result of :func:`compose`.

    Attributes:
        domain: The team's domain.
        status: ``"optimal"`` (best assignment among the options) or ``"infeasible"``.
        parts: One entry per robot (idle robots own no rooms).
        values: The composed values (P product, risk and energy sums, battery per robot).
        worst: The composed worst case of the per-robot masks.
        timings: Seconds per step; ``options`` counts the sub-models built.
        binding: Whether C1 and C3 shape the assignment (:func:`binding_bounds`).
    """

    domain: Domain
    status: str
    parts: list[RobotPart] = field(default_factory=list)
    values: dict = field(default_factory=dict)
    worst: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    options: int = 0
    sets: int = 0
    monolithic_check: dict | None = None
    column_generation: dict | None = None
    binding: dict | None = None

    @property
    def feasible(self) -> bool:
        """Whether an assignment meeting C1 to C3 was found."""
        return self.status == "optimal"

    @property
    def seconds(self) -> float:
        """Wall time of the compositional stage 2."""
        return self.timings.get("total", 0.0)

    @property
    def guarantee(self) -> dict | None:
        """The composed worst case of the per-robot masks and whether it meets C1 to C3."""
        return guarantee(self.worst, self.worst["meets"]) if self.worst else None

    def mask_json(self) -> dict | None:
        """``mask.json``: :func:`composition_mask_json`, with the :attr:`guarantee`."""
        return {**composition_mask_json(self), "guarantee": self.guarantee} if self.feasible else None

    def files(self) -> dict[str, dict]:
        """policy.json and mask.json when feasible (see :mod:`assured_marl.synthesis.files`)."""
        return {"policy.json": composition_policy_json(self), "mask.json": self.mask_json()} if self.feasible else {}

    def report(self) -> dict:
        """``report.json``: :func:`composition_report`."""
        return composition_report(self, self.monolithic_check)

    def partition(self) -> dict[str, dict[int, int]]:
        """Visits each robot makes to each room it serves."""
        return {f"robot_{p.robot}": dict(p.option.quota) for p in self.parts}


def compose(
    domain: Domain,
    *,
    max_rooms: int | None = None,
    min_rooms: int = 1,
    share: bool = False,
    workers: int | None = None,
    with_masks: bool = True,
    makespan_weight: float = 0.0,
    columns: str = "enumerate",
    through: bool = False,
) -> Composition:
    """Options, assignment, per-robot plans and masks, and the composed guarantees.

    With ``share``, a robot may also serve one room of its set in part, so that two robots can
    share a room (and pass through it) as in the paper's partition. ``makespan_weight`` moves
    the assignment's objective from the team's energy towards the busiest robot's (:func:`assign`).

    ``columns="generate"`` finds the shares by column generation (:mod:`.team_columns`) instead
    of enumerating room sets, and ``through`` lets a robot cross rooms it does not serve.
    """
    t0 = time.perf_counter()
    generated = {}
    t = time.perf_counter()
    if columns == "generate":
        options, generated = generate_shares(
            domain,
            lambda quotas: _price_all(domain, sorted(quotas), through, workers),
            makespan_weight=makespan_weight,
            fits=lambda quota: estimated_states(sub_domain(domain, quota, through)) <= SHARE_MAX_STATES,
            choose=lambda pool: assign(domain, pool, makespan_weight),
        )
        sets = generated["shares_priced"]
    elif columns == "enumerate":
        sets = candidate_sets(domain, max_rooms, min_rooms, through)
        quotas = [q for s in sets for q in quota_variants(domain, s, share)]
        t = time.perf_counter()
        options = [o for opts in _price_all(domain, quotas, through, workers) for o in opts]
        sets = len(sets)
    else:
        raise ValueError(f"columns: 'enumerate' or 'generate' (got {columns!r})")
    timings = {"candidate_sets": t - t0, "options": time.perf_counter() - t}
    t = time.perf_counter()
    chosen = assign(domain, options, makespan_weight)
    timings["assignment"] = time.perf_counter() - t
    t = time.perf_counter()
    binding = None if chosen is None else binding_bounds(domain, options, chosen, makespan_weight)
    timings["binding"] = time.perf_counter() - t
    out = Composition(
        domain,
        "infeasible" if chosen is None else "optimal",
        timings=timings,
        options=len(options),
        sets=sets,
        column_generation=generated or None,
        binding=binding,
    )
    if chosen is None:
        timings["total"] = time.perf_counter() - t0
        return out
    chosen = sorted(chosen, key=lambda o: (-len(o.rooms), o.quota))
    t = time.perf_counter()
    for r, o in enumerate(chosen, start=1):
        out.parts.append(_part(domain, r, o))
    timings["plans"] = time.perf_counter() - t
    out.values = _composed([p.values for p in out.parts], domain.robots)
    if with_masks:
        t = time.perf_counter()
        derive_robot_masks(domain, out)
        timings["masks"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    return out


def _part(domain: Domain, robot: int, o: Option) -> RobotPart:
    """Robot ``robot``'s sub-model for option ``o``, its plan and Storm's values of the plan."""
    amdp = build_amdp(sub_domain(domain, o.quota, o.through))
    plan = _Pricer(amdp).plan(o.weights)
    return RobotPart(robot, o, amdp, plan, verify_plan(amdp, plan))


def _composed(values: list[Values], robots: int) -> dict:
    per_run = [v.energy_per_run[0] for v in values] + [0.0] * (robots - len(values))
    expected = [v.energy_per_robot[0] for v in values] + [0.0] * (robots - len(values))
    # run one robot after another, the mission stopping at the first failure (how the joint
    # model counts): robot j's expectations are weighted by the earlier robots' success
    alive = np.cumprod([1.0] + [v.finished for v in values])[:-1]
    return {
        "finished": float(np.prod([v.finished for v in values])),
        "risk": float(sum(v.risk for v in values)),
        "energy": float(sum(v.energy for v in values)),
        "energy_max": float(max(expected, default=0.0)),  # the busiest robot: the makespan proxy
        "energy_per_robot": expected,
        "energy_per_run": per_run,
        "sequential": {
            "risk": float(sum(a * v.risk for a, v in zip(alive, values))),
            "energy": float(sum(a * v.energy for a, v in zip(alive, values))),
            "energy_per_robot": [float(a * v.energy_per_robot[0]) for a, v in zip(alive, values)]
            + [0.0] * (robots - len(values)),
        },
    }


# ------------------------------------------------------------------------------------ files


def composition_mask_json(comp: Composition) -> dict:
    """The per-robot masks in one file: ``{"domain", "mode": "composition", "robots": [{"robot",
    "rooms", "states": [{"state": {<sub-model variable>: value}, "allowed": [label]}]}]}``.
    Robot ``i``'s sub-model is single-robot, so its labels end in ``_1`` and its state uses
    ``r1``, ``e1`` and the counters of its own rooms."""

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
    return {"domain": comp.domain.name, "mode": "composition", "robots": robots}


def composition_policy_json(comp: Composition) -> dict:
    """``{"domain", "robots": [{"robot", "quota", "states": [...]}]}``: each robot's plan on its
    own sub-model, in ``policy.json``'s form."""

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
    plans priced, whether C1 and C3 bind (:func:`binding_bounds`), the check on the joint model,
    and timings."""
    return {
        "domain": comp.domain.name,
        "status": comp.status,
        "working_robots": len(comp.parts),
        "guarantee": comp.guarantee,
        "partition": comp.partition(),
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
        "binding": comp.binding,
        "monolithic_check": monolithic,
        "timings": comp.timings,
    }
