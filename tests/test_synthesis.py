"""Stage 2: synthesis against values worked out by hand, Storm's re-verification, the LP and
Storm's own multi-objective value."""

from __future__ import annotations

import json

import pytest
from assured_marl.abstraction.model import build_amdp
from assured_marl.synthesis.column_generation import synthesise
from assured_marl.synthesis.occupation import solve_occupation_lp
from assured_marl.synthesis.pipeline import run_stage2
from assured_marl.synthesis.policy_files import PolicyError, load_policy, policy_to_json, verify_components
from assured_marl.synthesis.verification import Values, verify_randomised
from hypothesis import HealthCheck, given, settings

from .conftest import example, run_cli
from .deterministic_milp import solve_deterministic_milp
from .strategies import small_domains

pytestmark = pytest.mark.guard  # `make mutants` runs these (the command-line ones never see a mutant)


@pytest.fixture(scope="module")
def hallways():
    return build_amdp(example("two_hallways"))


def test_lp_optimum_by_hand(hallways):
    # C3 <= 0.15 binds: half A/A (energy 2, risk 0.2) and half A/B (4, 0.1): energy 3
    sol = solve_occupation_lp(hallways, hallways.domain)
    assert sol.status == "optimal"
    assert sol.objective == pytest.approx(3.0, abs=1e-9)
    assert sol.predicted["risk"] == pytest.approx(0.15, abs=1e-9)
    v = verify_randomised(hallways, sol.policy)  # Storm, on the DTMC the LP's policy induces
    assert v.energy == pytest.approx(sol.predicted["energy"], abs=1e-6)
    assert v.finished == pytest.approx(sol.predicted["finished"], abs=1e-6)
    assert v.risk == pytest.approx(sol.predicted["risk"], abs=1e-6)


def test_column_generation_matches_lp_and_storm(hallways):
    s = synthesise(hallways, compare_with_storm=True)
    assert s.feasible
    assert s.relaxation == pytest.approx(3.0, abs=1e-9)
    assert s.storm_multi == pytest.approx(3.0, abs=1e-5)  # Storm's multi precision is 1e-6
    assert s.verified.energy == pytest.approx(3.0, abs=1e-9)
    assert all(c.deterministic for c in s.components)
    # every plan in the mix meets C2 on its own failure-free run
    assert max(s.verified.energy_per_run) <= hallways.domain.energy_budget
    assert s.deterministic.values.energy == pytest.approx(4.0)  # A/B or B/A, by hand


def test_deterministic_milp_by_hand(hallways):
    sol = solve_deterministic_milp(hallways, hallways.domain)
    assert sol.status == "optimal"
    assert sol.objective == pytest.approx(4.0, abs=1e-6)


def test_per_run_battery_can_make_bounds_infeasible(hallways):
    # C1 >= 0.95 needs half of B/B (energy 6) in the mix: 5 <= 5.2 in expectation, but a B/B run
    # uses 6 > 5.2, so no policy meets C2 on every run
    d = hallways.domain.with_constraints(c1=0.95, c3=0.2)
    s = synthesise(hallways, domain=d)
    assert s.relaxation == pytest.approx(5.0, abs=1e-9)
    assert not s.feasible
    assert s.infeasibility["failing"] == ["C2_1 (every run)"]
    lp = solve_occupation_lp(hallways, d)
    assert lp.objective == pytest.approx(5.0, abs=1e-9)  # the LP meets C2 only in expectation


def test_infeasible_reports_best_values(hallways):
    d = hallways.domain.with_constraints(c1=0.99, c3=0.2)  # needs 0.9 of B/B: 5.8 > 5.2
    s = synthesise(hallways, domain=d)
    assert not s.feasible
    best = s.infeasibility["best"]
    assert best["C1"]["best"] == pytest.approx(1.0)
    assert best["C2_1"]["best_given_C1"] == pytest.approx(5.8, abs=1e-5)
    assert s.infeasibility["failing"] == ["C2_1"]


def test_cli_infeasible_exit_code_and_message(tmp_path):
    r = run_cli(
        "synthesise", "data/examples/two_hallways.yaml", "--c1", "0.99", "--c3", "0.2", "-o", str(tmp_path / "out")
    )
    assert r.returncode == 2, r.stderr
    assert "infeasible" in r.stdout and "C2_1: bound 5.2" in r.stdout and "5.8 while C1 holds" in r.stdout
    assert json.loads((tmp_path / "out" / "report.json").read_text())["status"] == "infeasible"


def test_cli_bad_bound_is_one_line(tmp_path):
    r = run_cli("synthesise", "data/examples/two_hallways.yaml", "--c2", "1.5", "-o", str(tmp_path / "o"))
    assert r.returncode == 1
    assert (
        r.stderr.strip()
        == "error: data/examples/two_hallways.yaml: constraints.c2_battery: must be a probability in [0, 1] (got 1.5)"
    )
    assert not (tmp_path / "o").exists()


def _lp_equals_column_generation_and_storm(amdp):
    lp = solve_occupation_lp(amdp, amdp.domain)
    s = synthesise(amdp, compare_with_storm=True)
    assert s.relaxation == pytest.approx(lp.objective, abs=1e-6)
    assert s.storm_multi == pytest.approx(lp.objective, abs=1e-5)
    v = verify_randomised(amdp, lp.policy)
    for k in ("finished", "risk", "energy"):
        assert getattr(v, k) == pytest.approx(lp.predicted[k], abs=1e-6)
    assert v.energy_per_robot == pytest.approx(lp.predicted["energy_per_robot"], abs=1e-6)


@pytest.mark.parametrize("name", ["reactor_corridor", "junction", "two_robots_three_rooms"])
def test_lp_equals_column_generation_and_storm(name):
    _lp_equals_column_generation_and_storm(build_amdp(example(name)))


