"""Depth method accuracy on synthetic sessions whose plant heights are known by construction.

The accuracy figures quoted in the README, in :class:`~cropheight_jax.config.depth.DepthConfig`'s
docs and in ``tests/pipelines/test_depth.py`` come from :func:`depth_accuracy`
(``python scripts/depth_accuracy.py``, any parameter file or ``--set`` override):

* sessions: set-ups A and B of the 7-plot synthetic field
  (:func:`cropheight_jax.synth.field.depth_plot_heights`, genotype means 0.6-2.4 m, short
  plots next to tall ones), set-up A with seed ``s`` and B with ``s + 1`` for each seed
  ``s`` of :data:`SEEDS`: 8 sessions of 7 plots x 30 frames (480x640);
* per plot: method 1 = the frames' plot mean (:func:`~cropheight_jax.pipelines.depth.frames_plot`),
  method 2 = the registered plot mean (:func:`~cropheight_jax.pipelines.depth.register_plot`),
  count = its ``plant_count`` (hidden plants included), against the mean and the number
  of the plot's ``truth/plant_height_m``; a session's error is the mean |relative error|
  over its plots, and the summary gives the mean and the worst session.

Also reports the CPU time of the jitted per-frame step (``process_batch``, after its
first, compiling batch): run two configurations to compare what an option costs.
"""
from __future__ import annotations

import os
import time
from typing import Callable, Sequence

import jax
import numpy as np

from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.pipelines import depth as P
from cropheight_jax.pipelines import depth_row

#: seed of set-up A of each pair (set-up B uses seed + 1)
SEEDS = (1, 1000, 2000, 3000)
SETUPS = ("A", "B")
N_PLOTS = 7
FRAMES_PER_PLOT = 30
#: frames per jitted call (the engine's default depth batch)
BATCH = 8


def run_depth_session(depth, plot_index, calib, cfg: DepthConfig, *, batch: int = BATCH,
                      valid=None, row_distance_m: float | None = None
                      ) -> tuple[P.DepthState, dict, list[float]]:
    """Drives :func:`~cropheight_jax.pipelines.depth.process_batch` over a session in
    fixed-size batches (last one padded).

    Args:
      depth: (N, H, W) uint16 frames.
      plot_index: (N,) int plot of each frame (-1 = none).
      calib: the session's calibration attributes (a mapping).
      cfg: the method's config.
      batch: frames per call.
      valid: (N,) bool (default all True).
      row_distance_m: the session's nominal row distance (its optional attribute).
        With ``front_row="session"`` the session's row is estimated first, as the
        engine does (:func:`~cropheight_jax.pipelines.depth_row.session_row`), after its
        depth noise (:func:`~cropheight_jax.pipelines.depth_row.session_noise`).

    Returns:
      ``(state, res, cpu_s)``: the last state, each :class:`DepthFrames` field
      concatenated over the session (``contour_x_m`` once when shared), and the CPU
      seconds of each call (the first one compiles).
    """
    n, h, w = depth.shape
    state = P.init_state((h, w), cfg=cfg)
    cal = P.DepthCalib.from_attrs(calib)
    valid = np.ones(n, bool) if valid is None else np.asarray(valid, bool)
    row = None
    noise = depth_row.session_noise(lambda i: depth[i], n, float(calib["depth_scale_m"]),
                                    cfg=cfg, frames=np.flatnonzero(valid))
    if cfg.front_row == "session":
        row = depth_row.session_row(lambda i: depth[i], n, cal, cfg=cfg, prior_m=row_distance_m,
                                    frames=np.flatnonzero(valid), noise_1m=noise)
    outs, cpu_s = [], []
    for a in range(0, n, batch):
        m = min(batch, n - a)
        d = np.zeros((batch, h, w), np.uint16)
        v = np.zeros(batch, bool)
        pi = np.full(batch, -1, np.int32)
        d[:m], v[:m], pi[:m] = depth[a:a + m], valid[a:a + m], plot_index[a:a + m]
        c = time.process_time()
        prior = P.no_row_prior(batch, cfg=cfg)._replace(noise_1m=np.float32(noise)) \
            if row is None else row.prior(a, batch, noise)
        state, o = P.process_batch(state, d, v, pi, cal, prior, cfg=cfg)
        outs.append(jax.tree_util.tree_map(np.asarray, o))     # waits for the step
        cpu_s.append(time.process_time() - c)
    res = {}
    for f in P.DepthFrames._fields:
        parts = [getattr(o, f) for o in outs]
        res[f] = parts[0] if (f == "contour_x_m" and parts[0].ndim == 1) \
            else np.concatenate(parts)[:n]
    return state, res, cpu_s


