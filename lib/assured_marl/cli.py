"""The ``assured-marl`` command: one subcommand per stage.

User errors (bad files, bad bounds, infeasible constraints) print one line and exit non-zero;
a bug still shows its traceback.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path

from assured_marl.abstraction.prism import DEFAULT_MAX_STATES
from assured_marl.config_help import add_arguments
from assured_marl.domain import DomainError, load_domain
from assured_marl.learning.experiments import CONDITIONS, ExperimentConfig
from assured_marl.learning.q_learning import QConfig
from assured_marl.vocabulary import DEFAULT_MASK_MODE, MASK_MODES

EXIT_USAGE = 1
EXIT_INFEASIBLE = 2
EXIT_INTERRUPTED = 130


class UsageError(ValueError):
    """A bad argument, named by its flag (one line)."""


def _quote(value) -> str:
    """A bad value as an error message shows it: at most about 100 characters."""
    text = repr(value)
    return text if len(text) <= 100 else text[:97] + "..."


def _finite(
    flag: str,
    value: float | None,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    above: float | None = None,
) -> None:
    """Refuse NaN, infinities and values out of range, naming the flag."""
    if value is None:
        return
    if not math.isfinite(value):
        raise UsageError(f"{flag}: must be a finite number (got {_quote(value)})")
    if minimum is not None and value < minimum:
        raise UsageError(f"{flag}: must be >= {minimum:g} (got {_quote(value)})")
    if maximum is not None and value > maximum:
        raise UsageError(f"{flag}: must be <= {maximum:g} (got {_quote(value)})")
    if above is not None and value <= above:
        raise UsageError(f"{flag}: must be > {above:g} (got {_quote(value)})")


def _at_least(flag: str, value: int | None, minimum: int) -> None:
    if value is not None and value < minimum:
        raise UsageError(f"{flag}: must be >= {minimum} (got {value})")


def _domain(args: argparse.Namespace):
    """The domain file named on the command line, with its bounds overridden by --c1 to --c3."""
    _at_least("--max-states", getattr(args, "max_states", 1), 1)
    d = load_domain(args.domain)
    if any(getattr(args, k, None) is not None for k in ("c1", "c2", "c3")):
        d = d.with_constraints(getattr(args, "c1", None), getattr(args, "c2", None), getattr(args, "c3", None))
    return d


def cmd_abstract(args: argparse.Namespace) -> int:
    """``assured-marl abstract``: write the domain's PRISM model and properties file."""
    from assured_marl.abstraction.model import build_amdp, write_prism
    from assured_marl.atomic import write_text
    from assured_marl.vocabulary import prism_properties_file

    amdp = build_amdp(_domain(args), max_states=args.max_states)
    out = write_prism(amdp, args.output)
    write_text(Path(out).with_suffix(".props"), prism_properties_file(amdp.domain))
    s = amdp.summary()
    print(f"wrote {out} (+ {Path(out).with_suffix('.props').name})")
    print(
        f"states {s['states']:,}  transitions {s['transitions']:,}  choices {s['choices']:,}  build {s['build_seconds']:.2f} s"
    )
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    """``assured-marl check``: build the domain's model and print Storm's value of each PCTL property given."""
    from assured_marl.abstraction.model import build_amdp

    amdp = build_amdp(_domain(args), max_states=args.max_states)
    for prop in args.property:
        print(f"{prop}: {amdp.check(prop)}")
    return 0


def _print_table(df) -> None:
    def fmt(x):
        return (
            "-"
            if x is None
            else (
                ("pass" if x else "FAIL") if isinstance(x, bool) else (f"{x:.6g}" if isinstance(x, float) else str(x))
            )
        )

    cols = ["constraint", "bound", "policy", "policy ok", "mask worst case", "mask ok"]
    rows = [[fmt(r[c]) for c in cols] for r in df.to_dict("records")]
    widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths)))
    for r in rows:
        print("  ".join(x.ljust(w) for x, w in zip(r, widths)))


