"""Registration of consecutive height contours and stitching into a global contour.

Conventions (every function here):
  * Contours are (K,) float arrays on a common sample grid (image columns or a
    metric grid along the row), ``NaN`` = missing sample.
  * Shift convention: ``shift = s`` means ``cur[i - s] ~ prev[i]``, i.e. a feature
    moves by ``-s`` samples from the previous frame to the current one; ``s`` is
    the camera's displacement along the row in samples (positive = travel
    towards +X). The global position of sample ``i`` of frame ``f`` is
    ``i + offset[f]`` with ``offset`` the cumulative sum of the shifts.
  * Losses are masked L1 losses: the mean absolute difference over the samples
    where both contours are finite; a candidate with too few such samples has
    loss ``+inf``. All candidate shifts are evaluated at once (``vmap`` over
    :func:`jax.lax.dynamic_slice` starts), never in a Python loop.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from cropheight_jax.kernels import signal1d
from cropheight_jax.kernels.peaks import shift_back, shift_forward, sliding_max_forward


def shift_losses(prev: jnp.ndarray, cur: jnp.ndarray, *, max_shift: int, middle_start: int,
                 middle_len: int, min_overlap: int = 1) -> jnp.ndarray:
    """Masked L1 loss of every candidate shift ``s = -max_shift .. max_shift``.

    ``loss[s + max_shift] = mean_i |prev[i] - cur[i - s]|`` over the middle range
    ``middle_start <= i < middle_start + middle_len`` where both are finite.

    Args:
      prev: (K,) float, the previous contour.
      cur: (K,) float, the current contour.
      max_shift: S, largest |shift| searched (samples, static).
      middle_start, middle_len: the compared range of ``prev`` (static).
      min_overlap: fewest finite pairs for a candidate to count (else ``+inf``).

    Returns:
      (2S+1,) float losses, ``+inf`` where the overlap is too small.
    """
    S = int(max_shift)
    M = int(middle_len)
    k = cur.shape[-1]
    if not (0 <= middle_start and middle_start + M <= k and M >= 1 and S >= 0):
        raise ValueError("middle range must lie inside the contour and max_shift >= 0")
    ref = jax.lax.slice_in_dim(prev, middle_start, middle_start + M)
    cur_pad = jnp.pad(cur, (S, S), constant_values=jnp.nan)
    shifts = jnp.arange(-S, S + 1)
    starts = middle_start - shifts + S

    def window(start):
        return jax.lax.dynamic_slice(cur_pad, (start,), (M,))

    win = jax.vmap(window)(starts)                      # (2S+1, M)
    ok = ~jnp.isnan(win) & ~jnp.isnan(ref)[None, :]
    d = jnp.where(ok, jnp.abs(win - ref[None, :]), 0.0)
    n = jnp.sum(ok, axis=-1)
    loss = jnp.sum(d, axis=-1) / jnp.maximum(n, 1).astype(d.dtype)
    return jnp.where(n >= min_overlap, loss, jnp.asarray(jnp.inf, d.dtype))


def shift_search(prev: jnp.ndarray, cur: jnp.ndarray, *, max_shift: int, middle_start: int,
                 middle_len: int, min_overlap: int = 1,
                 subsample: bool = True) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The shift between two contours minimising the masked L1 loss over the middle range.

    The integer minimum of :func:`shift_losses` (the smallest |shift| wins ties
    of the first occurrence in ``-S .. S`` order), optionally refined to a
    fraction of a sample by the equiangular (V-shaped) fit suited to L1 losses.

    Args:
      prev, cur: (K,) float contours, NaN = missing.
      max_shift, middle_start, middle_len, min_overlap: see :func:`shift_losses`.
      subsample: refine to sub-sample precision (result within ±0.5 of the integer).

    Returns:
      (shift (), loss ()) float: the shift in samples (NaN when no candidate has
      enough overlap) and its integer-minimum loss (``+inf`` then).

    References:
      Jin et al. 2018 (registration of consecutive contours by the shift of
      least L1 loss); Shimizu & Okutomi 2005 (equiangular sub-pixel fit).
    """
    loss = shift_losses(prev, cur, max_shift=max_shift, middle_start=middle_start,
                        middle_len=middle_len, min_overlap=min_overlap)
    S = int(max_shift)
    j = jnp.argmin(loss)
    best = loss[j]
    found = jnp.isfinite(best)
    shift = (j - S).astype(loss.dtype)
    if subsample and S > 0:
        lm = loss[jnp.maximum(j - 1, 0)]
        lp = loss[jnp.minimum(j + 1, 2 * S)]
        interior = (j > 0) & (j < 2 * S) & jnp.isfinite(lm) & jnp.isfinite(lp)
        den = 2.0 * (jnp.maximum(lm, lp) - best)
        delta = jnp.where(interior & (den > 0), (lm - lp) / jnp.where(den > 0, den, 1.0), 0.0)
        shift = shift + jnp.clip(delta, -0.5, 0.5)
    return jnp.where(found, shift, jnp.nan), best


