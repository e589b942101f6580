"""``make mutants``: mutation testing of the code the guarantees rest on, with mutmut.

mutmut 3 imports the mutated package from ``mutants/src``, so the package is staged under
``build/mutation/src/`` with the tests and the data they read, and mutmut runs there over the
functions listed in :data:`MODULES`. Only the tests marked ``guard`` run (in-process: a test
that runs the command line in a subprocess would import the unmutated package), except those
that build the paper's joint model (``paper_model``: seconds per mutant, since every mutant
starts a fresh session); the paper's mask is derived once, unmutated, as the simulator tests'
input. The score per module is killed /
(mutants - equivalent), where the equivalent mutants are listed with a reason in
``equivalent.txt``; a timeout or a crash counts as killed.

Usage: ``python tests/mutation/run_mutants.py [--max-children N] [--module NAME ...]``
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from assured_marl.atomic import write_text

ROOT = Path(__file__).resolve().parents[2]
STAGE = ROOT / "build" / "mutation"
EQUIVALENT = Path(__file__).with_name("equivalent.txt")

MODULES = {
    "learning/env.py": (
        "the simulator's mask enforcement and its abstraction function (low-level state to AMDP state)",
        [
            "PatrolEnv.step",
            "PatrolEnv.advance",
            "PatrolEnv._done",
            "PatrolEnv._allowed",
            "PatrolEnv._allowed_uncached",
            "PatrolEnv._abstract_finished",
            "PatrolEnv._commit",
            "PatrolEnv.abstract_state",
            "PatrolEnv.abstract_key",
            "PatrolEnv.action_mask",
        ],
    ),
    "synthesis/verification.py": (
        "worst case over a mask (the sub-MDP it is checked on), the induced DTMC, battery on every run",
        [
            "restrict",
            "reachable",
            "_cut_submodel",
            "restricted_matrix",
            "worst_run_mdp",
            "worst_case",
            "verify_plan",
            "Values.meets",
        ],
    ),
    "synthesis/masks.py": (
        "mask derivation and refinement",
        ["candidates", "derive_mask", "refine", "restore_last_actions", "_offending_choices", "reachable_states"],
    ),
    "vocabulary.py": (
        "the feasibility test of C1 to C3 (meets), its tolerance, the constraints' PCTL",
        ["meets", "at_least", "at_most", "constraint_properties", "state_value"],
    ),
    "domain.py": (
        "domain validation: numbers, probabilities, exact fractions",
        [
            "_number",
            "_probability",
            "exact",
            "Domain.visits_of",
            "Domain.fault_probability",
            "Domain.damage_probability",
        ],
    ),
    "domain_loader.py": (
        "domain file validation: integers, numbers in YAML, reachability",
        ["_integer", "_construct_number", "_check_reachable"],
    ),
    "abstraction/prism.py": (
        "the PRISM export of guards, updates and rewards, and the size estimate",
        [
            "_frac",
            "_num",
            "_hall_index",
            "_commands",
            "finished_expression",
            "_rewards",
            "can_get_stuck",
            "estimated_states",
        ],
    ),
}
"""The modules mutated, relative to the package: what in them the guarantees rest on, and the
functions (``Class.method`` for methods; ``*`` for all) whose mutants are run."""


def mutant_globs(module: str, functions: list[str]) -> list[str]:
    """mutmut's names for the mutants of ``functions`` in ``module``: ``pkg.mod.x_f__mutmut_3``
    for a function, ``pkg.mod.xǁClassǁmethod__mutmut_3`` for a method."""
    prefix = "assured_marl." + module.removesuffix(".py").replace("/", ".")
    out = []
    for f in functions:
        if f == "*":
            out.append(f"{prefix}.*")
        elif "." in f:
            cls, meth = f.split(".")
            out.append(f"{prefix}.x\u01c1{cls}\u01c1{meth}__mutmut_*")
        else:
            out.append(f"{prefix}.x_{f}__mutmut_*")
    return out


KILLED = {1, 3, 36, 37, -24, 24, 152, 255, -11, -9}  # failed tests, timeouts and crashes all kill
NOT_RUN = {None, 2}


def equivalent_mutants() -> dict[str, tuple[str, str]]:
    """``equivalent.txt``: one ``mutant-name | change | reason`` per line (``#`` starts a
    comment), where ``change`` is the mutant's changed line as :func:`mutant_change` gives it."""
    out = {}
    for n, line in enumerate(EQUIVALENT.read_text().splitlines() if EQUIVALENT.exists() else [], 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        head, _, reason = line.rpartition(" | ")  # the change is code, and code may hold " | "
        parts = [*(p.strip() for p in head.split(" | ", 1)), reason.strip()]
        if len(parts) != 3 or not all(parts):
            raise SystemExit(f"{EQUIVALENT.name}:{n}: expected 'mutant-name | change | reason' (got {line[:80]!r})")
        out[parts[0]] = (parts[1], parts[2])
    return out


def mutant_change(name: str) -> str:
    """The line a mutant changes, from ``mutmut show``: ``+ <new line>``, or ``- <old line>``
    when it only removes. mutmut numbers a function's mutants in order, so an edit to the
    function renumbers them; the change is what ties a reason to its mutant."""
    shown = subprocess.run(
        [sys.executable, "-m", "mutmut", "show", name], cwd=STAGE, capture_output=True, text=True
    ).stdout.splitlines()
    added = [ln[1:].strip() for ln in shown if ln.startswith("+") and not ln.startswith("+++")]
    removed = [ln[1:].strip() for ln in shown if ln.startswith("-") and not ln.startswith("---")]
    return f"+ {added[0]}" if added else f"- {removed[0]}" if removed else "?"


def stale_equivalents(equivalent: dict[str, tuple[str, str]], globs: list[str]) -> dict[str, str]:
    """The listed equivalent mutants (of the modules run) that no longer make the change their
    reason is about: they are counted as survivors until someone reads them again."""
    out = {}
    for name, (change, _reason) in equivalent.items():
        if any(fnmatch.fnmatchcase(name, g) for g in globs):
            now = mutant_change(name)
            if now != change:
                out[name] = now
    return out


def stage(modules: list[str]) -> Path:
    """A copy of the package under ``src/``, with the tests, the data, mutmut's config and the
    paper's mask derived once with the unmutated code."""
    if STAGE.exists():
        shutil.rmtree(STAGE)  # build/ is the project's own scratch space
    (STAGE / "src").mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "mutation")
    shutil.copytree(ROOT / "lib" / "assured_marl", STAGE / "src" / "assured_marl", ignore=ignore)
    shutil.copytree(ROOT / "tests", STAGE / "tests", ignore=ignore)
    shutil.copytree(ROOT / "data", STAGE / "data", ignore=ignore)
    only = ", ".join(f'"src/assured_marl/{m}"' for m in modules)
    (STAGE / "pyproject.toml").write_text(
        "[tool.pytest.ini_options]\n"
        'testpaths = ["tests"]\n'
        'markers = ["guard: in-process tests of the code the guarantees rest on", "slow: long runs", "paper_model: builds the paper model"]\n'
        "\n[tool.mutmut]\n"
        'source_paths = ["src"]\n'
        f"only_mutate = [{only}]\n"
        'also_copy = ["data"]\n'
        'pytest_add_cli_args_test_selection = ["-m", "guard and not paper_model", "-p", "no:cacheprovider", "tests"]\n'
        'pytest_add_cli_args = ["-x", "-q", "-p", "no:randomly"]\n'
        # a mutant that loops for ever is a kill; 2x its tests' time (not mutmut's 15x) finds it sooner
        "timeout_multiplier = 2.0\n"
    )
    from assured_marl.abstraction.model import build_amdp
    from assured_marl.domain_loader import load_domain
    from assured_marl.paths import PAPER_DOMAIN
    from assured_marl.synthesis.masks import mask_to_json
    from assured_marl.synthesis.pipeline import run_stage2

    amdp = build_amdp(load_domain(PAPER_DOMAIN))
    write_text(
        STAGE / "paper_mask.json", json.dumps(mask_to_json(amdp, run_stage2(amdp, compare_with_storm=False).mask))
    )
    return STAGE


