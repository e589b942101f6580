"""The interactive explorer of ``04_explorer.ipynb``: ipywidgets over the same library calls and
plot functions that ``make figures`` uses.

Panel 1: sliders for C1, C2 and C3 re-synthesise the policy (on *Synthesise*) and update the
table of values and its point on the Pareto front. Panel 2: sliders for alpha, gamma, epsilon
and the number of episodes rerun a short learning run (on *Learn*) and its plots.

Callbacks write into ``Output`` widgets, so errors show up under the panel instead of vanishing.
The callbacks are plain methods, so tests can drive them headless.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from assured_marl import plots
from assured_marl.abstraction.model import AMDP
from assured_marl.domain import Domain
from assured_marl.learning.experiments import ExperimentConfig, run_experiment
from assured_marl.learning.q_learning import QConfig
from assured_marl.synthesis.masks import mask_to_json
from assured_marl.synthesis.pareto import pareto_sweep
from assured_marl.synthesis.pipeline import Stage2, run_stage2

_Q = QConfig()  # the sliders start at the paper's values
_WIDE = {"description_width": "initial"}


def _slider(value, lo, hi, step, description: str, *, style: dict | None = _WIDE, kind=None):
    """A slider that acts on release (each change reruns Storm or the learners)."""
    import ipywidgets as w  # optional: only the explorer needs it

    kind = kind or w.FloatSlider
    extra = {"style": style} if style else {}
    return kind(value=value, min=lo, max=hi, step=step, description=description, continuous_update=False, **extra)


class Explorer:
    """Both panels; ``widget`` is the box to display.

    Attributes:
        last_stage2: The latest synthesis (None before the first run or when it failed).
        last_learning: The latest learning results table.
    """

    def __init__(self, amdp: AMDP, sweep: pd.DataFrame | None = None, *, seeds: int = 3, workers: int = 1):
        import ipywidgets as w

        self.amdp = amdp
        self.domain: Domain = amdp.domain
        self.sweep = sweep
        self.seeds = seeds
        self.workers = workers
        c = self.domain.constraints
        self.c1 = _slider(c.c1_finished, 0.5, 0.95, 0.01, "C1: P(finished) >=")
        self.c2 = _slider(c.c2_battery, 0.0, 0.7, 0.01, "C2: battery left >=")
        self.c3 = _slider(c.c3_risk, 0.05, 0.3, 0.005, "C3: risk <=")
        self.synth_button = w.Button(description="Synthesise", button_style="primary")
        self.synth_out = w.Output()
        self.alpha = _slider(_Q.alpha, 0.05, 1.0, 0.05, "alpha", style=None)
        self.gamma = _slider(_Q.gamma, 0.0, 0.99, 0.01, "gamma", style=None)
        self.epsilon = _slider(_Q.epsilon, 0.0, 1.0, 0.05, "epsilon", style=None)
        self.episodes = _slider(30, 5, _Q.episodes, 5, "episodes", style=None, kind=w.IntSlider)
        self.learn_button = w.Button(description="Learn", button_style="primary")
        self.learn_out = w.Output()
        self.synth_button.on_click(lambda _b: self.on_synthesise())
        self.learn_button.on_click(lambda _b: self.on_learn())
        self.last_stage2: Stage2 | None = None
        self.last_learning: pd.DataFrame | None = None
        self.status = w.HTML("")
        self.widget = w.VBox(
            [
                w.HTML("<b>Constraints: re-synthesise and re-verify with Storm</b>"),
                self.c1,
                self.c2,
                self.c3,
                self.synth_button,
                self.status,
                self.synth_out,
                w.HTML("<b>Learning inside the current mask</b>"),
                w.HBox([self.alpha, self.gamma]),
                w.HBox([self.epsilon, self.episodes]),
                self.learn_button,
                self.learn_out,
            ]
        )

    def bounds_domain(self) -> Domain:
        """The domain with the sliders' bounds."""
        return self.domain.with_constraints(self.c1.value, self.c2.value, self.c3.value)

    def on_synthesise(self) -> Stage2 | None:
        """Run stage 2 with the sliders' bounds and show Table 2 and the mask."""
        from IPython.display import display

        self.synth_out.clear_output(wait=True)
        with self.synth_out:
            st = run_stage2(self.amdp, self.bounds_domain(), compare_with_storm=False)
            self.last_stage2 = st if st.synthesis.feasible else None
            if not st.synthesis.feasible:
                info = st.synthesis.infeasibility or {}
                self.status.value = (
                    f"infeasible: {', '.join(info.get('failing', []))} cannot be met {info.get('kind', '')}"
                )
                print(self.status.value)
                display(pd.DataFrame(info.get("best", {})).T)
                return None
            v = st.synthesis.verified
            self.status.value = f"energy {v.energy:.4g}, risk {v.risk:.4g}, P(finished) {v.finished:.4g}; mask: {st.mask.freedom['with_choice'] if st.mask else 0} states with a choice"
            display(st.table())
            if self.sweep is not None:
                fig, ax = plt.subplots(figsize=(5, 3.2))
                plots.pareto_front(self.sweep, ax=ax)
                ax.plot([v.risk], [v.energy], marker="*", markersize=13, color="#ff7f0e", label="this policy")
                ax.legend(fontsize=7)
                plt.show()
        return st

    def on_learn(self) -> pd.DataFrame | None:
        """Run a short constrained and unconstrained learning and plot it."""
        self.learn_out.clear_output(wait=True)
        with self.learn_out:
            if self.last_stage2 is None:
                self.on_synthesise()
            if self.last_stage2 is None or self.last_stage2.mask is None:
                print("no verified mask for these bounds: synthesise a feasible policy first")
                return None
            cfg = ExperimentConfig(
                seeds=self.seeds,
                q=QConfig(
                    alpha=self.alpha.value,
                    gamma=self.gamma.value,
                    epsilon=self.epsilon.value,
                    episodes=int(self.episodes.value),
                ),
                evaluation_episodes=0,
            )
            mask = mask_to_json(self.amdp, self.last_stage2.mask)
            learning, _ = run_experiment(self.last_stage2.domain, cfg, mask, workers=self.workers)
            self.last_learning = learning
            d = self.last_stage2.domain
            fig, axes = plt.subplots(2, d.robots + 1, figsize=(3.4 * (d.robots + 1), 5), squeeze=False)
            plots.figure_3_battery(learning, d, axes=axes[:, : d.robots])
            plots.figure_4_risk(learning, d, axes=axes[:, d.robots])
            fig.tight_layout()
            plt.show()
            print(
                learning.groupby("condition")[["c1_ok", "c2_ok", "c3_ok", "battery_min", "joint_risk"]]
                .mean()
                .round(3)
                .to_string()
            )
        return self.last_learning


def explorer_sweep(amdp: AMDP, points: int = 6) -> pd.DataFrame:
    """The Pareto sweep the explorer draws its front from."""

    table, _ = pareto_sweep(amdp, np.linspace(0.1, 0.24, points))
    return table
