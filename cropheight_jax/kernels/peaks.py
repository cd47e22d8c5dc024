"""Peak detection on height contours: the ±L local-maximum rule and fixed-size packing.

Conventions (every function here):
  * Signals are float arrays whose LAST axis is the sample axis (leading axes
    are batch axes); ``NaN`` = missing sample.
  * A peak at ``i`` is a finite sample strictly larger than every finite
    sample in ``[i - L, i - 1]`` and ``[i + 1, i + L]`` (missing neighbours are
    ignored); with ``plateaus=True`` it need only be not smaller than those on
    the right, so a flat top counts once, at its first sample. Samples closer
    than ``L`` to the first or last finite sample are ignored ("the ends"), so
    with no missing samples the candidates are exactly ``L <= i < K - L`` as in
    the paper, i.e. ``scipy.signal.argrelmax(x, order=L)`` restricted to that
    range.
  * Sliding maxima use log2 doubling of shifted maxima; the pad identity is
    ``-inf`` of the signal's float dtype.
"""
from __future__ import annotations

import jax.numpy as jnp

#: Half window L of the paper's peak rule (samples = image columns).
PAPER_PEAK_HALF_WINDOW = 20


def shift_forward(x: jnp.ndarray, k: int, fill) -> jnp.ndarray:
    """y[i] = x[i + k] along the last axis (``fill`` past the end); k >= 0 static."""
    if k == 0:
        return x
    n = x.shape[-1]
    if k >= n:
        return jnp.full_like(x, fill)
    pad = [(0, 0)] * (x.ndim - 1) + [(0, k)]
    return jnp.pad(x[..., k:], pad, constant_values=fill)


def shift_back(x: jnp.ndarray, k: int, fill) -> jnp.ndarray:
    """y[i] = x[i - k] along the last axis (``fill`` before the start); k >= 0 static."""
    if k == 0:
        return x
    n = x.shape[-1]
    if k >= n:
        return jnp.full_like(x, fill)
    pad = [(0, 0)] * (x.ndim - 1) + [(k, 0)]
    return jnp.pad(x[..., :n - k], pad, constant_values=fill)


def sliding_max_forward(x: jnp.ndarray, *, length: int) -> jnp.ndarray:
    """Forward running maximum ``y[i] = max(x[i : i + length])`` (log2 doubling).

    Args:
      x: (..., K) float, no NaN (use ``-inf`` for missing).
      length: window length >= 1 (static).

    Returns:
      (..., K) same dtype; windows running past the end use ``-inf``.
    """
    if length < 1:
        raise ValueError("length must be >= 1")
    fill = -jnp.inf
    m = x
    p = 1
    while 2 * p <= length:
        m = jnp.maximum(m, shift_forward(m, p, fill))
        p *= 2
    if p == length:
        return m
    return jnp.maximum(m, shift_forward(m, length - p, fill))


def local_peaks(x: jnp.ndarray, *, half_window: int = PAPER_PEAK_HALF_WINDOW,
                plateaus: bool = False) -> jnp.ndarray:
    """Samples larger than all their ±L neighbours, the ends ignored.

    Args:
      x: (..., K) float signal, NaN = missing.
      half_window: L (samples), >= 1.
      plateaus: if True, a flat top counts once, at its first sample: the
        sample must be larger than its L left neighbours and not smaller than
        its L right ones. False (the paper's rule): strictly larger than all.

    Returns:
      (..., K) bool peak mask.

    References:
      Jin et al., "Top Down Approach to Height Histogram Estimation of Biomass
      Sorghum in the Field", Electronic Imaging 2018 (peaks larger than their
      L = 20 neighbours on each side).
    """
    L = int(half_window)
    if L < 1:
        raise ValueError("half_window must be >= 1")
    x = jnp.asarray(x)
    finite = ~jnp.isnan(x)
    xf = jnp.where(finite, x, -jnp.inf)
    m = sliding_max_forward(xf, length=L)
    right = shift_forward(m, 1, -jnp.inf)        # max x[i+1 .. i+L]
    left = shift_back(m, L, -jnp.inf)        # max x[i-L .. i-1]
    k = x.shape[-1]
    idx = jnp.arange(k)
    first = jnp.min(jnp.where(finite, idx, k), axis=-1, keepdims=True)
    last = jnp.max(jnp.where(finite, idx, -1), axis=-1, keepdims=True)
    inside = (idx >= first + L) & (idx <= last - L)
    if plateaus:
        return finite & inside & (xf > left) & (xf >= right)
    return finite & inside & (xf > jnp.maximum(left, right))


def pack_peaks(mask: jnp.ndarray, values: jnp.ndarray, positions: jnp.ndarray, *,
               max_peaks: int) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Packs the peaks of a mask into fixed-size, NaN-padded arrays (in sample order).

    Args:
      mask: (K,) bool peak mask.
      values: (K,) float value at each sample (e.g. the median-filtered height).
      positions: (K,) float position of each sample (e.g. metres along the row).
      max_peaks: P, the fixed output length; peaks beyond P are dropped.

    Returns:
      (value (P,), position (P,), count ()) where count (int32) is the number of
      peaks in the mask (may exceed P).
    """
    mask = jnp.asarray(mask)
    slot = jnp.cumsum(mask.astype(jnp.int32)) - 1
    target = jnp.where(mask & (slot < max_peaks), slot, max_peaks)
    nan = jnp.asarray(jnp.nan, values.dtype)
    v = jnp.full((max_peaks,), nan, values.dtype).at[target].set(values, mode="drop")
    p = jnp.full((max_peaks,), jnp.nan, positions.dtype).at[target].set(positions, mode="drop")
    return v, p, jnp.sum(mask.astype(jnp.int32))
