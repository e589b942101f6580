"""The options of every share and the assignment MILP that picks one per robot.

Each share of the visits is priced on its robot's sub-model (:func:`options_for`: a few
deterministic plans that Storm checks), and a small MILP on HiGHS (:func:`assign`) picks one
option per robot so that the visits are covered exactly once and the composed bounds hold;
:func:`binding_bounds` says whether C1 and C3 shape that choice.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_EXCEPTION, Future, wait
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.direct_build import build_share_amdp, supports
from assured_marl.abstraction.model import AMDP, build_amdp
from assured_marl.domain import Domain
from assured_marl.synthesis.column_generation import _Pricer
from assured_marl.synthesis.sub_domains import sub_domain
from assured_marl.synthesis.team_columns import team_objective, team_values
from assured_marl.synthesis.verification import verify_plan
from assured_marl.workers import capped_workers, stop_workers, worker_pool

SHARE_MAX_STATES = 200_000
"""The largest sub-model (estimated states) column generation prices: a share as large as the
whole plant (one robot making nearly every visit of a 10-room map: about 16 M estimated states)
would cost what the composition exists to avoid, and Storm's build alone takes minutes there."""

COVERING_NODES = 500
"""Branch-and-bound nodes HiGHS gets for the MILP with surplus visits allowed
(``assign(at_least=True)``), whose best team found within them is taken: the repair trims that
team's surplus anyway, and a node limit, unlike a time limit, gives the same team on a slower or
busier machine (a time limit of 300 s stays as a backstop)."""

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

    def value_for(self, bound: vocab.Bound) -> float:
        """The option's value that ``bound`` is on: P(finished), the battery used on its runs,
        or the risk."""
        return {vocab.C1.name: self.finished, vocab.C2.name: self.energy_per_run, vocab.C3.name: self.risk}[bound.name]


def options_for(domain: Domain, quota, through: bool = False) -> list[Option]:
    """Storm's plans for one share of the visits (run in a worker process; returns plain values).

    A pass-through share's sub-model is handed to Storm as a matrix (:func:`share_model`)."""

    amdp = share_model(sub_domain(domain, quota, through))
    quota = tuple(sorted(dict(quota).items()))
    pricer = _Pricer(amdp)
    out, seen, plans = [], set(), {}
    for w in WEIGHTS:
        # weights that differ only where the share's rewards are 0 (no risk to price) weigh every
        # choice alike: Storm would return the same plan, so it is not asked twice
        same = pricer.weighted(w).tobytes()
        choice = plans[same] if same in plans else plans.setdefault(same, pricer.plan(w))
        key = choice.tobytes()
        if key in seen:
            continue
        seen.add(key)
        v = verify_plan(amdp, choice)
        if v.finished <= 0.0:
            continue
        out.append(Option(quota, v.finished, v.risk, v.energy, v.energy_per_run[0], w, through))
    return out


def share_model(sub: Domain) -> AMDP:
    """The sub-model a share is priced on: built directly when
    :func:`~assured_marl.abstraction.direct_build.supports` it (a tenth of the time; see that
    module), from its PRISM text otherwise."""
    return build_share_amdp(sub) if supports(sub) else build_amdp(sub)


@contextmanager
def share_pricer(
    domain: Domain, through: bool, workers: int | None
) -> Iterator[Callable[[Iterable], list[list[Option]]]]:
    """A function from a batch of shares to their options (:func:`options_for` of each), over one
    process pool kept for the whole search when ``workers > 1``: column generation prices a
    batch per round, and a pool per batch would fork its workers anew every round."""
    if not workers or workers <= 1:
        yield lambda quotas: [options_for(domain, q, through) for q in quotas]
        return
    with worker_pool(capped_workers(workers)) as ex:

        def price(quotas: Iterable) -> list[list[Option]]:
            # one share a task: shares differ a hundredfold in cost, and the cheapest takes
            # milliseconds; the largest go first, so that no worker is left with one at the end
            quotas = list(quotas)
            futures: dict[int, Future] = {}
            for i in sorted(range(len(quotas)), key=lambda i: -_counter_states(quotas[i])):
                futures[i] = ex.submit(options_for, domain, quotas[i], through)
            done, _ = wait(futures.values(), return_when=FIRST_EXCEPTION)
            # a failing share ends the batch at once: the shares before it in the batch may be the
            # last submitted, so reading the results in order would wait for most of them first
            failed = next((f for f in futures.values() if f in done and f.exception() is not None), None)
            if failed is not None:
                raise failed.exception()
            return [futures[i].result() for i in range(len(quotas))]

        try:
            yield price
        except BaseException:
            stop_workers(ex)  # an error or Ctrl-C: do not wait for the shares still being priced
            raise


