"""The search cache: a hit gives the very team a search gives, every input is in the key, and an
entry that is broken or does not hold up under Storm is never used."""

from __future__ import annotations

import json
import shutil

import pytest
from assured_marl.domain_loader import load_domain
from assured_marl.paths import DATA, PAPER_DOMAIN
from assured_marl.synthesis import search_cache
from assured_marl.synthesis.composition import compose


@pytest.fixture()
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(search_cache.ENV, str(tmp_path / "cache"))
    return tmp_path / "cache"


def _compose(domain, **kw):
    return compose(domain, columns="generate", through=True, cache=True, workers=1, **kw)


def _same_team(a, b):
    assert a.status == b.status and a.partition == b.partition
    assert a.values == b.values and a.worst == b.worst
    assert json.dumps(a.mask_json(), sort_keys=True) == json.dumps(b.mask_json(), sort_keys=True)
    assert (a.options, a.sets, a.column_generation, a.binding) == (b.options, b.sets, b.column_generation, b.binding)


@pytest.fixture(scope="module")
def searched():
    """The paper's plant on the column-generation path, searched without the cache."""
    d = load_domain(PAPER_DOMAIN)
    return d, compose(d, columns="generate", through=True, workers=1)


@pytest.fixture(scope="module")
def small():
    """A two-robot, three-room example on the same path (a search of a tenth of a second)."""
    d = load_domain(DATA / "examples" / "two_robots_three_rooms.yaml")
    return d, compose(d, columns="generate", through=True, workers=1)


def test_a_hit_is_the_team_the_search_finds(searched, cache_dir):
    d, fresh = searched
    first = _compose(d)
    assert first.cached_search is None and len(list(cache_dir.iterdir())) == 1
    second = _compose(d)
    assert second.cached_search == first_key(d)
    _same_team(fresh, first)
    _same_team(fresh, second)
    assert second.mask_ok and second.report()["search_cache"] == second.cached_search


def first_key(d, **settings):
    return search_cache.key(d, {"makespan_weight": 0.0, "through": True, "freedom": 0.0, **settings})


def test_every_input_is_in_the_key(tmp_path):
    d = load_domain(PAPER_DOMAIN)
    base = first_key(d)
    copy = tmp_path / "elsewhere.yaml"
    shutil.copy(PAPER_DOMAIN, copy)
    assert first_key(load_domain(copy)) == base  # the file's name is not an input
    assert first_key(d.with_constraints(c3=0.19)) != base
    assert first_key(d.with_(navigation_fault_per_metre=0.0002)) != base
    assert first_key(d, freedom=0.05) != base and first_key(d, makespan_weight=0.5) != base


def test_the_key_covers_the_code(monkeypatch, tmp_path):
    package = tmp_path / "lib" / "assured_marl"
    package.mkdir(parents=True)
    (package / "a.py").write_text("x = 1\n")
    monkeypatch.setattr(search_cache, "ROOT", tmp_path)
    search_cache.code_digest.cache_clear()
    try:
        before = search_cache.code_digest()
        (package / "a.py").write_text("x = 2\n")
        search_cache.code_digest.cache_clear()
        assert search_cache.code_digest() != before
    finally:
        monkeypatch.undo()
        search_cache.code_digest.cache_clear()


@pytest.mark.parametrize(
    "spoil",
    [
        lambda e: "not json",
        lambda e: json.dumps({**e, "key": "another"}),
        lambda e: json.dumps({**e, "chosen": [{"quota": "x"}]}),
        lambda e: json.dumps({**e, "chosen": [{**e["chosen"][0], "energy": float("nan")}]}),
    ],
    ids=["garbage", "other key", "bad option", "nan value"],
)
def test_an_entry_that_does_not_read_back_whole_is_a_miss(small, cache_dir, spoil):
    d, fresh = small
    _compose(d)
    (entry,) = cache_dir.iterdir()
    entry.write_text(spoil(json.loads(entry.read_text())))
    again = _compose(d)
    assert again.cached_search is None  # searched again
    _same_team(fresh, again)
    assert json.loads(entry.read_text())["chosen"]  # and the entry written whole again


def test_an_entry_storm_does_not_uphold_is_never_used(searched, cache_dir):
    """A team that is not one the assignment could choose (here a share dropped, leaving rooms
    unserved) or a share whose values Storm does not reproduce is refused; the search runs
    instead."""
    d, fresh = searched
    _compose(d)
    (entry,) = cache_dir.iterdir()
    good = json.loads(entry.read_text())
    assert len(good["chosen"]) == 2
    for bad in (
        {**good, "chosen": good["chosen"][:1]},
        {**good, "chosen": [{**good["chosen"][0], "energy": good["chosen"][0]["energy"] * 0.5}, *good["chosen"][1:]]},
    ):
        entry.write_text(json.dumps(bad))
        again = _compose(d)
        assert again.cached_search is None and again.mask_ok
        _same_team(fresh, again)


