"""Band estimation of the side-view colour method: the crop's colour band of a session,
fitted and verified on frames sampled over it, apart from the jitted per-frame step.

What separates the crop from the background, and when nothing does, is in
``docs/side_method.md``. In short: the crop is what is connected to the bottom of the
frame (above the ground row), the background what lies above the canopy, the rule the
height line uses. :func:`estimate_band`

1. takes the crop's colour from the **crop body**: rows just above the ground row (or
   the frame's bottom edge when the ground row lies below it), rows that are crop
   whatever the plot's height;
2. finds the height line of every sample frame with a **core band** (the body's hue
   range, its 10th-percentile saturation and value as lower bounds), which a background
   of the crop's hue but less saturated or darker cannot enter;
3. pairs, per sample frame and column, crop pixels just below that line with background
   pixels as far above it and moves each lower / hue bound of the wide band (the body's
   1-99 % range) to the median of their 50/50 mixtures, as far as the crop allows
   (``SideConfig.band_body_loss``); a saturation or value lower bound moves up only where
   that rejects more background than crop; the binarisation level is measured at the
   working level, next to the line found there on :data:`LEVEL_FRAMES` sample frames;
4. **verifies** the fitted band: its line must not sit above the core band's (a band that
   admits the background above the crop moves the line up onto it); where it does, the
   core band is kept. Then, per plot of the sampled frames, the background right above
   the line (its in-band fraction) and the texture right below it against the body's
   (a layer of another texture on top of the crop: a background the band cannot
   separate) are measured; these verdicts feed the plot's QA flags.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cropheight_jax import buffers
from cropheight_jax.config.side import SideConfig
from cropheight_jax.kernels import color, contours, filters, morphology, pyramid
from cropheight_jax.pipelines.side_rgb import MIN_V_LO, HueBand, _large_transition_top, _planes

#: Rows below the boundary that the band refinement skips (mixed pixels), working level.
REFINE_GAP_ROWS = 2
#: Hue search half width (hue units) around the scanned mode.
HUE_SEARCH = 15
#: Percentiles (%) of the crop sample that bound the first-pass (wide) band.
SCAN_PERCENTILES = (1.0, 99.0)
#: Percentile (%) of the crop body's saturation and value that bounds the core band.
CORE_PERCENTILE = 10.0
#: Fraction of the background sample that must compete on a bound (pass the
#: other bounds, lie on the bound's side of the crop) for the bound to move.
MIN_COMPETING = 0.02
#: A background value is outside the crop's range on a channel beyond this
#: percentile of the crop sample (and 100 minus it for upper bounds).
CROP_RANGE_PERCENTILE = 5.0
#: Clip of the estimated binarisation level.
LEVEL_RANGE = (0.2, 0.8)
#: Crop body rows: from ``BODY_ROWS[0]`` to ``BODY_ROWS[1]`` of the frame height above
#: the ground row (or the frame's bottom edge, whichever is higher).
BODY_ROWS = (0.08, 0.02)
#: Sample frames on which the binarisation level is measured at the working level.
LEVEL_FRAMES = 4
#: Depth below the line (fraction of the frame height) of the crop whose saturation and
#: value the band's lower bounds must keep (all but ``SideConfig.band_body_loss`` of it).
NEAR_DEPTH = 0.14


class BandEstimate(NamedTuple):
    """A session's band and what its verification found.

    Attributes:
      band: the :class:`~cropheight_jax.pipelines.side_rgb.HueBand` the step uses.
      source: ``"fitted"`` (the refined band), ``"core"`` (the refined band moved the
        line onto the background, the core band was kept) or ``"given"`` (``cfg.hue_band``).
      line_rise_px: median over sample frames of how far (working rows) the fitted band's
        line sat above the core band's (what the verification tested).
      background_in_band: fraction of the background pixels right above the line that the
        band accepts (all sample frames).
      texture_ratio: texture anisotropy right below the line over the crop body's (1: the
        same; far below 1: another layer, e.g. a tree line, lies on top of the crop).
      plots: per plot row of the sampled frames, ``{"background_in_band", "texture_ratio",
        "frames"}``.
    """
    band: HueBand
    source: str
    line_rise_px: float
    background_in_band: float
    texture_ratio: float
    plots: dict

    _SOURCES = ("fitted", "core", "given")

    def to_saved(self) -> dict:
        """The verification as NumPy arrays (``bandcheck__*``), for a run's saved parameters."""
        keys = sorted(self.plots)
        col = lambda k: np.array([self.plots[p][k] for p in keys], np.float64)
        return {"bandcheck__plot": np.array(keys, np.int64),
                "bandcheck__background_in_band": col("background_in_band"),
                "bandcheck__texture_ratio": col("texture_ratio"),
                "bandcheck__frames": col("frames"),
                "bandcheck__summary": np.array([self._SOURCES.index(self.source),
                                                self.line_rise_px, self.background_in_band,
                                                self.texture_ratio], np.float64)}

    @classmethod
    def from_saved(cls, band: HueBand, saved) -> "BandEstimate":
        """Inverse of :meth:`to_saved` (``band``: the saved band)."""
        sm = np.asarray(saved["bandcheck__summary"], np.float64)
        plots = {int(p): {"background_in_band": float(b), "texture_ratio": float(t),
                          "frames": int(f)}
                 for p, b, t, f in zip(np.asarray(saved["bandcheck__plot"]),
                                       np.asarray(saved["bandcheck__background_in_band"]),
                                       np.asarray(saved["bandcheck__texture_ratio"]),
                                       np.asarray(saved["bandcheck__frames"]))}
        return cls(band, cls._SOURCES[int(sm[0])], float(sm[1]), float(sm[2]), float(sm[3]),
                   plots)


