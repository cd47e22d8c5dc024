"""The measured row of a depth session (``DepthConfig.front_row = "session"``).

A rig drives along its row at a distance that changes by centimetres over a
plot, while plot heights change abruptly from one plot to the next: a short or
missing plot in front of a tall row makes a frame's own nearest histogram mode
jump to the row behind. So the row is estimated once per session from frames
spread over it, then followed slowly:

1. each sampled frame's Z histogram of above-ground pixels
   (:func:`~cropheight_jax.pipelines.depth.row_histogram`), normalised to sum 1
   (every frame weighs the same), averaged over the frames;
2. the session's row: the nearest mode of the pooled histogram (the rule of
   :func:`~cropheight_jax.kernels.geometry.nearest_mode`, with the lower
   ``DepthConfig.row_min_prominence``: a short row in front of a tall one at a narrow
   spacing is a weak mode on the tall row's flank), or, when the session carries the
   rig's nominal ``row_distance_m``, the mode nearest to it within half a row spacing
   (the prior itself when there is none); either way passing over the modes of soil
   that relief lifts over the clearance (``DepthConfig.row_min_rise_m``);
3. the row spacing the band is scaled by: the distance to the next prominent
   mode (``DepthConfig.mode_min_prominence``) when it is closer than
   ``DepthConfig.row_spacing_m``;
4. the followed row: each sampled frame's highest mode within
   ``row_track_m`` of the session's row, a running median over 5 sampled
   frames, interpolated to every frame (:meth:`SessionRow.at`).

The session's depth noise (``DepthConfig.depth_noise = "auto"``) is estimated from
frames spread over it too (:func:`session_noise`): the median over them of each
frame's :func:`~cropheight_jax.kernels.geometry.depth_noise_1m`.

Design notes: ``docs/depth_method.md``.
"""
from __future__ import annotations

import functools
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cropheight_jax.config.depth import DepthConfig, step_config
from cropheight_jax.kernels import geometry, signal1d
from cropheight_jax.pipelines import depth as P

#: sampled frames of the running median of the followed row
TRACK_MEDIAN_FRAMES = 5
#: plausible row spacings (m): a farther mode outside this range is no row spacing
SPACING_RANGE_M = (0.3, 1.6)


