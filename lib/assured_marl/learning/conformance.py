"""Conformance monitor: do the simulator's running outcome counts still fit the calibration?

While learners run, every committed move's outcome is counted
(:class:`~assured_marl.learning.calibration.Counts`). After each episode the monitor asks, for
navigation faults and for damage separately, whether the total count is consistent with *some*
probabilities inside the calibration's intervals. With ``n_m`` trials of move ``m`` whose
probability lies in ``[lo_m, hi_m]``, the count is a sum of independent Bernoullis with mean at
most ``mu_hi = sum n_m hi_m`` and at least ``mu_lo = sum n_m lo_m``; by Hoeffding's theorem on
such sums (1956) the binomial with the same mean bounds its tails: ``P(X >= K)`` for
``K >= mu_hi + 1`` and ``P(X <= K)`` for ``K <= mu_lo - 1``.
Pooling over moves is what makes a drift visible quickly: a world whose faults all run at 3x
the rate shows in the total long before it shows in any one move.

The monitor tests after every episode, so its level is spent as ``alpha / (t (t + 1))`` at
episode ``t`` (these sum to ``alpha`` over an endless run) and split over the four tails: the
probability that a run whose world lies inside the intervals is ever flagged is at most
``alpha``. A flagged run stays flagged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from assured_marl.learning.calibration import Counts

DEFAULT_ALPHA = 0.05
"""Chance that a conforming world is ever flagged, over a whole run."""


def _log_tail(k: int, mu: float, n: int) -> float:
    """log of a bound on the tail of ``k`` for a sum of ``n`` independent Bernoullis with mean
    ``mu``: by Hoeffding (1956) the binomial ``Bin(n, mu / n)`` tail bounds it, ``P(X >= k)``
    for ``k >= mu + 1`` and ``P(X <= k)`` for ``k <= mu - 1``; 0 (a bound of 1) otherwise."""
    from scipy import stats

    if n == 0:
        return 0.0
    p = min(1.0, mu / n)
    if k >= mu + 1:
        return float(stats.binom.logsf(k - 1, n, p))
    if k <= mu - 1:
        return float(stats.binom.logcdf(k, n, p))
    return 0.0


@dataclass
class ConformanceMonitor:
    """Running conformance of simulator counts with a calibration file's intervals.

    Attributes:
        calibration: The calibration file's content (:func:`~assured_marl.learning.calibration.intervals`).
        alpha: Chance of ever flagging a world inside the intervals.
        episodes: Episodes checked so far.
        left_at: The first episode (from 1) at which the counts left the intervals, or None.
        reason: What left them, in words.
    """

    calibration: dict
    alpha: float = DEFAULT_ALPHA
    episodes: int = 0
    left_at: int | None = None
    reason: str = ""
    _fault: dict = field(default_factory=dict)
    _damage: dict = field(default_factory=dict)

    def __post_init__(self):
        self._fault = {m["move"]: tuple(m["fault_interval"]) for m in self.calibration["moves"]}
        self._damage = {
            (r["room"], r["entry"], r["exit"]): tuple(r["damage_interval"]) for r in self.calibration["passes"]
        }

    def check(self, counts: Counts) -> bool:
        """Whether the counts so far conform; call once per episode."""
        self.episodes += 1
        if self.left_at is not None:
            return False
        t = self.episodes
        log_level = math.log(self.alpha / (t * (t + 1)) / 4)
        groups = (
            ("navigation faults", counts.faults, counts.traversals, self._fault),
            ("damages", counts.damages, counts.passes, self._damage),
        )
        for name, hits, trials, bounds in groups:
            k, n = sum(hits.values()), sum(trials.values())
            lo = sum(trials[key] * bounds[key][0] for key in trials)
            hi = sum(trials[key] * bounds[key][1] for key in trials)
            if k > hi and _log_tail(k, hi, n) < log_level:
                self.left_at, self.reason = t, f"{k} {name} where the intervals allow about {hi:.1f} at most"
            elif k < lo and _log_tail(k, lo, n) < log_level:
                self.left_at, self.reason = t, f"{k} {name} where the intervals need about {lo:.1f} at least"
            if self.left_at is not None:
                return False
        return True


def drift_line(learning, calibration: str) -> str:
    """One line: whether every run's counts stayed inside the calibration's intervals, or the
    earliest episode at which one left them."""
    left = learning[~learning["conforms"].astype(bool)]
    if left.empty:
        return f"conformance: every run's outcome counts stayed inside the intervals of {calibration}"
    first = left.groupby(["condition", "seed"]).episode.min()
    runs = len(first)
    total = learning.groupby(["condition", "seed"]).ngroups
    (cond, seed), ep = min(first.items(), key=lambda kv: kv[1])
    return (
        f"conformance: the simulator left the intervals of {calibration} in {runs} of {total} runs, first in "
        f"{cond} seed {seed} at episode {ep + 1}; its guarantees no longer cover this world (recalibrate)"
    )
