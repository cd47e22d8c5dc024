"""Synthetic top-down depth sessions of sorghum rows, with known plant heights.

A RealSense-like stereo depth camera on a mast (height ``mast_height_m``,
optical axis ``camera_pitch_deg`` below horizontal) travels along X past
three rows of sorghum: the measured row at horizontal distance
``row_distance_m`` and two rows behind it (``ROW_SPACING_M`` apart) that belong
to other plots and genotypes -- usually taller than the short measured plots,
so a method that takes the highest point of each image column without a
front-row filter overestimates them.

Geometry (``SEASON_FORMAT.md``): camera x right, y up, z forward; robot X
along travel (parallel to x), Y up from the ground (the plane ``Y = 0``, with a
few millimetres of roughness, clods under half a metre, and optionally a relief,
:class:`Relief`, which the plants stand on), Z horizontal towards the rows. A world point
``(X, Y, Z)`` seen from a camera at travel position ``xc`` has camera
coordinates ``x = X - xc``, ``y = (Y - h) cos t + Z sin t``,
``z = (h - Y) sin t + Z cos t`` and lands on pixel ``u = cx + fx x / z``,
``v = cy - fy y / z`` (the inverse of ``Y = h + y cos t - z sin t``,
``Z = y sin t + z cos t``).

Scene: a plant is a (slightly leaning) stalk, drooping curved leaves
(alternating sides, any azimuth, reaching at most ``LEAF_REACH_MAX_M`` from the
stalk) and an ellipsoidal panicle on top; the plant's height, the truth, is the
apex of its panicle. Plant heights are ``plot mean * (1 + cv * n)``, ``n`` standard
normal clipped to +-2.5 (``cv`` the plot's height CV, default :data:`PLANT_HEIGHT_CV`);
plants stand every ``plant_spacing_m`` along a row (default :data:`PLANT_SPACING_M`),
jittered in proportion (:data:`PLANT_JITTER_M` at the default). The rendering splats points sampled on
every surface (spacing ``SAMPLE_SPACING_PX`` pixels at the point's depth) into a
z-buffer over the analytically intersected ground; only the camera's X changes
between frames, so each point's row ``v`` and depth ``z`` are computed once.

Sensor model (``noise=True``): Gaussian depth noise with
``sigma = NOISE_SIGMA_1M_M * z**2``; no measurement (0) in the stereo occlusion
band left of near objects (baseline ``STEREO_BASELINE_M``), on the far side of
depth discontinuities (probability ``EDGE_FAR_DROP_P``) and their near side
(``EDGE_NEAR_DROP_P``), on thin stalks (``STALK_DROP_P``), in a few random
holes and salt dropouts, and beyond ``MAX_RANGE_M``. Depth is stored in
millimetres (``depth_scale_m = 0.001``).
"""
from __future__ import annotations

import math
from collections import OrderedDict
import dataclasses
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import h5py
import numpy as np

from cropheight_jax.config.depth import EDGE_FATTENING_MAX_PX  # noqa: F401 - a scene's limit too
from cropheight_jax.io.season_writer import create_session, write_truth

#: Mast / pitch set-ups; ``row_distance_m`` is the horizontal distance Z of the measured row.
SETUPS: dict[str, dict[str, float]] = {
    "A": {"mast_height_m": 3.2, "camera_pitch_deg": 45.0, "row_distance_m": 1.2},
    "B": {"mast_height_m": 3.6, "camera_pitch_deg": 55.0, "row_distance_m": 1.0},
}
#: Distance between crop rows (m).
ROW_SPACING_M = 0.75
#: Rows rendered: the measured one and the rows behind it.
N_ROWS = 3
#: Nominal travel between frames (m) and its relative jitter (standard deviation).
TRAVEL_M = 0.05
TRAVEL_JITTER = 0.08
#: Frame rate (Hz) of the timestamps.
FRAME_RATE_HZ = 6.0
#: Nominal plant spacing along a row (m), jitter (m, s.d.) and the fraction of missing plants.
PLANT_SPACING_M = 0.06
PLANT_JITTER_M = 0.012
MISSING_PLANT_P = 0.04
#: Relative standard deviation of plant heights around the plot mean.
PLANT_HEIGHT_CV = 0.065
#: Range of the genotype means (m) of the plots in the rows behind the measured one.
BACK_ROW_HEIGHT_M = (1.1, 2.5)
#: Largest horizontal reach of a leaf's midrib from its stalk (m).
LEAF_REACH_MAX_M = 0.36
#: Point sampling spacing on surfaces, in pixels at the point's depth.
SAMPLE_SPACING_PX = 0.8
#: RealSense D435-like intrinsics of a 640x480 depth image (scaled to other sizes).
INTRINSICS_640x480 = {"fx": 385.2, "fy": 384.6, "cx": 321.3, "cy": 237.7}
#: Metres per depth unit.
DEPTH_SCALE_M = 0.001
#: Depth noise standard deviation at 1 m (m); it grows with z**2.
NOISE_SIGMA_1M_M = 0.0025
#: Stereo baseline (m) of the occlusion band model.
STEREO_BASELINE_M = 0.05
#: Depth jump (m) counted as a discontinuity: ``EDGE_JUMP_ABS_M + EDGE_JUMP_REL * z``.
EDGE_JUMP_ABS_M = 0.03
EDGE_JUMP_REL = 0.03
#: Dropout probabilities: far / near side of a discontinuity, stalk pixels, any pixel.
EDGE_FAR_DROP_P = 0.7
EDGE_NEAR_DROP_P = 0.2
STALK_DROP_P = 0.3
SALT_DROP_P = 0.003
#: Mean number of random holes per frame and their radius range (pixels at 640 wide).
HOLES_PER_FRAME = 2.5
HOLE_RADIUS_PX = (2.0, 9.0)
#: Largest depth the sensor reports (m); farther returns are 0.
MAX_RANGE_M = 10.0
#: Ground roughness: RMS height (m) of the periodic random field of GROUND_MAP_N^2 cells whose
#: short components are the roughness (below; the roughness itself is about 4.5 mm RMS).
GROUND_RMS_M = 0.006
#: The roughness keeps the components of that field shorter than this (m): clods, which no
#: plant's base follows; the ground's shape over longer stretches is its relief.
ROUGHNESS_MAX_WAVELENGTH_M = 0.5
GROUND_CELL_M = 0.01
GROUND_MAP_N = 512

#: Pixel labels returned by :func:`render_depth_frames` (``return_labels=True``).
LABEL_NONE = 0
LABEL_GROUND = 1
#: Plant labels are ``LABEL_PLANT0 + 3 * row + part`` (row 0 = measured).
LABEL_PLANT0 = 2
PART_STALK, PART_LEAF, PART_PANICLE = 0, 1, 2

_TILE_M = 0.5          # plants are generated in tiles of this length along X
_TILE_MARGIN_M = 0.5   # a plant's points lie within this distance of its stalk in X
_STALK_SEGMENTS = 4    # stalk sampled in segments, each with its own spacing
_KQ_SCALE = 60.0       # quantisation of fx/z for the per-tile visibility cut
_NO_HIT = np.uint32(0xFFFFFFFF)
_U_OFFSET = 4096       # keeps u positive before the float -> int conversion (floor)
_CHUNK_FRAMES = 8


def intrinsics(frame_shape: Sequence[int]) -> dict[str, float]:
    """RealSense-like pinhole intrinsics for an (H, W) depth image."""
    h, w = int(frame_shape[0]), int(frame_shape[1])
    sx, sy = w / 640.0, h / 480.0
    i = INTRINSICS_640x480
    return {"fx": i["fx"] * sx, "fy": i["fy"] * sy,
            "cx": (i["cx"] + 0.5) * sx - 0.5, "cy": (i["cy"] + 0.5) * sy - 0.5}


@dataclass(frozen=True)
class Rig:
    """A camera rig and the rows it passes (one synthetic depth session's conditions).

    Attributes:
      mast_height_m: height of the optical centre above ground (m).
      camera_pitch_deg: optical axis below horizontal (degrees).
      row_distance_m: horizontal distance Z of the measured row (m).
      row_spacing_m: distance between crop rows (m).
      hfov_deg: horizontal field of view (degrees); None = the RealSense-like
        :data:`INTRINSICS_640x480` scaled to the frame.
      principal_offset: (du, dv) principal point offset from the image centre, as
        fractions of (W, H) (used with ``hfov_deg``).
      n_rows: rows rendered, the measured one first.
      camera_roll_deg: roll ρ of the camera about its optical axis (degrees), with the
        sign of :func:`cropheight_jax.kernels.geometry.to_robot_frame` (the ground fit's
        ``roll_deg``); the frames are rendered by a level camera on a wider canvas and
        sampled (nearest pixel) where the rolled camera's rays fall.
    """
    mast_height_m: float
    camera_pitch_deg: float
    row_distance_m: float
    row_spacing_m: float = 0.75
    hfov_deg: float | None = None
    principal_offset: tuple[float, float] = (0.0, 0.0)
    n_rows: int = 3
    camera_roll_deg: float = 0.0

    @classmethod
    def from_setup(cls, setup: "str | Rig") -> "Rig":
        """The rig of a :data:`SETUPS` key (a Rig is returned as it is)."""
        if isinstance(setup, Rig):
            return setup
        if setup not in SETUPS:
            raise ValueError(f"setup must be one of {sorted(SETUPS)} or a Rig, got {setup!r}")
        return cls(row_spacing_m=ROW_SPACING_M, n_rows=N_ROWS, **SETUPS[setup])

    def intrinsics(self, frame_shape: Sequence[int]) -> dict[str, float]:
        """Pinhole intrinsics (fx, fy, cx, cy) of an (H, W) depth image of this rig."""
        if self.hfov_deg is None:
            return intrinsics(frame_shape)
        h, w = int(frame_shape[0]), int(frame_shape[1])
        f = (w / 2.0) / math.tan(math.radians(self.hfov_deg) / 2)
        du, dv = self.principal_offset
        return {"fx": f, "fy": f * INTRINSICS_640x480["fy"] / INTRINSICS_640x480["fx"],
                "cx": (w - 1) / 2.0 + du * w, "cy": (h - 1) / 2.0 + dv * h}

    def describe(self) -> dict:
        """The rig as plain numbers (for tables and JSON)."""
        return {"mast_height_m": self.mast_height_m, "camera_pitch_deg": self.camera_pitch_deg,
                "row_distance_m": self.row_distance_m, "row_spacing_m": self.row_spacing_m,
                "hfov_deg": self.hfov_deg, "principal_offset": list(self.principal_offset),
                "camera_roll_deg": self.camera_roll_deg}


