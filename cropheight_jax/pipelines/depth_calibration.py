"""Camera pitch and mast height of a depth camera from the ground it sees.

The ground is the lowest surface in view: a plane fitted to the deprojected
points of a few depth frames by RANSAC that scores each candidate plane by its
inliers minus the points lying clearly *below* it (plants, leaves and the rows
behind are all above the ground), then refined by least squares on its
inliers. With the camera's y axis up and z forward, the ground plane
``n . p = d`` (unit normal n pointing up, towards the camera) gives (see
SEASON_FORMAT.md, ``Y = h + y cos θ - z sin θ``):

* pitch ``θ = atan2(-n_z, n_y)`` (degrees below horizontal),
* mast height ``h = -d`` (the camera's height above the plane),
* roll ``atan2(n_x, n_y)`` (should be ~0; reported as a check).

Pure functions; :func:`estimate_pitch_and_height` is the entry point (the CLI
wraps it). Frames are sub-sampled (``stride``) so the fit is cheap.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cropheight_jax.kernels import geometry


class GroundFit(NamedTuple):
    """Result of :func:`estimate_pitch_and_height`.

    Attributes:
      camera_pitch_deg: optical axis below horizontal (degrees).
      mast_height_m: optical centre above the ground plane (m).
      roll_deg: rotation about the optical axis implied by the plane (degrees).
      normal: (3,) unit ground normal in camera coordinates (pointing up).
      offset_m: plane offset d in ``n . p = d`` (= -mast height).
      inlier_fraction: fraction of the sampled valid points on the plane.
      rms_m: RMS distance of the inliers to the plane (m).
    """
    camera_pitch_deg: float
    mast_height_m: float
    roll_deg: float
    normal: np.ndarray
    offset_m: float
    inlier_fraction: float
    rms_m: float


def camera_points(depth: jnp.ndarray, fx, fy, cx, cy, depth_scale_m, *,
                  stride: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Deprojected camera points of depth frames, every ``stride`` rows and columns.

    Args:
      depth: (S, H, W) uint16 frames (0 = no measurement).
      fx, fy, cx, cy, depth_scale_m: intrinsics (pixels) and metres per unit.
      stride: sub-sampling step (static).

    Returns:
      (points (N, 3) float32, valid (N,) bool), N = S * ceil(H/stride) * ceil(W/stride).
    """
    def one(d):
        x, y, z, v = geometry.deproject(d, fx, fy, cx, cy, depth_scale_m)
        s = (slice(None, None, stride), slice(None, None, stride))
        return jnp.stack([x[s], y[s], z[s]], -1).reshape(-1, 3), v[s].reshape(-1)

    p, v = jax.vmap(one)(depth)
    return p.reshape(-1, 3), v.reshape(-1)