def plot_errors(res: dict, plot_index, truth: dict, cfg: DepthConfig, *,
                signed: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-plot relative errors of method 1, method 2 and the plant count.

    Args:
      res: :func:`run_depth_session`'s per-frame outputs.
      plot_index: (N,) plot of each frame; each plot's frames are one contiguous run.
      truth: the session's ``truth`` (``plant_height_m``, ``plant_plot_index``).
      cfg: the method's config (``frames_mean`` picks method 1's estimator).
      signed: keep the errors' signs (default: absolute values).

    Returns:
      Three (plots,) float arrays; inf where a method has no height for a plot.
    """
    plot_index = np.asarray(plot_index)
    e1, e2, ec = [], [], []
    f = (lambda v: v) if signed else abs
    for p in np.unique(plot_index[plot_index >= 0]):
        fr = np.flatnonzero(plot_index == p)
        th = truth["plant_height_m"][truth["plant_plot_index"] == p]
        cx = res["contour_x_m"] if res["contour_x_m"].ndim == 1 else res["contour_x_m"][fr]
        cz = res["contour_z_m"][fr] if "contour_z_m" in res else None
        contour, ph = res["contour_m"][fr], res["peak_height_m"][fr]
        if "ground_level_m" in res:             # heights above the ground near the row
            contour, ph, _ = P.above_local_ground(
                contour, cx, ph, res["peak_x_m"][fr], res["ground_level_m"][fr],
                res["ground_pixels"][fr], res["shift_m"][fr], cfg=cfg)
        rp = P.register_plot(contour, cx, res["shift_m"][fr], cfg=cfg, contour_z_m=cz)
        fp = P.frames_plot(ph, res["peak_x_m"][fr], contour,
                           cx, res["shift_m"][fr], cfg=cfg, gaps_m=rp.gaps_m,
                           reference_m=rp.plant_height_m, leaves_m=rp.leaf_x_m,
                           plants_m=rp.plant_runs_m, frame_peaks=rp.frame_peaks)
        e1.append(f(fp.mean_height_m / th.mean() - 1) if fp.peak_height_m.size else np.inf)
        e2.append(f(rp.mean_height_m / th.mean() - 1) if rp.plant_height_m.size else np.inf)
        ec.append(f(rp.plant_count / th.size - 1))
    return np.array(e1), np.array(e2), np.array(ec)


def synthetic_session(seed: int, setup: str, *, frames_per_plot: int = FRAMES_PER_PLOT,
                      n_plots: int = N_PLOTS):
    """One synthetic depth session: ``(scene, depth frames)`` (see synth.depth)."""
    from cropheight_jax.synth import depth as sd
    from cropheight_jax.synth.field import depth_plot_heights
    sc = sd.build_scene(plot_order=list(range(n_plots)), plot_height_m=depth_plot_heights(n_plots),
                        setup=setup, seed=seed, frames_per_plot=frames_per_plot)
    return sc, sd.render_depth_frames(sc)


def depth_accuracy(cfg: DepthConfig, *, seeds: Sequence[int] = SEEDS,
                   setups: Sequence[str] = SETUPS, frames_per_plot: int = FRAMES_PER_PLOT,
                   n_plots: int = N_PLOTS, batch: int = BATCH,
                   progress: Callable[[dict], None] | None = None) -> dict:
    """Method 1, method 2 and plant-count errors of ``cfg`` on the synthetic sessions.

    Args:
      cfg: the depth method's config.
      seeds: seed of set-up A of each pair (set-up B uses seed + 1, whichever
        set-ups are asked for).
      setups: synthetic set-ups among :data:`SETUPS` (each run once, A first).
      frames_per_plot, n_plots: size of each session.
      batch: frames per jitted call.
      progress: called with each session's row as it completes.

    Returns:
      ``{"sessions": [row, ...], "summary": {...}}``; a row has ``seed``, ``setup``,
      ``method1_pct``, ``method2_pct``, ``count_pct`` (mean |error| over the plots;
      inf when a plot got no height)
      and ``step_cpu_ms_per_frame`` (median over the session's batches after the first);
      the summary has ``<name>_mean`` and ``<name>_worst`` for each of the three errors,
      their means per set-up (``by_setup``) and the median step time.
    """
    unknown = [su for su in setups if su not in SETUPS]
    if unknown:
        raise ValueError(f"unknown set-up {unknown[0]!r}; known: {SETUPS}")
    setups = [su for su in SETUPS if su in setups]          # each once, in their order
    rows = []
    for s in seeds:
        for setup in setups:
            seed = s + SETUPS.index(setup)                  # B of a pair: seed + 1, always
            sc, depth = synthetic_session(seed, setup, frames_per_plot=frames_per_plot,
                                          n_plots=n_plots)
            _, res, cpu_s = run_depth_session(depth, sc.plot_index, sc.calibration, cfg,
                                              batch=batch)
            e1, e2, ec = plot_errors(res, sc.plot_index, sc.truth, cfg)
            steady = cpu_s[1:] or cpu_s
            row = {"seed": seed, "setup": setup, "frames": int(depth.shape[0]),
                   "method1_pct": 100 * float(e1.mean()), "method2_pct": 100 * float(e2.mean()),
                   "count_pct": 100 * float(ec.mean()),
                   "step_cpu_ms_per_frame": 1e3 * float(np.median(steady)) / batch}
            rows.append(row)
            if progress is not None:
                progress(row)
    summary = {}
    for k in ("method1_pct", "method2_pct", "count_pct"):
        v = np.array([r[k] for r in rows])
        summary[k + "_mean"] = float(v.mean())
        summary[k + "_worst"] = float(v.max())
    summary["step_cpu_ms_per_frame"] = float(np.median([r["step_cpu_ms_per_frame"]
                                                        for r in rows]))
    summary["by_setup"] = {
        su: {k: float(np.mean([r[k] for r in rows if r["setup"] == su]))
             for k in ("method1_pct", "method2_pct", "count_pct")} for su in setups}
    return {"sessions": rows, "summary": summary}


# ----------------------------------------------------------------------------- random rigs
#: Seeds of the random rigs that parameters and QA thresholds were chosen on (later rounds
#: also used 916-995, the thirteenth 1201-1232 and 1301-1332; docs/measurements.md). Never
#: reported as held out.
TUNE_SEEDS = tuple(range(900, 916))
#: Seeds of the random rigs the README reports (no parameter was chosen on them; their
#: summaries were seen in the second round, docs/measurements.md).
REPORT_SEEDS = tuple(range(1, 17))
#: Further report seeds, run once after the second round's choices (README).
FRESH_SEEDS = tuple(range(101, 117))
#: Plots per random rig and frames per plot.
RIG_PLOTS = 4
#: A plot whose mean is more than this far off (either method) must carry a QA flag.
WRONG_FRAC = 0.10
#: A plot within this of the truth in both methods (the issue's worst-plot target) is good:
#: a flag on it is a false alarm on a good plot (``good_flagged``), which the false
#: alarms (flagged, not :data:`WRONG_FRAC` off) count together with plots 5-10 % off.
GOOD_FRAC = 0.05


def _field_matches(path: str, seeds, *, n_plots: int, tops: str,
                   calibration_error: bool = False, roll: bool = True,
                   noise: bool = True, frame_shape=None, travel=None,
                   ranges: str = "generator", relief: bool = True,
                   edge_fattening: bool = False) -> bool:
    """Whether the random-rig field at ``path`` holds exactly the sessions the generator
    draws now for ``seeds`` (a field left by another version of the generator does not:
    also not one whose fattened sessions lack their ``edge_fattening_px`` attribute)."""
    import json
    import os

    import h5py

    from cropheight_jax.synth import depth as sd
    if not os.path.exists(path):
        return False
    try:
        with h5py.File(path, "r") as f:
            got = {n: json.loads(g.attrs["synthetic_rig"]) for n, g in f["sessions"].items()}
            fat = {n: int(g.attrs["edge_fattening_px"]) if "edge_fattening_px" in g.attrs
                   else None for n, g in f["sessions"].items()}
    except (OSError, KeyError, ValueError, TypeError):
        return False
    if any(fat[n] != r.get("edge_fattening_px") for n, r in got.items()):
        return False
    want = {f"rig_{s}": json.loads(json.dumps(
        sd.random_session(s, n_plots=n_plots, tops=tops, roll=roll, noise=noise,
                          frame_shape=frame_shape, travel=travel, ranges=ranges,
                          relief=relief, edge_fattening=edge_fattening).describe(
            with_calibration_error=calibration_error))) for s in seeds}
    return got == want


#: A registered plant is the true plant nearest to it within this fraction of the plant
#: spacing (:func:`registered_floor`; sowing jitter is 0.2 spacings s.d.).
MATCH_FRAC = 0.35


def match_plants(seen_x, true_x, *, tol_m: float) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one matching of plants seen to true plants, nearest pairs first.

    Args:
      seen_x: (M,) positions of the plants seen (m); true_x: (N,) the true plants' (m),
        in the same frame of reference.
      tol_m: no pair farther apart than this.

    Returns:
      ``(i, j)``: indices into ``seen_x`` and ``true_x`` of the matched pairs.
    """
    seen_x = np.asarray(seen_x, np.float64).reshape(-1)
    true_x = np.asarray(true_x, np.float64).reshape(-1)
    d = np.abs(seen_x[:, None] - true_x[None, :])
    i_used = np.zeros(seen_x.size, bool)
    j_used = np.zeros(true_x.size, bool)
    pairs = []
    for k in np.argsort(d, axis=None, kind="stable"):
        i, j = np.unravel_index(k, d.shape)
        if d[i, j] > tol_m:
            break
        if not (i_used[i] or j_used[j]):
            i_used[i] = j_used[j] = True
            pairs.append((i, j))
    ij = np.array(pairs, np.int64).reshape(-1, 2)
    return ij[:, 0], ij[:, 1]


def registered_floor(true_x, true_h, seen_x, *, spacing_m: float) -> float:
    """Method 2's plot mean had it measured every plant it saw exactly (an oracle).

    The true plants matched to the plants seen (:func:`match_plants`, within
    :data:`MATCH_FRAC` spacings) give their true heights; every other true plant counts
    as hidden, bounded above by the tallest matched plant within one spacing of it (a
    hidden plant lies under a taller neighbour; none there: left out); the mean is the
    registered method's censored-normal mean (:func:`~cropheight_jax.pipelines.depth.censored_mean`).
    Its error against the truth is what the plants that no top-down profile shows leave,
    whatever the measurement: the floor of a method that sees the tops only.

    Args:
      true_x, true_h: (N,) the plot's true plant positions and heights (m).
      seen_x: (M,) positions of the plants the method saw (m, the same frame of reference).
      spacing_m: the plot's plant spacing (m).

    Returns:
      The mean (m); NaN when no plant was matched.
    """
    true_x = np.asarray(true_x, np.float64).reshape(-1)
    true_h = np.asarray(true_h, np.float64).reshape(-1)
    _, j = match_plants(seen_x, true_x, tol_m=MATCH_FRAC * spacing_m)
    if j.size == 0:
        return float("nan")
    hidden = np.setdiff1d(np.arange(true_x.size), j)
    near = np.abs(true_x[hidden, None] - true_x[None, j]) <= spacing_m + 1e-9
    bounds = np.where(near, true_h[None, j], -np.inf).max(axis=1) if hidden.size else \
        np.zeros(0)
    bounds = np.where(np.isfinite(bounds), bounds, np.nan)
    return P.censored_mean(true_h[j], bounds)


def random_rig_floor(field: str, results_dir: str, config) -> dict[tuple[str, str], float]:
    """:func:`registered_floor` of each plot of a random-rig field the engine has run.

    The registered plants are those of :func:`~cropheight_jax.pipelines.depth.register_plot`
    on the run's per-frame outputs (``frames.h5``) with the session's plant spacing, in
    the frame of reference of the plot's first camera (the true camera track places the
    true plants there).

    Returns:
      ``{(session, plot_id): error %}`` (signed), NaN for a plot whose frames are not one
      contiguous run or where no plant was matched.
    """
    import h5py

    from cropheight_jax.engine.runners import make_method
    from cropheight_jax.io.season import SeasonFile
    out = {}
    with SeasonFile(field) as sf, h5py.File(os.path.join(results_dir, "frames.h5"), "r") as fr:
        ids = sf.plots.plot_id
        for name, s in sf.sessions.items():
            if s.modality != "depth" or name not in fr["sessions"]:
                continue
            cfg = make_method(s, config).plot_cfg
            g = fr["sessions"][name]
            pi = s.plot_index
            cam, px = s.truth("camera_x_m"), s.truth("plant_x_m")
            ph, pp = s.truth("plant_height_m"), s.truth("plant_plot_index")
            for p in np.unique(pi[pi >= 0]):
                idx = np.flatnonzero(pi == p)
                key = (name, ids[int(p)])
                if idx[-1] - idx[0] + 1 != idx.size or not np.any(pp == p):
                    out[key] = float("nan")
                    continue
                run = {k: g[k][idx[0]:idx[-1] + 1] for k in ("contour_m", "contour_x_m",
                                                             "shift_m")}
                res = P.register_plot(run["contour_m"], run["contour_x_m"], run["shift_m"],
                                      cfg=cfg, fit_mean=False)
                sel = pp == p
                m = registered_floor(px[sel] - cam[idx[0]], ph[sel], res.plant_x_m,
                                     spacing_m=cfg.plant_spacing_m)
                out[key] = 100 * (m / float(np.mean(ph[sel])) - 1)
    return out


def _rig_results(plot_rows, rigs: dict, floors: dict | None, *,
                 progress: Callable[[dict], None] | None = None) -> dict:
    """:func:`random_rig_accuracy`'s result from the engine's plot rows (``rigs``: each
    session's ``synthetic_rig`` attribute; ``floors``: :func:`random_rig_floor`'s, or None)."""
    by_plot: dict[tuple, dict] = {}
    for r in plot_rows:
        d = by_plot.setdefault((r["session"], r["plot_id"]), {
            "session": r["session"], "plot_id": r["plot_id"], "truth_m": r["truth_mean_m"],
            "qa_flags": r["qa_flags"]})
        d[r["method"] + "_m"] = r["mean_m"]
        if r["method"] == "registered":
            d["count"], d["truth_count"] = r["plant_count"], r["truth_plant_count"]
    plots = []
    for d in by_plot.values():
        t = d["truth_m"]
        e1 = 100 * (d["frames_m"] / t - 1) if np.isfinite(d["frames_m"]) else np.inf
        e2 = 100 * (d["registered_m"] / t - 1) if np.isfinite(d["registered_m"]) else np.inf
        ec = 100 * (d["count"] / d["truth_count"] - 1) if d.get("truth_count") else np.inf
        d.update(method1_pct=e1, method2_pct=e2, count_pct=ec,
                 wrong=bool(max(abs(e1), abs(e2)) > 100 * WRONG_FRAC),
                 good=bool(max(abs(e1), abs(e2)) <= 100 * GOOD_FRAC))
        if floors is not None:
            d["method2_floor_pct"] = floors.get((d["session"], d["plot_id"]), float("nan"))
        plots.append(d)
    rows = []
    for name, rig in rigs.items():
        ps = [p for p in plots if p["session"] == name]
        row = {"session": name, **rig}
        for k in ("method1_pct", "method2_pct", "count_pct"):
            row[k] = float(np.mean([abs(p[k]) for p in ps]))
        row["worst_plot_pct"] = float(max(max(abs(p["method1_pct"]), abs(p["method2_pct"]))
                                          for p in ps))
        row["flagged"] = sum(bool(p["qa_flags"]) for p in ps)
        rows.append(row)
        if progress is not None:
            progress(row)
    summary = {k + "_mean": float(np.mean([abs(p[k]) for p in plots]))
               for k in ("method1_pct", "method2_pct", "count_pct")}
    summary["worst_plot_pct"] = float(max(r["worst_plot_pct"] for r in rows))
    wrong = [p for p in plots if p["wrong"]]
    summary.update(plots=len(plots), wrong=len(wrong),
                   wrong_flagged=sum(bool(p["qa_flags"]) for p in wrong),
                   flagged=sum(bool(p["qa_flags"]) for p in plots),
                   false_alarms=sum(bool(p["qa_flags"]) and not p["wrong"] for p in plots),
                   good=sum(p["good"] for p in plots),
                   good_flagged=sum(bool(p["qa_flags"]) and p["good"] for p in plots))
    if floors is not None:
        fl = [abs(p["method2_floor_pct"]) for p in plots if np.isfinite(p["method2_floor_pct"])]
        summary["method2_floor_pct_mean"] = float(np.mean(fl)) if fl else float("nan")
    unflagged = [p for p in plots if not p["qa_flags"]]
    summary["unflagged"] = {
        k + "_mean": float(np.mean([abs(p[k]) for p in unflagged])) if unflagged else float("nan")
        for k in ("method1_pct", "method2_pct", "count_pct")}
    return {"rigs": rows, "plots": plots, "summary": summary}


def random_rig_accuracy(config, *, seeds: Sequence[int] = REPORT_SEEDS,
                        frames_per_plot: int = FRAMES_PER_PLOT, n_plots: int = RIG_PLOTS,
                        workdir: str | None = None, tops: str = "in_view",
                        floor: bool = False, calibration_error: bool = False,
                        roll: bool = True, noise: bool = True, frame_shape=None,
                        travel: float | None = None, replot: bool = False,
                        ranges: str = "generator", relief: bool = True,
                        edge_fattening: bool = False,
                        progress: Callable[[dict], None] | None = None) -> dict:
    """The engine's accuracy and QA flags on random rigs (one session per seed).

    The field (:func:`cropheight_jax.synth.field.make_random_depth_field`) goes through
    the engine as a user's would (:func:`cropheight_jax.engine.run.process_season`, the
    run's whole config), and each plot row's mean and plant count are compared with the
    truth the generator wrote.

    Args:
      config: the run's :class:`~cropheight_jax.config.RunConfig`.
      seeds: one random rig each (:data:`REPORT_SEEDS`; :data:`TUNE_SEEDS` to choose
        parameters on).
      frames_per_plot, n_plots: size of each session.
      workdir: where the field and the results go (kept; default a temporary
        directory, removed). A field already there for the same seeds and sizes is
        reused; one the generator would no longer draw is rendered again.
      tops: :func:`cropheight_jax.synth.depth.random_session`'s ``tops``: ``"in_view"``
        (default: each rig sees the tops of the plots it measures) or ``"any"`` (tall
        plots may reach out of the view, where the ``near_camera`` flag must say so).
      floor: also give each plot method 2's floor (:func:`random_rig_floor`:
        ``method2_floor_pct``, signed) and their mean |error| (the summary's
        ``method2_floor_pct_mean``).
      calibration_error: the sessions' calibration attributes are off their rigs by
        :func:`cropheight_jax.synth.depth.calibration_error` (mast +-6 cm, pitch +-1.5
        degrees, the roll left out: what the ``ground_offset`` flag is for); the rig's
        row has it.
      roll: the rigs' cameras are rolled about their optical axes
        (:func:`cropheight_jax.synth.depth.rig_roll`, +-4 degrees, written in the
        ``camera_roll_deg`` attribute); False: level cameras (the rigs before it).
      noise: the rigs' sensor noise levels are drawn
        (:func:`cropheight_jax.synth.depth.rig_noise`, 0.5-4 times the nominal); False: the
        nominal noise (the rigs before it).
      frame_shape: every rig's depth frame size ``(H, W)``; None (default): each rig's own
        (:func:`cropheight_jax.synth.depth.rig_frame_shape`; before it every rig had
        480x640).
      travel: every pass's steady travel per frame (m); None (default): each rig's own
        speed (:func:`cropheight_jax.synth.depth.rig_speed`; before it every pass moved
        5 cm per frame), plots as long as ``frames_per_plot`` frames at 5 cm.
      ranges: ``"generator"`` (default) or ``"wide"``: the rigs and plantings drawn from the
        probe's wider ranges (:data:`cropheight_jax.synth.depth.WIDE_RIG_RANGES`), which
        nothing was chosen on.
      relief: the ground under the rows undulates
        (:func:`cropheight_jax.synth.depth.rig_relief`, a few cm over metres, the
        vehicle riding the ground under the camera; default); False: the flat ground the
        calibration describes (the rigs before it).
      edge_fattening: the rigs' sensors fatten edges
        (:func:`cropheight_jax.synth.depth.rig_edge_fattening`, 0-3 px, a nearer surface's
        depth spread over a farther one, as window-based stereo matching does; each
        session's ``edge_fattening_px`` attribute says how far, and the engine drops those
        rims); default False: they do not (the engine's parameters were chosen without it).
      replot: run only the per-plot stage again, on the engine's finished run of the
        same rigs in ``workdir`` (:func:`replot_random_rigs`: ``config`` may differ from
        that run's in ``[qa]`` and the per-plot ``[depth]`` fields only); ValueError
        when ``workdir`` holds no such run.
      progress: called with each rig's row.

    Returns:
      ``{"rigs": [row, ...], "plots": [...], "summary": {...}}``: a rig's row has its
      conditions, ``method1_pct``, ``method2_pct``, ``count_pct`` (means of |error|
      over its plots) and ``worst_plot_pct`` (either method); a plot has both means,
      the truth, the count, its errors (signed, %) and its ``qa_flags``. The summary
      has the means over all plots, the worst plot, and the QA check: plots more than
      :data:`WRONG_FRAC` off in either method (``wrong``), how many of them carry a
      flag, the flagged plots that were not wrong (``false_alarms``), and the plots
      within :data:`GOOD_FRAC` in both methods (``good``) and how many of them carry a
      flag (``good_flagged``); a plot's ``wrong`` and ``good`` say which it is.
    """
    import json
    import os
    import shutil
    import tempfile

    from cropheight_jax.engine.run import process_season
    import h5py

    from cropheight_jax.synth.field import make_random_depth_field

    seeds = [int(s) for s in seeds]
    tmp = workdir is None
    wd = tempfile.mkdtemp(prefix="cropheight_rigs.") if tmp else workdir
    try:
        os.makedirs(wd, exist_ok=True)
        tag = f"rigs_{'_'.join(map(str, seeds))}_p{n_plots}_f{frames_per_plot}"
        if tops != "in_view":
            tag += f"_{tops}"
        if calibration_error:
            tag += "_calerr"
        if not roll:
            tag += "_level"
        if not noise:
            tag += "_nominalnoise"
        if frame_shape is not None:
            frame_shape = (int(frame_shape[0]), int(frame_shape[1]))
            tag += f"_{frame_shape[0]}x{frame_shape[1]}"
        if travel is not None:
            travel = float(travel)
            tag += f"_t{travel:g}"
        if ranges != "generator":
            tag += f"_{ranges}"
        if not relief:
            tag += "_flat"
        if edge_fattening:
            tag += "_fat"
        if len(tag) > 80:
            import hashlib
            tag = "rigs_" + hashlib.sha256(tag.encode()).hexdigest()[:16]
        field = os.path.join(wd, tag + ".h5")
        out = os.path.join(wd, tag + "_results")
        if replot:
            if tmp or not os.path.exists(os.path.join(out, "run.json")) or not _field_matches(
                    field, seeds, n_plots=n_plots, tops=tops,
                    calibration_error=calibration_error, roll=roll, noise=noise,
                    frame_shape=frame_shape, travel=travel, ranges=ranges, relief=relief,
                    edge_fattening=edge_fattening):
                raise ValueError(f"{out}: no finished run of these rigs to run the per-plot "
                                 "stage on again; run them once without replot")
            return replot_random_rigs(config, field, out, floor=floor, progress=progress)
        if not _field_matches(field, seeds, n_plots=n_plots, tops=tops,
                              calibration_error=calibration_error, roll=roll, noise=noise,
                              frame_shape=frame_shape, travel=travel, ranges=ranges,
                              relief=relief, edge_fattening=edge_fattening):
            shutil.rmtree(out, ignore_errors=True)       # results of another field
            make_random_depth_field(field, seeds=seeds, n_plots=n_plots,
                                    frames_per_plot=frames_per_plot, tops=tops,
                                    calibration_error=calibration_error, roll=roll,
                                    noise=noise, depth_shape=frame_shape, travel=travel,
                                    ranges=ranges, relief=relief,
                                    edge_fattening=edge_fattening)
        res = process_season(field, out, config=config, progress=False)
        floors = random_rig_floor(field, out, config) if floor else {}
        with h5py.File(field, "r") as f:
            rigs = {n: json.loads(g.attrs["synthetic_rig"]) for n, g in f["sessions"].items()}
    finally:
        if tmp:
            shutil.rmtree(wd, ignore_errors=True)
    return _rig_results(res.rows, rigs, floors if floor else None, progress=progress)


def replot_random_rigs(config, field: str, results_dir: str | None = None, *,
                       floor: bool = False,
                       progress: Callable[[dict], None] | None = None) -> dict:
    """:func:`random_rig_accuracy` of a finished run with other per-plot parameters.

    Runs each depth session's per-plot stage again (its row, noise and ground estimates,
    then :meth:`~cropheight_jax.engine.runners.DepthRunner.plot_results` through
    :func:`~cropheight_jax.engine.run.session_tables`, as the engine does) on the run's
    ``frames.h5``, under ``config``; the per-frame step is not run. ``config`` may differ
    from the run's (its ``run.json``) in
    :data:`~cropheight_jax.config.depth.PLOT_STAGE_FIELDS` and ``[qa]`` only, which the
    step does not read, so the result is what the engine would give: a parameter sweep
    of those costs the per-plot stage only (about 3 minutes per 32 rigs here, 5 for the
    engine).

    Args:
      config: the :class:`~cropheight_jax.config.RunConfig` to measure.
      field: a random-rig field (:func:`random_rig_accuracy`'s ``workdir`` holds it).
      results_dir: the engine's finished run of ``field``; default: the directory
        :func:`random_rig_accuracy` gives it (the field's name + ``_results``).
      floor: also give method 2's floor (:func:`random_rig_floor`).
      progress: called with each rig's row.

    Returns:
      As :func:`random_rig_accuracy`.

    Raises:
      ValueError: ``config``'s ``[depth]`` differs from the run's outside
        ``PLOT_STAGE_FIELDS`` (the fields are named: the frames must be run again), or
        ``field`` is not the file the run read (its size or modification time).
    """
    import dataclasses
    import json
    import warnings

    import h5py

    from cropheight_jax.config.base import replace_from_mapping
    from cropheight_jax.config.depth import PLOT_STAGE_FIELDS
    from cropheight_jax.engine.run import input_fingerprint, session_tables
    from cropheight_jax.engine.runners import make_method
    from cropheight_jax.io.season import SeasonFile

    out = results_dir if results_dir is not None else os.path.splitext(field)[0] + "_results"
    with open(os.path.join(out, "run.json")) as f:
        run = json.load(f)
    was, now = run.get("input", {}), input_fingerprint(field)
    if (was.get("size_bytes"), was.get("mtime_ns")) != (now["size_bytes"], now["mtime_ns"]):
        raise ValueError(f"{out}: the run read another input than {field} (its size or "
                         "modification time differ); run the engine again")
    ran = replace_from_mapping(DepthConfig(), run["config"]["depth"], section="depth")
    step = [f.name for f in dataclasses.fields(DepthConfig) if f.name not in PLOT_STAGE_FIELDS
            and getattr(ran, f.name) != getattr(config.depth, f.name)]
    if step:
        raise ValueError(f"{out}: the run's per-frame step used other values of "
                         f"depth.{', depth.'.join(step)}; run the engine again")
    rows = []
    with SeasonFile(field) as sf, h5py.File(os.path.join(out, "frames.h5"), "r") as fr, \
            warnings.catch_warnings():
        warnings.simplefilter("ignore")     # the engine's missing-data warnings: seen there
        rigs = {}
        for name, s in sf.sessions.items():
            if s.modality != "depth" or name not in fr["sessions"]:
                continue
            rigs[name] = json.loads(sf.h5["sessions"][name].attrs["synthetic_rig"])
            method = make_method(s, config)
            method.prepare(None)
            g = fr["sessions"][name]
            part = {k: g[k][()] for k in g}
            rows += session_tables(sf, s, method, [part], bin_m=config.engine.hist_bin_m)[0]
    floors = random_rig_floor(field, out, config) if floor else None
    return _rig_results(rows, rigs, floors, progress=progress)