@functools.partial(jax.jit, static_argnames=("cfg",))
def _hsv_working(frames, *, cfg: SideConfig):
    """(S, H, W, 3) uint8 -> (S, 6, h, w) uint8: H, S, V, R, G, B at the working level."""
    r, g, b = _planes(frames, cfg=cfg)
    return jnp.stack(color.rgb_to_hsv_planes(r, g, b) + (r, g, b), axis=1)


@functools.partial(jax.jit, static_argnames=("cfg",))
def _hsv_coarse(frames, *, cfg: SideConfig):
    """(S, H, W, 3) uint8 -> (S, 6, h2, w2) uint8: H, S, V, R, G, B of every second row and
    column of the working level (the band's coarse level; the pyramid's last level is
    computed at those pixels only)."""
    small = pyramid.pyr_down_levels_every_second(frames, levels=cfg.pyramid_levels,
                                                 channels_last=True)
    r, g, b = (small[..., c] for c in range(3))
    return jnp.stack(color.rgb_to_hsv_planes(r, g, b) + (r, g, b), axis=1)


@jax.jit
def _rgb_to_hsv_jit(rgb):
    return color.rgb_to_hsv(rgb)


def _rgb_to_hsv_np(rgb: np.ndarray) -> np.ndarray:
    """``(N, 3)`` uint8 RGB -> ``(N, 3)`` uint8 HSV, N padded to a power of two (few compiles)."""
    n = rgb.shape[0]
    size = max(1024, 1 << max(n - 1, 1).bit_length())
    buf = np.zeros((size, 1, 3), np.uint8)
    buf[:n, 0] = rgb
    return np.asarray(_rgb_to_hsv_jit(buf))[:n, 0]


@functools.partial(jax.jit, static_argnames=("cfg",))
def _single_frame_columns(hsv, band: HueBand, *, cfg: SideConfig):
    """Per-column boundary rows (working level, int32, -1 = none) of each frame on its own
    (hue segmentation, no ROI, no inter-frame sum).

    The band scan's own rule for locating the boundary roughly: the occupancy is the
    band mask and the threshold ``band.level``, whatever ``cfg.binarize_on`` and
    ``cfg.binarize_level`` say (with ``"mask"`` and no fixed level it equals the
    pipeline's first-frame columns: tests/pipelines/test_side_band_columns.py).

    Args:
      hsv: ``(S, 3+, h, w)`` uint8 H, S, V planes at the working level (from
        :func:`_hsv_working`; the segmented gray is >= 1 exactly on the band
        mask, so the mask alone gives the occupancy).
    """
    lo, hi = band.bounds()
    mask = color.hue_band_mask(hsv[:, 0], hsv[:, 1], hsv[:, 2], lo, hi)
    occ = mask.astype(jnp.float32)
    bfield = filters.box_mean(occ, size=cfg.mean_filter_size)
    closed = bfield >= band.level
    if cfg.morphology_size > 1:
        closed = morphology.close(closed, size=cfg.morphology_size)
    h = hsv.shape[-2]
    edges = contours.rising_edges(closed) & (filters.sobel_dy(closed) > 0)
    t = _large_transition_top(closed, edges, cfg=cfg)
    return jnp.where((t > 0) & (t < h), t, -1)


