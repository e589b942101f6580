"""Experiments: conditions x seeds x episodes of learning, one tidy row per episode, then a Monte
Carlo evaluation of the learned greedy policies (their analysis is in :mod:`.analysis`).

Every random draw comes from ``numpy.random.SeedSequence(root).spawn(seeds)`` (seed ``k`` is
``SeedSequence(root, spawn_key=(k,))``, its k-th child): seed ``k`` is the same for every
condition, and the same root gives the same numbers with any number of worker processes.
"""

from __future__ import annotations

import os
from concurrent.futures import Executor
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

from assured_marl.atomic import write_json, write_text
from assured_marl.domain import Domain
from assured_marl.domain_loader import load_domain
from assured_marl.learning.adaptation import adapt_run
from assured_marl.learning.baselines import BASELINES, baseline_uses_mask, make_policies
from assured_marl.learning.configs import CONDITIONS, ExperimentConfig, quiet_by_default, rolled_out  # noqa: F401 -- quiet_by_default: its old home
from assured_marl.learning.env import PatrolEnv
from assured_marl.learning.mask_table import MaskTable
from assured_marl.learning.q_learning import QLearner, greedy_rollouts, run_episode
from assured_marl.learning.shield import ShieldedPolicy
from assured_marl.synthesis.files import read_mask
from assured_marl.workers import capped_workers, stop_workers, worker_pool

ALL_CONDITIONS = CONDITIONS + BASELINES
"""The learners' conditions and the baselines that do not learn (:data:`~.baselines.BASELINES`)."""


def _run_one(
    domain: Domain, mask: dict | None, condition: str, seed_index: int, cfg: ExperimentConfig, plan: dict | None = None
):
    """Learning then greedy evaluation for one (condition, seed). Runs in a worker process.

    A baseline runs the same episodes (same environment seeds) without learning, and is
    evaluated on the same evaluation seeds; so is the shielded unconstrained policy."""
    # A fresh SeedSequence per task: spawn() counts its children, so sharing one object across
    # tasks in one process would give a different stream than a pool does.
    seq = np.random.SeedSequence(cfg.root_seed, spawn_key=(seed_index,))
    learn_seq, eval_seq, env_seq, greedy_seq = seq.spawn(4)
    env_seeds = env_seq.generate_state(cfg.q.episodes + 1, dtype=np.uint32)
    if condition in BASELINES:
        return _run_baseline(domain, mask, plan, condition, seed_index, cfg, learn_seq, eval_seq, env_seeds)
    table = MaskTable(domain, mask) if (condition == "constrained" and mask is not None) else None
    env, monitor = _monitored_env(domain, table, cfg)
    learners = [QLearner(env.n_actions, cfg.q, np.random.default_rng(s)) for s in learn_seq.spawn(domain.robots)]
    k = cfg.greedy_rollouts
    greedy_seeds = greedy_seq.generate_state(max(cfg.q.episodes * k, 1), dtype=np.uint32).reshape(-1, max(k, 1))
    ties = greedy_seq.spawn(1)[0]
    rows = []
    adapting = cfg.adapt is not None and table is not None
    adaptations, stopped = 0, False
    for ep in range(cfg.q.episodes):
        row = run_episode(env, learners, seed=int(env_seeds[ep]))
        if monitor is not None:
            row["conforms"] = monitor.check(env.counts)
        if k > 0 and rolled_out(ep, cfg.q.episodes, cfg.greedy_every):
            # ties broken from the episode's own stream: an episode's rollouts do not depend on which others had any
            tie_rng = np.random.default_rng(np.random.SeedSequence(ties.entropy, spawn_key=(*ties.spawn_key, ep)))
            row.update(greedy_rollouts(env, learners, greedy_seeds[ep], tie_rng))
        if adapting:
            if not row["conforms"]:
                monitor, adaptations = adapt_run(env, cfg.adapt, adaptations)
                stopped = monitor is None
            row["adaptations"], row["stopped"] = adaptations, stopped  # as the episode ends
        rows.append({"condition": condition, "seed": seed_index, "episode": ep, **row})
        if stopped:
            # no robust mask for this world: learning, evaluating or certifying inside the old
            # one would present as "constrained" what no longer guarantees anything
            return rows, [], None
    eval_rng = np.random.default_rng(eval_seq)
    for lr in learners:
        lr.rng = eval_rng
    evals = _evaluate(env, learners, condition, seed_index, cfg, eval_seq)
    if adapting:
        for r in evals:
            r["adaptations"] = adaptations  # the evaluation runs inside the run's last mask
    if condition == "unconstrained" and mask is not None and cfg.shield:
        # the tables were learned on the team's flags, so they are looked up on them
        shielded_env = PatrolEnv(domain, MaskTable(domain, mask), cfg.reward, work_order=False)
        shield_rng = np.random.default_rng(eval_seq.spawn(1)[0])
        shields = [ShieldedPolicy(lr, shielded_env, shield_rng) for lr in learners]
        evals += _evaluate(shielded_env, shields, "shielded", seed_index, cfg, eval_seq)
        overridden = sum(s.overridden for s in shields) / max(sum(s.decisions for s in shields), 1)
        for r in evals[-_n_eval(cfg, seed_index) :] if _n_eval(cfg, seed_index) else []:
            r["shield_override_share"] = overridden
    return rows, evals, [lr.q for lr in learners]


