"""Side-view colour pipeline vs synthetic truth (cropheight_jax.synth.side_rgb).

Three scenes of 42 frames at 540x960 (3 plots x 14 frames, heights +-8 %
around the scene's nominal height): wheat under sky with chaff, rice under a
tree line reaching down to the crop, a cluttered handheld scene (hillside
right above the crop, buildings, red vehicle, soil strip, roll and shake).

Tolerances:

| quantity | bound |
| --- | --- |
| mean abs. per-frame height error, each scene | < 1.0 % |
| same, all scenes together | < 0.5 % |
| batch split 1 / 7 / whole | top_row_px equal to atol 1e-3 px (float32 sums fused differently) |
| padding frames | state bit-identical, outputs NaN |
| K-means baseline | runs, finite on >= 80 % of frames (its error is printed, not bounded) |
"""
from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from cropheight_jax.config import RunConfig
from cropheight_jax.config.side import SideConfig
from cropheight_jax.pipelines import side_rgb as sp
from cropheight_jax.synth.field import SIDE_SCENE_HEIGHT_M
from cropheight_jax.synth.side_rgb import SCENES, height_range_m, render_side_frames

SHAPE = (540, 960)
N_PLOTS, FRAMES_PER_PLOT = 3, 14
SEED = 5
BATCH = 8


@pytest.fixture(scope="module")
def scenes():
    out = {}
    for scene in SCENES:
        rng = np.random.default_rng(SEED)
        lo, hi = height_range_m(scene, SHAPE)
        ph = np.clip(SIDE_SCENE_HEIGHT_M[scene] * (1 + 0.08 * rng.uniform(-1, 1, N_PLOTS)), lo, hi)
        pi = np.repeat(np.arange(N_PLOTS), FRAMES_PER_PLOT).astype(np.int32)
        out[scene] = render_side_frames(scene, pi, ph, seed=SEED, frame_shape=SHAPE)
    return out


@pytest.fixture(scope="module")
def bands(scenes):
    cfg = SideConfig()
    # as the engine's side runner: the crop body above the session's ground row
    return {s: sp.estimate_hue_band(f.rgb[::3], cfg=cfg, ground_row_px=f.ground_row_px)
            for s, f in scenes.items()}


def run(frames, band, cfg, batch=BATCH, state=None):
    """Processes frames in fixed-shape batches (last one padded), returns (state, top_row_px)."""
    state = sp.init_state(frames.shape[1:], cfg=cfg) if state is None else state
    out = []
    for a in range(0, len(frames), batch):
        fr = frames[a:a + batch]
        n = len(fr)
        valid = np.arange(batch) < n
        if n < batch:
            fr = np.concatenate([fr, np.zeros((batch - n,) + fr.shape[1:], np.uint8)])
        state, top = sp.process_batch(state, fr, valid, band, cfg=cfg)
        out.append(np.asarray(top)[:n])
    return state, np.concatenate(out)


def errors(sf, top):
    """(height error % per frame, row error px per frame)."""
    e = top - sf.top_row_px
    return np.abs(e) / (sf.ground_row_px - sf.top_row_px) * 100.0, e


def test_config_validation_and_toml_roundtrip(tmp_path):
    cfg = SideConfig(hue_band=(20, 30, 120, 255, 40, 255, 0.48), interframe_window=3)
    rc = dataclasses.replace(RunConfig(), side_rgb=cfg)
    p = tmp_path / "p.toml"
    p.write_text(rc.to_toml())
    assert RunConfig.from_toml(p).side_rgb == cfg
    hash(cfg)
    for bad in (dict(morphology_size=4), dict(mean_filter_size=8), dict(interframe_window=0),
                dict(hue_band=(20, 30, 1)), dict(segmentation="otsu"), dict(roi_half_height=0.0)):
        with pytest.raises(ValueError):
            SideConfig(**bad)


def test_explicit_band_height_formula_and_small_frames():
    cfg = SideConfig(hue_band=(20, 30, 120, 255, 40, 255, 0.45))
    band = sp.estimate_hue_band(np.zeros((1, 64, 64, 3), np.uint8), cfg=cfg)
    assert band.as_tuple() == (20, 30, 120, 255, 40, 255, pytest.approx(0.45))
    h = sp.height_m_from_top_row(np.array([200.0, np.nan]), mm_per_px=2.0, ground_row_px=600.0)
    np.testing.assert_allclose(h, [0.8, np.nan])
    hmin, wmin = sp.min_frame_shape(SideConfig())
    with pytest.raises(ValueError, match="smaller"):
        sp.init_state((hmin - 1, wmin, 3), cfg=SideConfig())
    sp.init_state((hmin, wmin, 3), cfg=SideConfig())


