"""The session's measured row (pipelines.depth_row) and a depth plot's QA flags.

| what | reference | tolerance |
| --- | --- | --- |
| session row from pooled histograms | the row the histograms were drawn around | one bin (0.05 m) |
| a weak front row on a close tall row's flank | the front row (row_min_prominence), the old rule the row behind | one bin |
| soil over the clearance (rise_hists) | the row behind the plateau; a short row before a tall one kept; the old rule the plateau | one bin |
| row with a prior | the mode nearest the prior within half a spacing; the prior without one | exact source, one bin |
| row spacing | distance to the next row's mode, only when closer than the config's | one bin |
| followed row | a drift drawn into the histograms, clipped to row_track_m | 2 bins |
| plot_qa | each flag's threshold in QAConfig, just over and just under | exact |
"""
import dataclasses
import math

import numpy as np
import pytest

from cropheight_jax.config import QAConfig
from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.engine import qa as Q
from cropheight_jax.pipelines import depth_plots as D
from cropheight_jax.pipelines import depth_row as R

CFG = DepthConfig()
NB = int(round(CFG.max_range_m / CFG.mode_bin_m))


def _hists(rng, rows, weights, n=40, drift=None, sigma=None):
    """n histograms of Z: rows (m) with pixel weights and spreads (``sigma``, m; default
    0.04 each), plus noise and a drift per frame."""
    out = np.zeros((n, NB), np.float32)
    sigma = (0.04,) * len(rows) if sigma is None else sigma
    for f in range(n):
        d = 0.0 if drift is None else drift[f]
        z = np.concatenate([rng.normal(r + d, s, int(w))
                            for r, w, s in zip(rows, weights, sigma)]
                           + [rng.uniform(0, CFG.max_range_m, 50)])
        out[f] = np.bincount(np.clip((z / CFG.mode_bin_m).astype(int), 0, NB - 1), minlength=NB)
    return out


def test_sparse_front_row_before_a_dense_one(rng):
    h = _hists(rng, (0.8, 1.5), (300, 3000))
    row = R.estimate_session_row(h, np.arange(40) * 5, cfg=CFG)
    assert row.source == "histogram"
    assert abs(row.z_m - 0.8) < 0.05
    assert abs(row.spacing_m - 0.7) < 0.05          # closer than the config's 0.75
    np.testing.assert_allclose(row.at([0, 7, 195]), row.z_m, atol=0.1)


def test_weak_front_row_on_the_flank_of_a_close_tall_one(rng):
    """A short row 0.45 m before a tall one (an eighth of its pixels; the tall row's leaves
    spread +-0.15 m): in the pooled histogram a mode whose prominence is about a quarter
    of its height; the session's row is still the front one (``row_min_prominence``),
    the spacing that of the next row's mode, and the single-frame rule (0.5) would have
    taken the row behind."""
    h = _hists(rng, (1.6, 2.05, 2.55), (400, 3000, 2000), sigma=(0.05, 0.15, 0.08))
    row = R.estimate_session_row(h, np.arange(40), cfg=CFG)
    assert row.source == "histogram" and abs(row.z_m - 1.6) < 0.05
    assert abs(row.spacing_m - 0.45) < 0.1
    old = R.estimate_session_row(h, np.arange(40),
                                 cfg=dataclasses.replace(CFG, row_min_prominence=0.5))
    assert abs(old.z_m - 2.05) < 0.1
    # the pooled front mode's prominence lies between the two thresholds
    pooled = (h / h.sum(1, keepdims=True)).mean(0)
    for p, n in ((CFG.row_min_prominence, 3), (CFG.mode_min_prominence, 2)):
        assert R._modes(pooled, cfg=CFG, min_prominence=p).size == n


