"""``cropheight accuracy`` and ``cropheight side-accuracy`` (scripts/depth_accuracy.py,
scripts/side_accuracy.py): accuracy on synthetic data of known truth."""
from __future__ import annotations

import argparse
import math
import os
from typing import Sequence

from cropheight_jax.cli._common import EXIT_OK, add_common, positive_int, setting
from cropheight_jax.cli.reporting import guard
from cropheight_jax.errors import CropHeightError


def _accuracy_setup(args):
    """The accuracy commands' config (``--config`` then each ``--set``), their ``--json``
    directory checked, and the XLA pool sized as process_season.py sizes it (for the
    CPU times they print): ``(RunConfig, what limit_cpu_threads applied)``."""
    from cropheight_jax.config import RunConfig
    from cropheight_jax import cpu_pool
    cfg = RunConfig.from_toml(args.config) if args.config else RunConfig()
    for section, key, value in args.settings:
        cfg = cfg.override({section: {key: value}}, source="--set")
    if args.json and not os.path.isdir(os.path.dirname(os.path.abspath(args.json))):
        raise CropHeightError("output directory does not exist", file=args.json)
    cpu_pool.request_cpu_threads()
    return cfg, cpu_pool.limit_cpu_threads(cpu_pool.run_cpu_threads(cfg.engine.xla_cpu_threads))


