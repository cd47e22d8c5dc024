"""The season engine: streams every session through its pipeline in fixed-shape
batches, checkpoints as it goes, and writes the plot-level tables.

Work layout inside the output directory::

    OUT/.lock                 held (flock) while a run is active
    OUT/.work/manifest.json   input fingerprint + config hash of the run in progress
    OUT/.work/sNNN/ckpt.npz   pipeline state + position after the last checkpoint
    OUT/.work/sNNN/part_*.npz per-frame results, one file per checkpoint interval
    OUT/.work/sNNN/done.json  the session's timings once it is complete

Every file is written to a temporary name and renamed, so a kill at any
moment leaves either the old or the new version. Final outputs are staged
first, then renamed into place with ``run.json`` last: a directory holding a
``run.json`` holds a complete, consistent set of tables. ``--resume`` restores
the state saved with the last part and continues exactly where it stopped, so
the tables equal those of an uninterrupted run. A finished run's work
directory is renamed away before it is deleted, so a kill during the clean-up
never leaves a partial ``.work`` that ``--resume`` would trust.

Before any work: the file is validated, and every metadata read the run makes
is done once, in a child process with a time limit
(:func:`cropheight_jax.io.schema.preflight`; damaged HDF5 metadata can make
the HDF5 library loop or crash); frames or tables declared but never written
are refused; every session's frames are checked against its pipeline's
smallest frame. A session with no frames gives a warning and no rows. Session
names and plot ids never become paths (work files are ``sNNN``).

Where JAX sees several local devices (``[engine] devices``), every batch is
sharded over them along its frame axis (:mod:`cropheight_jax.engine.devices`),
its size rounded up to a multiple of the device count; ``run.json`` records
the devices and each session's batch.
"""
from __future__ import annotations

import fcntl
import glob
import hashlib
import json
import math
import os
import shutil
import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

import cropheight_jax
from cropheight_jax.config import RunConfig
from cropheight_jax.engine import devices as _devices
from cropheight_jax.engine.aggregate import histogram, summarize
from cropheight_jax.engine import qa
from cropheight_jax.engine.runners import (RUNNERS, check_frame_shape, state_from_arrays,
                                           state_to_arrays)
from cropheight_jax.io import results
from cropheight_jax.errors import ConfigError, CropHeightError, OutputError, SeasonFormatError
from cropheight_jax.io.season import SeasonFile, Session

OUTPUT_FILES = ("plot_heights.csv", "plot_heights.parquet", "plot_histograms.csv", "frames.h5",
                "plot_heights.geojson")


class MissingDataWarning(UserWarning):
    """Frames or plots without a result (NaN), with counts."""


@dataclass
class SessionSummary:
    name: str
    modality: str
    frames: int
    plots: int
    missing_frames: int
    seconds: float
    compile_seconds: float
    steady_fps: float
    details: dict = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("nan")


@dataclass
class RunResult:
    out_dir: str
    rows: list
    histograms: list
    sessions: list
    run_json: dict


# ----------------------------------------------------------------------------- locking
class OutputLock:
    """An exclusive lock on an output directory (released by the OS on kill)."""

    def __init__(self, out_dir: str):
        self.path = os.path.join(out_dir, ".lock")
        self.fh = None

    def __enter__(self):
        try:
            self.fh = open(self.path, "a+")
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.fh.close()
            raise OutputError("another run is writing into this output directory "
                              "(lock held); wait for it or choose another --out",
                              file=os.path.dirname(self.path)) from None
        except OSError as e:
            raise OutputError(f"cannot lock the output directory: {e.strerror}",
                              file=os.path.dirname(self.path)) from None
        self.fh.seek(0)
        self.fh.truncate()
        self.fh.write(f"{os.getpid()}\n")
        self.fh.flush()
        return self

    def __exit__(self, *exc):
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_UN)
        finally:
            self.fh.close()


# ----------------------------------------------------------------------------- helpers
def input_fingerprint(path: str) -> dict:
    st = os.stat(path)
    return {"path": os.path.abspath(path), "size_bytes": st.st_size, "mtime_ns": st.st_mtime_ns,
            "mtime": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(st.st_mtime))}


