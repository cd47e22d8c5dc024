"""Reference per-frame implementations of the two methods, written the way a
user would without this project: a Python loop over frames, OpenCV calls for
the side-view colour method, NumPy/SciPy for the top-down depth method.

They serve two purposes:

* the **speed baseline** of ``scripts/bench.py`` (the engine must beat it), and
* a **correctness oracle**: they mirror the pipelines' algorithm choices and
  read every parameter from the same config dataclasses
  (:class:`~cropheight_jax.config.side.SideConfig`,
  :class:`~cropheight_jax.config.depth.DepthConfig`), so on the same frames
  they give the same heights up to float rounding (tests/bench/test_reference.py).

Mirrored design (see :mod:`cropheight_jax.pipelines.side_rgb` and
:mod:`cropheight_jax.pipelines.depth` for the reasons behind each choice):

side_rgb, per frame
    ``cv2.pyrDown`` x ``pyramid_levels``; ``cv2.cvtColor(RGB2HSV)``;
    ``cv2.inRange`` with the band's H, S and V bounds (two ranges when the hue
    interval wraps around 180); gray ``cv2.cvtColor(RGB2GRAY)`` of the kept
    pixels (>= 1); the causal inter-frame sum over ``interframe_window`` valid
    frames, normalised by the frames that contain crop; ``cv2.blur``
    (BORDER_REFLECT_101) and the binarisation at the band's level;
    ``cv2.dilate`` then ``cv2.erode`` with an ``s x s`` square; rising edges
    confirmed by ``cv2.Sobel`` dy > 0; per column the boundary by the
    ``large_transition`` rule (the lowest edge with ``min_run_frac`` of the
    height of crop below and background above; NumPy cumulative sums and a
    per-column argmax) or, with a tracked line, the top of the crop run
    connected to the bottom of ROI2; sub-pixel crossing of the level; the
    trimmed mean over columns; rows back to full resolution.

depth, per frame
    deprojection and the pitch/mast transform in NumPy; the separable
    edge-aware depth mean; the front row as the nearest prominent Z mode
    (``scipy.signal.peak_prominences``) or the paper's radial rule, and the
    asymmetric band; the per-column maximum of Y; the metric-grid resampling
    (``np.maximum.at``); a NaN-aware running median (NumPy ``nanmedian`` over
    sliding windows: ``scipy.signal.medfilt`` zero-pads and is not NaN aware)
    and the normalised Hamming smoothing (``np.convolve``); the peaks larger
    than their +-L neighbours; the registration shift by a Python loop over
    candidate shifts; the travel strip and the per-frame outlier rule in a
    Python loop over peaks.

depth, per plot run
    cumulative offsets, the stitched global contour, and the registered
    plants as clusters of all frames' registered peaks (default) or the
    global contour's peaks, restricted to the stretch of row passed over,
    then the modified z-score outlier rule.

Supported: every SideConfig with ``segmentation="hue"`` and every
DepthConfig with ``grid="metric"`` (the defaults); other settings raise
``NotImplementedError``.

Value conventions are those of the pipelines: ``top_row_px`` is a
full-resolution first-crop row, NaN where no line was found; depth heights
are metres, NaN = missing.
"""
from __future__ import annotations

import functools
import math
import warnings
from collections import deque
from typing import NamedTuple

import numpy as np

from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.config.side import SideConfig

F32 = np.float32
#: Kept pixels get at least this gray level (so the segmented gray's support is the mask).
MIN_GRAY = 1
#: A frame of the inter-frame sum counts when this fraction of its pixels is in the band.
MIN_FRAME_OCCUPANCY = 0.01
#: Lowest value bound of a band (as the pipeline's HueBand.make).
MIN_V_LO = 8
#: The depth method's registration constants, stated again here (not imported, so that
#: the reference stays its own statement of the method; tests/bench/test_reference.py
#: holds them equal to depth_plots'): a step under STANDING_STEP_M is the rig standing;
#: a long-baseline pair more than BASELINE_GATE_M off the chain is left out; a missing
#: shift weighs MISSING_WEIGHT in the fit; runs over BASELINE_MAX_FRAMES keep the chain.
STANDING_STEP_M = 0.002
BASELINE_GATE_M = 0.01
MISSING_WEIGHT = 1e-3
BASELINE_MAX_FRAMES = 2048


def _cv2():
    import cv2
    return cv2