def _monitored_env(domain: Domain, table, cfg: ExperimentConfig):
    """The simulator, counting outcomes for a conformance monitor when a calibration is given."""
    if cfg.calibration is None:
        return PatrolEnv(domain, table, cfg.reward), None
    from assured_marl.learning.calibration import Counts, RecordingEnv
    from assured_marl.learning.conformance import ConformanceMonitor

    env = RecordingEnv(domain, table, cfg.reward)
    env.counts = Counts.empty(domain)
    return env, ConformanceMonitor(cfg.calibration)


def _n_eval(cfg: ExperimentConfig, seed_index: int) -> int:
    """Evaluation episodes of seed ``seed_index``: ``evaluation_episodes`` spread over the seeds."""
    return cfg.evaluation_episodes // cfg.seeds + (1 if seed_index < cfg.evaluation_episodes % cfg.seeds else 0)


def _evaluate(env, policies, condition: str, seed_index: int, cfg: ExperimentConfig, eval_seq) -> list[dict]:
    """The greedy evaluation episodes of one (condition, seed), on the seed's evaluation seeds."""
    n_eval = _n_eval(cfg, seed_index)
    eval_seeds = eval_seq.generate_state(max(n_eval, 1), dtype=np.uint32)
    return [
        {
            "condition": condition,
            "seed": seed_index,
            "episode": k,
            **run_episode(env, policies, seed=int(eval_seeds[k]), learn=False),
        }
        for k in range(n_eval)
    ]


def _run_baseline(domain, mask, plan, condition, seed_index, cfg, learn_seq, eval_seq, env_seeds):
    """A baseline that does not learn: the learning episodes' seeds, then the evaluation's."""
    which = baseline_uses_mask(condition)
    data = {"mask": mask, "plan": plan, None: None}[which]
    if which is not None and data is None:
        raise ValueError(
            f"conditions: {condition} needs a {'stage-2 mask' if which == 'mask' else 'synthesised plan'} (got None)"
        )
    env = PatrolEnv(domain, MaskTable(domain, data) if data is not None else None, cfg.reward)
    policies = make_policies(condition, env, [np.random.default_rng(s) for s in learn_seq.spawn(domain.robots)])
    rows = [
        {
            "condition": condition,
            "seed": seed_index,
            "episode": ep,
            **run_episode(env, policies, seed=int(env_seeds[ep]), learn=False),
        }
        for ep in range(cfg.q.episodes)
    ]
    for p in policies:
        p.rng = np.random.default_rng(eval_seq)
    return rows, _evaluate(env, policies, condition, seed_index, cfg, eval_seq), None


