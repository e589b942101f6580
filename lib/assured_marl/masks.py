"""Verified masks: which actions each robot may take in each abstract state.

A mask is safe only if **every** scheduler inside it meets the constraints (a learner that
settles on a greedy policy cannot randomise), so the support of a randomised optimum is not
enough. Masks are grown from a feasible deterministic plan with an inductive certificate:

* Budgets ``B_k(s)`` for each constrained quantity: each robot's battery on every run (``max``
  over branches), the expected risk and the failure probability (expectations). They start from
  the plan's own values ``W_k(s)`` plus a share of the slack at the initial state, spread by the
  work still to do: ``B_k(s) = W_k(s) + (bound_k - W_k(s0)) * g(s)``, with ``B_k = 0`` in done
  states. ``g(s)`` is the plan's battery still to spend from ``s`` on its failure-free run, as a
  fraction of all it spends (capped at 1); it never grows along the plan's own moves, which is
  all the certificate needs.
* A choice ``a`` at ``s`` is admitted when ``r_k(s,a) + agg_{s'} B_k(s') <= B_k(s)`` for every k
  (``agg`` is ``max`` for the battery, the expectation otherwise). The plan's own choice always
  passes, so every reachable state keeps at least one action.
* Every scheduler inside then meets the bounds, randomised or with memory, by induction; and
  since every move costs battery, every run terminates. Storm checks the final mask anyway
  (:func:`assured_marl.verification.worst_case`).

Modes restrict which choices may be admitted:

* ``support``: the choices the synthesised policy uses;
* ``partition``: the paper's partitioned responsibilities: each robot may move into the rooms it
  serves in the synthesised policy, along the routes that policy uses, in any order;
* ``certified``: any choice the certificate admits (the most freedom).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from .atomic import write_json
from .model import AMDP
from .verification import Values, restrict, worst_case

MODES = ("support", "partition", "certified")


class MaskError(ValueError):
    """A mask file that does not fit the model (one line)."""


@dataclass
class Mask:
    """Allowed choices of the AMDP.

    Attributes:
        allowed: Boolean per global choice of the sparse model. States outside the mask's
            reachable region keep every choice (a state that is not listed is unrestricted).
        mode: How it was derived.
        worst: Storm's worst case over every scheduler inside.
        freedom: How much choice it leaves (see :func:`freedom`).
        partition: Expected visits of each robot to each room in the policy it came from.
        timings: Seconds per step.
    """

    allowed: np.ndarray
    mode: str = "given"
    worst: Values | None = None
    freedom: dict = field(default_factory=dict)
    partition: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    rounds: int = 0


# ---------------------------------------------------------------------------- helpers


def _remaining_work(amdp: AMDP, plan: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """The plan's battery still to spend from each state, as a fraction of what it spends from
    the start (capped at 1; 0 in done states)."""
    W = _plan_per_run(amdp, plan, amdp.reward_vector("energy"), nxt)
    w0 = W[amdp.initial_state]
    g = np.minimum(1.0, W / w0) if w0 > 0 else np.zeros_like(W)
    return np.where(amdp.state_mask("done"), 0.0, g)


def _nominal_successor(amdp: AMDP) -> np.ndarray:
    """For each choice, its successor when nothing fails (-1 if every branch fails)."""
    P = amdp.matrix.tocsr()
    failed = amdp.state_mask("failed")
    nxt = -np.ones(P.shape[0], dtype=np.int64)
    rows = np.repeat(np.arange(P.shape[0]), np.diff(P.indptr))
    ok = ~failed[P.indices]
    nxt[rows[ok]] = P.indices[ok]
    return nxt


def _plan_per_run(amdp: AMDP, choice: np.ndarray, reward: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """A deterministic plan's battery use along its failure-free run from every state (inf if
    that run never ends).

    A memoryless deterministic plan that revisits a state on a failure-free run loops forever.
    Between two visits (counter increments) a robot can make only a few moves without
    revisiting, so a terminating run has at most ``(all visits + 1) x (2 x robots + 2)``
    moves; a value still growing after that many rounds belongs to a run that cycles.
    """
    d = amdp.domain
    done = amdp.state_mask("done")
    succ = nxt[choice]
    r = np.where(done, 0.0, reward[choice])
    W = np.zeros(len(choice))
    for _ in range((d.total_visits + 1) * (2 * d.robots + 2)):
        new = np.where(done, 0.0, r + np.where(succ >= 0, W[np.maximum(succ, 0)], 0.0))
        if np.array_equal(new, W):
            return W
        W = new
    new = np.where(done, 0.0, r + np.where(succ >= 0, W[np.maximum(succ, 0)], 0.0))
    return np.where(new > W + 1e-12, np.inf, W)


def _plan_expectation(amdp: AMDP, choice: np.ndarray, name: str) -> np.ndarray:
    """Expected total of reward ``name`` under a deterministic plan, from every state (Storm)."""
    import stormpy

    allowed = np.zeros(amdp.model.nr_choices, dtype=bool)
    allowed[choice] = True
    opts = stormpy.transformations.SubsystemBuilderOptions()
    res = stormpy.transformations.build_submodel(
        amdp.model, stormpy.datastructures.BitVector(amdp.model.nr_states, True), stormpy.datastructures.BitVector(len(allowed), [int(i) for i in np.flatnonzero(allowed)]), keep_unreachable_states=True, options=opts
    )
    return amdp.check_vector(f'R{{"{name}"}}max=? [F "done"]', res.model)


def _agg_max(P: sp.csr_matrix, B: np.ndarray) -> np.ndarray:
    vals = B[P.indices]
    out = np.full(P.shape[0], -np.inf)
    nz = np.diff(P.indptr) > 0
    out[nz] = np.maximum.reduceat(vals, P.indptr[:-1][nz])
    return out


def freedom(amdp: AMDP, allowed: np.ndarray) -> dict:
    """Allowed actions per reachable non-done state under the mask."""
    sub, states, _ = restrict(amdp, allowed)
    done = amdp.state_mask("done")[states]
    counts = np.diff(np.asarray(list(sub.nondeterministic_choice_indices)))[~done]
    if counts.size == 0:
        return {"states": 0, "with_choice": 0, "mean_actions": 0.0, "max_actions": 0, "log10_plans": 0.0}
    return {
        "states": int(counts.size),
        "with_choice": int(np.sum(counts >= 2)),
        "mean_actions": float(counts.mean()),
        "max_actions": int(counts.max()),
        "log10_plans": float(np.sum(np.log10(counts))),  # deterministic memoryless plans inside
    }


def expected_visits(amdp: AMDP, choice: np.ndarray) -> dict[str, dict[int, float]]:
    """Expected visits of each robot to each room under a deterministic plan (Storm)."""
    import stormpy

    allowed = np.zeros(amdp.model.nr_choices, dtype=bool)
    allowed[choice] = True
    sub, _, old_choice = restrict(amdp, allowed)
    labels = amdp.choice_labels
    out: dict[str, dict[int, float]] = {}
    for i in range(1, amdp.domain.robots + 1):
        out[f"robot_{i}"] = {}
        for k in amdp.domain.room_ids:
            hit = np.array([1.0 if (a := amdp.actions.get(labels[c])) and a.robot == i and a.move.dst == k else 0.0 for c in old_choice])
            comps = stormpy.models.SparseModelComponents(
                transition_matrix=sub.transition_matrix, state_labeling=sub.labeling, reward_models={"hit": stormpy.models.SparseRewardModel(optional_state_action_reward_vector=hit.tolist())}
            )
            # one choice per state: max and min agree, and equal the plan's expected visits
            out[f"robot_{i}"][k] = float(amdp.check('R{"hit"}max=? [F "done"]', stormpy.models.SparseMdp(comps)))
    return out


# ---------------------------------------------------------------------------- derivation


def candidates(amdp: AMDP, mode: str, policy_choices: list[np.ndarray]) -> np.ndarray:
    """Choices a mode may admit, from the deterministic plans of the synthesised policy."""
    n = amdp.model.nr_choices
    used = np.zeros(n, dtype=bool)
    for ch in policy_choices:
        used[ch] = True
    if mode == "certified":
        return np.ones(n, dtype=bool)
    if mode == "support":
        return used
    if mode != "partition":
        raise MaskError(f"mode: must be one of {', '.join(MODES)} (got {mode!r})")
    labels = amdp.choice_labels
    acts = [amdp.actions.get(lab) for lab in labels]
    share: dict[int, set[int]] = {}
    routes: set[tuple[int, int, str]] = set()
    for c in np.flatnonzero(used):
        a = acts[c]
        if a is not None:
            share.setdefault(a.robot, set()).add(a.move.dst)
            routes.add((a.move.src, a.move.dst, a.move.via))
    rad = set(amdp.domain.radioactive)
    out = np.array(
        [
            a is None  # done loops and stuck
            or (a.move.dst in share.get(a.robot, ()) and (a.move.src, a.move.dst, a.move.via) in routes)
            or (a.move.src in rad and (a.move.src, a.move.dst, a.move.via) in routes)  # a robot may always leave the hazard
            for a in acts
        ]
    )
    return out | used


def derive_mask(amdp: AMDP, plan: np.ndarray, mode: str = "partition", policy_choices: list[np.ndarray] | None = None, domain=None) -> Mask:
    """Grow a verified mask from a feasible deterministic ``plan`` (see the module docstring).

    Args:
        amdp: The AMDP.
        plan: Global choice index per state of a deterministic plan that meets every bound.
        mode: ``support``, ``partition`` or ``certified``.
        policy_choices: Plans of the synthesised policy that define ``support`` and ``partition``
            (default: the plan alone).
        domain: The domain with the bounds to certify (default: the AMDP's).
    """
    d = domain or amdp.domain
    t0 = time.perf_counter()
    cand = candidates(amdp, mode, policy_choices or [plan])
    P = amdp.matrix.tocsr()
    nxt = _nominal_successor(amdp)
    g = _remaining_work(amdp, plan, nxt)
    s0 = amdp.initial_state
    cs = amdp.choice_state
    admitted = cand.copy()
    checks = []
    for i in range(1, d.robots + 1):
        r = amdp.reward_vector(f"energy_{i}")
        W = _plan_per_run(amdp, plan, r, nxt)
        B = W + (d.energy_budget - W[s0]) * g
        B[amdp.state_mask("done")] = 0.0
        checks.append(r + _agg_max(P, B) <= B[cs] + 1e-9)
    for name, bound in (("risk", d.constraints.c3_risk), ("fail", 1.0 - d.constraints.c1_finished)):
        r = amdp.reward_vector(name)
        W = _plan_expectation(amdp, plan, name)
        B = W + (bound - W[s0]) * g
        B[amdp.state_mask("done")] = 0.0
        checks.append(r + P @ B <= B[cs] + 1e-9)
    for ok in checks:
        admitted &= ok
    admitted[plan] = True
    t_cert = time.perf_counter() - t0
    mask = Mask(admitted, mode)
    refine(amdp, mask, d)
    mask.timings["certificate"] = t_cert
    t = time.perf_counter()
    mask.freedom = freedom(amdp, mask.allowed)
    mask.timings["freedom"] = time.perf_counter() - t
    return mask


def refine(amdp: AMDP, mask: Mask, domain=None, max_rounds: int = 50) -> Mask:
    """Check the worst case with Storm; while it breaks a bound, remove the choices Storm's
    worst-case scheduler uses where the mask offers a choice, and check again."""
    d = domain or amdp.domain
    for rnd in range(max_rounds):
        t = time.perf_counter()
        worst = worst_case(amdp, mask.allowed)
        mask.timings[f"worst_case_{rnd}"] = time.perf_counter() - t
        mask.worst, mask.rounds = worst, rnd
        if all(worst.meets(d).values()):
            return mask
        bad = _offending_choices(amdp, mask.allowed, worst, d)
        if not bad.any():
            break
        mask.allowed &= ~bad
    return mask


def _offending_choices(amdp: AMDP, allowed: np.ndarray, worst: Values, d) -> np.ndarray:
    """The adversary's choices at states with more than one allowed choice."""
    props = []
    m = worst.meets(d)
    if not m["C1"]:
        props.append('Pmin=? [F "finished"]')
    if not m["C3"]:
        props.append('R{"risk"}max=? [F "done"]')
    for i in range(1, d.robots + 1):
        if not m[f"C2_{i}"]:
            props.append(f'R{{"energy_{i}"}}max=? [F "done"]')
    sub, states, old = restrict(amdp, allowed)
    groups = np.asarray(list(sub.nondeterministic_choice_indices))
    bad = np.zeros(amdp.model.nr_choices, dtype=bool)
    for prop in props:
        _, sch = amdp.check(prop, sub, extract_scheduler=True)
        for s in range(sub.nr_states):
            if groups[s + 1] - groups[s] > 1:
                bad[old[groups[s] + sch.get_choice(s).get_deterministic_choice()]] = True
    return bad


# ---------------------------------------------------------------------------- files


def reachable_states(amdp: AMDP, allowed: np.ndarray) -> np.ndarray:
    _, states, _ = restrict(amdp, allowed)
    return states


def mask_to_json(amdp: AMDP, mask: Mask) -> dict:
    """``{"domain", "states": [{"state": {var: value}, "allowed": [label, ...]}]}``, for the
    reachable non-done states of the mask."""
    labels = amdp.choice_labels
    done = amdp.state_mask("done")
    rows = []
    for s in reachable_states(amdp, mask.allowed):
        if done[s]:
            continue
        lo, hi = amdp.row_groups[s], amdp.row_groups[s + 1]
        rows.append({"state": amdp.valuation(int(s)), "allowed": [labels[c] for c in range(lo, hi) if mask.allowed[c]]})
    return {"domain": amdp.domain.name, "mode": mask.mode, "states": rows}


def save_mask(amdp: AMDP, mask: Mask, path: str | Path) -> Path:
    return write_json(path, mask_to_json(amdp, mask))


def mask_from_json(amdp: AMDP, data: dict, source: str = "<mask>") -> Mask:
    """Read a mask; unlisted states are unrestricted. Errors name the file, field and value."""
    if not isinstance(data, dict) or not isinstance(data.get("states"), list):
        raise MaskError(f"{source}: states: expected a list (got {type(data.get('states') if isinstance(data, dict) else data).__name__})")
    if data.get("domain", amdp.domain.name) != amdp.domain.name:
        raise MaskError(f"{source}: domain: mask is for another domain (got {data.get('domain')!r}, model is {amdp.domain.name!r})")
    allowed = np.ones(amdp.model.nr_choices, dtype=bool)
    labels = amdp.choice_labels
    for j, row in enumerate(data["states"]):
        s = amdp.find_state(row.get("state", {}))
        if s is None:
            raise MaskError(f"{source}: states[{j}].state: no such state in the model (got {row.get('state')!r})")
        lo, hi = amdp.row_groups[s], amdp.row_groups[s + 1]
        here = {labels[c]: c for c in range(lo, hi)}
        names = row.get("allowed", [])
        for name in names:
            if name not in here:
                raise MaskError(f"{source}: states[{j}].allowed: action not available in this state (got {name!r})")
        if not names:
            raise MaskError(f"{source}: states[{j}].allowed: empty (got [])")
        allowed[lo:hi] = False
        for name in names:
            allowed[here[name]] = True
    return Mask(allowed, data.get("mode", "given"))


def load_mask(amdp: AMDP, path: str | Path) -> Mask:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise MaskError(f"{path}: cannot read mask ({exc})") from None
    return mask_from_json(amdp, data, str(path))
