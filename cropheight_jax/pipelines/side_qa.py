"""QA flags of side_rgb plot rows (``qa_flags``): what the side runner raises and why.

The flags and their thresholds are defined in :data:`cropheight_jax.engine.qa.FLAGS`
(``qa.side_*`` fields of :class:`~cropheight_jax.config.qa.QAConfig`); this module
computes them from the per-frame outputs of the side step
(:class:`~cropheight_jax.pipelines.side_rgb.SideFrames`) and from the verification of the
session's band (:class:`~cropheight_jax.pipelines.side_band.BandEstimate`).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from cropheight_jax.engine import qa as qa_flags
from cropheight_jax.pipelines.side_rgb import SOURCE_WHOLE


def plot_flags(frames: Mapping[str, np.ndarray | None], plot_index: np.ndarray, *, band_check,
               frame_rows: int, calibration: Mapping[str, float], qa) -> dict[int, tuple[str, ...]]:
    """The side flags of every plot of a session.

    Args:
      frames: per-frame arrays of the session, each (N,) or None when not stored
        (``height_m``, ``top_row_px``, ``line_source``, ``above_in_band``).
      plot_index: (N,) plot row of each frame (-1: none).
      band_check: the session's :class:`~cropheight_jax.pipelines.side_band.BandEstimate`
        (or anything with its ``plots`` mapping), None when unknown.
      frame_rows: H of the frames (full-resolution rows).
      calibration: ``mm_per_px``, ``ground_row_px``.
      qa: :class:`~cropheight_jax.config.qa.QAConfig`.

    Returns:
      ``{plot: (flag, ...)}`` in :data:`~cropheight_jax.engine.qa.FLAGS` order, for every
      plot of ``plot_index``.
    """
    plot_index = np.asarray(plot_index)
    h = frames.get("height_m")
    n = plot_index.size
    h = np.full(n, np.nan, np.float32) if h is None else np.asarray(h)
    top = frames.get("top_row_px")
    src = frames.get("line_source")
    above = frames.get("above_in_band")
    checks = {} if band_check is None else dict(band_check.plots)
    ok_h = h[np.isfinite(h) & (plot_index >= 0)]
    session_median = float(np.median(ok_h)) if ok_h.size else float("nan")
    out = {}
    for plot in np.unique(plot_index[plot_index >= 0]):
        m = plot_index == plot
        hp = h[m]
        fin = np.isfinite(hp)
        flags = []
        if qa_flags.few_frames(int(fin.sum()), hp.size, qa):
            flags.append("few_frames")
        # band_overlaps_background: the verification of the plot's sampled frames, or the
        # band occupancy right above the line on its frames
        c = checks.get(int(plot))
        if c is not None and c.get("frames", 0) > 0:
            if (np.isfinite(c["background_in_band"])
                    and c["background_in_band"] > qa.side_max_background_in_band) or \
                    (np.isfinite(c["texture_ratio"])
                     and c["texture_ratio"] < qa.side_min_texture_ratio):
                flags.append("band_overlaps_background")
        if above is not None and "band_overlaps_background" not in flags:
            a = np.asarray(above)[m]
            a = a[np.isfinite(a)]
            if a.size and float(np.median(a)) > qa.side_max_above_in_band:
                flags.append("band_overlaps_background")
        # line_unstable: re-acquired often after the plot's first frames, or jumping
        if src is not None and fin.sum() > 2:
            s = np.asarray(src)[m][2:]
            if s.size and float(np.mean(s == SOURCE_WHOLE)) > qa.side_max_reacquired_frac:
                flags.append("line_unstable")
        if top is not None and "line_unstable" not in flags:
            # the line's frame-to-frame jerk (second difference) inside the plot: a canopy
            # that moves smoothly (a height step, roll) is not unstable, a line that
            # hops between the canopy and something else is
            t = np.asarray(top, np.float64)[m][2:-2]
            t = t[np.isfinite(t)]
            if t.size > 3:
                jerk = np.abs(np.diff(t, 2))
                if float(np.median(jerk)) > qa.side_max_line_jump_frac * frame_rows:
                    flags.append("line_unstable")
        # height_implausible: the line at the frame's top edge (canopy cut off), or the
        # plot far from the session's other plots
        if fin.any():
            med = float(np.median(hp[fin]))
            if top is not None:
                t = np.asarray(top, np.float64)[m]
                t = t[np.isfinite(t)]
                near_top = t.size and float(np.median(t)) < qa.side_edge_margin_frac * frame_rows
            else:
                near_top = False
            ratio = med / session_median if session_median > 0 else 1.0
            if near_top or med <= 0 or not (1 / qa.side_max_height_ratio <= ratio
                                            <= qa.side_max_height_ratio):
                flags.append("height_implausible")
        out[int(plot)] = tuple(name for name in qa_flags.FLAGS if name in flags)
    return out
