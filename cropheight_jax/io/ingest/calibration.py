"""Calibration attributes of a new session: side-view ``mm_per_px`` / ``ground_row_px``
(JSON or flags) and a depth camera's RealSense intrinsics with the rig's pitch and mast."""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from cropheight_jax.config.depth import EDGE_FATTENING_MAX_PX
from cropheight_jax.errors import ConfigError
from cropheight_jax.io.ingest.common import _finite, _read_json


#: Keys required in an ``intrinsics.json`` (RealSense SDK field names).
INTRINSICS_KEYS = ("width", "height", "fx", "fy", "ppx", "ppy", "depth_scale")


def read_calibration_json(path: str) -> dict[str, float]:
    """Reads a side-view calibration JSON (``mm_per_px``, ``ground_row_px``)."""
    data = _read_json(path, "calibration file")
    out = {}
    for key in ("mm_per_px", "ground_row_px"):
        if key not in data:
            raise ConfigError(f"calibration file lacks {key!r} (expected keys mm_per_px, "
                              f"ground_row_px)", file=path)
        out[key] = _finite(data[key], key, path, positive=True)
    return out


def side_calibration(mm_per_px: float, ground_row_px: float,
                     file: str | None = None) -> dict[str, float]:
    """Checks side-view calibration values (both positive, finite)."""
    return {"mm_per_px": _finite(mm_per_px, "mm_per_px", file, positive=True),
            "ground_row_px": _finite(ground_row_px, "ground_row_px", file, positive=True)}


def read_intrinsics_json(path: str) -> dict:
    """Reads a RealSense ``intrinsics.json``: width, height, fx, fy, ppx, ppy,
    depth_scale (metres per unit), optional model and coeffs."""
    data = _read_json(path, "intrinsics file")
    missing = [k for k in INTRINSICS_KEYS if k not in data]
    if missing:
        raise ConfigError(f"intrinsics lack {', '.join(map(repr, missing))} (expected the "
                          f"RealSense fields {', '.join(INTRINSICS_KEYS)}, model, coeffs)",
                          file=path)
    out: dict = {}
    for k in ("width", "height"):
        v = data[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v) or v < 1:
            raise ConfigError(f"intrinsics {k!r} must be a positive integer, got {v!r}",
                              file=path)
        out[k] = int(v)
    for k in ("fx", "fy", "depth_scale"):
        out[k] = _finite(data[k], f"intrinsics {k!r}", path, positive=True)
    for k in ("ppx", "ppy"):
        out[k] = _finite(data[k], f"intrinsics {k!r}", path)
    if "model" in data:
        out["model"] = str(data["model"])
    if "coeffs" in data:
        c = data["coeffs"]
        if not isinstance(c, list) or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in c):
            raise ConfigError(f"intrinsics 'coeffs' must be a list of numbers, got {c!r}",
                              file=path)
        out["coeffs"] = [float(x) for x in c]
    return out


def _check_number(value, expect: str, ok=lambda v: v > 0) -> float:
    """A finite number for which ``ok`` holds (default: > 0; a string from the command line
    is converted), else :class:`ConfigError` with ``expect``."""
    if isinstance(value, bool):
        raise ConfigError(f"{expect}, got {value!r}")
    try:
        v = float(value.strip() if isinstance(value, str) else value)
    except (TypeError, ValueError):
        raise ConfigError(f"{expect}, got {value!r}") from None
    if not (math.isfinite(v) and ok(v)):
        raise ConfigError(f"{expect}, got {value!r}")
    return v


def check_row_distance(value) -> float:
    """Checks ``--row-distance-m``: the rig's nominal horizontal distance Z (m) from the
    camera to the measured row, a finite number > 0 (a string from the command line is
    converted)."""
    return _check_number(value, "--row-distance-m must be a finite number > 0 (metres, "
                         "horizontally from the camera to the measured row)")


def check_plant_spacing(value) -> float:
    """Checks ``--plant-spacing-m``: the trial's nominal (seeding) distance between plants
    along the row, metres, a finite number > 0 (a string from the command line is
    converted)."""
    return _check_number(value, "--plant-spacing-m must be a finite number > 0 (metres "
                         "between plants along the row, the seeding distance)")


