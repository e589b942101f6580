"""A parameterised generator of patrol domains: n robots, m rooms, some of them radioactive.

Rooms stand on a ring (each joined to the next), room 0 is the start and a hub with spokes to
every third room, and each radioactive room has two hallways in and out, priced on the line that
fits the paper's Table 1 exactly: ``risk = (time - 18 s) / 400 s``. Battery use is 0.25 per
metre, as in the paper's map. The simulator adds what the abstraction leaves out, in time only:
a 20 s inspection on every visit that counts, and an airlock on the ring hallway from room
``k - 1`` into each radioactive room ``k`` (``R{k-1}``, parallel to its longer hallway ``L{k}``;
``airlock`` seconds each way, 120 by default), so that the two ways between those rooms differ
in time as well as in battery and risk. The result is plain data that :func:`assured_marl.load_domain`
validates like any file.
"""

from __future__ import annotations

import math
from pathlib import Path

import yaml

from assured_marl import vocabulary as vocab
from assured_marl.atomic import write_text
from assured_marl.domain import Domain, DomainError
from assured_marl.domain_loader import load_domain, parse_domain
from assured_marl.paths import PAPER_DOMAIN

ENERGY_PER_METRE = 0.25
AIRLOCK_SECONDS = 120.0


def paper_bounds() -> dict[str, float]:
    """The paper's bounds C1 to C3, read from the paper's domain file (declared there only)."""
    c = load_domain(PAPER_DOMAIN).constraints
    return {"c1_finished": c.c1_finished, "c2_battery": c.c2_battery, "c3_risk": c.c3_risk}


def _risk(time: float) -> float:
    return round((time - 18.0) / 400.0, 4)


def generate_plant(
    robots: int,
    rooms: int,
    *,
    radioactive: int = 1,
    radius: float = 12.0,
    battery: float | None = None,
    name: str | None = None,
    c1: float | None = None,
    c2: float | None = None,
    c3: float | None = None,
    airlock: float = AIRLOCK_SECONDS,
) -> dict:
    """The domain as a dict ready for YAML.

    Args:
        robots: Team size.
        rooms: Number of rooms (at least 3).
        radioactive: How many rooms are radioactive (spread round the ring, never the start).
        radius: Ring radius in metres.
        battery: Capacity per robot; default: enough for a fair share of the patrol with slack.
        name: Domain name.
        c1: C1, the lower bound on P(finished); None: the paper's (:func:`paper_bounds`).
        c2: C2, the battery fraction that must remain; None: the paper's.
        c3: C3, the upper bound on expected joint risk; None: the paper's.
        airlock: Seconds added to every traversal, either way, of the ring hallway ``R{k-1}``
            from room ``k - 1`` into each radioactive room ``k`` (``simulator.hallway_delay``;
            time only, so no bound moves); 0: no airlock.
    """
    paper = paper_bounds()
    c1, c2, c3 = (paper[k] if v is None else v for k, v in zip(("c1_finished", "c2_battery", "c3_risk"), (c1, c2, c3)))
    if rooms < 3:
        raise ValueError(f"rooms: need at least 3 (got {rooms})")
    if not 0 <= radioactive < rooms:
        raise ValueError(f"radioactive: must be between 0 and rooms - 1 (got {radioactive})")
    pos = [
        (round(radius * math.cos(2 * math.pi * k / rooms), 2), round(radius * math.sin(2 * math.pi * k / rooms), 2))
        for k in range(rooms)
    ]
    rad = {round((j + 1) * rooms / (radioactive + 1)) % rooms or 1 for j in range(radioactive)}
    routes = []

    def add(a: int, b: int, via: str, bend: float = 1.0) -> None:
        length = round(math.dist(pos[a], pos[b]) * bend, 2)
        routes.append({"from": a, "to": b, "via": via, "length": length, "energy": round(ENERGY_PER_METRE * length, 3)})

    for k in range(rooms):
        add(k, (k + 1) % rooms, f"R{k}")
    for k in range(3, rooms - 1, 3):
        add(0, k, f"S{k}")
    for k in rad:  # a second, longer hallway round each radioactive room's neighbour
        add(k, (k - 1) % rooms, f"L{k}", bend=1.6)
    room_list = []
    for k in range(rooms):
        r = {"id": k, "name": f"room{k}", "x": pos[k][0], "y": pos[k][1]}
        if k in rad:
            halls = sorted({rt["via"] for rt in routes if k in (rt["from"], rt["to"])})
            r["radioactive"] = True
            r["exposure"] = [
                {"entry": a, "exit": b, "time": t, "risk": _risk(t)}
                for i, a in enumerate(halls)
                for j, b in enumerate(halls)
                for t in [30.0 + 4.0 * (i + j) + (6.0 if a == b and i > 0 else 0.0)]
            ]
        room_list.append(r)
    total = 3 * sum(min(rt["energy"] for rt in routes if k in (rt["from"], rt["to"])) for k in range(rooms))
    cap = battery if battery is not None else round(2.2 * total / robots / 0.65 + 6.0, 1)
    return {
        "name": name or f"plant_{robots}robots_{rooms}rooms",
        "rooms": room_list,
        "routes": routes,
        "robots": {"count": robots, "start": 0, "battery": cap},
        "mission": {"visits": 3},
        "faults": {"navigation_per_metre": 0.0002, "damage_per_risk": 0.5},
        "constraints": {"c1_finished": c1, "c2_battery": c2, "c3_risk": c3},
        "simulator": _simulator(rooms, rad, airlock),
    }


