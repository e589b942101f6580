"""Masks: every scheduler inside must meet the bounds, checked by Storm in the worst case."""

from __future__ import annotations

import json

import numpy as np
import pytest
from assured_marl.abstraction.model import build_amdp
from assured_marl.synthesis.files import read_mask
from assured_marl.synthesis.masks import (
    Mask,
    MaskError,
    candidates,
    derive_mask,
    freedom,
    mask_from_json,
    mask_to_json,
    refine,
    restore_last_actions,
)
from assured_marl.synthesis.pipeline import plan_choices, run_stage2
from assured_marl.synthesis.verification import worst_case

from .conftest import example

pytestmark = pytest.mark.guard  # in-process: `make mutants` runs these


@pytest.fixture(scope="module")
def junction():
    return build_amdp(example("junction"))


def test_a_mask_with_a_cycle_is_caught(junction):
    everything = np.ones(junction.model.nr_choices, dtype=bool)
    worst = worst_case(junction, everything)
    # shuttling 0 -> 1 -> 0 ... never ends: infinite battery on some run, and P(finished) = 0
    assert worst.energy_per_run == [np.inf]
    assert worst.finished == 0.0
    assert not all(worst.meets(junction.domain).values())


def test_refinement_removes_the_cycle(junction):
    mask = refine(junction, Mask(np.ones(junction.model.nr_choices, dtype=bool), "all"))
    assert all(mask.worst.meets(junction.domain).values())
    assert mask.worst.energy_per_run == [4.0]  # 0 -> 1 -> 2 -> 1 -> 0, by hand


def test_derived_mask_holds_in_the_worst_case(junction):
    st = run_stage2(junction, compare_with_storm=False)
    assert st.synthesis.deterministic.values.energy == pytest.approx(4.0)
    assert all(st.mask.worst.meets(junction.domain).values())
    assert np.isfinite(st.mask.worst.energy_per_run).all()


def test_support_of_a_randomised_policy_is_not_safe_but_its_mask_is():
    a = build_amdp(example("two_hallways"))
    st = run_stage2(a, compare_with_storm=False)
    union = np.zeros(a.model.nr_choices, dtype=bool)
    for c in st.synthesis.components:
        union |= c.probs > 0
    worst = worst_case(a, union)  # a learner may settle on A/A: risk 0.2 > 0.15
    assert worst.risk == pytest.approx(0.2)
    assert not worst.meets(a.domain)["C3"]
    assert st.mask.worst.risk <= a.domain.constraints.c3_risk


def test_freedom_counts_by_hand(junction):
    # all choices: from 0 the robot can only enter 1; in 1 it may leave by A or D
    f = freedom(junction, np.ones(junction.model.nr_choices, dtype=bool))
    assert f["max_actions"] == 2 and f["with_choice"] >= 1


def test_mask_file_round_trip_and_errors(junction, tmp_path):
    st = run_stage2(junction, compare_with_storm=False)
    data = mask_to_json(junction, st.mask)
    p = tmp_path / "mask.json"
    p.write_text(json.dumps(data))
    loaded = mask_from_json(junction, read_mask(p), str(p))
    assert worst_case(junction, loaded.allowed).as_dict() == st.mask.worst.as_dict()
    data["states"][0]["allowed"] = ["visit2_1_1"]
    p.write_text(json.dumps(data))
    with pytest.raises(
        MaskError, match=r"states\[0\].allowed: action not available in this state \(got 'visit2_1_1'\)"
    ):
        mask_from_json(junction, read_mask(p), str(p))


def test_paper_partition_mask(paper_amdp, paper_stage2):
    st = paper_stage2
    m = st.mask
    assert all(m.worst.meets(paper_amdp.domain).values())
    # the plan it grew from is inside
    plan = plan_choices(st.synthesis.deterministic.probs)
    assert m.allowed[plan].all()
    assert m.freedom["with_choice"] > 0 and m.freedom["log10_plans"] > 5


