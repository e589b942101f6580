"""Robust stage 2: guarantees for every model inside a calibration's intervals.

The interval MDP (:mod:`~assured_marl.abstraction.intervals`) has the AMDP's states and choices
and an interval for every failure probability. A guarantee is *robust* when it holds for the
worst case over every policy inside a mask (or the one policy checked) **and** over nature's
choice of every probability inside its interval. Storm computes it with robust value iteration:
``Pmin`` of finishing with nature minimising too (``UncertaintyResolutionMode.MINIMIZE``), and
``Rmax`` of risk and battery with nature maximising (``MAXIMIZE``). C2 on every run depends only
on which runs exist, so it is read from the pessimistic point model's failure-free runs.

**Synthesis.** What Storm measured (stormpy 2.0.0): interval models check ``P`` and ``R``
properties and give schedulers for ``P`` but not for rewards, and ``multi(...)`` is refused
("only supported for non-parametric sparse models"). So robust synthesis is nominal synthesis
on the *pessimistic point model* (every failure probability at its interval's upper end, every
risk at its upper bound), followed by robust verification of the policy and the mask on the
interval MDP. The point model is the interval MDP's worst model for P(finished), so C1 found
there holds robustly. Risk and battery can be worse elsewhere in the intervals (fewer failures,
longer runs), so when the robust risk of the policy or the mask breaks C3, C3 is tightened by
the excess and synthesis runs again (at most :data:`MAX_ROUNDS` rounds). The certified mask's
own certificate (largest risk of any run, union bound on failures with the upper ends) does not
depend on the probabilities, so it is robust by construction; Storm checks it anyway.

A randomised policy is a mix of plans drawn once at the start; nature may answer each plan
differently, so the mix's robust value is the weighted mean of each plan's robust value.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import stormpy

from assured_marl import vocabulary as vocab
from assured_marl.abstraction.intervals import IntervalModel, build_interval_model, pessimistic_domain
from assured_marl.abstraction.model import AMDP, CheckError, build_amdp, storm_environment
from assured_marl.abstraction.prism import DEFAULT_MAX_STATES
from assured_marl.domain import Domain
from assured_marl.learning.calibration import Calibration
from assured_marl.synthesis.column_generation import SynthesisConfig
from assured_marl.synthesis.files import bounds, worst_case_guarantee
from assured_marl.synthesis.masks import DEFAULT_MODE
from assured_marl.synthesis.pipeline import Stage2, run_stage2
from assured_marl.synthesis.verification import Values, bitvector, mix_values, restrict, worst_run_mdp

MAX_ROUNDS = 5
"""Most synthesis rounds with C3 tightened before robust synthesis reports failure."""

MARGIN = 1e-6
"""Extra tightening of C3 beyond the measured excess, so the next round lands inside the bound."""

DS = stormpy.datastructures
MODE = stormpy.UncertaintyResolutionMode


@dataclass
class RobustModels:
    """The models robust checks need.

    Attributes:
        domain: The domain with its own bounds.
        point: The pessimistic point model (an AMDP; policies and masks map onto it).
        interval: The interval MDP, with the same states and choices in the same order.
        calibration: The calibration it was built from.
    """

    domain: Domain
    point: AMDP
    interval: IntervalModel
    calibration: Calibration
    env: stormpy.Environment = field(default_factory=lambda: robust_environment())

    def check(self, formula: str, model, mode) -> float:
        """A robust check at the initial state of ``model`` (a sub-model of :attr:`interval`)."""
        props = stormpy.parse_properties(formula, self.interval.program)
        try:
            res = stormpy.model_checking(model, props[0], uncertainty_resolution_mode=mode, environment=self.env)
        except RuntimeError as exc:
            raise CheckError(f"property {formula!r}: {str(exc).strip().splitlines()[-1]}") from None
        return float(res.get_value(int(model.initial_states[0])))


def robust_environment() -> stormpy.Environment:
    """The Storm environment of robust checks: value iteration, the one method Storm has for
    interval models (asked for the default, it switches to it with a warning at every check)."""
    env = storm_environment()
    env.solver().min_max().method = stormpy.developer.MinMaxMethod.VALUE_ITERATION
    return env


def robust_models(domain: Domain, cal: Calibration, *, max_states: int | None = DEFAULT_MAX_STATES) -> RobustModels:
    """Build the pessimistic point model and the interval MDP, and check that their states and
    choices agree one to one (so a choice index means the same move in both)."""
    point = build_amdp(pessimistic_domain(domain, cal), max_states=max_states)
    interval = build_interval_model(domain, cal)
    im = interval.model
    if im.nr_states != point.model.nr_states or im.nr_choices != point.model.nr_choices:
        raise CheckError(
            f"{cal.source}: the interval MDP ({im.nr_states} states) and the point model ({point.model.nr_states}) differ"
        )
    lab = im.choice_labeling
    labels = [""] * im.nr_choices
    for name in lab.get_labels():
        for c in lab.get_choices(name):
            labels[c] = name
    if labels != point.choice_labels:
        raise CheckError(f"{cal.source}: the interval MDP's choices are not the point model's")
    return RobustModels(domain, point, interval, cal)


def transfer(src: AMDP, dst: AMDP, values: np.ndarray) -> np.ndarray:
    """A per-choice vector of ``src`` carried over to ``dst`` by (state valuation, action label).

    The nominal AMDP and the point model differ in their choices where a nominal probability is
    0 and its interval's upper end is not (a failure branch appears), so indices do not carry
    over; valuations and labels do. A variable Storm dropped from ``src`` (constant there, such
    as ``failed`` when nothing can fail) is matched at its initial value. Choices ``dst`` has
    and ``src`` lacks get 0."""
    common = [v for v in dst.variables if v in src.variables]
    if len(common) != len(src.variables):
        raise CheckError("the two models have different state variables")
    s0 = dst.initial_state
    fixed = np.ones(dst.model.nr_states, dtype=bool)
    for v, col in dst.variables.items():
        if v not in src.variables:
            fixed &= col == col[s0]
    keys = list(zip(*(dst.variables[v].tolist() for v in common)))
    state_of = {k: t for t, k in enumerate(keys) if fixed[t]}
    labels = dst.choice_labels
    index = {(int(s), labels[c]): c for c, s in enumerate(dst.choice_state)}
    out = np.zeros(dst.model.nr_choices, dtype=np.asarray(values).dtype)
    src_labels = src.choice_labels
    cols = [src.variables[v] for v in common]
    for c in np.flatnonzero(values):
        s = int(src.choice_state[c])
        t = state_of.get(tuple(int(col[s]) for col in cols))
        k = index.get((t, src_labels[c])) if t is not None else None
        if k is not None:
            out[k] = values[c]
    return out


def robust_worst_case(rm: RobustModels, allowed: np.ndarray, energy_per_run: list[float] | None = None) -> Values:
    """Worst case over every scheduler inside ``allowed`` and over nature inside the intervals.

    ``energy_per_run``, when given, is the point model's largest battery use of each robot on
    any run inside ``allowed`` (already checked by Storm: it does not depend on the
    probabilities, so it is not computed again)."""
    if len(allowed) != rm.interval.model.nr_choices:
        raise ValueError(f"allowed: {len(allowed)} choices for the interval MDP's {rm.interval.model.nr_choices}")
    # a state with no allowed choice is unrestricted, as a state a mask file does not list
    groups = rm.point.row_groups
    allowed = np.asarray(allowed, dtype=bool).copy()
    empty = np.flatnonzero(np.add.reduceat(allowed.astype(np.int64), groups[:-1]) == 0)
    for s in empty:
        allowed[groups[s] : groups[s + 1]] = True
    opts = stormpy.transformations.SubsystemBuilderOptions()
    res = stormpy.transformations.build_submodel(
        rm.interval.model,
        DS.BitVector(rm.interval.model.nr_states, True),
        bitvector(allowed),
        keep_unreachable_states=False,
        options=opts,
    )
    sub = res.model
    names = vocab.energy_rewards(rm.domain.robots)
    if energy_per_run is None:
        point_sub, _, _ = restrict(rm.point, allowed)
        runs = worst_run_mdp(point_sub, names)
        energy_per_run = [rm.point.check(vocab.total(n, "max"), runs) for n in names]
    return Values(
        finished=rm.check(vocab.reach(vocab.FINISHED, "min"), sub, MODE.MINIMIZE),
        risk=rm.check(vocab.total(vocab.RISK, "max"), sub, MODE.MAXIMIZE),
        energy=rm.check(vocab.total(vocab.ENERGY, "max"), sub, MODE.MAXIMIZE),
        energy_per_robot=[rm.check(vocab.total(n, "max"), sub, MODE.MAXIMIZE) for n in names],
        energy_per_run=list(energy_per_run),
    )


def robust_policy_values(
    rm: RobustModels, components: list[tuple[float, np.ndarray]], per_run: list[list[float]] | None = None
) -> tuple[Values, list[Values]]:
    """Robust values of a mix of policies drawn once at the start (each component's choice
    probabilities over the point model's choices): each component's worst case over nature
    (over its support, for a randomised component), and their weighted mean. ``per_run``: each
    component's battery on every run, when Storm has already checked it."""
    runs = per_run or [None] * len(components)
    each = [robust_worst_case(rm, probs > vocab.NEGLIGIBLE, r) for (_, probs), r in zip(components, runs)]
    w = np.array([c[0] for c in components], dtype=float)
    n = rm.domain.robots
    return mix_values(w, each, n), each


def best_robust(rm: RobustModels) -> dict:
    """The best robust value of each bounded quantity alone, over every scheduler (nature
    against it): what an infeasible robust problem can reach at best. As the nominal path's
    "best alone", each ignores the other bounds: the least risk alone may be 0 where a
    scheduler can wander until a fault ends the mission without entering a radioactive room."""
    m = rm.interval.model
    return {
        "finished_max": rm.check(vocab.reach(vocab.FINISHED, "max"), m, MODE.ROBUST),
        "risk_min": rm.check(vocab.total(vocab.RISK, "min"), m, MODE.ROBUST),
    }


@dataclass
class RobustStage2:
    """Robust stage 2 (see the module docstring).

    Attributes:
        models: The point model and interval MDP.
        nominal: Stage 2 on the nominal AMDP (None when not asked for).
        stage2: The last synthesis on the point model.
        policy: Robust values of the delivered policy.
        mask: Robust worst case of the delivered mask.
        bounds: The bounds the last round synthesised for (C3 tightened).
        rounds: Synthesis rounds run.
        best: Best robust values alone (when infeasible).
        timings: Seconds per step.
    """

    models: RobustModels
    nominal: Stage2 | None
    stage2: Stage2 | None = None
    policy: Values | None = None
    mask: Values | None = None
    bounds: dict = field(default_factory=dict)
    rounds: int = 0
    best: dict | None = None
    failing: list[str] = field(default_factory=list)
    timings: dict = field(default_factory=dict)

    @property
    def domain(self) -> Domain:
        """The domain with its own bounds."""
        return self.models.domain

    @property
    def feasible(self) -> bool:
        """Whether the delivered policy and mask meet C1 to C3 robustly."""
        return (
            self.policy is not None
            and self.mask is not None
            and all(self.policy.meets(self.domain).values())
            and all(self.mask.meets(self.domain).values())
        )

    @property
    def guarantee(self) -> dict | None:
        """The mask's robust worst case and C1 to C3."""
        return worst_case_guarantee(self.domain, self.mask)

    def files(self) -> dict:
        """The point model's stage-2 files, with the mask's guarantee made robust."""
        if not self.feasible:
            return {}
        from assured_marl.synthesis.mask_checks import model_fingerprint

        out = self.stage2.files()
        # the mask was synthesised on the pessimistic point model, but it is a mask of this
        # domain, robustly checked on it: it names this domain's model, or verify would refuse it
        out["mask.json"] = {
            **out["mask.json"],
            "domain_sha256": model_fingerprint(self.domain),
            "guarantee": {**self.guarantee, "robust": self.calibration_ref()},
        }
        return out

    def calibration_ref(self) -> dict:
        """Which calibration the guarantee is robust for."""
        cal = self.models.calibration
        return {"calibration": cal.source, "confidence": cal.confidence, "episodes": cal.data.get("episodes")}

    def price(self) -> dict | None:
        """The price of robustness in battery: the robust policy's expected battery on the
        nominal AMDP against the nominal policy's, and its worst case over the intervals."""
        if self.nominal is None or not self.nominal.feasible or self.stage2 is None or not self.stage2.feasible:
            return None
        from assured_marl.synthesis.policy_files import verify_components

        point, nominal_amdp = self.models.point, self.nominal.amdp
        comps = [(c.weight, transfer(point, nominal_amdp, c.probs)) for c in self.stage2.synthesis.components]
        on_nominal = verify_components(nominal_amdp, comps)[0]
        nominal = self.nominal.synthesis.verified.energy
        return {
            "nominal_policy_energy": nominal,
            "robust_policy_energy_on_nominal_model": on_nominal.energy,
            "robust_policy_energy_worst_case": self.policy.energy if self.policy else None,
            "price_energy": on_nominal.energy - nominal,
        }

    def report(self) -> dict:
        """``report.json``: nominal beside robust, the price of robustness, rounds and timings."""
        d = self.domain
        rep = {
            "domain": d.name,
            "robust": True,
            "calibration": self.calibration_ref(),
            "bounds": bounds(d),
            "synthesised_for": self.bounds,
            "rounds": self.rounds,
            "status": "optimal" if self.feasible else "infeasible",
            "model": self.models.point.summary(),
            "interval_model": self.models.interval.summary(),
            "nominal": None,
            "robust_values": {
                "policy": self.policy.as_dict() if self.policy else None,
                "policy_meets": self.policy.meets(d) if self.policy else None,
                "mask_worst_case": self.mask.as_dict() if self.mask else None,
                "mask_meets": self.mask.meets(d) if self.mask else None,
            },
            "price_of_robustness": self.price(),
            "timings": self.timings,
        }
        if self.nominal is not None:
            n = self.nominal
            rep["nominal"] = {
                "status": n.synthesis.status,
                "policy": n.synthesis.verified.as_dict() if n.synthesis.verified else None,
                "mask_worst_case": n.mask.worst.as_dict() if n.mask else None,
            }
        if self.stage2 is not None:
            rep["point_model"] = self.stage2.report()
        if not self.feasible:
            rep["infeasibility"] = {"failing": self.failing, "best_robust": self.best}
        return rep


def robust_stage2(
    domain: Domain,
    cal: Calibration,
    config: SynthesisConfig | None = None,
    *,
    mask_mode: str = DEFAULT_MODE,
    with_nominal: bool = True,
    max_states: int | None = DEFAULT_MAX_STATES,
    models: RobustModels | None = None,
) -> RobustStage2:
    """Robust synthesis: nominal synthesis on the point model, robust verification of the
    policy and the mask on the interval MDP, C3 tightened until both hold (module docstring)."""
    timings: dict = {}
    nominal = None
    if with_nominal:
        t = time.perf_counter()
        amdp = build_amdp(domain, max_states=max_states)
        timings["nominal_build"] = time.perf_counter() - t
        nominal = run_stage2(amdp, domain, config, mask_mode=mask_mode, compare_with_storm=False)
        timings["nominal_stage2"] = nominal.seconds
    t = time.perf_counter()
    rm = models or robust_models(domain, cal, max_states=max_states)
    timings["robust_build"] = time.perf_counter() - t
    out = RobustStage2(rm, nominal)
    t0 = time.perf_counter()
    asked = {b: b.bound(domain) for b in vocab.TEAM_BOUNDS}  # the bounds synthesised for, tightened each round
    for k in range(1, MAX_ROUNDS + 1):
        out.rounds = k
        out.bounds = {b.field: asked[b] for b in vocab.BOUNDS if b in asked}
        try:
            target = rm.point.domain.with_constraints(asked[vocab.C1], None, asked[vocab.C3])
        except ValueError:
            break  # a tightened bound left [0, 1]: nothing meets it
        st = run_stage2(rm.point, target, config, mask_mode=mask_mode, compare_with_storm=False)
        out.stage2 = st
        if not st.feasible or st.mask is None:
            out.policy = out.mask = None
            break
        comps = st.synthesis.components
        out.policy = robust_policy_values(
            rm, [(x.weight, x.probs) for x in comps], [x.values.energy_per_run for x in comps]
        )[0]
        # the mask is checked once the policy holds: a round that must tighten C3 anyway skips it
        policy_ok = all(out.policy.meets(domain).values())
        out.mask = robust_worst_case(rm, st.mask.allowed, st.mask.worst.energy_per_run) if policy_ok else None
        if out.feasible:
            break
        checked = [v for v in (out.policy, out.mask) if v is not None]
        short = {b: b.shortfall(b.worst(v.value_for(b) for v in checked), b.bound(domain)) for b in vocab.TEAM_BOUNDS}
        if all(s <= vocab.TOLERANCE for s in short.values()):
            break  # C2 fails robustly: tightening C1 or C3 cannot help
        for b, s in short.items():
            if s > vocab.TOLERANCE:
                asked[b] = b.tightened(asked[b], s, MARGIN)
    timings["robust_stage2"] = time.perf_counter() - t0
    if nominal is not None:
        timings["robust_over_nominal"] = timings["robust_stage2"] / max(nominal.seconds, 1e-9)
    if not out.feasible:
        out.failing = _failing(out)
        out.best = best_robust(rm)
    out.timings = timings
    return out


def _failing(out: RobustStage2) -> list[str]:
    """The bounds the robust result breaks (or, when synthesis found nothing, those the point
    model's diagnosis names)."""
    d = out.domain
    checked = [v for v in (out.policy, out.mask) if v is not None]
    if checked:
        meets: dict[str, bool] = {}
        for v in checked:
            for k, ok in v.meets(d).items():
                meets[k] = meets.get(k, True) and ok
        return [k for k, ok in meets.items() if not ok]
    info = (out.stage2.synthesis.infeasibility or {}) if out.stage2 is not None else {}
    return list(info.get("failing", [])) or ["C1", "C3"]
