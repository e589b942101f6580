"""The patrolling literature's measures of one episode: mission time, average and worst idleness.

Idleness follows Portugal and Rocha (2016, "Cooperative multi-robot patrol with Bayesian
learning", *Autonomous Robots* 40): the *instantaneous idleness* of a room at time ``t`` is the
time since its last visit; it is sampled at every visit, just before the visit resets it. A
room's *average idleness* is the mean of its samples, the team's **average idleness** is the
mean over rooms of that, and the **worst idleness** is the largest sample of any room. Every
room counts as visited at the start (all idleness is 0 at ``t = 0``), as there.

**Mission time** is the time at which the mission finished: every room had its visits and no
robot was in a radioactive room (the simulator's ``success``); undefined (NaN) for an episode
that did not finish, so that it is averaged over finished episodes only.
"""

from __future__ import annotations

import math

import numpy as np


def idleness_samples(visit_times: dict[int, list[float]]) -> dict[int, np.ndarray]:
    """Each room's instantaneous idleness at each of its visits: the gaps between visit times
    (the first entry of each list is the start, ``0.0``)."""
    return {r: np.diff(np.asarray(t, dtype=float)) for r, t in visit_times.items()}


def numpy_sum(values: list[float]) -> float:
    """``numpy.add.reduce`` of ``values``, bit for bit, without an array for a short list.

    NumPy adds fewer than 8 values one after another from the first, and longer runs in pairwise
    blocks; an episode's handful of gaps per room is summed here at Python's speed, with the
    same rounding (a test checks it against NumPy)."""
    if len(values) >= 8:
        return float(np.add.reduce(np.asarray(values, dtype=float)))
    total = 0.0
    for v in values:
        total += v
    return total


def _gaps(times: list[float]) -> list[float]:
    return [b - a for a, b in zip(times, times[1:])]


def average_idleness(visit_times: dict[int, list[float]]) -> float:
    """Mean over rooms of each room's mean idleness at its visits (NaN if a room has none)."""
    per_room = [numpy_sum(g) / len(g) if g else math.nan for g in map(_gaps, visit_times.values())]
    return numpy_sum(per_room) / len(per_room) if per_room else math.nan


def worst_idleness(visit_times: dict[int, list[float]]) -> float:
    """The largest idleness any room had at any of its visits (NaN if no room was visited)."""
    gaps = [max(g) for g in map(_gaps, visit_times.values()) if g]
    return float(max(gaps)) if gaps else math.nan


def patrol_measures(env) -> dict:
    """An episode's ``mission_time``, ``avg_idleness`` and ``worst_idleness`` (seconds), and
    ``queue_seconds`` (time robots spent waiting for a single-file hallway, summed)."""
    return {
        "mission_time": float(env.time) if env.success else math.nan,
        "avg_idleness": average_idleness(env.visit_times),
        "worst_idleness": worst_idleness(env.visit_times),
        "queue_seconds": float(sum(env.queued)),
    }
