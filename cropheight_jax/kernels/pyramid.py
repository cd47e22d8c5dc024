"""Gaussian-pyramid downsampling (the paper's image-pyramid stage) and the
mapping of rows found at a pyramid level back to full resolution.

Value conventions:

* Images are uint8, ``(H, W)`` or ``(H, W, C)`` for :func:`pyr_down` (as
  ``cv2.pyrDown``), planes ``(..., H, W)`` for :func:`pyr_down_planes`;
  :func:`pyr_down_levels` takes either (``channels_last``). Interleaved
  frames are reduced in place: splitting channels first costs a transpose
  of the full-resolution frame.
* One level convolves with the 5x5 Gaussian ``[1 4 6 4 1]^T [1 4 6 4 1] / 256``
  (border ``BORDER_REFLECT_101``) and keeps the even rows and columns; the
  output has ``((H + 1) // 2, (W + 1) // 2)`` pixels. The sums are exact in
  uint16 (at most ``255 * 256 + 128``) and rounded half up as OpenCV does, so
  the result is bit-exact against ``cv2.pyrDown``.
* Rows: pixel centres are at integer coordinates. Level-``L`` pixel ``i`` is
  centred on full-resolution row ``2**L * i``; a boundary reported as "first
  row" ``k`` (edge at ``k - 0.5``) maps to full-resolution first row
  ``2**L * (k - 0.5) + 0.5``.
"""
from __future__ import annotations

import jax.numpy as jnp
from jax import lax

#: 1-D binomial taps of the 5x5 Gaussian (sum 16 per axis, 256 in 2-D).
GAUSS5_TAPS = (1, 4, 6, 4, 1)
#: Rounding offset and shift of the 2-D sum (``(sum + 128) >> 8``).
GAUSS5_ROUND = 128
GAUSS5_SHIFT = 8


def _reduce_axis(x, axis: int):
    """5-tap binomial sum along ``axis`` at even positions (uint16, reflect-101 border).

    The padded axis is split into (pairs, 2) by a reshape, so the even and odd
    samples are contiguous slices (no strided access).
    """
    n = x.shape[axis]
    m = (n + 1) // 2
    pad = [(0, 0)] * x.ndim
    pad[axis] = (2, 2 + (2 * m - n))  # padded length 2m + 4
    p = jnp.pad(x, pad, mode="reflect")
    shape = list(p.shape)
    shape[axis:axis + 1] = [m + 2, 2]
    q = p.reshape(shape)
    even = lax.index_in_dim(q, 0, axis + 1, keepdims=False)   # padded rows 0, 2, 4, ...
    odd = lax.index_in_dim(q, 1, axis + 1, keepdims=False)    # padded rows 1, 3, 5, ...
    e = lambda k: lax.slice_in_dim(even, k, k + m, axis=axis)
    o = lambda k: lax.slice_in_dim(odd, k, k + m, axis=axis)
    w0, w1, w2, _, _ = GAUSS5_TAPS
    return (e(0) + e(2)) * jnp.uint16(w0) + (o(0) + o(1)) * jnp.uint16(w1) + e(1) * jnp.uint16(w2)


