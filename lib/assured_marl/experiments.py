"""Experiments: conditions x seeds x episodes of learning, one tidy row per episode, then a Monte
Carlo evaluation of the learned greedy policies against stage 2's guarantees.

Every random draw comes from ``numpy.random.SeedSequence(root).spawn(seeds)`` (seed ``k`` is
``SeedSequence(root, spawn_key=(k,))``, its k-th child): seed ``k`` is the same for every
condition, and the same root gives the same numbers with any number of worker processes.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import beta

from .atomic import write_json, write_text
from .domain import Domain, load_domain
from .env import MaskTable, PatrolEnv, RewardConfig
from .learning import QConfig, QLearner, greedy_rollouts, run_episode

CONDITIONS = ("unconstrained", "constrained")


@dataclass(frozen=True)
class ExperimentConfig:
    """What to run.

    Attributes:
        conditions: ``unconstrained`` and/or ``constrained`` (inside the stage-2 mask).
        seeds: Independent runs per condition.
        root_seed: Root of the ``SeedSequence`` every draw comes from.
        q: Q-learning hyperparameters (episodes included).
        reward: The learners' reward.
        evaluation_episodes: Greedy episodes per condition after learning, spread over the seeds.
        greedy_rollouts: Greedy rollouts of the joint policy after every learning episode (with
            seeds of their own), which give ``greedy_finished`` and ``greedy_return``.
    """

    conditions: tuple[str, ...] = CONDITIONS
    seeds: int = 20
    root_seed: int = 2021
    q: QConfig = field(default_factory=QConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    evaluation_episodes: int = 1000
    greedy_rollouts: int = 10


def _run_one(domain: Domain, mask: dict | None, condition: str, seed_index: int, cfg: ExperimentConfig):
    """Learning then greedy evaluation for one (condition, seed). Runs in a worker process."""
    # A fresh SeedSequence per task: spawn() counts its children, so sharing one object across
    # tasks in one process would give a different stream than a pool does.
    seq = np.random.SeedSequence(cfg.root_seed, spawn_key=(seed_index,))
    table = MaskTable(domain, mask) if (condition == "constrained" and mask is not None) else None
    env = PatrolEnv(domain, table, cfg.reward)
    learn_seq, eval_seq, env_seq, greedy_seq = seq.spawn(4)
    learners = [QLearner(env.n_actions, cfg.q, np.random.default_rng(s)) for s in learn_seq.spawn(domain.robots)]
    env_seeds = env_seq.generate_state(cfg.q.episodes + 1, dtype=np.uint32)
    k = cfg.greedy_rollouts
    greedy_seeds = greedy_seq.generate_state(max(cfg.q.episodes * k, 1), dtype=np.uint32).reshape(-1, max(k, 1))
    greedy_rng = np.random.default_rng(greedy_seq.spawn(1)[0])
    rows = []
    for ep in range(cfg.q.episodes):
        row = run_episode(env, learners, seed=int(env_seeds[ep]))
        if k > 0:
            row.update(greedy_rollouts(env, learners, greedy_seeds[ep], greedy_rng))
        rows.append({"condition": condition, "seed": seed_index, "episode": ep, **row})
    n_eval = cfg.evaluation_episodes // cfg.seeds + (1 if seed_index < cfg.evaluation_episodes % cfg.seeds else 0)
    eval_rng = np.random.default_rng(eval_seq)
    for lr in learners:
        lr.rng = eval_rng
    evals = []
    eval_seeds = eval_seq.generate_state(max(n_eval, 1), dtype=np.uint32)
    for k in range(n_eval):
        row = run_episode(env, learners, seed=int(eval_seeds[k]), learn=False)
        evals.append({"condition": condition, "seed": seed_index, "episode": k, **row})
    return rows, evals


def _check_conditions(conditions) -> tuple[str, ...]:
    bad = [c for c in conditions if c not in CONDITIONS]
    if bad:
        raise ValueError(f"conditions: unknown condition (got {bad[0]!r}; use {', '.join(CONDITIONS)})")
    return tuple(conditions)


def run_experiment(domain: Domain | str | Path, cfg: ExperimentConfig, mask: dict | str | Path | None = None, *, executor: Executor | None = None, workers: int | None = None, progress: bool = False):
    """Learn under every condition and seed; returns ``(learning, evaluation)`` DataFrames.

    Args:
        domain: The domain (or its YAML path).
        cfg: What to run.
        mask: The stage-2 mask (``mask.json`` path or its dict); required for ``constrained``.
        executor: A ``concurrent.futures`` executor (a Dask client's executor works too);
            default: a local process pool of ``workers`` processes.
        progress: Show a tqdm bar.
    """
    d = domain if isinstance(domain, Domain) else load_domain(domain)
    conditions = _check_conditions(cfg.conditions)
    if isinstance(mask, (str, Path)):
        mask = json.loads(Path(mask).read_text())
    if "constrained" in conditions and mask is None:
        raise ValueError("mask: the constrained condition needs a stage-2 mask (got None)")
    if mask is not None:
        MaskTable(d, mask)  # validate once, in this process, for a clear error
    tasks = [(d, mask, c, k, cfg) for c in conditions for k in range(cfg.seeds)]
    own = executor is None
    if own:
        n = workers or min(len(tasks), os.cpu_count() or 1)
        executor = ProcessPoolExecutor(max_workers=n) if n > 1 else None
    try:
        if executor is None:
            results = [_run_one(*t) for t in tasks]
        else:
            futures = [executor.submit(_run_one, *t) for t in tasks]
            results = [f.result() for f in _progress(futures, progress)]
    finally:
        if own and executor is not None:
            executor.shutdown()
    learning = pd.DataFrame([r for rows, _ in results for r in rows])
    evaluation = pd.DataFrame([r for _, evs in results for r in evs])
    return learning, evaluation


def _progress(futures, show: bool):
    if not show:
        return futures
    from tqdm.auto import tqdm

    return tqdm(futures, desc="runs", unit="run")


def quiet_by_default() -> bool:
    """Progress bars stay off under CI and papermill, and when stderr is not a terminal."""
    import sys

    return bool(os.environ.get("CI")) or bool(os.environ.get("PAPERMILL_EXECUTION")) or not sys.stderr.isatty()


def save_results(df: pd.DataFrame, path: str | Path, config: dict) -> Path:
    """Write the CSV and ``<name>.config.json`` beside it, atomically."""
    path = Path(path)
    write_text(path, df.to_csv(index=False, float_format="%.10g"))
    write_json(path.with_suffix(".config.json"), config)
    return path


def config_dict(cfg: ExperimentConfig, domain: Domain, mask_source: str | None) -> dict:
    return {"domain": domain.source, "mask": mask_source, **asdict(cfg)}


# ------------------------------------------------------------------------------ analysis


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    a = (1 - level) / 2
    lo = 0.0 if k == 0 else float(beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a, k + 1, n - k))
    return lo, hi


def claims(learning: pd.DataFrame, domain: Domain, run: int = 10) -> pd.DataFrame:
    """The paper's claims (a) to (d), per condition.

    (a)/(b): the fraction of episodes that break C2 or C3; (c): the first episode after which the
    mean over seeds of C1's success meets C1's bound for ``run`` episodes in a row (None if
    never); (d): battery left and joint risk over the last 20 episodes.
    """
    out = []
    c1 = domain.constraints.c1_finished
    for cond, g in learning.groupby("condition", sort=False):
        per_ep = g.groupby("episode")
        c1_rate = per_ep["c1_ok"].mean().to_numpy()
        first = None
        for e in range(len(c1_rate) - run + 1):
            if (c1_rate[e : e + run] >= c1).all():
                first = e
                break
        tail = g[g.episode >= g.episode.max() - 19]
        out.append(
            {
                "condition": cond,
                "episodes": len(g),
                "(a/b) breaks C2 or C3": float((~g.c2_ok | ~g.c3_ok).mean()),
                "breaks C2": float((~g.c2_ok).mean()),
                "breaks C3": float((~g.c3_ok).mean()),
                f"(c) first episode of {run} meeting C1": first,
                "(d) battery min, last 20": float(tail.battery_min.mean()),
                "(d) joint risk, last 20": float(tail.joint_risk.mean()),
                "C1 met, last 20": float(tail.c1_ok.mean()),
            }
        )
    return pd.DataFrame(out)


def abstraction_gap(evaluation: pd.DataFrame, domain: Domain, guarantees: dict | None) -> pd.DataFrame:
    """Monte Carlo estimates of the greedy policies set against stage 2's worst-case guarantees.

    ``guarantees`` is the mask's worst case: ``{"finished": Pmin, "risk": Rmax,
    "energy_per_run": [...]}``.
    """
    rows = []
    cap = domain.battery
    for cond, g in evaluation.groupby("condition", sort=False):
        n = len(g)
        k = int(g.c1_ok.sum())
        lo, hi = clopper_pearson(k, n)
        c2 = int(g.c2_ok.sum())
        c2lo, c2hi = clopper_pearson(c2, n)
        risk = g.joint_risk.to_numpy()
        se = risk.std(ddof=1) / np.sqrt(n) if n > 1 else 0.0
        g_ok = cond == "constrained" and guarantees is not None
        rows.append({"condition": cond, "quantity": "P(finished)", "estimate": k / n, "ci_low": lo, "ci_high": hi, "guarantee": guarantees["finished"] if g_ok else None, "bound": domain.constraints.c1_finished, "n": n})
        rows.append({"condition": cond, "quantity": "P(C2 holds)", "estimate": c2 / n, "ci_low": c2lo, "ci_high": c2hi, "guarantee": 1.0 if g_ok else None, "bound": 1.0, "n": n})
        rows.append(
            {
                "condition": cond,
                "quantity": "battery min (fraction)",
                "estimate": float(g.battery_min.mean()),
                "ci_low": float(g.battery_min.min()),
                "ci_high": float(g.battery_min.max()),
                "guarantee": (1 - max(guarantees["energy_per_run"]) / cap) if g_ok else None,
                "bound": domain.constraints.c2_battery,
                "n": n,
            }
        )
        rows.append({"condition": cond, "quantity": "joint risk (mean)", "estimate": float(risk.mean()), "ci_low": float(risk.mean() - 1.96 * se), "ci_high": float(risk.mean() + 1.96 * se), "guarantee": guarantees["risk"] if g_ok else None, "bound": domain.constraints.c3_risk, "n": n})
    return pd.DataFrame(rows)
