"""Calibrating a session of a season file: what ``cropheight calibrate`` does, from Python.

A side_rgb camera's ``mm_per_px`` and ``ground_row_px`` come from frames of known
crop height (:func:`cropheight_jax.pipelines.side_calibration.calibrate_from_heights`)
or from a target of known height (``calibrate_from_target``); a depth camera's
``camera_pitch_deg`` and ``mast_height_m`` from the ground it sees
(:func:`cropheight_jax.pipelines.depth_calibration.estimate_pitch_and_height`).
The result's ``_asdict()`` is the JSON that ``ingest.py --calibration`` reads.
"""
from __future__ import annotations

import os
from typing import NamedTuple, Sequence

from cropheight_jax.errors import ConfigError, CropHeightError

#: depth frames spread over the session (or over ``frames``) that the ground fit sees
DEPTH_SAMPLE_FRAMES = 8


class SideCalibrationResult(NamedTuple):
    """A side_rgb session's calibration, beside the one its file holds."""
    mm_per_px: float            #: millimetres of crop height per pixel row
    ground_row_px: float        #: row of the crop roots (may lie below the frame)
    residual_rmse_m: float      #: RMS of the fitted minus the given heights, metres
    file_mm_per_px: float       #: the session's ``mm_per_px`` attribute
    file_ground_row_px: float   #: the session's ``ground_row_px`` attribute


class DepthCalibrationResult(NamedTuple):
    """A depth session's camera pitch and mast height, beside the file's."""
    camera_pitch_deg: float         #: optical axis below horizontal, degrees
    mast_height_m: float            #: optical centre above the ground, metres
    roll_deg: float                 #: rotation about the optical axis implied by the plane, degrees
    inlier_fraction: float          #: fraction of the sampled valid points on the plane
    rms_m: float                    #: RMS distance of the inliers to the ground plane, metres
    file_camera_pitch_deg: float    #: the session's ``camera_pitch_deg`` attribute
    file_mast_height_m: float       #: the session's ``mast_height_m`` attribute


def read_heights_csv(path: str | os.PathLike) -> tuple[list[int], list[float]]:
    """Reads hand-measured heights: a CSV with columns ``frame,height_m``.

    Args:
      path: the CSV file.

    Returns:
      ``(frames, heights_m)``: frame indices and heights in metres, in file order.

    Raises:
      ConfigError: the file cannot be read or a row is not an integer and a number.
    """
    import csv
    path = os.fspath(path)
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


def calibrate_session(field: str | os.PathLike, session: str, *, depth: bool = False,
                      heights: str | os.PathLike | tuple[Sequence[int], Sequence[float]]
                      | None = None,
                      target_height_m: float | None = None,
                      target_top_row_px: float | None = None,
                      ground_row_px: float | None = None,
                      frames: tuple[int, int] | None = None,
                      ) -> SideCalibrationResult | DepthCalibrationResult:
    """Calibrates one session's camera from its own frames.

    Side-view sessions take either ``heights`` or ``target_height_m`` with
    ``ground_row_px`` (and ``target_top_row_px``, else the target's top is found by
    the side method in ``frames``); depth sessions take ``depth=True``.

    Args:
      field: the season file (``.h5``).
      session: name of the session holding the calibration frames.
      depth: calibrate a depth session's pitch and mast height.
      heights: side_rgb: hand-measured heights, a CSV path (columns ``frame,height_m``)
        or ``(frames, heights_m)`` (frame indices, metres).
      target_height_m: side_rgb: height of the target, metres.
      target_top_row_px: side_rgb: row of the target's top, full-resolution pixels.
      ground_row_px: side_rgb: row of the target's foot, full-resolution pixels.
      frames: ``(start, stop)`` frame indices to use (default: the whole session for a
        target, ``DEPTH_SAMPLE_FRAMES`` frames spread over it for ``depth``).

    Returns:
      :class:`SideCalibrationResult` or :class:`DepthCalibrationResult`.

    Raises:
      CropHeightError: no such session, the wrong modality or options, or a fit that
        fails (one line naming the file, as the CLI prints it).
    """
    from cropheight_jax.io.season import SeasonFile
    field = os.fspath(field)
    with SeasonFile(field) as season:
        if session not in season.sessions:
            raise CropHeightError(f"no session named {session!r}; sessions: "
                                  f"{', '.join(season.sessions)}", file=field,
                                  h5path="/sessions")
        sess = season.sessions[session]
        where = dict(file=field, h5path=sess.path)
        if frames and frames[1] > sess.n_frames:
            raise ConfigError(f"--frames {frames[0]}:{frames[1]} is past the "
                              f"session's {sess.n_frames} frames", **where)
        if depth:
            if sess.modality != "depth":
                raise ConfigError(f"--depth needs a depth session, this one is {sess.modality}",
                                  **where)
            return _calibrate_depth(sess, frames, where)
        if sess.modality != "side_rgb":
            raise ConfigError("this is a depth session: add --depth", **where)
        return _calibrate_side(sess, heights, target_height_m, target_top_row_px,
                               ground_row_px, frames, where)


