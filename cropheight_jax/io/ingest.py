"""Ingest: turns what field sensors record into sessions of a season file.

Sources (one per session):

* a side-view video (any container OpenCV's :class:`cv2.VideoCapture` reads;
  frames converted BGR -> RGB, per-frame timestamps from
  ``CAP_PROP_POS_MSEC``), or a directory of PNG/JPEG side-view images;
  both with the calibration ``mm_per_px`` / ``ground_row_px``;
* a directory of 16-bit depth PNGs with the RealSense SDK's
  ``intrinsics.json`` (``width, height, fx, fy, ppx, ppy, model, coeffs,
  depth_scale`` in metres per unit), or a RealSense ``.bag`` recording
  (through the optional ``pyrealsense2``); both with the camera pitch and
  mast height, and optionally the rig's nominal horizontal distance to the
  measured row (``row_distance_m``, a prior, not a per-frame constraint).

Files in a directory are taken in natural order (``img2`` before ``img10``);
``every`` keeps every N-th frame, and all frame numbers (plot ranges) count
the frames kept. Frames are streamed in small chunks into a resizable,
chunked (one frame per chunk), compressed dataset, so a long video never sits
in memory.

Plots: a constant plot for the whole session, or a CSV with ``plot_id``,
optional ``genotype`` and either ``frame_start, frame_end`` (inclusive) or
``t_start_s, t_end_s`` (``t_start_s <= t < t_end_s``, against the per-frame
timestamps). Plot ids already in ``/plots`` are reused, new ones appended;
frames outside every range get plot ``-1``.

Atomicity: the season file is never written in place. An existing file is
copied to a temporary file beside it, the session appended to the copy, the
copy validated (:func:`cropheight_jax.io.schema.validate`) and only then
renamed over the original (:func:`os.replace`); a new file is written to a
temporary name and hard-linked into place (so it never clobbers a file that
appeared meanwhile). Any failure removes the temporary file and leaves the
original byte for byte as it was. Concurrent ingests into the same file
queue on an ``flock`` of a sidecar lock file, so none loses another's session.
"""
from __future__ import annotations

import contextlib
import csv
import datetime
import errno
import fcntl
import json
import math
import os
import re
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from typing import Callable, Iterator, Mapping, Sequence

import h5py
import numpy as np

from cropheight_jax.errors import ConfigError, CropHeightError, SeasonFormatError
from cropheight_jax.io.season import (CALIBRATION_ATTRS, FRAME_DATASET, OPTIONAL_ATTRS,
                                      SeasonFile, read_str_array)
from cropheight_jax.io.season_writer import STR, compression_kwargs, write_root

#: Image file extensions taken from a side-view image directory.
SIDE_IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
#: Keys required in an ``intrinsics.json`` (RealSense SDK field names).
INTRINSICS_KEYS = ("width", "height", "fx", "fy", "ppx", "ppy", "depth_scale")
#: Frames buffered before a write (bounded further by CHUNK_BYTES).
CHUNK_FRAMES = 32
#: Upper bound of the frame buffer, bytes.
CHUNK_BYTES = 64 << 20
REALSENSE_EXTRA = "pip install 'cropheight-jax[realsense]'"


# ----------------------------------------------------------------------------- helpers
def natural_key(name: str) -> tuple:
    """Sort key that orders embedded numbers numerically (``img2`` < ``img10``)."""
    parts = re.split(r"(\d+)", name)
    return tuple(int(p) if i % 2 else p.lower() for i, p in enumerate(parts)) + (name,)


def _finite(value, what: str, file: str | None, *, positive: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be a number, got {value!r}", file=file) from None
    if isinstance(value, bool) or not math.isfinite(v):
        raise ConfigError(f"{what} must be a finite number, got {value!r}", file=file)
    if positive and v <= 0:
        raise ConfigError(f"{what} must be positive, got {value!r}", file=file)
    return v


def check_date(date: str) -> str:
    """Checks an ISO 8601 calendar date ``YYYY-MM-DD``."""
    if not isinstance(date, str) or not re.fullmatch(r"\d{4}-\d{2}-\d{2}", date):
        raise ConfigError(f"--date must be an ISO date YYYY-MM-DD, got {date!r}")
    try:
        datetime.date.fromisoformat(date)
    except ValueError as e:
        raise ConfigError(f"--date {date!r} is not a valid date ({e})") from None
    return date


def check_session_name(name: str) -> str:
    """Checks that ``name`` is usable as one HDF5 link name."""
    if not isinstance(name, str) or not name.strip() or "/" in name or name in (".", ".."):
        raise ConfigError(f"--session must be a non-empty name without '/', got {name!r}")
    return name


def _need_file(path: str, what: str) -> str:
    path = os.fspath(path)
    if not os.path.exists(path):
        raise CropHeightError(f"{what} not found", file=path)
    if not os.path.isfile(path):
        raise CropHeightError(f"{what}: expected a file, got a directory", file=path)
    return path


def _need_dir(path: str, what: str) -> str:
    path = os.fspath(path)
    if not os.path.exists(path):
        raise CropHeightError(f"{what} not found", file=path)
    if not os.path.isdir(path):
        raise CropHeightError(f"{what}: expected a directory", file=path)
    return path


def _read_json(path: str, what: str) -> dict:
    _need_file(path, what)
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, UnicodeDecodeError) as e:
        raise CropHeightError(f"cannot read {what}: {e}", file=path) from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{what} is not valid JSON: {e}", file=path) from None
    if not isinstance(data, dict):
        raise ConfigError(f"{what} must be a JSON object", file=path)
    return data


