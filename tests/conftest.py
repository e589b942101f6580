"""Shared fixtures: the paper's domain and its AMDP are built once per test session."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from assured_marl.abstraction.model import build_amdp
from assured_marl.domain_loader import load_domain, parse_domain
from assured_marl.paths import DATA, PAPER_DOMAIN, ROOT

EXAMPLES = DATA / "examples"


# Every test runs stage 2 whole: no search is taken from build/stage2-cache/ (a test of the cache
# names a folder of its own), so a test that counts Storm's calls or breaks the search sees it run.
os.environ["ASSURED_MARL_STAGE2_CACHE"] = "off"

HEAVY_FIXTURES = {"paper_amdp", "paper_stage2"}
"""Fixtures that build the paper's joint model (seconds each time a test session starts)."""


def pytest_collection_modifyitems(items):
    """Mark the tests that build the paper's joint model ``paper_model``: ``make mutants`` runs
    a fresh session per mutant and leaves them out (``-m "guard and not paper_model"``)."""
    for item in items:
        if HEAVY_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.paper_model)


@pytest.fixture(scope="session")
def paper_domain():
    return load_domain(PAPER_DOMAIN)


@pytest.fixture(scope="session")
def paper_amdp(paper_domain):
    return build_amdp(paper_domain)


@pytest.fixture(scope="session")
def paper_stage2(paper_amdp):
    """Stage 2 on the paper's domain (synthesis, Storm's checks, the partition mask), once."""
    from assured_marl.synthesis.pipeline import run_stage2

    return run_stage2(paper_amdp, compare_with_storm=False)


PAPER_MASK_ENV = "ASSURED_MARL_TEST_PAPER_MASK"
"""``make mutants`` derives the paper's mask once with the unmutated code and names the file
here, so that tests of the simulator take it as input instead of rerunning stage 2 per mutant."""


@pytest.fixture(scope="session")
def paper_mask_json(request):
    if os.environ.get(PAPER_MASK_ENV):
        return json.loads(Path(os.environ[PAPER_MASK_ENV]).read_text())
    from assured_marl.synthesis.masks import mask_to_json

    return mask_to_json(request.getfixturevalue("paper_amdp"), request.getfixturevalue("paper_stage2").mask)


@pytest.fixture()
def paper_raw():
    """The paper's domain file as plain data, a fresh copy for each test to break."""
    return copy.deepcopy(yaml.safe_load(PAPER_DOMAIN.read_text()))


def example(name: str):
    return load_domain(EXAMPLES / f"{name}.yaml")


def domain_from(raw: dict, src: str = "t.yaml"):
    return parse_domain(raw, src)


def trained_on_two_routes(episodes: int = 400, discount_seconds: float = 0.0, domain=None):
    """``(domain, env, learner)``: one Q-learner trained on the hand-solved q_two_routes example
    (or ``domain``), whose Q-values and greedy policy the tests work out by hand. The default
    discounts once per decision, as the paper states it."""
    import numpy as np
    from assured_marl.learning.env import make_env
    from assured_marl.learning.q_learning import QConfig, QLearner, run_episode

    d = domain or example("q_two_routes")
    env = make_env(d)
    learner = QLearner(env.n_actions, QConfig(discount_seconds=discount_seconds), np.random.default_rng(0))
    for ep in range(episodes):
        run_episode(env, [learner], seed=ep)
    return d, env, learner


def run_cli(*args, cwd=ROOT, timeout: float | None = None) -> subprocess.CompletedProcess:
    """``assured-marl ARGS`` in a fresh process, as a user runs it; output captured as text."""
    cmd = [sys.executable, "-m", "assured_marl.cli", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, timeout=timeout)


TINY_LEARN = ("--episodes", 3, "--seeds", 2, "--quiet")
"""``assured-marl learn`` flags for a run that takes seconds: the real entry point, tiny budgets."""