def _print_infeasible(syn) -> None:
    info = syn.infeasibility or {}
    print(
        f"infeasible: no policy meets the bounds ({', '.join(info.get('failing', []))} cannot be met {info.get('kind', '')})"
    )
    for k, v in info.get("best", {}).items():
        extra = f", {v['best_given_C1']:.6g} while C1 holds" if "best_given_C1" in v else ""
        print(f"  {k}: bound {v['bound']:.6g}, best alone {v['best']:.6g}{extra}   [{v['query']}]")


def cmd_compose(args: argparse.Namespace, d) -> int:
    """``assured-marl synthesise`` on the compositional path (one sub-model per robot)."""
    from assured_marl.abstraction.model import build_amdp
    from assured_marl.synthesis.composition import compose, verify_on_monolithic
    from assured_marl.synthesis.files import write_stage2
    from assured_marl.synthesis.pipeline import composition_limits

    comp = compose(d, workers=2, makespan_weight=args.makespan_weight, **composition_limits(d))
    if comp.feasible and args.check_monolithic:
        amdp = build_amdp(d, max_states=args.max_states)
        values, unmapped = verify_on_monolithic(amdp, comp)
        comp.monolithic_check = {"values": values.as_dict(), "unmapped_states": unmapped, "model": amdp.summary()}
    out = Path(args.output)
    report = write_stage2(comp, out, force=args.force)
    if not comp.feasible:
        kept = "" if report.parent == out else f"; {out}/ is left as it was"
        print(
            f"infeasible: no assignment of rooms to robots among {comp.options} plans meets the bounds; wrote {report}{kept}"
        )
        return EXIT_INFEASIBLE
    v, w = comp.values, comp.worst
    print(
        f"compositional: {comp.sets} shares, {comp.options} plans priced by Storm; {len(comp.parts)} of {d.robots} robots "
        f"at work, partition {comp.partition()}"
    )
    print(f"  expected battery: team {v['energy']:.6g}, busiest robot {v['energy_max']:.6g}")
    print(
        f"  P(all finish) {v['finished']:.6g} (mask worst case {w['finished']:.6g}, bound {d.constraints.c1_finished:g})"
    )
    print(f"  joint risk {v['risk']:.6g} (mask worst case {w['risk']:.6g}, bound {d.constraints.c3_risk:g})")
    battery = [round(x, 4) for x in v["energy_per_run"]]
    print(
        f"  battery on every run {battery} (mask worst case {[round(x, 4) for x in w['energy_per_run']]}, budget {d.energy_budget:g})"
    )
    if comp.monolithic_check:
        mono = comp.monolithic_check
        print(
            f"  on the joint model (robots one after another): {mono['values']}, unmapped states {mono['unmapped_states']}"
        )
    print(f"stage 2 took {comp.seconds:.2f} s; wrote {out}/")
    return 0


def cmd_synthesise(args: argparse.Namespace) -> int:
    """``assured-marl synthesise``: stage 2 into an output folder."""
    from assured_marl.atomic import check_output_directory, output_lock
    from assured_marl.synthesis.pipeline import needs_composition

    d = _domain(args)
    _finite("--risk-weight", args.risk_weight, minimum=0.0)
    _finite("--makespan-weight", args.makespan_weight, minimum=0.0, maximum=1.0)
    check_output_directory(args.output, force=args.force)  # before any work, not after it
    with output_lock(args.output):  # a second synthesise into the same folder fails now, not at the end
        if args.compositional or needs_composition(d, args.max_states):
            return cmd_compose(args, d)
        return _synthesise_joint(args, d)


