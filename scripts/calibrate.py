"""`python scripts/calibrate.py --help` (same as `cropheight calibrate`)."""
import sys

from cropheight_jax.cli import main

if __name__ == "__main__":  # Dask's worker processes re-import the main script
    sys.exit(main(["calibrate", *sys.argv[1:]]))
