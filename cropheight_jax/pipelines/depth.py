"""Top-down depth pipeline (seed method 2): height contours, per-frame peaks, registration.

Per frame (one jitted step per batch, :func:`process_batch`):

1. deproject the depth image (0 = no measurement, masked out of every stage);
2. transform to the robot frame (X along travel, Y height, Z towards the rows);
3. keep the front row: a band of Z around the front row's distance Z_fr
   (``cfg.front_row``: nearest dense Z mode by default, the paper's radial rule,
   or none), optionally narrowed around the plants' line (``cfg.row_line_half_m``);
4. height contour: per-column max of Y over kept pixels, NaN where a column has
   none; on the default metric grid the columns are resampled onto
   ``cfg.grid_size`` samples of ``cfg.grid_step_m`` along X, centred on the camera;
5. method 1: median filter, Hamming smoothing, peaks larger than their ±L
   neighbours (ends ignored), heights read on the median-filtered contour;
6. the shift (m) from the previous valid frame of the same plot, by the masked
   L1 shift search over the middle range (all candidate shifts at once).

Per plot (:func:`register_plot`, called by the engine once per contiguous run of
frames of a plot): cumulative offsets, a global contour (overlaps averaged) and
the plants, either as the global contour's peaks (the paper, ``"global"``) or as
clusters of the registered peaks of all frames (``"clusters"``, the default);
then the plants hidden in the profile (under a taller neighbour) are inferred
from the gaps between the plants seen and the plant spacing, and counted
(``cfg.hidden_plants``), and the plot mean is the censored-normal
maximum-likelihood mean of the plants seen and the hidden ones, each bounded
above by the contour over it (``cfg.registered_mean``).

Method 1's plot mean (:func:`frames_plot`, per run of frames of a plot, from
the per-frame outputs): the frames' peaks at their registered positions, the
plants hidden in the gaps between them (same gap rule), each bounded above by
the nearest frame's median-filtered contour, and the censored-normal mean
(``cfg.frames_mean``); the peak heights stay the method's samples.

Sign of shifts: ``shift_m > 0`` when the camera moved towards +X between the
two frames; the registered position of a sample at X in frame f is
``X + offset_f`` with ``offset_f`` the cumulative shift since the run's first
frame (whose camera is at 0).

References: Jin, Kohavi, Ji & Zakhor, "Top Down Approach to Height Histogram
Estimation of Biomass Sorghum in the Field", IS&T Electronic Imaging 2018.
"""
from __future__ import annotations

import functools
import math
from typing import Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.io.errors import CropHeightError
from cropheight_jax.kernels import censored, contours, geometry, peaks, registration, signal1d
from cropheight_jax.pipelines.frame_map import FRAME_MAPS, check_frame_map  # noqa: F401


class DepthCalib(NamedTuple):
    """Calibration of a depth session: float32 scalars, traced (no recompile per session).

    The fields are the depth calibration attributes of SEASON_FORMAT.md
    (``io.season.CALIBRATION_ATTRS["depth"]``, the same names; a test holds them equal).
    """
    fx: jnp.ndarray
    fy: jnp.ndarray
    cx: jnp.ndarray
    cy: jnp.ndarray
    depth_scale_m: jnp.ndarray
    camera_pitch_deg: jnp.ndarray
    mast_height_m: jnp.ndarray

    @classmethod
    def from_attrs(cls, mapping: Mapping[str, float], *, source: str | None = None) -> "DepthCalib":
        """Builds the calibration from a session's attributes (SEASON_FORMAT names).

        Raises:
          CropHeightError: a key is missing or not a finite number.
        """
        vals = {}
        for k in cls._fields:
            if k not in mapping:
                raise CropHeightError(f"missing depth calibration attribute {k!r} "
                                      f"(expected {', '.join(cls._fields)})", file=source)
            try:
                v = float(np.asarray(mapping[k]).reshape(()))
            except (TypeError, ValueError):
                raise CropHeightError(f"depth calibration attribute {k!r} must be a number, "
                                      f"got {mapping[k]!r}", file=source) from None
            if not math.isfinite(v):
                raise CropHeightError(f"depth calibration attribute {k!r} must be finite, "
                                      f"got {v}", file=source)
            vals[k] = jnp.float32(v)
        if not (vals["fx"] > 0 and vals["fy"] > 0 and vals["depth_scale_m"] > 0):
            raise CropHeightError("fx, fy and depth_scale_m must be > 0", file=source)
        return cls(**vals)


class DepthState(NamedTuple):
    """Carried between batches: the last valid frame's smoothed contour and plot.

    Attributes:
      prev_smooth: (K,) float32 smoothed contour of the last valid frame (NaN if none).
      prev_plot: () int32 its plot index.
      has_prev: () bool whether a valid frame was seen.
      plot_travel_m: () float32 travel since the first frame of the current plot run (m).
      direction: () float32 travel direction along X (+1 or -1) from the last shift.
    """
    prev_smooth: jnp.ndarray
    prev_plot: jnp.ndarray
    has_prev: jnp.ndarray
    plot_travel_m: jnp.ndarray
    direction: jnp.ndarray