def _plan_by_labels(amdp, pick):
    """A deterministic plan: in each state the choice whose label ``pick(valuation)`` names
    (the first choice where it names none)."""
    labels = amdp.choice_labels
    groups = amdp.row_groups
    plan = np.empty(amdp.model.nr_states, dtype=np.int64)
    for s in range(amdp.model.nr_states):
        want = pick(amdp.valuation(s))
        here = [c for c in range(groups[s], groups[s + 1]) if labels[c] == want]
        plan[s] = here[0] if here else groups[s]
    return plan


def test_certificate_admits_exactly_the_plans_within_every_bound():
    from assured_marl.synthesis.masks import derive_mask

    a = build_amdp(example("two_hallways"))
    # the plan A/B: in by A, out by B (and out by A after coming in by B)
    plan = _plan_by_labels(
        a, lambda v: "visit0_1A_1" if v["r1"] == 0 else ("visit1_0B_1" if v["e1"] == 1 else "visit1_0A_1")
    )
    mask = derive_mask(a, plan, "certified")
    data = {(row["state"]["r1"], row["state"]["e1"]): sorted(row["allowed"]) for row in mask_to_json(a, mask)["states"]}
    # by hand (the file's comment): A/A breaks C3 (0.2 > 0.15), B/B breaks C2 (6 > 5.2), so from
    # the dock both hallways are allowed and each entry leaves by the other one
    assert data == {(0, 0): ["visit0_1A_1", "visit0_1B_1"], (1, 1): ["visit1_0B_1"], (1, 2): ["visit1_0A_1"]}
    assert mask.worst.risk == pytest.approx(0.1) and mask.worst.energy_per_run == [4.0]
    assert mask.worst.finished == pytest.approx(0.9)


def test_refinement_never_removes_a_states_last_action():
    a = build_amdp(example("two_hallways"))
    # everything allowed: the risk adversary takes A/A, the battery adversary B/B, and between
    # them they flag both choices of every state; removing them all would deadlock the model
    mask = refine(a, Mask(np.ones(a.model.nr_choices, dtype=bool), "all"))
    per_state = np.add.reduceat(mask.allowed.astype(int), a.row_groups[:-1])
    assert (per_state >= 1).all()
    assert mask.worst == worst_case(a, mask.allowed)  # what is reported is what is left
    # with the plan it grew from protected, refinement ends at that plan: A/B, by hand
    plan = _plan_by_labels(
        a, lambda v: "visit0_1A_1" if v["r1"] == 0 else ("visit1_0B_1" if v["e1"] == 1 else "visit1_0A_1")
    )
    mask = refine(a, Mask(np.ones(a.model.nr_choices, dtype=bool), "all"), keep=plan)
    assert all(mask.worst.meets(a.domain).values())
    assert mask.worst.risk == pytest.approx(0.1) and mask.worst.energy_per_run == [4.0]


def test_files_carry_prism_types():
    a = build_amdp(example("two_hallways"))  # damage makes failed a variable Storm keeps
    st = run_stage2(a, compare_with_storm=False)
    row = mask_to_json(a, st.mask)["states"][0]["state"]
    assert row["failed"] is False  # PRISM's bool, not 0
    assert all(type(v) is int for k, v in row.items() if k != "failed")


def _choice(amdp, robot: int, src: int, dst: int) -> int:
    """The first choice of ``robot`` moving ``src -> dst`` (in whichever state comes first)."""
    return next(
        c
        for c, a in enumerate(amdp.actions.get(lab) for lab in amdp.choice_labels)
        if a is not None and (a.robot, a.move.src, a.move.dst) == (robot, src, dst)
    )


