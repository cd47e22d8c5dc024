"""``cropheight ingest`` (scripts/ingest.py) and ``cropheight assign-plots``: sensor
recordings into a season file, and plots from a field map and GNSS tracks.

The flags are checked here and turned into the library's objects
(:mod:`cropheight_jax.io.ingest` sources and plot assignments,
:class:`cropheight_jax.io.plot_assign.GeoOptions`); the library does the work.
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import Sequence

from cropheight_jax.cli._common import EXIT_OK, add_common
from cropheight_jax.cli.reporting import run_reporting_errors
from cropheight_jax.errors import ConfigError
from cropheight_jax.io.ingest import (REALSENSE_EXTRA, DepthPngSource, FrameSource, PlotAssignment,
                                      RealSenseBagSource, SideImagesSource, SideVideoSource,
                                      _finite, _shape_str, check_date, check_edge_fattening,
                                      check_plant_spacing,
                                      check_roll, check_row_distance, check_session_name, ingest_session,
                                      read_calibration_json, read_plots_csv, side_calibration)


def build_ingest_parser(prog: str = "cropheight ingest") -> argparse.ArgumentParser:
    """The parser of ``cropheight ingest`` (``prog`` names it in usage and errors)."""
    p = argparse.ArgumentParser(
        prog=prog, description="Append one session (one sensor pass) to a season file, "
        "creating the file if needed. The file is changed atomically: a failed ingest leaves "
        "it exactly as it was.")
    p.add_argument("field", help="season file (.h5), format v1; created if missing")
    p.add_argument("--session", required=True, help="name of the new session")
    p.add_argument("--date", required=True, help="date of the pass, YYYY-MM-DD")
    src = p.add_argument_group("source (exactly one)")
    src.add_argument("--side-video", metavar="FILE",
                     help="side-view video (any container OpenCV reads)")
    src.add_argument("--side-images", metavar="DIR",
                     help="directory of side-view PNG/JPEG images (natural order)")
    src.add_argument("--depth-png", metavar="DIR",
                     help="directory of 16-bit depth PNGs (natural order) with intrinsics.json")
    src.add_argument("--realsense-bag", metavar="FILE",
                     help=f"RealSense .bag recording (needs {REALSENSE_EXTRA})")
    p.add_argument("--every", type=int, default=1, metavar="N",
                   help="keep every N-th frame (default 1); frame ranges count kept frames")
    side = p.add_argument_group("side-view calibration")
    side.add_argument("--calibration", metavar="FILE",
                      help="JSON with mm_per_px and ground_row_px (flags below override it)")
    side.add_argument("--mm-per-px", type=float, help="millimetres of crop height per pixel row")
    side.add_argument("--ground-row-px", type=float,
                      help="row of the crop roots in the full-resolution frame")
    dep = p.add_argument_group("depth set-up")
    dep.add_argument("--intrinsics", metavar="FILE",
                     help="RealSense intrinsics JSON (default: DIR/intrinsics.json)")
    dep.add_argument("--pitch-deg", type=float,
                     help="optical axis below horizontal, degrees (positive = down)")
    dep.add_argument("--mast-height-m", type=float, help="optical centre above ground, metres")
    dep.add_argument("--roll-deg", metavar="R",
                     help="optional: the camera's roll about its optical axis, degrees in "
                     "[-45, 45] (calibrate.py --depth measures it); written as the session "
                     "attribute camera_roll_deg; left out when not given (roll 0)")
    dep.add_argument("--row-distance-m", metavar="Z",
                     help="optional: the rig's nominal horizontal distance from the camera to "
                     "the measured (nearest) row, metres, finite and > 0; written as the "
                     "session attribute row_distance_m (a prior for finding the row, not a "
                     "per-frame constraint); left out when not given")
    dep.add_argument("--plant-spacing-m", metavar="S",
                     help="optional: the trial's seeding distance between plants along the "
                     "row, metres, finite and > 0; written as the session attribute "
                     "plant_spacing_m, which the depth method's plant count and hidden plants "
                     "use instead of its configured spacing; left out when not given")
    dep.add_argument("--edge-fattening-px", metavar="K",
                     help="optional: the depth sensor's edge fattening, pixels in [0, 16] (a "
                     "window-based stereo matcher grows a surface by about half its window "
                     "into a farther one behind it); written as the session attribute "
                     "edge_fattening_px, and the depth method drops those rims; left out "
                     "when not given (none)")
    pl = p.add_argument_group("plots (exactly one)")
    pl.add_argument("--plots-csv", metavar="FILE",
                    help="CSV: plot_id, genotype (optional) and frame_start, frame_end "
                    "(inclusive) or t_start_s, t_end_s (start <= t < end)")
    pl.add_argument("--plot", metavar="ID", help="one plot for the whole session")
    pl.add_argument("--genotype", help="genotype of --plot")
    pl.add_argument("--plot-map", metavar="FILE",
                    help="field map (GeoJSON; GeoPackage/shapefile via pyogrio), with --gnss: "
                    "plot = the polygon holding the camera's view point (needs [gis])")
    add_gis_arguments(p, with_map=False)
    p.add_argument("--timestamps", metavar="FILE",
                   help="CSV of capture times for --side-images/--depth-png: timestamp_s, "
                   "optionally file (else one row per input file in natural order)")
    p.add_argument("--field-name", help="free-text 'field' attribute of a new file")
    p.add_argument("--compression", choices=("lzf", "gzip", "blosc", "none"), default="lzf",
                   help="frame filter (default lzf)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    return p


def add_gis_arguments(p: argparse.ArgumentParser, *, with_map: bool = True) -> None:
    """The map-and-track flags, shared by ingest and ``cropheight assign-plots``."""
    g = p.add_argument_group("plots from a field map and a GNSS track (needs [gis])")
    if with_map:
        g.add_argument("--plot-map", metavar="FILE", required=True,
                       help="field map: GeoJSON (its declared CRS, WGS84 by default), "
                       "GeoPackage or shapefile")
    g.add_argument("--gnss", metavar="TRACK", action="append" if with_map else None,
                   help="antenna track: NMEA 0183 (GGA/RMC) or CSV (time_s, lat, lon or "
                   "easting, northing; optional fix_quality, heading_deg)")
    g.add_argument("--plot-id-field", default="plot_id",
                   help="map property holding the plot id (default plot_id)")
    g.add_argument("--genotype-field", default="genotype",
                   help="map property holding the genotype (default genotype)")
    g.add_argument("--gnss-crs", metavar="CRS", help="CRS of a CSV track's easting/northing")
    g.add_argument("--gnss-time-offset-s", type=float, default=0.0, metavar="S",
                   help="added to timestamp_s to get the track's clock (default 0)")
    g.add_argument("--lever-arm-m", metavar="F,R,U",
                   help="antenna -> camera, metres forward, right, up (default 0,0,0)")
    g.add_argument("--view-distance-m", type=float, metavar="D",
                   help="camera -> viewed crop, horizontal metres (depth: the measured row; "
                   "default its row_distance_m attribute)")
    g.add_argument("--view-side", choices=("right", "left"), default="right",
                   help="side of travel the camera looks to (default right)")
    g.add_argument("--edge-buffer-m", type=float, default=0.0, metavar="M",
                   help="leave out frames whose view point is closer than M to a plot edge")
    g.add_argument("--min-fix", choices=("rtk", "float", "dgps", "gps"), default="rtk",
                   help="worse fixes are marked poor (default rtk: RTK float or worse)")
    g.add_argument("--drop-poor-fix", action="store_true",
                   help="poor-fix frames get plot -1 (default: only marked)")


def geo_options_from_args(args):
    """:class:`cropheight_jax.io.plot_assign.GeoOptions` from the flags above."""
    from cropheight_jax.io.geo import require_gis
    require_gis("--plot-map/--gnss")
    from cropheight_jax.io.plot_assign import GeoOptions, parse_lever_arm
    return GeoOptions(lever_arm_m=parse_lever_arm(args.lever_arm_m),
                      view_distance_m=args.view_distance_m, view_side=args.view_side,
                      edge_buffer_m=args.edge_buffer_m, min_fix=args.min_fix,
                      drop_poor_fix=args.drop_poor_fix,
                      time_offset_s=_finite(args.gnss_time_offset_s, "--gnss-time-offset-s",
                                            None),
                      gnss_crs=args.gnss_crs)


def source_from_args(args) -> FrameSource:
    """Builds the frame source after checking that the flags fit together."""
    given = [n for n in ("side_video", "side_images", "depth_png", "realsense_bag")
             if getattr(args, n) is not None]
    if len(given) != 1:
        raise ConfigError("give exactly one source: --side-video, --side-images, --depth-png "
                          f"or --realsense-bag (got {len(given)})")
    kind = given[0]
    flag = "--" + kind.replace("_", "-")
    if args.every < 1:
        raise ConfigError(f"--every must be a positive integer, got {args.every}")
    is_side = kind in ("side_video", "side_images")
    wrong = ([("--pitch-deg", args.pitch_deg), ("--mast-height-m", args.mast_height_m),
              ("--intrinsics", args.intrinsics), ("--row-distance-m", args.row_distance_m),
              ("--plant-spacing-m", args.plant_spacing_m), ("--roll-deg", args.roll_deg),
              ("--edge-fattening-px", args.edge_fattening_px)]
             if is_side else
             [("--calibration", args.calibration), ("--mm-per-px", args.mm_per_px),
              ("--ground-row-px", args.ground_row_px)])
    for name, v in wrong:
        if v is not None:
            raise ConfigError(f"{name} does not apply to {flag}")
    if args.intrinsics is not None and kind == "realsense_bag":
        raise ConfigError("--intrinsics does not apply to --realsense-bag (the recording "
                          "holds its intrinsics)")
    if args.timestamps is not None and kind not in ("side_images", "depth_png"):
        raise ConfigError(f"--timestamps applies to --side-images and --depth-png only; "
                          f"{flag} has its own timestamps")
    if is_side:
        cal = read_calibration_json(args.calibration) if args.calibration else {}
        if args.mm_per_px is not None:
            cal["mm_per_px"] = args.mm_per_px
        if args.ground_row_px is not None:
            cal["ground_row_px"] = args.ground_row_px
        for key, fl in (("mm_per_px", "--mm-per-px"), ("ground_row_px", "--ground-row-px")):
            if key not in cal:
                raise ConfigError(f"side-view sources need {fl} (or --calibration FILE)")
        cal = side_calibration(cal["mm_per_px"], cal["ground_row_px"])
        if kind == "side_video":
            return SideVideoSource(args.side_video, calibration=cal, every=args.every)
        return SideImagesSource(args.side_images, calibration=cal, every=args.every,
                                timestamps=args.timestamps)
    for name, v in (("--pitch-deg", args.pitch_deg), ("--mast-height-m", args.mast_height_m)):
        if v is None:
            raise ConfigError(f"depth sources need {name}")
    row = None if args.row_distance_m is None else check_row_distance(args.row_distance_m)
    spacing = (None if args.plant_spacing_m is None
               else check_plant_spacing(args.plant_spacing_m))
    roll = None if args.roll_deg is None else check_roll(args.roll_deg)
    fat = None if args.edge_fattening_px is None else check_edge_fattening(args.edge_fattening_px)
    if kind == "depth_png":
        return DepthPngSource(args.depth_png, pitch_deg=args.pitch_deg,
                              mast_height_m=args.mast_height_m, intrinsics=args.intrinsics,
                              every=args.every, timestamps=args.timestamps,
                              row_distance_m=row, plant_spacing_m=spacing, roll_deg=roll,
                              edge_fattening_px=fat)
    return RealSenseBagSource(args.realsense_bag, pitch_deg=args.pitch_deg,
                              mast_height_m=args.mast_height_m, every=args.every,
                              row_distance_m=row, plant_spacing_m=spacing, roll_deg=roll,
                              edge_fattening_px=fat)


def plots_from_args(args) -> PlotAssignment:
    """The plot assignment after checking that the plot flags fit together."""
    if (args.plot_map is None) != (args.gnss is None):
        raise ConfigError("--plot-map and --gnss go together (a field map and the GNSS track "
                          "of this pass)")
    if args.plot_map is not None:
        if args.plots_csv is not None or args.plot is not None or args.genotype is not None:
            raise ConfigError("give exactly one of --plots-csv FILE, --plot ID or "
                              "--plot-map FILE --gnss TRACK")
        from cropheight_jax.io.plot_assign import MapTrackAssignment
        return MapTrackAssignment(args.plot_map, args.gnss, id_field=args.plot_id_field,
                                  genotype_field=args.genotype_field,
                                  options=geo_options_from_args(args), date=args.date)
    if (args.plots_csv is None) == (args.plot is None):
        raise ConfigError("give exactly one of --plots-csv FILE, --plot ID or "
                          "--plot-map FILE --gnss TRACK")
    if args.genotype is not None and args.plot is None:
        raise ConfigError("--genotype goes with --plot (put genotypes in the plots CSV)")
    if args.plot is not None:
        return PlotAssignment.constant(args.plot, args.genotype)
    return read_plots_csv(args.plots_csv)


def ingest_main(argv: Sequence[str] | None = None, prog: str = "cropheight ingest") -> int:
    """``cropheight ingest FIELD.h5 --session NAME --date YYYY-MM-DD SOURCE ...``."""
    args = build_ingest_parser(prog).parse_args(list(sys.argv[1:] if argv is None else argv))

    def run() -> int:
        check_session_name(args.session)
        check_date(args.date)
        plots = plots_from_args(args)
        source = source_from_args(args)
        log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr))
        t0 = time.perf_counter()
        res = ingest_session(args.field, source, session=args.session, date=args.date,
                             plots=plots, compression=args.compression,
                             field_name=args.field_name,
                             progress=False if args.quiet else None, log=log)
        if not args.quiet:
            verb = "created with" if res.created else "added"
            new = f", {len(res.new_plots)} new plot(s)" if res.new_plots else ""
            print(f"{res.path}: {verb} session {res.session!r} ({res.modality}, {res.n_frames} "
                  f"frames {_shape_str(res.frame_shape)}{new}, {res.frames_without_plot} frames "
                  f"outside any plot) in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        return EXIT_OK

    return run_reporting_errors(run, debug=args.debug,
                                interrupted="interrupted; the season file was left unchanged")


# ----------------------------------------------------------------------------- assign-plots
def build_assign_parser(prog: str = "cropheight assign-plots") -> argparse.ArgumentParser:
    """The parser of ``cropheight assign-plots``."""
    p = argparse.ArgumentParser(
        prog=prog, description="Rewrite plot_index of sessions already in a season file from "
        "a field map and each session's GNSS track (atomically: a failed run leaves the file "
        "as it was). Needs the [gis] extra.")
    p.add_argument("field", help="season file (.h5)")
    p.add_argument("--session", action="append", required=True, metavar="NAME",
                   help="session to assign (repeat, one --gnss each, same order)")
    add_gis_arguments(p)
    p.add_argument("--quiet", action="store_true", help="no summary")
    add_common(p)
    return p


def cmd_assign_plots(argv: Sequence[str], prog: str = "cropheight assign-plots") -> int:
    """``cropheight assign-plots FIELD.h5 --session S --plot-map MAP --gnss TRACK ...``: the
    exit code (0, or 2 on a user error with the file unchanged)."""
    args = build_assign_parser(prog).parse_args(list(argv))

    def run() -> int:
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


def cmd_ingest(argv: Sequence[str]) -> int:
    """``cropheight ingest ARGS...``: the exit code."""
    return ingest_main(argv, prog="cropheight ingest")
