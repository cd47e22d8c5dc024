"""Top-down depth pipeline (seed method 2): the jitted per-frame step.

Per frame (one jitted step per batch, :func:`process_batch`):

1. deproject the depth image (0 = no measurement, masked out of every stage);
2. transform to the robot frame (X along travel, Y height, Z towards the rows);
3. keep the front row: a band of Z around the measured row's distance Z_fr
   (``cfg.front_row``: the session's row followed along the pass by default,
   :mod:`cropheight_jax.pipelines.depth_row`; the nearest dense Z mode of each
   frame; the paper's radial rule; or none), optionally narrowed around the
   plants' line (``cfg.row_line_half_m``);
4. height contour: per-column max of Y over kept pixels, NaN where a column has
   none; on the default metric grid the columns are resampled onto
   ``cfg.grid_size`` samples of ``cfg.grid_step_m`` along X, centred on the camera;
5. method 1: median filter, Hamming smoothing, peaks larger than their ±L
   neighbours (ends ignored), heights read on the median-filtered contour;
6. the shift (m) from the previous valid frame of the same plot, by the masked
   L1 shift search over the middle range (all candidate shifts at once).

The per-plot estimators that run on the host after the step (registration,
plant clusters, hidden plants, censored means, QA) are in
:mod:`cropheight_jax.pipelines.depth_plots`; their names are re-exported here.

Sign of shifts: ``shift_m > 0`` when the camera moved towards +X between the
two frames; the registered position of a sample at X in frame f is
``X + offset_f`` with ``offset_f`` the cumulative shift since the run's first
frame (whose camera is at 0).

References: Jin, Kohavi, Ji & Zakhor, "Top Down Approach to Height Histogram
Estimation of Biomass Sorghum in the Field", IS&T Electronic Imaging 2018.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cropheight_jax.config.depth import DepthConfig, step_config
from cropheight_jax.errors import CalibrationError
from cropheight_jax.kernels import contours, geometry, peaks, registration, signal1d
from cropheight_jax.pipelines.frame_map import FRAME_MAPS, check_frame_map  # noqa: F401


#: The optional calibration fields of :class:`DepthCalib` and their value where a session
#: does not give them.
OPTIONAL_CALIB_DEFAULTS = {"camera_roll_deg": 0.0}


class DepthCalib(NamedTuple):
    """Calibration of a depth session: float32 scalars, traced (no recompile per session).

    The fields are the depth calibration attributes of SEASON_FORMAT.md
    (``io.season.CALIBRATION_ATTRS["depth"]``, the same names; a test holds them equal)
    and the optional ``camera_roll_deg`` (``io.season.OPTIONAL_CALIBRATION_ATTRS``; 0 where
    a session does not give it).
    """
    fx: jnp.ndarray
    fy: jnp.ndarray
    cx: jnp.ndarray
    cy: jnp.ndarray
    depth_scale_m: jnp.ndarray
    camera_pitch_deg: jnp.ndarray
    mast_height_m: jnp.ndarray
    camera_roll_deg: jnp.ndarray = jnp.float32(0.0)

    @classmethod
    def from_attrs(cls, mapping: Mapping[str, float], *, source: str | None = None) -> "DepthCalib":
        """Builds the calibration from a session's attributes (SEASON_FORMAT names).

        Raises:
          CalibrationError: a required key is missing or a value is not a finite number,
            or fx, fy or depth_scale_m is not > 0 (a CropHeightError naming ``source``, and
            a ValueError as every invalid input of the pipelines).
        """
        vals = {}
        required = tuple(k for k in cls._fields if k not in OPTIONAL_CALIB_DEFAULTS)
        for k in cls._fields:
            if k not in mapping:
                if k in OPTIONAL_CALIB_DEFAULTS:
                    vals[k] = jnp.float32(OPTIONAL_CALIB_DEFAULTS[k])
                    continue
                raise CalibrationError(f"missing depth calibration attribute {k!r} "
                                       f"(expected {', '.join(required)})", file=source)
            try:
                v = float(np.asarray(mapping[k]).reshape(()))
            except (TypeError, ValueError):
                raise CalibrationError(f"depth calibration attribute {k!r} must be a number, "
                                       f"got {mapping[k]!r}", file=source) from None
            if not math.isfinite(v):
                raise CalibrationError(f"depth calibration attribute {k!r} must be finite, "
                                       f"got {v}", file=source)
            vals[k] = jnp.float32(v)
        if not (vals["fx"] > 0 and vals["fy"] > 0 and vals["depth_scale_m"] > 0):
            raise CalibrationError("fx, fy and depth_scale_m must be > 0", file=source)
        return cls(**vals)


class DepthState(NamedTuple):
    """Carried between batches: the last valid frame's smoothed contour and plot.

    Attributes:
      prev_smooth: (K,) float32 smoothed contour of the last valid frame (NaN if none).
      prev_plot: () int32 its plot index.
      has_prev: () bool whether a valid frame was seen.
      plot_travel_m: () float32 travel since the first frame of the current plot run (m).
      direction: () float32 travel direction along X (+1 or -1) from the last shift.
      valid_frames: () int32 valid frames seen so far (the ground is measured on every
        ``GROUND_EVERY``-th of them, whatever the batches).
    """
    prev_smooth: jnp.ndarray
    prev_plot: jnp.ndarray
    has_prev: jnp.ndarray
    plot_travel_m: jnp.ndarray
    direction: jnp.ndarray
    valid_frames: jnp.ndarray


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
      band_coverage: (B,) float32 fraction of the image columns with a pixel in
        the front-row band (NaN for padding frames).
      contour_z_m: (B, K) float32 robot-frame Z (distance towards the rows, m) of each
        contour sample's highest pixel, NaN where the contour is: a plant's top
        (its panicle) stands over the row line, a leaf's top may stand in front of it.
      ground_level_m: (B,) float32 height of the ground the frame sees in its front-row
        band around its camera above the session's ground plane (m,
        :func:`ground_level`), NaN where it sees none.
      ground_pixels: (B,) float32 the pixels that level took (every
        ``GROUND_STRIDE``-th row and column); NaN on the frames the step does not look
        at the ground on (all but every ``GROUND_EVERY``-th valid frame) and padding frames.
    """
    contour_m: jnp.ndarray
    contour_x_m: jnp.ndarray
    peak_height_m: jnp.ndarray
    peak_x_m: jnp.ndarray
    shift_m: jnp.ndarray
    front_row_z_m: jnp.ndarray
    n_peaks: jnp.ndarray
    band_coverage: jnp.ndarray
    contour_z_m: jnp.ndarray
    ground_level_m: jnp.ndarray
    ground_pixels: jnp.ndarray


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
    return DepthState(nan, jnp.int32(-1), jnp.bool_(False), jnp.float32(0.0), jnp.float32(1.0),
                      jnp.int32(0))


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