def test_soil_lifted_over_the_clearance_is_no_row(rng):
    """A mound before the row lifts the soil just over the clearance over a metre of Z: a
    broad low plateau whose noise has modes nearer than the row. Of its pixels few rise
    ``row_min_rise_m`` higher (``rise_hists``), of the row's most: the row is taken;
    without the rise histograms (or at ``row_min_rise_m`` = 0) the nearest plateau mode.
    A row of plants too short to rise that high is a compact mode with nothing in front
    of it: kept."""
    n = 40
    soil = _hists(rng, (), (), n=n)                     # the uniform background alone
    plateau = np.zeros((n, NB), np.float32)
    for f in range(n):
        z = rng.uniform(0.7, 1.75, 900)
        plateau[f] = np.bincount((z / CFG.mode_bin_m).astype(int), minlength=NB)
    row = _hists(rng, (2.1,), (3000,), n=n, sigma=(0.1,)) - soil
    h = soil + plateau + row
    rise = 0.1 * plateau + 0.9 * row                    # the soil's pixels stay low
    got = R.estimate_session_row(h, np.arange(n), cfg=CFG, rise_hists=rise)
    assert got.source == "histogram" and abs(got.z_m - 2.1) < 0.05
    for old in (R.estimate_session_row(h, np.arange(n), cfg=CFG),
                R.estimate_session_row(h, np.arange(n), rise_hists=rise,
                                       cfg=dataclasses.replace(CFG, row_min_rise_m=0.0))):
        assert old.z_m < 1.8                            # a mode of the plateau
    # with a prior, the soil's mode near it is passed over too
    pr = R.estimate_session_row(h, np.arange(n), cfg=CFG, rise_hists=rise, prior_m=1.8)
    assert pr.source == "prior+histogram" and abs(pr.z_m - 2.1) < 0.05
    # every mode soil (the plateau alone): the nearest is kept, no row is lost to the test
    only = soil + plateau
    assert R.estimate_session_row(only, np.arange(n), cfg=CFG, rise_hists=0.1 * plateau).z_m \
        == R.estimate_session_row(only, np.arange(n), cfg=CFG).z_m
    # short plants (few pixels rise) before a tall row: nothing in front, so a row
    short = _hists(rng, (0.9,), (600,), n=n, sigma=(0.05,)) - soil
    tall = _hists(rng, (1.6,), (3000,), n=n, sigma=(0.1,)) - soil
    got = R.estimate_session_row(soil + short + tall, np.arange(n), cfg=CFG,
                                 rise_hists=0.1 * short + tall)
    assert abs(got.z_m - 0.9) < 0.05
    with pytest.raises(ValueError, match="rise_hists"):
        R.estimate_session_row(h, np.arange(n), cfg=CFG, rise_hists=rise[:3])
    with pytest.raises(ValueError, match="rise_hists"):      # checked whether or not used
        R.estimate_session_row(h, np.arange(n), rise_hists=rise[:3],
                               cfg=dataclasses.replace(CFG, row_min_rise_m=0.0))


def test_prior_picks_its_mode_or_stands_alone(rng):
    h = _hists(rng, (0.8, 1.5), (2000, 2000))
    row = R.estimate_session_row(h, np.arange(40), cfg=CFG, prior_m=1.45)
    assert row.source == "prior+histogram" and abs(row.z_m - 1.5) < 0.05
    row = R.estimate_session_row(h, np.arange(40), cfg=CFG, prior_m=3.0)
    assert row.source == "prior" and row.z_m == 3.0


def test_spacing_not_widened(rng):
    h = _hists(rng, (0.8, 1.8), (1000, 1000))
    assert R.estimate_session_row(h, np.arange(40), cfg=CFG).spacing_m == CFG.row_spacing_m


def test_followed_row_drifts_slowly_and_is_bounded(rng):
    drift = np.linspace(0.0, 0.3, 40)             # 0.3 m over the session: beyond row_track_m
    h = _hists(rng, (1.0,), (2000,), drift=drift)
    row = R.estimate_session_row(h, np.arange(40), cfg=CFG)
    t = row.track_m
    assert np.all(np.abs(t - row.z_m) <= CFG.row_track_m + 1e-9)
    assert t[-1] - t[0] > 0.1                     # it follows the drift
    assert np.all(np.abs(np.diff(t)) < 0.1)


def test_no_pixels():
    h = np.zeros((5, NB), np.float32)
    row = R.estimate_session_row(h, np.arange(5), cfg=CFG)
    assert math.isnan(row.z_m) and row.source == "none"
    assert np.isnan(row.at([0, 3])).all()
    assert R.estimate_session_row(h, np.arange(5), cfg=CFG, prior_m=1.1).z_m == 1.1


def test_arrays_round_trip(rng):
    row = R.estimate_session_row(_hists(rng, (0.9,), (500,)), np.arange(40) * 3, cfg=CFG)
    back = R.SessionRow.from_arrays(row.to_arrays())
    assert back.source == row.source and back.z_m == row.z_m
    np.testing.assert_array_equal(back.at(np.arange(120)), row.at(np.arange(120)))


