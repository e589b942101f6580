"""What stage 3's results say: the paper's claims (a) to (d) with their intervals, the
abstraction gap against stage 2's guarantees, and how much choice a mask leaves each robot in
the simulator. Everything here reads results tables or runs the simulator; nothing learns."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.stats import beta, t

from assured_marl import vocabulary as vocab
from assured_marl.domain import Domain
from assured_marl.learning.env import PatrolEnv
from assured_marl.learning.mask_table import MaskTable

CONSISTENT_RUN = 10
"""Greedy evaluations in a row that "consistently" means in claim (c): rolled-out episodes, so
that the claim rests on as many rollouts whatever ``greedy_every`` is."""


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The exact binomial interval of ``k`` successes in ``n``."""
    a = (1 - level) / 2
    lo = 0.0 if k == 0 else float(beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a, k + 1, n - k))
    return lo, hi


def mean_interval(x, level: float = 0.95) -> tuple[float, float, float]:
    """Mean and Student-t interval of ``x``: ``(mean, low, high)``."""
    x = np.asarray(x, dtype=float)
    m = float(x.mean())
    if len(x) < 2:
        return m, m, m
    half = float(t.ppf(0.5 + level / 2, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x)))
    return m, m - half, m + half


def first_episode_column(domain: Domain, run: int = CONSISTENT_RUN) -> str:
    """The name of :func:`claims`'s column (c): the first episode from which C1's share of the
    seeds' greedy policies finish at ``run`` rolled-out episodes in a row."""
    return f"(c) first episode, greedy finish >= {domain.constraints.c1_finished:g} for {run} rollouts in a row"


def first_consistent_episode(rate, bound: float, run: int = CONSISTENT_RUN) -> int | None:
    """The first episode from which ``rate`` stays at or above ``bound`` for ``run`` greedy
    evaluations in a row.

    ``rate`` is one value per episode, or a Series indexed by episode that is NaN (or has no
    row) where the greedy policy was not rolled out. The run counts rolled-out episodes, so the
    claim rests on as much evidence at any cadence: with rollouts every 5th episode, 10 in a row
    span 50 episodes."""
    r = (rate if isinstance(rate, pd.Series) else pd.Series(np.asarray(rate, dtype=float))).dropna()
    ok = vocab.C1.holds(r.to_numpy(), bound)
    for j in range(len(ok) - run + 1):
        if ok[j : j + run].all():
            return int(r.index[j])
    return None