def test_candidates_of_each_mode_by_hand():
    # the triangle with 2 robots: a "plan" that takes robot 1's 0 -> 1 and robot 2's 0 -> 1 and
    # 1 -> 0, each in one state only
    a = build_amdp(example("two_robots_three_rooms"))
    plan = np.array([_choice(a, 1, 0, 1), _choice(a, 2, 0, 1), _choice(a, 2, 1, 0)])
    assert np.flatnonzero(candidates(a, "support", [plan])).tolist() == sorted(plan)
    assert candidates(a, "certified", [plan]).all()
    # partition: in every state, each robot's moves into the rooms it visits, along routes in use
    part = candidates(a, "partition", [plan])
    acts = [a.actions.get(lab) for lab in a.choice_labels]
    kinds = {None if x is None else (x.robot, x.move.src, x.move.dst) for x, ok in zip(acts, part) if ok}
    assert kinds == {None, (1, 0, 1), (2, 0, 1), (2, 1, 0)}  # not robot 1's 1 -> 0 (room 0 is robot 2's)
    same = [c for c, x in enumerate(acts) if x and (x.robot, x.move.src, x.move.dst) in kinds]
    assert len(same) > 3 and part[same].all()
    with pytest.raises(MaskError, match=r"mode: must be one of support, partition, certified \(got 'nope'\)"):
        candidates(a, "nope", [plan])


def test_restore_gives_back_the_first_removed_choice_by_hand(junction):
    groups = junction.row_groups
    s = next(s for s in range(len(groups) - 1) if groups[s + 1] - groups[s] == 2)  # in room 1: leave by A or D
    allowed = np.ones(junction.model.nr_choices, dtype=bool)
    removed = np.zeros_like(allowed)
    allowed[groups[s] : groups[s + 1]] = False
    removed[groups[s] : groups[s + 1]] = True
    restore_last_actions(junction, allowed, removed)
    assert allowed[groups[s]] and not allowed[groups[s] + 1]  # one back, the first, and only there
    assert removed.sum() == 1 and allowed.sum() == junction.model.nr_choices - 1


def test_a_derived_mask_keeps_its_plan_and_records_its_mode_freedom_and_timings():
    a = build_amdp(example("two_hallways"))
    st = run_stage2(a, compare_with_storm=False)
    plan = plan_choices(st.synthesis.deterministic.probs)
    tight = a.domain.with_constraints(c3=st.synthesis.deterministic.values.risk)  # no slack on C3 at all
    for mode in ("support", "partition", "certified"):
        mask = derive_mask(a, plan, mode, domain=tight)
        assert mask.mode == mode and mask.allowed[plan].all()  # the plan itself is never refined away
        assert mask.worst.risk <= tight.constraints.c3_risk + 1e-9 and all(mask.worst.meets(tight).values())
        assert mask.freedom == freedom(a, mask.allowed)
        assert {"certificate", "freedom"} <= set(mask.timings) and all(0 <= t < 60 for t in mask.timings.values())


@pytest.mark.parametrize("case", ["second removed", "none removed here", "last state"])
def test_restore_gives_back_only_the_state_it_must_by_hand(junction, case):
    groups = junction.row_groups
    n = len(groups) - 1
    two = [s for s in range(n) if groups[s + 1] - groups[s] == 2]  # room 1: leave by A or D
    allowed = np.ones(junction.model.nr_choices, dtype=bool)
    removed = np.zeros_like(allowed)
    if case == "second removed":  # its first choice was never allowed, its second was removed
        s = two[0]
        allowed[groups[s] : groups[s + 1]] = False
        removed[groups[s] + 1] = True
        want = groups[s] + 1
    elif case == "none removed here":  # nothing of its own to give back; the next state keeps one
        s = next(t - 1 for t in two if t > 0)
        allowed[groups[s] : groups[s + 1]] = False
        removed[groups[s + 1]] = True
        allowed[groups[s + 1]] = False
        want = None
    else:  # the model's last state, after a state that keeps its choices
        s = n - 1
        allowed[groups[s] : groups[s + 1]] = False
        removed[groups[s] : groups[s + 1]] = True
        want = groups[s]
    before = allowed.copy()
    restore_last_actions(junction, allowed, removed)
    changed = np.flatnonzero(allowed != before).tolist()
    assert changed == ([] if want is None else [want])
    if want is not None:
        assert not removed[want] and removed.dtype == bool


@pytest.fixture(scope="module")
def two_hallways_roomy():
    """two_hallways with battery for any route (C2 never binds): entering the reactor by A and
    leaving by A risks 0.2 and finishes with probability 0.8; by B and B, 0 and 1."""
    return build_amdp(example("two_hallways").with_(battery=20.0))


