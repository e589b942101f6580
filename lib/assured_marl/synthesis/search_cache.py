"""A content-addressed cache of the compositional path's search, under ``build/stage2-cache/``.

Column generation prices thousands of shares to pick a team (minutes on the 24- and 48-room
plants); what it finds is small: the chosen shares with their priced values, and the search's
facts (the LP bound, which bounds bind, how many shares were priced). An entry holds exactly
that, under a key that covers everything the search reads:

* the domain itself (every field but the file name it came from), and ``compose``'s settings;
* the SHA-256 of every source file of the package (any change of the code is another key);
* the versions of Storm (stormpy), HiGHS (highspy, scipy) and NumPy.

So a stale entry cannot be found: a different input is a different key. Nothing an entry holds
is trusted as a guarantee. On a hit, ``compose`` builds each chosen share's sub-model again,
Storm plans it again and its values must equal the entry's, and each robot's mask is derived and
checked by Storm as after a search. An entry that does not read back whole, or whose values Storm
does not reproduce, is ignored and the search runs again.

``ASSURED_MARL_STAGE2_CACHE`` names another folder, or ``off`` to turn the cache off; the test
suite gives each run its own folder.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import re
from importlib import metadata
from pathlib import Path

from assured_marl import vocabulary as vocab
from assured_marl.atomic import write_json
from assured_marl.domain import Domain
from assured_marl.paths import BUILD, FIGURES, ROOT
from assured_marl.synthesis.assignment import Option

ENV = "ASSURED_MARL_STAGE2_CACHE"
FORMAT = 1
SHIPPED: Path = FIGURES / "searches"
"""Entries committed with the figures drawn from them (notebook 05 writes them there when
``make figures`` runs it): read after the build folder's, never written by a search."""


