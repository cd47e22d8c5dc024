"""``cropheight export``: a results directory's plot heights for breeding databases."""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

from cropheight_jax.cli._common import EXIT_OK, add_common
from cropheight_jax.cli.reporting import run_reporting_errors
from cropheight_jax.errors import ConfigError


def build_export_parser(prog: str = "cropheight export") -> argparse.ArgumentParser:
    """The parser of ``cropheight export``."""
    p = argparse.ArgumentParser(
        prog=prog, description="Export a results directory's plot heights for breeding "
        "databases: BrAPI v2 observations (JSON) and/or a field-book CSV.")
    p.add_argument("results_dir", help="output directory of cropheight process")
    p.add_argument("--brapi", metavar="JSON", help="write BrAPI v2 ObservationNewRequest list")
    p.add_argument("--fieldbook", metavar="CSV",
                   help="write plot_id, trait, value, timestamp CSV")
    p.add_argument("--config", metavar="TOML",
                   help="[brapi] table overriding the run's (variable name/DbId, studyDbId)")
    p.add_argument("--method", action="append", metavar="NAME",
                   help="methods to export (default all: color, frames, registered)")
    add_common(p)
    return p


def cmd_export(argv: Sequence[str], prog: str = "cropheight export") -> int:
    """``cropheight export RESULTS_DIR --brapi/--fieldbook FILE``: the exit code."""
    args = build_export_parser(prog).parse_args(list(argv))

    def run() -> int:
        from cropheight_jax.io.export import export_results
        if not args.brapi and not args.fieldbook:
            raise ConfigError("give --brapi FILE and/or --fieldbook FILE")
        res = export_results(args.results_dir, brapi=args.brapi, fieldbook=args.fieldbook,
                             config=args.config, methods=args.method)
        for path, n in res.items():
            print(f"{path}: {n} observations", file=sys.stderr)
        return EXIT_OK

    return run_reporting_errors(run, debug=args.debug)