def _calibrate_depth(sess, frames, where) -> DepthCalibrationResult:
    import numpy as np

    from cropheight_jax.engine.runners import sample_indices
    from cropheight_jax.pipelines.depth_calibration import estimate_pitch_and_height
    a, b = frames or (0, sess.n_frames)
    idx = a + sample_indices(b - a, DEPTH_SAMPLE_FRAMES)
    stack = np.stack([sess.read(int(i), int(i) + 1)[0] for i in idx])
    c = sess.calibration
    try:
        fit = estimate_pitch_and_height(stack, fx=c["fx"], fy=c["fy"], cx=c["cx"],
                                        cy=c["cy"], depth_scale_m=c["depth_scale_m"])
    except ValueError as e:
        raise CropHeightError(str(e), **where) from None
    return DepthCalibrationResult(fit.camera_pitch_deg, fit.mast_height_m, fit.roll_deg,
                                  fit.inlier_fraction, fit.rms_m, c["camera_pitch_deg"],
                                  c["mast_height_m"])


def _calibrate_side(sess, heights, target_height_m, target_top_row_px, ground_row_px,
                    frames, where) -> SideCalibrationResult:
    import numpy as np

    from cropheight_jax.api import run_frames
    from cropheight_jax.pipelines import side_calibration as sc
    if heights is not None:
        if isinstance(heights, (str, os.PathLike)):
            src = dict(file=os.fspath(heights))
            fr, hs = read_heights_csv(heights)
        else:
            src = {}
            fr, hs = list(heights[0]), list(heights[1])
        if not fr:
            raise ConfigError("no rows", **src)
        if min(fr) < 0 or max(fr) >= sess.n_frames:
            raise ConfigError(f"frame numbers must lie in 0..{sess.n_frames - 1}", **src)
        lo, hi = min(fr), max(fr) + 1
        top = run_frames(sess, start=lo, stop=hi)["top_row_px"]
        rows = top[np.asarray(fr) - lo]
        try:
            cal = sc.calibrate_from_heights(rows, hs)
        except ValueError as e:
            raise ConfigError(str(e), **src) from None
    elif target_height_m is not None and ground_row_px is not None:
        if target_top_row_px is not None:
            top = np.array([target_top_row_px])
        else:
            a, b = frames or (0, sess.n_frames)
            top = run_frames(sess, start=a, stop=b)["top_row_px"]
        try:
            cal = sc.calibrate_from_target(np.nanmedian(top), target_height_m, ground_row_px)
        except ValueError as e:
            raise ConfigError(str(e), **where) from None
    else:
        raise ConfigError("give --heights CSV, or --target-height-m with "
                          "--ground-row-px (and --target-top-row-px or --frames)")
    return SideCalibrationResult(cal.mm_per_px, cal.ground_row_px, cal.residual_rmse_m,
                                 sess.calibration["mm_per_px"],
                                 sess.calibration["ground_row_px"])


__all__ = ["DepthCalibrationResult", "SideCalibrationResult", "calibrate_session",
           "read_heights_csv"]