def plane_from_points(p: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The plane ``n . x = d`` through three points (unit n; zero n if degenerate).

    Args:
      p: (3, 3) float points (rows).

    Returns:
      (n (3,), d ()).
    """
    n = jnp.cross(p[1] - p[0], p[2] - p[0])
    norm = jnp.linalg.norm(n)
    n = jnp.where(norm > 1e-9, n / jnp.maximum(norm, 1e-12), 0.0)
    return n, jnp.dot(n, p[0])


def _orient_up(n, d):
    """Flips (n, d) so the camera (origin) is on the positive side (d < 0)."""
    s = jnp.where(d > 0, -1.0, 1.0)
    return n * s, d * s


def least_squares_plane(points: jnp.ndarray, weight: jnp.ndarray) -> tuple[jnp.ndarray,
                                                                          jnp.ndarray]:
    """Weighted total-least-squares plane (smallest eigenvector of the scatter matrix).

    Args:
      points: (N, 3) float.
      weight: (N,) float >= 0.

    Returns:
      (n (3,) unit normal, d ()) with ``n . x = d``.
    """
    w = weight / jnp.maximum(jnp.sum(weight), 1e-12)
    c = jnp.sum(points * w[:, None], axis=0)
    q = points - c
    cov = (q * w[:, None]).T @ q
    _, vec = jnp.linalg.eigh(cov)
    n = vec[:, 0]
    return n, jnp.dot(n, c)


@functools.partial(jax.jit, static_argnames=("n_hypotheses", "refine_iters"))
def fit_ground_plane(points: jnp.ndarray, valid: jnp.ndarray, key: jax.Array, *,
                     inlier_m: float | jnp.ndarray = 0.03, below_weight: float = 1.0,
                     n_hypotheses: int = 512, refine_iters: int = 3):
    """Lowest-surface RANSAC plane fit.

    Every hypothesis (a plane through three random valid points, all evaluated
    at once) is scored by ``#inliers - below_weight * #points more than
    3 inlier_m below it``; the best is refined by least squares on its inliers.

    Args:
      points: (N, 3) float32 camera points.
      valid: (N,) bool.
      key: PRNG key for the hypotheses.
      inlier_m: inlier distance (m).
      below_weight: penalty per point below the plane.
      n_hypotheses: number of candidate planes (static).
      refine_iters: least-squares refinements (static).

    Returns:
      (n (3,), d (), inlier_fraction (), rms ()) with the camera on the positive side.
    """
    N = points.shape[0]
    validf = valid.astype(jnp.float32)
    # sample among valid points: inverse CDF of the valid mask
    cdf = jnp.cumsum(validf)
    total = jnp.maximum(cdf[-1], 1.0)
    r = jax.random.uniform(key, (n_hypotheses, 3)) * total
    idx = jnp.clip(jnp.searchsorted(cdf, r, side="right"), 0, N - 1)
    tri = points[idx]                                     # (Hy, 3, 3)
    n, d = jax.vmap(plane_from_points)(tri)
    n, d = jax.vmap(_orient_up)(n, d)
    dist = points @ n.T - d[None, :]                      # (N, Hy) signed, + = above
    inl = (jnp.abs(dist) <= inlier_m) & valid[:, None]
    below = (dist < -3.0 * inlier_m) & valid[:, None]
    score = jnp.sum(inl, 0) - below_weight * jnp.sum(below, 0)
    score = jnp.where(jnp.linalg.norm(n, axis=1) > 0.5, score, -jnp.inf)
    b = jnp.argmax(score)
    nb, db = n[b], d[b]
    for _ in range(refine_iters):
        dd = points @ nb - db
        w = ((jnp.abs(dd) <= inlier_m) & valid).astype(jnp.float32)
        nb, db = least_squares_plane(points, w)
        nb, db = _orient_up(nb, db)
    dd = points @ nb - db
    w = (jnp.abs(dd) <= inlier_m) & valid
    frac = jnp.sum(w) / total
    rms = jnp.sqrt(jnp.sum(jnp.where(w, dd * dd, 0.0)) / jnp.maximum(jnp.sum(w), 1))
    return nb, db, frac, rms


def pitch_height_from_plane(n, d) -> tuple[float, float, float]:
    """(pitch_deg, mast_height_m, roll_deg) of a ground plane ``n . p = d`` (camera above)."""
    n = np.asarray(n, np.float64)
    d = float(d)
    if d > 0:
        n, d = -n, -d
    n = n / np.linalg.norm(n)
    pitch = math.degrees(math.atan2(-n[2], n[1]))
    roll = math.degrees(math.atan2(n[0], n[1]))
    return pitch, -d, roll


def estimate_pitch_and_height(depth, *, fx: float, fy: float, cx: float, cy: float,
                              depth_scale_m: float, stride: int = 8, inlier_m: float = 0.03,
                              n_hypotheses: int = 512, seed: int = 0,
                              n_points: int | None = None) -> GroundFit:
    """Estimates ``camera_pitch_deg`` and ``mast_height_m`` from depth frames showing ground.

    Args:
      depth: (S, H, W) or (H, W) uint16 frames (a few, ground visible between plants).
      fx, fy, cx, cy: intrinsics of the depth image (pixels).
      depth_scale_m: metres per depth unit.
      stride: pixel sub-sampling of each frame.
      inlier_m: plane inlier distance (m), a few times the depth noise at the ground.
      n_hypotheses: RANSAC hypotheses.
      seed: PRNG seed (the result is deterministic given it).
      n_points: fit exactly this many points: the valid ones evenly thinned, or padded
        with invalid ones (one compiled fit for any frame shape and count); None: every
        sampled point.

    Returns:
      :class:`GroundFit`.

    Raises:
      ValueError: no valid depth, or no plane found.
    """
    d = np.asarray(depth)
    if d.ndim == 2:
        d = d[None]
    if d.ndim != 3 or d.dtype != np.uint16:
        raise ValueError(f"depth must be (S, H, W) or (H, W) uint16, got {d.dtype} {d.shape}")
    p, v = camera_points(jnp.asarray(d), jnp.float32(fx), jnp.float32(fy), jnp.float32(cx),
                         jnp.float32(cy), jnp.float32(depth_scale_m), stride=int(stride))
    if not bool(jnp.any(v)):
        raise ValueError("no valid depth in the calibration frames")
    if n_points is not None:
        p, v = _fixed_count(np.asarray(p), np.asarray(v), int(n_points))
    n, off, frac, rms = fit_ground_plane(p, v, jax.random.PRNGKey(seed), inlier_m=inlier_m,
                                         n_hypotheses=int(n_hypotheses))
    n = np.asarray(n, np.float64)
    if not np.all(np.isfinite(n)) or np.linalg.norm(n) < 0.5:
        raise ValueError("no ground plane found in the calibration frames")
    pitch, h, roll = pitch_height_from_plane(n, float(off))
    return GroundFit(camera_pitch_deg=pitch, mast_height_m=h, roll_deg=roll, normal=n,
                     offset_m=float(off), inlier_fraction=float(frac), rms_m=float(rms))


#: Smallest inlier distance (m) of the ground fit, and the ground's height noise (standard
#: deviations) it widens to (:func:`ground_inlier_m`).
GROUND_INLIER_M = 0.03
GROUND_INLIER_SIGMAS = 1.0


def ground_inlier_m(noise_1m: float, *, mast_height_m: float, z_m: float) -> float:
    """The ground fit's inlier distance (m) for a depth noise ``noise_1m`` (m at 1 m).

    A ground point at range ``r`` (here the ground at the row's distance ``z_m``
    from a camera ``mast_height_m`` up) has depth noise ``noise_1m r**2`` along its
    ray, which points down by ``asin(h / r)``: height noise ``noise_1m r h``. The
    inlier distance is :data:`GROUND_INLIER_SIGMAS` of it, at least
    :data:`GROUND_INLIER_M` (so a noisier sensor does not push the lowest-surface fit,
    which penalises points below the plane, under the ground).
    """
    h = float(mast_height_m)
    r = math.hypot(h, float(z_m))
    sigma = float(noise_1m) * r * h
    if not math.isfinite(sigma):
        return GROUND_INLIER_M
    return max(GROUND_INLIER_M, GROUND_INLIER_SIGMAS * sigma)


#: (frames, rows, columns) of the canvas :func:`session_ground_fit` thins frames onto
GROUND_CANVAS = (8, 128, 128)


def session_ground_fit(frames, *, fx: float, fy: float, cx: float, cy: float,
                       depth_scale_m: float, n_points: int = 16384,
                       inlier_m: float = GROUND_INLIER_M) -> GroundFit:
    """:func:`estimate_pitch_and_height` with one compiled program for every frame shape.

    The frames are thinned by the smallest stride (8 or more) that fits them onto the
    :data:`GROUND_CANVAS` (the intrinsics scaled to match: pixel ``u = stride * j``),
    padded with "no measurement" to it, and the valid points thinned or padded to
    ``n_points``: every session of a run, whatever its frames, reuses the same compiled
    deprojection and fit (the engine's per-session ground check).

    Args:
      frames: (S, H, W) uint16 depth frames (the first GROUND_CANVAS[0] are used).
      fx, fy, cx, cy, depth_scale_m: the session's intrinsics and depth scale.
      n_points: points the fit sees.
      inlier_m: plane inlier distance (m; :func:`ground_inlier_m`).

    Returns:
      :class:`GroundFit` in the frames' own (full-resolution) terms.

    Raises:
      ValueError: as :func:`estimate_pitch_and_height`.
    """
    d = np.asarray(frames)
    if d.ndim == 2:
        d = d[None]
    if d.ndim != 3 or d.dtype != np.uint16:
        raise ValueError(f"frames must be (S, H, W) or (H, W) uint16, got {d.dtype} {d.shape}")
    S, H, W = GROUND_CANVAS
    stride = max(8, -(-d.shape[1] // H), -(-d.shape[2] // W))
    small = d[:S, ::stride, ::stride]
    canvas = np.zeros(GROUND_CANVAS, np.uint16)
    canvas[:small.shape[0], :small.shape[1], :small.shape[2]] = small
    return estimate_pitch_and_height(canvas, fx=fx / stride, fy=fy / stride, cx=cx / stride,
                                     cy=cy / stride, depth_scale_m=depth_scale_m, stride=1,
                                     n_points=n_points, inlier_m=inlier_m)


def _fixed_count(p: np.ndarray, v: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Exactly ``n`` points: the valid ones of ``p`` evenly thinned to ``n`` (in their
    frame, row, column order), or all of them padded with invalid zeros."""
    if n < 3:
        raise ValueError(f"n_points must be >= 3, got {n}")
    good = np.flatnonzero(v)
    if good.size > n:
        good = good[np.linspace(0, good.size - 1, n).round().astype(np.int64)]
    out = np.zeros((n, 3), np.float32)
    out[:good.size] = p[good]
    return out, np.arange(n) < good.size


def ground_offset_at(calibration, *, camera_pitch_deg: float, mast_height_m: float,
                     z_m: float, roll_deg: float = 0.0, x_m: float = 0.0) -> float:
    """Height the calibration gives the ground a fit found, at horizontal distance ``z_m``.

    Args:
      calibration: the session's ``camera_pitch_deg``, ``mast_height_m`` and optional
        ``camera_roll_deg`` (absent = 0; its file attributes).
      camera_pitch_deg, mast_height_m, roll_deg: the rig as the ground fitted to its frames
        gives it (:func:`estimate_pitch_and_height`).
      z_m: horizontal distance from the camera (m), e.g. the measured row's.
      x_m: distance along the row from the optical axis's plane (m; the frame's edges at
        the row show what a wrong roll does).

    Returns:
      ``Y`` (m) of the fitted ground's point at ``(x_m, z_m)`` under the calibration: 0
      when the two agree; a mast height set ``dh`` too high gives ``+dh`` (every height
      then reads ``dh`` too high), a pitch set too steep a negative offset growing with
      ``z_m``, a roll off by ``dr`` one growing with ``x_m`` (about ``x_m sin dr``).
    """
    tg, hg, rg = math.radians(camera_pitch_deg), float(mast_height_m), math.radians(roll_deg)
    tf = math.radians(float(calibration["camera_pitch_deg"]))
    hf = float(calibration["mast_height_m"])
    rf = math.radians(float(calibration.get("camera_roll_deg", 0.0)))
    # level camera coords of the fitted ground's point (X, Y=0, Z), then the rolled camera's
    yl = -hg * math.cos(tg) + z_m * math.sin(tg)
    z = hg * math.sin(tg) + z_m * math.cos(tg)
    x, y = x_m * math.cos(rg) + yl * math.sin(rg), -x_m * math.sin(rg) + yl * math.cos(rg)
    # the calibration's robot frame (geometry.to_robot_frame)
    y = x * math.sin(rf) + y * math.cos(rf)
    return hf + y * math.cos(tf) - z * math.sin(tf)


def view_edges_x(calibration, *, camera_pitch_deg: float, mast_height_m: float, z_m: float,
                 width: int) -> tuple[float, float]:
    """X (m) of the frame's left and right edges on the ground at horizontal distance
    ``z_m`` (a level camera of the fitted pitch and mast height; ``fx``, ``cx`` from the
    calibration, ``width`` the frame's columns)."""
    tg, hg = math.radians(camera_pitch_deg), float(mast_height_m)
    zc = hg * math.sin(tg) + z_m * math.cos(tg)
    fx, cx = float(calibration["fx"]), float(calibration["cx"])
    return -zc * (cx + 0.5) / fx, zc * (width - 0.5 - cx) / fx
