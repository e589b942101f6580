"""The public API is what the README documents: every name imports from the package."""

from __future__ import annotations

import assured_marl


def test_every_public_name_imports():
    for name in assured_marl.__all__:
        assert getattr(assured_marl, name) is not None, name
    from assured_marl import make_env, run_experiment, run_stage2  # noqa: F401  the README's names


def test_make_env_from_the_package_is_the_simulator(paper_domain):
    from assured_marl import make_env

    env = make_env(paper_domain)
    assert env.possible_agents == ["robot_1", "robot_2"]
