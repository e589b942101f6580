"""Compositional synthesis for larger teams and maps: partition the work, then verify the parts.

The joint AMDP grows exponentially with the team (see :mod:`.scaling`). The paper partitions
responsibilities between robots; here that partition is decided first, and each robot gets an
MDP of its own, so the cost grows with the number of candidate room sets, not with the joint
state space:

1. **Options** (:mod:`.sub_domains`, :mod:`.assignment`). For every share of the visits a
   robot could take (a set ``S`` of rooms, with one room served only in part when ``share``),
   build the robot's sub-model: the AMDP with one robot whose visit targets are its share and 0
   elsewhere. On maps of up to 6 rooms the robot may enter *only* the rooms of ``S`` (reachable
   from the start through them); on larger maps the shares come from column generation
   (:mod:`.team_columns`) and the robot may also pass through the rooms of its *corridor*
   (:func:`~.sub_domains.corridor`), counting only its own visits
   (:func:`~assured_marl.synthesis.pipeline.composition_limits`). Storm prices a few
   deterministic plans on it (weights on energy, risk and failure) and checks each:
   ``P(finished)``, expected risk, expected battery and battery on every run.
2. **Assignment** (:mod:`.assignment`). A small MILP on HiGHS picks one option per robot so that
   every room's visits are made exactly once, minimising expected energy subject to: battery on
   every run within C2 for each robot, ``sum of risks <= C3`` and
   ``sum of log P(finished) >= log C1``.
3. **Guarantees compose exactly**, because a robot only ever counts its own visits: energy and
   risk add, and ``P(all finish)`` is the product, since the robots' faults are independent and
   no robot's moves change what another can do. Where robots may not pass through rooms they do
   not serve, this is the explicit assumption that replaces a joint check of shared rooms, and
   it is why the compositional optimum can cost more than the monolithic one; where they may,
   each counts its own visits only, and the joint model cannot replay the plans.
4. **Masks** (:mod:`.robot_masks`) are derived per robot on its sub-model
   (:func:`assured_marl.synthesis.masks.derive_mask`), with C1's and C3's slack split between
   the robots, and checked by Storm in the worst case; the composed worst case is
   ``prod Pmin_i`` and ``sum Rmax_i``.

Where the monolithic model still fits (2 and 3 robots), :func:`~.robot_masks.verify_on_monolithic` runs the
composed plans one robot after another on it and checks them with Storm: the numbers agree.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.direct_build import build_share_amdp, plan_on, supports
from assured_marl.abstraction.model import AMDP, build_amdp
from assured_marl.abstraction.prism import estimated_states
from assured_marl.domain import Domain
from assured_marl.synthesis import files, search_cache
from assured_marl.synthesis.assignment import (
    SHARE_MAX_STATES,
    Option,
    _price_all,
    assign,
    binding_bounds,
    share_pricer,
)
from assured_marl.synthesis.column_generation import _Pricer
from assured_marl.synthesis.masks import Mask
from assured_marl.synthesis.result import Stage2Result
from assured_marl.synthesis.robot_masks import derive_robot_masks
from assured_marl.synthesis.sub_domains import candidate_sets, quota_variants, sub_domain
from assured_marl.synthesis.team_columns import generate as generate_shares
from assured_marl.synthesis.team_columns import team_objective
from assured_marl.synthesis.verification import Values, verify_plan

WORKERS = 2
"""Processes that price the shares when a caller names none (``stage2_for``, the command line,
:mod:`assured_marl.scaling`): the 2 cores this was measured on."""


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
class Composition(Stage2Result):
    """The result of :func:`compose`: the compositional path's :class:`~.result.Stage2Result`.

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
    battery_reserve: float = 0.0
    """``compose``'s ``freedom``: the fraction of each robot's C2 budget kept out of the assignment."""
    cached_search: str | None = None
    """The :mod:`.search_cache` entry that stood in for column generation (None: it ran)."""
    search_key: str | None = None
    """The :mod:`.search_cache` key of this search, when the cache was asked (hit or miss)."""

    @property
    def feasible(self) -> bool:
        """Whether an assignment meeting C1 to C3 was found."""
        return self.status == "optimal"

    @property
    def seconds(self) -> float:
        """Wall time of the compositional stage 2."""
        return self.timings.get("total", 0.0)

    path: ClassVar[str] = "compositional"

    @property
    def guarantee(self) -> dict | None:
        """The composed worst case of the per-robot masks and whether it meets C1 to C3."""
        w = self.worst
        return (
            files.guarantee(self.domain, finished=w["finished"], risk=w["risk"], energy_per_run=w["energy_per_run"])
            if w
            else None
        )

    @property
    def energy(self) -> float | None:
        """The team's expected battery use: the robots' plans' sum (None when infeasible)."""
        return self.values.get("energy")

    @property
    def amdp(self) -> None:
        """The joint model: never built on this path (each robot's sub-model is in :attr:`parts`)."""
        return None

    @property
    def partition(self) -> dict[str, dict[int, int]]:
        """Visits each robot makes to each room it serves."""
        return {f"robot_{p.robot}": dict(p.option.quota) for p in self.parts}

    @property
    def freedom(self) -> list[dict]:
        """Each working robot's mask freedom."""
        return [p.mask.freedom for p in self.parts if p.mask]

    def mask_json(self) -> dict | None:
        """``mask.json``: :func:`~.files.composition_mask_json`, with the :attr:`guarantee`."""
        return {**files.composition_mask_json(self), "guarantee": self.guarantee} if self.feasible else None

    def files(self) -> dict[str, dict]:
        """policy.json and mask.json when feasible (see :mod:`assured_marl.synthesis.files`)."""
        return (
            {"policy.json": files.composition_policy_json(self), "mask.json": self.mask_json()} if self.feasible else {}
        )

    def report(self) -> dict:
        """``report.json``: :func:`~.files.composition_report`."""
        return files.composition_report(self, self.monolithic_check)

    @property
    def deterministic(self) -> bool:
        """Each robot's plan is deterministic: True whenever the assignment is feasible."""
        return self.feasible

    def summary(self, deterministic: bool = False) -> list[str]:
        """What ``assured-marl synthesise`` prints on this path (each robot's plan is
        deterministic already, so ``deterministic`` adds nothing)."""
        d, v, w = self.domain, self.values, self.worst
        reserve = (
            f" with {self.battery_reserve:.0%} of each robot's battery budget kept out of the assignment (--freedom; "
            f"assigned plans within {(1 - self.battery_reserve) * d.energy_budget:.4g} of {d.energy_budget:g})"
            if self.battery_reserve
            else ""
        )
        if not self.feasible:
            return [
                f"infeasible: no assignment of rooms to robots among {self.options} plans meets the bounds{reserve}"
            ]
        lines = [
            f"compositional: {self.sets} shares, {self.options} plans priced by Storm; {len(self.parts)} of {d.robots} robots "
            f"at work, partition {self.partition}",
            f"  expected battery: team {v['energy']:.6g}, busiest robot {v['energy_max']:.6g}",
            f"  P(all finish) {v['finished']:.6g} (mask worst case {w['finished']:.6g}, bound {d.constraints.c1_finished:g})",
            f"  joint risk {v['risk']:.6g} (mask worst case {w['risk']:.6g}, bound {d.constraints.c3_risk:g})",
            f"  battery on every run {[round(x, 4) for x in v['energy_per_run']]} (mask worst case "
            f"{[round(x, 4) for x in w['energy_per_run']]}, budget {d.energy_budget:g}){reserve}",
        ]
        if self.monolithic_check:
            mono = self.monolithic_check
            lines.append(
                f"  on the joint model (robots one after another): {mono['values']}, unmapped states {mono['unmapped_states']}"
            )
        return lines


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
    freedom: float = 0.0,
    cache: bool = False,
) -> Composition:
    """Options, assignment, per-robot plans and masks, and the composed guarantees.

    With ``share``, a robot may also serve one room of its set in part, so that two robots can
    share a room (and pass through it) as in the paper's partition. ``makespan_weight`` moves
    the assignment's objective from the team's energy towards the busiest robot's (:func:`assign`).

    ``columns="generate"`` finds the shares by column generation (:mod:`.team_columns`) instead
    of enumerating room sets, and ``through`` lets a robot cross rooms it does not serve.

    ``freedom`` keeps that fraction of every robot's C2 budget out of the assignment: only a
    share whose plan uses at most ``(1 - freedom)`` of the budget on every run can be assigned,
    and the robot's mask (checked against the whole budget) may spend the rest on other moves.

    With ``cache``, column generation's result (the team's shares and the search's facts) is
    kept under a key of every input (:mod:`.search_cache`) and, when found, stands in for the
    search; each robot's plan, values and mask are still Storm's, built again here.
    """
    if not (isinstance(freedom, (int, float)) and 0.0 <= freedom < 1.0):
        raise ValueError(f"freedom: must be a fraction of the battery budget in [0, 1) (got {freedom!r})")
    assigned = _reserving(domain, freedom)
    t0 = time.perf_counter()
    entry = None
    if cache and columns == "generate" and with_masks:
        settings = {"makespan_weight": makespan_weight, "through": through, "freedom": freedom}
        entry = search_cache.key(domain, settings)
        found = search_cache.load(entry)
        if found is not None and _admissible(domain, assigned, found["chosen"], through):
            try:
                out = _finish(
                    domain,
                    found["chosen"],
                    with_masks=with_masks,
                    t0=t0,
                    timings={},
                    cached_search=entry,
                    search_key=entry,
                    options=found["options"],
                    sets=found["sets"],
                    column_generation=found["column_generation"],
                    binding=found["binding"],
                    battery_reserve=freedom,
                )
                if _upheld(assigned, out):
                    return out
            except Exception:  # noqa: BLE001 -- whatever an entry does wrong, the search runs instead
                pass
    generated = {}
    t = time.perf_counter()
    last: dict = {}  # the search's last MILP, on its final pool: the team, without solving it again

    def choose(pool: list) -> list | None:
        team = assign(assigned, pool, makespan_weight)
        last.update(pool=(id(pool), len(pool)), team=team)
        if team is not None and _cheaper(team, last.get("best"), makespan_weight):
            last["best"] = team  # a later MILP may stop at its time limit without a team
        return team

    if columns == "generate":
        with share_pricer(domain, through, workers) as price:
            options, generated = generate_shares(
                assigned,  # its pool and master LP admit only the shares the assignment can take
                lambda quotas: price(sorted(quotas)),
                makespan_weight=makespan_weight,
                fits=lambda quota: estimated_states(sub_domain(domain, quota, through)) <= SHARE_MAX_STATES,
                choose=choose,
                cover=lambda pool: assign(assigned, pool, makespan_weight, at_least=True),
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
    same_pool = last.get("pool") == (id(options), len(options))  # the pool only grows: its length tells
    chosen = last["team"] if same_pool else assign(assigned, options, makespan_weight)
    if last.get("best") is not None and (chosen is None or _cheaper(last["best"], chosen, makespan_weight)):
        chosen = last["best"]  # its shares are in the final pool too
    timings["assignment"] = time.perf_counter() - t
    t = time.perf_counter()
    binding = None if chosen is None else binding_bounds(assigned, options, chosen, makespan_weight)
    timings["binding"] = time.perf_counter() - t
    if entry is not None:
        search_cache.store(
            entry,
            chosen=chosen,
            options=len(options),
            sets=sets,
            column_generation=generated or None,
            binding=binding,
        )
    return _finish(
        domain,
        chosen,
        with_masks=with_masks,
        t0=t0,
        timings=timings,
        options=len(options),
        sets=sets,
        column_generation=generated or None,
        binding=binding,
        battery_reserve=freedom,
        search_key=entry,
    )


def _cheaper(team: list[Option], than: list[Option] | None, makespan_weight: float) -> bool:
    """Whether ``team``'s objective is below ``than``'s (beyond rounding), or there is no ``than``."""
    if than is None:
        return True
    a, b = team_objective(team, makespan_weight), team_objective(than, makespan_weight)
    return a < b - vocab.TOLERANCE * max(1.0, b)


def _admissible(domain: Domain, assigned: Domain, chosen: list[Option], through: bool) -> bool:
    """Whether a cached team is one the assignment could have chosen, before Storm builds
    anything: at most one share per robot, each of the domain's rooms only, within each room's
    visits, on the search's ``through``, each small enough to price (``SHARE_MAX_STATES``), and
    together covering every room's visits exactly."""
    rooms = set(domain.room_ids)
    if len(chosen) > assigned.robots:
        return False
    for o in chosen:
        if o.through != through or any(k not in rooms or q > assigned.visits_of(k) for k, q in o.quota):
            return False
    if any(estimated_states(sub_domain(domain, o.quota, o.through)) > SHARE_MAX_STATES for o in chosen):
        return False
    return all(sum(o.visits(r) for o in chosen) == assigned.visits_of(r) for r in assigned.room_ids)


def _upheld(assigned: Domain, out: Composition) -> bool:
    """Whether Storm's values of this run uphold a cached team: each share's priced values are
    Storm's (to :data:`AGREEMENT`), each robot's plan is within the assignment's battery budget
    (``assigned``, with ``freedom`` kept out), and the masks' composed worst case meets C1 to C3."""
    budget = assigned.energy_budget * (1.0 + 1e-9)
    for p in out.parts:
        o, v = p.option, p.values
        for priced, storm in (
            (o.finished, v.finished),
            (o.risk, v.risk),
            (o.energy, v.energy),
            (o.energy_per_run, v.energy_per_run[0]),
        ):
            if abs(priced - storm) > AGREEMENT * max(1.0, abs(storm)):
                return False
        if v.energy_per_run[0] > budget:
            return False
    return out.feasible and out.mask_ok is True


def _finish(domain: Domain, chosen: list | None, *, with_masks: bool, t0: float, timings: dict, **found) -> Composition:
    """The :class:`Composition` of team ``chosen`` (None: infeasible): each robot's sub-model,
    plan and values from Storm, and its mask."""
    out = Composition(domain, "infeasible" if chosen is None else "optimal", timings=timings, **found)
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


def _reserving(domain: Domain, freedom: float) -> Domain:
    """``domain`` with C2 tightened so that a plan leaves ``freedom`` of the battery budget
    unused: the budget ``(1 - c2) x capacity`` becomes ``(1 - freedom)`` of itself."""
    if freedom == 0.0:
        return domain
    c2 = 1.0 - (1.0 - freedom) * (1.0 - domain.constraints.c2_battery)
    return domain.with_constraints(c2=c2)


AGREEMENT = 1e-7
"""Largest difference, relative to the value's size, between a share's priced values and Storm's
values of the same plan on the model built from the share's PRISM text (solver precision is 1e-10)."""


def _part(domain: Domain, robot: int, o: Option) -> RobotPart:
    """Robot ``robot``'s sub-model for option ``o``, built from its PRISM text, its plan and
    Storm's values of the plan there.

    A share priced on a directly built model (:func:`~.assignment.share_model`) keeps the very
    plan it was priced with, carried over state by state, and Storm's values of it on the PRISM
    model must equal the priced ones: the assignment chose it for them.
    """
    sub = sub_domain(domain, o.quota, o.through)
    amdp = build_amdp(sub)
    if not supports(sub):
        plan = _Pricer(amdp).plan(o.weights)
        return RobotPart(robot, o, amdp, plan, verify_plan(amdp, plan))
    direct = build_share_amdp(sub)
    plan = plan_on(direct, _Pricer(direct).plan(o.weights), amdp)
    values = verify_plan(amdp, plan)
    priced = {"finished": o.finished, "risk": o.risk, "energy": o.energy, "energy_per_run": o.energy_per_run}
    storm = {
        "finished": values.finished,
        "risk": values.risk,
        "energy": values.energy,
        "energy_per_run": values.energy_per_run[0],
    }
    off = {k: (priced[k], storm[k]) for k in priced if abs(priced[k] - storm[k]) > AGREEMENT * max(1.0, abs(storm[k]))}
    if off:
        raise RuntimeError(f"robot {robot}'s share {dict(o.quota)}: priced and PRISM-built values differ: {off}")
    return RobotPart(robot, o, amdp, plan, values)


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
