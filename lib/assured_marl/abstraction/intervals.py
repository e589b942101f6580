"""The AMDP as an interval MDP, from a calibration, and its pessimistic point model.

A calibration (:mod:`~assured_marl.learning.calibration`) gives, at a stated simultaneous
confidence, an interval ``[f_lo, f_hi]`` for each move's navigation-fault probability, an
interval ``[d_lo, d_hi]`` for each Table-1 row's damage probability, and an upper bound
``r_hi`` of each row's mean risk. The interval MDP has the AMDP's states and choices; only the
numbers change.

**Transitions.** Every command of the AMDP has two branches: the mission fails, or the move
succeeds. The simulator draws a fault, and damage only when there was none, so a pass fails with
``1 - (1 - f)(1 - d)``, increasing in both. The interval of a command's failure branch is
``[1 - (1 - f_lo)(1 - d_lo), min(1, f_hi + d_hi)]`` (the upper end is the AMDP's own sum, which
over-approximates the simulator's), and its success branch gets the complement. Whenever each
true rate lies in its interval, the simulator's probabilities lie in these, so Storm's robust
value over the interval MDP bounds the simulator's.

**Rewards, and why they are point values.** Storm's interval models take interval
*probabilities*; their rewards are numbers. Each reward is a worst case by itself:

* *battery* (``energy``, ``energy_i``): the AMDP already charges every move its worst-case use,
  and the calibration reports the largest use seen against it (never above it in the simulator:
  a draw is capped at the worst case). C2 on every run depends only on which runs are possible,
  not on their probabilities, so it is the same on the interval MDP as on the AMDP;
* *risk*: a pass's risk in the simulator is ``risk x T / time`` for a random exposure time ``T``,
  and damage is a hazard on the same ``T``. The calibration measures damage directly (a
  Bernoulli count per pass, so the exposure time's distribution enters only through the
  counted damage rate) and bounds the mean risk of each row from above (``r_hi``). The expected
  total risk is linear and increasing in each pass's reward for fixed transition
  probabilities, so its maximum over rewards in ``[0, r_hi]`` is reached at ``r_hi`` for every
  choice of nature: the interval MDP's risk reward is ``r_hi``, and nature still chooses the
  failure probabilities (for risk, the lowest ones, which let a run collect more passes).
* *fail* (the union-bound certificate of masks): the upper end, ``min(1, f_hi + d_hi)``.

**The pessimistic point model** (:func:`pessimistic_domain`) is the AMDP with every failure
probability at its upper end and every risk at ``r_hi``. It is one of the interval MDP's models,
and it is the worst one for P(finished): a failure is absorbing and never finished, so the
probability of finishing decreases in every failure probability, and the minimum over the
intervals is at the upper ends, for every scheduler at once. So the robust P(finished) of any
policy or mask equals its value on the point model; robust risk and expected battery are at
least the point model's (nature lowers failures to lengthen runs), and Storm computes them on
the interval MDP.

**Storm features needed**: the interval value type (``stormpy.build_model[stormpy.Interval]``,
sparse engine only) and robust value iteration (``uncertainty_resolution_mode``). Neither PRISM
4.x nor Storm's symbolic engines read the interval file.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from fractions import Fraction

import stormpy

from assured_marl.abstraction.prism import Command, _frac, to_prism
from assured_marl.domain import Domain, Exposure, Move, exact
from assured_marl.errors import CalibrationError
from assured_marl.learning.calibration import Calibration

FEATURES = (
    "// Storm features needed: interval probabilities [lo,hi] (stormpy.build_model[stormpy.Interval],",
    "// sparse engine only) and robust value iteration (uncertainty_resolution_mode MINIMIZE/MAXIMIZE/ROBUST).",
    "// Neither PRISM 4.x nor Storm's dd/hybrid engines read this file.",
)


@dataclass(frozen=True)
class PessimisticDomain(Domain):
    """A domain whose failure probabilities are a calibration's upper ends and whose risks are
    its upper bounds (see the module docstring). The PRISM writer asks the domain for every
    probability, so this is the whole change."""

    fault_upper: tuple[tuple[str, Fraction], ...] = ()
    damage_upper: tuple[tuple[tuple, Fraction], ...] = ()

    def fault_probability(self, move: Move) -> Fraction:
        """The upper end of the move's fault interval."""
        return dict(self.fault_upper)[move.stem]

    def damage_probability(self, exposure: Exposure) -> Fraction:
        """The upper end of the row's damage interval, capped so a pass fails with at most 1."""
        key = (exposure.room, exposure.entry, exposure.exit)
        worst_fault = max(
            (self.fault_probability(m) for m in self.moves if m.src == exposure.room and m.via == exposure.exit),
            default=Fraction(0),
        )
        return min(dict(self.damage_upper)[key], 1 - worst_fault)


