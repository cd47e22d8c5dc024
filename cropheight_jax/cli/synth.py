"""``cropheight synth`` (scripts/make_synthetic_field.py): a synthetic season file of known truth."""
from __future__ import annotations

import argparse
import math
import os
from typing import Sequence

from cropheight_jax.cli._common import EXIT_OK, add_common, positive_int
from cropheight_jax.cli.reporting import guard
from cropheight_jax.errors import CropHeightError


def cmd_synth(argv: Sequence[str], prog: str = "cropheight synth") -> int:
    """``cropheight synth OUT.h5 ...``: writes the synthetic field, prints its path; the exit
    code."""
    p = argparse.ArgumentParser(prog=prog, description="Write a synthetic season file with "
                                "known truth (side-view colour and/or depth sessions).")
    p.add_argument("out", help="output .h5")
    p.add_argument("--modality", choices=("side_rgb", "depth", "both"), default="both")
    p.add_argument("--plots", type=positive_int,
                   help="plots in the field (default 7; per random rig 4)")
    p.add_argument("--frames-per-plot", type=positive_int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--side-shape", type=positive_int, nargs=2, default=None,
                   metavar=("H", "W"), help="side frames (default 540 960; 720 1280 with "
                   "--random-passes)")
    p.add_argument("--random-passes", type=int, default=0, metavar="N",
                   help="side sessions: N random passes (crop, background, scale, ground row, "
                   "camera, 4 plots with height steps; from --seed) instead of the 3 scenes")
    p.add_argument("--depth-shape", type=positive_int, nargs=2, default=None,
                   metavar=("H", "W"), help="depth frames (default 480 640; with "
                   "--random-rigs each rig's own, synth.depth.FRAME_SHAPES)")
    p.add_argument("--compression", choices=("none", "lzf", "gzip", "blosc"), default="lzf")
    p.add_argument("--random-rigs", type=positive_int, metavar="N",
                   help="instead: N depth sessions of random rigs (synth.depth.random_session, "
                   "seeds SEED..SEED+N-1; --plots plots each, default 4)")
    p.add_argument("--rig-travel", type=float, metavar="M",
                   help="with --random-rigs: every pass at a steady M metres per frame "
                   "(default: each pass's own speed, synth.depth.rig_speed)")
    p.add_argument("--rig-ranges", choices=("generator", "wide"), default="generator",
                   help="with --random-rigs: the ranges the rigs and plantings are drawn from "
                   "(wide: the probe's wider ones, synth.depth.WIDE_RIG_RANGES)")
    p.add_argument("--rig-flat", action="store_true",
                   help="with --random-rigs: the ground under the rows flat (default: it "
                   "undulates, synth.depth.rig_relief)")
    p.add_argument("--rig-edge-fattening", action="store_true",
                   help="with --random-rigs: the sensors fatten edges, a nearer surface's "
                   "depth spread 0-3 px over a farther one (synth.depth.rig_edge_fattening), "
                   "written as each session's edge_fattening_px attribute; default: none)")
    p.add_argument("--geo", action="store_true",
                   help="also write a field map (OUT_map.geojson) and GNSS tracks "
                   "(OUT_<session>.nmea/.csv), frame times in UTC (needs [gis])")
    add_common(p)
    args = p.parse_args(argv)
    if args.rig_travel is not None and not (math.isfinite(args.rig_travel)
                                            and 0 < args.rig_travel <= 1):
        p.error(f"--rig-travel needs 0 < M <= 1 (metres per frame), got {args.rig_travel}")

    def run():
        from cropheight_jax.synth.field import make_random_depth_field, make_synthetic_field
        if args.geo:
            from cropheight_jax.io.geo import require_gis
            require_gis("--geo")
        d = os.path.dirname(os.path.abspath(args.out))
        if not os.path.isdir(d):
            raise CropHeightError("output directory does not exist", file=d)
        if args.random_rigs:
            make_random_depth_field(args.out, seeds=range(args.seed, args.seed + args.random_rigs),
                                    n_plots=args.plots or 4, frames_per_plot=args.frames_per_plot,
                                    depth_shape=tuple(args.depth_shape)
                                    if args.depth_shape else None,
                                    compression=args.compression, travel=args.rig_travel,
                                    ranges=args.rig_ranges, relief=not args.rig_flat,
                                    edge_fattening=args.rig_edge_fattening)
            print(args.out)
            return EXIT_OK
        make_synthetic_field(args.out, modality=args.modality, n_plots=args.plots or 7,
                             frames_per_plot=args.frames_per_plot, seed=args.seed,
                             side_shape=tuple(args.side_shape) if args.side_shape else None,
                             depth_shape=tuple(args.depth_shape or (480, 640)),
                             compression=args.compression,
                             geo=args.geo, random_passes=args.random_passes)
        print(args.out)
        return EXIT_OK
    return guard(args, run)