def _chunked(fn, frames, *args, cfg: SideConfig, given=None):
    """``fn(frames[a:a + 1], *args, cfg=cfg)`` frame by frame (one compile), concatenated.

    One frame per call is the fastest on a CPU (1080p intermediates stay in cache;
    ``docs/measurements.md``) and compiles no slower. ``given``: ``{a: result}`` of frames
    already computed (skipped).
    """
    out = None
    given = given or {}
    for a in range(len(frames)):
        res = given[a][None] if a in given else np.asarray(fn(frames[a:a + 1], *args, cfg=cfg))
        if out is None:
            out = np.empty((len(frames),) + res.shape[1:], res.dtype)
        out[a] = res[0]
    return out


def _circ(h, h0):
    """Signed hue difference h - h0 in [-90, 90) (int32)."""
    return (np.asarray(h, np.int32) - np.int32(h0) + 90) % 180 - 90


def _circ_lut(h0: int) -> np.ndarray:
    """``_circ(v, h0)`` for every uint8 v, as an int16 table (index it with hue planes)."""
    return _circ(np.arange(256), h0).astype(np.int16)


def _percentile_from_counts(counts: np.ndarray, lo: int, q):
    """``np.percentile(x, q)`` (method "linear") of integer data given as a histogram.

    ``counts[k]`` is how many samples equal ``lo + k``. Same float64 arithmetic
    as NumPy (virtual index ``(n - 1) q / 100``, its ``_lerp``), so the result is
    identical without materialising or partitioning the samples.

    Args:
      counts: (K,) int counts, sum >= 1.
      lo: value of bin 0.
      q: percentile (float) or sequence of them.

    Returns:
      float, or (len(q),) float64 array for a sequence.
    """
    cum = np.cumsum(counts)
    n = int(cum[-1])
    if n == 0:
        raise ValueError("percentile of an empty sample")

    def order_stat(i: int) -> int:      # sorted(x)[i]
        return lo + int(np.searchsorted(cum, i, side="right"))

    def one(qq: float) -> float:
        qf = float(np.true_divide(qq, 100))
        virtual = (n - 1) * qf
        if virtual >= n - 1:
            return float(order_stat(n - 1))
        if virtual < 0:
            return float(order_stat(0))
        prev = math.floor(virtual)
        a, b = order_stat(prev), order_stat(prev + 1)
        t = virtual - prev
        d = b - a
        return float(b - d * (1 - t)) if t >= 0.5 else float(a + d * t)

    if np.ndim(q) == 0:
        return one(q)
    return np.array([one(x) for x in q], np.float64)


def _percentile_int(x: np.ndarray, q: float) -> float:
    """``np.percentile(x, q)`` of a non-empty integer sample, exactly, from its histogram."""
    lo = int(x.min())
    return _percentile_from_counts(np.bincount(x - lo), lo, q)


