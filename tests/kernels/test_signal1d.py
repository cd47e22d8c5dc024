"""signal1d kernels vs SciPy / NumPy float64 on fresh random inputs.

Tolerances:

| output | dtype | reference | tolerance |
| --- | --- | --- | --- |
| median, odd count of finite samples | float32 | scipy.signal.medfilt / ndimage | exact (a median is one of the inputs) |
| median, even count (mean of the middle two) | float32 | np.nanmedian (float64) | rtol 1e-6 |
| Hamming smoothing | float32 | np.convolve / brute force (float64) | rtol 1e-5, atol 1e-6 |
| triangular smoothing of integer counts | float32 | np.convolve (float64) | exact (integer sums < 2**24) |
| NaN positions | bool | input | exact |
"""
from __future__ import annotations

import functools

import jax
import numpy as np
import pytest
import scipy.ndimage
import scipy.signal

from cropheight_jax.kernels import signal1d
from tests.kernels.kernel_base import KernelChecks


def _with_nans(rng, x, frac):
    x = x.copy()
    x[rng.random(x.shape) < frac] = np.nan
    return x


def brute_median(x, size):
    r = size // 2
    out = np.full(x.shape, np.nan)
    for i in range(x.shape[-1]):
        if np.isnan(x[i]):
            continue
        w = x[max(0, i - r):i + r + 1].astype(np.float64)
        out[i] = np.nanmedian(w)
    return out


def brute_hamming(x, size):
    r = size // 2
    w = np.hamming(size) if size > 1 else np.ones(1)
    out = np.full(x.shape, np.nan)
    for i in range(x.shape[-1]):
        if np.isnan(x[i]):
            continue
        num = den = 0.0
        for k in range(size):
            j = i + k - r
            if 0 <= j < x.shape[-1] and not np.isnan(x[j]):
                num += w[k] * float(x[j])
                den += w[k]
        out[i] = num / den
    return out


@pytest.mark.parametrize("n", range(1, 14))
def test_sorting_network_sorts_all_zero_one_inputs(n):
    # 0-1 principle: a comparator network sorts everything iff it sorts all 0/1 inputs.
    bits = ((np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1).astype(np.int8)
    a = bits.copy()
    for i, j in signal1d.sorting_network(n):
        lo, hi = np.minimum(a[:, i], a[:, j]), np.maximum(a[:, i], a[:, j])
        a[:, i], a[:, j] = lo, hi
    np.testing.assert_array_equal(a, np.sort(bits, axis=1))


@pytest.mark.parametrize("size", [3, 5, 11])
def test_median_zero_edge_equals_medfilt(size):
    rng = np.random.default_rng(size)
    x = rng.normal(1.0, 0.5, (4, 97)).astype(np.float32)
    got = np.asarray(signal1d.median_filter(x, size=size, edge="zero"))
    for row, g in zip(x, got):
        np.testing.assert_array_equal(g, scipy.signal.medfilt(row, size).astype(np.float32))


def test_median_interior_equals_ndimage():
    rng = np.random.default_rng(7)
    x = rng.random((3, 200)).astype(np.float32)
    got = np.asarray(signal1d.median_filter(x, size=11))
    ref = scipy.ndimage.median_filter(x, size=(1, 11), mode="reflect")
    np.testing.assert_array_equal(got[:, 5:-5], ref[:, 5:-5])


def test_median_with_missing_matches_nanmedian():
    rng = np.random.default_rng(11)
    x = _with_nans(rng, rng.random(300).astype(np.float32), 0.25)
    x[40:70] = np.nan                                   # a long gap too
    got = np.asarray(signal1d.median_filter(x, size=11))
    ref = brute_median(x, 11)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(x))
    np.testing.assert_allclose(got, ref, rtol=1e-6, equal_nan=True)


