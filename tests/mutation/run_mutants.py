"""``make mutants``: mutation testing of the code the guarantees rest on, with mutmut.

mutmut 3 imports the mutated package from ``mutants/src``, so for each module the package is
staged under ``build/mutation/<module>/src/`` with the tests and the data they read, and mutmut
runs there, one module at a time (each module's run and its score stand on their own). Only the
tests marked ``guard`` run (in-process and fast: a test that runs the command line in a
subprocess would import the unmutated package). The score per module is killed / (mutants -
equivalent), where the equivalent mutants are listed with a reason in ``equivalent.txt``.

Usage: ``python tests/mutation/run_mutants.py [--max-children N] [--module NAME ...]``
"""

from __future__ import annotations

import argparse
import json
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
    "vocabulary.py": "the one test of C1 to C3 (meets), its tolerance, the PCTL builders",
    "synthesis/verification.py": "worst case over a mask, the induced DTMC, battery on every run",
    "synthesis/masks.py": "mask derivation, certificate and refinement",
    "domain.py": "domain validation",
    "abstraction/prism.py": "the PRISM export: guards, updates, rewards; the size estimate",
    "learning/env.py": "the simulator's mask enforcement and its abstraction function",
}
"""The modules mutated, relative to the package, with what in them the guarantees rest on."""

KILLED = {1, 3, 36, 37, -24, 24, 152, 255, -11, -9}  # failed tests, timeouts and crashes all kill
NOT_RUN = {None, 2}


def equivalent_mutants() -> dict[str, str]:
    """``equivalent.txt``: one ``mutant-name  reason`` per line; ``#`` starts a comment."""
    out = {}
    for line in EQUIVALENT.read_text().splitlines() if EQUIVALENT.exists() else []:
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, reason = line.partition(" ")
            if not reason.strip():
                raise SystemExit(f"{EQUIVALENT.name}: {name}: give a one-line reason")
            out[name] = reason.strip()
    return out


def stage_dir(module: str) -> Path:
    """Where ``module`` is staged and mutated (``build/mutation/learning.env``)."""
    return STAGE / module.removesuffix(".py").replace("/", ".")


def stage(module: str) -> Path:
    """A copy of the package under ``src/``, with the tests, the data and mutmut's config."""
    where = stage_dir(module)
    if where.exists():
        shutil.rmtree(where)  # build/ is the project's own scratch space
    (where / "src").mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "mutation")
    shutil.copytree(ROOT / "lib" / "assured_marl", where / "src" / "assured_marl", ignore=ignore)
    shutil.copytree(ROOT / "tests", where / "tests", ignore=ignore)
    shutil.copytree(ROOT / "data", where / "data", ignore=ignore)
    only = f'"src/assured_marl/{module}"'
    (where / "pyproject.toml").write_text(
        "[tool.pytest.ini_options]\n"
        'testpaths = ["tests"]\n'
        'markers = ["guard: fast in-process tests of the code the guarantees rest on (make mutants runs these)"]\n'
        "\n[tool.mutmut]\n"
        'source_paths = ["src"]\n'
        f"only_mutate = [{only}]\n"
        'also_copy = ["data"]\n'
        'pytest_add_cli_args_test_selection = ["-m", "guard", "-p", "no:cacheprovider", "tests"]\n'
        'pytest_add_cli_args = ["-x", "-q", "-p", "no:randomly"]\n'
    )
    return where


def score(m: str, equivalent: dict[str, str], seconds: float) -> dict:
    """One module's mutants, killed, equivalent, survived (with their names) and score."""
    meta = stage_dir(m) / "mutants" / "src" / "assured_marl" / (m + ".meta")
    codes = json.loads(meta.read_text())["exit_code_by_key"] if meta.exists() else {}
    eq = [k for k in codes if k in equivalent]
    killed = [k for k, v in codes.items() if v in KILLED and k not in equivalent]
    survived = sorted(k for k, v in codes.items() if v not in KILLED and k not in equivalent)
    counted = len(codes) - len(eq)
    return {
        "module": m,
        "mutants": len(codes),
        "equivalent": len(eq),
        "killed": len(killed),
        "survived": survived,
        "score": len(killed) / counted if counted else float("nan"),
        "seconds": round(seconds),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--max-children", type=int, default=2)
    p.add_argument("--module", action="append", choices=sorted(MODULES), help="only these (default: all)")
    p.add_argument("--show-survivors", action="store_true")
    args = p.parse_args()
    modules = args.module or list(MODULES)
    equivalent = equivalent_mutants()
    mutmut = [sys.executable, "-m", "mutmut", "run", "--max-children", str(args.max_children)]
    print(
        f"{'module':28s} {'mutants':>8s} {'equiv.':>7s} {'killed':>7s} {'survived':>9s} {'score':>7s} {'seconds':>8s}"
    )
    rows = []
    for m in modules:
        t0 = time.perf_counter()
        run = subprocess.run(mutmut, cwd=stage(m), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if run.returncode not in (0, 1):
            print(f"error: mutmut on {m} exited {run.returncode}: {run.stderr.strip()[-500:]}", file=sys.stderr)
            return run.returncode
        r = score(m, equivalent, time.perf_counter() - t0)
        rows.append(r)
        n = len(r["survived"])
        print(
            f"{m:28s} {r['mutants']:8d} {r['equivalent']:7d} {r['killed']:7d} {n:9d} {r['score']:7.1%} {r['seconds']:8d}",
            flush=True,
        )
        if args.show_survivors:
            for name in r["survived"]:
                print(f"    survived: {name}", flush=True)
    write_text(STAGE / "scores.json", json.dumps({"modules": rows}, indent=1))
    total = sum(r["mutants"] - r["equivalent"] for r in rows)
    killed = sum(r["killed"] for r in rows)
    print(
        f"{'all':28s} {sum(r['mutants'] for r in rows):8d} {sum(r['equivalent'] for r in rows):7d} {killed:7d} {total - killed:9d} {killed / max(total, 1):7.1%}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
