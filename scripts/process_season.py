"""`python scripts/process_season.py --help` (same as `cropheight process`)."""
import sys

from cropheight_jax.cli import exit_now, main

if __name__ == "__main__":  # Dask's worker processes re-import the main script
    exit_now(main(["process", *sys.argv[1:]]))
