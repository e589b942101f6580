"""Hypothesis strategies: random small patrol domains."""

from __future__ import annotations

from hypothesis import strategies as st

from .conftest import domain_from


@st.composite
def small_domains(draw):
    n = draw(st.integers(2, 4))
    rooms = [{"id": i, "name": f"room{i}", "x": float(i), "y": 0.0} for i in range(n)]
    routes = [
        {
            "from": draw(st.integers(0, i - 1)),
            "to": i,
            "via": f"H{i}",
            "length": draw(st.sampled_from([2.0, 5.0, 10.0])),
            "energy": draw(st.sampled_from([0.5, 1.0, 2.5])),
        }
        for i in range(1, n)
    ]
    if n > 2 and draw(st.booleans()):
        routes.append({"from": 0, "to": n - 1, "via": "Z", "length": 7.0, "energy": 1.5})
    rad = draw(st.sampled_from([None] + list(range(1, n))))
    if rad is not None:
        halls = sorted({r["via"] for r in routes if rad in (r["from"], r["to"])})
        rooms[rad]["radioactive"] = True
        rooms[rad]["exposure"] = [
            {"entry": a, "exit": b, "time": 30, "risk": draw(st.sampled_from([0.0, 0.05, 0.1]))}
            for a in halls
            for b in halls
        ]
    return domain_from(
        {
            "name": "random",
            "rooms": rooms,
            "routes": routes,
            "robots": {"count": draw(st.integers(1, 2)), "start": 0, "battery": 10.0},
            "mission": {"visits": draw(st.integers(1, 2))},
            "faults": {"navigation_per_metre": draw(st.sampled_from([0.0, 0.001])), "damage_per_risk": 1.0},
            "constraints": {
                "c1_finished": draw(st.sampled_from([0.5, 0.8, 0.95])),
                "c2_battery": draw(st.sampled_from([0.0, 0.35, 0.6])),
                "c3_risk": draw(st.sampled_from([0.05, 0.2])),
            },
        }
    )
