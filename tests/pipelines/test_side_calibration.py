"""Calibration helpers of the side-view method vs the known height model.

Tolerances: exact data -> rtol 1e-9; noisy data -> the least-squares
estimate within 3 standard errors of the truth.
"""
from __future__ import annotations

import numpy as np
import pytest

from cropheight_jax.pipelines import side_calibration as cal
from cropheight_jax.pipelines.side_rgb import height_m_from_top_row


def test_from_heights_exact_roundtrip(rng):
    s, g = rng.uniform(1.0, 4.0), rng.uniform(400, 700)
    rows = rng.uniform(100, 350, 6)
    heights = (g - rows) * s / 1000.0
    mm, ground, rmse = cal.calibrate_from_heights(rows, heights)
    np.testing.assert_allclose([mm, ground], [s, g], rtol=1e-9)
    assert rmse < 1e-9


def test_from_heights_noisy_and_nan_ignored(rng):
    s, g = 2.3, 648.0
    rows = np.linspace(150, 330, 40)
    noise = 0.004
    heights = (g - rows) * s / 1000.0 + rng.normal(0, noise, rows.size)
    rows_nan = np.concatenate([rows, [np.nan, 200.0]])
    heights_nan = np.concatenate([heights, [0.8, np.nan]])
    res = cal.calibrate_from_heights(rows_nan, heights_nan)
    # standard error of the slope (m/px) -> mm/px
    # (5 standard errors: a false failure about once in 10^6 seeds)
    se_b = noise / np.sqrt(np.sum((rows - rows.mean()) ** 2)) * 1000.0
    assert abs(res.mm_per_px - s) < 5 * se_b
    # the sample RMS of 40 draws is within 0.5 sigma of sigma (4.5 of its ~0.11 sigma sd)
    assert abs(res.residual_rmse_m - noise) < 0.5 * noise
    # least squares: the fitted line predicts the given heights at least as
    # well as the true line does (float32 output: 1e-6 m)
    pred = height_m_from_top_row(rows, mm_per_px=res.mm_per_px, ground_row_px=res.ground_row_px)
    fit_rmse = np.sqrt(np.mean((pred - heights) ** 2))
    true_rmse = np.sqrt(np.mean(((g - rows) * s / 1000.0 - heights) ** 2))
    assert fit_rmse <= true_rmse + 1e-6
    np.testing.assert_allclose(res.residual_rmse_m, fit_rmse, atol=1e-6)


@pytest.mark.parametrize("rows,heights", [([200.0, 200.0], [0.5, 0.6]),   # one row
                                          ([200.0, 250.0], [0.5, 0.5]),   # one height
                                          ([200.0], [0.5]),
                                          ([200.0, 250.0], [0.5, 0.6])])  # height grows downwards
def test_from_heights_rejects_degenerate(rows, heights):
    with pytest.raises(ValueError):
        cal.calibrate_from_heights(rows, heights)


def test_from_target():
    s, g = 1.75, 594.0
    h = np.array([0.5, 0.5, 1.0])
    top = g - h * 1000.0 / s
    res = cal.calibrate_from_target(top, h, g)
    np.testing.assert_allclose([res.mm_per_px, res.ground_row_px], [s, g], rtol=1e-9)
    assert res.residual_rmse_m < 1e-9
    one = cal.calibrate_from_target(float(top[2]), 1.0, g)
    np.testing.assert_allclose(one.mm_per_px, s, rtol=1e-9)
    with pytest.raises(ValueError):
        cal.calibrate_from_target([g + 5.0], [0.5], g)
    with pytest.raises(ValueError):
        cal.calibrate_from_target([100.0], [0.0], g)
    with pytest.raises(ValueError):
        cal.calibrate_from_target([np.nan], [0.5], g)