def _read_csv(path: str, what: str) -> tuple[list[str], list[tuple[int, dict]]]:
    """Reads a CSV with a header; returns (columns, [(line number, row)])."""
    _need_file(path, what)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            cols = [c.strip() for c in (reader.fieldnames or [])]
            rows = []
            for row in reader:
                clean = {(k or "").strip(): (v or "").strip() if isinstance(v, str) else v
                         for k, v in row.items()}
                if all(v in ("", None) for v in clean.values()):
                    continue
                if None in row:
                    raise ConfigError(f"line {reader.line_num}: more fields than columns in the "
                                      f"header", file=path)
                rows.append((reader.line_num, clean))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise CropHeightError(f"cannot read {what}: {e}", file=path) from None
    if not cols:
        raise ConfigError(f"{what} is empty (expected a header line)", file=path)
    return cols, rows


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


def check_row_distance(value) -> float:
    """Checks ``--row-distance-m``: the rig's nominal horizontal distance Z (m) from the
    camera to the measured row, a finite number > 0 (a string from the command line is
    converted)."""
    expect = ("--row-distance-m must be a finite number > 0 (metres, horizontally from the "
              "camera to the measured row)")
    if isinstance(value, bool):
        raise ConfigError(f"{expect}, got {value!r}")
    try:
        v = float(value.strip() if isinstance(value, str) else value)
    except (TypeError, ValueError):
        raise ConfigError(f"{expect}, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ConfigError(f"{expect}, got {value!r}")
    return v


def depth_calibration(intr: Mapping, *, pitch_deg: float, mast_height_m: float,
                      row_distance_m: float | str | None = None,
                      file: str | None = None) -> tuple[dict[str, float], dict]:
    """Session attributes of a depth session from RealSense intrinsics.

    Args:
      intr: intrinsics as :func:`read_intrinsics_json` returns them.
      pitch_deg, mast_height_m: the rig (``--pitch-deg``, ``--mast-height-m``).
      row_distance_m: optional nominal horizontal distance to the measured row
        (``--row-distance-m``), finite and > 0; None leaves the attribute out.
      file: the intrinsics file, for error messages.

    Returns:
      (calibration attrs of format v1, plus ``row_distance_m`` when given;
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
    extra = {}
    if "model" in intr:
        extra["distortion_model"] = str(intr["model"])
    if "coeffs" in intr:
        extra["distortion_coeffs"] = np.asarray(intr["coeffs"], np.float64)
    return cal, extra


def read_timestamps_csv(path: str, files: Sequence[str]) -> np.ndarray:
    """Per-file capture times (s) from a CSV: column ``timestamp_s`` and
    optionally ``file`` (base names); without ``file``, one row per input file
    in natural order (before ``every`` is applied)."""
    cols, rows = _read_csv(path, "timestamps file")
    if "timestamp_s" not in cols:
        raise ConfigError(f"timestamps file lacks the column 'timestamp_s' (columns: "
                          f"{', '.join(cols)})", file=path)
    vals = []
    for line, row in rows:
        vals.append(_finite(row.get("timestamp_s"), f"line {line}: timestamp_s", path))
    names = [os.path.basename(f) for f in files]
    if "file" in cols:
        by_name: dict[str, float] = {}
        for (line, row), v in zip(rows, vals):
            by_name[os.path.basename(row.get("file") or "")] = v
        missing = [n for n in names if n not in by_name]
        if missing:
            raise ConfigError(f"no timestamp for {missing[0]!r} ({len(missing)} input file(s) "
                              f"missing from the 'file' column)", file=path)
        return np.array([by_name[n] for n in names], np.float64)
    if len(vals) != len(files):
        raise ConfigError(f"{len(vals)} timestamps for {len(files)} input files (give one row "
                          f"per file in natural order, or a 'file' column)", file=path)
    return np.array(vals, np.float64)


# ----------------------------------------------------------------------------- plots
@dataclass(frozen=True)
class PlotRange:
    """One row of a plots CSV: a frame range (inclusive) or a time range
    (``start <= t < end``) assigned to a plot."""
    plot_id: str
    genotype: str | None
    start: float
    end: float
    line: int


@dataclass(frozen=True)
class PlotAssignment:
    """How frames map to plots: ``kind`` is ``constant``, ``frames`` or ``time``."""
    kind: str
    ranges: tuple[PlotRange, ...]
    file: str | None = None

    @staticmethod
    def constant(plot_id: str, genotype: str | None = None) -> "PlotAssignment":
        if not isinstance(plot_id, str) or not plot_id.strip():
            raise ConfigError(f"--plot must be a non-empty plot id, got {plot_id!r}")
        return PlotAssignment("constant", (PlotRange(plot_id.strip(), genotype, 0, math.inf,
                                                     0),))

    @property
    def plots(self) -> list[tuple[str, str | None]]:
        """Distinct (plot_id, genotype) in first-appearance order."""
        seen: dict[str, str | None] = {}
        for r in self.ranges:
            if r.plot_id not in seen or seen[r.plot_id] is None:
                seen[r.plot_id] = r.genotype
        return list(seen.items())

    def assign(self, n_frames: int, timestamps: np.ndarray | None,
               plot_rows: Mapping[str, int]) -> np.ndarray:
        """(N,) int32 plot row of every frame (``-1`` outside every range)."""
        out = np.full(n_frames, -1, np.int32)
        if self.kind == "constant":
            out[:] = plot_rows[self.ranges[0].plot_id]
            return out
        if self.kind == "time":
            if timestamps is None:
                raise ConfigError("time ranges (t_start_s, t_end_s) need per-frame timestamps, "
                                  "but the source gives none (pass --timestamps FILE, or use "
                                  "frame_start, frame_end)", file=self.file)
            t = np.asarray(timestamps, np.float64)
        idx = np.arange(n_frames)
        for r in self.ranges:
            if self.kind == "frames":
                sel = (idx >= r.start) & (idx <= r.end)
                what = f"frames {int(r.start)}..{int(r.end)}"
                span = f"the session has {n_frames} frames (0..{n_frames - 1})"
            else:
                sel = (t >= r.start) & (t < r.end)
                what = f"times [{r.start:g}, {r.end:g}) s"
                span = (f"frame times span {t.min():g}..{t.max():g} s" if n_frames
                        else "no frames")
            if not sel.any():
                raise ConfigError(f"line {r.line}: plot {r.plot_id!r} {what} matches no "
                                  f"ingested frame ({span}, after --every)", file=self.file)
            out[sel] = plot_rows[r.plot_id]
        return out


def read_plots_csv(path: str) -> PlotAssignment:
    """Reads a plots CSV: ``plot_id``, optional ``genotype`` and either
    ``frame_start, frame_end`` (inclusive, ingested-frame numbers) or
    ``t_start_s, t_end_s`` (seconds, ``t_start_s <= t < t_end_s``)."""
    cols, rows = _read_csv(path, "plots file")
    if "plot_id" not in cols:
        raise ConfigError(f"plots file lacks the column 'plot_id' (columns: {', '.join(cols)})",
                          file=path)
    has_f = "frame_start" in cols or "frame_end" in cols
    has_t = "t_start_s" in cols or "t_end_s" in cols
    if has_f == has_t:
        raise ConfigError("plots file needs either the columns frame_start, frame_end or "
                          "t_start_s, t_end_s (exactly one pair)", file=path)
    a, b = ("frame_start", "frame_end") if has_f else ("t_start_s", "t_end_s")
    for c in (a, b):
        if c not in cols:
            raise ConfigError(f"plots file lacks the column {c!r}", file=path)
    if not rows:
        raise ConfigError("plots file has no rows", file=path)
    ranges = []
    genos: dict[str, str] = {}
    for line, row in rows:
        pid = row.get("plot_id") or ""
        if not pid:
            raise ConfigError(f"line {line}: empty plot_id", file=path)
        geno = row.get("genotype") or None
        if geno is not None:
            if genos.setdefault(pid, geno) != geno:
                raise ConfigError(f"line {line}: plot {pid!r} has genotype {geno!r} here but "
                                  f"{genos[pid]!r} on an earlier line", file=path)
        if has_f:
            try:
                s, e = int(row[a]), int(row[b])
            except (TypeError, ValueError):
                raise ConfigError(f"line {line}: {a}, {b} must be integers, got "
                                  f"{row.get(a)!r}, {row.get(b)!r}", file=path) from None
            if s < 0 or e < s:
                raise ConfigError(f"line {line}: expected 0 <= {a} <= {b}, got {s}, {e}",
                                  file=path)
        else:
            s = _finite(row.get(a), f"line {line}: {a}", path)
            e = _finite(row.get(b), f"line {line}: {b}", path)
            if e <= s:
                raise ConfigError(f"line {line}: expected {a} < {b}, got {s:g}, {e:g}",
                                  file=path)
        ranges.append(PlotRange(pid, geno, s, e, line))
    order = sorted(ranges, key=lambda r: (r.start, r.end))
    for p, q in zip(order, order[1:]):
        overlap = q.start <= p.end if has_f else q.start < p.end
        if overlap:
            raise ConfigError(f"lines {p.line} and {q.line}: ranges of plots {p.plot_id!r} and "
                              f"{q.plot_id!r} overlap", file=path)
    ranges = [PlotRange(r.plot_id, r.genotype or genos.get(r.plot_id), r.start, r.end, r.line)
              for r in ranges]
    return PlotAssignment("frames" if has_f else "time", tuple(ranges), path)


# ----------------------------------------------------------------------------- sources
class FrameSource:
    """A stream of frames of one sensor pass.

    Subclasses set ``modality``, ``calibration`` (format-v1 attributes: the
    required ``CALIBRATION_ATTRS`` and any given ``OPTIONAL_ATTRS``),
    ``extra_attrs``, ``path`` and implement :meth:`probe` (checks the first
    frame cheaply, returns the frame shape) and :meth:`frames` (yields
    ``(frame, timestamp_s or None, label)``; ``label`` names the input in
    error messages).
    """
    modality: str = ""
    path: str = ""
    every: int = 1
    calibration: dict[str, float]
    extra_attrs: dict

    def probe(self) -> tuple[int, ...]:
        raise NotImplementedError

    def frames(self) -> Iterator[tuple[np.ndarray, float | None, str]]:
        raise NotImplementedError

    def estimate_frames(self) -> int | None:
        return None

    @property
    def has_timestamps(self) -> bool:
        return False


def _check_every(every: int) -> int:
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ConfigError(f"--every must be a positive integer, got {every!r}")
    return int(every)


class SideVideoSource(FrameSource):
    """Side-view frames from a video file (:class:`cv2.VideoCapture`), RGB."""
    modality = "side_rgb"

    def __init__(self, path: str, *, calibration: Mapping[str, float], every: int = 1):
        self.path = _need_file(path, "video")
        self.every = _check_every(every)
        self.calibration = dict(calibration)
        self.extra_attrs = {}

    def _open(self):
        import cv2
        cap = cv2.VideoCapture(self.path)
        if not cap.isOpened():
            cap.release()
            raise CropHeightError("cannot open as a video (unknown container or codec)",
                                  file=self.path)
        return cap

    def probe(self) -> tuple[int, ...]:
        cap = self._open()
        try:
            ok, frame = cap.read()
        finally:
            cap.release()
        if not ok or frame is None:
            raise CropHeightError("cannot decode any frame of the video", file=self.path)
        return self._check(frame, 0).shape

    def _check(self, frame: np.ndarray, i: int) -> np.ndarray:
        import cv2
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise CropHeightError(f"frame {i}: expected 8-bit colour frames, got "
                                  f"{frame.dtype} {frame.shape}", file=self.path)
        return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)

    def estimate_frames(self) -> int | None:
        import cv2
        cap = self._open()
        try:
            n = cap.get(cv2.CAP_PROP_FRAME_COUNT)
        finally:
            cap.release()
        return int(math.ceil(n / self.every)) if n and n > 0 else None

    @property
    def has_timestamps(self) -> bool:
        return True

    def frames(self):
        import cv2
        cap = self._open()
        try:
            i = 0
            while True:
                if not cap.grab():
                    break
                if i % self.every == 0:
                    t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                    ok, frame = cap.retrieve()
                    if not ok or frame is None:
                        raise CropHeightError(f"cannot decode frame {i} of the video",
                                              file=self.path)
                    yield self._check(frame, i), t, f"{self.path} (frame {i})"
                i += 1
        finally:
            cap.release()


class _DirSource(FrameSource):
    extensions: tuple[str, ...] = ()
    kind = "image"

    def _list(self, directory: str, every: int, timestamps: str | None):
        self.directory = _need_dir(directory, f"{self.kind} directory")
        self.path = self.directory
        self.every = _check_every(every)
        try:
            names = os.listdir(self.directory)
        except OSError as e:
            raise CropHeightError(f"cannot list the directory: {e}", file=self.directory) from None
        files = sorted((n for n in names if os.path.splitext(n)[1].lower() in self.extensions
                        and os.path.isfile(os.path.join(self.directory, n))), key=natural_key)
        if not files:
            raise CropHeightError(f"no {self.kind} files ({', '.join(self.extensions)}) in the "
                                  f"directory", file=self.directory)
        all_files = [os.path.join(self.directory, n) for n in files]
        ts = read_timestamps_csv(_need_file(timestamps, "timestamps file"), all_files) \
            if timestamps is not None else None
        self.files = all_files[::self.every]
        self.timestamps = None if ts is None else ts[::self.every]

    def estimate_frames(self) -> int | None:
        return len(self.files)

    @property
    def has_timestamps(self) -> bool:
        return self.timestamps is not None

    def probe(self) -> tuple[int, ...]:
        return self._read(self.files[0]).shape

    def frames(self):
        for i, f in enumerate(self.files):
            yield self._read(f), (None if self.timestamps is None
                                  else float(self.timestamps[i])), f

    def _read(self, path: str) -> np.ndarray:
        raise NotImplementedError


class SideImagesSource(_DirSource):
    """Side-view frames from a directory of PNG/JPEG images, RGB."""
    modality = "side_rgb"
    extensions = SIDE_IMAGE_EXTENSIONS

    def __init__(self, directory: str, *, calibration: Mapping[str, float], every: int = 1,
                 timestamps: str | None = None):
        self._list(directory, every, timestamps)
        self.calibration = dict(calibration)
        self.extra_attrs = {}

    def _read(self, path: str) -> np.ndarray:
        import cv2
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        if img is None:
            raise CropHeightError("cannot read as an image (damaged or not PNG/JPEG)",
                                  file=path)
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


class DepthPngSource(_DirSource):
    """Depth frames from a directory of 16-bit PNGs plus RealSense intrinsics."""
    modality = "depth"
    extensions = (".png",)
    kind = "depth PNG"

    def __init__(self, directory: str, *, pitch_deg: float, mast_height_m: float,
                 intrinsics: str | None = None, every: int = 1,
                 timestamps: str | None = None, row_distance_m: float | None = None):
        if row_distance_m is not None:
            check_row_distance(row_distance_m)
        self._list(directory, every, timestamps)
        self.intrinsics_path = os.fspath(intrinsics) if intrinsics is not None else \
            os.path.join(self.directory, "intrinsics.json")
        self.intrinsics = read_intrinsics_json(self.intrinsics_path)
        self.calibration, self.extra_attrs = depth_calibration(
            self.intrinsics, pitch_deg=pitch_deg, mast_height_m=mast_height_m,
            row_distance_m=row_distance_m, file=self.intrinsics_path)

    def _read(self, path: str) -> np.ndarray:
        import cv2
        img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CropHeightError("cannot read as a PNG (damaged?)", file=path)
        if img.dtype != np.uint16 or img.ndim != 2:
            bits = {np.dtype(np.uint8): "8-bit", np.dtype(np.uint16): "16-bit"}.get(
                img.dtype, str(img.dtype))
            ch = 1 if img.ndim == 2 else img.shape[2]
            raise CropHeightError(f"expected a 16-bit single-channel depth PNG, got {bits} "
                                  f"{ch}-channel", file=path)
        want = (self.intrinsics["height"], self.intrinsics["width"])
        if img.shape != want:
            raise CropHeightError(f"depth image is {img.shape[1]}x{img.shape[0]} (WxH) but "
                                  f"{self.intrinsics_path} gives width {want[1]}, height "
                                  f"{want[0]}", file=path)
        return img


class RealSenseBagSource(FrameSource):
    """Depth frames, intrinsics and depth scale from a RealSense ``.bag``
    recording (needs ``pyrealsense2``)."""
    modality = "depth"

    def __init__(self, path: str, *, pitch_deg: float, mast_height_m: float, every: int = 1,
                 row_distance_m: float | None = None):
        self.path = _need_file(path, "RealSense recording")
        self.every = _check_every(every)
        self.rs = _import_realsense()
        self.pitch_deg, self.mast_height_m = pitch_deg, mast_height_m
        self.row_distance_m = row_distance_m
        depth_calibration({"depth_scale": 1, "fx": 1, "fy": 1, "ppx": 0, "ppy": 0},
                          pitch_deg=pitch_deg, mast_height_m=mast_height_m,
                          row_distance_m=row_distance_m)  # checks the flags
        self.calibration, self.extra_attrs = {}, {}

    @contextlib.contextmanager
    def _pipeline(self):
        rs = self.rs
        pipe = rs.pipeline()
        cfg = rs.config()
        try:
            rs.config.enable_device_from_file(cfg, self.path, repeat_playback=False)
            cfg.enable_stream(rs.stream.depth)
            profile = pipe.start(cfg)
        except RuntimeError as e:
            raise CropHeightError(f"cannot play the recording's depth stream: {e}",
                                  file=self.path) from None
        try:
            dev = profile.get_device()
            dev.as_playback().set_real_time(False)
            scale = float(dev.first_depth_sensor().get_depth_scale())
            vsp = profile.get_stream(rs.stream.depth).as_video_stream_profile()
            it = vsp.get_intrinsics()
            intr = {"width": int(it.width), "height": int(it.height), "fx": float(it.fx),
                    "fy": float(it.fy), "ppx": float(it.ppx), "ppy": float(it.ppy),
                    "depth_scale": scale, "model": str(it.model),
                    "coeffs": [float(c) for c in it.coeffs]}
            if not all(math.isfinite(intr[k]) and intr[k] > 0 for k in ("fx", "fy",
                                                                        "depth_scale")):
                raise CropHeightError(f"the recording's depth intrinsics are not usable: {intr}",
                                      file=self.path)
            self.intrinsics = intr
            self.calibration, self.extra_attrs = depth_calibration(
                intr, pitch_deg=self.pitch_deg, mast_height_m=self.mast_height_m,
                row_distance_m=self.row_distance_m)
            yield pipe
        finally:
            pipe.stop()

    def probe(self) -> tuple[int, ...]:
        with self._pipeline() as pipe:
            ok, frames = pipe.try_wait_for_frames(5000)
            if not ok:
                raise CropHeightError("the recording holds no depth frame", file=self.path)
            return self._array(frames.get_depth_frame()).shape

    def _array(self, d) -> np.ndarray:
        a = np.asanyarray(d.get_data())
        if a.dtype != np.uint16 or a.ndim != 2:
            raise CropHeightError(f"expected z16 depth frames, got {a.dtype} {a.shape}",
                                  file=self.path)
        return np.array(a, copy=True)

    @property
    def has_timestamps(self) -> bool:
        return True

    def frames(self):
        with self._pipeline() as pipe:
            i, last = 0, None
            while True:
                ok, frames = pipe.try_wait_for_frames(5000)
                if not ok:
                    break
                d = frames.get_depth_frame()
                if not d:
                    continue
                num = d.get_frame_number()
                if num == last:  # the playback may hand a frame out twice
                    continue
                last = num
                if i % self.every == 0:
                    yield self._array(d), float(d.get_timestamp()) / 1000.0, \
                        f"{self.path} (frame {num})"
                i += 1


def _import_realsense():
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise CropHeightError(f"reading RealSense .bag recordings needs pyrealsense2: "
                              f"{REALSENSE_EXTRA}") from None
    return rs


# ----------------------------------------------------------------------------- locking
class _IngestLock:
    """Exclusive ``flock`` on a sidecar file ``.<name>.ingest-lock`` beside the
    season file (released by the OS if the process dies; removed on exit)."""

    def __init__(self, target: str, log: Callable[[str], None]):
        d, b = os.path.split(os.path.abspath(target))
        self.path = os.path.join(d, f".{b}.ingest-lock")
        self.log = log
        self.fd = None

    def __enter__(self):
        waited = False
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise CropHeightError(f"cannot create the lock file: {e.strerror}",
                                      file=self.path) from None
            try:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    if not waited:
                        self.log(f"waiting for another ingest into the same file ({self.path})")
                        waited = True
                    fcntl.flock(fd, fcntl.LOCK_EX)
            except OSError as e:
                os.close(fd)
                if e.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                    self.fd = None  # file system without locks: go on unlocked
                    return self
                raise
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                self.fd = fd
                return self
            os.close(fd)  # the holder removed it meanwhile: lock the new one

    def __exit__(self, *exc):
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.unlink(self.path)
            os.close(self.fd)
            self.fd = None


# ----------------------------------------------------------------------------- writing
@dataclass
class IngestResult:
    """What one ingest added."""
    path: str
    session: str
    modality: str
    n_frames: int
    frame_shape: tuple[int, ...]
    new_plots: list[str] = field(default_factory=list)
    frames_without_plot: int = 0
    created: bool = False


def _existing_plots(h5: h5py.File, path: str) -> tuple[list[str], list[str] | None]:
    g = h5["plots"]
    ids = read_str_array(g["plot_id"])
    geno = read_str_array(g["genotype"]) if "genotype" in g else None
    return ids, geno


def _extend_column(ds: h5py.Dataset, n_new: int) -> tuple[np.ndarray, dict]:
    """Existing (P, ...) /plots column extended by ``n_new`` missing entries
    ("" for strings, NaN for numbers; integers become float64)."""
    kind = ds.dtype.kind
    if kind in "SOU" or h5py.check_string_dtype(ds.dtype) is not None:
        vals = np.array(read_str_array(ds) + [""] * n_new, dtype=object)
        return vals, {"dtype": STR}
    data = ds[()]
    if kind in "iub":
        data = data.astype(np.float64)
    elif kind != "f":
        raise TypeError(ds.dtype)
    pad = np.full((n_new,) + data.shape[1:], np.nan, data.dtype)
    return np.concatenate([data, pad]), {}


def _update_plots(f: h5py.File, plots: list[tuple[str, str | None]], file: str,
                  log: Callable[[str], None]) -> tuple[dict[str, int], list[str]]:
    """Maps the session's plots to rows of ``/plots``, appending new ones and
    filling empty genotypes; rewrites ``/plots`` (fixed-size datasets) only
    when something changed. Returns ({plot_id: row}, new ids)."""
    ids, geno = _existing_plots(f, file)
    P = len(ids)
    rows = {pid: i for i, pid in enumerate(ids)}
    new_ids, new_geno = [], []
    geno_out = list(geno) if geno is not None else None
    changed = False
    for pid, g in plots:
        if pid in rows:
            i = rows[pid]
            if g is None:
                continue
            old = geno_out[i] if geno_out is not None and i < len(geno_out) else ""
            if old and old != g:
                raise ConfigError(f"plot {pid!r} has genotype {old!r} in the season file but "
                                  f"{g!r} in the plot assignment", file=file)
            if not old:
                if geno_out is None:
                    geno_out = [""] * P
                geno_out[i] = g
                changed = True
            continue
        rows[pid] = P + len(new_ids)
        new_ids.append(pid)
        new_geno.append(g or "")
    if any(new_geno) and geno_out is None:
        geno_out = [""] * P
    if not new_ids and not changed:
        return rows, []
    g = f["plots"]
    n_new = len(new_ids)
    rewritten: dict[str, tuple[np.ndarray, dict, dict]] = {}
    for name, ds in list(g.items()):
        if name in ("plot_id", "genotype") or not isinstance(ds, h5py.Dataset):
            continue
        if ds.ndim < 1 or ds.shape[0] != P or n_new == 0:
            continue
        try:
            data, kw = _extend_column(ds, n_new)
        except (TypeError, ValueError, UnicodeDecodeError):
            log(f"note: /plots/{name} ({ds.dtype}) left as it is: cannot add missing "
                f"entries for the new plots")
            continue
        rewritten[name] = (data, kw, dict(ds.attrs))
    rewritten["plot_id"] = (np.array(ids + new_ids, dtype=object), {"dtype": STR},
                            dict(g["plot_id"].attrs))
    if geno_out is not None:
        attrs = dict(g["genotype"].attrs) if "genotype" in g else {}
        rewritten["genotype"] = (np.array(geno_out + new_geno, dtype=object), {"dtype": STR},
                                 attrs)
    for name, (data, kw, attrs) in rewritten.items():
        if name in g:
            del g[name]
        ds = g.create_dataset(name, data=data, **kw)
        for k, v in attrs.items():
            ds.attrs[k] = v
    return rows, new_ids


def _write_session(f: h5py.File, source: FrameSource, *, session: str, date: str,
                   frame_shape: tuple[int, ...], plots: PlotAssignment, compression: str | None,
                   file: str, progress: bool | None, log: Callable[[str], None]) -> IngestResult:
    from tqdm.auto import tqdm

    modality = source.modality
    dtype = np.uint8 if modality == "side_rgb" else np.uint16
    g = f["sessions"].create_group(session)
    g.attrs["modality"] = modality
    g.attrs["date"] = date
    g.attrs["source_file"] = os.path.basename(os.path.normpath(source.path))
    g.attrs["frame_stride"] = np.int64(source.every)
    frame_bytes = int(np.prod(frame_shape)) * np.dtype(dtype).itemsize
    chunk = max(1, min(CHUNK_FRAMES, CHUNK_BYTES // frame_bytes))
    ds = g.create_dataset(FRAME_DATASET[modality], shape=(0,) + frame_shape,
                          maxshape=(None,) + frame_shape, chunks=(1,) + frame_shape, dtype=dtype,
                          **compression_kwargs(compression))
    buf = np.empty((chunk,) + frame_shape, dtype)
    times: list[float | None] = []
    n = k = 0

    def flush():
        nonlocal n, k
        if k:
            ds.resize(n + k, axis=0)
            ds[n:n + k] = buf[:k]
            n += k
            k = 0

    bar = tqdm(total=source.estimate_frames(), unit="frame", desc=f"ingest {session}",
               disable=None if progress is None else not progress, file=sys.stderr,
               dynamic_ncols=True)
    try:
        for frame, t, label in source.frames():
            if frame.shape != frame_shape:
                raise CropHeightError(f"frame size {_shape_str(frame.shape)} differs from the "
                                      f"first frame's {_shape_str(frame_shape)}", file=label)
            buf[k] = frame
            k += 1
            times.append(t)
            if k == chunk:
                flush()
            bar.update(1)
        flush()
    finally:
        bar.close()
    if n == 0:
        raise CropHeightError("no frames to ingest", file=source.path)
    # calibration last: a depth recording's intrinsics are known once it is open
    for key in CALIBRATION_ATTRS[modality]:
        g.attrs[key] = float(source.calibration[key])
    for key in OPTIONAL_ATTRS[modality]:  # e.g. row_distance_m, only where given
        if source.calibration.get(key) is not None:
            g.attrs[key] = float(source.calibration[key])
    for key, v in source.extra_attrs.items():
        g.attrs[key] = v
    ts = None
    if all(t is not None for t in times):
        ts = np.asarray(times, np.float64)
        if n > 1 and np.all(ts == ts[0]):  # the container gives no usable times
            log(f"note: {source.path} gives no per-frame timestamps (all {ts[0]:g} s); "
                f"none stored")
            ts = None
    if ts is not None:
        g.create_dataset("timestamp_s", data=ts)
    if plots.kind == "map":   # io/plot_assign.MapTrackAssignment: /plots and GNSS datasets
        pidx, new_ids = plots.apply(f, g, ts, file=file, log=log)
    else:
        rows, new_ids = _update_plots(f, plots.plots, file, log)
        pidx = plots.assign(n, ts, rows)
        g.create_dataset("plot_index", data=pidx)
    return IngestResult(file, session, modality, n, frame_shape, new_ids,
                        int(np.count_nonzero(pidx < 0)))


def _shape_str(shape) -> str:
    s = f"{shape[1]}x{shape[0]}"
    return s + (f"x{shape[2]}" if len(shape) > 2 else "")


def _validate_result(tmp: str, target: str, session: str, existing: bool, real: str) -> None:
    """Refuses the temporary result unless it is a valid season file."""
    try:
        from cropheight_jax.io.schema import validate
    except ImportError:  # pragma: no cover - validator not available
        validate = None
    if validate is not None:
        problems = validate(tmp)
        if problems:
            p = problems[0]
            before = {(q.h5path, q.message) for q in validate(real)} if existing else set()
            hint = (" (the existing file already has this problem: run `cropheight validate` "
                    "on it)") if (p.h5path, p.message) in before else ""
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise SeasonFormatError(f"ingest refused, the file was left unchanged: the result "
                                    f"would not be a valid season file: {p.message}{more}{hint}",
                                    file=target, h5path=p.h5path)
    try:
        with SeasonFile(tmp) as sf:
            s = sf.sessions[session]
            _ = s.plot_index
            if s.n_frames and s.read(0, 1).shape[0] != 1:
                raise SeasonFormatError("cannot read back the first frame", file=target)
    except SeasonFormatError as e:
        raise SeasonFormatError(f"ingest refused, the file was left unchanged: {e.message}",
                                file=target, h5path=e.h5path) from None


def _fsync(path: str) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def ingest_session(field: str | os.PathLike, source: FrameSource, *, session: str, date: str,
                   plots: PlotAssignment, compression: str | None = "lzf",
                   field_name: str | None = None, progress: bool | None = None,
                   log: Callable[[str], None] | None = None) -> IngestResult:
    """Appends one session read from ``source`` to the season file ``field``
    (created if missing), atomically.

    Args:
      field: the season file (``.h5``); created when it does not exist.
      source: a :class:`FrameSource` (:class:`SideVideoSource`,
        :class:`SideImagesSource`, :class:`DepthPngSource`,
        :class:`RealSenseBagSource`).
      session: name of the new session (must not exist yet).
      date: ISO date ``YYYY-MM-DD``.
      plots: the plot assignment (:meth:`PlotAssignment.constant` or
        :func:`read_plots_csv`).
      compression: frame filter (``lzf``, ``gzip``, ``blosc``, ``none``).
      field_name: root ``field`` attribute of a new file.
      progress: tqdm bar (None: only on a terminal).
      log: called with status lines.
    Returns:
      IngestResult. On any error the file is left exactly as it was.
    """
    log = log or (lambda s: None)
    target = os.fspath(field)
    check_session_name(session)
    check_date(date)
    try:
        compression_kwargs(compression)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    # a symlinked season file is updated where it lives, the link kept
    real = os.path.realpath(target)
    d = os.path.dirname(real)
    if not os.path.isdir(d):
        raise CropHeightError("the season file's directory does not exist", file=d)
    if os.path.isdir(target):
        raise CropHeightError("expected a season file (.h5), got a directory", file=target)
    if plots.kind == "map" and not source.has_timestamps:
        raise ConfigError("plots from --plot-map/--gnss need per-frame timestamps, but the "
                          "source gives none (pass --timestamps FILE)", file=source.path)
    if plots.kind == "time" and not source.has_timestamps:
        raise ConfigError("the plots file uses time ranges (t_start_s, t_end_s) but the source "
                          "gives no per-frame timestamps (pass --timestamps FILE, or use "
                          "frame_start, frame_end)", file=plots.file)
    frame_shape = tuple(int(s) for s in source.probe())  # first frame readable, shape known

    with _IngestLock(real, log):
        existing = os.path.exists(real)
        if existing:
            with SeasonFile(real) as sf:
                if session in sf.sessions or session in sf.h5["sessions"]:
                    raise ConfigError(f"a session named {session!r} already exists (choose "
                                      f"another --session name)", file=target,
                                      h5path=f"/sessions/{session}")
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(real)}.", suffix=".ingest.tmp",
                                   dir=d)
        os.close(fd)
        try:
            try:
                if existing:
                    size = os.path.getsize(real)
                    if size > 1 << 30:
                        log(f"copying {target} ({size / 2**30:.1f} GiB) to append atomically")
                    shutil.copyfile(real, tmp)
                    shutil.copymode(real, tmp)
                else:
                    umask = os.umask(0)
                    os.umask(umask)
                    os.chmod(tmp, 0o666 & ~umask)
            except OSError as e:
                raise CropHeightError(f"cannot make the temporary copy {tmp}: {e.strerror}",
                                      file=target) from None
            try:
                with h5py.File(tmp, "r+" if existing else "w") as f:
                    if not existing:
                        write_root(f, [], None, field=field_name)
                    res = _write_session(f, source, session=session, date=date,
                                         frame_shape=frame_shape, plots=plots,
                                         compression=compression, file=target,
                                         progress=progress, log=log)
            except OSError as e:
                raise CropHeightError(f"cannot write the temporary file {tmp}: {e}",
                                      file=target) from None
            res.created = not existing
            _validate_result(tmp, target, session, existing, real)
            _fsync(tmp)
            if existing:
                os.replace(tmp, real)
            else:
                try:
                    os.link(tmp, real)  # never clobbers a file that appeared meanwhile
                    os.unlink(tmp)
                except FileExistsError:
                    raise CropHeightError("the file appeared while ingesting; run again to "
                                          "append to it", file=target) from None
                except OSError:
                    if os.path.exists(real):
                        raise CropHeightError("the file appeared while ingesting; run again "
                                              "to append to it", file=target) from None
                    os.replace(tmp, real)
            _fsync(d)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
    return res


#: the command line moved to :mod:`cropheight_jax.cli.ingest`; these names still resolve here
_CLI_NAMES = ("add_gis_arguments", "build_ingest_parser", "geo_options_from_args",
              "ingest_main", "plots_from_args", "source_from_args")


def __getattr__(name: str):
    if name in _CLI_NAMES:
        from cropheight_jax.cli import ingest as cli_ingest
        return getattr(cli_ingest, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
