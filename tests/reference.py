"""An independent enumeration of the AMDP's reachable states, written from the documented
semantics in ``abstraction.py`` (not from its code), used to check the PRISM export's size."""

from __future__ import annotations

from collections import deque


def reachable_states(d) -> set[tuple]:
    V, rad, n = d.visits, set(d.radioactive), d.robots
    ids = d.room_ids
    hall = {h: i + 1 for i, h in enumerate(d.hallways)}
    pos = {k: i for i, k in enumerate(ids)}

    def finished(s):
        rooms, visits, _e, _f = s
        return all(v == V for v in visits) and not any(r in rad for r in rooms)

    def moves(s):
        # every move of the map is enabled in every state; a move into a finished room is a pass
        rooms, visits, entries, failed = s
        out = []
        for i in range(n):
            for m in d.moves_from(rooms[i]):
                if m.src in rad:
                    ex = [
                        e
                        for e in d.exposures
                        if (e.room, e.entry, e.exit) == (m.src, d.hallways[entries[i] - 1], m.via)
                    ]
                    p_fail = d.fault_probability(m) + d.damage_probability(ex[0])
                else:
                    p_fail = d.fault_probability(m)
                r2, v2, e2 = list(rooms), list(visits), list(entries)
                r2[i] = m.dst
                v2[pos[m.dst]] = min(v2[pos[m.dst]] + 1, V)
                e2[i] = hall[m.via] if m.dst in rad else 0
                if p_fail > 0:
                    out.append((rooms, visits, entries, True))
                if p_fail < 1:
                    out.append((tuple(r2), tuple(v2), tuple(e2), False))
        return out

    init = ((d.start,) * n, (0,) * len(ids), (0,) * n, False)
    seen = {init}
    todo = deque([init])
    while todo:
        s = todo.popleft()
        if s[3] or finished(s):
            continue
        nxt = moves(s) or [(s[0], s[1], s[2], True)]  # stuck
        for t in nxt:
            if t not in seen:
                seen.add(t)
                todo.append(t)
    return seen