def cmd_accuracy(argv: Sequence[str], prog: str = "cropheight accuracy") -> int:
    """``cropheight accuracy ARGS...``: prints the depth accuracy table; the exit code."""
    p = argparse.ArgumentParser(
        prog=prog, description="Depth method accuracy on synthetic sessions of known truth: "
        "method 1 and method 2 mean-height errors and the plant-count error per session "
        "(set-up A with each seed, B with seed + 1), their mean and worst, and the CPU time "
        "of the jitted per-frame step.")
    p.add_argument("--config", help="TOML file overriding any config field")
    p.add_argument("--set", dest="settings", type=setting, action="append", default=[],
                   metavar="SECTION.KEY=VALUE", help="override one field, e.g. "
                   "depth.row_line_half_m=0.05 (repeatable; applied after --config). The "
                   "[depth] table and engine.xla_cpu_threads change what is measured, and "
                   "[qa] the random rigs' flags")
    p.add_argument("--seeds", type=int, nargs="+", metavar="SEED",
                   help="seeds of the session pairs (default 1 1000 2000 3000)")
    p.add_argument("--setups", nargs="*", choices=("A", "B"), default=["A", "B"],
                   help="synthetic set-ups (default both; B always uses seed + 1; none: "
                   "only the random rigs)")
    p.add_argument("--rigs", type=int, default=None, metavar="N",
                   help="random rigs run through the whole engine (default 16, the README's "
                   "report seeds 1..16; 0 = none)")
    p.add_argument("--rig-seeds", type=int, nargs="+", metavar="SEED",
                   help="seeds of the random rigs (default 1..N; the parameters were chosen "
                   "on seeds 900-995, 1201-1232 and 1301-1332, so report others, e.g. the "
                   "README's 1-16)")
    p.add_argument("--rig-tops", choices=("in_view", "any"), default="in_view",
                   help="the random rigs' measured plots: in_view (default: each rig sees "
                   "the tops of the plants it measures) or any (tall plots may reach out of "
                   "the view; every plot cut off must be flagged near_camera)")
    p.add_argument("--rig-calibration-error", action="store_true",
                   help="the random rigs' calibration attributes are off the rig that "
                   "rendered them (mast height +-6 cm, pitch +-1.5 deg, drawn per seed): "
                   "what a wrong calibration costs and what the ground_offset flag catches")
    p.add_argument("--rig-level", action="store_true",
                   help="the random rigs' cameras level (default: each rolled about its "
                   "optical axis by up to 4 deg, the roll in its camera_roll_deg attribute)")
    p.add_argument("--rig-nominal-noise", action="store_true",
                   help="the random rigs' sensors all at the nominal depth noise (default: "
                   "each rig's noise drawn 0.5-4 times it, which the engine estimates per "
                   "session with depth.depth_noise=auto)")
    p.add_argument("--rig-frame-size", type=positive_int, nargs=2, metavar=("H", "W"),
                   help="every random rig's depth frames H x W pixels (default: each rig's "
                   "drawn from real sensor modes, 424x240 to 1280x720, "
                   "synth.depth.FRAME_SHAPES)")
    p.add_argument("--rig-travel", type=float, metavar="M",
                   help="every random rig's pass at a steady M metres per frame (default: "
                   "each pass's speed drawn, 1-15 cm per frame, swinging along the pass, a "
                   "third of them stopping once; synth.depth.rig_speed; 0.05: the passes "
                   "before it)")
    p.add_argument("--rig-ranges", choices=("generator", "wide"), default="generator",
                   help="the ranges the random rigs and their plantings are drawn from: "
                   "generator (default, synth.depth.RIG_RANGES) or wide (the probe's, "
                   "synth.depth.WIDE_RIG_RANGES: masts 1.5-4.5 m, pitch 20-80 deg, field of "
                   "view 45-100 deg, rows 0.35-2.2 m away and 0.45-1.1 m apart, plants "
                   "3-18 cm apart, plot CVs 2-16 %%)")
    p.add_argument("--rig-flat", action="store_true",
                   help="the ground under the random rigs' rows flat, the plane the "
                   "calibration describes (default: it undulates, synth.depth.rig_relief: "
                   "an RMS of 0.5-4 cm over wavelengths of 1.5-15 m, the vehicle riding the "
                   "ground under the camera)")
    p.add_argument("--rig-edge-fattening", action="store_true",
                   help="the random rigs' sensors fatten edges: a nearer surface's depth "
                   "spreads 0-3 px over a farther one (drawn per rig, "
                   "synth.depth.rig_edge_fattening), as window-based stereo matching does, "
                   "and each session's edge_fattening_px attribute says how far (the engine "
                   "drops those rims); default: no fattening, the sensor model the "
                   "parameters were chosen on")
    p.add_argument("--floor", action="store_true",
                   help="also give method 2's floor on the random rigs: its plot means had it "
                   "measured every plant it saw exactly (true heights; the plants hidden "
                   "under taller neighbours bounded by them), i.e. the error the hidden "
                   "plants alone leave")
    p.add_argument("--workdir", help="keep the random rigs' field and results here (reused "
                   "when the same rigs are asked again; default a temporary directory)")
    p.add_argument("--replot", action="store_true",
                   help="run only the per-plot stage again (registration, plot means, QA "
                   "flags) on the finished run of the same random rigs in --workdir: "
                   "[qa] and the per-plot [depth] fields "
                   "(config.depth.PLOT_STAGE_FIELDS) may differ from that run's, any "
                   "other [depth] field is an error; minutes instead of the whole engine")
    p.add_argument("--frames-per-plot", type=positive_int,
                   help="frames of each plot (default 30, as the documented figures)")
    p.add_argument("--plots", type=positive_int, help="plots per session (default 7)")
    p.add_argument("--json", metavar="OUT.json", help="write every number here")
    p.add_argument("--quiet", action="store_true", help="print the summary line only")
    add_common(p)
    args = p.parse_args(argv)
    if args.rig_travel is not None and not (math.isfinite(args.rig_travel)
                                            and 0 < args.rig_travel <= 1):
        p.error(f"--rig-travel needs 0 < M <= 1 (metres per frame), got {args.rig_travel}")
    if args.replot and not args.workdir:
        p.error("--replot needs --workdir (the finished run of the rigs)")
    if args.rig_frame_size and min(args.rig_frame_size) < 8:
        p.error(f"--rig-frame-size needs H, W >= 8, got {args.rig_frame_size[0]} "
                f"{args.rig_frame_size[1]}")

    def run():
        import json

        from cropheight_jax.bench import accuracy
        from cropheight_jax.bench.harness import jsonable
        cfg, threads = _accuracy_setup(args)

        def show(r):
            if not args.quiet:
                print(f"seed {r['seed']:5d} {r['setup']}: method 1 {r['method1_pct']:5.2f} %  "
                      f"method 2 {r['method2_pct']:5.2f} %  count {r['count_pct']:5.2f} %  "
                      f"step {r['step_cpu_ms_per_frame']:.2f} CPU-ms/frame", flush=True)
        res = {}
        if args.setups:
            res = accuracy.depth_accuracy(
                cfg.depth, seeds=args.seeds or accuracy.SEEDS, setups=args.setups,
                frames_per_plot=args.frames_per_plot or accuracy.FRAMES_PER_PLOT,
                n_plots=args.plots or accuracy.N_PLOTS, progress=show)
            s = res["summary"]
            if not args.quiet and len(s["by_setup"]) > 1:
                for su, m in s["by_setup"].items():
                    print(f"set-up {su} (mean): method 1 {m['method1_pct']:.2f} %, method 2 "
                          f"{m['method2_pct']:.2f} %, count {m['count_pct']:.2f} %")
            print(f"SUMMARY {len(res['sessions'])} sessions, mean (worst): method 1 "
                  f"{s['method1_pct_mean']:.2f} % ({s['method1_pct_worst']:.2f} %), method 2 "
                  f"{s['method2_pct_mean']:.2f} % ({s['method2_pct_worst']:.2f} %), count "
                  f"{s['count_pct_mean']:.2f} % ({s['count_pct_worst']:.2f} %); step "
                  f"{s['step_cpu_ms_per_frame']:.2f} CPU-ms/frame")
        if args.rig_seeds:
            rig_seeds = tuple(args.rig_seeds)
        elif args.rigs is None:
            rig_seeds = accuracy.REPORT_SEEDS
        else:
            rig_seeds = tuple(range(1, args.rigs + 1))
        if rig_seeds and args.rigs != 0:
            from cropheight_jax.synth.depth import NOISE_SIGMA_1M_M as NOMINAL_NOISE

            def fat(r):
                k = r.get("edge_fattening_px")
                return "" if k is None else f" fat {k} px"

            def show_rig(r):
                if not args.quiet:
                    print(f"rig {r['seed']:4d}: mast {r['mast_height_m']:.2f} m pitch "
                          f"{r['camera_pitch_deg']:4.1f} deg roll "
                          f"{r.get('camera_roll_deg', 0.0):+4.1f} deg hfov {r['hfov_deg']:4.1f} deg row "
                          f"{r['row_distance_m']:.2f} m spacing {r['row_spacing_m']:.2f} m "
                          f"plants {r.get('plant_spacing_m', math.nan):.3f} m "
                          f"noise {1e3 * r.get('noise_sigma_1m_m', NOMINAL_NOISE):.1f} mm "
                          f"frames {r['frame_shape'][1]}x{r['frame_shape'][0]} "
                          f"travel {100 * r.get('travel_m', 0.05):.1f} cm"
                          f"{' stop' if r.get('stop_frames') else ''}"
                          f"{fat(r)} "
                          f"{r['stage']:5s}: method 1 {r['method1_pct']:5.2f} %  method 2 "
                          f"{r['method2_pct']:5.2f} %  count {r['count_pct']:5.2f} %  worst plot "
                          f"{r['worst_plot_pct']:5.1f} %  flagged {r['flagged']}", flush=True)
            try:
                rr = accuracy.random_rig_accuracy(
                    cfg, seeds=rig_seeds,
                    frames_per_plot=args.frames_per_plot or accuracy.FRAMES_PER_PLOT,
                    n_plots=args.plots or accuracy.RIG_PLOTS, workdir=args.workdir,
                    tops=args.rig_tops, floor=args.floor,
                    calibration_error=args.rig_calibration_error, roll=not args.rig_level,
                    noise=not args.rig_nominal_noise,
                    frame_shape=tuple(args.rig_frame_size) if args.rig_frame_size else None,
                    travel=args.rig_travel, replot=args.replot, ranges=args.rig_ranges,
                    relief=not args.rig_flat, edge_fattening=args.rig_edge_fattening,
                    progress=show_rig)
            except ValueError as e:
                if not args.replot:
                    raise
                raise CropHeightError(str(e), file=args.workdir) from None
            r = rr["summary"]
            u = r["unflagged"]
            print(f"RIGS {len(rr['rigs'])} random rigs, {r['plots']} plots, mean over plots: "
                  f"method 1 {r['method1_pct_mean']:.2f} %, method 2 {r['method2_pct_mean']:.2f} "
                  f"%, count {r['count_pct_mean']:.2f} %; worst plot {r['worst_plot_pct']:.1f} %; "
                  f"QA: {r['wrong']} plots > {100 * accuracy.WRONG_FRAC:.0f} % off, "
                  f"{r['wrong_flagged']} of them flagged; {r['flagged']} flagged, "
                  f"{r['false_alarms']} false alarms ({r['good_flagged']} of the {r['good']} "
                  f"plots within {100 * accuracy.GOOD_FRAC:.0f} % flagged); unflagged plots: "
                  f"method 1 {u['method1_pct_mean']:.2f} %, "
                  f"method 2 {u['method2_pct_mean']:.2f} %, "
                  f"count {u['count_pct_mean']:.2f} %")
            if args.floor:
                print(f"FLOOR method 2 with every plant it saw measured exactly: "
                      f"{r['method2_floor_pct_mean']:.2f} % (mean over plots)")
            res["random_rigs"] = rr
        if args.json:
            from cropheight_jax.config.base import to_toml
            res["config"] = to_toml({"depth": cfg.depth})
            res["xla_cpu_threads"] = threads             # what the step's CPU time ran on
            res = jsonable(res)                          # no height for a plot: null
            with open(args.json, "w") as fh:
                json.dump(res, fh, indent=1, allow_nan=False)
        return EXIT_OK
    return guard(args, run)


