"""Policies that do not learn, run by the same code on the same seeds as the learners.

Each is a drop-in for a :class:`~assured_marl.learning.q_learning.QLearner` in
:func:`~assured_marl.learning.q_learning.run_episode` (``decide``, ``collect``,
``end_episode``, ``rng``), so a baseline's episode is the learners' episode with the choice
made another way:

* ``random_constrained`` / ``random_unconstrained``: a uniformly random allowed action, inside
  the verified mask or among every physically possible move;
* ``plan``: the synthesised plan itself, executed in the simulator (what "verify and do not
  learn" gives). The plan is a deterministic policy of the AMDP's interleaving, so in each
  abstract state it moves one robot; executed, the other robots wait their turn;
* ``hand_rule_constrained`` / ``hand_rule_unconstrained``: a myopic rule: move into the most
  idle room that still needs visits, by the quickest route, among the allowed moves; with no
  such move, the quickest allowed move. It reads each room's idleness from the simulator (a
  team of patrol robots shares its visit times), which the learners' observation does not carry.
"""

from __future__ import annotations

import numpy as np

BASELINES = (
    "random_constrained",
    "random_unconstrained",
    "plan",
    "hand_rule_constrained",
    "hand_rule_unconstrained",
)
"""Conditions of :func:`~assured_marl.learning.experiments.run_experiment` that do not learn."""


def baseline_uses_mask(condition: str) -> str | None:
    """Which mask a baseline runs under: ``"mask"`` (the verified mask), ``"plan"`` or None."""
    if condition == "plan":
        return "plan"
    return "mask" if condition.endswith("_constrained") else None


class FixedPolicy:
    """The learner interface without learning: ``decide`` chooses, nothing is updated."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def collect(self, reward: float, now: float = 0.0) -> None:
        """Rewards are ignored: nothing learns."""

    def end_episode(self, learn: bool = True) -> None:
        """Nothing to update."""

    def decide(
        self, state: tuple, allowed: np.ndarray, explore: bool = True, now: float = 0.0
    ) -> int:  # pragma: no cover
        raise NotImplementedError


class RandomAllowed(FixedPolicy):
    """A uniformly random allowed action."""

    def decide(self, state: tuple, allowed: np.ndarray, explore: bool = True, now: float = 0.0) -> int:
        """One of ``allowed``, uniformly."""
        return int(allowed[self.rng.integers(len(allowed))])


class HandRule(FixedPolicy):
    """The most idle room that needs visits, by the quickest route (see the module docstring).

    Among the allowed moves into a room that needs visits (and that no robot is already on its
    way to finish), the rule takes one into the most idle such room, quickest first. With none,
    it heads for the most idle room that needs visits anywhere, by the allowed move that starts
    the quickest path there (nominal times: hallway speed and delay, inspection, and the least
    time inside a radioactive room). With no room left to visit, it takes the quickest move.

    Args:
        env: The simulator the rule reads idleness and visit counts from.
        rng: Breaks exact ties.
    """

    def __init__(self, env, rng: np.random.Generator):
        super().__init__(rng)
        self.env = env
        d = env.domain
        sim = d.simulator
        inside = {r: min((e.time for e in d.exposures if e.room == r), default=0.0) for r in d.room_ids}
        self.seconds = np.array(
            [0.0]
            + [
                sim.traversal_seconds(m.via, m.length)
                + sim.delay(m.via)
                + sim.inspection_seconds(m.dst)
                + inside[m.src]
                for m in env.moves
            ]
        )
        rooms = d.room_ids
        dist = {a: {b: (0.0 if a == b else np.inf) for b in rooms} for a in rooms}
        for k, m in enumerate(env.moves):
            dist[m.src][m.dst] = min(dist[m.src][m.dst], self.seconds[k + 1])
        for k in rooms:  # Floyd-Warshall on a handful of rooms
            for a in rooms:
                for b in rooms:
                    dist[a][b] = min(dist[a][b], dist[a][k] + dist[k][b])
        self.dist = dist

    def decide(self, state: tuple, allowed: np.ndarray, explore: bool = True, now: float = 0.0) -> int:
        """The allowed move towards the most idle room needing visits, quickest first."""
        env = self.env
        moves = [int(a) for a in allowed if a > 0]
        if not moves:
            return int(allowed[0])
        V = env.domain.visits
        needed = [r for r in env.visits if env.visits[r] < V and env.abstract_visits[r] < V]
        idle = {r: env.time - env.last_visit[r] for r in needed}
        here = [a for a in moves if env.moves[a - 1].dst in idle]
        if here:
            return min(here, key=lambda a: (-idle[env.moves[a - 1].dst], self.seconds[a], self.rng.random()))
        if needed:
            target = max(needed, key=lambda r: (idle[r], -r))
            return min(
                moves, key=lambda a: (self.seconds[a] + self.dist[env.moves[a - 1].dst][target], self.rng.random())
            )
        return min(moves, key=lambda a: (self.seconds[a], self.rng.random()))


def make_policies(condition: str, env, rngs: list[np.random.Generator]) -> list[FixedPolicy]:
    """One baseline policy per robot for ``condition``."""
    if condition.startswith("hand_rule"):
        return [HandRule(env, r) for r in rngs]
    if condition.startswith("random") or condition == "plan":
        return [RandomAllowed(r) for r in rngs]
    raise ValueError(f"conditions: unknown baseline (got {condition!r}; use {', '.join(BASELINES)})")