class RowPrior(NamedTuple):
    """The session's measured row for a batch (``front_row="session"``), traced.

    Attributes:
      z_m: (B,) float32 the followed row's distance Z at each frame (m); NaN = no
        session estimate (the frame's own nearest mode is used).
      spacing_m: () float32 row spacing the band is scaled by (m).
      noise_1m: () float32 the session's depth noise at 1 m (m,
        :func:`cropheight_jax.pipelines.depth_row.session_noise`); NaN = the config's
        (``disparity_noise_px``, ``stereo_baseline_m``).
    """
    z_m: jnp.ndarray
    spacing_m: jnp.ndarray
    noise_1m: jnp.ndarray = jnp.float32(jnp.nan)


def no_row_prior(batch: int, *, cfg: DepthConfig) -> RowPrior:
    """A :class:`RowPrior` without a session estimate (NaN rows, the config's spacing)."""
    return RowPrior(jnp.full((batch,), jnp.nan, jnp.float32), jnp.float32(cfg.row_spacing_m))


def noise_at_1m(calib: DepthCalib, *, cfg: DepthConfig, noise_1m=jnp.nan) -> jnp.ndarray:
    """() float32 depth noise at 1 m (m) the step smooths with: the config's stereo model
    ``disparity_noise_px / (fx * stereo_baseline_m)``, raised to the session's estimate
    ``noise_1m`` where that is larger (``cfg.depth_noise = "auto"``) or replaced by it
    (``"estimate"``); the model where ``noise_1m`` is not finite."""
    model = jnp.asarray(cfg.disparity_noise_px / (calib.fx * cfg.stereo_baseline_m),
                        jnp.float32)
    est = jnp.asarray(noise_1m, jnp.float32)
    if cfg.depth_noise == "auto":
        est = jnp.maximum(est, model)
    return jnp.where(jnp.isfinite(est) & (est > 0), est, model).astype(jnp.float32)


