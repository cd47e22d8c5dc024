"""The season engine: streams every session through its pipeline in fixed-shape
batches, checkpoints as it goes, and writes the plot-level tables.

The output directory holds ``.lock`` (flock) while a run is active and the run's
work area ``.work`` (manifest, checkpoints, per-frame parts: :mod:`cropheight_jax.engine.workdir`).
Each session's method (:mod:`cropheight_jax.engine.method`) is driven by one batch loop.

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

import hashlib
import math
import os
import shutil
import sys
import threading
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence

import numpy as np

import cropheight_jax
from cropheight_jax import cpu_pool
from cropheight_jax.config import RunConfig
from cropheight_jax.engine import devices as _devices
from cropheight_jax.engine.aggregate import histogram, summarize
from cropheight_jax.engine import qa
from cropheight_jax.engine.method import Method, StepTimes, concat_arrays, iter_steps
from cropheight_jax.engine.runners import check_frame_shape, make_method
from cropheight_jax.engine.workdir import (RunWork, SessionWork, delete, makedirs,
                                           remove_tree, state_from_arrays)
from cropheight_jax.errors import ConfigError, CropHeightError, SeasonFormatError
from cropheight_jax.io import results
from cropheight_jax.io.atomic import atomic_path, output_lock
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


# ----------------------------------------------------------------------------- helpers
def input_fingerprint(path: str) -> dict:
    st = os.stat(path)
    return {"path": os.path.abspath(path), "size_bytes": st.st_size, "mtime_ns": st.st_mtime_ns,
            "mtime": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(st.st_mtime))}


# ----------------------------------------------------------------------------- sessions
class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(progress: bool, **kw):
    """A tqdm bar (hidden by tqdm when not a TTY), or a bar that shows nothing without
    importing tqdm when ``progress`` is off."""
    if not progress:
        return _NoBar()
    from tqdm.auto import tqdm
    return tqdm(disable=None, **kw)


def run_session(session: Session, method: Method, work: SessionWork | str, *, batch_size: int,
                prefetch: int, checkpoint_every: int, resume: bool, progress: bool,
                on_checkpoint: Callable[[str, int], None] | None = None) -> SessionSummary:
    """Runs one session's method over all its frames, checkpointing to ``work``.

    Args:
      session: the session to process.
      method: its modality's method (:func:`cropheight_jax.engine.runners.make_method`).
      work: the session's work directory (created; a path or :class:`SessionWork`).
      batch_size: frames per jitted call.
      prefetch: batches the reader reads ahead.
      checkpoint_every: batches per checkpoint part.
      resume: continue from the work directory's checkpoint if there is one.
      progress: show a tqdm bar.
      on_checkpoint: called with (session name, frames done) after each checkpoint.
    Returns:
      The session's :class:`SessionSummary` (also recorded in the work directory).
    """
    work = SessionWork(work) if isinstance(work, str) else work
    work.create()
    saved = work.load_checkpoint() if resume else None
    if resume and (done := work.done()) is not None:
        method.prepare(saved)
        return SessionSummary(**done)
    params = method.prepare(saved)
    state = method.init_state()
    position = 0
    if saved is not None:
        position = int(saved["position"])
        state = state_from_arrays(state, saved)
    work.drop_parts(position)       # parts beyond the checkpoint (written before a kill)
    n = session.n_frames
    t0 = time.perf_counter()
    times = StepTimes()
    pending, pending_start, nb = [], position, 0
    desc = session.name if method.sharding is None else \
        f"{session.name} (sharded over {method.sharding.count} {method.sharding.platform} devices)"
    bar = progress_bar(progress, total=n, initial=position, unit="frame", desc=desc,
                       leave=True, dynamic_ncols=True, file=sys.stderr)
    try:
        for step in iter_steps(session, method, state, batch_size=batch_size, start=position,
                               prefetch=prefetch):
            times.add(step)
            pending.append(step.arrays)
            position = step.batch.start + step.batch.count
            nb += 1
            bar.update(step.batch.count)
            if nb % checkpoint_every == 0 or position >= n:
                work.save_part(pending_start, concat_arrays(pending))
                work.save_checkpoint(step.state, params, position)
                pending, pending_start = [], position
                if on_checkpoint is not None:
                    on_checkpoint(session.name, position)
    finally:
        bar.close()
    if n == 0:
        work.save_checkpoint(state, params, 0)
    seconds = time.perf_counter() - t0
    missing = sum(int(method.missing(part).sum()) for part in work.iter_parts())
    summ = SessionSummary(
        name=session.name, modality=session.modality, frames=n,
        plots=int(len(np.unique(session.plot_index[session.plot_index >= 0]))),
        missing_frames=missing, seconds=seconds,
        compile_seconds=times.compile_s, steady_fps=times.steady_fps)
    work.mark_done(dict(summ.__dict__))
    return summ


# ----------------------------------------------------------------------------- tables
def session_tables(season: SeasonFile, session: Session, method: Method, parts, *,
                   bin_m: float) -> tuple[list[dict], list[dict], dict]:
    """Plot-level rows and histogram rows of one finished session.

    Args:
      season: the open season file (its ``/plots`` table).
      session: the session.
      method: its (prepared) method.
      parts: iterable of per-frame result dicts in frame order (covering the session).
      bin_m: histogram bin width (m).
    Returns:
      (plot rows, histogram rows, the session's ``run.json`` details).
    """
    pidx = session.plot_index
    res = method.plot_results(iter(parts), pidx)
    truth = method.truth(pidx)
    plots = season.plots
    rows, hists = [], []
    empty = []
    for s in res.samples:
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
        row["truth_mean_m"] = truth.means.get(s.plot, math.nan)
        row["truth_plant_count"] = truth.counts.get(s.plot) if s.plant_count is not None else None
        for k, v in plots.extra.items():
            val = v[s.plot]
            row[extra_column_name(k)] = val.item() if isinstance(val, np.generic) else val
        if row["n"] == 0:
            empty.append(f"{pid}/{s.method}")
        rows.append(row)
        for lo, hi, c in histogram(s.samples, bin_m=bin_m):
            hists.append({"session": session.name, "plot_id": pid, "method": s.method,
                          "bin_lo_m": lo, "bin_hi_m": hi, "count": c})
    info = {**method.describe(), **res.info}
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


def write_frames_h5(path: str, sessions: Sequence[tuple[Session, Method, SessionWork]],
                    compression: str) -> None:
    """Streams every session's per-frame results into ``frames.h5`` (atomically)."""
    from cropheight_jax.io.season_writer import compression_kwargs
    with atomic_path(path, suffix=".h5") as tmp:
        with results.h5_for_writing(tmp) as f:  # a full disk: a clean OSError
            f.attrs["format"] = "cropheight-frames"
            f.attrs["format_version"] = 1
            f.attrs["cropheight_jax_version"] = cropheight_jax.__version__
            for session, method, work in sessions:
                g = f.require_group("sessions").create_group(session.name)
                n = session.n_frames
                g.attrs["modality"] = session.modality
                g.create_dataset("plot_index", data=session.plot_index)
                dsets = {}
                for k, (shape, dtype) in method.frame_layout().items():
                    full = (n,) + tuple(shape)
                    kw = compression_kwargs(compression) if n > 0 else {}
                    chunks = (max(1, min(n, 1024 if not shape else 64)),) + tuple(shape) if n else None
                    dsets[k] = g.create_dataset(k, shape=full, dtype=dtype, chunks=chunks,
                                                fillvalue=np.nan if np.dtype(dtype).kind == "f"
                                                else 0, **kw)
                pos = 0
                for part in work.iter_parts():
                    m = next(iter(part.values())).shape[0]
                    for k, d in dsets.items():
                        d[pos:pos + m] = part[k]
                    pos += m


# ----------------------------------------------------------------------------- the run
def process_season(path: str, out_dir: str | None = None, *, config: RunConfig | None = None,
                   sessions: Sequence[str] | None = None, resume: bool = False,
                   progress: bool = True, allow_external: bool = False,
                   log: Callable[[str], None] | None = None,
                   on_checkpoint: Callable[[str, int], None] | None = None,
                   executor: Executor | None = None) -> RunResult:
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
      executor: runs one session (:class:`Executor`); the default,
        :class:`LocalExecutor`, runs it here, and
        :class:`cropheight_jax.engine.distributed.DaskExecutor` fans it out over Dask workers.
    Returns:
      RunResult with the table rows and the run.json content.
    """
    config = config or RunConfig()
    log = log or (lambda s: None)
    executor = executor or LocalExecutor()
    path = os.fspath(path)
    # JAX starts while a child checks the file (a file problem is reported first)
    devinfo = preflight_season(path, allow_external=allow_external,
                               meanwhile=lambda: run_devices_info(config, executor, log))
    out_dir = output_dir(path, out_dir)
    with output_lock(out_dir), SeasonFile(path, allow_external=allow_external,
                                         validate=False) as season:   # validated by preflight
        names = select_sessions(season, sessions)
        work = RunWork(out_dir)
        resume = work.open(run_manifest(path, config, names), resume=resume)
        methods = make_methods(season, names, config)
        done, summaries, rows, hists = [], [], [], []
        for i, name in enumerate(names):
            session, method, swork = season.sessions[name], methods[name], work.session(i)
            summ, r, h = run_one_session(season, session, method, swork, config=config,
                                         devinfo=devinfo, executor=executor, resume=resume,
                                         progress=progress, log=log, on_checkpoint=on_checkpoint)
            summaries.append(summ)
            done.append((session, method, swork))
            rows += r
            hists += h
        run_json = make_run_json(path, config, devinfo, summaries)
        write_outputs(out_dir, rows, hists, done, config, run_json, log)
        work.remove()
        return RunResult(out_dir, rows, hists, summaries, run_json)


class Executor(Protocol):
    """Runs one session's frames (the signature of :func:`run_session`).

    Attributes:
      devices_info: what the executor adds to ``run.json["devices"]`` (e.g. the
        Dask workers' XLA pools); may be empty.
    """
    devices_info: dict

    def __call__(self, session: Session, method: Method, work: SessionWork, *, batch_size: int,
                 prefetch: int, checkpoint_every: int, resume: bool, progress: bool,
                 on_checkpoint: Callable[[str, int], None] | None = None) -> SessionSummary:
        ...


class LocalExecutor:
    """Runs each session in this process (:func:`run_session`)."""

    devices_info: dict = {}

    def __call__(self, session, method, work, **kw) -> SessionSummary:
        return run_session(session, method, work, **kw)


def preflight_season(path: str, *, allow_external: bool,
                     meanwhile: Callable[[], object] = lambda: None):
    """Validates the file, and makes every metadata read the run makes, in a child
    with a time limit (a damaged file can hang or crash the HDF5 library itself).

    Args:
      path: the season file.
      allow_external: accept external links / storage / virtual sources.
      meanwhile: work done in a thread while the child checks the file (the run starts
        JAX); not waited for when the file has a problem.
    Returns:
      What ``meanwhile()`` returned.
    Raises:
      SeasonFormatError: the first problem found (and how many more there are), before
        any error of ``meanwhile``; then whatever ``meanwhile`` raised.
    """
    from cropheight_jax.io.schema import Preflight
    check = Preflight(path, allow_external=allow_external, require_stored=True)
    done: dict = {}

    def work():
        try:
            done["result"] = meanwhile()
        except BaseException as e:  # noqa: BLE001 - raised below, after the file's problems
            done["error"] = e

    # in a thread: a bad file is reported as soon as the child is done, JAX or not
    worker = threading.Thread(target=work, name="cropheight-preflight-meanwhile", daemon=True)
    worker.start()
    try:
        problems = check.problems()     # waits for the child (killed past its time limit)
    except BaseException:
        check.cancel()
        raise
    if problems:
        p = problems[0]
        more = f" (and {len(problems) - 1} more problems; run validate_season.py to list them)" \
            if len(problems) > 1 else ""
        raise SeasonFormatError(p.message + more, file=path, h5path=p.h5path)
    worker.join()
    if "error" in done:
        raise done["error"]
    return done["result"]


def output_dir(path: str, out_dir: str | None) -> str:
    """The run's output directory (created): ``out_dir``, or ``<stem>_results`` beside ``path``."""
    if out_dir is None:
        stem = os.path.splitext(os.path.basename(path))[0]
        out_dir = os.path.join(os.path.dirname(os.path.abspath(path)), f"{stem}_results")
    out_dir = os.path.abspath(out_dir)
    makedirs(out_dir)
    return out_dir


def select_sessions(season: SeasonFile, sessions: Sequence[str] | None) -> list[str]:
    """The names of the sessions to run, in file order (all when ``sessions`` is empty).

    Raises:
      CropHeightError: a name that is not a session of the file.
    """
    names = list(season.sessions)
    if not sessions:
        return names
    unknown = [s for s in sessions if s not in season.sessions]
    if unknown:
        raise CropHeightError(f"no session named {unknown[0]!r}; sessions in the file: "
                              f"{', '.join(names)}", file=season.path, h5path="/sessions")
    return [s for s in names if s in set(sessions)]


def run_manifest(path: str, config: RunConfig, names: Sequence[str]) -> dict:
    """What a resumed run must share with the interrupted one: input, config, sessions."""
    return {"input": input_fingerprint(path),
            "config_sha256": hashlib.sha256(
                config.to_toml(comments=False).encode()).hexdigest(),   # docs do not count
            "sessions": list(names), "version": cropheight_jax.__version__}


def run_devices_info(config: RunConfig, executor: Executor, log: Callable[[str], None]) -> dict:
    """``run.json["devices"]``: the devices, the XLA CPU pool applied and the executor's own.

    A library call leaves the caller's JAX as it is unless a size is configured (the
    CLI asks for one for its own process); either way run.json says what is set.
    """
    threads = cpu_pool.limit_cpu_threads(cpu_pool.run_cpu_threads(config.engine.xla_cpu_threads))
    devinfo = {**run_devices(config), "xla_cpu_threads": threads, **executor.devices_info}
    if devinfo["sharded"]:
        log(f"batches sharded over {devinfo['count']} {devinfo['platform']} devices")
    return devinfo


def run_one_session(season: SeasonFile, session: Session, method: Method, work: SessionWork, *,
                    config: RunConfig, devinfo: dict, executor: Executor, resume: bool,
                    progress: bool, log: Callable[[str], None],
                    on_checkpoint: Callable[[str, int], None] | None
                    ) -> tuple[SessionSummary, list[dict], list[dict]]:
    """Runs one session through ``executor`` and makes its tables; missing data
    becomes a :class:`MissingDataWarning` with counts.

    Returns:
      (its summary, its plot rows, its histogram rows).
    """
    path, name = season.path, session.name
    if session.n_frames == 0:
        warnings.warn(f"{path}: {session.frames_path}: session has no frames (N = 0); "
                      f"it gives no rows", MissingDataWarning, stacklevel=3)
        return (SessionSummary(name, session.modality, 0, 0, 0, 0.0, 0.0, math.nan,
                               {"note": "no frames"}), [], [])
    batch = session_batch(config, session.modality, devinfo)
    if batch["batch_size"] != batch["batch_size_requested"]:
        log(f"{name}: {batch['batch_note']}")
    try:
        summ = executor(session, method, work, batch_size=batch["batch_size"],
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
    rows, hists, info = session_tables(season, session, method, work.iter_parts(),
                                       bin_m=config.engine.hist_bin_m)
    summ.details = dict(info, **batch)
    if summ.missing_frames:
        warnings.warn(f"{path}: /sessions/{name}: {summ.missing_frames} of {summ.frames} "
                      f"frames gave no height (NaN)", MissingDataWarning, stacklevel=3)
    if info["plots_without_result"]:
        warnings.warn(f"{path}: /sessions/{name}: {len(info['plots_without_result'])} "
                      f"plot/method rows have n = 0 (no height found)",
                      MissingDataWarning, stacklevel=3)
    return summ, rows, hists


def make_run_json(path: str, config: RunConfig, devinfo: dict,
                  summaries: Sequence[SessionSummary]) -> dict:
    """The run's record (``run.json``; its ``outputs`` are filled in as they are written)."""
    return {
        "cropheight_jax_version": cropheight_jax.__version__,
        "input": input_fingerprint(path),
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


def make_methods(season: SeasonFile, names: Sequence[str], config: RunConfig) -> dict[str, Method]:
    """One method per session, after checking every session's frames against its
    pipeline's smallest frame (before any work, so a bad session fails fast)."""
    methods = {}
    for name in names:
        session = season.sessions[name]
        method = make_method(session, config)
        if session.n_frames > 0:
            check_frame_shape(method)
        methods[name] = method
    return methods


def write_outputs(out_dir: str, rows: list[dict], hists: list[dict],
                  done: Sequence[tuple[Session, Method, SessionWork]], config: RunConfig,
                  run_json: dict, log: Callable[[str], None]) -> None:
    """Stages every output, then renames them into place, run.json last."""
    staging = os.path.join(out_dir, ".staging")
    remove_tree(staging)
    makedirs(staging)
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
            delete(os.path.join(out_dir, name))
    shutil.rmtree(staging, ignore_errors=True)