# ============================================================================ side_rgb
class SideReference:
    """The side-view colour method, one frame at a time (OpenCV + NumPy).

    Args:
      band: ``(h_lo, h_hi, s_lo, s_hi, v_lo, v_hi, level)`` in OpenCV 8-bit HSV
        (the session's band: the engine's global scan, or ``cfg.hue_band``).
      frame_shape: ``(H, W, 3)`` of the frames.
      cfg: the method config (``segmentation="hue"``).
    """

    def __init__(self, band, frame_shape, *, cfg: SideConfig):
        if cfg.segmentation != "hue":
            raise NotImplementedError("the reference implements segmentation='hue' only")
        b = tuple(float(x) for x in band)
        self.h_lo, self.h_hi, self.s_lo, self.s_hi = (int(round(x)) for x in b[:4])
        self.v_lo = int(round(max(b[4], MIN_V_LO)))
        self.v_hi = int(round(b[5]))
        level = b[6] if len(b) > 6 else 0.5
        self.level = F32(level if cfg.binarize_level is None else cfg.binarize_level)
        self.cfg = cfg
        self.scale = 2 ** cfg.pyramid_levels
        h, w = int(frame_shape[0]), int(frame_shape[1])
        for _ in range(cfg.pyramid_levels):
            h, w = (h + 1) // 2, (w + 1) // 2
        self.h, self.w = h, w
        r = cfg.interframe_window - 1
        self.ring = deque([np.zeros((h, w), np.uint8) for _ in range(r)], maxlen=max(r, 1))
        self.ring_count = 0
        self.prev_line = F32(np.nan)
        self.prev_plot = None
        self.kernel = np.ones((cfg.morphology_size, cfg.morphology_size), np.uint8) \
            if cfg.morphology_size > 1 else None
        self.min_cols = max(1, int(math.ceil(cfg.min_valid_columns * w)))
        self.rows = np.arange(h)[:, None]

    # ---- stages ---------------------------------------------------------------------
    def _segment(self, frame):
        cv2 = _cv2()
        small = frame
        for _ in range(self.cfg.pyramid_levels):
            small = cv2.pyrDown(small)
        hsv = cv2.cvtColor(small, cv2.COLOR_RGB2HSV)
        lo_sv, hi_sv = (self.s_lo, self.v_lo), (self.s_hi, self.v_hi)
        if self.h_lo <= self.h_hi:
            mask = cv2.inRange(hsv, (self.h_lo,) + lo_sv, (self.h_hi,) + hi_sv)
        else:   # the hue interval wraps around 180
            mask = cv2.inRange(hsv, (self.h_lo,) + lo_sv, (179,) + hi_sv) | \
                cv2.inRange(hsv, (0,) + lo_sv, (self.h_hi,) + hi_sv)
        gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
        return np.where(mask > 0, np.maximum(gray, MIN_GRAY), 0).astype(np.uint8)

    def _occupancy(self, seg):
        """Inter-frame sum: mean over the window's crop-bearing frames (and push)."""
        mask_mode = self.cfg.binarize_on == "mask"
        scale = F32(1.0 if mask_mode else 1.0 / self.cfg.gray_reference)
        r = self.cfg.interframe_window - 1
        if r == 0:
            cur = (seg > 0) if mask_mode else seg
            return cur.astype(F32) * scale
        frames = list(self.ring) + [seg]
        total = np.zeros(seg.shape, F32)
        npresent = 0
        for k, fr in enumerate(frames):
            in_ring = k < r
            present = (k >= r - self.ring_count) if in_ring else True
            present = present and float(np.mean(fr > 0)) >= MIN_FRAME_OCCUPANCY
            if present:
                total += ((fr > 0) if mask_mode else fr).astype(F32)
                npresent += 1
        return total / F32(max(npresent, 1)) * scale

    def _push(self, seg):
        r = self.cfg.interframe_window - 1
        if r > 0:
            self.ring.append(seg)
            self.ring_count = min(self.ring_count + 1, r)

    def _whole_frame(self, closed, edges):
        h = self.h
        if self.cfg.boundary_rule == "first_edge":
            t = np.where(edges.any(axis=0), np.argmax(edges, axis=0), h)
        else:
            n = max(1, int(round(self.cfg.min_run_frac * h)))
            c = closed.astype(np.int32)
            ones = np.ones((n, c.shape[1]), np.int32)
            zero = np.zeros((1, c.shape[1]), np.int32)
            # crop on rows r .. r + n - 1 (rows past the bottom count as crop)
            cs = np.concatenate([zero, np.cumsum(np.concatenate([c, ones]), axis=0)])
            below = (cs[n:n + h] - cs[:h]) == n
            # background on rows r - n .. r - 1 (rows above the top count as background)
            cs2 = np.concatenate([zero, np.cumsum(np.concatenate([ones, 1 - c]), axis=0)])
            bg_above = (cs2[n:n + h] - cs2[:h]) == n
            starts = edges & below & bg_above
            t = np.where(starts.any(axis=0), h - 1 - np.argmax(starts[::-1], axis=0), h)
        return t, (t > 0) & (t < h)

    def _roi(self, closed, edges, prev):
        h = self.h
        half = F32(self.cfg.roi_half_height * h)
        a = int(np.clip(np.floor(prev - half), 0, h - 1))
        b = int(np.clip(np.ceil(prev + half), 0, h - 1))
        cols = np.arange(self.w)
        if self.cfg.boundary_rule == "first_edge":
            e = edges.copy()
            e[:a + 1] = False
            e[b + 1:] = False
            t = np.where(e.any(axis=0), np.argmax(e, axis=0), h)
            self.left_roi = int((t > b).sum())
            return t, t <= b
        m = closed.copy()
        m[:a] = False
        m[b + 1:] = True
        bg = ~m
        t = np.where(bg.any(axis=0), h - 1 - np.argmax(bg[::-1], axis=0), -1) + 1
        at_edge = edges[np.minimum(t, h - 1), cols] & (t < h)
        left = (t <= a) | (t > b)        # the canopy left ROI2 in this column
        self.left_roi = int(left.sum())
        return t, (t > a) & (t <= b) & at_edge

    def _subpixel(self, bfield, t):
        tc = np.clip(t, 0, self.h - 1)
        tf = tc.astype(F32)
        if not self.cfg.subpixel:
            return tf
        cols = np.arange(self.w)
        lv = self.level
        v0 = np.where(tc >= 1, bfield[np.maximum(tc - 1, 0), cols], F32(0))
        v1 = bfield[tc, cols]
        ok = (tc >= 1) & (v0 < lv) & (v1 >= lv)
        frac = (lv - v0) / np.where(ok, v1 - v0, F32(1))
        return np.where(ok, tf - F32(1) + frac + F32(0.5), tf).astype(F32)

    def _line(self, pos, ok):
        vals = np.sort(pos[ok].astype(F32))
        n = vals.size
        k = int(np.floor(F32(self.cfg.line_trim) * F32(n)))
        kept = vals[k:n - k]
        if n < self.min_cols or kept.size == 0:
            return F32(np.nan)
        return F32(kept.sum(dtype=F32) / F32(kept.size))

    # ---- one frame ----------------------------------------------------------------------
    def process(self, frame: np.ndarray, plot: int = -1) -> float:
        """One (H, W, 3) uint8 RGB frame of plot ``plot`` -> its full-resolution
        ``top_row_px`` (NaN if none); a plot change re-acquires the line on the whole frame."""
        cv2 = _cv2()
        cfg = self.cfg
        seg = self._segment(frame)
        occ = self._occupancy(seg)
        self._push(seg)
        k = cfg.mean_filter_size
        bfield = cv2.blur(occ, (k, k), borderType=cv2.BORDER_REFLECT_101) if k > 1 else occ
        closed = (bfield >= self.level).astype(np.uint8)
        if self.kernel is not None:
            closed = cv2.erode(cv2.dilate(closed, self.kernel), self.kernel)
        sobel = cv2.Sobel(closed, cv2.CV_16S, 0, 1, ksize=3, borderType=cv2.BORDER_REFLECT_101)
        cb = closed.astype(bool)
        above = np.zeros_like(cb)
        above[1:] = cb[:-1]
        edges = cb & ~above & (sobel > 0)
        t = ok = None
        changed = self.prev_plot is not None and plot != self.prev_plot \
            and cfg.roi_reacquire_on_plot_change
        self.prev_plot = plot
        if cfg.roi_tracking and np.isfinite(self.prev_line):
            t, ok = self._roi(cb, edges, self.prev_line)
            need = max(1, int(math.ceil(cfg.roi_reacquire_frac * self.w)))
            roi_line = F32(np.where(ok, t, 0).sum()) / F32(max(int(ok.sum()), 1))
            moved = abs(roi_line - self.prev_line) >= F32(0.5) * F32(cfg.roi_half_height * self.h)
            if ok.sum() < self.min_cols or (moved and (changed or self.left_roi >= need)):
                t = None
        if t is None:
            t, ok = self._whole_frame(cb, edges)
        pos = self._subpixel(bfield, t)
        line = self._line(pos, ok)
        self.prev_line = line
        return float(F32(self.scale) * (line - F32(0.5)) + F32(0.5))


