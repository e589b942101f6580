"""Verified masks: which actions each robot may take in each abstract state.

A mask is safe only if **every** scheduler inside it meets the constraints (a learner that
settles on a greedy policy cannot randomise), so the support of a randomised optimum is not
enough. Masks are grown from a feasible deterministic plan with a certificate on the
*failure-free runs*, where every choice has one successor and a cost in each constrained
quantity: each robot's battery, the joint risk and the failure probability of the move.

* Every run's total of each quantity bounds what the constraints bound: C2 is a bound on every
  run; the expected risk is at most the largest risk of a run (a failure only ends a run early);
  and ``P(failed)`` is at most the largest sum of the moves' failure probabilities along a run
  (a union bound). So a mask whose every run keeps every total within its bound meets C1-C3.
* States are admitted forwards from the initial state in an order in which every admitted
  choice makes progress (fewer visits to go, or, between visits, less of the plan's battery to
  go), so no run inside the mask can cycle. ``F_k(s)`` is the largest total of quantity ``k``
  on any admitted run from the start to ``s``; it is final when ``s`` is reached in that order.
* A choice ``c`` at ``s`` leading to ``t`` is admitted when, for every ``k``,
  ``F_k(s) + cost_k(c) + W_k(t) <= W_k(s0) + slack_k * share(t)``, where ``W_k`` is the plan's
  own total from a state to the end and ``slack_k = bound_k - W_k(s0)``. ``share`` grows from 0 at
  the start to 1 when every visit is made, so the slack is spread over the mission instead of
  being spent by the first few moves. The plan's own choice always passes, so every admitted
  state keeps an action, and every run inside the mask finishes or fails within its budgets.

Storm checks the final mask anyway (:func:`assured_marl.synthesis.verification.worst_case`) and
:func:`refine` removes what it finds, never a state's last action.

Modes restrict which choices may be admitted:

* ``support``: the choices the synthesised policy uses;
* ``partition``: the paper's partitioned responsibilities: each robot may move into the rooms it
  serves in the synthesised policy, along the routes that policy uses, in any order;
* ``certified``: any choice the certificate admits (the most freedom; the default).
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field

import numpy as np

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP, with_rewards
from assured_marl.errors import MaskError
from assured_marl.synthesis.mask_checks import model_fingerprint
from assured_marl.synthesis.verification import Values, reachable, restrict, worst_case
from assured_marl.vocabulary import DEFAULT_MASK_MODE as DEFAULT_MODE
from assured_marl.vocabulary import MASK_MODES as MODES

HIT = "hit"
"""A reward made here, on a plan's DTMC: 1 for a move of robot i into room k."""


@dataclass
class Mask:
    """Allowed choices of the AMDP.

    Attributes:
        allowed: Boolean per global choice of the sparse model. States outside the mask's
            reachable region keep every choice (a state that is not listed is unrestricted).
        mode: How it was derived.
        worst: Storm's worst case over every scheduler inside.
        freedom: How much choice it leaves (see :func:`freedom`).
        timings: Seconds per step.
    """

    allowed: np.ndarray
    mode: str = "given"
    worst: Values | None = None
    freedom: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    rounds: int = 0


# ---------------------------------------------------------------------------- helpers


def _nominal_successor(amdp: AMDP) -> np.ndarray:
    """For each choice, its successor when nothing fails (-1 if every branch fails)."""
    P = amdp.matrix.tocsr()
    failed = amdp.state_mask(vocab.FAILED)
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
    done = amdp.state_mask(vocab.DONE)
    succ = nxt[choice]
    r = np.where(done, 0.0, reward[choice])
    W = np.zeros(len(choice))
    for _ in range((d.total_visits + 1) * (2 * d.robots + 2)):
        new = np.where(done, 0.0, r + np.where(succ >= 0, W[np.maximum(succ, 0)], 0.0))
        if np.array_equal(new, W):
            return W
        W = new
    new = np.where(done, 0.0, r + np.where(succ >= 0, W[np.maximum(succ, 0)], 0.0))
    return np.where(new > W + vocab.NEGLIGIBLE, np.inf, W)


