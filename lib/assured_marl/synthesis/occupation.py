"""The occupation-measure LP (and MILP) of a constrained MDP, solved by HiGHS.

Variables ``x[c]`` are the expected number of times each choice ``c`` of a transient (not done)
state is taken. Flow conservation from the initial state, plus one linear row per constraint:

    sum_c x[c] - sum_c' P(c', s) x[c'] = [s = s0]          for every transient state s
    sum_c x[c] P(c, finished)           >= C1
    sum_c x[c] risk[c]                  <= C3
    sum_c x[c] energy_i[c]              <= (1 - C2) * capacity   for each robot i

The policy is pi(c | s) = x[c] / sum_{c' in s} x[c'] (randomised, memoryless). There are no
zero-cost end components to remove: every move costs battery, so any cycle has a positive cost
and the minimum is bounded. States that cannot reach ``finished`` are kept: a policy may still
pass through them, and what it spends there until it fails counts, exactly as in Storm.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP
from assured_marl.domain import Domain

UNVISITED = 1e-15
"""Occupation below this: the LP never visits the state (HiGHS leaves round-off near 0)."""


@dataclass
class OccupationLP:
    """The LP's matrices over the choices of transient states."""

    choices: np.ndarray  # global indices of the LP's columns
    A_eq: sp.csr_matrix
    b_eq: np.ndarray
    finish: np.ndarray  # P(choice -> finished)
    rewards: dict[str, np.ndarray]


def build_lp(amdp: AMDP) -> OccupationLP:
    """The occupation-measure LP's matrices for the AMDP."""
    P = amdp.matrix
    done = amdp.state_mask(vocab.DONE)
    fin = amdp.state_mask(vocab.FINISHED)
    cs = amdp.choice_state
    choices = np.flatnonzero(~done[cs])
    Pc = P[choices]
    transient = np.flatnonzero(~done)
    row_of = -np.ones(amdp.model.nr_states, dtype=np.int64)
    row_of[transient] = np.arange(len(transient))
    n = len(choices)
    out = sp.csr_matrix((np.ones(n), (row_of[cs[choices]], np.arange(n))), shape=(len(transient), n))
    A_eq = (out - Pc[:, transient].T).tocsr()
    b_eq = np.zeros(len(transient))
    b_eq[row_of[amdp.initial_state]] = 1.0
    finish = np.asarray(Pc[:, np.flatnonzero(fin)].sum(axis=1)).ravel()
    names = [vocab.ENERGY, vocab.RISK] + vocab.energy_rewards(amdp.domain.robots)
    return OccupationLP(choices, A_eq, b_eq, finish, {k: amdp.reward_vector(k)[choices] for k in names})


@dataclass
class LPSolution:
    """An LP or MILP solution: status, objective, occupation measure and policy."""

    status: str
    objective: float | None = None
    policy: np.ndarray | None = None  # probability per global choice
    predicted: dict = field(default_factory=dict)
    size: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)


def _rows(lp: OccupationLP, d: Domain):
    energy = [lp.rewards[r] for r in vocab.energy_rewards(d.robots)]
    rows = vocab.upper_rows(d, finished=lp.finish, risk=lp.rewards[vocab.RISK], energy=energy)
    A_ub = sp.vstack([sp.csr_matrix(a) for a, _ in rows]).tocsr()
    return A_ub, np.array([b for _, b in rows])


def _policy(amdp: AMDP, lp: OccupationLP, x: np.ndarray) -> np.ndarray:
    """pi(c|s) from the occupation measure; states the LP never visits get their first choice."""
    probs = np.zeros(amdp.model.nr_choices)
    probs[lp.choices] = np.maximum(x, 0.0)
    groups = amdp.row_groups
    totals = np.add.reduceat(probs, groups[:-1])
    for s in np.flatnonzero(totals <= UNVISITED):
        probs[groups[s]] = 1.0
        totals[s] = 1.0
    return probs / totals[amdp.choice_state]


def _predicted(lp: OccupationLP, x: np.ndarray, d: Domain) -> dict:
    return {
        "finished": float(lp.finish @ x),
        "risk": float(lp.rewards[vocab.RISK] @ x),
        "energy": float(lp.rewards[vocab.ENERGY] @ x),
        "energy_per_robot": [float(lp.rewards[vocab.energy_reward(i)] @ x) for i in range(1, d.robots + 1)],
    }


def solve_occupation_lp(amdp: AMDP, d: Domain, *, risk_weight: float = 0.0, method: str = "highs-ipm") -> LPSolution:
    """Min energy (plus ``risk_weight`` x risk) subject to C1 to C3 in expectation (HiGHS)."""
    t = time.perf_counter()
    lp = build_lp(amdp)
    A_ub, b_ub = _rows(lp, d)
    built = time.perf_counter() - t
    t = time.perf_counter()
    cost = lp.rewards[vocab.ENERGY] + risk_weight * lp.rewards[vocab.RISK]
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, A_eq=lp.A_eq, b_eq=lp.b_eq, bounds=(0, None), method=method)
    timings = {"lp_build": built, "lp_solve": time.perf_counter() - t}
    size = {
        "variables": len(lp.choices),
        "rows": lp.A_eq.shape[0] + A_ub.shape[0],
        "nonzeros": int(lp.A_eq.nnz + A_ub.nnz),
    }
    if res.status == 2:
        return LPSolution("infeasible", size=size, timings=timings)
    if res.status != 0:
        return LPSolution(f"solver: {res.message}", size=size, timings=timings)
    return LPSolution("optimal", float(res.fun), _policy(amdp, lp, res.x), _predicted(lp, res.x, d), size, timings)
