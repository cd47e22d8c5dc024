"""Depth pipeline vs synthetic fields whose plant heights are known by construction.

Accuracy is measured as in the brief: per plot, method 1 = the frames' plot mean
(``FramesPlot.mean_height_m``: censored-normal mean of the peaks of the plot's
frames and the plants hidden between them by default, ``frames_mean="samples"``
= the peaks' mean), method 2 = the registered plot mean
(``RegisteredPlot.mean_height_m``: censored-normal mean by default), truth =
mean of ``truth/plant_height_m`` of the plot; errors are |relative errors|
averaged over the 7 plots, per set-up. Plant-count error likewise
(``plant_count``, hidden plants included).

| quantity | before (mean / worst) | now (mean / worst) | bound asserted | paper | brief's target |
| --- | --- | --- | --- | --- | --- |
| method 1 mean-height error | 2.8 % / 3.6 % | 1.12 % / 1.85 % | < 2.5 %; pair < 1.5 % | 3.3 % | < 1.5 % |
| method 2 mean-height error | 1.3 % / 1.8 % | 0.79 % / 1.10 % | < 1.5 %; pair < 1.0 % | 1.7 % | < 1.0 % |
| method 2 plant-count error | 26.2 % / 28.3 % | 4.7 % / 6.5 % | < 10 %; pair < 8 % | 18.9 % | < 8 % |

(8 sessions = set-ups A and B of seeds s and s + 1 for s in 1, 1000, 2000,
3000 at 30 frames per plot; the module fixture is the pair of seed 1000:
method 1 1.14 % / 0.75 %, method 2 0.60 % / 0.82 %, count 3.1 % / 4.1 % for
A / B. Per seed pair (1, 1000, 2000, 3000), the method-1 error is 0.91, 0.95,
1.46 and 1.18 %: the target holds on every pair, narrowly on seed 2000 (worst
session 2000 B, 1.85 %); the method-2 error is 0.61, 0.71, 0.79 and 1.09 %:
the target holds on average and on three pairs of four; the count error is
3.8, 3.6, 5.4 and 6.1 %.)

Why: rendered WITHOUT noise, only 74 % of the plants have their apex on the
per-column-max height profile (the others lie under a taller neighbour's
panicle or leaves, or under the leaves of a taller neighbouring plot at the
plot ends), although 97-98 % have their panicle apex visible in some depth
image (95-96 % in at least 30 % of the frames that have it in view; apex
pixel on a front-row panicle within 3 cm of the apex depth, fixture pair,
noise-free; 98 % / 98 % with the sensor noise). Peak counting
therefore misses ~26 % of the plants, and the seen plants' mean is 1.1-1.3 %
above the truth (taller plants hide shorter ones). Method 2 now infers the
hidden plants from the gaps between the plants seen and the nominal plant
spacing (``DepthConfig.hidden_plants``) and takes the plot mean as a
censored-normal maximum-likelihood mean, each hidden plant bounded above by
the contour covering it (``DepthConfig.registered_mean``); signed errors over
the 8 sessions: count +1.8 % (the 4 % missing plants are partly counted as
hidden), mean +0.1 %. The residual |error| is close to the sampling floor of
estimating a 24-plant mean (CV 6.5 %) from the ~18 plants seen, ~0.6 %.

Method 1's peaks' mean is 2.8 % (signed +2.8 %): each frame reports the peaks
within half a travel (~5 cm) of its camera, 0.55 peaks per true plant
(0.41-0.76), and only the plants standing out of the profile in that one
view, i.e. the taller ones. A frame's strip is narrower than a plant spacing,
so gaps cannot be read within one frame; but the strips tile the row, so the
plot's peaks placed at their registered positions (X + the camera's cumulative
shift) show the gaps where plants stand out in no frame. The plot mean
(``DepthConfig.frames_mean="censored"``, :func:`P.frames_plot`) infers those
hidden plants with method 2's gap rule, bounds each by the median-filtered
contour within half a spacing of it in the nearest frame, and takes the
censored-normal ML mean: signed error -0.4 % over the 8 sessions (the peaks
per plot plus hidden plants count +4.6 % too many, mostly a plant reported by
two neighbouring strips). The bound's half-width is method 2's (half a
spacing), not tuned: a quarter spacing gave 1.9 % (signed -1.7 %), three
quarters 1.2 % (+0.45 %). The samples (histograms, median, percentiles)
remain the peak heights. The optional narrow band around
the plants' line (``DepthConfig(row_line_half_m=0.05)``, off by default: the
per-frame step costs 1.74 against 1.28 CPU-ms) measured 1.44 % / 1.81 % for
method 1, 0.88 % / 1.14 % for method 2 and 4.2 % / 7.4 % for the count on the
same 8 sessions (mean / worst).

The mean and worst |errors| of the 8 sessions, for the defaults and for each option
named above, come from ``python scripts/depth_accuracy.py``
(:func:`cropheight_jax.bench.accuracy.depth_accuracy`; ``--set SECTION.KEY=VALUE``
for an option); this module drives its sessions with the same helpers. The signed
errors, the bound half-widths other than half a spacing and the visibility
fractions were measured once with ad-hoc variants of those helpers.
Naive 2-D local maxima of Y in the image (apex candidates within 5 cm of the
line) were tried for method 1 and rejected: leaf arches give ~2 candidates
per plant and a -30 % bias.
"""
from __future__ import annotations

import dataclasses

import types

import numpy as np
import pytest
import scipy.ndimage

from cropheight_jax.bench.accuracy import (FRAMES_PER_PLOT, N_PLOTS, plot_errors,
                                           run_depth_session, synthetic_session)
from cropheight_jax.config import QAConfig, RunConfig
from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.errors import ConfigError, CropHeightError
from cropheight_jax.pipelines import depth as P
from cropheight_jax.pipelines import depth_plots as DP  # _drop_outliers: the unit under test
from cropheight_jax.synth import depth as sd


def run_session(depth, plot_index, calib, cfg, batch=8, valid=None):
    """Drives process_batch over a session in fixed-size batches: ``(state, res)``."""
    return run_depth_session(depth, plot_index, calib, cfg, batch=batch, valid=valid)[:2]


@pytest.fixture(scope="module")
def field():
    """Two set-ups of the 7-plot synthetic field (genotype means 0.6-2.4 m, short next to
    tall): the pair of seed 1000 of :func:`cropheight_jax.bench.accuracy.depth_accuracy`."""
    out = {}
    for j, setup in enumerate(("A", "B")):
        sc, depth = synthetic_session(1000 + j, setup)
        out[setup] = (depth, sc.plot_index, sc.calibration, sc.truth, sc.x_cam_m)
    return out


@pytest.fixture(scope="module")
def default_errors(field):
    cfg = DepthConfig()
    out = {}
    for setup, (depth, pidx, calib, truth, xcam) in field.items():
        _, res = run_session(depth, pidx, calib, cfg)
        out[setup] = plot_errors(res, pidx, truth, cfg), res
    return out


# ---- accuracy -----------------------------------------------------------------------------
@pytest.mark.parametrize("setup", ["A", "B"])
def test_accuracy_at_least_paper(default_errors, setup):
    (e1, e2, ec), _ = default_errors[setup]
    assert e1.mean() < 0.025, e1
    assert e2.mean() < 0.015, e2
    assert ec.mean() < 0.10, ec


def test_registration_improves_on_single_frames(default_errors):
    """Over the pair of set-ups (not per session: 2 of the 8 measured sessions have
    method 1 below method 2, e.g. 0.75 % vs 0.82 % for the fixture's B)."""
    e1, e2 = ([default_errors[s][0][i].mean() for s in "AB"] for i in (0, 1))
    assert np.mean(e2) < np.mean(e1), (e1, e2)


def test_method1_brief_target(default_errors):
    assert np.mean([default_errors[s][0][0].mean() for s in "AB"]) < 0.015


def test_method1_censored_mean_beats_the_peaks_mean(default_errors, field):
    """The peaks' mean is biased upwards (taller plants hide shorter ones in a frame's
    profile); the censored mean with the plants hidden between the peaks removes most
    of the bias, and the samples (peak heights) are the same."""
    samples = DepthConfig(frames_mean="samples")
    for setup, (_, pidx, _, truth, _) in field.items():
        (e1, _, _), res = default_errors[setup]
        s1, _, _ = plot_errors(res, pidx, truth, samples, signed=True)
        c1, _, _ = plot_errors(res, pidx, truth, DepthConfig(), signed=True)
        np.testing.assert_allclose(np.abs(c1), e1)
        assert s1.mean() > 0.015, s1                      # seen peaks: the taller plants
        assert abs(c1.mean()) < 0.5 * s1.mean(), (c1, s1)
        assert e1.mean() < np.abs(s1).mean(), (e1, s1)


def test_method2_brief_target(default_errors):
    assert np.mean([default_errors[s][0][1].mean() for s in "AB"]) < 0.010


def test_count_brief_target(default_errors):
    assert np.mean([default_errors[s][0][2].mean() for s in "AB"]) < 0.08


@pytest.mark.parametrize("setup", ["A", "B"])
def test_registration_shifts_match_camera_travel(default_errors, field, setup):
    _, res = default_errors[setup]
    _, pidx, _, _, xcam = field[setup]
    s = res["shift_m"]
    ok = np.isfinite(s)
    assert ok.sum() >= N_PLOTS * (FRAMES_PER_PLOT - 1)             # every same-plot pair
    err = s[ok] - np.diff(xcam, prepend=np.nan)[ok]
    assert np.sqrt(np.mean(err ** 2)) < 0.004                      # < 4 mm rms per frame
    assert np.all(np.isnan(s[pidx < 0]))


def test_paper_variant_runs_and_is_worse(field, default_errors):
    depth, pidx, calib, truth, _ = field["A"]
    n = np.flatnonzero(pidx == 1)[-1] + 1                          # plots 0-1
    depth, pidx = depth[:n], pidx[:n]
    paper = DepthConfig(front_row="radial", band_near_frac=0.5, band_far_frac=0.5,
                        depth_smooth_radius=0, grid="columns", registered_estimator="global",
                        frame_strip="full", outlier_z=0.0, hidden_plants=False,
                        registered_mean="seen", frames_mean="samples")
    _, res = run_session(depth, pidx, calib, paper)
    assert res["contour_m"].shape[1] == depth.shape[2] and res["contour_x_m"].ndim == 2
    e1, e2, _ = plot_errors(res, pidx, truth, paper)
    (d1, d2, _), _ = default_errors["A"]
    assert e1.mean() > d1[:2].mean() and e2.mean() > d2[:2].mean()


