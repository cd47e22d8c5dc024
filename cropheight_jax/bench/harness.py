"""``python scripts/bench.py``: the engine measured side by side, in one run, on one field.

For each modality of the field (side_rgb, depth) it measures

* the **read floor**: frames/s to read and decode the frames alone, through
  the engine's reader (``Session.iter_batches`` with the engine's batch size
  and prefetch), through plain h5py (``dataset[i]`` per frame) and the stored
  chunk bytes alone (``read_direct_chunk``: I/O without decoding);
* the **engine** end to end (:func:`~cropheight_jax.engine.run.process_season`
  into a temporary directory, in this process, the persistent compile cache
  off): a cold run (its first batch holds the real XLA compile) and a warm run
  (compiled functions in memory, as with the persistent cache); per session
  the compile time (first batch), the steady compute rate of run.json (time
  inside the jitted steps) and the **loop rate** (frames / wall time of the
  session's batch loop: reading, waiting, compute and checkpoints), which is
  the engine's frames/s;
* the **reference** (:mod:`cropheight_jax.bench.reference`): per-frame
  OpenCV / NumPy code in a Python loop, reading each frame with h5py as a user
  would; its frames/s with and without the reads, and its heights against the
  engine's (it is also a correctness oracle);
* **per-stage** timings of the jitted kernels (:mod:`cropheight_jax.bench.stages`).

The default field is synthetic: ``--frames`` (100) side frames of 1080 x 1920
and twice as many depth frames of 480 x 640, lzf-compressed one frame per chunk
like every file the project writes (``--compression`` to compare filters).
The warm engine, the read floor and the reference are measured ``--repeats``
times, interleaved (one of each per repeat, so that the runs compared come
from the same stretches of machine load), and the fastest run of each is kept; the JSON also records CPU ms per frame
(all threads) and a 2-thread speed-up probe: on a shared machine the wall
times of a run with a probe near 1 are not comparable to an idle machine's.

``--scale`` runs the engine on N and 10 N frames of one modality (flat
frames/s expected); ``--memory`` runs scripts/bench_memory.py.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import platform
import shutil
import sys
import tempfile
import time

import numpy as np

#: Plots of the default benchmark field (frames = plots x frames per plot + headland/alleys).
BENCH_PLOTS = 4
#: Default side frames (1080 x 1920); the depth session gets the same frames per plot.
DEFAULT_FRAMES = 100
SIDE_SHAPE = (1080, 1920)
DEPTH_SHAPE = (480, 640)
#: Targets of the issue, on the 2-core CPU: engine / reference and engine / read floor.
TARGET_VS_REFERENCE = 1.5
TARGET_VS_READ_FLOOR = 0.5


# ----------------------------------------------------------------------------- machine
def machine_info() -> dict:
    import jax
    info = {"platform": platform.platform(), "python": platform.python_version(),
            "cpu_count": os.cpu_count(), "jax": jax.__version__,
            "jax_backend": jax.default_backend(),
            "device": str(jax.devices()[0]), "device_kind": jax.devices()[0].device_kind,
            "device_platform": jax.devices()[0].platform}
    try:
        with open("/proc/cpuinfo") as fh:
            names = [ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")]
        info["cpu_model"] = names[0] if names else platform.processor()
    except OSError:
        info["cpu_model"] = platform.processor()
    try:
        info["load_average_1m"] = round(os.getloadavg()[0], 2)
    except OSError:
        pass
    try:
        info["sched_affinity_cpus"] = len(os.sched_getaffinity(0))
    except AttributeError:
        pass
    for mod in ("cv2", "h5py", "numpy", "scipy"):
        try:
            info[mod] = __import__(mod).__version__
        except ImportError:
            info[mod] = None
    info["ld_preload"] = os.environ.get("LD_PRELOAD", "")
    from cropheight_jax.cpu_pool import limit_cpu_threads
    info["xla_cpu_threads"] = limit_cpu_threads(None)["threads"]   # what this process set
    info["effective_cores_2_threads"] = round(parallel_probe(), 2)
    return info


def parallel_probe(seconds: float = 0.4) -> float:
    """Speed-up of two threads over one on GIL-free work (hashing): ~2 on an idle
    2-core machine, ~1 when other processes hold the cores. Timings of a run
    with a low value are not comparable to those of an idle machine."""
    import hashlib
    from concurrent.futures import ThreadPoolExecutor
    buf = os.urandom(4 << 20)
    work = lambda _: hashlib.sha256(buf).digest()
    t = time.perf_counter()
    k = 0
    while time.perf_counter() - t < seconds / 2:
        work(0)
        k += 1
    one = (time.perf_counter() - t) / k
    with ThreadPoolExecutor(2) as ex:
        t = time.perf_counter()
        list(ex.map(work, range(2 * k)))
        two = (time.perf_counter() - t) / (2 * k)
    return one / two


# ----------------------------------------------------------------------------- field
def make_bench_field(path: str, frames: int = DEFAULT_FRAMES, *, modality: str = "both",
                     side_shape=SIDE_SHAPE, seed: int = 0, compression: str = "lzf",
                     depth_frames: int | None = None) -> str:
    """A synthetic field with one side session (wheat, about ``frames`` frames) and one
    depth session (set-up A, about ``depth_frames`` frames, default ``2 * frames``: a
    depth frame costs a tenth of a 1080p side frame, so its session gets more)."""
    import h5py

    from cropheight_jax.synth.field import make_synthetic_field
    fpp = lambda n: max(1, (n - 4) // BENCH_PLOTS)
    kw = dict(n_plots=BENCH_PLOTS, seed=seed, side_scenes=("wheat",), depth_setups=("A",),
              side_shape=tuple(side_shape), depth_shape=DEPTH_SHAPE, compression=compression)
    if modality != "both":
        n = frames if modality == "side_rgb" or depth_frames is None else depth_frames
        return make_synthetic_field(path, modality=modality, frames_per_plot=fpp(n), **kw)
    make_synthetic_field(path, modality="side_rgb", frames_per_plot=fpp(frames), **kw)
    tmp = path + ".depth.tmp"
    try:
        make_synthetic_field(tmp, modality="depth", frames_per_plot=fpp(depth_frames or 2 * frames),
                             **kw)
        with h5py.File(tmp, "r") as fi, h5py.File(path, "a") as fo:
            for name in fi["sessions"]:     # chunks are copied as stored (no re-encoding)
                fi.copy(fi["sessions"][name], fo["sessions"], name)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def _first_sessions(path: str) -> dict[str, str]:
    """The first session of each modality in the file: {modality: name}."""
    from cropheight_jax.io.season import SeasonFile
    out = {}
    with SeasonFile(path) as s:
        for name, sess in s.sessions.items():
            if sess.n_frames > 0:
                out.setdefault(sess.modality, name)
    return out


def truncate_field(src: str, dst: str, frames: int) -> str:
    """Copies the first ``frames`` frames of the first session of each modality of ``src``
    into a new season file (same chunking and filters; plots, attributes and truth kept)."""
    import h5py
    sessions = _first_sessions(src)
    with h5py.File(src, "r") as fi, h5py.File(dst, "w") as fo:
        for k, v in fi.attrs.items():
            fo.attrs[k] = v
        fi.copy(fi["plots"], fo, "plots")
        for mod, name in sessions.items():
            gi = fi["sessions"][name]
            go = fo.require_group("sessions").create_group(name)
            for k, v in gi.attrs.items():
                go.attrs[k] = v
            n = min(frames, gi["plot_index"].shape[0])
            for key, item in gi.items():
                if isinstance(item, h5py.Group):
                    fi.copy(item, go, key)
                    if key == "truth":   # per-frame truth arrays of side sessions
                        for tk in list(go[key]):
                            t = gi[key][tk]
                            if mod == "side_rgb" and t.shape[:1] == gi["plot_index"].shape:
                                del go[key][tk]
                                go[key].create_dataset(tk, data=t[:n])
                    continue
                if item.ndim >= 1 and item.shape[0] == gi["plot_index"].shape[0]:
                    kw = {}
                    if item.chunks is not None:
                        kw = dict(chunks=(min(item.chunks[0], n),) + item.chunks[1:],
                                  compression=item.compression,
                                  compression_opts=item.compression_opts, shuffle=item.shuffle)
                    d = go.create_dataset(key, shape=(n,) + item.shape[1:], dtype=item.dtype, **kw)
                    for a in range(0, n, 16):
                        d[a:min(a + 16, n)] = item[a:min(a + 16, n)]
                    for k, v in item.attrs.items():
                        d.attrs[k] = v
                else:
                    fi.copy(item, go, key)
    return dst


# ----------------------------------------------------------------------------- read floor
def read_floor(path: str, session: str, *, batch_size: int, prefetch: int) -> dict:
    """Frames/s of reading + decoding a session's frames (nothing computed)."""
    from cropheight_jax.io.season import SeasonFile
    out = {}
    with SeasonFile(path) as s:
        sess = s.sessions[session]
        n = sess.n_frames
        ds = sess.dataset
        out["frames"] = n
        out["frame_mb"] = int(np.prod(sess.frame_shape)) * sess.dtype.itemsize / 2**20
        out["chunks"] = list(ds.chunks) if ds.chunks else None
        out["compression"] = ds.compression
        out["shuffle"] = bool(ds.shuffle)
        stored = ds.id.get_storage_size()
        out["compression_ratio"] = (n * int(np.prod(sess.frame_shape)) * sess.dtype.itemsize
                                    / stored) if stored else None
        for _ in sess.iter_batches(batch_size, stop=min(n, batch_size), prefetch=0):
            pass   # warm the page cache for the first batch like the others
        for key, pf in (("iter_batches_fps", prefetch), ("iter_batches_sync_fps", 0)):
            c = time.process_time()
            t = time.perf_counter()
            m = 0
            for b in sess.iter_batches(batch_size, prefetch=pf):
                m += b.count
            out[key] = m / (time.perf_counter() - t)
            if pf == 0:
                out["cpu_ms_per_frame"] = 1e3 * (time.process_time() - c) / m
        t = time.perf_counter()
        for i in range(n):
            ds[i]
        out["h5py_fps"] = n / (time.perf_counter() - t)
        if ds.chunks is not None and ds.chunks[0] == 1:
            t = time.perf_counter()
            zeros = (0,) * (ds.ndim - 1)
            for i in range(n):
                ds.id.read_direct_chunk((i,) + zeros)
            out["stored_bytes_fps"] = n / (time.perf_counter() - t)
    return out