@pytest.mark.slow  # the full occupation LP of the paper's 106,065 states takes HiGHS about a minute
def test_paper_lp_equals_column_generation_and_storm(paper_amdp):
    _lp_equals_column_generation_and_storm(paper_amdp)


def test_paper_synthesis_meets_every_bound(paper_amdp, paper_stage2):
    st = paper_stage2
    s = st.synthesis
    assert s.feasible and all(s.meets().values())
    # a deterministic plan meets C1 to C3 with slack (the calibration the README describes)
    det = s.deterministic.values
    d = paper_amdp.domain
    assert det.finished > d.constraints.c1_finished + 0.05
    assert det.risk < d.constraints.c3_risk - 0.02
    # every plan of the delivered mix tries to finish: it meets C1 on its own
    assert all(c.values.finished >= d.constraints.c1_finished for c in s.components)
    assert max(det.energy_per_run) < d.energy_budget - 1.0
    # the delivered mask passes Storm's worst case and leaves real freedom
    assert all(st.mask.worst.meets(d).values())
    assert st.mask.freedom["with_choice"] >= 1000


def test_policy_file_round_trip(hallways, tmp_path):
    s = synthesise(hallways)
    data = policy_to_json(hallways, [(c.weight, c.probs) for c in s.components])
    p = tmp_path / "policy.json"
    p.write_text(json.dumps(data))
    mix, _ = verify_components(hallways, load_policy(hallways, p))
    assert mix.energy == pytest.approx(s.verified.energy, abs=1e-9)


@pytest.mark.parametrize(
    "edit,message",
    [
        (
            lambda d: d.update(domain="other"),
            "domain: policy is for another domain (got 'other', model is 'two_hallways')",
        ),
        (
            lambda d: d["states"][0]["actions"].update({"visit9_9_1": 0.0}),
            "states[0].actions: action not available in this state (got 'visit9_9_1')",
        ),
        (
            lambda d: d["states"][0].update(actions={"visit0_1A_1": 0.7}),
            "states[0].actions: probabilities must sum to 1 (got 0.7)",
        ),
    ],
)
def test_bad_policy_files(hallways, tmp_path, edit, message):
    plan = synthesise(hallways).deterministic
    data = policy_to_json(hallways, [(1.0, plan.probs)])
    edit(data)
    p = tmp_path / "policy.json"
    p.write_text(json.dumps(data))
    with pytest.raises(PolicyError) as ei:
        load_policy(hallways, p)
    assert str(ei.value) == f"{p}: {message}"


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(small_domains())
def test_every_synthesised_policy_reverifies_within_bounds(d):
    a = build_amdp(d)
    st = run_stage2(a, compare_with_storm=False)
    s = st.synthesis
    if not s.feasible:
        return
    assert all(s.meets().values())
    mix, _ = verify_components(a, [(c.weight, c.probs) for c in s.components])  # Storm again
    assert mix.energy == pytest.approx(s.predicted["energy"], abs=1e-6)
    assert mix.finished >= d.constraints.c1_finished - 1e-9
    if st.mask is not None:
        assert all(st.mask.worst.meets(d).values())


@pytest.mark.parametrize("kind", ["sound", "exact"])
def test_sound_and_exact_rechecks_agree(hallways, kind):
    from assured_marl.abstraction.model import storm_environment

    s = synthesise(hallways)
    comps = [(c.weight, c.probs) for c in s.components]
    default, _ = verify_components(hallways, comps)
    env = hallways.env
    try:
        hallways.env = storm_environment(**{kind: True})
        checked, _ = verify_components(hallways, comps)
    finally:
        hallways.env = env
    assert checked.energy == pytest.approx(default.energy, abs=1e-9)
    assert checked.finished == pytest.approx(0.85, abs=1e-9)  # half A/A (0.8), half A/B (0.9)


def test_pareto_front_by_hand(hallways):
    from assured_marl.synthesis.pareto import pareto_sweep, storm_pareto

    # Storm's front (no C1): the plans B/B (6, 0) and A/A (2, 0.2); A/B lies on the segment
    front = storm_pareto(hallways)
    assert sorted(map(tuple, front[["energy", "risk"]].round(9).to_numpy())) == [(2.0, 0.2), (6.0, 0.0)]
    # the sweep under C1 with C2 on every run: B/B (6 > 5.2) is out, so risk 0 is infeasible,
    # then A/B alone (4), a half-and-half mix with A/A (3), and A/A alone (2)
    table, results = pareto_sweep(hallways, [0.0, 0.1, 0.15, 0.2])
    assert table.feasible.tolist() == [False, True, True, True]
    assert table.energy.iloc[1:].tolist() == pytest.approx([4.0, 3.0, 2.0], abs=1e-9)
    assert results[2].verified.risk == pytest.approx(0.15, abs=1e-9)


def test_values_read_c2_in_expectation_and_on_every_run(paper_domain):
    b = paper_domain.energy_budget
    ok = Values(finished=0.9, risk=0.1, energy=2 * b - 2, energy_per_robot=[b - 1, b - 1], energy_per_run=[b, b])
    assert ok.meets(paper_domain) == {"C1": True, "C2_1": True, "C2_2": True, "C3": True}
    one_run_over = Values(0.9, 0.1, 2 * b - 2, [b - 1, b - 1], [b, b + 1])
    assert one_run_over.meets(paper_domain)["C2_2"] is False and one_run_over.meets(paper_domain)["C2_1"]
    over_on_average = Values(0.9, 0.1, 2 * b, [b + 1, b - 1], [b, b])  # made up: each reading is checked
    assert over_on_average.meets(paper_domain)["C2_1"] is False and over_on_average.meets(paper_domain)["C2_2"]
