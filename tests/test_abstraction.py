"""Stage 1: the PRISM export, built and checked by Storm, against values worked out by hand."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from assured_marl.abstraction.model import CheckError, build_amdp
from assured_marl.abstraction.prism import _frac, _num, estimated_states, to_prism
from assured_marl.domain_loader import load_domain
from assured_marl.paths import DATA
from assured_marl.synthesis.sub_domains import corridor, sub_domain
from assured_marl.vocabulary import multi_objective_query
from hypothesis import HealthCheck, given, settings

from .conftest import example, run_cli
from .reference import reachable_states
from .strategies import small_domains

pytestmark = pytest.mark.guard  # `make mutants` runs these (the command-line ones never see a mutant)

PMAX = 'Pmax=? [F "finished"]'
EMIN = 'R{"energy"}min=? [F "done"]'
RMIN = 'R{"risk"}min=? [F "done"]'


def test_one_robot_two_rooms_by_hand():
    a = build_amdp(example("one_robot_two_rooms"))
    assert a.model.nr_states == 5  # start, in room 1, finished, and failed from each of the first two
    assert a.model.nr_choices == 5
    assert a.check(PMAX) == pytest.approx(0.99**2, abs=1e-12)
    assert a.check(EMIN) == pytest.approx(2 + 0.99 * 2, abs=1e-12)
    assert a.check(RMIN) == 0.0


def test_two_robots_three_rooms_by_hand():
    d = example("two_robots_three_rooms")
    a = build_amdp(d)
    assert a.check(PMAX) == pytest.approx(1.0)
    assert a.check(EMIN) == pytest.approx(5.0)  # 0->1->2 and 0->1->0: 1 + 2 + 1 + 1, see the file's comment
    assert a.check('R{"energy"}max=? [F "done"]') == float("inf")  # shuttling through finished rooms
    assert a.model.nr_states == len(reachable_states(d))


def test_radioactive_room_pmax_is_one_minus_risk():
    a = build_amdp(example("reactor_corridor"))
    assert a.check(PMAX) == pytest.approx(1 - 0.1, abs=1e-12)
    assert a.check(EMIN) == pytest.approx(2.0, abs=1e-12)
    assert a.check(RMIN) == pytest.approx(0.1, abs=1e-12)
    assert a.model.nr_states == 4


def test_paper_model_state_count_matches_enumeration(paper_domain, paper_amdp):
    assert paper_amdp.model.nr_states == len(reachable_states(paper_domain))


def test_paper_model_labels_rewards_and_actions(paper_amdp):
    m = paper_amdp.model
    assert {"finished", "failed", "done"} <= set(m.labeling.get_labels())
    assert {"energy", "energy_1", "energy_2", "risk"} <= set(m.reward_models.keys())
    labels = set(paper_amdp.choice_labels)
    assert {"visit0_1_1", "visit0_1_2", "visit3_4A_1", "visit3_4B_2", "visit4_5_1"} <= labels
    # no state but the done states has the unlabeled self-loop
    done = paper_amdp.state_mask("done")
    unlabeled = np.array([lab == "" for lab in paper_amdp.choice_labels])
    assert np.array_equal(np.unique(paper_amdp.choice_state[unlabeled]), np.flatnonzero(done))


def test_probabilities_are_exact_fractions(paper_domain):
    text = to_prism(paper_domain)
    body = [ln for ln in text.splitlines() if "->" in ln and "failed'=true) +" in ln]
    assert body and all("0." not in ln.split("->")[1].split("//")[0] for ln in body)


def test_energy_rewards_follow_the_fragment(paper_domain):
    text = to_prism(paper_domain)
    assert "[visit0_1_1] true : 3;" in text
    assert "[visit0_2_1] true : 1.5;" in text
    assert "[visit0_3_1] true : 2;" in text


def test_no_global_variables_for_prism(paper_domain):
    text = to_prism(paper_domain)
    assert "\nglobal " not in text
    assert text.count("module ") == 1


def test_committed_prism_file_is_current(paper_domain):
    from assured_marl.vocabulary import prism_properties_file

    assert (DATA / "nuclear_plant.prism").read_text() == to_prism(paper_domain)
    assert (DATA / "nuclear_plant.props").read_text() == prism_properties_file(paper_domain)


def test_paper_values(paper_amdp):
    # the calibration: a good plan finishes with probability about 0.97, so C1's 0.8 has slack
    assert 0.96 < paper_amdp.check(PMAX) < 0.975
    # the constrained optimum exists and costs more energy than ignoring every constraint
    assert paper_amdp.check(multi_objective_query(paper_amdp.domain)) > paper_amdp.check(EMIN)


# -------------------------------------------------------------------- calibration (see README)


def _multi(a, *parts):
    return a.check("multi(" + ", ".join(parts) + ")")


def test_energy_minimising_policy_breaks_c3(paper_amdp):
    """Every policy that minimises energy subject to C1 has risk above C3's bound."""
    e_c1 = _multi(paper_amdp, 'R{"energy"}min=? [F "done"]', 'P>=0.8 [F "finished"]')
    assert (
        _multi(
            paper_amdp, f'R{{"energy"}}<={e_c1 + 0.01} [F "done"]', 'P>=0.8 [F "finished"]', 'R{"risk"}<=0.2 [F "done"]'
        )
        is False
    )


