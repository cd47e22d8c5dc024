"""Gaussian pyramid vs ``cv2.pyrDown``.

Tolerances: uint8 output exact (integer 5x5 binomial sums, round half up,
BORDER_REFLECT_101), for even and odd sizes and multi-level pyramids; row
mapping exact in float32.
"""
from __future__ import annotations

import functools

import cv2
import jax
import numpy as np
import pytest

from cropheight_jax.kernels import pyramid
from tests.kernels.kernel_base import KernelChecks


@pytest.mark.parametrize("shape", [(37, 53, 3), (36, 52, 3), (5, 7), (6, 9, 3), (3, 3), (64, 48)])
def test_pyr_down_matches_cv2(shape, rng):
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    ref = cv2.pyrDown(img)
    got = np.asarray(jax.jit(pyramid.pyr_down)(img))
    assert got.shape == ref.shape
    np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("levels", [0, 1, 2, 3])
def test_levels_match_cv2(levels, rng):
    img = rng.integers(0, 256, (90, 70, 3), dtype=np.uint8)
    ref = img
    for _ in range(levels):
        ref = cv2.pyrDown(ref)
    planes = np.moveaxis(img, -1, 0)
    got = np.moveaxis(np.asarray(pyramid.pyr_down_levels(planes, levels=levels)), 0, -1)
    np.testing.assert_array_equal(got, ref)
    assert got.shape[:2] == pyramid.pyr_shape(img.shape[:2], levels=levels)


def test_rows_mapping_step_edge():
    """A horizontal step is found at the same full-resolution row, to within the level's rounding."""
    for k in range(40, 48):
        img = np.zeros((96, 24), np.uint8)
        img[k:] = 255
        for levels in (1, 2):
            small = img
            for _ in range(levels):
                small = cv2.pyrDown(small)
            first = int(np.argmax(small[:, 2] >= 128))
            full = float(pyramid.rows_to_full(first, levels=levels))
            assert abs(full - k) <= 2 ** (levels - 1)
            np.testing.assert_allclose(pyramid.rows_from_full(full, levels=levels), first)


class TestPyrDownChecks(KernelChecks):
    def make_args(self, rng):
        return (rng.integers(0, 256, (21, 34, 3), dtype=np.uint8),)
    kernel = staticmethod(pyramid.pyr_down)


class TestPyrLevelsChecks(KernelChecks):
    def make_args(self, rng):
        return (rng.integers(0, 256, (3, 41, 30), dtype=np.uint8),)
    kernel = staticmethod(functools.partial(pyramid.pyr_down_levels, levels=2))


@pytest.mark.parametrize("shape, levels", [
    (s, lv) for s in [(37, 53, 3), (36, 52, 3), (5, 7, 3), (3, 3, 3), (4, 4, 3), (9, 13, 3),
                      (10, 10, 3), (120, 200, 3)]
    for lv in (0, 1, 2) if lv < 2 or min(s[:2]) >= 5])
def test_every_second_matches_cv2(shape, levels, rng):
    """The last level computed at the kept pixels only equals cv2.pyrDown's every second pixel."""
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    ref = img
    for _ in range(levels):
        ref = cv2.pyrDown(ref)
    ref = ref[::2, ::2]
    got = np.asarray(jax.jit(functools.partial(pyramid.pyr_down_levels_every_second,
                                               levels=levels, channels_last=True))(img))
    assert got.shape == ref.shape
    np.testing.assert_array_equal(got, ref)
    planes = np.moveaxis(img, -1, 0)
    got_p = np.asarray(pyramid.pyr_down_levels_every_second(planes, levels=levels))
    np.testing.assert_array_equal(np.moveaxis(got_p, 0, -1), ref)


class TestPyrEverySecondChecks(KernelChecks):
    def make_args(self, rng):
        return (rng.integers(0, 256, (23, 38, 3), dtype=np.uint8),)
    kernel = staticmethod(functools.partial(pyramid.pyr_down_levels_every_second, levels=1,
                                            channels_last=True))