def _save_npz_atomic(path: str, arrays: dict) -> None:
    with results.atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def _load_npz(path: str) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _session_key(i: int) -> str:
    return f"s{i:03d}"


def _makedirs(path: str) -> None:
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create directory: {e.strerror}", file=path) from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputError("output directory is not writable", file=path)


# ----------------------------------------------------------------------------- sessions
def _iter_parts(workdir: str) -> list[str]:
    return sorted(glob.glob(os.path.join(workdir, "part_*.npz")))


def run_session(session: Session, runner, workdir: str, *, batch_size: int, prefetch: int,
                checkpoint_every: int, resume: bool, progress: bool,
                on_checkpoint: Callable[[str, int], None] | None = None) -> SessionSummary:
    """Runs one session's pipeline over all its frames, checkpointing to ``workdir``.

    Args:
      session: the session to process.
      runner: its modality's runner (:mod:`cropheight_jax.engine.runners`).
      workdir: the session's work directory (created).
      batch_size: frames per jitted call.
      checkpoint_every: batches per checkpoint part.
      resume: continue from ``workdir/ckpt.npz`` if present.
      on_checkpoint: called with (session name, frames done) after each checkpoint.
    """
    from tqdm.auto import tqdm

    _makedirs(workdir)
    ckpt_path = os.path.join(workdir, "ckpt.npz")
    done_path = os.path.join(workdir, "done.json")
    if resume and os.path.exists(done_path):
        with open(done_path) as fh:
            d = json.load(fh)
        runner.prepare(_load_npz(ckpt_path) if os.path.exists(ckpt_path) else None)
        return SessionSummary(**d)
    position = 0
    template = runner.init_state()
    state = template
    if resume and os.path.exists(ckpt_path):
        saved = _load_npz(ckpt_path)
        position = int(saved["position"])
        runner.prepare(saved)
        state = state_from_arrays(template, saved)
        # parts beyond the checkpoint (written before a kill) are recomputed
        for p in _iter_parts(workdir):
            if int(os.path.basename(p)[5:14]) >= position:
                os.remove(p)
        prep = {k: v for k, v in saved.items() if k.startswith(("band__", "row__"))}
    else:
        for p in _iter_parts(workdir):
            os.remove(p)
        prep = runner.prepare(None)
    n = session.n_frames
    t0 = time.perf_counter()
    compile_s = 0.0
    steady_frames, steady_s = 0, 0.0
    pending: dict[str, list] = {}
    pending_start = position
    nb = 0
    sharding = getattr(runner, "sharding", None)
    desc = session.name if sharding is None else \
        f"{session.name} (sharded over {sharding.count} {sharding.platform} devices)"
    bar = tqdm(total=n, initial=position, unit="frame", desc=desc, leave=True,
               disable=None if progress else True, dynamic_ncols=True, file=sys.stderr)
    try:
        first = True
        for batch in session.iter_batches(batch_size, start=position, prefetch=prefetch):
            tb = time.perf_counter()
            state, arrays = runner.step(state, batch)
            dt = time.perf_counter() - tb
            if first:
                compile_s, first = dt, False
            else:
                steady_frames += batch.count
                steady_s += dt
            for k, v in arrays.items():
                pending.setdefault(k, []).append(v)
            position = batch.start + batch.count
            nb += 1
            bar.update(batch.count)
            if nb % checkpoint_every == 0 or position >= n:
                part = {k: np.concatenate(v) for k, v in pending.items()}
                _save_npz_atomic(os.path.join(workdir, f"part_{pending_start:09d}.npz"), part)
                ck = dict(state_to_arrays(state), **prep, position=np.int64(position))
                _save_npz_atomic(ckpt_path, ck)
                pending, pending_start = {}, position
                if on_checkpoint is not None:
                    on_checkpoint(session.name, position)
    finally:
        bar.close()
    if n == 0:
        _save_npz_atomic(ckpt_path, dict(state_to_arrays(state), **prep, position=np.int64(0)))
    seconds = time.perf_counter() - t0
    missing = 0
    for p in _iter_parts(workdir):
        missing += int(runner.missing(_load_npz(p)).sum())
    summ = SessionSummary(
        name=session.name, modality=session.modality, frames=n,
        plots=int(len(np.unique(session.plot_index[session.plot_index >= 0]))),
        missing_frames=missing, seconds=seconds, compile_seconds=compile_s,
        steady_fps=(steady_frames / steady_s) if steady_s > 0 else float("nan"))
    with results.atomic_path(done_path) as tmp:
        with open(tmp, "w") as fh:
            json.dump({k: v for k, v in summ.__dict__.items()}, fh)
    return summ