@dataclass(frozen=True)
class Relief:
    """The ground's relief under the rows, relative to the ground under the camera.

    A smooth height field ``g(X, Z) = rms_m sqrt(2 / K) sum_k cos(2 pi (X cos a_k + Z sin a_k)
    / wavelength_k + phase_k)`` (``K`` components); the vehicle rides the ground under
    the camera, so the ground (and every plant's base) at ``(X, Z)`` stands
    ``g(X, Z) - g(X, 0)`` above the plane ``Y = 0`` the calibration describes. Plant
    heights (the truth) stay measured from their own base.

    Attributes:
      rms_m: the field's RMS height (m).
      wavelength_m: (K,) each component's wavelength (m).
      direction_rad: (K,) each component's direction off the X axis (radians).
      phase: (K,) each component's phase (radians).
    """
    rms_m: float
    wavelength_m: tuple[float, ...]
    direction_rad: tuple[float, ...]
    phase: tuple[float, ...]

    def _field(self, X, Z):
        X = np.asarray(X, np.float64)
        Z = np.asarray(Z, np.float64)
        out = np.zeros(np.broadcast(X, Z).shape)
        for lam, a, ph in zip(self.wavelength_m, self.direction_rad, self.phase):
            out += np.cos(2 * np.pi * (X * math.cos(a) + Z * math.sin(a)) / lam + ph)
        return self.rms_m * math.sqrt(2.0 / max(len(self.wavelength_m), 1)) * out

    def height(self, X, Z) -> np.ndarray:
        """The ground's height (m) at robot-frame ``(X, Z)`` above the plane ``Y = 0``."""
        return self._field(X, Z) - self._field(X, np.zeros_like(np.asarray(Z, np.float64)))

    def describe(self, row_z_m: float, x_m) -> dict:
        """The relief as plain numbers: its field's RMS and the RMS of the ground's
        height along the measured row (at ``row_z_m``, over the positions ``x_m``)."""
        h = self.height(np.asarray(x_m, np.float64), float(row_z_m))
        return {"relief_rms_m": round(self.rms_m, 4),
                "relief_row_rms_m": round(float(np.sqrt(np.mean(h ** 2))), 4)}


def _roll_canvas(intr: Mapping[str, float], H: int, W: int, roll_deg: float):
    """The level camera's canvas for an (H, W) camera rolled by ``roll_deg``.

    Returns:
      (pad_u, pad_v, index): the canvas is (H + 2 pad_v, W + 2 pad_u) with its principal
      point moved by the pads; ``index`` (H*W,) int64 the canvas pixel (flat) each rolled
      pixel sees (nearest), None when the roll is 0.
    """
    if roll_deg == 0:
        return 0, 0, None
    r = math.radians(roll_deg)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    xn = (u - intr["cx"]) / intr["fx"]
    yn = -(v - intr["cy"]) / intr["fy"]
    xl = xn * math.cos(r) - yn * math.sin(r)          # geometry.to_robot_frame's level camera
    yl = xn * math.sin(r) + yn * math.cos(r)
    ul = np.floor(intr["cx"] + intr["fx"] * xl + 0.5)
    vl = np.floor(intr["cy"] - intr["fy"] * yl + 0.5)
    pu = int(max(0.0, -ul.min(), ul.max() - (W - 1))) + 1
    pv = int(max(0.0, -vl.min(), vl.max() - (H - 1))) + 1
    index = (vl + pv).astype(np.int64) * (W + 2 * pu) + (ul + pu).astype(np.int64)
    return pu, pv, index.ravel()


@dataclass(frozen=True)
class _Camera:
    h: float
    pitch_rad: float
    fx: float
    fy: float
    cx: float
    cy: float
    H: int
    W: int

    @property
    def sin(self) -> float:
        return math.sin(self.pitch_rad)

    @property
    def cos(self) -> float:
        return math.cos(self.pitch_rad)

    def yz(self, Y, Z):
        """Camera y, z of robot-frame heights Y and distances Z."""
        dY = Y - self.h
        return dY * self.cos + Z * self.sin, -dY * self.sin + Z * self.cos


@dataclass
class DepthScene:
    """Everything needed to render a depth session (built by :func:`build_scene`).

    Attributes:
      calibration: the session attributes (depth_scale_m, fx, fy, cx, cy,
        camera_pitch_deg, mast_height_m).
      frame_shape: (H, W).
      x_cam_m: (N,) camera position along X per frame.
      plot_index: (N,) int32 plot of each frame (-1 in alleys).
      row_z_m: (N_ROWS,) horizontal distance Z of each row, measured row first.
      plot_x_m: (S, 2) X extent of each plot segment (in travel order).
      segment_mean_m: (N_ROWS, S) genotype mean height per row and segment.
      plants: struct of arrays of every plant (``x`` stalk base X, ``z``,
        ``height``, ``row``, ``plot``, ``apex_x``, ...).
      truth: plant_height_m, plant_plot_index, plant_x_m (apex X) of the
        measured row's plants and camera_x_m (N,) of the frames, all in one X frame.
    """
    calibration: dict[str, float]
    frame_shape: tuple[int, int]
    x_cam_m: np.ndarray
    plot_index: np.ndarray
    timestamp_s: np.ndarray
    row_z_m: np.ndarray
    plot_x_m: np.ndarray
    segment_mean_m: np.ndarray
    plants: dict[str, np.ndarray]
    leaves: dict[str, np.ndarray]
    truth: dict[str, np.ndarray]
    seed: int
    cam: _Camera
    #: (H*W,) canvas pixel each pixel of a rolled camera sees (None: no roll; ``cam`` is
    #: then the camera itself, else the level camera of the wider canvas)
    roll_index: np.ndarray | None = None
    #: the sensor's depth noise standard deviation at 1 m (m; grows with z**2)
    noise_sigma_1m_m: float = NOISE_SIGMA_1M_M
    #: the ground's relief under the rows (None: the plane ``Y = 0`` and its roughness)
    relief: "Relief | None" = None
    #: the stereo matcher's edge fattening (px of the frame; 0: none, :func:`fatten_edges`)
    edge_fattening_px: int = 0
    _tiles: OrderedDict = field(default_factory=OrderedDict, repr=False)
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def n_frames(self) -> int:
        return int(self.x_cam_m.shape[0])


def _check_args(plot_order, plot_height_m, rig, frames_per_plot, alley_frames, frame_shape,
                back_height_m, height_cv, plant_spacing_m):
    order = np.asarray(list(plot_order), dtype=np.int64)
    heights = np.asarray(plot_height_m, dtype=np.float64)
    if order.ndim != 1 or order.size == 0:
        raise ValueError("plot_order must be a non-empty sequence of plot rows")
    if heights.ndim != 1 or order.min() < 0 or order.max() >= heights.size:
        raise ValueError(f"plot_order entries must index plot_height_m (P={heights.size})")
    if not np.all(np.isfinite(heights)) or heights[order].min() <= 0.1:
        raise ValueError("plot heights of the plots in plot_order must be finite and > 0.1 m")
    cv = np.asarray(height_cv, np.float64)
    if cv.shape not in ((), heights.shape) or not np.all(np.isfinite(cv)) or cv.min() < 0 \
            or cv.max() > 0.3:
        raise ValueError(f"height_cv must be a scalar or ({heights.size},) in [0, 0.3], got "
                         f"{np.array2string(cv, precision=3)}")
    cv = np.broadcast_to(cv, heights.shape)
    if not (np.isfinite(plant_spacing_m) and 0.01 <= plant_spacing_m <= 1.0):
        raise ValueError(f"plant_spacing_m must be in [0.01, 1] m, got {plant_spacing_m!r}")
    # the tallest plant (2.5 sd) stays 0.2 m under the camera, 0.1 m in the rows behind
    grow = 1 + 2.5 * float(cv[order].max())
    tops = [(heights[order].max() * grow, 0.2, "measured row")]
    if back_height_m is not None:
        back = np.asarray(back_height_m, np.float64)
        if back.shape != (rig.n_rows - 1, order.size) or not np.all(np.isfinite(back)) \
                or (back.size and back.min() <= 0.1):
            raise ValueError(f"back_height_m must be ({rig.n_rows - 1}, {order.size}) heights "
                             f"> 0.1 m, got shape {back.shape}")
        if back.size:
            tops.append((back.max() * grow, 0.1, "rows behind"))
    for top, margin, where in tops:
        if top > rig.mast_height_m - margin:
            raise ValueError(f"plants up to {top:.2f} m in the {where} would reach the camera "
                             f"(mast {rig.mast_height_m} m)")
    if int(frames_per_plot) < 1 or int(alley_frames) < 0:
        raise ValueError("frames_per_plot must be >= 1 and alley_frames >= 0")
    if len(frame_shape) != 2 or min(frame_shape) < 8:
        raise ValueError(f"frame_shape must be (H, W) with H, W >= 8, got {frame_shape}")
    return order, heights


