"""Independent tabular Q-learning, one table per robot, inside the action mask.

Each robot learns on its own decisions (a semi-Markov update, Bradtke and Duff 1995, as
Santana et al. 2004 use it for patrolling): when it decides again, or when the episode ends, the
action it took last is updated with the reward it collected since::

    Q(s, a) += alpha * (R + gamma ** (dt / T) * max_{a' allowed in s'} Q(s', a') - Q(s, a))

where ``dt`` is the simulated time the action took, ``T`` is ``QConfig.discount_seconds``, and
each reward in ``R`` is discounted the same way by how long after the decision it came. The paper
discounts once per decision (``T = 0`` here): then a slow route and a fast one to the same room
are worth the same, and the learner has no reason to prefer the fast one, while the paper's
reward (relative idleness and battery saved) never mentions time either. Discounting in time is
what makes a minute saved worth something. There is no bootstrap at the end of an episode. Exploration and exploitation both choose among the
allowed actions only (the observation's ``action_mask``), so a masked learner never takes an
action outside the mask. Ties between equal Q-values are broken at random.
"""

from __future__ import annotations

import numpy as np

from assured_marl import vocabulary as vocab
from assured_marl.learning.configs import QConfig
from assured_marl.learning.patrol_measures import numpy_sum, patrol_measures


class QLearner:
    """One robot's Q-table and its epsilon-greedy choice among allowed actions."""

    def __init__(self, n_actions: int, config: QConfig, rng: np.random.Generator):
        self.n_actions = n_actions
        self.cfg = config
        self.rng = rng
        self.q: dict[tuple, np.ndarray] = {}
        self.epsilon = config.epsilon
        self._last: tuple[tuple, int] | None = None
        self._reward = 0.0
        self._decided_at = 0.0

    def values(self, state: tuple) -> np.ndarray:
        """Q-values of ``state`` (zeros the first time it is seen)."""
        q = self.q.get(state)
        if q is None:
            q = self.q[state] = np.zeros(self.n_actions)
        return q

    def greedy(self, state: tuple, allowed: np.ndarray) -> int:
        """The allowed action of largest Q-value (ties broken at random). A state never learned
        from stays out of the table: greedy rollouts and evaluations add nothing the learner
        met (what certification's coverage counts)."""
        known = self.q.get(state)
        if known is None:
            best = range(len(allowed))
        else:
            q = known[allowed].tolist()  # a handful of values: Python's max is quicker than NumPy's
            top = max(q)
            best = [k for k, v in enumerate(q) if v == top]
        return int(allowed[best[0] if len(best) == 1 else best[self.rng.integers(len(best))]])

    def act(self, state: tuple, allowed: np.ndarray, explore: bool = True) -> int:
        """Epsilon-greedy among the allowed actions."""
        if explore and self.rng.random() < self.epsilon:
            return int(allowed[self.rng.integers(len(allowed))])
        return self.greedy(state, allowed)

    def discount(self, now: float) -> float:
        """The discount of something ``now``, seen from the last decision."""
        if self.cfg.discount_seconds <= 0:
            return self.cfg.gamma
        if now < self._decided_at:
            raise ValueError(f"now: {now} s is before the last decision at {self._decided_at} s")
        return self.cfg.gamma ** ((now - self._decided_at) / self.cfg.discount_seconds)

    def collect(self, reward: float, now: float) -> None:
        """Add a reward earned at simulated time ``now`` since the robot's last decision."""
        self._reward += reward if self.cfg.discount_seconds <= 0 else reward * self.discount(now)

    def decide(self, state: tuple, allowed: np.ndarray, explore: bool = True, *, now: float) -> int:
        """Update the previous decision with what followed (up to simulated time ``now``), then
        choose the next action."""
        if self._last is not None and explore:
            s, a = self._last
            target = self._reward + self.discount(now) * max(self.values(state)[allowed].tolist())
            q = self.values(s)
            q[a] += self.cfg.alpha * (target - q[a])
        a = self.act(state, allowed, explore)
        self._last, self._reward, self._decided_at = (state, a), 0.0, now
        return a

    def end_episode(self, learn: bool = True) -> None:
        """Final update at the end of an episode, and epsilon's decay."""
        if self._last is not None and learn:
            s, a = self._last
            q = self.values(s)
            q[a] += self.cfg.alpha * (self._reward - q[a])
        self._last, self._reward, self._decided_at = None, 0.0, 0.0
        if learn:
            self.epsilon *= self.cfg.epsilon_decay


def run_episode(env, learners: list[QLearner], *, seed: int | None = None, learn: bool = True) -> dict:
    """One episode of ``env`` with ``learners``; returns the episode's summary (see
    :func:`episode_summary`), with the learners' summed reward and how often they had a choice."""
    agents = env.possible_agents
    if len(learners) != len(agents):
        raise ValueError(f"learners: one per robot ({len(agents)}), got {len(learners)}")
    env.begin(seed=seed)
    steps = 0
    total = 0.0
    decisions = [0] * len(agents)
    choices = [0] * len(agents)
    # the simulator's own views, not step()'s dictionaries: the same dynamics, a third of the time
    while env.agents:
        i = env.deciding_robot()
        action = 0
        if i is not None:
            allowed = env.allowed_actions(i)
            decisions[i] += 1
            choices[i] += len(allowed) >= 2
            action = learners[i].decide(env.observe(i), allowed, explore=learn, now=env.time)
        env.advance(action)
        steps += 1
        for lr, earned, reward in zip(learners, env.rewards_earned, env.step_rewards):
            for t, r in earned:  # each reward at the time it was earned
                lr.collect(r, t)
            total += reward
    for lr in learners:
        lr.end_episode(learn)
    row = episode_summary(env, steps)
    row["return"] = total
    row["choice_share"] = sum(choices) / sum(decisions) if sum(decisions) else 0.0
    for i in range(len(agents)):
        row[f"choice_share_robot_{i + 1}"] = float(choices[i] / decisions[i]) if decisions[i] else 0.0
    return row