def _session_parts(workdir: str):
    for p in _iter_parts(workdir):
        yield _load_npz(p)


# ----------------------------------------------------------------------------- tables
def session_tables(season: SeasonFile, session: Session, runner, parts, *,
                   bin_m: float) -> tuple[list[dict], list[dict], dict]:
    """Plot-level rows and histogram rows of one finished session.

    Args:
      parts: iterable of per-frame result dicts in frame order (covering the session).
    """
    pidx = session.plot_index
    samples = runner.plot_samples(iter(parts), pidx)
    truth = runner.truth_means(pidx)
    truth_counts = runner.truth_counts() if hasattr(runner, "truth_counts") else {}
    plots = season.plots
    rows, hists = [], []
    empty = []
    for s in samples:
        pid = plots.plot_id[s.plot]
        row = {"session": session.name, "date": session.date, "modality": session.modality,
               "method": s.method, "plot_id": pid,
               "genotype": plots.genotype[s.plot] if plots.genotype is not None else None}
        row.update(summarize(s.samples))
        if s.mean_m is not None and row["n"] > 0:   # the method's own plot mean (run.json says how)
            row["mean_m"] = float(s.mean_m)
        row["plant_count"] = s.plant_count
        row["qa_flags"] = qa.join_flags(s.qa_flags)
        row["n_frames"] = int((pidx == s.plot).sum())
        row["truth_mean_m"] = truth.get(s.plot, math.nan)
        row["truth_plant_count"] = truth_counts.get(s.plot) if s.plant_count is not None else None
        for k, v in plots.extra.items():
            val = v[s.plot]
            row[extra_column_name(k)] = val.item() if hasattr(val, "item") else val
        if row["n"] == 0:
            empty.append(f"{pid}/{s.method}")
        rows.append(row)
        for lo, hi, c in histogram(s.samples, bin_m=bin_m):
            hists.append({"session": session.name, "plot_id": pid, "method": s.method,
                          "bin_lo_m": lo, "bin_hi_m": hi, "count": c})
    info = runner.describe()
    info["plots_without_result"] = empty
    info["qa"] = qa.count_flags(rows)
    return rows, hists, info


#: Columns of plot_heights that an extra ``/plots`` column may not overwrite.
RESERVED_COLUMNS = frozenset(results.PLOT_HEIGHT_COLUMNS) | {
    "n_frames", "truth_mean_m", "truth_plant_count"}


def extra_column_name(name: str) -> str:
    """The output column of the extra ``/plots/<name>`` column: its own name, or
    ``plots_<name>`` where that is a column the engine writes (``/plots/mean_m``
    must never pass for a measured mean)."""
    out = name
    while out in RESERVED_COLUMNS:
        out = f"plots_{out}"
    return out