# ---- front-row filter ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_in_front():
    """0.6 m plots in front of rows of 2.3-2.5 m all along the view (the paper rule's
    failure case: the closest pixel of a column lies on the taller row behind)."""
    mp = pytest.MonkeyPatch()
    mp.setattr(sd, "BACK_ROW_HEIGHT_M", (2.3, 2.5))
    try:
        sc = sd.build_scene(plot_order=[0, 1, 2], plot_height_m=[0.6, 0.6, 0.6], setup="A",
                            seed=77, frames_per_plot=14, alley_frames=0)
    finally:
        mp.undo()
    keep = sc.plot_index == 1                      # the middle plot: tall rows fill the view
    return (sd.render_depth_frames(sc, np.flatnonzero(keep)), sc.plot_index[keep],
            sc.calibration, sc.truth, sc.row_z_m)


def test_front_row_default_survives_short_plot_before_tall_rows(short_in_front):
    depth, pidx, calib, truth, row_z = short_in_front
    cfg = DepthConfig()
    _, res = run_session(depth, pidx, calib, cfg)
    zf = res["front_row_z_m"]
    assert np.all(np.abs(zf - row_z[0]) < 0.1)                      # the front row, every frame
    e1, e2, _ = plot_errors(res, pidx, truth, cfg)
    # one plot of ~20 plants; the back row would read +300 %. The bound, 4 %, is between the
    # 90th and 95th percentiles of the methods' per-plot errors over the 256 plots of the
    # tuning rigs (900-963, eleventh round: method 2 3.6 / 4.3 %, method 1 4.3 / 5.6 %), not
    # this plot's reading (method 2 1.6 % before the registered peak window, 3.1 % with it)
    assert e1[0] < 0.04 and e2[0] < 0.04


def test_front_row_paper_rule_is_pulled_to_the_taller_row(short_in_front):
    depth, pidx, calib, truth, row_z = short_in_front
    cfg = DepthConfig(front_row="radial", band_near_frac=0.5, band_far_frac=0.5)
    _, res = run_session(depth, pidx, calib, cfg)
    # the closest pixels of many columns lie on the tall row behind: Z_fr moves back
    assert np.median(res["front_row_z_m"]) > row_z[0] + 0.2
    e1, e2, _ = plot_errors(res, pidx, truth, cfg)
    assert e1[0] > 0.2 and e2[0] > 0.2                              # leaves of the tall row


def test_row_line_band_finds_the_plants_line(short_in_front):
    """The optional narrow band is centred on the stalks' line, not on the Z mode."""
    depth, pidx, calib, truth, row_z = short_in_front
    _, mode = run_session(depth, pidx, calib, DepthConfig())
    cfg = DepthConfig(row_line_half_m=0.05)
    _, line = run_session(depth, pidx, calib, cfg)
    err_line = np.abs(line["front_row_z_m"] - row_z[0])
    assert np.median(err_line) < 0.02 and np.all(err_line < 0.05)
    assert np.median(err_line) < np.median(np.abs(mode["front_row_z_m"] - row_z[0]))
    e1, e2, _ = plot_errors(line, pidx, truth, cfg)
    assert e1[0] < 0.04 and e2[0] < 0.02


def test_without_front_row_filter_errors_are_large(short_in_front):
    depth, pidx, calib, truth, _ = short_in_front
    cfg = DepthConfig(front_row="none")
    _, res = run_session(depth, pidx, calib, cfg)
    e1, e2, _ = plot_errors(res, pidx, truth, cfg)
    assert e1[0] > 0.5 and e2[0] > 0.5                              # measured on the tall rows


# ---- state, batching, padding -------------------------------------------------------------
@pytest.fixture(scope="module")
def small_session():
    sc = sd.build_scene(plot_order=[0, 1], plot_height_m=[0.9, 1.6], setup="B", seed=5,
                        frames_per_plot=6, alley_frames=2, frame_shape=(120, 160))
    return sd.render_depth_frames(sc), sc.plot_index, sc.calibration


def _assert_same(a, b):
    for f in P.DepthFrames._fields:
        np.testing.assert_allclose(a[f], b[f], rtol=1e-6, atol=1e-6, equal_nan=True, err_msg=f)


def test_batch_split_invariance(small_session):
    depth, pidx, calib = small_session
    cfg = DepthConfig()
    s4, r4 = run_session(depth, pidx, calib, cfg, batch=4)
    s5, r5 = run_session(depth, pidx, calib, cfg, batch=5)
    _assert_same(r4, r5)
    for x, y in zip(s4, s5):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, equal_nan=True)


def test_padding_frames_change_nothing(small_session):
    depth, pidx, calib = small_session
    cfg = DepthConfig()
    n = len(depth)
    _, ref = run_session(depth, pidx, calib, cfg, batch=4)
    # the same frames with invalid garbage frames interleaved
    rng = np.random.default_rng(0)
    k = np.sort(rng.choice(n + 5, 5, replace=False))
    keep = np.setdiff1d(np.arange(n + 5), k)
    d2 = rng.integers(1, 5000, (n + 5,) + depth.shape[1:]).astype(np.uint16)
    d2[keep] = depth
    p2 = rng.integers(0, 2, n + 5).astype(np.int32)
    p2[keep] = pidx
    valid = np.zeros(n + 5, bool)
    valid[keep] = True
    _, got = run_session(d2, p2, calib, cfg, batch=4, valid=valid)
    sub = {f: (got[f] if (f == "contour_x_m" and got[f].ndim == 1) else got[f][keep])
           for f in got}
    _assert_same(ref, sub)
    assert np.all(np.isnan(got["contour_m"][k])) and np.all(np.isnan(got["peak_height_m"][k]))
    assert np.all(np.isnan(got["shift_m"][k])) and np.all(got["n_peaks"][k] == 0)


def test_all_padding_batch_keeps_state(small_session):
    depth, pidx, calib = small_session
    cfg = DepthConfig()
    st, _ = run_session(depth[:5], pidx[:5], calib, cfg, batch=5)
    st2, out = P.process_batch(st, np.zeros((5,) + depth.shape[1:], np.uint16),
                               np.zeros(5, bool), np.full(5, -1, np.int32),
                               P.DepthCalib.from_attrs(calib), cfg=cfg)
    for x, y in zip(st, st2):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert np.all(np.isnan(np.asarray(out.contour_m)))


def test_no_recompile_across_sessions(small_session):
    depth, pidx, calib = small_session
    cfg = DepthConfig(max_peaks=32)
    run_session(depth[:4], pidx[:4], calib, cfg, batch=4)
    n = P._process_batch_jit._cache_size()
    other = dict(calib, fx=calib["fx"] * 1.1, camera_pitch_deg=40.0, mast_height_m=2.0)
    run_session(depth[4:8], pidx[4:8], other, cfg, batch=4)
    assert P._process_batch_jit._cache_size() == n                      # calibration is traced


def test_per_plot_fields_do_not_recompile_the_step(small_session):
    """Configs that differ only in config.depth.PLOT_STAGE_FIELDS share one compiled step
    (and one compiled row histogram); a step field compiles a new one."""
    import dataclasses
    from cropheight_jax.config.depth import PLOT_STAGE_FIELDS, step_config
    from cropheight_jax.pipelines import depth_row
    depth, pidx, calib = small_session
    cfg = DepthConfig(max_peaks=24)
    cal = P.DepthCalib.from_attrs(calib)
    _, ref = run_session(depth[:4], pidx[:4], calib, cfg, batch=4)
    depth_row.frame_histograms(depth[:2], cal, cfg=cfg)
    n, nh = P._process_batch_jit._cache_size(), depth_row._frame_histograms._cache_size()
    plot = dataclasses.replace(cfg, plant_spacing_m=0.11, registered_mean="seen",
                               hidden_plants=False, frames_mean="samples", gap_low_z=1.5)
    assert plot != cfg and step_config(plot) == step_config(cfg)
    _, got = run_session(depth[:4], pidx[:4], calib, plot, batch=4)
    depth_row.frame_histograms(depth[:2], cal, cfg=plot)
    assert P._process_batch_jit._cache_size() == n
    assert depth_row._frame_histograms._cache_size() == nh
    for k in ref:
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(ref[k]), err_msg=k)
    step = dataclasses.replace(cfg, peak_half_window_m=0.02)
    assert step_config(step) != step_config(cfg)
    run_session(depth[:4], pidx[:4], calib, step, batch=4)
    assert P._process_batch_jit._cache_size() == n + 1
    # the step config keeps every other field and puts the per-plot ones at their defaults
    sc = step_config(plot)
    for f in dataclasses.fields(DepthConfig):
        want = getattr(DepthConfig(), f.name) if f.name in PLOT_STAGE_FIELDS else \
            getattr(plot, f.name)
        assert getattr(sc, f.name) == want, f.name


def test_output_shapes_and_conventions(small_session):
    depth, pidx, calib = small_session
    cfg = DepthConfig(max_peaks=32)
    _, res = run_session(depth, pidx, calib, cfg, batch=4)
    n = len(depth)
    assert res["contour_m"].shape == (n, cfg.grid_size) and res["contour_m"].dtype == np.float32
    np.testing.assert_allclose(res["contour_x_m"], P.metric_grid(cfg))
    assert res["peak_height_m"].shape == (n, 32) and res["peak_x_m"].shape == (n, 32)
    # method-1 peaks are near the camera (half the travel) and on the contour
    fin = np.isfinite(res["peak_x_m"])
    assert fin.any() and np.all(np.abs(res["peak_x_m"][fin]) <= 0.2)
    assert np.isnan(res["shift_m"][0])                             # no previous frame
    assert np.all(np.isfinite(res["front_row_z_m"]))