def test_gray_chain_runs(scenes, bands):
    """The paper's literal chain (mean filter on the segmented gray image) gives lines."""
    sf = scenes["wheat"]
    cfg = SideConfig(binarize_on="gray", interframe_window=2)
    _, top = run(sf.rgb[:4], bands["wheat"], cfg, batch=4)
    truth = sf.top_row_px[:4]
    herr = np.abs(top - truth) / (sf.ground_row_px - truth) * 100.0
    assert np.isfinite(top).all() and herr.max() < 2.0


def test_accuracy_three_scenes(scenes, bands):
    cfg = SideConfig()
    all_err, lines = [], []
    for scene, sf in scenes.items():
        _, top = run(sf.rgb, bands[scene], cfg)
        assert np.isfinite(top).all(), scene
        herr, rerr = errors(sf, top)
        all_err.append(herr)
        lines.append(f"{scene:10s} height MAE {herr.mean():.3f} % (max {herr.max():.2f} %)  "
                     f"row MAE {np.abs(rerr).mean():.2f} px  RMSE {np.sqrt((rerr ** 2).mean()):.2f} px"
                     f"  band {bands[scene].as_tuple()}")
        assert herr.mean() < 1.0, lines[-1]
    total = np.concatenate(all_err).mean()
    print("\nside_rgb (hue) accuracy:\n" + "\n".join(lines) + f"\nall scenes height MAE {total:.3f} %")
    assert total < 0.5


def test_kmeans_baseline_runs(scenes, bands):
    cfg = SideConfig(segmentation="kmeans")
    lines = []
    for scene, sf in scenes.items():
        _, top = run(sf.rgb, bands[scene], cfg)
        ok = np.isfinite(top)
        assert ok.mean() >= 0.8, scene
        herr, rerr = errors(sf, top)
        lines.append(f"{scene:10s} kmeans height MAE {np.nanmean(herr):.2f} %  row MAE "
                     f"{np.nanmean(np.abs(rerr)):.2f} px  RMSE {np.sqrt(np.nanmean(rerr ** 2)):.2f} px  "
                     f"finite {ok.mean():.0%}")
    print("\nside_rgb (K-means baseline):\n" + "\n".join(lines))


def test_batch_split_invariance(scenes, bands):
    sf = scenes["cluttered"]
    frames = sf.rgb[:15]
    cfg = SideConfig(interframe_window=3)  # carried inter-frame sum and ROI line
    results = {b: run(frames, bands["cluttered"], cfg, batch=b) for b in (1, 7, 15)}
    ref_state, ref = results[15]
    assert np.isfinite(ref).all()
    for b in (1, 7):
        state, top = results[b]
        np.testing.assert_allclose(top, ref, rtol=0, atol=1e-3, err_msg=f"batch {b}")
        np.testing.assert_array_equal(np.asarray(state.ring), np.asarray(ref_state.ring))
        assert int(state.ring_count) == int(ref_state.ring_count) == 2
        np.testing.assert_allclose(float(state.line), float(ref_state.line), atol=1e-3)