def _simulator(rooms: int, radioactive: set[int], airlock: float) -> dict:
    """The time-only differences from the AMDP (learning/env.py, "Time only"): a room that is not
    radioactive takes 20 s to inspect, and the ring hallway ``R{k-1}`` from room ``k - 1`` into a
    radioactive room ``k`` passes an airlock (either way), while the longer hallway ``L{k}``
    between the same two rooms does not. Without the airlock every order a mask allows takes
    about as long, and there is nothing for a learner to find."""
    sim: dict = {}
    if airlock:
        sim["hallway_delay"] = {f"R{(k - 1) % rooms}": airlock for k in sorted(radioactive)}
    sim["inspection"] = {k: 20.0 for k in range(rooms) if k not in radioactive}
    return sim


def team_bound(domain: Domain) -> dict:
    """A lower bound on the team a patrol needs, from C2 on every run alone.

    Every visit enters its room by a move, and a move into room ``k`` costs at least the
    cheapest route into ``k``. A robot's finishing run spends at most C2's budget, so it makes
    at most ``floor(budget / cheapest entry)`` visits, and the team needs at least
    ``ceil(total visits / that)`` robots, whatever the partition or the sharing of rooms.

    Returns ``{"cheapest_entry", "budget", "max_visits_per_robot", "total_visits", "robots_needed"}``.
    """
    cheapest = min(m.energy for m in domain.moves)
    per_robot = math.floor(domain.energy_budget / cheapest + vocab.TOLERANCE)
    total = domain.total_visits
    return {
        "cheapest_entry": cheapest,
        "budget": domain.energy_budget,
        "max_visits_per_robot": per_robot,
        "total_visits": total,
        "robots_needed": math.inf if per_robot == 0 else math.ceil(total / per_robot),
    }


def team_comment(domain: Domain) -> str:
    """The YAML comment that says why the plant needs its team, with the numbers of :func:`team_bound`."""
    b = team_bound(domain)
    return (
        f"# Why the team is needed: every visit enters its room by a move of at least {b['cheapest_entry']:g} battery,\n"
        f"# and C2 on every run leaves each robot {b['budget']:.4g} (= (1 - {domain.constraints.c2_battery:g}) x "
        f"{domain.battery:g}), so a robot makes at most {b['max_visits_per_robot']} of the {b['total_visits']} visits:\n"
        f"# at least {b['robots_needed']} robots are needed, whatever the partition or the sharing of rooms.\n"
    )


def _simulator_comment(sim: dict) -> str:
    doors = sim.get("hallway_delay", {})
    names = ", ".join(doors)
    airlock = (
        f" and a {max(doors.values()):g} s airlock on {'hallway' if len(doors) == 1 else 'hallways'} {names}"
        if doors
        else ""
    )
    return (
        f'# The simulator adds 20 s inspections{airlock}: time only (learning/env.py, "Time only"),\n'
        "# so the AMDP and every bound Storm verifies are the same without them.\n"
    )


def _exact(value: float) -> str:
    """The shortest text that reads back as ``value`` (``18``, ``28.6``, ``123.4567891``): the
    header's command writes this very file."""
    text = repr(float(value) + 0.0)  # + 0.0: -0.0 is written 0
    return text[:-2] if text.endswith(".0") else text


def write_plant(path, robots: int, rooms: int, *, force: bool = False, **kwargs) -> None:
    """Write a generated plant to ``path``, validated before anything is written.

    An existing file is never overwritten unless ``force``: a domain file is the user's.
    """

    path = Path(path)
    if path.exists() and not force:
        raise DomainError(f"{path}: output: file exists (use another -o, or --force to replace it)")
    data = generate_plant(robots, rooms, **kwargs)
    parse_domain(data, str(path))  # a bad value is refused here, before the file is touched
    flags = "".join(f" --{k} {_exact(v)}" for k, v in kwargs.items() if v is not None and k != "name")
    header = (
        f"# Generated by `assured-marl generate --robots {robots} --rooms {rooms}{flags}`: a ring of rooms, room 0 the start\n"
        "# and a hub.\n" + team_comment(parse_domain(data, str(path))) + _simulator_comment(data["simulator"])
    )
    write_text(path, header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=120))
