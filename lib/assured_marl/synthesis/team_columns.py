"""Column generation over the team assignment: shares of the visits found, not enumerated.

Enumerating every room set a robot could own grows as ``2^rooms``. Here the assignment's LP
relaxation (:func:`master`) is solved on the shares found so far, and its dual prices say what a
visit to each room is worth. New shares are proposed next to the ones in use (a room's visits
added, taken away or moved to a neighbouring room), Storm prices each on the robot's sub-model
(:func:`assured_marl.synthesis.assignment.options_for`), and a share enters when its reduced
cost is negative. When no proposal improves, or the LP stalls (it falls by less than
:data:`STALL` over a few rounds), the MILP of
:func:`~assured_marl.synthesis.assignment.assign` picks the team from every share priced, and
the team is polished: the shares one step from its own are priced and the MILP solved again,
while the team's energy falls. When no team of the shares found covers the visits exactly, a
repair step first finds one: a team that covers them at least, with its surplus visits trimmed.
After a stall the search goes on while there is no team, or it is more than :data:`GAP` above
the LP.

The proposals are a neighbourhood, not an exact pricing problem (that would be one robot's MDP
over every room's counter, as large as the problem composition avoids), so the result is the best
assignment over the shares found; the report gives how many were priced.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from assured_marl import vocabulary as vocab
from assured_marl.domain import Domain

REDUCED_COST_TOLERANCE = 1e-7
"""A share enters the pool when its reduced cost is below minus this (the joint path's
``SynthesisConfig.tolerance`` default)."""

STALL = 0.02
"""Column generation pauses once the LP has fallen by less than this fraction over its last
``patience`` rounds, and the team is polished from there: on the 24-room plant the last dozen
rounds of a 30-round search lowered the LP by 2 % and did not give a better team."""

GAP = 0.02
"""A paused search goes on unless its polished team is within this fraction of the LP over
every share priced (the bound the report gives)."""

UNCOVERED = 1e3
"""Cost of a visit that no share makes yet: keeps the first master LPs feasible."""

Quota = tuple[tuple[int, int], ...]


@dataclass
class Master:
    """The LP relaxation on the current shares: its value, the share weights and the duals."""

    value: float
    weights: np.ndarray
    room_price: dict[int, float]
    robot_price: float
    risk_price: float
    log_finished_price: float
    uncovered: float


def team_values(bound: vocab.Bound, options: list) -> np.ndarray:
    """Each option's value that ``bound`` is on, on the scale where the team's is their sum
    (:meth:`~assured_marl.vocabulary.Bound.team_value`): a row of the assignment's programmes."""
    return np.array([bound.team_value(o.value_for(bound)) for o in options])


def master(domain: Domain, options: list, makespan_weight: float = 0.0) -> Master:
    """The assignment LP on ``options`` with a slack per room at :data:`UNCOVERED` per visit.

    The makespan term is left out of the relaxation (its LP bound is weak); the MILP keeps it.
    """
    ids = domain.room_ids
    n, k = len(options), len(ids)
    energy = np.array([o.energy for o in options])
    cost = np.concatenate([energy, np.full(k, UNCOVERED)])
    cover = np.hstack([np.array([[float(o.visits(r)) for o in options] for r in ids]), np.eye(k)])
    # at most one share per robot; then risks add up to C3 and P multiplies to C1 (logs add)
    team = [b.row(team_values(b, options), b.team_bound(domain)) for b in vocab.TEAM_BOUNDS]
    a_ub = np.vstack([np.concatenate([np.ones(n), np.zeros(k)])] + [np.concatenate([a, np.zeros(k)]) for a, _ in team])
    b_ub = [domain.robots] + [b if math.isfinite(b) else UNCOVERED for _, b in team]  # C1 = 0: no row to speak of
    res = linprog(
        cost,
        A_ub=a_ub,
        b_ub=b_ub,
        A_eq=cover,
        b_eq=[domain.visits_of(r) for r in ids],
        bounds=[(0, 1)] * n + [(0, None)] * k,
        method="highs",
    )
    if res.status != 0:
        raise RuntimeError(f"team master LP: {res.message}")
    y_eq, y_ub = res.eqlin.marginals, res.ineqlin.marginals
    return Master(
        value=float(res.fun),
        weights=res.x[:n],
        room_price=dict(zip(ids, map(float, y_eq))),
        robot_price=float(y_ub[0]),
        risk_price=float(y_ub[1]),
        log_finished_price=float(y_ub[2]),
        uncovered=float(res.x[n:].sum()),
    )


def team_objective(chosen: list, makespan_weight: float = 0.0) -> float:
    """The assignment's objective for a team: ``(1 - w) x total energy + w x the largest robot's``."""
    energy = [o.energy for o in chosen]
    return (1.0 - makespan_weight) * sum(energy) + makespan_weight * max(energy, default=0.0)