def side_heights_m(top_row_px, *, mm_per_px: float, ground_row_px: float) -> np.ndarray:
    """SEASON_FORMAT height of a side frame from its boundary row."""
    top = np.asarray(top_row_px, np.float64)
    return ((ground_row_px - top) * (mm_per_px / 1000.0)).astype(F32)


# ============================================================================ depth
def _odd_window_median(x: np.ndarray, size: int) -> np.ndarray:
    """NaN-aware running median, window truncated at the ends (NaN where x is NaN)."""
    from numpy.lib.stride_tricks import sliding_window_view
    r = size // 2
    xp = np.pad(x, (r, r), constant_values=np.nan)
    win = sliding_window_view(xp, size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # all-NaN windows
        med = np.nanmedian(win, axis=-1).astype(F32)
    return np.where(np.isnan(x), F32(np.nan), med)


def _hamming(x: np.ndarray, size: int) -> np.ndarray:
    """Normalised Hamming smoothing over the finite samples (NaN where x is NaN)."""
    w = np.hamming(size) if size > 1 else np.ones(1)
    fin = np.isfinite(x)
    num = np.convolve(np.where(fin, x, 0.0).astype(np.float64), w, mode="same")
    den = np.convolve(fin.astype(np.float64), w, mode="same")
    out = (num / np.where(den > 0, den, 1.0)).astype(F32)
    return np.where(fin, out, F32(np.nan))


def local_peaks(x: np.ndarray, half_window: int, plateaus: bool) -> np.ndarray:
    """Samples larger than their +-L finite neighbours, the ends ignored (bool mask)."""
    from numpy.lib.stride_tricks import sliding_window_view
    L = int(half_window)
    k = x.shape[-1]
    fin = np.isfinite(x)
    if not fin.any():
        return np.zeros(k, bool)
    xf = np.where(fin, x, -np.inf)
    pad = np.concatenate([np.full(L, -np.inf), xf, np.full(L, -np.inf)])
    wmax = sliding_window_view(pad, L).max(axis=-1)       # wmax[j] = max pad[j : j + L]
    left = wmax[:k]                                       # x[i - L .. i - 1]
    right = wmax[L + 1:L + 1 + k]                         # x[i + 1 .. i + L]
    idx = np.arange(k)
    first, last = np.flatnonzero(fin)[[0, -1]]
    inside = (idx >= first + L) & (idx <= last - L)
    if plateaus:
        return fin & inside & (xf > left) & (xf >= right)
    return fin & inside & (xf > np.maximum(left, right))


def _median(v: np.ndarray) -> float:
    return float(np.median(v)) if v.size else math.nan


def metric_grid(cfg: DepthConfig) -> np.ndarray:
    k = cfg.grid_size
    return ((np.arange(k) - (k - 1) / 2.0) * cfg.grid_step_m).astype(F32)


class DepthFrame(NamedTuple):
    """One depth frame's results."""
    contour_m: np.ndarray      # (K,) float32
    med: np.ndarray            # (K,) median-filtered contour
    smooth: np.ndarray         # (K,) Hamming-smoothed contour
    peak_height_m: np.ndarray  # (n,) reported peak heights (method 1)
    peak_x_m: np.ndarray       # (n,)
    shift_m: float             # from the previous valid frame of the same plot, NaN if none
    front_row_z_m: float


def depth_noise_1m(depth, depth_scale_m, *, lag: int = 2, row_stride: int = 4) -> float:
    """Depth noise at 1 m (m) of one frame, in float64 (reference of
    :func:`cropheight_jax.kernels.geometry.depth_noise_1m`): the median absolute second
    difference of inverse depth along every ``row_stride``-th row, over the triplets of
    measured pixels, times 1.4826 / sqrt(6); NaN without any."""
    d = np.asarray(depth)[::row_stride].astype(np.float64)
    a, b, c = d[:, :-2 * lag], d[:, lag:-lag], d[:, 2 * lag:]
    ok = (a > 0) & (b > 0) & (c > 0)
    if not ok.any():
        return math.nan
    s = float(depth_scale_m)
    second = 1 / (a[ok] * s) - 2 / (b[ok] * s) + 1 / (c[ok] * s)
    return 1.4826 / math.sqrt(6.0) * float(np.median(np.abs(second)))


class DepthReference:
    """The top-down depth method, one frame at a time (NumPy + SciPy).

    Args:
      calibration: the session's attributes (``fx, fy, cx, cy, depth_scale_m,
        camera_pitch_deg, mast_height_m``).
      frame_shape: ``(H, W)``.
      cfg: the method config (``grid="metric"``).
      noise_1m: the session's depth noise at 1 m (m, :func:`depth_noise_1m`); NaN: the
        config's stereo model.
    """

    def __init__(self, calibration, frame_shape, *, cfg: DepthConfig, noise_1m=math.nan):
        if cfg.grid != "metric":
            raise NotImplementedError("the reference implements grid='metric' only")
        self.cfg = cfg
        c = {k: F32(calibration[k]) for k in ("fx", "fy", "cx", "cy", "depth_scale_m",
                                              "camera_pitch_deg", "mast_height_m")}
        self.c = c
        h, w = int(frame_shape[0]), int(frame_shape[1])
        self.ku = (np.arange(w, dtype=F32) - c["cx"]) / c["fx"]
        self.kv = -(np.arange(h, dtype=F32) - c["cy"]) / c["fy"]
        t = np.deg2rad(c["camera_pitch_deg"])
        self.cos, self.sin = F32(np.cos(t)), F32(np.sin(t))
        model = F32(cfg.disparity_noise_px) / (c["fx"] * F32(cfg.stereo_baseline_m))
        est = F32(noise_1m)
        if cfg.depth_noise == "auto":
            est = max(est, model)
        self.noise_1m = est if np.isfinite(est) and est > 0 else model
        self.grid = metric_grid(cfg)
        self.k = cfg.grid_size
        self.n_med, self.n_ham = cfg.samples("median"), cfg.samples("hamming")
        self.L = cfg.samples("peak")
        self.S, self.m0, self.M, self.min_overlap = _shift_window(cfg)
        # carried state (the pipeline's DepthState)
        self.prev_smooth = np.full(self.k, np.nan, F32)
        self.prev_plot = -1
        self.has_prev = False
        self.travel = F32(0.0)
        self.direction = F32(1.0)

    # ---- image stages -------------------------------------------------------------------
    def _edge_aware_pass(self, z, valid, tol, axis):
        r = self.cfg.depth_smooth_radius
        n = z.shape[axis]
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r, r)
        zp = np.pad(z, pad)
        vp = np.pad(valid, pad)
        s = np.zeros_like(z)
        cnt = np.zeros_like(z)
        for k in range(2 * r + 1):
            sl = [slice(None), slice(None)]
            sl[axis] = slice(k, k + n)
            zk, vk = zp[tuple(sl)], vp[tuple(sl)]
            ok = vk & (np.abs(zk - z) <= tol)
            s += np.where(ok, zk, F32(0))
            cnt += ok
        return np.where(valid, s / np.maximum(cnt, F32(1)), z)

    def _fattened_rim(self, depth):
        """The pixels within ``edge_fattening_px`` of a farther one (an unmeasured pixel
        as its farthest measured 3 x 3 neighbour): SciPy's maximum filter."""
        from scipy import ndimage

        from cropheight_jax.kernels import geometry
        k = self.cfg.edge_fattening_px
        measured = depth > 0
        d = depth.astype(np.float64)
        mx = functools.partial(ndimage.maximum_filter, mode="constant", cval=0.0)
        far = mx(np.where(measured, d, mx(d, size=3)), size=2 * k + 1)
        z = d * float(self.c["depth_scale_m"])
        jump = (geometry.RIM_JUMP_ABS_M + geometry.RIM_JUMP_REL * z
                + geometry.RIM_JUMP_NOISE_K * float(self.noise_1m) * z * z)
        return measured & ((far - d) * float(self.c["depth_scale_m"]) > jump)

    def _counts(self, Y, Z, valid):
        cfg = self.cfg
        nb = max(int(round(cfg.max_range_m / cfg.mode_bin_m)), 3)
        st = cfg.mode_stride
        if st > 1:
            Y, Z, valid = Y[::st, ::st], Z[::st, ::st], valid[::st, ::st]
        keep = valid & (Y > F32(cfg.ground_clearance_m)) & (Z >= 0) & (Z < F32(nb * cfg.mode_bin_m))
        b = np.clip(np.floor(Z / F32(cfg.mode_bin_m)).astype(np.int32), 0, nb - 1)
        return np.bincount(b[keep], minlength=nb).astype(F32)

    def _mode_near(self, counts, z0):
        """The highest smoothed bin within row_refine_m of z0: its counts' centroid."""
        cfg = self.cfg
        half = cfg.mode_smooth_bins
        nb = counts.size
        tri = (half + 1 - np.abs(np.arange(-half, half + 1))).astype(F32)
        hs = np.convolve(counts, tri, mode="same").astype(F32) if half > 0 else counts
        centre = (np.arange(nb, dtype=F32) + F32(0.5)) * F32(cfg.mode_bin_m)
        inside = np.abs(centre - F32(z0)) <= F32(cfg.row_refine_m)
        if not inside.any() or counts[inside].sum() < 1:
            return F32(z0)
        i = np.flatnonzero(inside)[np.argmax(hs[inside])]
        w = np.where(np.abs(np.arange(nb) - i) <= half, counts, F32(0))
        zc = np.sum(w * centre, dtype=F32) / max(np.sum(w, dtype=F32), F32(1))
        return F32(np.clip(zc, F32(z0) - F32(cfg.row_refine_m), F32(z0) + F32(cfg.row_refine_m)))

    def _front_row_mode(self, Y, Z, valid, counts=None):
        from scipy.signal import peak_prominences
        cfg = self.cfg
        counts = self._counts(Y, Z, valid) if counts is None else counts
        nb = counts.size
        half = cfg.mode_smooth_bins
        tri = (half + 1 - np.abs(np.arange(-half, half + 1))).astype(F32)
        hs = np.convolve(counts, tri, mode="same").astype(F32) if half > 0 else counts
        left = np.concatenate([[F32(0)], hs[:-1]])
        right = np.concatenate([hs[1:], [F32(0)]])
        cand = (hs > left) & (hs >= right) & (hs >= F32(cfg.mode_min_frac) * hs.max()) & (hs > 0)
        idx = np.flatnonzero(cand)
        if idx.size:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")              # zero-prominence plateaus
                prom = peak_prominences(hs.astype(np.float64), idx)[0]
            idx = idx[prom >= F32(cfg.mode_min_prominence) * hs[idx]]
        if not idx.size:
            return F32(np.nan)
        i = idx[0]
        k = np.arange(nb)
        w = np.where(np.abs(k - i) <= half, counts, F32(0))
        centre = (k.astype(F32) + F32(0.5)) * F32(cfg.mode_bin_m)
        return F32(np.sum(w * centre, dtype=F32) / max(np.sum(w, dtype=F32), F32(1)))

    def _front_row_radial(self, Y, Z, valid):
        R = Z * Z + (self.c["mast_height_m"] - Y) ** 2
        Rm = np.where(valid, R, np.inf)
        rmin = Rm.min(axis=0)
        hit = valid & (R == rmin[None, :])
        zc = np.where(hit, Z, np.inf).min(axis=0)
        ok = np.isfinite(zc)
        return F32(zc[ok].mean()) if ok.any() else F32(np.nan)

    def contour(self, depth: np.ndarray, z_prior: float = math.nan, spacing_m: float | None = None):
        """(H, W) uint16 depth -> (contour (K,), z_front) on the metric grid.

        ``z_prior``: the session's followed row at this frame (``front_row="session"``;
        NaN: the frame's nearest mode); ``spacing_m``: the band's row spacing."""
        cfg, c = self.cfg, self.c
        if cfg.edge_fattening_px > 0:
            depth = np.where(self._fattened_rim(depth), np.uint16(0), depth)
        valid = depth > 0
        z = depth.astype(F32) * c["depth_scale_m"]
        if cfg.depth_smooth_radius > 0:
            ks = F32(cfg.depth_smooth_k_sigma) * self.noise_1m
            z = self._edge_aware_pass(z, valid, ks * z * z, 0)
            z = self._edge_aware_pass(z, valid, ks * z * z, 1)
        x = z * self.ku[None, :]
        y = z * self.kv[:, None]
        Y = c["mast_height_m"] + y * self.cos - z * self.sin
        Z = y * self.sin + z * self.cos
        if cfg.front_row == "session" and math.isfinite(z_prior):
            zf = self._mode_near(self._counts(Y, Z, valid), z_prior)
        elif cfg.front_row in ("mode", "session"):
            zf = self._front_row_mode(Y, Z, valid)
        elif cfg.front_row == "radial":
            zf = self._front_row_radial(Y, Z, valid)
        else:
            zf = F32(np.nan)
        sp = F32(cfg.row_spacing_m if spacing_m is None else spacing_m)
        mask = valid if cfg.front_row == "none" else \
            valid & (Z >= zf - F32(cfg.band_near_frac) * sp) & (Z <= zf + F32(cfg.band_far_frac) * sp)
        # per-column maximum of Y and X, z at the (first) row of the maximum
        ym = np.where(mask, Y, -np.inf)
        r = np.argmax(ym, axis=0)
        cols = np.arange(ym.shape[1])
        has = mask.any(axis=0)
        ymax = np.where(has, ym[r, cols], np.nan).astype(F32)
        xat = np.where(has, x[r, cols], np.nan).astype(F32)
        zat = np.where(has, z[r, cols], np.nan).astype(F32)
        return self._resample(ymax, xat, F32(0.5) * zat / c["fx"]), zf

    def _resample(self, values, x_m, half_w):
        cfg = self.cfg
        x0, step, size = F32(self.grid[0]), F32(cfg.grid_step_m), cfg.grid_size
        ok = np.isfinite(values) & np.isfinite(x_m)
        with np.errstate(invalid="ignore"):
            lo = np.ceil((x_m - half_w - x0) / step)
            hi = np.floor((x_m + half_w - x0) / step)
            nearest = np.round((x_m - x0) / step)
        empty = hi < lo
        lo = np.where(empty, nearest, lo)
        hi = np.where(empty, nearest, hi)
        out = np.full(size, -np.inf, F32)
        for j in range(cfg.grid_max_span):
            kk = lo + j
            with np.errstate(invalid="ignore"):
                take = ok & (kk <= hi) & (kk >= 0) & (kk < size)
            np.maximum.at(out, kk[take].astype(np.int64), values[take])
        return np.where(np.isneginf(out), F32(np.nan), out).astype(F32)

    # ---- 1-D stages ---------------------------------------------------------------------
    def smooth(self, contour):
        med = _odd_window_median(contour, self.n_med)
        return med, _hamming(med, self.n_ham)

    def shift(self, prev, cur) -> float:
        """Registration shift (samples) by a Python loop over candidate shifts."""
        return _shift_samples(prev, cur, self.S, self.m0, self.M, self.min_overlap)

    def process(self, depth: np.ndarray, plot: int, z_prior: float = math.nan,
                spacing_m: float | None = None) -> DepthFrame:
        """One (H, W) uint16 frame of plot ``plot`` (-1 = alley) through method 1
        (``z_prior``, ``spacing_m``: see :meth:`contour`)."""
        cfg = self.cfg
        contour, zf = self.contour(depth, z_prior, spacing_m)
        med, sm = self.smooth(contour)
        pos = self.grid
        s = self.shift(self.prev_smooth, sm) if self.has_prev else math.nan
        shift_any = s * cfg.grid_step_m
        same = self.has_prev and self.prev_plot == plot and plot >= 0
        shift_m = shift_any if same else math.nan
        if np.isfinite(shift_any) and shift_any != 0:
            self.direction = F32(np.sign(shift_any))
        step = abs(shift_any) if np.isfinite(shift_any) else 0.0
        self.travel = F32(self.travel + step) if same else F32(0.0)
        pk_all = local_peaks(sm, self.L, cfg.peak_plateaus)
        pk = pk_all
        if cfg.frame_strip == "travel":
            with np.errstate(invalid="ignore"):
                pk = pk & (np.abs(pos) <= 0.5 * abs(shift_any))
        hts, xs = [], []
        ref = mad = math.nan
        nref = 0
        if cfg.outlier_z > 0:
            D = cfg.outlier_window_m
            u = pos * self.direction
            lo, hi = -min(float(self.travel), D), max(D - float(self.travel), 0.0)
            win = pk_all & (u >= lo) & (u <= hi)
            nref = int(win.sum())
            ref = _median(med[win])
            mad = _median(np.abs(med[win] - ref))
        for i in np.flatnonzero(pk):                       # a Python loop over peaks
            if cfg.outlier_z > 0 and nref >= cfg.outlier_min_ref:
                scale = max(mad, cfg.outlier_mad_floor * ref)
                z = 0.6745 * abs(float(med[i]) - ref) / scale if scale > 0 else math.inf
                if not z <= cfg.outlier_z:
                    continue
            if len(hts) < cfg.max_peaks:
                hts.append(med[i])
                xs.append(pos[i])
        self.prev_smooth, self.prev_plot, self.has_prev = sm, int(plot), True
        return DepthFrame(contour, med, sm, np.asarray(hts, F32), np.asarray(xs, F32),
                          shift_m, float(zf))


