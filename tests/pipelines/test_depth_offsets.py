"""Long-baseline registration of a run's frames (``run_offsets``) against truth and NumPy."""
import dataclasses

import numpy as np
import pytest

from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.pipelines import depth as P
from cropheight_jax.pipelines import depth_plots


def _slow_pass(cfg, *, travel=0.015, n=100, seed=0, x0=0.0):
    """Frames cut from one known profile (plants 6 cm apart, domes with cusps between
    them) every ``travel`` m, the cameras ``x0`` on: (frames (F, K), true offsets (F,))."""
    rng = np.random.default_rng(seed)
    x_world = np.arange(-3.0, 5.0, cfg.grid_step_m / 4)
    plants = np.arange(0.03, 3.0, 0.06) + rng.uniform(-0.01, 0.01, 50)
    hts = 1.0 + 0.05 * rng.standard_normal(plants.size)
    prof = np.full(x_world.size, 0.5)
    for p, h in zip(plants, hts):
        prof = np.maximum(prof, h - 10.0 * (x_world - p) ** 2)
    grid = P.metric_grid(cfg)
    cams = travel * np.arange(n) * (1 + 0.1 * np.sin(np.arange(n) / 7.0))
    frames = np.stack([np.interp(grid + c + x0, x_world, prof)
                       for c in cams]).astype(np.float32)
    frames[:, np.abs(grid) > 1.2] = np.nan     # limited field of view
    return frames, cams - cams[0]