def reduced_cost(m: Master, option) -> float:
    """``energy - A^T y``: negative when the share would lower the master's value."""
    gain = sum(m.room_price[r] * q for r, q in option.quota)
    gain += m.robot_price + m.risk_price * option.risk - m.log_finished_price * math.log(option.finished)
    return option.energy - gain


def neighbours(domain: Domain, quota: Quota) -> set[Quota]:
    """Shares one step from ``quota``: one more or one fewer visit to a served room or a room
    next to one, or a served room's visits moved to a room next to it."""
    share = dict(quota)
    near = {m.dst for r in share for m in domain.moves_from(r)} | set(share)
    out: list[dict[int, int]] = []
    for r in near:
        for dq in (1, -1):
            if 0 <= share.get(r, 0) + dq <= domain.visits:
                out.append({**share, r: share.get(r, 0) + dq})
    for r in share:
        for m in domain.moves_from(r):
            if m.dst not in share:
                moved = {**share, m.dst: share[r]}
                del moved[r]
                out.append(moved)
    return {tuple(sorted((r, q) for r, q in s.items() if q > 0)) for s in out if any(s.values())}


def surplus_trimmed(domain: Domain, team: list) -> set[Quota]:
    """Shares of ``team`` with surplus visits taken away: for each room the team visits more often
    than it needs, every member's share with one to all of the surplus removed there, and each
    member's share with the whole surplus removed from every such room it serves."""
    surplus = {r: sum(o.visits(r) for o in team) - domain.visits_of(r) for r in domain.room_ids}
    surplus = {r: s for r, s in surplus.items() if s > 0}
    out: list[dict[int, int]] = []
    for o in team:
        share = dict(o.quota)
        served = [r for r in surplus if share.get(r, 0) > 0]
        for r in served:
            out += [{**share, r: share[r] - cut} for cut in range(1, min(surplus[r], share[r]) + 1)]
        if len(served) > 1:
            out.append({**share, **{r: max(0, share[r] - surplus[r]) for r in served}})
    return {tuple(sorted((r, q) for r, q in s.items() if q > 0)) for s in out if any(s.values())}


def first_shares(domain: Domain) -> list[Quota]:
    """One share per room (all of its visits), and one per pair of neighbouring rooms (all of
    both rooms' visits, made by going back and forth: every move is a visit)."""
    singles = [((r, domain.visits),) for r in domain.room_ids]
    pairs = {tuple(sorted({(m.src, domain.visits), (m.dst, domain.visits)})) for m in domain.moves if m.src != m.dst}
    return singles + sorted(pairs)


