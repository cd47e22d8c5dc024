"""`python scripts/depth_accuracy.py --help` (same as `cropheight accuracy`)."""
import sys

from cropheight_jax.cli import main

if __name__ == "__main__":  # Dask's worker processes re-import the main script
    sys.exit(main(["accuracy", *sys.argv[1:]]))
