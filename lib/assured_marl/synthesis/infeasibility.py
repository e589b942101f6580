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
    _least_battery_to_finish(amdp, d, best)
    failing = [k for k, v in best.items() if not _reachable(k, v)]
    if not failing:
        # each bound can be met alone (given C1): the conflict is between them
        failing = [k for k in best if k != "C1" and not _feasible_without(amdp, d, k)]
        failing = failing or ["C1", "C2", "C3"]
        kind = "together"
    elif any(not vocab.bound_of(k).holds(best[k]["best"], best[k]["bound"]) for k in failing):
        kind = "alone"
    else:  # met alone (by failing at once, or doing nothing), not while the mission is finished
        kind = "while C1 holds"
    return {"failing": failing, "kind": kind, "best": best}


def _least_battery_to_finish(amdp: AMDP, d: Domain, best: dict) -> None:
    """Add to each ``C2_i`` the least battery robot ``i``, and the team, use on any run that
    finishes the mission (shortest paths on the model whose every branch is a choice). Alone,
    C2's least is 0, met by doing nothing: a finishing run is what C2 must be met on."""
    from assured_marl.synthesis.verification import worst_run_mdp

    names = [vocab.ENERGY] + [vocab.energy_reward(i) for i in range(1, d.robots + 1)]
    runs = worst_run_mdp(amdp.model, names)

    def least(name: str) -> float:
        return amdp.check(f'R{{"{name}"}}min=? [F "{vocab.FINISHED}"]', model=runs)

    team = least(vocab.ENERGY)
    for i in range(1, d.robots + 1):
        best[f"C2_{i}"]["least_on_a_finishing_run"] = least(vocab.energy_reward(i))
        best[f"C2_{i}"]["team_least_on_a_finishing_run"] = team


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
