"""Per-stage timings of the jitted pipelines: which stage costs what.

Each stage is jitted on its own and timed on representative inputs made from
real frames of the benchmarked session (the intermediate images of a real
frame, at the shapes the pipeline sees them: one frame at a time for the image
stages -- the side pipeline scans frame by frame, the depth pipeline maps its
per-frame contour over the batch -- and a whole batch for the 1-D stages of
the depth method). Times are medians of repeated calls after a warm-up call
(the compile), in ms per frame. The fused rows time the pipeline's own jitted
step; a fused chain is usually cheaper than the sum of its stages (no
round-trips through memory between them) but can also be dearer (XLA may
recompute a shared intermediate in each consumer).

Stages that a pipeline change makes unavailable are reported with an error
string instead of a time, so the benchmark never breaks on a rename.
"""
from __future__ import annotations

import functools
import time
from typing import Callable

import numpy as np


def time_call(fn: Callable, *args, repeats: int = 7, min_seconds: float = 0.3,
              cpu: bool = False):
    """Median seconds of ``fn(*args)`` (blocked until ready) after one warm-up call.

    With ``cpu=True`` returns ``(wall, cpu)``: the median wall time and the
    median CPU time of the process (all threads) per call. On a shared machine
    the CPU time is the steadier measure of a formulation's cost; the wall
    time is what a run sees.
    """
    import jax
    jax.block_until_ready(fn(*args))
    ts, cs = [], []
    t_end = time.perf_counter() + min_seconds
    while len(ts) < repeats or (time.perf_counter() < t_end and len(ts) < 50):
        c = time.process_time()
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    if cpu:
        return float(np.median(ts)), float(np.median(cs))
    return float(np.median(ts))


def _run_stages(stages, *, per: dict[str, int] | None = None, repeats: int = 7) -> list[dict]:
    """Times ``[(name, thunk -> (fn, args))]``; ``per[name]`` frames per call (default 1)."""
    out = []
    for name, make in stages:
        n = (per or {}).get(name, 1)
        try:
            fn, args = make()
            s, c = time_call(fn, *args, repeats=repeats, cpu=True)
            out.append({"stage": name, "ms_per_frame": 1e3 * s / n,
                        "cpu_ms_per_frame": 1e3 * c / n, "frames_per_call": n})
        except Exception as e:  # a renamed stage must not break the benchmark
            out.append({"stage": name, "ms_per_frame": float("nan"),
                        "cpu_ms_per_frame": float("nan"), "frames_per_call": n,
                        "error": f"{type(e).__name__}: {e}"[:200]})
    return out