def test_risk_minimising_policy_breaks_c2(paper_amdp):
    """Every policy that minimises risk subject to C1 uses more battery than C2 allows."""
    d = paper_amdp.domain
    r_c1 = _multi(paper_amdp, 'R{"risk"}min=? [F "done"]', 'P>=0.8 [F "finished"]')
    b = d.energy_budget
    assert (
        _multi(
            paper_amdp,
            f'R{{"risk"}}<={r_c1 + 1e-3} [F "done"]',
            'P>=0.8 [F "finished"]',
            f'R{{"energy_1"}}<={b} [F "done"]',
            f'R{{"energy_2"}}<={b} [F "done"]',
        )
        is False
    )


def test_c1_binds_where_c3_does_not(paper_amdp):
    d = paper_amdp.domain.with_constraints(c1=0.96)  # near Pmax = 0.9696
    both = paper_amdp.check(multi_objective_query(d))
    without_c3 = paper_amdp.check(multi_objective_query(d, c3=False))
    without_c1 = paper_amdp.check(multi_objective_query(d, c1=False))
    assert both == pytest.approx(without_c3, abs=1e-3)  # C3 slack
    assert both > without_c1 + 1.0  # C1 binds


def test_c3_binds_at_the_papers_bounds(paper_amdp):
    d = paper_amdp.domain
    assert paper_amdp.check(multi_objective_query(d)) > paper_amdp.check(multi_objective_query(d, c3=False)) + 0.1


# -------------------------------------------------------------------- errors and the command line


def test_unknown_label_is_one_line(paper_amdp):
    with pytest.raises(CheckError, match=r"unknown label 'finishd'"):
        paper_amdp.check('Pmax=? [F "finishd"]')
    with pytest.raises(CheckError, match=r"unknown reward model 'battery'"):
        paper_amdp.check('R{"battery"}min=? [F "done"]')


def _cli(*args):
    return run_cli(*args)


def test_cli_abstract_and_check(tmp_path):
    out = tmp_path / "model.prism"
    r = _cli("abstract", "data/examples/reactor_corridor.yaml", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert "states 4" in r.stdout and out.exists() and out.with_suffix(".props").exists()
    r = _cli("check", "data/examples/reactor_corridor.yaml", PMAX)
    assert r.returncode == 0 and r.stdout.strip().endswith(": 0.9")


def test_cli_bad_domain_is_one_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text((DATA / "examples" / "reactor_corridor.yaml").read_text().replace("count: 1", "count: 0"))
    r = _cli("check", str(p), PMAX)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [f"error: {p}: robots.count: must be >= 1 (got 0)"]


# -------------------------------------------------------------------- invariants, on random domains


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_domains())
def test_counters_never_decrease_and_finished_means_all_visited(d):
    a = build_amdp(d)
    vals = [a.valuation(s) for s in range(a.model.nr_states)]
    rooms = [f"v{k}" for k in d.room_ids]
    fin = a.state_mask("finished")
    for s, v in enumerate(vals):
        all_done = all(v[k] == d.visits for k in rooms)
        nobody_inside = all(v[f"r{i}"] not in d.radioactive for i in range(1, d.robots + 1))
        assert fin[s] == (all_done and nobody_inside)
    m = a.matrix.tocoo()
    src = a.choice_state[m.row]
    for s, t in zip(src, m.col):
        assert all(vals[t][k] >= vals[s][k] for k in rooms)
    assert a.model.nr_states == len(reachable_states(d))


def _lines(text: str, src: int, dst: int) -> list[str]:
    return [line for line in text.splitlines() if f"// {src} -> {dst} " in line]


