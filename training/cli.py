"""``mavguard-train``: learn a go/no-go envelope offline, evaluate it, benchmark the samplers.

The CLI only parses, calls and maps errors to exit codes; the work is in the modules it calls.
"""

from __future__ import annotations

import argparse
import json
import sys

import mavguard  # noqa: F401  (sets MAVLINK20 before anything imports pymavlink)
from mavguard.errors import MavguardError

from . import convert
from .problems import BUILTIN, get_problem


def _print_json(doc) -> None:
    json.dump(doc, sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


def cmd_problems(args) -> int:
    rows = [get_problem(name).summary() for name in BUILTIN]
    if args.json:
        _print_json({"problems": rows})
        return 0
    print(f"{'name':<11} {'dim':>3} {'valid':>6}  limits")
    for r in rows:
        lims = ", ".join(f"{l['qoi']} {'<=' if l['kind'] == 'max' else '>='} {l['value']:g}" for l in r["limits"])
        print(f"{r['name']:<11} {r['dim']:>3} {r['valid_share']:>6.3f}  {lims}")
    print("\nvalid = share of the fixed 10,000-input test set that the noise-free truth calls valid")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mavguard-train",
        description="Learn the go/no-go envelope of a system from as few and as cheap simulation runs as possible "
        "(stateless soft actor-critic, adaptive tolerance, SVM; paper Algorithm 1), and compare samplers.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("problems", help="list the built-in problems and their measured valid share")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_problems)
    convert.add_subcommand(sub)

    try:
        from . import commands
    except ImportError:  # pragma: no cover - during bring-up only
        commands = None
    if commands is not None:
        commands.add_subcommands(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MavguardError as exc:
        print(f"mavguard-train: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mavguard-train: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `| head` closed the pipe: not an error of ours
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
