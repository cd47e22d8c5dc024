"""Depth-image geometry: deprojection, robot frame, front-row selection, height contour.

Conventions (every function here, see SEASON_FORMAT.md "depth sessions"):
  * Images are planar (H, W) arrays, row ``v`` downwards, column ``u`` rightwards.
  * Depth is uint16 along the optical axis; ``0`` = no measurement. Every stage
    carries an explicit boolean ``valid`` mask; no-measurement pixels are kept
    out of all later stages by masks, never by sentinel heights.
  * Camera coordinates: x right, y up, z forward along the optical axis:
    ``x = (u - cx) z / fx``, ``y = -(v - cy) z / fy``, ``z = depth * depth_scale_m``.
  * Robot frame (metres): X along travel (parallel to x), Y up from the ground,
    Z horizontal towards the rows; with pitch θ below horizontal and mast height
    h: ``Y = h + y cos θ - z sin θ``, ``Z = y sin θ + z cos θ`` (for a camera rolled
    by ρ about its optical axis, x and y first turned level, :func:`to_robot_frame`).
  * Calibration values are traced scalars (no recompile per session); options
    that change shapes or control flow are static keyword arguments.
  * Column outputs are (W,) arrays, ``NaN`` where a column has no kept pixel.
"""
from __future__ import annotations

import math

import jax.numpy as jnp

from cropheight_jax.kernels import contours, morphology, signal1d

_F32 = jnp.float32


def camera_xy(z: jnp.ndarray, fx, fy, cx, cy) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Camera x, y of every pixel given its depth z (pinhole, y up).

    Args:
      z: (H, W) float32 depth along the optical axis (m).
      fx, fy, cx, cy: () float intrinsics in pixels.

    Returns:
      (x, y): (H, W) float32, ``x = (u - cx) z / fx``, ``y = -(v - cy) z / fy``.
    """
    h, w = z.shape[-2:]
    ku = (jnp.arange(w, dtype=_F32) - jnp.asarray(cx, _F32)) / jnp.asarray(fx, _F32)   # (W,)
    kv = -(jnp.arange(h, dtype=_F32) - jnp.asarray(cy, _F32)) / jnp.asarray(fy, _F32)  # (H,)
    return z * ku[None, :], z * kv[:, None]


def deproject(depth: jnp.ndarray, fx, fy, cx, cy, depth_scale_m) -> tuple[jnp.ndarray, ...]:
    """Pinhole deprojection of a depth image to camera coordinates (planar).

    JAX implementation of ``rs2_deproject_pixel_to_point`` for a distortion-free
    model, with y pointing up (SEASON_FORMAT convention).

    Args:
      depth: (H, W) uint16 depth units along the optical axis, 0 = none.
      fx, fy, cx, cy: () float intrinsics in pixels.
      depth_scale_m: () float metres per depth unit.

    Returns:
      (x, y, z, valid): three (H, W) float32 planes in metres and an (H, W) bool
      mask (depth > 0). Invalid pixels hold z = 0 (never read downstream).
    """
    valid = depth > 0
    z = depth.astype(_F32) * jnp.asarray(depth_scale_m, _F32)
    x, y = camera_xy(z, fx, fy, cx, cy)
    return x, y, z, valid


def to_robot_frame(x: jnp.ndarray, y: jnp.ndarray, z: jnp.ndarray, pitch_deg,
                   mast_height_m, roll_deg=0.0) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Camera coordinates to the robot frame (roll about the optical axis undone, then
    pitch about the x axis, then mast height).

    Args:
      x, y, z: (H, W) float32 camera coordinates (metres).
      pitch_deg: () float angle of the optical axis below horizontal (degrees).
      mast_height_m: () float height of the optical centre above ground.
      roll_deg: () float camera roll ρ about its optical axis (degrees, default 0): the
        level camera's ``x_l = x cos ρ - y sin ρ``, ``y_l = x sin ρ + y cos ρ``; a
        ground plane fitted in camera coordinates has ``ρ = atan2(n_x, n_y)``.

    Returns:
      (X, Y, Z): (H, W) float32; X along travel, Y height above ground, Z
      horizontal distance towards the rows.
    """
    r = jnp.deg2rad(jnp.asarray(roll_deg, _F32))
    cr, sr = jnp.cos(r), jnp.sin(r)
    x, y = x * cr - y * sr, x * sr + y * cr
    t = jnp.deg2rad(jnp.asarray(pitch_deg, _F32))
    c, s = jnp.cos(t), jnp.sin(t)
    h = jnp.asarray(mast_height_m, _F32)
    return x, h + y * c - z * s, y * s + z * c


