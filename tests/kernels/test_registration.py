"""registration kernels vs brute-force NumPy loops (float64) on fresh random inputs.

Tolerances:

| output | dtype | reference | tolerance |
| --- | --- | --- | --- |
| L1 loss per shift | float32 | NumPy loop, float64 | rtol 1e-5, atol 1e-6 |
| best integer shift | int | NumPy argmin | exact |
| sub-sample shift of a smooth signal | float32 | known true shift | 0.15 samples |
| stitched mean / counts | float32 / int32 | NumPy loop | rtol 1e-6 / exact |
"""
from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

from cropheight_jax.kernels import registration
from tests.kernels.kernel_base import KernelChecks


def brute_losses(prev, cur, S, m0, M, min_overlap):
    prev = prev.astype(np.float64)
    cur = cur.astype(np.float64)
    out = []
    for s in range(-S, S + 1):
        tot, n = 0.0, 0
        for i in range(m0, m0 + M):
            j = i - s
            if 0 <= j < len(cur) and not np.isnan(cur[j]) and not np.isnan(prev[i]):
                tot += abs(prev[i] - cur[j])
                n += 1
        out.append(tot / max(n, 1) if n >= min_overlap else np.inf)
    return np.array(out)


def _pair(rng, k, true_shift, nan_frac=0.1):
    base = np.cumsum(rng.normal(0, 1, k + 2 * abs(true_shift) + 10))
    c0 = abs(true_shift) + 5
    prev = base[c0:c0 + k]
    cur = base[c0 + true_shift:c0 + true_shift + k] + rng.normal(0, 0.05, k)
    prev, cur = prev.astype(np.float32), cur.astype(np.float32)
    for a in (prev, cur):
        a[rng.random(k) < nan_frac] = np.nan
    return prev, cur


@pytest.mark.parametrize("nan_frac", [0.0, 0.3])
def test_losses_and_argmin_match_numpy_loop(nan_frac):
    rng = np.random.default_rng(int(nan_frac * 10))
    for trial in range(4):
        true = int(rng.integers(-25, 26))
        prev, cur = _pair(rng, 160, true, nan_frac)
        S, m0, M = 30, 50, 60
        got = np.asarray(registration.shift_losses(prev, cur, max_shift=S, middle_start=m0,
                                                   middle_len=M, min_overlap=10))
        ref = brute_losses(prev, cur, S, m0, M, 10)
        np.testing.assert_array_equal(np.isinf(got), np.isinf(ref))
        np.testing.assert_allclose(got[np.isfinite(ref)], ref[np.isfinite(ref)],
                                   rtol=1e-5, atol=1e-6)
        s, loss = registration.shift_search(prev, cur, max_shift=S, middle_start=m0,
                                            middle_len=M, min_overlap=10, subsample=False)
        assert int(s) == int(np.argmin(ref)) - S == true
        np.testing.assert_allclose(float(loss), ref.min(), rtol=1e-5)


def test_subsample_shift_of_smooth_signal():
    k = 300
    x = np.arange(k + 40, dtype=np.float64)
    f = lambda t: np.sin(t / 7.0) + 0.5 * np.sin(t / 3.1 + 1.0)
    for true in (3.3, -7.75, 0.4):
        prev = f(x[:k]).astype(np.float32)
        cur = f(x[:k] + true).astype(np.float32)          # cur[i - s] = prev[i]
        s, _ = registration.shift_search(prev, cur, max_shift=12, middle_start=100,
                                         middle_len=100)
        assert abs(float(s) - true) < 0.15, (float(s), true)


def test_no_overlap_gives_nan():
    prev = np.full(50, np.nan, np.float32)
    cur = np.ones(50, np.float32)
    s, loss = registration.shift_search(prev, cur, max_shift=5, middle_start=10, middle_len=20)
    assert np.isnan(float(s)) and np.isinf(float(loss))


def test_middle_range_checked():
    with pytest.raises(ValueError):
        registration.shift_losses(np.zeros(10, np.float32), np.zeros(10, np.float32),
                                  max_shift=2, middle_start=5, middle_len=8)


def test_stitch_matches_numpy_loop():
    rng = np.random.default_rng(4)
    F, K, G = 6, 40, 120
    v = rng.random((F, K)).astype(np.float32)
    v[rng.random((F, K)) < 0.2] = np.nan
    v[3] = np.nan
    start = rng.integers(-10, G - K + 10, F).astype(np.int32)
    mean, n = registration.stitch(v, start, length=G)
    s = np.zeros(G)
    c = np.zeros(G, np.int64)
    for f in range(F):
        for k in range(K):
            g = start[f] + k
            if 0 <= g < G and not np.isnan(v[f, k]):
                s[g] += v[f, k]
                c[g] += 1
    np.testing.assert_array_equal(np.asarray(n), c)
    ref = np.where(c > 0, s / np.maximum(c, 1), np.nan)
    np.testing.assert_allclose(np.asarray(mean), ref, rtol=1e-6, equal_nan=True)