# ---------------------------------------------------------------------------- plot_qa
def _ev(**kw):
    base = dict(frames=30, frames_with_contour=30, row_offset_m=np.zeros(30),
                band_coverage=np.ones(30), heights_m=np.full(20, 1.0), mean_frames_m=1.0,
                mean_registered_m=1.0, gap_samples=100, low_samples=0, mast_height_m=3.0,
                view_top_m=math.inf)
    base.update(kw)
    return D.PlotEvidence(**base)


QA = QAConfig()


@pytest.mark.parametrize("flag,bad,good", [
    ("row_moved", dict(row_offset_m=np.full(30, QA.depth_row_moved_m + 0.01)),
     dict(row_offset_m=np.full(30, QA.depth_row_moved_m - 0.01))),
    ("row_moved", dict(row_offset_m=np.r_[np.zeros(22), np.full(8, 0.5)]),   # 27 % of frames
     dict(row_offset_m=np.r_[np.zeros(25), np.full(5, 0.5)])),               # 17 %
    ("few_frames", dict(frames_with_contour=QA.min_frames - 1),
     dict(frames_with_contour=QA.min_frames, frames=QA.min_frames)),
    ("low_coverage", dict(band_coverage=np.full(30, QA.depth_min_coverage - 0.01)),
     dict(band_coverage=np.full(30, QA.depth_min_coverage + 0.01))),
    ("near_camera", dict(heights_m=np.full(20, 3.01 - QA.depth_camera_margin_m)),
     dict(heights_m=np.full(20, 2.99 - QA.depth_camera_margin_m))),
    ("near_camera", dict(view_top_m=1.0 + QA.depth_camera_margin_m - 0.01),
     dict(view_top_m=1.0 + QA.depth_camera_margin_m + 0.01)),
    ("methods_disagree", dict(mean_frames_m=1.0 + QA.depth_disagree_frac + 0.01),
     dict(mean_frames_m=1.0 + QA.depth_disagree_frac - 0.01)),
    ("methods_disagree", dict(mean_frames_m=math.nan), dict()),        # one method found none
    ("methods_disagree", dict(mean_registered_m=math.nan),
     dict(mean_registered_m=math.nan, mean_frames_m=math.nan)),
    ("row_base_hidden", dict(view_bottom_m=QA.depth_view_bottom_m + 0.01),
     dict(view_bottom_m=QA.depth_view_bottom_m - 0.01)),
    ("few_plants", dict(heights_m=np.ones(QA.depth_min_plants - 1)),
     dict(heights_m=np.ones(QA.depth_min_plants))),
    # noisy_depth: the height noise against the mean of the two methods' means (1.0 and 1.2)
    ("noisy_depth", dict(height_noise_m=1.1 * QA.depth_max_noise_frac + 0.001,
                         mean_frames_m=1.2),
     dict(height_noise_m=1.1 * QA.depth_max_noise_frac - 0.001, mean_frames_m=1.2)),
    ("noisy_depth", dict(height_noise_m=QA.depth_max_noise_frac + 0.001,
                         mean_registered_m=math.nan),                 # the one mean found
     dict(height_noise_m=math.nan)),
    ("large_gaps", dict(gap_cover=QA.depth_max_gap_cover + 0.01),
     dict(gap_cover=QA.depth_max_gap_cover - 0.01)),
    ("low_plants", dict(heights_m=np.r_[np.ones(19), QA.depth_low_plant_frac - 0.01]),
     dict(heights_m=np.r_[np.ones(19), QA.depth_low_plant_frac + 0.01])),
    ("low_plants", dict(heights_m=np.array([1.0, 1.0, 0.3])),
     dict(heights_m=np.array([1.0, 0.3]))),                   # too few plants to judge
    ("row_gaps", dict(low_samples=int(100 * QA.depth_max_gap_frac) + 1),
     dict(low_samples=int(100 * QA.depth_max_gap_frac))),
    # ground_offset: the fixed limit on a quiet sensor, k x the noise at 1 m on a noisy one
    ("ground_offset", dict(ground_offset_m=QA.depth_ground_offset_m + 0.002, noise_1m_m=0.002),
     dict(ground_offset_m=QA.depth_ground_offset_m - 0.002, noise_1m_m=0.002)),
    ("ground_offset", dict(ground_offset_m=-(QA.depth_ground_offset_m + 0.002)),   # noise NaN
     dict(ground_offset_m=-(QA.depth_ground_offset_m - 0.002))),
    ("ground_offset", dict(ground_offset_m=QA.depth_ground_offset_noise * 0.01 + 0.002,
                           noise_1m_m=0.01),
     dict(ground_offset_m=QA.depth_ground_offset_noise * 0.01 - 0.002, noise_1m_m=0.01)),
])
def test_plot_qa_thresholds(flag, bad, good):
    assert flag in D.plot_qa(_ev(**bad), qa=QA)
    assert flag not in D.plot_qa(_ev(**good), qa=QA)


