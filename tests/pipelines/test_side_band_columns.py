"""The band scan's per-frame fast path ``side_band._single_frame_columns`` vs
the general per-frame path (``_segment`` inside ``_frame_step``), on fresh
random frames and bands and on structured crop-like frames (hand-made and
``synth.side_rgb`` scenes).

The fast path reads the H, S, V planes of ``_hsv_working`` and takes the band
mask as the occupancy; the general path segments the RGB frame
(``_segment``: pyramid, HSV, band, gray clamped to >= 1 on the mask) and runs
stages 5-8. Relation tested (exact, int32 rows and bool "found" masks): for a
frame on its own -- the first frame of a session (empty ring, no previous
line, so ROI tracking falls back to the whole-frame rule), ``segmentation =
"hue"``, ``interframe_window = 1``, ``binarize_on = "mask"`` and
``binarize_level = None`` (the band's level) -- the per-column boundary row
``t`` that the general path hands to the line fit (``_line_from_columns``,
read with ``subpixel = False``) and its "found" flag ``ok = 0 < t < h`` give
``where(ok, t, -1)`` equal to the fast path's output (here for pyramid levels
0-2, several mean-filter / morphology sizes and run fractions, both boundary
rules, random bands including hues wrapping around 180). The fast
path itself ignores the line-fit and ROI settings and ``binarize_on`` /
``binarize_level`` (it always thresholds the mask's mean at ``band.level``),
and a batch of frames equals the frames one by one (how ``_chunked`` calls it).
So with ``binarize_on = "gray"`` or a set ``binarize_level`` the scan's
single-frame boundary is not the one the pipeline would find (gray: ~80 % of
the columns of crop-like frames differ, by ~1 working row): the scan's choice,
not asserted here.

Tolerances: none (exact equality of integer / bool outputs).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cropheight_jax.config.side import SideConfig
# Private on purpose: the fast path (_hsv_working, _single_frame_columns, _chunked) vs the
# general path's internals (_frame_step, _line_from_columns) is the relation under test.
from cropheight_jax.pipelines import side_band as sb
from cropheight_jax.pipelines import side_rgb as sp
from cropheight_jax.synth.field import SIDE_SCENE_HEIGHT_M
from cropheight_jax.synth.side_rgb import SCENES, height_range_m, render_side_frames

SHAPE = (100, 132)          # (H, W) of every frame: >= min_frame_shape of every CFG
N = 4                       # frames per call (one compile per config)
CFGS = {
    "default": SideConfig(),
    "level0_first_edge": SideConfig(pyramid_levels=0, boundary_rule="first_edge",
                                    mean_filter_size=9, morphology_size=3),
    "level2_small_windows": SideConfig(pyramid_levels=2, mean_filter_size=5, morphology_size=1,
                                       min_run_frac=0.25),
}


# ---- the two paths ----------------------------------------------------------------------------
def fast_columns(frames, band, cfg, planes=3):
    hsv = sb._hsv_working(frames, cfg=cfg)
    return np.asarray(sb._single_frame_columns(hsv[:, :planes], band, cfg=cfg))


def general_cfg(cfg: SideConfig) -> SideConfig:
    """The general path's settings for 'a frame on its own' (see the module docstring)."""
    return dataclasses.replace(cfg, segmentation="hue", interframe_window=1, binarize_on="mask",
                               binarize_level=None, subpixel=False)


_GENERAL = {}


def general_columns(frames, band, cfg):
    """Per-column (t where found else -1, found) of ``_frame_step`` run on each frame as the
    first frame of a session: the arguments of its ``_line_from_columns`` call, captured."""
    cfg = general_cfg(cfg)
    if cfg not in _GENERAL:
        captured = {}
        real = sp._line_from_columns

        def spy(pos, ok, *, cfg, width):
            captured["pos"], captured["ok"] = pos, ok
            return real(pos, ok, cfg=cfg, width=width)

        def one(frame, band):
            st = sp.init_state(frame.shape, cfg=cfg)
            sp._frame_step((st.ring, st.ring_count, st.line, st.plot),
                           (frame, jnp.bool_(True), jnp.int32(-1)), band=band, cfg=cfg)
            pos, ok = captured["pos"], captured["ok"]
            t = pos.astype(jnp.int32)
            return jnp.where(ok, t, -1), ok, t.astype(jnp.float32) == pos

        _GENERAL[cfg] = (jax.jit(jax.vmap(one, in_axes=(0, None))), spy)
    fn, spy = _GENERAL[cfg]
    with pytest.MonkeyPatch.context() as mp:            # a (re)trace sees the spy
        mp.setattr(sp, "_line_from_columns", spy)
        tops, ok, integral = (np.asarray(x) for x in fn(frames, band))
    assert integral.all()                               # subpixel=False: pos is the row t
    return tops, ok


