"""Why stage 2 found no policy: which bounds cannot be met, alone or together (Storm's queries)."""

from __future__ import annotations

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP
from assured_marl.domain import Domain


def diagnose_infeasibility(amdp: AMDP, d: Domain) -> dict:
    """Which bounds cannot be met together, and the best value each can reach alone (Storm)."""
    c, b = d.constraints, d.energy_budget
    n = d.robots
    best = {
        "C1": {
            "bound": c.c1_finished,
            "best": amdp.check(vocab.reach(vocab.FINISHED, "max")),
            "query": vocab.reach(vocab.FINISHED, "max"),
        },
        "C3": {
            "bound": c.c3_risk,
            "best": amdp.check(vocab.total(vocab.RISK, "min")),
            "query": vocab.total(vocab.RISK, "min"),
        },
    }
    for i in range(1, n + 1):
        q = vocab.total(vocab.energy_reward(i), "min")
        best[f"C2_{i}"] = {"bound": b, "best": amdp.check(q), "query": q}
    # best each can reach while C1 holds (alone, the minima above are met by failing at once)
    if vocab.C1.met(d, best["C1"]["best"]):
        q = vocab.multi(vocab.total(vocab.RISK, "min"), vocab.at_least_reach(c.c1_finished))
        best["C3"]["best_given_C1"] = amdp.check(q)
        for i in range(1, n + 1):
            q = vocab.multi(vocab.total(vocab.energy_reward(i), "min"), vocab.at_least_reach(c.c1_finished))
            best[f"C2_{i}"]["best_given_C1"] = amdp.check(q)
    failing = [k for k, v in best.items() if not _reachable(k, v)]
    if not failing:
        # each bound can be met alone (given C1): the conflict is between them
        failing = [k for k in best if k != "C1" and not _feasible_without(amdp, d, k)]
        failing = failing or ["C1", "C2", "C3"]
        kind = "together"
    else:
        kind = "alone"
    return {"failing": failing, "kind": kind, "best": best}


def _reachable(key: str, v: dict) -> bool:
    best = v.get("best_given_C1", v["best"])
    return bool(vocab.bound_of(key).holds(best, v["bound"]))


def _feasible_without(amdp: AMDP, d: Domain, key: str) -> bool:
    """Storm's achievability query with every bound but ``key`` (``key`` alone removed)."""
    c, b = d.constraints, d.energy_budget
    parts = [vocab.at_least_reach(c.c1_finished)] if key != "C1" else []
    if key != "C3":
        parts.append(vocab.at_most_total(vocab.RISK, c.c3_risk))
    parts += [vocab.at_most_total(vocab.energy_reward(i), b) for i in range(1, d.robots + 1) if key != f"C2_{i}"]
    return bool(amdp.check(vocab.multi(*parts))) if len(parts) > 1 else True