def _synthesise_joint(args: argparse.Namespace, d) -> int:
    """``assured-marl synthesise`` on the joint model."""
    from assured_marl.abstraction.model import build_amdp
    from assured_marl.synthesis.column_generation import SynthesisConfig
    from assured_marl.synthesis.pipeline import partition_summary, run_stage2

    amdp = build_amdp(d, max_states=args.max_states)
    cfg = SynthesisConfig(method=args.method, risk_weight=args.risk_weight)
    st = run_stage2(amdp, d, cfg, mask_mode=args.mask, compare_with_storm=args.storm_multi)
    syn = st.synthesis
    report = st.write(args.output, force=args.force)
    if not syn.feasible:
        _print_infeasible(syn)
        kept = "" if report.parent == Path(args.output) else f"; the earlier result in {args.output}/ is left as it was"
        print(f"wrote {report}{kept}")
        return EXIT_INFEASIBLE
    if args.deterministic:
        if syn.deterministic is None:
            print("no deterministic plan found that meets every bound")
            return EXIT_INFEASIBLE
        print(
            f"deterministic plan: energy {syn.deterministic.values.energy:.6g} against the randomised optimum {syn.verified.energy:.6g}"
        )
    check = (
        f"Storm's multi(...): {syn.storm_multi:.6g}"
        if syn.storm_multi is not None
        else "--storm-multi also asks Storm's multi(...)"
    )
    print(
        f"policy: {len(syn.components)} plan(s) mixed at the start, P(finished) of each {[round(c.values.finished, 4) for c in syn.components]}; energy {syn.verified.energy:.6g} ({check})"
    )
    _print_table(st.table())
    if st.mask:
        f = st.mask.freedom
        print(
            f"mask ({st.mask.mode}): {f['states']} states, {f['with_choice']} with a choice, mean {f['mean_actions']:.2f} actions, 10^{f['log10_plans']:.1f} plans inside"
        )
        print(f"partition: {partition_summary(st.partition)}")
    print(f"stage 2 took {st.seconds:.2f} s; wrote {args.output}/")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    """``assured-marl verify``: re-check a policy and/or a mask's worst case with Storm."""
    d = _domain(args)
    checks = []  # both a policy and a mask, when both are given: each is checked on its own
    mask = _read_mask(args.mask) if args.mask else None
    if mask is not None and mask.get("mode") == "composition":
        if args.policy:
            raise UsageError(
                "verify: a compositional mask is checked alone; check its per-robot policy.json with synthesise's report"
            )
        from assured_marl.synthesis.composition import check_composition_mask

        values, meets = check_composition_mask(d, mask, args.mask)
        checks.append((f"worst case of compositional mask {args.mask} (each robot on its sub-model)", values, meets))
    else:
        from assured_marl.abstraction.model import build_amdp, storm_environment
        from assured_marl.synthesis.masks import mask_from_json
        from assured_marl.synthesis.policy_files import load_policy, verify_components
        from assured_marl.synthesis.verification import worst_case

        amdp = build_amdp(d, max_states=args.max_states)
        if args.sound or args.exact:
            amdp.env = storm_environment(sound=args.sound, exact=args.exact)
        if args.policy:
            values = verify_components(amdp, load_policy(amdp, args.policy))[0]
            checks.append((f"policy {args.policy}", values.as_dict(), values.meets(d)))
        if mask is not None:
            values = worst_case(amdp, mask_from_json(amdp, mask, args.mask).allowed)
            checks.append((f"worst case of mask {args.mask}", values.as_dict(), values.meets(d)))
    ok = True
    for what, values, meets in checks:
        ok &= all(meets.values())
        print(what)
        for k, v in values.items():
            print(f"  {k}: {v}")
        print("  " + "  ".join(f"{k}: {'pass' if good else 'FAIL'}" for k, good in meets.items()))
    return 0 if ok else EXIT_INFEASIBLE


def _read_mask(path: str) -> dict:
    """The one reader of mask files, with its errors as the command line's (one line)."""
    from assured_marl.synthesis.files import Stage2FileError, read_mask

    try:
        return read_mask(path)
    except Stage2FileError as exc:
        raise UsageError(str(exc)) from None


