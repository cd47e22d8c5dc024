"""``cropheight report`` (scripts/report.py): the static HTML season report of a results
directory."""
from __future__ import annotations

import argparse
import sys
from typing import Sequence


def build_parser(prog: str = "cropheight report") -> argparse.ArgumentParser:
    """The parser of ``cropheight report``."""
    p = argparse.ArgumentParser(
        prog=prog, description="Write a static HTML season report (quality flags, histograms, growth "
        "curves, plot table, QA figures, run details) from a results directory.")
    p.add_argument("results_dir", help="output directory of process_season.py")
    p.add_argument("--field", metavar="FIELD.h5",
                   help="season file for frame images and truth (default: the input "
                   "recorded in run.json, if it still exists)")
    p.add_argument("--out", metavar="HTML",
                   help="HTML file to write (default RESULTS_DIR/report/index.html); the "
                   "figures are written beside it")
    p.add_argument("--inline", action="store_true",
                   help="embed the figures in the HTML file (one self-contained file)")
    p.add_argument("--quiet", action="store_true", help="print only the HTML path")
    p.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    return p


def report_main(argv: Sequence[str] | None = None, prog: str = "cropheight report") -> int:
    """``cropheight report RESULTS_DIR ...``: 0 on success, 2 on a user error."""
    from cropheight_jax.errors import CropHeightError
    from cropheight_jax.report import write_report
    args = build_parser(prog).parse_args(list(sys.argv[1:] if argv is None else argv))
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr))
    try:
        path = write_report(args.results_dir, field_path=args.field, out_html=args.out,
                            inline=args.inline, log=log)
    except CropHeightError as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return e.exit_code
    print(path)
    return 0


def cmd_report(argv: Sequence[str]) -> int:
    """``cropheight report ARGS...``: the exit code."""
    return report_main(argv, prog="cropheight report")