# ---- register_plot ------------------------------------------------------------------------
def _exact_run(cfg, hidden=None, heights=None):
    """A run of frames cut from one known profile of plants 6 cm apart, 5 cm of travel
    between frames (the row's last plant at the last camera): parabolic domes with 9 mm
    deep cusps between them; plants marked ``hidden`` lie under a canopy plateau at
    0.97 m across their cell instead. ``heights``: a function of the default (N,)
    heights giving the plants' heights (default: unchanged).

    Returns:
      x_world, plants, hts, prof, grid, cams, frames (F, K), shifts (F,).
    """
    step = cfg.grid_step_m
    x_world = np.arange(-3.0, 5.0, step)
    plants = np.arange(0.03, 2.0, 0.06)
    hts = 1.0 + 0.02 * np.sin(plants * 7.0)
    if heights is not None:
        hts = heights(hts)
    hidden = np.zeros(plants.size, bool) if hidden is None else hidden
    prof = np.full(x_world.size, 0.5)
    for p, h, hid in zip(plants, hts, hidden):
        if hid:
            prof = np.where(np.abs(x_world - p) <= 0.03, np.maximum(prof, 0.97), prof)
        else:
            prof = np.maximum(prof, h - 10.0 * (x_world - p) ** 2)
    grid = P.metric_grid(cfg)
    cams = np.arange(0.0, 1.95 + 1e-9, 0.05)
    frames = np.stack([np.interp(grid + c, x_world, prof) for c in cams]).astype(np.float32)
    frames[:, np.abs(grid) > 1.2] = np.nan     # limited field of view
    shifts = np.full(cams.size, 0.05, np.float32)
    shifts[0] = np.nan
    return x_world, plants, hts, prof, grid, cams, frames, shifts


def test_register_plot_on_an_exact_profile():
    """Frames cut from one known profile at known offsets give that profile's peaks back."""
    cfg = DepthConfig()
    step = cfg.grid_step_m
    travel = 0.05
    x_world, plants, hts, prof, grid, cams, frames, shifts = _exact_run(cfg)
    for est in ("clusters", "global"):
        rp = P.register_plot(frames, grid, shifts, cfg=dataclasses.replace(
            cfg, registered_estimator=est))
        assert rp.estimator.startswith(est) and "hidden plants" in rp.estimator
        inside = (plants >= -travel / 2) & (plants <= cams[-1] + travel / 2)
        assert rp.plant_count == inside.sum(), est
        assert rp.hidden_x_m.size == 0                       # every plant is seen
        np.testing.assert_allclose(rp.mean_height_m, hts[inside].mean(), atol=2e-3)
        np.testing.assert_allclose(rp.plant_x_m, plants[inside], atol=step)
        np.testing.assert_allclose(rp.plant_height_m, hts[inside], atol=2e-3)
        # the global contour is the median-filtered profile (frames agree exactly here)
        ref = scipy.ndimage.median_filter(np.interp(rp.global_x_m, x_world, prof),
                                          size=cfg.samples("median"))
        g = np.isfinite(rp.global_contour_m)
        g[:np.argmax(g) + 5] = False
        g[len(g) - np.argmax(g[::-1]) - 5:] = False
        assert g.sum() > 500
        np.testing.assert_allclose(rp.global_contour_m[g], ref[g], atol=1e-3)


def _brute_hidden(x, s, lo, hi):
    x = sorted(float(v) for v in x)
    out = []
    for a, b in zip(x[:-1], x[1:]):
        k = max(int(np.rint((b - a) / s)), 1)
        out += [a + (b - a) * j / k for j in range(1, k)]
    out += [x[0] - s * j for j in range(1, max(int(np.rint((x[0] - lo) / s - 0.5)), 0) + 1)]
    out += [x[-1] + s * j for j in range(1, max(int(np.rint((hi - x[-1]) / s - 0.5)), 0) + 1)]
    return np.sort(np.array(out))


def test_hidden_plant_positions_match_brute_force():
    rng = np.random.default_rng(11)
    for _ in range(20):
        x = np.cumsum(rng.uniform(0.03, 0.25, rng.integers(1, 30)))
        lo, hi = x.min() - rng.uniform(0, 0.3), x.max() + rng.uniform(0, 0.3)
        got = P.hidden_plant_positions(rng.permutation(x), spacing_m=0.06, lo_m=lo, hi_m=hi)
        np.testing.assert_allclose(got, _brute_hidden(x, 0.06, lo, hi), atol=1e-12)
    assert P.hidden_plant_positions(np.zeros(0), spacing_m=0.06).size == 0
    np.testing.assert_allclose(P.hidden_plant_positions([0.0, 0.18], spacing_m=0.06),
                               [0.06, 0.12])                 # two hidden, no ends
    with pytest.raises(ValueError):
        P.hidden_plant_positions([0.0], spacing_m=0.0)


def test_register_plot_counts_plants_hidden_under_the_canopy():
    """Every third plant's dome removed under a canopy plateau: counted, not measured."""
    cfg = DepthConfig()
    step = cfg.grid_step_m
    n_plants = _exact_run(cfg)[1].size
    hidden = np.arange(n_plants) % 3 == 1
    x_world, plants, hts, prof, grid, cams, frames, shifts = _exact_run(cfg, hidden=hidden)
    rp = P.register_plot(frames, grid, shifts, cfg=cfg)
    assert rp.plant_height_m.size == (~hidden).sum()
    assert rp.plant_count == plants.size
    np.testing.assert_allclose(rp.hidden_x_m, plants[hidden], atol=2 * step)
    # a hidden apex lies below what covers it: bounds between the canopy and its neighbours
    assert np.all(rp.hidden_bound_m >= 0.97 - 1e-3) and np.all(rp.hidden_bound_m <= hts.max())
    assert "censored mean" in rp.estimator
    # the censored mean lies below the seen plants' mean (hidden ones are below 0.97-1.0 m)
    assert rp.mean_height_m < rp.plant_height_m.mean() - 1e-3
    off = P.register_plot(frames, grid, shifts, cfg=dataclasses.replace(
        cfg, hidden_plants=False, registered_mean="seen"))
    assert off.plant_count == (~hidden).sum() and off.estimator == "clusters"
    assert off.mean_height_m == pytest.approx(float(np.mean(off.plant_height_m)))


def _strip_peaks(plants, hts, cams):
    """Each frame's method-1 peaks as given: the plants within half a travel (2.5 cm) of
    its camera, (F, 4) heights and X relative to the camera, NaN-padded."""
    ph = np.full((cams.size, 4), np.nan, np.float32)
    px = np.full((cams.size, 4), np.nan, np.float32)
    for f, c in enumerate(cams):
        sel = np.flatnonzero(np.abs(plants - c) <= 0.025)
        ph[f, :sel.size], px[f, :sel.size] = hts[sel], plants[sel] - c
    return ph, px


def _exact_tops_z(cfg, plants, leaves, *, line=1.2, front=0.15):
    """Z of the tops of :func:`_exact_run`'s frames: the row line, and ``front`` m in
    front of it within 1.5 cm of the plants marked ``leaves`` (a leaf's top, not a
    panicle)."""
    x_world = np.arange(-3.0, 5.0, cfg.grid_step_m)
    z = np.full(x_world.size, line)
    for p in plants[leaves]:
        z = np.where(np.abs(x_world - p) <= 0.015, line - front, z)
    grid = P.metric_grid(cfg)
    cams = np.arange(0.0, 1.95 + 1e-9, 0.05)
    zf = np.stack([np.interp(grid + c, x_world, z) for c in cams]).astype(np.float32)
    zf[:, np.abs(grid) > 1.2] = np.nan
    return zf


def test_leaf_tops_off_the_row_line():
    """The plants whose top stands off the plot's row line (its median Z) are leaves."""
    cfg = DepthConfig(leaf_off_line_m=0.08, leaf_off_line_frac=0.0, leaf_off_line_sides=1)
    z = np.array([1.20, 1.21, 1.19, 1.05, 1.20, 1.34, np.nan, 1.115])
    np.testing.assert_array_equal(P.leaf_tops(z, cfg=cfg),
                                  [0, 0, 0, 1, 0, 0, 0, 1])              # in front only
    np.testing.assert_array_equal(
        P.leaf_tops(z, cfg=dataclasses.replace(cfg, leaf_off_line_sides=2)),
        [0, 0, 0, 1, 0, 1, 0, 1])                                       # either side
    # the distance grows with the plants: 10 % of a 1.2 m median height is 12 cm
    frac = dataclasses.replace(cfg, leaf_off_line_frac=0.1)
    np.testing.assert_array_equal(P.leaf_tops(z, np.full(8, 1.2), cfg=frac),
                                  [0, 0, 0, 1, 0, 0, 0, 0])
    assert not P.leaf_tops(z, cfg=dataclasses.replace(cfg, leaf_off_line_m=0.0)).any()
    assert not P.leaf_tops(z[:2] - [0, 0.3], cfg=cfg).any()     # too few plants to judge


def test_leaf_gaps_runs_through_leaf_tops():
    """Leaf tops (``empty``) are no plants and mark empty row: two low heights and a leaf
    top beside them span two plant spacings, a gap, where the two alone do not."""
    cfg = DepthConfig(plant_spacing_m=0.1)
    x = np.arange(12) * 0.1
    h = np.full(12, 0.60) + 0.01 * np.sin(np.arange(12))
    h[[5, 6]] = 0.46                                  # 23 % under the plants' level
    h[7] = 0.95                                       # a leaf's top, taller or not
    keep, gaps = DP.leaf_gaps(h, x, cfg=cfg)
    assert keep.all() and gaps.size == 0              # 0.1 m of low heights: no gap
    empty = np.arange(12) == 7
    keep, gaps = DP.leaf_gaps(h, x, cfg=cfg, empty=empty)
    np.testing.assert_array_equal(np.flatnonzero(~keep), [5, 6, 7])
    np.testing.assert_allclose(gaps, [[0.45, 0.75]])
    # the leaf stays out of the plants' level: the plants alone give the same gap
    h2 = h.copy()
    h2[7] = 5.0
    np.testing.assert_array_equal(DP.leaf_gaps(h2, x, cfg=cfg, empty=empty)[0], keep)
    np.testing.assert_array_equal(DP.leaf_gaps(h, x, cfg=cfg, empty=np.ones(12, bool))[0],
                                  np.zeros(12, bool))  # no plant at all: nothing kept


