"""The risk/energy trade-off: a policy per risk bound (:func:`pareto_sweep`) and Storm's own
Pareto front without the other bounds (:func:`storm_pareto`)."""

from __future__ import annotations

import numpy as np
import stormpy

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP
from assured_marl.domain import Domain
from assured_marl.synthesis.column_generation import synthesise
from assured_marl.synthesis.config import SynthesisConfig


def pareto_sweep(amdp: AMDP, c3_values, domain: Domain | None = None, config: SynthesisConfig | None = None):
    """Synthesise for each risk bound under the other bounds: a policy per point of the front.

    Returns ``(table, syntheses)``: one row per bound (``c3, feasible, energy, risk, finished,
    relaxation``) and the :class:`Synthesis` of each, so a user can pick a point and take its
    policy.
    """
    import pandas as pd

    d = domain or amdp.domain
    rows, results = [], []
    for c3 in c3_values:
        s = synthesise(amdp, config, domain=d.with_constraints(c3=float(c3)))
        results.append(s)
        v = s.verified
        rows.append(
            {
                "c3": float(c3),
                "feasible": s.feasible,
                "energy": v.energy if v else np.nan,
                "risk": v.risk if v else np.nan,
                "finished": v.finished if v else np.nan,
                "relaxation": s.relaxation if s.relaxation is not None else np.nan,
                "seconds": s.timings.get("synthesis"),
            }
        )
    return pd.DataFrame(rows), results


def storm_pareto(amdp: AMDP):
    """Storm's Pareto points of (energy, risk), both minimised, accumulated until done. Storm
    refuses a Pareto query mixed with constraints, so this front ignores C1 and C2."""
    import pandas as pd

    prop = stormpy.parse_properties(vocab.multi(vocab.total(vocab.ENERGY, "min"), vocab.total(vocab.RISK, "min")))[0]
    res = stormpy.model_checking(amdp.model, prop, environment=amdp.env)
    pts = [[float(v) for v in p] for p in res.get_under_approximation().vertices]
    return pd.DataFrame(pts, columns=["energy", "risk"]).drop_duplicates().sort_values("risk").reset_index(drop=True)