def test_ground_offset_limit():
    """max(depth_ground_offset_m, depth_ground_offset_noise x noise at 1 m); NaN noise or
    a zero factor: the fixed limit; a negative factor is refused."""
    qa = QAConfig(depth_ground_offset_m=0.02, depth_ground_offset_noise=3.0)
    assert qa.depth_ground_offset_limit_m(0.002) == 0.02
    assert qa.depth_ground_offset_limit_m(0.01) == pytest.approx(0.03)
    assert qa.depth_ground_offset_limit_m(math.nan) == 0.02
    assert qa.depth_ground_offset_limit_m(math.inf) == 0.02          # never an endless limit
    assert QAConfig(depth_ground_offset_noise=0.0).depth_ground_offset_limit_m(0.01) == 0.02
    with pytest.raises(ValueError, match="depth_ground_offset_noise"):
        QAConfig(depth_ground_offset_noise=-1.0)
    # off (0): no flag however far the ground, whatever the noise
    off = QAConfig(depth_ground_offset_m=0.0)
    assert "ground_offset" not in D.plot_qa(_ev(ground_offset_m=0.5, noise_1m_m=0.01), qa=off)


def test_plot_qa_clean_plot_and_registry():
    assert D.plot_qa(_ev(), qa=QA) == ()
    every = D.plot_qa(_ev(row_offset_m=np.ones(30), frames_with_contour=1,
                          band_coverage=np.zeros(30), heights_m=np.full(2, 2.95),
                          mean_frames_m=2.0, low_samples=50), qa=QA)
    assert set(every) <= set(Q.FLAGS) and len(every) >= 6


def test_view_top_height():
    cal = {"fy": 400.0, "cy": 239.5, "camera_pitch_deg": 60.0, "mast_height_m": 2.5}
    up = math.atan2(240.0, 400.0)
    want = 2.5 - 1.2 * math.tan(math.radians(60.0) - up)
    assert D.view_top_height(cal, 1.2) == pytest.approx(want)
    assert D.view_top_height(dict(cal, camera_pitch_deg=20.0), 1.2) == math.inf
    assert D.view_top_height(cal, float("nan")) == math.inf


def test_view_bottom_height_is_where_the_bottom_pixel_row_looks():
    """The point (height returned, distance z) projects onto the frame's bottom edge
    (row H - 0.5) through the pinhole of the rotated camera (synth's projection)."""
    from cropheight_jax.synth.depth import _Camera
    rng = np.random.default_rng(4)
    for _ in range(30):
        H = int(rng.choice([120, 480, 720]))
        cal = {"fy": rng.uniform(350, 700) * H / 480, "cy": rng.uniform(0.4, 0.6) * H,
               "camera_pitch_deg": rng.uniform(20, 50), "mast_height_m": rng.uniform(1.5, 4)}
        z = rng.uniform(0.4, 2.0)
        hb = D.view_bottom_height(cal, z, rows=H)
        cam = _Camera(h=cal["mast_height_m"], pitch_rad=math.radians(cal["camera_pitch_deg"]),
                      fx=cal["fy"], fy=cal["fy"], cx=0.0, cy=cal["cy"], H=H, W=1)
        y, zc = cam.yz(hb, z)
        assert cal["cy"] - cal["fy"] * y / zc == pytest.approx(H - 0.5, abs=1e-6)
    cal = {"fy": 400.0, "cy": 239.5, "camera_pitch_deg": 60.0, "mast_height_m": 2.5}
    assert D.view_bottom_height(cal, float("nan"), rows=480) == -math.inf
    assert D.view_bottom_height(dict(cal, camera_pitch_deg=-40.0), 1.0, rows=480) == -math.inf
    assert D.view_bottom_height(dict(cal, camera_pitch_deg=80.0), 1.0, rows=480) == -math.inf


