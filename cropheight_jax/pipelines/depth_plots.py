"""Top-down depth pipeline: the per-plot estimators, run on the host after the jitted step.

Per plot (:func:`register_plot`, called by the engine once per contiguous run of
frames of a plot): cumulative offsets, a global contour (overlaps averaged) and
the plants, either as the global contour's peaks (the paper, ``"global"``) or as
clusters of the registered peaks of all frames (``"clusters"``, the default);
then the plants hidden in the profile (under a taller neighbour) are inferred
from the gaps between the plants seen and the plant spacing, and counted
(``cfg.hidden_plants``), the plants whose top stands off the plot's row line are
taken for leaves (:func:`leaf_tops`, with the step's ``contour_z_m``; in a sparse
stand also low, flat bumps off the line, :func:`flat_leaves`), and the plot
mean is the censored-normal maximum-likelihood mean of the plants seen and the
hidden ones, each bounded above by the contour over it (``cfg.registered_mean``).

Method 1's plot mean (:func:`frames_plot`, per run of frames of a plot, from
the per-frame outputs): the frames' peaks at their registered positions, the
plants hidden in the gaps between them (same gap rule), each bounded above by
the nearest frame's median-filtered contour, and the censored-normal mean
(``cfg.frames_mean``); the peak heights stay the method's samples.

:func:`plot_qa` gives a plot's quality flags (:mod:`cropheight_jax.engine.qa`).

References: Jin, Kohavi, Ji & Zakhor, "Top Down Approach to Height Histogram
Estimation of Biomass Sorghum in the Field", IS&T Electronic Imaging 2018.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.kernels import censored, peaks, registration, signal1d
from cropheight_jax.pipelines.depth import _shift_kw, metric_grid, sample_step, smooth_contours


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
      gap_samples: samples of the global contour between the run's first and last
        plant seen, and ``low_samples`` those of them lower than
        :data:`GAP_LOW_FRAC` of the plants' median height (empty row: the ground
        or low leaves show; the ``row_gaps`` QA flag).
      gaps_m: (G, 2) float64 the stretches of row taken for gaps (:func:`leaf_gaps`),
        [start, end] at registered positions; method 1 drops its peaks there
        (:func:`frames_plot`'s ``gaps_m``).
      leaf_x_m: (L,) float64 registered positions of the clusters taken for leaves
        (:func:`leaf_tops`, :func:`flat_leaves`), not plants; method 1 drops its peaks
        there (:func:`frames_plot`'s ``leaves_m``). A leaf top's own plant spacing is a
        gap (``cfg.leaf_as``); a flat leaf's is left to the hidden-plant rule.
      plant_runs_m: (R, 2) float64 the stretches of row whose run of low heights stood
        on the row line under a full contour (:func:`leaf_gaps`' test): shorter plants,
        not a gap; method 1 does not take its own peaks there for a gap
        (:func:`frames_plot`'s ``plants_m``).
      gap_length_m, stretch_m: the length of row (m) the gaps cover within the run's
        stretch (overlaps counted once), and the stretch's length (NaN: unbounded);
        the ``large_gaps`` QA flag.
      frame_peaks: (F, K) bool the per-frame peaks the registration took (half-window
        :func:`registered_peak_samples`), for method 1's mean (:func:`frames_plot`'s
        ``frame_peaks``); None where not computed.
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
    gap_samples: int = 0
    low_samples: int = 0
    gaps_m: np.ndarray = np.zeros((0, 2))
    leaf_x_m: np.ndarray = np.zeros(0)
    plant_runs_m: np.ndarray = np.zeros((0, 2))
    gap_length_m: float = 0.0
    stretch_m: float = math.nan
    frame_peaks: np.ndarray | None = None


class LocalGround(NamedTuple):
    """The ground under one run of frames of a plot (:func:`local_ground`).

    Attributes:
      offset_m: (F,) float64 each frame's camera position along the run (m from its
        first camera, the chained shifts).
      x_m: (M,) float64 positions of the frames that see the ground, ascending.
      level_m: (M,) float64 the local ground there (m above the session's plane).
      frames_seen: M, the frames that see the ground.
      frames_looked: the frames the step looked for the ground on (finite ``pixels``).
    """
    offset_m: np.ndarray
    x_m: np.ndarray
    level_m: np.ndarray
    frames_seen: int
    frames_looked: int = 0

    def at(self, x_rel_m) -> np.ndarray:
        """The local ground (m) under positions ``x_rel_m`` (F, n) relative to each frame's
        camera (NaN stays NaN); between the frames that see the ground linear, beyond
        them their end values; zeros when none does."""
        x = np.asarray(x_rel_m, np.float64)
        if self.x_m.size == 0:
            return np.where(np.isnan(x), np.nan, 0.0)
        pos = self.offset_m.reshape((-1,) + (1,) * (x.ndim - 1)) + x
        return np.interp(pos, self.x_m, self.level_m)


#: Frames of a run whose window median is found at once (memory (chunk, M) per pass).
LOCAL_GROUND_CHUNK = 1024


def local_ground(level_m, pixels, shift_m, *, cfg: DepthConfig) -> LocalGround:
    """The ground under one run of frames of a plot, above the session's ground plane.

    A frame sees the ground when its level (the step's ``ground_level_m``, the ground in
    its front-row band around its camera) took at least ``cfg.local_ground_min_pixels``
    pixels. Frames are placed along the run by their chained shifts (missing ones the
    run's median step); the local ground at a seeing frame is the median level of the
    seeing frames within half ``cfg.local_ground_window_m`` of it, moved
    ``cfg.local_ground_deadband_m`` towards the plane, and :meth:`LocalGround.at`
    interpolates it (the step looks every ``GROUND_EVERY`` frames: from about 5 cm of
    travel per frame on, the window holds one level; docs/depth_method.md, "The ground
    under the row").
    Heights above the local ground are the heights above the plane minus it.

    Args:
      level_m: (F,) the run's ground levels (m; NaN: none seen).
      pixels: (F,) the pixels each level took (NaN: the step did not look).
      shift_m: (F,) the run's shifts (``shift_m[0]`` ignored).
      cfg: ``local_ground`` (False: no frame counts as seeing the ground, the plane
        stays), ``local_ground_window_m``, ``local_ground_min_pixels``,
        ``local_ground_deadband_m`` (the track moved that much towards the plane).

    Returns:
      :class:`LocalGround` (``frames_seen`` counts the seeing frames either way).
    """
    lv = np.asarray(level_m, np.float64).reshape(-1)
    F = lv.size
    px = np.asarray(pixels, np.float64).reshape(-1)
    seen = np.isfinite(lv) & (px >= cfg.local_ground_min_pixels)
    offset, _ = _run_offsets(shift_m, F)
    n_seen, n_looked = int(seen.sum()), int(np.isfinite(px).sum())
    if not cfg.local_ground or n_seen == 0:
        return LocalGround(offset, np.zeros(0), np.zeros(0), n_seen, n_looked)
    o = np.argsort(offset[seen], kind="stable")
    xs, ls = offset[seen][o], lv[seen][o]
    half = 0.5 * cfg.local_ground_window_m
    med = np.empty(xs.size)
    for a in range(0, xs.size, LOCAL_GROUND_CHUNK):
        d = np.abs(xs[a:a + LOCAL_GROUND_CHUNK, None] - xs[None, :])
        med[a:a + LOCAL_GROUND_CHUNK] = np.nanmedian(
            np.where(d <= half + 1e-9, ls[None, :], np.nan), axis=1)
    db = cfg.local_ground_deadband_m
    med = np.sign(med) * np.maximum(np.abs(med) - db, 0.0)
    return LocalGround(offset, xs, med, n_seen, n_looked)


def above_local_ground(contour_m, contour_x_m, peak_height_m, peak_x_m, level_m, pixels,
                       shift_m, *, cfg: DepthConfig):
    """One run's contours and peak heights above its local ground (:func:`local_ground`).

    Args:
      contour_m: (F, K) the run's contours; contour_x_m: (K,) or (F, K) their X.
      peak_height_m, peak_x_m: (F, P) its peaks (NaN-padded) and their X.
      level_m, pixels, shift_m: (F,) its ground levels, their pixels and its shifts.
      cfg: as :func:`local_ground`'s.

    Returns:
      (contour (F, K) float32, peak heights (F, P) float32, :class:`LocalGround`); the
      inputs unchanged where no frame sees the ground.
    """
    c = np.asarray(contour_m, np.float32)
    ph = np.asarray(peak_height_m, np.float32)
    lg = local_ground(level_m, pixels, shift_m, cfg=cfg)
    if lg.x_m.size:
        c = (c - lg.at(np.broadcast_to(np.asarray(contour_x_m), c.shape))).astype(np.float32)
        ph = (ph - lg.at(peak_x_m)).astype(np.float32)
    return c, ph, lg


def covered_length(spans, lo_m: float, hi_m: float) -> float:
    """Length (m) of the union of ``spans`` ((G, 2) [start, end]) within [lo_m, hi_m]."""
    g = np.clip(np.asarray(spans, np.float64).reshape(-1, 2), lo_m, hi_m)
    g = g[np.argsort(g[:, 0], kind="stable")]
    if not g.size:
        return 0.0
    end = np.maximum.accumulate(g[:, 1])
    start = np.maximum(g[:, 0], np.concatenate([[-np.inf], end[:-1]]))
    return float(np.sum(np.maximum(g[:, 1] - start, 0.0)))


#: A gap's heights lie at least this fraction under the plants' level (leaves arch a fifth or
#: so under the plants' tops; trends along a row are a few %).
GAP_MIN_DROP = 0.1
#: Half-width of the stretch of contour, as a fraction of the plant spacing, whose median
#: tells a hidden plant (covered: the contour stays high over it) from a missing one (the
#: contour dips between the neighbours' panicles).
HIDDEN_TEST_HALF_FRAC = 0.25
#: Half-width, as a fraction of the plant spacing, of the stretch of contour whose maximum
#: bounds a hidden plant's height from above (its position is inferred, not seen).
HIDDEN_BOUND_HALF_FRAC = 0.5
#: Fewest heights in a gap's run (it spans GAP_MIN_PLANTS - 1 plant spacings or more).
GAP_MIN_PLANTS = 4
#: A shorter run is a gap when all its heights lie this fraction under the plants' level
#: (a 3-sigma drop for plants) and it spans GAP_DEEP_MIN_PLANTS - 1 plant spacings or more.
GAP_DEEP_DROP = 0.2
GAP_DEEP_MIN_PLANTS = 3
#: A global-contour sample lower than this fraction of a plot's median plant height is empty row.
GAP_LOW_FRAC = 0.3
#: A run of low heights whose tops stand on the row line (their median distance to it, the
#: median Z of the plot's heights, at most this, m) with the contour between consecutive
#: ones never under GAP_ROW_FULL_FRAC of the plants' level is a run of shorter plants, not
#: a gap: leaves arching over empty row stand off the line (they leave the stalk sideways)
#: or let the contour drop between them (the ground or low leaves show).
GAP_ON_LINE_M = 0.025
GAP_ROW_FULL_FRAC = 0.6
#: In a plot sown at least LEAF_FLAT_MIN_SPACING_M (m) apart, a plant whose top is a flat
#: bump on the contour (its prominence over the higher of the contour's lowest points
#: towards its nearest neighbour on either side under LEAF_FLAT_PROM_FRAC of the plants'
#: level), lower than LEAF_FLAT_LOW_FRAC of that level, with its top more than
#: LEAF_FLAT_OFF_LINE_FRAC of it off the row line, is a leaf (:func:`flat_leaves`): a leaf
#: arching over empty row makes a low, broad bump beside the line, a panicle a narrow one
#: over it. Closer, neighbouring panicles (6-8 cm across) overlap, a real plant's bump can
#: ride on its neighbour's flank, and a flat bump there most often covers a hidden plant.
#: LEAF_FLAT_PROM_FRAC = 0 turns the rule off.
LEAF_FLAT_PROM_FRAC = 0.02
LEAF_FLAT_LOW_FRAC = 0.9
LEAF_FLAT_OFF_LINE_FRAC = 0.03
LEAF_FLAT_MIN_SPACING_M = 0.1


# ---------------------------------------------------------------------------------------
def _jit_cfg(cfg: DepthConfig) -> DepthConfig:
    """``cfg`` as the jitted cores see it: they take no plant spacing (the cluster radius
    is passed in samples), so sessions of other spacings share their compiled code."""
    if cfg.plant_spacing_m == _DEFAULT_SPACING_M:
        return cfg
    return dataclasses.replace(cfg, plant_spacing_m=_DEFAULT_SPACING_M)


_DEFAULT_SPACING_M = DepthConfig.plant_spacing_m


def _bucket(n: int, lo: int = 8) -> int:
    b = lo
    while b < n:
        b *= 2
    return b


def registered_peak_samples(cfg: DepthConfig) -> int:
    """Half-window (samples) of the registered method's peaks: ``peak_half_window_m``,
    or ``reg_peak_frac`` of the plant spacing where wider (metric grid)."""
    L = cfg.samples("peak")
    if cfg.grid == "metric" and cfg.reg_peak_frac > 0:
        L = max(L, int(round(cfg.reg_peak_frac * cfg.plant_spacing_m / cfg.grid_step_m)))
    return L


@functools.partial(jax.jit, static_argnames=("cfg", "G", "radius", "peak"))
def _register(contour, start, contour_z=None, *, cfg: DepthConfig, G: int,
              radius: int, peak: int):
    """Jitted core of :func:`register_plot` (frames padded to a bucket with NaN rows).

    ``peak``: the per-frame peaks' half-window (samples, :func:`registered_peak_samples`).
    Returns ``(gmed, gpk, clusters, zc, fpk)``: the global median contour, the
    estimator's result only (``gpk`` for ``"global"``, ``clusters`` for
    ``"clusters"``, the other None), with ``contour_z`` ((F, K) Z of the
    samples' tops) the median Z of each cluster's peaks, read on the same
    median filter as the heights (so the same peaks count; None otherwise), and the
    (F, K) per-frame peaks of half-window ``peak``.
    """
    F, k = contour.shape
    med, sm = smooth_contours(contour, cfg=cfg)
    gmed, gcount = registration.stitch(med, start, length=G)
    L = peak
    fpk = peaks.local_peaks(sm, half_window=L, plateaus=cfg.peak_plateaus)
    if cfg.registered_estimator == "global":
        gsm, _ = registration.stitch(sm, start, length=G)
        gz = None
        if contour_z is not None:
            zmed = signal1d.median_filter(contour_z, size=cfg.samples("median"))
            gz = registration.stitch(zmed, start, length=G)[0]
        return (gmed, peaks.local_peaks(gsm, half_window=L, plateaus=cfg.peak_plateaus),
                None, gz, fpk)
    # per-frame peaks at their registered positions, in global samples
    fpos = jnp.arange(k, dtype=jnp.float32)[None, :] + start[:, None].astype(jnp.float32)
    kw = dict(radius=radius, min_support=cfg.cluster_min_support, length=G)
    cl = registration.cluster_peaks(fpos.reshape(-1), med.reshape(-1), fpk.reshape(-1),
                                    gcount, **kw)
    zc = None
    if contour_z is not None:
        # the median filter keeps the heights' NaN pattern: the clusters are the same
        zmed = signal1d.median_filter(contour_z, size=cfg.samples("median"))
        zc = registration.cluster_peaks(fpos.reshape(-1), zmed.reshape(-1), fpk.reshape(-1),
                                        gcount, **kw)[1]
    return gmed, None, cl, zc, fpk


def _drop_outliers(h: np.ndarray, x: np.ndarray, *, cfg: DepthConfig, reference=None):
    """Drops plants whose modified z-score (Iglewicz & Hoaglin) exceeds ``cfg.outlier_z``.

    Method 1's rule (in :func:`_process`, per frame) on a plot's plants: the
    scale is the MAD, at least ``cfg.outlier_mad_floor`` of the median; a zero
    scale keeps every plant; fewer than ``cfg.outlier_min_ref`` reference heights keep
    every plant. ``reference``: the heights the median and MAD are taken from (default
    ``h`` itself).
    """
    keep = _outlier_keep(h, cfg=cfg, reference=reference)
    return h[keep], x[keep]


def _outlier_keep(h: np.ndarray, *, cfg: DepthConfig, reference=None) -> np.ndarray:
    """(N,) bool: the heights :func:`_drop_outliers` keeps."""
    keep = np.ones(np.shape(h), bool)
    ref = h if reference is None else np.asarray(reference, np.float64)
    if cfg.outlier_z <= 0 or ref.size < max(cfg.outlier_min_ref, 1) or h.size == 0:
        return keep
    med = np.median(ref)
    scale = max(float(np.median(np.abs(ref - med))), cfg.outlier_mad_floor * float(med))
    if not scale > 0:
        return keep
    return ~(0.6745 * np.abs(h - med) / scale > cfg.outlier_z)


def leaf_tops(z, h=None, *, cfg: DepthConfig) -> np.ndarray:
    """The plants whose top stands off the row line: leaves, not plants.

    A plant's highest point, its panicle, stands over its stalk, on the row's line
    (a stalk's lean moves it a few cm); where plants are missing, the leaves of the
    plants beside the gap arch over it, and the highest point of such a stretch of
    contour is a leaf's, up to the leaf's reach (tens of cm) off the line: in front of
    it, or behind it where the gap lets the camera see there. The line is the median Z
    of the plot's plants; a plant whose top lies off it by more than
    ``max(cfg.leaf_off_line_m, cfg.leaf_off_line_frac * median(h))`` (either side with
    ``cfg.leaf_off_line_sides = 2``, the default; towards the camera only with 1) is
    taken for a leaf. ``leaf_off_line_m = 0``, fewer than ``cfg.outlier_min_ref``
    plants with a known Z, or an unknown Z: no leaf.

    Args:
      z: (N,) robot-frame Z (m, towards the rows) of the plants' tops, NaN = unknown.
      h: (N,) their heights (m), for ``cfg.leaf_off_line_frac``; None: the distance
        is ``cfg.leaf_off_line_m``.
      cfg: the method's config.

    Returns:
      (N,) bool, True for the leaves.
    """
    z = np.asarray(z, np.float64)
    leaf = np.zeros(z.shape, bool)
    fin = np.isfinite(z)
    if cfg.leaf_off_line_m <= 0 or fin.sum() < max(cfg.outlier_min_ref, 1):
        return leaf
    thr = cfg.leaf_off_line_m
    if cfg.leaf_off_line_frac > 0 and h is not None and np.size(h):
        thr = max(thr, cfg.leaf_off_line_frac * float(np.median(h)))
    off = z - float(np.median(z[fin]))
    if cfg.leaf_off_line_sides == 2:
        off = np.abs(off)
    else:
        off = -off
    return fin & (off > thr)


def _contour_arrays(contour) -> tuple[np.ndarray, np.ndarray]:
    """``(positions, heights)`` of a contour along the row as two (G,) float64 arrays."""
    gx, gc = (np.asarray(a, np.float64).reshape(-1) for a in contour)
    if gx.shape != gc.shape:
        raise ValueError(f"contour positions and heights differ in length: {gx.size} and "
                         f"{gc.size}")
    return gx, gc


def flat_leaves(h, x, z, contour, *, cfg: DepthConfig) -> np.ndarray:
    """The plants whose top is a low, flat bump off the row line: leaves, not plants.

    Where plants are missing (a sparse stand, a wide spacing) the leaves of the plants
    beside the empty row arch over it and their bumps pass for plants; unlike a
    panicle's, a leaf's bump barely rises over the contour towards its neighbours, and
    its top stands beside the line. A plant is a leaf when all three hold (the plants'
    level is the median of the upper half of ``h``, the line the median of ``z``):

    * its prominence, its height over the higher of the contour's lowest points between
      it and its nearest neighbour on either side (the other entries of ``h``; a side
      without a neighbour or without a measured contour sample is left out), is under
      :data:`LEAF_FLAT_PROM_FRAC` of the level;
    * it is lower than :data:`LEAF_FLAT_LOW_FRAC` of the level;
    * its top lies more than :data:`LEAF_FLAT_OFF_LINE_FRAC` of the level off the line.

    The rule holds only where plants are sown at least :data:`LEAF_FLAT_MIN_SPACING_M`
    apart (``cfg.plant_spacing_m``), so that neighbouring panicles do not overlap.
    ``LEAF_FLAT_PROM_FRAC = 0``, a closer spacing, fewer than ``cfg.outlier_min_ref``
    heights or fewer known Z: no leaf. Where it fails: a plant shorter than the plants
    beside it and close to one of them (its bump rides on the neighbour's flank), leaning
    off the line; a leaf along the line.

    Args:
      h: (N,) heights (m); x: (N,) their positions along the row (m).
      z: (N,) robot-frame Z (m) of their tops, NaN = unknown (never a leaf).
      contour: ``(positions, heights)`` of the registered global contour ((G,) m each,
        NaN = unmeasured).
      cfg: the method's config.

    Returns:
      (N,) bool, True for the leaves.
    """
    h = np.asarray(h, np.float64).reshape(-1)
    x = np.asarray(x, np.float64).reshape(-1)
    z = np.asarray(z, np.float64).reshape(-1)
    if not (h.shape == x.shape == z.shape):
        raise ValueError(f"h, x and z must have one length, got {h.size}, {x.size}, {z.size}")
    gx, gc = _contour_arrays(contour)
    leaf = np.zeros(h.shape, bool)
    fin = np.isfinite(z)
    n_min = max(cfg.outlier_min_ref, 2)
    if (LEAF_FLAT_PROM_FRAC <= 0 or h.size < n_min or fin.sum() < n_min
            or cfg.plant_spacing_m < LEAF_FLAT_MIN_SPACING_M):
        return leaf
    med = float(np.median(h))
    top = float(np.median(h[h >= med]))        # the median of the upper half
    line = float(np.median(z[fin]))
    og = np.argsort(gx, kind="stable")
    gx, gc = gx[og], np.concatenate([np.where(np.isnan(gc[og]), np.inf, gc[og]), [np.inf]])
    o = np.argsort(x, kind="stable")
    xs = x[o]
    # the contour's lowest measured sample strictly between consecutive plants
    lo = np.searchsorted(gx, xs[:-1], side="right")
    hi = np.maximum(np.searchsorted(gx, xs[1:], side="left"), lo)
    low = np.minimum.reduceat(gc, np.stack([lo, hi], axis=1).reshape(-1))[0::2]
    low = np.where(hi > lo, low, np.inf)                  # inf: no measured sample there
    valley = np.full((h.size, 2), -np.inf)                # towards the left, right neighbour
    valley[o[1:], 0] = np.where(np.isfinite(low), low, -np.inf)
    valley[o[:-1], 1] = valley[o[1:], 0]
    prom = h - valley.max(axis=1)                         # inf: no side to measure
    return (fin & (prom < LEAF_FLAT_PROM_FRAC * top) & (h < LEAF_FLAT_LOW_FRAC * top)
            & (np.abs(z - line) > LEAF_FLAT_OFF_LINE_FRAC * top))


def leaf_gaps(h, x, *, cfg: DepthConfig, empty=None, z=None, contour=None,
              plants_m=None, with_runs: bool = False) -> tuple[np.ndarray, ...]:
    """Empty stretches of row that leaves arch over, and the peaks they made.

    Where plants are missing, the leaves of the plants on either side arch into the
    gap a fifth or so under the plants' tops, and their bumps pass for a run of
    short plants. Plant heights vary independently along a row, so a run of
    consecutive heights (by position) all lower than the plants' level by more
    than ``cfg.gap_low_z`` scales and by at least :data:`GAP_MIN_DROP` of it,
    spanning at least ``GAP_MIN_PLANTS - 1`` plant spacings (or a run of
    :data:`GAP_DEEP_MIN_PLANTS` heights all :data:`GAP_DEEP_DROP` under the level,
    spanning ``GAP_DEEP_MIN_PLANTS - 1`` spacings), is taken for such a
    gap: its heights are not plants, and no hidden plant is inferred in it. (A
    slow trend of a few % along the row is no gap.)
    The plants' level is the median of the upper half of the heights, which a gap
    holding fewer than half of them does not pull down (the plain median does,
    and then misses the gap); the scale is that of the heights above the median
    (their median distance to it / 0.6745, at least ``cfg.outlier_mad_floor`` of
    the median). ``gap_low_z = 0`` or fewer than ``cfg.outlier_min_ref`` heights:
    no gap. Where the tops' Z and the contour are known, a run whose tops stand on the
    row line (within :data:`GAP_ON_LINE_M` of the plot's median Z, median over the run),
    whose median lies above the deep rule's level and over which the contour stays full
    (never under :data:`GAP_ROW_FULL_FRAC` of the plants' level between consecutive
    heights) is a run of shorter plants and no gap; leaf tops (``empty``) among it are left
    out of that test and stay out of the plants (the registered method makes each one's
    own plant spacing a gap, ``leaf_as = "gap"``).

    Args:
      h: (N,) heights (m); x: (N,) their positions along the row (m).
      cfg: the method's config.
      empty: (N,) bool, entries known not to be plants (leaf tops, :func:`leaf_tops`):
        never kept, left out of the plants' level, and low in a run (a stretch of
        row without plants); default none.
      z: (N,) robot-frame Z (m) of the heights' tops, NaN = unknown; default None:
        every run of low heights is a gap.
      contour: ``(positions, heights)`` of the contour along the row (the registered
        global contour: (G,) m each, NaN = unmeasured, which counts as empty row), for
        the test with ``z``; default None: every run of low heights is a gap.
      plants_m: (R, 2) stretches of row [start, end] (m) known to hold a run of shorter
        plants (the same run's registered ones, ``with_runs``): a run of low heights at
        least half of whose entries lie inside these stretches is no gap (method 1's peaks
        have no Z of their own); default none.
      with_runs: also return the (R, 2) stretches of the runs of low heights that the
        test with ``z`` kept as plants (half a plant spacing beyond their ends); a deeper
        run (:data:`GAP_DEEP_DROP`) inside one of them is no gap either.

    Returns:
      ``(keep, gaps)``: (N,) bool, the heights that are plants, and (G, 2) the
      gaps' [start, end] positions (m, half a plant spacing beyond the run's ends);
      ``(keep, gaps, runs)`` with ``with_runs``.
    """
    h = np.asarray(h, np.float64)
    x = np.asarray(x, np.float64)
    empty = np.zeros(h.shape, bool) if empty is None else np.asarray(empty, bool)
    keep = ~empty
    none = np.zeros((0, 2))
    hp = h[keep]
    if cfg.gap_low_z <= 0 or hp.size < max(cfg.outlier_min_ref, 1):
        return (keep, none, none) if with_runs else (keep, none)
    med = float(np.median(hp))
    up = hp[hp >= med] - med
    scale = max(float(np.median(up)) / 0.6745 if up.size else 0.0,
                cfg.outlier_mad_floor * med)
    top = med + float(np.median(up))           # the median of the upper half
    o = np.argsort(x, kind="stable")
    low = (h[o] < top - max(cfg.gap_low_z * scale, GAP_MIN_DROP * top)) | empty[o]
    deep = (h[o] < (1 - GAP_DEEP_DROP) * top) | empty[o]
    on_line = _shorter_plants(h, x, empty, z, contour, top=top) if (
        z is not None and contour is not None) else (lambda run: False)
    known = none if plants_m is None else np.asarray(plants_m, np.float64).reshape(-1, 2)
    half = cfg.plant_spacing_m / 2
    gaps, runs = [], []
    for mask, n_min in ((low, GAP_MIN_PLANTS), (deep, GAP_DEEP_MIN_PLANTS)):
        # maximal runs of low heights in position order
        edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
        for a, b in zip(edges[0::2], edges[1::2]):
            x0, x1 = x[o[a]], x[o[b - 1]]
            if not (x1 - x0 >= (n_min - 1) * cfg.plant_spacing_m - 1e-9
                    and keep[o[a:b]].any()):
                continue
            if known.size and 2 * _in_gaps(x[o[a:b]], known).sum() >= b - a:
                continue                          # the registered method's shorter plants
            if runs and _in_gaps(x[o[a:b]], np.array(runs)).all():
                continue                          # deeper heights within a run kept
            if on_line(o[a:b]):
                runs.append((x0 - half, x1 + half))
                continue
            keep[o[a:b]] = False
            gaps.append((x0 - half, x1 + half))
    gaps = np.array(gaps).reshape(-1, 2)
    return (keep, gaps, np.array(runs).reshape(-1, 2)) if with_runs else (keep, gaps)


def _shorter_plants(h: np.ndarray, x: np.ndarray, empty: np.ndarray, z, contour, *,
                    top: float):
    """The test of :func:`leaf_gaps` for a run of low heights (given by their indices):
    True when the run's tops stand on the row line and the contour stays full over it."""
    z = np.asarray(z, np.float64).reshape(-1)
    if z.shape != x.shape:
        raise ValueError(f"z must be ({x.size},), got {z.shape}")
    gx, gc = _contour_arrays(contour)
    ref = ~empty & np.isfinite(z)
    if not ref.any():
        return lambda run: False
    line = float(np.median(z[ref]))

    def test(run: np.ndarray) -> bool:
        run = run[~empty[run] & np.isfinite(z[run])]      # a leaf top: its own gap
        zr = z[run]
        if run.size < 2:
            return False
        if (float(np.median(np.abs(zr - line))) > GAP_ON_LINE_M
                or not float(np.median(h[run])) >= (1 - GAP_DEEP_DROP) * top):
            return False
        xs = np.sort(x[run])
        for a, b in zip(xs[:-1], xs[1:]):
            between = gc[(gx > a) & (gx < b)]
            if between.size and not np.all(between >= GAP_ROW_FULL_FRAC * top):  # NaN: empty
                return False
        return True
    return test


def _in_gaps(pos: np.ndarray, gaps: np.ndarray) -> np.ndarray:
    """(N,) bool: the positions that lie in one of the (G, 2) intervals."""
    gaps = np.asarray(gaps, np.float64).reshape(-1, 2)
    return ((pos[:, None] >= gaps[None, :, 0]) & (pos[:, None] <= gaps[None, :, 1])).any(1)


def _outside(pos: np.ndarray, gaps: np.ndarray) -> np.ndarray:
    """The positions that lie in none of the (G, 2) intervals."""
    if gaps.size == 0 or pos.size == 0:
        return pos
    return pos[~_in_gaps(pos, gaps)]


def _drop_empty_gaps(hx: np.ndarray, bound: np.ndarray, level: np.ndarray, seen: np.ndarray,
                     *, cfg: DepthConfig) -> tuple[np.ndarray, np.ndarray]:
    """Keeps the hidden plants whose ``level`` (the contour's median right over them,
    :func:`_contour_level`) reaches ``cfg.hidden_min_frac`` of the median of the heights
    seen (or is unknown): lower, the contour dips there, so the gap is empty row (a
    missing plant), not a plant under a neighbour's panicle."""
    if cfg.hidden_min_frac <= 0 or hx.size == 0 or seen.size == 0:
        return hx, bound
    keep = ~(level < cfg.hidden_min_frac * float(np.median(seen)))
    return hx[keep], bound[keep]


def _contour_level(vals: np.ndarray, d: np.ndarray, *, cfg: DepthConfig) -> np.ndarray:
    """Median of the finite ``vals`` within :data:`HIDDEN_TEST_HALF_FRAC` plant spacings
    (``|d|``, m) of each hidden plant (rows of (Q, n) arrays); NaN where none."""
    near = (np.abs(d) <= HIDDEN_TEST_HALF_FRAC * cfg.plant_spacing_m + 1e-9) & np.isfinite(vals)
    out = np.full(vals.shape[0], np.nan)
    some = near.any(axis=1)
    if some.any():                                   # rows without a value stay NaN
        out[some] = np.nanmedian(np.where(near[some], vals[some], np.nan), axis=1)
    return out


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


#: A camera moving less than this (m) between frames stands still (a stop: the rig's
#: vibration), and its steps are left out of the run's travel (:func:`_run_offsets`):
#: under half a grid sample (``grid_step_m`` 5 mm), below what the shift search resolves.
STANDING_STEP_M = 0.002


def _moving_median(steps: np.ndarray) -> float:
    """Median of the finite ``steps`` the camera moved in (|step| >= STANDING_STEP_M),
    of all finite ones when it never did; 0 when none is finite."""
    st = steps[np.isfinite(steps)]
    if not st.size:
        return 0.0
    moving = st[np.abs(st) >= STANDING_STEP_M]
    return float(np.median(moving if moving.size else st))


def _run_offsets(shift_m, F: int) -> tuple[np.ndarray, float]:
    """Camera offsets (F,) of a run's frames from its first camera, and the median travel.

    ``shift_m[0]`` is ignored; missing shifts are replaced by the run's median step
    while moving (constant travel speed; steps under :data:`STANDING_STEP_M`, a stop,
    left out of it; 0 when none is known), which is also the travel returned.
    """
    sh = np.asarray(shift_m, np.float64).reshape(-1)
    if sh.shape != (F,):
        raise ValueError(f"shift_m must be ({F},), got {sh.shape}")
    steps = sh[1:].copy()
    fin = np.isfinite(steps)
    med = _moving_median(steps)
    steps[~fin] = med
    offset = np.concatenate([[0.0], np.cumsum(steps)])
    return offset, abs(med)


#: A long-baseline shift that differs from the chain of consecutive shifts over the same
#: frames by more than this (m) is taken for a wrong match and left out
#: (:func:`run_offsets`; chosen on tuning seeds 900-931: at 3 cm a noisy rig's stopped
#: frames let wrong matches through and one plot read 11 % off).
REG_BASELINE_GATE_M = 0.01
#: Weight of a missing consecutive shift (replaced by the run's median) in the fit: it only
#: keeps the offsets defined where nothing else ties two frames together.
REG_MISSING_WEIGHT = 1e-3


class RunOffsets(NamedTuple):
    """Camera offsets of a run's frames (:func:`run_offsets`).

    Attributes:
      offset_m: (F,) float64 camera position of each frame (m along travel from the
        run's first camera).
      travel_m: the run's median |consecutive shift| (m; 0 when none is known).
      baseline_lag: frames between the long-baseline pairs (0: none used).
      baseline_pairs: long-baseline pairs that entered the fit.
      check_lag: frames between the pairs that check the offsets (0: not checked; the
        fit's lag, else about :data:`DRIFT_CHECK_BASELINE_M`).
      check_residual: (C,) each checking pair's long-baseline shift minus the offsets'
        difference over the same frames, over the run's travel over them (``check_lag *
        travel_m``): the offsets' relative error there (finite shifts only; None: not
        checked).
    """
    offset_m: np.ndarray
    travel_m: float
    baseline_lag: int = 0
    baseline_pairs: int = 0
    check_lag: int = 0
    check_residual: np.ndarray | None = None


@functools.partial(jax.jit, static_argnames=("cfg",))
def _lag_shifts(contour, lag, *, cfg: DepthConfig):
    """Shift (m) from frame ``f`` to frame ``f + lag`` of (F, K) contours, NaN past the end
    (the per-frame step's search on the same smoothed contours; one compile per bucket)."""
    _, sm = smooth_contours(contour, cfg=cfg)
    F = sm.shape[0]
    j = jnp.arange(F) + lag
    cur = jnp.where((j < F)[:, None], sm[jnp.minimum(j, F - 1)], jnp.nan)
    s, _ = jax.vmap(functools.partial(registration.shift_search,
                                      **_shift_kw(sm.shape[-1], cfg)))(sm, cur)
    return s * cfg.grid_step_m


#: Longest run (frames) the long-baseline fit solves; a longer one keeps the chain.
REG_BASELINE_MAX_FRAMES = 2048
#: Without the long-baseline fit (``reg_baseline_m`` = 0), the chained offsets are checked
#: against shifts over about this baseline (m; the fit's 0.15 m of the slow-pass probe):
#: the ``registration_drift`` QA flag (``QAConfig.depth_drift_frac``).
DRIFT_CHECK_BASELINE_M = 0.15
#: Fewest long-baseline pairs of a plot whose median residual the flag trusts.
DRIFT_MIN_PAIRS = 10


def _baseline_lag(baseline_m: float, travel: float, F: int) -> int:
    """Frames between pairs about ``baseline_m`` apart at ``travel`` m per frame (< F)."""
    return int(min(F - 1, math.floor(baseline_m / travel + 1e-9))) if travel > 0 else 0


def _fit_offsets(F: int, i: np.ndarray, j: np.ndarray, d: np.ndarray,
                 w: np.ndarray) -> np.ndarray:
    """Least-squares offsets ``x`` (F,), ``x[0] = 0``, of the weighted equations
    ``x[j] - x[i] = d``: the normal equations solved directly (float64; the system is
    connected, so they are positive definite once ``x[0]`` is fixed)."""
    n = np.zeros((F, F))
    np.add.at(n, (i, i), w)
    np.add.at(n, (j, j), w)
    np.add.at(n, (i, j), -w)
    np.add.at(n, (j, i), -w)
    rhs = np.bincount(j, w * d, minlength=F) - np.bincount(i, w * d, minlength=F)
    return np.concatenate([[0.0], np.linalg.solve(n[1:, 1:], rhs[1:])])


def run_offsets(contour_m, shift_m, *, cfg: DepthConfig) -> RunOffsets:
    """The camera offsets of one contiguous run of frames of one plot.

    The consecutive shifts (the per-frame step's ``shift_m``; ``shift_m[0]``, relative
    to a frame before the run, is ignored and missing ones are replaced by the run's
    median: constant travel speed) are chained. Each shift's error adds up along the
    chain, and the more frames see a plant (a slow pass), the more its registered
    positions spread. With ``cfg.reg_baseline_m`` > 0 and a median travel of at most
    half of it, every frame is also registered against the frame ``L =
    floor(reg_baseline_m / travel)`` on (the same shift search, on the same smoothed
    contours); pairs more than :data:`REG_BASELINE_GATE_M` off the chain are left out,
    and the offsets are the least-squares fit of both sets of shifts (the metric grid
    only, runs of up to :data:`REG_BASELINE_MAX_FRAMES` frames; else the chain).
    Either way the offsets are checked against the long-baseline shifts (about
    :data:`DRIFT_CHECK_BASELINE_M` without the fit, at least two frames apart):
    ``check_residual``, for the ``registration_drift`` QA flag.

    Args:
      contour_m: (F, K) float32 the run's contours (:func:`process_batch`).
      shift_m: (F,) their shifts (m).
      cfg: the method's config (``reg_baseline_m``; the shift search's).

    Returns:
      :class:`RunOffsets`.
    """
    contour = np.asarray(contour_m, np.float32)
    if contour.ndim != 2:
        raise ValueError(f"contour_m must be (F, K), got {contour.shape}")
    F = contour.shape[0]
    offset, travel = _run_offsets(shift_m, F)
    fit = cfg.reg_baseline_m > 0
    lag = _baseline_lag(cfg.reg_baseline_m if fit else DRIFT_CHECK_BASELINE_M, travel, F)
    if cfg.grid != "metric" or lag < 2:
        return RunOffsets(offset, travel)
    Fb = _bucket(F)
    cpad = np.full((Fb, contour.shape[1]), np.nan, np.float32)
    cpad[:F] = contour
    sl = np.asarray(_lag_shifts(cpad, jnp.int32(lag), cfg=_jit_cfg(cfg)), np.float64)[:F - lag]
    b = 0
    fit = fit and F <= REG_BASELINE_MAX_FRAMES
    if fit:
        ok = np.isfinite(sl) & (np.abs(sl - (offset[lag:] - offset[:-lag]))
                                <= REG_BASELINE_GATE_M)
        if ok.any():
            offset, b = _fit_with_pairs(offset, shift_m, np.flatnonzero(ok), sl, lag), int(ok.sum())
    res = (sl - (offset[lag:] - offset[:-lag])) / (lag * travel)
    return RunOffsets(offset, travel, lag if fit else 0, b, lag, res[np.isfinite(res)])


def _fit_with_pairs(chain: np.ndarray, shift_m, b: np.ndarray, sl: np.ndarray,
                    lag: int) -> np.ndarray:
    """The least-squares offsets of the chain's steps and the long pairs ``b`` (their
    shifts ``sl[b]`` over ``lag`` frames); missing shifts weigh :data:`REG_MISSING_WEIGHT`."""
    F = chain.size
    fin = np.isfinite(np.asarray(shift_m, np.float64).reshape(-1)[1:])
    a = np.arange(F - 1)
    i = np.concatenate([a, b])
    j = np.concatenate([a + 1, b + lag])
    d = np.concatenate([np.diff(chain), sl[b]])
    w = np.concatenate([np.where(fin, 1.0, REG_MISSING_WEIGHT), np.ones(b.size)])
    return _fit_offsets(F, i, j, d, w)


def _given_offsets(offsets, contour, shift_m, F: int, cfg: DepthConfig):
    """``offsets`` (a :class:`RunOffsets` of the run) checked, or :func:`run_offsets`."""
    if offsets is None:
        return run_offsets(contour, shift_m, cfg=cfg)
    if np.shape(np.asarray(shift_m).reshape(-1)) != (F,):
        raise ValueError(f"shift_m must be ({F},), got {np.shape(shift_m)}")
    o = np.asarray(offsets.offset_m, np.float64)
    if o.shape != (F,):
        raise ValueError(f"offsets.offset_m must be ({F},), got {o.shape}")
    return offsets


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
    contour_x = np.asarray(contour_x_m, np.float32)
    if contour_x.ndim == 1:
        contour_x = np.broadcast_to(contour_x, (F, k))
    if contour_x.shape != (F, k):
        raise ValueError(f"contour_x_m must be ({k},) or ({F}, {k}), got {contour_x.shape}")
    return contour, contour_x


def register_plot(contour_m, contour_x_m, shift_m, *, cfg: DepthConfig,
                  fit_mean: bool = True, contour_z_m=None,
                  offsets: RunOffsets | None = None) -> RegisteredPlot:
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
      contour_z_m: (F, K) the Z of the contours' samples
        (:attr:`~cropheight_jax.pipelines.depth.DepthFrames.contour_z_m`): plants whose
        top stands off the row line are leaves (:func:`leaf_tops`; their stretches
        join ``gaps_m``), and so, in a sparse stand, are low, flat bumps off the line
        (:func:`flat_leaves`; their stretches are left to the hidden-plant rule).
        Default None: not tested.
      offsets: the run's :func:`run_offsets` (computed once by a caller that also runs
        :func:`frames_plot` on the run); default None: computed here.

    Returns:
      :class:`RegisteredPlot`. Plants are restricted to the stretch of row the
      run's cameras passed over (first to last camera, ± half the median travel),
      so plants of neighbouring plots in view are not counted (a run of one frame,
      or with no shift known, keeps every plant in view). Plants whose height is
      an outlier for the plot (``cfg.outlier_z``) are dropped.
    """
    contour, contour_x = _run_contours(contour_m, contour_x_m)
    F, k = contour.shape
    ro = _given_offsets(offsets, contour, shift_m, F, cfg)
    offset, travel = ro.offset_m, ro.travel_m
    if cfg.grid == "metric":
        step = cfg.grid_step_m
        x_first = float(metric_grid(cfg)[0])
    else:   # columns: mean column spacing and the X intercept of column 0
        st = np.asarray(sample_step(jnp.asarray(contour_x), cfg=cfg))
        st = st[np.isfinite(st)]
        step = float(np.median(st)) if st.size else cfg.grid_step_m
        icp = contour_x - np.arange(k, dtype=np.float32)[None, :] * step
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
    zpad = None
    if contour_z_m is not None and cfg.leaf_off_line_m > 0:
        cz = np.asarray(contour_z_m, np.float32)
        if cz.shape != (F, k):
            raise ValueError(f"contour_z_m must be ({F}, {k}), got {cz.shape}")
        zpad = np.full((Fb, k), np.nan, np.float32)
        zpad[:F] = np.where(np.isnan(contour), np.nan, cz)
    radius = max(int(round(cfg.cluster_radius_frac * cfg.plant_spacing_m / step)), 1)
    gmed, gpk, cl, zc, fpk = _register(cpad, spad, zpad, cfg=_jit_cfg(cfg), G=G, radius=radius,
                                  peak=registered_peak_samples(cfg))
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
    leaf_gap = np.zeros((0, 2))
    leaf_x = np.zeros(0)
    leaf_h = np.zeros(0, h.dtype)
    flat_x = np.zeros(0)
    z = None if zc is None else np.asarray(zc, np.float64)[sel]
    if z is not None:
        leaf = leaf_tops(z, h, cfg=cfg)
        # a flat bump is no plant; the hidden-plant rule decides whether one stands under it
        flat = flat_leaves(h, x, z, (gpos, gmed), cfg=cfg) & ~leaf
        flat_x = x[flat].astype(np.float64)
        h, x, z, leaf = h[~flat], x[~flat], z[~flat], leaf[~flat]
        leaf_x, leaf_h, leaf_z = x[leaf], h[leaf], z[leaf]
        if cfg.leaf_as == "gap":
            half = 0.5 * cfg.plant_spacing_m
            leaf_gap = np.stack([leaf_x - half, leaf_x + half], axis=1).astype(np.float64)
        h, x, z = h[~leaf], x[~leaf], z[~leaf]
    ok = _outlier_keep(h, cfg=cfg)
    h, x = h[ok], x[ok]
    line = None
    if z is not None:
        z = z[ok]
        line = (gpos, gmed)     # a run of low heights on the row line under a full contour
    if leaf_x.size:
        # a leaf's top marks empty row: it belongs to a run of low heights (leaf_gaps)
        n = h.size
        h, x = np.concatenate([h, leaf_h]), np.concatenate([x, leaf_x])
        z = np.concatenate([z, leaf_z])
        keep, gaps, runs = leaf_gaps(h, x, cfg=cfg, empty=np.arange(h.size) >= n, z=z,
                                     contour=line, with_runs=True)
    else:
        keep, gaps, runs = leaf_gaps(h, x, cfg=cfg, z=z, contour=line, with_runs=True)
    h, x = h[keep], x[keep]
    leaf_x = np.concatenate([leaf_x.astype(np.float64), flat_x])
    gaps = np.concatenate([gaps, leaf_gap])
    estimator = cfg.registered_estimator
    hx = np.zeros(0)
    bound = np.zeros(0)
    if cfg.hidden_plants:
        estimator += f" + hidden plants (spacing {cfg.plant_spacing_m:g} m)"
        if h.size:
            hx = _outside(hidden_plant_positions(x, spacing_m=cfg.plant_spacing_m, lo_m=lo_m,
                                                 hi_m=hi_m), gaps)
        # upper bound of a hidden apex: the highest contour within half a spacing
        if hx.size:
            r = max(int(round(max(HIDDEN_BOUND_HALF_FRAC, HIDDEN_TEST_HALF_FRAC)
                              * cfg.plant_spacing_m / step)), 0)
            gi = np.rint((hx - origin) / step).astype(np.int64)
            win = gi[:, None] + np.arange(-r, r + 1)[None, :]
            inside = (win >= 0) & (win < G)
            vals = np.where(inside, gmed[np.clip(win, 0, G - 1)], np.nan)
            dist = (win - (hx[:, None] - origin) / step) * step
            bound = _row_max(np.where(np.abs(dist) <= HIDDEN_BOUND_HALF_FRAC * cfg.plant_spacing_m
                                      + 1e-9, vals, np.nan))
            level = _contour_level(vals, dist, cfg=cfg)
            hx, bound = _drop_empty_gaps(hx, bound, level, h, cfg=cfg)
    if _registered_censored(cfg):
        estimator += " + censored mean"
    mean = registered_plot_mean(h, bound, cfg=cfg) if fit_mean else math.nan
    n_gap = n_low = 0
    if h.size >= 2:
        between = (gpos >= x.min()) & (gpos <= x.max())
        g = gmed[between]
        n_gap = int(g.size)
        n_low = int(np.sum(~(g >= GAP_LOW_FRAC * float(np.median(h)))))   # NaN counts as low
    return RegisteredPlot(plant_height_m=h.astype(np.float32), plant_x_m=x.astype(np.float32),
                          plant_count=int(h.size + hx.size), global_x_m=gpos,
                          global_contour_m=gmed.astype(np.float32), estimator=estimator,
                          hidden_x_m=hx.astype(np.float32),
                          hidden_bound_m=bound.astype(np.float32), mean_height_m=mean,
                          gap_samples=n_gap, low_samples=n_low, gaps_m=gaps,
                          leaf_x_m=leaf_x, plant_runs_m=runs,
                          gap_length_m=covered_length(gaps, lo_m, hi_m)
                          if np.isfinite(hi_m - lo_m) else 0.0,
                          stretch_m=float(hi_m - lo_m) if np.isfinite(hi_m - lo_m)
                          else math.nan, frame_peaks=np.asarray(fpk)[:F])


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
      plant_height_m: (N',) float32 the peaks the mean takes for plants: those
        outside the stretches of row taken for gaps (leaves arching into empty row).
    """
    peak_height_m: np.ndarray
    peak_x_m: np.ndarray
    hidden_x_m: np.ndarray
    hidden_bound_m: np.ndarray
    mean_height_m: float
    estimator: str
    plant_height_m: np.ndarray = np.zeros(0, np.float32)


@functools.partial(jax.jit, static_argnames=("cfg", "peak"))
def _wide_peaks(contour, *, cfg: DepthConfig, peak: int):
    """The registered method's per-frame peaks (half-window ``peak``) of (F, K) contours."""
    _, sm = smooth_contours(contour, cfg=cfg)
    return peaks.local_peaks(sm, half_window=peak, plateaus=cfg.peak_plateaus)


def _dominant_peaks(contour: np.ndarray, peak_x_m: np.ndarray, *,
                    cfg: DepthConfig, wide=None) -> np.ndarray:
    """(F, P) whether each of a run's frame peaks is also a peak of the registered method's
    wider window (:func:`registered_peak_samples`) on the same frame: True everywhere when
    that window is the step's own (``reg_peak_frac`` = 0, columns grid). ``wide``: the
    (F, K) wide-window peaks when known (:attr:`RegisteredPlot.frame_peaks`), else
    found here."""
    px = np.asarray(peak_x_m, np.float64)
    L = registered_peak_samples(cfg)
    if cfg.grid != "metric" or L <= cfg.samples("peak"):
        return np.ones(px.shape, bool)
    F, k = contour.shape
    if wide is None:
        cpad = np.full((_bucket(F), k), np.nan, np.float32)
        cpad[:F] = contour
        wide = np.asarray(_wide_peaks(cpad, cfg=_jit_cfg(cfg), peak=L))[:F]
    else:
        wide = np.asarray(wide, bool)
        if wide.shape != (F, k):
            raise ValueError(f"frame_peaks must be ({F}, {k}), got {wide.shape}")
    # a wide peak within the step's own half-window of the peak is that peak (the step's
    # peaks stand more than it apart); the tolerance absorbs a sample of rounding
    L0 = cfg.samples("peak")
    near = np.zeros((F, k + 2 * L0), bool)
    for d in range(2 * L0 + 1):
        near[:, d:d + k] |= wide
    i = np.rint((px - float(metric_grid(cfg)[0])) / cfg.grid_step_m)
    i = np.clip(np.where(np.isfinite(i), i, 0), 0, k - 1).astype(np.int64)
    return np.take_along_axis(near[:, L0:L0 + k], i, axis=1) & np.isfinite(px)


def frames_estimator(cfg: DepthConfig) -> str:
    """How the method-1 (``frames``) plot mean is computed under ``cfg`` (for run.json)."""
    out = ("; the plot's outlier peaks left out (outlier_z)"
           if cfg.frames_plot_outliers and cfg.outlier_z > 0 else "")
    if cfg.grid == "metric" and registered_peak_samples(cfg) > cfg.samples("peak"):
        out += (f"; peaks not dominating {cfg.reg_peak_frac:g} plant spacings each side "
                "left out (reg_peak_frac)")
    if cfg.frames_mean == "samples":
        return ("samples (mean of the frames' peak heights, those in the registered "
                f"method's gaps left out{out})")
    return (f"censored (frames' peaks + plants hidden between them, spacing "
            f"{cfg.plant_spacing_m:g} m, bounded by the frames' contours; censored-normal "
            f"ML mean{out})")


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
                cfg: DepthConfig, fit_mean: bool = True, gaps_m=None,
                reference_m=None, leaves_m=None, plants_m=None,
                offsets: RunOffsets | None = None, frame_peaks=None) -> FramesPlot:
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
    hidden plants (:func:`frames_plot_mean`, ``cfg.frames_mean``), and of the peaks only
    those that the registered method's wider window (``cfg.reg_peak_frac``) also finds on
    their frame (a noise bump on a flat layer of leaves is no plant).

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
      gaps_m: (G, 2) stretches of row already known to be gaps (the same run's
        :attr:`RegisteredPlot.gaps_m`, from the registered contour, which sees
        more of the row than a frame's strip), added to the gaps the peaks
        themselves show (:func:`leaf_gaps`); default none.
      reference_m: (N,) the heights of the same run's plants by the registered method
        (:attr:`RegisteredPlot.plant_height_m`): peaks that are outliers against them
        (``cfg.outlier_z``, the registered method's own rule; ``cfg.frames_plot_outliers``)
        are left out of the mean, such as the ground a frame saw through a gap or a
        neighbouring plot's plant; default none (per frame only).
      leaves_m: (L,) positions the registered method took for leaves
        (:attr:`RegisteredPlot.leaf_x_m`): peaks within ``cfg.cluster_radius_frac``
        plant spacings of one are left out of the mean (as the registered method's
        plants, they may stand over a hidden plant); default none.
      plants_m: (R, 2) stretches of row the registered method found to hold runs of
        shorter plants (:attr:`RegisteredPlot.plant_runs_m`): a run of low peaks there is
        no gap (:func:`leaf_gaps`' ``plants_m``); default none.
      offsets: the run's :func:`run_offsets`, as :func:`register_plot`'s; default None:
        computed here.
      frame_peaks: (F, K) bool the same run's :attr:`RegisteredPlot.frame_peaks` (the
        wider window's peaks, found once); default None: found here.

    Returns:
      :class:`FramesPlot`.
    """
    contour, contour_x = _run_contours(contour_m, contour_x_m)
    F, k = contour.shape
    ph = np.asarray(peak_height_m, np.float32)
    px = np.asarray(peak_x_m, np.float32)
    if ph.ndim != 2 or ph.shape[0] != F or px.shape != ph.shape:
        raise ValueError(f"peak_height_m and peak_x_m must both be ({F}, P), got "
                         f"{ph.shape} and {px.shape}")
    ro = _given_offsets(offsets, contour, shift_m, F, cfg)
    offset, travel = ro.offset_m, ro.travel_m
    fin = np.isfinite(ph) & np.isfinite(px)
    h = ph[fin]
    x = (px.astype(np.float64) + offset[:, None])[fin]
    at_leaf = np.zeros(h.shape, bool)
    if leaves_m is not None and np.size(leaves_m):
        r = cfg.cluster_radius_frac * cfg.plant_spacing_m
        lv = np.asarray(leaves_m, np.float64).reshape(-1)
        at_leaf = (np.abs(x[:, None] - lv[None, :]) <= r).any(axis=1)
    keep, gaps = leaf_gaps(h, x, cfg=cfg, empty=at_leaf, plants_m=plants_m)
    keep &= _dominant_peaks(contour, px, cfg=cfg, wide=frame_peaks)[fin]
    if gaps_m is not None and np.size(gaps_m):
        known = np.asarray(gaps_m, np.float64).reshape(-1, 2)
        keep &= ~_in_gaps(x, known)
        gaps = np.concatenate([gaps, known])
    hm, xm = h[keep], x[keep]                   # the mean's plants (the samples stay h)
    if cfg.frames_plot_outliers and reference_m is not None:
        hm, xm = _drop_outliers(hm, xm, cfg=cfg, reference=reference_m)
    hx = np.zeros(0)
    bound = np.zeros(0)
    if cfg.frames_mean == "censored" and hm.size:
        lo_m, hi_m = _run_stretch(offset, travel)
        hx = _outside(hidden_plant_positions(xm, spacing_m=cfg.plant_spacing_m, lo_m=lo_m,
                                             hi_m=hi_m), gaps)
        if np.isfinite(lo_m):   # interior gaps beyond the stretch (peaks of a full view)
            hx = hx[(hx >= lo_m) & (hx <= hi_m)]
    if hx.size:
        Fb = _bucket(F)
        cpad = np.full((Fb, k), np.nan, np.float32)
        cpad[:F] = contour
        med = np.asarray(_median_contours(cpad, cfg=_jit_cfg(cfg)))[:F]
        near = np.argmin(np.abs(hx[:, None] - offset[None, :]), axis=1)     # (Q,) frame
        d = contour_x[near].astype(np.float64) + offset[near, None] - hx[:, None]  # (Q, K)
        vals = med[near]
        bound = _row_max(np.where(np.abs(d) <= HIDDEN_BOUND_HALF_FRAC * cfg.plant_spacing_m
                                  + 1e-9, vals, np.nan))
        hx, bound = _drop_empty_gaps(hx, bound, _contour_level(vals, d, cfg=cfg), hm, cfg=cfg)
    mean = frames_plot_mean(hm, bound, cfg=cfg) if fit_mean else math.nan
    return FramesPlot(peak_height_m=h.astype(np.float32), peak_x_m=x.astype(np.float32),
                      hidden_x_m=hx.astype(np.float32), hidden_bound_m=bound.astype(np.float32),
                      mean_height_m=mean, estimator=frames_estimator(cfg),
                      plant_height_m=hm.astype(np.float32))


# ---------------------------------------------------------------------------------------
class PlotEvidence(NamedTuple):
    """What a depth plot's QA looks at (pooled over its runs of frames).

    Attributes:
      frames: frames of the plot.
      frames_with_contour: of them, frames with a measurement in the band.
      row_offset_m: (F,) |Z used - the session's row| per frame (m; NaN unknown).
      band_coverage: (F,) fraction of the image columns with a band pixel.
      heights_m: the plot's registered plant heights (m).
      mean_frames_m, mean_registered_m: the two methods' plot means (NaN: none).
      gap_samples, low_samples: :attr:`RegisteredPlot.gap_samples` / ``low_samples``, summed.
      mast_height_m: the camera's height (m).
      ground_offset_m: the height the calibration gives the ground fitted to the
        session's frames, at the measured row (m; NaN: not checked).
      roll_error_deg: that ground's camera roll minus the calibration's (degrees; NaN:
        not checked).
      view_top_m: the highest point the camera sees at the measured row's distance
        (:func:`view_top_height`; inf when the frame's top edge looks upwards).
      view_bottom_m: the lowest point it sees there (:func:`view_bottom_height`; -inf:
        unknown).
      drift_residual: (C,) the long-baseline pairs' relative residuals against the
        offsets of the plot's runs (:attr:`RunOffsets.check_residual`, pooled).
      gap_cover: the fraction of the plot's runs' stretches of row the registered
        method took for gaps (:attr:`RegisteredPlot.gap_length_m` over ``stretch_m``,
        summed over the runs).
      noise_1m_m: the session's depth noise at 1 m (m; NaN: unknown), which widens the
        ``ground_offset`` limit (:meth:`~cropheight_jax.config.QAConfig.depth_ground_offset_limit_m`).
      ground_seen_frac: the fraction of the plot's frames whose heights stand on the
        ground they saw near the row (:func:`local_ground`; NaN: on the session's plane
        alone, ``local_ground`` off or frames of an older run).
      height_noise_m: the height noise of one smoothed pixel at the measured row and the
        plot's height (:func:`row_height_noise`; NaN: unknown).
    """
    frames: int
    frames_with_contour: int
    row_offset_m: np.ndarray
    band_coverage: np.ndarray
    heights_m: np.ndarray
    mean_frames_m: float
    mean_registered_m: float
    gap_samples: int
    low_samples: int
    mast_height_m: float
    view_top_m: float = math.inf
    ground_offset_m: float = math.nan
    view_bottom_m: float = -math.inf
    roll_error_deg: float = math.nan
    drift_residual: np.ndarray | None = None
    gap_cover: float = 0.0
    noise_1m_m: float = math.nan
    ground_seen_frac: float = math.nan
    height_noise_m: float = math.nan


def row_height_noise(calibration, z_row_m: float, height_m: float, noise_1m_m: float, *,
                     smooth_radius: int) -> float:
    """Standard deviation (m) of one smoothed pixel's height at the measured row.

    A stereo depth ``z`` along the optical axis carries noise ``noise_1m_m z^2``; a pixel's
    point moves along its ray with its depth, so its height above the plane moves by
    ``(mast - h) noise_1m_m z`` for a point at height ``h`` (``z = (mast - h) sin(pitch) +
    z_row cos(pitch)``, any pixel, roll neglected). The step's edge-aware mean averages up
    to ``(2 r + 1)^2`` pixels, dividing it by ``2 r + 1`` at best (fewer taps pass at a
    plant's edges, and a sensor's noise is correlated between neighbours). The
    per-column maximum of such heights reads high by about one to two of it (the
    ``noisy_depth`` flag).

    Args:
      calibration: the session's depth attributes (``camera_pitch_deg``, ``mast_height_m``).
      z_row_m: horizontal distance of the measured row (m).
      height_m: the plot's height (m).
      noise_1m_m: the session's depth noise at 1 m (m).
      smooth_radius: ``DepthConfig.depth_smooth_radius`` (0: no smoothing).

    Returns:
      The standard deviation (m); NaN when an input is unknown or the point is not below
      the camera.
    """
    drop = float(calibration["mast_height_m"]) - float(height_m)
    pitch = math.radians(float(calibration["camera_pitch_deg"]))
    z = drop * math.sin(pitch) + float(z_row_m) * math.cos(pitch)
    if not (math.isfinite(z) and math.isfinite(noise_1m_m) and drop > 0 and z > 0):
        return math.nan
    return drop * float(noise_1m_m) * z / (2 * max(int(smooth_radius), 0) + 1)


def view_bottom_height(calibration, z_row_m: float, *, rows: int) -> float:
    """Height (m) where the ray of the frame's bottom pixel row crosses the distance ``z_row_m``.

    Plants shorter than this at the measured row are under the bottom edge of the view:
    the camera does not see them (the ``row_base_hidden`` flag). The ray is the one at
    the principal point's column: a rolled camera's (``camera_roll_deg``) edge is tilted,
    lower at one end and higher at the other, and a plant passing through the frame is
    seen by the frames that have it on the better half, at least half of them when it
    clears the edge's middle (the registered method takes the median over the frames).

    Args:
      calibration: the session's depth attributes (``fy``, ``cy``, ``camera_pitch_deg``,
        ``mast_height_m``, the optional ``camera_roll_deg``, absent = 0).
      z_row_m: horizontal distance of the measured row (m); NaN gives -inf.
      rows: the frame's height H (pixels); its bottom edge is row ``H - 0.5``.

    Returns:
      The height (m); -inf when that ray looks level or upwards (it never meets the row
      from above) or the distance is unknown.
    """
    up = -(rows - 0.5 - float(calibration["cy"])) / float(calibration["fy"])
    h = _edge_height(calibration, z_row_m, up)
    return -math.inf if h is None else h


def _edge_height(calibration, z_row_m: float, up: float) -> float | None:
    """Height (m) at horizontal distance ``z_row_m`` of the ray through the principal
    point's column with upward slope ``up`` (y/z, y up, in the camera's image), in the level
    camera of :func:`~cropheight_jax.kernels.geometry.to_robot_frame` (its roll undone);
    None where that ray does not come down onto the distance from above (it looks level,
    upwards or backwards) or the distance is NaN."""
    roll = math.radians(float(calibration.get("camera_roll_deg", 0.0)))
    down = math.radians(float(calibration["camera_pitch_deg"])) - math.atan(up * math.cos(roll))
    if not math.isfinite(z_row_m) or not 0 < down < math.pi / 2:
        return None
    return float(calibration["mast_height_m"]) - z_row_m * math.tan(down)


def view_top_height(calibration, z_row_m: float) -> float:
    """Height (m) where the ray of the frame's top pixel row crosses the distance ``z_row_m``.

    Plants taller than this at the measured row are cut off by the top edge of the
    view: their heights read low (the ``near_camera`` flag). The ray is the one at the
    principal point's column (a rolled camera's tilted edge: see
    :func:`view_bottom_height`).

    Args:
      calibration: the session's depth attributes (``fy``, ``cy``, ``camera_pitch_deg``,
        ``mast_height_m``, the optional ``camera_roll_deg``, absent = 0).
      z_row_m: horizontal distance of the measured row (m); NaN gives inf.

    Returns:
      The height (m), inf when the top row looks level or upwards.
    """
    up = (float(calibration["cy"]) + 0.5) / float(calibration["fy"])
    h = _edge_height(calibration, z_row_m, up)
    return math.inf if h is None else h


def plot_qa(ev: PlotEvidence, *, qa) -> tuple[str, ...]:
    """The QA flags of a depth plot (both methods), names of :data:`cropheight_jax.engine.qa.FLAGS`.

    Args:
      ev: the plot's :class:`PlotEvidence`.
      qa: the run's :class:`~cropheight_jax.config.QAConfig` (thresholds).

    Returns:
      The flags raised (any order).
    """
    from cropheight_jax.engine.qa import few_frames
    flags = []
    off = np.asarray(ev.row_offset_m, np.float64)
    off = off[np.isfinite(off)]
    if off.size and (np.median(off) > qa.depth_row_moved_m
                     or np.mean(off > qa.depth_row_moved_m) > qa.depth_row_off_frac):
        flags.append("row_moved")
    if few_frames(ev.frames_with_contour, ev.frames, qa):
        flags.append("few_frames")
    cov = np.asarray(ev.band_coverage, np.float64)
    cov = cov[np.isfinite(cov)]
    if not cov.size or np.median(cov) < qa.depth_min_coverage:
        flags.append("low_coverage")
    h = np.asarray(ev.heights_m, np.float64)
    h = h[np.isfinite(h)]
    ceiling = min(ev.mast_height_m, ev.view_top_m) - qa.depth_camera_margin_m
    if h.size and np.percentile(h, 95) > ceiling:
        flags.append("near_camera")
    if ev.view_bottom_m > qa.depth_view_bottom_m:
        flags.append("row_base_hidden")
    a, b = ev.mean_frames_m, ev.mean_registered_m
    if math.isfinite(a) != math.isfinite(b) or (
            math.isfinite(a) and abs(a - b) > qa.depth_disagree_frac * 0.5 * (a + b)):
        flags.append("methods_disagree")     # one method found plants, the other none
    # heights on the ground seen near the row do not stand on the calibration's plane: a
    # mast height or pitch off moves that ground and the plants at the row alike
    on_seen = ev.ground_seen_frac >= qa.depth_min_ground_seen    # NaN compares False
    if (qa.depth_ground_offset_m > 0 and not on_seen
            and abs(ev.ground_offset_m) > qa.depth_ground_offset_limit_m(ev.noise_1m_m)):
        flags.append("ground_offset")       # NaN (not checked) compares False
    if qa.depth_roll_deg > 0 and abs(ev.roll_error_deg) > qa.depth_roll_deg:
        flags.append("camera_roll")
    r = np.asarray(ev.drift_residual if ev.drift_residual is not None else (), np.float64)
    if (qa.depth_drift_frac > 0 and r.size >= DRIFT_MIN_PAIRS
            and abs(np.median(r)) > qa.depth_drift_frac):
        flags.append("registration_drift")
    if (qa.depth_low_plant_frac > 0 and h.size >= 3
            and h.min() < qa.depth_low_plant_frac * np.median(h)):
        flags.append("low_plants")
    means = [m for m in (a, b) if math.isfinite(m)]
    if (qa.depth_max_noise_frac > 0 and means
            and ev.height_noise_m > qa.depth_max_noise_frac * float(np.mean(means))):
        flags.append("noisy_depth")            # NaN compares False
    if h.size < qa.depth_min_plants:
        flags.append("few_plants")
    if ev.gap_samples and ev.low_samples > qa.depth_max_gap_frac * ev.gap_samples:
        flags.append("row_gaps")
    if qa.depth_max_gap_cover < 1 and ev.gap_cover > qa.depth_max_gap_cover:
        flags.append("large_gaps")
    return tuple(flags)