def build_scene(*, plot_order: Sequence[int], plot_height_m, setup: "str | Rig", seed: int,
                frames_per_plot: int, alley_frames: int = 4,
                frame_shape: Sequence[int] = (480, 640), back_height_m=None,
                gap_m: Sequence[float] | None = None,
                missing_plant_p: float = MISSING_PLANT_P,
                plant_spacing_m: float = PLANT_SPACING_M,
                height_cv: "float | Sequence[float]" = PLANT_HEIGHT_CV,
                noise_sigma_1m_m: float = NOISE_SIGMA_1M_M,
                speed: "PassSpeed | None" = None,
                relief: "Relief | None" = None,
                edge_fattening_px: int = 0) -> DepthScene:
    """Lays out the plots, plants and camera path of a depth session.

    Args:
      plot_order: plot rows (indices into ``plot_height_m``) along the measured
        row, in travel order.
      plot_height_m: (P,) genotype mean height (m) per plot row.
      setup: a key of :data:`SETUPS` or a :class:`Rig`.
      seed: random seed; the scene is a deterministic function of the arguments.
      frames_per_plot: frames whose camera position lies in each plot
        (plot length ~ ``frames_per_plot * TRAVEL_M``).
      alley_frames: frames between consecutive plots (``plot_index`` -1).
      frame_shape: (H, W) of the depth image.
      back_height_m: (n_rows - 1, S) genotype means of the rows behind the measured
        one per plot segment (default: drawn from :data:`BACK_ROW_HEIGHT_M`).
      gap_m: (S,) length of a stretch without plants in each plot of the measured
        row (m, at a random place inside the plot; default none).
      missing_plant_p: probability that a plant is missing.
      plant_spacing_m: nominal distance between plants along a row (m), jittered in
        proportion (:data:`PLANT_JITTER_M` s.d. at :data:`PLANT_SPACING_M`).
      height_cv: relative standard deviation of the plant heights around their plot's
        mean: a scalar or one per plot row (P,), like ``plot_height_m``; a plot's value
        holds for its segment of every row.
      noise_sigma_1m_m: the sensor's depth noise standard deviation at 1 m (m, > 0;
        :data:`NOISE_SIGMA_1M_M`), growing with z**2.
      speed: the pass's speed (:class:`PassSpeed`: nominal travel per frame, a slow swing
        along the pass, a stop); default None: :data:`TRAVEL_M` per frame. The frame
        counts are the caller's (:func:`pass_frames` keeps a plot's length in metres).
      relief: the ground's relief under the rows (:class:`Relief`: the ground and every
        plant's base lifted by it; the plants' heights, the truth, from their base);
        default None: the plane ``Y = 0``.
      edge_fattening_px: how far (px of the frame, an int in [0,
        :data:`~cropheight_jax.config.depth.EDGE_FATTENING_MAX_PX`]) the sensor's stereo
        matcher spreads a nearer surface's depth over a farther one across an edge
        (:func:`fatten_edges`); default 0: none, the sensor model before 2026-12-25.

    Returns:
      A :class:`DepthScene`.
    """
    if not (np.isfinite(noise_sigma_1m_m) and noise_sigma_1m_m > 0):
        raise ValueError(f"noise_sigma_1m_m must be > 0, got {noise_sigma_1m_m!r}")
    if (isinstance(edge_fattening_px, bool) or not isinstance(edge_fattening_px, (int, np.integer))
            or not 0 <= edge_fattening_px <= EDGE_FATTENING_MAX_PX):
        raise ValueError(f"edge_fattening_px must be an int in [0, {EDGE_FATTENING_MAX_PX}], "
                         f"got {edge_fattening_px!r}")
    rig = Rig.from_setup(setup)
    order, heights = _check_args(plot_order, plot_height_m, rig, frames_per_plot,
                                 alley_frames, frame_shape, back_height_m, height_cv,
                                 float(plant_spacing_m))
    seg_cv = np.broadcast_to(np.asarray(height_cv, np.float64), heights.shape)[order]
    spacing = float(plant_spacing_m)
    fpp, alley = int(frames_per_plot), int(alley_frames)
    H, W = int(frame_shape[0]), int(frame_shape[1])
    n_rows = rig.n_rows
    intr = rig.intrinsics((H, W))
    pu, pv, roll_index = _roll_canvas(intr, H, W, float(rig.camera_roll_deg))
    cam = _Camera(h=float(rig.mast_height_m), pitch_rad=math.radians(rig.camera_pitch_deg),
                  H=H + 2 * pv, W=W + 2 * pu, fx=intr["fx"], fy=intr["fy"],
                  cx=intr["cx"] + pu, cy=intr["cy"] + pv)
    calibration = {"depth_scale_m": DEPTH_SCALE_M, **intr,
                   "camera_pitch_deg": float(rig.camera_pitch_deg),
                   "mast_height_m": float(rig.mast_height_m)}
    if rig.camera_roll_deg != 0:
        calibration["camera_roll_deg"] = float(rig.camera_roll_deg)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5D3]))

    # camera path and frame -> plot (a stop adds its frames to its plot)
    S = order.size
    travel = TRAVEL_M if speed is None else float(speed.travel_m)
    counts = np.full(S, fpp)
    if speed is not None and speed.stop_frames > 0:
        counts[int(speed.stop_plot) % S] += int(speed.stop_frames)
    first = np.concatenate([[0], np.cumsum(counts + alley)[:-1]])
    n = int(counts.sum()) + (S - 1) * alley
    steps = travel * np.clip(1 + TRAVEL_JITTER * rng.standard_normal(max(n - 1, 0)), 0.7, 1.3)
    if speed is not None:
        steps = _speed_steps(steps, speed, first, counts, seed)
    x_cam = np.concatenate([[0.0], np.cumsum(steps)])
    plot_index = np.full(n, -1, np.int32)
    plot_x = np.empty((S, 2))
    for k in range(S):
        a, c = int(first[k]), int(counts[k])
        plot_index[a:a + c] = order[k]
        plot_x[k] = x_cam[a] - travel / 2, x_cam[a + c - 1] + travel / 2
    timestamp = np.arange(n) / FRAME_RATE_HZ

    # genotype means per row and segment
    seg_mean = np.empty((n_rows, S))
    seg_mean[0] = heights[order]
    back = rng.uniform(*BACK_ROW_HEIGHT_M, size=(n_rows - 1, S))
    seg_mean[1:] = back if back_height_m is None else np.asarray(back_height_m, np.float64)
    row_z = float(rig.row_distance_m) + rig.row_spacing_m * np.arange(n_rows)
    # the options' own draws come from a stream of their own (default scenes unchanged)
    rng_opt = np.random.default_rng(np.random.SeedSequence([int(seed), 0x0A7]))
    gaps = np.zeros(S) if gap_m is None else np.asarray(gap_m, np.float64).reshape(S)

    # plants
    xs, rows, segs = [], [], []
    for r in range(n_rows):
        for k in range(S):
            lo, hi = plot_x[k]
            m = max(1, int(round((hi - lo) / spacing)))
            x = lo + (np.arange(m) + 0.5) * (hi - lo) / m
            pitch = (hi - lo) / m
            x = x + np.clip(PLANT_JITTER_M * (spacing / PLANT_SPACING_M) * rng.standard_normal(m),
                            -0.4 * pitch, 0.4 * pitch)
            keep = rng.random(m) >= missing_plant_p
            if r == 0 and gaps[k] > 0:
                g0 = rng_opt.uniform(lo, max(hi - gaps[k], lo))
                keep &= ~((x >= g0) & (x < g0 + gaps[k]))
            if not keep.any():
                keep[m // 2] = True
            xs.append(np.clip(x[keep], lo, hi))
            rows.append(np.full(keep.sum(), r))
            segs.append(np.full(keep.sum(), k))
    px = np.concatenate(xs)
    prow = np.concatenate(rows)
    pseg = np.concatenate(segs)
    M = px.size
    noise = np.clip(rng.standard_normal(M), -2.5, 2.5)
    ph = seg_mean[prow, pseg] * (1 + seg_cv[pseg] * noise)
    plants = {
        "x": px, "row": prow, "segment": pseg,
        "plot": np.where(prow == 0, order[pseg], -1),
        "z": row_z[prow] + rng.normal(0, 0.015, M),
        "height": ph,
        "lean_x": rng.normal(0, 0.012, M) * np.minimum(ph, 2.0),
        "lean_z": rng.normal(0, 0.012, M) * np.minimum(ph, 2.0),
        "stalk_r": (0.009 + 0.003 * ph / 2.4) * rng.uniform(0.85, 1.15, M),
        "panicle_len": (0.13 + 0.05 * ph) * rng.uniform(0.85, 1.15, M),
        "panicle_r": (0.028 + 0.01 * ph / 2.4) * rng.uniform(0.85, 1.15, M),
        "phase": rng.uniform(0, 2 * np.pi, (M, 2)),
    }
    # plants stand on the ground's relief (its clods, the roughness, average out under them)
    plants["base_y"] = (np.zeros(M) if relief is None
                        else relief.height(px, plants["z"]))
    plants["stalk_top"] = ph - plants["panicle_len"]
    plants["apex_x"] = px + plants["lean_x"]
    plants["apex_z"] = plants["z"] + plants["lean_z"]
    leaves = _make_leaves(plants, rng)
    # plants sorted by X for tile lookup
    o = np.argsort(px, kind="stable")
    inv = np.empty_like(o)
    inv[o] = np.arange(M)
    plants = {k: v[o] for k, v in plants.items()}
    leaves["plant"] = inv[leaves["plant"]]
    lo_ = np.argsort(leaves["plant"], kind="stable")
    leaves = {k: v[lo_] for k, v in leaves.items()}

    front = plants["row"] == 0
    truth = {
        "plant_height_m": plants["height"][front].astype(np.float32),
        "plant_plot_index": plants["plot"][front].astype(np.int32),
        "plant_x_m": plants["apex_x"][front].astype(np.float32),
        "camera_x_m": x_cam.astype(np.float64),
    }
    return DepthScene(calibration=calibration, frame_shape=(H, W), x_cam_m=x_cam,
                      plot_index=plot_index, timestamp_s=timestamp, row_z_m=row_z,
                      plot_x_m=plot_x, segment_mean_m=seg_mean, plants=plants, leaves=leaves,
                      truth=truth, seed=int(seed), cam=cam, roll_index=roll_index,
                      noise_sigma_1m_m=float(noise_sigma_1m_m), relief=relief,
                      edge_fattening_px=int(edge_fattening_px))


def _make_leaves(plants: Mapping[str, np.ndarray], rng: np.random.Generator) -> dict:
    """Leaf parameters of every plant (struct of arrays, one entry per leaf)."""
    ph, hs = plants["height"], plants["stalk_top"]
    M = ph.size
    nl = np.clip(np.round(5 + 5 * ph / 2.4 + rng.integers(-1, 2, M)), 4, 12).astype(np.int64)
    plant = np.repeat(np.arange(M), nl)
    j = np.arange(plant.size) - np.repeat(np.cumsum(nl) - nl, nl)
    pos = (j + 0.5) / nl[plant]                       # 0 = lowest leaf, 1 = top
    L = plant.size
    frac = np.clip(0.1 + 0.82 * pos + rng.normal(0, 0.025, L), 0.05, 0.95)
    attach = frac * hs[plant]
    az0 = rng.uniform(0, 2 * np.pi, M)[plant]
    az = az0 + np.pi * (j % 2) + rng.normal(0, 0.45, L)
    a0 = np.radians(rng.uniform(35, 60, L) + 15 * pos)          # initial elevation
    kap = rng.uniform(1.5, 2.5, L) * (1.1 - 0.45 * pos)          # total bend (rad)
    size = 0.3 + 0.22 * ph[plant]
    ll = size * (0.65 + 0.45 * np.sin(np.pi * (0.15 + 0.7 * pos))) * rng.uniform(0.85, 1.1, L)
    ll = np.where(pos > 0.85, ll * 0.75, ll)
    wmax = (0.045 + 0.03 * ph[plant] / 2.4) * rng.uniform(0.85, 1.15, L)
    # horizontal reach of the midrib
    reach_turn = a0 - kap <= -np.pi / 2
    rmax = np.where(reach_turn, (np.sin(a0) + 1) / kap, (np.sin(a0) - np.sin(a0 - kap)) / kap) * ll
    ll = ll * np.minimum(1.0, LEAF_REACH_MAX_M / rmax)
    fold = rng.uniform(0.1, 0.35, L)
    roll = rng.normal(0, 0.35, L)
    bend = rng.normal(0, 0.06, L)
    # vertical rise above the attachment, scaled so the leaf stays below the panicle
    peak = np.where(a0 - kap < 0, (1 - np.cos(a0)) / kap, (np.cos(a0 - kap) - np.cos(a0)) / kap) * ll
    lift = (fold + np.abs(np.sin(roll))) * wmax / 2
    ceiling = ph[plant] - 0.4 * plants["panicle_len"][plant] - attach - lift
    yscale = np.clip(ceiling / np.maximum(peak, 1e-6), 0.0, 1.0)
    return {"plant": plant, "attach": attach, "frac": frac, "az": az, "a0": a0, "kap": kap,
            "ll": ll, "wmax": wmax, "fold": fold, "roll": roll, "bend": bend, "yscale": yscale}


def _ragged(na: np.ndarray, nb: np.ndarray):
    """Item id and grid indices (ia, ib) of items with na x nb grids, flattened."""
    n = na * nb
    item = np.repeat(np.arange(n.size), n)
    j = np.arange(item.size) - np.repeat(np.cumsum(n) - n, n)
    nbi = nb[item]
    ia = j // nbi
    return item, ia, j - ia * nbi


def _spacing(cam: _Camera, Y, Z):
    """Surface sample spacing (m) for points at heights Y, distances Z."""
    _, z = cam.yz(np.asarray(Y), np.asarray(Z))
    return SAMPLE_SPACING_PX * np.maximum(z, 0.2) / max(cam.fx, cam.fy)


def _plant_points(scene: DepthScene, sel: np.ndarray):
    """Points (X, Y, Z, label) on the plants ``sel`` (indices into scene.plants)."""
    cam, P = scene.cam, scene.plants
    out = []
    if sel.size == 0:
        return out
    # --- stalks, in segments
    seg = np.repeat(sel, _STALK_SEGMENTS)
    t0 = np.tile(np.arange(_STALK_SEGMENTS) / _STALK_SEGMENTS, sel.size)
    t1 = t0 + 1.0 / _STALK_SEGMENTS
    hs = P["stalk_top"][seg] + 0.02                 # reaches into the panicle
    r = P["stalk_r"][seg]
    sp = _spacing(cam, hs * t1, P["z"][seg] - r)
    na = np.ceil(hs * (t1 - t0) / sp).astype(np.int64) + 1
    nb = np.ceil(1.5 * np.pi * r / sp).astype(np.int64) + 2
    it, ia, ib = _ragged(na, nb)
    p = seg[it]
    t = t0[it] + (t1 - t0)[it] * ia / (na[it] - 1)
    phi = (ib / (nb[it] - 1) - 0.5) * 1.5 * np.pi      # +-135 deg around the -Z direction
    rr = P["stalk_r"][p] * (1 - 0.3 * t)
    out.append((P["x"][p] + t * P["lean_x"][p] + rr * np.sin(phi),
                t * hs[it] + P["base_y"][p],
                P["z"][p] + t * P["lean_z"][p] - rr * np.cos(phi),
                LABEL_PLANT0 + 3 * P["row"][p] + PART_STALK))
    # --- panicles (ellipsoids; apex = plant height)
    lp, rp = P["panicle_len"][sel], P["panicle_r"][sel]
    sp = _spacing(cam, P["height"][sel], P["z"][sel] - rp)
    na = np.ceil(1.6 * (lp / 2 + rp) / sp).astype(np.int64) + 2
    nb = np.ceil(2 * np.pi * rp / sp).astype(np.int64) + 1
    it, ia, ib = _ragged(na, nb)
    p = sel[it]
    th = np.pi * ia / (na[it] - 1)
    phi = 2 * np.pi * ib / nb[it]
    ph = P["phase"][p]
    rad = P["panicle_r"][p] * np.sin(th) * (1 + 0.12 * np.sin(5 * phi + ph[:, 0])
                                             * np.sin(7 * th + ph[:, 1]))
    half = P["panicle_len"][p] / 2
    out.append((P["apex_x"][p] + rad * np.cos(phi),
                P["height"][p] - half + half * np.cos(th) + P["base_y"][p],
                P["apex_z"][p] + rad * np.sin(phi),
                LABEL_PLANT0 + 3 * P["row"][p] + PART_PANICLE))
    # --- leaves
    Lv = scene.leaves
    lo = np.searchsorted(Lv["plant"], sel, side="left")
    hi = np.searchsorted(Lv["plant"], sel, side="right")
    cnt = hi - lo
    li = np.repeat(lo, cnt) + np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    if li.size:
        lp_ = Lv["plant"][li]
        a0, kap, ll = Lv["a0"][li], Lv["kap"][li], Lv["ll"][li]
        ys = Lv["yscale"][li]
        base_y = Lv["attach"][li]
        ca, sa = np.cos(Lv["az"][li]), np.sin(Lv["az"][li])
        # nearest part of the leaf to the camera: check base, middle and tip
        zmin = None
        for s_ in (0.0, 0.5, 1.0):
            rr = ll * (np.sin(a0) - np.sin(a0 - kap * s_)) / kap
            yy = ll * (np.cos(a0 - kap * s_) - np.cos(a0)) / kap * ys
            _, zz = cam.yz(base_y + yy, P["z"][lp_] + rr * sa)
            zmin = zz if zmin is None else np.minimum(zmin, zz)
        sp = SAMPLE_SPACING_PX * np.maximum(zmin - 0.05, 0.2) / max(cam.fx, cam.fy)
        wmax = Lv["wmax"][li]
        na = np.ceil(ll / sp).astype(np.int64) + 2
        nb = np.ceil(wmax / sp).astype(np.int64) + 2
        it, ia, ib = _ragged(na, nb)
        s = ia / (na[it] - 1)
        w = 2 * ib / (nb[it] - 1) - 1
        hw = 0.5 * wmax[it] * np.sin(np.pi * (0.15 + 0.85 * s)) ** 0.8
        keep = np.abs(w) * 0.5 * wmax[it] <= hw + 0.5 * sp[it]
        it, s, w, hw = it[keep], s[keep], w[keep], hw[keep]
        q = li[it]
        p = Lv["plant"][q]
        a0, kap, ll = a0[it], kap[it], ll[it]
        ang = a0 - kap * s
        rr = ll * (np.sin(a0) - np.sin(ang)) / kap
        yy = ll * (np.cos(ang) - np.cos(a0)) / kap * ys[it]
        frac = Lv["frac"][q]
        bx = P["x"][p] + frac * P["lean_x"][p]
        bz = P["z"][p] + frac * P["lean_z"][p]
        ca, sa = ca[it], sa[it]
        off = w * np.clip(hw, 0, None)
        roll = Lv["roll"][q] * s
        lat = Lv["bend"][q] * s * s * ll + off * np.cos(roll)
        Y = base_y[it] + yy + off * np.sin(roll) + Lv["fold"][q] * np.abs(off)
        X = bx + rr * ca - lat * sa
        Z = bz + rr * sa + lat * ca
        out.append((X, np.clip(Y, 0.02, None) + P["base_y"][p], Z,
                    LABEL_PLANT0 + 3 * P["row"][p] + PART_LEAF))
    return out


@dataclass
class _Tile:
    x0: float            # X origin of the tile (a is relative to it)
    xmin: float          # extent of the points in X
    xmax: float
    a: np.ndarray        # (n,) float32 fx (X - x0) / z + cx + 0.5 + _U_OFFSET
    k: np.ndarray        # (n,) float32 fx / z
    kq: np.ndarray       # (n,) uint16 quantised k, ascending
    vw: np.ndarray       # (n,) int32 v * W
    key: np.ndarray      # (n,) uint32 (depth mm << 8) | label


def _build_tile(scene: DepthScene, t: int) -> _Tile:
    cam = scene.cam
    x0 = t * _TILE_M
    px = scene.plants["x"]
    a, b = np.searchsorted(px, [x0, x0 + _TILE_M], side="left")
    parts = _plant_points(scene, np.arange(a, b))
    if parts:
        X = np.concatenate([q[0] for q in parts])
        Y = np.concatenate([q[1] for q in parts])
        Z = np.concatenate([q[2] for q in parts])
        lab = np.concatenate([np.broadcast_to(q[3], q[0].shape) for q in parts])
    else:
        X = Y = Z = np.zeros(0)
        lab = np.zeros(0, np.int64)
    y, z = cam.yz(Y, Z)
    zs = np.maximum(z, 1e-3)
    v = np.floor(cam.cy - cam.fy * y / zs + 0.5)
    zmm = np.round(z / DEPTH_SCALE_M)
    ok = (z > 0.1) & (v >= 0) & (v < cam.H) & (zmm < 65535)
    X, z, v, zmm, lab = X[ok], z[ok], v[ok], zmm[ok], lab[ok]
    k = cam.fx / z
    kq = np.minimum(np.floor(k * _KQ_SCALE), 65535).astype(np.uint16)
    o = np.argsort(kq, kind="stable")
    key = (zmm.astype(np.uint32) << np.uint32(8)) | lab.astype(np.uint32)
    return _Tile(x0=x0, xmin=float(X.min()) if X.size else x0, xmax=float(X.max()) if X.size else x0,
                 a=(k[o] * (X[o] - x0) + (cam.cx + 0.5 + _U_OFFSET)).astype(np.float32),
                 k=k[o].astype(np.float32), kq=kq[o],
                 vw=(v[o].astype(np.int32) * np.int32(cam.W)), key=key[o])


def _tiles_for(scene: DepthScene, xc: float) -> list[_Tile]:
    """Tiles whose points can be in view of a camera at X = xc (built lazily, LRU cached)."""
    cam = scene.cam
    zfar = cam.h * cam.sin + (scene.row_z_m[-1] + _TILE_MARGIN_M) * cam.cos + 0.5
    span = max(cam.cx + 0.5, cam.W - 0.5 - cam.cx) / cam.fx * zfar + _TILE_MARGIN_M
    t_lo = int(math.floor((xc - span) / _TILE_M))
    t_hi = int(math.floor((xc + span) / _TILE_M))
    px = scene.plants["x"]
    need = []
    for t in range(t_lo, t_hi + 1):
        a, b = np.searchsorted(px, [t * _TILE_M, (t + 1) * _TILE_M])
        if b > a:
            need.append(t)
    out = []
    for t in need:
        tile = scene._tiles.get(t)
        if tile is None:
            tile = _build_tile(scene, t)
            scene._tiles[t] = tile
        scene._tiles.move_to_end(t)
        out.append(tile)
    while len(scene._tiles) > len(need) + 6:
        scene._tiles.popitem(last=False)
    return out


def _roughness_map(seed: int) -> np.ndarray:
    """(GROUND_MAP_N, GROUND_MAP_N) float32 the ground's roughness (m; rows along Z, columns
    along X, :data:`GROUND_CELL_M` cells, periodic), a deterministic function of ``seed``:
    clods, the components of wavelengths under :data:`ROUGHNESS_MAX_WAVELENGTH_M` of a field
    of RMS :data:`GROUND_RMS_M` (the ground's shape over longer stretches is its relief,
    :class:`Relief`, which the plants stand on)."""
    n = GROUND_MAP_N
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x6E0]))
    fx_ = np.fft.fftfreq(n, GROUND_CELL_M)[:, None]
    fz_ = np.fft.rfftfreq(n, GROUND_CELL_M)[None, :]
    f = np.hypot(fx_, fz_)
    amp = np.where(f > 0, (np.maximum(f, 1.0)) ** -1.5, 0.0)   # flat below 1 cycle/m
    spec = amp * (rng.standard_normal(f.shape) + 1j * rng.standard_normal(f.shape))
    scale = GROUND_RMS_M / np.fft.irfft2(spec, s=(n, n)).std()
    spec = np.where(f >= 1.0 / ROUGHNESS_MAX_WAVELENGTH_M, spec, 0.0)
    hmap = scale * np.fft.irfft2(spec, s=(n, n))
    return np.clip(hmap, -3 * GROUND_RMS_M, 3 * GROUND_RMS_M).astype(np.float32)


