"""The command line's side of calibration and robust checks (``calibrate``, ``abstract
--intervals``, ``synthesise --robust``, ``verify --robust``), kept out of ``cli.py`` so that
the commands there stay as they were."""

from __future__ import annotations

import argparse
from pathlib import Path

from assured_marl.domain import Domain

EXIT_INFEASIBLE = 2


def calibrate_command(args: argparse.Namespace, d: Domain) -> int:
    """``assured-marl calibrate DOMAIN -o CAL.json``."""
    from assured_marl.cli import _at_least, _finite
    from assured_marl.errors import UsageError
    from assured_marl.learning.calibration import CalibrationConfig, calibrate, write_calibration
    from assured_marl.learning.experiments import quiet_by_default

    _at_least("--episodes", args.episodes, 1)
    _at_least("--seed", args.seed, 0)
    _finite("--confidence", args.confidence, above=0.0)
    if args.confidence >= 1.0:
        raise UsageError(f"--confidence: must be < 1 (got {args.confidence!r})")
    mask = None
    if args.mask:
        from assured_marl.cli import _checked_mask

        _checked_mask(d, args.mask, args.max_states)
        mask = args.mask
    cfg = CalibrationConfig(episodes=args.episodes, confidence=args.confidence, seed=args.seed)
    cal = calibrate(d, cfg, mask=mask, progress=not (args.quiet or quiet_by_default()))
    out = write_calibration(args.output, cal)
    seen = sum(1 for m in cal["moves"] if m["traversals"])
    passes = sum(r["passes"] for r in cal["passes"])
    print(
        f"{cal['episodes']} episodes: {sum(m['traversals'] for m in cal['moves']):,} moves ({seen} of "
        f"{len(cal['moves'])} kinds seen), {passes:,} passes through radioactive rooms; "
        f"{cal['intervals']} intervals at simultaneous confidence {cal['confidence']:g}"
    )
    widest = max(cal["moves"], key=lambda m: m["fault_interval"][1])
    print(
        f"  widest fault interval: move {widest['move']} {_iv(widest['fault_interval'])} (model {widest['fault_model']:.3g})"
    )
    for r in cal["passes"]:
        inside = r["damage_interval"][0] <= r["damage_model"] <= r["damage_interval"][1]
        print(
            f"  pass {r['room']} {r['entry']}->{r['exit']}: {r['passes']} passes, damage {_iv(r['damage_interval'])} "
            f"(model {r['damage_model']:.3g}{'' if inside else ', OUTSIDE'}), mean risk <= {_num(r['risk_upper'])} "
            f"(model {r['risk_model']:g})"
        )
    b = cal["battery"]
    print(
        f"  largest battery use of a move: {b['largest_fraction_of_worst_case']:.3f} of the AMDP's worst case"
        + ("" if b["within_worst_case"] else "  ABOVE THE WORST CASE: the AMDP's C2 does not bound this simulator")
    )
    print(f"wrote {out}")
    return 0


def _note_widened(d: Domain, cal) -> None:
    """Say, in one line, which of a calibration's intervals a robust check widens to hold the
    domain's own rates (:func:`~assured_marl.abstraction.intervals.with_nominal`)."""
    from assured_marl.abstraction.intervals import with_nominal

    widened = with_nominal(d, cal)[1]
    if widened:
        more = f" and {len(widened) - 1} more" if len(widened) > 1 else ""
        print(
            f"note: {cal.source}: {len(widened)} interval(s) widened to hold the domain's own rates ({widened[0]}{more})"
        )


def _iv(x) -> str:
    return f"[{x[0]:.3g}, {x[1]:.3g}]"


def _num(x) -> str:
    return "unbounded (too few passes)" if x is None else f"{x:.4g}"


def abstract_intervals(args: argparse.Namespace, d: Domain) -> int:
    """``assured-marl abstract DOMAIN --intervals CAL.json -o FILE.prism``: the interval MDP,
    built by Storm before it is written."""
    from assured_marl.abstraction.intervals import build_interval_model
    from assured_marl.atomic import write_text
    from assured_marl.learning.calibration import read_calibration

    cal = read_calibration(args.intervals, d)
    im = build_interval_model(d, cal)
    out = write_text(args.output, im.prism)
    s = im.summary()
    print(f"wrote {out} (interval MDP; needs Storm's interval models and robust value iteration)")
    print(
        f"states {s['states']:,}  transitions {s['transitions']:,}  choices {s['choices']:,}  build {s['build_seconds']:.2f} s"
    )
    return 0


