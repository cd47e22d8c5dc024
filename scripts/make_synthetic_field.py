"""`python scripts/make_synthetic_field.py --help` (same as `cropheight synth`)."""
import sys

from cropheight_jax.cli import main

if __name__ == "__main__":  # Dask's worker processes re-import the main script
    sys.exit(main(["synth", *sys.argv[1:]]))
