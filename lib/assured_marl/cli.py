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
from assured_marl.domain import DomainError
from assured_marl.domain_loader import load_domain
from assured_marl.learning.configs import CONDITIONS, ExperimentConfig, QConfig
from assured_marl.synthesis.config import METHODS, SynthesisConfig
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


def cmd_synthesise(args: argparse.Namespace) -> int:
    """``assured-marl synthesise``: stage 2 into an output folder, on whichever path fits."""
    from assured_marl.atomic import check_output_directory, output_lock
    from assured_marl.synthesis.pipeline import stage2_for

    d = _domain(args)
    _finite("--risk-weight", args.risk_weight, minimum=0.0)
    _finite("--makespan-weight", args.makespan_weight, minimum=0.0, maximum=1.0)
    check_output_directory(args.output, force=args.force)  # before any work, not after it
    with output_lock(args.output):  # a second synthesise into the same folder fails now, not at the end
        result = stage2_for(
            d,
            compositional=True if args.compositional else None,
            max_states=args.max_states,
            config=SynthesisConfig(method=args.method, risk_weight=args.risk_weight),
            mask_mode=args.mask,
            compare_with_storm=args.storm_multi,
            makespan_weight=args.makespan_weight,
            check_monolithic=args.check_monolithic,
        )
        report = result.write(args.output, force=args.force)
    if not result.feasible:
        for line in result.summary():
            print(line)
        kept = "" if report.parent == Path(args.output) else f"; the earlier result in {args.output}/ is left as it was"
        print(f"wrote {report}{kept}")
        return EXIT_INFEASIBLE
    if args.deterministic and not result.deterministic:
        print("no deterministic plan found that meets every bound")
        return EXIT_INFEASIBLE
    for line in result.summary(deterministic=args.deterministic):
        print(line)
    print(f"stage 2 took {result.seconds:.2f} s; wrote {args.output}/")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    """``assured-marl verify``: re-check a policy and/or a mask's worst case with Storm."""
    d = _domain(args)
    checks = []  # both a policy and a mask, when both are given: each is checked on its own
    mask = _read_mask(args.mask, d) if args.mask else None
    if mask is not None and args.policy and mask.get("mode") == "composition":
        raise UsageError(
            "verify: a compositional mask is checked alone; check its per-robot policy.json with synthesise's report"
        )
    amdp = None
    if args.policy:
        from assured_marl.abstraction.model import build_amdp, storm_environment
        from assured_marl.synthesis.policy_files import load_policy, verify_components

        amdp = build_amdp(d, max_states=args.max_states)
        if args.sound or args.exact:
            amdp.env = storm_environment(sound=args.sound, exact=args.exact)
        values = verify_components(amdp, load_policy(amdp, args.policy))[0]
        checks.append((f"policy {args.policy}", values.as_dict(), values.meets(d)))
    if mask is not None:
        from assured_marl.synthesis.pipeline import mask_worst_case

        values, meets, where = mask_worst_case(
            d, mask, args.mask, max_states=args.max_states, sound=args.sound, exact=args.exact, amdp=amdp
        )
        checks.append(
            (
                f"worst case of {where} {args.mask}{'' if where == 'mask' else ' (each robot on its sub-model)'}",
                values,
                meets,
            )
        )
    ok = True
    for what, values, meets in checks:
        ok &= all(meets.values())
        print(what)
        for k, v in values.items():
            print(f"  {k}: {v}")
        print("  " + "  ".join(f"{k}: {'pass' if good else 'FAIL'}" for k, good in meets.items()))
    return 0 if ok else EXIT_INFEASIBLE


def _read_mask(path: str, domain=None) -> dict:
    """The one reader of mask files, with its errors as the command line's (one line)."""
    from assured_marl.synthesis.files import Stage2FileError, read_mask

    try:
        return read_mask(path, domain)
    except Stage2FileError as exc:
        raise UsageError(str(exc)) from None


def cmd_learn(args: argparse.Namespace) -> int:
    """``assured-marl learn``: stage 3, constrained and unconstrained learners, into a CSV."""
    from assured_marl.learning.experiments import config_dict, quiet_by_default, run_experiment, save_results

    d = _domain(args)
    conditions = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    _check_learn_arguments(args, conditions)
    mask = args.mask
    if mask is not None:
        mask = _checked_mask(d, mask, args.max_states)
    if "constrained" in conditions and mask is None:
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
            d, cfg, mask, workers=args.workers, progress=not (args.quiet or quiet_by_default()), keep_tables=True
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

    A policy file is refused, and so is a mask whose worst case breaks a bound
    (:func:`~assured_marl.synthesis.pipeline.mask_worst_case`: a joint mask on the joint model,
    a compositional one robot by robot, on each robot's sub-model).
    """
    from assured_marl.synthesis.masks import MaskError
    from assured_marl.synthesis.pipeline import mask_worst_case

    data = _read_mask(path, d)
    worst, meets, _ = mask_worst_case(d, data, path, max_states=max_states)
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
    add_arguments(p, SynthesisConfig, {"method": "--method"}, choices={"method": METHODS})
    p.add_argument("--mask", choices=list(MASK_MODES), default=DEFAULT_MASK_MODE)
    p.add_argument(
        "--makespan-weight",
        type=float,
        default=0.0,
        help="compositional path: weight in [0, 1] of the busiest robot's energy against the team's (default 0)",
    )
    add_arguments(p, SynthesisConfig, {"risk_weight": "--risk-weight"})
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
    p.add_argument(
        "--c1", type=float, help="lower bound on P(F finished) (default: the paper's, data/nuclear_plant.yaml)"
    )
    p.add_argument("--c2", type=float, help="battery fraction that must remain (default: the paper's)")
    p.add_argument("--c3", type=float, help="upper bound on expected joint risk (default: the paper's)")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--force", action="store_true", help="replace an existing domain file")
    p.set_defaults(func=cmd_generate)

    return ap


def _terminate(signum, frame):
    """SIGTERM ends a run as Ctrl-C does: workers stopped, no output half-written."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Entry point: run one command; errors are one line and an exit code, never a traceback."""
    args = parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    if args.command == "verify" and not (args.policy or args.mask):
        print("error: verify: give a policy.json or --mask mask.json", file=sys.stderr)
        return EXIT_USAGE
    try:
        return _run(args)
    except KeyboardInterrupt:  # also while the command's modules are still being imported
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _run(args: argparse.Namespace) -> int:
    """The command, with the library's user errors as one line and exit code 1. Their modules
    (Storm's among them) are imported only now, after the arguments: ``--help`` stays fast."""
    from assured_marl.abstraction.model import CheckError
    from assured_marl.atomic import OutputError
    from assured_marl.synthesis.column_generation import SynthesisError
    from assured_marl.synthesis.mask_checks import MaskFileError
    from assured_marl.synthesis.masks import MaskError
    from assured_marl.synthesis.policy_files import PolicyError

    try:
        return int(args.func(args) or 0)
    except (
        DomainError,
        CheckError,
        PolicyError,
        MaskError,
        MaskFileError,
        SynthesisError,
        OutputError,
        UsageError,
    ) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