@pytest.mark.parametrize(
    "spoil",
    [
        lambda g: {**g, "chosen": [{**o, "energy": o["energy"] * 0.5} for o in g["chosen"]]},
        lambda g: {**g, "chosen": [{**o, "quota": [*o["quota"], [9, 1]]} for o in g["chosen"]]},
        lambda g: {**g, "chosen": [{**o, "quota": [[-1, 1], *o["quota"]]} for o in g["chosen"]]},
        lambda g: {**g, "chosen": [{**o, "quota": [o["quota"][0], *o["quota"]]} for o in g["chosen"]]},
        lambda g: {**g, "chosen": [{**o, "quota": [[0, 1_000_000], *o["quota"][1:]]} for o in g["chosen"]]},
        lambda g: {**g, "chosen": [{**o, "weights": {"bogus": 1.0}} for o in g["chosen"]]},
        lambda g: {**g, "chosen": [{**o, "through": False} for o in g["chosen"]]},
        lambda g: {**g, "chosen": None},
        lambda g: {**g, "binding": "junk"},
        lambda g: {**g, "binding": {**g["binding"], "C1": {"objective_without": 1e9, "binds": False}}},
        lambda g: {**g, "column_generation": {"lp_value": [1, 2]}},
        lambda g: {**g, "options": "7"},
        lambda g: {**g, "sets": 1e400},
    ],
    ids=[
        "values",
        "no such room",
        "negative room",
        "room twice",
        "huge quota",
        "weights",
        "through",
        "null team",
        "binding junk",
        "binding above objective",
        "facts",
        "options text",
        "sets infinite",
    ],
)
def test_an_entry_that_is_not_what_a_search_writes_is_never_used(small, cache_dir, spoil):
    """Whatever an entry holds beyond what a search writes, the search runs instead: values Storm
    does not reproduce, rooms that are not the domain's, repeated or beyond its visits, a share
    too large to price, weights or ``through`` that are not the search's, no team, and facts or
    counts that are not of the search's form."""
    d, fresh = small
    _compose(d)
    (entry,) = cache_dir.iterdir()
    entry.write_text(json.dumps(spoil(json.loads(entry.read_text()))))
    again = _compose(d)
    assert again.cached_search is None
    _same_team(fresh, again)


def test_an_infeasible_answer_is_never_kept(cache_dir):
    """An infeasible search (or one a solver's time limit cut short) is searched again next time."""
    d = load_domain(DATA / "examples" / "two_hallways.yaml")
    assert not _compose(d).feasible
    assert not cache_dir.exists() or not list(cache_dir.iterdir())


def test_the_cache_can_be_turned_off(monkeypatch, tmp_path):
    monkeypatch.setenv(search_cache.ENV, "off")
    monkeypatch.chdir(tmp_path)
    d = load_domain(DATA / "examples" / "two_robots_three_rooms.yaml")
    assert _compose(d).cached_search is None and _compose(d).cached_search is None
    assert search_cache.folder() is None


def test_shipped_entries_are_read_and_exported_whole(small, cache_dir, tmp_path, monkeypatch):
    """Notebook 05 keeps the searches behind its figures beside them; a fresh clone (an empty
    build folder) takes them from there, and an export leaves only the entries it names, never
    a file that is not an entry."""
    d, fresh = small
    first = _compose(d)
    shipped = tmp_path / "figures" / "searches"
    shipped.mkdir(parents=True)
    stale = shipped / ("0" * 64 + ".json")
    stale.write_text(json.dumps({"format": search_cache.FORMAT, "key": "0" * 64, "chosen": []}))
    mine = shipped / ("1" * 64 + ".json")
    mine.write_text(json.dumps({"key": "1" * 64}))  # named like an entry, but not one: the user's
    notes = shipped / "notes.txt"
    notes.write_text("mine")
    assert search_cache.export([first.search_key, None], shipped) == [shipped / f"{first.search_key}.json"]
    assert sorted(p.name for p in shipped.iterdir()) == sorted([f"{first.search_key}.json", "notes.txt", mine.name])
    monkeypatch.setattr(search_cache, "SHIPPED", shipped)
    shutil.rmtree(cache_dir)  # a fresh clone: nothing in build/
    hit = _compose(d)
    assert hit.cached_search == first.search_key
    _same_team(fresh, hit)
    monkeypatch.setenv(search_cache.ENV, "off")
    assert search_cache.export([], shipped) == [] and len(list(shipped.iterdir())) == 3  # off: untouched


def test_column_generation_facts_are_kept_only_in_the_form_a_search_writes():
    """Column generation's ``stalled_at`` is None when its LP never stalled (the small
    example's search) or a round up to ``rounds``; every other fact is a finite number, and the
    counts of rounds are whole."""
    from assured_marl.synthesis.search_cache import _facts

    binding = {"objective": 5.0, **{b: {"objective_without": 5.0, "binds": False} for b in ("C1", "C3")}}
    assert _facts({"rounds": 2, "stalled_at": None, "resumed": 0, "lp_value": 5.0}, binding)
    assert _facts({"rounds": 16, "stalled_at": 16, "resumed": 1, "lp_value": 5.0}, binding)
    for bad in (
        {"rounds": 2, "stalled_at": [3]},
        {"rounds": 2, "stalled_at": 3},  # after the last round
        {"rounds": 2, "stalled_at": 1.5},
        {"rounds": None},
        {"rounds": 2, "lp_value": None},  # only stalled_at may be None
        {"rounds": 2, "resumed": -3},
        {"rounds": 2.5},
    ):
        assert not _facts(bad, binding), bad
