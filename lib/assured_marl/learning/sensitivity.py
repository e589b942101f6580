"""How much the headline numbers depend on the calibration: stage 2 and learning, rerun on a
domain with other hazards (notebook 03's last table)."""

from __future__ import annotations

import pandas as pd

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.model import AMDP, build_amdp
from assured_marl.domain import Domain
from assured_marl.learning.analysis import claims, first_episode_column, mask_freedom_in_simulator
from assured_marl.learning.baselines import BASELINES
from assured_marl.learning.comparison import final_policies, improvements
from assured_marl.learning.configs import CONDITIONS
from assured_marl.learning.experiments import ExperimentConfig, run_experiment
from assured_marl.synthesis.pipeline import Stage2, run_stage2

CLAIM_COLUMNS = ("(a/b) breaks C2", "(a/b) mean joint risk", "(d) gain", "(d) gain, 95% low", "(d) gain, 95% high")


def headline(
    domain: Domain,
    cfg: ExperimentConfig,
    *,
    freedom_episodes: int,
    seed: int,
    workers: int = 1,
    amdp: AMDP | None = None,
    stage2: Stage2 | None = None,
    learning: pd.DataFrame | None = None,
    evaluation: pd.DataFrame | None = None,
    freedom: pd.DataFrame | None = None,
) -> dict:
    """The headline numbers of one calibration on the joint model; what is given is reused.

    Pmax(F finished), the plans' P(finished), the mask's worst case, each robot's choice share in
    the simulator, claims (a) to (d) for both conditions, and, when ``cfg`` runs baselines, the
    constrained final policies' improvement over each on mission time and average idleness
    (:func:`~assured_marl.learning.comparison.improvement`).
    """
    amdp = amdp or build_amdp(domain)
    stage2 = stage2 or run_stage2(amdp, domain, compare_with_storm=False)
    row = {"Pmax(F finished)": amdp.check(vocab.reach(vocab.FINISHED, "max")), "feasible": stage2.feasible}
    if stage2.mask is None:
        return row
    mask = stage2.mask_json()
    if freedom is None:
        freedom = mask_freedom_in_simulator(domain, mask, episodes=freedom_episodes, seed=seed)
    if learning is None:
        plan = stage2.plan_mask_json() if "plan" in cfg.conditions else None
        learning, evaluation = run_experiment(domain, cfg, mask, plan=plan, workers=workers)
    c = claims(learning[learning.condition.isin(CONDITIONS)], domain).set_index("condition")
    row["plans' P(finished)"] = [round(x.values.finished, 4) for x in stage2.synthesis.components]
    row["mask worst P(finished)"] = stage2.mask.worst.finished
    row["mask worst risk"] = stage2.mask.worst.risk
    row.update({f"choice share {r}": v for r, v in zip(freedom.robot, freedom["choice share"])})
    first = first_episode_column(domain)
    for cond in c.index:
        for k in (*CLAIM_COLUMNS[:2], first, *CLAIM_COLUMNS[2:]):
            row[f"{cond}: {k}"] = c.loc[cond, k]
    if evaluation is not None and len(evaluation):
        final = final_policies(evaluation, domain).set_index("condition")
        for cond in [k for k in ("constrained", "shielded", "unconstrained") if k in final.index]:
            for k in ("breaks C2", "mean risk", "mean risk, 95% high", "finished", "mission_time", "avg_idleness"):
                row[f"{cond} final: {k}"] = final.loc[cond, k]
        for r in improvements(evaluation, "constrained", BASELINES).to_dict("records"):
            name = f"constrained vs {r['baseline']}: {r['measure']}"
            row[f"{name} improvement"] = r.get("improvement")
            row[f"{name} 95% low"] = r.get("improvement, 95% low")
            row[f"{name} 95% high"] = r.get("improvement, 95% high")
    return row