def score(m: str, globs: list[str], equivalent: dict) -> dict:
    """One module's mutants (of the functions in :data:`MODULES`), killed, equivalent, survived
    (with their names) and score."""
    meta = STAGE / "mutants" / "src" / "assured_marl" / (m + ".meta")
    codes = json.loads(meta.read_text())["exit_code_by_key"] if meta.exists() else {}
    codes = {k: v for k, v in codes.items() if any(fnmatch.fnmatchcase(k, g) for g in globs)}
    eq = [k for k in codes if k in equivalent]
    killed = [k for k, v in codes.items() if v in KILLED and k not in equivalent]
    not_run = [k for k, v in codes.items() if v in NOT_RUN and k not in equivalent]
    survived = sorted(k for k, v in codes.items() if v not in KILLED | NOT_RUN and k not in equivalent)
    counted = len(killed) + len(survived)
    return {
        "module": m,
        "mutants": len(codes),
        "equivalent": len(eq),
        "killed": len(killed),
        "survived": survived,
        "not_run": len(not_run),
        "score": len(killed) / counted if counted else float("nan"),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--max-children", type=int, default=2)
    p.add_argument("--module", action="append", choices=sorted(MODULES), help="only these (default: all)")
    p.add_argument("--show-survivors", action="store_true")
    p.add_argument(
        "--mutants-from",
        type=Path,
        help="run only the mutants named in this file (one per line), e.g. last run's survivors",
    )
    args = p.parse_args()
    modules = args.module or list(MODULES)
    equivalent = equivalent_mutants()
    globs = {m: mutant_globs(m, MODULES[m][1]) for m in modules}
    where = stage(modules)
    t0 = time.perf_counter()
    mutmut = [sys.executable, "-m", "mutmut", "run", "--max-children", str(args.max_children)]
    env = {**os.environ, "ASSURED_MARL_TEST_PAPER_MASK": str(where / "paper_mask.json")}
    run = subprocess.run(
        mutmut
        + (args.mutants_from.read_text().split() if args.mutants_from else [g for m in modules for g in globs[m]]),
        cwd=where,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    seconds = time.perf_counter() - t0
    if run.returncode not in (0, 1):
        print(f"error: mutmut exited {run.returncode}: {run.stderr.strip()[-800:]}", file=sys.stderr)
        return run.returncode
    stale = stale_equivalents(equivalent, [g for m in modules for g in globs[m]])
    for name, now in stale.items():
        print(
            f"{EQUIVALENT.name}: {name}: now makes the change {now!r}, not the one its reason is about: read it again"
        )
    equivalent = {k: v for k, v in equivalent.items() if k not in stale}
    rows = [score(m, globs[m], equivalent) for m in modules]
    print(f"mutation testing took {seconds:.0f} s ({args.max_children} processes)")
    print(f"{'module':28s} {'mutants':>8s} {'equiv.':>7s} {'killed':>7s} {'survived':>9s} {'score':>7s}")
    for r in rows:
        n = len(r["survived"])
        print(f"{r['module']:28s} {r['mutants']:8d} {r['equivalent']:7d} {r['killed']:7d} {n:9d} {r['score']:7.1%}")
        if args.show_survivors:
            for name in r["survived"]:
                print(f"    survived: {name}")
    write_text(where / "scores.json", json.dumps({"seconds": seconds, "modules": rows}, indent=1))
    killed = sum(r["killed"] for r in rows)
    survived = sum(len(r["survived"]) for r in rows)
    mutants, eq = sum(r["mutants"] for r in rows), sum(r["equivalent"] for r in rows)
    print(f"{'all':28s} {mutants:8d} {eq:7d} {killed:7d} {survived:9d} {killed / max(1, killed + survived):7.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
