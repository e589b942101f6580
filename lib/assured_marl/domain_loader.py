"""Reading a domain file: the YAML loader and the validation of every field into a :class:`Domain`.

Every user error is raised as :class:`~assured_marl.domain.DomainError` with one line that names
the file, the field and the offending value, e.g.::

    data/bad.yaml: routes[2].to: unknown room id 9
"""

from __future__ import annotations

import re
from collections import deque
from pathlib import Path
from typing import Any

import yaml

from assured_marl.domain import (
    HALLWAY,
    IDENTIFIER,
    Constraints,
    Domain,
    DomainError,
    Exposure,
    Room,
    Route,
    Simulator,
    _fail,
    _number,
    _probability,
    exact,
)
from assured_marl.paths import resolve


def _get(src: str, mapping: Any, key: str, prefix: str) -> Any:
    if not isinstance(mapping, dict):
        _fail(src, prefix or "<top>", "expected a mapping", mapping)
    if key not in mapping:
        _fail(src, f"{prefix}.{key}" if prefix else key, "missing field", None)
    return mapping[key]


MAX_INTEGER = 1_000_000
"""Largest integer a domain file may hold (an id, a count, visits): far above any model Storm builds."""


def _integer(src: str, fld: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(src, fld, "expected an integer", value)
    if value < minimum:
        _fail(src, fld, f"must be >= {minimum}", value)
    if value > MAX_INTEGER:  # robots: 10**30 or visits: 10**9 would exhaust memory long before a model
        _fail(src, fld, f"must be <= {MAX_INTEGER:,}", value if value < 10**30 else f"a {len(str(value))}-digit number")
    return int(value)


def _ident(src: str, fld: str, value: Any, pattern: re.Pattern = IDENTIFIER) -> str:
    if not isinstance(value, str) or not pattern.fullmatch(value):  # `$` would pass a trailing newline
        what = "letters or digits" if pattern is HALLWAY else "letters, digits or underscores"
        _fail(src, fld, f"must be an identifier (a letter, then {what})", value)
    return value


def _list(src: str, fld: str, value: Any) -> list:
    if not isinstance(value, list) or not value:
        _fail(src, fld, "expected a non-empty list", value)
    return value


# --------------------------------------------------------------------------- loading


MAX_ALIASES = 100
"""Aliases a domain file may use: enough for any real map, too few for an alias bomb."""

MAX_NODES = 1_000_000
"""Values (scalars, lists, mappings) a YAML file may hold once its aliases are expanded."""


def _expanded_size(root: yaml.Node) -> int:
    """How many nodes the tree under ``root`` has once every alias is expanded, counted on the
    shared graph (each node once) so that an alias bomb is measured without being expanded."""
    size: dict[int, int] = {}
    open_nodes: set[int] = set()  # expanded, their children not yet counted
    stack = [(root, False)]
    while stack:
        node, children_done = stack.pop()
        if id(node) in size:
            continue
        if not children_done and id(node) in open_nodes:
            return MAX_NODES + 1  # an alias to a node that holds it (`&a [*a]`): endless
        open_nodes.add(id(node))
        kids = []
        if isinstance(node, yaml.SequenceNode):
            kids = node.value
        elif isinstance(node, yaml.MappingNode):
            kids = [n for pair in node.value for n in pair]
        if children_done or not kids:
            size[id(node)] = min(1 + sum(size[id(k)] for k in kids), MAX_NODES + 1)
        else:
            stack.append((node, True))
            stack.extend((k, False) for k in kids if id(k) not in size)
    return size[id(root)]


_FLOAT = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


class _Refused(yaml.constructor.ConstructorError):
    """What :class:`_DomainLoader` refuses, with a message of its own."""


class _DomainLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses duplicate keys and alias bombs, reads ``1e-10`` as a
    number (YAML 1.1 wants a dot), and refuses a number that rounds to 0 or to infinity."""

    def __init__(self, stream):
        super().__init__(stream)
        self._aliases = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                raise _Refused(None, None, f"more than {MAX_ALIASES} aliases", self.peek_event().start_mark)
        return super().compose_node(parent, index)

    def compose_document(self):
        node = super().compose_document()
        if _expanded_size(node) > MAX_NODES:  # 100 aliases nested in each other still expand to 2**50
            raise _Refused(None, None, f"more than {MAX_NODES:,} values once its aliases are expanded", node.start_mark)
        return node

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if not isinstance(key, (str, int, float, bool)) and key is not None:
                raise _Refused(
                    None, None, f"a key must be a name or a number (got a {type(key).__name__})", key_node.start_mark
                )
            if key in seen:
                raise _Refused(None, None, f"duplicate key {str(key)[:100]!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _construct_number(loader, node):
    text = loader.construct_scalar(node)
    digits = text.replace("_", "")
    if digits.lower().lstrip("+-") in (".inf", ".nan"):  # YAML's spelling; the field's check refuses them
        digits = digits.replace(".", "", 1)
    value = float(digits)
    if value == 0.0 and any(c in "123456789" for c in text.split("e")[0].split("E")[0]):
        raise _Refused(None, None, f"number rounds to 0 (got {text[:100]!r})", node.start_mark)
    return value


_DomainLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT, list("-+0123456789."))
_DomainLoader.add_constructor("tag:yaml.org,2002:float", _construct_number)


def load_domain(path: str | Path) -> Domain:
    """Read and validate a domain YAML file (``yaml.safe_load`` rules, made stricter by
    :class:`_DomainLoader`).

    Raises:
        DomainError: One line naming the file, the field and the bad value.
    """
    return parse_domain(read_yaml(path), str(path))


def read_yaml(path: str | Path) -> Any:
    """A YAML file's data, read as an attacker's file is: a regular file of UTF-8 text, by
    :class:`_DomainLoader` (no duplicate keys, at most :data:`MAX_ALIASES` aliases and
    :data:`MAX_NODES` nodes once they are expanded, bounded nesting).

    Raises:
        DomainError: One line naming the file and what is wrong, with its line.
    """
    p = resolve(path)
    src = str(path)
    try:
        if p.exists() and not p.is_file():  # a FIFO or a device would block or never end
            raise DomainError(f"{src}: not a regular file")
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise DomainError(f"{src}: cannot read file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise DomainError(
            f"{src}: byte {exc.start}: not UTF-8 text (got {exc.object[exc.start : exc.start + 4]!r})"
        ) from None
    try:
        return yaml.load(text, Loader=_DomainLoader)  # noqa: S506  a SafeLoader subclass
    except RecursionError:
        raise DomainError(f"{src}: nested too deep") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else "?"
        problem = getattr(exc, "problem", None)
        raise DomainError(
            f"{src}: {where}: {problem if isinstance(exc, _Refused) and problem else 'not valid YAML'}"
        ) from None


KEYS = {
    "": ("name", "rooms", "routes", "robots", "mission", "faults", "constraints", "simulator"),
    "rooms": ("id", "name", "x", "y", "radioactive", "exposure"),
    "exposure": ("entry", "exit", "time", "risk"),
    "routes": ("from", "to", "via", "length", "energy"),
    "robots": ("count", "start", "battery"),
    "mission": ("visits",),
    "faults": ("navigation_per_metre", "damage_per_risk"),
    "constraints": ("c1_finished", "c2_battery", "c3_risk"),
    "simulator": tuple(Simulator.__dataclass_fields__),
}
"""The keys each part of a domain file takes; any other key is an error (a misspelling is never
silently ignored)."""


def _check_keys(src: str, raw: dict) -> None:
    def known(mapping, part: str, where: str) -> None:
        if not isinstance(mapping, dict):
            return  # the field's own check names what is wrong with it
        for key in mapping:
            if key not in KEYS[part]:
                _fail(src, f"{where}.{key}" if where else str(key), f"unknown key (use {', '.join(KEYS[part])})", key)

    known(raw, "", "")
    for part in ("robots", "mission", "faults", "constraints", "simulator"):
        if part in raw:
            if part == "simulator" and raw[part] is not None and not isinstance(raw[part], dict):
                _fail(src, "simulator", "expected a mapping", raw[part])
            known(raw[part], part, part)
    for part in ("rooms", "routes"):
        for i, item in enumerate(raw.get(part) or [] if isinstance(raw.get(part), list) else []):
            known(item, part, f"{part}[{i}]")
            if part == "rooms" and isinstance(item, dict):
                if "radioactive" in item and not isinstance(item["radioactive"], bool):
                    _fail(src, f"rooms[{i}].radioactive", "must be true or false", item["radioactive"])
                for j, e in enumerate(item.get("exposure") or [] if isinstance(item.get("exposure"), list) else []):
                    known(e, "exposure", f"rooms[{i}].exposure[{j}]")


_SIM_MAPPINGS = ("hallway_delay", "hallway_speed", "inspection", "single_file")
"""The ``simulator`` fields that name hallways or rooms (the others are numbers)."""


def _simulator(src: str, sim_raw: dict, routes: list[Route], rooms: list[Room]) -> Simulator:
    """The ``simulator`` section: numbers, and the per-hallway and per-room time parameters."""
    kwargs: dict[str, Any] = {}
    for key in Simulator.__dataclass_fields__:
        if key in sim_raw and key not in _SIM_MAPPINGS:
            kwargs[key] = _number(src, f"simulator.{key}", sim_raw[key], nonneg=True)
    for key in ("speed", "time_limit"):
        if key in kwargs and kwargs[key] <= 0:
            _fail(src, f"simulator.{key}", "must be > 0", kwargs[key])
    halls = {rt.via for rt in routes}
    room_ids = {r.id for r in rooms}
    rad = {r.id for r in rooms if r.radioactive}
    for key in ("hallway_delay", "hallway_speed", "inspection"):
        given = sim_raw.get(key)
        if given is None:
            continue
        if not isinstance(given, dict):
            _fail(src, f"simulator.{key}", "expected a mapping", given)
        pairs = []
        for name, value in given.items():
            fld = f"simulator.{key}.{name}"
            if key == "inspection":
                if isinstance(name, bool) or not isinstance(name, int) or name not in room_ids:
                    _fail(src, fld, "unknown room", name)
                if name in rad:
                    _fail(
                        src,
                        fld,
                        "a radioactive room's time inside is its exposure time, so it has no inspection",
                        value,
                    )
            elif str(name) not in halls:
                _fail(src, fld, "unknown hallway", name)
            pairs.append(
                (
                    name if key == "inspection" else str(name),
                    _number(src, fld, value, nonneg=True, positive=key == "hallway_speed"),
                )
            )
        kwargs[key] = tuple(sorted(pairs))
    single = sim_raw.get("single_file")
    if single is not None:
        if not isinstance(single, list):
            _fail(src, "simulator.single_file", "expected a list of hallways", single)
        for j, h in enumerate(single):
            if str(h) not in halls:
                _fail(src, f"simulator.single_file[{j}]", "unknown hallway", h)
        kwargs["single_file"] = tuple(sorted({str(h) for h in single}))
    return Simulator(**kwargs)


def parse_domain(raw: Any, src: str = "<domain>") -> Domain:
    """Validate a domain given as plain data (what ``yaml.safe_load`` returns)."""
    if not isinstance(raw, dict):
        _fail(src, "<top>", "expected a mapping", type(raw).__name__)
    _check_keys(src, raw)
    name = _ident(src, "name", _get(src, raw, "name", ""))

    rooms: list[Room] = []
    seen: set[int] = set()
    for i, r in enumerate(_list(src, "rooms", _get(src, raw, "rooms", ""))):
        f = f"rooms[{i}]"
        rid = _integer(src, f"{f}.id", _get(src, r, "id", f), 0)
        if rid in seen:
            _fail(src, f"{f}.id", "duplicate room id", rid)
        seen.add(rid)
        rooms.append(
            Room(
                id=rid,
                name=_ident(src, f"{f}.name", _get(src, r, "name", f)),
                x=_number(src, f"{f}.x", _get(src, r, "x", f)),
                y=_number(src, f"{f}.y", _get(src, r, "y", f)),
                radioactive=bool(r.get("radioactive", False)),
            )
        )
    rooms.sort(key=lambda r: r.id)
    names = [r.name for r in rooms]
    for i, n in enumerate(names):
        if names.count(n) > 1:
            _fail(src, f"rooms[{i}].name", "duplicate room name", n)

    routes: list[Route] = []
    for i, rt in enumerate(_list(src, "routes", _get(src, raw, "routes", ""))):
        f = f"routes[{i}]"
        a = _integer(src, f"{f}.from", _get(src, rt, "from", f), 0)
        b = _integer(src, f"{f}.to", _get(src, rt, "to", f), 0)
        for key, v in (("from", a), ("to", b)):
            if v not in seen:
                _fail(src, f"{f}.{key}", "unknown room id", v)
        if a == b:
            _fail(src, f"{f}.to", "a route must join two different rooms", b)
        routes.append(
            Route(
                a,
                b,
                _ident(src, f"{f}.via", _get(src, rt, "via", f), HALLWAY),
                _number(src, f"{f}.length", _get(src, rt, "length", f), positive=True),
                _number(src, f"{f}.energy", _get(src, rt, "energy", f), positive=True),
            )
        )
    keys = [(min(r.a, r.b), max(r.a, r.b), r.via) for r in routes]
    for i, k in enumerate(keys):
        if keys.count(k) > 1:
            _fail(src, f"routes[{i}].via", "duplicate route between the same rooms", k[2])

    exposures: list[Exposure] = []
    for room, r in zip(rooms, [rr for rr in sorted(raw["rooms"], key=lambda x: x["id"])]):
        if not room.radioactive:
            continue
        fr = f"rooms[{[x['id'] for x in raw['rooms']].index(room.id)}]"
        rows = _list(src, f"{fr}.exposure", _get(src, r, "exposure", fr))
        halls = sorted({rt.via for rt in routes if room.id in (rt.a, rt.b)})
        for j, e in enumerate(rows):
            f = f"{fr}.exposure[{j}]"
            entry = _ident(src, f"{f}.entry", _get(src, e, "entry", f))
            exit_ = _ident(src, f"{f}.exit", _get(src, e, "exit", f))
            for key, h in (("entry", entry), ("exit", exit_)):
                if h not in halls:
                    _fail(src, f"{f}.{key}", f"no route of room {room.id} uses this hallway", h)
            exposures.append(
                Exposure(
                    room.id,
                    entry,
                    exit_,
                    _number(src, f"{f}.time", _get(src, e, "time", f), positive=True),
                    _probability(src, f"{f}.risk", _get(src, e, "risk", f)),
                )
            )
        have = {(e.entry, e.exit) for e in exposures if e.room == room.id}
        for h_in in halls:
            for h_out in halls:
                if (h_in, h_out) not in have:
                    _fail(src, f"{fr}.exposure", f"missing entry/exit pair {h_in}->{h_out}", sorted(have))

    robots_raw = _get(src, raw, "robots", "")
    robots = _integer(src, "robots.count", _get(src, robots_raw, "count", "robots"), 1)
    start = _integer(src, "robots.start", _get(src, robots_raw, "start", "robots"), 0)
    if start not in seen:
        _fail(src, "robots.start", "unknown room id", start)
    if start in [r.id for r in rooms if r.radioactive]:
        _fail(src, "robots.start", "robots cannot start in a radioactive room", start)
    battery = _number(src, "robots.battery", _get(src, robots_raw, "battery", "robots"), positive=True)

    mission = _get(src, raw, "mission", "")
    visits = _integer(src, "mission.visits", _get(src, mission, "visits", "mission"), 1)

    faults = _get(src, raw, "faults", "")
    nav = _probability(src, "faults.navigation_per_metre", _get(src, faults, "navigation_per_metre", "faults"))
    dmg = _number(src, "faults.damage_per_risk", _get(src, faults, "damage_per_risk", "faults"), nonneg=True)
    for fld, v in (("faults.navigation_per_metre", nav), ("faults.damage_per_risk", dmg)):
        if v > 0 and exact(v) == 0:
            _fail(src, fld, "is positive but below 1e-15, which the model cannot write exactly", v)

    c = _get(src, raw, "constraints", "")
    constraints = Constraints(
        _probability(src, "constraints.c1_finished", _get(src, c, "c1_finished", "constraints")),
        _probability(src, "constraints.c2_battery", _get(src, c, "c2_battery", "constraints")),
        _probability(src, "constraints.c3_risk", _get(src, c, "c3_risk", "constraints")),
    )

    simulator = _simulator(src, raw.get("simulator", {}) or {}, routes, rooms)

    domain = Domain(
        name=name,
        rooms=tuple(rooms),
        routes=tuple(routes),
        exposures=tuple(exposures),
        robots=robots,
        start=start,
        battery=battery,
        visits=visits,
        navigation_fault_per_metre=nav,
        damage_per_risk=dmg,
        constraints=constraints,
        simulator=simulator,
        source=src,
    )
    for m in domain.moves:
        if domain.fault_probability(m) > 1:
            _fail(src, "faults.navigation_per_metre", f"fault probability of move {m.stem} exceeds 1", nav)
    for e in exposures:
        if domain.damage_probability(e) + max(domain.fault_probability(m) for m in domain.moves) > 1:
            _fail(src, "faults.damage_per_risk", f"damage probability of {e.entry}->{e.exit} exceeds 1", dmg)
    _check_reachable(domain)
    return domain


def _check_reachable(d: Domain) -> None:
    adj: dict[int, set[int]] = {r: set() for r in d.room_ids}
    for rt in d.routes:
        adj[rt.a].add(rt.b)
        adj[rt.b].add(rt.a)
    seen = {d.start}
    todo = deque([d.start])
    while todo:
        for n in adj[todo.popleft()] - seen:
            seen.add(n)
            todo.append(n)
    missing = [r for r in d.room_ids if r not in seen]
    if missing:
        i = d.room_ids.index(missing[0])
        _fail(d.source, f"rooms[{i}].id", f"room cannot be reached from start room {d.start}", missing[0])
