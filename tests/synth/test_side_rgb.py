"""Synthetic side-view colour sessions: format, truth vs the rendered scene, why
the hard scenes need more than a hue threshold, determinism.

Colour checks convert frames with :func:`cv2.cvtColor` (8-bit HSV, H in 0..179)
and derive the crop's colour band from the rendered crop pixels themselves,
so they test the renderer's pixels against its truth independently of its
internals.

Tolerances:

| check | tolerance | why |
| --- | --- | --- |
| clean colour boundary vs truth row | 2 px (mean over columns) | bilinear roll/shake warp, 1-2 px ears that a run-of-3 rule skips |
| truth vs plot height geometry | RAGGED window mean + 3.5 sigma shake + roll term | by construction |
| hue-only line on "cluttered" | error > 3 % on every frame | the brief's "naive method must fail" |
| HSV band + median + run rule on noisy frames | error < 3 % on every frame | the scenes stay solvable |
| HSV-band fraction 3-12 px above / below the per-column truth | < 5 % / > 70 % | noise, JPEG, ear tips |
"""
from __future__ import annotations

import cv2
import h5py
import numpy as np
import pytest

from cropheight_jax.io.season import SeasonFile
from cropheight_jax.io.season_writer import write_root
from cropheight_jax.synth import side_rgb as S

SHAPE = (270, 480)
PLOT_HEIGHTS = {"wheat": np.array([0.55, 0.62, 0.70, 0.78, 0.66]),
                "rice": np.array([0.88, 0.95, 1.02, 1.10, 0.98]),
                "cluttered": np.array([0.55, 0.62, 0.70, 0.78, 0.66])}
PLOT_INDEX = np.repeat(np.arange(-1, 5), 5).astype(np.int32)   # 30 frames, headland first


@pytest.fixture(scope="module")
def renders():
    """Clean (with mask) and noisy renders of every scene, made once."""
    out = {}
    for scene in S.SCENES:
        clean = S.render_side_frames(scene, PLOT_INDEX, PLOT_HEIGHTS[scene], seed=5,
                                     frame_shape=SHAPE, clean=True, return_mask=True)
        noisy = S.render_side_frames(scene, PLOT_INDEX, PLOT_HEIGHTS[scene], seed=5,
                                     frame_shape=SHAPE)
        out[scene] = (clean, noisy)
    return out


def hsv(frames: np.ndarray) -> np.ndarray:
    return np.stack([cv2.cvtColor(x, cv2.COLOR_RGB2HSV) for x in frames])


def crop_band(clean: S.SideFrames, depth_px: int = 40):
    """(lo, hi) HSV percentiles 1 / 99 of the clean crop's upper part."""
    h = hsv(clean.rgb)
    rows = np.arange(clean.rgb.shape[1])[None, :, None]
    near = clean.crop_mask & (rows < clean.column_top_px[:, None, :] + depth_px)
    px = h[near].astype(np.float64)
    return np.percentile(px, 1, axis=0), np.percentile(px, 99, axis=0)


def first_run(mask: np.ndarray, k: int) -> np.ndarray:
    """(W,) first row where ``k`` consecutive rows of a (H, W) mask are True (H if none)."""
    c = np.cumsum(np.pad(mask, ((1, 0), (0, 0))).astype(np.int32), axis=0)
    run = (c[k:] - c[:-k]) == k
    return np.where(run.any(0), run.argmax(0), mask.shape[0])


def rel_height_error(top_row, frames: S.SideFrames, i: int) -> float:
    est = (frames.ground_row_px - top_row) * frames.mm_per_px / 1000.0
    return abs(est - float(frames.height_m[i])) / float(frames.height_m[i])


# ------------------------------------------------------------------- format