def test_padding_frames_do_not_change_state(scenes, bands, rng):
    sf = scenes["wheat"]
    band = bands["wheat"]
    cfg = SideConfig(interframe_window=3)
    f = sf.rgb[:3]
    junk = rng.integers(0, 256, (2,) + f.shape[1:], dtype=np.uint8)   # anything, e.g. a torn read
    mixed = np.stack([f[0], junk[0], f[1], f[2], junk[1]])
    valid = np.array([True, False, True, True, False])
    clean = np.concatenate([f, junk])                         # same shape, padding at the end
    valid_clean = np.array([True, True, True, False, False])
    s0 = sp.init_state(f.shape[1:], cfg=cfg)
    s_mixed, top_mixed = sp.process_batch(s0, mixed, valid, band, cfg=cfg)
    s_clean, top_clean = sp.process_batch(s0, clean, valid_clean, band, cfg=cfg)
    top_mixed, top_clean = np.asarray(top_mixed), np.asarray(top_clean)
    assert np.isnan(top_mixed[~valid]).all() and np.isnan(top_clean[~valid_clean]).all()
    assert np.isfinite(top_clean[valid_clean]).all()
    np.testing.assert_allclose(top_mixed[valid], top_clean[valid_clean], rtol=0, atol=1e-3)
    for a, b in zip(jax.tree_util.tree_leaves(s_mixed), jax.tree_util.tree_leaves(s_clean)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # an all-padding batch leaves the state as it was
    s_pad, top_pad = sp.process_batch(s_clean, mixed, np.zeros(5, bool), band, cfg=cfg)
    assert np.isnan(np.asarray(top_pad)).all()
    for a, b in zip(jax.tree_util.tree_leaves(s_pad), jax.tree_util.tree_leaves(s_clean)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_naive_single_frame_threshold_is_worse(scenes, bands):
    """The paper's enhancement stages are needed: a single-frame hue threshold with the
    first horizontal edge per column (no inter-frame sum, no mean filter, no
    morphology, no ROI tracking) is measurably worse -- on the harvester scenes,
    flying chaff just above the crop passes the band."""
    full = SideConfig()
    naive = SideConfig(boundary_rule="first_edge", interframe_window=1, mean_filter_size=1,
                       morphology_size=1, roi_tracking=False)
    paper = SideConfig(boundary_rule="first_edge")
    res = {}
    for name, cfg in (("full", full), ("paper rule", paper), ("naive", naive)):
        errs = [errors(sf, run(sf.rgb, bands[s], cfg)[1])[0] for s, sf in scenes.items()]
        res[name] = [float(np.nanmean(e)) for e in errs] + [float(np.nanmean(np.concatenate(errs)))]
    print("\nheight MAE % (wheat, rice, cluttered, all):", {k: np.round(v, 3) for k, v in res.items()})
    assert res["full"][-1] < 0.5 and res["paper rule"][-1] < 0.5
    assert max(res["naive"][:3]) > 1.0          # the worst scene fails the 1 % bound
    assert res["naive"][-1] > 3 * res["full"][-1]


def _paste_clutter(sf, frames_idx, cols, rise):
    """A crop-coloured object (a straw trailer behind the row) joined to the crop top over
    ``cols`` and rising ``rise`` rows above it: copied crop texture; not crop in the truth."""
    rgb = sf.rgb.copy()
    u0, u1 = cols
    for i in frames_idx:
        ct = sf.column_top_px[i].astype(int)
        r1 = ct[u0:u1].max() + 4
        r0 = ct[u0:u1].min() - rise
        d = r1 - r0 + 10
        rgb[i, r0:r1, u0:u1] = sf.rgb[i, r0 + d:r1 + d, u0:u1]
    return rgb


def test_roi_tracking_bounds_clutter_joined_to_the_crop(scenes, bands):
    sf = scenes["wheat"]
    idx = np.arange(12, 30)
    rgb = _paste_clutter(sf, idx, (300, 600), int(0.25 * SHAPE[0]))
    err = {}
    for roi in (True, False):
        _, top = run(rgb, bands["wheat"], SideConfig(roi_tracking=roi))
        err[roi] = errors(sf, top)[0][idx].mean()
    print(f"\nclutter joined to the crop: height MAE {err[True]:.2f} % with ROI2, "
          f"{err[False]:.2f} % without")
    assert err[True] < 1.0
    assert err[False] > 5.0


def test_interframe_sum_bridges_a_dropout_frame(scenes, bands):
    sf = scenes["rice"]
    k = 7  # middle of the first plot
    rgb = sf.rgb.copy()
    rgb[k] = (rgb[k] * 0.15).astype(np.uint8)   # exposure glitch: the crop falls below the band
    _, single = run(rgb, bands["rice"], SideConfig(interframe_window=1))
    _, summed = run(rgb, bands["rice"], SideConfig(interframe_window=3))
    assert np.isnan(single[k])
    herr, _ = errors(sf, summed)
    assert np.isfinite(summed[k]) and herr[k] < 1.0, herr[k]


def test_morphology_closes_shadow_gaps(scenes, bands):
    """With a small filter template, dark shadow gaps between plants at the crop top
    (crop in the truth) survive the mean filter; dilation then erosion closes them."""
    sf = scenes["wheat"]
    rgb = sf.rgb.copy()
    for i in range(len(rgb)):
        ct = sf.column_top_px[i]
        for u in range(10, SHAPE[1] - 30, 32):
            for uu in range(u, u + 6):
                rgb[i, ct[uu]:ct[uu] + 80, uu] = (rgb[i, ct[uu]:ct[uu] + 80, uu] * 0.15).astype(np.uint8)
    err = {}
    for s in (5, 1):
        _, top = run(rgb, bands["wheat"], SideConfig(mean_filter_size=3, morphology_size=s))
        err[s] = np.abs(errors(sf, top)[1]).mean()
    print(f"\nshadow gaps: row MAE {err[5]:.2f} px with 5x5 closing, {err[1]:.2f} px without")
    assert err[5] < 0.5
    assert err[1] > 2 * err[5]
