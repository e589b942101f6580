"""Stage 2: a policy that meets C1 to C3 at once while using as little battery as it can.

Storm computes the constrained optimum of ``multi(...)`` but returns no scheduler for it, so the
policy is synthesised here with a real LP solver (HiGHS) and Storm judges the result.

Two methods, chosen by measurement (see README, "Stage 2"):

* ``colgen`` (default): column generation. A small master LP mixes deterministic plans; Storm is
  the pricing oracle: for the master's dual prices it solves one single-objective query on the
  weighted reward ``energy + y_risk*risk + sum_i y_i*energy_i + y_fail*fail`` and returns a
  deterministic memoryless plan. The optimum is a mix of a few plans drawn once at the start of a
  run (this is how PRISM exports multi-objective strategies). Each plan is exported and checked on
  its own, and C2 can be enforced *on every run*: a mix meets it iff each plan in it does. Each
  delivered plan also meets C1 on its own, so that no plan in the mix gives up the mission.
* ``lp``: the occupation-measure LP over every (state, action) pair (:mod:`.occupation`). Exact
  and randomised-memoryless, but slow at the paper's size; kept as the cross-check.

The objective is expected energy plus ``risk_weight`` x expected risk (default 0: risk is a
constraint, and the Pareto front in :func:`assured_marl.synthesis.pareto.pareto_sweep` shows the trade-off explicitly).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import stormpy
from scipy.optimize import linprog

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP, parsed_properties, set_bits, with_rewards
from assured_marl.domain import Domain
from assured_marl.errors import SynthesisError
from assured_marl.synthesis.config import SynthesisConfig
from assured_marl.synthesis.infeasibility import diagnose_infeasibility
from assured_marl.synthesis.occupation import solve_occupation_lp
from assured_marl.synthesis.verification import Values, verify_plan, verify_randomised
from assured_marl.vocabulary import multi_objective_query

PATH_SLACK = 1e-6
"""Slack on a shortest-path bound on battery, for the tiny cost that keeps free moves in the graph."""

PRICE = "price"
"""The reward pricing builds on the fly: the weighted sum a column must beat."""


@dataclass
class Component:
    """One memoryless policy of a mix.

    Attributes:
        weight: Probability of drawing it at the start of a run.
        probs: Probability of each global choice of the sparse model (0/1 for a plan).
        values: Storm's values of this component alone.
    """

    weight: float
    probs: np.ndarray
    values: Values

    @property
    def deterministic(self) -> bool:
        """Whether the plan takes one action in every state."""
        return bool(np.all((self.probs < vocab.NEGLIGIBLE) | (self.probs > 1 - vocab.NEGLIGIBLE)))


@dataclass
class Synthesis:
    """The result of :func:`synthesise`.

    Attributes:
        domain: The domain, with the bounds used.
        status: ``"optimal"`` or ``"infeasible"``.
        method: The method used.
        components: The delivered mix (empty when infeasible).
        deterministic: The best single plan that meets every bound on its own, or None.
        predicted: The synthesis's own values of the mix (master LP or LP).
        verified: Storm's values of the mix (the weighted mean of each component's Storm values;
            the per-run battery reading is the maximum over components).
        relaxation: Optimum with C2 in expectation only (equals Storm's ``multi(...)`` value).
        storm_multi: Storm's numerical ``multi(...)`` value (None when not asked for).
        infeasibility: Which bounds fail and the best value of each, when infeasible.
        timings: Seconds per step.
        iterations: Pricing rounds.
    """

    domain: Domain
    status: str
    method: str
    components: list[Component] = field(default_factory=list)
    deterministic: Component | None = None
    predicted: dict = field(default_factory=dict)
    verified: Values | None = None
    relaxation: float | None = None
    storm_multi: float | None = None
    infeasibility: dict | None = None
    timings: dict = field(default_factory=dict)
    iterations: int = 0

    @property
    def feasible(self) -> bool:
        """Whether a policy meeting C1 to C3 was found."""
        return self.status == "optimal"

    def meets(self) -> dict[str, bool]:
        """C1 to C3 of the verified policy (empty when infeasible)."""
        return self.verified.meets(self.domain) if self.verified else {}


# --------------------------------------------------------------------------------- pricing


class _Pricer:
    """Storm as the pricing oracle: the deterministic plan minimising a weighted reward."""

    def __init__(self, amdp: AMDP):
        self.amdp = amdp
        names = [vocab.ENERGY, vocab.RISK, vocab.FAIL] + vocab.energy_rewards(amdp.domain.robots)
        self.vectors = {n: amdp.reward_vector(n) for n in names}
        self.prop = parsed_properties(vocab.total(PRICE, "min"))[0]
        self.calls = 0

    def weighted(self, weights: dict[str, float]) -> np.ndarray:
        """The reward of each choice that :meth:`plan` minimises for ``weights``."""
        return sum(weights.get(n, 0.0) * v for n, v in self.vectors.items())

    def plan(self, weights: dict[str, float], banned: np.ndarray | None = None) -> np.ndarray:
        """Global choice index per state of the optimal plan for ``weights``; ``banned`` choices
        are priced out of reach."""
        m = self.amdp.model
        w = self.weighted(weights)
        if banned is not None:
            w = np.where(banned, BANNED_COST, w)
        priced = with_rewards(m.transition_matrix, m.labeling, {PRICE: w.tolist()})
        res = stormpy.model_checking(priced, self.prop, extract_scheduler=True, environment=self.amdp.env)
        sch = res.get_scheduler()
        # a deterministic memoryless plan's support is one choice per state, in state order
        chosen = set_bits(sch.compute_action_support(m.nondeterministic_choice_indices))
        self.calls += 1
        if len(chosen) == m.nr_states:
            return chosen
        offsets = np.fromiter(
            (sch.get_choice(s).get_deterministic_choice() for s in range(m.nr_states)),
            dtype=np.int64,
            count=m.nr_states,
        )
        return self.amdp.row_groups[:-1] + offsets


def plan_probs(amdp: AMDP, choice: np.ndarray) -> np.ndarray:
    """A deterministic plan's choice probabilities (1 on its choices)."""
    probs = np.zeros(amdp.model.nr_choices)
    probs[choice] = 1.0
    return probs


# --------------------------------------------------------------------------------- master LP


@dataclass
class _Column:
    choice: np.ndarray
    values: Values

    def row(self, robots: int) -> np.ndarray:
        v = self.values
        return np.array([v.finished, v.risk, *v.energy_per_robot[:robots]])

    def per_run_ok(self, budget: float) -> bool:
        return vocab.C2.holds(max(self.values.energy_per_run), budget)

    def deliverable(self, d: Domain) -> bool:
        """Whether the plan may be drawn on its own: C2 on every run, and C1 by itself, so that
        no plan in a delivered mix gives up the mission (whichever plan is drawn meets C1)."""
        return self.per_run_ok(vocab.C2.bound(d)) and vocab.C1.met(d, self.values.finished)


BIG = 1e4  # cost of the artificial column that makes the first master feasible
BANNED_COST = 1e6  # price of a choice that no plan meeting C2 on every run can use


def _master(cols: list[_Column], domain: Domain, risk_weight: float):
    """Solve the master LP; returns (weights incl. artificial, duals, objective)."""
    n = domain.robots
    A = np.array([col.row(n) for col in cols]).T if cols else np.zeros((2 + n, 0))
    cost = np.array([col.values.energy + risk_weight * col.values.risk for col in cols])
    # artificial column: finishes surely, no risk, no battery, huge cost
    A = np.hstack([A, np.array([[1.0, 0.0] + [0.0] * n]).T])
    cost = np.append(cost, BIG)
    rows = vocab.upper_rows(domain, finished=A[0], risk=A[1], energy=A[2:])  # the order of _Column.row
    A_ub = np.vstack([a for a, _ in rows])
    b_ub = np.array([b for _, b in rows])
    res = linprog(
        cost, A_ub=A_ub, b_ub=b_ub, A_eq=np.ones((1, len(cost))), b_eq=[1.0], bounds=(0, None), method="highs"
    )
    if res.status != 0:  # cannot happen: the artificial column is always feasible
        raise RuntimeError(f"master LP: {res.message}")
    y = res.ineqlin.marginals  # <= 0 for <= rows
    mu = float(res.eqlin.marginals[0])
    duals = {"finished": -y[0], "risk": -y[1], "energy": [-v for v in y[2:]], "mu": mu}
    return res.x, duals, float(res.fun)


def _price_weights(
    duals: dict, risk_weight: float, n: int, penalty: np.ndarray | None = None, fail_penalty: float = 0.0
) -> dict[str, float]:
    w = {vocab.ENERGY: 1.0, vocab.RISK: risk_weight + duals["risk"], vocab.FAIL: duals["finished"] + fail_penalty}
    for i in range(n):
        w[vocab.energy_reward(i + 1)] = duals["energy"][i] + (0.0 if penalty is None else penalty[i])
    return w


def _reduced_cost(col: _Column, duals: dict, risk_weight: float) -> float:
    v = col.values
    return (
        v.energy
        + (risk_weight + duals["risk"]) * v.risk
        + sum(d * e for d, e in zip(duals["energy"], v.energy_per_robot))
        - duals["finished"] * v.finished
        - duals["mu"]
    )


def per_run_banned(amdp: AMDP, budget: float) -> np.ndarray:
    """Choices that no plan meeting C2 on every run can take on its failure-free run.

    For each robot, the cheapest battery use from the start to a state plus the choice plus the
    cheapest from its failure-free successor to the end (shortest paths over failure-free
    moves) is a lower bound on any such run; a choice whose bound exceeds the budget is banned.
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    P = amdp.matrix.tocsr()
    failed = amdp.state_mask(vocab.FAILED)
    done = amdp.state_mask(vocab.DONE)
    n = amdp.model.nr_states
    rows = np.repeat(np.arange(P.shape[0]), np.diff(P.indptr))
    ok = ~failed[P.indices] & ~done[amdp.choice_state[rows]]
    choice, succ = rows[ok], P.indices[ok]
    src = amdp.choice_state[choice]
    banned = np.zeros(P.shape[0], dtype=bool)
    eps = PATH_SLACK / 1000  # csgraph drops explicit zeros: robot i pays nothing when another robot moves
    sink = n  # one extra node joined to every done state, so "to the end" is one search
    for i in range(1, amdp.domain.robots + 1):
        r = amdp.reward_vector(vocab.energy_reward(i))[choice] + eps
        order = np.lexsort((r, succ, src))  # keep the cheapest of parallel choices
        keep = np.ones(len(order), dtype=bool)
        keep[1:] = (src[order][1:] != src[order][:-1]) | (succ[order][1:] != succ[order][:-1])
        o = order[keep]
        dn = np.flatnonzero(done)
        g = sp.csr_matrix(
            (
                np.concatenate([r[o], np.full(len(dn), eps)]),
                (np.concatenate([src[o], dn]), np.concatenate([succ[o], np.full(len(dn), sink)])),
            ),
            shape=(n + 1, n + 1),
        )
        to_reach = dijkstra(g, indices=amdp.initial_state)
        to_end = dijkstra(g.T.tocsr(), indices=sink)
        lower = to_reach[src] + r + to_end[succ]
        banned[choice[~vocab.C2.holds(lower, budget, PATH_SLACK)]] = True  # a run has far fewer than 1000 moves of eps
    return banned


def _column_generation(
    amdp: AMDP, d: Domain, cols: list[_Column], pricer: _Pricer, cfg: SynthesisConfig, *, only_per_run: bool
):
    """Price until no column improves the master. Returns (columns, weights, objective, rounds)."""
    budget = d.energy_budget
    penalty = np.zeros(d.robots)
    fail_penalty = 0.0
    banned = per_run_banned(amdp, budget) if only_per_run else None
    seen = {col.choice.tobytes() for col in cols}
    it = 0
    for it in range(1, cfg.max_iterations + 1):  # noqa: B007  the rounds taken are returned
        usable = [c for c in cols if c.deliverable(d)] if only_per_run else cols
        x, duals, obj = _master(usable, d, cfg.risk_weight)
        choice = pricer.plan(_price_weights(duals, cfg.risk_weight, d.robots, penalty, fail_penalty), banned)
        key = choice.tobytes()
        known = key in seen
        col = next((c for c in cols if c.choice.tobytes() == key), None) if known else None
        if col is None:
            col = _Column(choice, verify_plan(amdp, choice))
            cols.append(col)
            seen.add(key)
        if only_per_run and not col.deliverable(d):
            # The price led to a plan that drains a battery on some run, or that finishes less
            # often than C1 asks: make that robot's battery (or failing) dearer in the pricing
            # step (a Lagrangian heuristic) and try again.
            over = ~vocab.C2.holds(np.array(col.values.energy_per_run), budget)
            scale = max(1.0, max(duals["energy"]), duals["risk"], duals["finished"])
            penalty = np.where(over, np.maximum(2 * penalty, 0.01 * scale), penalty)
            if not vocab.C1.met(d, col.values.finished):
                fail_penalty = max(2 * fail_penalty, 0.01 * scale * d.total_visits)
            if max(penalty.max(), fail_penalty) > 1e3 * scale * max(1, d.total_visits):
                break
            continue
        if known or _reduced_cost(col, duals, cfg.risk_weight) >= -cfg.tolerance * max(1.0, abs(obj)):
            break
    usable = [c for c in cols if c.deliverable(d)] if only_per_run else cols
    x, duals, obj = _master(usable, d, cfg.risk_weight)
    return usable, x, obj, it


def _initial_columns(amdp: AMDP, pricer: _Pricer) -> list[_Column]:
    """A few plans that span the trade-offs: cheapest, safest, most reliable, balanced."""
    n = amdp.domain.robots
    seeds = [
        {vocab.ENERGY: 1.0, vocab.FAIL: 100.0},
        {vocab.ENERGY: 1.0, vocab.FAIL: 100.0, vocab.RISK: 100.0},
        {vocab.ENERGY: 0.01, vocab.FAIL: 1000.0},
        {
            vocab.ENERGY: 1.0,
            vocab.FAIL: 100.0,
            vocab.RISK: 30.0,
            **{vocab.energy_reward(i): 1.0 for i in range(1, n + 1)},
        },
    ]
    cols: list[_Column] = []
    for w in seeds:
        choice = pricer.plan(w)
        if all(choice.tobytes() != c.choice.tobytes() for c in cols):
            cols.append(_Column(choice, verify_plan(amdp, choice)))
    return cols


def _mix_values(components: list[Component], robots: int) -> Values:
    w = np.array([c.weight for c in components])
    vs = [c.values for c in components]
    return Values(
        finished=float(w @ [v.finished for v in vs]),
        risk=float(w @ [v.risk for v in vs]),
        energy=float(w @ [v.energy for v in vs]),
        energy_per_robot=[float(w @ [v.energy_per_robot[i] for v in vs]) for i in range(robots)],
        energy_per_run=[max(v.energy_per_run[i] for v in vs) for i in range(robots)],
    )


# --------------------------------------------------------------------------------- entry point


def synthesise(
    amdp: AMDP, config: SynthesisConfig | None = None, *, domain: Domain | None = None, compare_with_storm: bool = False
) -> Synthesis:
    """Synthesise a policy for ``domain``'s bounds (default: the AMDP's own domain).

    Args:
        amdp: The built AMDP. Bounds do not change the model, so one AMDP serves every bound.
        config: How to synthesise.
        domain: The same domain with other bounds (see :meth:`Domain.with_constraints`).
        compare_with_storm: Also ask Storm's numerical ``multi(...)`` for the relaxation's value.
    """
    cfg = config or SynthesisConfig()
    d = domain or amdp.domain
    if cfg.method not in ("colgen", "lp"):
        raise SynthesisError(f"method: must be 'colgen' or 'lp' (got {cfg.method!r})")
    t0 = time.perf_counter()
    out = _synthesise_lp(amdp, d, cfg) if cfg.method == "lp" else _synthesise_colgen(amdp, d, cfg)
    out.timings["synthesis"] = time.perf_counter() - t0
    if compare_with_storm:
        t = time.perf_counter()
        v = amdp.check(multi_objective_query(d))
        out.storm_multi = None if isinstance(v, bool) else v
        out.timings["storm_multi"] = time.perf_counter() - t
    if not out.feasible:
        t = time.perf_counter()
        out.infeasibility = {**diagnose_infeasibility(amdp, d), **(out.infeasibility or {})}
        out.timings["diagnosis"] = time.perf_counter() - t
    return out


def _synthesise_colgen(amdp: AMDP, d: Domain, cfg: SynthesisConfig) -> Synthesis:
    timings = {}
    t = time.perf_counter()
    pricer = _Pricer(amdp)
    cols = _initial_columns(amdp, pricer)
    timings["initial_columns"] = time.perf_counter() - t
    t = time.perf_counter()
    usable, x, obj, it = _column_generation(amdp, d, cols, pricer, cfg, only_per_run=False)
    timings["relaxation"] = time.perf_counter() - t
    artificial = x[-1]
    if artificial > cfg.tolerance:
        return Synthesis(d, "infeasible", "colgen", timings=timings, iterations=it)
    relaxation = obj
    budget = d.energy_budget
    it2 = 0
    if cfg.per_run_battery and any(x[k] > vocab.TOLERANCE and not c.deliverable(d) for k, c in enumerate(usable)):
        t = time.perf_counter()
        usable, x, obj, it2 = _column_generation(amdp, d, cols, pricer, cfg, only_per_run=True)
        timings["per_run"] = time.perf_counter() - t
        if x[-1] > cfg.tolerance:
            # the bounds hold in expectation, but no mix of plans found meets C2 on every run
            x_c2, _, _ = _master([c for c in cols if c.per_run_ok(budget)], d, cfg.risk_weight)
            failing = (
                ["C1 (every plan)"]
                if x_c2[-1] <= cfg.tolerance
                else [f"C2_{i} (every run)" for i in range(1, d.robots + 1)]
            )
            info = {
                "failing": failing,
                "kind": "by any mix of the plans found whose every plan meets C1 and C2 on every run (the bounds hold in expectation)",
                "relaxation": relaxation,
            }
            return Synthesis(
                d,
                "infeasible",
                "colgen",
                relaxation=relaxation,
                timings=timings,
                iterations=it + it2,
                infeasibility=info,
            )
    comps = [
        Component(float(w), plan_probs(amdp, c.choice), c.values) for w, c in zip(x[:-1], usable) if w > vocab.TOLERANCE
    ]
    total = sum(c.weight for c in comps)
    for c in comps:
        c.weight /= total
    verified = _mix_values(comps, d.robots)
    predicted = {"energy": obj, **{k: v for k, v in verified.as_dict().items() if k != "energy"}}
    det = _best_plan(cols, d)
    return Synthesis(
        d,
        "optimal",
        "colgen",
        components=comps,
        deterministic=Component(1.0, plan_probs(amdp, det.choice), det.values) if det else None,
        predicted=predicted,
        verified=verified,
        relaxation=relaxation,
        timings=timings,
        iterations=it + it2,
    )


def _best_plan(cols: list[_Column], d: Domain) -> _Column | None:
    ok = [c for c in cols if all(c.values.meets(d).values())]
    return min(ok, key=lambda c: c.values.energy) if ok else None


def _synthesise_lp(amdp: AMDP, d: Domain, cfg: SynthesisConfig) -> Synthesis:

    t = time.perf_counter()
    sol = solve_occupation_lp(amdp, d, risk_weight=cfg.risk_weight)
    timings = {"lp": time.perf_counter() - t, **sol.timings}
    if sol.status != "optimal":
        return Synthesis(d, "infeasible", "lp", timings=timings)
    t = time.perf_counter()
    verified = verify_randomised(amdp, sol.policy)
    timings["verification"] = time.perf_counter() - t
    comp = Component(1.0, sol.policy, verified)
    return Synthesis(
        d,
        "optimal",
        "lp",
        components=[comp],
        predicted=sol.predicted,
        verified=verified,
        relaxation=sol.objective,
        timings=timings,
    )
