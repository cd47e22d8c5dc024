"""Shared checks and readers of ingest: names, dates, files, JSON and CSV inputs,
and the :class:`FrameSource` interface every source implements."""
from __future__ import annotations

import csv
import datetime
import json
import math
import os
import re
from typing import Iterator, Sequence

import numpy as np

from cropheight_jax.errors import ConfigError, CropHeightError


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