def write_frames_h5(path: str, sessions: list[tuple[Session, object, str]],
                    compression: str) -> None:
    """Streams every session's per-frame results into ``frames.h5`` (atomically)."""
    from cropheight_jax.io.season_writer import compression_kwargs
    with results.atomic_path(path, suffix=".h5") as tmp:
        with results.h5_for_writing(tmp) as f:  # a full disk: a clean OSError
            f.attrs["format"] = "cropheight-frames"
            f.attrs["format_version"] = 1
            f.attrs["cropheight_jax_version"] = cropheight_jax.__version__
            for session, runner, workdir in sessions:
                g = f.require_group("sessions").create_group(session.name)
                n = session.n_frames
                g.attrs["modality"] = session.modality
                g.create_dataset("plot_index", data=session.plot_index)
                dsets = {}
                for k, (shape, dtype) in runner.frame_layout().items():
                    full = (n,) + tuple(shape)
                    kw = compression_kwargs(compression) if n > 0 else {}
                    chunks = (max(1, min(n, 1024 if not shape else 64)),) + tuple(shape) if n else None
                    dsets[k] = g.create_dataset(k, shape=full, dtype=dtype, chunks=chunks,
                                                fillvalue=np.nan if np.dtype(dtype).kind == "f"
                                                else 0, **kw)
                pos = 0
                for part in _session_parts(workdir):
                    m = next(iter(part.values())).shape[0]
                    for k, d in dsets.items():
                        d[pos:pos + m] = part[k]
                    pos += m


