"""peaks kernels vs a NumPy brute force of the exact ±L rule and scipy.signal.argrelmax.

Tolerances: peak masks, counts and packed positions are integer/boolean
results and must match exactly; packed values are copies (exact).
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.signal

from cropheight_jax.kernels import peaks
from tests.kernels.kernel_base import KernelChecks


def brute_peaks(x, L, plateaus=False):
    x = np.asarray(x, np.float64)
    k = len(x)
    fin = np.flatnonzero(~np.isnan(x))
    out = np.zeros(k, bool)
    if len(fin) == 0:
        return out
    first, last = fin[0], fin[-1]
    for i in range(k):
        if np.isnan(x[i]) or i < first + L or i > last - L:
            continue
        lt, rt = x[max(0, i - L):i], x[i + 1:i + L + 1]
        lt, rt = lt[~np.isnan(lt)], rt[~np.isnan(rt)]
        out[i] = bool(np.all(x[i] > lt) and (np.all(x[i] >= rt) if plateaus else
                                              np.all(x[i] > rt)))
    return out


def _signal(rng, k, nan_frac=0.0, quantise=False):
    x = np.cumsum(rng.normal(0, 1, k)).astype(np.float32)
    if quantise:                                       # creates ties / plateaus
        x = np.round(x).astype(np.float32)
    if nan_frac:
        x[rng.random(k) < nan_frac] = np.nan
    return x


@pytest.mark.parametrize("length", [1, 2, 3, 5, 8, 13, 20])
def test_sliding_max_forward(length):
    rng = np.random.default_rng(length)
    x = rng.normal(size=50).astype(np.float32)
    got = np.asarray(peaks.sliding_max_forward(x, length=length))
    ref = np.array([x[i:i + length].max() for i in range(50)])
    np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("L", [1, 3, 7, 20])
@pytest.mark.parametrize("nan_frac,quantise", [(0.0, False), (0.15, False), (0.0, True),
                                               (0.2, True)])
def test_local_peaks_equals_brute_force(L, nan_frac, quantise, rng):
    for _ in range(3):
        x = _signal(rng, 257, nan_frac, quantise)
        for plateaus in (False, True):
            got = np.asarray(peaks.local_peaks(x, half_window=L, plateaus=plateaus))
            np.testing.assert_array_equal(got, brute_peaks(x, L, plateaus))


def test_plateau_counts_once():
    x = np.array([0, 1, 2, 5, 5, 5, 2, 1, 0, 1, 3, 3, 1, 0, 0], np.float32)
    assert not np.asarray(peaks.local_peaks(x, half_window=2)).any()
    got = np.flatnonzero(np.asarray(peaks.local_peaks(x, half_window=2, plateaus=True)))
    np.testing.assert_array_equal(got, [3, 10])


@pytest.mark.parametrize("L", [2, 20])
def test_local_peaks_equals_argrelmax_away_from_ends(L):
    rng = np.random.default_rng(L)
    x = _signal(rng, 640)
    got = np.flatnonzero(np.asarray(peaks.local_peaks(x, half_window=L)))
    ref = scipy.signal.argrelmax(x, order=L)[0]
    ref = ref[(ref >= L) & (ref < len(x) - L)]
    np.testing.assert_array_equal(got, ref)
    assert len(ref) > 3                                # the comparison is not vacuous


def test_local_peaks_batched_and_all_nan():
    rng = np.random.default_rng(5)
    x = np.stack([_signal(rng, 100, 0.1) for _ in range(4)])
    x[2] = np.nan
    got = np.asarray(peaks.local_peaks(x, half_window=4))
    for row, g in zip(x, got):
        np.testing.assert_array_equal(g, brute_peaks(row, 4))
    assert not got[2].any()


def test_pack_peaks():
    rng = np.random.default_rng(9)
    x = _signal(rng, 300)
    m = np.asarray(peaks.local_peaks(x, half_window=2))
    pos = np.linspace(-1, 1, 300).astype(np.float32)
    n = int(m.sum())
    for p in (n + 5, n, max(n - 3, 1)):
        v, q, c = peaks.pack_peaks(m, x, pos, max_peaks=p)
        idx = np.flatnonzero(m)[:p]
        assert int(c) == n
        np.testing.assert_array_equal(np.asarray(v)[:len(idx)], x[idx])
        np.testing.assert_array_equal(np.asarray(q)[:len(idx)], pos[idx])
        assert np.isnan(np.asarray(v)[len(idx):]).all() and np.isnan(np.asarray(q)[len(idx):]).all()


def test_bad_half_window():
    with pytest.raises(ValueError):
        peaks.local_peaks(np.zeros(10, np.float32), half_window=0)


class TestLocalPeaks(KernelChecks):
    kernel = staticmethod(functools.partial(peaks.local_peaks, half_window=20))

    def make_args(self, rng):
        return (_signal(rng, 200, 0.05),)


class TestPackPeaks(KernelChecks):
    kernel = staticmethod(functools.partial(peaks.pack_peaks, max_peaks=16))

    def make_args(self, rng):
        return (rng.random(100) < 0.1, rng.random(100).astype(np.float32),
                rng.random(100).astype(np.float32))