# ============================================================================ side_rgb
def side_stages(frames: np.ndarray, band, *, cfg, batch_size: int = 8,
                repeats: int = 7) -> list[dict]:
    """Stage timings of the side-view colour pipeline.

    Args:
      frames: (S, H, W, 3) uint8 real frames of the session (S >= 1; the first
        one feeds the per-frame stages, ``batch_size`` of them the fused batch).
      band: the session's :class:`~cropheight_jax.pipelines.side_rgb.HueBand`.
      cfg: :class:`~cropheight_jax.config.side.SideConfig`.
    """
    import dataclasses

    import jax
    import jax.numpy as jnp
    from jax import lax

    from cropheight_jax.kernels import color, contours, filters, morphology, pyramid
    from cropheight_jax.pipelines import side_rgb as sp

    f0 = jnp.asarray(frames[0])
    L = cfg.pyramid_levels
    pyr = jax.jit(lambda f: pyramid.pyr_down_levels(f, levels=L, channels_last=True))
    small = np.asarray(pyr(f0))
    r, g, b = (jnp.asarray(np.ascontiguousarray(small[..., c])) for c in range(3))
    lo, hi = band.bounds()

    def hsv_mask(r, g, b):
        hh, ss, vv = color.rgb_to_hsv_planes(r, g, b)
        m = color.hue_band_mask(hh, ss, vv, lo, hi)
        gray = color.gray_planes(r, g, b)
        return jnp.where(m, jnp.maximum(gray, jnp.uint8(1)), jnp.uint8(0))

    seg = jax.jit(hsv_mask)(r, g, b)
    occ = (seg > 0).astype(jnp.float32)
    k = cfg.mean_filter_size
    bfield = jax.jit(lambda o: filters.box_mean(o, size=k))(occ)
    level = band.level if cfg.binarize_level is None else jnp.float32(cfg.binarize_level)
    closed0 = bfield >= level
    s = cfg.morphology_size
    close = jax.jit(lambda c: morphology.close(c, size=s) if s > 1 else c)
    closed = close(closed0)
    edges_fn = jax.jit(lambda c: contours.rising_edges(c) & (filters.sobel_dy(c) > 0))
    edges = edges_fn(closed)
    h, w = closed.shape
    rows = lax.broadcasted_iota(jnp.int32, (h, w), 0)
    t_whole = jax.jit(lambda c, e: sp._large_transition_top(c, e, cfg=cfg))(closed, edges)
    prev = jnp.float32(np.nanmedian(np.where((t_whole > 0) & (t_whole < h), t_whole, np.nan)))
    win3 = dataclasses.replace(cfg, interframe_window=max(cfg.interframe_window, 3))
    ring = jnp.stack([seg] * (win3.interframe_window - 1))

    def whole_step():
        st = sp.init_state(frames.shape[1:], cfg=cfg)
        fn = jax.jit(lambda c, x: sp._frame_step(c, x, band=band, cfg=cfg))
        return fn, ((st.ring, st.ring_count, jnp.float32(jnp.nan), st.plot),
                    (f0, jnp.bool_(True), jnp.int32(-1)))

    def roi_step():
        st = sp.init_state(frames.shape[1:], cfg=cfg)
        fn = jax.jit(lambda c, x: sp._frame_step(c, x, band=band, cfg=cfg))
        return fn, ((st.ring, st.ring_count, prev, jnp.int32(-1)),
                    (f0, jnp.bool_(True), jnp.int32(-1)))

    B = min(batch_size, len(frames))
    fb = jnp.asarray(np.ascontiguousarray(frames[:B]))

    def fused_batch(n):
        def make():
            st = sp.init_state(frames.shape[1:], cfg=cfg)._replace(line=prev)   # tracking
            v = jnp.ones(n, bool)
            fn = jax.jit(lambda f: sp.process_batch(st, f, v, band, cfg=cfg))
            return fn, (fb[:n],)
        return make

    stages = [
        (f"pyramid ({L} level{'s' if L != 1 else ''}, {frames.shape[1]}x{frames.shape[2]}x3)",
         lambda: (pyr, (f0,))),
        ("hsv + band mask + gray (planes)", lambda: (jax.jit(hsv_mask), (r, g, b))),
        (f"inter-frame sum (window {cfg.interframe_window})",
         lambda: (jax.jit(lambda rg, sg: sp._window_occupancy(rg[:cfg.interframe_window - 1],
                                                              jnp.int32(2), sg, cfg=cfg)[0]),
                  (ring, seg))),
        (f"inter-frame sum (window {win3.interframe_window}, not the default)"
         if cfg.interframe_window < 3 else "inter-frame sum (same)",
         lambda: (jax.jit(lambda rg, sg: sp._window_occupancy(rg, jnp.int32(2), sg,
                                                              cfg=win3)[0]), (ring, seg))),
        (f"mean filter {k}x{k}", lambda: (jax.jit(lambda o: filters.box_mean(o, size=k)), (occ,))),
        (f"morphology close {s}x{s}", lambda: (close, (closed0,))),
        ("sobel dy + rising edges", lambda: (edges_fn, (closed,))),
        ("boundary, ROI2 rule (tracked line)",
         lambda: (jax.jit(lambda c, e, p: sp._roi_columns(c, e, p, rows, cfg=cfg)),
                  (closed, edges, prev))),
        ("boundary, whole-frame rule (first frame / lost line)",
         lambda: (jax.jit(lambda c, e: sp._large_transition_top(c, e, cfg=cfg)), (closed, edges))),
        ("sub-pixel crossing + trimmed-mean line",
         lambda: (jax.jit(lambda bf, t: sp._line_from_columns(
             sp._subpixel(bf, jnp.clip(t, 0, h - 1), level, rows, cfg=cfg),
             (t > 0) & (t < h), cfg=cfg, width=w)), (bfield, t_whole))),
        ("fused frame step, ROI2 (steady state)", roi_step),
        ("fused frame step, whole-frame rule", whole_step),
        ("fused process_batch (B=1), tracking", fused_batch(1)),
        (f"fused process_batch (B={B}), tracking", fused_batch(B)),
    ]
    return _run_stages(stages, per={f"fused process_batch (B={B}), tracking": B},
                       repeats=repeats)


