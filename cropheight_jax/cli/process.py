"""``cropheight process`` (scripts/process_season.py): a season file in, plot tables out."""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from typing import Sequence

from cropheight_jax.cli._common import EXIT_OK, add_common, positive_int
from cropheight_jax.cli.reporting import guard
from cropheight_jax.errors import ConfigError


def build_process_parser(prog: str = "cropheight process") -> argparse.ArgumentParser:
    """The parser of ``cropheight process`` (and ``scripts/process_season.py``)."""
    p = argparse.ArgumentParser(
        prog=prog, description="Measure crop height in every session of a season file and "
        "write plot-level height tables (plot_heights.csv/.parquet, plot_histograms.csv, "
        "frames.h5, run.json).")
    p.add_argument("field", nargs="?", help="season file (.h5), format v1")
    p.add_argument("--out", help="output directory (default: <FIELD stem>_results/ beside it)")
    p.add_argument("--config", help="TOML file overriding any config field")
    p.add_argument("--sessions", nargs="+", metavar="NAME", help="process only these sessions")
    p.add_argument("--batch", type=positive_int,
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
    p.add_argument("--workers", type=positive_int,
                   help="fan sessions out over a local Dask cluster of N workers")
    p.add_argument("--dask-scheduler", metavar="ADDRESS",
                   help="fan sessions out over an existing Dask scheduler (its workers' "
                   "XLA and decode pools are sized as for --workers unless "
                   "engine.xla_cpu_threads = 0)")
    p.add_argument("--report", action="store_true",
                   help="also write the HTML season report (needs the [report] extra)")
    add_common(p)
    return p


def effective_config(args) -> "RunConfig":
    """The run's config: ``--config`` (or the defaults), then ``--batch`` and
    ``--segmentation``."""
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
    """``cropheight process FIELD.h5 ...``: processes the season; the exit code."""
    args = build_process_parser(prog).parse_args(argv)
    return guard(args, lambda: _process(args))


def _process(args) -> int:
    cfg = effective_config(args)
    if args.print_config:
        sys.stdout.write(cfg.to_toml())
        return EXIT_OK
    # this process is the run's own: the run sizes XLA's CPU pool when it starts JAX
    from cropheight_jax import cpu_pool
    cpu_pool.request_cpu_threads()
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
