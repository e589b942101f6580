"""The domain file: the paper's facts, and one exact one-line message per kind of bad input."""

from __future__ import annotations

import math
from fractions import Fraction

import pytest
from assured_marl.domain import DomainError, exact
from assured_marl.domain_loader import load_domain
from assured_marl.paths import PAPER_DOMAIN

from .conftest import domain_from

pytestmark = pytest.mark.guard  # in-process: `make mutants` runs these


def test_room_3_has_exactly_the_papers_six_moves(paper_domain):
    stems = sorted(m.stem for m in paper_domain.moves_from(3))
    assert stems == ["3_0", "3_1A", "3_1W", "3_4A", "3_4B", "3_5"]


def test_known_energy_costs(paper_domain):
    cost = {(m.src, m.dst): m.energy for m in paper_domain.moves if m.src == 0}
    assert cost[(0, 1)] == 3.0 and cost[(0, 2)] == 1.5 and cost[(0, 3)] == 2.0


def test_table_1_risks(paper_domain):
    table = {(e.entry, e.exit): (e.time, e.risk) for e in paper_domain.exposures}
    assert table[("A", "A")] == (30, 0.03)
    assert table[("A", "D")] == (34, 0.04)
    assert table[("D", "D")] == (46, 0.07)
    assert table[("D", "A")] == (34, 0.04)
    # Our hallway-B rows lie on the line that fits Table 1 exactly: risk = (time - 18) / 400.
    for t, r in table.values():
        assert r == pytest.approx((t - 18) / 400)


def test_room_4_is_the_only_radioactive_room(paper_domain):
    assert paper_domain.radioactive == (4,)
    assert paper_domain.robots == 2 and paper_domain.visits == 3


def _err(raw, match):
    with pytest.raises(DomainError) as ei:
        domain_from(raw)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg == match, msg


def test_unknown_room_id(paper_raw):
    paper_raw["routes"][2]["to"] = 9
    _err(paper_raw, "t.yaml: routes[2].to: unknown room id (got 9)")


def test_duplicate_room_id(paper_raw):
    paper_raw["rooms"][1]["id"] = 0
    _err(paper_raw, "t.yaml: rooms[1].id: duplicate room id (got 0)")


@pytest.mark.parametrize(
    "bad,word", [(-1.0, "must be > 0"), (0, "must be > 0"), (math.nan, "must be finite"), (math.inf, "must be finite")]
)
def test_bad_costs(paper_raw, bad, word):
    paper_raw["routes"][0]["energy"] = bad
    _err(paper_raw, f"t.yaml: routes[0].energy: {word} (got {bad!r})")


@pytest.mark.parametrize("bad", [1.5, -0.1])
def test_probability_outside_unit_interval(paper_raw, bad):
    paper_raw["rooms"][4]["exposure"][0]["risk"] = bad
    _err(paper_raw, f"t.yaml: rooms[4].exposure[0].risk: must be a probability in [0, 1] (got {bad!r})")


def test_bound_outside_unit_interval(paper_raw):
    paper_raw["constraints"]["c1_finished"] = 1.2
    _err(paper_raw, "t.yaml: constraints.c1_finished: must be a probability in [0, 1] (got 1.2)")


def test_unreachable_room(paper_raw):
    paper_raw["rooms"].append({"id": 6, "name": "annex", "x": 1.0, "y": 1.0})
    _err(paper_raw, "t.yaml: rooms[6].id: room cannot be reached from start room 0 (got 6)")


def test_zero_robots(paper_raw):
    paper_raw["robots"]["count"] = 0
    _err(paper_raw, "t.yaml: robots.count: must be >= 1 (got 0)")


@pytest.mark.parametrize("bad,word", [(0, "must be > 0"), (-3.0, "must be > 0")])
def test_battery_not_positive(paper_raw, bad, word):
    paper_raw["robots"]["battery"] = bad
    _err(paper_raw, f"t.yaml: robots.battery: {word} (got {bad!r})")


def test_visits_below_one(paper_raw):
    paper_raw["mission"]["visits"] = 0
    _err(paper_raw, "t.yaml: mission.visits: must be >= 1 (got 0)")


def test_missing_field(paper_raw):
    del paper_raw["routes"][3]["length"]
    _err(paper_raw, "t.yaml: routes[3].length: missing field (got None)")


def test_missing_section(paper_raw):
    del paper_raw["mission"]
    _err(paper_raw, "t.yaml: mission: missing field (got None)")