def _check_conditions(conditions) -> tuple[str, ...]:
    bad = [c for c in conditions if c not in ALL_CONDITIONS]
    if bad:
        raise ValueError(f"conditions: unknown condition (got {bad[0]!r}; use {', '.join(ALL_CONDITIONS)})")
    return tuple(conditions)


def run_experiment(
    domain: Domain | str | Path,
    cfg: ExperimentConfig,
    mask: dict | str | Path | None = None,
    *,
    plan: dict | None = None,
    executor: Executor | None = None,
    workers: int | None = None,
    progress: bool = False,
    keep_tables: bool = False,
):
    """Learn under every condition and seed; returns ``(learning, evaluation)`` DataFrames.

    Args:
        domain: The domain (or its YAML path).
        cfg: What to run.
        mask: The stage-2 mask (``mask.json`` path or its dict); required for ``constrained``.
        plan: The synthesised plan as a mask (:meth:`~assured_marl.synthesis.result.Stage2Result.plan_mask_json`); required for
            the ``plan`` baseline.
        executor: A ``concurrent.futures`` executor (a Dask client's executor works too);
            default: a local process pool of ``workers`` processes.
        progress: Show a tqdm bar.
        keep_tables: Also return the learners' Q-tables at the end of learning, as a third
            value: ``{(condition, seed): [one table per robot]}`` (learners only).
    """
    d = domain if isinstance(domain, Domain) else load_domain(domain)
    conditions = _check_conditions(cfg.conditions)
    if isinstance(mask, (str, Path)):
        mask = read_mask(mask, d)
    if "constrained" in conditions and mask is None:
        raise ValueError("mask: the constrained condition needs a stage-2 mask (got None)")
    if mask is not None:
        MaskTable(d, mask)  # validate once, in this process, for a clear error
    if cfg.adapt is not None and mask is not None and mask.get("mode") == "composition":
        raise ValueError(
            "adapt: adapting swaps in a joint robust mask, which would change what a learner's flags mean "
            "mid-run; give a joint mask (got a compositional one)"
        )
    if cfg.adapt is not None and cfg.calibration is None:
        raise ValueError(
            "adapt: a run adapts to what its conformance monitor sees, so it needs a calibration (got None)"
        )
    if "plan" in conditions and plan is None:
        raise ValueError("plan: the plan baseline needs the synthesised plan (got None)")
    tasks = [(d, mask, c, k, cfg, plan) for c in conditions for k in range(cfg.seeds)]
    own = executor is None
    if own:
        n = min(capped_workers(workers), len(tasks)) if workers else min(len(tasks), os.cpu_count() or 1)
        executor = worker_pool(n) if n > 1 else None
    try:
        if executor is None:
            results = [_run_one(*t) for t in tasks]
        else:
            futures = [executor.submit(_run_one, *t) for t in tasks]
            results = [f.result() for f in _progress(futures, progress)]
    except BaseException:
        if own and executor is not None:
            stop_workers(executor)  # an interrupt or a kill leaves no worker behind
        raise
    else:
        if own and executor is not None:
            executor.shutdown()
    learning = pd.DataFrame([r for rows, _, _ in results for r in rows])
    evaluation = pd.DataFrame([r for _, evs, _ in results for r in evs])
    if keep_tables:
        tables = {(c, k): q for (_, _, c, k, _, _), (_, _, q) in zip(tasks, results) if q is not None}
        return learning, evaluation, tables
    return learning, evaluation


def _progress(futures, show: bool):
    if not show:
        return futures
    from tqdm.auto import tqdm

    return tqdm(futures, desc="runs", unit="run")


def save_results(df: pd.DataFrame, path: str | Path, config: dict) -> Path:
    """Write the CSV and ``<name>.config.json`` beside it, atomically."""
    path = Path(path)
    write_text(path, df.to_csv(index=False, float_format="%.10g"))
    write_json(path.with_suffix(".config.json"), config)
    return path


def config_dict(cfg: ExperimentConfig, domain: Domain, mask_source: str | None) -> dict:
    """The configuration written beside a results CSV, so that a run can be repeated."""
    return {"domain": domain.source, "mask": mask_source, **asdict(cfg)}