def _mixture_bound(crop_vals, bg_vals, mix_vals, crop_pass, bg_pass, mix_pass, kind, current,
                   min_count, body_edge, guard=False):
    """Bound at the median of the 50/50 crop/background mixtures that it decides.

    A boundary pixel half covered by crop should be accepted with probability
    1/2 (then the boundary is unbiased). The pairs (crop pixel, background
    pixel) that this bound decides are those whose 50/50 mixture passes every
    other bound (``mix_pass``) and whose background value lies outside the
    crop's range on this channel (beyond its 5th / 95th percentile); the bound
    is the median of their mixtures' values, but never inside that crop range
    (the band keeps >= 95 % of the crop on each channel). With fewer than
    ``min_count`` such pairs the bound decides nothing at the boundary and
    ``current`` is kept. With ``guard`` (the saturation and value lower bounds,
    which may cut into the crop down to ``body_edge``), a move that tightens the
    bound is kept only where it lowers the balanced error of the paired samples
    (crop rejected plus background accepted, among those passing the other
    bounds): a bound that a few background pixels compete on never cuts more crop
    than background (the crop's holes would lower the line more than those
    pixels raise it).

    Args:
      crop_vals, bg_vals, mix_vals: (N,) int values of one channel of the
        paired crop, background and mixture samples.
      crop_pass, bg_pass, mix_pass: (N,) bool, the crop / background / mixture
        samples passing the other bounds.
      kind: "lo" (keep values >= bound) or "hi" (keep values <= bound).
      current: the bound so far.
      min_count: minimum number of deciding pairs.
      body_edge: the same percentile of the crop body (the scan's sample
        rows); the bound never cuts into it either.
      guard: keep the move only where it lowers the balanced error.

    Returns:
      int bound.
    """
    c = crop_vals[crop_pass]
    if c.size == 0:
        return current
    edge = _percentile_int(c, CROP_RANGE_PERCENTILE if kind == "lo"
                           else 100 - CROP_RANGE_PERCENTILE)
    sel = mix_pass & ((bg_vals < edge) if kind == "lo" else (bg_vals > edge))
    if sel.sum() < min_count:
        return current
    m = _percentile_int(mix_vals[sel], 50.0)
    # fault tolerance: a bound never rejects more than the crop's outer percentiles,
    # next to the boundary or in the body of the crop
    if kind == "lo":
        new = int(np.floor(min(m, edge, body_edge)))
        keep = lambda x, bound: x >= bound
    else:
        new = int(np.ceil(max(m, edge, body_edge)))
        keep = lambda x, bound: x <= bound
    if not guard or not ((new > current) if kind == "lo" else (new < current)):
        return new
    bg = bg_vals[bg_pass]

    def balanced_error(bound):
        return int((~keep(c, bound)).sum()) + int(keep(bg, bound).sum())

    return new if balanced_error(new) < balanced_error(current) else current




def _body_rows(h: int, ground_row: float | None, cfg: SideConfig) -> slice:
    """Rows (working level) of the crop body: just above the ground row or the bottom edge."""
    if ground_row is None:
        r0, r1 = (int(round(f * h)) for f in cfg.band_sample_rows)
        return slice(r0, max(r1, r0 + 1))
    bottom = min(float(ground_row), float(h))
    r1 = int(round(bottom - BODY_ROWS[1] * h))
    r0 = int(round(bottom - BODY_ROWS[0] * h))
    r1 = min(max(r1, 2), h)
    return slice(max(min(r0, r1 - 2), 0), r1)


def _scan(hsv, rows, cfg: SideConfig):
    """Hue mode and the wide / core bands of the crop body rows.

    Returns:
      ``(h0, wide, core, body)``: wide and core ``[h_lo, h_hi, s_lo, s_hi, v_lo, v_hi]``;
      ``body``: the body's (5, 95) % hue offsets, saturation and value.
    """
    hs, ss, vs = hsv[:, 0, rows], hsv[:, 1, rows], hsv[:, 2, rows]
    chrom = (ss >= cfg.scan_min_saturation) & (vs >= cfg.scan_min_value)
    hc = hs[chrom]
    if hc.size == 0:
        raise ValueError("no chromatic pixel in the crop body rows: cannot scan the crop hue")
    hist = np.bincount(hc, minlength=color.HUE_RANGE).astype(np.float64)
    k = np.array([1, 2, 3, 2, 1], np.float64)
    smooth = sum(k[i] * np.roll(hist, i - 2) for i in range(5))
    h0 = int(np.argmax(smooth))
    dh_all = _circ_lut(h0)[hc]
    near = np.abs(dh_all) <= HUE_SEARCH
    dh_counts = np.bincount(dh_all[near] + HUE_SEARCH, minlength=2 * HUE_SEARCH + 1)
    s_counts = np.bincount(ss[chrom][near], minlength=256)
    v_counts = np.bincount(vs[chrom][near], minlength=256)
    pct_dh = functools.partial(_percentile_from_counts, dh_counts, -HUE_SEARCH)
    pct_s = functools.partial(_percentile_from_counts, s_counts, 0)
    pct_v = functools.partial(_percentile_from_counts, v_counts, 0)
    p_lo, p_hi = SCAN_PERCENTILES
    tol = cfg.hue_tolerance
    h_lo = (h0 + int(np.floor(pct_dh(p_lo))) - tol) % 180
    h_hi = (h0 + int(np.ceil(pct_dh(p_hi))) + tol) % 180
    wide = [h_lo, h_hi, int(pct_s(p_lo)), 255, max(int(pct_v(p_lo)), MIN_V_LO), 255]
    core = [h_lo, h_hi, int(pct_s(CORE_PERCENTILE)), 255,
            max(int(pct_v(CORE_PERCENTILE)), MIN_V_LO), 255]
    q = (CROP_RANGE_PERCENTILE, 100 - CROP_RANGE_PERCENTILE)
    body = {"h": pct_dh(q), "s": pct_s(q), "v": pct_v(q),
            "s_loss": pct_s(100 * cfg.band_body_loss), "v_loss": pct_v(100 * cfg.band_body_loss)}
    return h0, wide, core, body


