"""Writers for the run's outputs, each written to a temporary name in the
output directory and renamed into place only when complete (atomic on POSIX;
:mod:`cropheight_jax.io.atomic`).

Tables follow ``../shared/SEASON_FORMAT.md``: ``plot_heights.csv`` /
``.parquet``, ``plot_histograms.csv``, ``frames.h5`` and ``run.json``.
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
from typing import Iterable, Mapping, Sequence

import numpy as np

# the writers below are built on io.atomic (one place for atomic replacement)
from cropheight_jax.io.atomic import atomic_path, write_bytes_atomic

PLOT_HEIGHT_COLUMNS = ("session", "date", "modality", "method", "plot_id", "genotype", "n",
                       "mean_m", "std_m", "median_m", "p05_m", "p95_m", "plant_count",
                       "qa_flags")
HISTOGRAM_COLUMNS = ("session", "plot_id", "method", "bin_lo_m", "bin_hi_m", "count")


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        if math.isnan(v):
            return ""
        return repr(float(v))
    return str(v)


def csv_bytes(rows: Sequence[Mapping], columns: Sequence[str]) -> bytes:
    """Renders rows as CSV (NaN and None as empty cells, floats at full precision)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r.get(c)) for c in columns])
    return buf.getvalue().encode("utf-8")


def write_csv(path: str, rows: Sequence[Mapping], columns: Sequence[str]) -> None:
    write_bytes_atomic(path, csv_bytes(rows, columns))


def table_columns(rows: Iterable[Mapping], required: Sequence[str]) -> list[str]:
    """The required columns first, then any extra keys in first-seen order."""
    cols = list(required)
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    return cols


def write_parquet(path: str, rows: Sequence[Mapping], columns: Sequence[str]) -> bool:
    """Writes a Parquet table with pyarrow; returns False if pyarrow is missing."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    data = {c: [r.get(c) for r in rows] for c in columns}
    arrays = {}
    for c, vals in data.items():
        clean = [None if (isinstance(v, float) and math.isnan(v)) else v for v in vals]
        if c == "plant_count" or c == "n":
            arrays[c] = pa.array(clean, type=pa.int64())
        elif all(v is None or isinstance(v, (float, int, np.floating, np.integer))
                 and not isinstance(v, bool) for v in clean) and any(
                isinstance(v, (float, np.floating)) for v in clean):
            arrays[c] = pa.array([None if v is None else float(v) for v in clean], type=pa.float64())
        else:
            arrays[c] = pa.array([None if v is None else v if isinstance(v, (int, bool)) else str(v)
                                  for v in clean])
    table = pa.table(arrays)
    with atomic_path(path, suffix=".parquet") as tmp:
        pq.write_table(table, tmp)
    return True


def write_json(path: str, obj) -> None:
    write_bytes_atomic(path, (json.dumps(obj, indent=2, sort_keys=False, default=_json_default)
                              + "\n").encode("utf-8"))


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return None if math.isnan(o) else float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


class _GuardedFile:
    """A binary file for h5py's ``fileobj`` driver that never reports a failed
    write to HDF5: the first ``OSError`` (disk full, file too large) is kept in
    :attr:`error` and later writes are dropped, so HDF5 can still close the
    file (HDF5 2.0 left with a failed write of its own driver crashes the
    process when it tidies up at exit)."""

    def __init__(self, path: str):
        self.fh = open(path, "w+b", buffering=0)
        self.error: OSError | None = None
        self.pos = 0

    def seek(self, pos: int, whence: int = 0) -> int:
        if whence == 0:
            self.pos = pos
        elif whence == 1:
            self.pos += pos
        else:
            self.pos = self.size() + pos
        return self.pos

    def tell(self) -> int:
        return self.pos

    def size(self) -> int:
        return os.fstat(self.fh.fileno()).st_size

    def readinto(self, buf) -> int:
        mv = memoryview(buf).cast("B")
        n = os.preadv(self.fh.fileno(), [mv], self.pos) if len(mv) else 0
        if n < len(mv):  # past the end (or dropped writes): zeros, as HDF5 expects
            mv[n:] = bytes(len(mv) - n)
        self.pos += len(mv)
        return len(mv)

    def read(self, size: int = -1) -> bytes:
        if size < 0:
            size = max(self.size() - self.pos, 0)
        buf = bytearray(size)
        self.readinto(buf)
        return bytes(buf)

    def write(self, data) -> int:
        mv = memoryview(data).cast("B")
        n = len(mv)
        if self.error is None:
            done = 0
            try:
                while done < n:
                    done += os.pwrite(self.fh.fileno(), mv[done:], self.pos + done)
            except OSError as e:
                self.error = e
        self.pos += n
        return n

    def truncate(self, size: int | None = None) -> int:
        size = self.pos if size is None else size
        if self.error is None:
            try:
                self.fh.truncate(size)
            except OSError as e:
                self.error = e
        return size

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.fh.close()


@contextlib.contextmanager
def h5_for_writing(path: str):
    """Yields a new :class:`h5py.File` writing to ``path``; a failed write
    (full disk) raises ``OSError`` after HDF5 has closed the file cleanly."""
    import h5py
    guard = _GuardedFile(path)
    try:
        with h5py.File(guard, "w") as f:
            yield f
    finally:
        guard.close()
    if guard.error is not None:
        raise guard.error
