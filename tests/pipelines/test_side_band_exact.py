"""Exactness of the fast paths of the side band scan (estimate_hue_band):
percentiles read off histograms equal np.percentile bit for bit, the hue
offset table equals the circular difference, and the mixture HSV (padded to
a few compiled sizes) equals the unpadded kernel."""
import numpy as np
import pytest

from cropheight_jax.kernels import color
# Private on purpose: the exact fast paths (_percentile_from_counts, _circ_lut, _circ,
# _rgb_to_hsv_np) are the units under test; estimate_hue_band only shows their sum.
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