# ----------------------------------------------------------------------------- engine
def _disable_persistent_cache():
    import jax
    for key, val in (("jax_enable_compilation_cache", False),):
        with contextlib.suppress(AttributeError, ValueError, TypeError):
            jax.config.update(key, val)


def engine_run(path: str, *, config=None, sessions=None, profile_dir: str | None = None) -> dict:
    """One process_season run into a temporary directory; timings per session."""
    from cropheight_jax.engine.run import process_season
    out_dir = tempfile.mkdtemp(prefix="cropheight-bench-")
    try:
        ctx = contextlib.nullcontext()
        if profile_dir:
            import jax
            ctx = jax.profiler.trace(profile_dir)
        t = time.perf_counter()
        with ctx:
            res = process_season(path, out_dir, config=config, sessions=sessions, progress=False)
        total = time.perf_counter() - t
        per = {}
        for name, s in res.run_json["sessions"].items():
            loop_fps = s["frames"] / s["seconds"] if s["seconds"] else math.nan
            per[name] = {"modality": s["modality"], "frames": s["frames"],
                         "seconds": s["seconds"], "compile_seconds": s["compile_seconds"],
                         "steady_compute_fps": s["steady_frames_per_s"], "loop_fps": loop_fps,
                         "hue_band": s.get("hue_band")}
        frames = _read_frames_h5(os.path.join(out_dir, "frames.h5"))
        return {"total_seconds": total, "sessions": per, "rows": res.rows, "frames": frames}
    finally:
        shutil.rmtree(out_dir, ignore_errors=True)


