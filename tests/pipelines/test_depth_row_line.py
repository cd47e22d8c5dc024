"""``pipelines.depth.row_line`` (Z of the front row's plant line) vs an
independent float64 NumPy loop, and the narrow band it centres in
``frame_planes`` (``DepthConfig(row_line_half_m > 0)``) vs its definition.

Reference (:func:`ref_row_line`): per column, the maximum of Y over the masked
pixels and Z at the first (smallest) row reaching it -- the tie rule of
``geometry.column_max``; a column with no masked pixel, or with a masked NaN Y,
has no top; then the median of the tops and the median of Z over the columns
whose top is >= that median, each median of the non-NaN values as
``contours.masked_median`` defines it (mean of the two middle values for even
counts, NaN when there is none).

Tolerances:

| output | dtype | reference | tolerance |
| --- | --- | --- | --- |
| row line Z (random inputs) | float32 | NumPy float64 loop | <= 1 float32 ulp (one rounded midpoint), exact for an odd count of high columns |
| row line Z (plants on a line at z0, leaves in front) | float32 | z0 by construction | exact |
| row line, all-empty mask | float32 | NaN | exact |
| jit / vmap vs eager / per item | float32 | pipeline | kernel_base.JIT_TOL |
| frame_planes z_front with the row-line band | float32 | row_line of the default band's planes | exact; NumPy loop <= 1 ulp |
| frame_planes kept with the row-line band | bool | valid & zl - h <= Z <= zl + h (float32) | exact; = valid & abs(Z - zl) <= h away from 1e-6 m of the band edges |
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.pipelines import depth as P
from cropheight_jax.synth import depth as sd
from tests.kernels.kernel_base import KernelChecks

SHAPES = [(1, 1), (1, 7), (5, 1), (12, 9), (30, 40), (48, 64)]


# ---- reference --------------------------------------------------------------------------------
def _median(v: np.ndarray) -> float:
    """Median of the non-NaN entries (mean of the two middle ones), NaN if none; float64."""
    v = np.sort(np.asarray(v, np.float64)[~np.isnan(v)])
    n = v.size
    if n == 0:
        return np.nan
    return 0.5 * (v[(n - 1) // 2] + v[n // 2])


def ref_columns(Y, Z, mask):
    """Per-column (top, Z at the first row of the top, number of tied rows); NaN = no top."""
    h, w = Y.shape
    top = np.full(w, np.nan)
    zat = np.full(w, np.nan)
    for c in range(w):
        rows = [r for r in range(h) if mask[r, c]]
        ys = [float(Y[r, c]) for r in rows]
        if not rows or any(np.isnan(ys)):         # empty column, or a masked NaN height
            continue
        best = max(ys)
        first = next(r for r, y in zip(rows, ys) if y == best)
        top[c], zat[c] = best, float(Z[first, c])
    return top, zat


def ref_row_line(Y, Z, mask) -> float:
    top, zat = ref_columns(Y, Z, mask)
    med = _median(top)
    high = ~np.isnan(top) & (top >= med)
    return _median(np.where(high, zat, np.nan))


def _n_high(Y, Z, mask) -> int:
    top, zat = ref_columns(Y, Z, mask)
    return int(np.sum(~np.isnan(zat) & (top >= _median(top))))


def assert_ulp_close(got, ref, exact=False):
    got = float(np.asarray(got))
    if np.isnan(ref):
        assert np.isnan(got), got
        return
    tol = 0.0 if exact else float(np.spacing(np.float32(abs(ref))))
    assert abs(got - ref) <= tol, (got, ref, got - ref, tol)


# ---- random inputs ----------------------------------------------------------------------------
def random_frame(rng, shape, *, ties=False, empty_cols=True):
    """Y (heights), Z (distances), mask with some empty columns; ``ties``: few Y levels."""
    h, w = shape
    if ties:
        Y = (rng.integers(0, 4, shape) * 0.25).astype(np.float32)
    else:
        Y = rng.uniform(0.0, 3.0, shape).astype(np.float32)
    Z = rng.uniform(0.5, 2.5, shape).astype(np.float32)
    mask = rng.random(shape) < rng.uniform(0.2, 0.9)
    if empty_cols and w > 1:
        mask[:, rng.random(w) < 0.25] = False
    # pixels outside the mask must not matter, even NaN / huge ones
    Y[~mask & (rng.random(shape) < 0.3)] = np.nan
    Y[~mask & (rng.random(shape) < 0.1)] = 1e6
    Z[~mask & (rng.random(shape) < 0.3)] = np.nan
    return Y, Z, mask


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("ties", [False, True])
def test_row_line_matches_reference_on_random_frames(shape, ties, rng):
    f = jax.jit(P.row_line)
    n_nan = 0
    for _ in range(6):
        Y, Z, mask = random_frame(rng, shape, ties=ties)
        ref = ref_row_line(Y, Z, mask)
        got = f(Y, Z, mask)
        assert got.shape == () and got.dtype == jnp.float32
        assert_ulp_close(got, ref, exact=_n_high(Y, Z, mask) % 2 == 1)
        n_nan += np.isnan(ref)
    if shape[1] >= 9:
        assert n_nan < 6                               # the random masks are not all empty


def test_tie_rule_reads_z_at_the_first_row_of_the_top():
    """Columns whose maximum is reached on several rows read Z at the smallest row."""
    Y = np.array([[1.0, 2.0, 0.5],
                  [2.0, 2.0, 0.5],
                  [2.0, 1.0, 0.5]], np.float32)
    Z = np.array([[9.0, 1.5, 4.0],
                  [1.0, 9.0, 5.0],
                  [9.0, 9.0, 6.0]], np.float32)
    mask = np.ones((3, 3), bool)
    # tops 2, 2, 0.5 -> median 2 -> high = columns 0, 1 -> Z at rows 1 and 0: 1.0, 1.5
    assert ref_row_line(Y, Z, mask) == 1.25
    assert float(P.row_line(Y, Z, mask)) == 1.25
    mask[0, 1] = False                                 # column 1's first top is now row 1 (Z 9)
    assert ref_row_line(Y, Z, mask) == 5.0
    assert float(P.row_line(Y, Z, mask)) == 5.0


def test_masked_nan_height_empties_its_column():
    """column_max: a masked NaN Y gives no maximum, so the column has no top."""
    Y = np.array([[np.nan, 1.0, 3.0],
                  [5.0, 2.0, 1.0]], np.float32)
    Z = np.array([[7.0, 1.0, 2.0],
                  [8.0, 3.0, 4.0]], np.float32)
    mask = np.ones((2, 3), bool)
    # column 0 dropped; tops 2, 3 -> median 2.5 -> high = column 2 -> Z 2
    assert ref_row_line(Y, Z, mask) == 2.0
    assert float(P.row_line(Y, Z, mask)) == 2.0


@pytest.mark.parametrize("shape", [(1, 1), (20, 30)])
def test_all_empty_mask_is_nan(shape, rng):
    Y, Z, _ = random_frame(rng, shape)
    mask = np.zeros(shape, bool)
    assert np.isnan(ref_row_line(Y, Z, mask))
    assert np.isnan(float(P.row_line(Y, Z, mask)))
    assert np.isnan(float(jax.jit(P.row_line)(Y, Z, mask)))


def test_single_masked_pixel_gives_its_z(rng):
    Y, Z, _ = random_frame(rng, (10, 12))
    mask = np.zeros((10, 12), bool)
    mask[3, 7] = True
    Y[3, 7], Z[3, 7] = 0.4, 1.37
    assert float(P.row_line(Y, Z, mask)) == np.float32(1.37)


# ---- known truth: plants standing on a line, leaves in front ----------------------------------
def plants_on_a_line(rng, z0, h=60, w=80):
    """Plant columns (60 %): a stalk at Z = z0 up to a tall apex; leaves in front of it
    (Z < z0, lower than the apex) and short leaf-only columns elsewhere; background
    pixels (Z far behind) are outside the mask."""
    rows = np.arange(h, dtype=np.float64)[:, None]
    Y = np.broadcast_to((h - rows) / h * 2.5, (h, w)).astype(np.float32).copy()  # row 0 highest
    Z = np.full((h, w), z0 + 3.0, np.float32)                                    # background
    mask = np.zeros((h, w), bool)
    plant = rng.permutation(w) < int(0.6 * w)
    for c in range(w):
        if plant[c]:
            apex = int(rng.integers(2, 12))                 # Y from 2.1 to 2.4 m
            Z[apex:, c] = z0                                # stalk and panicle on the line
            mask[apex:, c] = True
            leaves = rng.random(h) < 0.5
            leaves[:apex + 3] = False                       # leaves lower than the apex
            Z[leaves, c] = z0 - rng.uniform(0.02, 0.25, leaves.sum())
        else:
            t = int(rng.integers(30, 50))                   # a short leaf column, Y <= 1.25 m
            Z[t:, c] = z0 - rng.uniform(0.02, 0.25, h - t)
            mask[t:, c] = True
    return Y, Z, mask


@pytest.mark.parametrize("z0", [0.45, 1.2, 2.05])
def test_plants_on_a_line_give_the_line(z0, rng):
    Y, Z, mask = plants_on_a_line(rng, z0)
    # non-trivial: most kept pixels lie in front of the line (the Z mode is not z0)
    assert np.mean(Z[mask] < np.float32(z0)) > 0.25
    assert Z[mask].mean() < z0 - 0.03
    assert ref_row_line(Y, Z, mask) == np.float32(z0)
    assert float(P.row_line(Y, Z, mask)) == np.float32(z0)


# ---- jit / vmap / recompiles (shared checks) --------------------------------------------------
class TestRowLineTransforms(KernelChecks):
    kernel = staticmethod(P.row_line)
    vmap_batch = 5

    def make_args(self, rng):
        return random_frame(rng, (24, 32))


def test_vmap_over_frames_matches_reference(rng):
    frames = [random_frame(rng, (24, 32)) for _ in range(7)]
    frames[3] = (frames[3][0], frames[3][1], np.zeros((24, 32), bool))    # an empty frame
    Y, Z, M = (np.stack(x) for x in zip(*frames))
    got = np.asarray(jax.jit(jax.vmap(P.row_line))(Y, Z, M))
    assert got.shape == (7,) and got.dtype == np.float32
    for i, (y, z, m) in enumerate(frames):
        assert_ulp_close(got[i], ref_row_line(y, z, m))
    assert np.isnan(got[3]) and np.isfinite(np.delete(got, 3)).all()


# ---- the option that uses it: frame_planes' narrow band ---------------------------------------
@pytest.fixture(scope="module")
def depth_frames():
    sc = sd.build_scene(plot_order=[0, 1], plot_height_m=[0.9, 1.6], setup="B", seed=5,
                        frames_per_plot=3, alley_frames=0, frame_shape=(120, 160))
    return sd.render_depth_frames(sc), P.DepthCalib.from_attrs(sc.calibration)


_planes = jax.jit(P.frame_planes, static_argnames=("cfg",))


@pytest.mark.parametrize("half_m", [0.05, 0.12])
def test_row_line_band_in_frame_planes(depth_frames, half_m):
    depth, cal = depth_frames
    cfg0 = DepthConfig()
    cfg1 = DepthConfig(row_line_half_m=half_m)
    for d in depth:
        base = jax.tree_util.tree_map(np.asarray, _planes(d, cal, cfg=cfg0))
        line = jax.tree_util.tree_map(np.asarray, _planes(d, cal, cfg=cfg1))
        for k in ("X", "Y", "Z", "z", "valid"):                    # same planes
            np.testing.assert_array_equal(getattr(line, k), getattr(base, k), err_msg=k)
        # z_front is the row line of the default (mode) band
        zl = np.float32(line.z_front)
        assert zl == np.float32(P.row_line(base.Y, base.Z, base.kept))
        assert_ulp_close(zl, ref_row_line(base.Y, base.Z, base.kept))
        assert np.isfinite(zl) and zl != base.z_front
        # kept is the band |Z - zl| <= half_m within valid (float32, as band_mask computes it)
        h32 = np.float32(half_m)
        Z, valid = line.Z, line.valid
        np.testing.assert_array_equal(line.kept, valid & (Z >= zl - h32) & (Z <= zl + h32))
        ideal = valid & (np.abs(Z.astype(np.float64) - float(zl)) <= half_m)
        edge = np.abs(np.abs(Z.astype(np.float64) - float(zl)) - half_m) < 1e-6
        assert not np.any((line.kept != ideal) & ~edge)
        # the option does change the band: narrower than the mode band, other pixels
        assert line.kept.sum() > 0.02 * valid.sum()
        assert line.kept.sum() < base.kept.sum()
        assert np.any(line.kept != base.kept)


def test_row_line_band_of_an_empty_frame_keeps_nothing(depth_frames):
    _, cal = depth_frames
    line = _planes(np.zeros((120, 160), np.uint16), cal, cfg=DepthConfig(row_line_half_m=0.05))
    assert np.isnan(float(line.z_front))
    assert not np.any(np.asarray(line.kept))