def _ground_model(scene: DepthScene) -> dict:
    """Per-scene ground tables: ray distance to Y = 0 per image row, heightmap."""
    g = scene._cache.get("ground")
    if g is not None:
        return g
    cam = scene.cam
    H, W = cam.H, cam.W
    yd = -(np.arange(H) - cam.cy) / cam.fy
    den = cam.sin - yd * cam.cos
    hit = den > 1e-6
    t0 = np.where(hit, cam.h / np.where(hit, den, 1.0), 0.0)        # camera z at Y = 0
    hit &= t0 < 65.0
    t0 = np.where(hit, t0, 0.0)
    Zg = t0 * (yd * cam.sin + cam.cos)
    n = GROUND_MAP_N
    hmap = _roughness_map(scene.seed)
    xd = ((np.arange(W) - cam.cx) / cam.fx).astype(np.float32)
    g = {"hit": hit[:, None], "t0": t0.astype(np.float32)[:, None], "xd": xd[None, :],
         "iz": ((np.floor(Zg / GROUND_CELL_M).astype(np.int64) % n) * n).astype(np.int32)[:, None],
         "hmap": hmap.ravel(), "Zg": Zg.astype(np.float32)[:, None]}
    scene._cache["ground"] = g
    return g


def _ground_keys(scene: DepthScene, xc: float) -> np.ndarray:
    """(H*W + 1,) uint32 z-buffer keys of the ground seen from X = xc (last = scratch)."""
    G = _ground_model(scene)
    cam = scene.cam
    n = GROUND_MAP_N
    X = G["t0"] * G["xd"]
    X += np.float32(xc)
    ix = np.floor(X * np.float32(1 / GROUND_CELL_M)).astype(np.int32)
    ix &= n - 1
    ix += G["iz"]
    g = G["hmap"][ix]
    if scene.relief is not None:
        g = g + scene.relief.height(X, G["Zg"]).astype(np.float32)
    # plane at height g: z = (h - g) / den = t0 (1 - g / h)
    z = G["t0"] * (1 - g * np.float32(1 / cam.h))
    zmm = np.round(z * np.float32(1 / DEPTH_SCALE_M)).astype(np.uint32)
    key = (zmm << np.uint32(8)) | np.uint32(LABEL_GROUND)
    key = np.where(G["hit"], key, _NO_HIT)
    out = np.empty(cam.H * cam.W + 1, np.uint32)
    out[:-1] = key.ravel()
    out[-1] = _NO_HIT
    return out