# ============================================================================ depth
def depth_stages(frames: np.ndarray, calib, *, cfg, batch_size: int = 8,
                 repeats: int = 7) -> list[dict]:
    """Stage timings of the top-down depth pipeline.

    Args:
      frames: (S, H, W) uint16 real frames of the session.
      calib: the session's :class:`~cropheight_jax.pipelines.depth.DepthCalib`.
      cfg: :class:`~cropheight_jax.config.depth.DepthConfig`.
    """
    import jax
    import jax.numpy as jnp

    from cropheight_jax.kernels import geometry, peaks, registration, signal1d
    from cropheight_jax.pipelines import depth as dp

    d0 = jnp.asarray(frames[0])
    B = min(batch_size, len(frames))
    db = jnp.asarray(np.ascontiguousarray(frames[:B]))
    c = calib

    def camera(d):
        return geometry.deproject(d, c.fx, c.fy, c.cx, c.cy, c.depth_scale_m)

    x, y, z, valid = jax.jit(camera)(d0)

    def smooth_z(z, valid):
        noise_1m = cfg.disparity_noise_px / (c.fx * cfg.stereo_baseline_m)
        return geometry.edge_aware_mean(z, valid, noise_1m, radius=cfg.depth_smooth_radius,
                                        k_sigma=cfg.depth_smooth_k_sigma)

    zs = jax.jit(smooth_z)(z, valid)

    def transform(zs):
        x, y = geometry.camera_xy(zs, c.fx, c.fy, c.cx, c.cy)
        return geometry.to_robot_frame(x, y, zs, c.camera_pitch_deg, c.mast_height_m)

    X, Y, Z = jax.jit(transform)(zs)

    def front(Y, Z, valid):
        if cfg.front_row == "mode":
            zf = geometry.front_row_mode(Y, Z, valid, bin_m=cfg.mode_bin_m, z_max_m=cfg.max_range_m,
                                         ground_m=cfg.ground_clearance_m,
                                         min_frac=cfg.mode_min_frac,
                                         min_prominence=cfg.mode_min_prominence,
                                         smooth_bins=cfg.mode_smooth_bins, stride=cfg.mode_stride)
        elif cfg.front_row == "radial":
            zf = geometry.front_row_radial(geometry.radial_image(Y, Z, c.mast_height_m), Z, valid)
        else:
            return valid
        return geometry.band_mask(Z, valid, zf, near_m=cfg.band_near_m, far_m=cfg.band_far_m)

    mask = jax.jit(front)(Y, Z, valid)
    grid = dp.metric_grid(cfg)

    def colmax(Y, mask, X, zs, Z):
        # the step's: the contour and the Z of each sample's top (contour_z_m)
        ymax, xat, zat, Zat = geometry.column_max(Y, mask, X, zs, Z)
        return geometry.grid_resample_at(ymax, Zat, xat, 0.5 * zat / c.fx, x0_m=float(grid[0]),
                                         step_m=cfg.grid_step_m, size=cfg.grid_size,
                                         max_span=cfg.grid_max_span)

    # every output of the step's frame stage (indexing it inside jit would let XLA drop
    # the work of the others from the timing)
    frame_contour = jax.jit(lambda d: dp.frame_contour(d, c, cfg=cfg))
    contours = np.stack([np.asarray(frame_contour(jnp.asarray(f))[0]) for f in frames[:B]])
    if B < 2:
        contours = np.concatenate([contours, contours])
    cb = jnp.asarray(contours)
    n = cb.shape[0]
    med_fn = jax.jit(lambda x: signal1d.median_filter(x, size=cfg.samples("median")))
    med = med_fn(cb)
    ham_fn = jax.jit(lambda x: signal1d.hamming_smooth(x, size=cfg.samples("hamming")))
    sm = ham_fn(med)
    L = cfg.samples("peak")

    def peak_fn(sm, med):
        pk = peaks.local_peaks(sm, half_window=L, plateaus=cfg.peak_plateaus)
        pos = jnp.broadcast_to(jnp.asarray(grid), sm.shape)
        return jax.vmap(functools.partial(peaks.pack_peaks, max_peaks=cfg.max_peaks))(pk, med, pos)

    kw = dp._shift_kw(cb.shape[-1], cfg)
    shift_fn = jax.jit(lambda p, q: jax.vmap(functools.partial(registration.shift_search, **kw))(p, q))
    prev = jnp.roll(sm, 1, axis=0)

    def fused_batch():
        st = dp.init_state(frames.shape[1:], cfg=cfg)
        v = jnp.ones(B, bool)
        pi = jnp.zeros(B, jnp.int32)
        fn = jax.jit(lambda d: dp.process_batch(st, d, v, pi, c, cfg=cfg))
        return fn, (db,)

    batched = {"median filter": n, "hamming smoothing": n, "peaks (local max + pack)": n,
               f"shift search (+-{kw['max_shift']} samples)": n,
               f"fused process_batch (B={B})": B}
    stages = [
        (f"deproject ({frames.shape[1]}x{frames.shape[2]})", lambda: (jax.jit(camera), (d0,))),
        (f"edge-aware depth mean (radius {cfg.depth_smooth_radius})",
         lambda: (jax.jit(smooth_z), (z, valid))),
        ("camera xy + robot-frame transform", lambda: (jax.jit(transform), (zs,))),
        (f"front-row filter ({cfg.front_row}) + band", lambda: (jax.jit(front), (Y, Z, valid))),
        (f"column max + metric grid ({cfg.grid_size})",
         lambda: (jax.jit(colmax), (Y, mask, X, zs, Z))),
        ("fused frame contour (all image stages)", lambda: (frame_contour, (d0,))),
        ("median filter", lambda: (med_fn, (cb,))),
        ("hamming smoothing", lambda: (ham_fn, (med,))),
        ("peaks (local max + pack)", lambda: (jax.jit(peak_fn), (sm, med))),
        (f"shift search (+-{kw['max_shift']} samples)", lambda: (shift_fn, (prev, sm))),
        (f"fused process_batch (B={B})", fused_batch),
    ]
    return _run_stages(stages, per=batched, repeats=repeats)