def process_season(path: str, out_dir: str | None = None, *, config: RunConfig | None = None,
                   sessions: Sequence[str] | None = None, resume: bool = False,
                   progress: bool = True, allow_external: bool = False,
                   log: Callable[[str], None] | None = None,
                   on_checkpoint: Callable[[str, int], None] | None = None,
                   executor: Callable | None = None) -> RunResult:
    """Processes a season file and writes the output tables (the main job).

    Args:
      path: the season file (validated first; problems raise SeasonFormatError).
      out_dir: output directory (default ``<stem>_results`` beside the input).
      config: effective configuration (defaults: the papers' values).
      sessions: names of the sessions to process (default all).
      resume: continue an interrupted run in ``out_dir``.
      progress: show a tqdm bar per session (tqdm hides it when not a TTY).
      allow_external: accept external links / storage / virtual sources.
      log: called with human-readable status lines (warnings go through ``warnings``).
      on_checkpoint: called with (session, frames done) after every checkpoint.
      executor: runs one session (same signature as :func:`run_session`); the
        default runs it here, :mod:`cropheight_jax.engine.distributed` fans it
        out over Dask workers. Its ``devices_info`` (a dict), if it has one, is
        added to ``run.json["devices"]`` (e.g. the workers' XLA pools).
    Returns:
      RunResult with the table rows and the run.json content.
    """
    from cropheight_jax.io.schema import preflight

    config = config or RunConfig()
    log = log or (lambda s: None)
    path = os.fspath(path)
    # validation, and every metadata read the run makes, in a child with a time
    # limit: a damaged file can hang or crash the HDF5 library itself
    problems = preflight(path, allow_external=allow_external, require_stored=True)
    if problems:
        p = problems[0]
        more = f" (and {len(problems) - 1} more problems; run validate_season.py to list them)" \
            if len(problems) > 1 else ""
        raise SeasonFormatError(p.message + more, file=path, h5path=p.h5path)
    if out_dir is None:
        stem = os.path.splitext(os.path.basename(path))[0]
        out_dir = os.path.join(os.path.dirname(os.path.abspath(path)), f"{stem}_results")
    out_dir = os.path.abspath(out_dir)
    _makedirs(out_dir)
    # validated by the preflight above
    with OutputLock(out_dir), SeasonFile(path, allow_external=allow_external,
                                         validate=False) as season:
        names = list(season.sessions)
        if sessions:
            unknown = [s for s in sessions if s not in season.sessions]
            if unknown:
                raise CropHeightError(f"no session named {unknown[0]!r}; sessions in the file: "
                                      f"{', '.join(names)}", file=path, h5path="/sessions")
            names = [s for s in names if s in set(sessions)]
        work = os.path.join(out_dir, ".work")
        fingerprint = input_fingerprint(path)
        manifest = {"input": fingerprint, "config_sha256": hashlib.sha256(
            config.to_toml().encode()).hexdigest(), "sessions": names,
            "version": cropheight_jax.__version__}
        manifest_path = os.path.join(work, "manifest.json")
        if resume and os.path.exists(manifest_path):
            with open(manifest_path) as fh:
                old = json.load(fh)
            if old != manifest:
                raise OutputError("the interrupted run in this directory used another input, "
                                  "config or session list; run without --resume to start over",
                                  file=out_dir)
        else:
            resume = False
            _remove_tree(work)
            _makedirs(work)
            results.write_json(manifest_path, manifest)
        all_rows, all_hists, summaries, done = [], [], [], []
        # a library call leaves the caller's JAX as it is unless a size is configured (the
        # CLI asks for one for its own process); either way run.json says what is set
        threads = _devices.limit_cpu_threads(
            _devices.run_cpu_threads(config.engine.xla_cpu_threads))
        devinfo = {**run_devices(config), "xla_cpu_threads": threads,
                   **getattr(executor, "devices_info", {})}
        if devinfo["sharded"]:
            log(f"batches sharded over {devinfo['count']} {devinfo['platform']} devices")
        runners = _make_runners(path, season, names, config)
        for name in names:
            session = season.sessions[name]
            runner = runners[name]
            wd = os.path.join(work, _session_key(names.index(name)))
            if session.n_frames == 0:
                warnings.warn(f"{path}: {session.frames_path}: session has no frames (N = 0); "
                              f"it gives no rows", MissingDataWarning, stacklevel=2)
                summaries.append(SessionSummary(name, session.modality, 0, 0, 0, 0.0, 0.0,
                                                math.nan, {"note": "no frames"}))
                done.append((session, runner, wd))
                continue
            batch = session_batch(config, session.modality, devinfo)
            if batch["batch_size"] != batch["batch_size_requested"]:
                log(f"{name}: {batch['batch_note']}")
            try:
                summ = (executor or run_session)(
                    session, runner, wd, batch_size=batch["batch_size"],
                    prefetch=config.engine.prefetch,
                    checkpoint_every=config.engine.checkpoint_every, resume=resume,
                    progress=progress, on_checkpoint=on_checkpoint)
            except MemoryError:
                b = batch["batch_size"]
                gib = b * int(np.prod(session.frame_shape)) * session.dtype.itemsize / 2**30
                raise CropHeightError(
                    f"not enough memory for batches of {b} frames of "
                    f"{' x '.join(map(str, session.frame_shape))} ({gib:.3g} GiB each); "
                    f"try a smaller --batch", file=path, h5path=session.frames_path) from None
            rows, hists, info = session_tables(season, session, runner, _session_parts(wd),
                                               bin_m=config.engine.hist_bin_m)
            summ.details = dict(info, **batch)
            all_rows += rows
            all_hists += hists
            summaries.append(summ)
            done.append((session, runner, wd))
            if summ.missing_frames:
                warnings.warn(f"{path}: /sessions/{name}: {summ.missing_frames} of {summ.frames} "
                              f"frames gave no height (NaN)", MissingDataWarning, stacklevel=2)
            if info["plots_without_result"]:
                warnings.warn(f"{path}: /sessions/{name}: {len(info['plots_without_result'])} "
                              f"plot/method rows have n = 0 (no height found)",
                              MissingDataWarning, stacklevel=2)
        run_json = {
            "cropheight_jax_version": cropheight_jax.__version__,
            "input": fingerprint,
            "config": config.to_dict(),
            "devices": devinfo,
            "sessions": {s.name: {"modality": s.modality, "frames": s.frames, "plots": s.plots,
                                  "missing_frames": s.missing_frames,
                                  "seconds": round(s.seconds, 4),
                                  "compile_seconds": round(s.compile_seconds, 4),
                                  "frames_per_s": s.fps, "steady_frames_per_s": s.steady_fps,
                                  **s.details} for s in summaries},
            "outputs": {},
        }
        _write_outputs(out_dir, all_rows, all_hists, done, config, run_json, log)
        _remove_tree(work)
        return RunResult(out_dir, all_rows, all_hists, summaries, run_json)


def run_devices(config: RunConfig) -> dict:
    """The devices a run shards its batches over (``run.json["devices"]``):
    ``{"platform", "count", "ids", "sharded"}``.

    Raises:
      ConfigError: ``engine.devices`` asks for more devices than JAX sees.
    """
    try:
        return _devices.describe_devices(config.engine.devices)
    except ValueError as e:
        raise ConfigError(f"[engine] {e}") from None