def freedom(amdp: AMDP, allowed: np.ndarray) -> dict:
    """Allowed actions per reachable non-done state under the mask."""
    states = reachable_states(amdp, allowed)
    done = amdp.state_mask(vocab.DONE)[states]
    counts = np.add.reduceat(allowed.astype(np.int64), amdp.row_groups[:-1])[states][~done]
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
    allowed = np.zeros(amdp.model.nr_choices, dtype=bool)
    allowed[choice] = True
    sub, _, old_choice = restrict(amdp, allowed)
    labels = amdp.choice_labels
    out: dict[str, dict[int, float]] = {}
    for i in range(1, amdp.domain.robots + 1):
        out[f"robot_{i}"] = {}
        for k in amdp.domain.room_ids:
            hit = np.array(
                [
                    1.0 if (a := amdp.actions.get(labels[c])) and a.robot == i and a.move.dst == k else 0.0
                    for c in old_choice
                ]
            )
            # one choice per state: max and min agree, and equal the plan's expected visits
            hits = with_rewards(sub.transition_matrix, sub.labeling, {HIT: hit.tolist()})
            out[f"robot_{i}"][k] = float(amdp.check(vocab.total(HIT, "max"), hits))
    return out


# ---------------------------------------------------------------------------- derivation


def candidates(amdp: AMDP, mode: str, policy_choices: list[np.ndarray]) -> np.ndarray:
    """Choices a mode may admit, from the deterministic plans of the synthesised policy."""
    n = amdp.model.nr_choices
    used = np.zeros(n, dtype=bool)
    for ch in policy_choices:
        used[ch] = True
    if mode == vocab.CERTIFIED:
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
            or (
                a.move.src in rad and (a.move.src, a.move.dst, a.move.via) in routes
            )  # a robot may always leave the hazard
            for a in acts
        ]
    )
    return out | used


def derive_mask(
    amdp: AMDP,
    plan: np.ndarray,
    mode: str = DEFAULT_MODE,
    policy_choices: list[np.ndarray] | None = None,
    domain=None,
    spread: float = 0.0,
) -> Mask:
    """Grow a verified mask from a feasible deterministic ``plan`` (see the module docstring).

    Args:
        amdp: The AMDP.
        plan: Global choice index per state of a deterministic plan that meets every bound on
            its failure-free run.
        mode: ``support``, ``partition`` or ``certified``.
        policy_choices: Plans of the synthesised policy that define ``support`` and ``partition``
            (default: the plan alone).
        domain: The domain with the bounds to certify (default: the AMDP's).
        spread: Exponent of the slack's share of the mission done, ``share = done^spread``
            (0 lets the first moves spend all the slack).
    """
    d = domain or amdp.domain
    t0 = time.perf_counter()
    cand = candidates(amdp, mode, policy_choices or [plan])
    admitted = _certify(amdp, plan, cand, d, spread)
    t_cert = time.perf_counter() - t0
    mask = Mask(admitted, mode)
    refine(amdp, mask, d, keep=plan)
    mask.timings["certificate"] = t_cert
    t = time.perf_counter()
    mask.freedom = freedom(amdp, mask.allowed)
    mask.timings["freedom"] = time.perf_counter() - t
    return mask


