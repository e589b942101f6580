"""Size limits checked before any work: a run far beyond what a machine holds or finishes is
refused at once, in one line that gives the estimate and names the flag that raises the limit,
instead of allocating tens of gigabytes or running for weeks.

The constants were measured (2 CPUs, Python 3.12): one episode's row of ``learn``'s results
costs about 1.5 KB as a dict, 0.8 KB in the DataFrame and 0.7 KB as CSV text; one episode of the
paper's domain takes about 4 ms alone and 13 ms on a loaded machine; ``generate``'s plant costs
time quadratic in its rooms (about 30 s at 3,000).
"""

from __future__ import annotations

from dataclasses import dataclass

from assured_marl.errors import SizeError

BYTES_PER_ROW = 4096
"""Peak memory per row of results (an episode of one condition and seed), with margin."""

SECONDS_PER_EPISODE = 0.005
"""One simulated episode of the paper's domain on one CPU (a larger domain takes longer)."""


@dataclass(frozen=True)
class Limits:
    """The limits and the flags that raise them; the defaults are far above the paper's runs
    (20 seeds x 200 episodes x 2 conditions, with 10 greedy rollouts each: 88,000 episodes)."""

    max_episodes: int = 20_000_000
    """``--max-episodes``: simulated episodes of one ``learn`` (learning, greedy rollouts and
    evaluation, over every condition and seed); about a CPU-day on the paper's domain."""
    max_memory_gb: float = 4.0
    """``--max-memory``: the estimated memory of ``learn``'s results, in GB."""
    max_cells: int = 10_000
    """``--max-cells``: cells of one ``sweep``."""
    max_rooms: int = 200
    """``--max-rooms``: rooms of a plant ``generate`` writes."""
    max_robots: int = 100
    """``--max-robots``: robots of a plant ``generate`` writes."""


def learn_size(
    *, episodes: int, seeds: int, conditions: int, evaluate: int, greedy_rollouts: int, rolled_out: int | None = None
) -> tuple[int, int]:
    """``(simulated episodes, bytes of results)`` of a ``learn`` run: ``episodes`` per condition
    and seed, ``rolled_out`` of them (default: all) followed by ``greedy_rollouts`` greedy ones,
    and ``evaluate`` evaluation episodes per condition (up to twice that for the post-shield)."""
    rows = conditions * (seeds * episodes + 2 * evaluate)
    rolled = episodes if rolled_out is None else rolled_out
    simulated = conditions * (seeds * (episodes + rolled * greedy_rollouts) + 2 * evaluate)
    return simulated, rows * BYTES_PER_ROW


def check_learn(
    *,
    episodes: int,
    seeds: int,
    conditions: int,
    evaluate: int,
    greedy_rollouts: int,
    rolled_out: int | None = None,
    limits: Limits,
) -> None:
    """Refuse a ``learn`` run above :class:`Limits` (raises :class:`SizeError`)."""
    simulated, memory = learn_size(
        episodes=episodes,
        seeds=seeds,
        conditions=conditions,
        evaluate=evaluate,
        greedy_rollouts=greedy_rollouts,
        rolled_out=rolled_out,
    )
    what = (
        f"{episodes:,} episodes x {seeds:,} seeds x {conditions} conditions, {greedy_rollouts} greedy rollouts "
        f"after {episodes if rolled_out is None else rolled_out:,} of them, + evaluation = {simulated:,} simulated episodes, "
        f"about {simulated * SECONDS_PER_EPISODE / 3600:,.1f} CPU-hours and {memory / 1e9:,.1f} GB of results"
    )
    if simulated > limits.max_episodes:
        raise SizeError(f"learn: {what}, above --max-episodes {limits.max_episodes:,} (raise it, or run less)")
    if memory > limits.max_memory_gb * 1e9:
        raise SizeError(f"learn: {what}, above --max-memory {limits.max_memory_gb:g} GB (raise it, or run less)")


def check_cells(src: str, cells: int, limits: Limits) -> None:
    """Refuse a sweep of more than ``limits.max_cells`` cells, before the grid is built."""
    if cells > limits.max_cells:
        raise SizeError(
            f"{src}: the grid has {cells:,} cells, above --max-cells {limits.max_cells:,} (raise it, or split the sweep)"
        )


def check_plant(rooms: int, robots: int, limits: Limits) -> None:
    """Refuse a generated plant above ``limits.max_rooms`` rooms or ``limits.max_robots`` robots."""
    if rooms > limits.max_rooms:
        raise SizeError(f"--rooms: {rooms:,} is above --max-rooms {limits.max_rooms:,} (raise it to generate more)")
    if robots > limits.max_robots:
        raise SizeError(f"--robots: {robots:,} is above --max-robots {limits.max_robots:,} (raise it to generate more)")
