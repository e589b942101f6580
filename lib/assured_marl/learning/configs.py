"""The learning configs, importable without the simulator: the command line builds its flags
from them (:mod:`assured_marl.config_help`) and must start without PettingZoo or pandas."""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import TYPE_CHECKING

from assured_marl.config_help import documented, option
from assured_marl.errors import CalibrationError as CalibrationError  # its old home

if TYPE_CHECKING:
    from assured_marl.learning.env import RewardConfig


@documented
@dataclass(frozen=True)
class QConfig:
    """Q-learning hyperparameters; the defaults are the paper's, except that gamma discounts per
    minute of simulated time rather than per decision (``discount_seconds``)."""

    alpha: float = option(0.3, help="Learning rate (paper: 0.3).")
    gamma: float = option(
        0.7, help="Discount per ``discount_seconds`` of simulated time, or per decision when that is 0 (paper: 0.7)."
    )
    discount_seconds: float = option(
        60.0,
        help="Simulated seconds over which gamma discounts once (semi-Markov Q-learning): gamma per minute. 0: once "
        "per decision, as the paper states it, however long the decision took, which leaves time unpriced.",
    )
    epsilon: float = option(0.5, help="Probability of a uniformly random allowed action (paper: 0.5).")
    epsilon_decay: float = option(
        1.0, help="Factor applied to epsilon after each episode (1.0: the paper's fixed epsilon)."
    )
    episodes: int = option(200, help="Learning episodes per run (paper: 200).")

    def __post_init__(self):
        for name, lo, hi in (("alpha", 0.0, 1.0), ("gamma", 0.0, 1.0), ("epsilon", 0.0, 1.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo <= v <= hi) or (name == "alpha" and v == 0):
                raise ValueError(
                    f"QConfig.{name}: must be a number in [{lo:g}, {hi:g}]{' above 0' if name == 'alpha' else ''} (got {v!r})"
                )
        t = self.discount_seconds
        if not (isinstance(t, (int, float)) and (t == 0 or 1e-3 <= t <= 1e9)):
            raise ValueError(
                f"QConfig.discount_seconds: must be 0 (per decision) or in [0.001, 1e9] seconds (got {t!r})"
            )


def _default_reward() -> RewardConfig:
    """The simulator's default reward; the simulator is imported only when a config is made."""
    from assured_marl.learning.env import RewardConfig

    return RewardConfig()


CONDITIONS = ("unconstrained", "constrained")


@documented
@dataclass(frozen=True)
class ExperimentConfig:
    """What to run."""

    conditions: tuple[str, ...] = option(
        CONDITIONS,
        help="``unconstrained`` and/or ``constrained`` (inside the stage-2 mask), and any of the baselines that do "
        "not learn (:data:`~assured_marl.learning.baselines.BASELINES`).",
    )
    seeds: int = option(20, help="Independent runs per condition.")
    root_seed: int = option(2021, help="Root of the ``SeedSequence`` every draw comes from.")
    q: QConfig = option(default_factory=QConfig, help="Q-learning hyperparameters (episodes included).")
    reward: RewardConfig = option(default_factory=_default_reward, help="The learners' reward.")
    evaluation_episodes: int = option(1000, help="Greedy episodes per condition after learning, spread over the seeds.")
    greedy_rollouts: int = option(
        10,
        help="Greedy rollouts of the joint policy after each rolled-out learning episode (with seeds of their "
        "own), which give ``greedy_finished``, ``greedy_return`` and the other ``greedy_`` columns.",
    )
    greedy_every: int = option(
        5,
        help="Roll the greedy policy out after episode 0, every ``greedy_every``-th episode and the last one; "
        "the ``greedy_`` columns of the other episodes are empty. 1: after every episode. The rollouts of an "
        "episode do not depend on this (their seeds are the episode's), and learning does not either, except "
        "through a calibration monitor (``calibration``, ``adapt``), which counts the rollouts' moves too.",
    )
    shield: bool = option(
        True,
        help="Also evaluate each unconstrained learned policy behind the verified mask, as a post-shield "
        "(condition ``shielded`` of the evaluation; needs a mask).",
    )
    calibration: dict | None = option(
        None,
        help="A calibration file's content; when given, every episode's row says in ``conforms`` whether the run's "
        "outcome counts so far still fit its intervals (:mod:`~assured_marl.learning.conformance`).",
    )
    adapt: CalibrationConfig | None = option(
        None,
        help="With a calibration: a constrained run whose world leaves the intervals recalibrates with this "
        "config, re-synthesises a robust mask and goes on learning inside it (:mod:`~assured_marl.learning.adaptation`).",
    )

    def __post_init__(self):
        every = self.greedy_every
        if isinstance(every, bool) or not isinstance(every, numbers.Integral) or every < 1:
            raise ValueError(f"ExperimentConfig.greedy_every: must be a whole number >= 1 (got {every!r})")


@documented
@dataclass(frozen=True)
class CalibrationConfig:
    """How a domain is calibrated (:mod:`~assured_marl.learning.calibration`)."""

    episodes: int = option(2000, help="Simulator episodes to run.")
    confidence: float = option(0.99, help="Simultaneous confidence of all the intervals (Bonferroni over them).")
    seed: int = option(2021, help="Root of the ``SeedSequence`` every draw comes from.")


def rolled_out(episode: int, episodes: int, every: int) -> bool:
    """Whether the greedy policy is rolled out after ``episode`` (from 0) of ``episodes``."""
    return episode % every == 0 or episode == episodes - 1


def rolled_out_episodes(episodes: int, every: int) -> int:
    """How many of ``episodes`` learning episodes are followed by greedy rollouts."""
    return len(range(0, episodes, every)) + ((episodes - 1) % every != 0)


def quiet_by_default() -> bool:
    """Progress bars stay off under CI and papermill, and when stderr is not a terminal."""
    import os
    import sys

    return bool(os.environ.get("CI")) or bool(os.environ.get("PAPERMILL_EXECUTION")) or not sys.stderr.isatty()