def _labels_at(amdp, chosen: np.ndarray) -> set[tuple[str, int]]:
    """``(label, entry hallway)`` of each chosen choice."""
    state = amdp.choice_state
    return {(amdp.choice_labels[c], amdp.valuation(int(state[c]))["e1"]) for c in np.flatnonzero(chosen)}


def test_the_offending_choices_are_the_adversarys_at_states_with_a_choice_by_hand(two_hallways_roomy):
    from assured_marl.synthesis.masks import _offending_choices

    a = two_hallways_roomy
    everything = np.ones(a.model.nr_choices, dtype=bool)
    worst = worst_case(a, everything)
    assert worst.finished == pytest.approx(0.8) and worst.risk == pytest.approx(0.2)
    # C1 at 0.85 fails (Pmin 0.8) and nothing else does: the adversary minimising P(finished)
    # enters by A and leaves by A, and from B leaves by A (0.9 against 1); done states are left out
    d = a.domain.with_constraints(c1=0.85, c3=0.25)
    bad = _offending_choices(a, everything, worst, d)
    assert _labels_at(a, bad) == {("visit0_1A_1", 0), ("visit1_0A_1", 1), ("visit1_0A_1", 2)}
    # C3 at 0.15 fails instead: the adversary maximising risk makes the same choices
    assert _labels_at(a, _offending_choices(a, everything, worst, a.domain.with_constraints(c1=0.8, c3=0.15))) == {
        ("visit0_1A_1", 0),
        ("visit1_0A_1", 1),
        ("visit1_0A_1", 2),
    }
    # nothing fails: nothing offends
    assert not _offending_choices(a, everything, worst, a.domain.with_constraints(c1=0.8, c3=0.25)).any()
    # entering by B is not allowed: state 0 has one choice left, and the adversary's one choice
    # with a choice is to leave by A (the sub-model is Storm's, renumbered: its scheduler maps back)
    by_a = everything & ~np.array([lab == "visit0_1B_1" for lab in a.choice_labels])
    bad = _offending_choices(a, by_a, worst_case(a, by_a), d)
    assert _labels_at(a, bad) == {("visit1_0A_1", 1)}


THREE_HALLWAYS = """
name: three_hallways
rooms:
  - {id: 0, name: dock, x: 0.0, y: 0.0}
  - id: 1
    name: reactor
    x: 10.0
    y: 0.0
    radioactive: true
    exposure:
      - {entry: A, exit: A, time: 30, risk: 0.3}
      - {entry: A, exit: B, time: 20, risk: 0.2}
      - {entry: A, exit: C, time: 10, risk: 0.1}
      - {entry: B, exit: A, time: 40, risk: 0.4}
      - {entry: B, exit: B, time: 10, risk: 0.1}
      - {entry: B, exit: C, time: 10, risk: 0.1}
      - {entry: C, exit: A, time: 25, risk: 0.25}
      - {entry: C, exit: B, time: 5, risk: 0.05}
      - {entry: C, exit: C, time: 1, risk: 0.0}
routes:
  - {from: 0, to: 1, via: A, length: 10.0, energy: 1.0}
  - {from: 0, to: 1, via: B, length: 20.0, energy: 2.0}
  - {from: 0, to: 1, via: C, length: 30.0, energy: 3.0}
robots: {count: 1, start: 0, battery: 20.0}
mission: {visits: 1}
faults: {navigation_per_metre: 0.0, damage_per_risk: 1.0}
constraints: {c1_finished: 0.9, c2_battery: 0.35, c3_risk: 1.0}
"""