def folder() -> Path | None:
    """Where entries live: ``build/stage2-cache/``, or :data:`ENV`'s folder; None when it is ``off``."""
    where = os.environ.get(ENV, "")
    if where.lower() == "off":
        return None
    return Path(where) if where else BUILD / "stage2-cache"


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 over every ``.py`` file of the package, path and bytes, in sorted order."""
    package = ROOT / "lib" / "assured_marl"
    h = hashlib.sha256()
    for p in sorted(package.rglob("*.py")):
        h.update(str(p.relative_to(package)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def _versions() -> dict[str, str]:
    out = {}
    for name in ("stormpy", "highspy", "scipy", "numpy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def key(domain: Domain, settings: dict) -> str:
    """The entry's name: SHA-256 of the domain (without its file name), ``settings``, the code
    and the solvers' versions."""
    text = json.dumps(
        {
            "format": FORMAT,
            "domain": repr(dataclasses.replace(domain, source="")),
            "settings": settings,
            "code": code_digest(),
            "versions": _versions(),
        },
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()


def load(name: str) -> dict | None:
    """The entry ``name`` from the build folder or, failing that, :data:`SHIPPED`, if one reads
    back whole; None otherwise (and always when the cache is off)."""
    where = folder()
    if where is None:
        return None
    for place in (where, SHIPPED):
        entry = _read(place / f"{name}.json", name)
        if entry is not None:
            return entry
    return None


def export(names, into: str | Path) -> list[Path]:
    """Make ``into`` hold exactly the entries ``names`` (notebook 05: the searches behind its
    figures, beside them): each copied, atomically, from wherever :func:`load` finds it, and any
    other entry file there (a search of older code or inputs) removed. Files that are not entries
    are left alone; with the cache off, nothing is done."""
    into = Path(into)
    where = folder()
    if where is None:
        return []  # the cache is off: nothing was kept, and nothing there is touched
    names = [n for n in dict.fromkeys(names) if n]
    kept = []
    for name in names:
        target = into / f"{name}.json"
        for place in (where, SHIPPED):
            source = place / f"{name}.json"
            if _read(source, name) is not None:
                if source.resolve() != target.resolve():
                    write_json(target, json.loads(source.read_text(encoding="utf-8")))
                kept.append(target)
                break
    if into.is_dir():
        for p in into.iterdir():
            if re.fullmatch(r"[0-9a-f]{64}\.json", p.name) and p not in kept and _is_entry(p):
                p.unlink()
    return kept


def _is_entry(path: Path) -> bool:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return data.get("key") == path.stem and data.get("format") == FORMAT and "chosen" in data
    except (OSError, ValueError, AttributeError, RecursionError):
        return False


def _read(path: Path, name: str) -> dict | None:
    """The entry at ``path`` if it is one :func:`store` could have written for key ``name``:
    a non-empty team of well-formed shares, counts that are whole numbers and the search's facts
    of the right form; None otherwise. What the entry claims is checked against Storm by
    ``compose`` (see :func:`assured_marl.synthesis.composition._upheld`)."""
    try:
        if path.stat().st_size > MAX_BYTES:
            return None
        entry = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(entry, dict) or entry.get("key") != name or entry.get("format") != FORMAT:
            return None
        chosen = entry["chosen"]
        if not isinstance(chosen, list) or not chosen or len(chosen) > 10_000:
            return None
        entry["chosen"] = [_option(o) for o in chosen]
        if not all(_whole(entry[k]) for k in ("options", "sets")):
            return None
        if not _facts(entry["column_generation"], entry["binding"]):
            return None
    except (OSError, ValueError, KeyError, TypeError, AttributeError, RecursionError, OverflowError):
        return None
    return entry


MAX_BYTES = 10_000_000
"""An entry is a few kilobytes; a larger file is not read."""


def _whole(v) -> bool:
    return type(v) is int and v >= 0


def _facts(column_generation, binding) -> bool:
    """The search's facts in the form :func:`store` keeps: ``column_generation`` None or a dict
    of whole numbers and finite floats (``stalled_at`` a round up to ``rounds``, or None: the LP
    never stalled), ``binding`` the objective and, for C1 and C3, the objective without it (at
    most the objective) and whether it binds."""
    finite = lambda v: type(v) in (int, float) and math.isfinite(v)  # noqa: E731
    if column_generation is not None:
        if not isinstance(column_generation, dict):
            return False
        facts = {k: v for k, v in column_generation.items() if k != "stalled_at"}
        if not all(isinstance(k, str) and finite(v) for k, v in facts.items()):
            return False
        if not all(_whole(facts.get(k, 0)) for k in ("rounds", "resumed", "polish_rounds", "repair_rounds")):
            return False
        paused = column_generation.get("stalled_at")
        if paused is not None and not (_whole(paused) and paused <= facts.get("rounds", 0)):
            return False
    if not isinstance(binding, dict) or not finite(binding.get("objective")):
        return False
    for b in ("C1", "C3"):
        row = binding.get(b)
        if not isinstance(row, dict) or not finite(row.get("objective_without")) or type(row.get("binds")) is not bool:
            return False
        if row["objective_without"] > binding["objective"] * (1 + 1e-9) + 1e-9:
            return False
    return True


def store(name: str, *, chosen: list[Option] | None, options: int, sets: int, column_generation, binding) -> None:
    """Write entry ``name`` atomically. Only a team is kept, with every binding check answered:
    an infeasible answer, or one a solver's time limit cut short, is searched for again next time.
    Nothing is written when the cache is off."""
    where = folder()
    complete = isinstance(binding, dict) and all(
        isinstance(binding.get(b), dict) and binding[b].get("objective_without") is not None for b in ("C1", "C3")
    )
    if where is None or not chosen or not complete:
        return
    entry = {
        "format": FORMAT,
        "key": name,
        "chosen": None if chosen is None else [_option_json(o) for o in chosen],
        "options": options,
        "sets": sets,
        "column_generation": column_generation,
        "binding": binding,
    }
    try:
        write_json(where / f"{name}.json", entry)
    except OSError:
        pass  # a cache that cannot be written only costs the next run its search


def _option_json(o: Option) -> dict:
    return {
        "quota": [list(kq) for kq in o.quota],
        "finished": o.finished,
        "risk": o.risk,
        "energy": o.energy,
        "energy_per_run": o.energy_per_run,
        "weights": o.weights,
        "through": o.through,
    }


WEIGHT_NAMES = frozenset({vocab.ENERGY, vocab.FAIL, vocab.RISK})


def _option(raw: dict) -> Option:
    """A share as :func:`_option_json` wrote it: whole-number (room, visits) pairs, each room
    once, in order; finite values and weights over the pricing's reward names."""
    pairs = raw["quota"]
    if not isinstance(pairs, list) or not all(
        isinstance(kq, list) and len(kq) == 2 and all(_whole(x) for x in kq) for kq in pairs
    ):
        raise ValueError("quota")
    quota = tuple((k, q) for k, q in pairs)
    if [k for k, _ in quota] != sorted({k for k, _ in quota}):
        raise ValueError("quota: rooms repeated or out of order")
    values = [raw[f] for f in ("finished", "risk", "energy", "energy_per_run")]
    weights = raw["weights"]
    if not isinstance(weights, dict) or not weights or not set(weights) <= WEIGHT_NAMES:
        raise ValueError("weights")
    numbers = [*values, *weights.values()]
    if not all(type(v) in (int, float) and math.isfinite(v) and v >= 0 for v in numbers):
        raise ValueError("values")
    if type(raw["through"]) is not bool:
        raise ValueError("through")
    return Option(quota, *map(float, values), weights={k: float(v) for k, v in weights.items()}, through=raw["through"])