def run_costs(amdp: AMDP, domain) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The quantities a run's totals are bounded in (:func:`~assured_marl.vocabulary.run_limits`):
    names, cost per (quantity, choice), upper limits."""
    names, limits = vocab.run_limits(domain)
    return names, np.vstack([amdp.reward_vector(n) for n in names]), np.array(limits)


def visits_to_go(amdp: AMDP) -> np.ndarray:
    """Visits still to make in each state (the AMDP's counters against their targets)."""
    d = amdp.domain
    cols = amdp.variables
    n = amdp.model.nr_states
    return sum(
        (d.visits_of(k) - cols[vocab.visits_var(k)] if vocab.visits_var(k) in cols else np.zeros(n, dtype=np.int64))
        for k in d.room_ids
    )


def _certify(amdp: AMDP, plan: np.ndarray, cand: np.ndarray, d, spread: float) -> np.ndarray:
    """The admitted choices of the forward run certificate (module docstring)."""
    names, costs, bounds = run_costs(amdp, d)
    nxt = _nominal_successor(amdp)
    done = amdp.state_mask(vocab.DONE)
    W = np.vstack([_plan_per_run(amdp, plan, c, nxt) for c in costs])  # plan's totals to the end
    s0 = amdp.initial_state
    if not np.all(vocab.within_run_limits(W[:, s0], bounds)):
        # The plan meets the bounds in expectation but its failure-free run does not (a tight
        # risk share on a sub-model of the compositional path): no run certificate, so the mask
        # is the plan alone, which Storm still checks.
        admitted = np.zeros(amdp.model.nr_choices, dtype=bool)
        admitted[plan[plan >= 0]] = True
        return admitted | done[amdp.choice_state]
    togo = visits_to_go(amdp)
    total = max(int(togo[s0]), 1)
    share = (1.0 - togo / total) ** spread if spread > 0 else np.ones(len(togo))
    share[done] = 1.0
    cap = W[:, [s0]] + (bounds - W[:, s0])[:, None] * share[None, :]  # budget of a run's total by state
    # progress order: fewer visits to go first, then less of the plan's battery to go
    energy_to_go = W[[names.index(r) for r in vocab.energy_rewards(d.robots)]].sum(axis=0)
    groups = amdp.row_groups
    admitted = np.zeros(amdp.model.nr_choices, dtype=bool)
    t_, s_ = np.maximum(nxt, 0), amdp.choice_state
    forward = (nxt >= 0) & (
        done[t_]
        | (togo[t_] < togo[s_])
        | ((togo[t_] == togo[s_]) & (energy_to_go[t_] < energy_to_go[s_] - vocab.NEGLIGIBLE))
    )
    usable = cand & forward  # a choice may be admitted only if it leads forward in the order
    slack_at = cap - W  # how much a run's total may exceed the plan's from each state on
    F = {s0: np.zeros(len(bounds))}
    heap = [(-togo[s0], -energy_to_go[s0], s0)]
    seen = {s0}
    while heap:
        _, _, s = heapq.heappop(heap)
        if done[s]:
            continue
        f = F.pop(s)
        lo, hi = groups[s], groups[s + 1]
        ts = nxt[lo:hi]
        within = vocab.within_run_limits(f[:, None] + costs[:, lo:hi], slack_at[:, np.maximum(ts, 0)])
        ok = usable[lo:hi] & np.all(within, axis=0)
        ok[plan[s] - lo] = True
        admitted[lo:hi] = ok
        for c in np.flatnonzero(ok):
            t = ts[c]
            if t < 0:
                continue  # the plan's own move, where it can only fail
            ft = f + costs[:, lo + c]
            if t in F:
                F[t] = np.maximum(F[t], ft)
            elif t not in seen:
                F[t] = ft
                seen.add(t)
                heapq.heappush(heap, (-togo[t], -energy_to_go[t], t))
    # states the mask never reaches keep every choice (an unlisted state is unrestricted)
    reached = np.zeros(amdp.model.nr_states, dtype=bool)
    reached[list(seen)] = True
    admitted |= ~reached[amdp.choice_state] | done[amdp.choice_state]
    return admitted


def refine(amdp: AMDP, mask: Mask, domain=None, max_rounds: int = 50, keep: np.ndarray | None = None) -> Mask:
    """Check the worst case with Storm; while it breaks a bound, remove the choices Storm's
    worst-case scheduler uses where the mask offers a choice, and check again.

    A removal never takes a state's last allowed action, nor a choice in ``keep`` (the plan the
    mask grew from), so the mask never deadlocks.
    """
    d = domain or amdp.domain
    protected = np.zeros(amdp.model.nr_choices, dtype=bool)
    if keep is not None:
        protected[keep[keep >= 0]] = True
    for rnd in range(max_rounds):
        t = time.perf_counter()
        worst = worst_case(amdp, mask.allowed)
        mask.timings[f"worst_case_{rnd}"] = time.perf_counter() - t
        mask.worst, mask.rounds = worst, rnd
        if all(worst.meets(d).values()):
            return mask
        bad = _offending_choices(amdp, mask.allowed, worst, d) & ~protected
        mask.allowed &= ~bad
        restore_last_actions(amdp, mask.allowed, bad)
        if not bad.any():
            break
    return mask


def restore_last_actions(amdp: AMDP, allowed: np.ndarray, removed: np.ndarray) -> None:
    """Give back a removed choice to every state that ``removed`` left without one."""
    groups = amdp.row_groups
    left = np.add.reduceat(allowed.astype(np.int64), groups[:-1])
    for s in np.flatnonzero(left == 0):
        cut = np.flatnonzero(removed[groups[s] : groups[s + 1]])
        if cut.size:
            allowed[groups[s] + cut[0]] = True
            removed[groups[s] + cut[0]] = False


def _offending_choices(amdp: AMDP, allowed: np.ndarray, worst: Values, d) -> np.ndarray:
    """The adversary's choices at states with more than one allowed choice."""
    props = []
    m = worst.meets(d)
    if not m["C1"]:
        props.append(vocab.reach(vocab.FINISHED, "min"))
    if not m["C3"]:
        props.append(vocab.total(vocab.RISK, "max"))
    for i in range(1, d.robots + 1):
        if not m[f"C2_{i}"]:
            props.append(vocab.total(vocab.energy_reward(i), "max"))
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
    """States reachable from the initial state through allowed choices, ascending (the states
    of :func:`~assured_marl.synthesis.verification.restrict`'s sub-MDP, in its order), without
    building that sub-MDP once the AMDP's matrix is read."""
    if "matrix" in amdp.__dict__:
        states = reachable(amdp, allowed)
        if np.add.reduceat(allowed, amdp.row_groups[:-1])[states].all():
            return states
    return restrict(amdp, allowed)[1]  # Storm's builder refuses a reachable deadlock, as before


def mask_to_json(amdp: AMDP, mask: Mask) -> dict:
    """``{"domain", "states": [{"state": {var: value}, "allowed": [label, ...]}]}``, for the
    reachable non-done states of the mask."""
    labels = amdp.choice_labels
    done = amdp.state_mask(vocab.DONE)
    rows = []
    for s in reachable_states(amdp, mask.allowed):
        if done[s]:
            continue
        lo, hi = amdp.row_groups[s], amdp.row_groups[s + 1]
        rows.append(
            {"state": amdp.prism_valuation(int(s)), "allowed": [labels[c] for c in range(lo, hi) if mask.allowed[c]]}
        )
    return {
        "domain": amdp.domain.name,
        "domain_sha256": model_fingerprint(amdp.domain),
        "mode": mask.mode,
        "states": rows,
    }


def mask_from_json(amdp: AMDP, data: dict, source: str = "<mask>") -> Mask:
    """Read a mask; unlisted states are unrestricted. Errors name the file, field and value."""
    if not isinstance(data, dict) or not isinstance(data.get("states"), list):
        raise MaskError(
            f"{source}: states: expected a list (got {type(data.get('states') if isinstance(data, dict) else data).__name__})"
        )
    if data.get("domain", amdp.domain.name) != amdp.domain.name:
        raise MaskError(
            f"{source}: domain: mask is for another domain (got {data.get('domain')!r}, model is {amdp.domain.name!r})"
        )
    allowed = np.ones(amdp.model.nr_choices, dtype=bool)
    labels = amdp.choice_labels
    for j, row in enumerate(data["states"]):
        try:
            s = amdp.find_state(row.get("state", {}))
        except ValueError as exc:
            raise MaskError(f"{source}: states[{j}].state.{exc}") from None
        if s is None:
            raise MaskError(f"{source}: states[{j}].state: no such state in the model (got {row.get('state')!r})")
        # a variable the model lacks would be ignored here but keyed by the simulator
        extra = sorted(
            k for k, v in row["state"].items() if k not in amdp.variables and not (k == vocab.FAILED and not v)
        )
        if extra:
            raise MaskError(f"{source}: states[{j}].state: not a variable of the model (got {extra[0]!r})")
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
