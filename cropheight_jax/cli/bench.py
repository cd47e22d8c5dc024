"""``python scripts/bench.py`` and ``python scripts/bench_memory.py``: the engine's speed
against the read floor and a per-frame reference (:mod:`cropheight_jax.bench.harness`),
and its peak memory against season length (:mod:`cropheight_jax.bench.memory`)."""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from typing import Sequence

from cropheight_jax.bench.harness import (DEFAULT_FRAMES, DEPTH_SHAPE, SIDE_SHAPE, jsonable,
                                          machine_info, make_bench_field, print_report, run_bench,
                                          run_scale, truncate_field)


def bench_main(argv: Sequence[str] | None = None) -> int:
    """``python scripts/bench.py [FIELD.h5] ...``: prints the report; 0 when done."""
    ap = argparse.ArgumentParser(
        prog="bench.py",
        description="Engine vs read floor vs a per-frame OpenCV/NumPy reference, side by side "
        "on one field; per-stage timings of the jitted kernels.")
    ap.add_argument("field", nargs="?", help="season file (default: a synthetic field made on "
                    "the fly, side 1080x1920 + depth 480x640)")
    ap.add_argument("--frames", type=int, default=DEFAULT_FRAMES,
                    help=f"side frames of the synthetic field (default {DEFAULT_FRAMES}; its depth "
                    "session gets twice as many); with FIELD: benchmark only the first N frames "
                    "of each modality (a truncated copy)")
    ap.add_argument("--json", metavar="OUT.json", help="write every number (and the machine) here")
    ap.add_argument("--profile", metavar="DIR", help="wrap the cold engine run in jax.profiler.trace(DIR)")
    ap.add_argument("--no-stages", action="store_true", help="skip the per-stage timings")
    ap.add_argument("--repeats", type=int, default=2,
                    help="measure the warm engine, read floor and reference (with --scale: each "
                    "size) this many times, keep the fastest (default 2)")
    ap.add_argument("--scale", action="store_true",
                    help="instead: engine on N and 10N frames of one modality (--scale-modality)")
    ap.add_argument("--scale-modality", choices=("depth", "side_rgb"), default="depth")
    ap.add_argument("--memory", action="store_true",
                    help="instead: peak memory against season length (scripts/bench_memory.py)")
    ap.add_argument("--fixed-cost", action="store_true",
                    help="instead: the fixed cost of a run (process_season.py on a one-plot, "
                    "few-frame field of both modalities, fresh processes, split into phases)")
    ap.add_argument("--keep-field", metavar="PATH", help="write the synthetic field here and keep it")
    ap.add_argument("--compression", choices=("lzf", "blosc", "gzip", "none"), default="lzf",
                    help="filter of the synthetic field's frames (default lzf, the writer's "
                    "default; blosc needs hdf5plugin)")
    args = ap.parse_args(argv)
    log = lambda s: print(f"[bench] {s}", file=sys.stderr, flush=True)
    # before anything starts JAX: the XLA CPU pool the engine would size for a user's run
    from cropheight_jax.config import RunConfig
    from cropheight_jax import cpu_pool
    cpu_pool.request_cpu_threads()          # as process_season.py does
    threads = cpu_pool.limit_cpu_threads(cpu_pool.run_cpu_threads(RunConfig().engine.xla_cpu_threads))
    log(f"XLA CPU threads: {threads['note']}")

    if args.memory:
        return bench_memory_main(["--frames", str(args.frames)])
    if args.fixed_cost:
        from cropheight_jax.bench.fixed_cost import format_fixed_cost, measure_fixed_cost
        res = {"machine": machine_info(),
               "fixed_cost": measure_fixed_cost(repeats=max(1, args.repeats + 1),
                                                field=args.field)}
        print(format_fixed_cost(res["fixed_cost"]))
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(jsonable(res), fh, indent=1)
        return 0
    if args.scale:
        n = args.frames
        res = {"machine": machine_info(),
               "scale": run_scale(args.scale_modality, n, repeats=args.repeats, log=log)}
        sc = res["scale"]
        for r in sc["runs"]:
            times = sc["all_seconds"][str(r["frames"])]
            print(f"{sc['modality']}: {r['frames']} frames in {r['seconds']:.2f} s "
                  f"({r['loop_fps']:.1f} fps; best of {len(times)}, all: "
                  f"{', '.join(f'{x:.2f}' for x in times)} s)")
        print(f"read floor: {sc['runs'][0]['floor_fps']:.1f} and {sc['runs'][1]['floor_fps']:.1f} "
              f"fps (ratio {sc['floor_fps_ratio']:.3f})")
        print(f"SCALE {sc['modality']}: {sc['frame_ratio']:.1f}x frames took "
              f"{sc['time_ratio']:.2f}x the time; fps ratio {sc['fps_ratio']:.3f} "
              f"(flat = 1.00 +- 0.10: {'ok' if abs(sc['fps_ratio'] - 1) <= 0.1 else 'NOT flat'})")
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(jsonable(res), fh, indent=1)
        return 0

    tmp = None
    path = args.field
    if path is None:
        if args.keep_field:
            path = args.keep_field
        else:
            tmp = tempfile.mkdtemp(prefix="cropheight-bench-field-")
            path = os.path.join(tmp, "bench_field.h5")
        log(f"making a synthetic field ({args.frames} side frames of {SIDE_SHAPE[0]}x"
            f"{SIDE_SHAPE[1]}, {2 * args.frames} depth frames of {DEPTH_SHAPE[0]}x"
            f"{DEPTH_SHAPE[1]}) ...")
        t = time.perf_counter()
        make_bench_field(path, args.frames, compression=args.compression)
        log(f"field made in {time.perf_counter() - t:.0f} s")
    elif "--frames" in (argv if argv is not None else sys.argv[1:]):
        tmp = tempfile.mkdtemp(prefix="cropheight-bench-field-")
        src, path = path, os.path.join(tmp, "bench_field.h5")
        truncate_field(src, path, args.frames)
        log(f"benchmarking the first {args.frames} frames of each modality of {src}")
    try:
        res = run_bench(path, profile_dir=args.profile, repeats=max(1, args.repeats),
                        do_stages=not args.no_stages, log=log)
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    print_report(res)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(jsonable(res), fh, indent=1)
        log(f"wrote {args.json}")
    return 0