def claims(learning: pd.DataFrame, domain: Domain, run: int = CONSISTENT_RUN, window: int = 20) -> pd.DataFrame:
    """The paper's claims, one row per condition.

    * (a)/(b): the share of episodes that break C2 (a battery below C2's fraction), the mean
      joint risk with its 95 % interval over seeds (what C3 bounds), and, under its own name,
      the share of episodes whose realised risk exceeds C3's bound;
    * (c): the first episode from which at least C1's share of the seeds' greedy policies
      finish, at ``run`` rolled-out episodes in a row; also the same with C2 kept as well;
    * (d): greedy return over the last ``window`` episodes minus the first ``window``, per seed,
      with a 95 % interval over seeds.
    """
    c = domain.constraints
    out = []
    for cond, g in learning.groupby("condition", sort=False):
        per_seed_risk = g.groupby("seed").joint_risk.mean()
        risk, risk_lo, risk_hi = mean_interval(per_seed_risk)
        per_ep = g.groupby("episode")
        greedy = per_ep.greedy_finished.mean()  # NaN at episodes without greedy rollouts
        last = g.episode.max()
        first_w = g[g.episode < window].groupby("seed").greedy_return.mean()
        last_w = g[g.episode > last - window].groupby("seed").greedy_return.mean()
        gain, gain_lo, gain_hi = mean_interval(last_w - first_w)
        out.append(
            {
                "condition": cond,
                "episodes": len(g),
                "(a/b) breaks C2": float((~g.c2_ok).mean()),
                "(a/b) mean joint risk": risk,
                "(a/b) mean joint risk, 95% low": risk_lo,
                "(a/b) mean joint risk, 95% high": risk_hi,
                "(a/b) mean risk within C3": bool(vocab.C3.met(domain, risk_hi)),
                "episodes with risk over C3": float((~g.c3_ok).mean()),
                "(a/b) breaks C2 or risk over C3": float((~g.c2_ok | ~g.c3_ok).mean()),
                first_episode_column(domain, run): first_consistent_episode(greedy, c.c1_finished, run),
                "(c) the same, finishing within C2": first_consistent_episode(
                    per_ep.greedy_finished_c2.mean(), c.c1_finished, run
                )
                if "greedy_finished_c2" in g
                else None,
                f"(d) greedy return, first {window}": float(first_w.mean()),
                f"(d) greedy return, last {window}": float(last_w.mean()),
                "(d) gain": gain,
                "(d) gain, 95% low": gain_lo,
                "(d) gain, 95% high": gain_hi,
                f"finished, last {window}": float(g[g.episode > last - window].c1_ok.mean()),
                f"greedy finished, last {window}": float(greedy[greedy.index > last - window].mean()),
                "choice share": float(g.choice_share.mean()),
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
        rows.append(
            {
                "condition": cond,
                "quantity": "P(finished)",
                "estimate": k / n,
                "ci_low": lo,
                "ci_high": hi,
                "guarantee": guarantees["finished"] if g_ok else None,
                "bound": domain.constraints.c1_finished,
                "n": n,
            }
        )
        rows.append(
            {
                "condition": cond,
                "quantity": "P(C2 holds)",
                "estimate": c2 / n,
                "ci_low": c2lo,
                "ci_high": c2hi,
                "guarantee": 1.0 if g_ok else None,
                "bound": 1.0,
                "n": n,
            }
        )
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
        rows.append(
            {
                "condition": cond,
                "quantity": "joint risk (mean)",
                "estimate": float(risk.mean()),
                "ci_low": float(risk.mean() - 1.96 * se),
                "ci_high": float(risk.mean() + 1.96 * se),
                "guarantee": guarantees["risk"] if g_ok else None,
                "bound": domain.constraints.c3_risk,
                "n": n,
            }
        )
    return pd.DataFrame(rows)


def mask_freedom_in_simulator(
    domain: Domain, mask: dict | MaskTable, episodes: int = 300, seed: int = 0
) -> pd.DataFrame:
    """How much choice a mask leaves each robot, as the simulator meets it.

    Robots take uniformly random allowed actions for ``episodes`` episodes. Per robot: its own
    decisions, the share of them at which its ``action_mask`` allows two or more actions (which
    robot decides next is the simulator's, so it is not counted), and the distinct room orders
    it followed (sequences of rooms it moved into; a lower bound on what the mask allows).
    """
    table = mask if isinstance(mask, MaskTable) else MaskTable(domain, mask)
    env = PatrolEnv(domain, table)
    seq = np.random.SeedSequence(seed)
    pick, episode_seeds = np.random.default_rng(seq.spawn(1)[0]), seq.generate_state(episodes)
    n = domain.robots
    decisions, choices = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    orders: list[set] = [set() for _ in range(n)]
    for e in range(episodes):
        obs, infos = env.reset(seed=int(episode_seeds[e]))
        route: list[list[int]] = [[] for _ in range(n)]
        while env.agents:
            actions = {}
            for i, a in enumerate(env.possible_agents):
                actions[a] = 0
                if infos[a]["deciding"]:
                    allowed = np.flatnonzero(obs[a]["action_mask"])
                    decisions[i] += 1
                    choices[i] += len(allowed) >= 2
                    actions[a] = int(allowed[pick.integers(len(allowed))])
                    if actions[a]:
                        route[i].append(env.moves[actions[a] - 1].dst)
            obs, _, _, _, infos = env.step(actions)
        for i in range(n):
            orders[i].add(tuple(route[i]))
    return pd.DataFrame(
        {
            "robot": [f"robot_{i + 1}" for i in range(n)],
            "decisions": decisions,
            "with a choice": choices,
            "choice share": choices / np.maximum(decisions, 1),
            "room orders": [len(o) for o in orders],
        }
    )