def radial_image(Y: jnp.ndarray, Z: jnp.ndarray, mast_height_m) -> jnp.ndarray:
    """The radial image ``I_r = Z^2 + (h - Y)^2`` (squared distance in the Y-Z plane).

    Args:
      Y, Z: (H, W) float32 robot-frame planes.
      mast_height_m: () float h.

    Returns:
      (H, W) float32.

    References:
      Jin et al., "Top Down Approach to Height Histogram Estimation of Biomass
      Sorghum in the Field", Electronic Imaging 2018 (front-row filter).
    """
    d = jnp.asarray(mast_height_m, _F32) - Y
    return Z * Z + d * d


def front_row_radial(R: jnp.ndarray, Z: jnp.ndarray, valid: jnp.ndarray) -> jnp.ndarray:
    """The paper's front-row distance: mean Z of the per-column argmin of the radial image.

    Args:
      R: (H, W) float32 radial image.
      Z: (H, W) float32 horizontal distance.
      valid: (H, W) bool pixels to consider.

    Returns:
      () float32 Z_fr, NaN when no pixel is valid.
    """
    inf = jnp.asarray(jnp.inf, R.dtype)
    rmin = jnp.min(jnp.where(valid, R, inf), axis=0)                      # (W,)
    hit = valid & (R == rmin[None, :])
    zc = jnp.min(jnp.where(hit, Z, inf), axis=0)                          # (W,) Z at argmin
    ok = jnp.isfinite(zc)
    n = jnp.sum(ok)
    zsum = jnp.sum(jnp.where(ok, zc, 0.0))
    return jnp.where(n > 0, zsum / jnp.maximum(n, 1).astype(R.dtype), jnp.nan)


def prominences(h: jnp.ndarray) -> jnp.ndarray:
    """Topographic prominence of every sample of a short 1-D array.

    JAX implementation of :func:`scipy.signal.peak_prominences` evaluated at
    every sample: for sample i, each side's base is the minimum of ``h`` between
    i and the nearest strictly higher sample on that side (or the array's end);
    the prominence is ``h[i]`` minus the higher of the two bases. Quadratic in
    the length (an (n, n) mask): meant for histograms of ~100 bins.

    Args:
      h: (n,) float.

    Returns:
      (n,) float prominences (>= 0).
    """
    n = h.shape[0]
    i = jnp.arange(n)[:, None]
    j = jnp.arange(n)[None, :]
    higher = h[None, :] > h[:, None]                         # (i, j): h[j] > h[i]
    jl = jnp.max(jnp.where(higher & (j < i), j, -1), axis=1)  # nearest higher on the left
    jr = jnp.min(jnp.where(higher & (j > i), j, n), axis=1)   # ... and on the right
    inf = jnp.asarray(jnp.inf, h.dtype)
    left = jnp.min(jnp.where((j > jl[:, None]) & (j <= i), h[None, :], inf), axis=1)
    right = jnp.min(jnp.where((j >= i) & (j < jr[:, None]), h[None, :], inf), axis=1)
    return h - jnp.maximum(left, right)


def front_row_mode(Y: jnp.ndarray, Z: jnp.ndarray, valid: jnp.ndarray, *, bin_m: float,
                   z_max_m: float, ground_m: float, min_frac: float, min_prominence: float,
                   smooth_bins: int, stride: int = 1) -> jnp.ndarray:
    """Front-row distance as the nearest prominent mode of Z over above-ground pixels.

    A histogram of Z (bins of ``bin_m`` over ``[0, z_max_m)``) of the valid
    pixels higher than ``ground_m`` (sampled every ``stride`` rows and columns),
    smoothed with a triangular kernel of ``smooth_bins`` bins each side. A row
    shows as a mode (local maximum, plateaus count once) that stands out from
    the valleys around it: its prominence (see :func:`prominences`) is at
    least ``min_prominence`` of its height. Modes below ``min_frac`` of the
    highest one are ignored (stray pixels). The nearest such mode is the front
    row; the result is the centroid of the raw counts within ``smooth_bins``
    bins of it.

    Unlike :func:`front_row_radial`, a short front row in front of a taller
    (denser, closer-to-the-camera) row is still found: the taller row adds a
    farther, higher mode but does not move the nearest one, and the front row's
    mode stays prominent because the inter-row gap separates the two.

    Args:
      Y, Z: (H, W) float32 robot-frame height and horizontal distance.
      valid: (H, W) bool.
      bin_m, z_max_m: histogram bin width and range (static).
      ground_m: pixels at or below this height are ground (static).
      min_frac: least height of a mode relative to the highest one, in (0, 1].
      min_prominence: least prominence of a mode relative to its height, in [0, 1].
      smooth_bins: triangular smoothing half-width in bins.
      stride: pixel sub-sampling step (static), 1 = every pixel.

    Returns:
      () float32 Z_fr, NaN when no above-ground pixel is valid.
    """
    counts = z_histogram(Y, Z, valid, bin_m=bin_m, z_max_m=z_max_m, ground_m=ground_m,
                         stride=stride)
    return nearest_mode(counts, bin_m=bin_m, min_frac=min_frac, min_prominence=min_prominence,
                        smooth_bins=smooth_bins)


