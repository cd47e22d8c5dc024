"""Colour kernels vs OpenCV (RGB -> HSV 8-bit, RGB -> gray) and NumPy (band mask).

Tolerances (per dtype):

| output | dtype | tolerance |
| --- | --- | --- |
| H, S, V | uint8 | exact (integer formulation of OpenCV's) |
| gray of uint8 | uint8 | exact (OpenCV 5 15-bit fixed point) |
| gray of float32 | float32 | rtol 1e-6 vs float64 NumPy |
| band mask, segmentation | bool / uint8 | exact |
"""
from __future__ import annotations


import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cropheight_jax.kernels import color
from tests.kernels.kernel_base import KernelChecks


def _rand_rgb(rng, shape=(23, 31)):
    img = rng.integers(0, 256, shape + (3,), dtype=np.uint8)
    # include greys, saturated primaries and ties (v == r == g) so every branch is hit
    img[0, :8] = [[0, 0, 0], [255, 255, 255], [255, 0, 0], [0, 255, 0], [0, 0, 255],
                  [200, 200, 10], [10, 200, 200], [128, 128, 128]]
    return img


def test_hsv_matches_cv2_random(rng):
    img = _rand_rgb(rng, (61, 83))
    ref = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    got = np.asarray(jax.jit(color.rgb_to_hsv)(img))
    np.testing.assert_array_equal(got, ref)


def test_hsv_matches_cv2_all_colours():
    """Every one of the 2**24 RGB values (one 4096 x 4096 image)."""
    v = np.arange(1 << 24, dtype=np.uint32)
    img = np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], -1).astype(np.uint8)
    img = img.reshape(4096, 4096, 3)
    ref = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    got = np.asarray(jax.jit(color.rgb_to_hsv)(img))
    assert (got != ref).sum() == 0
    assert got[..., 0].max() < color.HUE_RANGE


def test_gray_matches_cv2(rng):
    img = _rand_rgb(rng, (47, 59))
    ref = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    got = np.asarray(jax.jit(color.rgb_to_gray)(img))
    assert got.dtype == np.uint8
    np.testing.assert_array_equal(got, ref)


def test_gray_float_matches_numpy(rng):
    img = rng.random((9, 11, 3)).astype(np.float32) * 255
    ref = img.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    np.testing.assert_allclose(np.asarray(color.rgb_to_gray(img)), ref, rtol=1e-6)


def _band_numpy(hsv, lo, hi):
    h, s, v = (hsv[..., i].astype(int) for i in range(3))
    inh = (h >= lo[0]) & (h <= hi[0]) if lo[0] <= hi[0] else (h >= lo[0]) | (h <= hi[0])
    return inh & (s >= lo[1]) & (s <= hi[1]) & (v >= lo[2]) & (v <= hi[2])


@pytest.mark.parametrize("lo,hi", [((15, 40, 30), (35, 255, 250)),   # golden crop
                                   ((170, 50, 0), (8, 255, 255))])    # wraps around 180
def test_band_mask_and_segment(lo, hi, rng):
    img = _rand_rgb(rng, (40, 50))
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    ref = _band_numpy(hsv, lo, hi)
    h, s, v = (jnp.asarray(hsv[..., i]) for i in range(3))
    got = np.asarray(color.hue_band_mask(h, s, v, jnp.array(lo), jnp.array(hi)))
    np.testing.assert_array_equal(got, ref)
    assert 0 < ref.sum() < ref.size
    seg = np.asarray(color.hue_segment(jnp.asarray(img), jnp.asarray(ref)))
    np.testing.assert_array_equal(seg, np.where(ref[..., None], img, 0))


class TestHSVChecks(KernelChecks):
    def make_args(self, rng):
        return (_rand_rgb(rng),)
    kernel = staticmethod(color.rgb_to_hsv)


class TestGrayChecks(KernelChecks):
    def make_args(self, rng):
        return (_rand_rgb(rng),)
    kernel = staticmethod(color.rgb_to_gray)


class TestBandChecks(KernelChecks):
    def make_args(self, rng):
        hsv = rng.integers(0, 180, (3, 20, 30)).astype(np.uint8)
        lo = np.array([rng.integers(0, 90), 20, 20], np.int32)
        return hsv[0], hsv[1], hsv[2], lo, lo + np.array([30, 150, 150], np.int32)
    kernel = staticmethod(color.hue_band_mask)
