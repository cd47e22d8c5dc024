"""Plot statistics and histograms against NumPy on fresh random samples."""
import math

import numpy as np
import pytest

from cropheight_jax.engine.aggregate import histogram, summarize


def test_summarize_matches_numpy(rng):
    x = rng.normal(1.2, 0.2, 257)
    x[::17] = np.nan
    s = summarize(x)
    f = x[np.isfinite(x)]
    assert s["n"] == f.size
    np.testing.assert_allclose(
        [s["mean_m"], s["std_m"], s["median_m"], s["p05_m"], s["p95_m"]],
        [f.mean(), f.std(ddof=1), np.median(f), np.percentile(f, 5), np.percentile(f, 95)],
        rtol=1e-12)


def test_summarize_empty_and_single():
    s = summarize(np.array([np.nan, np.nan]))
    assert s["n"] == 0 and all(math.isnan(s[k]) for k in ("mean_m", "std_m", "median_m"))
    s1 = summarize(np.array([0.7]))
    assert s1["n"] == 1 and s1["mean_m"] == 0.7 and math.isnan(s1["std_m"])


@pytest.mark.parametrize("width", [0.05, 0.1, 0.025])
def test_histogram_aligned_and_complete(width, rng):
    x = rng.uniform(0.3, 2.5, 500)
    h = histogram(x, bin_m=width)
    counts = np.array([c for _, _, c in h])
    assert counts.sum() == x.size
    for lo, hi, _ in h:  # aligned to multiples of the width
        assert abs(lo / width - round(lo / width)) < 1e-6
        np.testing.assert_allclose(hi - lo, width, rtol=1e-9)
    # each sample in its bin
    for lo, hi, c in h:
        assert c == np.sum((x >= lo - 1e-9) & (x < hi - 1e-9))
    assert histogram(np.array([np.nan]), bin_m=width) == []


def test_histogram_exact_multiple_goes_to_named_bin():
    h = histogram(np.array([0.70, 0.70]), bin_m=0.05)
    assert h == [(0.7, 0.75, 2)]