class DepthFrames(NamedTuple):
    """Per-frame outputs of :func:`process_batch` (NaN for padding frames).

    Attributes:
      contour_m: (B, K) float32 height contour (m), NaN where a sample has no measurement.
      contour_x_m: X (m, relative to the camera) of each sample: (K,) on the
        metric grid, (B, K) on the columns grid (X of each column's highest kept pixel).
      peak_height_m: (B, P) float32 method-1 peak heights, NaN-padded.
      peak_x_m: (B, P) float32 their X (m, relative to the camera).
      shift_m: (B,) float32 registration shift from the previous valid frame of
        the same plot (m, camera travel), NaN if none.
      front_row_z_m: (B,) float32 the front row's distance Z_fr used (NaN if none).
      n_peaks: (B,) int32 peaks found before packing (may exceed P).
    """
    contour_m: jnp.ndarray
    contour_x_m: jnp.ndarray
    peak_height_m: jnp.ndarray
    peak_x_m: jnp.ndarray
    shift_m: jnp.ndarray
    front_row_z_m: jnp.ndarray
    n_peaks: jnp.ndarray


class RegisteredPlot(NamedTuple):
    """Method-2 result for one run of frames of one plot.

    Attributes:
      plant_height_m: (M,) float32 height of each plant seen (resolved on the profile).
      plant_x_m: (M,) float32 its registered position (m along travel from the
        camera of the run's first frame).
      plant_count: M + Q, the plants seen and the hidden ones inferred
        (``DepthConfig.hidden_plants``; Q = 0 when off).
      global_x_m: (G,) float32 positions of the global contour's samples.
      global_contour_m: (G,) float32 the global (stitched, median-filtered) contour.
      estimator: how the plants and the mean were obtained: the
        ``DepthConfig.registered_estimator`` (``"clusters"`` or ``"global"``),
        followed by ``" + hidden plants (spacing S m)"`` and
        ``" + censored mean"`` when those are on (recorded in run.json).
      hidden_x_m: (Q,) float32 inferred positions of the hidden plants.
      hidden_bound_m: (Q,) float32 upper bound of each hidden plant's height:
        the global contour's maximum within half a plant spacing (NaN if none).
      mean_height_m: the run's method-2 mean (:func:`registered_plot_mean`),
        NaN when no plant was seen or when not fitted (``fit_mean=False``).
    """
    plant_height_m: np.ndarray
    plant_x_m: np.ndarray
    plant_count: int
    global_x_m: np.ndarray
    global_contour_m: np.ndarray
    estimator: str
    hidden_x_m: np.ndarray = np.zeros(0, np.float32)
    hidden_bound_m: np.ndarray = np.zeros(0, np.float32)
    mean_height_m: float = math.nan


# ---------------------------------------------------------------------------------------
def contour_length(frame_shape, cfg: DepthConfig) -> int:
    """K, the contour length for frames of ``frame_shape`` (H, W)."""
    return cfg.grid_size if cfg.grid == "metric" else int(frame_shape[1])


def metric_grid(cfg: DepthConfig) -> np.ndarray:
    """(K,) float32 X positions of the metric grid samples, centred on the camera."""
    k = cfg.grid_size
    return ((np.arange(k) - (k - 1) / 2.0) * cfg.grid_step_m).astype(np.float32)


def init_state(frame_shape, *, cfg: DepthConfig) -> DepthState:
    """The state before a session's first batch.

    Args:
      frame_shape: (H, W) of the depth frames.
      cfg: the method's config.
    """
    k = contour_length(frame_shape, cfg)
    nan = jnp.full((k,), jnp.nan, jnp.float32)
    return DepthState(nan, jnp.int32(-1), jnp.bool_(False), jnp.float32(0.0), jnp.float32(1.0))


class FramePlanes(NamedTuple):
    """Per-pixel planes of one depth frame (stages 1-3).

    Attributes:
      X, Y, Z: (H, W) float32 robot-frame coordinates (m): along travel, height
        above ground, horizontal distance towards the rows.
      z: (H, W) float32 depth along the optical axis after noise reduction (m).
      valid: (H, W) bool, pixels with a measurement.
      z_front: () float32 Z of the front (measured) row, NaN for ``front_row="none"``.
      kept: (H, W) bool, pixels inside the front-row band (= valid when unfiltered).
    """
    X: jnp.ndarray
    Y: jnp.ndarray
    Z: jnp.ndarray
    z: jnp.ndarray
    valid: jnp.ndarray
    z_front: jnp.ndarray
    kept: jnp.ndarray


def frame_planes(depth: jnp.ndarray, calib: DepthCalib, *, cfg: DepthConfig) -> FramePlanes:
    """Deprojection, robot-frame transform and front-row filter of one frame.

    Args:
      depth: (H, W) uint16.
      calib: the session's calibration.
      cfg: static config.

    Returns:
      :class:`FramePlanes`.
    """
    x, y, z, valid = geometry.deproject(depth, calib.fx, calib.fy, calib.cx, calib.cy,
                                        calib.depth_scale_m)
    if cfg.depth_smooth_radius > 0:
        noise_1m = cfg.disparity_noise_px / (calib.fx * cfg.stereo_baseline_m)
        z = geometry.edge_aware_mean(z, valid, noise_1m, radius=cfg.depth_smooth_radius,
                                     k_sigma=cfg.depth_smooth_k_sigma)
        x, y = geometry.camera_xy(z, calib.fx, calib.fy, calib.cx, calib.cy)
    X, Y, Z = geometry.to_robot_frame(x, y, z, calib.camera_pitch_deg, calib.mast_height_m)
    if cfg.front_row == "mode":
        zf = geometry.front_row_mode(Y, Z, valid, bin_m=cfg.mode_bin_m, z_max_m=cfg.max_range_m,
                                     ground_m=cfg.ground_clearance_m, min_frac=cfg.mode_min_frac,
                                     min_prominence=cfg.mode_min_prominence,
                                     smooth_bins=cfg.mode_smooth_bins, stride=cfg.mode_stride)
    elif cfg.front_row == "radial":
        R = geometry.radial_image(Y, Z, calib.mast_height_m)
        zf = geometry.front_row_radial(R, Z, valid)
    else:
        zf = jnp.float32(jnp.nan)
    if cfg.front_row == "none":
        mask = valid
    else:
        mask = geometry.band_mask(Z, valid, zf, near_m=cfg.band_near_m, far_m=cfg.band_far_m)
        if cfg.row_line_half_m > 0:
            zf = row_line(Y, Z, mask)
            mask = geometry.band_mask(Z, valid, zf, near_m=cfg.row_line_half_m,
                                      far_m=cfg.row_line_half_m)
    return FramePlanes(X, Y, Z, z, valid, jnp.asarray(zf, jnp.float32), mask)