def drop_fattened_rims(depth: jnp.ndarray, calib: DepthCalib, *, cfg: DepthConfig,
                       noise_1m=jnp.nan) -> jnp.ndarray:
    """Depth with the pixels the sensor's edge fattening added set to 0 (no measurement).

    Args:
      depth: (H, W) or (B, H, W) uint16.
      calib: the session's calibration.
      cfg: static config; ``cfg.edge_fattening_px`` the sensor's fattening (0: ``depth``
        is returned as it is).
      noise_1m: () the session's depth noise at 1 m (m; NaN: the config's,
        :func:`noise_at_1m`), for the discontinuity's noise margin.

    Returns:
      ``depth``'s shape and dtype, the rims of
      :func:`~cropheight_jax.kernels.geometry.fattened_rim` zeroed.
    """
    k = cfg.edge_fattening_px
    if k <= 0:
        return depth
    noise = noise_at_1m(calib, cfg=cfg, noise_1m=noise_1m)
    rim = geometry.fattened_rim(depth, noise, calib.depth_scale_m, k=k)
    return jnp.where(rim, jnp.zeros((), depth.dtype), depth)


def robot_planes(depth: jnp.ndarray, calib: DepthCalib, *, cfg: DepthConfig,
                 noise_1m=jnp.nan):
    """Stages 1-2 of one frame: deprojection, noise reduction, robot-frame transform.

    With ``cfg.edge_fattening_px`` > 0 the pixels the sensor's edge fattening added are
    no measurement (:func:`drop_fattened_rims`).

    Args:
      depth: (H, W) uint16.
      calib: the session's calibration.
      cfg: static config.
      noise_1m: () the session's depth noise at 1 m (m; NaN: the config's,
        :func:`noise_at_1m`).

    Returns:
      (X, Y, Z, z, valid): (H, W) float32 planes (m) and the (H, W) bool valid mask.
    """
    depth = drop_fattened_rims(depth, calib, cfg=cfg, noise_1m=noise_1m)
    x, y, z, valid = geometry.deproject(depth, calib.fx, calib.fy, calib.cx, calib.cy,
                                        calib.depth_scale_m)
    if cfg.depth_smooth_radius > 0:
        noise = noise_at_1m(calib, cfg=cfg, noise_1m=noise_1m)
        z = geometry.edge_aware_mean(z, valid, noise, radius=cfg.depth_smooth_radius,
                                     k_sigma=cfg.depth_smooth_k_sigma)
        x, y = geometry.camera_xy(z, calib.fx, calib.fy, calib.cx, calib.cy)
    X, Y, Z = geometry.to_robot_frame(x, y, z, calib.camera_pitch_deg, calib.mast_height_m,
                                      calib.camera_roll_deg)
    return X, Y, Z, z, valid


def row_histogram(Y: jnp.ndarray, Z: jnp.ndarray, valid: jnp.ndarray, *,
                  cfg: DepthConfig) -> jnp.ndarray:
    """(nb,) float32 histogram of Z over a frame's above-ground pixels (the row modes')."""
    return geometry.z_histogram(Y, Z, valid, bin_m=cfg.mode_bin_m, z_max_m=cfg.max_range_m,
                                ground_m=cfg.ground_clearance_m, stride=cfg.mode_stride)


def _nearest_mode(counts, cfg: DepthConfig):
    return geometry.nearest_mode(counts, bin_m=cfg.mode_bin_m, min_frac=cfg.mode_min_frac,
                                 min_prominence=cfg.mode_min_prominence,
                                 smooth_bins=cfg.mode_smooth_bins)