DENOMINATOR = 10**12
"""Interval ends are rounded outwards to this denominator: exact products of the calibration's
fractions would overflow the 64-bit integers of Storm's PRISM parser."""


LOWEST = Fraction(1, DENOMINATOR)
"""The smallest lower end of a failure interval. Storm's robust value iteration for reachability
requires every interval to keep its branch (graph preservation: a lower end above 0), so a
failure that was never seen gets ``[1e-12, hi]``, not ``[0, hi]``. Nature's lowest failure is
then 1e-12 instead of 0, which changes a robust risk or battery value by under 1e-12 x its
value per move: far below :data:`~assured_marl.vocabulary.TOLERANCE`."""


def _decimal(x) -> Fraction:
    """A float as the decimal it prints as (``0.02`` is 1/50, not the nearest binary fraction)."""
    return x if isinstance(x, Fraction) else exact(x)


def _down(x) -> Fraction:
    return Fraction(math.floor(_decimal(x) * DENOMINATOR), DENOMINATOR)


def _up(x) -> Fraction:
    return Fraction(math.ceil(_decimal(x) * DENOMINATOR), DENOMINATOR)


def _upper_risks(domain: Domain, cal: Calibration) -> tuple[Exposure, ...]:
    out = []
    for e in domain.exposures:
        key = (e.room, e.entry, e.exit)
        up = cal.risk_upper[key]
        if up is None:
            raise CalibrationError(
                f"{cal.source}: passes (room {e.room}, entry {e.entry}, exit {e.exit}): too few passes seen to bound "
                "its mean risk; calibrate with more episodes"
            )
        out.append(Exposure(e.room, e.entry, e.exit, e.time, float(_up(up))))
    return tuple(out)


def with_nominal(domain: Domain, cal: Calibration) -> tuple[Calibration, list[str]]:
    """The calibration with each interval widened, where it must be, to hold the domain's own
    rate: ``[min(lo, nominal), max(hi, nominal)]``, and each risk bound raised to the domain's
    risk. Returns it and a line for each entry widened.

    An interval that leaves out the domain's rate (a simulator measured as safer than the domain
    file says, or an edited file) would let a robust check come out more optimistic than the
    nominal one: the hull keeps every robust value at least as pessimistic as both."""
    widened = []

    def hull(what: str, iv: tuple, nominal: Fraction) -> tuple:
        lo, hi = iv
        if lo <= nominal <= hi:
            return iv
        widened.append(f"{what} [{float(lo):.4g}, {float(hi):.4g}] to hold {float(nominal):.4g}")
        return (min(lo, nominal), max(hi, nominal))

    fault = dict(cal.fault)
    for m in domain.moves:
        fault[m.stem] = hull(f"move {m.stem}: fault", fault[m.stem], domain.fault_probability(m))
    damage, risk = dict(cal.damage), dict(cal.risk_upper)
    for e in domain.exposures:
        key = (e.room, e.entry, e.exit)
        damage[key] = hull(f"pass {key}: damage", damage[key], domain.damage_probability(e))
        if risk[key] is not None and risk[key] < e.risk:
            widened.append(f"pass {key}: risk bound {risk[key]:.4g} to the domain's {e.risk:.4g}")
            risk[key] = e.risk
    return dataclasses.replace(cal, fault=fault, damage=damage, risk_upper=risk), widened


