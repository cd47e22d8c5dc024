"""`python scripts/ingest.py --help` (same as `cropheight ingest`)."""
import sys

from cropheight_jax.cli.ingest import ingest_main

if __name__ == "__main__":  # Dask's worker processes re-import the main script
    sys.exit(ingest_main(sys.argv[1:], prog="ingest.py"))