def test_run_offsets_undo_the_drift_of_a_slow_pass():
    """Consecutive shifts 0.6 mm too long each (4 %) drift 6 cm over 100 frames; the
    long-baseline pairs, measured on the frames themselves, bring it under 1 cm."""
    cfg = DepthConfig(reg_baseline_m=0.15)
    frames, truth = _slow_pass(cfg)
    rng = np.random.default_rng(1)
    shift = np.concatenate([[np.nan], np.diff(truth) + 6e-4
                            + 5e-4 * rng.standard_normal(truth.size - 1)])
    chain = np.concatenate([[0.0], np.cumsum(shift[1:])])
    assert np.abs(chain - truth).max() > 0.05
    ro = P.run_offsets(frames, shift, cfg=cfg)
    moving = shift[1:][np.abs(shift[1:]) >= depth_plots.STANDING_STEP_M]
    np.testing.assert_allclose(ro.travel_m, np.median(moving), rtol=1e-12)
    assert ro.baseline_lag == int(cfg.reg_baseline_m // np.median(moving))
    assert ro.baseline_pairs >= 0.8 * (truth.size - ro.baseline_lag)
    assert ro.offset_m[0] == 0.0
    assert np.abs(ro.offset_m - truth).max() < 0.01
    # off, and a pass too fast for it: the chain itself
    off = P.run_offsets(frames, shift, cfg=dataclasses.replace(cfg, reg_baseline_m=0.0))
    np.testing.assert_array_equal(off.offset_m, chain)
    assert off.baseline_lag == 0
    fast = P.run_offsets(frames[::8], np.concatenate([[np.nan], np.diff(truth[::8])]), cfg=cfg)
    np.testing.assert_allclose(fast.offset_m, truth[::8] - truth[0], atol=1e-12)
    assert fast.baseline_lag == 0


def test_run_offsets_keep_the_chain_where_pairs_disagree():
    """A long-baseline pair more than REG_BASELINE_GATE_M off the chain is a wrong match
    (here: frames of another profile), left out: the chain stands."""
    cfg = DepthConfig(reg_baseline_m=0.15)
    frames, truth = _slow_pass(cfg, n=40)
    other, _ = _slow_pass(cfg, n=40, x0=0.03)         # half a plant spacing on
    mixed = frames.copy()
    mixed[20:26] = other[20:26]
    shift = np.concatenate([[np.nan], np.diff(truth)])
    ro = P.run_offsets(mixed, shift, cfg=cfg)
    lag = ro.baseline_lag
    touching = sum(1 for a in range(40 - lag) if 20 <= a < 26 or 20 <= a + lag < 26)
    assert lag >= 2 and ro.baseline_pairs <= 40 - lag - touching // 2
    # the chain is exact here: the wrong matches left out do not pull it
    assert np.abs(ro.offset_m - truth).max() < 2e-3


def test_fit_offsets_is_the_least_squares_solution():
    """The conjugate-gradient fit against NumPy's dense least squares (float64)."""
    rng = np.random.default_rng(3)
    for F, lag in ((5, 2), (60, 7), (200, 13)):
        i = np.concatenate([np.arange(F - 1), np.arange(F - lag)])
        j = np.concatenate([np.arange(1, F), np.arange(lag, F)])
        d = rng.normal(0.02, 0.005, i.size)
        w = rng.uniform(0.5, 2.0, i.size)
        w[rng.random(i.size) < 0.1] = depth_plots.REG_MISSING_WEIGHT
        A = np.zeros((i.size, F))
        A[np.arange(i.size), j] = 1.0
        A[np.arange(i.size), i] -= 1.0
        sw = np.sqrt(w)
        want = np.concatenate([[0.0], np.linalg.lstsq(A[:, 1:] * sw[:, None], d * sw,
                                                      rcond=None)[0]])
        got = depth_plots._fit_offsets(F, i, j, d, w)
        np.testing.assert_allclose(got, want, atol=1e-9)


def test_registered_and_frames_methods_take_the_run_offsets():
    """Given offsets are those computed inside; a wrong shape is an error; by default the
    chain of consecutive shifts itself."""
    cfg = DepthConfig(reg_baseline_m=0.15)
    frames, truth = _slow_pass(cfg, n=30)
    shift = np.concatenate([[np.nan], np.diff(truth) + 4e-4])
    grid = P.metric_grid(cfg)
    ro = P.run_offsets(frames, shift, cfg=cfg)
    a = P.register_plot(frames, grid, shift, cfg=cfg)
    b = P.register_plot(frames, grid, shift, cfg=cfg, offsets=ro)
    np.testing.assert_array_equal(a.plant_x_m, b.plant_x_m)
    assert a.plant_count == b.plant_count
    ph = np.full((30, 2), np.nan, np.float32)
    px = np.full((30, 2), np.nan, np.float32)
    ph[::3, 0], px[::3, 0] = 1.0, 0.0
    fa = P.frames_plot(ph, px, frames, grid, shift, cfg=cfg)
    fb = P.frames_plot(ph, px, frames, grid, shift, cfg=cfg, offsets=ro)
    np.testing.assert_allclose(fb.peak_x_m, ro.offset_m[::3], atol=1e-6)   # placed by them
    np.testing.assert_array_equal(fa.peak_x_m, fb.peak_x_m)
    with pytest.raises(ValueError, match="offset_m"):
        P.frames_plot(ph, px, frames, grid, shift, cfg=cfg,
                      offsets=depth_plots.RunOffsets(np.zeros(3), 0.015))
    bad = depth_plots.RunOffsets(np.zeros(3), 0.015)
    with pytest.raises(ValueError, match="offset_m"):
        P.register_plot(frames, grid, shift, cfg=cfg, offsets=bad)
    with pytest.raises(ValueError, match="shift_m"):
        P.run_offsets(frames, shift[:-1], cfg=cfg)
    default = P.run_offsets(frames, shift, cfg=DepthConfig())
    np.testing.assert_array_equal(default.offset_m,
                                  np.concatenate([[0.0], np.cumsum(shift[1:])]))
    assert default.baseline_lag == 0


@pytest.mark.parametrize("v", [-0.01, 0.3, float("nan")])
def test_reg_baseline_m_is_validated(v):
    with pytest.raises(ValueError, match="reg_baseline_m"):
        DepthConfig(reg_baseline_m=v)


def test_run_offsets_match_the_numpy_reference():
    """The engine's offsets against the reference's (its own shift search loop and dense
    least squares), on a slow pass with biased shifts and a block of frames without a
    contour (tied to the rest by the weak missing-shift equations only)."""
    from cropheight_jax.bench import reference as ref
    cfg = DepthConfig(reg_baseline_m=0.15)
    frames, truth = _slow_pass(cfg, n=60)
    frames[30:42] = np.nan
    shift = np.concatenate([[np.nan], np.diff(truth) + 5e-4])
    shift[30:43] = np.nan
    ro = P.run_offsets(frames, shift, cfg=cfg)
    assert ro.baseline_lag >= 2 and ro.baseline_pairs > 0
    _, sm = (np.asarray(v) for v in P.smooth_contours(frames, cfg=cfg))
    fr = [ref.DepthFrame(frames[k], sm[k], sm[k], np.zeros(0, np.float32),
                         np.zeros(0, np.float32), float(shift[k]), 1.0) for k in range(60)]
    want, travel = ref._run_offsets(fr, cfg=cfg)
    np.testing.assert_allclose(ro.offset_m, want, atol=1e-5)
    assert ro.travel_m == pytest.approx(travel, rel=1e-12)


def test_a_stop_is_not_the_runs_travel():
    """More than half a run standing still (a stop): the travel is the median step while
    moving, so missing shifts are filled with it, not with the rig's vibration."""
    steps = np.concatenate([np.full(8, 0.12), 0.0005 * np.sin(np.arange(12)), [np.nan], [0.12]])
    shift = np.concatenate([[np.nan], steps])
    offset, travel = depth_plots._run_offsets(shift, shift.size)
    assert travel == pytest.approx(0.12)
    assert offset[-1] - offset[-3] == pytest.approx(0.24)           # the missing one filled
    still = np.concatenate([[np.nan], np.full(5, 0.001)])
    assert depth_plots._run_offsets(still, 6)[1] == pytest.approx(0.001)   # never moving
    assert depth_plots._run_offsets(np.full(4, np.nan), 4)[1] == 0.0


def test_the_chain_is_checked_over_a_long_baseline():
    """Without the fit the chained offsets are checked against direct shifts over about
    DRIFT_CHECK_BASELINE_M: a chain 4 % too long shows as residuals of -4 % of the distance
    travelled; an exact chain, or the fit's offsets, as under 0.5 %; a pass too fast for
    two links per baseline is not checked."""
    cfg = DepthConfig()
    frames, truth = _slow_pass(cfg)
    rng = np.random.default_rng(4)
    noise = 3e-4 * rng.standard_normal(truth.size - 1)
    biased = np.concatenate([[np.nan], np.diff(truth) * 1.04 + noise])
    ro = P.run_offsets(frames, biased, cfg=cfg)
    assert ro.baseline_lag == 0 and ro.baseline_pairs == 0      # the chain is kept...
    np.testing.assert_array_equal(ro.offset_m, np.concatenate([[0.0], np.cumsum(biased[1:])]))
    lag = int(depth_plots.DRIFT_CHECK_BASELINE_M // ro.travel_m)
    assert ro.check_lag == lag >= 2                              # ...and checked
    assert ro.check_residual.size >= 0.9 * (truth.size - lag)
    assert np.median(ro.check_residual) == pytest.approx(-0.04 / 1.04, abs=0.005)
    exact = P.run_offsets(frames, np.concatenate([[np.nan], np.diff(truth) + noise]), cfg=cfg)
    assert abs(np.median(exact.check_residual)) < 0.005
    fit = P.run_offsets(frames, biased, cfg=dataclasses.replace(cfg, reg_baseline_m=0.15))
    assert fit.check_lag == fit.baseline_lag and abs(np.median(fit.check_residual)) < 0.005
    fast = P.run_offsets(frames[::6], np.concatenate([[np.nan], np.diff(truth[::6])]), cfg=cfg)
    assert fast.check_lag == 0 and fast.check_residual is None
    cols = P.run_offsets(frames, biased, cfg=dataclasses.replace(cfg, grid="columns"))
    assert cols.check_residual is None


def test_registration_drift_flag():
    """The flag's rule: |median residual| over qa.depth_drift_frac, at least
    DRIFT_MIN_PAIRS pairs, 0 turns it off."""
    from cropheight_jax.config import QAConfig
    qa = QAConfig()
    base = dict(frames=30, frames_with_contour=30, row_offset_m=np.zeros(30),
                band_coverage=np.ones(30), heights_m=np.full(20, 1.0), mean_frames_m=1.0,
                mean_registered_m=1.0, gap_samples=100, low_samples=0, mast_height_m=3.0)
    n = depth_plots.DRIFT_MIN_PAIRS
    rng = np.random.default_rng(0)

    def flags(r, q=qa):
        return depth_plots.plot_qa(depth_plots.PlotEvidence(**base, drift_residual=r), qa=q)

    wide = rng.normal(0, 0.05, 4 * n)            # noisy pairs, no bias: median near 0
    wide -= np.median(wide)
    assert "registration_drift" not in flags(wide)
    assert "registration_drift" in flags(wide - 1.2 * qa.depth_drift_frac)
    assert "registration_drift" in flags(wide + 1.2 * qa.depth_drift_frac)
    assert "registration_drift" not in flags(wide + 0.8 * qa.depth_drift_frac)
    assert "registration_drift" not in flags(np.full(n - 1, 0.1))      # too few pairs
    assert "registration_drift" in flags(np.full(n, 0.1))
    assert "registration_drift" not in flags(None)                     # not checked
    assert "registration_drift" not in flags(np.full(n, 0.1),
                                             dataclasses.replace(qa, depth_drift_frac=0.0))