def pessimistic_domain(domain: Domain, cal: Calibration) -> PessimisticDomain:
    """The AMDP's domain with the calibration's upper ends (the module docstring says why),
    each interval first widened to hold the domain's own rate (:func:`with_nominal`)."""
    cal = with_nominal(domain, cal)[0]
    fields = {f: getattr(domain, f) for f in Domain.__dataclass_fields__}
    fields["exposures"] = _upper_risks(domain, cal)
    fields["fault_upper"] = tuple((s, _up(hi)) for s, (_lo, hi) in sorted(cal.fault.items()))
    fields["damage_upper"] = tuple((k, _up(hi)) for k, (_lo, hi) in sorted(cal.damage.items()))
    return PessimisticDomain(**fields)


def failure_interval(cal: Calibration, c: Command) -> tuple[Fraction, Fraction]:
    """The interval of a command's failure branch (see the module docstring). ``c`` is a command
    of the pessimistic point model, whose failure probability is the interval's upper end."""
    f_lo = _down(cal.fault[c.move.stem][0])
    d_lo = Fraction(0) if c.entry is None else _down(cal.damage[(c.move.src, c.entry, c.move.via)][0])
    return min(c.p_fail, max(LOWEST, _down(1 - (1 - f_lo) * (1 - d_lo)))), c.p_fail


def to_interval_prism(domain: Domain, cal: Calibration) -> str:
    """The interval MDP as PRISM text: ``[lo,hi]:(failed'=true) + [1-hi,1-lo]:(update)``, with
    the pessimistic point model's rewards, and a header naming the Storm features it needs.
    Each interval is first widened to hold the domain's own rate (:func:`with_nominal`)."""
    cal = with_nominal(domain, cal)[0]
    point = pessimistic_domain(domain, cal)

    def branches(c: Command) -> str:
        lo, hi = failure_interval(cal, c)
        if hi == 0:
            return c.update
        return f"[{_frac(lo)},{_frac(hi)}]:(failed'=true) + [{_frac(1 - hi)},{_frac(1 - lo)}]:{c.update}"

    lines = to_prism(point, branches).split("\n")
    header = [
        f"// Interval MDP: the AMDP's probabilities as intervals from the calibration {cal.source}",
        f"// (simultaneous confidence {cal.confidence:g}); rewards are the pessimistic point model's.",
        *FEATURES,
    ]
    return "\n".join(lines[:3] + header + lines[3:])


@dataclass
class IntervalModel:
    """The interval MDP built by Storm.

    Attributes:
        prism: Its PRISM text.
        program: The parsed program.
        model: Storm's ``SparseMdp`` over intervals.
        build_seconds: Wall time of parsing and building.
    """

    prism: str
    program: stormpy.PrismProgram
    model: object
    build_seconds: float

    def summary(self) -> dict:
        """States, choices and transitions."""
        m = self.model
        return {
            "states": m.nr_states,
            "choices": m.nr_choices,
            "transitions": m.nr_transitions,
            "build_seconds": round(self.build_seconds, 3),
        }


def build_interval_model(domain: Domain, cal: Calibration, *, prism_text: str | None = None) -> IntervalModel:
    """Build the interval MDP with Storm's sparse engine (choice labels and state valuations
    kept, so masks and policies map onto it by valuation and label)."""
    from assured_marl.abstraction.model import parse_program

    text = prism_text if prism_text is not None else to_interval_prism(domain, cal)
    t0 = time.perf_counter()
    program = parse_program(text)
    opts = stormpy.BuilderOptions(build_full=True)
    model = stormpy.build_model[stormpy.Interval](program, options=opts)
    return IntervalModel(text, program, model, time.perf_counter() - t0)