def _kq_threshold(k: float) -> np.uint16:
    return np.uint16(min(math.floor(k * _KQ_SCALE), 65535))


def _zbuffer(scene: DepthScene, i: int) -> np.ndarray:
    """(H, W) uint32 z-buffer keys of frame i (noise-free)."""
    cam = scene.cam
    H, W = cam.H, cam.W
    xc = float(scene.x_cam_m[i])
    buf = _ground_keys(scene, xc)
    scratch = np.int32(H * W)
    for tile in _tiles_for(scene, xc):
        n = tile.k.size
        if n == 0:
            continue
        # k-cut: points with large fx/z (near) are out of view for tiles far from xc
        if tile.xmin > xc:
            thr = (W - 0.5 - cam.cx) / (tile.xmin - xc)
            n = int(np.searchsorted(tile.kq, _kq_threshold(thr), side="right"))
        elif tile.xmax < xc:
            thr = (cam.cx + 0.5) / (xc - tile.xmax)
            n = int(np.searchsorted(tile.kq, _kq_threshold(thr), side="right"))
        if n == 0:
            continue
        # u + _U_OFFSET = a + k (x0 - xc), a = k xr + cx + 0.5 + _U_OFFSET
        t = tile.k[:n] * np.float32(tile.x0 - xc)
        t += tile.a[:n]
        ui = t.astype(np.int32)
        ui -= np.int32(_U_OFFSET)
        inside = ui.view(np.uint32) < np.uint32(W)
        ui += tile.vw[:n]
        pix = np.where(inside, ui, scratch)
        np.minimum.at(buf, pix, tile.key[:n])
    return buf[:-1].reshape(H, W)


def fatten_edges(keys: np.ndarray, k: int) -> np.ndarray:
    """A stereo matcher's edge fattening of a z-buffer: a pixel within ``k`` px (a square
    window) of a surface nearer than its own by more than a discontinuity
    (``EDGE_JUMP_ABS_M + EDGE_JUMP_REL * z``, ``z`` the nearer depth) takes that nearer
    surface, its depth and its label (its window matched the nearer, textured surface), so
    a foreground object grows by ``k`` px on every side (a known artefact of window-based
    stereo matching: Scharstein & Szeliski 2002, "foreground fattening"; what the sensor in
    the field does is not measured here).

    Args:
      keys: (H, W) uint32 z-buffer keys (depth in mm << 8 | label; :data:`_NO_HIT` for
        no surface within range, left as it is).
      k: the window's half-width (px of the frame, >= 0).

    Returns:
      (H, W) uint32 keys.
    """
    if k <= 0:
        return keys
    m = keys.copy()                         # the nearest key: _NO_HIT is the largest
    for ax in (0, 1):                       # a square window's minimum is separable
        src = m.copy()
        n = src.shape[ax]
        for d in range(1, min(k, n - 1) + 1):
            lo = [slice(None)] * 2
            hi = [slice(None)] * 2
            lo[ax], hi[ax] = slice(0, n - d), slice(d, n)
            np.minimum(m[tuple(lo)], src[tuple(hi)], out=m[tuple(lo)])
            np.minimum(m[tuple(hi)], src[tuple(lo)], out=m[tuple(hi)])
    z = (keys >> np.uint32(8)).astype(np.float64) * DEPTH_SCALE_M
    zn = (m >> np.uint32(8)).astype(np.float64) * DEPTH_SCALE_M
    jump = (keys != _NO_HIT) & (z - zn > EDGE_JUMP_ABS_M + EDGE_JUMP_REL * zn)
    return np.where(jump, m, keys).astype(keys.dtype)


def _sensor(scene: DepthScene, keys: np.ndarray, i: int) -> np.ndarray:
    """Noisy, dropout-ridden uint16 depth of frame i from its z-buffer keys."""
    cam = scene.cam
    H, W = keys.shape
    rng = np.random.default_rng(np.random.SeedSequence([scene.seed, 0xF7A, int(i)]))
    if scene.edge_fattening_px:
        keys = fatten_edges(keys, scene.edge_fattening_px)
    valid = keys != _NO_HIT
    z = np.where(valid, (keys >> np.uint32(8)).astype(np.float32) * np.float32(DEPTH_SCALE_M),
                 np.float32(1e3))
    label = (keys & np.uint32(0xFF)).astype(np.uint8)
    drop = ~valid
    # stereo occlusion band: pixel u is hidden from the second imager by a nearer pixel to its right
    # (d[u'] - d[u] >= u' - u for some u' > u  <=>  max_{u' > u} (d - u)[u'] >= (d - u)[u])
    f = np.float32(STEREO_BASELINE_M * cam.fx) / z - np.arange(W, dtype=np.float32)
    sufmax = np.maximum.accumulate(f[:, ::-1], axis=1)[:, ::-1]
    occl = np.zeros((H, W), bool)
    occl[:, :-1] = sufmax[:, 1:] >= f[:, :-1]
    drop |= occl
    # depth discontinuities
    far = np.zeros((H, W), bool)
    near = np.zeros((H, W), bool)
    for ax in (0, 1):
        a = z[:-1, :] if ax == 0 else z[:, :-1]
        b = z[1:, :] if ax == 0 else z[:, 1:]
        dz = b - a
        jump = np.abs(dz) > EDGE_JUMP_ABS_M + EDGE_JUMP_REL * np.minimum(a, b)
        bf, af = jump & (dz > 0), jump & (dz < 0)   # b farther / a farther
        sl_a = (slice(0, -1), slice(None)) if ax == 0 else (slice(None), slice(0, -1))
        sl_b = (slice(1, None), slice(None)) if ax == 0 else (slice(None), slice(1, None))
        far[sl_b] |= bf
        near[sl_a] |= bf
        far[sl_a] |= af
        near[sl_b] |= af
    r = rng.random((H, W), dtype=np.float32)
    drop |= far & (r < EDGE_FAR_DROP_P)
    drop |= near & (r < EDGE_NEAR_DROP_P)
    stalk = (label >= LABEL_PLANT0) & ((label - LABEL_PLANT0) % 3 == PART_STALK)
    drop |= stalk & (r < STALK_DROP_P)
    drop |= r > 1 - SALT_DROP_P
    # random holes (ellipses)
    nh = rng.poisson(HOLES_PER_FRAME)
    scale = W / 640.0
    for _ in range(nh):
        cu, cv = rng.uniform(0, W), rng.uniform(0, H)
        ru, rv = rng.uniform(*HOLE_RADIUS_PX, size=2) * scale
        u0, u1 = max(int(cu - ru), 0), min(int(cu + ru) + 1, W)
        v0, v1 = max(int(cv - rv), 0), min(int(cv + rv) + 1, H)
        if u1 <= u0 or v1 <= v0:
            continue
        uu = (np.arange(u0, u1) - cu) / ru
        vv = (np.arange(v0, v1) - cv) / rv
        drop[v0:v1, u0:u1] |= (uu[None, :] ** 2 + vv[:, None] ** 2) <= 1
    zn = z + np.float32(scene.noise_sigma_1m_m) * z * z * rng.standard_normal((H, W),
                                                                             dtype=np.float32)
    drop |= (zn > MAX_RANGE_M) | (zn <= 0.1)
    q = np.round(zn / np.float32(DEPTH_SCALE_M))
    return np.where(drop, 0, np.clip(q, 1, 65535)).astype(np.uint16)


