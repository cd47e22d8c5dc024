"""Command-line interface: argument parsing and validation, then calls into
engine / io / synth. Nothing else lives here.

Every user mistake (bad file, bad flag value, unwritable output) ends as one
line on stderr and exit code 2; ``--debug`` shows the traceback instead.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from typing import Sequence

from cropheight_jax.errors import ConfigError, CropHeightError
from cropheight_jax.io.errors import run_reporting_errors

EXIT_OK, EXIT_USER = 0, 2


def _positive_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}")
    return v


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--debug", action="store_true", help="show tracebacks for errors")


# ----------------------------------------------------------------------------- process
def build_process_parser(prog: str = "cropheight process") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="Measure crop height in every session of a season file and "
        "write plot-level height tables (plot_heights.csv/.parquet, plot_histograms.csv, "
        "frames.h5, run.json).")
    p.add_argument("field", nargs="?", help="season file (.h5), format v1")
    p.add_argument("--out", help="output directory (default: <FIELD stem>_results/ beside it)")
    p.add_argument("--config", help="TOML file overriding any config field")
    p.add_argument("--sessions", nargs="+", metavar="NAME", help="process only these sessions")
    p.add_argument("--batch", type=_positive_int,
                   help="frames per jitted call, every modality (default: 8 depth, 1 side_rgb)")
    p.add_argument("--segmentation", choices=("hue", "kmeans"),
                   help="side_rgb segmentation: the paper's hue band (default) or the K-means "
                   "baseline")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bars or summary")
    p.add_argument("--print-config", action="store_true",
                   help="print the effective config as TOML and exit")
    p.add_argument("--demo", nargs="?", const="", metavar="DIR",
                   help="make the built-in synthetic demo field (in DIR or a temporary "
                   "directory), process it and print the error against truth")
    p.add_argument("--allow-external", action="store_true",
                   help="allow HDF5 external links/storage and virtual datasets outside the file")
    p.add_argument("--workers", type=_positive_int,
                   help="fan sessions out over a local Dask cluster of N workers")
    p.add_argument("--dask-scheduler", metavar="ADDRESS",
                   help="fan sessions out over an existing Dask scheduler (its workers' "
                   "XLA and decode pools are sized as for --workers unless "
                   "engine.xla_cpu_threads = 0)")
    p.add_argument("--report", action="store_true",
                   help="also write the HTML season report (needs the [report] extra)")
    _add_common(p)
    return p


def effective_config(args) -> "RunConfig":
    from cropheight_jax.config import RunConfig
    import dataclasses
    cfg = RunConfig.from_toml(args.config) if args.config else RunConfig()
    if args.batch is not None:
        cfg = dataclasses.replace(cfg, engine=dataclasses.replace(
            cfg.engine, batch_size=args.batch, side_rgb_batch_size=args.batch))
    if args.segmentation is not None:
        cfg = cfg.override({"side_rgb": {"segmentation": args.segmentation}},
                           source="--segmentation")
    return cfg


def cmd_process(argv: Sequence[str], prog: str = "cropheight process") -> int:
    args = build_process_parser(prog).parse_args(argv)
    return _guard(args, lambda: _process(args))


def _process(args) -> int:
    cfg = effective_config(args)
    if args.print_config:
        sys.stdout.write(cfg.to_toml())
        return EXIT_OK
    # this process is the run's own: the run sizes XLA's CPU pool when it starts JAX
    from cropheight_jax.engine import devices
    devices.request_cpu_threads()
    if args.demo is not None:
        return _demo(args, cfg)
    if not args.field:
        raise ConfigError("no season file given (usage: process_season.py FIELD.h5, "
                          "or --demo for the built-in demo field)")
    _run_and_report(args, cfg, args.field, args.out)
    return EXIT_OK


def _run_and_report(args, cfg, field, out):
    from cropheight_jax.engine.run import process_season
    from cropheight_jax.engine.summary import format_summary
    if args.workers or args.dask_scheduler:
        from cropheight_jax.engine.distributed import process_season_dask
        res = process_season_dask(field, out, config=cfg, sessions=args.sessions,
                                  resume=args.resume, allow_external=args.allow_external,
                                  workers=args.workers, scheduler=args.dask_scheduler,
                                  progress=not args.quiet)
    else:
        res = process_season(field, out, config=cfg, sessions=args.sessions, resume=args.resume,
                             progress=not args.quiet, allow_external=args.allow_external,
                             log=lambda s: print(s, file=sys.stderr))
    if not args.quiet:
        print(format_summary(res), file=sys.stderr)
        print(f"outputs in {res.out_dir}", file=sys.stderr)
    if args.report:
        from cropheight_jax.report import write_report
        html = write_report(res.out_dir, field_path=field)
        if not args.quiet:
            print(f"report: {html}", file=sys.stderr)
    return res


def _demo(args, cfg) -> int:
    from cropheight_jax.engine.summary import format_truth_table
    from cropheight_jax.synth.demo import make_demo_field
    base = args.demo or tempfile.mkdtemp(prefix="cropheight_demo_")
    os.makedirs(base, exist_ok=True)
    field = os.path.join(base, "demo_field.h5")
    try:   # with the [gis] extra the demo also shows plots from a field map and GNSS tracks
        import pynmea2, pyproj, shapely  # noqa: F401
        geo = True
    except ImportError:
        geo = False
    if not os.path.exists(field):
        print(f"making the demo field {field} ...", file=sys.stderr)
        make_demo_field(field, geo=geo)
    if geo and os.path.exists(os.path.join(base, "demo_field_map.geojson")):
        from cropheight_jax.synth.geo import assign_generated
        agree = assign_generated(field)
        if not args.quiet:
            print("plots from the field map and GNSS tracks (demo_field_map.geojson, "
                  "demo_field_<session>.nmea): " + ", ".join(
                      f"{s} {100 * a:.1f} %" for s, a in agree.items()) +
                  " of frames as the generator placed them", file=sys.stderr)
    res = _run_and_report(args, cfg, field, args.out or os.path.join(base, "demo_field_results"))
    print(format_truth_table(res.rows))
    print("(the demo's depth plots are 1 m of row, ~16 plants each, so a plot mean carries "
          "~1-2 % of sampling error; README 'Accuracy' gives the errors on 7 plots x 30 frames)")
    return EXIT_OK


# ----------------------------------------------------------------------------- validate
def cmd_validate(argv: Sequence[str], prog: str = "cropheight validate") -> int:
    p = argparse.ArgumentParser(prog=prog, description="Check a season file against format v1 "
                                "and list every problem with its HDF5 path.")
    p.add_argument("field", help="season file (.h5)")
    p.add_argument("--allow-external", action="store_true")
    p.add_argument("--quiet", action="store_true", help="print nothing for a valid file")
    _add_common(p)
    args = p.parse_args(argv)

    def run():
        from cropheight_jax.io.schema import validate
        problems = validate(args.field, allow_external=args.allow_external,
                            require_stored=True)
        for pr in problems:
            print(f"{args.field}: {pr.h5path}: {pr.message}")
        if problems:
            print(f"{len(problems)} problem(s) found", file=sys.stderr)
            return EXIT_USER
        if not args.quiet:
            print(f"{args.field}: valid season file (format v1)")
        return EXIT_OK
    return _guard(args, run)


# ----------------------------------------------------------------------------- synth
def cmd_synth(argv: Sequence[str], prog: str = "cropheight synth") -> int:
    p = argparse.ArgumentParser(prog=prog, description="Write a synthetic season file with "
                                "known truth (side-view colour and/or depth sessions).")
    p.add_argument("out", help="output .h5")
    p.add_argument("--modality", choices=("side_rgb", "depth", "both"), default="both")
    p.add_argument("--plots", type=_positive_int,
                   help="plots in the field (default 7; per random rig 4)")
    p.add_argument("--frames-per-plot", type=_positive_int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--side-shape", type=_positive_int, nargs=2, default=None,
                   metavar=("H", "W"), help="side frames (default 540 960; 720 1280 with "
                   "--random-passes)")
    p.add_argument("--random-passes", type=int, default=0, metavar="N",
                   help="side sessions: N random passes (crop, background, scale, ground row, "
                   "camera, 4 plots with height steps; from --seed) instead of the 3 scenes")
    p.add_argument("--depth-shape", type=_positive_int, nargs=2, default=(480, 640),
                   metavar=("H", "W"))
    p.add_argument("--compression", choices=("none", "lzf", "gzip", "blosc"), default="lzf")
    p.add_argument("--random-rigs", type=_positive_int, metavar="N",
                   help="instead: N depth sessions of random rigs (synth.depth.random_session, "
                   "seeds SEED..SEED+N-1; --plots plots each, default 4)")
    p.add_argument("--geo", action="store_true",
                   help="also write a field map (OUT_map.geojson) and GNSS tracks "
                   "(OUT_<session>.nmea/.csv), frame times in UTC (needs [gis])")
    _add_common(p)
    args = p.parse_args(argv)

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
                                    depth_shape=tuple(args.depth_shape),
                                    compression=args.compression)
            print(args.out)
            return EXIT_OK
        make_synthetic_field(args.out, modality=args.modality, n_plots=args.plots or 7,
                             frames_per_plot=args.frames_per_plot, seed=args.seed,
                             side_shape=tuple(args.side_shape) if args.side_shape else None,
                             depth_shape=tuple(args.depth_shape), compression=args.compression,
                             geo=args.geo, random_passes=args.random_passes)
        print(args.out)
        return EXIT_OK
    return _guard(args, run)


# ----------------------------------------------------------------------------- accuracy
def _setting(text: str) -> tuple[str, str, object]:
    """``SECTION.KEY=VALUE`` (VALUE in TOML: 0.05, true, "mode") -> (section, key, value)."""
    import tomllib
    name, sep, value = text.partition("=")
    section, dot, key = name.strip().partition(".")
    if not sep or not dot or not section or not key:
        raise argparse.ArgumentTypeError(f"expected SECTION.KEY=VALUE, got {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()           # a bare word: a string (the config says if it is one)
    return section, key.strip(), parsed


def _accuracy_setup(args):
    """The accuracy commands' config (``--config`` then each ``--set``), their ``--json``
    directory checked, and the XLA pool sized as process_season.py sizes it (for the
    CPU times they print): ``(RunConfig, what limit_cpu_threads applied)``."""
    from cropheight_jax.config import RunConfig
    from cropheight_jax.engine import devices
    cfg = RunConfig.from_toml(args.config) if args.config else RunConfig()
    for section, key, value in args.settings:
        cfg = cfg.override({section: {key: value}}, source="--set")
    if args.json and not os.path.isdir(os.path.dirname(os.path.abspath(args.json))):
        raise CropHeightError("output directory does not exist", file=args.json)
    devices.request_cpu_threads()
    return cfg, devices.limit_cpu_threads(devices.run_cpu_threads(cfg.engine.xla_cpu_threads))


def cmd_accuracy(argv: Sequence[str], prog: str = "cropheight accuracy") -> int:
    p = argparse.ArgumentParser(
        prog=prog, description="Depth method accuracy on synthetic sessions of known truth: "
        "method 1 and method 2 mean-height errors and the plant-count error per session "
        "(set-up A with each seed, B with seed + 1), their mean and worst, and the CPU time "
        "of the jitted per-frame step.")
    p.add_argument("--config", help="TOML file overriding any config field")
    p.add_argument("--set", dest="settings", type=_setting, action="append", default=[],
                   metavar="SECTION.KEY=VALUE", help="override one field, e.g. "
                   "depth.row_line_half_m=0.05 (repeatable; applied after --config). Only "
                   "the [depth] table and engine.xla_cpu_threads change what is measured")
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
                   "on seeds 900-915, so report others)")
    p.add_argument("--workdir", help="keep the random rigs' field and results here (reused "
                   "when the same rigs are asked again; default a temporary directory)")
    p.add_argument("--frames-per-plot", type=_positive_int,
                   help="frames of each plot (default 30, as the documented figures)")
    p.add_argument("--plots", type=_positive_int, help="plots per session (default 7)")
    p.add_argument("--json", metavar="OUT.json", help="write every number here")
    p.add_argument("--quiet", action="store_true", help="print the summary line only")
    _add_common(p)
    args = p.parse_args(argv)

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
            def show_rig(r):
                if not args.quiet:
                    print(f"rig {r['seed']:4d}: mast {r['mast_height_m']:.2f} m pitch "
                          f"{r['camera_pitch_deg']:4.1f} deg hfov {r['hfov_deg']:4.1f} deg row "
                          f"{r['row_distance_m']:.2f} m spacing {r['row_spacing_m']:.2f} m "
                          f"{r['stage']:5s}: method 1 {r['method1_pct']:5.2f} %  method 2 "
                          f"{r['method2_pct']:5.2f} %  count {r['count_pct']:5.2f} %  worst plot "
                          f"{r['worst_plot_pct']:5.1f} %  flagged {r['flagged']}", flush=True)
            rr = accuracy.random_rig_accuracy(
                cfg, seeds=rig_seeds,
                frames_per_plot=args.frames_per_plot or accuracy.FRAMES_PER_PLOT,
                n_plots=args.plots or accuracy.RIG_PLOTS, workdir=args.workdir,
                progress=show_rig)
            r = rr["summary"]
            u = r["unflagged"]
            print(f"RIGS {len(rr['rigs'])} random rigs, {r['plots']} plots, mean over plots: "
                  f"method 1 {r['method1_pct_mean']:.2f} %, method 2 {r['method2_pct_mean']:.2f} "
                  f"%, count {r['count_pct_mean']:.2f} %; worst plot {r['worst_plot_pct']:.1f} %; "
                  f"QA: {r['wrong']} plots > {100 * accuracy.WRONG_FRAC:.0f} % off, "
                  f"{r['wrong_flagged']} of them flagged; {r['flagged']} flagged, "
                  f"{r['false_alarms']} false alarms; unflagged plots: method 1 "
                  f"{u['method1_pct_mean']:.2f} %, method 2 {u['method2_pct_mean']:.2f} %, "
                  f"count {u['count_pct_mean']:.2f} %")
            res["random_rigs"] = rr
        if args.json:
            from cropheight_jax.config.base import to_toml
            res["config"] = to_toml({"depth": cfg.depth})
            res["xla_cpu_threads"] = threads             # what the step's CPU time ran on
            res = jsonable(res)                          # no height for a plot: null
            with open(args.json, "w") as fh:
                json.dump(res, fh, indent=1, allow_nan=False)
        return EXIT_OK
    return _guard(args, run)


def cmd_side_accuracy(argv: Sequence[str], prog: str = "cropheight side-accuracy") -> int:
    from cropheight_jax.bench import side_accuracy as sa
    p = argparse.ArgumentParser(
        prog=prog, description="Side-view colour method accuracy on random synthetic passes "
        "of known truth (cropheight_jax.synth.side_rgb.random_pass): per pass, mean and worst "
        "per-frame height error, frames without a line, plots more than 10 %% off and whether "
        "they are flagged, false alarms, for the hue method and the K-means baseline; band "
        "estimation and step CPU times.")
    p.add_argument("--config", help="TOML file overriding any config field")
    p.add_argument("--set", dest="settings", type=_setting, action="append", default=[],
                   metavar="SECTION.KEY=VALUE", help="override one field, e.g. "
                   "side_rgb.roi_half_height=0.1 (repeatable; after --config)")
    p.add_argument("--seeds", type=int, nargs="+", metavar="SEED",
                   help=f"one pass per seed (default the report seeds "
                   f"{sa.REPORT_SEEDS[0]}..{sa.REPORT_SEEDS[-1]}; the defaults were chosen on "
                   f"{sa.TUNE_SEEDS[0]}..{sa.TUNE_SEEDS[-1]}, --tune-seeds)")
    p.add_argument("--tune-seeds", action="store_true", help="run the seeds the defaults "
                   "were chosen on instead")
    p.add_argument("--frames-per-plot", type=_positive_int, default=sa.FRAMES_PER_PLOT)
    p.add_argument("--plots", type=_positive_int, default=sa.N_PLOTS)
    p.add_argument("--shape", type=_positive_int, nargs=2, metavar=("H", "W"),
                   help="frame size (default 720 1280)")
    p.add_argument("--methods", nargs="+", choices=sa.METHODS, default=list(sa.METHODS))
    p.add_argument("--json", metavar="OUT.json", help="write every number here")
    p.add_argument("--quiet", action="store_true", help="print the summary lines only")
    _add_common(p)
    args = p.parse_args(argv)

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
                               methods=args.methods, progress=show)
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
    return _guard(args, run)


# ----------------------------------------------------------------------------- plumbing
def _guard(args, fn) -> int:
    """Runs ``fn``; user errors become one line on stderr and exit code 2."""
    return run_reporting_errors(fn, debug=getattr(args, "debug", False),
                                interrupted="interrupted (run again with --resume to continue)")


# ----------------------------------------------------------------------------- calibrate
def _frame_range(text: str) -> tuple[int, int]:
    try:
        a, b = text.split(":")
        a, b = int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:STOP frame indices, got {text!r}") \
            from None
    if not 0 <= a < b:
        raise argparse.ArgumentTypeError(f"expected 0 <= START < STOP, got {text!r}")
    return a, b


def build_calibrate_parser(prog: str = "cropheight calibrate") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="Calibrate a session: mm_per_px and ground_row_px of a side_rgb "
        "camera from frames of known crop height or a target of known height; or, with "
        "--depth, camera_pitch_deg and mast_height_m of a depth camera from the ground it sees. "
        "Prints the result and writes it as JSON (--out) for ingest.py --calibration.")
    p.add_argument("field", help="season file (.h5) holding the calibration frames")
    p.add_argument("--session", required=True, help="session with the calibration frames")
    p.add_argument("--heights", metavar="CSV",
                   help="side_rgb: CSV with columns frame,height_m (heights measured by hand)")
    p.add_argument("--target-height-m", type=float, help="side_rgb: height of the target (m)")
    p.add_argument("--target-top-row-px", type=float,
                   help="side_rgb: row of the target's top (else detected in --frames)")
    p.add_argument("--ground-row-px", type=float, help="side_rgb: row of the target's foot")
    p.add_argument("--frames", type=_frame_range, metavar="START:STOP",
                   help="frames to use (default: the whole session for targets, "
                   "8 frames spread over it for --depth)")
    p.add_argument("--depth", action="store_true", help="calibrate a depth session's pitch/mast")
    p.add_argument("--out", help="write the calibration as JSON here")
    _add_common(p)
    return p


def cmd_calibrate(argv: Sequence[str], prog: str = "cropheight calibrate") -> int:
    args = build_calibrate_parser(prog).parse_args(argv)
    return _guard(args, lambda: _calibrate(args))


def _read_heights_csv(path: str) -> tuple[list[int], list[float]]:
    import csv
    frames, heights = [], []
    try:
        with open(path, newline="") as fh:
            rd = csv.DictReader(fh)
            if not rd.fieldnames or not {"frame", "height_m"} <= set(rd.fieldnames):
                raise ConfigError("expected a CSV with columns frame,height_m", file=path)
            for i, row in enumerate(rd, start=2):
                try:
                    frames.append(int(row["frame"]))
                    heights.append(float(row["height_m"]))
                except (TypeError, ValueError):
                    raise ConfigError(f"line {i}: expected an integer frame and a height in "
                                      f"metres, got {row}", file=path) from None
    except OSError as e:
        raise ConfigError(f"cannot read: {e.strerror}", file=path) from None
    return frames, heights


def _calibrate(args) -> int:
    import json

    import numpy as np

    from cropheight_jax.api import run_frames
    from cropheight_jax.io.season import SeasonFile
    with SeasonFile(args.field) as season:
        if args.session not in season.sessions:
            raise CropHeightError(f"no session named {args.session!r}; sessions: "
                                  f"{', '.join(season.sessions)}", file=args.field,
                                  h5path="/sessions")
        sess = season.sessions[args.session]
        where = dict(file=args.field, h5path=sess.path)
        if args.frames and args.frames[1] > sess.n_frames:
            raise ConfigError(f"--frames {args.frames[0]}:{args.frames[1]} is past the "
                              f"session's {sess.n_frames} frames", **where)
        if args.depth:
            if sess.modality != "depth":
                raise ConfigError(f"--depth needs a depth session, this one is {sess.modality}",
                                  **where)
            from cropheight_jax.engine.runners import sample_indices
            from cropheight_jax.pipelines.depth_calibration import estimate_pitch_and_height
            a, b = args.frames or (0, sess.n_frames)
            idx = a + sample_indices(b - a, 8)
            frames = np.stack([sess.read(int(i), int(i) + 1)[0] for i in idx])
            c = sess.calibration
            try:
                fit = estimate_pitch_and_height(frames, fx=c["fx"], fy=c["fy"], cx=c["cx"],
                                                cy=c["cy"], depth_scale_m=c["depth_scale_m"])
            except ValueError as e:
                raise CropHeightError(str(e), **where) from None
            result = {"camera_pitch_deg": fit.camera_pitch_deg,
                      "mast_height_m": fit.mast_height_m, "roll_deg": fit.roll_deg,
                      "inlier_fraction": fit.inlier_fraction, "rms_m": fit.rms_m,
                      "file_camera_pitch_deg": c["camera_pitch_deg"],
                      "file_mast_height_m": c["mast_height_m"]}
        else:
            if sess.modality != "side_rgb":
                raise ConfigError("this is a depth session: add --depth", **where)
            from cropheight_jax.pipelines import side_calibration as sc
            if args.heights:
                fr, hs = _read_heights_csv(args.heights)
                if not fr:
                    raise ConfigError("no rows", file=args.heights)
                if min(fr) < 0 or max(fr) >= sess.n_frames:
                    raise ConfigError(f"frame numbers must lie in 0..{sess.n_frames - 1}",
                                      file=args.heights)
                lo, hi = min(fr), max(fr) + 1
                top = run_frames(sess, start=lo, stop=hi)["top_row_px"]
                rows = top[np.asarray(fr) - lo]
                try:
                    cal = sc.calibrate_from_heights(rows, hs)
                except ValueError as e:
                    raise ConfigError(str(e), file=args.heights) from None
            elif args.target_height_m is not None and args.ground_row_px is not None:
                if args.target_top_row_px is not None:
                    top = np.array([args.target_top_row_px])
                else:
                    a, b = args.frames or (0, sess.n_frames)
                    top = run_frames(sess, start=a, stop=b)["top_row_px"]
                try:
                    cal = sc.calibrate_from_target(np.nanmedian(top), args.target_height_m,
                                                   args.ground_row_px)
                except ValueError as e:
                    raise ConfigError(str(e), **where) from None
            else:
                raise ConfigError("give --heights CSV, or --target-height-m with "
                                  "--ground-row-px (and --target-top-row-px or --frames)")
            result = {"mm_per_px": cal.mm_per_px, "ground_row_px": cal.ground_row_px,
                      "residual_rmse_m": cal.residual_rmse_m,
                      "file_mm_per_px": sess.calibration["mm_per_px"],
                      "file_ground_row_px": sess.calibration["ground_row_px"]}
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        from cropheight_jax.io.results import write_json
        write_json(args.out, result)
    return EXIT_OK


def cmd_report(argv: Sequence[str]) -> int:
    from cropheight_jax.report import report_main
    return report_main(argv, prog="cropheight report")


def cmd_ingest(argv: Sequence[str]) -> int:
    from cropheight_jax.io.ingest import ingest_main
    return ingest_main(argv, prog="cropheight ingest")


def build_assign_parser(prog: str = "cropheight assign-plots") -> argparse.ArgumentParser:
    from cropheight_jax.io.ingest import add_gis_arguments
    p = argparse.ArgumentParser(
        prog=prog, description="Rewrite plot_index of sessions already in a season file from "
        "a field map and each session's GNSS track (atomically: a failed run leaves the file "
        "as it was). Needs the [gis] extra.")
    p.add_argument("field", help="season file (.h5)")
    p.add_argument("--session", action="append", required=True, metavar="NAME",
                   help="session to assign (repeat, one --gnss each, same order)")
    add_gis_arguments(p)
    p.add_argument("--quiet", action="store_true", help="no summary")
    _add_common(p)
    return p


def cmd_assign_plots(argv: Sequence[str], prog: str = "cropheight assign-plots") -> int:
    args = build_assign_parser(prog).parse_args(list(argv))

    def run() -> int:
        from cropheight_jax.io.ingest import geo_options_from_args
        from cropheight_jax.io.plot_assign import assign_plots_in_file
        if not args.gnss:
            raise ConfigError("give --gnss TRACK (one per --session)")
        opts = geo_options_from_args(args)
        log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr))
        res = assign_plots_in_file(args.field, args.session, args.plot_map, args.gnss,
                                   id_field=args.plot_id_field,
                                   genotype_field=args.genotype_field, options=opts, log=log)
        if not args.quiet:
            for r in res:
                same = "" if r.agree_before is None else \
                    f", {100 * r.agree_before:.1f} % unchanged"
                print(f"{r.path}: /sessions/{r.session}: {r.in_plots} of {r.n_frames} frames "
                      f"in a plot ({r.edge_frames} left out near an edge, {r.poor_fix_frames} "
                      f"with a poor fix{same})", file=sys.stderr)
        return EXIT_OK

    return run_reporting_errors(run, debug=args.debug,
                                interrupted="interrupted; the season file was left unchanged")


def build_export_parser(prog: str = "cropheight export") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="Export a results directory's plot heights for breeding "
        "databases: BrAPI v2 observations (JSON) and/or a field-book CSV.")
    p.add_argument("results_dir", help="output directory of cropheight process")
    p.add_argument("--brapi", metavar="JSON", help="write BrAPI v2 ObservationNewRequest list")
    p.add_argument("--fieldbook", metavar="CSV",
                   help="write plot_id, trait, value, timestamp CSV")
    p.add_argument("--config", metavar="TOML",
                   help="[brapi] table overriding the run's (variable name/DbId, studyDbId)")
    p.add_argument("--method", action="append", metavar="NAME",
                   help="methods to export (default all: color, frames, registered)")
    _add_common(p)
    return p


def cmd_export(argv: Sequence[str], prog: str = "cropheight export") -> int:
    args = build_export_parser(prog).parse_args(list(argv))

    def run() -> int:
        from cropheight_jax.io.export import export_results
        if not args.brapi and not args.fieldbook:
            raise ConfigError("give --brapi FILE and/or --fieldbook FILE")
        res = export_results(args.results_dir, brapi=args.brapi, fieldbook=args.fieldbook,
                             config=args.config, methods=args.method)
        for path, n in res.items():
            print(f"{path}: {n} observations", file=sys.stderr)
        return EXIT_OK

    return run_reporting_errors(run, debug=args.debug)


COMMANDS = {"process": cmd_process, "validate": cmd_validate, "synth": cmd_synth,
            "ingest": cmd_ingest, "calibrate": cmd_calibrate, "report": cmd_report,
            "accuracy": cmd_accuracy, "side-accuracy": cmd_side_accuracy,
            "assign-plots": cmd_assign_plots, "export": cmd_export}


def enable_compile_cache() -> None:
    """Keeps compiled pipelines on disk between runs (XLA compile is ~1 s per shape).

    ``CROPHEIGHT_COMPILE_CACHE`` names the directory (default
    ``$XDG_CACHE_HOME/cropheight_jax/xla``); set it to ``off`` to disable.
    """
    where = os.environ.get("CROPHEIGHT_COMPILE_CACHE")
    if where == "off":
        return
    if not where:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        where = os.path.join(base, "cropheight_jax", "xla")
    try:
        os.makedirs(where, exist_ok=True)
    except OSError:
        return  # a cache is an optimisation: never fail a run over it
    # JAX reads these when it is first imported: no import (and no cost) for
    # commands that never compile anything.
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", where)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")


def main(argv: Sequence[str] | None = None) -> int:
    """``cropheight COMMAND ...`` (process, validate, synth, ...)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    enable_compile_cache()
    cmds = COMMANDS
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in cmds:
        print("usage: cropheight {" + ",".join(cmds) + "} ...", file=sys.stderr)
        if argv and argv[0] not in ("-h", "--help"):
            print(f"error: unknown command {argv[0]!r}", file=sys.stderr)
            return EXIT_USER
        return EXIT_OK if argv else EXIT_USER
    return cmds[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
