"""The learning configs, importable without the simulator: the command line builds its flags
from them (:mod:`assured_marl.config_help`) and must start without PettingZoo or pandas."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from assured_marl.learning.env import RewardConfig


@dataclass(frozen=True)
class QConfig:
    """Q-learning hyperparameters; the defaults are the paper's.

    Attributes:
        alpha: Learning rate (paper: 0.3).
        gamma: Discount per decision (paper: 0.7).
        epsilon: Probability of a uniformly random allowed action (paper: 0.5).
        epsilon_decay: Factor applied to epsilon after each episode (1.0: the paper's fixed epsilon).
        episodes: Learning episodes per run (paper: 200).
    """

    alpha: float = 0.3
    gamma: float = 0.7
    epsilon: float = 0.5
    epsilon_decay: float = 1.0
    episodes: int = 200


def _default_reward() -> RewardConfig:
    """The simulator's default reward; the simulator is imported only when a config is made."""
    from assured_marl.learning.env import RewardConfig

    return RewardConfig()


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
    reward: RewardConfig = field(default_factory=_default_reward)
    evaluation_episodes: int = 1000
    greedy_rollouts: int = 10
