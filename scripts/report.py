"""`python scripts/report.py RESULTS_DIR [--field FIELD.h5] [--out report.html]` (same as `cropheight report`)."""
import sys

from cropheight_jax.cli.report import report_main

if __name__ == "__main__":  # Dask's worker processes re-import the main script
    sys.exit(report_main(sys.argv[1:], prog="report.py"))