def test_written_session_reads_back(tmp_path):
    path = tmp_path / "side.h5"
    pi = PLOT_INDEX[:20]
    with h5py.File(path, "w") as f:
        write_root(f, [f"p{i}" for i in range(5)])
        S.write_side_session(f, "2024-07-01_side", scene="rice", plot_index=pi,
                             plot_height_m=PLOT_HEIGHTS["rice"], seed=3, date="2024-07-01",
                             frame_shape=SHAPE)
    ref = S.render_side_frames("rice", pi, PLOT_HEIGHTS["rice"], seed=3, frame_shape=SHAPE)
    with SeasonFile(path) as sf:
        ses = sf.sessions["2024-07-01_side"]
        assert ses.modality == "side_rgb" and ses.date == "2024-07-01"
        assert ses.n_frames == 20 and ses.frame_shape == SHAPE + (3,)
        assert ses.dataset.dtype == np.uint8
        cal = S.scene_calibration("rice", SHAPE)
        assert ses.calibration == pytest.approx(cal)
        np.testing.assert_array_equal(ses.plot_index, pi)
        top, height = ses.truth("top_row_px"), ses.truth("height_m")
        assert top.dtype == np.float32 and height.dtype == np.float32
        assert top.shape == height.shape == (20,)
        np.testing.assert_allclose(
            height, (cal["ground_row_px"] - top) * cal["mm_per_px"] / 1000.0, rtol=1e-5)
        np.testing.assert_array_equal(ses.read(0, 20), ref.rgb)
        np.testing.assert_array_equal(top, ref.top_row_px)
        batches = list(ses.iter_batches(8, prefetch=0))
        assert [b.count for b in batches] == [8, 8, 4]


def test_geometry_places_crop_top_inside_frame():
    for scene in S.SCENES:
        spec = S.SCENE_SPECS[scene]
        cal = S.scene_calibration(scene, (540, 960))
        top = cal["ground_row_px"] - spec.nominal_height_m * 1000 / cal["mm_per_px"]
        assert 0.25 * 540 <= top <= 0.55 * 540, (scene, top)
        lo, hi = S.height_range_m(scene, (540, 960))
        assert lo < spec.nominal_height_m < hi
        # calibration scales with the frame: the same height maps to the same fraction of H
        cal2 = S.scene_calibration(scene, SHAPE)
        top2 = cal2["ground_row_px"] - spec.nominal_height_m * 1000 / cal2["mm_per_px"]
        assert top2 / SHAPE[0] == pytest.approx(top / 540)
    assert S.scene_calibration("rice")["ground_row_px"] > 540   # roots below the frame


# ------------------------------------------------------------------- truth

@pytest.mark.parametrize("scene", S.SCENES)
def test_truth_is_the_rendered_crop_boundary(renders, scene):
    clean, noisy = renders[scene]
    n, H, W = clean.crop_mask.shape
    assert clean.crop_mask.any(axis=1).all()              # crop in every column
    np.testing.assert_array_equal(clean.crop_mask.argmax(axis=1), clean.column_top_px)
    np.testing.assert_allclose(clean.top_row_px, clean.column_top_px.mean(axis=1), atol=1e-3)
    np.testing.assert_allclose(
        clean.height_m, (clean.ground_row_px - clean.top_row_px) * clean.mm_per_px / 1000,
        rtol=1e-5)
    # clean and noisy share the geometry
    np.testing.assert_array_equal(clean.column_top_px, noisy.column_top_px)
    np.testing.assert_array_equal(clean.top_row_px, noisy.top_row_px)
    # the crop mask is a column-wise interval [top, ground) or [top, H)
    rows = np.arange(H)[None, :, None]
    below_top = rows >= clean.column_top_px[:, None, :]
    assert not (clean.crop_mask & ~below_top).any()
    if not S.SCENE_SPECS[scene].soil_below:
        np.testing.assert_array_equal(clean.crop_mask, below_top)
    else:
        assert (~clean.crop_mask[:, -3:, :]).all()          # soil strip at the bottom


@pytest.mark.parametrize("scene", S.SCENES)
def test_truth_follows_plot_heights(renders, scene):
    clean, _ = renders[scene]
    spec = S.SCENE_SPECS[scene]
    s = SHAPE[0] / S.REF_ROWS
    base = S.frame_heights_m(PLOT_INDEX, PLOT_HEIGHTS[scene])
    base_row = clean.ground_row_px - base * 1000 / clean.mm_per_px
    # window mean of the zero-mean ragged profile + shake + (tiny) roll term
    bound = 12 * s + 3.5 * spec.jitter_px * s + 1.0
    assert np.abs(clean.top_row_px - base_row).max() < bound
    # a taller plot renders a higher (smaller) top row: order of plot means agrees
    plot_rows = [clean.top_row_px[PLOT_INDEX == p][2:].mean() for p in range(5)]
    assert np.argsort(plot_rows).tolist() == np.argsort(-PLOT_HEIGHTS[scene]).tolist()


