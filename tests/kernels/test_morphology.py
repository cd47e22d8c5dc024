"""Dilation, erosion and closing with a rectangle vs ``cv2.dilate`` /
``cv2.erode`` / ``cv2.morphologyEx(MORPH_CLOSE)`` (``MORPH_RECT``, default
anchor and border). Tolerance: exact for every dtype (uint8, bool, float32).
"""
from __future__ import annotations

import functools

import cv2
import jax
import numpy as np
import pytest

from cropheight_jax.kernels import morphology
from tests.kernels.kernel_base import KernelChecks


def _kernel(size):
    sy, sx = (size, size) if isinstance(size, int) else size
    return cv2.getStructuringElement(cv2.MORPH_RECT, (sx, sy))


@pytest.mark.parametrize("size", [1, 2, 3, 5, 8, 15, (7, 3), (4, 9)])
@pytest.mark.parametrize("dtype", [np.uint8, np.float32, np.bool_])
def test_dilate_erode_match_cv2(size, dtype, rng):
    img = rng.integers(0, 256, (37, 45)).astype(np.uint8)
    if dtype is np.bool_:
        img = img > 200
    elif dtype is np.float32:
        img = img.astype(np.float32) / 7.0
    cv_in = img.astype(np.uint8) if dtype is np.bool_ else img
    k = _kernel(size)
    for name, ref in (("dilate", cv2.dilate(cv_in, k)), ("erode", cv2.erode(cv_in, k)),
                      ("close", cv2.morphologyEx(cv_in, cv2.MORPH_CLOSE, k))):
        got = np.asarray(jax.jit(functools.partial(getattr(morphology, name), size=size))(img))
        assert got.dtype == img.dtype, name
        np.testing.assert_array_equal(got.astype(ref.dtype), ref, err_msg=name)


def test_close_keeps_straight_edge_odd_size():
    m = np.zeros((40, 30), bool)
    m[17:] = True
    m[25:28, 5:9] = False  # a hole narrower than the square
    out = np.asarray(morphology.close(m, size=7))
    exp = np.zeros_like(m)
    exp[17:] = True
    np.testing.assert_array_equal(out, exp)


class TestDilateChecks(KernelChecks):
    def make_args(self, rng):
        return (rng.integers(0, 256, (30, 40)).astype(np.uint8),)
    kernel = staticmethod(functools.partial(morphology.dilate, size=9))


class TestCloseBoolChecks(KernelChecks):
    def make_args(self, rng):
        return (rng.random((30, 40)) < 0.6,)
    kernel = staticmethod(functools.partial(morphology.close, size=(5, 7)))