def render_depth_frames(scene: DepthScene, frames: Sequence[int] | slice | None = None, *,
                        noise: bool = True, return_labels: bool = False):
    """Renders frames of a scene.

    Args:
      scene: from :func:`build_scene`.
      frames: frame indices (default: all; keep batches small, ~0.6 MB a frame).
      noise: apply the sensor model (noise, dropouts); False gives the exact
        z-buffer depth (1 mm quantised) with 0 only where nothing is hit or
        beyond ``MAX_RANGE_M``.
      return_labels: also return what each pixel sees (LABEL_* codes, from the
        noise-free z-buffer).

    Returns:
      depth (B, H, W) uint16 (and labels (B, H, W) uint8).
    """
    if frames is None:
        idx = np.arange(scene.n_frames)
    elif isinstance(frames, slice):
        idx = np.arange(scene.n_frames)[frames]
    else:
        idx = np.asarray(frames, dtype=np.int64).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= scene.n_frames):
        raise IndexError(f"frame indices must lie in [0, {scene.n_frames})")
    H, W = scene.frame_shape
    depth = np.zeros((idx.size, H, W), np.uint16)
    labels = np.zeros((idx.size, H, W), np.uint8) if return_labels else None
    for j, i in enumerate(idx):
        keys = _zbuffer(scene, int(i))
        if scene.roll_index is not None:
            keys = keys.reshape(-1)[scene.roll_index].reshape(H, W)
        if noise:
            depth[j] = _sensor(scene, keys, int(i))
        else:
            valid = keys != _NO_HIT
            zmm = keys >> np.uint32(8)
            depth[j] = np.where(valid & (zmm <= MAX_RANGE_M / DEPTH_SCALE_M), zmm, 0)
        if return_labels:
            lab = (keys & np.uint32(0xFF)).astype(np.uint8)
            labels[j] = np.where(keys == _NO_HIT, LABEL_NONE, lab)
    return (depth, labels) if return_labels else depth


def write_depth_session(f: h5py.File, name: str, *, plot_order: Sequence[int], plot_height_m,
                        setup: "str | Rig", seed: int, date: str, frames_per_plot: int,
                        alley_frames: int = 4, frame_shape: Sequence[int] = (480, 640),
                        compression: str | None = "lzf", back_height_m=None,
                        gap_m: Sequence[float] | None = None,
                        missing_plant_p: float = MISSING_PLANT_P,
                        plant_spacing_m: float = PLANT_SPACING_M,
                        height_cv: "float | Sequence[float]" = PLANT_HEIGHT_CV,
                        write_row_distance: bool = False,
                        write_plant_spacing: bool = False,
                        write_edge_fattening: bool = False,
                        noise_sigma_1m_m: float = NOISE_SIGMA_1M_M,
                        speed: "PassSpeed | None" = None,
                        relief: "Relief | None" = None,
                        edge_fattening_px: int = 0) -> None:
    """Renders and writes ``/sessions/<name>`` (modality ``depth``) with truth.

    Frames are rendered and written in chunks (memory does not grow with the
    session). Writes depth, the intrinsics / pitch / mast attributes,
    ``plot_index`` (alley frames -1), ``timestamp_s`` and
    ``truth/plant_height_m``, ``truth/plant_plot_index``, ``truth/plant_x_m``
    (apex X of every plant of the measured row) and ``truth/camera_x_m`` (N,)
    (camera X per frame, same origin; frame-to-frame shifts are its differences).

    Args: see :func:`build_scene`; ``f`` an h5py file with ``/sessions``
      (see :func:`cropheight_jax.io.season_writer.write_root`), ``date``
      ISO 8601, ``compression`` a filter name of ``season_writer``;
      ``write_row_distance`` also writes the rig's nominal ``row_distance_m``
      attribute (the optional prior of SEASON_FORMAT.md), ``write_plant_spacing`` the
      trial's ``plant_spacing_m`` (the nominal seeding distance along the row),
      ``write_edge_fattening`` the sensor's ``edge_fattening_px`` (the engine then drops the
      fattened rims).
    """
    scene = build_scene(plot_order=plot_order, plot_height_m=plot_height_m, setup=setup,
                        seed=seed, frames_per_plot=frames_per_plot, alley_frames=alley_frames,
                        frame_shape=frame_shape, back_height_m=back_height_m, gap_m=gap_m,
                        missing_plant_p=missing_plant_p, plant_spacing_m=plant_spacing_m,
                        height_cv=height_cv, noise_sigma_1m_m=noise_sigma_1m_m, speed=speed,
                        relief=relief, edge_fattening_px=edge_fattening_px)
    ds = create_session(f, name, modality="depth", date=date, n_frames=scene.n_frames,
                        frame_shape=scene.frame_shape, plot_index=scene.plot_index,
                        calibration=scene.calibration, timestamp_s=scene.timestamp_s,
                        compression=compression)
    for a in range(0, scene.n_frames, _CHUNK_FRAMES):
        b = min(a + _CHUNK_FRAMES, scene.n_frames)
        ds[a:b] = render_depth_frames(scene, np.arange(a, b))
    if write_row_distance:
        f["sessions"][name].attrs["row_distance_m"] = float(scene.row_z_m[0])
    if write_plant_spacing:
        f["sessions"][name].attrs["plant_spacing_m"] = float(plant_spacing_m)
    if write_edge_fattening:
        f["sessions"][name].attrs["edge_fattening_px"] = np.int64(edge_fattening_px)
    write_truth(f, name, scene.truth)


# ----------------------------------------------------------------------------- random rigs
#: Ranges the random rigs are drawn from (uniform), wider than the rigs met in the field.
RIG_RANGES: dict[str, tuple[float, float]] = {
    "mast_height_m": (1.8, 3.8), "camera_pitch_deg": (28.0, 72.0), "hfov_deg": (55.0, 92.0),
    "row_distance_m": (0.45, 1.7), "row_spacing_m": (0.55, 0.95),
    "principal_offset": (-0.04, 0.04)}
#: Genotype means (m) by season stage of the plots that are not drawn short or tall.
STAGE_HEIGHT_M = {"early": (0.3, 1.0), "late": (0.9, 2.6)}
#: A short measured plot (m) and how much taller the rows behind it are (factor).
SHORT_PLOT_M = (0.3, 0.6)
SHORT_BEHIND_FACTOR = (2.0, 5.0)
#: Chance of a stretch without plants in a plot and its length (m); missing-plant rate.
GAP_P = 0.35
GAP_M = (0.15, 0.5)
MISSING_P_RANGE = (0.02, 0.12)
#: A session's plant spacing along the row (m; sorghum is sown 4-12 cm apart) and a
#: plot's plant-height CV (genotypes and stands differ), both uniform.
PLANT_SPACING_RANGE_M = (0.04, 0.14)
PLANT_HEIGHT_CV_RANGE = (0.03, 0.12)
#: The probe's ranges (``random_session(ranges="wide")``), wider than the generator's in
#: every rig dimension and in the planting: rigs and stands nothing here was chosen on
#: (docs/measurements.md, fifteenth round).
WIDE_RIG_RANGES: dict[str, tuple[float, float]] = {
    "mast_height_m": (1.5, 4.5), "camera_pitch_deg": (20.0, 80.0), "hfov_deg": (45.0, 100.0),
    "row_distance_m": (0.35, 2.2), "row_spacing_m": (0.45, 1.1),
    "principal_offset": (-0.06, 0.06)}
WIDE_PLANT_SPACING_RANGE_M = (0.03, 0.18)
WIDE_PLANT_HEIGHT_CV_RANGE = (0.02, 0.16)
#: Which ranges a random session is drawn from: "generator" (:data:`RIG_RANGES`,
#: :data:`PLANT_SPACING_RANGE_M`, :data:`PLANT_HEIGHT_CV_RANGE`) or "wide" (the ``WIDE_``
#: ones).
RANGES = ("generator", "wide")


def _ranges(ranges: str):
    """(rig ranges, plant spacing range, plant-height CV range) of ``ranges``."""
    if ranges == "wide":
        return WIDE_RIG_RANGES, WIDE_PLANT_SPACING_RANGE_M, WIDE_PLANT_HEIGHT_CV_RANGE
    if ranges == "generator":
        return RIG_RANGES, PLANT_SPACING_RANGE_M, PLANT_HEIGHT_CV_RANGE
    raise ValueError(f"ranges must be one of {RANGES}, got {ranges!r}")


#: A random rig's calibration error when one is asked for (:func:`calibration_error`): the
#: file's mast height minus the rig's (m) and its pitch minus the rig's (degrees), each
#: uniform in +- these (a mast measured to a few cm, a pitch read off an inclinometer).
CALIBRATION_ERROR_MAST_M = 0.06
CALIBRATION_ERROR_PITCH_DEG = 1.5
#: A random rig's sensor noise: :data:`NOISE_SIGMA_1M_M` times a factor log-uniform in this
#: range (a RealSense D435 at 640 px and 87 deg is ~1.7 times it; sunlight, a wide lens or a
#: low resolution raise the disparity noise, a narrow lens or a better matcher lower it).
NOISE_FACTOR_RANGE = (0.5, 4.0)
#: Depth frame sizes (H, W) a random rig's sensor streams, one drawn per rig (uniformly):
#: RealSense D4xx modes (424x240, 640x360, 640x480, 848x480, 1280x720), an OAK-D's 640x400,
#: an Azure Kinect's narrow (640x576) and binned wide (512x512) modes. Pixel footprints
#: at the row differ 3-fold between modes (1.5 times larger to 2 times smaller than at
#: 640x480: fx grows with the width) and aspect ratios from 16:9 to 1:1 (the vertical
#: view the rig fits).
FRAME_SHAPES: tuple[tuple[int, int], ...] = (
    (240, 424), (360, 640), (400, 640), (480, 640), (480, 848), (576, 640), (512, 512),
    (720, 1280))
#: A random rig's camera roll about its optical axis (degrees), uniform in +- this: a mast
#: on a tractor or a gantry on uneven ground leans sideways by a degree or two.
RIG_ROLL_DEG = 4.0


def rig_roll(seed: int) -> float:
    """The camera roll (degrees, :data:`RIG_ROLL_DEG`) of random rig ``seed``, from a stream
    of its own (the rig's other draws and its planting do not depend on it)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x416, 3]))
    return round(float(rng.uniform(-RIG_ROLL_DEG, RIG_ROLL_DEG)), 2)


#: A random rig's stereo edge fattening, when drawn (:func:`rig_edge_fattening`): 0 to this
#: many px of its frame, uniform (half a matching window of up to 7x7 px).
EDGE_FATTENING_RANGE_PX = 3


def rig_edge_fattening(seed: int) -> int:
    """The stereo edge fattening (px, 0..:data:`EDGE_FATTENING_RANGE_PX`; :func:`fatten_edges`)
    of random rig ``seed``, from a stream of its own (the rig's other draws and its
    planting do not depend on it)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x416, 8]))
    return int(rng.integers(0, EDGE_FATTENING_RANGE_PX + 1))