def frame_planes(depth: jnp.ndarray, calib: DepthCalib, *, cfg: DepthConfig,
                 z_prior=jnp.nan, spacing_m=None, noise_1m=jnp.nan) -> FramePlanes:
    """Deprojection, robot-frame transform and front-row filter of one frame.

    Args:
      depth: (H, W) uint16.
      calib: the session's calibration.
      cfg: static config.
      z_prior: () the session's followed row at this frame (``front_row="session"``;
        NaN: none, the frame's nearest mode is used).
      spacing_m: () row spacing the band is scaled by (default ``cfg.row_spacing_m``).
      noise_1m: () the session's depth noise at 1 m (m; NaN: the config's).

    Returns:
      :class:`FramePlanes`.
    """
    X, Y, Z, z, valid = robot_planes(depth, calib, cfg=cfg, noise_1m=noise_1m)
    spacing = cfg.row_spacing_m if spacing_m is None else spacing_m
    if cfg.front_row in ("session", "mode"):
        counts = row_histogram(Y, Z, valid, cfg=cfg)
        zf = _nearest_mode(counts, cfg)
        if cfg.front_row == "session":
            zn = geometry.mode_near(counts, z_prior, half_m=cfg.row_refine_m,
                                    bin_m=cfg.mode_bin_m, smooth_bins=cfg.mode_smooth_bins)
            zf = jnp.where(jnp.isnan(z_prior), zf, jnp.where(jnp.isnan(zn), z_prior, zn))
    elif cfg.front_row == "radial":
        R = geometry.radial_image(Y, Z, calib.mast_height_m)
        zf = geometry.front_row_radial(R, Z, valid)
    else:
        zf = jnp.float32(jnp.nan)
    if cfg.front_row == "none":
        mask = valid
    else:
        mask = geometry.band_mask(Z, valid, zf, near_m=cfg.band_near_frac * spacing,
                                  far_m=cfg.band_far_frac * spacing)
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


def frame_contour(depth: jnp.ndarray, calib: DepthCalib, *, cfg: DepthConfig,
                  z_prior=jnp.nan, spacing_m=None, noise_1m=jnp.nan, with_ground=True):
    """One depth frame to its height contour (stage 4: per-column max of Y).

    Args:
      depth: (H, W) uint16.
      calib: the session's calibration.
      cfg: static config.
      z_prior, spacing_m, noise_1m: the session's row at this frame and its depth noise
        (see :func:`frame_planes`).
      with_ground: () bool whether to measure the ground under the row (else NaN level and
        NaN pixels; traced: a branch under ``lax.map``, both computed under ``vmap``).

    Returns:
      (contour (K,), contour_x (K,), z_front (), coverage (), contour_z (K,),
      ground (), ground_pixels ()) float32; coverage is the fraction of image columns
      with a pixel in the front-row band, contour_z the robot-frame Z (distance towards
      the rows, m) of each sample's highest pixel (NaN where the contour is), ground the
      height of the ground seen in the band (:func:`ground_level`).
    """
    X, Y, Z, z, _, zf, mask = frame_planes(depth, calib, cfg=cfg, z_prior=z_prior,
                                           spacing_m=spacing_m, noise_1m=noise_1m)
    # Strided before the branch: a cond's operands are materialised whether it is taken
    # or not, and the full planes would otherwise be written out on every frame.
    sub = tuple(a[::GROUND_STRIDE, ::GROUND_STRIDE] for a in (X, Y, Z, mask))
    if with_ground is True:
        ground, npx = ground_level(*sub, zf, cfg=cfg)
    else:
        nan = jnp.float32(jnp.nan)
        ground, npx = jax.lax.cond(jnp.asarray(with_ground, bool),
                                   lambda: ground_level(*sub, zf, cfg=cfg),
                                   lambda: (nan, nan))
    if cfg.grid == "metric":
        ymax, xat, zat, Zat = geometry.column_max(Y, mask, X, z, Z)
        grid = metric_grid(cfg)
        contour, ztop = geometry.grid_resample_at(
            ymax, Zat, xat, 0.5 * zat / calib.fx, x0_m=float(grid[0]),
            step_m=cfg.grid_step_m, size=cfg.grid_size, max_span=cfg.grid_max_span)
        return contour, jnp.asarray(grid), zf, _coverage(ymax), ztop, ground, npx
    ymax, xat, Zat = geometry.column_max(Y, mask, X, Z)
    return ymax, xat, zf, _coverage(ymax), Zat, ground, npx