def test_register_plot_drops_leaf_tops_in_front_of_the_row():
    """Plants whose tops stand 15 cm in front of the row line are leaves: dropped, their
    stretch a gap (``leaf_as="gap"``, none counted) or left to the hidden-plant rule
    (``"hidden"``: the contour stays high over them, so each is counted as hidden);
    method 1 leaves its peaks there out of its mean."""
    cfg = DepthConfig(leaf_off_line_m=0.08, leaf_off_line_frac=0.0)
    x_world, plants, hts, prof, grid, cams, frames, shifts = _exact_run(cfg)
    leaves = np.isin(np.arange(plants.size), [5, 12, 20])
    zf = _exact_tops_z(cfg, plants, leaves)
    base = P.register_plot(frames, grid, shifts, cfg=cfg)
    np.testing.assert_array_equal(base.leaf_x_m, [])
    off = dataclasses.replace(cfg, leaf_off_line_m=0.0)
    same = P.register_plot(frames, grid, shifts, cfg=off, contour_z_m=zf)
    np.testing.assert_array_equal(same.plant_height_m, base.plant_height_m)
    gap = P.register_plot(frames, grid, shifts, cfg=cfg, contour_z_m=zf)
    np.testing.assert_allclose(gap.leaf_x_m, plants[leaves], atol=cfg.grid_step_m)
    assert gap.plant_height_m.size == base.plant_height_m.size - 3
    assert not np.any(np.abs(gap.plant_x_m[:, None] - plants[leaves][None, :]) < 0.02)
    assert gap.plant_count == base.plant_count - 3 and gap.hidden_x_m.size == 0
    hid = P.register_plot(frames, grid, shifts, cfg=dataclasses.replace(cfg, leaf_as="hidden"),
                          contour_z_m=zf)
    assert hid.plant_count == base.plant_count
    np.testing.assert_allclose(np.sort(hid.hidden_x_m), plants[leaves],
                               atol=2 * cfg.grid_step_m)
    with pytest.raises(ValueError, match="contour_z_m"):
        P.register_plot(frames, grid, shifts, cfg=cfg, contour_z_m=zf[:, :10])
    # method 1: its peaks at the leaves leave the mean's plants (they stay its samples)
    ph, px = _strip_peaks(plants, hts, cams)
    fp0 = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg)
    fp = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg, leaves_m=gap.leaf_x_m)
    near = (np.abs(fp.peak_x_m[:, None] - gap.leaf_x_m[None, :])
            <= cfg.cluster_radius_frac * cfg.plant_spacing_m).any(axis=1)
    assert near.sum() >= 3
    np.testing.assert_array_equal(fp.peak_height_m, fp0.peak_height_m)
    np.testing.assert_allclose(np.sort(fp.plant_height_m), np.sort(fp.peak_height_m[~near]))


def _sparse_profile(x, plants, hts, bumps):
    """A contour along ``x``: narrow parabolic domes (panicles) of ``hts`` at ``plants``
    and broad, low ones (leaves arching over empty row) given as (position, height)."""
    prof = np.full(x.size, 0.3)
    for p, h in zip(plants, hts):
        prof = np.maximum(prof, h - 40.0 * (x - p) ** 2)
    for p, h in bumps:
        prof = np.maximum(prof, h - 0.5 * (x - p) ** 2)
    return prof


def test_flat_leaves_are_low_flat_bumps_off_the_line():
    """In a stand sown 12 cm apart, a low bump that barely rises over the contour towards
    its neighbours with its top 8 cm off the line is a leaf; a short plant's narrow dome,
    on the line or off it, and a flat bump on the line are not. Closer spacings, the rule
    off, too few plants or unknown Z: no leaf."""
    cfg = DepthConfig(plant_spacing_m=0.12)
    plants = np.array([0.0, 0.12, 0.24, 0.36, 0.72, 0.84, 0.96, 1.08, 1.56, 1.68])
    hts = 1.0 + 0.02 * np.sin(np.arange(plants.size))
    hts[5] = 0.85                                     # a short plant
    bumps = [(0.54, 0.80), (1.32, 0.82)]              # leaves over two empty stretches
    gx = np.arange(-0.1, 1.8, 0.005)
    gc = _sparse_profile(gx, plants, hts, bumps)
    x = np.concatenate([plants, [b[0] for b in bumps]])
    h = np.concatenate([hts, [b[1] for b in bumps]])
    z = np.full(x.size, 1.2) + 0.003 * np.cos(np.arange(x.size))
    z[-2:] -= 0.08                                     # the leaves' tops in front of the line
    flat = DP.flat_leaves(h, x, z, (gx, gc), cfg=cfg)
    np.testing.assert_array_equal(np.flatnonzero(flat), [10, 11])
    lean = z.copy()
    lean[5] += 0.08                                    # a short plant leaning off the line
    np.testing.assert_array_equal(np.flatnonzero(DP.flat_leaves(h, x, lean, (gx, gc),
                                                                cfg=cfg)), [10, 11])
    on = z.copy()
    on[-1] = 1.2                                       # a flat bump on the line
    np.testing.assert_array_equal(np.flatnonzero(DP.flat_leaves(h, x, on, (gx, gc),
                                                                cfg=cfg)), [10])
    unknown = z.copy()
    unknown[-2] = np.nan
    np.testing.assert_array_equal(np.flatnonzero(DP.flat_leaves(h, x, unknown, (gx, gc),
                                                                cfg=cfg)), [11])
    dense = dataclasses.replace(cfg, plant_spacing_m=DP.LEAF_FLAT_MIN_SPACING_M - 0.01)
    assert not DP.flat_leaves(h, x, z, (gx, gc), cfg=dense).any()
    assert not DP.flat_leaves(h[:2], x[:2], z[:2], (gx, gc), cfg=cfg).any()
    with pytest.raises(ValueError, match="one length"):
        DP.flat_leaves(h, x, z[:5], (gx, gc), cfg=cfg)
    with pytest.raises(ValueError, match="differ in length"):
        DP.flat_leaves(h, x, z, (gx, gc[:-1]), cfg=cfg)


def _brute_flat_leaves(h, x, z, gx, gc):
    """:func:`DP.flat_leaves` plant by plant: each neighbour pair's lowest measured contour
    sample strictly between them."""
    fin = np.isfinite(z)
    top = np.median(h[h >= np.median(h)])
    line = np.median(z[fin])
    o = np.argsort(x, kind="stable")
    valley = np.full((h.size, 2), -np.inf)
    for a, b in zip(o[:-1], o[1:]):
        between = gc[(gx > x[a]) & (gx < x[b])]
        between = between[np.isfinite(between)]
        if between.size:
            valley[a, 1] = valley[b, 0] = between.min()
    prom = h - valley.max(axis=1)
    return (fin & (prom < DP.LEAF_FLAT_PROM_FRAC * top) & (h < DP.LEAF_FLAT_LOW_FRAC * top)
            & (np.abs(z - line) > DP.LEAF_FLAT_OFF_LINE_FRAC * top))


def test_flat_leaves_match_brute_force():
    """Random plants (unsorted, some at one position), tops' Z (some unknown) and contours
    with unmeasured samples (some none at all), against the plant-by-plant rule."""
    rng = np.random.default_rng(5)
    cfg = DepthConfig(plant_spacing_m=0.12)
    found = 0
    for t in range(300):
        n = int(rng.integers(3, 15))
        x = rng.uniform(0.0, 1.5, n)
        x[1] = x[0] if t % 7 == 0 else x[1]
        h = rng.uniform(0.7, 1.0, n)
        z = 1.2 + rng.normal(0.0, 0.05, n)
        z[rng.random(n) < 0.1] = np.nan
        z[:3] = 1.2                                       # enough known Z to judge
        gx = np.arange(-0.1, 1.7, 0.005)
        o = np.argsort(x)
        gc = np.interp(gx, x[o], h[o]) - rng.uniform(0.0, 0.05, gx.size)
        gc[rng.random(gx.size) < (1.0 if t % 5 == 0 else 0.3)] = np.nan
        got = DP.flat_leaves(h, x, z, (gx, gc), cfg=cfg)
        np.testing.assert_array_equal(got, _brute_flat_leaves(h, x, z, gx, gc))
        found += int(got.sum())
    assert found > 50


def test_flat_leaves_off_turns_the_rule_off(monkeypatch):
    cfg = DepthConfig(plant_spacing_m=0.12)
    x = np.array([0.0, 0.12, 0.24, 0.54, 0.72, 0.84])
    h = np.array([1.0, 1.01, 0.99, 0.8, 1.0, 1.02])
    gx = np.arange(-0.1, 1.0, 0.005)
    gc = _sparse_profile(gx, x[h > 0.9], h[h > 0.9], [(0.54, 0.8)])
    z = np.where(h > 0.9, 1.2, 1.1)
    assert DP.flat_leaves(h, x, z, (gx, gc), cfg=cfg)[3]
    monkeypatch.setattr(DP, "LEAF_FLAT_PROM_FRAC", 0.0)
    assert not DP.flat_leaves(h, x, z, (gx, gc), cfg=cfg).any()