def _reduce_axis_every_second(x, axis: int):
    """:func:`_reduce_axis` at every second of its output positions (uint16).

    Output ``j`` is the 5-tap sum centred on input ``4 j``: the padded axis
    (reflect-101, 2 in front) is split into (groups, 4) by a reshape, so only a
    quarter of the positions are summed and no strided access is needed.
    """
    n = x.shape[axis]
    m2 = ((n + 1) // 2 + 1) // 2
    need = 4 * (m2 + 1)                     # taps of output j: padded 4j .. 4j + 4
    right = min(2, n - 1)                   # reflect-101 as _reduce_axis pads it
    pad = [(0, 0)] * x.ndim
    pad[axis] = (2, right)
    p = jnp.pad(x, pad, mode="reflect")
    extra = need - p.shape[axis]
    if extra > 0:                           # never read by an output's taps
        pad = [(0, 0)] * x.ndim
        pad[axis] = (0, extra)
        p = jnp.pad(p, pad)
    else:
        p = lax.slice_in_dim(p, 0, need, axis=axis)
    shape = list(p.shape)
    shape[axis:axis + 1] = [m2 + 1, 4]
    q = p.reshape(shape)
    tap = lambda r, k: lax.slice_in_dim(lax.index_in_dim(q, r, axis + 1, keepdims=False),
                                        k, k + m2, axis=axis)
    w0, w1, w2, _, _ = GAUSS5_TAPS
    return ((tap(0, 0) + tap(0, 1)) * jnp.uint16(w0) + (tap(1, 0) + tap(3, 0)) * jnp.uint16(w1)
            + tap(2, 0) * jnp.uint16(w2))


def _pyr_down_axes(x, ay: int, ax: int):
    x = _reduce_axis(x.astype(jnp.uint16), ay)
    x = _reduce_axis(x, ax)
    return ((x + jnp.uint16(GAUSS5_ROUND)) >> GAUSS5_SHIFT).astype(jnp.uint8)


def pyr_down_planes(planes):
    """JAX implementation of :func:`cv2.pyrDown` on planes (one pyramid level).

    Args:
      planes: ``(..., H, W)`` uint8, H and W >= 3.

    Returns:
      ``(..., (H + 1) // 2, (W + 1) // 2)`` uint8, bit-exact vs OpenCV.
    """
    return _pyr_down_axes(planes, planes.ndim - 2, planes.ndim - 1)


def pyr_down(img):
    """JAX implementation of :func:`cv2.pyrDown` (default size and border).

    Works on the interleaved layout directly (no channel transpose).

    Args:
      img: ``(H, W)`` or ``(H, W, C)`` uint8, H and W >= 3.

    Returns:
      ``((H + 1) // 2, (W + 1) // 2[, C])`` uint8, bit-exact vs OpenCV.
    """
    return _pyr_down_axes(img, 0, 1)


def pyr_down_levels(planes, *, levels: int, channels_last: bool = False):
    """``levels`` successive pyramid levels (0 returns the input).

    Args:
      planes: ``(..., H, W)`` uint8, or ``(..., H, W, C)`` with ``channels_last``.
      levels: number of pyramid levels, >= 0.
      channels_last: the last axis holds channels (interleaved frames).

    Returns:
      uint8 of the same layout with ``(h, w) = pyr_shape((H, W), levels=levels)``.
    """
    ay, ax = (planes.ndim - 3, planes.ndim - 2) if channels_last else (planes.ndim - 2, planes.ndim - 1)
    for _ in range(levels):
        planes = _pyr_down_axes(planes, ay, ax)
    return planes


def pyr_down_levels_every_second(planes, *, levels: int, channels_last: bool = False):
    """``pyr_down_levels(planes, levels=levels)`` at every second row and column.

    Bit-exact against ``pyr_down_levels(...)[..., ::2, ::2]`` (``[..., ::2, ::2, :]``
    with ``channels_last``), with the last level computed only at the kept pixels
    (a quarter of its sums).

    Args:
      planes: ``(..., H, W)`` uint8, or ``(..., H, W, C)`` with ``channels_last``;
        H and W >= 3.
      levels: number of pyramid levels, >= 0.
      channels_last: the last axis holds channels (interleaved frames).

    Returns:
      uint8 of the same layout, ``((h + 1) // 2, (w + 1) // 2)`` pixels for
      ``(h, w) = pyr_shape((H, W), levels=levels)``.
    """
    ay, ax = (planes.ndim - 3, planes.ndim - 2) if channels_last else (planes.ndim - 2, planes.ndim - 1)
    if levels == 0:
        return lax.slice_in_dim(lax.slice_in_dim(planes, 0, None, 2, axis=ay), 0, None, 2, axis=ax)
    planes = pyr_down_levels(planes, levels=levels - 1, channels_last=channels_last)
    x = _reduce_axis_every_second(planes.astype(jnp.uint16), ay)
    x = _reduce_axis_every_second(x, ax)
    return ((x + jnp.uint16(GAUSS5_ROUND)) >> GAUSS5_SHIFT).astype(jnp.uint8)


def pyr_shape(shape: tuple[int, int], *, levels: int) -> tuple[int, int]:
    """Shape ``(h, w)`` of a frame of ``shape = (H, W)`` after ``levels`` levels."""
    h, w = shape
    for _ in range(levels):
        h, w = (h + 1) // 2, (w + 1) // 2
    return h, w


def rows_to_full(rows, *, levels: int):
    """Maps "first row" positions at pyramid level ``levels`` to full resolution.

    Args:
      rows: float array (any shape), first-row positions (edge at ``row - 0.5``)
        at the pyramid level, fractional values allowed.
      levels: the pyramid level of ``rows``.

    Returns:
      float32 array of the same shape: ``2**levels * (rows - 0.5) + 0.5``.
    """
    scale = float(2 ** levels)
    return (scale * (jnp.asarray(rows, jnp.float32) - 0.5) + 0.5).astype(jnp.float32)


def rows_from_full(rows, *, levels: int):
    """Inverse of :func:`rows_to_full`: full-resolution first rows to level ``levels``."""
    scale = float(2 ** levels)
    return ((jnp.asarray(rows, jnp.float32) - 0.5) / scale + 0.5).astype(jnp.float32)