def greedy_rollouts(env, learners: list[QLearner], seeds, rng: np.random.Generator) -> dict:
    """The learners' greedy joint policy on one rollout per seed, without learning.

    Ties are broken with ``rng``, so the rollouts leave the learners' own random streams as
    they were. Returns ``greedy_finished`` (share of rollouts that finish the mission),
    ``greedy_finished_c2`` (share that finish with every battery within C2: the paper's
    "intelligent" policy), ``greedy_c2_kept`` (share that keep C2), ``greedy_meets_c1_c3``
    (this seed's rollouts meet all of C1-C3: finished share at least C1's, every rollout within
    C2, mean risk within C3), ``greedy_return`` (their mean summed learner reward), the rollouts'
    mean ``greedy_joint_risk`` and ``greedy_battery_robot_i``, and ``greedy_mission_time``
    (over the rollouts that finished), ``greedy_avg_idleness`` and ``greedy_worst_idleness``.
    """
    own = [lr.rng for lr in learners]
    for lr in learners:
        lr.rng = rng
    try:
        rows = [run_episode(env, learners, seed=int(s), learn=False) for s in seeds]
    finally:
        for lr, r in zip(learners, own):
            lr.rng = r
    d = env.domain
    finished = float(np.mean([r["c1_ok"] for r in rows]))
    kept = float(np.mean([r["c2_ok"] for r in rows]))
    risk = float(np.mean([r["joint_risk"] for r in rows]))
    return {
        "greedy_finished": finished,
        "greedy_c2_kept": kept,
        "greedy_meets_c1_c3": bool(vocab.C1.met(d, finished) and kept == 1.0 and vocab.C3.met(d, risk)),
        **{f"greedy_{k}": _nanmean([r[k] for r in rows]) for k in ("mission_time", "avg_idleness", "worst_idleness")},
        "greedy_finished_c2": float(np.mean([r["c1_ok"] and r["c2_ok"] for r in rows])),
        "greedy_return": float(np.mean([r["return"] for r in rows])),
        "greedy_joint_risk": float(np.mean([r["joint_risk"] for r in rows])),
        **{
            f"greedy_battery_robot_{i}": float(np.mean([r[f"battery_robot_{i}"] for r in rows]))
            for i in range(1, len(learners) + 1)
        },
    }


def _nanmean(x) -> float:
    """The mean of the values that are not NaN (NaN if none is)."""
    x = np.asarray(x, dtype=float)
    return float(x[~np.isnan(x)].mean()) if (~np.isnan(x)).any() else float("nan")


def episode_summary(env, steps: int) -> dict:
    """One row of ``results.csv``: what an episode did, measured in the simulator.

    Columns: ``battery_robot_i`` (battery left, as a fraction of capacity, 0 once empty),
    ``battery_min``, ``joint_risk`` (realised risk summed over robots), ``exposure_robot_i``
    (seconds in radioactive rooms), ``visits_room_k``, ``c1_ok`` (the mission finished),
    ``c2_ok`` (every robot kept at least C2's fraction), ``c3_ok`` (this episode's realised risk
    is within C3's bound: a per-episode exceedance; C3 itself bounds the *mean*, see
    :func:`assured_marl.learning.analysis.claims`), ``robots_out`` (batteries that ran empty),
    ``failure`` (``none``, ``fault``, ``damage``, ``battery``, ``deadlock`` or ``time``),
    ``decisions``, ``steps``, ``sim_time`` (seconds), ``idleness_mean`` and ``idleness_max``
    (seconds since each room's last visit, at the end), and the patrolling measures of
    :func:`~assured_marl.learning.patrol_measures.patrol_measures`: ``mission_time`` (seconds
    until the mission finished; NaN when it did not), ``avg_idleness`` and ``worst_idleness``
    (Portugal and Rocha's, sampled at visits), ``queue_seconds`` (waiting for single-file
    hallways).
    """
    d = env.domain
    battery = [max(b, 0.0) / d.battery for b in env.battery]
    joint = float(sum(env.risk))
    row = {f"battery_robot_{i + 1}": b for i, b in enumerate(battery)}
    row["battery_min"] = min(battery)
    row["joint_risk"] = joint
    row.update({f"exposure_robot_{i + 1}": e for i, e in enumerate(env.exposure)})
    row.update({f"visits_room_{k}": v for k, v in env.visits.items()})
    row["c1_ok"] = bool(env.success)
    row["c2_ok"] = all(vocab.C2.met(d, d.battery - max(b, 0.0)) for b in env.battery)  # battery used
    row["c3_ok"] = bool(vocab.C3.met(d, joint))
    row["robots_out"] = int(sum(env.out))
    row["failure"] = env.failure or "none"
    row["decisions"] = env.decisions
    row["steps"] = steps
    row["sim_time"] = env.time
    idle = [env.time - t for t in env.last_visit.values()]
    row["idleness_mean"] = numpy_sum(idle) / len(idle)
    row["idleness_max"] = float(max(idle))
    row.update(patrol_measures(env))
    return row
