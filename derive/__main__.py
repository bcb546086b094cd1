"""Command line: ``python -m derive generate | check | ...`` (thin: parses, calls, prints)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from derive import render
from derive.airframes import AIRFRAMES, Airframe, AirframeError, builtin_airframe, load_airframe
from derive.outputs import all_outputs


def _airframe(spec: str) -> Airframe:
    """A built-in airframe name or the path of a parameter file."""
    return builtin_airframe(spec) if spec in AIRFRAMES else load_airframe(spec)


def _generate(args: argparse.Namespace) -> int:
    root = Path(args.root)
    changed = render.write_outputs(all_outputs(_airframe(args.airframe)), root)
    print(f"derive: {len(changed)} file(s) written or removed" + "".join(f"\n  {c}" for c in changed))
    return 0


def _check(args: argparse.Namespace) -> int:
    problems = render.check_outputs(all_outputs(_airframe(args.airframe)), Path(args.root))
    if problems:
        print("generated files are stale; run `make derive`:\n" + "\n".join(problems), file=sys.stderr)
        return 1
    print("generated files match a fresh derivation")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m derive", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    gen = sub.add_parser("generate", help="derive every model and write generated/ and docs/")
    gen.add_argument("--root", default=".", help="repository root to write into (default: .)")
    gen.add_argument("--airframe", default="os4", help=f"built-in airframe {AIRFRAMES} or a TOML file")
    gen.set_defaults(func=_generate)
    chk = sub.add_parser("check", help="fail when generated files differ from a fresh derivation")
    chk.add_argument("--root", default=".", help="repository root to compare (default: .)")
    chk.add_argument("--airframe", default="os4", help="the airframe the committed files were made with")
    chk.set_defaults(func=_check)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except AirframeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
