"""`python scripts/validate_season.py --help` (same as `cropheight validate`)."""
import sys

from cropheight_jax.cli import main

if __name__ == "__main__":  # Dask's worker processes re-import the main script
    sys.exit(main(["validate", *sys.argv[1:]]))
