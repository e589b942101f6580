"""The best deterministic memoryless policy as one MILP on HiGHS: an independent cross-check of
column generation's deterministic plan, used by the tests only (it is slow beyond toy models)."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP, with_rewards
from assured_marl.domain import Domain
from assured_marl.synthesis.occupation import LPSolution, _predicted, _rows, build_lp
from scipy.optimize import Bounds, LinearConstraint, milp


def solve_deterministic_milp(
    amdp: AMDP, d: Domain, *, time_limit: float = 60.0, visits_bound: float | None = None
) -> LPSolution:
    """The best deterministic memoryless policy, C2 on every run, as a MILP on HiGHS.

    Binary ``delta[c]`` picks one choice per transient state; ``x[c] <= M delta[c]`` ties the
    occupation measure to it (M bounds the expected visits of a state). The per-run battery is the
    plan's nominal run, where no failure happens: ``y`` is a unit flow on the failure-free
    successors restricted to the chosen choices, and ``sum y energy_i <= budget``.
    """
    t = time.perf_counter()
    lp = build_lp(amdp)
    A_ub, b_ub = _rows(lp, d)
    n = len(lp.choices)
    m_rows = lp.A_eq.shape[0]
    failed = amdp.state_mask(vocab.FAILED)
    P = amdp.matrix[lp.choices]
    # failure-free successor of each choice (every command has exactly one), as a 0/1 matrix
    Pn = P.multiply(~failed[np.newaxis, :]).tocsr()
    Pn.data[:] = 1.0
    cs = amdp.choice_state[lp.choices]
    done = amdp.state_mask(vocab.DONE)
    transient = np.flatnonzero(~done)
    row_of = -np.ones(amdp.model.nr_states, dtype=np.int64)
    row_of[transient] = np.arange(len(transient))
    out = sp.csr_matrix((np.ones(n), (row_of[cs], np.arange(n))), shape=(m_rows, n))
    A_y = (out - Pn[:, transient].T).tocsr()
    M = visits_bound if visits_bound is not None else _visits_bound(amdp)
    eye = sp.identity(n, format="csr")
    Z = sp.csr_matrix((m_rows, n))
    robots = vocab.energy_rewards(d.robots)
    cons = [
        LinearConstraint(sp.hstack([lp.A_eq, Z, Z]), lp.b_eq, lp.b_eq),  # x flow
        LinearConstraint(sp.hstack([Z, A_y, Z]), lp.b_eq, lp.b_eq),  # y flow (nominal run)
        LinearConstraint(
            sp.hstack([A_ub, sp.csr_matrix((A_ub.shape[0], 2 * n))]), -np.inf, b_ub
        ),  # C1, C3, C2 expected
        LinearConstraint(
            sp.hstack(
                [
                    sp.csr_matrix((d.robots, n)),
                    sp.vstack([sp.csr_matrix(lp.rewards[r]) for r in robots]),
                    sp.csr_matrix((d.robots, n)),
                ]
            ),
            -np.inf,
            d.energy_budget,
        ),
        LinearConstraint(sp.hstack([eye, sp.csr_matrix((n, n)), -M * eye]), -np.inf, 0.0),  # x <= M delta
        LinearConstraint(sp.hstack([sp.csr_matrix((n, n)), eye, -eye]), -np.inf, 0.0),  # y <= delta
        LinearConstraint(sp.hstack([sp.csr_matrix((m_rows, 2 * n)), out]), 1.0, 1.0),  # one choice per state
    ]
    cost = np.concatenate([lp.rewards[vocab.ENERGY], np.zeros(2 * n)])
    integrality = np.concatenate([np.zeros(2 * n), np.ones(n)])
    bounds = Bounds(np.zeros(3 * n), np.concatenate([np.full(2 * n, np.inf), np.ones(n)]))
    built = time.perf_counter() - t
    t = time.perf_counter()
    res = milp(
        cost,
        constraints=cons,
        integrality=integrality,
        bounds=bounds,
        options={"time_limit": time_limit, "disp": False},
    )
    timings = {"milp_build": built, "milp_solve": time.perf_counter() - t}
    size = {"variables": 3 * n, "binaries": n, "rows": sum(c.A.shape[0] for c in cons)}
    if res.status == 2:
        return LPSolution("infeasible", size=size, timings=timings)
    if res.x is None:
        return LPSolution(f"no solution: {res.message}", size=size, timings=timings)
    delta = np.round(res.x[2 * n :])
    probs = np.zeros(amdp.model.nr_choices)
    probs[lp.choices] = delta
    groups = amdp.row_groups
    totals = np.add.reduceat(probs, groups[:-1])
    for s in np.flatnonzero(totals == 0):
        probs[groups[s]] = 1.0
    status = "optimal" if res.status == 0 else f"time limit ({res.message})"
    return LPSolution(status, float(res.fun), probs, _predicted(lp, res.x[:n], d), size, timings)


def _visits_bound(amdp: AMDP) -> float:
    """An upper bound on the expected visits to any state: the most expected moves of any policy."""
    m = amdp.model
    steps = np.where(amdp.state_mask(vocab.DONE)[amdp.choice_state], 0.0, 1.0)
    v = amdp.check(vocab.total(vocab.STEPS, "max"), with_rewards(m.transition_matrix, m.labeling, {vocab.STEPS: steps}))
    return float(v) + 1.0 if np.isfinite(v) else 1e4
