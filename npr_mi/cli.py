"""The ``npr-mi`` command line: argument parsing and validation, then one library call per verb.

Every verb validates its arguments up front; bad input ends with a one-line
``npr-mi: error: ...`` naming the file or argument and exit status 2.
"""
from __future__ import annotations

import argparse
import os
import sys


class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def _positive_int(name):
    def parse(s):
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer, got {s!r}")
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name}: must be >= 1, got {v}")
        return v
    return parse


def _nonneg_int(name):
    def parse(s):
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer, got {s!r}")
        if v < 0:
            raise argparse.ArgumentTypeError(f"{name}: must be >= 0, got {v}")
        return v
    return parse


# ---------------------------------------------------------------- verbs ---
# Each verb: a `_add_<verb>(sub)` that declares its arguments and a
# `_cmd_<verb>(args)` that validates and calls the library.

VERBS: list = []


def verb(add):
    VERBS.append(add)
    return add


# ----------------------------------------------------------------- main ---
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="npr-mi", description=__doc__.splitlines()[0])
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant (default: $NPR_MI_VARIANT or llvm_ad_rgb)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    for add in VERBS:
        add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.quiet:
        os.environ["NPR_MI_QUIET"] = "1"
    try:
        import npr_mi

        npr_mi.set_variant(args.variant)
        return int(args.func(args) or 0)
    except (CLIError, ValueError, FileNotFoundError, PermissionError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"npr-mi: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
