"""Whole-mask checks: a mask file is checked against the domain it is used with before Storm
computes its worst case, so that ``verify`` never says yes to a mask it did not check whole.

Storm's worst case is computed on the model of the domain given on the command line, so a mask
that passes here and then inside Storm guarantees C1 to C3 for *that* domain, whatever the file
says of itself. What these checks add is that the file means one thing only, and the same thing
to the verifier and to the simulator (:class:`~assured_marl.learning.mask_table.MaskTable`):

* **Identity.** ``domain`` must name this domain. ``domain_sha256`` (written by ``synthesise``:
  :func:`model_fingerprint`, a hash of everything that shapes the model, the bounds C1 to C3 and
  the simulator's parameters left out, so that a mask can be re-checked against other bounds)
  must match when present. A hand-written mask may leave it out: soundness does not rest on it.
* **Every row, whole.** A row is ``{"state": {variable: int or bool}, "allowed": [label]}``,
  nothing else; ``allowed`` is a non-empty list of distinct action labels of this domain; no
  state is listed twice (the reader would keep one row and the simulator another); a state names
  exactly the model's variables (``failed`` may be left out, as Storm drops it where no move can
  fail, and the simulator then reads it as false).
* **A compositional mask** names every robot exactly once; its quotas add up to every room's
  visits, so that the robots together serve the whole mission; a robot with a quota has a
  non-empty mask, and a robot without one has none. :func:`check_complete` then checks, on each
  robot's sub-model, that every state the robot can reach inside its mask (and not done) is
  listed: the simulator holds a robot still in a state its mask does not list, which Storm's
  worst case over the sub-model would not see.

A joint mask may leave states out: both the verifier and the simulator read an unlisted state
as unrestricted, so Storm's worst case covers it.

This module imports no Storm at import time, so the simulator can use it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

from assured_marl import vocabulary as vocab
from assured_marl.errors import MaskFileError

if TYPE_CHECKING:
    from assured_marl.abstraction.model import AMDP
    from assured_marl.domain import Domain

MASK_KEYS = frozenset({"domain", "domain_sha256", "mode", "states", "guarantee"})
COMPOSITION_KEYS = frozenset({"domain", "domain_sha256", "mode", "robots", "guarantee"})
ROBOT_KEYS = frozenset({"robot", "rooms", "quota", "pass_through", "states"})
ROW_KEYS = frozenset({"state", "allowed"})
COMPOSITION = "composition"
MAX_STATE_VALUE = 2**31 - 1
"""Largest value a state variable can take (Storm's integers): a larger one names no state."""

_NOT_MODEL = ("constraints", "simulator", "source")
"""Domain fields that do not shape the model: left out of :func:`model_fingerprint`."""


def model_fingerprint(domain: Domain) -> str:
    """``sha256:<hex>`` of the fields that shape the domain's model (its name, rooms, routes,
    exposures, robots, start, battery, visits and fault rates), not its bounds or simulator."""
    fields = {k: v for k, v in asdict(domain).items() if k not in _NOT_MODEL}
    text = json.dumps(fields, sort_keys=True, default=str)
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()


def _shown(value: Any) -> str:
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 100 else text[:97] + "..."


def _fail(source: str, where: str, message: str, value: Any = ...) -> None:
    got = "" if value is ... else f" (got {_shown(value)})"
    raise MaskFileError(f"{source}: {where}: {message}{got}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def check_mask(data: Any, domain: Domain, source: str = "<mask>") -> None:
    """Check a parsed mask file whole against ``domain`` (see the module docstring).

    Raises:
        MaskFileError: One line naming the file, the field and the value.
    """
    if not isinstance(data, dict):
        _fail(source, "mask", "expected a JSON object", type(data).__name__)
    name = data.get("domain")
    if name != domain.name:
        what = "missing: a mask must name its domain" if "domain" not in data else "mask is for another domain"
        raise MaskFileError(
            f"{source}: domain: {what} (got {_shown(name) if 'domain' in data else 'nothing'}, "
            f"the domain is {domain.name!r})"
        )
    if "domain_sha256" in data and data["domain_sha256"] != model_fingerprint(domain):
        _fail(
            source,
            "domain_sha256",
            f"mask is for another version of domain {domain.name!r} (its rooms, routes, robots or rates differ)",
            data["domain_sha256"],
        )
    mode = data.get("mode", "given")
    if not isinstance(mode, str):
        _fail(source, "mode", "expected a string", mode)
    if mode == COMPOSITION:
        _check_keys(data, COMPOSITION_KEYS, source, "")
        _check_composition(data, domain, source)
    else:
        _check_keys(data, MASK_KEYS, source, "")
        if domain.quota is None and "robots" in data:
            _fail(source, "robots", "a joint mask has no per-robot masks (a compositional one has mode 'composition')")
        _check_rows(
            data.get("states"),
            _labels(domain, range(1, domain.robots + 1)),
            _variables(domain.robots, domain),
            source,
            "states",
        )


def _check_keys(mapping: dict, allowed: frozenset, source: str, where: str) -> None:
    extra = sorted(str(k) for k in set(mapping) - allowed)
    if extra:
        _fail(source, f"{where}{extra[0]}", f"unknown field (use {', '.join(sorted(allowed))})")


def _labels(domain: Domain, robots) -> frozenset[str]:
    return frozenset({vocab.action_label(m.stem, i) for m in domain.moves for i in robots} | {vocab.STUCK})


def _variables(robots: int, domain: Domain) -> tuple[frozenset[str], frozenset[str]]:
    """(variables a joint state must name, variables it may name)."""
    names = vocab.state_variables(robots, domain.room_ids, bool(domain.radioactive))
    return frozenset(names) - {vocab.FAILED}, frozenset(names)


def _robot_variables(domain: Domain, rooms) -> tuple[frozenset[str], frozenset[str]]:
    """(variables a robot's sub-model state must name, variables it may name): its room and the
    counters of its own rooms; ``failed`` and its entry hallway where its sub-model has them
    (the model's own check, in :func:`~assured_marl.synthesis.masks.mask_from_json`, decides)."""
    required = frozenset({vocab.robot_var(1), *(vocab.visits_var(k) for k in rooms)})
    # a robot that may pass through other rooms (maps over 6 rooms) counts its own entries of its
    # corridor's rooms too, so any room's counter may appear; the sub-model itself decides which
    corridor = {vocab.visits_var(k) for k in domain.room_ids}
    return required, required | corridor | {vocab.FAILED, vocab.entry_var(1)}


def _check_rows(rows: Any, labels: frozenset[str], variables, source: str, where: str) -> int:
    """Every row of a mask's ``states`` list; returns how many there are."""
    required, allowed_vars = variables
    if not isinstance(rows, list):
        _fail(source, where, "expected a list of {state, allowed} rows", type(rows).__name__)
    seen: dict[tuple, int] = {}
    for j, row in enumerate(rows):
        f = f"{where}[{j}]"
        if not isinstance(row, dict):
            _fail(source, f, "expected a {state, allowed} object", row)
        _check_keys(row, ROW_KEYS, source, f + ".")
        state, allowed = row.get("state"), row.get("allowed")
        if not isinstance(state, dict):
            _fail(source, f + ".state", "expected a mapping of state variables to values", state)
        missing = sorted(required - set(state))
        if missing:
            _fail(source, f + ".state", f"missing variable {missing[0]!r}", state)
        extra = sorted(str(k) for k in set(state) - allowed_vars)
        if extra:
            _fail(source, f + ".state", f"not a variable of the model: {extra[0]!r}", state)
        for k, v in state.items():
            try:
                vocab.state_value(k, v)
            except ValueError as exc:
                raise MaskFileError(f"{source}: {f}.state.{exc}") from None
            if not 0 <= v <= MAX_STATE_VALUE:
                _fail(source, f"{f}.state.{k}", f"out of range for a state of this model (0 to {MAX_STATE_VALUE})", v)
        key = tuple(sorted((k, int(v)) for k, v in state.items() if not (k == vocab.FAILED and not v)))
        if key in seen:
            _fail(source, f + ".state", f"listed twice (also {where}[{seen[key]}])", state)
        seen[key] = j
        if not isinstance(allowed, list) or not allowed:
            _fail(source, f + ".allowed", "expected a non-empty list of action labels", allowed)
        for name in allowed:
            if not isinstance(name, str) or name not in labels:
                _fail(source, f + ".allowed", "not an action label of this domain", name)
        if len(set(allowed)) != len(allowed):
            _fail(source, f + ".allowed", "an action is listed twice", allowed)
    return len(rows)


def _check_composition(data: dict, domain: Domain, source: str) -> None:
    robots = data.get("robots")
    if not isinstance(robots, list) or not robots:
        _fail(source, "robots", f"expected a list of the domain's {domain.robots} robots", robots)
    if "states" in data:
        _fail(source, "states", "a compositional mask keeps its states per robot, in robots[...].states")
    labels = _labels(domain, (1,))
    served = dict.fromkeys(domain.room_ids, 0)
    seen: dict[int, int] = {}
    shares: list[dict[int, int]] = []
    for j, robot in enumerate(robots):
        f = f"robots[{j}]"
        if not isinstance(robot, dict):
            _fail(source, f, "expected a {robot, quota, states} object", robot)
        _check_keys(robot, ROBOT_KEYS, source, f + ".")
        i = robot.get("robot")
        if not _is_int(i) or not 1 <= i <= domain.robots:
            _fail(source, f + ".robot", f"expected a robot number from 1 to {domain.robots}", i)
        if i in seen:
            _fail(source, f + ".robot", f"robot listed twice (also robots[{seen[i]}])", i)
        seen[i] = j
        quota = robot.get("quota")
        if not isinstance(quota, dict):
            _fail(source, f + ".quota", "expected a mapping {room: visits}", quota)
        share = {}
        for k, q in quota.items():
            room = int(k) if isinstance(k, str) and k.isascii() and k.isdigit() and len(k) <= 9 else None
            if room not in served:
                _fail(source, f + ".quota", f"not a room of this domain: {_shown(k)}", quota)
            if not _is_int(q) or not 1 <= q <= domain.visits_of(room):
                _fail(source, f"{f}.quota.{k}", f"expected visits from 1 to {domain.visits_of(room)}", q)
            share[room] = q
            served[room] += q
        if "rooms" in robot and robot["rooms"] != sorted(share):
            _fail(source, f + ".rooms", f"must be the rooms of its quota, {sorted(share)}", robot["rooms"])
        if not isinstance(robot.get("pass_through", False), bool):
            _fail(source, f + ".pass_through", "must be true or false", robot["pass_through"])
        shares.append(share)
    missing = sorted(set(range(1, domain.robots + 1)) - set(seen))
    if missing:
        _fail(source, "robots", f"robot {missing[0]} is missing: every robot of the domain must be listed once")
    short = [(k, n) for k, n in served.items() if n != domain.visits_of(k)]
    if short:
        k, n = short[0]
        _fail(
            source,
            "robots[...].quota",
            f"the quotas give room {k} {n} visit(s), the mission needs {domain.visits_of(k)}",
        )
    for j, (robot, share) in enumerate(zip(robots, shares)):
        f, states = f"robots[{j}]", robot.get("states", [])
        if share:
            n = _check_rows(states, labels, _robot_variables(domain, sorted(share)), source, f + ".states")
            if n == 0:
                _fail(source, f + ".states", f"robot {robot['robot']} has a quota but an empty mask")
        elif states != []:
            _fail(source, f + ".states", f"robot {robot['robot']} has no quota, so its mask must be empty", states)


def check_complete(amdp: AMDP, allowed, rows: list[dict], source: str, where: str) -> None:
    """Every state reachable inside the mask ``allowed`` (and not done) is listed in ``rows``.

    For a compositional mask's robot: the simulator holds a robot still in a state its mask does
    not list, so an unlisted state would be unrestricted to Storm and a dead end to the robot.
    """
    from assured_marl.synthesis.masks import reachable_states

    listed = {amdp.find_state(r["state"]) for r in rows}
    done = amdp.state_mask(vocab.DONE)
    for s in reachable_states(amdp, allowed):
        if not done[s] and int(s) not in listed:
            _fail(
                source,
                where,
                "a state reachable inside the mask is not listed (the robot would be stuck there)",
                amdp.prism_valuation(int(s)),
            )