def rig_noise(seed: int) -> float:
    """The sensor noise at 1 m (m, :data:`NOISE_FACTOR_RANGE`) of random rig ``seed``, from a
    stream of its own (the rig's other draws and its planting do not depend on it)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x416, 4]))
    lo, hi = NOISE_FACTOR_RANGE
    return round(NOISE_SIGMA_1M_M * float(np.exp(rng.uniform(math.log(lo), math.log(hi)))), 6)


#: Nominal travel between frames (m) of a random rig's pass, drawn log-uniformly: 6 cm/s to
#: 0.9 m/s at 6 Hz, 0.3 to 4.5 m/s at 30 Hz (a pushed cart to a tractor).
TRAVEL_RANGE_M = (0.01, 0.15)
#: Largest relative swing of a pass's speed (a slow sinusoid along the pass, its period
#: drawn in metres of travel: the driver's speed drifts).
SPEED_SWING_MAX = 0.35
SPEED_PERIOD_M = (2.0, 8.0)
#: Probability that a pass stops once inside a plot, the stop's length (frames) and the
#: camera's vibration meanwhile (m per frame, s.d.; either way along the row).
STOP_P = 0.3
STOP_FRAMES = (4, 16)
STOP_JITTER_M = 0.001


@dataclass(frozen=True)
class PassSpeed:
    """How a pass moves (:func:`rig_speed`): the travel per frame and how it varies."""
    travel_m: float = TRAVEL_M     # nominal travel between frames (m)
    swing: float = 0.0             # relative amplitude of the slow speed change
    period_m: float = 4.0          # its period (m of travel)
    phase: float = 0.0             # its phase (rad)
    stop_plot: int = 0             # the plot (in travel order) the pass stops in
    stop_at: float = 0.5           # where in that plot's frames the stop starts (0..1)
    stop_frames: int = 0           # frames standing still (0: no stop)

    def __post_init__(self):
        ok = (math.isfinite(self.travel_m) and 0 < self.travel_m <= 1
              and math.isfinite(self.swing) and 0 <= self.swing < 1
              and math.isfinite(self.period_m) and self.period_m > 0
              and math.isfinite(self.phase) and 0 <= self.stop_at <= 1
              and int(self.stop_frames) >= 0 and int(self.stop_plot) >= 0)
        if not ok:
            raise ValueError(f"PassSpeed needs 0 < travel_m <= 1 m, 0 <= swing < 1, "
                             f"period_m > 0, 0 <= stop_at <= 1, stop_frames and stop_plot "
                             f">= 0; got {self}")

    def describe(self) -> dict:
        return {"travel_m": self.travel_m, "speed_swing": self.swing,
                "speed_period_m": self.period_m, "stop_frames": self.stop_frames,
                "stop_plot": self.stop_plot if self.stop_frames else None}


def rig_speed(seed: int) -> PassSpeed:
    """The pass's speed of random rig ``seed`` (:data:`TRAVEL_RANGE_M`, :data:`SPEED_SWING_MAX`,
    :data:`STOP_P`), from a stream of its own (the rig, its planting, roll, noise and frame
    size do not depend on it)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x416, 6]))
    lo, hi = TRAVEL_RANGE_M
    travel = round(float(np.exp(rng.uniform(math.log(lo), math.log(hi)))), 4)
    swing = round(float(rng.uniform(0.0, SPEED_SWING_MAX)), 3)
    period = round(float(rng.uniform(*SPEED_PERIOD_M)), 3)
    phase = float(rng.uniform(0.0, 2 * math.pi))
    stop = bool(rng.random() < STOP_P)
    stop_plot = int(rng.integers(0, 64))
    stop_at = float(rng.uniform(0.1, 0.8))
    frames = int(rng.integers(STOP_FRAMES[0], STOP_FRAMES[1] + 1))
    return PassSpeed(travel_m=travel, swing=swing, period_m=period, phase=phase,
                     stop_plot=stop_plot, stop_at=stop_at, stop_frames=frames if stop else 0)


def pass_frames(speed: "PassSpeed | None", frames_per_plot: int,
                alley_frames: int) -> tuple[int, int]:
    """Frames per plot and per alley at ``speed``'s travel for plots and alleys as long (m)
    as ``frames_per_plot`` and ``alley_frames`` frames at :data:`TRAVEL_M` (at least 1
    each; an alley of 0 frames stays 0)."""
    if speed is None:
        return int(frames_per_plot), int(alley_frames)
    r = TRAVEL_M / float(speed.travel_m)
    return (max(1, int(round(frames_per_plot * r))),
            max(1, int(round(alley_frames * r))) if alley_frames > 0 else 0)


def _speed_steps(steps: np.ndarray, speed: PassSpeed, first: np.ndarray, counts: np.ndarray,
                 seed: int) -> np.ndarray:
    """``steps`` (n - 1,) with ``speed``'s swing along the pass and its stop."""
    out = steps.copy()
    if speed.swing > 0 and out.size:
        x = speed.travel_m * np.arange(out.size)
        out *= 1 + speed.swing * np.sin(2 * math.pi * x / speed.period_m + speed.phase)
    if speed.stop_frames > 0:
        k = int(speed.stop_plot) % counts.size
        room = int(counts[k]) - int(speed.stop_frames)
        a = int(first[k]) + int(round(speed.stop_at * max(room - 1, 0)))
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5D3, 2]))
        out[a:a + int(speed.stop_frames)] = STOP_JITTER_M * rng.standard_normal(
            out[a:a + int(speed.stop_frames)].size)
    return out


def rig_frame_shape(seed: int) -> tuple[int, int]:
    """The depth frame size ``(H, W)`` of random rig ``seed`` (one of :data:`FRAME_SHAPES`),
    from a stream of its own (the planting, roll and noise do not depend on it; the rig's
    draws are repeated until it sees its row in a frame of this shape)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x416, 5]))
    return FRAME_SHAPES[int(rng.integers(len(FRAME_SHAPES)))]


#: A random rig's ground relief (:func:`rig_relief`, drawn unless asked not to): the field's RMS
#: height (m, uniform), its components' wavelengths (m, log-uniform) and their number.
#: Beds, furrows, wheel ruts and a field's slow undulation lift the ground under a row
#: a few centimetres off the ground the vehicle stands on, changing over metres.
RELIEF_RMS_RANGE_M = (0.005, 0.04)
RELIEF_WAVELENGTH_RANGE_M = (1.5, 15.0)
RELIEF_COMPONENTS = 6


def rig_relief(seed: int) -> Relief:
    """The ground relief (:class:`Relief`) of random rig ``seed``, from a stream of its own
    (the rig and its planting do not depend on it)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x416, 5]))
    rms = float(rng.uniform(*RELIEF_RMS_RANGE_M))
    lo, hi = RELIEF_WAVELENGTH_RANGE_M
    lam = np.exp(rng.uniform(math.log(lo), math.log(hi), RELIEF_COMPONENTS))
    return Relief(rms_m=round(rms, 4), wavelength_m=tuple(float(v) for v in lam),
                  direction_rad=tuple(float(v) for v in rng.uniform(0, np.pi,
                                                                    RELIEF_COMPONENTS)),
                  phase=tuple(float(v) for v in rng.uniform(0, 2 * np.pi,
                                                            RELIEF_COMPONENTS)))


