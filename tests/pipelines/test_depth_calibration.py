"""Pitch / mast height from the ground: analytic planes with clutter and synthetic fields.

Tolerances: pitch 0.5 deg and mast height 2 cm on noisy synthetic depth (the
sensor noise at the far ground is several cm); 0.05 deg / 2 mm on a clean plane.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from cropheight_jax.pipelines import depth_calibration as dc

H, W = 120, 160
INTR = dict(fx=96.0, fy=96.0, cx=79.5, cy=59.5, depth_scale_m=0.001)


def plane_depth(pitch_deg, h, rng, *, noise=0.0, clutter=0):
    """Depth (mm) of the ground plane Y = 0 seen by the camera, with boxes standing on it."""
    t = math.radians(pitch_deg)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    yd = -(v - INTR["cy"]) / INTR["fy"]
    den = math.sin(t) - yd * math.cos(t)          # ray hits Y = 0 at z = h / den
    z = np.where(den > 1e-3, h / np.where(den > 1e-3, den, 1.0), 0.0)
    z = np.where(z < 8.0, z, 0.0)
    for _ in range(clutter):                      # objects above the ground: nearer returns
        u0, v0 = rng.integers(0, W - 30), rng.integers(0, H - 30)
        z[v0:v0 + 25, u0:u0 + 25] *= rng.uniform(0.5, 0.85)
    z = z + noise * z * z * rng.standard_normal(z.shape)
    return np.where(z > 0.1, np.round(z * 1000), 0).astype(np.uint16)


def test_camera_points_match_deprojection(rng):
    d = rng.integers(0, 4000, (2, 12, 16)).astype(np.uint16)
    p, v = dc.camera_points(d, 50.0, 51.0, 7.5, 5.5, 0.001, stride=2)
    vv, uu = np.mgrid[0:12:2, 0:16:2]
    z = d[:, ::2, ::2] * 0.001
    ref = np.stack([(uu - 7.5) * z / 50.0, -(vv - 5.5) * z / 51.0, z], -1).reshape(-1, 3)
    np.testing.assert_allclose(np.asarray(p), ref, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(v), (d[:, ::2, ::2] > 0).reshape(-1))


def test_least_squares_plane_matches_numpy_svd(rng):
    pts = rng.normal(0, 1, (200, 3)) * [2.0, 0.05, 1.5] + [0.3, -2.0, 1.0]
    w = (rng.random(200) < 0.7).astype(np.float64)
    n, d = dc.least_squares_plane(pts.astype(np.float32), w.astype(np.float32))
    q = pts[w > 0]
    c = q.mean(0)
    ref = np.linalg.svd(q - c)[2][-1]
    n = np.asarray(n, np.float64)
    assert abs(abs(n @ ref) - 1) < 1e-5
    np.testing.assert_allclose(float(d), float(np.sign(n @ ref) * ref @ c), atol=1e-4)


@pytest.mark.parametrize("pitch,h", [(45.0, 3.2), (55.0, 3.6), (30.0, 1.5)])
def test_clean_plane_with_clutter(pitch, h, rng):
    d = np.stack([plane_depth(pitch, h, rng, clutter=6) for _ in range(2)])
    g = dc.estimate_pitch_and_height(d, stride=2, **INTR)
    assert abs(g.camera_pitch_deg - pitch) < 0.05
    assert abs(g.mast_height_m - h) < 0.002
    assert abs(g.roll_deg) < 0.05


def test_noisy_plane_with_objects_above(rng):
    d = np.stack([plane_depth(50.0, 2.8, rng, noise=0.003, clutter=10) for _ in range(3)])
    g = dc.estimate_pitch_and_height(d, stride=2, **INTR)
    assert abs(g.camera_pitch_deg - 50.0) < 0.3
    assert abs(g.mast_height_m - 2.8) < 0.02
    assert 0.3 < g.inlier_fraction <= 1.0


@pytest.mark.parametrize("setup", ["A", "B"])
def test_synthetic_field_setups(setup):
    from cropheight_jax.synth import depth as sd
    sc = sd.build_scene(plot_order=[0, 1], plot_height_m=[0.6, 2.0], setup=setup, seed=11,
                        frames_per_plot=8)
    d = sd.render_depth_frames(sc, [1, 6, 11])
    c = sc.calibration
    g = dc.estimate_pitch_and_height(d, fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"],
                                     depth_scale_m=c["depth_scale_m"])
    assert abs(g.camera_pitch_deg - c["camera_pitch_deg"]) < 0.5
    assert abs(g.mast_height_m - c["mast_height_m"]) < 0.02


@pytest.mark.parametrize("shape,pitch,h", [((120, 160), 45.0, 3.2), ((480, 640), 55.0, 3.6),
                                           ((1080, 1920), 35.0, 2.0)])
def test_session_ground_fit_on_any_frame_shape_with_one_program(shape, pitch, h):
    """The engine's fit thins any frames onto one canvas (intrinsics scaled) and fits a
    fixed number of points: the same rig as the full fit, from one compiled program."""
    Hs, Ws = shape
    f = 0.6 * Ws
    intr = dict(fx=f, fy=f, cx=(Ws - 1) / 2, cy=(Hs - 1) / 2, depth_scale_m=0.001)
    t = math.radians(pitch)
    v, u = np.mgrid[0:Hs, 0:Ws].astype(np.float64)
    den = math.sin(t) + (v - intr["cy"]) / f * math.cos(t)
    z = np.where(den > 1e-3, h / np.where(den > 1e-3, den, 1.0), 0.0)
    z = np.where(z < 8.0, z, 0.0)
    z[Hs // 3:Hs // 2, Ws // 4:Ws // 2] *= 0.7                  # an object above the ground
    d = np.where(z > 0.1, np.round(z * 1000), 0).astype(np.uint16)
    frames = np.stack([d, np.roll(d, 7, axis=1)])
    g = dc.session_ground_fit(frames, **intr)
    assert abs(g.camera_pitch_deg - pitch) < 0.1 and abs(g.mast_height_m - h) < 0.005
    n_before = dc.fit_ground_plane._cache_size()
    dc.session_ground_fit(frames[:1, : Hs // 2 + 1], **intr)         # another shape
    assert dc.fit_ground_plane._cache_size() == n_before


def test_errors():
    with pytest.raises(ValueError):
        dc.estimate_pitch_and_height(np.zeros((2, 8, 8), np.uint16), **INTR)
    with pytest.raises(ValueError):
        dc.estimate_pitch_and_height(np.zeros((2, 8, 8), np.float32), **INTR)


def test_pitch_height_from_plane_orientation():
    t = math.radians(40)
    n = np.array([0.0, math.cos(t), -math.sin(t)])
    for s in (1, -1):                                  # either orientation of the normal
        p, h, r = dc.pitch_height_from_plane(s * n, s * -2.5)
        assert abs(p - 40) < 1e-9 and abs(h - 2.5) < 1e-12 and abs(r) < 1e-9


def test_ground_inlier_widens_with_the_noise_at_the_ground():
    from cropheight_jax.pipelines.depth_calibration import (GROUND_INLIER_M, GROUND_INLIER_SIGMAS,
                                                            ground_inlier_m)
    assert ground_inlier_m(1e-4, mast_height_m=3.0, z_m=1.0) == GROUND_INLIER_M
    assert ground_inlier_m(float("nan"), mast_height_m=3.0, z_m=1.0) == GROUND_INLIER_M
    r = (3.0 ** 2 + 1.0 ** 2) ** 0.5
    assert ground_inlier_m(0.01, mast_height_m=3.0, z_m=1.0) == pytest.approx(
        GROUND_INLIER_SIGMAS * 0.01 * r * 3.0)