def check_roll(value) -> float:
    """Checks ``--roll-deg``: the depth camera's roll about its optical axis, degrees, a
    finite number in [-45, 45] (a string from the command line is converted)."""
    return _check_number(value, "--roll-deg must be a finite number in [-45, 45] (degrees "
                         "the camera is turned about its optical axis; the ground fit's "
                         "roll)", ok=lambda v: -45.0 <= v <= 45.0)


def check_edge_fattening(value) -> int:
    """Checks ``--edge-fattening-px``: the depth sensor's edge fattening.

    Args:
      value: an int, or a string from the command line (spaces around it ignored).

    Returns:
      The number of pixels, an integer in [0, :data:`~cropheight_jax.config.depth.
      EDGE_FATTENING_MAX_PX`].

    Raises:
      ConfigError: anything else (a bool, a fraction, NaN, a word), one line.
    """
    msg = (f"--edge-fattening-px must be an integer in [0, {EDGE_FATTENING_MAX_PX}] (pixels "
           "the depth sensor's stereo matcher grows a surface by into a farther one)")
    if isinstance(value, bool):
        raise ConfigError(f"{msg}, got {value!r}")
    try:
        v = int(value) if isinstance(value, (int, np.integer)) else int(str(value).strip())
    except (TypeError, ValueError):
        raise ConfigError(f"{msg}, got {value!r}") from None
    if not 0 <= v <= EDGE_FATTENING_MAX_PX:
        raise ConfigError(f"{msg}, got {value!r}")
    return v


def depth_calibration(intr: Mapping, *, pitch_deg: float, mast_height_m: float,
                      row_distance_m: float | str | None = None,
                      plant_spacing_m: float | str | None = None,
                      roll_deg: float | str | None = None,
                      edge_fattening_px: int | str | None = None,
                      file: str | None = None) -> tuple[dict[str, float], dict]:
    """Session attributes of a depth session from RealSense intrinsics.

    Args:
      intr: intrinsics as :func:`read_intrinsics_json` returns them.
      pitch_deg, mast_height_m: the rig (``--pitch-deg``, ``--mast-height-m``).
      row_distance_m: optional nominal horizontal distance to the measured row
        (``--row-distance-m``), finite and > 0; None leaves the attribute out.
      plant_spacing_m: optional nominal distance between plants along the row
        (``--plant-spacing-m``), finite and > 0; None leaves the attribute out.
      roll_deg: optional camera roll about the optical axis (``--roll-deg``, degrees,
        in [-45, 45]); None leaves the ``camera_roll_deg`` attribute out (roll 0).
      edge_fattening_px: optional edge fattening of the depth sensor
        (``--edge-fattening-px``, an integer in [0, 16]); None leaves the attribute out.
      file: the intrinsics file, for error messages.

    Returns:
      (calibration attrs of format v1, plus ``row_distance_m``, ``plant_spacing_m``,
      ``camera_roll_deg`` and ``edge_fattening_px`` when given;
      extra attrs: distortion model/coeffs).
    """
    pitch = _finite(pitch_deg, "--pitch-deg", None)
    if not -90.0 <= pitch <= 90.0:
        raise ConfigError(f"--pitch-deg must lie in [-90, 90] (positive = pointing down), "
                          f"got {pitch_deg!r}")
    mast = _finite(mast_height_m, "--mast-height-m", None, positive=True)
    cal = {"depth_scale_m": float(intr["depth_scale"]), "fx": float(intr["fx"]),
           "fy": float(intr["fy"]), "cx": float(intr["ppx"]), "cy": float(intr["ppy"]),
           "camera_pitch_deg": pitch, "mast_height_m": mast}
    if row_distance_m is not None:
        cal["row_distance_m"] = check_row_distance(row_distance_m)
    if plant_spacing_m is not None:
        cal["plant_spacing_m"] = check_plant_spacing(plant_spacing_m)
    if roll_deg is not None:
        cal["camera_roll_deg"] = check_roll(roll_deg)
    if edge_fattening_px is not None:
        cal["edge_fattening_px"] = check_edge_fattening(edge_fattening_px)
    extra = {}
    if "model" in intr:
        extra["distortion_model"] = str(intr["model"])
    if "coeffs" in intr:
        extra["distortion_coeffs"] = np.asarray(intr["coeffs"], np.float64)
    return cal, extra