class SessionRow(NamedTuple):
    """A session's measured row.

    Attributes:
      z_m: the session's row distance Z (m); NaN when none was found.
      spacing_m: the row spacing the band is scaled by (m).
      source: how ``z_m`` was found: ``"histogram"``, ``"prior+histogram"``
        (the mode nearest the session's ``row_distance_m``), ``"prior"`` (no mode
        near it) or ``"none"``.
      frame: (S,) int64 the sampled frames.
      track_m: (S,) float64 the followed row at them (m).
    """
    z_m: float
    spacing_m: float
    source: str
    frame: np.ndarray
    track_m: np.ndarray

    def at(self, frames) -> np.ndarray:
        """(n,) float32 the followed row at ``frames`` (NaN without a session row)."""
        f = np.asarray(frames, np.float64)
        if not math.isfinite(self.z_m) or self.frame.size == 0:
            return np.full(f.shape, np.nan, np.float32)
        return np.interp(f, self.frame, self.track_m).astype(np.float32)

    def prior(self, start: int, batch: int, noise_1m: float = math.nan) -> P.RowPrior:
        """The :class:`~cropheight_jax.pipelines.depth.RowPrior` of a batch of ``batch``
        frames from frame ``start`` (with the session's depth noise ``noise_1m``, NaN:
        the config's)."""
        return P.RowPrior(self.at(np.arange(start, start + batch)), np.float32(self.spacing_m),
                          np.float32(noise_1m))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The row as arrays (for checkpoints; :meth:`from_arrays` reads them back)."""
        return {"row__z_m": np.float64(self.z_m), "row__spacing_m": np.float64(self.spacing_m),
                "row__source": np.array(self.source), "row__frame": self.frame,
                "row__track_m": self.track_m}

    @classmethod
    def from_arrays(cls, a) -> "SessionRow":
        return cls(float(a["row__z_m"]), float(a["row__spacing_m"]), str(a["row__source"]),
                   np.asarray(a["row__frame"], np.int64), np.asarray(a["row__track_m"]))

    def describe(self) -> dict:
        """For run.json: the row, its spacing, its source and how far it was followed."""
        t = self.track_m[np.isfinite(self.track_m)]
        return {"z_m": _r(self.z_m), "spacing_m": _r(self.spacing_m), "source": self.source,
                "sampled_frames": int(self.frame.size),
                "track_min_m": _r(t.min()) if t.size else None,
                "track_max_m": _r(t.max()) if t.size else None}


def _r(v) -> float | None:
    v = float(v)
    return round(v, 4) if math.isfinite(v) else None


def frame_histograms(depth, calib: P.DepthCalib, noise_1m=jnp.nan, *,
                     cfg: DepthConfig) -> jnp.ndarray:
    """(S, nb) float32 row histograms of S depth frames (uint16 (S, H, W)), with the
    session's depth noise at 1 m ``noise_1m`` (m; NaN: the config's); jitted, keyed on
    :func:`~cropheight_jax.config.depth.step_config` of ``cfg``."""
    return _frame_histograms(depth, calib, noise_1m, cfg=step_config(cfg))[:, 0]


def frame_rise_histograms(depth, calib: P.DepthCalib, noise_1m=jnp.nan, *,
                          cfg: DepthConfig) -> tuple[jnp.ndarray, jnp.ndarray]:
    """:func:`frame_histograms` and, from the same pixels, the (S, nb) histograms of those
    higher than ``cfg.ground_clearance_m + cfg.row_min_rise_m`` (the pixels that rise
    clear of the clearance; :func:`estimate_session_row`'s ``rise_hists``)."""
    h = _frame_histograms(depth, calib, noise_1m, cfg=step_config(cfg))
    return h[:, 0], h[:, 1]


@functools.partial(jax.jit, static_argnames=("cfg",))
def _frame_histograms(depth, calib, noise_1m, *, cfg):
    def one(d):
        _, Y, Z, _, valid = P.robot_planes(d, calib, cfg=cfg, noise_1m=noise_1m)
        rise = geometry.z_histogram(Y, Z, valid, bin_m=cfg.mode_bin_m, z_max_m=cfg.max_range_m,
                                    ground_m=cfg.ground_clearance_m + cfg.row_min_rise_m,
                                    stride=cfg.mode_stride)
        return jnp.stack([P.row_histogram(Y, Z, valid, cfg=cfg), rise])
    return jax.lax.map(one, jnp.asarray(depth))


#: frames sampled evenly over a session for its depth noise (:func:`session_noise`)
NOISE_SAMPLE_FRAMES = 16


@functools.partial(jax.jit, static_argnames=("lag",))
def frame_noise(depth, depth_scale_m, *, lag: int) -> jnp.ndarray:
    """(S,) float32 depth noise at 1 m (m) of S depth frames (uint16 (S, H, W)),
    :func:`~cropheight_jax.kernels.geometry.depth_noise_1m` of each."""
    return jax.lax.map(lambda d: geometry.depth_noise_1m(d, depth_scale_m, lag=lag),
                       jnp.asarray(depth))


def _even_sample(n_frames: int, k: int, frames=None) -> np.ndarray:
    """(S,) int64 ``k`` frames spread evenly over ``frames`` (sorted; default all
    ``n_frames``), or all of them if there are no more than ``k``."""
    cand = np.arange(n_frames) if frames is None else np.asarray(frames, np.int64).reshape(-1)
    if cand.size <= k:
        return cand.astype(np.int64)
    return cand[np.unique(np.linspace(0, cand.size - 1, k).round().astype(np.int64))]


def noise_sample_frames(n_frames: int, frames=None) -> np.ndarray:
    """(S,) int64 the frames :func:`session_noise` samples: :data:`NOISE_SAMPLE_FRAMES`
    evenly over ``frames`` (sorted; default all ``n_frames``), or all of them if fewer."""
    return _even_sample(n_frames, NOISE_SAMPLE_FRAMES, frames)


def session_noise(read: Callable[[np.ndarray], np.ndarray], n_frames: int,
                  depth_scale_m: float, *, cfg: DepthConfig, frames=None) -> float:
    """The session's depth noise at 1 m (m): the median over :data:`NOISE_SAMPLE_FRAMES`
    frames sampled evenly over it of each frame's estimate; NaN (the config's stereo
    model is used) with ``cfg.depth_noise = "config"`` or where no frame has one.

    Args:
      read: returns the (S, H, W) uint16 frames at sorted indices.
      n_frames: frames in the session.
      depth_scale_m: metres per depth unit.
      cfg: the method's config (``depth_noise``, ``depth_noise_lag_px``).
      frames: the frame indices to sample from (sorted; default all ``n_frames``).
    """
    if cfg.depth_noise == "config":
        return math.nan
    idx = noise_sample_frames(n_frames, frames)
    if idx.size == 0:
        return math.nan
    est = np.asarray(frame_noise(read(idx), np.float32(depth_scale_m),
                                 lag=cfg.depth_noise_lag_px), np.float64)
    est = est[np.isfinite(est) & (est > 0)]
    return float(np.median(est)) if est.size else math.nan


def _modes(h: np.ndarray, *, cfg: DepthConfig, min_prominence: float) -> np.ndarray:
    """Bins of the modes of a pooled histogram whose prominence is at least
    ``min_prominence`` of their height, nearest first."""
    hs = np.asarray(signal1d.triangle_smooth(jnp.asarray(h, jnp.float32),
                                             half=cfg.mode_smooth_bins), np.float64)
    prom = np.asarray(geometry.prominences(jnp.asarray(hs, jnp.float32)), np.float64)
    left = np.concatenate([[0.0], hs[:-1]])
    right = np.concatenate([hs[1:], [0.0]])
    top = hs.max() if hs.size else 0.0
    is_mode = ((hs > left) & (hs >= right) & (hs >= cfg.mode_min_frac * top) & (hs > 0)
               & (prom >= min_prominence * hs))
    return np.flatnonzero(is_mode)


def _centroid(h: np.ndarray, i: int, *, cfg: DepthConfig) -> float:
    k = np.arange(h.size)
    w = np.where(np.abs(k - i) <= cfg.mode_smooth_bins, h, 0.0)
    return float(np.sum(w * (k + 0.5) * cfg.mode_bin_m) / max(np.sum(w), 1e-12))


#: Soil over the clearance is spread along Z (:func:`_soil_modes`): of the pixels just over
#: the clearance within ``SOIL_SPREAD_M[1]`` m of a soil mode, fewer than
#: :data:`SOIL_MAX_CONCENTRATION` lie within ``SOIL_SPREAD_M[0]`` m of it; a row's, even
#: one of plants too short to rise over it, gather round the row.
SOIL_SPREAD_M = (0.15, 0.6)
SOIL_MAX_CONCENTRATION = 0.6


def _soil_modes(pooled: np.ndarray, pooled_rise: np.ndarray, modes: np.ndarray, *,
                cfg: DepthConfig) -> np.ndarray:
    """(M,) bool: the ``modes`` (bins of ``pooled``) that are soil rather than a row.

    Soil that the field's relief, a bed or a ridge lifts over the clearance makes a broad
    low plateau of pixels just over it, whose noise has modes of its own; a crop row's
    pixels reach up to its plants' tops, and those of a row too short for that
    (0.14-0.22 m) gather round it. So a mode is soil when both hold: of its share of the
    pooled histogram (within ``cfg.mode_smooth_bins`` bins; each frame weighs the same)
    less than half rises ``cfg.row_min_rise_m`` above the clearance (``pooled_rise``: the
    pooled histogram of the pixels that do), and of the pixels that do not rise, within
    ``SOIL_SPREAD_M[1]`` of it, fewer than :data:`SOIL_MAX_CONCENTRATION` lie within
    ``SOIL_SPREAD_M[0]`` of it (the low pixels, ``pooled - pooled_rise`` clipped at 0, are
    any within those distances: a short row just behind a plateau is diluted by its soil;
    the windows stop at the histogram's ends). Non-finite bins count as none."""
    modes = np.asarray(modes, np.int64)
    k = np.arange(pooled.size)
    win = np.abs(k[None, :] - modes[:, None]) <= cfg.mode_smooth_bins
    pooled = np.where(np.isfinite(pooled), pooled, 0.0)
    pooled_rise = np.where(np.isfinite(pooled_rise), pooled_rise, 0.0)
    allp = np.where(win, pooled[None, :], 0.0).sum(axis=1)
    high = np.where(win, pooled_rise[None, :], 0.0).sum(axis=1)
    low = np.maximum(pooled - pooled_rise, 0.0)
    d = np.abs((k[None, :] - modes[:, None]) * cfg.mode_bin_m)                # (M, nb) m
    near = (np.where(d <= SOIL_SPREAD_M[0] + 1e-9, low[None, :], 0.0)).sum(axis=1)
    wide = (np.where(d <= SOIL_SPREAD_M[1] + 1e-9, low[None, :], 0.0)).sum(axis=1)
    return (high < 0.5 * allp) & (near < SOIL_MAX_CONCENTRATION * wide)


def estimate_session_row(hists, frames, *, cfg: DepthConfig,
                         prior_m: float | None = None, rise_hists=None) -> SessionRow:
    """The session's measured row from the row histograms of sampled frames.

    Args:
      hists: (S, nb) row histograms (:func:`frame_histograms`).
      frames: (S,) their frame indices, ascending.
      cfg: the method's config.
      prior_m: the session's nominal ``row_distance_m`` (None: none).
      rise_hists: (S, nb) the same frames' histograms of the pixels higher than
        ``cfg.ground_clearance_m + cfg.row_min_rise_m`` (:func:`frame_rise_histograms`):
        a mode of which fewer than half the pixels rise that high, and whose low pixels
        are spread along Z, is soil, not a row (:func:`_soil_modes`), and is passed over
        unless every mode is; None: no such test. Raises ValueError when its shape is
        not ``hists``' (whatever ``row_min_rise_m``).

    Returns:
      :class:`SessionRow` (module docstring, steps 1-4).
    """
    h = np.asarray(hists, np.float64)
    frames = np.asarray(frames, np.int64).reshape(-1)
    if rise_hists is not None and np.shape(rise_hists) != h.shape:
        raise ValueError(f"rise_hists must be {h.shape}, got {np.shape(rise_hists)}")
    tot = h.sum(axis=1, keepdims=True)
    use = tot[:, 0] > 0
    none = SessionRow(math.nan, cfg.row_spacing_m, "none", frames, np.full(frames.size, np.nan))
    if not use.any():
        if prior_m is None:
            return none
        return none._replace(z_m=float(prior_m), source="prior",
                             track_m=np.full(frames.size, float(prior_m)))
    pooled = (h[use] / tot[use]).mean(axis=0)
    modes = _modes(pooled, cfg=cfg, min_prominence=cfg.row_min_prominence)
    if rise_hists is not None and cfg.row_min_rise_m > 0 and modes.size:
        rise = np.asarray(rise_hists, np.float64)
        soil = _soil_modes(pooled, (rise[use] / tot[use]).mean(axis=0), modes, cfg=cfg)
        if not soil.all():
            modes = modes[~soil]
    zs = np.array([_centroid(pooled, int(i), cfg=cfg) for i in modes])
    if prior_m is not None:
        near = np.flatnonzero(np.abs(zs - prior_m) <= 0.5 * cfg.row_spacing_m)
        if near.size:
            j = near[np.argmin(np.abs(zs[near] - prior_m))]
            z, source = float(zs[j]), "prior+histogram"
        else:
            j, z, source = None, float(prior_m), "prior"
    elif zs.size:
        j, z, source = 0, float(zs[0]), "histogram"
    else:
        return none
    spacing = cfg.row_spacing_m
    if cfg.estimate_row_spacing:
        # the rows behind: modes as prominent as a single frame's (a weaker bump between
        # two rows is no row spacing)
        rows = _modes(pooled, cfg=cfg, min_prominence=cfg.mode_min_prominence)
        d = np.array([_centroid(pooled, int(i), cfg=cfg) for i in rows]) - z
        d = d[(d >= SPACING_RANGE_M[0]) & (d <= SPACING_RANGE_M[1])]
        if d.size and d[0] < spacing:
            spacing = float(d[0])
    # followed row: each frame's mode near the session's row, running median
    bins = (np.arange(h.shape[1]) + 0.5) * cfg.mode_bin_m
    inside = np.abs(bins - z) <= cfg.row_track_m
    local = np.full(frames.size, np.nan)
    ok = np.flatnonzero(use & (h[:, inside].sum(axis=1) > 0))
    if ok.size:    # every sampled frame's highest smoothed bin in the window, at once
        hs = np.asarray(signal1d.triangle_smooth(jnp.asarray(h[ok], jnp.float32),
                                                 half=cfg.mode_smooth_bins))
        best = np.argmax(np.where(inside[None, :], hs, -1.0), axis=1)
        local[ok] = [np.clip(_centroid(h[s], int(i), cfg=cfg), z - cfg.row_track_m,
                             z + cfg.row_track_m) for s, i in zip(ok, best)]
    track = _running_nanmedian(local, TRACK_MEDIAN_FRAMES)
    track = np.where(np.isfinite(track), track, z)
    return SessionRow(z, spacing, source, frames, track)


def _running_nanmedian(v: np.ndarray, n: int) -> np.ndarray:
    """Median of the finite values within ``n // 2`` entries of each entry (NaN if none)."""
    r = n // 2
    pad = np.concatenate([np.full(r, np.nan), v, np.full(r, np.nan)])
    win = np.lib.stride_tricks.sliding_window_view(pad, n)
    ok = np.isfinite(win).any(axis=1)
    out = np.full(v.shape, np.nan)
    if ok.any():
        out[ok] = np.nanmedian(win[ok], axis=1)
    return out


def session_row(read: Callable[[np.ndarray], np.ndarray], n_frames: int, calib: P.DepthCalib,
                *, cfg: DepthConfig, prior_m: float | None = None,
                frames=None, noise_1m: float = math.nan) -> SessionRow:
    """Samples ``cfg.row_sample_frames`` frames evenly over a session and estimates its row.

    Args:
      read: returns the (S, H, W) uint16 frames at sorted indices.
      n_frames: frames in the session.
      calib: the session's calibration.
      cfg: the method's config.
      prior_m: the session's ``row_distance_m`` attribute, if it has one.
      frames: the frame indices to sample from (sorted; default all ``n_frames``).
      noise_1m: the session's depth noise at 1 m (:func:`session_noise`; NaN: the
        config's).
    """
    idx = _even_sample(n_frames, cfg.row_sample_frames, frames)
    if idx.size == 0:
        return estimate_session_row(np.zeros((0, 1)), idx, cfg=cfg, prior_m=prior_m)
    hists, rise = frame_rise_histograms(read(idx), calib, np.float32(noise_1m), cfg=cfg)
    return estimate_session_row(np.asarray(hists), idx, cfg=cfg, prior_m=prior_m,
                                rise_hists=np.asarray(rise))
