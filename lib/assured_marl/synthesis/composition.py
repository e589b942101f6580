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

import heapq
import math
import time
from dataclasses import dataclass, field, replace
from itertools import combinations

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP, build_amdp
from assured_marl.abstraction.prism import estimated_states
from assured_marl.domain import Domain
from assured_marl.synthesis.column_generation import _Pricer, plan_probs
from assured_marl.synthesis.files import guarantee
from assured_marl.synthesis.mask_checks import check_complete, check_mask, model_fingerprint
from assured_marl.synthesis.masks import Mask, MaskError, derive_mask, mask_from_json, mask_to_json
from assured_marl.synthesis.policy_files import policy_to_json
from assured_marl.synthesis.team_columns import generate as generate_shares
from assured_marl.synthesis.team_columns import team_objective
from assured_marl.synthesis.verification import Values, verify_plan, worst_case
from assured_marl.workers import capped_workers, worker_pool

SHARE_MAX_STATES = 200_000
"""The largest sub-model (estimated states) column generation prices: a share as large as the
whole plant (one robot making nearly every visit of a 10-room map: about 16 M estimated states)
would cost what the composition exists to avoid, and Storm's build alone takes minutes there."""

WEIGHTS = (
    {vocab.ENERGY: 1.0, vocab.FAIL: 100.0},
    {vocab.ENERGY: 1.0, vocab.FAIL: 100.0, vocab.RISK: 30.0},
    {vocab.ENERGY: 1.0, vocab.FAIL: 300.0, vocab.RISK: 100.0},
    {vocab.ENERGY: 1.0, vocab.FAIL: 1000.0, vocab.RISK: 300.0},
)
"""Pricing weights of the options for each room set: cheapest, then safer and more reliable."""


@dataclass
class Option:
    """One robot's plan for one share of the visits, with Storm's values of it on the robot's
    sub-model. ``quota`` maps each room the robot serves to how many of its visits it makes."""

    quota: tuple[tuple[int, int], ...]
    finished: float
    risk: float
    energy: float
    energy_per_run: float
    weights: dict
    through: bool = False
    """Whether the robot may pass through rooms it does not serve (its sub-model's ``pass_through``)."""

    @property
    def rooms(self) -> frozenset[int]:
        """The rooms the option serves."""
        return frozenset(k for k, q in self.quota if q > 0)

    def visits(self, room: int) -> int:
        """The visits the option makes to ``room``."""
        return dict(self.quota).get(room, 0)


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


# ------------------------------------------------------------------------------------ sub-models


def sub_domain(domain: Domain, quota, through: bool = False) -> Domain:
    """One robot with a share of the visits (``{room: visits}``, or a set of rooms it owns
    whole): it must make them and, unless ``through``, may enter no other room; with
    ``through`` it may cross the rooms of its :func:`corridor`."""
    share = dict(quota) if not isinstance(quota, (set, frozenset)) else {k: domain.visits for k in quota}
    served = frozenset(k for k, q in share.items() if q > 0)
    return domain.with_(
        robots=1,
        quota=tuple((k, share.get(k, 0)) for k in domain.room_ids),
        pass_through=through,
        through_rooms=tuple(sorted(corridor(domain, served) - served)) if through else None,
    )


def _cheapest_paths(domain: Domain, source: int, avoid: frozenset[int] = frozenset()) -> dict[int, list[int]]:
    """Dijkstra by energy from ``source``: a cheapest path (its rooms) to every room reached,
    entering no room of ``avoid`` on the way (a path may still end in one)."""
    best, paths, todo = {source: 0.0}, {source: [source]}, [(0.0, source)]
    while todo:
        cost, r = heapq.heappop(todo)
        if cost > best[r] or (r in avoid and r != source):
            continue
        for m in domain.moves_from(r):
            c = cost + m.energy
            if c < best.get(m.dst, math.inf) - 1e-12:
                best[m.dst], paths[m.dst] = c, paths[r] + [m.dst]
                heapq.heappush(todo, (c, m.dst))
    return paths


def corridor(domain: Domain, served: frozenset[int]) -> frozenset[int]:
    """The rooms a robot serving ``served`` may cross: a cheapest path between the start and
    every served room and between every two served rooms (also one around the radioactive
    rooms, to trade energy for risk), and every neighbour of a served room (to leave it and come
    back for its next visit). A heuristic: rooms off every such path would only lengthen a
    plan, and leaving them out keeps the sub-model a fraction of the map."""
    ends = sorted(served | {domain.start})
    rad = frozenset(domain.radioactive)
    out = set(ends) | {m.dst for r in served for m in domain.moves_from(r)}
    for a in ends:
        for avoid in (frozenset(), rad):
            paths = _cheapest_paths(domain, a, avoid)
            for b in ends:
                out.update(paths.get(b, ()))
    return frozenset(out)