def test_frame_heights_headland_and_transitions():
    pi = np.array([-1] * 6 + [0] * 8 + [1] * 8, np.int32)
    ph = np.array([0.6, 0.9])
    h = S.frame_heights_m(pi, ph)
    np.testing.assert_allclose(h[:4], 0.75)                 # headland: mean of the plots
    np.testing.assert_allclose(h[8:12], 0.6)
    np.testing.assert_allclose(h[16:], 0.9)
    assert np.all(np.diff(h[12:16]) > 0)                    # smooth rise into plot 1
    assert h[13] == pytest.approx(0.6 + 0.3 * 3 / 9) and h[14] == pytest.approx(0.6 + 0.3 * 6 / 9)


@pytest.mark.parametrize("scene", S.SCENES)
def test_clean_colour_boundary_matches_truth(renders, scene):
    clean, _ = renders[scene]
    lo, hi = crop_band(clean)
    h = hsv(clean.rgb)
    for i in range(len(PLOT_INDEX)):
        band = ((h[i, ..., 0] >= lo[0]) & (h[i, ..., 0] <= hi[0])
                & (h[i, ..., 1] >= lo[1]) & (h[i, ..., 2] >= lo[2]))
        top = first_run(band, 3).mean()
        assert abs(top - clean.top_row_px[i]) <= 2.0, (i, top, clean.top_row_px[i])


@pytest.mark.parametrize("scene", S.SCENES)
def test_noisy_band_fraction_jumps_across_truth(renders, scene):
    clean, noisy = renders[scene]
    lo, hi = crop_band(clean)
    h = hsv(noisy.rgb)
    band = ((h[..., 0] >= lo[0] - 2) & (h[..., 0] <= hi[0] + 2)
            & (h[..., 1] >= lo[1] - 10) & (h[..., 2] >= lo[2]))
    hue_only = (h[..., 0] >= lo[0] - 2) & (h[..., 0] <= hi[0] + 2)
    d = np.arange(SHAPE[0])[None, :, None] - noisy.column_top_px[:, None, :]
    above = (d >= -12) & (d <= -3)
    below = (d >= 3) & (d <= 12)
    assert band[above].mean() < 0.05
    assert band[below].mean() > 0.7
    if scene == "cluttered":   # the ploughed hillside above the crop shares the crop hue
        assert hue_only[above].mean() > 0.5


# ------------------------------------------------------------------- hardness

def test_hue_threshold_fails_on_cluttered_scene(renders):
    """A single-frame hue threshold with first-row-per-column finds the hillside."""
    clean, noisy = renders["cluttered"]
    lo, hi = crop_band(clean)
    h = hsv(noisy.rgb)
    for i in range(len(PLOT_INDEX)):
        hue = (h[i, ..., 0] >= lo[0]) & (h[i, ..., 0] <= hi[0])
        naive = np.argmax(hue, axis=0).mean()
        assert rel_height_error(naive, noisy, i) > 0.03, i
        # still > 3 % when isolated pixels are ignored (runs of 5 rows)
        assert rel_height_error(first_run(hue, 5).mean(), noisy, i) > 0.03, i


@pytest.mark.parametrize("scene", S.SCENES)
def test_scenes_are_solvable_with_saturation_and_value_bounds(renders, scene):
    clean, noisy = renders[scene]
    lo, hi = crop_band(clean)
    h = hsv(noisy.rgb)
    for i in range(len(PLOT_INDEX)):
        band = ((h[i, ..., 0] >= lo[0] - 1) & (h[i, ..., 0] <= hi[0] + 1)
                & (h[i, ..., 1] >= lo[1] - 5) & (h[i, ..., 2] >= lo[2] - 5))
        band = cv2.medianBlur(band.astype(np.uint8) * 255, 5) > 0
        assert rel_height_error(first_run(band, 5).mean(), noisy, i) < 0.03, i