def _edge_reference(cal, z, *, v, u):
    """Heights (m) at horizontal distance z of the rays of pixels (v, u) (float64 NumPy,
    through the kernel's robot frame: roll, then pitch)."""
    u = np.asarray(u, np.float64)
    xn = (u - cal["cx"]) / cal["fx"]
    yn = -(v - cal["cy"]) / cal["fy"]
    r, t = math.radians(cal.get("camera_roll_deg", 0.0)), math.radians(cal["camera_pitch_deg"])
    yl = xn * math.sin(r) + yn * math.cos(r)
    # robot frame of the ray (xl, yl, 1) * s: Y = h + s (yl cos t - sin t), Z = s (cos t + yl sin t)
    s = z / (math.cos(t) + yl * math.sin(t))
    return cal["mast_height_m"] + s * (yl * math.cos(t) - math.sin(t))


@pytest.mark.parametrize("roll", [0.0, 3.0, -4.0, 12.0])
def test_view_edges_of_a_rolled_camera(roll):
    """The edges' heights at the row are those of the rays at the principal point's column
    (NumPy float64 through the kernel's frame); along a rolled camera's edge the height
    runs from below to above it, the middle splitting the frame."""
    rng = np.random.default_rng(int(abs(roll) * 10) + (roll < 0))
    for _ in range(10):
        H, W = 480, 640
        # pitches and focal lengths where both edges' rays come down onto the row
        cal = {"fx": rng.uniform(450, 600), "fy": rng.uniform(450, 600),
               "cx": rng.uniform(0.45, 0.55) * W, "cy": rng.uniform(0.45, 0.55) * H,
               "camera_pitch_deg": rng.uniform(40, 50), "mast_height_m": rng.uniform(1.8, 3.8),
               "camera_roll_deg": roll}
        z = rng.uniform(0.5, 1.6)
        top = D.view_top_height(cal, z)
        bottom = D.view_bottom_height(cal, z, rows=H)
        assert top == pytest.approx(float(_edge_reference(cal, z, v=-0.5, u=cal["cx"])),
                                    abs=1e-9)
        assert bottom == pytest.approx(
            float(_edge_reference(cal, z, v=H - 0.5, u=cal["cx"])), abs=1e-9)
        along = _edge_reference(cal, z, v=-0.5, u=np.arange(W))
        if roll:
            assert along.min() < top < along.max()
        else:
            np.testing.assert_allclose(along, top, atol=1e-9)


