"""The ``assured-marl`` command: one subcommand per stage.

User errors (bad files, bad bounds, infeasible constraints) print one line and exit non-zero;
a bug still shows its traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .domain import DomainError, load_domain

EXIT_USAGE = 1
EXIT_INFEASIBLE = 2


def _domain(args: argparse.Namespace):
    d = load_domain(args.domain)
    if any(getattr(args, k, None) is not None for k in ("c1", "c2", "c3")):
        d = d.with_constraints(getattr(args, "c1", None), getattr(args, "c2", None), getattr(args, "c3", None))
    return d


def cmd_abstract(args: argparse.Namespace) -> int:
    from .model import build_amdp, write_prism
    from .abstraction import prism_properties_file
    from .atomic import write_text

    amdp = build_amdp(_domain(args))
    out = write_prism(amdp, args.output)
    write_text(Path(out).with_suffix(".props"), prism_properties_file(amdp.domain))
    s = amdp.summary()
    print(f"wrote {out} (+ {Path(out).with_suffix('.props').name})")
    print(f"states {s['states']:,}  transitions {s['transitions']:,}  choices {s['choices']:,}  build {s['build_seconds']:.2f} s")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from .model import build_amdp

    amdp = build_amdp(_domain(args))
    for prop in args.property:
        print(f"{prop}: {amdp.check(prop)}")
    return 0


def _add_bounds(p: argparse.ArgumentParser) -> None:
    p.add_argument("--c1", type=float, help="lower bound on P(F finished) (default: the domain file's)")
    p.add_argument("--c2", type=float, help="battery fraction that must remain (default: the domain file's)")
    p.add_argument("--c3", type=float, help="upper bound on expected joint risk (default: the domain file's)")


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="assured-marl", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("abstract", help="stage 1: export the AMDP as PRISM text and print its size")
    p.add_argument("domain")
    p.add_argument("-o", "--output", default="build/model.prism")
    _add_bounds(p)
    p.set_defaults(func=cmd_abstract)

    p = sub.add_parser("check", help="model-check PCTL properties on the AMDP with Storm")
    p.add_argument("domain")
    p.add_argument("property", nargs="+")
    _add_bounds(p)
    p.set_defaults(func=cmd_check)

    for extra in _EXTRA_COMMANDS:
        extra(sub)
    return ap


_EXTRA_COMMANDS: list = []


def main(argv: list[str] | None = None) -> int:
    from .model import CheckError

    args = parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (DomainError, CheckError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