def test_scene_content_is_what_the_brief_asks(renders):
    """Hue of what borders the crop from above: sky (rice: green trees, cluttered: soil)."""
    for scene, (lo_h, hi_h) in {"rice": (35, 90), "cluttered": (10, 24)}.items():
        clean, _ = renders[scene]
        h = hsv(clean.rgb)
        d = np.arange(SHAPE[0])[None, :, None] - clean.column_top_px[:, None, :]
        hue = h[..., 0][(d >= -10) & (d <= -4)]
        assert lo_h <= np.median(hue) <= hi_h, (scene, np.median(hue))
    # cluttered: rolled camera (the truth line tilts) and vertical shake
    r = S._SideRenderer("cluttered", np.zeros(120, np.int32), np.array([0.7]), seed=2,
                        frame_shape=SHAPE)
    assert np.degrees(np.abs(r.roll)).max() > 1.5 and np.ptp(r.jitter) > 2.0
    # motion: the texture scrolls between frames
    step = np.diff(r.scroll) % r.P
    assert step.mean() > 0.5 and np.ptp(step) > 0


# ------------------------------------------------------------------- determinism

def test_deterministic_and_chunk_independent():
    args = ("cluttered", PLOT_INDEX[:12], PLOT_HEIGHTS["cluttered"])
    a = S.render_side_frames(*args, seed=9, frame_shape=(96, 160))
    b = S.render_side_frames(*args, seed=9, frame_shape=(96, 160))
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.top_row_px, b.top_row_px)
    part = S.render_side_frames(*args, seed=9, frame_shape=(96, 160), start=5, stop=9)
    np.testing.assert_array_equal(part.rgb, a.rgb[5:9])
    np.testing.assert_array_equal(part.column_top_px, a.column_top_px[5:9])
    c = S.render_side_frames(*args, seed=10, frame_shape=(96, 160))
    assert not np.array_equal(a.rgb, c.rgb)
    assert not np.array_equal(a.top_row_px, c.top_row_px)


def test_bad_arguments_raise():
    ph = PLOT_HEIGHTS["wheat"]
    with pytest.raises(ValueError, match="unknown scene"):
        S.render_side_frames("maize", PLOT_INDEX, ph, seed=0, frame_shape=SHAPE)
    with pytest.raises(ValueError, match="renders heights"):
        S.render_side_frames("wheat", PLOT_INDEX, ph * 3, seed=0, frame_shape=SHAPE)
    with pytest.raises(ValueError, match="plot_index values"):
        S.render_side_frames("wheat", PLOT_INDEX + 3, ph, seed=0, frame_shape=SHAPE)
    with pytest.raises(ValueError, match="finite"):
        S.render_side_frames("wheat", PLOT_INDEX, np.array([np.nan]), seed=0, frame_shape=SHAPE)
    with pytest.raises(ValueError, match="frame_shape"):
        S.render_side_frames("wheat", PLOT_INDEX, ph, seed=0, frame_shape=(32, 32))


def test_random_passes_are_deterministic_and_within_their_ranges():
    from cropheight_jax.synth import side_rgb as ss
    specs = [ss.random_pass(s) for s in range(40)]
    assert ss.random_pass(7) == specs[7]
    assert {p.crop for p in specs} == set(ss.CROPS)
    assert {p.background for p in specs} == set(ss.BACKGROUNDS)
    for p in specs:
        assert ss.PASS_MM_PER_PX[0] <= p.mm_per_px <= ss.PASS_MM_PER_PX[1]
        assert ss.PASS_GROUND_ROW[0] <= p.ground_row_px <= ss.PASS_GROUND_ROW[1]
        lo, hi = p.height_range_m()
        h = np.asarray(p.plot_height_m)
        assert len(h) == 4 and np.all((h >= lo) & (h <= hi))
        step = h[1:] / h[:-1] - 1
        assert np.all((step >= ss.PASS_STEP[0] - 1e-9) & (step <= ss.PASS_STEP[1] + 1e-9))
        assert np.all(np.abs(step) >= 0.08 - 1e-9) or np.any(np.isclose(h, lo) | np.isclose(h, hi))


def test_random_pass_renders_its_geometry():
    from cropheight_jax.synth import side_rgb as ss
    spec = ss.random_pass(3, n_plots=2, frame_shape=(180, 320), background="treeline",
                          tree_mode="pale")
    sf, pi = ss.render_pass(spec, seed=3, frames_per_plot=3)
    assert sf.rgb.shape == (len(pi), 180, 320, 3) and sf.mm_per_px == spec.mm_per_px
    assert np.allclose(sf.height_m, (spec.ground_row_px - sf.top_row_px) * spec.mm_per_px / 1000,
                       atol=1e-5)
    again, _ = ss.render_pass(spec, seed=3, frames_per_plot=3)
    np.testing.assert_array_equal(sf.rgb, again.rgb)
