"""`python scripts/side_accuracy.py --help` (same as `cropheight side-accuracy`)."""
import sys

from cropheight_jax.cli import main

if __name__ == "__main__":  # Dask's worker processes re-import the main script
    sys.exit(main(["side-accuracy", *sys.argv[1:]]))
