"""`python scripts/bench.py [FIELD.h5] [--frames N] [--json OUT.json] [--profile DIR] [--scale] [--memory]`

The engine side by side with the read floor and a per-frame OpenCV/NumPy
reference on one field (see cropheight_jax/bench/harness.py).
"""
import sys

from cropheight_jax.cli.bench import bench_main

if __name__ == "__main__":  # Dask's worker processes re-import the main script
    sys.exit(bench_main())