class RegisteredPlot(NamedTuple):
    plant_height_m: np.ndarray
    plant_x_m: np.ndarray
    plant_count: int


def _stitch(values, start, length):
    f, k = values.shape
    idx = (start[:, None] + np.arange(k)[None, :]).ravel()
    v = values.ravel()
    ok = np.isfinite(v) & (idx >= 0) & (idx < length)
    s = np.bincount(idx[ok], weights=v[ok], minlength=length)
    n = np.bincount(idx[ok], minlength=length)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
    return mean.astype(F32), n


def _cluster_plants(pos, height, valid, coverage, *, radius, min_support, length):
    """Registered peaks of all frames clustered into plants (Python loop over clusters)."""
    G, R = int(length), int(radius)
    ok = valid & np.isfinite(pos) & np.isfinite(height)
    b = np.round(np.where(ok, pos, -1.0))
    ok &= (b >= 0) & (b < G)
    bi = b[ok].astype(np.int64)
    c = np.bincount(bi, minlength=G).astype(np.float64)
    hw = max(R // 2, 1)
    tri = (hw + 1 - np.abs(np.arange(-hw, hw + 1))).astype(np.float64)
    dens = np.convolve(c, tri, mode="same")
    from numpy.lib.stride_tricks import sliding_window_view
    pad = np.concatenate([np.full(R, -np.inf), dens, np.full(R, -np.inf)])
    wmax = sliding_window_view(pad, R).max(axis=-1)
    left, right = wmax[:G], wmax[R + 1:R + 1 + G]
    centres = np.flatnonzero((dens > 0) & (dens > left) & (dens >= right))
    out_h, out_x = [], []
    if not centres.size:
        return np.zeros(0, F32), np.zeros(0)
    p, hgt = pos[ok], height[ok]
    j = np.searchsorted(centres, bi, side="right")          # centres[j-1] <= bi < centres[j]
    cl = np.where(j > 0, centres[np.maximum(j - 1, 0)], -1)
    jr = np.searchsorted(centres, bi, side="left")          # first centre >= bi
    cr = np.where(jr < centres.size, centres[np.minimum(jr, centres.size - 1)], G)
    dl = np.where(cl >= 0, p - cl, np.inf)
    dr = np.where(cr < G, cr - p, np.inf)
    pick = np.where(dl <= dr, cl, cr)
    near = np.minimum(dl, dr) <= R
    for cidx in centres:                                    # a Python loop over clusters
        sel = near & (pick == cidx)
        n = int(sel.sum())
        if n == 0 or coverage[cidx] <= 0 or n / coverage[cidx] < min_support:
            continue
        hs = np.sort(hgt[sel].astype(F32))
        out_h.append(F32(0.5) * (hs[(n - 1) // 2] + hs[n // 2]))
        out_x.append(float(p[sel].astype(F32).sum(dtype=F32) / F32(n)))
    return np.asarray(out_h, F32), np.asarray(out_x)


def _shift_window(cfg: DepthConfig) -> tuple[int, int, int, int]:
    """The shift search's ``(max shift S, middle start m0, middle length M, fewest finite
    pairs)`` on the metric grid (samples)."""
    k = cfg.grid_size
    half = cfg.samples("middle_half")
    m0 = max(k // 2 - half, 0)
    M = min(2 * half + 1, k - m0)
    return cfg.samples("max_shift"), m0, M, max(int(math.ceil(cfg.reg_min_overlap * M)), 1)


def _shift_samples(prev, cur, S: int, m0: int, M: int, min_overlap: int) -> float:
    """Registration shift (samples) of ``cur`` onto ``prev`` by a Python loop over candidate
    shifts ``-S..S`` (masked mean L1 over ``prev[m0:m0 + M]``, equiangular refinement)."""
    ref = prev[m0:m0 + M]
    pad = np.concatenate([np.full(S, np.nan, F32), cur, np.full(S, np.nan, F32)])
    losses = np.full(2 * S + 1, np.inf, F32)
    for j, s in enumerate(range(-S, S + 1)):
        win = pad[m0 - s + S:m0 - s + S + M]
        ok = np.isfinite(win) & np.isfinite(ref)
        n = int(ok.sum())
        if n >= min_overlap:
            losses[j] = np.abs(win[ok] - ref[ok]).sum(dtype=F32) / F32(n)
    j = int(np.argmin(losses))
    best = losses[j]
    if not np.isfinite(best):
        return math.nan
    shift = float(j - S)
    if S > 0 and 0 < j < 2 * S and np.isfinite(losses[j - 1]) and np.isfinite(losses[j + 1]):
        lm, lp = losses[j - 1], losses[j + 1]
        den = 2.0 * (max(lm, lp) - best)
        if den > 0:
            shift += float(np.clip((lm - lp) / den, -0.5, 0.5))
    return shift


def _run_offsets(frames: list[DepthFrame], *, cfg: DepthConfig) -> tuple[np.ndarray, float]:
    """A run's camera offsets and median travel (mirrors ``depth_plots.run_offsets``): the
    chain of shifts, and with ``cfg.reg_baseline_m`` the frame pairs about that far apart,
    by dense least squares."""
    sh = np.array([f.shift_m for f in frames], np.float64)
    steps = sh[1:].copy()
    fin = np.isfinite(steps)
    moving = steps[fin & (np.abs(np.nan_to_num(steps)) >= STANDING_STEP_M)]   # stops out
    med = float(np.median(moving if moving.size else steps[fin])) if fin.any() else 0.0
    steps[~fin] = med
    offset = np.concatenate([[0.0], np.cumsum(steps)])
    travel = abs(med)
    n = len(frames)
    if cfg.reg_baseline_m <= 0 or travel <= 0 or n < 3 or n > BASELINE_MAX_FRAMES:
        return offset, travel
    lag = int(min(n - 1, math.floor(cfg.reg_baseline_m / travel + 1e-9)))
    if lag < 2:
        return offset, travel
    S, m0, M, mo = _shift_window(cfg)
    rows, rhs, wts = [], [], []
    for a in range(n - 1):                                  # a Python loop over pairs
        rows.append((a, a + 1))
        rhs.append(steps[a])
        wts.append(1.0 if fin[a] else MISSING_WEIGHT)
    for a in range(n - lag):
        d = _shift_samples(frames[a].smooth, frames[a + lag].smooth, S, m0, M,
                           mo) * cfg.grid_step_m
        if np.isfinite(d) and abs(d - (offset[a + lag] - offset[a])) <= BASELINE_GATE_M:
            rows.append((a, a + lag))
            rhs.append(d)
            wts.append(1.0)
    A = np.zeros((len(rows), n))
    for r, (a, b) in enumerate(rows):
        A[r, b], A[r, a] = 1.0, -1.0
    w = np.sqrt(np.asarray(wts))
    x = np.linalg.lstsq(A[:, 1:] * w[:, None], np.asarray(rhs) * w, rcond=None)[0]
    return np.concatenate([[0.0], x]), travel


def register_plot(frames: list[DepthFrame], *, cfg: DepthConfig) -> RegisteredPlot:
    """Method 2 for one contiguous run of frames of one plot (mirrors the pipeline's)."""
    k = cfg.grid_size
    med = np.stack([f.med for f in frames])
    sm = np.stack([f.smooth for f in frames])
    offset, travel = _run_offsets(frames, cfg=cfg)
    step = cfg.grid_step_m
    x_first = float(metric_grid(cfg)[0])
    rel = np.round(offset / step).astype(np.int64)
    g_lo = int(rel.min())
    start = rel - g_lo
    G = int(start.max()) + k + 1
    gmed, gcount = _stitch(med, start, G)
    origin = x_first + g_lo * step
    lo_m = float(offset.min()) - travel / 2
    hi_m = float(offset.max()) + travel / 2
    L = cfg.samples("peak")
    if cfg.reg_peak_frac > 0:       # a peak dominates reg_peak_frac of a plant spacing
        L = max(L, int(round(cfg.reg_peak_frac * cfg.plant_spacing_m / step)))
    if cfg.registered_estimator == "global":
        gsm, _ = _stitch(sm, start, G)
        gpos = (origin + np.arange(G) * step).astype(F32)
        sel = local_peaks(gsm, L, cfg.peak_plateaus) & (gpos >= lo_m) & (gpos <= hi_m)
        h, x = gmed[sel], gpos[sel].astype(np.float64)
    else:
        fpk = np.stack([local_peaks(s, L, cfg.peak_plateaus) for s in sm])
        fpos = (np.arange(k)[None, :] + start[:, None]).astype(np.float64)
        radius = max(int(round(cfg.cluster_radius_frac * cfg.plant_spacing_m / step)), 1)
        h, pc = _cluster_plants(fpos.ravel(), med.ravel(), fpk.ravel(), gcount, radius=radius,
                                min_support=cfg.cluster_min_support, length=G)
        x = origin + pc * step
        keep = (x >= lo_m) & (x <= hi_m)
        h, x = h[keep], x[keep]
    if cfg.outlier_z > 0 and h.size >= 3:
        m = np.median(h)
        mad = np.median(np.abs(h - m))
        if mad > 0:
            keep = 0.6745 * np.abs(h - m) / mad <= cfg.outlier_z
            h, x = h[keep], x[keep]
    return RegisteredPlot(h.astype(F32), x.astype(F32), int(h.size))


def plot_runs(plot_index: np.ndarray) -> list[tuple[int, int, int]]:
    """Contiguous runs ``(plot, start, stop)`` of frames of one plot (alleys excluded)."""
    pi = np.asarray(plot_index)
    edges = np.flatnonzero(np.diff(pi)) + 1
    bounds = np.concatenate([[0], edges, [pi.size]])
    return [(int(pi[a]), int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])
            if b > a and pi[a] >= 0]


def depth_plot_samples(frames: list[DepthFrame], plot_index: np.ndarray, *,
                       cfg: DepthConfig) -> dict[str, dict[int, np.ndarray]]:
    """Per-plot height samples of both depth methods, as the engine aggregates them.

    Returns:
      ``{"frames": {plot: peak heights}, "registered": {plot: plant heights}}``.
    """
    pi = np.asarray(plot_index)
    out = {"frames": {}, "registered": {}}
    for p in np.unique(pi[pi >= 0]):
        idx = np.flatnonzero(pi == p)
        out["frames"][int(p)] = np.concatenate([frames[i].peak_height_m for i in idx] or
                                               [np.zeros(0, F32)])
    for p, a, b in plot_runs(pi):
        res = register_plot(frames[a:b], cfg=cfg)
        prev = out["registered"].get(p, np.zeros(0, F32))
        out["registered"][p] = np.concatenate([prev, res.plant_height_m])
    return out