def test_register_plot_drops_flat_leaves_of_a_sparse_stand():
    """A stand sown 12 cm apart with three empty stretches, a leaf's broad low bump over
    each, its top 8 cm in front of the line: without the tops' Z the bumps are counted as
    plants and pull the mean down; with it the count and the mean are the plants', no
    hidden plant is inferred under the bumps (the contour there stays under
    ``hidden_min_frac`` of the plants), and method 1 leaves its peaks on them out."""
    cfg = DepthConfig(plant_spacing_m=0.12, outlier_z=0.0)
    step = cfg.grid_step_m
    x_world = np.arange(-3.0, 5.0, step)
    sown = np.arange(0.03, 2.0, 0.12)
    empty = np.isin(np.arange(sown.size), [4, 5, 9, 10, 13])
    plants = sown[~empty]
    hts = 1.0 + 0.03 * np.sin(plants * 9.0)
    bumps = [(0.57, 0.80), (1.23, 0.82), (1.59, 0.81)]
    prof = _sparse_profile(x_world, plants, hts, bumps)
    zw = np.full(x_world.size, 1.2)
    for p, _ in bumps:
        zw = np.where(np.abs(x_world - p) <= 0.04, 1.12, zw)
    grid = P.metric_grid(cfg)
    cams = np.arange(0.0, 1.95 + 1e-9, 0.05)
    frames = np.stack([np.interp(grid + c, x_world, prof) for c in cams]).astype(np.float32)
    zf = np.stack([np.interp(grid + c, x_world, zw) for c in cams]).astype(np.float32)
    frames[:, np.abs(grid) > 1.2] = np.nan
    zf[:, np.abs(grid) > 1.2] = np.nan
    shifts = np.full(cams.size, 0.05, np.float32)
    shifts[0] = np.nan
    inside = (plants >= -0.025) & (plants <= cams[-1] + 0.025)
    truth = hts[inside].mean()
    bx = np.array([b[0] for b in bumps])
    old = P.register_plot(frames, grid, shifts, cfg=cfg)
    assert old.plant_count == inside.sum() + len(bumps)
    assert old.mean_height_m < truth - 0.02
    new = P.register_plot(frames, grid, shifts, cfg=cfg, contour_z_m=zf)
    assert new.plant_count == inside.sum() and new.hidden_x_m.size == 0
    assert new.mean_height_m == pytest.approx(truth, rel=0.005)
    np.testing.assert_allclose(np.sort(new.leaf_x_m), bx, atol=2 * step)
    assert new.gaps_m.size == 0                         # left to the hidden-plant rule
    ph = np.full((cams.size, 4), np.nan, np.float32)    # each frame's peaks: the plants and
    px = np.full((cams.size, 4), np.nan, np.float32)    # bumps within 6 cm of its camera
    tops = np.concatenate([plants, bx])
    th = np.concatenate([hts, [b[1] for b in bumps]])
    for f, c in enumerate(cams):
        sel = np.flatnonzero(np.abs(tops - c) <= 0.06)[:4]
        ph[f, :sel.size], px[f, :sel.size] = th[sel], tops[sel] - c
    fp0 = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg)
    fp = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg, leaves_m=new.leaf_x_m)
    assert (fp0.plant_height_m < 0.9).any() and not (fp.plant_height_m < 0.9).any()


def test_hidden_plants_and_censored_mean_beat_the_seen_plants(default_errors, field):
    """On the synthetic fields: counting hidden plants and censoring both help."""
    seen = DepthConfig(hidden_plants=False, registered_mean="seen")
    for setup, (_, pidx, _, truth, _) in field.items():
        (_, e2, ec), res = default_errors[setup]
        _, s2, sc = plot_errors(res, pidx, truth, seen)
        assert ec.mean() < 0.5 * sc.mean() and sc.mean() > 0.15, (ec, sc)
        assert e2.mean() < s2.mean(), (e2, s2)


def test_leaf_gaps_finds_a_gap_that_pulls_the_median_down():
    """A random rig's short plot (heights of its registered plants, m, by position): five
    leaf bumps arch into 0.35 m of empty row and drag the plain median down to where the
    old rule missed the gap; the plants' level (upper half) still shows it."""
    cfg = DepthConfig()
    x = np.array([-0.012, 0.075, 0.139, 0.232, 0.340, 0.414, 0.511, 0.572, 0.656, 0.733,
                  0.804, 0.914, 1.023, 1.072, 1.153, 1.287])
    h = np.array([0.46, 0.47, 0.50, 0.41, 0.34, 0.33, 0.40, 0.38, 0.45, 0.40, 0.41, 0.46,
                  0.46, 0.38, 0.45, 0.51])
    keep, gaps = DP.leaf_gaps(h, x, cfg=cfg)
    assert gaps.shape == (1, 2)
    assert gaps[0, 0] == pytest.approx(0.232 - 0.03) and gaps[0, 1] == pytest.approx(0.572 + 0.03)
    np.testing.assert_array_equal(np.flatnonzero(~keep), [3, 4, 5, 6, 7])
    # shuffled input: the same heights dropped
    o = np.random.default_rng(0).permutation(h.size)
    k2, g2 = DP.leaf_gaps(h[o], x[o], cfg=cfg)
    np.testing.assert_array_equal(k2, keep[o])
    np.testing.assert_allclose(g2, gaps)
    # two or three plants 17 % low in a row, or a slow trend of a few %, are no gap;
    # three heights 26 % low (past DP.GAP_DEEP_DROP) over two spacings are
    for hh in (np.where(np.isin(np.arange(16), [9, 10]), 0.40, 0.46),
               np.where(np.isin(np.arange(16), [4, 5, 6]), 0.38, 0.46),
               0.46 * (1 + 0.04 * np.linspace(-1, 1, 16))):
        k, g = DP.leaf_gaps(hh, x, cfg=cfg)
        assert k.all() and g.size == 0
    k, g = DP.leaf_gaps(np.where(np.isin(np.arange(16), [4, 5, 6]), 0.34, 0.46), x, cfg=cfg)
    np.testing.assert_array_equal(np.flatnonzero(~k), [4, 5, 6])
    assert DP.leaf_gaps(h, x, cfg=dataclasses.replace(cfg, gap_low_z=0.0))[0].all()    # off


def test_leaf_gaps_keeps_a_run_of_shorter_plants_on_the_row_line():
    """Five consecutive plants 15 % shorter than the rest (a dense, uneven plot): without
    their tops' Z they pass for leaves over empty row (a gap); with their tops on the row
    line and the contour full between them they are plants (and so are three 22 % under the
    level inside a longer such run), a leaf top among them left out. Off the line, with the
    contour dropping between them or 30 % under the level (DP.GAP_DEEP_DROP), they stay a
    gap."""
    cfg = DepthConfig(plant_spacing_m=0.06)
    x = np.arange(16) * 0.06
    h = 1.0 + 0.01 * np.sin(np.arange(16.0))
    run = np.arange(6, 11)
    h[run] = 0.85 + 0.01 * np.cos(run)
    z = 1.2 + 0.004 * np.sin(3.0 * np.arange(16))
    gx = np.arange(-0.03, 0.93, 0.005)
    gc = np.max(h[None, :] - 10.0 * (gx[:, None] - x[None, :]) ** 2, axis=1)   # domes
    keep, gaps = DP.leaf_gaps(h, x, cfg=cfg)
    np.testing.assert_array_equal(np.flatnonzero(~keep), run)         # no Z: a gap
    np.testing.assert_allclose(gaps, [[x[6] - 0.03, x[10] + 0.03]])
    for zz, cc in ((None, (gx, gc)), (z, None)):                        # both needed
        assert DP.leaf_gaps(h, x, cfg=cfg, z=zz, contour=cc)[1].shape == (1, 2)
    keep, gaps = DP.leaf_gaps(h, x, cfg=cfg, z=z, contour=(gx, gc))
    assert keep.all() and gaps.size == 0
    off = z.copy()
    off[run] -= DP.GAP_ON_LINE_M + 0.02                                 # off the line
    assert DP.leaf_gaps(h, x, cfg=cfg, z=off, contour=(gx, gc))[1].shape == (1, 2)
    dip = gc.copy()
    dip[np.abs(gx - 0.51) < 0.01] = 0.3                                 # the ground shows
    assert DP.leaf_gaps(h, x, cfg=cfg, z=z, contour=(gx, dip))[1].shape == (1, 2)
    unmeasured = np.where(np.abs(gx - 0.51) < 0.01, np.nan, gc)         # no measurement
    assert DP.leaf_gaps(h, x, cfg=cfg, z=z, contour=(gx, unmeasured))[1].shape == (1, 2)
    deep = h.copy()
    deep[run] = 0.70
    gd = np.max(deep[None, :] - 10.0 * (gx[:, None] - x[None, :]) ** 2, axis=1)
    assert DP.leaf_gaps(deep, x, cfg=cfg, z=z, contour=(gx, gd))[1].shape == (1, 2)
    few = z.copy()
    few[run[1:]] = np.nan                                               # one Z known
    assert DP.leaf_gaps(h, x, cfg=cfg, z=few, contour=(gx, gc))[1].shape == (1, 2)
    leaf = np.isin(np.arange(16), [8])             # a leaf top among them: left out of the
    keep, gaps = DP.leaf_gaps(h, x, cfg=cfg, empty=leaf, z=z, contour=(gx, gc))   # test
    assert gaps.size == 0 and keep[run].sum() == run.size - 1 and not keep[8]
    lz = z.copy()
    lz[8] = 1.6                                    # however far off the line it stands
    assert DP.leaf_gaps(h, x, cfg=cfg, empty=leaf, z=lz, contour=(gx, gc))[1].size == 0
    xl = np.arange(30) * 0.06                                           # a longer row: a
    sub = 1.0 + 0.01 * np.sin(np.arange(30.0))                          # run of nine, three
    sub[10:19] = 0.86 + 0.01 * np.cos(np.arange(10, 19))                # of them deeper
    sub[[13, 14, 15]] = 0.78
    zl = 1.2 + 0.004 * np.sin(3.0 * np.arange(30))
    gxl = np.arange(-0.03, xl[-1] + 0.03, 0.005)
    gs = np.max(sub[None, :] - 10.0 * (gxl[:, None] - xl[None, :]) ** 2, axis=1)
    assert DP.leaf_gaps(sub, xl, cfg=cfg)[1].shape == (1, 2)
    keep, gaps, runs = DP.leaf_gaps(sub, xl, cfg=cfg, z=zl, contour=(gxl, gs),
                                    with_runs=True)
    assert keep.all() and gaps.size == 0 and runs.shape == (1, 2)
    with pytest.raises(ValueError, match="differ in length"):
        DP.leaf_gaps(h, x, cfg=cfg, z=z, contour=(gx, gc[:-1]))
    with pytest.raises(ValueError, match="z must be"):
        DP.leaf_gaps(h, x, cfg=cfg, z=z[:5], contour=(gx, gc))