def engine_loop(path: str, session: str, *, config) -> dict:
    """The engine's inner loop alone (reader + jitted steps, :func:`iter_steps` as the
    season run drives it, without checkpoints): wall frames/s and CPU ms per frame (all
    threads). Run after :func:`engine_run` so that nothing compiles here."""
    from cropheight_jax.engine.method import iter_steps
    from cropheight_jax.engine.runners import make_method
    from cropheight_jax.io.season import SeasonFile
    with SeasonFile(path) as s:
        sess = s.sessions[session]
        method = make_method(sess, config)
        t = time.perf_counter()
        method.prepare(None)     # session parameters (the side hue band scan); compiled before
        prepare_s = time.perf_counter() - t
        state = method.init_state()
        c = time.process_time()
        t = time.perf_counter()
        for _ in iter_steps(sess, method, state, batch_size=config.engine.batch_for(sess.modality),
                            prefetch=config.engine.prefetch):
            pass
        wall, cpu = time.perf_counter() - t, time.process_time() - c
    return {"fps": sess.n_frames / wall, "cpu_ms_per_frame": 1e3 * cpu / sess.n_frames,
            "prepare_seconds": prepare_s}


def _read_frames_h5(path: str) -> dict:
    import h5py
    out = {}
    with h5py.File(path, "r") as f:
        for name, g in f["sessions"].items():
            out[name] = {k: g[k][()] for k in g if k in ("top_row_px", "height_m", "contour_m",
                                                        "shift_m", "peak_height_m")}
    return out


