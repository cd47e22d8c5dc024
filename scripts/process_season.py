"""`python scripts/process_season.py --help` (same as `cropheight process`)."""
import sys

from cropheight_jax.cli import main

if __name__ == "__main__":  # Dask's worker processes re-import the main script
    sys.exit(main(["process", *sys.argv[1:]]))