def test_register_plot_counts_a_run_of_shorter_plants():
    """On an exact profile with eleven consecutive plants 15 % shorter, their tops on the
    row line: without the tops' Z the registered method takes the stretch for a gap (the
    plot reads 5 % high, the count 9 short); with it every plant seen is counted and the
    mean comes within 1.5 % (the run's end plants are hidden under their taller neighbours'
    domes and bounded by them). The plot-level outlier rule is off (``outlier_z = 0``):
    on the profile's near-uniform heights it would take the run for outliers first."""
    cfg = DepthConfig(outlier_z=0.0)
    run = np.arange(10, 21)

    def heights(hts):
        hts = hts.copy()
        hts[run] *= 0.85
        return hts
    x_world, plants, hts, prof, grid, cams, frames, shifts = _exact_run(cfg, heights=heights)
    zf = _exact_tops_z(cfg, plants, np.zeros(plants.size, bool))
    inside = (plants >= -0.025) & (plants <= cams[-1] + 0.025)
    truth = hts[inside].mean()
    old = P.register_plot(frames, grid, shifts, cfg=cfg)
    assert old.gaps_m.shape == (1, 2)
    assert old.plant_count <= inside.sum() - 9 and old.mean_height_m > 1.04 * truth
    new = P.register_plot(frames, grid, shifts, cfg=cfg, contour_z_m=zf)
    assert new.gaps_m.size == 0 and new.plant_count >= inside.sum() - 2
    shorter = new.plant_height_m < 0.9
    assert shorter.sum() >= run.size - 4
    assert new.mean_height_m == pytest.approx(truth, rel=0.015)
    assert new.plant_runs_m.shape == (1, 2)           # within the run, most of it
    lo, hi = new.plant_runs_m[0]
    assert plants[run[0]] - 0.031 <= lo < hi <= plants[run[-1]] + 0.031 and hi - lo > 0.4
    # method 1 (each frame's peaks: its strip's plants) keeps them where the registered
    # method found the run, and takes them for a gap where it is not told
    ph, px = _strip_peaks(plants, hts, cams)
    fp0 = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg)
    fp = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg, plants_m=new.plant_runs_m)
    assert (fp0.plant_height_m < 0.9).sum() == 0
    assert (fp.plant_height_m < 0.9).sum() >= run.size - 4
    assert abs(fp.mean_height_m / truth - 1) < 0.015 < fp0.mean_height_m / truth - 1


def _hidden_profile_frames(cfg):
    """Frames cut from a known profile (every third plant under a canopy plateau at 0.97 m)
    and the frames' method-1 peaks: the seen plants within half a travel of each camera."""
    travel = 0.05                                  # _exact_run's travel between frames
    hidden = np.arange(_exact_run(cfg)[1].size) % 3 == 1
    _, plants, hts, _, grid, cams, frames, shifts = _exact_run(cfg, hidden=hidden)
    ph = np.full((cams.size, 4), np.nan, np.float32)
    px = np.full((cams.size, 4), np.nan, np.float32)
    for f, c in enumerate(cams):
        sel = np.flatnonzero(~hidden & (np.abs(plants - c) <= travel / 2))
        ph[f, :sel.size], px[f, :sel.size] = hts[sel], plants[sel] - c
    return frames, grid, shifts, ph, px, plants, hts, hidden, cams


def test_frames_plot_infers_the_plants_hidden_between_peaks():
    cfg = DepthConfig()
    frames, grid, shifts, ph, px, plants, hts, hidden, cams = _hidden_profile_frames(cfg)
    fp = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg)
    inside = (plants >= -0.025) & (plants <= cams[-1] + 0.025)
    seen = inside & ~hidden
    np.testing.assert_allclose(np.sort(fp.peak_x_m), plants[seen], atol=1e-5)
    np.testing.assert_allclose(np.sort(fp.peak_height_m), np.sort(hts[seen]), atol=1e-6)
    np.testing.assert_allclose(fp.hidden_x_m, plants[inside & hidden], atol=1e-5)
    # a hidden apex lies below what covers it: between the plateau and the neighbours' apexes
    assert np.all(fp.hidden_bound_m >= 0.97 - 1e-3) and np.all(fp.hidden_bound_m <= hts.max())
    assert fp.mean_height_m == pytest.approx(P.censored_mean(fp.peak_height_m,
                                                             fp.hidden_bound_m), abs=1e-6)
    assert fp.mean_height_m < fp.peak_height_m.mean() - 1e-3      # hidden ones are lower
    assert fp.estimator.startswith("censored") and fp.estimator == P.frames_estimator(cfg)
    # the paper's variant: the peaks' mean, no hidden plants
    s = P.frames_plot(ph, px, frames, grid, shifts, cfg=dataclasses.replace(
        cfg, frames_mean="samples"))
    assert s.hidden_x_m.size == 0 and s.estimator.startswith("samples")
    assert s.mean_height_m == pytest.approx(float(np.mean(hts[seen])), abs=1e-6)
    np.testing.assert_array_equal(s.peak_height_m, fp.peak_height_m)


def test_frames_plot_drops_peaks_that_are_outliers_against_the_registered_plants():
    """A frame's peak on the ground seen through a gap, and one of a neighbouring plot's
    tall plants, are outliers against the run's registered plants (the registered
    method's own rule, Iglewicz & Hoaglin): left out of method 1's mean, kept as samples.
    Without a reference, or with the rule off, the mean takes them (the peaks are given,
    not found on the contours: no registered peak window)."""
    cfg = DepthConfig(frames_mean="samples", reg_peak_frac=0.0)
    frames, grid, shifts, ph, px, plants, hts, hidden, cams = _hidden_profile_frames(cfg)
    ph, px = ph.copy(), px.copy()
    free = np.argmax(np.isnan(ph), axis=1)                   # first empty slot per frame
    ph[3, free[3]], px[3, free[3]] = 0.01, 0.0               # the ground
    ph[9, free[9]], px[9, free[9]] = 2.3, 0.01               # a neighbour's plant
    ref = hts[~hidden]
    fp = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg, reference_m=ref)
    assert fp.peak_height_m.size == np.isfinite(ph).sum()                    # samples kept
    np.testing.assert_array_equal(np.sort(fp.plant_height_m),
                                  np.sort(fp.peak_height_m[(fp.peak_height_m > 0.02)
                                                           & (fp.peak_height_m < 2.0)]))
    assert "outlier" in fp.estimator
    # the plot-level rule, by hand: modified z-score against the reference's median / MAD
    med = np.median(ref)
    mad = max(np.median(np.abs(ref - med)), cfg.outlier_mad_floor * med)
    z = 0.6745 * np.abs(fp.peak_height_m - med) / mad
    np.testing.assert_array_equal(np.sort(fp.plant_height_m),
                                  np.sort(fp.peak_height_m[z <= cfg.outlier_z]))
    assert fp.mean_height_m == pytest.approx(float(np.mean(fp.plant_height_m)), abs=1e-6)
    rule_off = dataclasses.replace(cfg, frames_plot_outliers=False)
    assert "outlier" not in P.frames_estimator(rule_off)
    for off in (P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg),
                P.frames_plot(ph, px, frames, grid, shifts, reference_m=ref, cfg=rule_off)):
        np.testing.assert_array_equal(np.sort(off.plant_height_m), np.sort(off.peak_height_m))


def test_frames_plot_drops_its_peaks_in_known_gaps():
    """Peaks inside a stretch the registered method took for a gap are not plants for
    method 1's mean (they stay its samples) and no hidden plant is inferred there."""
    cfg = DepthConfig()
    frames, grid, shifts, ph, px, plants, hts, hidden, cams = _hidden_profile_frames(cfg)
    base = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg)
    np.testing.assert_array_equal(np.sort(base.plant_height_m), np.sort(base.peak_height_m))
    gap = np.array([[0.40, 0.80]])
    fp = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg, gaps_m=gap)
    inside = (fp.peak_x_m >= 0.40) & (fp.peak_x_m <= 0.80)
    assert inside.sum() >= 4
    np.testing.assert_array_equal(fp.peak_height_m, base.peak_height_m)        # samples kept
    np.testing.assert_allclose(np.sort(fp.plant_height_m), np.sort(fp.peak_height_m[~inside]))
    assert not np.any((fp.hidden_x_m >= 0.40) & (fp.hidden_x_m <= 0.80))
    assert np.any((base.hidden_x_m >= 0.40) & (base.hidden_x_m <= 0.80))
    assert fp.mean_height_m == pytest.approx(P.censored_mean(fp.plant_height_m,
                                                             fp.hidden_bound_m), abs=1e-6)


def test_hidden_plant_under_cover_counted_missing_one_not():
    """A plant under a neighbour's cover (the contour stays high over it) is counted; a
    missing plant (the contour dips to the leaves between the neighbours) is not."""
    cfg = DepthConfig()
    n = _exact_run(cfg)[1].size
    gone = np.arange(n) % 5 == 2
    _, plants, hts, prof, grid, cams, frames, shifts = _exact_run(cfg, hidden=gone)
    rp = P.register_plot(frames, grid, shifts, cfg=cfg)
    inside = (plants >= -0.025) & (plants <= cams[-1] + 0.025)
    assert rp.plant_count == inside.sum()                # under the 0.97 m cover: counted
    # the same plants missing: the contour dips to the leaves (0.8 m) right over their place
    x_world = np.arange(-3.0, 5.0, cfg.grid_step_m)
    dip = np.full(x_world.size, 0.5)
    for p, h, g in zip(plants, hts, gone):
        if not g:
            dip = np.maximum(dip, h - 10.0 * (x_world - p) ** 2)
    for p in plants[gone]:
        dip = np.where(np.abs(x_world - p) <= 0.015, 0.8, dip)
    fd = np.stack([np.interp(grid + c, x_world, dip) for c in cams]).astype(np.float32)
    fd[:, np.abs(grid) > 1.2] = np.nan
    rq = P.register_plot(fd, grid, shifts, cfg=cfg)
    assert rq.plant_count == (inside & ~gone).sum()
    assert rq.hidden_x_m.size == 0


