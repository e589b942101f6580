"""The share sub-models handed to Storm as matrices (``abstraction.direct_build``) against Storm's
own build of the same shares' PRISM text: the same states, choices and transitions, and the same
values of the same plans, by hand on a small example and on shares of the shipped plants."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import stormpy
from assured_marl import load_domain
from assured_marl.abstraction.direct_build import build_share_amdp, plan_on, supports
from assured_marl.abstraction.model import build_amdp, parsed_properties, set_bits
from assured_marl.errors import CheckError
from assured_marl.paths import ROOT
from assured_marl.synthesis.assignment import WEIGHTS, Option, _counter_states, options_for, share_pricer
from assured_marl.synthesis.column_generation import _Pricer
from assured_marl.synthesis.composition import _part
from assured_marl.synthesis.sub_domains import sub_domain
from assured_marl.synthesis.verification import verify_plan
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import example

PLANT = load_domain(ROOT / "data" / "nuclear_plant.yaml")
TWELVE = load_domain(ROOT / "data" / "plant_12rooms_4robots.yaml")


def _values(v) -> list[float]:
    return [v.finished, v.risk, v.energy, v.energy_per_run[0]]


def assert_same_as_storms_build(domain, quota) -> None:
    """Both builds of one pass-through share: equal sizes, and for every pricing weight the
    direct model's optimal plan has, carried over, the same values on Storm's build, whose own
    optimum has the same weighted value."""
    sub = sub_domain(domain, quota, through=True)
    direct, storm = build_share_amdp(sub), build_amdp(sub)
    for attr in ("nr_states", "nr_choices", "nr_transitions"):
        assert getattr(direct.model, attr) == getattr(storm.model, attr), attr
    # Storm's own state order and matrix, entry for entry (a branch of probability 0 is none)
    assert direct.row_groups.tolist() == storm.row_groups.tolist()
    assert direct.matrix.nnz == storm.matrix.nnz and (direct.matrix != storm.matrix).nnz == 0
    assert direct.choice_labels == storm.choice_labels
    for name in ("energy", "risk", "fail"):
        assert direct.reward_vector(name) == pytest.approx(storm.reward_vector(name), rel=1e-15, abs=1e-18)
    for w in WEIGHTS:
        mine = verify_plan(direct, _Pricer(direct).plan(w))
        carried = verify_plan(storm, plan_on(direct, _Pricer(direct).plan(w), storm))
        assert _values(carried) == pytest.approx(_values(mine), rel=1e-9, abs=1e-12)
        own = verify_plan(storm, _Pricer(storm).plan(w))
        assert _weighted(own, w) == pytest.approx(_weighted(mine, w), rel=1e-9, abs=1e-12)


def _weighted(v, w: dict) -> float:
    """A plan's priced objective: every plan here ends its runs (each move costs battery)."""
    return v.energy + w.get("fail", 0.0) * (1 - v.finished) + w.get("risk", 0.0) * v.risk


def test_a_reactor_pass_by_hand():
    d = example("reactor_corridor")  # 0 -> 1 -> 0: energy 1 + 1, risk 0.1, damage 0.1
    sub = sub_domain(d, ((0, 1), (1, 1)), through=True)
    assert supports(sub)
    direct = build_share_amdp(sub)
    v = verify_plan(direct, _Pricer(direct).plan(WEIGHTS[0]))
    assert (v.finished, v.energy, v.risk, v.energy_per_run[0]) == pytest.approx((0.9, 2.0, 0.1, 2.0))
    # states: start, in the reactor (entered by A), back at the dock finished, failed in the reactor
    assert direct.model.nr_states == build_amdp(sub).model.nr_states == 4
    assert_same_as_storms_build(d, ((0, 1), (1, 1)))


def test_a_move_that_fails_for_certain_has_no_success_branch():
    sure = example("reactor_corridor").with_(damage_per_risk=10.0)  # leaving the reactor: damage 10 x 0.1 = 1
    sub = sub_domain(sure, ((0, 1), (1, 1)), through=True)
    direct = build_share_amdp(sub)
    assert direct.model.nr_states == build_amdp(sub).model.nr_states == 3  # start, reactor, failed
    v = verify_plan(direct, _Pricer(direct).plan(WEIGHTS[0]))
    assert v.finished == 0.0 and v.energy == pytest.approx(2.0)
    assert_same_as_storms_build(sure, ((0, 1), (1, 1)))


def test_only_pass_through_shares_are_built_directly():
    assert not supports(PLANT)  # the joint model
    assert not supports(sub_domain(PLANT, ((1, 3),), through=False))  # a share kept to its own rooms
    with pytest.raises(ValueError, match="the direct build takes one robot's pass-through share only"):
        build_share_amdp(PLANT)


@pytest.mark.parametrize(
    "quota",
    [((1, 3),), ((4, 3),), ((3, 2), (4, 1)), ((1, 3), (2, 3), (5, 1)), ((0, 3), (4, 2), (5, 3))],
    ids=str,
)
def test_shares_of_the_paper_plant_through_its_reactor(quota):
    assert_same_as_storms_build(PLANT, quota)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(TWELVE.room_ids), st.integers(1, TWELVE.visits), min_size=1, max_size=3))
