"""How the cost grows with the team and the map: the joint (monolithic) model, Storm's symbolic
engine, and the compositional path, measured side by side.

Each ``measure_*`` function returns one plain row; ``make bench`` runs each in a fresh process,
so that its peak memory is its own.
"""

from __future__ import annotations

import resource
import time

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import build_amdp, parse_program
from assured_marl.abstraction.prism import to_prism
from assured_marl.domain import Domain
from assured_marl.synthesis.composition import WORKERS, compose
from assured_marl.synthesis.pipeline import composition_limits, run_stage2
from assured_marl.synthesis.result import Stage2Result


def peak_rss_gb() -> float:
    """Peak resident memory of this process so far, in GB (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


def measure_team(base: Domain, robots: int) -> dict:
    """The joint AMDP for ``robots`` robots: sparse build, then stage 2 with its mask checked by
    Storm, as on the compositional path."""

    d = base.with_(robots=robots)
    amdp = build_amdp(d)
    row = {"path": "monolithic", "robots": robots, "rooms": len(d.rooms), **amdp.summary()}
    t = time.perf_counter()
    st = run_stage2(amdp, d, compare_with_storm=False)
    row["stage2_s"] = time.perf_counter() - t
    row["synthesis_s"] = st.timings.get("synthesis")
    row["mask_s"] = sum(st.mask.timings.values()) if st.mask else None
    return {**row, **_result_columns(st)}


def _result_columns(result: Stage2Result) -> dict:
    """The columns every stage-2 row has, whichever path gave ``result``."""
    return {"feasible": result.feasible, "energy": result.energy, "mask_ok": result.mask_ok, "peak_gb": peak_rss_gb()}


def measure_symbolic(d: Domain) -> dict:
    """Storm's symbolic (dd) engine: build and a qualitative check (P>0 of finishing)."""
    import stormpy

    prog = parse_program(to_prism(d)).substitute_constants().substitute_formulas()
    t = time.perf_counter()
    model = stormpy.build_symbolic_model(prog)
    build = time.perf_counter() - t
    prop = stormpy.parse_properties(vocab.possibly(vocab.FINISHED), prog)[0]
    t = time.perf_counter()
    stormpy.model_checking(model, prop, only_initial_states=True)
    return {
        "path": "symbolic (dd)",
        "robots": d.robots,
        "rooms": len(d.rooms),
        "states": model.nr_states,
        "transitions": model.nr_transitions,
        "build_seconds": build,
        "qualitative_s": time.perf_counter() - t,
        "peak_gb": peak_rss_gb(),
    }


def measure_composition(d: Domain, workers: int = WORKERS, cache: bool = False) -> dict:
    """The compositional path: shares, assignment, plans and per-robot masks checked by Storm.
    A measurement runs the search (``cache=False``); a caller that wants only the team may take
    it from the search cache (:mod:`~assured_marl.synthesis.search_cache`), and the row's
    ``stage2_s`` then times no search.

    The row's ``report`` is the compositional ``report.json`` (what
    :func:`assured_marl.plots.figure_work_split` draws) and its ``result`` the
    :class:`~assured_marl.synthesis.composition.Composition` itself, for a caller that goes on
    to learn on the plant; drop both before writing CSV.
    """

    t = time.perf_counter()
    comp = compose(d, workers=workers, cache=cache, **composition_limits(d))
    return {
        "path": "compositional",
        "robots": d.robots,
        "rooms": len(d.rooms),
        "states": sum(p.amdp.model.nr_states for p in comp.parts),
        "sets": comp.sets,
        "options": comp.options,
        "stage2_s": time.perf_counter() - t,
        "energy_max": comp.values.get("energy_max"),
        "working_robots": len(comp.parts),
        **_result_columns(comp),
        **_lp_gap(comp),
        "report": comp.report(),
        "result": comp,
    }


def _lp_gap(comp) -> dict:
    """Column generation's LP bound (its relaxation over the shares found) and how far above it
    the team's energy is; empty where the shares were enumerated."""
    lp = (comp.column_generation or {}).get("lp_value")
    if lp is None or comp.energy is None:
        return {}
    return {"lp_bound": lp, "lp_gap": comp.energy / lp - 1.0}