def test_fit_mean_false_skips_only_the_runs_mean(monkeypatch):
    """``fit_mean=False`` (the engine, which fits each plot's mean once from its pooled
    runs) leaves ``mean_height_m`` NaN, runs no censored fit, and changes nothing else."""
    cfg = DepthConfig()
    frames, grid, shifts, ph, px, *_ = _hidden_profile_frames(cfg)
    fp = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg)
    rp = P.register_plot(frames, grid, shifts, cfg=cfg)
    assert fp.hidden_bound_m.size and rp.plant_count and np.isfinite(fp.mean_height_m)

    def no_fit(*a, **k):
        raise AssertionError("a censored fit ran")
    monkeypatch.setattr(P, "censored_mean", no_fit)
    fq = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg, fit_mean=False)
    rq = P.register_plot(frames, grid, shifts, cfg=cfg, fit_mean=False)
    assert np.isnan(fq.mean_height_m) and np.isnan(rq.mean_height_m)
    for full, lean in ((fp, fq), (rp, rq)):
        for name, a in full._asdict().items():
            if name != "mean_height_m":
                np.testing.assert_array_equal(getattr(lean, name), a, err_msg=name)


def test_frames_plot_every_plant_seen_gives_the_peaks_mean():
    """No gap, no hidden plant: the censored mean is the peaks' (normal ML) mean (the
    peaks are given, not found on the contours: no registered peak window)."""
    cfg = DepthConfig(reg_peak_frac=0.0)
    frames, grid, shifts, _, _, plants, hts, _, cams = _hidden_profile_frames(cfg)
    ph, px = _strip_peaks(plants, hts, cams)
    fp = P.frames_plot(ph, px, frames, grid, shifts, cfg=cfg)
    assert fp.hidden_x_m.size == 0
    assert fp.mean_height_m == pytest.approx(float(np.nanmean(ph)), abs=1e-5)
    none = P.frames_plot(np.full_like(ph, np.nan), px, frames, grid, shifts, cfg=cfg)
    assert np.isnan(none.mean_height_m) and none.hidden_x_m.size == 0


@pytest.mark.parametrize("mean_fn, plain", [
    (P.frames_plot_mean, [{"frames_mean": "samples"}]),
    (P.registered_plot_mean, [{"registered_mean": "seen"}, {"hidden_plants": False}]),
])
def test_plot_mean_options(mean_fn, plain, rng):
    """Both methods' plot means: censored by default, the plain mean in the paper's variants."""
    h = rng.normal(1.5, 0.1, 20)
    c = rng.normal(1.45, 0.1, 7)
    cens = DepthConfig()
    assert mean_fn(h, np.r_[c, np.nan], cfg=cens) == pytest.approx(P.censored_mean(h, c),
                                                                    abs=1e-6)
    assert mean_fn(h, np.zeros(0), cfg=cens) == pytest.approx(h.mean(), abs=1e-5)
    assert mean_fn(h, c, cfg=cens) < h.mean()            # bounds below the mean
    assert np.isnan(mean_fn(np.array([np.nan]), c, cfg=cens))
    for kw in plain:
        samp = DepthConfig(**kw)
        assert mean_fn(np.r_[h, np.nan], c, cfg=samp) == pytest.approx(h.mean())
        assert np.isnan(mean_fn(np.zeros(0), c, cfg=samp))


def test_engine_pools_a_plots_runs_into_one_plot_mean():
    """A plot visited in two runs (one with every second plant hidden, one 30 % taller with
    every plant seen): the method-2 mean is one censored fit of both runs' plants and
    bounds, as for method 1; the plant-weighted average of the runs' means is 2 cm off."""
    from cropheight_jax.engine.runners import DepthRunner
    cfg = DepthConfig()
    hidden = np.arange(_exact_run(cfg)[1].size) % 2 == 1
    *_, fa, sa = _exact_run(cfg, hidden=hidden)
    *_, fb, sb = _exact_run(cfg)
    fb = fb * np.float32(1.3)
    grid = P.metric_grid(cfg)
    F = fa.shape[0]
    frames = np.concatenate([fa, fb])
    nan = np.full((2 * F, 4), np.nan, np.float32)
    part = {"contour_m": frames, "contour_x_m": np.broadcast_to(grid, (2 * F, grid.size)),
            "shift_m": np.concatenate([sa, sb]), "peak_height_m": nan, "peak_x_m": nan}
    plot_index = np.zeros(2 * F, np.int32)
    plot_index[F - 1] = -1                               # an alley frame ends the first run
    runner = DepthRunner.__new__(DepthRunner)             # only plot_results is exercised
    runner.pipe, runner.cfg, runner.plot_cfg = P, cfg, cfg
    runner.qa = QAConfig()
    runner.session = types.SimpleNamespace(calibration={       # QA reads the view geometry
        "mast_height_m": 3.2, "fx": 384.6, "fy": 384.6, "cx": 319.5, "cy": 237.7,
        "camera_pitch_deg": 45.0, "depth_scale_m": 0.001}, frame_shape=(480, 640))
    runner.calibration = runner.session.calibration      # what prepare() measures with
    runner.calib = P.DepthCalib.from_attrs(runner.calibration)   # and its noise model
    reg = [s for s in runner.plot_results(iter([part]), plot_index).samples
           if s.method == "registered"]
    runs = [P.register_plot(frames[a:b], grid, part["shift_m"][a:b], cfg=cfg)
            for a, b in ((0, F - 1), (F, 2 * F))]
    assert runs[0].hidden_x_m.size > 10 and runs[1].hidden_x_m.size == 0
    want = P.censored_mean(np.concatenate([r.plant_height_m for r in runs]),
                           np.concatenate([r.hidden_bound_m for r in runs]))
    weighted = np.average([r.mean_height_m for r in runs], weights=[r.plant_count for r in runs])
    assert abs(want - weighted) > 0.01
    assert reg[0].plant_count == sum(r.plant_count for r in runs)
    assert reg[0].mean_m == pytest.approx(want, abs=1e-6)


def test_frames_plot_validates_shapes():
    cfg = DepthConfig()
    c = np.zeros((3, 10), np.float32)
    with pytest.raises(ValueError):
        P.frames_plot(np.zeros((2, 4)), np.zeros((2, 4)), c, np.zeros(10), np.zeros(3), cfg=cfg)
    with pytest.raises(ValueError):
        P.frames_plot(np.zeros((3, 4)), np.zeros((3, 5)), c, np.zeros(10), np.zeros(3), cfg=cfg)
    with pytest.raises(ValueError):
        P.frames_plot(np.zeros((3, 4)), np.zeros((3, 4)), c, np.zeros(9), np.zeros(3), cfg=cfg)
    with pytest.raises(ValueError):
        P.frames_plot(np.zeros((3, 4)), np.zeros((3, 4)), c, np.zeros(10), np.zeros(2), cfg=cfg)


def test_register_plot_validates_shapes():
    cfg = DepthConfig()
    with pytest.raises(ValueError):
        P.register_plot(np.zeros((3, 10), np.float32), np.zeros(10), np.zeros(2), cfg=cfg)
    with pytest.raises(ValueError):
        P.register_plot(np.zeros(10, np.float32), np.zeros(10), np.zeros(1), cfg=cfg)


# ---- config and calibration --------------------------------------------------------------
def test_config_validation_and_toml_round_trip(tmp_path):
    with pytest.raises(ValueError):
        DepthConfig(front_row="closest")
    with pytest.raises(ValueError):
        DepthConfig(median_size=4)
    with pytest.raises(ValueError):
        DepthConfig(band_far_frac=0.0)
    with pytest.raises(ValueError):
        DepthConfig(registered_mean="mode")
    with pytest.raises(ValueError):
        DepthConfig(row_line_half_m=-0.01)
    with pytest.raises(ValueError):
        DepthConfig(frames_mean="censor")
    cfg = DepthConfig(front_row="radial", peak_half_window_m=0.02, grid="columns",
                      frames_mean="samples")
    path = tmp_path / "p.toml"
    path.write_text(RunConfig(depth=cfg).to_toml())
    assert RunConfig.from_toml(path).depth == cfg
    with pytest.raises(ConfigError):
        RunConfig().override({"depth": {"front_row": "nope"}})
    hash(DepthConfig())                                            # static jit argument
    assert DepthConfig().samples("median") % 2 == 1


def test_calib_from_attrs():
    attrs = dict(fx=385.2, fy=384.6, cx=321.3, cy=237.7, depth_scale_m=0.001,
                 camera_pitch_deg=45.0, mast_height_m=3.2, extra="ignored")
    c = P.DepthCalib.from_attrs(attrs)
    assert c.fx.dtype == np.float32 and float(c.mast_height_m) == pytest.approx(3.2)
    with pytest.raises(CropHeightError, match="mast_height_m"):
        P.DepthCalib.from_attrs({k: v for k, v in attrs.items() if k != "mast_height_m"})
    with pytest.raises(CropHeightError):
        P.DepthCalib.from_attrs(dict(attrs, fx="wide"))
    with pytest.raises(CropHeightError):
        P.DepthCalib.from_attrs(dict(attrs, depth_scale_m=0.0))
    for k in ("fx", "fy"):
        with pytest.raises(CropHeightError, match="must be > 0"):
            P.DepthCalib.from_attrs(dict(attrs, **{k: -1.0}))
    P.DepthCalib.from_attrs(dict(attrs, cx=-5.0))                  # only fx, fy, scale > 0


def test_calib_fields_are_the_formats_depth_attributes():
    from cropheight_jax.io.season import CALIBRATION_ATTRS, OPTIONAL_CALIBRATION_ATTRS
    assert sorted(P.DepthCalib._fields) == sorted(CALIBRATION_ATTRS["depth"]
                                                  + OPTIONAL_CALIBRATION_ATTRS)
    assert tuple(P.OPTIONAL_CALIB_DEFAULTS) == OPTIONAL_CALIBRATION_ATTRS
    c = P.DepthCalib.from_attrs({k: 1.0 for k in CALIBRATION_ATTRS["depth"]})
    assert float(c.camera_roll_deg) == 0.0


@pytest.mark.parametrize("plateaus", [False, True])
def test_peaks_never_exceed_the_packing_bound(plateaus):
    """Method 1's outlier medians pack a frame's peaks into _max_peaks slots: no contour,
    however jagged (random, quantised, with flat tops and gaps), has more peaks."""
    from cropheight_jax.kernels import peaks
    cfg = dataclasses.replace(DepthConfig(), peak_plateaus=plateaus)
    K, L = cfg.grid_size, cfg.samples("peak")
    rng = np.random.default_rng(11)
    x = np.round(rng.normal(1.0, 0.2, (64, K)), 2).astype(np.float32)   # many ties
    x[::3, ::7] = np.nan
    x[1, :] = np.tile([1.0, 0.0] * L + [0.5], K)[:K]                       # densest packing
    n = np.asarray(peaks.local_peaks(x, half_window=L, plateaus=plateaus)).sum(-1)
    # _max_peaks (private) is the unit under test: the packing bound no public output shows
    assert n.max() <= P._max_peaks(K, cfg)
    assert P._max_peaks(K, cfg) < K // 2                     # the packing does save work