#: The ground level's height bins and refinement half-width (m) and its pixel stride
#: (:func:`ground_level`): the ground's pixels lie within a few mm of its level (roughness
#: and smoothed depth noise), a frame's band near its camera holds hundreds of them.
GROUND_BIN_M = 0.01
GROUND_REFINE_M = 0.02
GROUND_STRIDE = 4
#: The ground is the lowest layer holding at least this share of the densest layer's pixels
#: in the search range (taken at its fullest bin within GROUND_LAYER_SPAN_M above its first)
#: where the pixel counts dip between the two to GROUND_LAYER_VALLEY of its own: an early
#: crop's low leaves are a denser layer than the soil that shows under them.
GROUND_LAYER_FRAC = 0.2
GROUND_LAYER_SPAN_M = 0.05
GROUND_LAYER_VALLEY = 0.5
#: The step measures the ground on every this-many-th valid frame (the ground under a
#: row changes over metres; a frame's level costs a fifth of the rest of its step).
GROUND_EVERY = 4


def ground_level(X: jnp.ndarray, Y: jnp.ndarray, Z: jnp.ndarray, mask: jnp.ndarray, z_row, *,
                 cfg: DepthConfig):
    """() height (m) above the session's plane of the ground under the row at ``z_row``
    that a frame sees in its front-row band ``mask`` within ``cfg.ground_half_width_m`` of
    its camera along X, and () the pixels it took
    (:func:`cropheight_jax.kernels.geometry.ground_level` within ``cfg.ground_search_m``).
    The planes are the frame's every ``GROUND_STRIDE``-th row and column (the caller
    strides them)."""
    near = mask & (jnp.abs(X) <= cfg.ground_half_width_m)
    return geometry.ground_level(Y, Z, near, z_row, search_m=cfg.ground_search_m,
                                 bin_m=GROUND_BIN_M, refine_m=GROUND_REFINE_M,
                                 min_layer_frac=GROUND_LAYER_FRAC,
                                 layer_span_m=GROUND_LAYER_SPAN_M,
                                 valley_frac=GROUND_LAYER_VALLEY)


def _coverage(column_top: jnp.ndarray) -> jnp.ndarray:
    return jnp.mean(jnp.isfinite(column_top).astype(jnp.float32))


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


def _process(state: DepthState, depth, valid, plot_index, calib: DepthCalib, row: RowPrior, *,
             cfg: DepthConfig, frame_map: str):
    B = depth.shape[0]
    # the rims for the whole batch before the per-frame map (2.3 times faster on CPU than
    # inside it); the frames then have none left to drop
    depth = drop_fattened_rims(depth, calib, cfg=cfg, noise_1m=row.noise_1m)
    frame_cfg = dataclasses.replace(cfg, edge_fattening_px=0)

    def one(a):
        return frame_contour(a[0], calib, cfg=frame_cfg, z_prior=a[1], spacing_m=row.spacing_m,
                             noise_1m=row.noise_1m, with_ground=a[2])
    ordinal = state.valid_frames + jnp.cumsum(valid.astype(jnp.int32)) - 1
    args = (depth, row.z_m, valid & (ordinal % GROUND_EVERY == 0))
    run = jax.vmap(one) if frame_map == "vmap" else (lambda a: jax.lax.map(one, a))
    contour, contour_x, zf, cov, ztop, ground, npx = run(args)
    if cfg.grid == "metric":
        contour_x = contour_x[0]
    k = contour.shape[-1]
    nanf = jnp.float32(jnp.nan)
    contour = jnp.where(valid[:, None], contour, nanf)
    ztop = jnp.where(valid[:, None], ztop, nanf)
    zf = jnp.where(valid, zf, nanf)
    cov = jnp.where(valid, cov, nanf)
    ground = jnp.where(valid, ground, nanf)
    npx = jnp.where(valid, npx, nanf)
    med, sm = smooth_contours(contour, cfg=cfg)
    pos = _peak_positions(contour_x, B)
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
        plot_travel_m=t_last, direction=d_last,
        valid_frames=state.valid_frames + jnp.sum(valid.astype(jnp.int32)))
    out = DepthFrames(contour_m=contour, contour_x_m=contour_x if cfg.grid == "metric" else pos,
                      peak_height_m=ph, peak_x_m=px, shift_m=shift_m, front_row_z_m=zf,
                      n_peaks=jnp.where(valid, npk, 0), band_coverage=cov, contour_z_m=ztop,
                      ground_level_m=ground, ground_pixels=npx)
    return new_state, out


