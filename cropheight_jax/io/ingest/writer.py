"""Appending one session to a season file: frames streamed into a chunked dataset,
``/plots`` updated, the result validated and renamed into place atomically under
a lock (see :mod:`cropheight_jax.io.ingest`)."""
from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass, field
from typing import Callable

import h5py
import numpy as np

from cropheight_jax.errors import ConfigError, CropHeightError, SeasonFormatError
from cropheight_jax.io.atomic import (FileLock, default_mode, fsync_path, replace_into,
                                      temp_beside)
from cropheight_jax.io.ingest.common import FrameSource, check_date, check_session_name
from cropheight_jax.io.ingest.plots import PlotAssignment
from cropheight_jax.io.season import (CALIBRATION_ATTRS, FRAME_DATASET, OPTIONAL_ATTRS,
                                      OPTIONAL_INTEGER_ATTRS,
                                      SeasonFile, read_str_array)
from cropheight_jax.io.season_writer import STR, compression_kwargs, write_root


#: Frames buffered before a write (bounded further by CHUNK_BYTES).
CHUNK_FRAMES = 32
#: Upper bound of the frame buffer, bytes.
CHUNK_BYTES = 64 << 20


def ingest_lock(target: str, log: Callable[[str], None]) -> FileLock:
    """The lock every writer of the season file ``target`` holds (ingest, assign-plots).

    An exclusive ``flock`` on a sidecar file ``.<name>.ingest-lock`` beside it, waited
    for (saying so once through ``log``), released by the OS if the process dies and
    removed on exit; on a file system without locks the writer goes on unlocked.

    Args:
      target: the season file.
      log: where the waiting note goes.

    Returns:
      A :class:`cropheight_jax.io.atomic.FileLock` to hold in a ``with`` block.
    """
    d, b = os.path.split(os.path.abspath(target))
    path = os.path.join(d, f".{b}.ingest-lock")
    return FileLock(path, remove=True, unlocked_ok=True, on_wait=lambda: log(
        f"waiting for another ingest into the same file ({path})"))


#: the name :mod:`cropheight_jax.io.plot_assign` and older callers use
_IngestLock = ingest_lock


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
            v = source.calibration[key]
            g.attrs[key] = int(v) if key in OPTIONAL_INTEGER_ATTRS else float(v)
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

    with ingest_lock(real, log):
        existing = os.path.exists(real)
        if existing:
            with SeasonFile(real) as sf:
                if session in sf.sessions or session in sf.h5["sessions"]:
                    raise ConfigError(f"a session named {session!r} already exists (choose "
                                      f"another --session name)", file=target,
                                      h5path=f"/sessions/{session}")
        with temp_beside(real, suffix=".ingest.tmp") as tmp:
            try:
                if existing:
                    size = os.path.getsize(real)
                    if size > 1 << 30:
                        log(f"copying {target} ({size / 2**30:.1f} GiB) to append atomically")
                    shutil.copyfile(real, tmp)
                    shutil.copymode(real, tmp)
                else:
                    os.chmod(tmp, default_mode())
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
            fsync_path(tmp)
            try:  # a new file never clobbers one that appeared meanwhile
                replace_into(tmp, real, exclusive=not existing)
            except FileExistsError:
                raise CropHeightError("the file appeared while ingesting; run again to "
                                      "append to it", file=target) from None
            fsync_path(d)
    return res