def _nan_median(v: jnp.ndarray) -> jnp.ndarray:
    """Median of the finite entries of a 1-D array (NaN if none)."""
    return contours.masked_median(v, ~jnp.isnan(v))


def row_line(Y: jnp.ndarray, Z: jnp.ndarray, mask: jnp.ndarray) -> jnp.ndarray:
    """Z of the front row's plant line: the median Z of the highest column tops.

    The tops of the columns (per-column max of Y over ``mask``) whose height is
    at least the median top are mostly panicle apexes, which stand over the
    stalks; their median Z is the line the stalks stand on (the histogram mode
    of all pixels lies a few cm in front of it: the camera sees the near sides
    of the plants, and leaves in front).

    Args:
      Y, Z: (H, W) float32 robot-frame planes.
      mask: (H, W) bool, the front-row band.

    Returns:
      () float32, NaN when no column has a pixel.
    """
    top, zat = geometry.column_max(Y, mask, Z)
    high = top >= _nan_median(top)
    return _nan_median(jnp.where(high, zat, jnp.nan))


def frame_contour(depth: jnp.ndarray, calib: DepthCalib, *, cfg: DepthConfig):
    """One depth frame to its height contour (stage 4: per-column max of Y).

    Args:
      depth: (H, W) uint16.
      calib: the session's calibration.
      cfg: static config.

    Returns:
      (contour (K,), contour_x (K,), z_front ()) float32.
    """
    X, Y, _, z, _, zf, mask = frame_planes(depth, calib, cfg=cfg)
    if cfg.grid == "metric":
        ymax, xat, zat = geometry.column_max(Y, mask, X, z)
        grid = metric_grid(cfg)
        contour = geometry.grid_resample(ymax, xat, 0.5 * zat / calib.fx, x0_m=float(grid[0]),
                                         step_m=cfg.grid_step_m, size=cfg.grid_size,
                                         max_span=cfg.grid_max_span)
        return contour, jnp.asarray(grid), zf
    ymax, xat = geometry.column_max(Y, mask, X)
    return ymax, xat, zf


def smooth_contours(contour: jnp.ndarray, *, cfg: DepthConfig):
    """Median-filtered and Hamming-smoothed contours, (..., K) each."""
    med = signal1d.median_filter(contour, size=cfg.samples("median"))
    return med, signal1d.hamming_smooth(med, size=cfg.samples("hamming"))


def sample_step(contour_x: jnp.ndarray, *, cfg: DepthConfig) -> jnp.ndarray:
    """Metres per contour sample: the grid step, or the mean column spacing of a frame.

    Args:
      contour_x: (..., K) sample positions (columns grid: NaN where missing).

    Returns:
      (...) float32.
    """
    if cfg.grid == "metric":
        return jnp.full(contour_x.shape[:-1], cfg.grid_step_m, jnp.float32)
    k = contour_x.shape[-1]
    idx = jnp.arange(k)
    fin = ~jnp.isnan(contour_x)
    i0 = jnp.min(jnp.where(fin, idx, k), axis=-1)
    i1 = jnp.max(jnp.where(fin, idx, -1), axis=-1)
    x0 = jnp.take_along_axis(contour_x, jnp.clip(i0, 0, k - 1)[..., None], axis=-1)[..., 0]
    x1 = jnp.take_along_axis(contour_x, jnp.clip(i1, 0, k - 1)[..., None], axis=-1)[..., 0]
    step = (x1 - x0) / jnp.maximum(i1 - i0, 1).astype(jnp.float32)
    return jnp.where(i1 > i0, step, jnp.nan)


