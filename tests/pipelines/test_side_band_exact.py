"""Exactness of the fast paths of the side band scan (estimate_hue_band):
percentiles read off histograms equal np.percentile bit for bit, the hue
offset table equals the circular difference, and the mixture HSV (padded to
a few compiled sizes) equals the unpadded kernel; a saturation / value bound
moves only where it rejects more background than crop."""
import numpy as np
import pytest

from cropheight_jax.kernels import color
# Private on purpose: the exact fast paths (_percentile_from_counts, _circ_lut, _circ,
# _rgb_to_hsv_np) and the bound rule (_mixture_bound) are the units under test;
# estimate_hue_band only shows their sum.
from cropheight_jax.pipelines import side_band as sb

QS = [0.0, 1.0, 5.0, 12.5, 50.0, 95.0, 99.0, 100.0, 33.3]


@pytest.mark.parametrize("n", [1, 2, 3, 7, 100, 4097])
@pytest.mark.parametrize("lo, hi", [(0, 256), (-15, 16), (40, 43)])
def test_percentile_from_counts_equals_numpy(n, lo, hi, rng):
    x = rng.integers(lo, hi, n).astype(np.int32)
    counts = np.bincount(x - lo, minlength=hi - lo)
    for q in QS:
        assert sb._percentile_from_counts(counts, lo, q) == np.percentile(x, q)
    got = sb._percentile_from_counts(counts, lo, (5.0, 95.0))
    np.testing.assert_array_equal(got, np.percentile(x, (5.0, 95.0)))


def test_percentile_from_counts_refuses_an_empty_sample():
    with pytest.raises(ValueError):
        sb._percentile_from_counts(np.zeros(5, np.int64), 0, 50.0)


@pytest.mark.parametrize("h0", [0, 1, 35, 89, 90, 91, 179])
def test_circ_lut_equals_circular_difference(h0):
    h = np.arange(color.HUE_RANGE)
    ref = (h.astype(np.int64) - h0 + 90) % 180 - 90
    np.testing.assert_array_equal(sb._circ_lut(h0)[h], ref)
    np.testing.assert_array_equal(sb._circ(h, h0), ref)


@pytest.mark.parametrize("n", [1, 1000, 1025])
def test_padded_mixture_hsv_equals_kernel(n, rng):
    rgb = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    ref = np.asarray(color.rgb_to_hsv(rgb[:, None, :]))[:, 0]
    np.testing.assert_array_equal(sb._rgb_to_hsv_np(rgb), ref)


def _bound_case(rng, competing: float):
    """Crop values ~ 150 +- 25 next to the line; a fraction ``competing`` of the background
    pairs is darker (~ 60) and passes the other bounds, the rest fails them."""
    n = 4000
    crop = np.clip(rng.normal(150, 25, n), 0, 255).astype(np.int32)
    bg = np.clip(rng.normal(60, 10, n), 0, 255).astype(np.int32)
    bg_pass = rng.random(n) < competing
    mix = (crop + bg + 1) // 2
    ones = np.ones(n, bool)
    return dict(crop_vals=crop, bg_vals=bg, mix_vals=mix, crop_pass=ones, bg_pass=bg_pass,
                mix_pass=bg_pass, kind="lo", current=40, min_count=20, body_edge=140)


def test_value_bound_moves_only_where_it_removes_more_background_than_crop(rng):
    """The mixture median (~105) rejects ~4 % of the crop: worth it when half the background
    competes on the bound, not when 1 % does (the crop's holes would cost more)."""
    many = _bound_case(rng, 0.5)
    moved = sb._mixture_bound(**many, guard=True)
    assert 90 <= moved <= 115
    few = _bound_case(rng, 0.01)
    assert sb._mixture_bound(**few, guard=True) == 40
    assert 90 <= sb._mixture_bound(**few, guard=False) <= 115   # the hue bounds' rule
    # loosening is never refused
    loose = dict(many, current=130)
    assert sb._mixture_bound(**loose, guard=True) < 130


@pytest.mark.parametrize("levels", [0, 1, 2])
def test_coarse_planes_are_every_second_working_pixel(levels, rng):
    """The band's coarse planes (the pyramid's last level summed at the kept pixels only)
    equal every second row and column of the working planes, so the level frames' coarse
    planes can be taken from their working ones."""
    from cropheight_jax.config.side import SideConfig
    cfg = SideConfig(pyramid_levels=levels)
    frames = rng.integers(0, 256, (2, 45, 62, 3), dtype=np.uint8)
    work = sb._chunked(sb._hsv_working, frames, cfg=cfg)
    np.testing.assert_array_equal(sb._chunked(sb._hsv_coarse, frames, cfg=cfg),
                                  work[:, :, ::2, ::2])
    mixed = sb._chunked(sb._hsv_coarse, frames, cfg=cfg, given={1: work[1, :, ::2, ::2]})
    np.testing.assert_array_equal(mixed, work[:, :, ::2, ::2])