def generate(
    domain: Domain,
    price: Callable[[Iterable[Quota]], list],
    *,
    max_rounds: int = 30,
    per_round: int = 60,
    patience: int = 3,
    stall: float = STALL,
    gap: float = GAP,
    makespan_weight: float = 0.0,
    fits: Callable[[Quota], bool] = lambda quota: True,
    choose: Callable[[list], list | None] | None = None,
    max_polish: int = 10,
    cover: Callable[[list], list | None] | None = None,
    max_repair: int = 10,
) -> tuple[list, dict]:
    """Shares and Storm's options for them, by column generation; returns the options and stats.

    ``price`` maps a batch of shares to their options (a list per share; run in parallel by the
    caller). Options that break C2 on some run never enter the master. Each round prices the
    ``per_round`` likeliest new shares next to those in use; the search stops after ``patience``
    rounds in a row with no improving share, or after ``max_rounds``. With ``choose`` and
    ``makespan_weight = 0`` it also pauses once the LP covers every visit and has fallen by
    less than ``stall`` (a fraction) over the last ``patience`` rounds: the team is chosen and
    polished from the shares found, and column generation goes on (to its next pause or its end)
    only while there is no such team, or it is more than ``gap`` above the LP over every share
    priced. (The LP leaves the makespan term out, so it bounds nothing else.) A share that does
    not ``fit`` (its sub-model would be too large) is never priced.

    With ``choose`` (the assignment MILP: options to the chosen ones, or None), the search then
    polishes the team it picks: every share one step from a chosen one is priced and the MILP
    solved again, until the team's objective (:func:`team_objective`) stops falling or after ``max_polish`` rounds in all. The LP's
    duals lead to shares that mix well fractionally; the whole team needs shares that fit
    together exactly, and those are next to the ones it already has.

    When no team of the shares found covers the visits exactly (on a large plant the LP can be
    covered by fractions of shares that no whole team matches), ``cover`` (the MILP with each
    room visited at least as often as it needs) picks a team with surplus visits, and the repair
    step (:func:`surplus_trimmed`) prices its shares with the surplus taken away, until
    ``choose`` finds an exact team, ``cover`` finds no team, no trimmed share is new, or
    ``max_repair`` rounds have passed (each time an exact team is sought: at a pause and again
    after it). A covering team is never the result: only ``choose``'s is.
    """
    seen: set[Quota] = set()
    pool: list = []
    too_large = 0

    def add(quotas: Iterable[Quota]) -> int:
        nonlocal too_large
        fresh = [q for q in quotas if q not in seen]
        seen.update(fresh)
        small = [q for q in fresh if fits(q)]
        too_large += len(fresh) - len(small)
        found = [o for opts in price(small) for o in opts if vocab.C2.met(domain, o.energy_per_run)]
        pool.extend(found)
        return len(found)

    add(first_shares(domain))
    rounds, idle, m = 0, 0, None
    lp: list[float] = []  # the master's value at the start of each round

    # the LP leaves the makespan term out (:func:`master`): it bounds the MILP's objective only
    # at ``makespan_weight = 0``, so only then is a pause judged against it
    pauses = choose is not None and stall > 0 and makespan_weight == 0

    def lp_stalled() -> bool:
        if not pauses or len(lp) <= patience or m.uncovered > vocab.TOLERANCE:
            return False
        return lp[-1] > (1.0 - stall) * lp[-1 - patience]

    def column_rounds() -> bool:
        """Rounds until the search ends (then False) or its LP stalls (True)."""
        nonlocal rounds, idle, m
        while rounds < max_rounds and idle < patience:
            m = master(domain, pool, makespan_weight)
            lp.append(m.value)
            if lp_stalled():
                return True
            rounds += 1
            in_use = [o for o, w in zip(pool, m.weights) if w > vocab.TOLERANCE]
            ranked = sorted(pool, key=lambda o: reduced_cost(m, o))[: max(4, len(in_use))]
            proposals = {q for o in {id(o): o for o in in_use + ranked}.values() for q in neighbours(domain, o.quota)}
            # the visits' worth at the duals, less their cheapest cost: the likeliest to improve first
            cheapest = min(mv.energy for mv in domain.moves)
            worth = {q: sum((m.room_price[r] - cheapest) * v for r, v in q) for q in proposals - seen}
            proposals = sorted(worth, key=lambda q: (-worth[q], q))[:per_round]
            if not proposals:
                return False
            before = len(pool)
            add(proposals)
            # no improving share among the likeliest: price the next ones before giving up
            idle = 0 if any(reduced_cost(m, o) < -REDUCED_COST_TOLERANCE for o in pool[before:]) else idle + 1
        return False

    paused = column_rounds()
    stalled_at = rounds if paused else None
    polish_rounds = repair_rounds = resumed = 0
    if choose is not None:

        def exact_team() -> list | None:
            # ``max_repair`` rounds each time: a pause's small pool may need them all in vain,
            # and the larger pool the search goes on to gets its own
            nonlocal repair_rounds
            chosen = choose(pool)
            for _ in range(max_repair):
                if chosen is not None or cover is None:
                    break
                covering = cover(pool)
                trimmed = set() if covering is None else surplus_trimmed(domain, covering) - seen
                if not trimmed:
                    break
                repair_rounds += 1
                add(sorted(trimmed))
                chosen = choose(pool)
            return chosen

        def polished(chosen: list | None) -> list | None:
            nonlocal polish_rounds  # ``max_polish`` rounds in all, over every pause
            while polish_rounds < max_polish:
                if chosen is None:
                    break
                before = team_objective(chosen, makespan_weight)
                near = {q for o in chosen for q in neighbours(domain, o.quota)} - seen
                if not near:
                    break
                polish_rounds += 1
                add(sorted(near))
                chosen = choose(pool)
                if chosen is None or team_objective(chosen, makespan_weight) >= before - vocab.TOLERANCE * max(
                    1.0, before
                ):
                    break
            return chosen

        chosen = polished(exact_team())
        # a stalled search goes on while its shares make no team, or none within ``gap`` of the
        # LP over every share priced: the LP's duals now include the polished team's neighbours
        while paused and (
            chosen is None
            or team_objective(chosen, makespan_weight) > (1 + gap) * master(domain, pool, makespan_weight).value
        ):
            lp.clear()  # a fresh window: the next pause is judged on the rounds from here
            resumed += 1
            paused = column_rounds()
            chosen = polished(exact_team())
    if pool and (m is None or len(pool) > len(m.weights)):
        m = master(domain, pool, makespan_weight)  # the bound over every share priced, polish and repair included
    stats = {
        "rounds": rounds,
        "stalled_at": stalled_at,
        "resumed": resumed,
        "polish_rounds": polish_rounds,
        "repair_rounds": repair_rounds,
        "shares_priced": len(seen) - too_large,
        "shares_too_large": too_large,
        "options": len(pool),
        "lp_value": m.value if m else None,
        "lp_uncovered": m.uncovered if m else None,
    }
    return pool, stats