# ============================================================================ reference
def reference_side_stages(frames: np.ndarray, band: tuple, *, cfg, repeats: int = 7) -> list[dict]:
    """The same stages in the reference implementation (OpenCV / NumPy), ms per frame."""
    import cv2

    from cropheight_jax.bench.reference import SideReference
    f0 = np.ascontiguousarray(frames[0])
    ref = SideReference(band, f0.shape, cfg=cfg)
    small = f0
    for _ in range(cfg.pyramid_levels):
        small = cv2.pyrDown(small)
    seg = ref._segment(f0)
    occ = ref._occupancy(seg)
    k = cfg.mean_filter_size
    blur = lambda o: cv2.blur(o, (k, k), borderType=cv2.BORDER_REFLECT_101)
    bfield = blur(occ)
    closed0 = (bfield >= ref.level).astype(np.uint8)
    morph = (lambda c: cv2.erode(cv2.dilate(c, ref.kernel), ref.kernel)) if ref.kernel is not None \
        else (lambda c: c)
    closed = morph(closed0)

    def edges_fn(closed):
        sob = cv2.Sobel(closed, cv2.CV_16S, 0, 1, ksize=3, borderType=cv2.BORDER_REFLECT_101)
        cb = closed.astype(bool)
        above = np.zeros_like(cb)
        above[1:] = cb[:-1]
        return cb, cb & ~above & (sob > 0)

    cb, edges = edges_fn(closed)
    t, ok = ref._whole_frame(cb, edges)
    prev = np.float32(np.median(t[ok])) if ok.any() else np.float32(ref.h / 2)

    def pyramid(f):
        for _ in range(cfg.pyramid_levels):
            f = cv2.pyrDown(f)
        return f

    def hsv_mask(small):
        hsv = cv2.cvtColor(small, cv2.COLOR_RGB2HSV)
        m = cv2.inRange(hsv, (ref.h_lo, ref.s_lo, ref.v_lo), (ref.h_hi, ref.s_hi, ref.v_hi))
        gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
        return np.where(m > 0, np.maximum(gray, 1), 0).astype(np.uint8)

    def full_frame():
        r = SideReference(band, f0.shape, cfg=cfg)
        r.prev_line = prev
        return r.process, (f0,)

    stages = [
        ("pyramid", lambda: (pyramid, (f0,))),
        ("hsv + band mask + gray", lambda: (hsv_mask, (small,))),
        ("mean filter", lambda: (blur, (occ,))),
        ("morphology close", lambda: (morph, (closed0,))),
        ("sobel dy + rising edges", lambda: (edges_fn, (closed,))),
        ("boundary, ROI2 rule", lambda: (ref._roi, (cb, edges, prev))),
        ("boundary, whole-frame rule", lambda: (ref._whole_frame, (cb, edges))),
        ("sub-pixel crossing + trimmed-mean line",
         lambda: (lambda b, t, o: ref._line(ref._subpixel(b, t), o), (bfield, t, ok))),
        ("whole frame, ROI2 (steady state)", full_frame),
    ]
    return _run_stages(stages, repeats=repeats)


