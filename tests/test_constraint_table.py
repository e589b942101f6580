"""C1 to C3 are decided and written as rows in one place: the constraint table of
:mod:`assured_marl.vocabulary` (``Bound`` records and ``BOUNDS``). A comparison against a bound
spelled anywhere else in the library would decide C1 to C3 without the table's tolerance and
direction, which is how two readings of one bound drift apart."""

from __future__ import annotations

import re

from assured_marl.paths import anchored

LIBRARY = anchored("lib/assured_marl")
TABLE = LIBRARY / "vocabulary.py"

NAME = r"\b(?:c[123]_\w+|energy_budget)\b"
"""The bounds' fields (``c1_finished``...), the columns that record them (``c2_ok``...) and C2's budget."""
OPERAND = r"[\w.\[\]()'\"]*"
COMPARISON = re.compile(
    rf"{NAME}{OPERAND}\s*(?:<=|>=|==|!=|<(?![<=])|>(?![>=]))|(?:<=|>=|==|!=|(?<![-<=])<|(?<![->=])>)\s*{OPERAND}{NAME}"
)
RAW_TEST = re.compile(r"\b(?:vocab\.)?at_(?:most|least)\(")
"""The tolerance tests the table's records call; elsewhere they would decide a bound by hand."""


def offending_lines(text: str) -> list[str]:
    """The lines of ``text`` that compare against a bound by hand (comments ignored)."""
    out = []
    for line in text.splitlines():
        code = line.split("#", 1)[0]
        if COMPARISON.search(code) or RAW_TEST.search(code):
            out.append(line.strip())
    return out


def test_the_pattern_finds_what_it_must_and_nothing_else():
    found = [
        "ok = risk <= c.c3_risk + 1e-9",
        "if d.energy_budget < used:",
        "bad = vocab.at_most(x, c.c3_risk)",
        "if g.c2_ok == False:",
        "short = c.c1_finished > p",
    ]
    assert [offending_lines(s) for s in found] == [[s] for s in found]
    fine = [
        "def _at_least(flag: str, value: int | None, minimum: int) -> None:",
        "_at_least('--episodes', args.episodes, 1)",
        "b_ub = vocab.upper_rows(d, finished=f, risk=r, energy=e)",
        "return {'c1_finished': c.c1_finished}",
        "def energy_budget(self) -> float:",
        "x = (1.0 - self.constraints.c2_battery) * self.battery",
        "ax.axhline(domain.constraints.c1_finished, color='k')",
    ]
    assert [offending_lines(s) for s in fine] == [[] for _ in fine]


def test_no_module_but_the_table_compares_against_a_bound():
    hits = {
        str(path.relative_to(LIBRARY)): lines
        for path in sorted(LIBRARY.rglob("*.py"))
        if path != TABLE and (lines := offending_lines(path.read_text()))
    }
    assert hits == {}