def session_batch(config: RunConfig, modality: str, devinfo: dict) -> dict:
    """Frames per jitted call of a ``modality`` session on the run's devices: the
    configured batch, rounded up to a multiple of the device count when sharded.

    Returns:
      ``{"batch_size", "batch_size_requested"}``, plus ``"batch_note"`` where
      the batch was rounded up.
    """
    req = config.engine.batch_for(modality)
    eff = _devices.round_batch(req, devinfo["count"]) if devinfo["sharded"] else req
    out = {"batch_size": eff, "batch_size_requested": req}
    if eff != req:
        out["batch_note"] = (f"batch rounded up from {req} to {eff} frames (a multiple of "
                             f"the {devinfo['count']} devices it is sharded over)")
    return out


def _make_runners(path: str, season: SeasonFile, names: list[str], config: RunConfig) -> dict:
    """One runner per session, after checking every session's frames against its
    pipeline's smallest frame (before any work, so a bad session fails fast)."""
    runners = {}
    for name in names:
        session = season.sessions[name]
        runner = RUNNERS[session.modality](session, config)
        if session.n_frames > 0:
            check_frame_shape(session, runner.pipe, runner.cfg)
        runners[name] = runner
    return runners


def _remove_tree(path: str) -> None:
    """Removes a work directory so that a kill half-way never leaves a partial
    one that ``--resume`` would trust: renamed away first (atomic), then deleted."""
    parent, base = os.path.split(path)
    for old in glob.glob(os.path.join(parent, f".{base.lstrip('.')}.trash*")):
        _delete(old)
    if not os.path.lexists(path):
        return
    trash = os.path.join(parent, f".{base.lstrip('.')}.trash{os.getpid()}")
    try:
        os.replace(path, trash)
    except OSError:
        trash = path
    _delete(trash)


def _delete(path: str) -> None:
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            os.remove(path)
        except OSError:
            pass


def _write_outputs(out_dir, rows, hists, done, config, run_json, log):
    """Stages every output, then renames them into place, run.json last."""
    staging = os.path.join(out_dir, ".staging")
    _remove_tree(staging)
    _makedirs(staging)
    cols = results.table_columns(rows, results.PLOT_HEIGHT_COLUMNS)
    results.write_csv(os.path.join(staging, "plot_heights.csv"), rows, cols)
    if not results.write_parquet(os.path.join(staging, "plot_heights.parquet"), rows, cols):
        log("pyarrow is not installed: plot_heights.parquet not written "
            "(pip install 'cropheight-jax[parquet]')")
    results.write_csv(os.path.join(staging, "plot_histograms.csv"), hists,
                      results.HISTOGRAM_COLUMNS)
    write_frames_h5(os.path.join(staging, "frames.h5"), done, config.engine.compression)
    if any(r.get("geometry_wkt") for r in rows):   # /plots has geometry (#19)
        from cropheight_jax.io.export import write_plot_geojson
        if not write_plot_geojson(os.path.join(staging, "plot_heights.geojson"), rows):
            log("shapely is not installed: plot_heights.geojson not written "
                "(pip install 'cropheight-jax[gis]')")
    for name in OUTPUT_FILES:
        p = os.path.join(staging, name)
        if os.path.exists(p):
            with open(p, "rb") as fh:
                run_json["outputs"][name] = hashlib.sha256(fh.read()).hexdigest()
    results.write_json(os.path.join(staging, "run.json"), run_json)
    # From here on only renames: the old run.json goes first so that a mixed set
    # never claims to be complete.
    try:
        os.remove(os.path.join(out_dir, "run.json"))
    except FileNotFoundError:
        pass
    for name in OUTPUT_FILES + ("run.json",):
        p = os.path.join(staging, name)
        if os.path.exists(p):
            os.replace(p, os.path.join(out_dir, name))
        elif name == "plot_heights.geojson":   # never leave an earlier run's map behind
            _delete(os.path.join(out_dir, name))
    shutil.rmtree(staging, ignore_errors=True)