def test_the_offending_choices_come_from_the_restricted_model_by_hand():
    """Three ways into a reactor (damage = risk). Over the whole model the adversary minimising
    P(finished) enters by B (then leaves by A: 0.6). With B's way in removed, the dock keeps A
    and C, and the adversary of *that* model enters by A (out by A: 0.7, against 0.75 by C then
    A). Its choices are the offending ones: in by A, and out by A from either side; the whole
    model's scheduler would name the dock's second choice, which is now C."""
    import yaml
    from assured_marl.domain_loader import parse_domain
    from assured_marl.synthesis.masks import _offending_choices

    a = build_amdp(parse_domain(yaml.safe_load(THREE_HALLWAYS), "three_hallways.yaml"))
    no_b = np.array([lab != "visit0_1B_1" for lab in a.choice_labels])
    worst = worst_case(a, no_b)
    assert worst.finished == pytest.approx(0.7) and not worst.meets(a.domain)["C1"]
    assert _labels_at(a, _offending_choices(a, no_b, worst, a.domain)) == {
        ("visit0_1A_1", 0),
        ("visit1_0A_1", 1),
        ("visit1_0A_1", 3),
    }


def test_by_default_the_first_move_may_spend_all_the_slack_by_hand(two_hallways_roomy):
    """The plan enters by B and leaves by B (risk 0); C3 = 0.15 is all slack. By default
    (``spread`` 0) the first move may spend it all: entering by A is allowed, after which only
    leaving by B keeps the risk within C3 (0.1; A and A: 0.2). Entered by B, either way out is
    within C3 (0.1 or 0). Spreading the slack over the mission (``spread`` 1) gives the first
    move no slack, so it keeps to the plan's."""
    a = two_hallways_roomy
    d = a.domain.with_constraints(c1=0.75, c3=0.15)
    plan = plan_choices(run_stage2(a, d, compare_with_storm=False).synthesis.deterministic.probs)
    assert _labels_at(a, np.isin(np.arange(a.model.nr_choices), plan[plan >= 0])) >= {
        ("visit0_1B_1", 0),
        ("visit1_0B_1", 2),
    }
    mask = derive_mask(a, plan, "certified", domain=d)
    assert {x for x in _labels_at(a, mask.allowed) if x[0]} == {
        ("visit0_1A_1", 0),
        ("visit0_1B_1", 0),
        ("visit1_0B_1", 1),
        ("visit1_0A_1", 2),
        ("visit1_0B_1", 2),
    }
    spread = derive_mask(a, plan, "certified", domain=d, spread=1.0)
    assert not spread.allowed[0] and spread.allowed[1]  # in by A (choice 0) is no longer allowed


def test_refinement_keeps_the_plan_even_its_first_choice_by_hand(two_hallways_roomy):
    # C3 at 0.15 fails with everything allowed (in by A, out by A: 0.2). The plan goes in by A
    # (choice 0 of the model) and out by B. Storm's adversary enters by A and leaves by A (and,
    # entered by B, leaves by A: 0.1 against 0): both ways out by A are removed, entering by A is
    # the plan's and stays, and the worst case is then 0.1
    a = two_hallways_roomy
    d = a.domain.with_constraints(c3=0.15)
    labels = a.choice_labels
    plan = np.full(a.model.nr_states, -1)
    plan[0] = 0
    assert labels[0] == "visit0_1A_1"
    for c in range(a.model.nr_choices):
        if labels[c] == "visit1_0B_1":
            plan[a.choice_state[c]] = c
    mask = refine(a, Mask(np.ones(a.model.nr_choices, dtype=bool), "all"), d, keep=plan)
    assert mask.allowed[0] and mask.allowed[1]  # both ways in remain
    assert _labels_at(a, ~mask.allowed) == {("visit1_0A_1", 1), ("visit1_0A_1", 2)}
    assert mask.worst.risk == pytest.approx(0.1) and all(mask.worst.meets(d).values())


def test_a_mask_derived_for_looser_bounds_is_checked_against_those_bounds(two_hallways_roomy):
    """derive_mask's ``domain`` is the one its refinement checks: certified for C3 = 0.25, the
    mask keeps the way in and out by A (risk 0.2), which the file's own C3 = 0.15 would refuse."""
    a = two_hallways_roomy
    st = run_stage2(a, compare_with_storm=False)
    plan = plan_choices(st.synthesis.deterministic.probs)
    loose = a.domain.with_constraints(c1=0.75, c3=0.25)
    mask = derive_mask(a, plan, "certified", domain=loose)
    assert mask.worst.risk == pytest.approx(0.2) and all(mask.worst.meets(loose).values())
    assert not mask.worst.meets(a.domain)["C3"] and mask.rounds == 0