def calibration_error(seed: int) -> tuple[float, float]:
    """The calibration error of random rig ``seed``: ``(mast height m, pitch deg)`` that
    :func:`cropheight_jax.synth.field.make_random_depth_field` adds to the session's
    attributes when asked (``calibration_error=True``), from a stream of its own (the
    rig and its planting do not depend on it)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x416, 2]))
    return (round(float(rng.uniform(-CALIBRATION_ERROR_MAST_M, CALIBRATION_ERROR_MAST_M)), 4),
            round(float(rng.uniform(-CALIBRATION_ERROR_PITCH_DEG,
                                    CALIBRATION_ERROR_PITCH_DEG)), 3))


@dataclass(frozen=True)
class RandomSession:
    """The conditions of one random depth session (:func:`random_session`)."""
    seed: int
    rig: Rig
    stage: str
    plot_height_m: np.ndarray      # (P,) measured row, in travel order
    back_height_m: np.ndarray      # (n_rows - 1, P)
    gap_m: np.ndarray              # (P,)
    missing_plant_p: float
    write_row_distance: bool
    frame_shape: tuple[int, int] = (480, 640)
    plant_spacing_m: float = PLANT_SPACING_M
    height_cv: np.ndarray = field(default_factory=lambda: np.zeros(0))   # (P,)
    #: the sensor's noise at 1 m (m); None: the nominal :data:`NOISE_SIGMA_1M_M` (not drawn)
    noise_sigma_1m_m: float | None = None
    #: how the pass moves; None: :data:`TRAVEL_M` per frame (not drawn)
    speed: PassSpeed | None = None
    #: the ranges it was drawn from (:data:`RANGES`)
    ranges: str = "generator"
    #: the ground's relief under the rows (:func:`rig_relief`); None: flat (not drawn)
    relief: Relief | None = None
    #: the sensor's stereo edge fattening (px, :func:`rig_edge_fattening`); None: none (not drawn)
    edge_fattening_px: int | None = None

    def describe(self, *, with_calibration_error: bool = False) -> dict:
        """The conditions as plain numbers (a random field's ``synthetic_rig``), with the
        seed's :func:`calibration_error` when the field was written with it."""
        d = {"seed": self.seed, **self.rig.describe(), "stage": self.stage,
             "plot_height_m": [round(float(v), 3) for v in self.plot_height_m],
             "plant_spacing_m": round(self.plant_spacing_m, 4),
             "height_cv": [round(float(v), 4) for v in self.height_cv],
             "row_distance_prior": self.write_row_distance,
             "frame_shape": [int(v) for v in self.frame_shape]}
        if self.noise_sigma_1m_m is not None:
            d["noise_sigma_1m_m"] = self.noise_sigma_1m_m
        if self.speed is not None:
            d.update(self.speed.describe())
        if self.ranges != "generator":
            d["ranges"] = self.ranges
        if self.relief is not None:
            d.update(self.relief.describe(self.rig.row_distance_m, np.arange(0.0, 8.0, 0.01)))
        if self.edge_fattening_px is not None:
            d["edge_fattening_px"] = self.edge_fattening_px
        if with_calibration_error:
            dh, dp = calibration_error(self.seed)
            d["calibration_error"] = {"mast_height_m": dh, "camera_pitch_deg": dp,
                                      "camera_roll_deg": -self.rig.camera_roll_deg}
        return d


def _row_in_view(rig: Rig, frame_shape, top_m: float) -> bool:
    """Whether the measured row, from near the ground up to ``top_m``, lies inside the
    frame's rows (with a 5 % margin): a rig is set up to see its row."""
    intr = rig.intrinsics(frame_shape)
    cam = _Camera(h=rig.mast_height_m, pitch_rad=math.radians(rig.camera_pitch_deg),
                  H=int(frame_shape[0]), W=int(frame_shape[1]), **intr)
    for Y in (0.15, top_m):
        y, z = cam.yz(Y, rig.row_distance_m)
        if z <= 0.2:
            return False
        v = cam.cy - cam.fy * y / z
        if not 0.05 * cam.H <= v <= 0.95 * cam.H:
            return False
    return True


#: How the measured row's plot heights relate to the camera's view (``random_session(tops=)``):
#: "in_view" keeps the tallest plant's top inside the frame at the measured row, as a rig
#: is set up for the crop it measures; "any" lets tall plots reach out of the view's top
#: (only kept under the camera), the case the ``near_camera`` QA flag is for.
TOPS = ("in_view", "any")
#: The tallest measured plant's top stays this far (m) under the view's top edge, which is
#: taken this far (m) beyond the row's centre line (plants lean, panicles have a width).
VIEW_TOP_MARGIN_M = 0.05
VIEW_TOP_BEYOND_M = 0.05


def view_top_m(rig: Rig, frame_shape, z_m: float) -> float:
    """Height (m) at which the frame's top edge looks at horizontal distance ``z_m``.

    The ray through the top edge of the image (row -0.5) leaves the camera
    ``pitch - atan((cy + 0.5) / fy)`` below the horizontal; inf when that ray
    looks level or upwards. A rolled camera's top edge is tilted: the lowest height
    it sees along its length is returned (the level camera's ``y/z`` of the edge's
    lowest-looking end, see :func:`_roll_canvas`).
    """
    intr = rig.intrinsics(frame_shape)
    r = math.radians(rig.camera_roll_deg)
    # the end that looks lowest: the left one (x < 0) for a positive roll
    side_x = (intr["cx"] + 0.5 if r > 0 else int(frame_shape[1]) - 0.5 - intr["cx"]) / intr["fx"]
    up = (intr["cy"] + 0.5) / intr["fy"] * math.cos(r) - abs(math.sin(r)) * side_x
    down = math.radians(rig.camera_pitch_deg) - math.atan(up)
    if down <= 0:
        return math.inf
    return rig.mast_height_m - z_m * math.tan(down)


#: Most rigs :func:`random_rig` draws before it gives up on a frame shape (every mode of
#: :data:`FRAME_SHAPES` needs a few to a few tens).
RIG_DRAWS_MAX = 10_000


def random_rig(rng: np.random.Generator, *, frame_shape=(480, 640),
               ranges: str = "generator") -> Rig:
    """A rig drawn uniformly from :data:`RIG_RANGES` (``ranges="wide"``:
    :data:`WIDE_RIG_RANGES`) that sees its measured row.

    Draws are repeated until the measured row (from 0.15 m up to 1 m, or the
    camera's reach) lies inside the frame: pitch, mast and row distance are
    drawn independently, as a user mounts a camera, and only rigs that cannot
    see the row they measure are discarded (ValueError after
    :data:`RIG_DRAWS_MAX` draws: a frame no rig of the ranges sees its row in).
    """
    R = _ranges(ranges)[0]
    for _ in range(RIG_DRAWS_MAX):
        u = {k: rng.uniform(*v) for k, v in R.items() if k != "principal_offset"}
        off = tuple(float(x) for x in rng.uniform(*R["principal_offset"], size=2))
        rig = Rig(mast_height_m=round(u["mast_height_m"], 3),
                  camera_pitch_deg=round(u["camera_pitch_deg"], 2),
                  row_distance_m=round(u["row_distance_m"], 3),
                  row_spacing_m=round(u["row_spacing_m"], 3),
                  hfov_deg=round(u["hfov_deg"], 2), principal_offset=off, n_rows=3)
        if _row_in_view(rig, frame_shape, min(1.0, rig.mast_height_m - 0.6)):
            return rig
    raise ValueError(f"no rig of the {ranges} ranges sees its row in a {frame_shape[0]}x"
                     f"{frame_shape[1]} frame ({RIG_DRAWS_MAX} draws)")


def random_session(seed: int, *, n_plots: int = 4, frame_shape=None,
                   tops: str = "in_view", roll: bool = True,
                   noise: bool = True, travel: float | None = None,
                   ranges: str = "generator", relief: bool = True,
                   edge_fattening: bool = False) -> RandomSession:
    """The conditions of a random depth session: a rig and a season, deterministic in ``seed``.

    One plot is short (:data:`SHORT_PLOT_M`) in front of rows
    :data:`SHORT_BEHIND_FACTOR` times taller, one is tall in front of short rows,
    the others are drawn from the season stage's range (:data:`STAGE_HEIGHT_M`)
    with rows behind of any height; plots may have a stretch without plants
    (:data:`GAP_P`, :data:`GAP_M`); heights are capped so the plants stay 0.2 m
    under the camera and, with ``tops="in_view"`` (default, :data:`TOPS`), so the
    measured row's tallest plant stays inside the view at its row
    (:func:`view_top_m`, :data:`VIEW_TOP_MARGIN_M`). The draws do not depend on
    ``tops``: the same seed gives the same rig either way. The planting is drawn too:
    the session's plant spacing (:data:`PLANT_SPACING_RANGE_M`) and each plot's
    plant-height CV (:data:`PLANT_HEIGHT_CV_RANGE`), from a stream of their own (the
    rig does not depend on them); so is the camera's roll (:func:`rig_roll`; ``roll=False``
    keeps the camera level), and so is the sensor's noise (:func:`rig_noise`; ``noise=False``
    keeps the nominal :data:`NOISE_SIGMA_1M_M`). The depth frame size is drawn too
    (:func:`rig_frame_shape`, when ``frame_shape`` is None, the default; an ``(H, W)``,
    both >= 8, pins it), and the rig and the cap on plot heights depend on it (the rig is
    drawn until it sees its row in that frame). So is the pass's speed (:func:`rig_speed`:
    the travel per frame, a slow swing, a stop; ``travel`` in m pins a steady nominal
    travel instead, 0.05 the passes before it). Half the sessions carry the nominal
    ``row_distance_m``; :func:`cropheight_jax.synth.field.make_random_depth_field`
    writes every session's ``plant_spacing_m`` (a trial's seeding is known). ``ranges``
    (:data:`RANGES`): ``"wide"`` draws the rig, the plant spacing and the CVs from the
    probe's wider ranges (:data:`WIDE_RIG_RANGES`; the same seed, the same other draws).
    The ground under the rows is lifted by :func:`rig_relief` (a stream of its own;
    ``relief=False``: the plane the calibration describes, as the sessions before it, with
    only their roughness's components under 0.5 m). ``edge_fattening=True`` draws the
    sensor's stereo edge fattening (:func:`rig_edge_fattening`, a stream of its own; off by
    default: the engine's parameters were chosen without it).
    """
    _, spacing_r, cv_r = _ranges(ranges)       # the rig's: random_rig draws it
    if n_plots < 2:
        raise ValueError("n_plots must be >= 2 (a short and a tall plot)")
    if tops not in TOPS:
        raise ValueError(f"tops must be one of {TOPS}, got {tops!r}")
    frame_shape = rig_frame_shape(seed) if frame_shape is None else (
        int(frame_shape[0]), int(frame_shape[1]))
    if min(frame_shape) < 8:
        raise ValueError(f"frame_shape must be (H, W) with H, W >= 8, got {frame_shape}")
    if travel is None:
        speed = rig_speed(seed)
        speed = dataclasses.replace(speed, stop_plot=speed.stop_plot % n_plots)
    elif np.isfinite(travel) and 0 < travel <= 1:
        speed = PassSpeed(travel_m=float(travel))
    else:
        raise ValueError(f"travel must be in (0, 1] m per frame, got {travel!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x416]))
    rig = random_rig(rng, frame_shape=frame_shape, ranges=ranges)
    if roll:
        rig = dataclasses.replace(rig, camera_roll_deg=rig_roll(seed))
    # the planting's draws come from a stream of their own (the same seed, the same rig)
    rng_plant = np.random.default_rng(np.random.SeedSequence([int(seed), 0x416, 1]))
    spacing = round(float(rng_plant.uniform(*spacing_r)), 4)
    cv = np.round(rng_plant.uniform(*cv_r, n_plots), 4)
    grow = 1 + 2.5 * float(cv.max())
    hmax = (rig.mast_height_m - 0.25) / grow
    hfront = hmax
    if tops == "in_view":
        top = view_top_m(rig, frame_shape, rig.row_distance_m + VIEW_TOP_BEYOND_M)
        hfront = min(hmax, (top - VIEW_TOP_MARGIN_M) / grow)
    stage = "early" if rng.random() < 0.5 else "late"
    lo, hi = STAGE_HEIGHT_M[stage]
    # a stage's range above what the rig sees is squeezed under it (still varied)
    front = rng.uniform(min(lo, 0.6 * hfront), min(hi, hfront), n_plots)
    back = rng.uniform(0.3, hmax, (rig.n_rows - 1, n_plots))
    k_short, k_tall = rng.choice(n_plots, 2, replace=False)
    front[k_short] = min(rng.uniform(*SHORT_PLOT_M), hfront)
    back[:, k_short] = np.minimum(front[k_short] * rng.uniform(*SHORT_BEHIND_FACTOR,
                                                              rig.n_rows - 1), hmax)
    front[k_tall] = rng.uniform(min(1.2, hfront), hfront)
    back[:, k_tall] = front[k_tall] * rng.uniform(0.25, 0.5, rig.n_rows - 1)
    back = np.maximum(back, 0.25)
    gaps = np.where(rng.random(n_plots) < GAP_P, rng.uniform(*GAP_M, n_plots), 0.0)
    return RandomSession(seed=int(seed), rig=rig, stage=stage, plot_height_m=front,
                         back_height_m=back, gap_m=gaps,
                         missing_plant_p=float(rng.uniform(*MISSING_P_RANGE)),
                         write_row_distance=bool(rng.random() < 0.5),
                         frame_shape=tuple(frame_shape), plant_spacing_m=spacing,
                         height_cv=cv, noise_sigma_1m_m=rig_noise(seed) if noise else None,
                         speed=speed, ranges=ranges,
                         relief=rig_relief(seed) if relief else None,
                         edge_fattening_px=rig_edge_fattening(seed) if edge_fattening else None)


def build_random_scene(rs: RandomSession, *, frames_per_plot: int = 30,
                       alley_frames: int = 4) -> DepthScene:
    """The scene of a :class:`RandomSession` (plots in order 0..P-1; ``frames_per_plot`` and
    ``alley_frames`` at :data:`TRAVEL_M`, scaled to the session's travel by
    :func:`pass_frames`)."""
    fpp, alley = pass_frames(rs.speed, frames_per_plot, alley_frames)
    return build_scene(plot_order=list(range(rs.plot_height_m.size)),
                       plot_height_m=rs.plot_height_m, setup=rs.rig, seed=rs.seed,
                       frames_per_plot=fpp, alley_frames=alley, speed=rs.speed,
                       frame_shape=rs.frame_shape, back_height_m=rs.back_height_m,
                       gap_m=rs.gap_m, missing_plant_p=rs.missing_plant_p,
                       plant_spacing_m=rs.plant_spacing_m, height_cv=rs.height_cv,
                       noise_sigma_1m_m=NOISE_SIGMA_1M_M if rs.noise_sigma_1m_m is None
                       else rs.noise_sigma_1m_m, relief=rs.relief,
                       edge_fattening_px=rs.edge_fattening_px or 0)