def cmd_learn(args: argparse.Namespace) -> int:
    """``assured-marl learn``: stage 3, constrained and unconstrained learners, into a CSV."""
    from assured_marl.learning.experiments import (
        ExperimentConfig,
        config_dict,
        quiet_by_default,
        run_experiment,
        save_results,
    )
    from assured_marl.learning.q_learning import QConfig

    d = _domain(args)
    conditions = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    _check_learn_arguments(args, conditions)
    if args.baselines:
        from assured_marl.learning.baselines import BASELINES

        conditions += tuple(b for b in BASELINES if b not in conditions)
    mask = args.mask
    if mask is not None:
        mask = _checked_mask(d, mask, args.max_states)
    plan = None
    if "plan" in conditions:
        from assured_marl.learning.baselines import plan_mask_json
        from assured_marl.synthesis.pipeline import needs_composition, stage2_for

        if needs_composition(d, args.max_states):
            print("note: no plan baseline on the compositional path (its plans are per robot)", file=sys.stderr)
            conditions = tuple(c for c in conditions if c != "plan")
        else:
            st = stage2_for(d, compositional=False)
            plan = plan_mask_json(st)
            if mask is None and st.feasible:
                mask = st.mask_json()
    needs_mask = any(c == "constrained" or c.endswith("_constrained") or c == "plan" for c in conditions)
    if needs_mask and mask is None:
        from assured_marl.synthesis.pipeline import mask_for_learning

        mask = mask_for_learning(d, max_states=args.max_states)
        if mask is None:
            print("error: no verified mask for the constrained condition (stage 2 is infeasible)", file=sys.stderr)
            return EXIT_INFEASIBLE
    cfg = ExperimentConfig(
        conditions=conditions,
        seeds=args.seeds,
        root_seed=args.seed,
        q=QConfig(alpha=args.alpha, gamma=args.gamma, epsilon=args.epsilon, episodes=args.episodes),
        evaluation_episodes=args.evaluate,
        greedy_rollouts=args.greedy_rollouts,
    )
    try:
        learning, evaluation, tables = run_experiment(
            d,
            cfg,
            mask,
            plan=plan,
            workers=args.workers,
            progress=not (args.quiet or quiet_by_default()),
            keep_tables=True,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    conf = config_dict(cfg, d, str(args.mask) if args.mask else "stage 2 (derived)")
    out = save_results(learning, args.output, conf)
    if len(evaluation):
        save_results(evaluation, Path(args.output).with_name(Path(args.output).stem + "_evaluation.csv"), conf)
    folder = _save_policies(d, tables, mask, args.output)
    if folder is not None:
        print(
            f"wrote {len(tables)} learned policies to {folder}/ (check them with: assured-marl certify {args.domain} {args.output})"
        )
    learning["risk_over_c3"] = ~learning.c3_ok
    columns = {
        "finished": ("c1_ok", "mean"),
        "kept_c2": ("c2_ok", "mean"),
        "mean_joint_risk": ("joint_risk", "mean"),
        "episodes_risk_over_c3": ("risk_over_c3", "mean"),
        "battery_min": ("battery_min", "mean"),
    }
    if "greedy_finished" in learning:
        columns["greedy_finished"] = ("greedy_finished", "mean")
    summary = learning.groupby("condition").agg(**columns)
    print(summary.to_string(float_format=lambda x: f"{x:.3f}"))
    print(f"wrote {out} ({len(learning)} episodes)")
    return 0


def _save_policies(d, tables: dict, mask: dict | None, results: str) -> Path | None:
    """Each condition's and seed's greedy policy, as a mask over the AMDP, in
    ``<results>.policies/<condition>_seed<k>.json``. Only where the joint model is built (the
    compositional path has per-robot masks and no joint model)."""
    from assured_marl.abstraction.model import build_amdp
    from assured_marl.atomic import replaced_directory, write_json
    from assured_marl.learning.certification import greedy_mask, policies_folder
    from assured_marl.synthesis.pipeline import needs_composition

    if needs_composition(d):
        return None
    amdp = build_amdp(d, max_states=None)  # the size was checked by needs_composition
    folder = policies_folder(results)
    with replaced_directory(folder, command="learn", force=True) as tmp:
        for (condition, seed), q in sorted(tables.items()):
            write_json(
                tmp / f"{condition}_seed{seed}.json", greedy_mask(amdp, q, mask if condition == "constrained" else None)
            )
            if condition == "unconstrained" and mask is not None:  # the same tables behind the post-shield
                write_json(tmp / f"shielded_seed{seed}.json", greedy_mask(amdp, q, mask, shield=True))
    return folder


def cmd_certify(args: argparse.Namespace) -> int:
    """``assured-marl certify``: Storm's worst case of every learned policy of a results CSV."""
    from assured_marl.learning.certification import certificates_path, certify_results

    d = _domain(args)
    table = certify_results(d, args.results)
    out = certificates_path(args.results)
    from assured_marl.atomic import write_text

    write_text(out, table.to_csv(index=False, float_format="%.10g"))
    for cond, g in table.groupby("condition", sort=False):
        broken = {k: int((~g[k]).sum()) for k in ("C1", "C2", "C3")}
        print(
            f"{cond}: {int(g.certified.sum())} of {len(g)} learned policies certified; break C1 {broken['C1']}, C2 {broken['C2']}, C3 {broken['C3']}"
        )
    print(f"wrote {out}")
    return 0


def _check_learn_arguments(args: argparse.Namespace, conditions: tuple[str, ...]) -> None:
    """Every argument of ``learn``, checked before any output is opened."""
    from assured_marl.learning.experiments import ALL_CONDITIONS as CONDITIONS

    _at_least("--episodes", args.episodes, 1)
    _at_least("--seeds", args.seeds, 1)
    _at_least("--seed", args.seed, 0)
    _at_least("--workers", args.workers, 1)
    _at_least("--evaluate", args.evaluate, 0)
    _at_least("--greedy-rollouts", args.greedy_rollouts, 0)
    _finite("--alpha", args.alpha, above=0.0, maximum=1.0)
    _finite("--gamma", args.gamma, minimum=0.0, maximum=1.0)
    _finite("--epsilon", args.epsilon, minimum=0.0, maximum=1.0)
    if not conditions:
        raise UsageError(
            f"--conditions: no condition given (got {_quote(args.conditions)}; use {', '.join(CONDITIONS)})"
        )
    bad = [c for c in conditions if c not in CONDITIONS]
    if bad:
        raise UsageError(f"conditions: unknown condition (got {bad[0]!r}; use {', '.join(CONDITIONS)})")
    out = Path(args.output)
    if out.exists() and not args.force and not out.with_suffix(".config.json").exists():
        raise UsageError(
            f"{out}: -o: file exists and is not a results file of this command (no {out.with_suffix('.config.json').name} beside it; use another -o, or --force)"
        )


def _checked_mask(d, path: str, max_states: int | None) -> dict:
    """A mask file for this domain whose worst case Storm has just checked against C1 to C3.

    A policy file is refused, and so is a mask whose worst case breaks a bound. A joint mask is
    checked on the joint model; a compositional one robot by robot, on each robot's sub-model.
    """
    from assured_marl.synthesis.masks import MaskError

    data = _read_mask(path)
    if data.get("mode") == "composition":
        from assured_marl.synthesis.composition import check_composition_mask

        worst, meets = check_composition_mask(d, data, path)
    else:
        from assured_marl.abstraction.model import build_amdp
        from assured_marl.synthesis.masks import mask_from_json
        from assured_marl.synthesis.verification import worst_case

        amdp = build_amdp(d, max_states=max_states)
        values = worst_case(amdp, mask_from_json(amdp, data, path).allowed)
        worst, meets = values.as_dict(), values.meets(d)
    broken = [k for k, ok in meets.items() if not ok]
    if broken:
        raise MaskError(f"{path}: worst case breaks {', '.join(broken)} (Storm: {worst})")
    return data


def cmd_generate(args: argparse.Namespace) -> int:
    """``assured-marl generate``: write a generated plant (a ring of rooms with a hub) as a domain file."""
    from assured_marl.generator import write_plant

    _at_least("--robots", args.robots, 1)
    _at_least("--rooms", args.rooms, 3)
    _at_least("--radioactive", args.radioactive, 0)
    _finite("--battery", args.battery, above=0.0)
    bounds = {k: getattr(args, k) for k in ("c1", "c2", "c3") if getattr(args, k) is not None}
    for k, v in bounds.items():
        _finite(f"--{k}", v, minimum=0.0, maximum=1.0)
    try:
        write_plant(
            args.output,
            args.robots,
            args.rooms,
            radioactive=args.radioactive,
            battery=args.battery,
            force=args.force,
            **bounds,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    d = load_domain(args.output)
    print(
        f"wrote {args.output}: {d.robots} robots, {len(d.rooms)} rooms, radioactive {d.radioactive}, battery {d.battery:g}"
    )
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """``assured-marl sweep``: run a grid of domains, bounds and hyperparameters, resumably."""
    from assured_marl.learning.experiments import quiet_by_default
    from assured_marl.sweep import SweepError, run_sweep

    try:
        res = run_sweep(
            args.config, workers=args.workers, dask_address=args.dask, progress=not (args.quiet or quiet_by_default())
        )
    except SweepError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(
        f"{res['cells']} cells: {res['done_before']} already done, {res['ran']} ran, {res['failed']} failed; results in {res['output']}/cells/"
    )
    for e in res["errors"]:
        print(f"  failed: {e}")
    return 0 if res["failed"] == 0 else 3


def _domain_command(sub, name: str, help: str, func) -> argparse.ArgumentParser:
    """A subcommand that takes a domain file and the C1-C3 overrides."""
    p = sub.add_parser(name, help=help)
    p.add_argument("domain")
    _add_bounds(p)
    p.add_argument(
        "--max-states",
        type=int,
        default=DEFAULT_MAX_STATES,
        help=f"largest joint model to build, in estimated states (default {DEFAULT_MAX_STATES:,}: what fits this machine)",
    )
    p.set_defaults(func=func)
    return p


def _add_bounds(p: argparse.ArgumentParser) -> None:
    p.add_argument("--c1", type=float, help="lower bound on P(F finished) (default: the domain file's)")
    p.add_argument("--c2", type=float, help="battery fraction that must remain (default: the domain file's)")
    p.add_argument("--c3", type=float, help="upper bound on expected joint risk (default: the domain file's)")


def parser() -> argparse.ArgumentParser:
    """The command line's argument parser."""
    ap = argparse.ArgumentParser(prog="assured-marl", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)

    p = _domain_command(sub, "abstract", "stage 1: export the AMDP as PRISM text and print its size", cmd_abstract)
    p.add_argument("-o", "--output", default="build/model.prism")

    p = _domain_command(sub, "check", "model-check PCTL properties on the AMDP with Storm", cmd_check)
    p.add_argument("property", nargs="+")

    p = _domain_command(sub, "synthesise", "stage 2: synthesise a policy and a verified mask", cmd_synthesise)
    p.add_argument("-o", "--output", default="build/synthesis")
    p.add_argument("--method", choices=["colgen", "lp"], default="colgen")
    p.add_argument("--mask", choices=list(MASK_MODES), default=DEFAULT_MASK_MODE)
    p.add_argument(
        "--makespan-weight",
        type=float,
        default=0.0,
        help="compositional path: weight in [0, 1] of the busiest robot's energy against the team's (default 0)",
    )
    p.add_argument(
        "--risk-weight", type=float, default=0.0, help="weight of expected risk added to the energy objective"
    )
    p.add_argument(
        "--deterministic", action="store_true", help="report the best deterministic plan against the randomised optimum"
    )
    p.add_argument(
        "--compositional",
        action="store_true",
        help="partition the rooms, one sub-model per robot (automatic for large teams and maps)",
    )
    p.add_argument(
        "--check-monolithic",
        action="store_true",
        help="with --compositional: also check the composed plans on the joint model",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the output folder even if it holds files this command did not write",
    )
    p.add_argument(
        "--storm-multi",
        action="store_true",
        help="also ask Storm's numerical multi(...) for the optimum, as a cross-check of the relaxation",
    )

    p = _domain_command(sub, "verify", "re-check a saved policy (or a mask's worst case) with Storm", cmd_verify)
    p.add_argument("policy", nargs="?")
    p.add_argument("--mask", help="check the worst case of this mask.json instead")
    p.add_argument("--sound", action="store_true", help="Storm's sound solvers")
    p.add_argument("--exact", action="store_true", help="exact arithmetic")

    p = _domain_command(sub, "learn", "stage 3: independent Q-learning, constrained and unconstrained", cmd_learn)
    add_arguments(p, QConfig, {"episodes": "--episodes"})
    add_arguments(p, ExperimentConfig, {"seeds": "--seeds", "root_seed": "--seed"})
    p.add_argument("--conditions", default=",".join(sorted(CONDITIONS)), help="comma-separated")
    p.add_argument(
        "--baselines",
        action="store_true",
        help="also run the policies that do not learn (random, the synthesised plan, a hand rule) on the same seeds",
    )
    p.add_argument("--mask", help="mask.json from `assured-marl synthesise` (default: derive it now)")
    add_arguments(p, QConfig, {"alpha": "--alpha", "gamma": "--gamma", "epsilon": "--epsilon"})
    add_arguments(p, ExperimentConfig, {"evaluation_episodes": "--evaluate", "greedy_rollouts": "--greedy-rollouts"})
    p.add_argument("--force", action="store_true", help="replace an output file this command did not write")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--quiet", action="store_true", help="no progress bar (also automatic under CI)")
    p.add_argument("-o", "--output", default="build/results.csv")

    p = _domain_command(
        sub,
        "certify",
        "check every learned policy of a results CSV with Storm, in the worst case on the AMDP",
        cmd_certify,
    )
    p.add_argument(
        "results", help="results CSV written by `assured-marl learn` (its policies are in <results>.policies/)"
    )

    p = sub.add_parser(
        "sweep", help="a grid of (domain, bounds, alpha, gamma, epsilon, seed) cells, resumable, local or on Dask"
    )
    p.add_argument("config")
    p.add_argument(
        "--dask",
        help="Dask scheduler address, e.g. tcp://10.0.0.5:8786 (default: DASK_SCHEDULER_ADDRESS, else a local pool)",
    )
    p.add_argument("--workers", type=int, default=None, help="local pool size")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("generate", help="write a parameterised plant: n robots, m rooms")
    p.add_argument("--robots", type=int, required=True)
    p.add_argument("--rooms", type=int, required=True)
    p.add_argument("--radioactive", type=int, default=1)
    p.add_argument("--battery", type=float, default=None)
    p.add_argument("--c1", type=float, help="lower bound on P(F finished) (default 0.8, the paper's)")
    p.add_argument("--c2", type=float, help="battery fraction that must remain (default 0.35)")
    p.add_argument("--c3", type=float, help="upper bound on expected joint risk (default 0.2)")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--force", action="store_true", help="replace an existing domain file")
    p.set_defaults(func=cmd_generate)

    return ap


def _terminate(signum, frame):
    """SIGTERM ends a run as Ctrl-C does: workers stopped, no output half-written."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Entry point: run one command; errors are one line and an exit code, never a traceback."""
    from assured_marl.abstraction.model import CheckError
    from assured_marl.atomic import OutputError
    from assured_marl.synthesis.column_generation import SynthesisError
    from assured_marl.synthesis.masks import MaskError
    from assured_marl.synthesis.policy_files import PolicyError

    args = parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    if args.command == "verify" and not (args.policy or args.mask):
        print("error: verify: give a policy.json or --mask mask.json", file=sys.stderr)
        return EXIT_USAGE
    try:
        return int(args.func(args) or 0)
    except (DomainError, CheckError, PolicyError, MaskError, SynthesisError, OutputError, UsageError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