class TestShiftSearch(KernelChecks):
    kernel = staticmethod(functools.partial(registration.shift_search, max_shift=20,
                                            middle_start=40, middle_len=50, min_overlap=5))

    def make_args(self, rng):
        return _pair(rng, 130, int(rng.integers(-15, 16)))


class TestStitch(KernelChecks):
    kernel = staticmethod(functools.partial(registration.stitch, length=80))

    def make_args(self, rng):
        v = rng.random((5, 30)).astype(np.float32)
        v[rng.random((5, 30)) < 0.1] = np.nan
        return v, rng.integers(0, 50, 5).astype(np.int32)


def np_cluster_peaks(pos, height, valid, coverage, radius, min_support, G):
    ok = valid & ~np.isnan(pos) & ~np.isnan(height)
    b = np.round(np.where(ok, pos, -1.0))
    ok &= (b >= 0) & (b < G)
    c = np.bincount(b[ok].astype(int), minlength=G)
    hw = max(radius // 2, 1)
    tri = np.array([hw + 1 - abs(k) for k in range(-hw, hw + 1)], float)
    d = np.convolve(c.astype(float), tri, "same")
    centre = np.zeros(G, bool)
    for g in range(G):
        left = d[max(0, g - radius):g]
        right = d[g + 1:g + radius + 1]
        centre[g] = d[g] > 0 and (left.size == 0 or d[g] > left.max()) and \
            (right.size == 0 or d[g] >= right.max())
    cs = np.flatnonzero(centre)
    members = {g: [] for g in cs}
    for i in np.flatnonzero(ok):
        dist = np.abs(cs - pos[i])
        if cs.size == 0:
            continue
        # nearest centre; ties go to the left one
        j = np.flatnonzero(dist == dist.min())[0]
        if dist[j] <= radius:
            members[cs[j]].append(i)
    out = {}
    for g, m in members.items():
        if m and coverage[g] > 0 and len(m) / coverage[g] >= min_support:
            out[g] = (np.median(height[m]), np.mean(pos[m]))
    return out


def test_cluster_peaks_matches_numpy(rng):
    G = 300
    plants = np.sort(rng.choice(np.arange(20, 280, 11), 18, replace=False)).astype(float)
    plants += rng.uniform(-2, 2, plants.size)
    tall = rng.uniform(1.0, 1.3, plants.size)
    frames = 25
    pos, hgt = [], []
    for f in range(frames):
        seen = rng.random(plants.size) < 0.6
        pos.append(plants[seen] + rng.normal(0, 0.8, seen.sum()))
        hgt.append(tall[seen] + rng.normal(0, 0.01, seen.sum()))
        pos.append(rng.uniform(0, G, 2))          # clutter
        hgt.append(rng.uniform(0.5, 1.0, 2))
    pos = np.concatenate(pos).astype(np.float32)
    hgt = np.concatenate(hgt).astype(np.float32)
    valid = rng.random(pos.size) < 0.97
    cov = np.full(G, frames, np.int32)
    cov[:10] = 0
    kern = jax.jit(functools.partial(registration.cluster_peaks, radius=5, min_support=0.2,
                                     length=G))
    plant, h, p, sup = (np.asarray(a) for a in kern(pos, hgt, valid, cov))
    ref = np_cluster_peaks(pos.astype(np.float64), hgt.astype(np.float64), valid, cov, 5, 0.2, G)
    assert sorted(ref) == list(np.flatnonzero(plant))
    for g, (rh, rp) in ref.items():
        np.testing.assert_allclose(h[g], rh, rtol=1e-6)
        np.testing.assert_allclose(p[g], rp, rtol=1e-5)
    assert abs(len(ref) - plants.size) <= 2          # the scene is recovered, not vacuous


class TestClusterPeaks(KernelChecks):
    kernel = staticmethod(functools.partial(registration.cluster_peaks, radius=4,
                                            min_support=0.2, length=48))

    def make_args(self, rng):
        pos = rng.uniform(0, 48, 40).astype(np.float32)
        return (pos, rng.random(40).astype(np.float32), rng.random(40) < 0.9,
                rng.integers(0, 10, 48).astype(np.int32))