def synthesise_robust(args: argparse.Namespace, d: Domain) -> int:
    """``assured-marl synthesise DOMAIN --robust CAL.json -o DIR``."""
    from assured_marl.errors import UsageError
    from assured_marl.learning.calibration import read_calibration
    from assured_marl.synthesis.column_generation import SynthesisConfig
    from assured_marl.synthesis.files import write_stage2
    from assured_marl.synthesis.pipeline import needs_composition
    from assured_marl.synthesis.robust import robust_stage2

    if args.compositional or needs_composition(d, args.max_states):
        raise UsageError("--robust: robust synthesis is on the joint model; this domain takes the compositional path")
    cal = read_calibration(args.robust, d)
    _note_widened(d, cal)
    cfg = SynthesisConfig(method=args.method, risk_weight=args.risk_weight)
    res = robust_stage2(d, cal, cfg, mask_mode=args.mask, max_states=args.max_states)
    report = write_stage2(res, args.output, force=args.force)
    c = d.constraints
    nominal = res.nominal
    print(f"robust over {cal.source} (simultaneous confidence {cal.confidence:g}), {res.rounds} synthesis round(s)")
    if nominal is not None and nominal.feasible:
        v, w = nominal.synthesis.verified, nominal.mask.worst
        print(
            f"  nominal: policy P(finished) {v.finished:.4f}, risk {v.risk:.4f}, energy {v.energy:.4f}; "
            f"mask worst case P {w.finished:.4f}, risk {w.risk:.4f}"
        )
    if res.policy is not None and res.mask is not None:
        p, m = res.policy, res.mask
        print(
            f"  robust:  policy P(finished) {p.finished:.4f}, risk {p.risk:.4f}, energy {p.energy:.4f}; "
            f"mask worst case P {m.finished:.4f}, risk {m.risk:.4f}, battery on every run {[round(x, 4) for x in m.energy_per_run]}"
        )
    price = res.price()
    if price:
        print(
            f"  price of robustness: {price['price_energy']:+.4f} battery in expectation "
            f"({price['robust_policy_energy_on_nominal_model']:.4f} against {price['nominal_policy_energy']:.4f})"
        )
    t = res.timings
    if "nominal_stage2" in t:
        print(
            f"  stage 2: robust {t['robust_stage2']:.2f} s, nominal {t['nominal_stage2']:.2f} s "
            f"({t['robust_over_nominal']:.2f}x); builds {t['robust_build']:.2f} s and {t['nominal_build']:.2f} s"
        )
    if not res.feasible:
        best = res.best or {}
        print(
            f"infeasible robustly: {', '.join(res.failing)} cannot be met for every model in the intervals; best robust "
            f"P(finished) {best.get('finished_max', float('nan')):.6g} (bound {c.c1_finished:g}), best robust risk "
            f"{best.get('risk_min', float('nan')):.6g} (bound {c.c3_risk:g})"
        )
        kept = "" if report.parent == Path(args.output) else f"; the earlier result in {args.output}/ is left as it was"
        print(f"wrote {report}{kept}")
        return EXIT_INFEASIBLE
    print(f"wrote {args.output}/")
    return 0


def verify_robust(args: argparse.Namespace, d: Domain, mask: dict | None) -> list[tuple[str, dict, dict]]:
    """``assured-marl verify DOMAIN [policy.json] [--mask mask.json] --robust CAL.json``: each
    check nominally and robustly, as ``(what, values, meets)`` rows."""
    from assured_marl.errors import UsageError
    from assured_marl.learning.calibration import read_calibration
    from assured_marl.synthesis.masks import mask_from_json
    from assured_marl.synthesis.policy_files import load_policy
    from assured_marl.synthesis.robust import robust_models, robust_policy_values, robust_worst_case

    cal = read_calibration(args.robust, d)
    _note_widened(d, cal)
    where = f"over every model in {cal.source}'s intervals (confidence {cal.confidence:g})"
    if mask is not None and mask.get("mode") == "composition":
        if args.policy:
            raise UsageError("--robust: a compositional mask is checked on its own, robot by robot (drop the policy)")
        from assured_marl.synthesis.robust_composition import robust_composition_worst_case

        values, meets = robust_composition_worst_case(d, cal, mask, args.mask, max_states=args.max_states)
        return [(f"worst case of mask {args.mask}, robot by robot, robust {where}", values, meets)]
    rm = robust_models(d, cal, max_states=args.max_states)
    checks = []
    if args.policy:
        values = robust_policy_values(rm, load_policy(rm.point, args.policy))[0]
        checks.append((f"policy {args.policy}, robust {where}", values.as_dict(), values.meets(d)))
    if mask is not None:
        values = robust_worst_case(rm, mask_from_json(rm.point, mask, args.mask).allowed)
        checks.append((f"worst case of mask {args.mask}, robust {where}", values.as_dict(), values.meets(d)))
    return checks