def test_room_name_that_would_break_prism(paper_raw):
    paper_raw["rooms"][2]["name"] = "x; endmodule"
    _err(
        paper_raw,
        "t.yaml: rooms[2].name: must be an identifier (a letter, then letters, digits or underscores) (got 'x; endmodule')",
    )


def test_hallway_name_that_would_break_prism(paper_raw):
    paper_raw["routes"][0]["via"] = "C] true -> (r1'=9); //"
    _err(
        paper_raw,
        't.yaml: routes[0].via: must be an identifier (a letter, then letters or digits) (got "C] true -> (r1\'=9); //")',
    )


def test_missing_exposure_pair(paper_raw):
    paper_raw["rooms"][4]["exposure"] = paper_raw["rooms"][4]["exposure"][:4]
    with pytest.raises(DomainError, match=r"^t.yaml: rooms\[4\].exposure: missing entry/exit pair A->B"):
        domain_from(paper_raw)


def test_file_errors_name_the_file(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("rooms: [\n")
    with pytest.raises(DomainError, match=r"broken.yaml: line \d+: not valid YAML$"):
        load_domain(p)
    with pytest.raises(DomainError, match=r"nothere.yaml: cannot read file"):
        load_domain(tmp_path / "nothere.yaml")


def test_safe_load_refuses_python_tags(tmp_path):
    p = tmp_path / "evil.yaml"
    p.write_text("name: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(DomainError, match="not valid YAML"):
        load_domain(p)


def test_overridden_bounds_are_validated(paper_domain):
    with pytest.raises(DomainError, match=r"constraints.c3_risk: must be a probability in \[0, 1\] \(got -0.1\)"):
        paper_domain.with_constraints(c3=-0.1)
    assert paper_domain.with_constraints(c1=0.9).constraints.c1_finished == 0.9


@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda r: r.update(batery=5), "t.yaml: batery: unknown key"),
        (lambda r: r["simulator"].update(speeed=1.0), "t.yaml: simulator.speeed: unknown key"),
        (lambda r: r.update(simulator=[1, 2]), "t.yaml: simulator: expected a mapping (got [1, 2])"),
        (
            lambda r: r["rooms"][0].update(radioactive="no"),
            "t.yaml: rooms[0].radioactive: must be true or false (got 'no')",
        ),
        (lambda r: r["routes"][1].update(lenght=3), "t.yaml: routes[1].lenght: unknown key"),
        (lambda r: r["rooms"][4]["exposure"][0].update(tme=3), "t.yaml: rooms[4].exposure[0].tme: unknown key"),
        (lambda r: r["constraints"].update(c4=0.1), "t.yaml: constraints.c4: unknown key"),
    ],
)
def test_unknown_keys_and_string_booleans_are_errors(paper_raw, edit, message):
    from assured_marl.domain import DomainError

    from .conftest import domain_from

    edit(paper_raw)
    with pytest.raises(DomainError) as ei:
        domain_from(paper_raw)
    assert str(ei.value).startswith(message)


def _paper_with(tmp_path, old: str, new: str):
    text = PAPER_DOMAIN.read_text()
    assert old in text
    p = tmp_path / "d.yaml"
    p.write_text(text.replace(old, new))
    line = text[: text.index(old)].count("\n") + 1
    return p, line


@pytest.mark.parametrize("zero", ["0e5", "0E5", "0.0e-3"])
def test_a_zero_in_scientific_notation_is_zero(tmp_path, zero):
    p, _ = _paper_with(tmp_path, "navigation_per_metre: 0.00005", f"navigation_per_metre: {zero}")
    assert load_domain(p).navigation_fault_per_metre == 0.0


def test_underscores_in_numbers_are_read_as_yaml_does(tmp_path):
    p, _ = _paper_with(tmp_path, "  battery: 60.0", "  battery: 6_0.0")
    assert load_domain(p).battery == 60.0


@pytest.mark.parametrize("tiny", ["1e-400", "1E-400", "0." + "0" * 400 + "1"])
def test_a_number_that_rounds_to_zero_is_refused_in_one_line(tmp_path, tiny):
    p, line = _paper_with(tmp_path, "navigation_per_metre: 0.00005", f"navigation_per_metre: {tiny}")
    with pytest.raises(DomainError) as err:
        load_domain(p)
    assert str(err.value) == f"{p}: line {line}: number rounds to 0 (got {tiny[:100]!r})"


