"""geometry kernels vs a float64 NumPy implementation of the SEASON_FORMAT equations.

(pyrealsense2's ``rs2_deproject_pixel_to_point`` is used as a second reference
only when it is importable; it is not a dependency.)

Tolerances:

| output | dtype | reference | tolerance |
| --- | --- | --- | --- |
| x, y, z, X, Y, Z (metres, |value| < 10) | float32 | NumPy float64 | atol 2e-6 + rtol 1e-6 |
| radial image (m^2) | float32 | NumPy float64 | rtol 1e-5, atol 1e-5 |
| valid / band masks | bool | NumPy | exact (away from band edges within 1e-5 m) |
| front-row distance (radial rule) | float32 | NumPy argmin, float64 | atol 1e-5 m |
| front-row distance (mode rule) | float32 | NumPy np.histogram rule | atol 1e-5 m |
| column max and values at it | float32 | NumPy argmax | exact (copies of inputs) |
| metric grid resampling | float32 | NumPy loop | exact (max of copies), <= 2 samples may differ at exact bin edges |
| edge-aware mean of depth | float32 | NumPy loop, float64 | rtol 1e-5, atol 2e-5 m |
| prominences | float32 | scipy.signal.peak_prominences | exact (differences of inputs) |
| depth noise at 1 m (median of inverse-depth second differences) | float32 | NumPy float64 | rtol 1e-3 |
| ground level (densest height bin, refined line fits in Z) | float32 | NumPy float64 | count exact, level atol 1e-5 m |
| fattened rim (edge fattening) | bool | SciPy maximum_filter, float64 | exact (away from the jump threshold by 1e-5 m) |
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.signal

from cropheight_jax.kernels import geometry
from tests.kernels.kernel_base import KernelChecks

H, W = 48, 64


def _calib(rng):
    return dict(fx=float(rng.uniform(300, 700)), fy=float(rng.uniform(300, 700)),
                cx=float(rng.uniform(20, 44)), cy=float(rng.uniform(14, 34)),
                depth_scale_m=float(rng.choice([0.001, 0.0001, 0.00025])))


def _depth(rng, scale):
    d = rng.integers(1, int(4.0 / scale), (H, W)).astype(np.uint16)
    d[rng.random((H, W)) < 0.2] = 0
    return d


def np_deproject(depth, fx, fy, cx, cy, depth_scale_m):
    v, u = np.mgrid[0:depth.shape[0], 0:depth.shape[1]].astype(np.float64)
    z = depth.astype(np.float64) * depth_scale_m
    return (u - cx) * z / fx, -(v - cy) * z / fy, z, depth > 0


def np_robot(x, y, z, pitch_deg, h, roll_deg=0.0):
    r = np.deg2rad(roll_deg)
    x, y = x * np.cos(r) - y * np.sin(r), x * np.sin(r) + y * np.cos(r)
    t = np.deg2rad(pitch_deg)
    return x, h + y * np.cos(t) - z * np.sin(t), y * np.sin(t) + z * np.cos(t)


def test_deproject_and_robot_frame_match_numpy_float64(rng):
    for _ in range(3):
        c = _calib(rng)
        d = _depth(rng, c["depth_scale_m"])
        pitch, mast = float(rng.uniform(0, 80)), float(rng.uniform(1, 4))
        got = geometry.deproject(d, c["fx"], c["fy"], c["cx"], c["cy"], c["depth_scale_m"])
        ref = np_deproject(d, **c)
        np.testing.assert_array_equal(np.asarray(got[3]), ref[3])
        for g, r in zip(got[:3], ref[:3]):
            np.testing.assert_allclose(np.asarray(g), r, rtol=1e-6, atol=2e-6)
        rob = geometry.to_robot_frame(*got[:3], pitch, mast)
        rref = np_robot(*ref[:3], pitch, mast)
        for g, r in zip(rob, rref):
            np.testing.assert_allclose(np.asarray(g), r, rtol=1e-6, atol=2e-6)
        R = geometry.radial_image(rob[1], rob[2], mast)
        np.testing.assert_allclose(np.asarray(R), rref[2] ** 2 + (mast - rref[1]) ** 2,
                                   rtol=1e-5, atol=1e-5)
        roll = float(rng.uniform(-10, 10))
        rob = geometry.to_robot_frame(*got[:3], pitch, mast, roll)
        rref = np_robot(*ref[:3], pitch, mast, roll)
        for g, r in zip(rob, rref):
            np.testing.assert_allclose(np.asarray(g), r, rtol=1e-6, atol=2e-6)


def test_roll_undoes_a_turn_about_the_optical_axis(rng):
    """Points of a level camera turned by the roll read the same robot frame."""
    x, y, z = (rng.normal(0, 1, (H, W)) for _ in range(3))
    pitch, mast, roll = 40.0, 2.5, float(rng.uniform(-8, 8))
    r = np.deg2rad(roll)
    # the rolled camera's coordinates of the level camera's points
    xr, yr = x * np.cos(r) + y * np.sin(r), -x * np.sin(r) + y * np.cos(r)
    got = geometry.to_robot_frame(xr.astype(np.float32), yr.astype(np.float32),
                                  z.astype(np.float32), pitch, mast, roll)
    for g, r_ in zip(got, np_robot(x, y, z, pitch, mast)):
        np.testing.assert_allclose(np.asarray(g), r_, rtol=1e-5, atol=1e-5)


def test_deproject_matches_realsense_if_available(rng):
    rs = pytest.importorskip("pyrealsense2")
    c = _calib(rng)
    intr = rs.intrinsics()
    intr.width, intr.height = W, H
    intr.fx, intr.fy, intr.ppx, intr.ppy = c["fx"], c["fy"], c["cx"], c["cy"]
    intr.model = rs.distortion.none
    intr.coeffs = [0.0] * 5
    d = _depth(rng, c["depth_scale_m"])
    x, y, z, _ = geometry.deproject(d, **c)
    for _ in range(20):
        v, u = int(rng.integers(H)), int(rng.integers(W))
        p = rs.rs2_deproject_pixel_to_point(intr, [u, v], float(d[v, u]) * c["depth_scale_m"])
        # RealSense has y down; SEASON_FORMAT has y up.
        np.testing.assert_allclose([x[v, u], -y[v, u], z[v, u]], p, rtol=1e-5, atol=1e-6)


def test_front_row_radial_matches_numpy_argmin(rng):
    Y = rng.uniform(0, 3, (H, W))
    Z = rng.uniform(0.2, 4, (H, W))
    valid = rng.random((H, W)) < 0.7
    valid[:, 5] = False                               # an empty column
    h = 3.1
    R = Z ** 2 + (h - Y) ** 2
    Rm = np.where(valid, R, np.inf)
    cols = [u for u in range(W) if valid[:, u].any()]
    ref = np.mean([Z[np.argmin(Rm[:, u]), u] for u in cols])
    got = geometry.front_row_radial(np.float32(R), np.float32(Z), valid)
    np.testing.assert_allclose(float(got), ref, atol=1e-5)
    assert np.isnan(float(geometry.front_row_radial(np.float32(R), np.float32(Z),
                                                     np.zeros_like(valid))))


def np_front_row_mode(Y, Z, valid, bin_m, z_max_m, ground_m, min_frac, min_prominence,
                      smooth_bins, stride):
    Y, Z, valid = Y[::stride, ::stride], Z[::stride, ::stride], valid[::stride, ::stride]
    nb = max(int(round(z_max_m / bin_m)), 3)
    keep = valid & (Y > ground_m) & (Z >= 0) & (Z < nb * bin_m)
    b = np.clip(np.floor(Z[keep] / bin_m).astype(int), 0, nb - 1)
    counts = np.bincount(b, minlength=nb).astype(np.float64)
    tri = np.array([smooth_bins + 1 - abs(k) for k in range(-smooth_bins, smooth_bins + 1)])
    hs = np.convolve(counts, tri, "same")
    for i in range(nb):
        l = hs[i - 1] if i > 0 else 0.0
        r = hs[i + 1] if i < nb - 1 else 0.0
        if not (hs[i] > l and hs[i] >= r and hs[i] >= min_frac * hs.max() and hs[i] > 0):
            continue
        prom = scipy.signal.peak_prominences(hs, [i])[0][0]
        if prom >= min_prominence * hs[i]:
            sel = np.abs(np.arange(nb) - i) <= smooth_bins
            centre = (np.arange(nb) + 0.5) * bin_m
            return np.sum(counts[sel] * centre[sel]) / max(counts[sel].sum(), 1.0)
    return np.nan


def test_prominences_match_scipy(rng):
    for _ in range(5):
        h = np.round(rng.random(80) * 20).astype(np.float32)      # ties and plateaus too
        got = np.asarray(geometry.prominences(h))
        pk = scipy.signal.argrelmax(h, mode="clip")[0]
        ref = scipy.signal.peak_prominences(h.astype(np.float64), pk)[0]
        np.testing.assert_array_equal(got[pk], ref)
        assert np.all(got >= 0)


def _rows_scene(rng, rows_z, rows_n):
    Z = np.concatenate([rng.normal(z, 0.08, n) for z, n in zip(rows_z, rows_n)])
    Z = np.concatenate([Z, rng.uniform(0, 4, H * W - len(Z))])
    Y = np.concatenate([rng.uniform(0.2, 2, sum(rows_n)),
                        rng.uniform(-0.05, 0.08, H * W - sum(rows_n))])
    p = rng.permutation(H * W)
    return Y[p].reshape(H, W).astype(np.float32), Z[p].reshape(H, W).astype(np.float32)


@pytest.mark.parametrize("stride", [1, 2])
def test_front_row_mode_matches_numpy(stride, rng):
    for _ in range(3):
        Y, Z = _rows_scene(rng, (0.9, 1.65, 2.4), (500, 1200, 700))
        valid = rng.random((H, W)) < 0.9
        kw = dict(bin_m=0.05, z_max_m=4.0, ground_m=0.1, min_frac=0.05, min_prominence=0.5,
                  smooth_bins=2, stride=stride)
        got = float(geometry.front_row_mode(Y, Z, valid, **kw))
        ref = np_front_row_mode(Y, Z, valid, **kw)
        np.testing.assert_allclose(got, ref, atol=1e-5)
        assert abs(got - 0.9) < 0.1       # the nearest row, though the next one is denser


def np_mode_near(counts, z0, half_m, bin_m, smooth_bins, min_count=1.0):
    """NumPy float64 reference of geometry.mode_near (a loop over the window's bins)."""
    nb = counts.size
    tri = np.array([smooth_bins + 1 - abs(k) for k in range(-smooth_bins, smooth_bins + 1)])
    hs = np.convolve(counts.astype(np.float64), tri, "same")
    centre = (np.arange(nb) + 0.5) * bin_m
    best, bi, total = -np.inf, None, 0.0
    for i in range(nb):
        if abs(centre[i] - z0) <= half_m:
            total += counts[i]
            if hs[i] > best:
                best, bi = hs[i], i
    if bi is None or total < min_count:
        return np.nan
    sel = np.abs(np.arange(nb) - bi) <= smooth_bins
    zc = np.sum(counts[sel] * centre[sel]) / max(counts[sel].sum(), 1.0)
    return float(np.clip(zc, z0 - half_m, z0 + half_m))


@pytest.mark.parametrize("stride", [1, 3])
def test_z_histogram_matches_numpy(stride, rng):
    Y, Z = _rows_scene(rng, (0.9, 1.65), (500, 900))
    valid = rng.random((H, W)) < 0.9
    kw = dict(bin_m=0.05, z_max_m=4.0, ground_m=0.1, stride=stride)
    got = np.asarray(geometry.z_histogram(Y, Z, valid, **kw))
    Ys, Zs, vs = Y[::stride, ::stride], Z[::stride, ::stride], valid[::stride, ::stride]
    keep = vs & (Ys > 0.1) & (Zs >= 0) & (Zs < 80 * 0.05)
    ref = np.bincount(np.clip(np.floor(Zs[keep] / np.float32(0.05)).astype(int), 0, 79),
                      minlength=80)
    np.testing.assert_array_equal(got, ref)       # integer counts: exact


def np_ground_level(Y, Z, mask, z_row, search_m, bin_m, refine_m, stride, min_layer_frac=0.0,
                    layer_span_m=0.0, valley_frac=0.5):
    """float64 NumPy reference of geometry.ground_level."""
    Y, Z = Y[::stride, ::stride].astype(np.float64), Z[::stride, ::stride].astype(np.float64)
    mask = mask[::stride, ::stride]
    nb = max(int(np.ceil(2 * search_m / bin_m)), 3)
    lo = -0.5 * nb * np.float32(bin_m)
    keep = mask & (Y >= lo) & (Y < -lo)
    counts = np.bincount(np.clip(np.floor((Y[keep] - lo) / np.float32(bin_m)).astype(int),
                                 0, nb - 1), minlength=nb)
    layer = np.convolve(counts, np.ones(3), mode="same")
    i = int(np.argmax(layer))                   # first of the fullest
    if min_layer_frac > 0:                      # the lowest layer, at its fullest bin
        first = int(np.flatnonzero(layer >= min_layer_frac * layer.max())[0])
        w = max(int(round(layer_span_m / bin_m)), 1)
        low = first + int(np.argmax(layer[first:first + w]))
        if i > low and layer[low:i + 1].min() <= valley_frac * layer[low]:
            i = low                             # a layer apart under the densest
    a, b, n = lo + (i + 0.5) * np.float32(bin_m), 0.0, 0
    dz = Z - z_row
    for _ in range(geometry.GROUND_LEVEL_PASSES):
        near = keep & (np.abs(Y - a - b * dz) <= refine_m)
        n = int(near.sum())
        if n:
            z, y = dz[near], Y[near]
            b = np.mean((z - z.mean()) * (y - y.mean())) / (
                np.var(z) + geometry.GROUND_SLOPE_RIDGE_M2)
            a = y.mean() - b * z.mean()
    return (float(a) if n else np.nan), n


@pytest.mark.parametrize("stride,layer", [(1, (0.0, 0.0, 0.5)), (2, (0.0, 0.0, 0.5)),
                                          (1, (0.2, 0.05, 0.5)), (2, (0.35, 0.03, 0.8))])
def test_ground_level_matches_numpy(stride, layer, rng):
    for _ in range(4):
        g, slope, z_row = (float(rng.uniform(-0.08, 0.08)), float(rng.uniform(-0.1, 0.1)),
                           float(rng.uniform(0.6, 1.6)))
        Z = rng.uniform(z_row - 0.4, z_row + 0.2, (H, W)).astype(np.float32)
        Y = (g + slope * (Z - z_row) + rng.normal(0, 0.004, (H, W))).astype(np.float32)
        plant = rng.random((H, W)) < 0.45
        Y[plant] = rng.uniform(-0.02, 1.5, plant.sum()).astype(np.float32)   # leaves, stalks
        mask = rng.random((H, W)) < 0.9
        kw = dict(search_m=0.15, bin_m=0.01, refine_m=0.02, stride=stride,
                  min_layer_frac=layer[0], layer_span_m=layer[1], valley_frac=layer[2])
        got, n = (np.asarray(v) for v in geometry.ground_level(Y, Z, mask, np.float32(z_row),
                                                               **kw))
        ref, nref = np_ground_level(Y, Z, mask, np.float32(z_row), kw["search_m"], kw["bin_m"],
                                    kw["refine_m"], stride, *layer)
        assert int(n) == nref                           # integer count: exact
        np.testing.assert_allclose(float(got), ref, atol=1e-5)
        assert abs(float(got) - g) < 0.004               # the ground under the row


def test_ground_level_under_a_denser_layer_of_low_leaves(rng):
    """An early crop's low leaves 12-14 cm up, a denser layer than the soil that shows 6 cm
    under the plane (a random rig's short plot): the densest layer is the leaves', the
    lowest layer holding a fifth of its pixels, with no pixel between the two, is the
    ground; sparse stray pixels below the ground (2 % of them) do not move it; without
    leaves both rules read the ground, and a noisy ground (2 cm) spread over several bins,
    no dip in it, keeps its densest bin."""
    g, z_row = -0.06, 1.0
    Z = rng.uniform(0.8, 1.2, (H, W)).astype(np.float32)
    Y = (g + rng.normal(0, 0.003, (H, W))).astype(np.float32)
    u = rng.random((H, W))
    leaves = u < 0.55
    Y[leaves] = rng.uniform(0.12, 0.14, leaves.sum()).astype(np.float32)
    stray = (u >= 0.55) & (u < 0.57)
    Y[stray] = rng.uniform(-0.15, -0.08, stray.sum()).astype(np.float32)
    mask = np.ones((H, W), bool)
    kw = dict(search_m=0.15, bin_m=0.01, refine_m=0.02)
    dense, _ = geometry.ground_level(Y, Z, mask, np.float32(z_row), **kw)
    lowest, n = geometry.ground_level(Y, Z, mask, np.float32(z_row), min_layer_frac=0.2,
                                      layer_span_m=0.05, **kw)
    assert abs(float(dense) - 0.13) < 0.01            # the leaves taken for the ground
    assert abs(float(lowest) - g) < 0.002 and int(n) > 0.3 * H * W
    soil = np.where(leaves, np.float32(0.5), Y)          # tall plants instead: no low layer
    for frac in (0.0, 0.2):
        got, _ = geometry.ground_level(soil, Z, mask, np.float32(z_row), min_layer_frac=frac,
                                       layer_span_m=0.05, **kw)
        assert abs(float(got) - g) < 0.002
    noisy = np.where(leaves, np.float32(0.5), g + rng.normal(0, 0.02, (H, W))).astype(
        np.float32)
    both = [float(geometry.ground_level(noisy, Z, mask, np.float32(z_row), min_layer_frac=f,
                                        layer_span_m=0.05, **kw)[0]) for f in (0.0, 0.2)]
    assert both[0] == both[1] and abs(both[0] - g) < 0.01
    with pytest.raises(ValueError, match="min_layer_frac"):
        geometry.ground_level(Y, Z, mask, np.float32(z_row), min_layer_frac=1.5, **kw)


def test_ground_level_without_ground_pixels_is_nan(rng):
    Y = rng.uniform(0.3, 1.5, (H, W)).astype(np.float32)     # plants only
    Z = np.ones((H, W), np.float32)
    kw = dict(search_m=0.15, bin_m=0.01, refine_m=0.02)
    got, n = geometry.ground_level(Y, Z, np.ones((H, W), bool), np.float32(1.0), **kw)
    assert np.isnan(float(got)) and float(n) == 0
    got, n = geometry.ground_level(np.zeros((H, W), np.float32), Z, np.zeros((H, W), bool),
                                   np.float32(1.0), **kw)
    assert np.isnan(float(got)) and float(n) == 0


def test_mode_near_matches_numpy(rng):
    for _ in range(5):
        counts = np.round(rng.random(60) * 30).astype(np.float32)
        counts[rng.random(60) < 0.3] = 0
        z0, half = float(rng.uniform(0.3, 2.7)), float(rng.uniform(0.04, 0.4))
        got = float(geometry.mode_near(counts, np.float32(z0), half_m=half, bin_m=0.05,
                                       smooth_bins=2))
        np.testing.assert_allclose(got, np_mode_near(counts, z0, half, 0.05, 2), atol=1e-5)
    # the window holds nothing, or the centre is NaN: NaN
    counts = np.zeros(60, np.float32)
    counts[40] = 5
    assert np.isnan(float(geometry.mode_near(counts, np.float32(0.5), half_m=0.2, bin_m=0.05,
                                             smooth_bins=2)))
    assert np.isnan(float(geometry.mode_near(counts, np.float32(np.nan), half_m=0.2,
                                             bin_m=0.05, smooth_bins=2)))


def test_mode_near_stays_on_a_sparse_row_before_a_dense_one(rng):
    """A short, sparse front row 0.6 m before a dense row: the nearest mode rule can lose
    it (min_frac), the window around the session's row keeps it."""
    Y, Z = _rows_scene(rng, (0.9, 1.5), (60, 3000))
    valid = np.ones((H, W), bool)
    counts = geometry.z_histogram(Y, Z, valid, bin_m=0.05, z_max_m=4.0, ground_m=0.1)
    near = float(geometry.nearest_mode(counts, bin_m=0.05, min_frac=0.05, min_prominence=0.5,
                                       smooth_bins=2))
    assert abs(near - 1.5) < 0.1                       # the per-frame rule jumps
    got = float(geometry.mode_near(counts, np.float32(0.92), half_m=0.15, bin_m=0.05,
                                   smooth_bins=2))
    assert abs(got - 0.9) < 0.06


def test_band_mask_matches_numpy(rng):
    Z = rng.uniform(0, 3, (H, W)).astype(np.float32)
    valid = rng.random((H, W)) < 0.8
    zf, near, far = 1.3, 0.37, 0.2
    got = np.asarray(geometry.band_mask(Z, valid, np.float32(zf), near_m=near, far_m=far))
    z64 = Z.astype(np.float64)
    ref = valid & (z64 >= zf - near) & (z64 <= zf + far)
    edge = (np.abs(z64 - (zf - near)) < 1e-5) | (np.abs(z64 - (zf + far)) < 1e-5)
    np.testing.assert_array_equal(got[~edge], ref[~edge])
    assert not np.asarray(geometry.band_mask(Z, valid, np.float32(np.nan), near_m=near,
                                             far_m=far)).any()


def test_column_max_matches_numpy(rng):
    Y = rng.random((H, W)).astype(np.float32)
    X = rng.random((H, W)).astype(np.float32)
    Zc = rng.random((H, W)).astype(np.float32)
    mask = rng.random((H, W)) < 0.3
    mask[:, 7] = False
    ymax, xa, za = (np.asarray(a) for a in geometry.column_max(Y, mask, X, Zc))
    for u in range(W):
        if not mask[:, u].any():
            assert np.isnan(ymax[u]) and np.isnan(xa[u]) and np.isnan(za[u])
            continue
        r = np.argmax(np.where(mask[:, u], Y[:, u], -np.inf))
        assert ymax[u] == Y[r, u] and xa[u] == X[r, u] and za[u] == Zc[r, u]


def _np_cover(values, x, hw, x0, step, size, max_span):
    """(column, grid sample) pairs of the grid kernels' footprints, a float32 loop."""
    for u in range(len(values)):
        if np.isnan(values[u]) or np.isnan(x[u]):
            continue
        lo = np.ceil((np.float32(x[u] - hw[u]) - np.float32(x0)) / np.float32(step))
        hi = np.floor((np.float32(x[u] + hw[u]) - np.float32(x0)) / np.float32(step))
        if hi < lo:
            lo = hi = np.round((np.float32(x[u]) - np.float32(x0)) / np.float32(step))
        for k in range(int(lo), int(min(hi, lo + max_span - 1)) + 1):
            if 0 <= k < size:
                yield u, k


def np_grid(values, x, hw, x0, step, size, max_span):
    out = np.full(size, -np.inf)
    for u, k in _np_cover(values, x, hw, x0, step, size, max_span):
        out[k] = max(out[k], values[u])
    return np.where(np.isinf(out), np.nan, out)


def test_grid_resample_matches_numpy_loop(rng):
    u = np.arange(W)
    z = (2.0 + 0.5 * np.sin(u / 9.0 + rng.uniform(0, 6))).astype(np.float32)
    fx = 380.0
    x = ((u - 31.5) * z / fx).astype(np.float32)
    hw = (0.5 * z / fx).astype(np.float32)
    v = rng.random(W).astype(np.float32)
    v[rng.random(W) < 0.1] = np.nan
    kw = dict(x0_m=-0.3, step_m=0.004, size=150, max_span=3)
    got = np.asarray(geometry.grid_resample(v, x, hw, **kw))
    ref = np_grid(v, x, hw, -0.3, 0.004, 150, 3)
    # rounding of ceil/floor at exact bin edges may differ between float32 paths
    diff = ~((got == ref) | (np.isnan(got) & np.isnan(ref)))
    assert diff.sum() <= 2, np.flatnonzero(diff)
    assert np.isfinite(got).sum() > 50          # ~83 bins span the columns


def np_grid_at(values, aux, x, hw, x0, step, size, max_span):
    """Loop reference of grid_resample_at: the aux of a sample's highest column
    (the smallest aux among ties)."""
    best = np.full(size, -np.inf)
    at = np.full(size, np.inf)
    for u, k in _np_cover(values, x, hw, x0, step, size, max_span):
        if values[u] > best[k]:
            best[k], at[k] = values[u], aux[u]
        elif values[u] == best[k]:
            at[k] = min(at[k], aux[u])
    empty = np.isinf(best)
    return np.where(empty, np.nan, best), np.where(empty, np.nan, at)


def test_grid_resample_at_matches_numpy_loop(rng):
    u = np.arange(W)
    z = (2.0 + 0.5 * np.sin(u / 9.0 + rng.uniform(0, 6))).astype(np.float32)
    x = ((u - 31.5) * z / 380.0).astype(np.float32)
    hw = (0.5 * z / 380.0).astype(np.float32)
    v = rng.random(W).astype(np.float32)
    v[rng.random(W) < 0.1] = np.nan
    v[10:14] = v[9]                      # ties: the smallest aux wins
    aux = rng.uniform(0.5, 2.0, W).astype(np.float32)
    kw = dict(x0_m=-0.3, step_m=0.004, size=150, max_span=3)
    got, got_at = (np.asarray(a) for a in geometry.grid_resample_at(v, aux, x, hw, **kw))
    ref, ref_at = np_grid_at(v, aux, x, hw, -0.3, 0.004, 150, 3)
    # the grid is grid_resample's, to the last bit
    np.testing.assert_array_equal(got, np.asarray(geometry.grid_resample(v, x, hw, **kw)))
    same = (got == ref) | (np.isnan(got) & np.isnan(ref))
    assert (~same).sum() <= 2, np.flatnonzero(~same)      # bin-edge rounding, as above
    ok = same & np.isfinite(ref)
    assert ok.sum() > 50
    np.testing.assert_array_equal(got_at[ok], ref_at[ok].astype(np.float32))
    assert np.array_equal(np.isnan(got_at), np.isnan(got))


class TestDeproject(KernelChecks):
    kernel = staticmethod(geometry.deproject)

    def make_args(self, rng):
        c = _calib(rng)
        return (_depth(rng, c["depth_scale_m"]), np.float32(c["fx"]), np.float32(c["fy"]),
                np.float32(c["cx"]), np.float32(c["cy"]), np.float32(c["depth_scale_m"]))


class TestGroundLevel(KernelChecks):
    kernel = staticmethod(functools.partial(geometry.ground_level, search_m=0.15, bin_m=0.01,
                                            refine_m=0.02, stride=2))

    def make_args(self, rng):
        Y = rng.normal(0.02, 0.01, (H, W)).astype(np.float32)
        Z = rng.uniform(0.8, 1.4, (H, W)).astype(np.float32)
        return Y, Z, rng.random((H, W)) < 0.8, np.float32(rng.uniform(0.9, 1.3))


class TestGridResampleAt(KernelChecks):
    kernel = staticmethod(functools.partial(geometry.grid_resample_at, x0_m=-0.3, step_m=0.004,
                                            size=150, max_span=3))

    def make_args(self, rng):
        z = rng.uniform(1, 3, W).astype(np.float32)
        x = ((np.arange(W) - 31.5) * z / 380).astype(np.float32)
        return (rng.random(W).astype(np.float32), z, x, (0.5 * z / 380).astype(np.float32))


class TestRobotFrame(KernelChecks):
    kernel = staticmethod(geometry.to_robot_frame)

    def make_args(self, rng):
        x, y, z = (rng.normal(0, 1, (H, W)).astype(np.float32) for _ in range(3))
        return (x, y, z, np.float32(rng.uniform(0, 60)), np.float32(rng.uniform(1, 4)),
                np.float32(rng.uniform(-5, 5)))


class TestRadialImage(KernelChecks):
    kernel = staticmethod(geometry.radial_image)

    def make_args(self, rng):
        return (rng.random((H, W)).astype(np.float32), rng.random((H, W)).astype(np.float32),
                np.float32(rng.uniform(1, 4)))


class TestFrontRowRadial(KernelChecks):
    kernel = staticmethod(geometry.front_row_radial)

    def make_args(self, rng):
        return (rng.random((H, W)).astype(np.float32), rng.random((H, W)).astype(np.float32),
                rng.random((H, W)) < 0.5)


class TestFrontRowMode(KernelChecks):
    kernel = staticmethod(functools.partial(geometry.front_row_mode, bin_m=0.05, z_max_m=4.0,
                                            ground_m=0.1, min_frac=0.05, min_prominence=0.5,
                                            smooth_bins=2, stride=2))

    def make_args(self, rng):
        Y, Z = _rows_scene(rng, (0.8, 1.55), (400, 900))
        return Y, Z, rng.random((H, W)) < 0.9


class TestModeNear(KernelChecks):
    kernel = staticmethod(functools.partial(geometry.mode_near, half_m=0.2, bin_m=0.05,
                                            smooth_bins=2))

    def make_args(self, rng):
        return (np.round(rng.random(60) * 30).astype(np.float32),
                np.float32(rng.uniform(0.5, 2.5)))


class TestZHistogram(KernelChecks):
    kernel = staticmethod(functools.partial(geometry.z_histogram, bin_m=0.05, z_max_m=4.0,
                                            ground_m=0.1, stride=2))

    def make_args(self, rng):
        return (rng.uniform(0, 2, (H, W)).astype(np.float32),
                rng.uniform(0, 4, (H, W)).astype(np.float32), rng.random((H, W)) < 0.8)


class TestProminences(KernelChecks):
    kernel = staticmethod(geometry.prominences)

    def make_args(self, rng):
        return (rng.random(60).astype(np.float32),)


class TestBandMask(KernelChecks):
    kernel = staticmethod(functools.partial(geometry.band_mask, near_m=0.3, far_m=0.2))

    def make_args(self, rng):
        return (rng.uniform(0, 3, (H, W)).astype(np.float32), rng.random((H, W)) < 0.8,
                np.float32(rng.uniform(1, 2)))


class TestColumnMax(KernelChecks):
    kernel = staticmethod(geometry.column_max)

    def make_args(self, rng):
        return (rng.random((H, W)).astype(np.float32), rng.random((H, W)) < 0.3,
                rng.random((H, W)).astype(np.float32))


class TestGridResample(KernelChecks):
    kernel = staticmethod(functools.partial(geometry.grid_resample, x0_m=-0.3, step_m=0.004,
                                            size=150, max_span=3))

    def make_args(self, rng):
        z = rng.uniform(1, 3, W).astype(np.float32)
        x = ((np.arange(W) - 31.5) * z / 380).astype(np.float32)
        return rng.random(W).astype(np.float32), x, (0.5 * z / 380).astype(np.float32)


def np_edge_aware_mean(z, valid, noise_1m, radius, k_sigma):
    z = z.astype(np.float64)

    def one(z, axis):
        out = z.copy()
        n = z.shape[axis]
        for idx in np.ndindex(z.shape):
            if not valid[idx]:
                continue
            tol = k_sigma * noise_1m * z[idx] ** 2
            s = c = 0.0
            for k in range(-radius, radius + 1):
                j = list(idx)
                j[axis] += k
                if not 0 <= j[axis] < n:
                    continue
                j = tuple(j)
                if valid[j] and abs(z[j] - z[idx]) <= tol:
                    s += z[j]
                    c += 1
            out[idx] = s / c
        return out

    return one(one(z, 0), 1)


def test_edge_aware_mean_matches_numpy(rng):
    h, w = 20, 24
    z = np.where(np.arange(w)[None, :] < 12, 1.5, 3.0) + rng.normal(0, 0.01, (h, w))
    z = z.astype(np.float32)
    valid = rng.random((h, w)) < 0.85
    got = np.asarray(geometry.edge_aware_mean(z, valid, np.float32(0.004), radius=2,
                                              k_sigma=3.0))
    ref = np_edge_aware_mean(z, valid, 0.004, 2, 3.0)
    # near-threshold neighbours may be taken or not in float32: compare where the
    # decision is clear (>5e-5 m from the tolerance) -- nearly all pixels here
    np.testing.assert_allclose(got[valid], ref[valid], rtol=1e-5, atol=2e-5)
    np.testing.assert_array_equal(got[~valid], z[~valid])
    # the depth edge at u = 12 is kept sharp
    assert np.all(np.abs(got[valid & (np.arange(w)[None, :] == 11)] - 1.5) < 0.05)


def _edge_aware_mean_previous(z, valid, noise_1m, radius, k_sigma):
    """The previous formulation of :func:`geometry.edge_aware_mean` (zero padding, a
    validity plane and a test per tap), kept as an oracle for the faster one."""
    import jax
    import jax.numpy as jnp

    def one(z, tol, axis):
        n = z.shape[axis]
        pad = [(0, 0), (0, 0)]
        pad[axis] = (radius, radius)
        zp, vp = jnp.pad(z, pad), jnp.pad(valid, pad)
        s = jnp.zeros_like(z)
        c = jnp.zeros_like(z)
        for k in range(2 * radius + 1):
            zk = jax.lax.slice_in_dim(zp, k, k + n, axis=axis)
            vk = jax.lax.slice_in_dim(vp, k, k + n, axis=axis)
            ok = vk & (jnp.abs(zk - z) <= tol)
            s = s + jnp.where(ok, zk, 0.0)
            c = c + ok.astype(z.dtype)
        return jnp.where(valid, s / jnp.maximum(c, 1.0), z)

    kn = k_sigma * jnp.asarray(noise_1m, z.dtype)
    z1 = one(z, kn * z * z, 0)
    return one(z1, kn * z1 * z1, 1)


@pytest.mark.parametrize("radius", [1, 2, 3])
def test_edge_aware_mean_matches_previous_formulation(radius, rng):
    # depth steps, holes (also on the border) and noise at the tolerance's scale
    h, w = 48, 64
    base = np.where(np.arange(w)[None, :] < 30, 1.2, 2.6) + 0.3 * (np.arange(h)[:, None] > 30)
    z = (base + rng.normal(0, 0.02, (h, w))).astype(np.float32)
    valid = rng.random((h, w)) < 0.8
    valid[0, :5] = valid[:, -1] = True
    z = np.where(valid, z, rng.choice([0.0, 7.0], (h, w))).astype(np.float32)
    noise = np.float32(0.004)
    got = np.asarray(geometry.edge_aware_mean(z, valid, noise, radius=radius, k_sigma=3.0))
    ref = np.asarray(_edge_aware_mean_previous(z, valid, noise, radius, 3.0))
    # float32: the same taps summed in the same order; 1 ulp of slack for the compiler
    np.testing.assert_allclose(got, ref, rtol=2e-7, atol=0)
    np.testing.assert_array_equal(got[~valid], z[~valid])
    assert np.isfinite(got).all()


@pytest.mark.parametrize("radius", [1, 2, 3])
@pytest.mark.parametrize("h,w", [(1, 1), (2, 5), (4, 4), (5, 7), (7, 13)])
def test_edge_aware_mean_small_planes(radius, h, w, rng):
    """Planes no longer than 2-4 radii along an axis (no interior, or border strips that
    overlap): the padding-free interior and the padded end strips agree with the oracle."""
    z = rng.uniform(1.0, 1.05, (h, w)).astype(np.float32)
    valid = rng.random((h, w)) < 0.8
    z = np.where(valid, z, 0.0).astype(np.float32)
    noise = np.float32(0.004)
    got = np.asarray(geometry.edge_aware_mean(z, valid, noise, radius=radius, k_sigma=3.0))
    ref = np.asarray(_edge_aware_mean_previous(z, valid, noise, radius, 3.0))
    np.testing.assert_allclose(got, ref, rtol=2e-7, atol=0)
    np.testing.assert_array_equal(got[~valid], z[~valid])


class TestEdgeAwareMean(KernelChecks):
    kernel = staticmethod(functools.partial(geometry.edge_aware_mean, radius=2, k_sigma=3.0))

    def make_args(self, rng):
        z = rng.uniform(1, 3, (H, W)).astype(np.float32)
        return z, rng.random((H, W)) < 0.8, np.float32(0.004)


class TestCameraXY(KernelChecks):
    kernel = staticmethod(geometry.camera_xy)

    def make_args(self, rng):
        c = _calib(rng)
        return (rng.uniform(0.5, 3, (H, W)).astype(np.float32), np.float32(c["fx"]),
                np.float32(c["fy"]), np.float32(c["cx"]), np.float32(c["cy"]))


# ----------------------------------------------------------------------- depth noise at 1 m
def _plane_depth(rng, sigma_1m, scale, shape=(H, W)):
    """Depth of a tilted plane seen by a pinhole camera, with noise sigma_1m * z**2."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    fx = 400.0
    # plane n . p = d in camera coordinates: 1/z is linear in (u, v)
    a, b, c = rng.uniform(-0.2, 0.2), rng.uniform(0.1, 0.4), 1.0
    inv = (a * (u - w / 2) / fx + b * (h / 2 - v) / fx + c) / rng.uniform(1.5, 3.0)
    z = 1.0 / inv
    z = z + sigma_1m * z * z * rng.standard_normal(z.shape)
    return np.clip(np.round(z / scale), 1, 65535).astype(np.uint16)


@pytest.mark.parametrize("lag,row_stride", [(1, 1), (2, 4), (3, 2)])
def test_depth_noise_1m_matches_numpy(lag, row_stride, rng):
    from cropheight_jax.bench.reference import depth_noise_1m as ref
    scale = 0.0001
    d = _plane_depth(rng, 0.004, scale)
    d[rng.random(d.shape) < 0.3] = 0
    d[:, 20:30] = d[:, 20:30] // 2          # a depth edge: outliers the median ignores
    got = float(geometry.depth_noise_1m(d, np.float32(scale), lag=lag, row_stride=row_stride))
    np.testing.assert_allclose(got, ref(d, scale, lag=lag, row_stride=row_stride), rtol=1e-3)


@pytest.mark.parametrize("sigma_1m", [0.001, 0.004, 0.012])
def test_depth_noise_1m_recovers_a_plane_s_noise(sigma_1m, rng):
    d = _plane_depth(rng, sigma_1m, 0.0001, shape=(240, 320))
    got = float(geometry.depth_noise_1m(d, np.float32(0.0001)))
    np.testing.assert_allclose(got, sigma_1m, rtol=0.08)


def test_depth_noise_1m_is_nan_without_measured_triplets():
    d = np.zeros((H, W), np.uint16)
    d[:, ::3] = 1000                        # no three measured pixels 2 apart
    assert np.isnan(float(geometry.depth_noise_1m(d, np.float32(0.001))))
    with pytest.raises(ValueError, match="lag"):
        geometry.depth_noise_1m(d, 0.001, lag=0)


class TestDepthNoise1m(KernelChecks):
    kernel = staticmethod(geometry.depth_noise_1m)

    def make_args(self, rng):
        return _plane_depth(rng, 0.004, 0.0001), np.float32(0.0001)


# ---------------------------------------------------------------- edge fattening's rim
def np_fattened_rim(depth, noise_1m, scale, k):
    """float64 reference of :func:`geometry.fattened_rim` from SciPy's maximum filter (the
    outside of the frame and unmeasured pixels never win) and the docstring's jump;
    also the margin to the jump (m)."""
    from scipy import ndimage
    valid = depth > 0
    z = depth.astype(np.float64) * scale
    zv = np.where(valid, z, -np.inf)
    mx = functools.partial(ndimage.maximum_filter, mode="constant", cval=-np.inf)
    zf = np.where(valid, z, mx(zv, size=3))
    far = mx(zf, size=2 * k + 1)
    jump = (geometry.RIM_JUMP_ABS_M + geometry.RIM_JUMP_REL * z
            + geometry.RIM_JUMP_NOISE_K * noise_1m * z * z)
    return valid & (far - z > jump), far - z - jump


def _blocks(rng, h, w, scale, levels=(0.6, 0.63, 0.9, 1.5, 3.0), noise=0.003):
    z = rng.choice(levels, (h // 8 + 1, w // 8 + 1)).repeat(8, 0).repeat(8, 1)[:h, :w]
    return np.round((z + rng.normal(0, noise, (h, w))) / scale).astype(np.uint16)


@pytest.mark.parametrize("k", [1, 2, 3, 5])
@pytest.mark.parametrize("scale", [0.001, 0.0001])
def test_fattened_rim_matches_scipy(k, scale, rng):
    # blocks of depth 0.6-3 m (steps of cm to m), noise, dropouts also on the border
    h, w = 40, 56
    d = _blocks(rng, h, w, scale)
    d[rng.random((h, w)) < 0.2] = 0
    d[0, :7] = 0
    got = np.asarray(geometry.fattened_rim(d, np.float32(0.002), np.float32(scale), k=k))
    ref, margin = np_fattened_rim(d, 0.002, scale, k)
    clear = ~(np.abs(margin) < 1e-5)          # float32 decides the near-threshold pixels
    np.testing.assert_array_equal(got[clear], ref[clear])
    assert got.dtype == bool and not (got & (d == 0)).any() and ref.sum() > 0


def test_fattened_rim_finds_a_fattened_square_and_no_more():
    """A foreground square grown by k px over a farther plane: exactly the grown pixels,
    also where the sensor dropped the far side of the edge; none without a step."""
    h, w, k = 40, 40, 3
    z = np.full((h, w), 2000, np.uint16)                     # mm
    z[10:30, 12:28] = 1000                                   # the surface, 20 x 16 px
    fat = np.zeros((h, w), bool)
    fat[10 - k:30 + k, 12 - k:28 + k] = True
    zf = np.where(fat, np.uint16(1000), z)                   # the matcher's output
    one = (np.float32(0.001), np.float32(0.001))
    got = np.asarray(geometry.fattened_rim(zf, *one, k=k))
    grown = fat & (z > 1500)
    np.testing.assert_array_equal(got, grown)
    # the far side's first pixel dropped all around: the rim is still found
    ring = np.zeros((h, w), bool)
    ring[10 - k - 1:30 + k + 1, 12 - k - 1:28 + k + 1] = True
    z2 = np.where(ring & ~fat, np.uint16(0), zf)
    np.testing.assert_array_equal(np.asarray(geometry.fattened_rim(z2, *one, k=k)), grown)
    # a 2 cm step is no discontinuity; k = 0 finds nothing
    z3 = np.where(fat, np.uint16(1980), z)
    assert not np.asarray(geometry.fattened_rim(z3, *one, k=k)).any()
    assert not np.asarray(geometry.fattened_rim(zf, *one, k=0)).any()
    with pytest.raises(ValueError, match="k must be >= 0"):
        geometry.fattened_rim(zf, *one, k=-1)


def test_fattened_rim_undoes_the_generator_s_fattening():
    """On the generator's z-buffer fattened by k px (synth.depth.fatten_edges) with no
    noise and no dropout, every rim pixel is a fattened one, and most fattened pixels are
    found: not those of a gap narrower than 2k + 1 px between two nearer surfaces, which
    their rims fill (no farther pixel is left in view; here about a fifth)."""
    from cropheight_jax.synth import depth as sd
    scene = sd.build_scene(plot_order=[0], plot_height_m=[0.6], setup="A", seed=3,
                           frames_per_plot=4, alley_frames=0, frame_shape=(120, 160))
    keys = sd._zbuffer(scene, 2)
    k = 2
    fk = sd.fatten_edges(keys, k)
    scale = np.float32(sd.DEPTH_SCALE_M)
    mm = np.where(fk != sd._NO_HIT, fk >> np.uint32(8), 0).astype(np.uint16)
    got = np.asarray(geometry.fattened_rim(mm, np.float32(1e-4), scale, k=k))
    grown = fk != keys
    assert grown.sum() > 100
    assert (got & grown).sum() >= 0.75 * grown.sum()
    assert not (got & ~grown).any()


class TestFattenedRim(KernelChecks):
    kernel = staticmethod(functools.partial(geometry.fattened_rim, k=2))

    def make_args(self, rng):
        d = _blocks(rng, H, W, 0.001, levels=(0.8, 1.6))
        d[rng.random((H, W)) < 0.1] = 0
        return d, np.float32(0.002), np.float32(0.001)