def _shift_kw(k: int, cfg: DepthConfig) -> dict:
    """Static keywords of the shift search for contours of length k."""
    S = cfg.samples("max_shift")
    if cfg.grid == "metric":
        half = cfg.samples("middle_half")
        m0 = max(k // 2 - half, 0)
        M = min(2 * half + 1, k - m0)
    else:
        M = max(int(round(cfg.reg_middle_frac * k)), 1)
        m0 = (k - M) // 2
    return dict(max_shift=S, middle_start=m0, middle_len=M,
                min_overlap=max(int(math.ceil(cfg.reg_min_overlap * M)), 1))


def _max_peaks(k: int, cfg: DepthConfig) -> int:
    """Most peaks a contour of k samples can hold: two stand more than L samples apart."""
    return -(-k // (cfg.samples("peak") + 1))


def _peak_positions(contour_x: jnp.ndarray, b: int) -> jnp.ndarray:
    return contour_x if contour_x.ndim == 2 else jnp.broadcast_to(contour_x, (b,) +
                                                                   contour_x.shape)


def _plot_travel(state: DepthState, valid, same, shift_any):
    """Travel since the first frame of each frame's plot run, and the travel direction."""
    def step(carry, inp):
        t, d = carry
        v, sm, s = inp
        d_new = jnp.where(jnp.isfinite(s) & (s != 0), jnp.sign(s), d)
        t_new = jnp.where(sm, t + jnp.where(jnp.isfinite(s), jnp.abs(s), 0.0), 0.0)
        t_out = jnp.where(v, t_new, t)
        d_out = jnp.where(v, d_new, d)
        return (t_out, d_out), (t_out, d_out)

    (t_last, d_last), (t, d) = jax.lax.scan(step, (state.plot_travel_m, state.direction),
                                            (valid, same, shift_any))
    return t, d, t_last, d_last


def _process(state: DepthState, depth, valid, plot_index, calib: DepthCalib, *, cfg: DepthConfig,
             frame_map: str):
    B = depth.shape[0]
    one = lambda d: frame_contour(d, calib, cfg=cfg)   # noqa: E731
    contour, cx, zf = jax.vmap(one)(depth) if frame_map == "vmap" else jax.lax.map(one, depth)
    if cfg.grid == "metric":
        cx = cx[0]
    k = contour.shape[-1]
    nanf = jnp.float32(jnp.nan)
    contour = jnp.where(valid[:, None], contour, nanf)
    zf = jnp.where(valid, zf, nanf)
    med, sm = smooth_contours(contour, cfg=cfg)
    pos = _peak_positions(cx, B)
    if cfg.grid == "columns":
        pos = jnp.where(valid[:, None], pos, nanf)

    # previous valid frame of every frame (in this batch, else the carried state)
    idx = jnp.arange(B, dtype=jnp.int32)
    last = jax.lax.cummax(jnp.where(valid, idx, -1), axis=0)
    before = jnp.concatenate([jnp.full((1,), -1, jnp.int32), last[:-1]])
    inb = before >= 0
    j = jnp.maximum(before, 0)
    prev_sm = jnp.where(inb[:, None], sm[j], state.prev_smooth[None, :])
    prev_plot = jnp.where(inb, plot_index[j], state.prev_plot)
    has_prev = inb | state.has_prev
    kw = _shift_kw(k, cfg)
    s, _ = jax.vmap(functools.partial(registration.shift_search, **kw))(prev_sm, sm)
    step = sample_step(pos, cfg=cfg)
    shift_any = jnp.where(valid & has_prev, s * step, nanf)      # travel, any plot
    same = valid & has_prev & (prev_plot == plot_index) & (plot_index >= 0)
    shift_m = jnp.where(same, shift_any, nanf)
    travel, direction, t_last, d_last = _plot_travel(state, valid, same, shift_any)

    # method 1: peaks of the smoothed contour, heights on the median-filtered one
    pk_all = peaks.local_peaks(sm, half_window=cfg.samples("peak"),
                                 plateaus=cfg.peak_plateaus)
    pk = pk_all
    if cfg.frame_strip == "travel":
        half = 0.5 * jnp.abs(shift_any)
        pk = pk & (jnp.abs(pos) <= half[:, None])                # NaN half keeps nothing
    if cfg.outlier_z > 0:
        # reference: peaks of this frame over the last outlier_window_m of its own plot
        # (behind the camera), completed ahead of the camera early in a plot
        D = cfg.outlier_window_m
        u = pos * direction[:, None]
        lo = -jnp.minimum(travel, D)
        hi = jnp.maximum(D - travel, 0.0)
        win = pk_all & (u >= lo[:, None]) & (u <= hi[:, None])
        # peaks stand more than L samples apart: pack them, then sort only those (their
        # median heights are finite: a peak of the smoothed contour has a finite median)
        vals = jax.vmap(functools.partial(peaks.pack_peaks, max_peaks=_max_peaks(k, cfg)))(
            win, med, med)[0]
        have = ~jnp.isnan(vals)
        ref, n = contours.masked_median(vals, have), jnp.sum(have, axis=-1)
        mad = contours.masked_median(jnp.abs(vals - ref[:, None]), have)
        scale = jnp.maximum(mad, cfg.outlier_mad_floor * ref)
        zscore = 0.6745 * jnp.abs(med - ref[:, None]) / scale[:, None]
        # not "zscore <= z": with a zero scale (outlier_mad_floor = 0) 0/0 keeps the peak
        ok = (n < cfg.outlier_min_ref)[:, None] | ~(zscore > cfg.outlier_z)
        pk = pk & ok
    ph, px, npk = jax.vmap(functools.partial(peaks.pack_peaks, max_peaks=cfg.max_peaks))(
        pk, med, pos)

    # carry the last valid frame
    any_valid = jnp.any(valid)
    jl = jnp.maximum(last[-1], 0)
    new_state = DepthState(
        prev_smooth=jnp.where(any_valid, sm[jl], state.prev_smooth),
        prev_plot=jnp.where(any_valid, plot_index[jl], state.prev_plot),
        has_prev=any_valid | state.has_prev,
        plot_travel_m=t_last, direction=d_last)
    out = DepthFrames(contour_m=contour, contour_x_m=cx if cfg.grid == "metric" else pos,
                      peak_height_m=ph, peak_x_m=px, shift_m=shift_m, front_row_z_m=zf,
                      n_peaks=jnp.where(valid, npk, 0))
    return new_state, out


@functools.partial(jax.jit, static_argnames=("cfg", "frame_map"))
def process_batch(state: DepthState, depth, valid, plot_index, calib: DepthCalib, *,
                  cfg: DepthConfig, frame_map: str = "map") -> tuple[DepthState, DepthFrames]:
    """One fixed-shape batch of depth frames through the pipeline (jitted, cfg static).

    Args:
      state: from :func:`init_state` or the previous call.
      depth: (B, H, W) uint16 depth frames.
      valid: (B,) bool, False for padding frames (they do not change the state
        and their outputs are NaN).
      plot_index: (B,) int32 plot of each frame (-1 = none).
      calib: the session's :class:`DepthCalib` (traced).
      cfg: the method's config (static).
      frame_map: one of :data:`~cropheight_jax.pipelines.frame_map.FRAME_MAPS`
        (static): ``"map"`` (default) or ``"vmap"`` for a batch sharded over
        several devices. Same results.

    Returns:
      (new state, :class:`DepthFrames`). Results do not depend on how a session
      is split into batches.

    Jitted as a whole (NumPy batches go to the compiled call as they are: an
    eager ``jnp.asarray`` outside it cost a dispatch, and on CPU a copy, per batch).
    """
    check_frame_map(frame_map)
    return _process(state, jnp.asarray(depth), jnp.asarray(valid, bool),
                    jnp.asarray(plot_index, jnp.int32), calib, cfg=cfg, frame_map=frame_map)


# ---------------------------------------------------------------------------------------
def _bucket(n: int, lo: int = 8) -> int:
    b = lo
    while b < n:
        b *= 2
    return b


@functools.partial(jax.jit, static_argnames=("cfg", "G", "radius"))
def _register(contour, start, *, cfg: DepthConfig, G: int,
              radius: int):
    """Jitted core of :func:`register_plot` (frames padded to a bucket with NaN rows).

    Returns ``(gmed, gpk, clusters)``: the global median contour, and the
    estimator's result only (``gpk`` for ``"global"``, ``clusters`` for
    ``"clusters"``, the other None).
    """
    F, k = contour.shape
    med, sm = smooth_contours(contour, cfg=cfg)
    gmed, gcount = registration.stitch(med, start, length=G)
    L = cfg.samples("peak")
    if cfg.registered_estimator == "global":
        gsm, _ = registration.stitch(sm, start, length=G)
        return gmed, peaks.local_peaks(gsm, half_window=L, plateaus=cfg.peak_plateaus), None
    # per-frame peaks at their registered positions, in global samples
    fpk = peaks.local_peaks(sm, half_window=L, plateaus=cfg.peak_plateaus)
    fpos = jnp.arange(k, dtype=jnp.float32)[None, :] + start[:, None].astype(jnp.float32)
    cl = registration.cluster_peaks(fpos.reshape(-1), med.reshape(-1), fpk.reshape(-1),
                                    gcount, radius=radius, min_support=cfg.cluster_min_support,
                                    length=G)
    return gmed, None, cl


def _drop_outliers(h: np.ndarray, x: np.ndarray, *, cfg: DepthConfig):
    """Drops plants whose modified z-score (Iglewicz & Hoaglin) exceeds ``cfg.outlier_z``.

    Method 1's rule (in :func:`_process`, per frame) on a plot's plants: the
    scale is the MAD, at least ``cfg.outlier_mad_floor`` of the median; a zero
    scale keeps every plant; fewer than ``cfg.outlier_min_ref`` plants are kept as
    they are.
    """
    if cfg.outlier_z <= 0 or h.size < max(cfg.outlier_min_ref, 1):
        return h, x
    med = np.median(h)
    scale = max(float(np.median(np.abs(h - med))), cfg.outlier_mad_floor * float(med))
    if not scale > 0:
        return h, x
    keep = ~(0.6745 * np.abs(h - med) / scale > cfg.outlier_z)
    return h[keep], x[keep]


def hidden_plant_positions(plant_x_m, *, spacing_m: float, lo_m: float = -np.inf,
                           hi_m: float = np.inf) -> np.ndarray:
    """Positions of the plants hidden between (and beyond) the plants seen along a row.

    A gap ``d`` between consecutive plants holds ``round(d / spacing_m) - 1``
    plants, evenly spread; the stretch from ``lo_m`` to the first plant holds
    ``round(d / spacing_m - 1/2)`` (the first plant of a regular row lies half
    a spacing in), spaced ``spacing_m`` back from it, and likewise after the
    last plant up to ``hi_m`` (infinite ends: none).

    Args:
      plant_x_m: (M,) positions of the plants seen (any order).
      spacing_m: the row's plant spacing (m, > 0).
      lo_m, hi_m: ends of the stretch of row the plants belong to.

    Returns:
      (Q,) float64 positions, sorted.
    """
    if not spacing_m > 0:
        raise ValueError(f"spacing_m must be > 0, got {spacing_m!r}")
    x = np.sort(np.asarray(plant_x_m, np.float64).reshape(-1))
    if x.size == 0:
        return np.zeros(0)
    d = np.diff(x)
    k = np.maximum(np.rint(d / spacing_m), 1).astype(np.int64)
    gap = np.repeat(np.arange(d.size), k - 1)
    j = np.arange(gap.size) - np.repeat(np.cumsum(k - 1) - (k - 1), k - 1) + 1
    inner = x[gap] + d[gap] * j / k[gap]
    parts = [inner]
    if np.isfinite(lo_m):
        n = max(int(np.rint((x[0] - lo_m) / spacing_m - 0.5)), 0)
        parts.append(x[0] - spacing_m * np.arange(1, n + 1))
    if np.isfinite(hi_m):
        n = max(int(np.rint((hi_m - x[-1]) / spacing_m - 0.5)), 0)
        parts.append(x[-1] + spacing_m * np.arange(1, n + 1))
    return np.sort(np.concatenate(parts))


@jax.jit
def _censored_mean(h, hm, c, cm):
    """Censored-normal ML mean (inputs padded to buckets: one compile per bucket pair)."""
    return censored.censored_normal_mle(h, hm, c, cm)[0]


def censored_mean(observed, bounds) -> float:
    """Censored-normal maximum-likelihood mean of heights seen and hidden ones.

    Args:
      observed: (N,) heights measured (non-finite entries are ignored).
      bounds: (Q,) upper bounds of the hidden heights (non-finite = no bound
        known: ignored).

    Returns:
      The mean (m); NaN when no height was observed.
    """
    h = np.asarray(observed, np.float32).reshape(-1)
    h = h[np.isfinite(h)]
    if h.size == 0:
        return math.nan
    cb = np.asarray(bounds, np.float32).reshape(-1)
    cb = cb[np.isfinite(cb)]
    nh, nc = _bucket(h.size), _bucket(max(cb.size, 1))
    hp = np.zeros(nh, np.float32)
    hp[:h.size] = h
    cp = np.zeros(nc, np.float32)
    cp[:cb.size] = cb
    return float(_censored_mean(hp, np.arange(nh) < h.size, cp, np.arange(nc) < cb.size))


def _row_max(vals: np.ndarray) -> np.ndarray:
    """Max of the finite entries of each row of a (Q, n) array (NaN for a row without)."""
    ok = np.isfinite(vals)
    return np.where(ok.any(axis=1), np.max(np.where(ok, vals, -np.inf), axis=1), np.nan)


def registered_plot_mean(observed, bounds, *, cfg: DepthConfig) -> float:
    """The method-2 plot mean from a plot's plant heights and its hidden plants' bounds.

    Args:
      observed: (N,) the heights of the plants seen (non-finite entries ignored).
      bounds: (Q,) the hidden plants' upper bounds (:attr:`RegisteredPlot.hidden_bound_m`
        of the plot's runs, pooled; non-finite ignored).
      cfg: ``cfg.registered_mean == "censored"`` with ``cfg.hidden_plants``: the
        censored-normal ML mean (:func:`censored_mean`); otherwise the mean of
        the plants seen.

    Returns:
      The mean (m), NaN without a finite height.
    """
    return _plot_mean(observed, bounds, censored=_registered_censored(cfg))


def _registered_censored(cfg: DepthConfig) -> bool:
    """Whether method 2's plot mean is the censored one (it needs the hidden plants)."""
    return cfg.registered_mean == "censored" and cfg.hidden_plants


def _plot_mean(observed, bounds, *, censored: bool) -> float:
    """Censored-normal ML mean of the finite ``observed`` with the hidden plants'
    ``bounds`` (``censored``), else their mean; NaN without a finite height."""
    h = np.asarray(observed, np.float64).reshape(-1)
    h = h[np.isfinite(h)]
    if h.size == 0:
        return math.nan
    return censored_mean(h, bounds) if censored else float(np.mean(h))


def _run_offsets(shift_m, F: int) -> tuple[np.ndarray, float]:
    """Camera offsets (F,) of a run's frames from its first camera, and the median travel.

    ``shift_m[0]`` is ignored; missing shifts are replaced by the run's median
    (constant travel speed; 0 when none is known).
    """
    sh = np.asarray(shift_m, np.float64).reshape(-1)
    if sh.shape != (F,):
        raise ValueError(f"shift_m must be ({F},), got {sh.shape}")
    steps = sh[1:].copy()
    fin = np.isfinite(steps)
    steps[~fin] = float(np.median(steps[fin])) if fin.any() else 0.0
    offset = np.concatenate([[0.0], np.cumsum(steps)])
    travel = abs(float(np.median(steps))) if steps.size else 0.0
    return offset, travel


def _run_stretch(offset: np.ndarray, travel: float) -> tuple[float, float]:
    """The stretch of row a run's cameras passed over: first to last camera ± half a
    travel (infinite when no travel is known: a single frame or no shift)."""
    if travel > 0:
        return float(offset.min()) - travel / 2, float(offset.max()) + travel / 2
    return -np.inf, np.inf


def _run_contours(contour_m, contour_x_m) -> tuple[np.ndarray, np.ndarray]:
    """A run's (F, K) contours and their (F, K) positions ((K,) broadcast), validated."""
    contour = np.asarray(contour_m, np.float32)
    if contour.ndim != 2 or contour.shape[0] < 1:
        raise ValueError(f"contour_m must be (F, K) with F >= 1, got {contour.shape}")
    F, k = contour.shape
    cx = np.asarray(contour_x_m, np.float32)
    if cx.ndim == 1:
        cx = np.broadcast_to(cx, (F, k))
    if cx.shape != (F, k):
        raise ValueError(f"contour_x_m must be ({k},) or ({F}, {k}), got {cx.shape}")
    return contour, cx


def register_plot(contour_m, contour_x_m, shift_m, *, cfg: DepthConfig,
                  fit_mean: bool = True) -> RegisteredPlot:
    """Method 2 for one contiguous run of frames of one plot.

    Args:
      contour_m: (F, K) float32 contours of the run's frames (from :func:`process_batch`).
      contour_x_m: (K,) or (F, K) their sample positions.
      shift_m: (F,) shifts; ``shift_m[0]`` (relative to a frame before the run)
        is ignored and missing shifts (NaN: registration failed) are replaced by
        the run's median shift (constant travel speed; 0 when none is known).
      cfg: the method's config.
      fit_mean: compute the run's ``mean_height_m`` (:func:`registered_plot_mean`);
        False leaves it NaN, for a caller that pools the runs of a plot and fits
        the plot's mean once (the engine).

    Returns:
      :class:`RegisteredPlot`. Plants are restricted to the stretch of row the
      run's cameras passed over (first to last camera, ± half the median travel),
      so plants of neighbouring plots in view are not counted (a run of one frame,
      or with no shift known, keeps every plant in view). Plants whose height is
      an outlier for the plot (``cfg.outlier_z``) are dropped.
    """
    contour, cx = _run_contours(contour_m, contour_x_m)
    F, k = contour.shape
    offset, travel = _run_offsets(shift_m, F)
    if cfg.grid == "metric":
        step = cfg.grid_step_m
        x_first = float(metric_grid(cfg)[0])
    else:   # columns: mean column spacing and the X intercept of column 0
        st = np.asarray(sample_step(jnp.asarray(cx), cfg=cfg))
        st = st[np.isfinite(st)]
        step = float(np.median(st)) if st.size else cfg.grid_step_m
        icp = cx - np.arange(k, dtype=np.float32)[None, :] * step
        x_first = float(np.nanmedian(icp)) if np.isfinite(icp).any() else -(k - 1) / 2 * step
    rel = np.round(offset / step).astype(np.int64)
    g_lo = int(rel.min())
    start = (rel - g_lo).astype(np.int32)
    G = _bucket(int(start.max()) + k + 1, lo=max(k, 8))
    Fb = _bucket(F)
    cpad = np.full((Fb, k), np.nan, np.float32)
    cpad[:F] = contour
    spad = np.zeros(Fb, np.int32)
    spad[:F] = start
    radius = max(int(round(cfg.cluster_radius_frac * cfg.plant_spacing_m / step)), 1)
    gmed, gpk, cl = _register(cpad, spad, cfg=cfg, G=G, radius=radius)
    origin = x_first + g_lo * step          # position of global sample 0
    gpos = (origin + np.arange(G) * step).astype(np.float32)
    gmed = np.asarray(gmed)
    lo_m, hi_m = _run_stretch(offset, travel)
    if cfg.registered_estimator == "global":
        sel = np.asarray(gpk) & (gpos >= lo_m) & (gpos <= hi_m)
        h, x = gmed[sel], gpos[sel]
    else:
        plant, height, pos, _ = (np.asarray(a) for a in cl)
        xm = origin + pos * step
        sel = plant & (xm >= lo_m) & (xm <= hi_m)
        h, x = height[sel], xm[sel]
    h, x = _drop_outliers(h, x, cfg=cfg)
    estimator = cfg.registered_estimator
    hx = np.zeros(0)
    bound = np.zeros(0)
    if cfg.hidden_plants:
        estimator += f" + hidden plants (spacing {cfg.plant_spacing_m:g} m)"
        if h.size:
            hx = hidden_plant_positions(x, spacing_m=cfg.plant_spacing_m, lo_m=lo_m, hi_m=hi_m)
        # upper bound of a hidden apex: the highest contour within half a spacing
        if hx.size:
            r = max(int(round(0.5 * cfg.plant_spacing_m / step)), 0)
            gi = np.rint((hx - origin) / step).astype(np.int64)
            win = gi[:, None] + np.arange(-r, r + 1)[None, :]
            inside = (win >= 0) & (win < G)
            bound = _row_max(np.where(inside, gmed[np.clip(win, 0, G - 1)], np.nan))
    if _registered_censored(cfg):
        estimator += " + censored mean"
    mean = registered_plot_mean(h, bound, cfg=cfg) if fit_mean else math.nan
    return RegisteredPlot(plant_height_m=h.astype(np.float32), plant_x_m=x.astype(np.float32),
                          plant_count=int(h.size + hx.size), global_x_m=gpos,
                          global_contour_m=gmed.astype(np.float32), estimator=estimator,
                          hidden_x_m=hx.astype(np.float32),
                          hidden_bound_m=bound.astype(np.float32), mean_height_m=mean)


# ---------------------------------------------------------------------------------------
class FramesPlot(NamedTuple):
    """Method-1 plot mean inputs for one run of frames of one plot.

    Attributes:
      peak_height_m: (N,) float32 the finite peak heights of the run's frames
        (the method's samples, unchanged).
      peak_x_m: (N,) float32 their registered positions (m along travel from the
        camera of the run's first frame).
      hidden_x_m: (Q,) float32 positions of the plants inferred hidden between
        (and beyond) the peaks, within the run's stretch of row (none with
        ``frames_mean="samples"``).
      hidden_bound_m: (Q,) float32 upper bound of each hidden plant's height:
        the maximum of the median-filtered contour within half a plant spacing
        of its position, in the frame whose camera is nearest (the frame whose
        strip covers it); NaN where that frame has no measurement there.
      mean_height_m: the run's method-1 mean (:func:`frames_plot_mean`), NaN
        without peaks or when not fitted (``fit_mean=False``).
      estimator: :func:`frames_estimator` of the config (recorded in run.json).
    """
    peak_height_m: np.ndarray
    peak_x_m: np.ndarray
    hidden_x_m: np.ndarray
    hidden_bound_m: np.ndarray
    mean_height_m: float
    estimator: str


def frames_estimator(cfg: DepthConfig) -> str:
    """How the method-1 (``frames``) plot mean is computed under ``cfg`` (for run.json)."""
    if cfg.frames_mean == "samples":
        return "samples (mean of the frames' peak heights)"
    return (f"censored (frames' peaks + plants hidden between them, spacing "
            f"{cfg.plant_spacing_m:g} m, bounded by the frames' contours; censored-normal "
            "ML mean)")


def frames_plot_mean(observed, bounds, *, cfg: DepthConfig) -> float:
    """The method-1 plot mean from a plot's peak heights and its hidden plants' bounds.

    Args:
      observed: (N,) the plot's peak heights (non-finite entries ignored).
      bounds: (Q,) the hidden plants' upper bounds (:attr:`FramesPlot.hidden_bound_m`
        of the plot's runs, pooled; non-finite ignored).
      cfg: ``cfg.frames_mean`` picks the estimator: ``"censored"``, the
        censored-normal ML mean (:func:`censored_mean`), or ``"samples"``, the
        peaks' mean (bounds unused).

    Returns:
      The mean (m), NaN without a finite peak height.
    """
    return _plot_mean(observed, bounds, censored=cfg.frames_mean == "censored")


@functools.partial(jax.jit, static_argnames=("cfg",))
def _median_contours(contour, *, cfg: DepthConfig):
    """Median-filtered contours (F, K) (frames padded to a bucket: one compile per bucket)."""
    return signal1d.median_filter(contour, size=cfg.samples("median"))


def frames_plot(peak_height_m, peak_x_m, contour_m, contour_x_m, shift_m, *,
                cfg: DepthConfig, fit_mean: bool = True) -> FramesPlot:
    """Method 1's plot mean for one contiguous run of frames of one plot.

    A frame's peaks are the plants that stand out of its height profile, the
    taller ones: a shorter plant under a taller neighbour's panicle or leaves
    makes no peak, so the peaks' mean is biased upwards. The run's peaks are
    placed at their registered positions (the frame's X plus its camera's
    offset, the cumulative registration shift, as in :func:`register_plot`);
    with the default ``frame_strip="travel"`` the frames' strips tile the row,
    so each stretch of row is looked at by one frame. A gap between
    consecutive peaks holds the plants hidden there
    (:func:`hidden_plant_positions` with ``cfg.plant_spacing_m``, also towards
    the ends of the run's stretch of row); each is bounded above by the
    median-filtered contour over it in the frame whose camera is nearest. The
    peak heights stay the method's samples; only the plot mean uses the
    hidden plants (:func:`frames_plot_mean`, ``cfg.frames_mean``).

    Args:
      peak_height_m: (F, P) the run's peak heights (NaN-padded, from :func:`process_batch`).
      peak_x_m: (F, P) their X (m, relative to each frame's camera).
      contour_m: (F, K) the run's contours.
      contour_x_m: (K,) or (F, K) their sample positions.
      shift_m: (F,) shifts (``shift_m[0]`` ignored, missing ones replaced by
        the run's median, as in :func:`register_plot`).
      cfg: the method's config.
      fit_mean: compute the run's ``mean_height_m`` (:func:`frames_plot_mean`);
        False leaves it NaN (see :func:`register_plot`).

    Returns:
      :class:`FramesPlot`.
    """
    contour, cx = _run_contours(contour_m, contour_x_m)
    F, k = contour.shape
    ph = np.asarray(peak_height_m, np.float32)
    px = np.asarray(peak_x_m, np.float32)
    if ph.ndim != 2 or ph.shape[0] != F or px.shape != ph.shape:
        raise ValueError(f"peak_height_m and peak_x_m must both be ({F}, P), got "
                         f"{ph.shape} and {px.shape}")
    offset, travel = _run_offsets(shift_m, F)
    fin = np.isfinite(ph) & np.isfinite(px)
    h = ph[fin]
    x = (px.astype(np.float64) + offset[:, None])[fin]
    hx = np.zeros(0)
    bound = np.zeros(0)
    if cfg.frames_mean == "censored" and h.size:
        lo_m, hi_m = _run_stretch(offset, travel)
        hx = hidden_plant_positions(x, spacing_m=cfg.plant_spacing_m, lo_m=lo_m, hi_m=hi_m)
        if np.isfinite(lo_m):   # interior gaps beyond the stretch (peaks of a full view)
            hx = hx[(hx >= lo_m) & (hx <= hi_m)]
    if hx.size:
        Fb = _bucket(F)
        cpad = np.full((Fb, k), np.nan, np.float32)
        cpad[:F] = contour
        med = np.asarray(_median_contours(cpad, cfg=cfg))[:F]
        near = np.argmin(np.abs(hx[:, None] - offset[None, :]), axis=1)     # (Q,) frame
        d = cx[near].astype(np.float64) + offset[near, None] - hx[:, None]  # (Q, K)
        bound = _row_max(np.where(np.abs(d) <= 0.5 * cfg.plant_spacing_m + 1e-9, med[near],
                                  np.nan))
    mean = frames_plot_mean(h, bound, cfg=cfg) if fit_mean else math.nan
    return FramesPlot(peak_height_m=h.astype(np.float32), peak_x_m=x.astype(np.float32),
                      hidden_x_m=hx.astype(np.float32), hidden_bound_m=bound.astype(np.float32),
                      mean_height_m=mean, estimator=frames_estimator(cfg))