def bench_memory_main(argv: Sequence[str] | None = None) -> int:
    """``python scripts/bench_memory.py [--modality M] [--frames N] ...``: prints the peak
    resident set of a short and a long season; 0 when done."""
    from cropheight_jax.bench.memory import memory_runs
    ap = argparse.ArgumentParser(description="Peak memory of the engine against season length "
                                 "(issue: memory bounded by the batch).")
    ap.add_argument("--modality", choices=("depth", "side_rgb"), default="depth")
    ap.add_argument("--frames", type=int, default=200, help="frames of the short season")
    ap.add_argument("--factor", type=int, default=10, help="long season = factor x frames")
    ap.add_argument("--frames-per-plot", type=int, default=50,
                    help="frames of each plot, the same in both seasons")
    ap.add_argument("--batch", type=int, default=8)
    args = ap.parse_args(argv)
    rows = memory_runs(modality=args.modality, frames=args.frames, factor=args.factor,
                       frames_per_plot=args.frames_per_plot, batch=args.batch)
    batch_mb = rows[0][2] * args.batch / 2**20
    print(f"{'frames':>8} {'plots':>6} {'frames/plot':>12} {'peak RSS MB':>12} "
          f"{'RSS at 1st / last checkpoint MB':>32}")
    for f, r, _, plots, fpp in rows:
        print(f"{f:>8} {plots:>6} {fpp:>12} {r['peak_mb']:>12.1f} "
              f"{r['first_mb']:>18.1f} / {r['last_mb']:.1f}")
    diff = rows[1][1]["peak_mb"] - rows[0][1]["peak_mb"]
    grow = rows[1][1]["last_mb"] - rows[1][1]["first_mb"]
    print(f"peak difference {diff:.1f} MB; one batch of frames = {batch_mb:.1f} MB "
          f"({diff / batch_mb:.2f} batches); growth during the long session {grow:.1f} MB "
          f"(separate processes differ by tens of MB in their malloc arenas alone)")
    return 0
