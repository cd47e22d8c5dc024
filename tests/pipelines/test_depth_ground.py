"""The local ground: heights above the ground seen near the row, not the session's plane.

| what | reference | tolerance |
| --- | --- | --- |
| ``local_ground``'s track (positions, window medians moved by the dead band towards the plane) | NumPy loop over the seeing frames, float64 | exact positions, 1e-12 m |
| ``LocalGround.at`` | ``np.interp`` of the track, flat beyond its ends | 1e-12 m |
| ``above_local_ground`` | inputs minus the track at each sample's position | float32 rounding (1e-6 m) |
| plot means on ground lifted by a relief (2-5 cm at the row) | the plot's true plant heights (from their own bases) | 4 % with the local ground; without it the 0.5 m plot reads > 6 % (method 1) and > 10 % (method 2) low |
| the row behind a mound over the clearance | the rig's row distance; the plots' true heights | row 0.1 m; plots 6 % (without the rise test the row is the mound's) |
| a row of 0.15 m plants (few pixels rise over the clearance) | the set-up's row distance | one bin |
| an early 0.38 m plot whose low leaves are a denser layer than the soil under them (random wide rig 7504) | the plots' true heights; the generator's relief under the plot's frames | 3 % (one method-1 plot 10 %); the ground within 2.5 cm on every frame, 1 cm in median where the densest layer reads over 10 cm high (on a quarter of the frames or more) |
"""
import dataclasses

import numpy as np
import pytest

from cropheight_jax.bench import accuracy as A
from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.kernels import geometry
from cropheight_jax.pipelines import depth as P
from cropheight_jax.pipelines import depth_plots as DP
from cropheight_jax.pipelines import depth_row as R
from cropheight_jax.synth import depth as sd


def _np_track(level, pixels, shift, cfg):
    """Brute-force reference of local_ground's track."""
    steps = np.asarray(shift, np.float64)[1:].copy()
    fin = np.isfinite(steps)
    moving = steps[fin][np.abs(steps[fin]) >= DP.STANDING_STEP_M]
    med = float(np.median(moving if moving.size else steps[fin])) if fin.any() else 0.0
    steps[~fin] = med
    x = np.concatenate([[0.0], np.cumsum(steps)])
    seen = [i for i in range(len(level)) if np.isfinite(level[i])
            and pixels[i] >= cfg.local_ground_min_pixels]
    xs = sorted((x[i], i) for i in seen)
    out = []
    for xi, _ in xs:
        r = cfg.local_ground_window_m / 2 + 1e-9
        m = np.median([level[j] for j in seen if abs(x[j] - xi) <= r])
        out.append(np.sign(m) * max(abs(m) - cfg.local_ground_deadband_m, 0.0))
    return x, np.array([v for v, _ in xs]), np.array(out)


