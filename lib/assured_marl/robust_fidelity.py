"""Does the robust guarantee hold in the simulator? Calibrate, synthesise robustly, learn inside
the robust mask, and compare each seed's greedy episodes with the robust bounds.

For each seed, the simulator's 95 % Clopper-Pearson interval of P(finished) from its greedy
episodes should reach the robust lower bound or lie above it; the 95 % t-interval of its mean
joint risk should reach the robust upper bound or lie below it; and no episode's battery use
should pass the robust every-run bound. ``benchmarks/run.py --only robust`` and notebook 02 call
:func:`fidelity`; :func:`plot_robust` draws ``figure_robust``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from assured_marl.domain import Domain


@dataclass(frozen=True)
class FidelityConfig:
    """What the fidelity check runs.

    Attributes:
        calibration_episodes: Simulator episodes the calibration counts.
        confidence: Simultaneous confidence of the calibration's intervals.
        seeds: Learning seeds.
        episodes: Learning episodes per seed.
        greedy_episodes: Greedy episodes per seed after learning, measured in the simulator.
        seed: Root seed of the calibration and of learning.
    """

    calibration_episodes: int = 2000
    confidence: float = 0.99
    seeds: int = 20
    episodes: int = 200
    greedy_episodes: int = 200
    seed: int = 2021


def fidelity(domain: Domain, config: FidelityConfig | None = None, *, workers: int = 2) -> dict:
    """Run the whole check; returns ``{"calibration", "robust", "table", "summary"}``."""
    from scipy import stats

    from assured_marl.learning.calibration import Calibration, CalibrationConfig, calibrate
    from assured_marl.learning.experiments import ExperimentConfig, run_experiment
    from assured_marl.learning.q_learning import QConfig
    from assured_marl.synthesis.robust import robust_stage2

    cfg = config or FidelityConfig()
    t0 = time.perf_counter()
    data = calibrate(domain, CalibrationConfig(cfg.calibration_episodes, cfg.confidence, cfg.seed))
    cal = Calibration(*_parsed(domain, data), cfg.confidence, "<calibration>", data)
    t_cal = time.perf_counter() - t0
    res = robust_stage2(domain, cal)
    if not res.feasible:
        return {"calibration": data, "robust": res, "table": pd.DataFrame(), "summary": {"feasible": False}}
    mask = res.files()["mask.json"]
    exp = ExperimentConfig(
        conditions=("constrained",),
        seeds=cfg.seeds,
        root_seed=cfg.seed,
        q=QConfig(episodes=cfg.episodes),
        evaluation_episodes=cfg.greedy_episodes * cfg.seeds,
        greedy_rollouts=0,
    )
    _, evaluation = run_experiment(domain, exp, mask, workers=workers)[:2]
    worst = res.mask
    budget_used = [(1.0 - evaluation[f"battery_robot_{i}"]) * domain.battery for i in range(1, domain.robots + 1)]
    evaluation = evaluation.assign(battery_used_max=np.max(np.vstack([b.to_numpy() for b in budget_used]), axis=0))
    rows = []
    for seed, g in evaluation.groupby("seed"):
        n, k = len(g), int(g.c1_ok.sum())
        lo = 0.0 if k == 0 else float(stats.beta.ppf(0.025, k, n - k + 1))
        hi = 1.0 if k == n else float(stats.beta.ppf(0.975, k + 1, n - k))
        r = g.joint_risk.to_numpy()
        half = float(stats.t.ppf(0.975, n - 1) * r.std(ddof=1) / np.sqrt(n))
        rows.append(
            {
                "seed": seed,
                "episodes": n,
                "finished": k / n,
                "finished_lo": lo,
                "finished_hi": hi,
                "finished_ok": hi >= worst.finished - 1e-12,
                "risk": r.mean(),
                "risk_lo": r.mean() - half,
                "risk_hi": r.mean() + half,
                "risk_ok": r.mean() - half <= worst.risk + 1e-12,
                "battery_max": float(g.battery_used_max.max()),
                "battery_ok": float(g.battery_used_max.max()) <= max(worst.energy_per_run) + 1e-9,
            }
        )
    table = pd.DataFrame(rows)
    nominal = res.nominal.mask.worst
    summary = {
        "feasible": True,
        "calibration_episodes": cfg.calibration_episodes,
        "confidence": cfg.confidence,
        "calibration_seconds": t_cal,
        "nominal_finished": nominal.finished,
        "nominal_risk": nominal.risk,
        "robust_finished": worst.finished,
        "robust_risk": worst.risk,
        "robust_battery_every_run": max(worst.energy_per_run),
        "seeds_finished_ok": int(table.finished_ok.sum()),
        "seeds_risk_ok": int(table.risk_ok.sum()),
        "seeds_battery_ok": int(table.battery_ok.sum()),
        "seeds": len(table),
        "robust_stage2_seconds": res.timings["robust_stage2"],
        "nominal_stage2_seconds": res.timings["nominal_stage2"],
        "robust_over_nominal": res.timings["robust_over_nominal"],
        "rounds": res.rounds,
    }
    return {"calibration": data, "robust": res, "table": table, "summary": summary}


def _parsed(domain: Domain, data: dict):
    """The calibration's intervals as :class:`~assured_marl.learning.calibration.Calibration`
    holds them, straight from the dict :func:`calibrate` returns."""
    fault = {m["move"]: tuple(m["fault_interval"]) for m in data["moves"]}
    damage = {(r["room"], r["entry"], r["exit"]): tuple(r["damage_interval"]) for r in data["passes"]}
    risk = {(r["room"], r["entry"], r["exit"]): r["risk_upper"] for r in data["passes"]}
    return fault, damage, risk


def plot_robust(summary: dict, table: pd.DataFrame, folder=None):
    """``figure_robust``: nominal guarantee, robust guarantee and the simulator's per-seed
    values of P(finished) and mean risk, side by side."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, key, label in ((axes[0], "finished", "P(finished)"), (axes[1], "risk", "mean joint risk")):
        x = np.arange(len(table))
        ax.errorbar(
            x,
            table[key],
            yerr=[table[key] - table[f"{key}_lo"], table[f"{key}_hi"] - table[key]],
            fmt="o",
            ms=3,
            color="0.3",
            label="simulator, 95 % interval per seed",
        )
        ax.axhline(summary[f"nominal_{key}"], color="tab:blue", ls="--", label="nominal guarantee (AMDP)")
        ax.axhline(summary[f"robust_{key}"], color="tab:red", label="robust guarantee (intervals)")
        ax.set_xlabel("learning seed")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel(label)
    axes[0].legend(loc="center left", fontsize=7)
    fig.suptitle(
        f"Guarantees of the robust mask against the simulator (calibrated from {summary['calibration_episodes']} "
        f"episodes, confidence {summary['confidence']:g})",
        fontsize=9,
    )
    fig.tight_layout()
    if folder is not None:
        from assured_marl.plots import save

        save(fig, "figure_robust", folder)
    return fig