def quota_variants(domain: Domain, rooms: frozenset[int], share: bool) -> list[tuple[tuple[int, int], ...]]:
    """The shares of a room set: every room whole, and, with ``share``, one room of the set
    served only in part (1 .. visits-1 of its visits), the rest left to another robot."""
    base = {k: domain.visits for k in rooms}
    out = [tuple(sorted(base.items()))]
    if share:
        for k in sorted(rooms):
            for q in range(1, domain.visits):
                out.append(tuple(sorted({**base, k: q}.items())))
    return out


def reachable_through(domain: Domain, rooms: frozenset[int]) -> bool:
    """Whether a robot starting in the start room can reach every room of ``rooms`` entering
    only rooms of ``rooms``."""
    seen, todo = {domain.start}, [domain.start]
    while todo:
        r = todo.pop()
        for m in domain.moves_from(r):
            if m.dst in rooms and m.dst not in seen:
                seen.add(m.dst)
                todo.append(m.dst)
    return rooms <= seen


def candidate_sets(
    domain: Domain, max_rooms: int | None = None, min_rooms: int = 1, through: bool = False
) -> list[frozenset[int]]:
    """Room sets a robot could own, of a bounded size: reachable through themselves, or any set
    when the robot may pass ``through`` other rooms."""
    ids = domain.room_ids
    top = min(len(ids), max_rooms or len(ids))
    out = []
    for k in range(min_rooms, top + 1):
        for combo in combinations(ids, k):
            s = frozenset(combo)
            if through or reachable_through(domain, s):
                out.append(s)
    return out


def options_for(domain: Domain, quota, through: bool = False) -> list[Option]:
    """Storm's plans for one share of the visits (run in a worker process; returns plain values)."""

    amdp = build_amdp(sub_domain(domain, quota, through))
    quota = tuple(sorted(dict(quota).items()))
    pricer = _Pricer(amdp)
    out, seen = [], set()
    for w in WEIGHTS:
        choice = pricer.plan(w)
        key = choice.tobytes()
        if key in seen:
            continue
        seen.add(key)
        v = verify_plan(amdp, choice)
        if v.finished <= 0.0:
            continue
        out.append(Option(quota, v.finished, v.risk, v.energy, v.energy_per_run[0], w, through))
    return out


