"""1-D signal kernels for height contours: median filter, Hamming and triangular smoothing.

Conventions (every function here):
  * Signals are float arrays whose LAST axis is the sample axis; any leading
    axes are batch axes (no vmap needed, but vmap works too).
  * ``NaN`` marks a missing sample (a column with no measurement). Filters treat
    missing samples as absent from the window (not as zero, not as sentinel
    heights) and return ``NaN`` where the input sample itself is missing, so a
    filter never invents data.
  * Windows are centred, of odd length ``size``; at the ends the window is
    truncated (``edge="truncate"``, i.e. samples beyond the ends are missing) or,
    for the median, padded with zeros (``edge="zero"``, the convention of
    :func:`scipy.signal.medfilt`).

All loops below run over the (static, small) window taps, never over samples.
"""
from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

#: Median filter length of the paper (samples).
PAPER_MEDIAN_SIZE = 11


@functools.lru_cache(maxsize=None)
def sorting_network(n: int) -> tuple[tuple[int, int], ...]:
    """Comparator pairs (i, j), i < j, of Batcher's odd-even merge sort for ``n`` inputs.

    Built for the next power of two and pruned: inputs past ``n`` are taken as
    +inf, so any comparator touching them is a no-op and is dropped.

    Args:
      n: number of inputs (>= 1).

    Returns:
      Tuple of comparators; applying ``(min, max)`` to each pair in order sorts
      the inputs ascending.

    References:
      K. E. Batcher, "Sorting networks and their applications", AFIPS 1968.
    """
    if n < 1:
        raise ValueError("n must be >= 1")
    p = 1
    while p < n:
        p *= 2
    pairs: list[tuple[int, int]] = []
    t = 1
    while t < p:
        k = t
        while k >= 1:
            j = k % t
            while j < p - k:
                for i in range(min(k, p - j - k)):
                    a, b = i + j, i + j + k
                    if (a // (t * 2)) == (b // (t * 2)) and b < n:
                        pairs.append((a, b))
                j += 2 * k
            k //= 2
        t *= 2
    return tuple(pairs)


def _sort_taps(taps: list) -> list:
    """Sorts a list of equally shaped arrays elementwise with the sorting network."""
    taps = list(taps)
    for i, j in sorting_network(len(taps)):
        lo = jnp.minimum(taps[i], taps[j])
        hi = jnp.maximum(taps[i], taps[j])
        taps[i], taps[j] = lo, hi
    return taps


def _shifted_taps(x: jnp.ndarray, size: int, pad_value) -> list:
    """The ``size`` centred shifted copies of ``x`` along the last axis (static slices)."""
    r = size // 2
    pad = [(0, 0)] * (x.ndim - 1) + [(r, r)]
    xp = jnp.pad(x, pad, constant_values=pad_value)
    n = x.shape[-1]
    return [xp[..., k:k + n] for k in range(size)]


def median_filter(x: jnp.ndarray, *, size: int = PAPER_MEDIAN_SIZE,
                  edge: str = "truncate") -> jnp.ndarray:
    """NaN-aware running median; JAX implementation of :func:`scipy.signal.medfilt`.

    The window's finite samples are sorted with a sorting network (min/max
    exchanges on shifted copies) and the median of the ``n`` finite ones is
    read out (mean of the two middle values when ``n`` is even, as
    :func:`numpy.nanmedian`). With no missing samples and ``edge="zero"`` this
    equals ``scipy.signal.medfilt(x, size)``; away from the ends it equals
    ``scipy.ndimage.median_filter(x, size)``.

    Args:
      x: (..., K) float signal, NaN = missing.
      size: odd window length (paper: 11).
      edge: ``"truncate"`` (window truncated at the ends) or ``"zero"`` (zero padding).

    Returns:
      (..., K) same dtype; NaN where ``x`` is NaN.

    References:
      Jin et al., "Top Down Approach to Height Histogram Estimation of Biomass
      Sorghum in the Field", Electronic Imaging 2018 (11-sample median filter).
    """
    if size < 1 or size % 2 == 0:
        raise ValueError("size must be a positive odd integer")
    if edge not in ("truncate", "zero"):
        raise ValueError("edge must be 'truncate' or 'zero'")
    x = jnp.asarray(x)
    pad_value = jnp.nan if edge == "truncate" else 0.0
    taps = _shifted_taps(x, size, pad_value)
    inf = jnp.asarray(jnp.inf, x.dtype)
    n = sum((~jnp.isnan(t)).astype(jnp.int32) for t in taps)
    taps = _sort_taps([jnp.where(jnp.isnan(t), inf, t) for t in taps])
    i_lo = jnp.maximum(n - 1, 0) // 2
    i_hi = n // 2
    lo = taps[0]
    hi = taps[0]
    for k in range(1, size):
        lo = jnp.where(i_lo == k, taps[k], lo)
        hi = jnp.where(i_hi == k, taps[k], hi)
    med = 0.5 * (lo + hi)
    return jnp.where(jnp.isnan(x) | (n == 0), jnp.asarray(jnp.nan, x.dtype), med)


def hamming_weights(size: int) -> np.ndarray:
    """The Hamming window of ``size`` taps (float64), as :func:`numpy.hamming`."""
    if size < 1:
        raise ValueError("size must be >= 1")
    return np.hamming(size) if size > 1 else np.ones(1)


def hamming_smooth(x: jnp.ndarray, *, size: int) -> jnp.ndarray:
    """NaN-aware smoothing with a normalised Hamming window (normalised convolution).

    ``y[i] = sum_k w[k] x[i+k-r] / sum_k w[k]`` over the finite samples of the
    window (truncated at the ends), which equals
    ``numpy.convolve(x, w / w.sum(), "same")`` away from the ends when nothing is
    missing.

    Args:
      x: (..., K) float signal, NaN = missing.
      size: odd window length in samples.

    Returns:
      (..., K) same dtype; NaN where ``x`` is NaN.

    References:
      Jin et al. 2018 (Hamming-window smoothing of the median-filtered contour).
    """
    if size < 1 or size % 2 == 0:
        raise ValueError("size must be a positive odd integer")
    x = jnp.asarray(x)
    w = hamming_weights(size)
    taps = _shifted_taps(x, size, jnp.nan)
    num = jnp.zeros_like(x)
    den = jnp.zeros_like(x)
    for k, t in enumerate(taps):
        ok = ~jnp.isnan(t)
        num = num + jnp.where(ok, t, 0.0) * float(w[k])
        den = den + ok.astype(x.dtype) * float(w[k])
    out = num / jnp.where(den > 0, den, 1.0)
    return jnp.where(jnp.isnan(x), jnp.asarray(jnp.nan, x.dtype), out)


def triangle_smooth(counts: jnp.ndarray, *, half: int) -> jnp.ndarray:
    """Triangular smoothing of counts (weights ``half + 1 - |k|``, not normalised).

    ``y[i] = sum_{|k| <= half} (half + 1 - |k|) counts[i + k]``, zero beyond the
    ends: for histograms and densities, which have no missing samples. Taps are
    summed in the order ``k = -half .. half``.

    Args:
      counts: (..., K) float counts.
      half: half-width in samples (static); 0 = identity.

    Returns:
      (..., K) same dtype.
    """
    if half <= 0:
        return counts
    n = counts.shape[-1]
    cp = jnp.pad(counts, [(0, 0)] * (counts.ndim - 1) + [(half, half)])
    out = jnp.zeros_like(counts)
    for k in range(-half, half + 1):
        out = out + (half + 1 - abs(k)) * cp[..., half + k:half + k + n]
    return out