def test_a_room_outside_a_quota_needs_no_visits(paper_domain):
    share = paper_domain.with_(quota=((1, 2), (3, 3)))
    assert [share.visits_of(k) for k in paper_domain.room_ids] == [0, 2, 0, 3, 0, 0]
    assert share.total_visits == 5 and paper_domain.visits_of(4) == 3


@pytest.mark.parametrize(
    "section,key,value,message",
    [
        ("robots", "battery", "full", "t.yaml: robots.battery: expected a number (got 'full')"),
        ("constraints", "c3_risk", "low", "t.yaml: constraints.c3_risk: expected a number (got 'low')"),
        (
            "faults",
            "navigation_per_metre",
            3e-16,
            "t.yaml: faults.navigation_per_metre: is positive but below 1e-15, which the model cannot write exactly (got 3e-16)",
        ),
        (
            "faults",
            "damage_per_risk",
            4e-16,
            "t.yaml: faults.damage_per_risk: is positive but below 1e-15, which the model cannot write exactly (got 4e-16)",
        ),
        ("robots", "battery", True, "t.yaml: robots.battery: expected a number (got True)"),
        ("faults", "damage_per_risk", -0.5, "t.yaml: faults.damage_per_risk: must be >= 0 (got -0.5)"),
        ("robots", "count", 2.0, "t.yaml: robots.count: expected an integer (got 2.0)"),
        ("robots", "count", False, "t.yaml: robots.count: expected an integer (got False)"),
        (
            "constraints",
            "c1_finished",
            1.5,
            "t.yaml: constraints.c1_finished: must be a probability in [0, 1] (got 1.5)",
        ),
    ],
)
def test_bad_values_are_refused_with_the_exact_message(paper_raw, section, key, value, message):
    paper_raw[section][key] = value
    with pytest.raises(DomainError) as err:
        domain_from(paper_raw)
    assert str(err.value) == message


def test_probabilities_of_exactly_0_and_1_are_accepted(paper_raw):
    paper_raw["constraints"].update(c1_finished=1.0, c3_risk=0.0)
    d = domain_from(paper_raw)
    assert (d.constraints.c1_finished, d.constraints.c3_risk) == (1.0, 0.0)


def test_fault_probabilities_are_exact_by_hand(paper_domain):
    # 0.00005 per metre: the 8 m hallway F fails with probability 8 / 20000 = 1/2500, exactly
    move = next(m for m in paper_domain.moves if m.stem == "0_3")
    assert paper_domain.fault_probability(move) == Fraction(1, 2500)
    assert exact(0.1) == Fraction(1, 10) and exact(1 / 3) == Fraction(1, 3) and exact(2.5) == Fraction(5, 2)
    # every decimal of up to 15 places stays what was written
    assert exact(3e-10) == Fraction(3, 10**10) and exact(0.123456789012345) == Fraction(123456789012345, 10**15)


def test_an_integer_field_takes_values_up_to_the_limit_and_names_a_huge_one_by_its_length():
    from assured_marl.domain_loader import MAX_INTEGER, _integer

    assert MAX_INTEGER == 1_000_000
    assert _integer("d.yaml", "mission.visits", MAX_INTEGER, 1) == MAX_INTEGER
    with pytest.raises(DomainError) as err:
        _integer("d.yaml", "mission.visits", MAX_INTEGER + 1, 1)
    assert str(err.value) == "d.yaml: mission.visits: must be <= 1,000,000 (got 1000001)"
    with pytest.raises(DomainError) as err:
        _integer("d.yaml", "robots.count", 10**30 - 1, 1)  # 30 digits: still shown (quoted short)
    assert str(err.value) == f"d.yaml: robots.count: must be <= 1,000,000 (got {10**30 - 1})"
    with pytest.raises(DomainError) as err:
        _integer("d.yaml", "robots.count", 10**30, 1)  # a 31-digit number is named by its length
    assert str(err.value) == "d.yaml: robots.count: must be <= 1,000,000 (got 'a 31-digit number')"


@pytest.mark.parametrize(
    "text, shown", [(".nan", "nan"), (".NaN", "nan"), (".inf", "inf"), ("+.inf", "inf"), ("-.Inf", "-inf")]
)
def test_yaml_infinities_and_nan_are_read_as_numbers_and_refused_by_the_field(tmp_path, text, shown):
    f = tmp_path / "d.yaml"
    f.write_text(PAPER_DOMAIN.read_text().replace("c3_risk: 0.20", f"c3_risk: {text}"))
    with pytest.raises(DomainError) as err:
        load_domain(f)
    assert str(err.value) == f"{f}: constraints.c3_risk: must be finite (got {shown})"
