"""Peak memory of the engine against season length (issue: memory bounded by the batch).

Makes two synthetic fields of one modality with the same frame size and the same
plots (``--frames-per-plot``), one with 10x the plots (so 10x the frames) of the
other, processes each in a fresh subprocess and prints the peak RSS of each, their
difference and the size of one batch of frames (see cropheight_jax/bench/memory.py).

    python scripts/bench_memory.py [--modality depth|side_rgb] [--frames 200]
        [--frames-per-plot 50] [--batch 8]
"""
import sys

from cropheight_jax.cli.bench import bench_memory_main as main

if __name__ == "__main__":  # Dask's worker processes re-import the main script
    sys.exit(main())