def cmd_side_accuracy(argv: Sequence[str], prog: str = "cropheight side-accuracy") -> int:
    """``cropheight side-accuracy ARGS...``: prints the side accuracy table; the exit code."""
    from cropheight_jax.bench import side_accuracy as sa
    from cropheight_jax.synth import side_rgb as ss
    p = argparse.ArgumentParser(
        prog=prog, description="Side-view colour method accuracy on random synthetic passes "
        "of known truth (cropheight_jax.synth.side_rgb.random_pass): per pass, mean and worst "
        "per-frame height error, frames without a line, plots more than 10 %% off and whether "
        "they are flagged, false alarms, for the hue method and the K-means baseline; band "
        "estimation and step CPU times.")
    p.add_argument("--config", help="TOML file overriding any config field")
    p.add_argument("--set", dest="settings", type=setting, action="append", default=[],
                   metavar="SECTION.KEY=VALUE", help="override one field, e.g. "
                   "side_rgb.roi_half_height=0.1 (repeatable; after --config)")
    p.add_argument("--seeds", type=int, nargs="+", metavar="SEED",
                   help=f"one pass per seed (default the report seeds "
                   f"{sa.REPORT_SEEDS[0]}..{sa.REPORT_SEEDS[-1]}; the defaults were chosen on "
                   f"{sa.TUNE_SEEDS[0]}..{sa.TUNE_SEEDS[-1]}, --tune-seeds)")
    p.add_argument("--tune-seeds", action="store_true", help="run the seeds the defaults "
                   "were chosen on instead")
    p.add_argument("--frames-per-plot", type=positive_int, default=sa.FRAMES_PER_PLOT)
    p.add_argument("--plots", type=positive_int, default=sa.N_PLOTS)
    p.add_argument("--shape", type=positive_int, nargs=2, metavar=("H", "W"),
                   help="frame size (default 720 1280)")
    p.add_argument("--methods", nargs="+", choices=sa.METHODS, default=list(sa.METHODS))
    p.add_argument("--background", choices=ss.BACKGROUNDS, help="every pass before this "
                   "background (default: drawn per pass)")
    p.add_argument("--tree-mode", choices=ss.TREE_MODES, help="how a tree line differs from "
                   "the crop (default: dark or pale, drawn; exact: the crop's own hue and "
                   "saturation, which no band separates: every plot it puts off must be flagged)")
    p.add_argument("--json", metavar="OUT.json", help="write every number here")
    p.add_argument("--quiet", action="store_true", help="print the summary lines only")
    add_common(p)
    args = p.parse_args(argv)
    if args.tree_mode and args.background not in (None, "treeline"):
        p.error("--tree-mode needs --background treeline (or none)")
    if args.tree_mode and not args.background:
        args.background = "treeline"

    def run():
        import json

        from cropheight_jax.bench.harness import jsonable
        cfg, threads = _accuracy_setup(args)
        seeds = sa.TUNE_SEEDS if args.tune_seeds else (args.seeds or sa.REPORT_SEEDS)

        def show(r):
            if args.quiet:
                return
            cells = []
            for m in args.methods:
                e = r[m]
                worst = max(e["plot_pct"])
                cells.append(f"{m} {e['frame_pct']:6.2f} % (no line {e['no_line_pct']:4.1f} %, "
                             f"worst plot {worst:6.2f} %, flagged {sum(bool(f) for f in e['plot_flags'])}"
                             f"/{len(e['plot_flags'])})")
            print(f"seed {r['seed']:5d} {r['pass']:48s} " + "  ".join(cells), flush=True)
        res = sa.side_accuracy(cfg, seeds=seeds, n_plots=args.plots,
                               frames_per_plot=args.frames_per_plot, frame_shape=args.shape,
                               methods=args.methods, background=args.background,
                               tree_mode=args.tree_mode, progress=show)
        for m, s in res["summary"].items():
            print(f"SUMMARY {m}: {s['passes']} passes, per-frame error mean {s['frame_pct_mean']:.2f} %"
                  f" worst pass {s['frame_pct_worst']:.2f} %; frames without a line "
                  f"{s['no_line_pct_mean']:.2f} % (worst {s['no_line_pct_worst']:.2f} %); plots "
                  f"> {100 * sa.OFF_FRAC:.0f} % off {s['plots_off']}/{s['plots']}, flagged "
                  f"{s['plots_off_flagged']}; false alarms {s['false_alarms']} "
                  f"({s['false_alarm_pct']:.1f} %); band {s['band_s_median']:.2f} s/pass "
                  f"(worst {s['band_s_worst']:.2f}); step {s['step_ms_median']:.2f} CPU-ms/frame")
        if args.json:
            res["seeds"] = list(seeds)
            res["xla_cpu_threads"] = threads
            with open(args.json, "w") as fh:
                json.dump(jsonable(res), fh, indent=1, allow_nan=False)
        return EXIT_OK
    return guard(args, run)
