"""``cropheight calibrate`` (scripts/calibrate.py): a session's camera calibration."""
from __future__ import annotations

import argparse
from typing import Sequence

from cropheight_jax.cli._common import EXIT_OK, add_common, frame_range
from cropheight_jax.cli.reporting import guard
from cropheight_jax.errors import ConfigError, CropHeightError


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
    p.add_argument("--frames", type=frame_range, metavar="START:STOP",
                   help="frames to use (default: the whole session for targets, "
                   "8 frames spread over it for --depth)")
    p.add_argument("--depth", action="store_true", help="calibrate a depth session's pitch/mast")
    p.add_argument("--out", help="write the calibration as JSON here")
    add_common(p)
    return p


def cmd_calibrate(argv: Sequence[str], prog: str = "cropheight calibrate") -> int:
    args = build_calibrate_parser(prog).parse_args(argv)
    return guard(args, lambda: _calibrate(args))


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

    from cropheight_jax.api import run_method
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
                top = run_method(sess, start=lo, stop=hi)["top_row_px"]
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
                    top = run_method(sess, start=a, stop=b)["top_row_px"]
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