def assert_paths_agree(frames, band, cfg, min_found=0.0):
    fast = fast_columns(frames, band, cfg)
    gen, ok = general_columns(frames, band, cfg)
    h, w = sp.working_shape(frames.shape[1:], cfg=cfg)
    assert fast.dtype == np.int32 and fast.shape == (len(frames), w)
    np.testing.assert_array_equal(fast, gen)
    np.testing.assert_array_equal(fast >= 0, ok)
    assert np.all((fast == -1) | ((fast > 0) & (fast < h)))
    assert np.mean(fast >= 0) >= min_found, np.mean(fast >= 0)
    return fast


# ---- inputs -----------------------------------------------------------------------------------
def random_band(rng) -> sp.HueBand:
    """Any band: hue interval possibly wrapping around 180, S / V bounds, level."""
    h_lo = int(rng.integers(0, 180))
    h_hi = int((h_lo + rng.integers(5, 90)) % 180)
    return sp.HueBand.make(h_lo, h_hi, rng.integers(0, 150), rng.integers(150, 256),
                           rng.integers(0, 120), rng.integers(150, 256),
                           level=float(rng.uniform(0.2, 0.8)))


def crop_like_frames(rng, n, shape=SHAPE):
    """Crop (yellow, textured) connected to the bottom under a ragged per-column top, sky /
    tree / hill colours above, holes and a wide background gap in the crop, crop-coloured
    clutter and chaff above it, a soil strip at the bottom on some frames. Returns (frames,
    crop hue band)."""
    H, W = shape
    out = np.empty((n, H, W, 3), np.uint8)
    rows = np.arange(H)[:, None]
    for i in range(n):
        base = rng.uniform(0.3, 0.6) * H
        walk = np.cumsum(rng.normal(0, 1.0, W))
        top = base + walk - walk.mean() - (rng.random(W) < 0.08) * rng.uniform(3, 12, W)
        top = np.clip(top, 5, H - 10).round()
        crop = rows >= top[None, :]
        sky = np.array([rng.uniform(80, 140), rng.uniform(130, 180), rng.uniform(190, 240)])
        bg = np.broadcast_to(sky, (H, W, 3)).copy()
        k = int(rng.integers(0, H // 3))                         # a tree / hill band above
        bg[k:k + int(rng.integers(5, 20))] = [rng.uniform(30, 150), rng.uniform(60, 140),
                                               rng.uniform(30, 100)]
        yellow = np.array([200, 162, 74]) * rng.uniform(0.85, 1.1)
        tex = rng.normal(0, 12, (H, W, 1)) + rng.normal(0, 5, (H, W, 3))
        img = np.where(crop[..., None], yellow + tex, bg + rng.normal(0, 4, (H, W, 3)))
        for _ in range(int(rng.integers(0, 6))):                 # holes: background inside
            r, c = int(rng.integers(H // 2, H)), int(rng.integers(0, W))
            img[r:r + int(rng.integers(2, 6)), c:c + int(rng.integers(2, 6))] = bg[0, 0]
        if rng.random() < 0.7:          # a background gap across the crop (the run rule decides)
            g, a = int(rng.integers(4, 30)), int(top.max() + rng.integers(3, 20))
            c0 = int(rng.integers(0, W // 2))
            img[a:a + g, c0:c0 + int(rng.integers(W // 3, W))] = bg[0, 0]
        if rng.random() < 0.7:          # crop-coloured clutter above the crop
            g, a = int(rng.integers(4, 30)), int(top.min() - rng.integers(3, 20))
            c0 = int(rng.integers(0, W // 2))
            img[max(a - g, 0):max(a, 0), c0:c0 + int(rng.integers(W // 3, W))] = yellow
        chaff = (rng.random((H, W)) < 0.004) & ~crop             # crop-coloured specks
        img[chaff] = yellow
        if rng.random() < 0.5:                                   # soil strip at the bottom
            img[H - int(rng.integers(3, 10)):] = [105, 78, 54]
        out[i] = np.clip(img, 0, 255).round().astype(np.uint8)
    # yellow (200, 162, 74): H ~ 21 in OpenCV units, S ~ 160
    return out, sp.HueBand.make(12, 30, 90, 255, 40, 255, level=float(rng.uniform(0.4, 0.6)))


# ---- tests ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CFGS))
def test_fast_path_equals_general_path_on_crop_like_frames(name, rng):
    frames, band = crop_like_frames(rng, N)
    # enough columns with a boundary that the exact comparison is not of empty results;
    # the lowest fractions over 400-550 random draws were 0.64, 0.83 and 0.33
    min_found = {"default": 0.4, "level0_first_edge": 0.6, "level2_small_windows": 0.2}[name]
    assert_paths_agree(frames, band, CFGS[name], min_found=min_found)


@pytest.mark.parametrize("name", list(CFGS))
def test_fast_path_equals_general_path_on_random_frames_and_bands(name, rng):
    noise = rng.integers(0, 256, (1,) + SHAPE + (3,), dtype=np.uint8)
    blocks = np.repeat(np.repeat(rng.integers(0, 256, (1, 10, 11, 3), dtype=np.uint8), 10, 1),
                       12, 2)                                   # coarse random patches
    crop, crop_band = crop_like_frames(rng, N - 2)
    frames = np.concatenate([noise, blocks, crop])
    jitter = rng.integers(-4, 5, 6)
    near = sp.HueBand.make(*(np.asarray(crop_band[:6]) + jitter),
                           level=float(rng.uniform(0.2, 0.8)))   # a band near the crop's
    found = [assert_paths_agree(frames, b, CFGS[name]) >= 0
             for b in (random_band(rng), random_band(rng), near)]
    assert 0 < np.mean(found) < 1                               # both outcomes are exercised


@pytest.fixture(scope="module")
def scene_frames():
    """N frames of every synthetic scene and the band the scan estimates from them."""
    out = {}
    for scene in SCENES:
        lo, hi = height_range_m(scene, SHAPE)
        ph = np.clip([SIDE_SCENE_HEIGHT_M[scene]], lo, hi)
        sf = render_side_frames(scene, np.zeros(N, np.int32), ph, seed=3, frame_shape=SHAPE)
        out[scene] = (sf.rgb, sp.estimate_hue_band(sf.rgb, cfg=SideConfig()))
    return out


@pytest.mark.parametrize("scene", SCENES)
def test_fast_path_equals_general_path_on_synthetic_scenes(scene_frames, scene):
    frames, band = scene_frames[scene]
    assert_paths_agree(frames, band, SideConfig(), min_found=0.8)


def test_fast_path_ignores_line_roi_and_binarisation_settings(rng):
    """Only the band, pyramid, filter, morphology and boundary-rule settings matter."""
    frames, band = crop_like_frames(rng, N)
    cfg = CFGS["default"]
    ref = fast_columns(frames, band, cfg)
    other = dataclasses.replace(cfg, roi_tracking=False, subpixel=False, line_trim=0.2,
                                min_valid_columns=0.9, interframe_window=3, binarize_on="gray",
                                binarize_level=0.3, segmentation="kmeans")
    np.testing.assert_array_equal(fast_columns(frames, band, other), ref)
    # the band's level does matter
    lower = band._replace(level=jnp.float32(0.2))
    assert np.any(fast_columns(frames, lower, cfg) != ref)


def test_fast_path_batch_equals_frame_by_frame_and_reads_only_hsv(rng):
    """(S, ...) at once == one frame per call (``_chunked``); extra R, G, B planes are ignored."""
    frames, band = crop_like_frames(rng, N)
    cfg = CFGS["default"]
    batch = fast_columns(frames, band, cfg)
    one_by_one = np.concatenate([fast_columns(frames[i:i + 1], band, cfg) for i in range(N)])
    np.testing.assert_array_equal(batch, one_by_one)
    np.testing.assert_array_equal(fast_columns(frames, band, cfg, planes=6), batch)
    chunked = sb._chunked(sb._single_frame_columns,
                          sb._chunked(sb._hsv_working, frames, cfg=cfg)[:, :3], band, cfg=cfg)
    np.testing.assert_array_equal(chunked, batch)