# ----------------------------------------------------------------------------- reference
def reference_side(path: str, session: str, band: tuple, *, cfg, limit: int | None = None) -> dict:
    """The reference loop over a side session: h5py read + OpenCV per frame."""
    import h5py

    from cropheight_jax.bench.reference import SideReference, side_heights_m
    with h5py.File(path, "r") as f:
        g = f["sessions"][session]
        ds = g["rgb"]
        n = ds.shape[0] if limit is None else min(limit, ds.shape[0])
        ref = SideReference(band, ds.shape[1:], cfg=cfg)
        plots = np.asarray(g["plot_index"])
        tops = np.full(n, np.nan, np.float32)
        t_read = t_comp = 0.0
        c0 = time.process_time()
        for i in range(n):
            t0 = time.perf_counter()
            frame = ds[i]
            t1 = time.perf_counter()
            tops[i] = ref.process(frame, int(plots[i]))
            t_read += t1 - t0
            t_comp += time.perf_counter() - t1
        cpu = time.process_time() - c0
        h = side_heights_m(tops, mm_per_px=float(g.attrs["mm_per_px"]),
                           ground_row_px=float(g.attrs["ground_row_px"]))
    return {"frames": n, "fps": n / (t_read + t_comp), "compute_fps": n / t_comp,
            "cpu_ms_per_frame": 1e3 * cpu / n,
            "read_fps": n / t_read, "top_row_px": tops, "height_m": h}


def reference_depth(path: str, session: str, *, cfg, limit: int | None = None) -> dict:
    """The reference loop over a depth session: h5py read + NumPy/SciPy per frame, then per plot.

    With ``front_row="session"`` the session's row is estimated first as the engine
    does (:func:`cropheight_jax.pipelines.depth_row.session_row`, a set-up step like
    the side reference's hue band, timed with the loop); each frame's band is then
    found by the reference's own NumPy code."""
    import h5py

    from cropheight_jax.pipelines import depth_row
    from cropheight_jax.pipelines.depth import DepthCalib

    from cropheight_jax.bench.reference import (DepthReference, depth_noise_1m,
                                                depth_plot_samples)
    from cropheight_jax.io.season import CALIBRATION_ATTRS
    with h5py.File(path, "r") as f:
        g = f["sessions"][session]
        ds = g["depth"]
        n = ds.shape[0] if limit is None else min(limit, ds.shape[0])
        calib = {k: float(g.attrs[k]) for k in CALIBRATION_ATTRS["depth"]}
        if "edge_fattening_px" in g.attrs:      # the session's sensor, as the engine reads it
            cfg = dataclasses.replace(cfg, edge_fattening_px=int(g.attrs["edge_fattening_px"]))
        pidx = g["plot_index"][:n].astype(np.int32)
        noise = math.nan
        if cfg.depth_noise != "config":
            est = [depth_noise_1m(ds[int(i)], calib["depth_scale_m"], lag=cfg.depth_noise_lag_px)
                   for i in depth_row.noise_sample_frames(n)]
            est = [e for e in est if math.isfinite(e) and e > 0]
            noise = float(np.median(est)) if est else math.nan
        ref = DepthReference(calib, ds.shape[1:], cfg=cfg, noise_1m=noise)
        frames = []
        t_read = t_comp = 0.0
        c0 = time.process_time()
        t0 = time.perf_counter()
        prior = float(g.attrs["row_distance_m"]) if "row_distance_m" in g.attrs else None
        row = depth_row.session_row(lambda idx: ds[np.asarray(idx)], n,
                                    DepthCalib.from_attrs(calib), cfg=cfg, prior_m=prior,
                                    noise_1m=noise) \
            if cfg.front_row == "session" else None
        zp = row.at(np.arange(n)) if row is not None else np.full(n, np.nan)
        sp = row.spacing_m if row is not None else None
        t_comp += time.perf_counter() - t0
        for i in range(n):
            t0 = time.perf_counter()
            d = ds[i]
            t1 = time.perf_counter()
            frames.append(ref.process(d, int(pidx[i]), float(zp[i]), sp))
            t_read += t1 - t0
            t_comp += time.perf_counter() - t1
        t0 = time.perf_counter()
        samples = depth_plot_samples(frames, pidx, cfg=cfg)
        t_plots = time.perf_counter() - t0
        cpu = time.process_time() - c0
    total = t_read + t_comp + t_plots
    return {"frames": n, "fps": n / total, "compute_fps": n / (t_comp + t_plots),
            "cpu_ms_per_frame": 1e3 * cpu / n,
            "read_fps": n / t_read, "per_plot_seconds": t_plots, "samples": samples,
            "contour_m": np.stack([fr.contour_m for fr in frames]),
            "shift_m": np.array([fr.shift_m for fr in frames])}