def z_histogram(Y: jnp.ndarray, Z: jnp.ndarray, valid: jnp.ndarray, *, bin_m: float,
                z_max_m: float, ground_m: float, stride: int = 1) -> jnp.ndarray:
    """Histogram of Z over the valid pixels higher than ``ground_m``.

    Args:
      Y, Z: (H, W) float32 robot-frame height and horizontal distance.
      valid: (H, W) bool.
      bin_m, z_max_m: bin width and range ``[0, z_max_m)`` (static).
      ground_m: pixels at or below this height are ground (static).
      stride: pixel sub-sampling step (static), 1 = every pixel.

    Returns:
      (nb,) float32 counts, ``nb = max(round(z_max_m / bin_m), 3)``; bin ``i``
      is ``[i bin_m, (i + 1) bin_m)``.
    """
    nb = max(int(round(z_max_m / bin_m)), 3)
    if stride > 1:
        Y, Z, valid = Y[::stride, ::stride], Z[::stride, ::stride], valid[::stride, ::stride]
    keep = valid & (Y > ground_m) & (Z >= 0) & (Z < nb * bin_m)
    b = jnp.clip(jnp.floor(Z / bin_m).astype(jnp.int32), 0, nb - 1)
    return _bin_counts(jnp.where(keep, b, nb).reshape(-1), nb)


def _bin_counts(b: jnp.ndarray, nb: int) -> jnp.ndarray:
    """(nb,) float32 counts of the int32 bin indices ``b`` in ``[0, nb]`` (``nb``: not
    counted): an integer scatter into one spare bin, cheaper on XLA's CPU backend than a
    float scatter that drops out-of-range indices (exact either way)."""
    return jnp.zeros((nb + 1,), jnp.int32).at[b].add(1, mode="promise_in_bounds")[:nb].astype(_F32)


#: Refinements of :func:`ground_level`'s fit, each to the pixels within ``refine_m`` of the
#: last (the first around the fullest bin's centre, which may lie half a bin off the ground).
GROUND_LEVEL_PASSES = 2
#: Ridge (m^2) on the spread of the ground pixels' Z in :func:`ground_level`'s slope: a
#: ground seen over a few cm of Z keeps its level and gets no slope.
GROUND_SLOPE_RIDGE_M2 = 0.05 ** 2