def process_batch(state: DepthState, depth, valid, plot_index, calib: DepthCalib,
                  row: RowPrior | None = None, *, cfg: DepthConfig,
                  frame_map: str = "map") -> tuple[DepthState, DepthFrames]:
    """One fixed-shape batch of depth frames through the pipeline (jitted, cfg static).

    Args:
      state: from :func:`init_state` or the previous call.
      depth: (B, H, W) uint16 depth frames.
      valid: (B,) bool, False for padding frames (they do not change the state
        and their outputs are NaN).
      plot_index: (B,) int32 plot of each frame (-1 = none).
      calib: the session's :class:`DepthCalib` (traced).
      row: the session's measured row at each frame (:class:`RowPrior`, traced;
        :func:`cropheight_jax.pipelines.depth_row.estimate_session_row` gives it);
        None = no session estimate (``front_row="session"`` then acts as ``"mode"``).
      cfg: the method's config (static).
      frame_map: one of :data:`~cropheight_jax.pipelines.frame_map.FRAME_MAPS`
        (static): ``"map"`` (default) or ``"vmap"`` for a batch sharded over
        several devices. Same results.

    Returns:
      (new state, :class:`DepthFrames`). Results do not depend on how a session
      is split into batches.

    Jitted as a whole (NumPy batches go to the compiled call as they are: an
    eager ``jnp.asarray`` outside it cost a dispatch, and on CPU a copy, per batch),
    keyed on :func:`~cropheight_jax.config.depth.step_config` of ``cfg``: configs that
    differ only in the per-plot fields share one compiled step.
    """
    check_frame_map(frame_map)
    return _process_batch_jit(state, depth, valid, plot_index, calib, row,
                              cfg=step_config(cfg), frame_map=frame_map)


def _lower(state, depth, valid, plot_index, calib, row=None, *, cfg: DepthConfig,
           frame_map: str = "map"):
    """``process_batch.lower``: the compiled step's lowering (as ``jax.jit``'s), for the
    step config of ``cfg``."""
    check_frame_map(frame_map)
    return _process_batch_jit.lower(state, depth, valid, plot_index, calib, row,
                                    cfg=step_config(cfg), frame_map=frame_map)


process_batch.lower = _lower


@functools.partial(jax.jit, static_argnames=("cfg", "frame_map"))
def _process_batch_jit(state, depth, valid, plot_index, calib, row, *, cfg, frame_map):
    depth = jnp.asarray(depth)
    if row is None:
        row = no_row_prior(depth.shape[0], cfg=cfg)
    row = RowPrior(jnp.asarray(row.z_m, jnp.float32).reshape(depth.shape[:1]),
                   jnp.asarray(row.spacing_m, jnp.float32),
                   jnp.asarray(row.noise_1m, jnp.float32).reshape(()))
    return _process(state, depth, jnp.asarray(valid, bool),
                    jnp.asarray(plot_index, jnp.int32), calib, row, cfg=cfg, frame_map=frame_map)


# the host-side per-plot estimators live in depth_plots; their names resolve here too
_PLOT_NAMES = frozenset({
    "FramesPlot", "PlotEvidence", "RegisteredPlot", "censored_mean", "frames_estimator",
    "frames_plot", "frames_plot_mean", "hidden_plant_positions", "leaf_tops", "local_ground",
    "above_local_ground", "plot_qa",
    "register_plot", "registered_plot_mean", "row_height_noise", "RunOffsets", "run_offsets",
    "view_bottom_height",
    "view_top_height"})


def __getattr__(name: str):
    if name in _PLOT_NAMES:
        from cropheight_jax.pipelines import depth_plots
        return getattr(depth_plots, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