def test_random_shares_of_the_12_room_plant(share):
    assert_same_as_storms_build(TWELVE, tuple(sorted(share.items())))


def test_a_delivered_share_must_have_the_values_it_was_priced_with():
    quota = ((3, 2), (4, 1))
    priced = options_for(PLANT, quota, through=True)[0]
    part = _part(PLANT, 1, priced)  # rebuilt from its PRISM text, the priced plan carried over
    assert _values(part.values) == pytest.approx([priced.finished, priced.risk, priced.energy, priced.energy_per_run])
    assert part.amdp.program is not None  # masks are derived on Storm's build of the text
    wrong = Option(
        quota, priced.finished, priced.risk, priced.energy * 0.9, priced.energy_per_run, priced.weights, True
    )
    with pytest.raises(RuntimeError, match=r"robot 1's share \{3: 2, 4: 1\}: priced and PRISM-built values differ"):
        _part(PLANT, 1, wrong)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 300).flatmap(lambda n: st.tuples(st.just(n), st.sets(st.integers(0, n - 1)))))
def test_set_bits_reads_a_bitvector_as_iterating_it_does(case):
    n, bits = case
    bv = stormpy.datastructures.BitVector(n, sorted(bits))
    assert set_bits(bv).tolist() == list(bv) == sorted(bits)


def test_a_parsed_property_is_reused_and_a_bad_one_is_refused_each_time():
    formula = 'R{"energy"}min=? [F "done"]'
    assert parsed_properties(formula) is parsed_properties(formula)
    sub = build_share_amdp(sub_domain(TWELVE, ((1, 2), (2, 1)), through=True))
    # the cheapest run is 0 -> 1 -> 2 -> 1, three hops of 1.552, each made only if no fault
    # (p = 0.001242 a hop) ended the run before it
    hop, p = 1.552, 0.001242
    by_hand = hop * (1 + (1 - p) + (1 - p) ** 2)
    assert sub.check(formula) == pytest.approx(by_hand, rel=1e-9)
    assert sub.check(formula) == pytest.approx(by_hand, rel=1e-9)  # the cached parse, checked again
    for _ in range(2):
        with pytest.raises(CheckError, match="unknown label 'nowhere'"):
            sub.check('P=? [F "nowhere"]')


def test_the_pool_prices_shares_largest_first_and_answers_in_their_order():
    quotas = [((1, 1),), ((1, 3), (2, 3), (3, 2)), ((2, 1), (3, 1)), ((0, 2), (1, 3))]
    serial = [options_for(TWELVE, q, True) for q in quotas]
    with share_pricer(TWELVE, True, workers=2) as price:
        assert [[(o.quota, o.energy, o.risk) for o in opts] for opts in price(quotas)] == [
            [(o.quota, o.energy, o.risk) for o in opts] for opts in serial
        ]
    assert sorted(quotas, key=lambda q: -_counter_states(q))[0] == ((1, 3), (2, 3), (3, 2))  # 4 x 4 x 3 counters


def test_weights_that_price_every_choice_alike_ask_storm_once(monkeypatch):
    # a share away from the reactor (room 6) carries no risk: the first two weights differ only there
    sub = build_share_amdp(sub_domain(TWELVE, ((1, 2), (2, 1)), through=True))
    assert not sub.reward_vector("risk").any()
    calls = []
    plan = _Pricer.plan
    monkeypatch.setattr(_Pricer, "plan", lambda self, w, banned=None: calls.append(w) or plan(self, w, banned))
    opts = options_for(TWELVE, ((1, 2), (2, 1)), True)
    assert len(calls) == len(WEIGHTS) - 1 and WEIGHTS[1] not in calls
    # and the options are those of asking for every weight: each distinct plan once
    each = {_Pricer(sub).plan(w).tobytes() for w in WEIGHTS}
    assert len(opts) == len(each)


def _slow_or_failing(domain, quota, through):
    """Stands in for ``options_for`` in the pool's workers: the 3-room share fails at once, the
    others take a second each and leave a file behind."""
    if len(quota) == 3:
        raise RuntimeError("this share fails")
    time.sleep(1.0)
    (Path(domain) / f"{len(list(Path(domain).iterdir()))}-{quota}").touch()
    return []


def test_a_failing_share_ends_the_batch_before_the_shares_queued_behind_it(tmp_path, monkeypatch):
    import assured_marl.synthesis.assignment as assignment

    monkeypatch.setattr(assignment, "options_for", _slow_or_failing)  # the workers are forked: they see it
    # the failing share is the largest, so it goes first; the small one listed before it goes last
    quotas = [((1, 1),), ((1, 3), (2, 3), (3, 3))] + [((1, 2), (k, 2)) for k in range(2, 8)]
    with pytest.raises(RuntimeError, match="this share fails"):
        with share_pricer(str(tmp_path), True, workers=2) as price:
            price(quotas)
    assert len(list(tmp_path.iterdir())) < 7  # not every other share was priced first