# ----------------------------------------------------------------------------- comparison
def compare_side(engine_frames: dict, ref: dict) -> dict:
    e = np.asarray(engine_frames["top_row_px"], np.float64)[:ref["frames"]]
    r = np.asarray(ref["top_row_px"], np.float64)
    both = np.isfinite(e) & np.isfinite(r)
    d = np.abs(e - r)[both]
    dh = np.abs(np.asarray(engine_frames["height_m"], np.float64)[:ref["frames"]]
                - np.asarray(ref["height_m"], np.float64))[both]
    return {"frames_compared": int(both.sum()),
            "nan_mismatch": int((np.isfinite(e) != np.isfinite(r)).sum()),
            "top_row_abs_diff_px_median": float(np.median(d)) if d.size else math.nan,
            "top_row_abs_diff_px_p90": float(np.percentile(d, 90)) if d.size else math.nan,
            "top_row_abs_diff_px_max": float(d.max()) if d.size else math.nan,
            "height_abs_diff_mm_mean": float(1e3 * dh.mean()) if dh.size else math.nan}


def compare_depth(rows: list, session: str, plot_ids: list, ref: dict,
                  engine_frames: dict | None = None) -> dict:
    """Per plot and method, the engine's height samples against the reference's.

    The oracle compares the *samples* (their number and median: a row's
    ``median_m`` is always the samples' median). A row's ``mean_m`` is the
    method's own plot estimate, which may correct the samples' mean (method 1
    and 2's censored means for hidden plants); the reference only produces the
    samples, so ``*_mean_abs_diff_pct`` (engine estimate vs reference sample
    mean) also holds that correction and is reported for information.
    """
    out = {"plots": []}
    idx = {pid: i for i, pid in enumerate(plot_ids)}
    rel = {"frames": [], "registered": []}
    absd = {"frames": [], "registered": []}
    rel_med = {"frames": [], "registered": []}
    for row in rows:
        if row["session"] != session or row["method"] not in rel:
            continue
        p = idx[row["plot_id"]]
        rv = ref["samples"][row["method"]].get(p, np.zeros(0))
        rv = rv[np.isfinite(rv)]
        rm = float(rv.mean()) if rv.size else math.nan
        rmed = float(np.median(rv)) if rv.size else math.nan
        em = float(row["mean_m"]) if row["mean_m"] is not None else math.nan
        emed = float(row["median_m"]) if row.get("median_m") is not None else math.nan
        out["plots"].append({"plot_id": row["plot_id"], "method": row["method"],
                             "engine_n": row["n"], "engine_mean_m": em,
                             "engine_median_m": emed, "reference_n": int(rv.size),
                             "reference_mean_m": rm, "reference_median_m": rmed})
        if math.isfinite(em) and math.isfinite(rm):
            rel[row["method"]].append(abs(em - rm) / abs(em) * 100)
            absd[row["method"]].append(abs(em - rm) * 1e3)
        if math.isfinite(emed) and math.isfinite(rmed):
            rel_med[row["method"]].append(abs(emed - rmed) / abs(emed) * 100)
    for m in rel:
        out[f"{m}_median_abs_diff_pct"] = float(np.mean(rel_med[m])) if rel_med[m] else math.nan
        out[f"{m}_median_max_abs_diff_pct"] = float(np.max(rel_med[m])) if rel_med[m] \
            else math.nan
        out[f"{m}_mean_abs_diff_pct"] = float(np.mean(rel[m])) if rel[m] else math.nan
        out[f"{m}_max_abs_diff_pct"] = float(np.max(rel[m])) if rel[m] else math.nan
        out[f"{m}_mean_abs_diff_mm"] = float(np.mean(absd[m])) if absd[m] else math.nan
    if engine_frames is not None and "contour_m" in engine_frames:
        ec = engine_frames["contour_m"][:ref["frames"]]
        rc = ref["contour_m"]
        both = np.isfinite(ec) & np.isfinite(rc)
        out["contour_nan_mismatch_frac"] = float((np.isfinite(ec) != np.isfinite(rc)).mean())
        out["contour_abs_diff_mm_max"] = float(1e3 * np.abs(ec - rc)[both].max()) \
            if both.any() else math.nan
    return out


