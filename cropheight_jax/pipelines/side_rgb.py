"""Side-view colour method (seed method 1): crop height from a monocular
side-view camera on a rice/wheat harvester, as one jitted step per batch.

Wang, Wang, Xiao & Qin, "Visual measurement method of crop height based on
colour feature in harvesting robot", SN Applied Sciences 5 (2023). Stages,
named as in the paper, each a kernel of :mod:`cropheight_jax.kernels`:

1. **Image pyramid** -- ``cfg.pyramid_levels`` levels of 5x5 Gaussian
   downsampling (:func:`~cropheight_jax.kernels.pyramid.pyr_down_planes`,
   bit-exact vs ``cv2.pyrDown``); all rows are mapped back to full resolution
   at the end (:func:`~cropheight_jax.kernels.pyramid.rows_to_full`).
2. **RGB -> HSV** in OpenCV's 8-bit convention (bit-exact integer form).
3. **Hue segmentation** (eq. 5): pixels inside the :class:`HueBand` keep
   their colour, all others become 0 in all channels. The band comes from a
   **global scan of many frames with fault tolerance**
   (:func:`estimate_hue_band`) or is given in ``cfg.hue_band``. With
   ``cfg.segmentation = "kmeans"`` the paper's comparison method replaces
   this stage: K-means (Lloyd) on the RGB of each frame, crop = the clusters
   whose centre lies in the band.
4. **Grayscale** (eq. 6) of the segmented frame (OpenCV 5 fixed point; kept
   pixels are clamped to gray >= 1 so the support of the segmented gray
   image is exactly the band mask).
5. **Inter-frame sum** of the segmented frames n-2, n-1, n
   (``cfg.interframe_window`` valid frames; the last ones are carried in
   :class:`SideState` across batches), normalised by the number of frames
   that contain crop (a dropout frame does not dilute the sum).
6. **Large-window mean filter** (``cfg.mean_filter_size``, separable,
   BORDER_REFLECT_101) and **binarisation** (eq. 7) at the band's level.
7. **Dilation then erosion** with an ``s x s`` square (eq. 8), filling holes
   and gaps narrower than ``s``.
8. **Horizontal-edge Sobel and height line**: per column, the crop's upper
   boundary is a rising transition of the closed image that the Sobel dy
   operator sees as a horizontal edge (response > 0); one line row per frame
   is the trimmed mean over columns; height = (ground_row_px - top_row_px) x
   mm_per_px.
9. **ROI tracking**: the line found in the previous frame bounds the search
   region (ROI2, ``+-cfg.roi_half_height`` of the frame height) of the next
   (a ``lax.scan`` over the frames of a batch, state carried across batches).

Value conventions: frames are ``(B, H, W, 3)`` uint8 RGB; rows are counted
from the top of the full-resolution frame; ``top_row_px`` is the first crop
row of the mean boundary (the SEASON_FORMAT convention), NaN where no line
was found and for padding frames.

Why each stage is built as it is (segmentation design, bias corrections):
``docs/side_method.md``.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from cropheight_jax.config.side import SideConfig
from cropheight_jax.kernels import color, contours, filters, kmeans, morphology, pyramid
from cropheight_jax.pipelines.frame_map import FRAME_MAPS, check_frame_map  # noqa: F401

#: Lowest value bound of a band: a kept pixel then has gray >= 1 (eq. 6 of
#: a pixel with V >= 8 and a crop hue is positive).
MIN_V_LO = 8
#: A frame of an inter-frame sum counts only if at least this fraction of its
#: pixels is in the band (a dropout frame does not dilute the others).
MIN_FRAME_OCCUPANCY = 0.01


class HueBand(NamedTuple):
    """Crop colour band in OpenCV 8-bit HSV (inclusive bounds) and the binarisation level.

    All fields are 0-d arrays, traced by the jitted step (a new band does not recompile);
    :meth:`make` and a resumed run's saved band give NumPy ones (no device dispatch per
    field; the jitted call takes them as it takes jnp scalars).

    Attributes:
      h_lo, h_hi: int32 hue bounds in [0, 180); ``h_lo > h_hi`` wraps around 180.
      s_lo, s_hi: int32 saturation bounds in [0, 255].
      v_lo, v_hi: int32 value bounds in [0, 255].
      level: float32 binarisation level of the mean-filtered occupancy (eq. 7).
    """
    h_lo: jax.Array
    h_hi: jax.Array
    s_lo: jax.Array
    s_hi: jax.Array
    v_lo: jax.Array
    v_hi: jax.Array
    level: jax.Array

    @classmethod
    def make(cls, h_lo, h_hi, s_lo, s_hi, v_lo, v_hi, level=0.5) -> "HueBand":
        """Builds a band from Python/NumPy numbers (``v_lo`` is raised to :data:`MIN_V_LO`)."""
        i = lambda x: np.asarray(int(round(float(x))), np.int32)
        return cls(i(h_lo), i(h_hi), i(s_lo), i(s_hi), i(max(float(v_lo), MIN_V_LO)), i(v_hi),
                   np.asarray(float(level), np.float32))

    def bounds(self):
        """``(lo (3,), hi (3,))`` int32 arrays for :func:`color.hue_band_mask`."""
        return (jnp.stack([self.h_lo, self.s_lo, self.v_lo]),
                jnp.stack([self.h_hi, self.s_hi, self.v_hi]))

    def as_tuple(self) -> tuple[float, ...]:
        """``(h_lo, h_hi, s_lo, s_hi, v_lo, v_hi, level)`` as Python numbers (for ``cfg.hue_band``)."""
        return tuple(int(x) for x in self[:6]) + (float(self.level),)


class SideState(NamedTuple):
    """State carried from batch to batch (and frame to frame inside one).

    Attributes:
      ring: ``(interframe_window - 1, h, w)`` uint8 segmented gray images of
        the last valid frames at the working level, oldest first.
      ring_count: int32, how many of the ring's newest slots hold frames.
      line: float32 line row of the previous valid frame at the working
        level, NaN if none (ROI2 then spans the whole frame).
      plot: int32 plot index of the previous valid frame (:data:`NO_PLOT` before
        the first); a change re-acquires the line on the whole frame.
    """
    ring: jax.Array
    ring_count: jax.Array
    line: jax.Array
    plot: jax.Array


class SideFrames(NamedTuple):
    """Per-frame outputs of :func:`process_batch` (each ``(B,)``).

    Attributes:
      top_row_px: float32 boundary row at full resolution, NaN where no line was
        found and for padding.
      line_source: int8, :data:`SOURCE_NONE` (no line), :data:`SOURCE_ROI` (inside
        ROI2) or :data:`SOURCE_WHOLE` (whole frame: first frame, line lost, plot
        change, or the canopy left ROI2 in ``cfg.roi_reacquire_frac`` of the
        columns).
      above_in_band: float32 mean over the line's columns of the mean-filtered
        band occupancy one filter window above the line (0: clear background above
        it; near the level: the band admits what lies above the canopy), NaN
        without a line.
    """
    top_row_px: jax.Array
    line_source: jax.Array
    above_in_band: jax.Array


#: :class:`SideState.plot` before the first frame.
NO_PLOT = -2
SOURCE_NONE, SOURCE_ROI, SOURCE_WHOLE = 0, 1, 2


def working_shape(frame_shape, *, cfg: SideConfig) -> tuple[int, int]:
    """``(h, w)`` of a frame of ``frame_shape = (H, W[, 3])`` at the working pyramid level."""
    return pyramid.pyr_shape(tuple(frame_shape[:2]), levels=cfg.pyramid_levels)


def min_frame_shape(cfg: SideConfig) -> tuple[int, int]:
    """Smallest ``(H, W)`` the pipeline accepts with ``cfg`` (windows must fit the frame)."""
    need = max(cfg.mean_filter_size, cfg.morphology_size, 8)
    n = (need - 1) * 2 ** cfg.pyramid_levels + 1
    return n, n


def init_state(frame_shape, *, cfg: SideConfig) -> SideState:
    """The state before the first frame of a session.

    Args:
      frame_shape: ``(H, W, 3)`` (or ``(H, W)``) of the session's frames.
      cfg: the method config.

    Returns:
      :class:`SideState` with an empty ring and no line.

    Raises:
      ValueError: the frame is smaller than :func:`min_frame_shape`.
    """
    hmin, wmin = min_frame_shape(cfg)
    if frame_shape[0] < hmin or frame_shape[1] < wmin:
        raise ValueError(f"side_rgb frames of {frame_shape[0]}x{frame_shape[1]} are smaller than "
                         f"the {hmin}x{wmin} the side_rgb config needs (pyramid levels and windows)")
    h, w = working_shape(frame_shape, cfg=cfg)
    return SideState(ring=jnp.zeros((cfg.interframe_window - 1, h, w), jnp.uint8),
                     ring_count=jnp.zeros((), jnp.int32),
                     line=jnp.full((), jnp.nan, jnp.float32),
                     plot=jnp.full((), NO_PLOT, jnp.int32))


def height_m_from_top_row(top_row_px, *, mm_per_px, ground_row_px):
    """Crop height (m) from the boundary row: ``(ground_row_px - top_row_px) * mm_per_px / 1000``.

    Args:
      top_row_px: array of full-resolution rows (NaN stays NaN).
      mm_per_px: height factor ``s`` of the session (mm per pixel row).
      ground_row_px: row of the crop roots ``H_bottom``.

    Returns:
      float32 array of the shape of ``top_row_px`` (NumPy for NumPy input).
    """
    top = np.asarray(top_row_px, np.float64) if not isinstance(top_row_px, jax.Array) else top_row_px
    out = (ground_row_px - top) * (mm_per_px / 1000.0)
    return out.astype(np.float32) if isinstance(out, np.ndarray) else jnp.asarray(out, jnp.float32)


# --------------------------------------------------------------------------- stages

def _planes(frames, *, cfg: SideConfig):
    """(B, H, W, 3) uint8 -> three (B, h, w) uint8 planes at the working level.

    The pyramid runs on the interleaved frames; channels are split at the
    (smaller) working level.
    """
    small = pyramid.pyr_down_levels(frames, levels=cfg.pyramid_levels, channels_last=True)
    return tuple(small[..., c] for c in range(3))


def _kmeans_mask(r, g, b, band: HueBand, *, cfg: SideConfig):
    """K-means segmentation of one frame (h, w): crop = clusters whose centre is in the band."""
    h, w = r.shape
    x = jnp.stack([r, g, b], axis=-1).astype(jnp.float32)
    sub = x[::cfg.kmeans_stride, ::cfg.kmeans_stride]
    k = cfg.kmeans_clusters
    # deterministic init: mean colour of k horizontal stripes (sky ... crop ... ground)
    edges = np.linspace(0, sub.shape[0], k + 1).round().astype(int)
    init = jnp.stack([sub[edges[i]:max(edges[i + 1], edges[i] + 1)].mean(axis=(0, 1))
                      for i in range(k)])
    centers, _ = kmeans.kmeans(sub.reshape(-1, 3), init, iters=cfg.kmeans_iters)
    labels = kmeans.assign(x.reshape(-1, 3), centers).reshape(h, w)
    c8 = jnp.clip(jnp.round(centers), 0, 255).astype(jnp.uint8)
    ch, cs, cv = color.rgb_to_hsv_planes(c8[:, 0], c8[:, 1], c8[:, 2])
    lo, hi = band.bounds()
    crop_cluster = color.hue_band_mask(ch, cs, cv, lo, hi)
    return crop_cluster[labels]


def _segment(frames, band: HueBand, *, cfg: SideConfig):
    """Stages 1-4: pyramid, HSV, hue segmentation (eq. 5), gray (eq. 6).

    Returns:
      ``(B, h, w)`` uint8 gray of the segmented frames (0 outside the band, >= 1 inside).
    """
    r, g, b = _planes(frames, cfg=cfg)
    if cfg.segmentation == "kmeans":
        mask = jax.vmap(functools.partial(_kmeans_mask, band=band, cfg=cfg))(r, g, b)
    else:
        hh, ss, vv = color.rgb_to_hsv_planes(r, g, b)
        lo, hi = band.bounds()
        mask = color.hue_band_mask(hh, ss, vv, lo, hi)
    gray = color.gray_planes(r, g, b)
    return jnp.where(mask, jnp.maximum(gray, jnp.uint8(1)), jnp.uint8(0))


def _window_occupancy(ring, count, seg, *, cfg: SideConfig):
    """Stage 5 for one frame: normalised sum over the ring's frames and this one.

    Args:
      ring: ``(R, h, w)`` uint8 segmented gray of the last R valid frames, oldest first.
      count: int32, how many of the ring's newest slots hold frames.
      seg: ``(h, w)`` uint8 segmented gray of this frame.

    Returns:
      ``(occupancy (h, w) float32, ring, count)`` with this frame pushed into
      the ring. Occupancy is the mean over the window's frames of the support
      (``binarize_on="mask"``) or of the gray level divided by
      ``cfg.gray_reference``; frames with less than
      :data:`MIN_FRAME_OCCUPANCY` of their pixels in the band (dropouts) are
      left out of the mean.
    """
    mask_mode = cfg.binarize_on == "mask"
    scale = 1.0 if mask_mode else 1.0 / cfg.gray_reference
    cur = (seg > 0) if mask_mode else seg
    r = ring.shape[0]
    if r == 0:
        return cur.astype(jnp.float32) * scale, ring, count
    frames = jnp.concatenate([ring, seg[None]], axis=0)                     # (R + 1, h, w)
    x = (frames > 0) if mask_mode else frames
    seen = jnp.mean(frames > 0, axis=(1, 2)) >= MIN_FRAME_OCCUPANCY
    present = jnp.concatenate([jnp.arange(r) >= r - count, jnp.ones((1,), bool)]) & seen
    total = jnp.einsum("k,khw->hw", present.astype(jnp.float32), x.astype(jnp.float32))
    occ = total / jnp.maximum(present.sum(), 1).astype(jnp.float32) * scale
    return occ, frames[1:], jnp.minimum(count + 1, r).astype(jnp.int32)


def _large_transition_top(closed, edges, *, cfg: SideConfig):
    """Whole-frame boundary rule: the lowest large background -> crop transition per column.

    A transition (a horizontal edge of the closed image) is large when at
    least ``min_run_frac`` of the frame height of crop follows below it (or
    the crop reaches the bottom edge) and as much background precedes it
    above (or the top edge): holes in the crop body have crop above them,
    specks of crop colour in the background have little crop below them.

    Returns:
      ``(..., w)`` int32 row, ``h`` where the column has none.
    """
    h = closed.shape[-2]
    if cfg.boundary_rule == "first_edge":
        return contours.first_true_row(edges)
    n = max(1, int(round(cfg.min_run_frac * h)))
    below = contours.long_run_below(closed, min_run=n)
    # background above: the rows r - n .. r - 1 are all background (flip rows)
    bg_above = jnp.flip(contours.long_run_below(jnp.flip(~closed, axis=-2), min_run=n), axis=-2)
    bg_above = jnp.pad(lax.slice_in_dim(bg_above, 0, h - 1, axis=closed.ndim - 2),
                       [(1, 0) if i == closed.ndim - 2 else (0, 0) for i in range(closed.ndim)],
                       constant_values=True)
    starts = edges & below & bg_above
    return jnp.where(jnp.any(starts, axis=-2), contours.last_true_row(starts), h)


def _column_values(field, rows, idx):
    """field[idx[c], c] per column for (h, w) field and (w,) int rows (masked sum, no gather)."""
    return jnp.where(rows == idx[None, :], field, 0).sum(axis=0)


def _subpixel(bfield, t, level, rows, *, cfg: SideConfig):
    """Sub-pixel first-row position of the level crossing just above row ``t`` per column."""
    tf = t.astype(jnp.float32)
    if not cfg.subpixel:
        return tf
    v0 = _column_values(bfield, rows, t - 1)
    v1 = _column_values(bfield, rows, t)
    ok = (t >= 1) & (v0 < level) & (v1 >= level)
    frac = (level - v0) / jnp.where(ok, v1 - v0, 1.0)
    return jnp.where(ok, tf - 1.0 + frac + 0.5, tf)


def _line_from_columns(pos, ok, *, cfg: SideConfig, width: int):
    min_count = max(1, int(math.ceil(cfg.min_valid_columns * width)))
    return contours.trimmed_mean(pos, ok, trim=cfg.line_trim, min_count=min_count)


def _roi_columns(closed, edges, prev_line, rows, *, cfg: SideConfig):
    """Per-column boundary inside ROI2 (rows within ``roi_half_height`` of ``prev_line``)."""
    h = closed.shape[0]
    half = cfg.roi_half_height * h
    a = jnp.clip(jnp.floor(prev_line - half), 0, h - 1).astype(jnp.int32)
    b = jnp.clip(jnp.ceil(prev_line + half), 0, h - 1).astype(jnp.int32)
    if cfg.boundary_rule == "first_edge":
        # the first horizontal edge from the top of ROI2
        t = jnp.where(edges & (rows > a) & (rows <= b), rows, h).min(axis=0)
        return t, t <= b, t > b
    # the top of the crop run connected to ROI2's bottom edge
    m = (closed & (rows >= a)) | (rows > b)
    t = jnp.where(~m, rows, -1).max(axis=0) + 1
    at_edge = _column_values(edges, rows, t) > 0
    # the canopy left ROI2: crop fills it (rose above its top) or is absent (fell below)
    return t, (t > a) & (t <= b) & at_edge, (t <= a) | (t > b)


def _frame_step(carry, xs, *, band: HueBand, cfg: SideConfig, segmented: bool = False):
    """All stages for one frame; ``carry = (ring, ring_count, previous line, previous plot)``.

    ``xs = (frame, valid, plot)``: the ``(H, W, 3)`` frame, or with ``segmented``
    its ``(h, w)`` segmented gray (stages 1-4 already run over the batch), and its
    plot index. Returns the new carry and ``(line, line_source, above_in_band)``.
    """
    ring, count, prev_line, prev_plot = carry
    frame, valid, plot = xs
    seg = frame if segmented else _segment(frame[None], band, cfg=cfg)[0]  # stages 1-4
    h, w = seg.shape
    occ, ring_new, count_new = _window_occupancy(ring, count, seg, cfg=cfg)  # stage 5
    bfield = filters.box_mean(occ, size=cfg.mean_filter_size)              # stage 6
    level = band.level if cfg.binarize_level is None else jnp.float32(cfg.binarize_level)
    closed = bfield >= level                                                # eq. 7
    if cfg.morphology_size > 1:
        closed = morphology.close(closed, size=cfg.morphology_size)         # eq. 8
    edges = contours.rising_edges(closed) & (filters.sobel_dy(closed) > 0)  # stage 8
    rows = lax.broadcasted_iota(jnp.int32, (h, w), 0)

    def whole_frame():
        t = _large_transition_top(closed, edges, cfg=cfg)
        return t, (t > 0) & (t < h)

    if cfg.roi_tracking:                                                    # stage 9
        t_roi, ok_roi, left = _roi_columns(closed, edges, prev_line, rows, cfg=cfg)
        min_cols = max(1, int(math.ceil(cfg.min_valid_columns * w)))
        # re-acquire at once when the canopy moved towards ROI2's edge and left it in
        # part of the columns, or moved on a plot change (crop-coloured clutter joined
        # to the crop leaves ROI2 in its columns but does not move the others' line)
        n_ok = jnp.maximum(ok_roi.sum(), 1)
        roi_line = jnp.where(ok_roi, t_roi, 0).sum().astype(jnp.float32) / n_ok
        moved = jnp.abs(roi_line - prev_line) >= 0.5 * cfg.roi_half_height * h
        trigger = left.sum() >= max(1, int(math.ceil(cfg.roi_reacquire_frac * w)))
        if cfg.roi_reacquire_on_plot_change:
            trigger |= (plot != prev_plot) & (prev_plot != NO_PLOT)
        reacquire = moved & trigger
        use_roi = jnp.isfinite(prev_line) & (ok_roi.sum() >= min_cols) & ~reacquire
        t, ok = lax.cond(use_roi, lambda: (t_roi, ok_roi), whole_frame)
    else:
        use_roi = jnp.bool_(False)
        t, ok = whole_frame()
    tc = jnp.clip(t, 0, h - 1)
    pos = _subpixel(bfield, tc, level, rows, cfg=cfg)
    line = jnp.where(valid, _line_from_columns(pos, ok, cfg=cfg, width=w), jnp.nan)
    found = jnp.isfinite(line)
    source = jnp.where(found, jnp.where(use_roi, SOURCE_ROI, SOURCE_WHOLE),
                       SOURCE_NONE).astype(jnp.int8)
    # band occupancy one filter window above each line column
    up = jnp.clip(tc - cfg.mean_filter_size, 0, h - 1)
    above = _column_values(bfield, rows, up)
    n_ok = ok.sum()
    above_mean = jnp.where(found & (n_ok > 0),
                           jnp.where(ok, above, 0.0).sum() / jnp.maximum(n_ok, 1), jnp.nan)
    carry = (jnp.where(valid, ring_new, ring), jnp.where(valid, count_new, count),
             jnp.where(valid, line, prev_line), jnp.where(valid, plot, prev_plot))
    return carry, (line, source, above_mean.astype(jnp.float32))


@functools.partial(jax.jit, static_argnames=("cfg", "frame_map", "diagnostics"))
def process_batch(state: SideState, frames, valid, band: HueBand, plot_index=None, *,
                  cfg: SideConfig, frame_map: str = "map", diagnostics: bool = False):
    """One batch of the side-view colour method (all stages, one jitted function).

    The frames are processed in order by one ``lax.scan`` (each step runs
    every stage on one frame; ROI2 and the inter-frame ring are its carry), so
    intermediates stay frame-sized and results do not depend on how a
    session is split into batches. With ``frame_map="vmap"`` stages 1-4 run
    over the whole batch first and the scan starts at stage 5 (same results).

    Args:
      state: :class:`SideState` from :func:`init_state` or the previous batch.
      frames: ``(B, H, W, 3)`` uint8 RGB frames.
      valid: ``(B,)`` bool, False for padding frames (they leave the state unchanged).
      band: :class:`HueBand` of the session (traced).
      plot_index: ``(B,)`` int32 plot of each frame (a change re-acquires the
        line on the whole frame); None: all ``-1``.
      cfg: :class:`~cropheight_jax.config.side.SideConfig` (static).
      frame_map: one of :data:`~cropheight_jax.pipelines.frame_map.FRAME_MAPS`
        (static), ``"map"`` by default.
      diagnostics: (static) return :class:`SideFrames` instead of ``top_row_px`` alone.

    Returns:
      ``(state, top_row_px)``: the new state and ``(B,)`` float32 boundary
      rows at full resolution, NaN where no line was found and for padding;
      with ``diagnostics`` ``(state, SideFrames)``.
    """
    check_frame_map(frame_map)
    valid = jnp.asarray(valid, bool)
    plots = (jnp.full(valid.shape, -1, jnp.int32) if plot_index is None
             else jnp.asarray(plot_index, jnp.int32))
    segmented = frame_map == "vmap"
    xs = _segment(frames, band, cfg=cfg) if segmented else frames             # stages 1-4
    step = functools.partial(_frame_step, band=band, cfg=cfg, segmented=segmented)
    (ring, count, line, plot), (lines, source, above) = lax.scan(
        step, (state.ring, state.ring_count, state.line, state.plot), (xs, valid, plots))
    top = jnp.where(valid, pyramid.rows_to_full(lines, levels=cfg.pyramid_levels), jnp.nan)
    new = SideState(ring=ring, ring_count=count, line=line, plot=plot)
    top = top.astype(jnp.float32)
    if not diagnostics:
        return new, top
    return new, SideFrames(top, source, jnp.where(valid, above, jnp.nan))


# --------------------------------------------------------------------------- band estimation

def estimate_hue_band(frames, *, cfg: SideConfig, **kw) -> HueBand:
    """:func:`cropheight_jax.pipelines.side_band.estimate_hue_band` (band estimation lives there)."""
    from cropheight_jax.pipelines import side_band
    return side_band.estimate_hue_band(frames, cfg=cfg, **kw)
