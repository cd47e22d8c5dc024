"""Side-view colour method accuracy on random synthetic passes whose heights are known.

``python scripts/side_accuracy.py`` (``cropheight side-accuracy``) runs :func:`side_accuracy`:

* passes: :func:`cropheight_jax.synth.side_rgb.random_pass` of each seed (crop, background
  of similar hue or clutter, scale, ground row, roll, jitter, exposure, 4 plots with height
  steps of -30..+35 %), rendered by :func:`~cropheight_jax.synth.side_rgb.render_pass`
  (720x1280, 16 frames per plot and 2 headland frames at each end);
* each pass is processed as the engine does (:class:`~cropheight_jax.engine.runners.SideRunner`'s
  band from :data:`BAND_SAMPLES` frames sampled evenly over the pass, then the jitted step one
  frame per call), once with the hue method and once with the K-means baseline;
* per pass: the mean over the plot frames of |height - truth| / truth (frames with a line),
  the fraction of plot frames without a line, per plot the error of the plot's mean height
  and its ``qa_flags``; the summary gives the mean and the worst pass, plots more than
  :data:`OFF_FRAC` off and whether each is flagged, flagged plots that are not off (false
  alarms), the CPU time of the band estimation per pass (median over the passes: the first
  one compiles) and of the step per frame (median after each pass's first, compiling call).

Seeds: :data:`TUNE_SEEDS` were used to choose the method's and the QA flags' defaults;
:data:`REPORT_SEEDS` (the default) were never looked at while choosing them.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Callable, Sequence

import numpy as np

from cropheight_jax.config import RunConfig

#: Seeds the defaults were chosen on (docs/side_method.md).
TUNE_SEEDS = tuple(range(1, 13))
#: Seeds the README reports (never used to choose a parameter).
REPORT_SEEDS = tuple(range(1001, 1013))
N_PLOTS = 4
FRAMES_PER_PLOT = 16
BAND_SAMPLES = 32
#: A plot is "off" when its mean height is farther than this from the truth.
OFF_FRAC = 0.10
METHODS = ("hue", "kmeans")


def run_pass(frames: np.ndarray, plot_index: np.ndarray, calib: dict, cfg: RunConfig,
             *, segmentation: str = "hue") -> dict:
    """Processes one pass as the engine's side runner does (band, step, plot flags).

    Args:
      frames: (N, H, W, 3) uint8 RGB.
      plot_index: (N,) int plot of each frame (-1 = none).
      calib: ``{"mm_per_px", "ground_row_px"}``.
      cfg: the run config (``side_rgb`` and ``qa`` are used).
      segmentation: ``"hue"`` or ``"kmeans"`` (replaces ``cfg.side_rgb.segmentation``).

    Returns:
      ``{"height_m": (N,) float32, "frames": per-frame outputs, "plots": [PlotSamples],
      "band_s": CPU seconds of the band estimation, "step_ms": CPU ms per frame (median
      after the first, compiling call)}``.
    """
    from cropheight_jax.engine.runners import SideRunner
    from cropheight_jax.io.season import Batch
    side = dataclasses.replace(cfg.side_rgb, segmentation=segmentation)
    cfg = dataclasses.replace(cfg, side_rgb=side)
    sess = _MemorySession(frames, plot_index, calib)
    runner = SideRunner(sess, cfg)
    c = time.process_time()
    runner.prepare(None)
    band_s = time.process_time() - c
    state = runner.init_state()
    outs, cpu = [], []
    n = len(frames)
    for a in range(n):
        b = Batch(a, frames[a:a + 1], np.ones(1, bool), plot_index[a:a + 1].astype(np.int32), 1)
        c = time.process_time()
        state, o = runner.step(state, b)
        cpu.append(time.process_time() - c)
        outs.append(o)
    res = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    plots = runner.plot_results(iter([res]), plot_index).samples
    return {"height_m": res["height_m"], "frames": res, "plots": plots, "band_s": band_s,
            "step_ms": 1e3 * float(np.median(cpu[1:] or cpu)), "runner": runner}


class _MemorySession:
    """The parts of :class:`~cropheight_jax.io.season.Session` the side runner uses, in memory."""

    modality = "side_rgb"

    def __init__(self, frames, plot_index, calib):
        self._frames = frames
        self.plot_index = np.asarray(plot_index, np.int32)
        self.calibration = dict(calib)
        self.n_frames = len(frames)
        self.frame_shape = tuple(frames.shape[1:])
        self.name = "pass"

    def read_frames(self, idx):
        return self._frames[np.asarray(idx)]

    def truth(self, key):
        return None


def pass_errors(height_m: np.ndarray, truth_m: np.ndarray, plot_index: np.ndarray,
                plots) -> dict:
    """Per-frame and per-plot errors of one pass.

    Args:
      height_m, truth_m: (N,) estimated and true heights (m), NaN = no line.
      plot_index: (N,) plot of each frame.
      plots: the runner's PlotSamples of the pass.

    Returns:
      ``{"frame_pct": mean |rel. error| over plot frames with a line (%), "no_line_pct":
      plot frames without a line (%), "plot_pct": [per plot |error of the mean| %],
      "plot_flags": [per plot flag tuple]}``.
    """
    on = plot_index >= 0
    h, t = height_m[on], truth_m[on]
    ok = np.isfinite(h)
    frame = 100 * float(np.mean(np.abs(h[ok] / t[ok] - 1))) if ok.any() else float("inf")
    plot_pct, flags = [], []
    for ps in plots:
        fr = plot_index == ps.plot
        hp = height_m[fr]
        m = float(np.nanmean(hp)) if np.isfinite(hp).any() else float("nan")
        plot_pct.append(100 * abs(m / float(truth_m[fr].mean()) - 1) if np.isfinite(m)
                        else float("inf"))
        flags.append(tuple(ps.qa_flags))
    return {"frame_pct": frame, "no_line_pct": 100 * float(1 - ok.mean()),
            "plot_pct": plot_pct, "plot_flags": flags}


def side_accuracy(cfg: RunConfig | None = None, *, seeds: Sequence[int] = REPORT_SEEDS,
                  n_plots: int = N_PLOTS, frames_per_plot: int = FRAMES_PER_PLOT,
                  frame_shape=None, methods: Sequence[str] = METHODS,
                  background: str | None = None, tree_mode: str | None = None,
                  progress: Callable[[dict], None] | None = None) -> dict:
    """Hue method and K-means baseline errors on the random passes of ``seeds``.

    Args:
      cfg: the run config (default :class:`RunConfig`()).
      seeds: one random pass per seed.
      n_plots, frames_per_plot: size of each pass.
      frame_shape: (H, W) of the frames (default 720x1280).
      background, tree_mode: fix the passes' background kind and tree line
        (:func:`~cropheight_jax.synth.side_rgb.random_pass`; ``tree_mode="exact"``: a tree
        line no band can separate, the QA flags' test) instead of drawing them.
      methods: among :data:`METHODS`.
      progress: called with each pass's row as it completes.

    Returns:
      ``{"passes": [row, ...], "summary": {method: {...}}}``; a row has ``seed``,
      ``pass`` (its description) and per method ``frame_pct``, ``no_line_pct``,
      ``plot_pct``, ``plot_flags``, ``band_s``, ``step_ms``.
    """
    from cropheight_jax.synth import side_rgb as ss
    cfg = cfg or RunConfig()
    kw = {} if frame_shape is None else {"frame_shape": tuple(frame_shape)}
    kw.update({k: v for k, v in (("background", background), ("tree_mode", tree_mode)) if v})
    rows = []
    for seed in seeds:
        spec = ss.random_pass(seed, n_plots=n_plots, **kw)
        sf, pi = ss.render_pass(spec, seed=seed, frames_per_plot=frames_per_plot)
        row = {"seed": int(seed), "pass": spec.describe(),
               "plot_height_m": [round(h, 3) for h in spec.plot_height_m]}
        for m in methods:
            r = run_pass(sf.rgb, pi, spec.calibration(), cfg, segmentation=m)
            e = pass_errors(r["height_m"], sf.height_m, pi, r["plots"])
            e.update(band_s=r["band_s"], step_ms=r["step_ms"])
            row[m] = e
        rows.append(row)
        if progress is not None:
            progress(row)
    return {"passes": rows, "summary": summarize(rows, methods)}


def summarize(rows: Sequence[dict], methods: Sequence[str] = METHODS) -> dict:
    """Mean and worst pass, lines, off / flagged plots, timings per method."""
    out = {}
    for m in methods:
        fr = np.array([r[m]["frame_pct"] for r in rows])
        pp = np.concatenate([r[m]["plot_pct"] for r in rows])
        fl = [f for r in rows for f in r[m]["plot_flags"]]
        off = pp > 100 * OFF_FRAC
        flagged = np.array([bool(f) for f in fl])
        out[m] = {"passes": len(rows), "frame_pct_mean": float(fr.mean()),
                  "frame_pct_worst": float(fr.max()),
                  "no_line_pct_mean": float(np.mean([r[m]["no_line_pct"] for r in rows])),
                  "no_line_pct_worst": float(np.max([r[m]["no_line_pct"] for r in rows])),
                  "plots": int(pp.size), "plots_off": int(off.sum()),
                  "plots_off_flagged": int((off & flagged).sum()),
                  "false_alarms": int((flagged & ~off).sum()),
                  "false_alarm_pct": 100 * float((flagged & ~off).sum()) / max(pp.size, 1),
                  "band_s_median": float(np.median([r[m]["band_s"] for r in rows])),
                  "band_s_worst": float(np.max([r[m]["band_s"] for r in rows])),
                  "step_ms_median": float(np.median([r[m]["step_ms"] for r in rows]))}
    return out
