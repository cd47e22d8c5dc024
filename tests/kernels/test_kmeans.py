"""K-means (Lloyd iterations) vs a NumPy float64 Lloyd implementation with the same init.

Tolerances: centres float32 rtol 1e-4 / atol 1e-3 (float32 vs float64 sums);
labels exact except for points within 1e-3 of a tie between two centres.
"""
from __future__ import annotations

import functools

import numpy as np

from cropheight_jax.kernels import kmeans
from tests.kernels.kernel_base import KernelChecks


def _lloyd_numpy(x, init, iters, w=None):
    x = x.astype(np.float64)
    c = init.astype(np.float64).copy()
    w = np.ones(len(x)) if w is None else w.astype(np.float64)
    for _ in range(iters):
        d = ((x[:, None] - c[None]) ** 2).sum(-1)
        lab = d.argmin(1)
        for k in range(len(c)):
            sel = (lab == k)
            if (w[sel]).sum() > 0:
                c[k] = (x[sel] * w[sel, None]).sum(0) / w[sel].sum()
    d = ((x[:, None] - c[None]) ** 2).sum(-1)
    return c, d.argmin(1), d


def _blobs(rng, n=600):
    centres = rng.uniform(0, 255, (3, 3))
    lab = rng.integers(0, 3, n)
    return (centres[lab] + rng.normal(0, 15, (n, 3))).astype(np.float32)


def test_kmeans_matches_numpy(rng):
    x = _blobs(rng)
    init = x[rng.choice(len(x), 4, replace=False)]
    init[3] = 1e4  # a centre far away: it stays empty and keeps its position
    c, lab = kmeans.kmeans(x, init, iters=8)
    rc, rlab, d = _lloyd_numpy(x, init, 8)
    np.testing.assert_allclose(np.asarray(c), rc, rtol=1e-4, atol=1e-3)
    ds = np.sort(d, 1)
    clear = ds[:, 1] - ds[:, 0] > 1e-3
    np.testing.assert_array_equal(np.asarray(lab)[clear], rlab[clear])
    np.testing.assert_array_equal(np.asarray(c)[3], init[3])


def test_kmeans_weights(rng):
    x = _blobs(rng)
    w = (rng.random(len(x)) < 0.5).astype(np.float32)
    init = x[:3].copy()
    c, _ = kmeans.kmeans(x, init, iters=5, weights=w)
    rc, _, _ = _lloyd_numpy(x, init, 5, w)
    np.testing.assert_allclose(np.asarray(c), rc, rtol=1e-4, atol=1e-3)


class TestKmeansChecks(KernelChecks):
    def make_args(self, rng):
        x = _blobs(rng, 300)
        return x, x[:3].copy()
    kernel = staticmethod(functools.partial(kmeans.kmeans, iters=4))
