"""How the monolithic AMDP grows with the team: model size and stage-2 cost per team size."""

from __future__ import annotations

import resource
import time

import matplotlib.pyplot as plt
import pandas as pd

from .domain import Domain
from .model import build_amdp
from .synthesis import synthesise


def peak_rss_gb() -> float:
    """Peak resident memory of this process so far, in GB (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


def measure_team(base: Domain, robots: int) -> dict:
    """Build the monolithic AMDP for ``robots`` robots and synthesise on it (no mask)."""
    d = base.with_(robots=robots)
    amdp = build_amdp(d)
    t = time.perf_counter()
    s = synthesise(amdp)
    return {
        "robots": robots,
        "rooms": len(d.rooms),
        **{k: v for k, v in amdp.summary().items()},
        "synthesis_seconds": time.perf_counter() - t,
        "feasible": s.feasible,
        "energy": s.verified.energy if s.verified else None,
        "peak_rss_gb": peak_rss_gb(),
    }


def plot_scaling(table: pd.DataFrame, ax=None):
    """States, choices and seconds against team size, on a log scale."""
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 3.4))
    ax.semilogy(table.robots, table.states, marker="o", label="states")
    ax.semilogy(table.robots, table.choices, marker="s", label="choices")
    ax2 = ax.twinx()
    ax2.semilogy(table.robots, table.build_seconds, marker="^", color="#2ca02c", linestyle="--", label="build (s)")
    ax2.semilogy(table.robots, table.synthesis_seconds, marker="v", color="#9467bd", linestyle="--", label="synthesis (s)")
    ax2.set_ylabel("seconds")
    ax.set_xlabel("robots")
    ax.set_ylabel("size")
    ax.set_xticks(list(table.robots))
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="upper left", fontsize=7)
    ax.set_title("Scaling of the monolithic AMDP")
    return ax
