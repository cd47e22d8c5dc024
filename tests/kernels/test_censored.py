"""censored_normal_mle vs a float64 SciPy maximisation of the Tobit log-likelihood.

Tolerances (float32 kernel, data of scale ~1 with s.d. ~0.1):

| quantity | tolerance | why |
| --- | --- | --- |
| mu | 2e-5 absolute | float32 sums of ~50 values, EM stopped after 300 iterations |
| sd | 2e-4 relative | the same; sd converges more slowly than mu under censoring |
| no censored entries | 1e-6 | closed form: mean and ddof-0 s.d. of the observations |
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.optimize
import scipy.stats

from cropheight_jax.kernels import censored
from tests.kernels.kernel_base import KernelChecks


def scipy_mle(h, c):
    """Float64 reference: Nelder-Mead on the negative log-likelihood in (mu, log sd)."""
    def nll(t):
        mu, sd = t[0], np.exp(t[1])
        return -(scipy.stats.norm.logpdf(h, mu, sd).sum()
                 + scipy.stats.norm.logcdf((c - mu) / sd).sum())
    r = scipy.optimize.minimize(nll, [h.mean(), np.log(h.std() + 1e-3)], method="Nelder-Mead",
                                options=dict(xatol=1e-10, fatol=1e-13, maxiter=20000))
    return r.x[0], np.exp(r.x[1])


def _sample(rng, n_max=32, c_max=16):
    """A padded sample: normal observations, and bounds drawn around the same law."""
    h = rng.normal(1.5, 0.1, n_max).astype(np.float32)
    c = rng.normal(1.5, 0.1, c_max).astype(np.float32)
    n = int(rng.integers(3, n_max + 1))
    m = int(rng.integers(0, min(n, c_max) + 1))          # at most half censored
    return h, np.arange(n_max) < n, c, np.arange(c_max) < m


@pytest.mark.parametrize("seed", range(6))
def test_matches_scipy_maximum_likelihood(seed):
    rng = np.random.default_rng(100 + seed)
    h, hm, c, cm = _sample(rng)
    mu, sd = censored.censored_normal_mle(h, hm, c, cm)
    rmu, rsd = scipy_mle(h[hm].astype(np.float64), c[cm].astype(np.float64))
    assert abs(float(mu) - rmu) < 2e-5
    assert abs(float(sd) / rsd - 1) < 2e-4


def test_censoring_pulls_the_mean_below_the_observed_one():
    rng = np.random.default_rng(7)
    h = rng.normal(1.0, 0.1, 20).astype(np.float32)
    low = np.full(6, 0.95, np.float32)                   # six values known to be below 0.95
    mu, _ = censored.censored_normal_mle(h, np.ones(20, bool), low, np.ones(6, bool))
    assert float(mu) < h.mean() - 0.01
    rmu, _ = scipy_mle(h.astype(np.float64), low.astype(np.float64))
    assert abs(float(mu) - rmu) < 2e-5


def test_without_censored_entries_is_the_sample_mean_and_sd():
    rng = np.random.default_rng(3)
    h = rng.normal(2.0, 0.2, 25).astype(np.float32)
    hm = np.arange(25) < 19
    c = rng.normal(0.0, 1.0, 4).astype(np.float32)       # masked out: no effect
    mu, sd = censored.censored_normal_mle(h, hm, c, np.zeros(4, bool))
    np.testing.assert_allclose(float(mu), h[hm].astype(np.float64).mean(), atol=1e-6)
    np.testing.assert_allclose(float(sd), h[hm].astype(np.float64).std(), rtol=1e-5)


def test_bounds_far_above_change_nothing_and_no_observation_is_nan():
    h = np.array([1.0, 1.2, 1.1, 0.9], np.float32)
    far = np.full(3, 50.0, np.float32)                   # Phi = 1: no information
    mu, _ = censored.censored_normal_mle(h, np.ones(4, bool), far, np.ones(3, bool))
    assert abs(float(mu) - 1.05) < 1e-6
    mu, sd = censored.censored_normal_mle(h, np.zeros(4, bool), far, np.ones(3, bool))
    assert np.isnan(float(mu)) and np.isnan(float(sd))


def test_equal_observations_stay_finite():
    mu, sd = censored.censored_normal_mle(np.full(5, 1.5, np.float32), np.ones(5, bool),
                                          np.full(2, 1.4, np.float32), np.ones(2, bool),
                                          sd_floor=1e-3)
    assert np.isfinite(float(mu)) and np.isfinite(float(sd)) and float(mu) <= 1.5


class TestCensoredKernel(KernelChecks):
    kernel = staticmethod(functools.partial(censored.censored_normal_mle, iterations=50))

    def make_args(self, rng):
        return _sample(rng)