# ----------------------------------------------------------------------------- stages
def stage_timings(path: str, sessions: dict, engine: dict, *, config, batch_size: int) -> dict:
    from cropheight_jax.bench import stages
    from cropheight_jax.io.season import SeasonFile
    out = {}
    with SeasonFile(path) as s:
        if "side_rgb" in sessions:
            from cropheight_jax.pipelines import side_rgb as sp
            sess = s.sessions[sessions["side_rgb"]]
            a = sess.n_frames // 2
            frames = sess.read(a, a + batch_size)
            hb = engine["sessions"][sessions["side_rgb"]]["hue_band"]
            band = sp.HueBand.make(*(hb[k] for k in ("h_lo", "h_hi", "s_lo", "s_hi", "v_lo",
                                                      "v_hi", "level")))
            out["side_rgb"] = stages.side_stages(frames, band, cfg=config.side_rgb,
                                                 batch_size=batch_size)
            out["side_rgb_reference"] = stages.reference_side_stages(
                frames, band.as_tuple(), cfg=config.side_rgb)
        if "depth" in sessions:
            from cropheight_jax.pipelines import depth as dp
            sess = s.sessions[sessions["depth"]]
            a = sess.n_frames // 2
            frames = sess.read(a, a + batch_size)
            calib = dp.DepthCalib.from_attrs(sess.calibration)
            out["depth"] = stages.depth_stages(frames, calib, cfg=config.depth,
                                               batch_size=batch_size)
            out["depth_reference"] = stages.reference_depth_stages(
                frames, sess.calibration, cfg=config.depth)
    return out


# ----------------------------------------------------------------------------- report
def _f(x, fmt="{:.1f}"):
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def print_report(res: dict, file=sys.stdout) -> None:
    m = res["machine"]
    p = lambda *a: print(*a, file=file)
    p(f"\nmachine: {m['cpu_model']}, {m['cpu_count']} CPUs (affinity "
      f"{m.get('sched_affinity_cpus', '?')}), load {m.get('load_average_1m', '?')}, 2-thread "
      f"speed-up {m.get('effective_cores_2_threads', '?')}; "
      f"jax {m['jax']} on {m['device']} (XLA CPU threads {m.get('xla_cpu_threads') or 'default'}); "
      f"OpenCV {m['cv2']}, h5py {m['h5py']}")
    p(f"field: {res['field']}")
    hdr = ("modality", "frames", "frame MB", "read floor fps", "h5py fps", "engine fps",
           "engine compute fps", "compile s", "ref fps", "ref compute fps", "eng/ref",
           "eng/floor", "|dh| eng-ref")
    rows = []
    for mod, r in res["modalities"].items():
        rf, en, rr = r["read_floor"], r["engine"], r["reference"]
        diff = r["diff"]
        dtxt = (f"{_f(diff.get('height_abs_diff_mm_mean'), '{:.3f}')} mm/frame" if mod == "side_rgb"
                else f"{_f(diff.get('frames_median_abs_diff_pct'), '{:.3f}')}% / "
                     f"{_f(diff.get('registered_median_abs_diff_pct'), '{:.3f}')}% per plot")
        rows.append((mod, str(rf["frames"]), _f(rf["frame_mb"], "{:.2f}"),
                     _f(rf["iter_batches_fps"]), _f(rf["h5py_fps"]), _f(en["loop_fps"]),
                     _f(en["steady_compute_fps"]), _f(en["compile_seconds_cold"], "{:.2f}"),
                     _f(rr["fps"]), _f(rr["compute_fps"]),
                     _f(r["ratio_engine_vs_reference"], "{:.2f}x"),
                     _f(r["ratio_engine_vs_read_floor"], "{:.2f}x"), dtxt))
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(hdr)]
    p("")
    p(" | ".join(h.ljust(w) for h, w in zip(hdr, widths)))
    p("-|-".join("-" * w for w in widths))
    for row in rows:
        p(" | ".join(c.ljust(w) for c, w in zip(row, widths)))
    p(f"\nbest of {res.get('repeats', 1)} runs each. engine fps = frames / wall time of the "
      "session's batch loop (read + compute + checkpoints, warm run);\nengine compute fps = run.json steady_frames_per_s (time in the "
      "jitted steps, cold run); compile s = first batch of the cold run;\nref fps = h5py read + "
      "per-frame OpenCV/NumPy loop (ref compute fps: without the reads); read floor = "
      "Session.iter_batches alone;\n|dh| eng-ref: side, mean per frame; depth, per-plot "
      "median of the height samples, method 1 (frames) / method 2 (registered).")
    p("\nCPU ms per frame (all threads; steadier than wall time on a shared machine):")
    for mod, r in res["modalities"].items():
        p(f"  {mod}: read alone {_f(r['read_floor'].get('cpu_ms_per_frame'), '{:.2f}')}, "
          f"engine inner loop (read + steps) {_f(r['engine'].get('cpu_ms_per_frame'), '{:.2f}')} "
          f"({_f(r['engine'].get('inner_loop_fps'))} fps), reference (read + compute) "
          f"{_f(r['reference'].get('cpu_ms_per_frame'), '{:.2f}')}")
    for mod, r in res["modalities"].items():
        en = r["engine"]
        p(f"{mod}: process_season total {en['total_seconds_cold']:.1f} s cold, "
          f"{en['total_seconds_warm']:.1f} s warm (session parameters "
          f"{_f(en.get('prepare_seconds_warm'), '{:.2f}')} s of it); cold loop "
          f"{_f(en['loop_fps_cold'])} fps; "
          f"read floor sync {_f(r['read_floor']['iter_batches_sync_fps'])} fps, stored bytes only "
          f"{_f(r['read_floor'].get('stored_bytes_fps'))} fps; diff {json.dumps(_brief(r['diff']))}")
    for mod, st in res.get("stages", {}).items():
        what = "OpenCV/NumPy reference" if mod.endswith("_reference") else "jitted alone"
        p(f"\nper-stage timings, {mod} ({what}), ms per frame:   wall      CPU (all threads)")
        for s in st:
            extra = f"  [{s['error']}]" if "error" in s else ""
            per = f" (batch of {s['frames_per_call']})" if s["frames_per_call"] > 1 else ""
            p(f"  {s['stage']:<52s} {_f(s['ms_per_frame'], '{:8.3f}')} "
              f"{_f(s.get('cpu_ms_per_frame'), '{:8.3f}')}{per}{extra}")
    p("\n" + summary_line(res))


