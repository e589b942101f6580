"""Shared fixtures: the paper's domain and its AMDP are built once per test session."""

from __future__ import annotations

import copy

import pytest
import yaml

from assured_marl.domain import load_domain, parse_domain
from assured_marl.model import build_amdp
from assured_marl.paths import DATA, PAPER_DOMAIN

EXAMPLES = DATA / "examples"


@pytest.fixture(scope="session")
def paper_domain():
    return load_domain(PAPER_DOMAIN)


@pytest.fixture(scope="session")
def paper_amdp(paper_domain):
    return build_amdp(paper_domain)


@pytest.fixture(scope="session")
def paper_stage2(paper_amdp):
    """Stage 2 on the paper's domain (synthesis, Storm's checks, the partition mask), once."""
    from assured_marl.stage2 import run_stage2

    return run_stage2(paper_amdp, compare_with_storm=False)


@pytest.fixture(scope="session")
def paper_mask_json(paper_amdp, paper_stage2):
    from assured_marl.masks import mask_to_json

    return mask_to_json(paper_amdp, paper_stage2.mask)


@pytest.fixture()
def paper_raw():
    """The paper's domain file as plain data, a fresh copy for each test to break."""
    return copy.deepcopy(yaml.safe_load(PAPER_DOMAIN.read_text()))


def example(name: str):
    return load_domain(EXAMPLES / f"{name}.yaml")


def domain_from(raw: dict, src: str = "t.yaml"):
    return parse_domain(raw, src)
