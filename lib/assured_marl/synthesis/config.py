"""How stage 2 synthesises, importable without Storm: the command line builds its flags from it
(:mod:`assured_marl.config_help`)."""

from __future__ import annotations

from dataclasses import dataclass

from assured_marl.config_help import documented, option

METHODS = ("colgen", "lp")
"""Column generation with Storm pricing, or the full occupation-measure LP."""


@documented
@dataclass(frozen=True)
class SynthesisConfig:
    """How to synthesise."""

    method: str = option("colgen", help="``colgen`` (column generation with Storm pricing) or ``lp`` (the full LP).")
    risk_weight: float = option(0.0, help="Weight of expected risk in the objective, added to expected energy.")
    per_run_battery: bool = option(
        True,
        help="Make C2 hold on every run, not only in expectation, and C1 hold for every plan of the mix "
        "(colgen only: the LP's randomised policy is reported with both readings).",
    )
    max_iterations: int = option(200, help="Cap on pricing rounds.")
    tolerance: float = option(1e-7, help="Reduced-cost tolerance that ends column generation.")