def _brief(d: dict) -> dict:
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in d.items()
            if not isinstance(v, (list, dict))}


def summary_line(res: dict) -> str:
    parts = []
    for mod, r in res["modalities"].items():
        a, b = r["ratio_engine_vs_reference"], r["ratio_engine_vs_read_floor"]
        ok = (a >= TARGET_VS_REFERENCE) and (b >= TARGET_VS_READ_FLOOR)
        parts.append(f"{mod}: engine {_f(r['engine']['loop_fps'])} fps = {_f(a, '{:.2f}')}x "
                     f"reference (target {TARGET_VS_REFERENCE}x), {_f(b, '{:.2f}')}x read floor "
                     f"(target {TARGET_VS_READ_FLOOR}x) [{'met' if ok else 'NOT met'}]")
    return "SUMMARY " + "; ".join(parts)


def jsonable(x):
    """``x`` for ``json.dump``: NumPy scalars as Python numbers, non-finite floats as
    None (strict JSON), arrays dropped."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return None   # per-frame arrays are not kept in the JSON
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


# ----------------------------------------------------------------------------- main run
def _best(runs: list[dict], key: str) -> dict:
    """The run with the highest ``key`` (transient load on a shared machine only slows runs down)."""
    return max(runs, key=lambda r: r[key] if math.isfinite(r[key]) else -math.inf)


def run_bench(path: str, *, profile_dir: str | None = None, repeats: int = 2,
              do_stages: bool = True, log=print) -> dict:
    """The whole side-by-side benchmark on ``path`` (all numbers as a dict).

    The warm engine run, the read floor, the reference and the engine's inner
    loop are each measured ``repeats`` times, interleaved repeat by repeat, and
    the fastest run of each is kept (on a shared machine other processes only
    ever slow a run down); the cold run is measured once.
    """
    from cropheight_jax.config import RunConfig
    from cropheight_jax.io.season import SeasonFile
    _disable_persistent_cache()
    config = RunConfig()
    B, prefetch = config.engine.batch_size, config.engine.prefetch
    sessions = _first_sessions(path)
    names = list(sessions.values())
    res = {"machine": machine_info(), "field": os.path.abspath(path), "repeats": repeats,
           "batch_size": B, "prefetch": prefetch, "sessions": sessions, "modalities": {}}
    with SeasonFile(path) as s:
        plot_ids = list(s.plots.plot_id)
    log(f"sessions: {sessions}; engine (cold: real compile) ...")
    cold = engine_run(path, config=config, sessions=names, profile_dir=profile_dir)
    # the repeats interleave every measurement (engine, read floor, reference, inner
    # loop) so that the best of each comes from the same stretches of machine load
    warms = []
    runs = {mod: {"floor": [], "ref": [], "loop": []} for mod in sessions}
    bands = {}
    for name in sessions.values():
        hb = cold["sessions"][name].get("hue_band")
        if hb:
            bands[name] = tuple(hb[k] for k in ("h_lo", "h_hi", "s_lo", "s_hi", "v_lo", "v_hi",
                                                 "level"))
    for rep in range(repeats):
        log(f"repeat {rep + 1}/{repeats}: engine (warm), then per modality read floor, "
            "reference, inner loop ...")
        warms.append(engine_run(path, config=config, sessions=names))
        for mod, name in sessions.items():
            runs[mod]["floor"].append(read_floor(path, name, batch_size=config.engine.batch_for(mod),
                                                 prefetch=prefetch))
            if mod == "side_rgb":
                runs[mod]["ref"].append(reference_side(path, name, bands[name],
                                                       cfg=config.side_rgb))
            else:
                runs[mod]["ref"].append(reference_depth(path, name, cfg=config.depth))
            runs[mod]["loop"].append(engine_loop(path, name, config=config))
    for mod, name in sessions.items():
        rf = _best(runs[mod]["floor"], "iter_batches_fps")
        ref = _best(runs[mod]["ref"], "fps")
        if mod == "side_rgb":
            diff = compare_side(cold["frames"][name], ref)
        else:
            diff = compare_depth(cold["rows"], name, plot_ids, ref, cold["frames"][name])
        loops = runs[mod]["loop"]
        ec = cold["sessions"][name]
        ew = _best([w["sessions"][name] for w in warms], "loop_fps")
        loop = _best(loops, "fps")
        eng = {"loop_fps": ew["loop_fps"], "loop_fps_cold": ec["loop_fps"],
               "steady_compute_fps": ec["steady_compute_fps"],
               "steady_compute_fps_warm": ew["steady_compute_fps"],
               "compile_seconds_cold": ec["compile_seconds"],
               "first_batch_seconds_warm": ew["compile_seconds"],
               "session_seconds_cold": ec["seconds"], "session_seconds_warm": ew["seconds"],
               "inner_loop_fps": loop["fps"], "cpu_ms_per_frame": loop["cpu_ms_per_frame"],
               "prepare_seconds_warm": min(r["prepare_seconds"] for r in loops),
               "total_seconds_cold": cold["total_seconds"],
               "total_seconds_warm": min(w["total_seconds"] for w in warms)}
        res["modalities"][mod] = {
            "session": name, "read_floor": rf, "engine": eng,
            "reference": {k: v for k, v in ref.items() if not isinstance(v, (np.ndarray, dict))},
            "diff": diff,
            "ratio_engine_vs_reference": eng["loop_fps"] / ref["fps"],
            "ratio_engine_vs_read_floor": eng["loop_fps"] / rf["iter_batches_fps"]}
    if do_stages:
        log("per-stage timings ...")
        try:
            res["stages"] = stage_timings(path, sessions, cold, config=config, batch_size=B)
        except Exception as e:  # the comparison above is the point; stages are a diagnosis
            log(f"per-stage timings failed: {type(e).__name__}: {e}")
            res["stages_error"] = f"{type(e).__name__}: {e}"
    return res


def run_scale(modality: str, frames: int, factor: int = 10, *, side_shape=(540, 960),
              repeats: int = 2, workdir: str | None = None, log=print) -> dict:
    """Engine frames/s on N and factor x N frames of one modality (flat expected).

    Both fields are written first; then the two sizes run alternately ``repeats``
    times (after one compiling run), and each size keeps its fastest run, so a
    burst of load or the writeback of a just-written file does not land on one
    size only."""
    from cropheight_jax.config import RunConfig
    _disable_persistent_cache()
    config = RunConfig()
    out = {"modality": modality, "runs": [], "all_seconds": {}}
    with tempfile.TemporaryDirectory(dir=workdir) as d:
        paths = []
        for n in (frames, frames * factor):
            p = os.path.join(d, f"scale_{n}.h5")
            log(f"scale: making {n} {modality} frames ...")
            make_bench_field(p, n, modality=modality, side_shape=side_shape, seed=3)
            paths.append((p, _first_sessions(p)[modality]))
        engine_run(paths[0][0], config=config)      # compile (same shapes for both sizes)
        best: dict[str, dict] = {}
        for i in range(max(1, repeats)):
            log(f"scale: repeat {i + 1}/{max(1, repeats)} ...")
            for p, name in paths:
                r = engine_run(p, config=config)["sessions"][name]
                out["all_seconds"].setdefault(str(r["frames"]), []).append(r["seconds"])
                floor = read_floor(p, name, batch_size=config.engine.batch_for(modality),
                                   prefetch=config.engine.prefetch)["iter_batches_fps"]
                b = best.setdefault(p, {"frames": r["frames"], "seconds": math.inf,
                                        "loop_fps": 0.0, "floor_fps": 0.0})
                if r["seconds"] < b["seconds"]:
                    b.update(seconds=r["seconds"], loop_fps=r["loop_fps"])
                b["floor_fps"] = max(b["floor_fps"], floor)
        out["runs"] = [best[p] for p, _ in paths]
    a, b = out["runs"]
    out["time_ratio"] = b["seconds"] / a["seconds"]
    out["frame_ratio"] = b["frames"] / a["frames"]
    out["fps_ratio"] = b["loop_fps"] / a["loop_fps"]
    # the frames' content (how well they compress) sets the decode cost: the read
    # floor of each size shows what the engine's fps can follow
    out["floor_fps_ratio"] = b["floor_fps"] / a["floor_fps"]
    return out