def test_partition_candidates_of_a_plan_with_an_idle_robot_by_hand():
    # two robots, one reactor with hallways A and B; the plan has robot 1 go in by A and out by
    # B, and robot 2 stay put: robot 1 may take exactly those two routes, and robot 2 nothing
    # but the way out of the reactor along the route in use (any robot may always leave it)
    a = build_amdp(example("two_hallways").with_(robots=2))
    labels = a.choice_labels
    plan = np.flatnonzero([lab in ("visit0_1A_1", "visit1_0B_1") for lab in labels])
    part = candidates(a, "partition", [plan])
    moves = {
        (x.robot, x.move.src, x.move.dst, x.move.via) for x, ok in zip(map(a.actions.get, labels), part) if x and ok
    }
    assert moves == {(1, 0, 1, "A"), (1, 1, 0, "B"), (2, 1, 0, "B")}
    assert part[[c for c, lab in enumerate(labels) if lab == ""]].all()  # done states keep their loop


def _runs_by_loop(model, names):
    """worst_run_mdp as it was first written, one entry at a time: the reference it must equal."""
    import stormpy
    from assured_marl.abstraction.model import action_rewards, row_groups, sparse_matrix, with_rewards

    P, groups = sparse_matrix(model), row_groups(model)
    builder = stormpy.datastructures.SparseMatrixBuilder[float](
        rows=P.nnz,
        columns=model.nr_states,
        entries=P.nnz,
        force_dimensions=True,
        has_custom_row_grouping=True,
        row_groups=model.nr_states,
    )
    per_choice = {n: action_rewards(model, n) for n in names}
    rewards = {n: [] for n in names}
    row = 0
    for s in range(model.nr_states):
        builder.new_row_group(row)
        for c in range(groups[s], groups[s + 1]):
            for t in sorted(P.indices[P.indptr[c] : P.indptr[c + 1]]):
                builder.add_next_value(row, int(t), 1.0)
                for n in names:
                    rewards[n].append(float(per_choice[n][c]))
                row += 1
    return with_rewards(builder.build(), model.labeling, rewards)


def test_the_run_model_and_the_restricted_matrix_equal_storms_entry_by_entry(paper_amdp, paper_stage2):
    """worst_case's two shortcuts change nothing Storm is given: the sub-MDP's matrix cut from
    the AMDP's equals Storm's own, and the run model built in one call equals the model built
    entry by entry, with the same rewards and the same Rmax on every run."""
    from assured_marl.abstraction.model import action_rewards, row_groups, sparse_matrix
    from assured_marl.synthesis.verification import restrict, restricted_matrix, worst_run_mdp
    from assured_marl.vocabulary import energy_rewards, total

    amdp, allowed = paper_amdp, paper_stage2.mask.allowed
    amdp.matrix  # noqa: B018 -- read out of Storm, as derive_mask has it
    sub, states, old = restrict(amdp, allowed)
    cut, own = restricted_matrix(amdp, sub, states, old), sparse_matrix(sub)
    assert cut.shape == own.shape and cut.nnz == own.nnz > 0
    assert (cut.indptr == own.indptr).all() and (cut.indices == own.indices).all() and (cut.data == own.data).all()
    names = energy_rewards(amdp.domain.robots)
    fast, slow = worst_run_mdp(sub, names, cut), _runs_by_loop(sub, names)
    a, b = sparse_matrix(fast), sparse_matrix(slow)
    assert (a.indptr == b.indptr).all() and (a.indices == b.indices).all() and (a.data == b.data).all()
    assert (row_groups(fast) == row_groups(slow)).all()
    for n in names:
        assert (action_rewards(fast, n) == action_rewards(slow, n)).all()
        assert amdp.check(total(n, "max"), fast) == amdp.check(total(n, "max"), slow) > 0


