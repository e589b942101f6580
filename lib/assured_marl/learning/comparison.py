"""Final policies judged on their own, and learned policies against the policies that do not learn.

:func:`final_policies` reads the evaluation table (each condition's final greedy policies, or a
baseline, run on the same evaluation seeds) and the learning table (what happened while
exploring), one row per condition. :func:`improvement` compares a learned condition with a
baseline seed by seed: seed ``k`` of every condition is evaluated on the same environment seeds,
so the per-seed ratio is a paired comparison.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from assured_marl import vocabulary as vocab
from assured_marl.domain import Domain
from assured_marl.learning.analysis import clopper_pearson, mean_interval

MEASURES = ("mission_time", "avg_idleness", "worst_idleness")
"""The patrolling measures (seconds), averaged per seed over the episodes that finished."""


def _per_seed(g: pd.DataFrame, column: str) -> pd.Series:
    """Per-seed mean of ``column``; the patrolling measures over the episodes that finished."""
    if column in MEASURES:
        g = g[g.c1_ok.astype(bool)]
    return g.groupby("seed")[column].mean().dropna()


def final_policies(evaluation: pd.DataFrame, domain: Domain, learning: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per condition: the final greedy policies (or the baseline) on their own.

    Columns: ``episodes``; ``breaks C2`` with its Clopper-Pearson interval; ``mean risk`` with
    a 95 % interval over seeds and ``within C3`` (the interval's top within the bound);
    ``finished`` with its interval; each of :data:`MEASURES` with a 95 % interval over seeds
    (finished episodes only); and, from ``learning``, ``exploration breaks C2``: the share of the
    learning episodes themselves that broke C2 (for a baseline, its own episodes).
    """
    rows = []
    for cond, g in evaluation.groupby("condition", sort=False):
        n = len(g)
        broke = int((~g.c2_ok.astype(bool)).sum())
        fin = int(g.c1_ok.astype(bool).sum())
        risk, rlo, rhi = mean_interval(g.groupby("seed").joint_risk.mean())
        row = {
            "condition": cond,
            "episodes": n,
            "breaks C2": broke / n,
            "breaks C2, 95% high": clopper_pearson(broke, n)[1],
            "mean risk": risk,
            "mean risk, 95% low": rlo,
            "mean risk, 95% high": rhi,
            "within C3": vocab.C3.met(domain, rhi),
            "finished": fin / n,
            "finished, 95% low": clopper_pearson(fin, n)[0],
            "finished, 95% high": clopper_pearson(fin, n)[1],
        }
        for m in MEASURES:
            mean, lo, hi = mean_interval(_per_seed(g, m)) if len(_per_seed(g, m)) else (np.nan,) * 3
            row.update({m: mean, f"{m}, 95% low": lo, f"{m}, 95% high": hi})
        if learning is not None:
            lg = learning[learning.condition == cond]
            row["exploration breaks C2"] = float((~lg.c2_ok.astype(bool)).mean()) if len(lg) else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def improvement(evaluation: pd.DataFrame, learned: str, baseline: str, column: str) -> dict:
    """How much ``learned`` lowers ``column`` against ``baseline``: per seed,
    ``1 - learned / baseline`` of the per-seed means, then the mean and its 95 % interval over
    seeds. ``goal met`` is a mean of at least 10 % with the interval above 0."""
    a = _per_seed(evaluation[evaluation.condition == learned], column)
    b = _per_seed(evaluation[evaluation.condition == baseline], column)
    seeds = a.index.intersection(b.index)
    if len(seeds) == 0:
        return {"learned": learned, "baseline": baseline, "measure": column, "seeds": 0}
    gain = 1.0 - a[seeds].to_numpy() / b[seeds].to_numpy()
    mean, lo, hi = mean_interval(gain)
    return {
        "learned": learned,
        "baseline": baseline,
        "measure": column,
        "seeds": len(seeds),
        "learned mean": float(a[seeds].mean()),
        "baseline mean": float(b[seeds].mean()),
        "improvement": mean,
        "improvement, 95% low": lo,
        "improvement, 95% high": hi,
        "goal met (>= 10 %, interval above 0)": bool(mean >= 0.10 and lo > 0.0),
    }


def improvements(
    evaluation: pd.DataFrame, learned: str, baselines, measures=("mission_time", "avg_idleness")
) -> pd.DataFrame:
    """:func:`improvement` of ``learned`` over each baseline present, on each measure."""
    present = set(evaluation.condition)
    return pd.DataFrame([improvement(evaluation, learned, b, m) for b in baselines if b in present for m in measures])