def test_local_ground_matches_a_loop(rng):
    cfg = DepthConfig()
    for _ in range(5):
        F = int(rng.integers(5, 60))
        level = rng.normal(0.02, 0.02, F)
        level[rng.random(F) < 0.2] = np.nan
        pixels = rng.integers(0, 80, F).astype(np.float32)
        shift = rng.uniform(0.01, 0.12, F)
        shift[rng.random(F) < 0.15] = np.nan
        lg = DP.local_ground(level, pixels, shift, cfg=cfg)
        x, xs, ref = _np_track(level, pixels, shift, cfg)
        np.testing.assert_allclose(lg.offset_m, x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(lg.x_m, xs, rtol=0, atol=1e-12)
        np.testing.assert_allclose(lg.level_m, ref, rtol=0, atol=1e-12)
        assert lg.frames_seen == xs.size
        if xs.size:
            q = rng.uniform(-0.5, 0.5, (F, 7))
            q[0, 0] = np.nan
            got = lg.at(q)
            want = np.interp(x[:, None] + q, xs, ref)
            assert np.isnan(got[0, 0])
            np.testing.assert_allclose(got[1:], want[1:], rtol=0, atol=1e-12)


def test_a_slow_pass_outvotes_a_frame_that_took_a_leaf_for_the_ground():
    """At 1 cm per frame the 0.3 m window holds 8 levels: one leaf at 8 cm is outvoted
    (from about 5 cm per frame on the window holds one level, kept as it is)."""
    level = np.full(80, np.nan)
    level[::4] = 0.01
    level[40] = 0.08
    pixels = np.where(np.isfinite(level), 100.0, np.nan)
    cfg = DepthConfig()
    lg = DP.local_ground(level, pixels, np.full(80, 0.01), cfg=cfg)
    np.testing.assert_allclose(lg.level_m, 0.01 - cfg.local_ground_deadband_m)
    assert lg.frames_seen == lg.frames_looked == 20
    fast = DP.local_ground(level, pixels, np.full(80, 0.05), cfg=cfg)
    assert fast.level_m.max() == pytest.approx(0.08 - cfg.local_ground_deadband_m)


def test_local_ground_off_or_unseen_leaves_the_plane():
    level = np.array([0.03, 0.04, np.nan, 0.05])
    shift = np.full(4, 0.05)
    off = DP.local_ground(level, np.full(4, 100.0), shift,
                          cfg=dataclasses.replace(DepthConfig(), local_ground=False))
    assert off.x_m.size == 0 and off.frames_seen == 3
    np.testing.assert_array_equal(off.at(np.zeros((4, 2))), 0.0)
    few = DP.local_ground(level, np.full(4, 3.0), shift, cfg=DepthConfig())   # < min pixels
    assert few.x_m.size == 0 and few.frames_seen == 0
    c = np.ones((4, 3), np.float32)
    c2, ph2, _ = DP.above_local_ground(c, np.zeros(3, np.float32), c, np.zeros((4, 3)), level,
                                       np.full(4, 3.0), shift, cfg=DepthConfig())
    np.testing.assert_array_equal(c2, c)
    np.testing.assert_array_equal(ph2, c)


def test_above_local_ground_subtracts_the_track_at_each_sample(rng):
    F, K = 12, 9
    level = np.linspace(0.0, 0.055, F)          # the ground rises 5.5 cm over the run
    shift = np.full(F, 0.05)
    contour = rng.uniform(0.3, 1.2, (F, K)).astype(np.float32)
    cx = np.linspace(-0.2, 0.2, K).astype(np.float32)
    ph = contour[:, :3].copy()
    px = np.broadcast_to(cx[:3], (F, 3)).copy()
    px[2, 1] = np.nan
    ph[2, 1] = np.nan
    cfg = dataclasses.replace(DepthConfig(), local_ground_window_m=0.01,    # no smoothing
                              local_ground_deadband_m=0.0)
    c2, ph2, lg = DP.above_local_ground(contour, cx, ph, px, level, np.full(F, 500.0), shift,
                                        cfg=cfg)
    pos = 0.05 * np.arange(F)[:, None] + cx[None, :]
    want = contour - np.interp(pos, pos[:, 4], level)
    np.testing.assert_allclose(c2, want, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ph2[~np.isnan(ph)], want[:, :3][~np.isnan(ph)], rtol=0,
                               atol=1e-6)
    assert np.isnan(ph2[2, 1]) and lg.frames_seen == F


@pytest.mark.slow
def test_plots_on_ground_lifted_by_a_relief():
    """The ground under the row stands 2-5 cm off the plane the vehicle rides on
    (:class:`synth.depth.Relief`); the calibration's plane alone reads the 0.5 m plot 7.5 %
    (method 1) and 12 % (method 2) low, the local ground measures every plot within 4 %."""
    rig = sd.Rig(mast_height_m=2.6, camera_pitch_deg=50.0, row_distance_m=1.2,
                 row_spacing_m=0.75, hfov_deg=90.0)
    relief = sd.Relief(rms_m=0.05, wavelength_m=(8.0,), direction_rad=(1.0,), phase=(0.0,))
    sc = sd.build_scene(plot_order=[0, 1, 2], plot_height_m=[0.4, 1.2, 0.5], setup=rig, seed=3,
                        frames_per_plot=20, alley_frames=3, relief=relief,
                        back_height_m=np.array([[1.6, 0.5, 1.5], [1.6, 0.5, 1.5]]))
    lift = [float(np.mean(relief.height(sc.truth["plant_x_m"][sc.truth["plant_plot_index"] == p],
                                        rig.row_distance_m))) for p in range(3)]
    assert min(lift) < -0.04 and max(lift) < -0.02, lift      # the scene is what it says
    depth = sd.render_depth_frames(sc)
    for on in (True, False):
        cfg = dataclasses.replace(DepthConfig(), local_ground=on)
        _, res, _ = A.run_depth_session(depth, sc.plot_index, sc.calibration, cfg)
        e1, e2, _ = A.plot_errors(res, sc.plot_index, sc.truth, cfg, signed=True)
        if on:
            assert np.all(np.abs(e1) < 0.04) and np.all(np.abs(e2) < 0.04), (e1, e2)
        else:
            assert e1[2] < -0.06 and e2[2] < -0.10, (e1, e2)


@pytest.mark.slow
def test_an_early_short_plot_whose_low_leaves_are_denser_than_the_soil():
    """A random wide-range rig (seed 7504: 2.8 m mast at 44 deg, rows 0.47 m apart, relief
    3.9 cm RMS) whose third plot (0.38 m, early) stands where the ground lies 3-11 cm under
    the plane: its low leaves, 12-14 cm up, are a denser layer than the soil that shows
    under them. On a third of that plot's frames the densest layer (``min_layer_frac = 0``)
    reads the leaves, 16-18 cm over the relief (through the engine the plot read -30 %); the
    lowest layer under a dip (the step's ``GROUND_LAYER_*``) reads the soil, and every
    plot is measured within 3 % in both methods (the fourth, 0.45 m, whose stretch of
    missing plants method 1 fills with leaves, within 10 %)."""
    rs = sd.random_session(7504, ranges="wide")
    sc = sd.build_random_scene(rs, frames_per_plot=12)
    depth = sd.render_depth_frames(sc)
    cfg = DepthConfig(plant_spacing_m=float(rs.plant_spacing_m),
                      row_spacing_m=float(rs.rig.row_spacing_m))
    _, res, _ = A.run_depth_session(depth, sc.plot_index, sc.calibration, cfg)
    e1, e2, _ = A.plot_errors(res, sc.plot_index, sc.truth, cfg, signed=True)
    assert np.all(np.abs(e2) < 0.03) and np.all(np.abs(e1[:3]) < 0.03), (e1, e2)
    assert abs(e1[3]) < 0.10, e1
    cal = P.DepthCalib.from_attrs(sc.calibration)
    kw = dict(search_m=cfg.ground_search_m, bin_m=P.GROUND_BIN_M, refine_m=P.GROUND_REFINE_M)
    frames = np.flatnonzero(sc.plot_index == 2)
    dense, rule, truth = [], [], []
    for f in frames:
        fp = P.frame_planes(depth[f], cal, cfg=cfg, z_prior=res["front_row_z_m"][f])
        X, Y, Z, kept = (np.asarray(a)[::P.GROUND_STRIDE, ::P.GROUND_STRIDE]
                         for a in (fp.X, fp.Y, fp.Z, fp.kept))
        near = kept & (np.abs(X) <= cfg.ground_half_width_m)
        z = float(fp.z_front)
        dense.append(float(geometry.ground_level(Y, Z, near, z, **kw)[0]))
        rule.append(float(P.ground_level(X, Y, Z, kept, z, cfg=cfg)[0]))
        truth.append(float(rs.relief.height(sc.truth["camera_x_m"][f], z)))
    dense, rule, truth = (np.array(v) for v in (dense, rule, truth))
    leaves = dense - truth > 0.1                   # the densest layer: the low leaves
    assert leaves.sum() >= frames.size // 4, (dense, truth)
    assert np.median(np.abs(rule - truth)[leaves]) < 0.01, (rule, truth)
    assert np.all(np.abs(rule - truth) < 0.025), (rule, truth)


def test_row_behind_a_mound_that_rises_over_the_clearance():
    """A steep, high rig (4.1 m mast, 77 deg, row 2.15 m away near the top of its view)
    before a mound that lifts the soil 7-13 cm over the plane between 0.7 and 1.6 m: the
    soil over the 0.1 m clearance is a broad plateau nearer than the row, and without the
    session row's rise test (``row_min_rise_m`` = 0) the row is taken there and every plot
    reads about 95 % low. With it the row is found and every plot is within 6 % (the same
    rig on flat ground reads its 1 m plots within 4 %)."""
    rig = sd.Rig(mast_height_m=4.1, camera_pitch_deg=77.0, row_distance_m=2.15,
                 row_spacing_m=0.8, hfov_deg=77.0)
    lam, crest = 2.0, 1.15           # one wave in Z: a crest at 1.15 m, a trough at the row
    phase = 2 * np.pi * (1 - crest / lam)
    amp = 0.13 / (1 - np.cos(phase))
    relief = sd.Relief(rms_m=amp / np.sqrt(2), wavelength_m=(lam,),
                       direction_rad=(np.pi / 2,), phase=(phase,))
    lift = relief.height(0.0, np.array([0.7, 1.15, 1.6, 2.15]))
    assert lift[:3].min() > 0.06 and lift[1] > 0.12 and abs(lift[3]) < 0.01, lift
    sc = sd.build_scene(plot_order=[0, 1, 2], plot_height_m=[0.7, 0.5, 0.8], setup=rig, seed=5,
                        frames_per_plot=20, alley_frames=3, relief=relief,
                        frame_shape=(360, 640),
                        back_height_m=np.array([[0.9, 1.4, 0.6], [0.9, 1.4, 0.6]]))
    depth = sd.render_depth_frames(sc)
    cal = P.DepthCalib.from_attrs(sc.calibration)
    off = dataclasses.replace(DepthConfig(), row_min_rise_m=0.0)
    assert R.session_row(lambda i: depth[i], depth.shape[0], cal, cfg=off).z_m < 1.7
    cfg = DepthConfig()
    assert abs(R.session_row(lambda i: depth[i], depth.shape[0], cal, cfg=cfg).z_m
               - rig.row_distance_m) < 0.1
    _, res, _ = A.run_depth_session(depth, sc.plot_index, sc.calibration, cfg)
    e1, e2, _ = A.plot_errors(res, sc.plot_index, sc.truth, cfg, signed=True)
    assert np.all(np.abs(e1) < 0.06) and np.all(np.abs(e2) < 0.06), (e1, e2)


@pytest.mark.parametrize("setup", ["A", "B"])
def test_a_row_too_short_to_rise_over_the_clearance_is_no_soil(setup):
    """Plants of 0.15 m stand 5 cm over the 0.1 m clearance: few of their pixels rise
    ``row_min_rise_m`` higher, as soil's would, but they gather round the row, so the row
    is kept (a review found the rise test alone took the row behind and read these plots
    10-14 times too high)."""
    sc = sd.build_scene(plot_order=[0, 1, 2], plot_height_m=[0.15, 0.15, 0.15], setup=setup,
                        seed=11, frames_per_plot=8, alley_frames=2, frame_shape=(360, 640))
    depth = sd.render_depth_frames(sc)
    cal = P.DepthCalib.from_attrs(sc.calibration)
    cfg = DepthConfig()
    idx = R._even_sample(depth.shape[0], cfg.row_sample_frames)
    hists, rise = R.frame_rise_histograms(depth[idx], cal, cfg=cfg)
    hists, rise = np.asarray(hists), np.asarray(rise)
    tot = hists.sum(1, keepdims=True)
    pooled = (hists / tot).mean(0)
    modes = R._modes(pooled, cfg=cfg, min_prominence=cfg.row_min_prominence)
    k = np.arange(pooled.size)
    front = modes[0]
    win = np.abs(k - front) <= cfg.mode_smooth_bins
    assert ((rise / tot).mean(0)[win].sum() < 0.5 * pooled[win].sum())   # few pixels rise
    row = R.estimate_session_row(hists, idx, cfg=cfg, rise_hists=rise)
    assert abs(row.z_m - sd.SETUPS[setup]["row_distance_m"]) < 0.05, row.z_m

