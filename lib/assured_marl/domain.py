"""The patrol domain as data: typed, validated records (read from a YAML file by
:mod:`assured_marl.domain_loader`).

Every user error is raised as :class:`DomainError` with one line that names the file, the
field and the offending value, e.g.::

    data/bad.yaml: routes[2].to: unknown room id 9
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from fractions import Fraction
from functools import cached_property
from typing import Any

from assured_marl.errors import DomainError

IDENTIFIER = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
"""Domain and room names: a letter, then letters, digits or underscores."""
HALLWAY = re.compile(r"^[A-Za-z][A-Za-z0-9]*$")
"""Hallway names become part of PRISM action labels (``visit3_4A_1``), so no underscores."""


@dataclass(frozen=True)
class Room:
    """A room of the plant.

    Attributes:
        id: Non-negative integer id; the PRISM model uses it as the robot position value.
        name: A label for plots, letters and digits only.
        x: Position in metres.
        y: Position in metres.
        radioactive: Whether passing through the room exposes a robot to radiation.
    """

    id: int
    name: str
    x: float
    y: float
    radioactive: bool = False


@dataclass(frozen=True)
class Route:
    """An undirected route between two rooms through a named hallway.

    Attributes:
        a: One end (room id).
        b: The other end (room id).
        via: Hallway name (letters and digits).
        length: Length in metres.
        energy: Worst-case battery use of one traversal, in battery units; the AMDP charges it.
    """

    a: int
    b: int
    via: str
    length: float
    energy: float


@dataclass(frozen=True)
class Exposure:
    """Radiation exposure of one pass through a radioactive room (a row of the paper's Table 1).

    Attributes:
        room: The radioactive room.
        entry: Hallway the robot enters by.
        exit: Hallway the robot leaves by.
        time: Mean exposure time in seconds.
        risk: The risk charged to the pass (the ``risk`` reward of the AMDP).
    """

    room: int
    entry: str
    exit: str
    time: float
    risk: float


@dataclass(frozen=True)
class Move:
    """A directed move, the unit of choice of a robot. Derived from a :class:`Route`."""

    src: int
    dst: int
    via: str
    length: float
    energy: float
    stem: str
    """Action-label stem ``{src}_{dst}`` or ``{src}_{dst}{via}`` where two routes join the pair."""


@dataclass(frozen=True)
class Constraints:
    """The bounds of the paper's Table 2, as a domain file states them (they have no defaults
    here: every domain file gives all three; the paper's are in ``data/nuclear_plant.yaml``).

    Attributes:
        c1_finished: Lower bound on P(F finished).
        c2_battery: Battery that must remain on every robot, as a fraction of capacity.
        c3_risk: Upper bound on the expected joint risk.
    """

    c1_finished: float
    c2_battery: float
    c3_risk: float


@dataclass(frozen=True)
class Simulator:
    """Parameters of the lower-level patrol simulator (stage 3); each is a documented difference
    from the abstraction.

    Attributes:
        speed: Robot speed in m/s.
        travel_sigma: Log-normal sigma of the travel time around length / speed.
        energy_mean_fraction: Mean battery use of a traversal as a fraction of the AMDP's worst case.
        energy_sigma: Log-normal sigma of that fraction; draws are capped at the worst case.
        exposure_sigma: Log-normal sigma of the exposure time around Table 1's time.
        time_limit: Simulated seconds after which an episode is cut off.
        fault_factor: Navigation faults happen at this multiple of the model's rate (1: the
            model's; another value is a drifted world, for the conformance monitor).
        hallway_delay: Seconds added to every traversal of a hallway, ``(hallway, seconds)``
            pairs (file: a mapping): a door to open, a lift to wait for, a checkpoint. Time only.
        hallway_speed: Speed in m/s in a hallway, replacing ``speed`` there, ``(hallway, m/s)``
            pairs: a cluttered or slow corridor, short in battery but long in time. Time only.
        inspection: Seconds a robot spends inspecting a room on an arrival that serves one of
            its visits, ``(room, seconds)`` pairs. Refused for a radioactive room, whose time
            inside is Table 1's exposure time (a longer stay would be more exposure).
        single_file: Hallways that take one robot at a time (a narrow corridor, a single door):
            a robot about to enter one while another is in it waits in its room until the
            hallway is free, first come first served. A robot leaving a radioactive room never
            waits (it has right of way, so waiting never adds exposure). Time only.
    """

    speed: float = 0.5
    travel_sigma: float = 0.15
    energy_mean_fraction: float = 0.85
    energy_sigma: float = 0.08
    exposure_sigma: float = 0.2
    time_limit: float = 3600.0
    fault_factor: float = 1.0
    hallway_delay: tuple[tuple[str, float], ...] = ()
    hallway_speed: tuple[tuple[str, float], ...] = ()
    inspection: tuple[tuple[int, float], ...] = ()
    single_file: tuple[str, ...] = ()

    def traversal_seconds(self, via: str, length: float) -> float:
        """Nominal time of one traversal of hallway ``via`` of ``length`` metres (before noise
        and delay): ``length / speed``, at the hallway's own speed where it has one."""
        return length / dict(self.hallway_speed).get(via, self.speed)

    def delay(self, via: str) -> float:
        """Fixed seconds added to a traversal of ``via`` (0 without a ``hallway_delay``)."""
        return dict(self.hallway_delay).get(via, 0.0)

    def inspection_seconds(self, room: int) -> float:
        """Seconds of inspection on an arrival at ``room`` that serves a visit."""
        return dict(self.inspection).get(room, 0.0)


@dataclass(frozen=True)
class Domain:
    """A validated patrol domain.

    Attributes:
        name: Domain name (an identifier).
        rooms: Rooms sorted by id.
        routes: Undirected routes.
        exposures: Table-1 rows for every radioactive room and (entry, exit) pair.
        robots: Number of robots.
        start: Start room of every robot.
        battery: Battery capacity of each robot, in the routes' energy units.
        visits: Visits each room needs.
        navigation_fault_per_metre: Probability of a navigation fault per metre travelled; a fault
            ends the mission (a second cause of failure, independent of radiation).
        damage_per_risk: Probability of damage per unit of risk of a pass; damage ends the mission.
        constraints: Bounds C1 to C3.
        simulator: Simulator parameters.
        source: The file the domain was read from, for error messages.
    """

    name: str
    rooms: tuple[Room, ...]
    routes: tuple[Route, ...]
    exposures: tuple[Exposure, ...]
    robots: int
    start: int
    battery: float
    visits: int
    navigation_fault_per_metre: float
    damage_per_risk: float
    constraints: Constraints
    simulator: Simulator = field(default_factory=Simulator)
    source: str = "<domain>"
    quota: tuple[tuple[int, int], ...] | None = None
    """Per-room visit targets overriding ``visits`` (pairs ``(room, visits)``); used by the
    compositional path, where each robot's sub-model gets its share of the visits."""
    pass_through: bool = False
    """With ``quota``: the robot may enter any room, counting only its own visits (up to its
    share). Without it, the robot enters only rooms where it still has visits to make."""
    through_rooms: tuple[int, ...] | None = None
    """With ``pass_through``: the rooms it may enter besides those it serves (None: every room)."""

    def visits_of(self, room: int) -> int:
        """Visits room ``room`` needs."""
        if self.quota is not None:
            return dict(self.quota).get(room, 0)
        return self.visits

    @property
    def total_visits(self) -> int:
        """Visits the mission needs, over every room."""
        return sum(self.visits_of(k) for k in self.room_ids)

    @property
    def room_ids(self) -> list[int]:
        """Room ids, in file order."""
        return [r.id for r in self.rooms]

    @cached_property
    def radioactive(self) -> tuple[int, ...]:
        """Ids of the radioactive rooms (cached, as :attr:`moves` is)."""
        return tuple(r.id for r in self.rooms if r.radioactive)

    def room(self, rid: int) -> Room:
        """The room with id ``rid``."""
        return next(r for r in self.rooms if r.id == rid)

    @cached_property
    def hallways(self) -> tuple[str, ...]:
        """Hallway names of routes that touch a radioactive room, in a stable order (index + 1 is
        the value of the AMDP's entry variable; cached, as :attr:`moves` is)."""
        rad = set(self.radioactive)
        return tuple(sorted({rt.via for rt in self.routes if rt.a in rad or rt.b in rad}))

    @cached_property
    def moves(self) -> tuple[Move, ...]:
        """Both directions of every route, with unambiguous label stems.

        Cached: the compositional path asks for them thousands of times per share it prices,
        and a domain is immutable (a changed copy, from :meth:`with_`, computes its own)."""
        pairs: dict[tuple[int, int], int] = {}
        for rt in self.routes:
            key = (min(rt.a, rt.b), max(rt.a, rt.b))
            pairs[key] = pairs.get(key, 0) + 1
        out = []
        for rt in self.routes:
            shared = pairs[(min(rt.a, rt.b), max(rt.a, rt.b))] > 1
            for s, d in ((rt.a, rt.b), (rt.b, rt.a)):
                stem = f"{s}_{d}{rt.via if shared else ''}"
                out.append(Move(s, d, rt.via, rt.length, rt.energy, stem))
        return tuple(sorted(out, key=lambda m: (m.src, m.dst, m.via)))

    @cached_property
    def _moves_by_source(self) -> dict[int, tuple[Move, ...]]:
        return {r: tuple(m for m in self.moves if m.src == r) for r in self.room_ids}

    def moves_from(self, rid: int) -> tuple[Move, ...]:
        """Moves that start in room ``rid``."""
        return self._moves_by_source.get(rid, ())

    def exposure(self, room: int, entry: str, exit: str) -> Exposure:
        """Table 1's row for a pass through ``room`` entered by ``entry`` and left by ``exit``."""
        return next(e for e in self.exposures if (e.room, e.entry, e.exit) == (room, entry, exit))

    @property
    def energy_budget(self) -> float:
        """Battery each robot may use on any run: (1 - C2) x capacity."""
        return (1.0 - self.constraints.c2_battery) * self.battery

    def fault_probability(self, move: Move) -> Fraction:
        """Navigation-fault probability of one traversal, as an exact fraction."""
        return exact(self.navigation_fault_per_metre) * exact(move.length)

    def damage_probability(self, exposure: Exposure) -> Fraction:
        """Probability that a pass is damaged: ``damage_per_risk x risk``."""
        return exact(self.damage_per_risk) * exact(exposure.risk)

    def with_constraints(self, c1: float | None = None, c2: float | None = None, c3: float | None = None) -> "Domain":
        """A copy with some bounds overridden (validated like the file's)."""
        c = self.constraints
        new = Constraints(
            c1 if c1 is not None else c.c1_finished,
            c2 if c2 is not None else c.c2_battery,
            c3 if c3 is not None else c.c3_risk,
        )
        for name, value in (("c1_finished", new.c1_finished), ("c2_battery", new.c2_battery), ("c3_risk", new.c3_risk)):
            _probability(f"{self.source}", f"constraints.{name}", value)
        return replace(self, constraints=new)

    def with_(self, **changes: Any) -> "Domain":
        """A copy with some fields replaced."""
        return replace(self, **changes)


EXACT_DENOMINATOR = 10**15
"""The largest denominator :func:`exact` keeps: every decimal of up to 15 places exactly, and a
float that is a simple fraction up to rounding (``1/3``) as that fraction."""


def exact(x: float) -> Fraction:
    """The decimal a user wrote, as an exact fraction (``0.07`` -> ``7/100``)."""
    return Fraction(repr(float(x))).limit_denominator(EXACT_DENOMINATOR)


# --------------------------------------------------------------------------- validation helpers


def _fail(src: str, fld: str, msg: str, value: Any) -> None:
    shown = repr(value)
    shown = shown if len(shown) <= 100 else shown[:97] + "..."  # a bad value is quoted short
    raise DomainError(f"{src}: {fld}: {msg} (got {shown})")


def _number(src: str, fld: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(src, fld, "expected a number", value)
    v = float(value)
    if not math.isfinite(v):
        _fail(src, fld, "must be finite", value)
    if positive and v <= 0:
        _fail(src, fld, "must be > 0", value)
    if nonneg and v < 0:
        _fail(src, fld, "must be >= 0", value)
    return v


def _probability(src: str, fld: str, value: Any) -> float:
    v = _number(src, fld, value)
    if not 0.0 <= v <= 1.0:
        _fail(src, fld, "must be a probability in [0, 1]", value)
    return v