def ground_level(Y: jnp.ndarray, Z: jnp.ndarray, mask: jnp.ndarray, z_row, *, search_m: float,
                 bin_m: float, refine_m: float, stride: int = 1, min_layer_frac: float = 0.0,
                 layer_span_m: float = 0.0,
                 valley_frac: float = 0.5) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Height of the ground at ``Z = z_row`` from ``mask``'s pixels, relative to ``Y = 0``.

    The pixels of ``mask`` within ``search_m`` of ``Y = 0`` (every ``stride``-th row and
    column) are binned by height (``bin_m``) and each bin summed with its two neighbours.
    With ``min_layer_frac = 0`` the bin whose sum is largest (ties: the lowest) holds the
    ground, the densest layer near the plane (leaves and stalk bases spread over heights,
    the ground does not). With ``min_layer_frac > 0`` the lowest layer that holds that
    fraction of the densest one's pixels (its bin: the largest sum within ``layer_span_m``
    of its first) is the ground instead where the sums dip between it and the densest
    layer to ``valley_frac`` of its own or less: two layers apart, the soil under a crop's
    denser low leaves (a noisy ground spread over a few bins has no such dip). A line
    ``Y = a + b (Z - z_row)`` is then fitted by least squares to the pixels within
    ``refine_m`` of that bin's centre, and again (:data:`GROUND_LEVEL_PASSES` fits in all)
    to those within ``refine_m`` of the last line (the slope's denominator, the pixels' Z
    variance, plus
    :data:`GROUND_SLOPE_RIDGE_M2`); the level is ``a``, the ground under the row when the
    band's ground slopes across it.

    Args:
      Y, Z: (H, W) float32 robot-frame height and horizontal distance (m).
      mask: (H, W) bool, the pixels to look at (e.g. the front-row band).
      z_row: () the distance the level is given at (m; NaN: no level).
      search_m, bin_m, refine_m: search half-range, bin width and refinement half-width
        (m, static).
      stride: pixel sub-sampling step (static), 1 = every pixel.
      min_layer_frac: the lowest layer's least share of the densest layer's pixels (static,
        in [0, 1]); 0: the densest layer.
      layer_span_m: the stretch of height (m, static) above the lowest layer's first bin
        whose fullest bin is taken (at least one bin).
      valley_frac: the dip (static, a fraction of the lowest layer's sum) that sets the two
        layers apart.

    Returns:
      (level (), count ()) float32: the ground's height at ``z_row`` (m; NaN without a
      pixel in the search range) and the number of pixels the last fit took.
    """
    if not 0.0 <= min_layer_frac <= 1.0:
        raise ValueError(f"min_layer_frac must be in [0, 1], got {min_layer_frac!r}")
    nb = max(int(math.ceil(2 * search_m / bin_m)), 3)
    if stride > 1:
        Y, Z, mask = Y[::stride, ::stride], Z[::stride, ::stride], mask[::stride, ::stride]
    lo = -0.5 * nb * bin_m
    keep = mask & (Y >= lo) & (Y < -lo)
    b = jnp.clip(jnp.floor((Y - lo) / bin_m).astype(jnp.int32), 0, nb - 1)
    counts = _bin_counts(jnp.where(keep, b, nb).reshape(-1), nb)
    pad = jnp.pad(counts, 1)
    layer = pad[:-2] + pad[1:-1] + pad[2:]
    i = jnp.argmax(layer)
    if min_layer_frac > 0:
        first = jnp.argmax(layer >= min_layer_frac * jnp.max(layer))     # lowest such bin
        k = jnp.arange(nb)
        span = (k >= first) & (k < first + max(int(round(layer_span_m / bin_m)), 1))
        low = jnp.argmax(jnp.where(span, layer, -1.0))
        dip = jnp.min(jnp.where((k >= low) & (k <= i), layer, jnp.inf))
        i = jnp.where((i > low) & (dip <= valley_frac * layer[low]), low, i)
    level = lo + (i.astype(_F32) + 0.5) * bin_m
    slope = jnp.zeros((), _F32)
    dz = jnp.where(keep, Z - jnp.asarray(z_row, _F32), 0.0)
    n = jnp.zeros((), _F32)
    for _ in range(GROUND_LEVEL_PASSES):
        near = keep & (jnp.abs(Y - level - slope * dz) <= refine_m)
        w = near.astype(_F32)
        n = jnp.sum(w)
        m = jnp.maximum(n, 1.0)
        zm = jnp.sum(w * dz) / m
        ym = jnp.sum(jnp.where(near, Y, 0.0)) / m
        var = jnp.sum(w * (dz - zm) ** 2) / m
        cov = jnp.sum(jnp.where(near, (dz - zm) * (Y - ym), 0.0)) / m
        s_new = cov / (var + GROUND_SLOPE_RIDGE_M2)
        level = jnp.where(n > 0, ym - s_new * zm, level)
        slope = jnp.where(n > 0, s_new, slope)
    return jnp.where(n > 0, level, jnp.nan).astype(_F32), n


def _centroid(counts: jnp.ndarray, i, *, bin_m: float, smooth_bins: int) -> jnp.ndarray:
    """Centroid (m) of the raw counts within ``smooth_bins`` bins of bin ``i``."""
    k = jnp.arange(counts.shape[-1])
    w = jnp.where(jnp.abs(k - i) <= smooth_bins, counts, 0.0)
    centre = (k.astype(_F32) + 0.5) * bin_m
    return jnp.sum(w * centre) / jnp.maximum(jnp.sum(w), 1.0)


def nearest_mode(counts: jnp.ndarray, *, bin_m: float, min_frac: float, min_prominence: float,
                 smooth_bins: int) -> jnp.ndarray:
    """Z of the nearest prominent mode of a :func:`z_histogram` (rule of :func:`front_row_mode`).

    Args:
      counts: (nb,) float32 histogram.
      bin_m, min_frac, min_prominence, smooth_bins: as in :func:`front_row_mode`.

    Returns:
      () float32, NaN without a mode.
    """
    hs = signal1d.triangle_smooth(counts, half=smooth_bins)
    left = jnp.concatenate([jnp.zeros((1,), _F32), hs[:-1]])
    right = jnp.concatenate([hs[1:], jnp.zeros((1,), _F32)])
    top = jnp.max(hs)
    prom = prominences(hs)
    is_mode = ((hs > left) & (hs >= right) & (hs >= min_frac * top) & (hs > 0)
               & (prom >= min_prominence * hs))
    i = jnp.argmax(is_mode)                       # first (nearest) mode
    zc = _centroid(counts, i, bin_m=bin_m, smooth_bins=smooth_bins)
    return jnp.where(jnp.any(is_mode), zc, jnp.nan)


def mode_near(counts: jnp.ndarray, z0, *, half_m: float, bin_m: float, smooth_bins: int,
              min_count: float = 1.0) -> jnp.ndarray:
    """Z of the highest bin of a :func:`z_histogram` within ``half_m`` of ``z0``.

    The counts are smoothed as in :func:`nearest_mode`; the result is the
    centroid of the raw counts within ``smooth_bins`` bins of the highest
    smoothed bin whose centre lies in ``[z0 - half_m, z0 + half_m]``, clipped
    to that window.

    Args:
      counts: (nb,) float32 histogram.
      z0: () float, the window's centre (m); NaN gives NaN.
      half_m: the window's half-width (m).
      bin_m, smooth_bins: as in :func:`nearest_mode`.
      min_count: fewest raw counts in the window for a result.

    Returns:
      () float32, NaN when the window holds fewer than ``min_count`` counts.
    """
    nb = counts.shape[-1]
    centre = (jnp.arange(nb, dtype=_F32) + 0.5) * bin_m
    inside = jnp.abs(centre - z0) <= half_m
    hs = jnp.where(inside, signal1d.triangle_smooth(counts, half=smooth_bins), -1.0)
    i = jnp.argmax(hs)
    zc = jnp.clip(_centroid(counts, i, bin_m=bin_m, smooth_bins=smooth_bins),
                  z0 - half_m, z0 + half_m)
    enough = jnp.sum(jnp.where(inside, counts, 0.0)) >= min_count
    return jnp.where(enough, zc, jnp.nan).astype(_F32)


def band_mask(Z: jnp.ndarray, valid: jnp.ndarray, z_front, *, near_m: float,
              far_m: float) -> jnp.ndarray:
    """Pixels of the front row: ``z_front - near_m <= Z <= z_front + far_m``.

    Args:
      Z: (H, W) float32 horizontal distance.
      valid: (H, W) bool.
      z_front: () float Z_fr (NaN keeps nothing).
      near_m, far_m: band extent towards / away from the camera (metres).

    Returns:
      (H, W) bool.
    """
    return valid & (Z >= z_front - near_m) & (Z <= z_front + far_m)


def column_max(Y: jnp.ndarray, mask: jnp.ndarray, *aux: jnp.ndarray) -> tuple[jnp.ndarray, ...]:
    """Per-column maximum of Y over masked pixels, and ``aux`` planes at that pixel.

    The argmax row is found as the smallest row index where Y equals the column
    maximum (masked min over an index plane, faster than ``argmax`` on CPU). One
    plane, ``Y`` where masked and ``-inf`` elsewhere, serves the maximum, the
    test for an empty column (maximum ``-inf``) and the hit test (a masked-out
    pixel only equals an empty column's maximum), so the mask is read once.

    Args:
      Y: (H, W) float32.
      mask: (H, W) bool pixels to consider.
      *aux: (H, W) float planes to read at the maximum (e.g. X and z).

    Returns:
      (ymax (W,), *aux_at (W,)) float32, NaN where a column has no masked pixel.
    """
    h, w = Y.shape
    ninf = jnp.asarray(-jnp.inf, Y.dtype)
    key = jnp.where(mask, Y, ninf)
    ymax = jnp.max(key, axis=0)
    has = ymax > ninf                  # Y is finite where masked (NaN Y: no maximum)
    rows = jnp.arange(h, dtype=jnp.int32)[:, None]
    r = jnp.min(jnp.where(key == ymax[None, :], rows, h), axis=0)
    r = jnp.minimum(r, h - 1)
    nan = jnp.asarray(jnp.nan, Y.dtype)
    out = [jnp.where(has, ymax, nan)]
    for a in aux:
        va = jnp.take_along_axis(a, r[None, :], axis=0)[0]
        out.append(jnp.where(has, va, jnp.asarray(jnp.nan, a.dtype)))
    return tuple(out)


def _grid_max(values, x_m, half_width_m, *, x0_m, step_m, size, max_span):
    """The grid samples each column covers and the grid's maxima (``-inf`` where none).

    Returns ``(out (size,), vals (W,), spans)``: ``spans`` is ``max_span`` pairs of
    (W,) int32 grid indices (``size`` where the column does not reach that far) and
    (W,) bool hit masks, one pair per sample of a column's footprint.
    """
    ok = ~jnp.isnan(values) & ~jnp.isnan(x_m)
    lo = jnp.ceil((x_m - half_width_m - x0_m) / step_m)
    hi = jnp.floor((x_m + half_width_m - x0_m) / step_m)
    nearest = jnp.round((x_m - x0_m) / step_m)
    empty = hi < lo
    lo = jnp.where(empty, nearest, lo)
    hi = jnp.where(empty, nearest, hi)
    ninf = jnp.asarray(-jnp.inf, values.dtype)
    out = jnp.full((size,), ninf, values.dtype)
    vals = jnp.where(ok, values, ninf)
    spans = []
    for j in range(max_span):
        k = lo + j
        take = ok & (k <= hi) & (k >= 0) & (k < size)
        idx = jnp.where(take, k, size).astype(jnp.int32)
        out = out.at[idx].max(vals, mode="drop")
        spans.append((idx, take))
    return out, vals, spans


def grid_resample(values: jnp.ndarray, x_m: jnp.ndarray, half_width_m: jnp.ndarray, *,
                  x0_m: float, step_m: float, size: int, max_span: int) -> jnp.ndarray:
    """Resamples a per-column contour onto a metric grid along X (max of overlapping columns).

    Column ``u`` covers ``[x_m[u] - half_width_m[u], x_m[u] + half_width_m[u]]``
    along the row (its footprint at the depth of its highest pixel); it
    contributes to every grid sample whose centre ``x0_m + k step_m`` lies in
    that footprint (at most ``max_span`` samples), or to the nearest sample when
    the footprint holds no centre. Each grid sample keeps the maximum.

    Args:
      values: (W,) float32 column heights, NaN = missing.
      x_m: (W,) float32 X position of each column's highest pixel.
      half_width_m: (W,) float32 half footprint of each column (``0.5 z / fx``).
      x0_m, step_m, size: the grid ``x0_m + step_m * arange(size)`` (static).
      max_span: most grid samples one column may cover (static).

    Returns:
      (size,) float32, NaN where no column landed.
    """
    out = _grid_max(values, x_m, half_width_m, x0_m=x0_m, step_m=step_m, size=size,
                    max_span=max_span)[0]
    return jnp.where(out == -jnp.inf, jnp.asarray(jnp.nan, values.dtype), out)


def grid_resample_at(values: jnp.ndarray, aux: jnp.ndarray, x_m: jnp.ndarray,
                     half_width_m: jnp.ndarray, *, x0_m: float, step_m: float, size: int,
                     max_span: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """:func:`grid_resample`, and a second per-column plane read at each sample's maximum.

    Args:
      values, x_m, half_width_m, x0_m, step_m, size, max_span: as :func:`grid_resample`.
      aux: (W,) float32 a value per column (e.g. the Z of its highest pixel).

    Returns:
      ``(grid (size,), aux_at (size,))`` float32: ``grid`` as :func:`grid_resample`;
      ``aux_at`` the ``aux`` of the column that gave each sample its maximum (the
      smallest ``aux`` among columns tied at it), NaN where no column landed.
    """
    out, vals, spans = _grid_max(values, x_m, half_width_m, x0_m=x0_m, step_m=step_m,
                                 size=size, max_span=max_span)
    at = jnp.full((size,), jnp.inf, aux.dtype)
    for idx, take in spans:
        win = take & (vals == out[jnp.minimum(idx, size - 1)])
        at = at.at[jnp.where(win, idx, size)].min(aux, mode="drop")
    empty = out == -jnp.inf
    nan = jnp.asarray(jnp.nan, values.dtype)
    return jnp.where(empty, nan, out), jnp.where(empty, jnp.asarray(jnp.nan, aux.dtype), at)


#: Robust sigma of a normal sample from its median absolute value (1 / Phi^-1(3/4)).
MAD_TO_SIGMA = 1.4826


def depth_noise_1m(depth: jnp.ndarray, depth_scale_m, *, lag: int = 2,
                   row_stride: int = 4) -> jnp.ndarray:
    """Depth noise standard deviation at 1 m (m) of one stereo depth frame, from its pixels.

    Stereo depth noise is a constant disparity noise, so ``sigma(z) = noise_1m * z**2``
    and the inverse depth ``w = 1 / z`` carries noise of standard deviation
    ``noise_1m`` (1/m) everywhere. On a plane ``w`` is linear in the image
    coordinates (pinhole), so the second difference along a row,
    ``w[u - lag] - 2 w[u] + w[u + lag]``, is noise alone there, of standard deviation
    ``sqrt(6) * noise_1m`` for independent pixels; its median absolute value over the
    frame (``MAD_TO_SIGMA``) is robust to the depth edges and curved surfaces, which
    are a minority of the triplets.

    Args:
      depth: (H, W) uint16 depth (0 = no measurement).
      depth_scale_m: () float metres per depth unit.
      lag: pixel step of the second difference (static, >= 1; larger lags see noise
        correlated over neighbouring pixels, as a stereo matcher's window makes it).
      row_stride: every ``row_stride``-th image row is used (static, >= 1).

    Returns:
      () float32 noise at 1 m (m); NaN when no triplet of measured pixels exists.
    """
    if lag < 1 or row_stride < 1:
        raise ValueError(f"lag and row_stride must be >= 1, got {lag}, {row_stride}")
    d = jnp.asarray(depth)[::row_stride]
    ok = d > 0
    w = jnp.where(ok, 1.0 / (d.astype(_F32) * jnp.asarray(depth_scale_m, _F32)), 0.0)
    second = w[:, :-2 * lag] - 2.0 * w[:, lag:-lag] + w[:, 2 * lag:]
    both = ok[:, :-2 * lag] & ok[:, lag:-lag] & ok[:, 2 * lag:]
    mad = contours.masked_median(jnp.abs(second).reshape(-1), both.reshape(-1))
    return (MAD_TO_SIGMA / jnp.sqrt(_F32(6.0))) * mad


def _edge_aware_pass(zq: jnp.ndarray, k_tol, radius: int, axis: int) -> jnp.ndarray:
    """One 1-D edge-aware mean pass along ``axis`` (shifted slices).

    ``zq`` holds NaN at unmeasured pixels, and the border's missing taps are NaN too, so
    a single comparison ``|z_k - z| <= tol`` rejects unmeasured neighbours, the border and
    depth edges alike (every comparison with NaN is False). The centre always passes and
    is added without a test. The taps are summed in the order ``-radius .. radius`` (the
    value does not depend on the formulation). The interior centres take their taps as
    plain slices of ``zq``; only the ``radius`` centres at each end read a NaN-padded
    strip (padding the whole plane made XLA write it out once per pass).

    Returns:
      (H, W) float32 mean of the accepted taps at measured pixels (NaN elsewhere).
    """
    n, r = zq.shape[axis], radius
    tol = k_tol * zq * zq
    pad = [(0, 0)] * zq.ndim
    pad[axis] = (r, r)
    if n <= 2 * r:           # no interior: every centre reads the padded plane
        zp = jnp.pad(zq, pad, constant_values=jnp.nan)
        return _edge_aware_taps(zq, [_static_slice(zp, k, n, axis) for k in range(2 * r + 1)],
                                tol, r)
    inner = _edge_aware_taps(_static_slice(zq, r, n - 2 * r, axis),
                             [_static_slice(zq, k, n - 2 * r, axis) for k in range(2 * r + 1)],
                             _static_slice(tol, r, n - 2 * r, axis), r)
    head = jnp.pad(_static_slice(zq, 0, 2 * r, axis), pad, constant_values=jnp.nan)
    tail = jnp.pad(_static_slice(zq, n - 2 * r, 2 * r, axis), pad, constant_values=jnp.nan)
    first = _edge_aware_taps(_static_slice(zq, 0, r, axis),
                             [_static_slice(head, k, r, axis) for k in range(2 * r + 1)],
                             _static_slice(tol, 0, r, axis), r)
    last = _edge_aware_taps(_static_slice(zq, n - r, r, axis),
                            [_static_slice(tail, r + k, r, axis) for k in range(2 * r + 1)],
                            _static_slice(tol, n - r, r, axis), r)
    return jnp.concatenate([first, inner, last], axis=axis)


def _edge_aware_taps(zc: jnp.ndarray, taps, tol: jnp.ndarray, radius: int) -> jnp.ndarray:
    """The accepted taps' mean at centres ``zc``, ``taps[k]`` the neighbour at offset
    ``k - radius`` of each (``taps[radius]`` is the centre, added without a test)."""
    s, c = None, None
    for k, zk in enumerate(taps):
        if k == radius:
            t = zc
        else:
            ok = jnp.abs(zk - zc) <= tol
            t = jnp.where(ok, zk, 0.0)
            c = ok.astype(jnp.int32) if c is None else c + ok.astype(jnp.int32)
        s = t if s is None else s + t
    if c is None:            # radius 0: the centre alone
        return s
    return s / (1.0 + c.astype(zc.dtype))


def _static_slice(x: jnp.ndarray, start: int, length: int, axis: int) -> jnp.ndarray:
    """Static slice ``[start, start + length)`` of ``x`` along ``axis``."""
    idx = [slice(None)] * x.ndim
    idx[axis] = slice(start, start + length)
    return x[tuple(idx)]


def edge_aware_mean(z: jnp.ndarray, valid: jnp.ndarray, noise_1m, *, radius: int,
                    k_sigma: float) -> jnp.ndarray:
    """Separable edge-aware mean of a depth image (noise reduction before the column max).

    Two 1-D passes (along v, then along u) of length ``2 radius + 1``; a pass
    averages the valid neighbours whose depth differs from the centre's by at
    most ``k_sigma * noise_1m * z**2`` (stereo depth noise grows with z²), so
    depth edges (a panicle against the ground behind it) are not blurred. The
    column maximum of noisy heights is biased upwards by about 1-2 σ; averaging
    ``n`` neighbours divides σ by ``sqrt(n)``.

    Args:
      z: (H, W) float32 depth (m).
      valid: (H, W) bool measured pixels (others are neither used nor changed).
      noise_1m: () float depth noise standard deviation at 1 m (m).
      radius: half-length of each pass (static, 0 = identity).
      k_sigma: tolerance in standard deviations.

    Returns:
      (H, W) float32 smoothed depth (unchanged at invalid pixels).
    """
    if radius <= 0:
        return z
    k_tol = k_sigma * jnp.asarray(noise_1m, z.dtype)
    nan = jnp.asarray(jnp.nan, z.dtype)
    z1 = _edge_aware_pass(jnp.where(valid, z, nan), k_tol, radius, 0)   # NaN where invalid
    return jnp.where(valid, _edge_aware_pass(z1, k_tol, radius, 1), z)


#: A depth step :func:`fattened_rim` counts as a discontinuity: ``RIM_JUMP_ABS_M +
#: RIM_JUMP_REL * z + RIM_JUMP_NOISE_K * noise_1m * z**2`` (m) at the nearer pixel's depth z.
#: A plant's edge against the ground or a row behind it steps by tens of cm; a leaf's own
#: slope over a few pixels by millimetres; the last term keeps two noisy pixels of one
#: surface (their difference has sigma sqrt(2) noise_1m z**2) from passing for a step.
RIM_JUMP_ABS_M = 0.03
RIM_JUMP_REL = 0.03
RIM_JUMP_NOISE_K = 4.0


def fattened_rim(depth: jnp.ndarray, noise_1m, depth_scale_m, *, k: int) -> jnp.ndarray:
    """The pixels a stereo matcher's edge fattening added to the surfaces in front.

    A window-based stereo matcher grows every surface that stands in front of a farther
    one by about ``k`` px into it ("foreground fattening"): those pixels carry the near
    surface's depth, so a panicle's top reads ``k`` px higher. The added pixels lie within
    ``k`` px of the farther surface; the near surface's own pixels lie farther from it.
    A measured pixel is in the rim when a pixel within the ``(2k + 1) x (2k + 1)`` square
    around it is farther by more than a discontinuity (:data:`RIM_JUMP_ABS_M`,
    :data:`RIM_JUMP_REL`, :data:`RIM_JUMP_NOISE_K`), an unmeasured pixel standing for the
    farthest measured pixel of its 3 x 3 neighbourhood (sensors drop the far side of a
    discontinuity; none measured: it never wins). The squares' maxima are separable
    (:func:`~cropheight_jax.kernels.morphology.dilate`), taken on the integer depth (the
    pad, 0, is "no measurement").

    A fattening into unmeasured space (a surface against the sky) is not found: there the
    unmeasured pixel stands for the near surface itself.

    Args:
      depth: (..., H, W) uint16 depth units along the optical axis, 0 = none (frames
        along the leading axes, each on its own).
      noise_1m: () float depth noise standard deviation at 1 m (m).
      depth_scale_m: () float metres per depth unit.
      k: the fattening (px of the frame, static, >= 0; 0 = none).

    Returns:
      (..., H, W) bool, True on the rim (always a measured pixel).

    References:
      Scharstein & Szeliski (2002), "A taxonomy and evaluation of dense two-frame stereo
      correspondence algorithms", IJCV 47: foreground fattening of window-based matching.
    """
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    if k == 0:
        return jnp.zeros(depth.shape, bool)
    measured = depth > 0
    filled = jnp.where(measured, depth, morphology.dilate(depth, size=3))
    far = morphology.dilate(filled, size=2 * k + 1)
    scale = jnp.asarray(depth_scale_m, _F32)
    d = depth.astype(_F32)
    z = d * scale
    jump = (RIM_JUMP_ABS_M + RIM_JUMP_REL * z
            + RIM_JUMP_NOISE_K * jnp.asarray(noise_1m, _F32) * z * z)
    return measured & ((far.astype(_F32) - d) * scale > jump)