# ------------------------------------------------------------------------ session noise
def _noisy_planes(rng, sigma_1m, n=20, shape=(120, 160)):
    """n frames of a tilted plane (1/z linear in the pixel) with noise sigma_1m * z**2."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    inv = (0.3 * (h / 2 - v) / 300 + 1.0) / 2.5
    z = 1 / inv
    out = z[None] + sigma_1m * z[None] ** 2 * rng.standard_normal((n, h, w))
    d = np.clip(np.round(out / 0.0001), 1, 65535).astype(np.uint16)
    d[rng.random(d.shape) < 0.1] = 0
    return d


@pytest.mark.parametrize("sigma_1m", [0.002, 0.01])
def test_session_noise_is_the_frames_noise(sigma_1m, rng):
    frames = _noisy_planes(rng, sigma_1m)
    calls = []

    def read(idx):
        calls.append(np.asarray(idx))
        return frames[idx]

    got = R.session_noise(read, len(frames), 0.0001, cfg=CFG)
    assert got == pytest.approx(sigma_1m, rel=0.08)
    assert calls[0].size == min(R.NOISE_SAMPLE_FRAMES, len(frames))
    np.testing.assert_array_equal(calls[0], R.noise_sample_frames(len(frames)))
    assert math.isnan(R.session_noise(read, len(frames), 0.0001,
                                      cfg=DepthConfig(depth_noise="config")))
    assert math.isnan(R.session_noise(read, 0, 0.0001, cfg=CFG))
    assert R.noise_sample_frames(100, frames=np.arange(10, 20)).tolist() == list(range(10, 20))


def test_depth_noise_config_is_checked():
    with pytest.raises(ValueError, match="depth_noise"):
        DepthConfig(depth_noise="estimated")
    with pytest.raises(ValueError, match="depth_noise_lag_px"):
        DepthConfig(depth_noise_lag_px=0)


def test_the_step_smooths_with_the_session_noise(rng):
    """robot_planes (the step's smoothing) takes the session's noise where one is given;
    NaN is the config's stereo model, and the model's own value gives the same planes."""
    import jax.numpy as jnp

    from cropheight_jax.pipelines import depth as P
    d = _noisy_planes(rng, 0.006, n=1)[0]
    calib = P.DepthCalib.from_attrs(dict(fx=300.0, fy=300.0, cx=80.0, cy=60.0,
                                         depth_scale_m=0.0001, camera_pitch_deg=45.0,
                                         mast_height_m=2.5))
    model = CFG.disparity_noise_px / (300.0 * CFG.stereo_baseline_m)
    assert float(P.noise_at_1m(calib, cfg=CFG)) == pytest.approx(model, rel=1e-6)
    assert float(P.noise_at_1m(calib, cfg=CFG, noise_1m=0.01)) == pytest.approx(0.01)
    # "auto": the model is a floor; "estimate": the estimate as it is
    assert float(P.noise_at_1m(calib, cfg=CFG, noise_1m=0.001)) == pytest.approx(model, rel=1e-6)
    est_cfg = DepthConfig(depth_noise="estimate")
    assert float(P.noise_at_1m(calib, cfg=est_cfg, noise_1m=0.001)) == pytest.approx(0.001)
    assert float(P.noise_at_1m(calib, cfg=est_cfg)) == pytest.approx(model, rel=1e-6)
    base = P.robot_planes(jnp.asarray(d), calib, cfg=CFG)
    same = P.robot_planes(jnp.asarray(d), calib, cfg=CFG, noise_1m=jnp.float32(model))
    wide = P.robot_planes(jnp.asarray(d), calib, cfg=CFG, noise_1m=jnp.float32(0.05))
    np.testing.assert_array_equal(np.asarray(base[3]), np.asarray(same[3]))
    z0, zw = np.asarray(base[3]), np.asarray(wide[3])
    ok = d > 0
    assert not np.array_equal(z0, zw)
    # a wider tolerance averages more neighbours: the plane's depth is smoother
    assert np.std(np.diff(zw, axis=1)[ok[:, 1:] & ok[:, :-1]]) < \
        np.std(np.diff(z0, axis=1)[ok[:, 1:] & ok[:, :-1]])


@pytest.mark.parametrize("mast,pitch,z_row,h,noise,radius", [
    (3.2, 45.0, 1.2, 0.6, 0.0025, 2), (3.99, 49.5, 1.16, 0.35, 0.0097, 2),
    (2.0, 70.0, 0.5, 1.2, 0.004, 0), (4.4, 36.6, 1.85, 0.3, 0.007, 3)])
def test_row_height_noise_against_the_projection(mast, pitch, z_row, h, noise, radius):
    """The height of the point (X = 0, Y = h, Z = z_row) re-projected through the step's
    own kernels from a depth one noise sigma (noise z^2) deeper moves by the function's
    sigma times the smoothing's 2 r + 1 (float64 NumPy projection, then
    geometry.camera_xy / to_robot_frame in float32)."""
    import jax.numpy as jnp

    from cropheight_jax.kernels import geometry as G
    p = math.radians(pitch)
    v = np.array([0.0, h - mast, z_row])                      # camera -> point, robot frame
    axis, up = np.array([0.0, -math.sin(p), math.cos(p)]), np.array([0.0, math.cos(p), math.sin(p)])
    z = float(v @ axis)
    fy = fx = 500.0
    cy = 240.0 + fy * float(v @ up) / z                       # the point on image row 240
    Y = []
    for dz in (0.0, noise * z * z):
        zz = jnp.full((241, 1), z + dz, jnp.float32)
        x, y = G.camera_xy(zz, fx, fy, 0.0, cy)
        Y.append(float(G.to_robot_frame(x, y, zz, pitch, mast)[1][240, 0]))
    assert Y[0] == pytest.approx(h, abs=2e-5)
    sigma = D.row_height_noise({"mast_height_m": mast, "camera_pitch_deg": pitch}, z_row, h,
                               noise, smooth_radius=radius)
    assert sigma * (2 * radius + 1) == pytest.approx(Y[0] - Y[1], rel=2e-3)


def test_row_height_noise_unknowns():
    cal = {"mast_height_m": 3.0, "camera_pitch_deg": 50.0}
    for args in [(math.nan, 0.5, 0.003), (1.0, 0.5, math.nan), (1.0, 3.2, 0.003)]:
        assert math.isnan(D.row_height_noise(cal, *args, smooth_radius=2))