@pytest.mark.parametrize("size", [5, 11, 21])
def test_hamming_matches_convolve_and_brute_force(size):
    rng = np.random.default_rng(size + 100)
    x = rng.normal(0, 1, 150).astype(np.float32)
    w = np.hamming(size)
    ref = np.convolve(x.astype(np.float64), w / w.sum(), "same")
    got = np.asarray(signal1d.hamming_smooth(x, size=size))
    r = size // 2
    np.testing.assert_allclose(got[r:-r], ref[r:-r], rtol=1e-5, atol=1e-6)
    xn = _with_nans(rng, x, 0.2)
    got = np.asarray(signal1d.hamming_smooth(xn, size=size))
    np.testing.assert_allclose(got, brute_hamming(xn, size), rtol=1e-5, atol=1e-6,
                               equal_nan=True)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(xn))


@pytest.mark.parametrize("half", [0, 1, 2, 5])
def test_triangle_matches_convolve(half):
    rng = np.random.default_rng(half + 7)
    counts = rng.integers(0, 500, (3, 120)).astype(np.float32)
    w = np.array([half + 1 - abs(k) for k in range(-half, half + 1)], np.float64)
    got = np.asarray(signal1d.triangle_smooth(counts, half=half))
    for row, g in zip(counts, got):
        np.testing.assert_array_equal(g, np.convolve(row.astype(np.float64), w, "same"))


def test_triangle_on_a_signal_shorter_than_the_kernel(rng):
    half, k = 5, 3
    counts = rng.integers(0, 500, k).astype(np.float32)
    w = np.array([half + 1 - abs(j) for j in range(-half, half + 1)], np.float64)
    ref = np.convolve(counts.astype(np.float64), w, "full")[half:half + k]
    np.testing.assert_array_equal(np.asarray(signal1d.triangle_smooth(counts, half=half)), ref)


def test_median_batched_leading_axes():
    rng = np.random.default_rng(3)
    x = _with_nans(rng, rng.random((2, 3, 64)).astype(np.float32), 0.1)
    got = np.asarray(signal1d.median_filter(x))
    for idx in np.ndindex(2, 3):
        np.testing.assert_allclose(got[idx], brute_median(x[idx], 11), rtol=1e-6,
                                   equal_nan=True)


def test_bad_sizes_raise():
    with pytest.raises(ValueError):
        signal1d.median_filter(np.zeros(10, np.float32), size=4)
    with pytest.raises(ValueError):
        signal1d.hamming_smooth(np.zeros(10, np.float32), size=0)
    with pytest.raises(ValueError):
        signal1d.median_filter(np.zeros(10, np.float32), edge="wrap")


class TestMedianFilter(KernelChecks):
    kernel = staticmethod(functools.partial(signal1d.median_filter, size=11))

    def make_args(self, rng):
        return (_with_nans(rng, rng.random(128).astype(np.float32), 0.1),)


class TestMedianFilterZero(KernelChecks):
    kernel = staticmethod(functools.partial(signal1d.median_filter, size=5, edge="zero"))

    def make_args(self, rng):
        return (rng.random(64).astype(np.float32),)


class TestHammingSmooth(KernelChecks):
    kernel = staticmethod(functools.partial(signal1d.hamming_smooth, size=11))

    def make_args(self, rng):
        return (_with_nans(rng, rng.random(128).astype(np.float32), 0.1),)


class TestTriangleSmooth(KernelChecks):
    kernel = staticmethod(functools.partial(signal1d.triangle_smooth, half=2))

    def make_args(self, rng):
        return (rng.integers(0, 100, 64).astype(np.float32),)


def test_median_is_not_jnp_median_speed_trap():
    # The filter is built from min/max exchanges only (no sort primitive in the jaxpr).
    jaxpr = jax.make_jaxpr(functools.partial(signal1d.median_filter, size=11))(
        np.zeros(64, np.float32))
    prims = {e.primitive.name for e in jaxpr.jaxpr.eqns}
    assert "sort" not in prims and {"min", "max"} <= prims
