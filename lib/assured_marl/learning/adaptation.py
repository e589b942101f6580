"""Adapting to a drifted world: recalibrate, re-synthesise robustly, and go on learning.

A constrained run with a conformance monitor (``ExperimentConfig.calibration``) and
``ExperimentConfig.adapt`` reacts when the monitor flags its world:

1. **Recalibrate.** :func:`~assured_marl.learning.calibration.calibrate` runs its logging policy
   in the world the run is in now (the domain's ``simulator``, drift included) for
   ``adapt.episodes`` episodes and gives new intervals at ``adapt.confidence``.
2. **Re-synthesise.** :func:`~assured_marl.synthesis.robust.robust_stage2` finds a mask whose
   worst case, over every policy inside it and every model in the new intervals, meets C1-C3.
3. **Go on.** The new mask becomes the simulator's ``action_mask`` and learning goes on with the
   same Q-tables: the values of state-action pairs the new mask still allows are kept (the
   policy reuse of Riley's thesis, York 2023), and pairs it forbids are never chosen again. The
   monitor starts again from fresh counts, against the new intervals.

If the drifted world admits no robust mask, or the run has adapted ``MAX_ADAPTATIONS`` times
already, the run stops at that episode (results column ``stopped``), and it is neither evaluated
nor kept as a policy: going on would mean learning inside a mask that no longer guarantees
anything. The ``k``-th recalibration's seed is ``adapt.seed + k - 1``, the same for every run,
so every run that drifts into one world gets the same calibration and mask, and a process
computes them once. Column ``adaptations`` counts the adaptations made by the end of each episode
(the episode that was flagged included; on an evaluation row, all of the run's).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from assured_marl.domain import Domain
from assured_marl.learning.configs import CalibrationConfig

MAX_ADAPTATIONS = 3
"""A run adapts at most this often: a world that keeps leaving fresh intervals is not drifting
once but wandering, and a user must look at it."""


@dataclass(frozen=True)
class Adapted:
    """The outcome of one adaptation.

    Attributes:
        calibration: The new calibration file's content.
        mask: The new robust mask (``mask.json`` content), or None when the drifted world
            admits none.
        guarantee: The new mask's robust worst case and C1-C3 (None with no mask).
        failing: The bounds no robust mask meets (empty when there is a mask).
    """

    calibration: dict
    mask: dict | None
    guarantee: dict | None
    failing: tuple[str, ...] = ()

    def line(self, episode: int | None = None) -> str:
        """One line for the user: what the run adapted to, and what the new mask guarantees."""
        cal = self.calibration
        at = f" after episode {episode + 1}" if episode is not None else ""
        head = f"adapted{at}: recalibrated from {cal['episodes']} episodes of this world (confidence {cal['confidence']:g})"
        if self.mask is None:
            return f"{head}; no robust mask meets {', '.join(self.failing) or 'C1-C3'} there: learning stopped"
        g = self.guarantee
        return (
            f"{head}; new robust mask: P(finished) >= {g['finished']:.4f}, risk <= {g['risk']:.4f}, "
            f"C1-C3 {'met' if all(g['meets'].values()) else 'NOT met'}"
        )


_CACHE: dict[tuple, Adapted] = {}


def adapt(domain: Domain, config: CalibrationConfig) -> Adapted:
    """Recalibrate ``domain``'s world and synthesise a robust mask for it (module docstring)."""
    key = (domain, config)
    if key not in _CACHE:
        from assured_marl.learning.calibration import calibrate, check_calibration
        from assured_marl.synthesis.robust import robust_stage2

        data = calibrate(domain, config)
        rs = robust_stage2(domain, check_calibration(data, domain, "the recalibration"), with_nominal=False)
        if rs.feasible:
            _CACHE[key] = Adapted(data, rs.files()["mask.json"], rs.guarantee)
        else:
            _CACHE[key] = Adapted(data, None, None, tuple(rs.failing))
    return _CACHE[key]


def nth(config: CalibrationConfig, k: int) -> CalibrationConfig:
    """The recalibration of a run's ``k``-th adaptation (from 1): its own seed, so that a world
    that drifts again is measured afresh rather than read back from the first calibration."""
    return dataclasses.replace(config, seed=config.seed + k - 1)


def adapt_run(env, config: CalibrationConfig, done: int):
    """Adapt a running simulator (a :class:`~assured_marl.learning.calibration.RecordingEnv`)
    whose world left its intervals, after ``done`` adaptations: swap in the new robust mask and
    fresh counts. Returns ``(monitor, done + 1)`` with the monitor against the new intervals, or
    ``(None, done)`` when no robust mask exists or the run has adapted ``MAX_ADAPTATIONS``
    times already (module docstring)."""
    from assured_marl.learning.calibration import Counts
    from assured_marl.learning.conformance import ConformanceMonitor
    from assured_marl.learning.mask_table import MaskTable

    if done >= MAX_ADAPTATIONS:
        return None, done
    adapted = adapt(env.domain, nth(config, done + 1))
    if adapted.mask is None:
        return None, done
    env.mask = MaskTable(env.domain, adapted.mask)
    env.counts = Counts.empty(env.domain)
    return ConformanceMonitor(adapted.calibration), done + 1
