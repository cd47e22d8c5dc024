"""``cropheight validate`` (scripts/validate_season.py): every problem of a season file."""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

from cropheight_jax.cli._common import EXIT_OK, EXIT_USER, add_common
from cropheight_jax.cli.reporting import guard


def cmd_validate(argv: Sequence[str], prog: str = "cropheight validate") -> int:
    """``cropheight validate FIELD.h5``: prints every problem; 0 if there is none, else 2."""
    p = argparse.ArgumentParser(prog=prog, description="Check a season file against format v1 "
                                "and list every problem with its HDF5 path.")
    p.add_argument("field", help="season file (.h5)")
    p.add_argument("--allow-external", action="store_true")
    p.add_argument("--quiet", action="store_true", help="print nothing for a valid file")
    add_common(p)
    args = p.parse_args(argv)

    def run():
        from cropheight_jax.io.schema import validate
        problems = validate(args.field, allow_external=args.allow_external,
                            require_stored=True)
        for pr in problems:
            print(f"{args.field}: {pr.h5path}: {pr.message}")
        if problems:
            print(f"{len(problems)} problem(s) found", file=sys.stderr)
            return EXIT_USER
        if not args.quiet:
            print(f"{args.field}: valid season file (format v1)")
        return EXIT_OK
    return guard(args, run)
