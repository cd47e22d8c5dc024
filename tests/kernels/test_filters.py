"""Box mean (``cv2.blur``) and Sobel dy (``cv2.Sobel``) vs OpenCV.

Border: both use BORDER_REFLECT_101 (OpenCV's BORDER_DEFAULT), compared with
OpenCV's default border. Tolerances:

| kernel | input dtype | tolerance |
| --- | --- | --- |
| box_sum | bool / uint8 | exact (int32) vs ``cv2.blur(..., normalize)`` of float64 times n |
| box_mean | uint8 / bool | atol 1e-5 (float32 of an exact sum) vs cv2.blur on float64 |
| box_mean | float32 | rtol 1e-5, atol 1e-4 vs cv2.blur on float64 |
| sobel_dy | uint8 / bool | exact (int16, as CV_16S) vs cv2.Sobel CV_32F |
| sobel_dy | float32 | atol 1e-3 vs cv2.Sobel CV_32F |
"""
from __future__ import annotations

import functools

import cv2
import jax
import numpy as np
import pytest

from cropheight_jax.kernels import filters
from tests.kernels.kernel_base import KernelChecks


@pytest.mark.parametrize("size", [1, 3, 7, (9, 5), (4, 6), 31])
def test_box_mean_uint8(size, rng):
    img = rng.integers(0, 256, (40, 57), dtype=np.uint8)
    k = (size, size) if isinstance(size, int) else size
    ref = cv2.blur(img.astype(np.float64), (k[1], k[0]))
    got = np.asarray(jax.jit(functools.partial(filters.box_mean, size=size))(img))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, ref, atol=1e-5 * 255)
    s = np.asarray(filters.box_sum(img, size=size))
    assert s.dtype == np.int32
    np.testing.assert_array_equal(s, np.rint(ref * k[0] * k[1]).astype(np.int64))


def test_box_sum_bool_exact(rng):
    m = rng.random((33, 45)) < 0.4
    ref = cv2.blur(m.astype(np.float64), (15, 11)) * 165
    np.testing.assert_array_equal(np.asarray(filters.box_sum(m, size=(11, 15))),
                                  np.rint(ref).astype(np.int64))


def test_box_mean_float32_batched(rng):
    img = rng.random((2, 30, 41)).astype(np.float32)
    got = np.asarray(filters.box_mean(img, size=(7, 13)))
    for i in range(2):
        ref = cv2.blur(img[i].astype(np.float64), (13, 7))
        np.testing.assert_allclose(got[i], ref, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("dtype", [np.uint8, np.bool_])
def test_sobel_dy_integer_exact(dtype, rng):
    img = rng.integers(0, 256, (29, 38)).astype(np.uint8)
    if dtype is np.bool_:
        img = img > 128
    ref = cv2.Sobel(img.astype(np.uint8), cv2.CV_32F, 0, 1, ksize=3)
    got = np.asarray(jax.jit(filters.sobel_dy)(img))
    assert got.dtype == np.int16
    np.testing.assert_array_equal(got, ref.astype(np.int64))


def test_sobel_dy_float(rng):
    img = rng.random((25, 31)).astype(np.float32) * 100
    ref = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    np.testing.assert_allclose(np.asarray(filters.sobel_dy(img)), ref, atol=1e-3)


class TestBoxMeanChecks(KernelChecks):
    def make_args(self, rng):
        return (rng.integers(0, 256, (30, 40)).astype(np.uint8),)
    kernel = staticmethod(functools.partial(filters.box_mean, size=7))


class TestBoxSumBoolChecks(KernelChecks):
    def make_args(self, rng):
        return (rng.random((30, 40)) < 0.5,)
    kernel = staticmethod(functools.partial(filters.box_sum, size=(5, 9)))


class TestSobelChecks(KernelChecks):
    def make_args(self, rng):
        return (rng.random((30, 40)).astype(np.float32),)
    kernel = staticmethod(filters.sobel_dy)