def _same_sub_mdp(amdp, allowed):
    """The cut sub-MDP equals Storm's: states, choices, matrix, row groups, every label, every
    reward, and Storm's worst-case values on it."""
    from assured_marl.abstraction.model import action_rewards, row_groups, sparse_matrix
    from assured_marl.synthesis.verification import restrict, storm_submodel
    from assured_marl.vocabulary import FINISHED, RISK, reach, total

    amdp.matrix  # noqa: B018 -- read out of Storm: restrict cuts from it
    cut, states, old = restrict(amdp, allowed)
    ref, ref_states, ref_old = storm_submodel(amdp, allowed)
    assert np.array_equal(states, ref_states) and np.array_equal(old, ref_old)
    a, b = sparse_matrix(cut), sparse_matrix(ref)
    assert a.shape == b.shape and (a.indptr == b.indptr).all() and (a.indices == b.indices).all()
    assert (a.data == b.data).all()
    assert (row_groups(cut) == row_groups(ref)).all()
    assert list(cut.initial_states) == list(ref.initial_states)
    assert set(cut.labeling.get_labels()) == set(ref.labeling.get_labels())
    for label in ref.labeling.get_labels():
        assert list(cut.labeling.get_states(label)) == list(ref.labeling.get_states(label)), label
    assert set(cut.reward_models) == set(ref.reward_models)
    for name in ref.reward_models:
        assert (action_rewards(cut, name) == action_rewards(ref, name)).all(), name
    for prop in (reach(FINISHED, "min"), total(RISK, "max")):
        assert amdp.check(prop, cut) == amdp.check(prop, ref)
    return len(states)


@pytest.mark.parametrize(
    "name", ["drift_corridor", "junction", "two_hallways", "two_robots_three_rooms", "one_robot_two_rooms"]
)
def test_the_cut_sub_mdp_is_storms_on_random_masks(name):
    """restrict cuts the sub-MDP from the AMDP's matrix instead of asking Storm's sub-system
    builder: on random masks (every state keeps a choice) the two are the same model. A
    reachable state left without a choice is refused by Storm, as before."""
    from assured_marl.synthesis.masks import reachable_states

    amdp = build_amdp(example(name))
    groups, rng = amdp.row_groups, np.random.default_rng(7)
    for _ in range(25):
        allowed = rng.random(amdp.model.nr_choices) < rng.uniform(0.05, 1.0)
        allowed[groups[:-1]] |= np.add.reduceat(allowed, groups[:-1]) == 0
        assert _same_sub_mdp(amdp, allowed) >= 1
    allowed[groups[amdp.initial_state] : groups[amdp.initial_state + 1]] = False
    with pytest.raises(RuntimeError, match="at least one action is selected"):
        reachable_states(amdp, allowed)


def test_the_cut_sub_mdp_is_storms_on_the_paper_mask_and_plan(paper_amdp, paper_stage2):
    plan = np.zeros(paper_amdp.model.nr_choices, dtype=bool)
    plan[plan_choices(paper_stage2.synthesis.deterministic.probs)] = True
    plan[paper_amdp.state_mask("done")[paper_amdp.choice_state]] = True
    assert _same_sub_mdp(paper_amdp, plan) > 1
    assert _same_sub_mdp(paper_amdp, paper_stage2.mask.allowed) >= paper_stage2.mask.freedom["states"] > 30_000


def test_the_run_model_refuses_a_matrix_that_is_not_its_models_and_a_state_without_choice():
    import scipy.sparse as sp
    from assured_marl.abstraction.model import sparse_matrix
    from assured_marl.synthesis.verification import restrict, worst_run_mdp

    amdp = build_amdp(example("two_robots_three_rooms"))
    sub, _, _ = restrict(amdp, np.ones(amdp.model.nr_choices, dtype=bool))
    P = sparse_matrix(sub)
    with pytest.raises(ValueError, match=r"matrix: .* is not the model's"):
        worst_run_mdp(sub, ["energy"], P[:-1])
    with pytest.raises(ValueError, match=r"matrix: .* is not the model's"):
        worst_run_mdp(sub, ["energy"], sp.csr_matrix(P.shape))
    assert worst_run_mdp(sub, ["energy"], P).nr_choices == P.nnz