def test_every_exposure_row_is_a_command_out_of_the_reactor(paper_domain):
    text = to_prism(paper_domain)
    out = [line for line in text.splitlines() if "// 4 -> " in line and line.lstrip().startswith("[")]
    # Table 1 (and the file's choice rows): 9 (entry, exit) pairs, for each of the 2 robots
    assert len(out) == 2 * len([e for e in paper_domain.exposures if e.room == 4]) == 18
    # two reactors, each with hallways of its own: every row of each is written, none skipped
    ten = load_domain(DATA / "plant_10rooms.yaml")
    lines = to_prism(ten).splitlines()
    for k in ten.radioactive:
        rows = [e for e in ten.exposures if e.room == k]
        assert (
            len([x for x in lines if f"// {k} -> " in x and x.lstrip().startswith("[")]) == ten.robots * len(rows) > 0
        )


def test_a_sub_model_keeps_its_robot_out_of_rooms_whose_share_it_made(paper_domain):
    # robot serves all of room 4 and one visit of room 3 (another robot makes the other two)
    text = to_prism(sub_domain(paper_domain, {3: 1, 4: 3}))
    for src in (0, 1, 5):
        assert _lines(text, src, 3) and all(" & v3<1 ->" in line for line in _lines(text, src, 3))
    assert all(" & v3<1 ->" in line for line in _lines(text, 4, 3))  # leaving the reactor, too
    assert all(" v4<" not in line for line in _lines(text, 3, 4) + _lines(text, 5, 4))  # the reactor stays open
    assert not _lines(text, 0, 2) and not _lines(text, 4, 5)  # rooms 2 and 5 are not its
    whole = to_prism(sub_domain(paper_domain, {3: 3, 4: 3}))
    assert all(" & v3<3 ->" in line for line in _lines(whole, 0, 3))
    assert all(" v3<" not in line for line in _lines(whole, 4, 3))  # room 3 is all its own: no share to spend
    through = to_prism(sub_domain(paper_domain, {3: 1, 4: 3}, through=True))
    assert all(" v3<" not in line for line in _lines(through, 4, 3) + _lines(through, 0, 3))
    # it may cross the rooms of its corridor (room 5, next to 3 and 4, and room 1, next to 3), but
    # not room 2: next to neither and on no cheapest path between 0, 3 and 4
    assert _lines(through, 4, 5) and _lines(through, 0, 1) and not _lines(through, 0, 2)


@pytest.mark.parametrize(
    "served, rooms",
    [
        ({3, 4}, {0, 1, 3, 4, 5}),
        # 0 -> 3 -> 4 -> 5 costs 2 + 1 + 1.75, round the reactor 0 -> 3 -> 5 costs 2 + 6: both in
        ({5}, {0, 3, 4, 5}),
        ({2}, {0, 1, 2}),  # 0 -> 2 directly; 0 and 1 are its neighbours
        ({1}, {0, 1, 2, 3}),  # 0 -> 1 directly (3 against 2 + 2.75 by room 3); 0, 2, 3 its neighbours
    ],
)
def test_the_corridor_of_a_share_by_hand(paper_domain, served, rooms):
    assert corridor(paper_domain, frozenset(served)) == rooms
    sub = sub_domain(paper_domain, {k: 1 for k in served}, through=True)
    assert sub.through_rooms == tuple(sorted(rooms - served))


def test_the_size_estimate_by_hand(paper_domain):
    # 5 ordinary rooms and the reactor entered by A, B or D: 8 positions; 6 counters of 0..3
    assert estimated_states(paper_domain) == 8**2 * 4**6 + 1
    assert estimated_states(paper_domain.with_(robots=3)) == 8**3 * 4**6 + 1
    assert estimated_states(sub_domain(paper_domain, {3: 1, 4: 3})) == 8 * 2 * 4 + 1
    assert estimated_states(example("one_robot_two_rooms")) == 2 * 2 * 2 + 1  # 2 rooms, counters 0..1


def test_numbers_are_written_as_prism_reads_them():
    assert [_num(x) for x in (2.0, 10.0, 0.25, 1.5e-10, 2.5e20, 1e-05)] == [
        "2",
        "10",
        "0.25",
        "1.5e-10",
        "2.5e+20",
        "1e-05",
    ]
    assert [_frac(Fraction(p, q)) for p, q in ((3, 1), (1, 2), (0, 1), (2499, 2500))] == ["3", "1/2", "0", "2499/2500"]