def _counter_states(quota) -> int:
    """How many values a share's visit counters take together: its sub-model's size, up to
    the rooms the robot can be in, which is what pricing it costs."""
    return math.prod(q + 1 for q in dict(quota).values())


def _price_all(domain: Domain, quotas: list, through: bool, workers: int | None) -> list[list[Option]]:
    """:func:`options_for` of every share, in a process pool when ``workers > 1``."""
    with share_pricer(domain, through, workers) as price:
        return price(quotas)


def assign(
    domain: Domain, options: list[Option], makespan_weight: float = 0.0, *, at_least: bool = False
) -> list[Option] | None:
    """The MILP: one option per working robot, rooms covered exactly once, bounds composed.

    With ``at_least``, each room gets at least its visits instead of exactly them: the repair
    step of :func:`~.team_columns.generate` starts from such a team and trims its surplus.

    The objective is ``(1 - w) x total expected energy + w x the largest robot's expected
    energy`` with ``w = makespan_weight``: 0 (the default) minimises the team's battery, 1 the
    busiest robot's, a proxy for the patrol's makespan. The largest energy is a variable ``M``
    with ``M >= energy_o x z_o`` for every option ``o``.
    """
    if not 0.0 <= makespan_weight <= 1.0:
        raise ValueError(f"makespan_weight: must be in [0, 1] (got {makespan_weight})")
    ok = [o for o in options if vocab.C2.met(domain, o.value_for(vocab.C2))]
    if not ok:
        return None
    ids = domain.room_ids
    n = len(ok)
    energy = np.array([o.energy for o in ok])
    cover = np.array([[float(o.visits(k)) for o in ok] for k in ids])
    rows = [
        (cover, domain.visits, np.inf if at_least else domain.visits),  # each room's visits, exactly (or at least)
        (np.ones((1, n)), 0.0, domain.robots),  # at most one set per robot
    ] + [  # risks add, P multiplies (logs add)
        (team_values(b, ok)[None, :], *b.interval(b.team_bound(domain))) for b in vocab.TEAM_BOUNDS
    ]
    # the last variable is M, the largest chosen energy: energy_o z_o - M <= 0
    cons = [LinearConstraint(np.hstack([a, np.zeros((a.shape[0], 1))]), lo, hi) for a, lo, hi in rows]
    cons.append(LinearConstraint(np.hstack([np.diag(energy), -np.ones((n, 1))]), -np.inf, 0.0))
    res = milp(
        np.append((1.0 - makespan_weight) * energy, makespan_weight),
        constraints=cons,
        integrality=np.append(np.ones(n), 0),
        bounds=Bounds(np.zeros(n + 1), np.append(np.ones(n), np.inf)),
        options={"node_limit": COVERING_NODES, "time_limit": 300} if at_least else {"time_limit": 60},
    )
    # a covering team only seeds the repair, so the best one found within the limit will do
    # (scipy reports HiGHS's node limit as status 4, a time limit as 1)
    if res.x is None or not (res.status == 0 or at_least):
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
    for b in (vocab.C1, vocab.C3):
        key = b.name
        alt = assign(domain.with_(constraints=replace(c, **{b.field: b.relaxed})), options, makespan_weight)
        without = None if alt is None else team_objective(alt, makespan_weight)
        out[key] = {
            "objective_without": without,
            "binds": None if without is None else bool(without < value - vocab.TOLERANCE * max(1.0, value)),
        }
    return out