def _price_all(domain: Domain, quotas: list, through: bool, workers: int | None) -> list[list[Option]]:
    """:func:`options_for` of every share, in a process pool when ``workers > 1``."""
    if workers and workers > 1 and len(quotas) > 1:
        with worker_pool(capped_workers(workers)) as ex:
            chunk = max(1, len(quotas) // (4 * workers))
            return list(ex.map(options_for, [domain] * len(quotas), quotas, [through] * len(quotas), chunksize=chunk))
    return [options_for(domain, q, through) for q in quotas]


# ------------------------------------------------------------------------------------ assignment


def _log(p: float) -> float:
    """``log p``, with ``log 0 = -inf`` (a bound C1 = 0 asks nothing)."""
    return math.log(p) if p > 0 else -np.inf


def assign(domain: Domain, options: list[Option], makespan_weight: float = 0.0) -> list[Option] | None:
    """The MILP: one option per working robot, rooms covered exactly once, bounds composed.

    The objective is ``(1 - w) x total expected energy + w x the largest robot's expected
    energy`` with ``w = makespan_weight``: 0 (the default) minimises the team's battery, 1 the
    busiest robot's, a proxy for the patrol's makespan. The largest energy is a variable ``M``
    with ``M >= energy_o x z_o`` for every option ``o``.
    """
    if not 0.0 <= makespan_weight <= 1.0:
        raise ValueError(f"makespan_weight: must be in [0, 1] (got {makespan_weight})")
    c = domain.constraints
    ok = [o for o in options if vocab.at_most(o.energy_per_run, domain.energy_budget)]
    if not ok:
        return None
    ids = domain.room_ids
    n = len(ok)
    energy = np.array([o.energy for o in ok])
    cover = np.array([[float(o.visits(k)) for o in ok] for k in ids])
    rows = [
        (cover, domain.visits, domain.visits),  # every visit made by exactly one robot
        (np.ones((1, n)), 0.0, domain.robots),  # at most one set per robot
        (np.array([[o.risk for o in ok]]), -np.inf, c.c3_risk),  # risks add
        (np.array([[math.log(o.finished) for o in ok]]), _log(c.c1_finished), np.inf),  # P multiplies
    ]
    # the last variable is M, the largest chosen energy: energy_o z_o - M <= 0
    cons = [LinearConstraint(np.hstack([a, np.zeros((a.shape[0], 1))]), lo, hi) for a, lo, hi in rows]
    cons.append(LinearConstraint(np.hstack([np.diag(energy), -np.ones((n, 1))]), -np.inf, 0.0))
    res = milp(
        np.append((1.0 - makespan_weight) * energy, makespan_weight),
        constraints=cons,
        integrality=np.append(np.ones(n), 0),
        bounds=Bounds(np.zeros(n + 1), np.append(np.ones(n), np.inf)),
        options={"time_limit": 60},
    )
    if res.x is None or res.status not in (0,):
        return None
    return [o for o, z in zip(ok, res.x[:n]) if z > 0.5]


def binding_bounds(domain: Domain, options: list[Option], chosen: list[Option], makespan_weight: float = 0.0) -> dict:
    """Whether C1 and C3 shape the assignment: the MILP again over the same options, once
    without C1 and once without C3. A bound binds when dropping it lowers the objective. The
    options are kept fixed, so the comparison is exact for them (a new search could price other
    shares and land elsewhere)."""
    value = team_objective(chosen, makespan_weight)
    c = domain.constraints
    out: dict = {"objective": value}
    for key, bounds in (("C1", replace(c, c1_finished=0.0)), ("C3", replace(c, c3_risk=math.inf))):
        alt = assign(domain.with_(constraints=bounds), options, makespan_weight)
        without = None if alt is None else team_objective(alt, makespan_weight)
        out[key] = {
            "objective_without": without,
            "binds": None if without is None else bool(without < value - vocab.TOLERANCE * max(1.0, value)),
        }
    return out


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
        _masks(domain, out)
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


def _masks(domain: Domain, comp: Composition) -> None:
    """Per-robot masks with C1's and C3's slack shared equally between the working robots."""
    c = domain.constraints
    parts = comp.parts
    k = len(parts)
    risk_slack = c.c3_risk - sum(p.values.risk for p in parts)
    log_slack = _log(c.c1_finished) - sum(math.log(p.values.finished) for p in parts)  # C1 = 0: no slack to share
    for p in parts:
        c1 = p.values.finished * math.exp(log_slack / k)
        c3 = p.values.risk + risk_slack / k
        p.bounds = {"c1_finished": c1, "c3_risk": c3}
        d = p.amdp.domain.with_constraints(c1=min(1.0, c1), c3=max(0.0, c3))
        p.mask = derive_mask(p.amdp, p.plan, "certified", domain=d)
    worst = [p.mask.worst for p in parts]
    finished, risk = float(np.prod([w.finished for w in worst])), float(sum(w.risk for w in worst))
    per_run = [w.energy_per_run[0] for w in worst] + [0.0] * (domain.robots - k)
    meets = vocab.meets(domain, finished=finished, risk=risk, energy_per_run=per_run)
    comp.worst = {
        "finished": finished,
        "risk": risk,
        "energy_per_run": per_run,
        "meets": {
            "C1": meets["C1"],
            "C3": meets["C3"],
            "C2": all(v for key, v in meets.items() if key.startswith("C2")),
        },
        "states_with_choice": [p.mask.freedom.get("with_choice", 0) for p in parts],
    }


# ------------------------------------------------------------------------------------ monolithic check


def verify_on_monolithic(amdp: AMDP, comp: Composition) -> tuple[Values, int]:
    """Run the composed plans one robot after another on the joint AMDP and check with Storm.

    Returns Storm's values and the number of joint states where a robot's plan had no joint
    counterpart (0 means the composed plan is exactly a joint plan). Plans that pass through
    rooms they do not serve count their own visits only, which the joint model's shared counters
    cannot replay, so they are refused.
    """
    if any(p.option.through for p in comp.parts):
        raise ValueError(
            "verify_on_monolithic: pass-through plans count their own visits; the joint model cannot replay them"
        )
    d = amdp.domain
    labels = amdp.choice_labels
    groups = amdp.row_groups
    P = amdp.matrix
    done = amdp.state_mask(vocab.DONE)
    sub_choice = []
    for part in comp.parts:
        sa = part.amdp
        # Storm leaves constant variables (rooms the robot does not own) out of its valuations
        table = {
            tuple(sorted(sa.valuation(int(s)).items())): sa.choice_labels[int(part.plan[s])]
            for s in range(sa.model.nr_states)
        }
        sub_choice.append((set(sa.valuation(0)), table))
    choice = np.full(amdp.model.nr_states, -1, dtype=np.int64)
    unmapped = 0
    todo, seen = [amdp.initial_state], {amdp.initial_state}
    while todo:
        s = todo.pop()
        lo, hi = groups[s], groups[s + 1]
        choice[s] = lo
        if not done[s]:
            val = amdp.valuation(int(s))
            c = _joint_choice(d, comp, sub_choice, val, labels, lo, hi)
            if c is None:
                unmapped += 1
            else:
                choice[s] = c
        row = P.getrow(choice[s])
        for t in row.indices:
            if t not in seen:
                seen.add(int(t))
                todo.append(int(t))
    for s in np.flatnonzero(choice < 0):
        choice[s] = groups[s]
    return verify_plan(amdp, choice), unmapped


def _joint_choice(d: Domain, comp: Composition, sub_choice, val: dict, labels, lo: int, hi: int):
    rad = set(d.radioactive)
    before = {k: 0 for k in d.room_ids}  # visits made by the robots that went first (all done)
    for j, part in enumerate(comp.parts, start=1):
        q = dict(part.option.quota)
        own = {k: min(q.get(k, 0), max(0, val[vocab.visits_var(k)] - before[k])) for k in d.room_ids}
        finished = all(own[k] >= q.get(k, 0) for k in d.room_ids) and val[vocab.robot_var(j)] not in rad
        if finished:
            for k in d.room_ids:
                before[k] += q.get(k, 0)
            continue
        sub_val = {vocab.FAILED: 0, "r1": val[vocab.robot_var(j)], **{vocab.visits_var(k): own[k] for k in d.room_ids}}
        if d.radioactive:
            sub_val[vocab.entry_var(1)] = val[vocab.entry_var(j)]
        keys, table = sub_choice[j - 1]
        label = table.get(tuple(sorted((k, v) for k, v in sub_val.items() if k in keys)))
        if label is None or not label.endswith("_1"):
            return None
        want = label[: -len("_1")] + f"_{j}"
        for c in range(lo, hi):
            if labels[c] == want:
                return c
        return None
    return None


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
    return {
        "domain": comp.domain.name,
        "domain_sha256": model_fingerprint(comp.domain),
        "mode": "composition",
        "robots": robots,
    }


def check_composition_mask(domain: Domain, data: dict, source: str = "<mask>") -> tuple[dict, dict[str, bool]]:
    """Storm's worst case of a compositional ``mask.json``, without the joint model.

    Each robot's mask is checked on its own sub-model (built from its quota), and the worst cases
    compose as in :func:`compose`: P(finished) multiplies, risk adds, each robot's battery is its
    own. Returns the composed worst case and :func:`~assured_marl.vocabulary.meets` of it.
    """
    check_mask(data, domain, source)  # every robot once, quotas that serve every room, no empty mask
    finished, risk, per_run = 1.0, 0.0, [0.0] * domain.robots
    for j, robot in enumerate(data["robots"]):
        if not robot.get("quota"):
            continue  # an idle robot: it owns no rooms (and check_mask saw that its mask is empty)
        try:
            i = int(robot["robot"])
            quota = {int(k): int(q) for k, q in robot["quota"].items()}
        except (KeyError, TypeError, ValueError, AttributeError):
            raise MaskError(f"{source}: robots[{j}]: needs 'robot' and 'quota' ({{room: visits}})") from None
        if not 1 <= i <= domain.robots or not set(quota) <= set(domain.room_ids):
            raise MaskError(
                f"{source}: robots[{j}]: robot or rooms not in this domain (got robot {i}, rooms {sorted(quota)})"
            )
        through = robot.get("pass_through", False)
        if not isinstance(through, bool):
            raise MaskError(f"{source}: robots[{j}].pass_through: must be true or false (got {through!r:.100})")
        amdp = build_amdp(sub_domain(domain, quota, through))
        allowed = mask_from_json(amdp, {"states": robot["states"]}, f"{source}: robots[{j}]").allowed
        check_complete(amdp, allowed, robot["states"], source, f"robots[{j}].states")
        worst = worst_case(amdp, allowed)
        finished *= worst.finished
        risk += worst.risk
        per_run[i - 1] = worst.energy_per_run[0]
    values = {"finished": finished, "risk": risk, "energy_per_run": per_run}
    return values, vocab.meets(domain, finished=finished, risk=risk, energy_per_run=per_run)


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