def test_masked_median_of_packed_peaks_equals_the_full_masked_median():
    from cropheight_jax.kernels.contours import masked_median
    rng = np.random.default_rng(12)
    x = rng.normal(size=(16, 1024)).astype(np.float32)
    mask = rng.random((16, 1024)) < 0.03
    mask[0] = False                                          # no entry: NaN, count 0
    full = masked_median(x, mask)
    slot = np.cumsum(mask, -1) - 1
    packed = np.full((16, 64), np.nan, np.float32)
    for r, c in zip(*np.nonzero(mask)):
        packed[r, slot[r, c]] = x[r, c]
    assert mask.sum(-1).max() <= 64
    got = masked_median(packed, ~np.isnan(packed))
    np.testing.assert_array_equal(np.asarray(full), np.asarray(got))
    assert np.isnan(np.asarray(full)[0])


def test_method2_outlier_rule_is_method1s():
    """Method 2 drops a plot's outlying plants with method 1's rule: the MAD floored at
    outlier_mad_floor of the median (a plot of equal heights still loses a foreign
    plant), no rule under outlier_min_ref plants, a zero scale keeps everything."""
    cfg = DepthConfig()
    h = np.array([1.0] * 5 + [1.2]); x = np.arange(6.0)
    kept, kx = DP._drop_outliers(h, x, cfg=cfg)                  # MAD 0, floor 0.02 m
    np.testing.assert_array_equal(kept, [1.0] * 5)
    np.testing.assert_array_equal(kx, np.arange(5.0))
    assert DP._drop_outliers(h[-2:], x[-2:], cfg=cfg)[0].size == 2          # < min_ref
    for c in (dataclasses.replace(cfg, outlier_mad_floor=0.0),            # zero scale
              dataclasses.replace(cfg, outlier_z=0.0)):                    # rule off
        assert DP._drop_outliers(h, x, cfg=c)[0].size == 6
    spread = np.array([0.9, 1.0, 1.1, 1.0, 0.95, 1.05, 1.0])
    assert DP._drop_outliers(spread, np.arange(7.0), cfg=cfg)[0].size == 7  # no outlier
    wide = np.append(spread, 1.6)
    assert DP._drop_outliers(wide, np.arange(8.0), cfg=cfg)[0].max() == 1.1


def _leafy_wide_run(frac, *, noise_m=0.006, seed=0):
    """Plants 14 cm apart (two missing), narrow apex domes standing 13 cm over a flat
    layer of leaves (0.47 m) that fills the row between them, 6 mm of noise per frame and
    sample, frames every 3 cm. Returns (register_plot's result, true x, true heights)."""
    sp = 0.14
    cfg = DepthConfig(plant_spacing_m=sp, reg_peak_frac=frac)
    x_world = np.arange(-3.0, 5.0, cfg.grid_step_m / 2)
    plants = np.arange(0.07, 2.0, sp)
    keep = np.ones(plants.size, bool)
    keep[[4, 9]] = False
    hts = 0.6 + 0.02 * np.sin(plants * 5.0)
    prof = np.full(x_world.size, 0.35)
    for p, h in zip(plants[keep], hts[keep]):
        d = x_world - p
        prof = np.maximum(prof, np.where(np.abs(d) < 0.05, h - 60.0 * d ** 2, 0.0))
        prof = np.where(np.abs(d) <= 0.11, np.maximum(prof, 0.47), prof)
    grid = P.metric_grid(cfg)
    rng = np.random.default_rng(seed)
    cams = np.arange(0.0, 1.9, 0.03)
    frames = np.stack([np.interp(grid + c, x_world, prof)
                       + noise_m * rng.standard_normal(grid.size) for c in cams])
    frames = frames.astype(np.float32)
    frames[:, np.abs(grid) > 1.0] = np.nan
    shifts = np.full(cams.size, 0.03, np.float32)
    shifts[0] = np.nan
    rp = P.register_plot(frames, grid, shifts, cfg=cfg)
    inside = keep & (plants <= cams[-1] + 0.015)
    return rp, plants[inside], hts[inside]


def test_registered_peaks_dominate_a_share_of_the_plant_spacing():
    """A noisy flat layer of leaves beside narrow apexes: with a 1 cm peak window its
    noise bumps outnumber the apexes and become plants (the mean reads low); with
    reg_peak_frac = 0.3 of a 14 cm spacing each apex is one peak, found where it stands."""
    rp, x, h = _leafy_wide_run(0.0)
    assert rp.plant_count >= x.size + 3
    assert np.mean(rp.plant_height_m) < 0.95 * h.mean()
    for frac in (0.3, DepthConfig().reg_peak_frac or 0.3):
        rp, x, h = _leafy_wide_run(frac)
        assert rp.plant_count == x.size and rp.hidden_x_m.size == 0
        np.testing.assert_allclose(np.sort(rp.plant_x_m), x, atol=0.01)
        np.testing.assert_allclose(np.mean(rp.plant_height_m), h.mean(), rtol=5e-3)
    assert DP.registered_peak_samples(DepthConfig(plant_spacing_m=0.14,
                                                 reg_peak_frac=0.3)) == 8
    assert DP.registered_peak_samples(DepthConfig(reg_peak_frac=0.1)) == \
        DepthConfig().samples("peak")                       # never under peak_half_window_m
    for bad in (-0.1, 0.5, float("nan")):
        with pytest.raises(ValueError, match="reg_peak_frac"):
            DepthConfig(reg_peak_frac=bad)


def test_frames_method_keeps_the_peaks_the_registered_window_keeps():
    """Method 1's mean takes a frame's peak only where the registered method's wider window
    also finds one on that frame: on the leafy row of 14 cm spacing the leaves' noise bumps
    go, every apex stays."""
    from cropheight_jax.kernels import peaks as K
    sp = 0.14
    cfg = DepthConfig(plant_spacing_m=sp, reg_peak_frac=0.25)
    rp, x, h = _leafy_wide_run(0.25)
    grid = P.metric_grid(cfg)
    # the frames of _leafy_wide_run again: re-cut them here from its registered contour
    gx, gc = rp.global_x_m, rp.global_contour_m
    cams = np.arange(0.0, 1.9, 0.03)
    rng = np.random.default_rng(1)
    frames = np.stack([np.interp(grid + c, gx, np.nan_to_num(gc, nan=0.35))
                       + 0.006 * rng.standard_normal(grid.size) for c in cams]).astype(np.float32)
    frames[:, np.abs(grid) > 1.0] = np.nan
    world = grid[None, :] + cams[:, None]
    frames[(world < 0.0) | (world > 1.9)] = np.nan            # the planted stretch only
    _, sm = (np.asarray(v) for v in P.smooth_contours(frames, cfg=cfg))
    narrow = np.asarray(K.local_peaks(sm, half_window=cfg.samples("peak"), plateaus=True))
    P_max = int(narrow.sum(axis=1).max())
    px = np.full((cams.size, P_max), np.nan)
    for f in range(cams.size):
        idx = np.flatnonzero(narrow[f])
        px[f, :idx.size] = grid[idx]
    keep = DP._dominant_peaks(frames, px, cfg=cfg)
    fin = np.isfinite(px)
    assert not keep[~fin].any()
    d = np.abs((px + cams[:, None])[fin][:, None] - x[None, :]).min(axis=1)   # to an apex
    bumps, kept = d > 0.03, keep[fin]
    assert bumps.sum() > 0.2 * fin.sum()
    assert (bumps & kept).sum() < 0.25 * bumps.sum()    # the leaves' bumps go (but in gaps)
    assert kept[d < 0.01].mean() > 0.9                  # the apexes stay
    off = DP._dominant_peaks(frames, px, cfg=dataclasses.replace(cfg, reg_peak_frac=0.0))
    assert off.all()
    # the registration's own per-frame peaks (found once, passed on) are the same peaks
    rf = P.register_plot(frames, grid, np.full(cams.size, 0.03), cfg=cfg)
    assert rf.frame_peaks.shape == frames.shape and rf.frame_peaks.dtype == bool
    np.testing.assert_array_equal(DP._dominant_peaks(frames, px, cfg=cfg,
                                                     wide=rf.frame_peaks), keep)
    with pytest.raises(ValueError, match="frame_peaks"):
        DP._dominant_peaks(frames, px, cfg=cfg, wide=rf.frame_peaks[1:])


def test_covered_length_is_the_union_within_the_stretch(rng):
    """Against a fine sampling of the row (NumPy): overlapping, nested, outside spans."""
    for _ in range(20):
        a = rng.uniform(-0.5, 2.0, rng.integers(0, 6))
        spans = np.stack([a, a + rng.uniform(0.0, 0.6, a.size)], axis=1)
        lo, hi = 0.0, 1.5
        x = np.linspace(lo, hi, 150001)[:-1] + 0.5e-5
        inside = ((x[:, None] >= spans[None, :, 0]) & (x[:, None] <= spans[None, :, 1])).any(1) \
            if a.size else np.zeros(x.size, bool)
        assert DP.covered_length(spans, lo, hi) == pytest.approx(inside.mean() * (hi - lo),
                                                               abs=1e-4)


def test_register_plot_compiles_per_peak_window_not_per_spacing():
    """Sessions whose spacings give the same peak half-window in samples share the
    registered method's compiled core (the spacing reaches it only in samples)."""
    cfg = DepthConfig()
    *_, grid, cams, frames, shifts = _exact_run(cfg)
    a = dataclasses.replace(cfg, plant_spacing_m=0.060)
    b = dataclasses.replace(cfg, plant_spacing_m=0.064)
    assert DP.registered_peak_samples(a) == DP.registered_peak_samples(b)
    P.register_plot(frames, grid, shifts, cfg=a)
    n = DP._register._cache_size()
    P.register_plot(frames, grid, shifts, cfg=b)
    assert DP._register._cache_size() == n