def reference_depth_stages(frames: np.ndarray, calibration: dict, *, cfg,
                           repeats: int = 5) -> list[dict]:
    """The same stages in the reference implementation (NumPy / SciPy), ms per frame."""
    from cropheight_jax.bench.reference import (DepthReference, _hamming, _odd_window_median,
                                                local_peaks)
    d0 = np.ascontiguousarray(frames[0])
    ref = DepthReference(calibration, d0.shape, cfg=cfg)
    c = ref.c
    valid = d0 > 0
    z = d0.astype(np.float32) * c["depth_scale_m"]
    ks = np.float32(cfg.depth_smooth_k_sigma) * ref.noise_1m

    def smooth(z):
        if cfg.depth_smooth_radius <= 0:
            return z
        z = ref._edge_aware_pass(z, valid, ks * z * z, 0)
        return ref._edge_aware_pass(z, valid, ks * z * z, 1)

    zs = smooth(z)

    def transform(zs):
        x = zs * ref.ku[None, :]
        y = zs * ref.kv[:, None]
        return x, c["mast_height_m"] + y * ref.cos - zs * ref.sin, y * ref.sin + zs * ref.cos

    X, Y, Z = transform(zs)
    contour, _ = ref.contour(d0)
    med, sm = ref.smooth(contour)
    prev = np.roll(sm, 3)

    def whole():
        r = DepthReference(calibration, d0.shape, cfg=cfg)
        r.prev_smooth, r.has_prev, r.prev_plot = prev, True, 0
        return (lambda d: r.process(d, 0)), (d0,)

    stages = [
        ("deproject", lambda: (lambda d: d.astype(np.float32) * c["depth_scale_m"], (d0,))),
        ("edge-aware depth mean", lambda: (smooth, (z,))),
        ("camera xy + robot-frame transform", lambda: (transform, (zs,))),
        ("front-row filter + band", lambda: (ref._front_row_mode, (Y, Z, valid))),
        ("frame contour (all image stages)", lambda: (ref.contour, (d0,))),
        ("median filter", lambda: (_odd_window_median, (contour, ref.n_med))),
        ("hamming smoothing", lambda: (_hamming, (med, ref.n_ham))),
        ("peaks", lambda: (local_peaks, (sm, ref.L, cfg.peak_plateaus))),
        ("shift search (Python loop over shifts)", lambda: (ref.shift, (prev, sm))),
        ("whole frame (method 1)", whole),
    ]
    return _run_stages(stages, repeats=repeats)
