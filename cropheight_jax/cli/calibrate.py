"""``cropheight calibrate`` (scripts/calibrate.py): a session's camera calibration."""
from __future__ import annotations

import argparse
from typing import Sequence

from cropheight_jax.cli._common import EXIT_OK, add_common, frame_range
from cropheight_jax.cli.reporting import guard


def build_calibrate_parser(prog: str = "cropheight calibrate") -> argparse.ArgumentParser:
    """The parser of ``cropheight calibrate``."""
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
    """``cropheight calibrate FIELD.h5 --session S ...``: prints (and ``--out`` writes) the
    calibration as JSON; the exit code."""
    args = build_calibrate_parser(prog).parse_args(argv)
    return guard(args, lambda: _calibrate(args))


def _calibrate(args) -> int:
    import json

    from cropheight_jax.calibrate import calibrate_session
    result = calibrate_session(args.field, args.session, depth=args.depth, heights=args.heights or None,
                               target_height_m=args.target_height_m,
                               target_top_row_px=args.target_top_row_px,
                               ground_row_px=args.ground_row_px, frames=args.frames)._asdict()
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        from cropheight_jax.io.results import write_json
        write_json(args.out, result)
    return EXIT_OK
