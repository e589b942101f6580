"""The vocabulary: the names the PRISM model exports, the PCTL builders checked by Storm on
models solved by hand, and the one test of C1 to C3 at its tolerance."""

from __future__ import annotations

import re

import pytest
from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import build_amdp
from assured_marl.abstraction.prism import to_prism
from assured_marl.config_help import defaults, given, help_text
from assured_marl.learning.experiments import ExperimentConfig
from assured_marl.learning.q_learning import QConfig

from .conftest import example

pytestmark = pytest.mark.guard  # in-process: `make mutants` runs these


def test_every_exported_name_is_in_the_prism_text(paper_domain):
    text = to_prism(paper_domain)
    names = vocab.state_variables(paper_domain.robots, paper_domain.room_ids, bool(paper_domain.radioactive))
    assert names == sorted(["r1", "r2", "v0", "v1", "v2", "v3", "v4", "v5", "failed", "e1", "e2"])
    for v in names:
        assert f"  {v} : " in text
    for r in (vocab.ENERGY, vocab.RISK, vocab.FAIL, *vocab.energy_rewards(2), vocab.risk_reward(1)):
        assert f'rewards "{r}"' in text
    for label in (vocab.FINISHED, vocab.FAILED, vocab.DONE):
        assert f'label "{label}"' in text
    assert f"[{vocab.action_label('0_1', 2)}]" in text
    assert vocab.label_robot("visit3_4A_2") == 2 and vocab.label_robot("stuck") is None


def test_pctl_builders_give_the_hand_solved_values():
    # one robot, two rooms: two moves of energy 1 and 2, each fails with probability 0.01
    a = build_amdp(example("one_robot_two_rooms"))
    assert vocab.reach() == 'P=? [F "finished"]'
    assert a.check(vocab.reach(vocab.FINISHED, "max")) == pytest.approx(0.99**2, abs=1e-12)
    assert a.check(vocab.reach(vocab.FAILED, "max")) == pytest.approx(1 - 0.99**2, abs=1e-12)
    assert a.check(vocab.total(vocab.ENERGY, "min")) == pytest.approx(2 + 0.99 * 2, abs=1e-12)
    assert a.check(vocab.total(vocab.FAIL, "min")) == pytest.approx(1 - 0.99**2, abs=1e-12)  # P(F failed)
    assert a.check(vocab.at_least_reach(0.98)) and not a.check(vocab.at_least_reach(0.99))
    assert a.check(vocab.possibly())
    ok = vocab.multi(vocab.total(vocab.ENERGY, "min"), vocab.at_least_reach(0.98))
    assert a.check(ok) == pytest.approx(2 + 0.99 * 2, abs=1e-6)


def test_meets_reads_c2_both_ways_at_the_tolerance(paper_domain):
    c, b = paper_domain.constraints, paper_domain.energy_budget
    at = dict(finished=c.c1_finished, risk=c.c3_risk, energy_expected=[b, b], energy_per_run=[b, b])
    assert all(vocab.meets(paper_domain, **at).values())
    assert set(vocab.meets(paper_domain, **at)) == {"C1", "C2_1", "C2_2", "C3"}
    eps = 10 * vocab.TOLERANCE
    assert not vocab.meets(paper_domain, **{**at, "finished": c.c1_finished - eps})["C1"]
    assert vocab.meets(paper_domain, **{**at, "finished": c.c1_finished - vocab.TOLERANCE / 2})["C1"]
    assert not vocab.meets(paper_domain, **{**at, "risk": c.c3_risk + eps})["C3"]
    # in expectation within the budget, but one run over it: C2 fails for that robot only
    m = vocab.meets(paper_domain, **{**at, "energy_expected": [b - 5, b - 5], "energy_per_run": [b, b + eps]})
    assert m["C2_1"] and not m["C2_2"]
    assert not vocab.meets(paper_domain, **{**at, "energy_expected": [b + eps, b]})["C2_1"]
    assert set(vocab.meets(paper_domain, finished=1.0, risk=0.0)) == {"C1", "C3"}  # C2 only when given


def test_defaults_and_help_come_from_the_dataclasses():
    assert defaults(QConfig) == {
        "alpha": 0.3,
        "gamma": 0.7,
        "discount_seconds": 60.0,
        "epsilon": 0.5,
        "epsilon_decay": 1.0,
        "episodes": 200,
    }
    assert help_text(QConfig)["alpha"] == "Learning rate (paper: 0.3)."
    assert "SeedSequence" in help_text(ExperimentConfig)["root_seed"]
    assert given(QConfig, alpha=None, gamma=0.9) == QConfig(gamma=0.9)


def test_the_tolerance_is_inclusive_on_both_sides():
    b = 0.5
    assert vocab.at_least(b - vocab.TOLERANCE, b) and not vocab.at_least(b - 2 * vocab.TOLERANCE, b)
    assert vocab.at_most(b + vocab.TOLERANCE, b) and not vocab.at_most(b + 2 * vocab.TOLERANCE, b)


def test_constraints_name_every_robot_once(paper_domain):
    props = vocab.constraint_properties(3, 0.8, 12.5, 0.2)
    assert set(props) == {"C1", "C2_1", "C2_2", "C2_3", "C3"}
    assert props["C2_3"] == f'R{{"{vocab.energy_reward(3)}"}}<=12.5 [F "done"]'
    query = vocab.multi_objective_query(paper_domain)  # C2 for both robots by default
    for i in (1, 2):
        assert vocab.properties(paper_domain)[f"C2_{i}"] in query
    assert vocab.energy_reward(1) not in vocab.multi_objective_query(paper_domain, c2=False)


def test_state_values_name_the_variable_and_quote_the_file():
    assert vocab.room_of_visits_var(vocab.visits_var(11)) == 11
    assert vocab.state_value("failed", True) == 1 and vocab.state_value("v3", 2) == 2
    for bad, shown in [("3", '"3"'), (1.5, "1.5"), (None, "null"), ([1], "[1]")]:
        with pytest.raises(ValueError, match=rf"^v3: expected an integer or true/false \(got {re.escape(shown)}\)$"):
            vocab.state_value("v3", bad)
    with pytest.raises(ValueError) as err:
        vocab.state_value("v3", "x" * 500)
    assert str(err.value).endswith("(got " + ('"' + "x" * 99) + ")")  # the value quoted to 100 characters
