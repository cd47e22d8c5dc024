"""Per-column boundary searches and line statistics vs NumPy loops.

Tolerances: row indices (int32) exact; trimmed mean / median float32 rtol 1e-6
vs float64 NumPy.
"""
from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

from cropheight_jax.kernels import contours
from tests.kernels.kernel_base import KernelChecks


def _rand_mask(rng, shape=(30, 25)):
    # column-wise runs of True from a random row down, plus speckles
    h, w = shape[-2:]
    top = rng.integers(0, h + 1, shape[:-2] + (1, w))
    m = np.arange(h)[:, None] >= top
    return m ^ (rng.random(shape) < 0.08)


def _loop_first(m):
    out = np.full(m.shape[1], m.shape[0])
    for c in range(m.shape[1]):
        for r in range(m.shape[0]):
            if m[r, c]:
                out[c] = r
                break
    return out


def _loop_bottom_run(m):
    h, w = m.shape
    out = np.full(w, h)
    for c in range(w):
        r = h - 1
        while r >= 0 and m[r, c]:
            out[c] = r
            r -= 1
    return out


def _loop_lowest_run(m, min_run):
    h, w = m.shape
    out = np.full(w, h)
    for c in range(w):
        for r in range(h - 1, -1, -1):
            if m[r, c] and (r == 0 or not m[r - 1, c]):
                end = r
                while end < h and m[end, c]:
                    end += 1
                if end - r >= min_run or end == h:
                    out[c] = r
                    break
    return out


def test_first_last_bottom_run_vs_loops(rng):
    m = _rand_mask(rng)
    m[:, 0] = False
    m[:, 1] = True
    np.testing.assert_array_equal(np.asarray(jax.jit(contours.first_true_row)(m)), _loop_first(m))
    last = np.asarray(contours.last_true_row(m))
    np.testing.assert_array_equal(last, m.shape[0] - 1 - _loop_first(m[::-1]))
    assert last[0] == -1
    np.testing.assert_array_equal(np.asarray(contours.bottom_run_top(m)), _loop_bottom_run(m))


@pytest.mark.parametrize("min_run", [1, 2, 5, 8])
def test_lowest_run_top_vs_loop(min_run, rng):
    m = _rand_mask(rng, (40, 30))
    m[-3:, ::3] = False  # a "soil strip" below the crop in some columns
    got = np.asarray(jax.jit(functools.partial(contours.lowest_run_top, min_run=min_run))(m))
    np.testing.assert_array_equal(got, _loop_lowest_run(m, min_run))


@pytest.mark.parametrize("trim", [0.0, 0.1, 0.25])
def test_trimmed_mean_vs_numpy(trim, rng):
    x = rng.normal(100, 20, (4, 50)).astype(np.float32)
    valid = rng.random((4, 50)) < 0.7
    valid[3] = False
    got = np.asarray(contours.trimmed_mean(x, valid, trim=trim, min_count=3))
    for i in range(3):
        v = np.sort(x[i][valid[i]].astype(np.float64))
        k = int(np.floor(trim * v.size))
        np.testing.assert_allclose(got[i], v[k:v.size - k].mean(), rtol=1e-6)
    assert np.isnan(got[3])


def test_masked_median_vs_numpy(rng):
    x = rng.normal(0, 1, (5, 21)).astype(np.float32)
    valid = rng.random((5, 21)) < 0.6
    valid[0, :] = False
    valid[1, :] = True
    got = np.asarray(contours.masked_median(x, valid))
    assert np.isnan(got[0])
    for i in range(1, 5):
        np.testing.assert_allclose(got[i], np.median(x[i][valid[i]].astype(np.float64)), rtol=1e-6)


class TestFirstRowChecks(KernelChecks):
    def make_args(self, rng):
        return (_rand_mask(rng),)
    kernel = staticmethod(contours.first_true_row)


class TestLowestRunChecks(KernelChecks):
    def make_args(self, rng):
        return (_rand_mask(rng),)
    kernel = staticmethod(functools.partial(contours.lowest_run_top, min_run=4))


class TestTrimmedMeanChecks(KernelChecks):
    def make_args(self, rng):
        return rng.normal(0, 1, 40).astype(np.float32), rng.random(40) < 0.8
    kernel = staticmethod(functools.partial(contours.trimmed_mean, trim=0.1))