def _pairs(hsv, tops, cfg: SideConfig):
    """Crop pixels just below each column's line and background pixels as far above it.

    Returns:
      ``(crop (N, 6), bg (N, 6), frame (N,))`` int32 HSV + RGB samples and their sample
      frame, or None with fewer than 100 pairs.
    """
    _, _, h, w = hsv.shape
    depth = max(cfg.mean_filter_size, 4)
    # the binarised mean filter cannot follow features narrower than its window
    # (ears, dips), so crop may reach ~half a window above the found boundary
    gap_bg = max(REFINE_GAP_ROWS, cfg.mean_filter_size // 2 + 1)
    fi, ci = np.nonzero(tops >= 0)
    t = tops[fi, ci]
    crop_rows = t[:, None] + np.arange(REFINE_GAP_ROWS, REFINE_GAP_ROWS + depth)[None, :]
    bg_rows = t[:, None] - np.arange(gap_bg, gap_bg + depth)[None, :]     # same frame, column
    ok = (crop_rows < h) & (bg_rows >= 0)
    ff = np.broadcast_to(fi[:, None], crop_rows.shape)[ok]
    cc = np.broadcast_to(ci[:, None], crop_rows.shape)[ok]
    if ff.size < 100:
        return None
    step = max(1, ff.size // 200000)  # deterministic subsample for speed
    ff, cc = ff[::step], cc[::step]
    crop = hsv[ff, :, crop_rows[ok][::step], cc].astype(np.int32)
    bg = hsv[ff, :, bg_rows[ok][::step], cc].astype(np.int32)
    return crop, bg, ff


def _in_band(x, band, h0):
    """(N,) bool: HSV samples ``x`` (N, 3+) inside ``band`` (list of six bounds)."""
    d = _circ_lut(h0)[x[:, 0]]
    lo, hi = int(_circ(band[0], h0)), int(_circ(band[1], h0))
    return ((d >= lo) & (d <= hi) & (x[:, 1] >= band[2]) & (x[:, 1] <= band[3])
            & (x[:, 2] >= band[4]) & (x[:, 2] <= band[5]))


def _refine(crop, bg, band, h0, body, *, cfg: SideConfig):
    """Each hue / saturation / value lower bound at the median of the crop/background
    50/50 mixtures that it decides (see :func:`_mixture_bound`).

    Returns:
      ``(band, level)``.
    """
    mix_rgb = ((crop[:, 3:] + bg[:, 3:] + 1) // 2).astype(np.uint8)
    mix = _rgb_to_hsv_np(mix_rgb).astype(np.int32)
    b = list(band)
    off = [int(_circ(b[0], h0)), int(_circ(b[1], h0))]
    lim = HUE_SEARCH + cfg.hue_tolerance
    lut = _circ_lut(h0).astype(np.int32)
    d = {"crop": lut[crop[:, 0]], "bg": lut[bg[:, 0]], "mix": lut[mix[:, 0]]}
    sv = {"crop": crop[:, 1:3], "bg": bg[:, 1:3], "mix": mix[:, 1:3]}
    keys = ("crop", "bg", "mix")

    def bound_test(key, j):
        """Samples ``key`` passing bound j alone (0 h_lo, 1 h_hi, 2 s_lo, 3 v_lo)."""
        if j == 0:
            return d[key] >= off[0]
        if j == 1:
            return d[key] <= off[1]
        return sv[key][:, j - 2] >= b[2 * j - 2]      # b[2] = s_lo, b[4] = v_lo

    near = {k: np.abs(d[k]) <= lim for k in keys}
    tests = {k: [bound_test(k, j) for j in range(4)] for k in keys}

    def passes(key, skip=-1):
        ok = near[key].copy()
        for j, t in enumerate(tests[key]):
            if j != skip:
                ok &= t
        return ok

    min_count = max(1, int(MIN_COMPETING * bg.shape[0]))
    for _ in range(2):
        for j in range(4):  # h_lo, h_hi, s_lo, v_lo
            cp, bp, mp = passes("crop", j), passes("bg", j), passes("mix", j)
            if j in (0, 1):
                off[j] = _mixture_bound(d["crop"], d["bg"], d["mix"], cp, bp, mp, ("lo", "hi")[j],
                                        off[j], min_count, body["h"][j])
            else:
                c = j - 2
                floor = body["s_loss" if c == 0 else "v_loss"]
                b[2 + 2 * c] = _mixture_bound(sv["crop"][:, c], sv["bg"][:, c], sv["mix"][:, c],
                                              cp, bp, mp, "lo", b[2 + 2 * c], min_count, floor,
                                              guard=True)
            for k in keys:
                tests[k][j] = bound_test(k, j)
    b[0], b[1] = (h0 + off[0]) % 180, (h0 + off[1]) % 180
    b[4] = max(b[4], MIN_V_LO)
    return b, _level(crop, bg, b, h0)


def _level(crop, bg, band, h0) -> float:
    """Binarisation level: midpoint of the crop and background acceptance rates."""
    p_c = _in_band(crop, band, h0).mean()
    p_b = _in_band(bg, band, h0).mean()
    return float(np.clip(0.5 * (p_c + p_b), *LEVEL_RANGE))


def _columns(hsv, band, level, cfg):
    """Single-frame boundary columns (S, w) of the (small, coarse) sample planes at once."""
    coarse = HueBand.make(*band, level=level)
    hue_cfg = dataclasses.replace(cfg, segmentation="hue")
    return np.asarray(_single_frame_columns(hsv[:, :3], coarse, cfg=hue_cfg))


def _coarse_cfg(cfg: SideConfig) -> SideConfig:
    """The method's windows at the band's coarse level (half the working level)."""
    half = lambda k: k if k <= 1 else max(1, (k // 2) | 1)
    return dataclasses.replace(cfg, segmentation="hue", mean_filter_size=half(cfg.mean_filter_size),
                               morphology_size=half(cfg.morphology_size),
                               pyramid_levels=min(cfg.pyramid_levels + 1, 4))


def _near_floors(hsv, tops, wide, h0, cfg: SideConfig):
    """Saturation and value at ``cfg.band_body_loss`` of the crop right below the line.

    The crop pixels from :data:`REFINE_GAP_ROWS` to :data:`NEAR_DEPTH` of the frame height
    below each column's line, inside the wide band's hue range: the crop the line's rules
    need (the whole-frame rule wants ``min_run_frac`` of the height of crop below an edge,
    ROI2 its lower half). Returns ``(s_floor, v_floor)`` or None with too few pixels.
    """
    _, _, h, w = hsv.shape
    r = np.arange(h)[None, :, None]
    t = tops[:, None, :]
    sel = (t >= 0) & (r >= t + REFINE_GAP_ROWS) & (r < t + max(3, int(NEAR_DEPTH * h)))
    hh, ss, vv = hsv[:, 0][sel], hsv[:, 1][sel], hsv[:, 2][sel]
    d = _circ_lut(h0)[hh]
    lo, hi = int(_circ(wide[0], h0)), int(_circ(wide[1], h0))
    ok = (d >= lo) & (d <= hi) & (ss >= cfg.scan_min_saturation) & (vv >= cfg.scan_min_value)
    if ok.sum() < 100:
        return None
    q = 100 * cfg.band_body_loss
    return (_percentile_from_counts(np.bincount(ss[ok], minlength=256), 0, q),
            _percentile_from_counts(np.bincount(vv[ok], minlength=256), 0, q))


def _level_frames(n: int) -> np.ndarray:
    """Indices of the :data:`LEVEL_FRAMES` sample frames (evenly spaced) of :func:`_working_level`."""
    return np.unique(np.linspace(0, n - 1, min(LEVEL_FRAMES, n)).round().astype(int))


def _working_level(hsv, band, level, h0, cfg: SideConfig) -> float:
    """The binarisation level measured at the working level, where the step thresholds.

    On the working-level planes ``hsv`` (:func:`_hsv_working`) of the
    :func:`_level_frames` the line is found with ``band`` (and the coarse estimate
    ``level``), and the level is the midpoint of the acceptance rates of the crop and
    background pairs next to it (:func:`_level`). The coarse line is up to a working row
    off, which shifts the pairs towards the mixed rows and the level by ~0.01 (~0.04 % of
    the height on the wheat scene). Returns ``level`` unchanged with too few pairs.
    """
    pr = _pairs(hsv, _columns(hsv, band, level, cfg), cfg)
    return level if pr is None else _level(pr[0], pr[1], band, h0)


def _line_rise(t_core, t_fit):
    """Median over frames of the median over columns of ``t_core - t_fit`` (rows; > 0: the
    fitted line is higher)."""
    ok = (t_core >= 0) & (t_fit >= 0)
    diff = np.where(ok, t_core - t_fit, np.nan).astype(np.float64)
    per = np.array([np.median(r[np.isfinite(r)]) for r in diff if np.isfinite(r).any()])
    return float(np.median(per)) if per.size else 0.0


def _value_gradients(v):
    """``(|dV/dx|, |dV/dy|)`` float32 (S, h - 1, w - 1) of the value planes ``v`` (S, h, w)."""
    v = v.astype(np.float32)
    return np.abs(np.diff(v, axis=2))[:, :-1, :], np.abs(np.diff(v, axis=1))[:, :, :-1]


def _anisotropy(grads, tops, rows_below):
    """Per frame: mean |dV/dx| / mean |dV/dy| of the value plane in a row band.

    ``grads``: :func:`_value_gradients` of the value planes. ``rows_below``: a slice (the
    body rows), else a depth in rows below each column's line ``tops`` (S, w).
    """
    gx, gy = grads
    s, h, w = gx.shape
    if isinstance(rows_below, slice):
        num = gx[:, rows_below].sum(axis=(1, 2))
        den = gy[:, rows_below].sum(axis=(1, 2))
    else:
        r = np.arange(h)[None, :, None]
        t = tops[:, None, :w]
        sel = (t >= 0) & (r >= t + REFINE_GAP_ROWS) & (r < t + REFINE_GAP_ROWS + rows_below)
        num = (gx * sel).sum(axis=(1, 2))
        den = (gy * sel).sum(axis=(1, 2))
    return np.where(den > 0, num / np.maximum(den, 1e-6), np.nan)


def estimate_band(frames: np.ndarray, *, cfg: SideConfig, ground_row_px: float | None = None,
                  plot_index=None) -> BandEstimate:
    """The session's colour band, fitted and verified on sampled frames (module docstring).

    Args:
      frames: ``(S, H, W, 3)`` uint8 RGB sampled evenly over the session (32 by default).
      cfg: the method config; ``cfg.hue_band`` (if set) is returned as is.
      ground_row_px: the session's ground row (full-resolution rows; may lie below the
        frame); None: the crop body is ``cfg.band_sample_rows``.
      plot_index: (S,) plot row of each sample frame (-1: none) for the per-plot
        verification; None: all one group (-1).

    Returns:
      :class:`BandEstimate`.

    Raises:
      ValueError: no frames, or no chromatic pixel in the crop body rows.
    """
    if cfg.hue_band is not None:
        b = tuple(cfg.hue_band)
        level = b[6] if len(b) == 7 else (cfg.binarize_level or 0.5)
        return BandEstimate(HueBand.make(*b[:6], level=level), "given", 0.0, float("nan"),
                            float("nan"), {})
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[0] == 0 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"estimate_hue_band needs (S, H, W, 3) uint8 frames with S >= 1, "
                         f"got {frames.dtype} {frames.shape}")
    # colour statistics of the working level, every second row and column of it
    # (pixels as the step sees them, a quarter of them), the line at that coarse level
    frames = buffers.aligned(frames)     # else JAX copies each frame at every call
    lvl = _level_frames(len(frames)) if cfg.band_refine else np.zeros(0, int)
    hsv_w = _chunked(_hsv_working, frames[lvl], cfg=cfg) if lvl.size else None
    hsv = _chunked(_hsv_coarse, frames, cfg=cfg,
                   given={int(a): hsv_w[k, :, ::2, ::2] for k, a in enumerate(lvl)})
    user_cfg, cfg = cfg, _coarse_cfg(cfg)
    _, _, h, w = hsv.shape
    g = None if ground_row_px is None else (float(ground_row_px) + 0.5) / 2 ** cfg.pyramid_levels - 0.5
    rows = _body_rows(h, g, cfg)
    h0, wide, core, body = _scan(hsv, rows, cfg)
    pidx = np.full(len(frames), -1) if plot_index is None else np.asarray(plot_index)
    rise = 0.0
    if not cfg.band_refine:
        band, level, source = wide, 0.5, "fitted"
        tops = _columns(hsv, band, level, cfg)
        pr = _pairs(hsv, tops, cfg)
    else:
        band, level, source = core, 0.5, "core"
        tops = _columns(hsv, core, 0.5, cfg)
        pr = _pairs(hsv, tops, cfg)     # the line's pairs: for the fit and the verification
        if pr is not None:
            floors = _near_floors(hsv, tops, wide, h0, cfg)
            if floors is not None:
                body = dict(body, s_loss=floors[0], v_loss=floors[1])
            fit, fit_level = _refine(pr[0], pr[1], wide, h0, body, cfg=cfg)
            level = _level(pr[0], pr[1], core, h0)
            # verification on every second sample frame: the fitted band's line must not
            # sit above the core band's (it would have taken in the background above)
            rise = _line_rise(tops[::2], _columns(hsv[::2], fit, fit_level, cfg))
            if rise <= max(2.0, cfg.mean_filter_size / 4):
                band, level, source = fit, fit_level, "fitted"
            level = _working_level(hsv_w, band, level, h0, user_cfg)
    if user_cfg.binarize_level is not None:
        level = user_cfg.binarize_level
    # verification against the final line
    depth = max(cfg.mean_filter_size, 4)
    grads = _value_gradients(hsv[:, 2])
    an_top = _anisotropy(grads, tops, depth)
    an_body = _anisotropy(grads, tops, rows)
    ratio_f = an_top / np.where(an_body > 0, an_body, np.nan)
    bg_in = np.zeros(len(frames)), np.zeros(len(frames))
    if pr is not None:
        inb = _in_band(pr[1], band, h0)
        fb = pr[2]
        n_all = np.bincount(fb, minlength=len(frames))
        n_in = np.bincount(fb, weights=inb, minlength=len(frames))
        bg_in = (n_in, n_all)
    plots = {}
    for p in np.unique(pidx):
        m = pidx == p
        n_all = bg_in[1][m].sum()
        r = ratio_f[m]
        plots[int(p)] = {"background_in_band": float(bg_in[0][m].sum() / n_all) if n_all else
                         float("nan"),
                         "texture_ratio": float(np.nanmedian(r)) if np.isfinite(r).any()
                         else float("nan"), "frames": int(m.sum())}
    n_all = bg_in[1].sum()
    return BandEstimate(HueBand.make(*band, level=level), source, float(rise),
                        float(bg_in[0].sum() / n_all) if n_all else float("nan"),
                        float(np.nanmedian(ratio_f)) if np.isfinite(ratio_f).any() else float("nan"),
                        plots)


def estimate_hue_band(frames: np.ndarray, *, cfg: SideConfig, ground_row_px: float | None = None,
                      plot_index=None) -> HueBand:
    """The band of :func:`estimate_band` alone (same arguments).

    Returns:
      :class:`~cropheight_jax.pipelines.side_rgb.HueBand`.
    """
    return estimate_band(frames, cfg=cfg, ground_row_px=ground_row_px,
                         plot_index=plot_index).band