def stitch(values: jnp.ndarray, start: jnp.ndarray, *, length: int) -> tuple[jnp.ndarray,
                                                                              jnp.ndarray]:
    """Averages contours placed at integer offsets into one global contour.

    Sample ``k`` of contour ``f`` lands on global sample ``start[f] + k``;
    overlapping finite samples are averaged; samples falling outside
    ``[0, length)`` are dropped.

    Args:
      values: (F, K) float contours, NaN = missing (a whole NaN row contributes nothing).
      start: (F,) int32 global index of each contour's sample 0.
      length: G, global contour length (static).

    Returns:
      (mean (G,) float, NaN where nothing landed; count (G,) int32 of finite samples).
    """
    f, k = values.shape
    idx = start[:, None] + jnp.arange(k)[None, :]
    ok = ~jnp.isnan(values)
    idx = jnp.where(ok & (idx >= 0) & (idx < length), idx, length).reshape(-1)
    s = jnp.zeros((length,), values.dtype).at[idx].add(
        jnp.where(ok, values, 0.0).reshape(-1), mode="drop")
    n = jnp.zeros((length,), jnp.int32).at[idx].add(ok.reshape(-1).astype(jnp.int32),
                                                    mode="drop")
    mean = jnp.where(n > 0, s / jnp.maximum(n, 1).astype(values.dtype), jnp.nan)
    return mean, n


def cluster_peaks(pos: jnp.ndarray, height: jnp.ndarray, valid: jnp.ndarray,
                  coverage: jnp.ndarray, *, radius: int, min_support: float,
                  length: int) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Clusters registered peaks of many frames into plants (one cluster = one plant).

    Peaks are binned on the global grid; the density (triangular kernel of
    half-width ``max(radius // 2, 1)``) has its cluster centres at local maxima
    at least ``radius`` apart (the leftmost sample of a plateau). Each peak joins
    the nearest centre within ``radius`` samples; a cluster is kept when its
    peaks number at least ``min_support`` times the frames that saw its centre
    (``coverage``). The height of a cluster is the median of its peaks' heights
    (mean of the middle two for an even count), its position their mean.

    Args:
      pos: (N,) float registered peak positions in global samples (NaN = none).
      height: (N,) float peak heights.
      valid: (N,) bool which entries are peaks.
      coverage: (G,) int frames with a finite sample at each global sample.
      radius: cluster radius in samples (static, >= 1).
      min_support: fraction of covering frames a cluster needs, in [0, 1].
      length: G (static).

    Returns:
      (is_plant (G,) bool at cluster centres, height (G,) float, position (G,)
      float mean global position, support (G,) float), NaN where not a plant.
    """
    G = int(length)
    R = int(radius)
    if R < 1:
        raise ValueError("radius must be >= 1")
    ok = valid & ~jnp.isnan(pos) & ~jnp.isnan(height)
    b = jnp.round(jnp.where(ok, pos, -1.0))
    ok = ok & (b >= 0) & (b < G)
    bi = jnp.where(ok, b, G).astype(jnp.int32)
    c = jnp.zeros((G,), jnp.int32).at[bi].add(1, mode="drop")
    dens = signal1d.triangle_smooth(c.astype(jnp.float32), half=max(R // 2, 1))
    # local maxima at least R apart, as peaks.local_peaks finds them
    m = sliding_max_forward(dens, length=R)
    right = shift_forward(m, 1, -jnp.inf)        # max dens[i+1 .. i+R]
    left = shift_back(m, R, -jnp.inf)            # max dens[i-R .. i-1]
    centre = (dens > 0) & (dens > left) & (dens >= right)
    # nearest centre of every global sample, left and right
    g = jnp.arange(G, dtype=jnp.int32)
    lc = jax.lax.cummax(jnp.where(centre, g, -1), axis=0)
    rc = jax.lax.cummin(jnp.where(centre, g, G), axis=0, reverse=True)
    bc = jnp.clip(bi, 0, G - 1)
    cl, cr = lc[bc], rc[bc]
    dl = jnp.where(cl >= 0, pos - cl, jnp.inf)
    dr = jnp.where(cr < G, cr - pos, jnp.inf)
    pick = jnp.where(dl <= dr, cl, cr)
    dist = jnp.minimum(dl, dr)
    cid = jnp.where(ok & (dist <= R), pick, G).astype(jnp.int32)
    # median height per cluster: sort by height, then stably by cluster id
    o1 = jnp.argsort(jnp.where(ok, height, jnp.inf), stable=True)
    o2 = jnp.argsort(cid[o1], stable=True)
    order = o1[o2]
    hs = height[order]
    n = jnp.zeros((G + 1,), jnp.int32).at[cid].add(1)[:G]
    first = jnp.cumsum(n) - n
    last = hs.shape[0] - 1
    lo = hs[jnp.clip(first + jnp.maximum(n - 1, 0) // 2, 0, last)]
    hi = hs[jnp.clip(first + n // 2, 0, last)]
    psum = jnp.zeros((G + 1,), jnp.float32).at[cid].add(jnp.where(ok, pos, 0.0))[:G]
    support = n.astype(jnp.float32) / jnp.maximum(coverage, 1).astype(jnp.float32)
    plant = centre & (n > 0) & (coverage > 0) & (support >= min_support)
    nan = jnp.float32(jnp.nan)
    return (plant, jnp.where(plant, 0.5 * (lo + hi), nan),
            jnp.where(plant, psum / jnp.maximum(n, 1).astype(jnp.float32), nan),
            jnp.where(plant, support, nan))
