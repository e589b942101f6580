"""A robot's share of the mission as a one-robot domain: its sub-domain, the corridor of rooms it
may cross, the room sets it could own and the shares of a room set.

Used by the compositional path (:mod:`assured_marl.synthesis.composition`).
"""

from __future__ import annotations

import heapq
import math
from itertools import combinations

from assured_marl import vocabulary as vocab
from assured_marl.domain import Domain


def sub_domain(domain: Domain, quota, through: bool = False) -> Domain:
    """One robot with a share of the visits (``{room: visits}``, or a set of rooms it owns
    whole): it must make them and, unless ``through``, may enter no other room; with
    ``through`` it may cross the rooms of its :func:`corridor`."""
    share = dict(quota) if not isinstance(quota, (set, frozenset)) else {k: domain.visits for k in quota}
    served = frozenset(k for k, q in share.items() if q > 0)
    return domain.with_(
        robots=1,
        quota=tuple((k, share.get(k, 0)) for k in domain.room_ids),
        pass_through=through,
        through_rooms=tuple(sorted(corridor(domain, served) - served)) if through else None,
    )


def _cheapest_paths(domain: Domain, source: int, avoid: frozenset[int] = frozenset()) -> dict[int, list[int]]:
    """Dijkstra by energy from ``source``: a cheapest path (its rooms) to every room reached,
    entering no room of ``avoid`` on the way (a path may still end in one)."""
    best, paths, todo = {source: 0.0}, {source: [source]}, [(0.0, source)]
    while todo:
        cost, r = heapq.heappop(todo)
        if cost > best[r] or (r in avoid and r != source):
            continue
        for m in domain.moves_from(r):
            c = cost + m.energy
            if c < best.get(m.dst, math.inf) - vocab.NEGLIGIBLE:  # a tie keeps the first path found
                best[m.dst], paths[m.dst] = c, paths[r] + [m.dst]
                heapq.heappush(todo, (c, m.dst))
    return paths


def corridor(domain: Domain, served: frozenset[int]) -> frozenset[int]:
    """The rooms a robot serving ``served`` may cross: a cheapest path between the start and
    every served room and between every two served rooms (also one around the radioactive
    rooms, to trade energy for risk), and every neighbour of a served room (to leave it and come
    back for its next visit). A heuristic: rooms off every such path would only lengthen a
    plan, and leaving them out keeps the sub-model a fraction of the map."""
    ends = sorted(served | {domain.start})
    rad = frozenset(domain.radioactive)
    out = set(ends) | {m.dst for r in served for m in domain.moves_from(r)}
    for a in ends:
        for avoid in (frozenset(), rad):
            paths = _cheapest_paths(domain, a, avoid)
            for b in ends:
                out.update(paths.get(b, ()))
    return frozenset(out)


def quota_variants(domain: Domain, rooms: frozenset[int], share: bool) -> list[tuple[tuple[int, int], ...]]:
    """The shares of a room set: every room whole, and, with ``share``, one room of the set
    served only in part (1 .. visits-1 of its visits), the rest left to another robot."""
    base = {k: domain.visits for k in rooms}
    out = [tuple(sorted(base.items()))]
    if share:
        for k in sorted(rooms):
            for q in range(1, domain.visits):
                out.append(tuple(sorted({**base, k: q}.items())))
    return out


def reachable_through(domain: Domain, rooms: frozenset[int]) -> bool:
    """Whether a robot starting in the start room can reach every room of ``rooms`` entering
    only rooms of ``rooms``."""
    seen, todo = {domain.start}, [domain.start]
    while todo:
        r = todo.pop()
        for m in domain.moves_from(r):
            if m.dst in rooms and m.dst not in seen:
                seen.add(m.dst)
                todo.append(m.dst)
    return rooms <= seen


def candidate_sets(
    domain: Domain, max_rooms: int | None = None, min_rooms: int = 1, through: bool = False
) -> list[frozenset[int]]:
    """Room sets a robot could own, of a bounded size: reachable through themselves, or any set
    when the robot may pass ``through`` other rooms."""
    ids = domain.room_ids
    top = min(len(ids), max_rooms or len(ids))
    out = []
    for k in range(min_rooms, top + 1):
        for combo in combinations(ids, k):
            s = frozenset(combo)
            if through or reachable_through(domain, s):
                out.append(s)
    return out
