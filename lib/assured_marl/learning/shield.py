"""Learn freely, shield afterwards: an unconstrained learned policy run with the verified mask as a
post-shield, and how much of what a policy meets its learners have seen.

**The post-shield** (Alshiekh et al. 2018; Tempest names it so) runs in the simulator with the
verified mask. When a robot decides it takes its greedy action over every physically possible
move, as the learner would, unless that action is outside the mask or the observation was never
seen (an unseen observation has all-zero Q-values, so its greedy action is arbitrary): then it
takes the allowed action of largest Q-value, or, for an unseen observation, a random allowed
one. So the shield never executes an action outside the mask, and its policy is certified
with Storm like any other learned policy (:func:`shield_choice` is the set of actions it may
take, which :func:`~assured_marl.learning.certification.greedy_mask` turns into a mask).

**Coverage** of a learned policy: the share of the (abstract state, robot) decisions the
policy can reach in the AMDP at which the robot's table holds every observation the state can
come with (:func:`~assured_marl.learning.certification.observations`). The rest are decisions
a certificate can only treat as "any allowed action".
"""

from __future__ import annotations

import numpy as np

from assured_marl.learning.baselines import FixedPolicy


def shield_choice(q: dict, obs: tuple, allowed: np.ndarray, physical: np.ndarray) -> set[int]:
    """Every action the shield may take at ``obs``: ``allowed`` is the mask's row, ``physical``
    every possible move (ties included, since the learner breaks them at random)."""
    values = q.get(obs)
    allowed = np.asarray(allowed)
    if values is None:
        return set(int(a) for a in allowed)
    v = values[physical]
    greedy = set(int(a) for a in np.asarray(physical)[v == v.max()])
    inside = greedy & set(int(a) for a in allowed)
    if inside == greedy:
        return inside
    w = values[allowed]
    return inside | set(int(a) for a in allowed[w == w.max()])


class ShieldedPolicy(FixedPolicy):
    """An unconstrained learner's greedy policy behind the verified mask (module docstring).

    Args:
        learner: The unconstrained :class:`~assured_marl.learning.q_learning.QLearner`.
        env: The simulator, with the verified mask (its ``action_mask`` is the mask's row).
        rng: Breaks ties and picks at unseen observations.
    """

    def __init__(self, learner, env, rng: np.random.Generator):
        super().__init__(rng)
        self.q = learner.q
        self.physical = {r: np.array(env._from[r], dtype=np.int64) for r in env._from}
        self.overridden = 0
        self.decisions = 0

    def decide(self, state: tuple, allowed: np.ndarray, explore: bool = True, now: float = 0.0) -> int:
        """The learner's greedy action if the mask allows it, else the best allowed one."""
        physical = self.physical.get(int(state[0]))
        self.decisions += 1
        if physical is None or len(physical) == 0 or allowed.size == 0 or (allowed.size == 1 and allowed[0] == 0):
            return int(allowed[0])
        values = self.q.get(state)
        if values is None:
            self.overridden += 1
            return int(allowed[self.rng.integers(len(allowed))])
        v = values[physical]
        best = physical[np.flatnonzero(v == v.max())]
        a = int(best[self.rng.integers(len(best))])
        if a in set(allowed.tolist()):
            return a
        self.overridden += 1
        w = values[allowed]
        top = allowed[np.flatnonzero(w == w.max())]
        return int(top[self.rng.integers(len(top))])


def coverage_share(counts: dict) -> dict:
    """``coverage`` (share of reachable (state, robot) decisions with every observation seen) and
    ``observation_coverage`` (share of (state, robot, observation) triples seen), from the counts
    :func:`~assured_marl.learning.certification.greedy_mask` gathers."""
    d, o = counts.get("decisions", 0), counts.get("observations", 0)
    return {
        "coverage": counts.get("covered", 0) / d if d else float("nan"),
        "observation_coverage": counts.get("seen", 0) / o if o else float("nan"),
    }
