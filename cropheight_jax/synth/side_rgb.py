"""Synthetic side-view colour sessions (``side_rgb``) with truth known by construction.

A camera looks sideways at a standing crop: on a rice/wheat harvester
(scenes ``"wheat"`` and ``"rice"``) or held by hand at the field edge
(``"cluttered"``). Each frame shows a golden crop whose upper boundary is
ragged (ears sticking up, dips, tall clumps), with stalk texture that scrolls
sideways as the camera moves, dark holes and shadows inside the crop, and
above it the background of the scene:

======== ==================================================================
scene    what is above / below the crop, camera motion
======== ==================================================================
wheat    blue/grey sky with clouds, low-saturation haze near the horizon
         (its hue is undefined, so sensor noise gives it random hues);
         roots below the frame; harvester vibration (~1 px), tiny roll.
rice     overcast sky and a distant green tree line reaching down to the
         crop top; roots below the frame; harvester vibration, tiny roll.
cluttered handheld camera: sky, buildings (beige walls share the crop hue),
         a red vehicle, a brown ploughed hillside RIGHT ABOVE the crop
         (hue within a few units of the crop hue, lower saturation and
         value), a soil strip below the crop; camera roll of a few degrees,
         slowly varying, and vertical shake of a few pixels.
======== ==================================================================

Every frame also gets an exposure change (auto-exposure drift and steps)
and vignetting and, unless ``clean``: flying straw / chaff above the crop
(harvester scenes; crop-coloured specks 5-16 x 3-5 px at 540 rows, new every
frame, denser in gusts; not crop, so not in the truth), horizontal motion
blur, sensor noise (brightness dependent, per channel) and a JPEG round trip
(quality 70-85).

How hard each scene is for simpler segmentations: ``docs/measurements.md``
("Synthetic side-view scenes").

Geometry and truth (all rows at the full stored resolution, counted from 0 at
the top):

* Calibration per scene (:func:`scene_calibration`), scaled with the frame
  height ``H`` (``s = H / 540``): ``mm_per_px = mm_per_px_540 / s`` and
  ``ground_row_px = ground_frac * H`` (> H: roots below the frame).

  ========= ============== ============ ================== =================
  scene     mm_per_px@540  ground_frac  nominal height     top row @nominal
  ========= ============== ============ ================== =================
  wheat     1.75           1.10 (594)   0.67 m             211 (39 % of H)
  rice      2.30           1.20 (648)   1.00 m             213 (39 % of H)
  cluttered 2.80           0.90 (486)   0.67 m / 0.80 m    247 / 200
  ========= ============== ============ ================== =================

* Per frame the base height is ``plot_height_m[plot_index]`` (headland frames,
  ``-1``: the mean of ``plot_height_m``), smoothed over time with the
  5-tap kernel ``[1, 2, 3, 2, 1] / 9`` (the camera passes from one plot into
  the next over ~4 frames). The base canopy row is
  ``ground_row_px - height * 1000 / mm_per_px``; a world-fixed ragged profile
  (zero mean over its period) is added and scrolls with the crop.
* The scene is drawn upright on a canvas with margins, then rolled about the
  frame centre and shifted by the vertical shake into the frame
  (:func:`cv2.warpAffine`, bilinear). The crop label (1 in the crop, 0
  elsewhere) is warped identically; a pixel is crop where it is >= 0.5.
* ``column_top_px[u]`` = the topmost crop row of column ``u`` (the crop
  reaches every column); ``truth/top_row_px`` = the mean over all W columns of
  ``column_top_px`` (float); ``truth/height_m = (ground_row_px - top_row_px)
  * mm_per_px / 1000``, the SEASON_FORMAT formula, so it includes the shake
  and the window's ragged mean (a few px) on top of the plot height.

Everything is deterministic given ``seed``: the session plan (heights,
scroll, shake, roll, exposure, JPEG quality) and the textures come from
streams of ``numpy.random.default_rng([seed, stream])``, noise per frame from
``[seed, stream, frame]``, so a frame does not depend on how a session is
split into chunks, and ``clean=True`` changes the pixels but not the geometry.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import h5py
import numpy as np

from cropheight_jax.io.season_writer import create_session, write_truth

SCENES = ("wheat", "rice", "cluttered")
REF_ROWS = 540
"""Frame height at which the scene sizes below are given (pixels)."""
MIN_FRAME_SHAPE = (64, 64)
TOP_ROW_LIMITS = (0.12, 0.75)
"""Base canopy row must lie within these fractions of H (else ValueError)."""
RAGGED_UP_PX, RAGGED_DOWN_PX = 55.0, 30.0
"""Bounds of the ragged profile around the base canopy row (px at 540 rows)."""
TRANSITION_KERNEL = (1.0, 2.0, 3.0, 2.0, 1.0)
"""Temporal smoothing of the per-frame base height between plots."""
FRAMES_PER_CHUNK_540 = 16
"""Frames rendered and written per chunk at 540x960 (fewer for larger frames)."""

# random-stream ids
_S_PLAN, _S_TEX, _S_BG, _S_FRAME, _S_NOISE = 1, 2, 3, 4, 5


@dataclass(frozen=True)
class SceneSpec:
    """Parameters of one scene; lengths in pixels of a 540-row frame."""
    mm_per_px_540: float
    ground_frac: float
    nominal_height_m: float
    crop_ripe: tuple[float, float, float]     # RGB of ripe ears / upper crop
    crop_green: tuple[float, float, float]    # RGB the stalks mix towards
    speed_px: float            # scroll of the crop per frame
    parallax: float            # background scroll / crop scroll
    roll_deg: float            # roll amplitude
    jitter_px: float           # std of the vertical shake
    exposure_sigma: float      # std of the log-gain steps
    ear_spacing_px: float      # mean distance between ears along the row
    ear_height_px: tuple[float, float]
    clump_spacing_px: float
    dip_spacing_px: float
    soil_below: bool           # a soil strip below the crop (ground row in frame)
    chaff_per_frame: float     # mean flying straw specks per frame at W = 960


SCENE_SPECS: dict[str, SceneSpec] = {
    "wheat": SceneSpec(1.75, 1.10, 0.67, (200, 162, 74), (190, 180, 84), 4.0, 0.05,
                       0.3, 0.7, 0.10, 11.0, (4.0, 14.0), 220.0, 180.0, False, 40.0),
    "rice": SceneSpec(2.30, 1.20, 1.00, (206, 180, 76), (176, 176, 72), 3.5, 0.15,
                      0.3, 0.7, 0.10, 15.0, (3.0, 10.0), 170.0, 200.0, False, 25.0),
    "cluttered": SceneSpec(2.80, 0.90, 0.67, (200, 162, 74), (190, 180, 84), 2.0, 0.3,
                           3.0, 2.5, 0.14, 11.0, (4.0, 14.0), 220.0, 180.0, True, 4.0),
}

#: Crops of the random passes: (ripe RGB, green RGB) per colour variant.
CROP_COLOURS: dict[str, tuple] = {
    "wheat": (((200, 162, 74), (190, 180, 84)),),                 # golden, H ~21 S ~161
    "barley": (((214, 196, 130), (196, 190, 120)),),              # pale straw, H ~24 S ~100
    "rice": (((132, 170, 72), (110, 150, 60)),                     # green, H ~43 S ~147
             ((206, 180, 76), (176, 176, 72))),                   # golden, H ~24 S ~161
}
CROPS = tuple(CROP_COLOURS)
#: Background kinds of the random passes (the scene whose background code draws them).
BACKGROUNDS = ("sky", "treeline", "clutter")
#: How a tree line of the crop's hue differs from the crop (:class:`PassSpec`.tree_mode).
TREE_MODES = ("dark", "pale", "exact")
_BACKGROUND_SCENE = {"sky": "wheat", "treeline": "rice", "clutter": "cluttered"}
#: Random-pass ranges (720-row frames; lengths scale with the frame height).
PASS_SHAPE = (720, 1280)
PASS_MM_PER_PX = (1.4, 2.4)
PASS_GROUND_ROW = (640, 880)
PASS_ROLL_DEG = (0.5, 2.0)
PASS_JITTER_PX = (2.0, 6.0)
PASS_STEP = (-0.30, 0.35)
"""Relative height change from one plot to the next (at least 8 % either way)."""


@dataclass(frozen=True)
class PassSpec:
    """One random side-view pass (:func:`random_pass`): what the renderer draws.

    Lengths are pixels of the pass's own frames (``frame_shape``), unlike
    :class:`SceneSpec`'s 540-row units.

    Attributes:
      crop: one of :data:`CROPS`; ``crop_rgb`` its (ripe, green) colours.
      background: one of :data:`BACKGROUNDS`; ``tree_rgb`` the (dark, mid, light)
        colours of a tree line (None: the default green trees).
      tree_mode: how a tree line of the crop's hue differs from the crop:
        ``"dark"`` (same hue and saturation, 18-63 % of its value), ``"pale"``
        (same hue, 45-65 % of its saturation, 55-95 % of its value) or ``"exact"``
        (the crop's own hue and saturation, 75-100 % of its value: no band
        separates them; the QA flags' test).
      frame_shape, mm_per_px, ground_row_px: geometry (ground row may lie below the frame).
      roll_deg, jitter_px, exposure_sigma, chaff_per_frame: camera and scene.
      plot_height_m: (P,) heights of the pass's plots.
    """
    crop: str
    crop_rgb: tuple
    background: str
    tree_rgb: tuple | None
    tree_mode: str
    frame_shape: tuple[int, int]
    mm_per_px: float
    ground_row_px: float
    roll_deg: float
    jitter_px: float
    exposure_sigma: float
    chaff_per_frame: float
    plot_height_m: tuple[float, ...]

    def scene_spec(self) -> SceneSpec:
        """The :class:`SceneSpec` the renderer uses (540-row units)."""
        base = SCENE_SPECS["wheat" if self.crop != "rice" else "rice"]
        s = self.frame_shape[0] / REF_ROWS
        return SceneSpec(self.mm_per_px * s, self.ground_row_px / self.frame_shape[0], 0.0,
                         tuple(self.crop_rgb[0]), tuple(self.crop_rgb[1]), base.speed_px,
                         base.parallax, self.roll_deg, self.jitter_px / s, self.exposure_sigma,
                         base.ear_spacing_px, base.ear_height_px, base.clump_spacing_px,
                         base.dip_spacing_px, self.ground_row_px < self.frame_shape[0],
                         self.chaff_per_frame)

    def calibration(self) -> dict[str, float]:
        """``{"mm_per_px", "ground_row_px"}`` of the pass."""
        return {"mm_per_px": float(self.mm_per_px), "ground_row_px": float(self.ground_row_px)}

    def height_range_m(self) -> tuple[float, float]:
        """Heights (m) the pass can show (as :func:`height_range_m`)."""
        return _height_range(self.scene_spec(), self.calibration(), *self.frame_shape)

    def describe(self) -> str:
        """One line: crop, background, scale, ground row, camera."""
        bg = self.background + (f"/{self.tree_mode}" if self.background == "treeline" else "")
        return (f"{self.crop} {bg} {self.mm_per_px:.2f}mm/px g{self.ground_row_px:.0f} "
                f"roll{self.roll_deg:.1f} jit{self.jitter_px:.1f}")


def _hsv_scaled(rgb, s_fac: float, v_fac: float, dh: float = 0.0):
    """RGB triple with its HSV saturation / value scaled and hue shifted (OpenCV units)."""
    hsv = cv2.cvtColor(np.uint8([[rgb]]), cv2.COLOR_RGB2HSV)[0, 0].astype(np.float64)
    hsv = np.array([(hsv[0] + dh) % 180, np.clip(hsv[1] * s_fac, 0, 255),
                    np.clip(hsv[2] * v_fac, 0, 255)])
    out = cv2.cvtColor(np.uint8([[np.rint(hsv)]]), cv2.COLOR_HSV2RGB)[0, 0]
    return tuple(float(v) for v in out)


def random_pass(seed: int, *, n_plots: int = 4, frame_shape=PASS_SHAPE, crop: str | None = None,
                background: str | None = None, tree_mode: str | None = None,
                variant: int | None = None) -> PassSpec:
    """Draws one random side-view pass from ``seed`` (deterministic).

    Crop and colour variant (:data:`CROP_COLOURS`), background kind (sky, a tree
    line of the crop's hue, clutter), scale (:data:`PASS_MM_PER_PX` at 720 rows,
    scaled with the frame height), ground row (:data:`PASS_GROUND_ROW`, in or
    below the frame), roll (0.1 deg or :data:`PASS_ROLL_DEG`), jitter, exposure
    changes, chaff and ``n_plots`` plot heights whose steps from one plot to the
    next lie in :data:`PASS_STEP` (at least 8 % either way).

    Args:
      seed: random seed.
      n_plots: plots of the pass.
      frame_shape: (H, W) of the frames.
      crop, background, tree_mode: fix these instead of drawing them.
      variant: index of the crop's colour variant in :data:`CROP_COLOURS` (rice: 0
        green, 1 golden) instead of drawing it.

    Returns:
      :class:`PassSpec`.
    """
    rng = np.random.default_rng([int(seed), 77])
    H, W = _check_shape(frame_shape)
    k = H / PASS_SHAPE[0]
    crop = crop or CROPS[int(rng.integers(len(CROPS)))]
    variants = CROP_COLOURS[crop]
    drawn = int(rng.integers(len(variants)))
    crop_rgb = variants[drawn if variant is None else variant]
    background = background or BACKGROUNDS[int(rng.integers(len(BACKGROUNDS)))]
    if tree_mode is not None and tree_mode not in TREE_MODES:
        raise ValueError(f"unknown tree_mode {tree_mode!r}; expected one of {list(TREE_MODES)}")
    mode = tree_mode or ("dark", "pale")[int(rng.integers(2))]
    tree = None
    if background == "treeline":
        top = crop_rgb[0]
        dh = float(rng.uniform(-3, 3))
        if mode == "exact":
            tree = (_hsv_scaled(top, 1.0, 0.75), _hsv_scaled(top, 1.0, 0.9), tuple(top))
        elif mode == "dark":
            f = float(rng.uniform(0.30, 0.45))
            tree = tuple(_hsv_scaled(top, 1.0, f * g, dh) for g in (0.6, 1.0, 1.4))
        else:
            f = float(rng.uniform(0.45, 0.65))
            tree = tuple(_hsv_scaled(top, f, g, dh) for g in (0.55, 0.75, 0.95))
    mm = float(rng.uniform(*PASS_MM_PER_PX)) / k
    ground = float(rng.uniform(*PASS_GROUND_ROW)) * k
    roll = float(rng.uniform(*PASS_ROLL_DEG)) if rng.uniform() < 0.6 else 0.1
    jitter = float(rng.uniform(*PASS_JITTER_PX)) * k if rng.uniform() < 0.6 else 0.7 * k
    expo = float(rng.uniform(0.05, 0.16))
    chaff = float(rng.uniform(0, 40))
    spec = PassSpec(crop, crop_rgb, background, tree, mode, (H, W), mm, ground, roll, jitter,
                    expo, chaff, ())
    lo, hi = spec.height_range_m()
    lo, hi = lo * 1.02, hi * 0.98
    h = [float(rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo)))]
    for _ in range(n_plots - 1):
        for _try in range(50):
            up = rng.uniform() < 0.5
            step = float(rng.uniform(0.08, PASS_STEP[1] if up else -PASS_STEP[0]))
            nxt = h[-1] * (1 + step if up else 1 - step)
            if lo <= nxt <= hi:
                break
        else:
            nxt = float(np.clip(nxt, lo, hi))
        h.append(nxt)
    return dataclasses.replace(spec, plot_height_m=tuple(h))


# Colours (RGB, 0..255).
_SKY = {"wheat": ((95, 145, 215), (208, 214, 222)),
        "rice": ((150, 165, 185), (200, 204, 210)),
        "cluttered": ((120, 160, 210), (205, 210, 218))}
_CLOUD = (232, 234, 238)
_TREE_DARK, _TREE_MID, _TREE_LIGHT = (28, 52, 24), (52, 88, 38), (105, 135, 52)
_HILL_SOIL = (148, 128, 92)       # H~19, S~96 (crop: H~21, S~161)
_FORE_SOIL = (105, 78, 54)
_DISTANT_HILLS = (120, 135, 115)
_WALLS = ((200, 196, 188), (188, 178, 160), (170, 172, 176), (210, 200, 182))
_ROOFS = ((150, 62, 48), (110, 100, 100), (165, 85, 55))
_WINDOW = (55, 65, 80)
_VEHICLE_RED, _TYRE = (190, 30, 35), (25, 25, 28)

_NOISE_A, _NOISE_B = 2.0, 0.012   # sensor noise std = A + B * value
_JPEG_QUALITY = (70, 85)
_VIGNETTE = 0.22
_BLUR_PX = 2.0


class SideFrames(NamedTuple):
    """Frames ``[start, stop)`` of a synthetic side_rgb session.

    Attributes:
      rgb: (n, H, W, 3) uint8, R, G, B.
      top_row_px: (n,) float32 truth (mean over columns of ``column_top_px``).
      height_m: (n,) float32, ``(ground_row_px - top_row_px) * mm_per_px / 1000``.
      column_top_px: (n, W) int16 topmost crop row per column.
      crop_mask: (n, H, W) bool crop label, or None unless ``return_mask``.
      mm_per_px: calibration attribute.
      ground_row_px: calibration attribute.
    """
    rgb: np.ndarray
    top_row_px: np.ndarray
    height_m: np.ndarray
    column_top_px: np.ndarray
    crop_mask: np.ndarray | None
    mm_per_px: float
    ground_row_px: float


def _check_scene(scene: str) -> SceneSpec:
    if scene not in SCENE_SPECS:
        raise ValueError(f"unknown scene {scene!r}; expected one of {list(SCENES)}")
    return SCENE_SPECS[scene]


def _check_shape(frame_shape) -> tuple[int, int]:
    shape = tuple(int(v) for v in frame_shape)
    if len(shape) != 2 or shape[0] < MIN_FRAME_SHAPE[0] or shape[1] < MIN_FRAME_SHAPE[1]:
        raise ValueError(f"frame_shape must be (H, W) with H, W >= {MIN_FRAME_SHAPE}, "
                         f"got {frame_shape!r}")
    return shape


def scene_calibration(scene: str, frame_shape=(540, 960)) -> dict[str, float]:
    """``{"mm_per_px": ..., "ground_row_px": ...}`` of a scene at a frame size."""
    spec = _check_scene(scene)
    h, _ = _check_shape(frame_shape)
    s = h / REF_ROWS
    return {"mm_per_px": spec.mm_per_px_540 / s, "ground_row_px": spec.ground_frac * h}


def height_range_m(scene: str, frame_shape=(540, 960)) -> tuple[float, float]:
    """Heights (m) whose base canopy row lies in ``TOP_ROW_LIMITS`` of H."""
    cal = scene_calibration(scene, frame_shape)
    return _height_range(SCENE_SPECS[scene], cal, int(frame_shape[0]), int(frame_shape[1]))


def _height_range(spec: SceneSpec, cal, h: int, w: int) -> tuple[float, float]:
    s = h / REF_ROWS
    # room for the ragged top (< RAGGED_UP_PX up, < RAGGED_DOWN_PX down), the shake
    # and the roll at the frame edge
    motion = 3.5 * spec.jitter_px * s + math.sin(math.radians(1.25 * spec.roll_deg)) * w / 2
    lo_row = max(TOP_ROW_LIMITS[0] * h, RAGGED_UP_PX * s + motion + 2)
    hi_row = min(TOP_ROW_LIMITS[1] * h, h - RAGGED_DOWN_PX * s - motion)
    if spec.soil_below:
        hi_row = min(hi_row, cal["ground_row_px"] - 0.12 * h)
    mm = cal["mm_per_px"]
    return ((cal["ground_row_px"] - hi_row) * mm / 1000.0,
            (cal["ground_row_px"] - lo_row) * mm / 1000.0)


def frame_heights_m(plot_index: np.ndarray, plot_height_m: np.ndarray) -> np.ndarray:
    """Base crop height per frame (m), before the ragged profile and shake.

    ``plot_height_m[plot_index]``, the mean of ``plot_height_m`` for ``-1``,
    smoothed over time with :data:`TRANSITION_KERNEL` (edges replicated).

    Args:
      plot_index: (N,) int, ``-1`` or a row of ``plot_height_m``.
      plot_height_m: (P,) float, finite.
    Returns:
      (N,) float64.
    """
    pi = np.asarray(plot_index)
    ph = np.asarray(plot_height_m, np.float64)
    if pi.ndim != 1 or pi.dtype.kind not in "iu":
        raise ValueError(f"plot_index must be a 1-D integer array, got {pi.dtype} {pi.shape}")
    if ph.ndim != 1 or ph.size == 0 or not np.all(np.isfinite(ph)):
        raise ValueError("plot_height_m must be a non-empty 1-D array of finite heights")
    if pi.size and (pi.min() < -1 or pi.max() >= ph.size):
        raise ValueError(f"plot_index values must lie in [-1, {ph.size - 1}], "
                         f"got [{pi.min()}, {pi.max()}]")
    h = np.where(pi >= 0, ph[np.clip(pi, 0, None)], ph.mean())
    if h.size == 0:
        return h
    k = np.asarray(TRANSITION_KERNEL) / np.sum(TRANSITION_KERNEL)
    r = len(k) // 2
    return np.convolve(np.pad(h, r, mode="edge"), k, mode="valid")


# --------------------------------------------------------------------------- noise

def _smooth_noise(rng: np.random.Generator, h: int, w: int, cell_y: float,
                  cell_x: float) -> np.ndarray:
    """(h, w) float32 value noise, ~zero mean / unit std, periodic in x (period w).

    Correlation lengths ~``cell_y`` rows and ``cell_x`` columns (bicubic
    upsampling of white noise on a coarse grid tiled three times in x).
    """
    hl = max(2, int(math.ceil(h / max(cell_y, 1.0)))) + 1
    wl = max(4, int(round(w / max(cell_x, 1.0))))
    low = rng.standard_normal((hl, wl)).astype(np.float32)
    tiled = np.concatenate([low, low, low], axis=1)
    out = cv2.resize(tiled, (3 * w, h), interpolation=cv2.INTER_CUBIC)[:, w:2 * w]
    out = out - out.mean()
    sd = float(out.std())
    return (out / sd if sd > 0 else out).astype(np.float32)


def _smooth_noise_1d(rng: np.random.Generator, n: int, cell: float) -> np.ndarray:
    """(n,) float64 periodic smooth noise, unit std, correlation ~``cell`` samples."""
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n)
    spec *= np.exp(-0.5 * (f * cell * 2.0) ** 2)
    spec[0] = 0.0
    out = np.fft.irfft(spec, n)
    sd = out.std()
    return out / sd if sd > 0 else out


def _ar1(rng: np.random.Generator, n: int, phi: float) -> np.ndarray:
    """(n,) AR(1) process with unit marginal std."""
    e = rng.standard_normal(n) * math.sqrt(1.0 - phi * phi)
    out = np.empty(n)
    x = rng.standard_normal()
    for i in range(n):  # O(N) per session, plan only
        x = phi * x + e[i]
        out[i] = x
    return out


def _bumps(n: int, centers: np.ndarray, half_widths: np.ndarray, amps: np.ndarray,
           *, flat: float = 0.0) -> np.ndarray:
    """Max of raised-cosine bumps on a periodic axis of length ``n``.

    ``flat`` in [0, 1): fraction of each half width that is flat (plateau).
    """
    out = np.zeros(n)
    if centers.size == 0:
        return out
    hw_max = int(np.ceil(half_widths.max()))
    off = np.arange(-hw_max, hw_max + 1)
    t = np.abs(off[None, :]) / half_widths[:, None]
    t = np.clip((t - flat) / (1.0 - flat), 0.0, None)
    val = np.where(t < 1.0, 0.5 * (1 + np.cos(np.pi * np.minimum(t, 1.0))), 0.0) * amps[:, None]
    idx = (np.rint(centers).astype(np.int64)[:, None] + off[None, :]) % n
    np.maximum.at(out, idx.ravel(), val.ravel())
    return out


def _lerp_rgb(a, b, t: np.ndarray) -> np.ndarray:
    """(..., 3) float32: a + t (b - a) for RGB triples a, b."""
    a = np.asarray(a, np.float32)
    b = np.asarray(b, np.float32)
    return a + np.asarray(t, np.float32)[..., None] * (b - a)


# --------------------------------------------------------------------------- renderer

class _SideRenderer:
    """Session plan + static textures; renders any frame range."""

    def __init__(self, scene, plot_index: np.ndarray, plot_height_m: np.ndarray, *,
                 seed: int, frame_shape=(540, 960)):
        if isinstance(scene, PassSpec):
            ps = scene
            self.spec = spec = ps.scene_spec()
            self.scene = _BACKGROUND_SCENE[ps.background]
            frame_shape = ps.frame_shape
            cal = ps.calibration()
            self.pass_spec = ps
        else:
            self.spec = spec = _check_scene(scene)
            self.scene = scene
            cal = scene_calibration(scene, _check_shape(frame_shape))
            self.pass_spec = None
        self.H, self.W = H, W = _check_shape(frame_shape)
        self.seed = int(seed)
        self.s = s = H / REF_ROWS
        self.mm_per_px = cal["mm_per_px"]
        self.ground_row_px = cal["ground_row_px"]
        self.plot_index = np.asarray(plot_index)
        self.heights = frame_heights_m(self.plot_index, plot_height_m)
        self.n = n = self.heights.size
        if n:
            lo, hi = (height_range_m(scene, (H, W)) if self.pass_spec is None
                      else self.pass_spec.height_range_m())
            bad = (self.heights < lo - 1e-9) | (self.heights > hi + 1e-9)
            if bad.any():
                raise ValueError(
                    f"scene {scene!r} at {H}x{W} renders heights in [{lo:.3f}, {hi:.3f}] m, "
                    f"got {self.heights[bad][0]:.3f} m (frame {int(np.flatnonzero(bad)[0])})")

        # camera motion bounds -> canvas margins
        roll_max = math.radians(spec.roll_deg * 1.25)
        self.jit_max = 3.5 * spec.jitter_px * s
        sr, cr = math.sin(roll_max), math.cos(roll_max)
        self.my = my = int(math.ceil(self.jit_max + sr * W / 2 + (1 - cr) * H / 2)) + 4
        self.mx = mx = int(math.ceil(sr * H / 2 + (1 - cr) * W / 2)) + 4
        self.Hc, self.Wc = H + 2 * my, W + 2 * mx
        self.P = int(math.ceil(2 * self.Wc / 64.0)) * 64  # texture period (columns)

        self._make_plan()
        self._make_crop_textures()
        self._make_background()
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((xx - (W - 1) / 2) ** 2 + (yy - (H - 1) / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
        self.vignette = (1.0 - _VIGNETTE * r2)[..., None].astype(np.float32)
        # sensor noise: a fixed pool of N(0, 1), each frame a random window of it
        # (drawing 3 H W normals per frame would take half the render time)
        self.noise_pool = np.random.default_rng([self.seed, _S_NOISE]).standard_normal(
            H * W * 3 * 3 // 2, dtype=np.float32)

    # ---- plan (O(N), whole session) ----
    def _make_plan(self):
        spec, n, s = self.spec, self.n, self.s
        rng = np.random.default_rng([self.seed, _S_PLAN])
        top_base = self.ground_row_px - self.heights * 1000.0 / self.mm_per_px
        self.top_canvas = top_base + self.my                       # (N,) float
        speed = spec.speed_px * s * np.clip(1.0 + 0.2 * _ar1(rng, n, 0.97), 0.4, 1.6)
        pos = np.cumsum(speed) + rng.uniform(0, self.P)
        self.scroll = np.floor(pos).astype(np.int64) % self.P
        self.bg_scroll = np.floor(pos * spec.parallax).astype(np.int64) % self.P
        jit = spec.jitter_px * s * (0.8 * _ar1(rng, n, 0.5) + 0.6 * _ar1(rng, n, 0.97))
        self.jitter = np.clip(jit, -self.jit_max, self.jit_max)
        t = np.arange(n)
        p1, p2 = rng.uniform(80, 160), rng.uniform(18, 40)
        ph1, ph2 = rng.uniform(0, 2 * np.pi, 2)
        roll = spec.roll_deg * (0.7 * np.sin(2 * np.pi * t / p1 + ph1)
                                + 0.25 * np.sin(2 * np.pi * t / p2 + ph2)
                                + 0.05 * _ar1(rng, n, 0.8))
        self.roll = np.radians(np.clip(roll, -1.25 * spec.roll_deg, 1.25 * spec.roll_deg))
        # exposure: auto-exposure levels held for 20-70 frames, reached over a few
        # frames (exponential approach), plus slow drift
        level = np.zeros(n)
        i, cur = 0, 0.0
        while i < n:
            j = i + int(rng.integers(20, 70))
            level[i:j] = cur
            cur = float(np.clip(rng.normal(0.0, spec.exposure_sigma * 1.5), -0.25, 0.18))
            i = j
        logg = np.empty(n)
        x = 0.0
        for i in range(n):  # O(N) per session, plan only
            x += 0.35 * (level[i] - x)
            logg[i] = x
        logg += 0.04 * _ar1(rng, n, 0.95)
        self.gain = np.exp(logg).clip(0.75, 1.22)
        self.gust = np.exp(0.5 * _ar1(rng, n, 0.9))
        self.jpeg_q = rng.integers(_JPEG_QUALITY[0], _JPEG_QUALITY[1] + 1, n)

    # ---- crop textures (world-fixed, periodic in x) ----
    def _make_crop_textures(self):
        spec, s, Hc, P, Wc = self.spec, self.s, self.Hc, self.P, self.Wc
        rng = np.random.default_rng([self.seed, _S_TEX])
        # ragged canopy profile (rows, negative = up)
        prof = 4.0 * s * _smooth_noise_1d(rng, P, 60 * s) + 1.5 * s * _smooth_noise_1d(rng, P, 12 * s)
        k = rng.poisson(P / (spec.clump_spacing_px * s))
        clumps = _bumps(P, rng.uniform(0, P, k), rng.uniform(10, 35, k) * s,
                        rng.uniform(6, 20, k) * s)
        k = rng.poisson(P / (spec.dip_spacing_px * s))
        dips = _bumps(P, rng.uniform(0, P, k), rng.uniform(3, 14, k) * s,
                      rng.uniform(6, 22, k) * s, flat=0.4)
        prof = prof - clumps + dips
        k = rng.poisson(P / (spec.ear_spacing_px * s))
        ears = _bumps(P, rng.uniform(0, P, k), rng.uniform(1.0, 2.2, k) * max(s, 0.5),
                      rng.uniform(*spec.ear_height_px, k) * s, flat=0.0)
        ears = np.where(dips > 2 * s, 0.0, ears)   # no ears standing in a dip
        prof = prof - ears
        prof -= prof.mean()
        prof = np.clip(prof, -(RAGGED_UP_PX - 1) * s, (RAGGED_DOWN_PX - 1) * s)
        self.profile = np.concatenate([prof, prof[:Wc]]).astype(np.float64)
        self.profile_min = float(prof.min())
        # ground row of the crop (cluttered: stubble edge on the soil strip)
        g = self.ground_row_px + self.my + 2.0 * s * _smooth_noise_1d(rng, P, 6 * s)
        self.ground_canvas = np.rint(np.concatenate([g, g[:Wc]])).astype(np.int32)
        # 2-D fields
        fine = _smooth_noise(rng, Hc, P, 30 * s, 1.6 * s)
        med = _smooth_noise(rng, Hc, P, 40 * s, 7 * s)
        blob = _smooth_noise(rng, Hc, P, 18 * s, 18 * s)
        lum = 1.0 + 0.14 * fine + 0.08 * med + 0.06 * blob - 0.35 * np.clip(-fine - 1.4, 0, 1)
        hole_n = _smooth_noise(rng, Hc, P, 16 * s, 3.5 * s) + 0.5 * blob
        hole = 0.85 * np.clip((hole_n - 1.7) * 1.5, 0, 1) + 0.35 * np.clip(-med - 1.0, 0, 1)
        mix = 0.25 + 0.22 * _smooth_noise(rng, Hc, P, 60 * s, 50 * s)
        wrap = lambda a: np.ascontiguousarray(np.concatenate([a, a[:, :Wc]], axis=1),
                                              dtype=np.float32)
        self.lum, self.hole, self.mix = wrap(lum), wrap(np.clip(hole, 0, 0.9)), wrap(np.clip(mix, 0, 0.5))
        # look-up tables over depth d below the local top (canvas rows)
        D = Hc + 1
        d = np.arange(D) / s
        shade = np.interp(d, [0, 6, 30, 120, 300, 600], [1.05, 1.03, 0.95, 0.80, 0.66, 0.60])
        ramp = np.clip((d - 8) / 16, 0, 1)
        self.lut_a = shade.astype(np.float32)
        self.lut_b = (shade * ramp).astype(np.float32)
        self.lut_m = np.interp(d, [0, 20, 250, 600], [0.0, 0.05, 0.45, 0.5]).astype(np.float32)
        self.crop_a = np.asarray(spec.crop_ripe, np.float32)
        self.crop_d = np.asarray(spec.crop_green, np.float32) - self.crop_a

    # ---- background (static or slowly scrolling, periodic in x) ----
    def _make_background(self):
        scene, s, Hc, P, Wc, H = self.scene, self.s, self.Hc, self.P, self.Wc, self.H
        rng = np.random.default_rng([self.seed, _S_BG])
        crop_top_min = float(self.top_canvas.min()) + self.profile_min if self.n else Hc / 2
        yy = np.arange(Hc, dtype=np.float32)[:, None]
        xx = np.arange(P, dtype=np.float32)[None, :]
        horizon = max(crop_top_min, 0.2 * Hc)
        t = np.clip(yy / horizon, 0, 1) ** 1.3 * np.ones((1, P), np.float32)
        top_c, hor_c = _SKY[scene]
        ps = self.pass_spec
        trees = (_TREE_DARK, _TREE_MID, _TREE_LIGHT) if ps is None or ps.tree_rgb is None \
            else ps.tree_rgb
        bg = _lerp_rgb(top_c, hor_c, t)
        cloud = _smooth_noise(rng, Hc, P, 50 * s, 140 * s) + 0.4 * _smooth_noise(rng, Hc, P, 12 * s, 30 * s)
        c = np.clip((cloud - 0.3) * 0.9, 0, 1) * np.clip(1.2 - yy / horizon, 0, 1)
        cloud_col = _CLOUD if scene != "rice" else (185, 188, 195)
        bg = bg + c[..., None] * (np.asarray(cloud_col, np.float32) - bg)

        if scene == "rice":
            base = max(crop_top_min - rng.uniform(0.10, 0.20) * H, self.my + 0.04 * H)
            k = rng.poisson(P / (40 * s))
            crowns = _bumps(P, rng.uniform(0, P, k), rng.uniform(15, 60, k) * s,
                            rng.uniform(8, 40, k) * s)
            tree_top = base - crowns + 3 * s * _smooth_noise_1d(rng, P, 5 * s)
            leaf = _smooth_noise(rng, Hc, P, 4 * s, 4 * s) + 0.6 * _smooth_noise(rng, Hc, P, 20 * s, 25 * s)
            light = np.clip(0.5 + 0.35 * leaf, 0, 1)
            col = np.where(light[..., None] < 0.5,
                           _lerp_rgb(trees[0], trees[1], light * 2),
                           _lerp_rgb(trees[1], trees[2], light * 2 - 1))
            # haze: far trees a bit lighter near their top
            col = col * (0.9 + 0.1 * np.clip((yy - tree_top[None, :]) / (60 * s), 0, 1))[..., None]
            inside = yy >= tree_top[None, :]
            bg = np.where(inside[..., None], col, bg)

        if scene == "cluttered":
            bg = self._cluttered_background(rng, bg, crop_top_min, yy, xx)
        elif self.spec.soil_below:   # a random pass with its ground row in the frame
            fore = np.asarray(_FORE_SOIL, np.float32) * (
                1 + 0.1 * _smooth_noise(rng, Hc, P, 3 * s, 3 * s))[..., None]
            bg = np.where((yy >= self.ground_canvas[:P][None, :] - 3 * s)[..., None], fore, bg)

        bg = np.clip(bg, 0, 255)
        bg8 = np.rint(bg).astype(np.uint8)
        self.bg = np.ascontiguousarray(np.concatenate([bg8, bg8[:, :Wc]], axis=1))

    def _cluttered_background(self, rng, bg, crop_top_min, yy, xx):
        s, Hc, P, H = self.s, self.Hc, self.P, self.H
        # hillside line: well above the highest crop top, gently sloped / undulating
        hill_base = max(crop_top_min - rng.uniform(0.09, 0.14) * H, self.my * 0.5 + 0.06 * H)
        und = 0.04 * H * (0.5 + 0.5 * np.sin(2 * np.pi * xx[0] / P + rng.uniform(0, 2 * np.pi)))
        hill = hill_base - und - 0.012 * H * np.abs(_smooth_noise_1d(rng, P, 40 * s))
        # distant green-grey hills behind the buildings
        far = hill - (0.05 + 0.03 * (0.5 + 0.5 * _smooth_noise_1d(rng, P, 120 * s))) * H
        far_tex = 1 + 0.05 * _smooth_noise(rng, Hc, P, 6 * s, 10 * s)
        far_col = np.asarray(_DISTANT_HILLS, np.float32) * far_tex[..., None]
        bg = np.where((yy >= far[None, :])[..., None], far_col, bg)
        # buildings standing on the hill line
        k = max(2, int(P / (150 * s)))
        x0s = np.sort(rng.uniform(0, P, k))
        for j in range(k):  # a handful of objects, static texture
            w = int(rng.uniform(40, 130) * s)
            hgt = rng.uniform(30, 80) * s
            x0 = int(x0s[j])
            cols = np.arange(x0, x0 + w) % P
            bottom = float(hill[cols].max()) + 2 * s
            top = bottom - hgt
            wall = np.asarray(_WALLS[j % len(_WALLS)], np.float32)
            roof = np.asarray(_ROOFS[int(rng.integers(len(_ROOFS)))], np.float32)
            r0, r1 = int(max(top, 0)), int(min(bottom, Hc))
            if r1 <= r0:
                continue
            block = np.broadcast_to(wall, (r1 - r0, w, 3)).copy()
            ly = np.arange(r0, r1)[:, None] - top
            lx = np.arange(w)[None, :]
            win = ((ly % (18 * s) > 6 * s) & (ly % (18 * s) < 14 * s)
                   & (lx % (16 * s) > 5 * s) & (lx % (16 * s) < 11 * s) & (ly > 14 * s))
            block[win] = _WINDOW
            block *= (1 + 0.04 * rng.standard_normal((r1 - r0, w, 1))).astype(np.float32)
            bg[r0:r1, cols] = block
            # gable roof
            rh = rng.uniform(10, 22) * s
            ry = np.arange(int(max(top - rh, 0)), int(max(top, 0)) + 1)[:, None]
            half = w / 2
            reach = (top - ry) / rh * half            # roof narrows upwards
            m = np.abs(lx - half) <= (half - reach) + 1e-6
            if ry.size:
                sub = bg[ry[:, 0]][:, cols]
                sub[m] = roof
                bg[ry[:, 0][:, None], cols[None, :]] = sub
        # ploughed hillside from the hill line down (furrows + clods)
        ang = rng.uniform(0.25, 0.6)
        furrow = np.sin(2 * np.pi * (xx * math.cos(ang) + yy * math.sin(ang) * 3) / (11 * s))
        clod = _smooth_noise(rng, Hc, P, 3 * s, 3 * s)
        patch = _smooth_noise(rng, Hc, P, 40 * s, 80 * s)
        shade = 1.0 + 0.08 * furrow + 0.08 * clod + 0.08 * patch
        soil = np.asarray(_HILL_SOIL, np.float32) * shade[..., None]
        soil = soil + (0.04 * patch)[..., None] * np.asarray((12, 2, -10), np.float32)
        bg = np.where((yy >= hill[None, :])[..., None], soil, bg)
        # red vehicle on the hillside, just below the hill line
        vx = int(rng.uniform(0, P))
        vw, vh = int(70 * s), 24 * s
        cols = np.arange(vx, vx + vw) % P
        vb = float(hill[cols].max()) + min(0.05 * H, max(2 * s, (crop_top_min - hill_base) * 0.4))
        lx = np.arange(vw)[None, :]
        ry = np.arange(int(vb - vh - 14 * s), int(vb) + 1)
        ly = ry[:, None] - (vb - vh)
        body = (ly >= 0) & (ly < vh - 5 * s)
        cab = (ly < 0) & (ly >= -14 * s) & (lx > 0.45 * vw) & (lx < 0.9 * vw)
        glass = cab & (ly >= -11 * s) & (ly <= -3 * s) & (lx > 0.5 * vw) & (lx < 0.85 * vw)
        wheel = (((lx - 0.2 * vw) ** 2 + (ly - (vh - 6 * s)) ** 2 <= (6 * s) ** 2)
                 | ((lx - 0.8 * vw) ** 2 + (ly - (vh - 6 * s)) ** 2 <= (6 * s) ** 2))
        ok = (ry >= 0) & (ry < Hc)
        sub = bg[ry[ok]][:, cols]
        for m, colr in ((body | cab, _VEHICLE_RED), (glass, _WINDOW), (wheel, _TYRE)):
            sub[m[ok]] = colr
        bg[ry[ok][:, None], cols[None, :]] = sub
        # foreground soil strip below the crop's ground row
        fore = (np.asarray(_FORE_SOIL, np.float32)
                * (1 + 0.1 * clod + 0.06 * patch)[..., None])
        g = self.ground_canvas[:P][None, :] - 3 * s
        bg = np.where((yy >= g)[..., None], fore, bg)
        return bg

    # ---- frames ----
    def render(self, start: int = 0, stop: int | None = None, *, clean: bool = False,
               return_mask: bool = False) -> SideFrames:
        stop = self.n if stop is None else min(int(stop), self.n)
        start = int(start)
        if not 0 <= start <= stop:
            raise ValueError(f"frame range [{start}, {stop}) outside [0, {self.n}]")
        m = stop - start
        H, W = self.H, self.W
        rgb = np.empty((m, H, W, 3), np.uint8)
        col_top = np.empty((m, W), np.int16)
        mask = np.empty((m, H, W), bool) if return_mask else None
        for i in range(m):
            rgb[i], col_top[i], lab = self._frame(start + i, clean)
            if mask is not None:
                mask[i] = lab
        top = col_top.astype(np.float64).mean(axis=1)
        height = (self.ground_row_px - top) * self.mm_per_px / 1000.0
        return SideFrames(rgb, top.astype(np.float32), height.astype(np.float32), col_top, mask,
                          float(self.mm_per_px), float(self.ground_row_px))

    def _draw_chaff(self, rng: np.random.Generator, canvas: np.ndarray, f: int,
                    top: np.ndarray) -> None:
        """Flying straw / chaff: small crop-coloured specks in the air above the
        crop, new positions every frame (not crop: the label ignores them)."""
        s, Wc = self.s, self.Wc
        k = int(rng.poisson(self.spec.chaff_per_frame * self.W / 960.0 * self.gust[f]))
        if k == 0:
            return
        x = rng.integers(0, Wc, k)
        y = top[x] - rng.uniform(2 * s, 0.35 * self.H, k)
        # straw bits: 5-16 px long, 3-5 px thick (near the lens), mostly lying
        length = rng.uniform(5, 16, k) * s
        thick = rng.uniform(3, 5, k) * s
        lying = rng.uniform(size=k) < 0.7
        w = np.maximum(1, np.rint(np.where(lying, length, thick))).astype(np.int64)
        h = np.maximum(1, np.rint(np.where(lying, thick, length))).astype(np.int64)
        oy, ox = np.mgrid[0:int(h.max()), 0:int(w.max())]
        keep = (oy[None] < h[:, None, None]) & (ox[None] < w[:, None, None])
        ys = (np.rint(y).astype(np.int64)[:, None, None] + oy[None])
        xs = (x[:, None, None] + ox[None])
        ok = keep & (ys >= 0) & (xs < Wc)
        bright = rng.uniform(0.9, 1.2, k).astype(np.float32)[:, None, None]
        col = (self.crop_a * np.broadcast_to(bright, keep.shape)[..., None])[ok]
        canvas[ys[ok], xs[ok]] = col

    def _frame(self, f: int, clean: bool):
        H, W, Hc, Wc, s = self.H, self.W, self.Hc, self.Wc, self.s
        sc, sb = int(self.scroll[f]), int(self.bg_scroll[f])
        top = np.rint(self.top_canvas[f] + self.profile[sc:sc + Wc]).astype(np.int32)
        y0 = int(max(top.min(), 0))
        rows = np.arange(y0, Hc, dtype=np.int32)[:, None]
        d = rows - top[None, :]
        inside = d >= 0
        if self.spec.soil_below:
            inside &= rows < self.ground_canvas[sc:sc + Wc][None, :]
        np.clip(d, 0, self.lut_a.size - 1, out=d)
        lum = self.lum[y0:, sc:sc + Wc]
        fac = self.hole[y0:, sc:sc + Wc] * self.lut_b[d]
        np.subtract(self.lut_a[d], fac, out=fac)
        fac *= lum
        mix = self.mix[y0:, sc:sc + Wc] + self.lut_m[d]
        canvas = self.bg[:, sb:sb + Wc].astype(np.float32)
        band = canvas[y0:]
        for c in range(3):
            val = mix * self.crop_d[c]
            val += self.crop_a[c]
            val *= fac
            np.copyto(band[..., c], val, where=inside)
        label = np.zeros((Hc, Wc), np.float32)
        label[y0:] = inside
        rng = None if clean else np.random.default_rng([self.seed, _S_FRAME, f])
        if rng is not None:
            self._draw_chaff(rng, canvas, f, top)
        # roll about the frame centre + vertical shake (dst -> src map)
        th = float(self.roll[f])
        ct, st = math.cos(th), math.sin(th)
        cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
        A = np.array([[ct, -st, self.mx + cx - ct * cx + st * cy],
                      [st, ct, self.my + cy + float(self.jitter[f]) - st * cx - ct * cy]])
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        frame = cv2.warpAffine(canvas, A, (W, H), flags=flags, borderMode=cv2.BORDER_REFLECT)
        lab = cv2.warpAffine(label, A, (W, H), flags=flags, borderMode=cv2.BORDER_REFLECT) >= 0.5
        has = lab.any(axis=0)
        if not has.all():  # pragma: no cover - excluded by the height range check
            raise RuntimeError(f"frame {f}: a column has no crop")
        col_top = np.argmax(lab, axis=0).astype(np.int16)
        if col_top.min() == 0:  # pragma: no cover - excluded by the height range check
            raise RuntimeError(f"frame {f}: the crop reaches the top edge")
        frame *= self.vignette * np.float32(self.gain[f])
        if rng is not None:
            k = max(1, int(round(_BLUR_PX * s * (0.5 + rng.uniform()))))
            if k > 1:
                frame = cv2.blur(frame, (k, 1))
            o = int(rng.integers(0, self.noise_pool.size - H * W * 3 + 1))
            noise = self.noise_pool[o:o + H * W * 3].reshape(H, W, 3) * np.float32(
                rng.choice((-1.0, 1.0)))
            sig = frame * np.float32(_NOISE_B)
            sig += np.float32(_NOISE_A)
            noise *= sig
            frame += noise
        np.maximum(frame, 0, out=frame)
        out = cv2.convertScaleAbs(frame)
        if rng is not None:
            ok, enc = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR),
                                   [cv2.IMWRITE_JPEG_QUALITY, int(self.jpeg_q[f])])
            out = cv2.cvtColor(cv2.imdecode(enc, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        return out, col_top, lab


def render_side_frames(scene: "str | PassSpec", plot_index: np.ndarray, plot_height_m: np.ndarray, *,
                       seed: int, frame_shape=(540, 960), start: int = 0,
                       stop: int | None = None, clean: bool = False,
                       return_mask: bool = False) -> SideFrames:
    """Renders frames ``[start, stop)`` of a synthetic side_rgb session (pure).

    The same frames, bit for bit, as :func:`write_side_session` stores for the
    same arguments.

    Args:
      scene: one of :data:`SCENES`, or a random pass (:class:`PassSpec`, whose
        frame shape and calibration then replace ``frame_shape`` and the scene's).
      plot_index: (N,) int, the whole session's plot row per frame (``-1``: headland).
      plot_height_m: (P,) float, crop height per plot row.
      seed: random seed.
      frame_shape: (H, W) of the frames.
      start, stop: frame range (``stop`` defaults to N).
      clean: no chaff, motion blur, sensor noise or JPEG round trip (same
        geometry, exposure and vignetting).
      return_mask: also return the (n, H, W) bool crop label.
    Returns:
      :class:`SideFrames`.
    Raises:
      ValueError: unknown scene, bad shapes, or heights the scene cannot show
        (:func:`height_range_m`).
    """
    r = _SideRenderer(scene, plot_index, plot_height_m, seed=seed, frame_shape=frame_shape)
    return r.render(start, stop, clean=clean, return_mask=return_mask)


def write_side_session(f: h5py.File, name: str, *, scene: "str | PassSpec", plot_index: np.ndarray,
                       plot_height_m: np.ndarray, seed: int, date: str,
                       frame_shape=(540, 960), compression: str | None = "lzf") -> None:
    """Renders and writes ``/sessions/<name>`` (side_rgb) with truth, in chunks.

    Writes ``rgb`` (N, H, W, 3) uint8, attrs ``mm_per_px`` / ``ground_row_px``
    (:func:`scene_calibration`), ``plot_index`` and ``truth/top_row_px``,
    ``truth/height_m`` (N,) float32. Memory is bounded by the chunk
    (:data:`FRAMES_PER_CHUNK_540` frames at 540x960, fewer for larger frames)
    plus the session's static textures.

    Args:
      f: a season file open for writing, with its root written
        (:func:`cropheight_jax.io.season_writer.write_root`).
      name: session name.
      scene, plot_index, plot_height_m, seed, frame_shape: as
        :func:`render_side_frames`.
      date: ISO 8601 date.
      compression: filter of the frame dataset (see ``season_writer``).
    """
    pi = np.asarray(plot_index)
    r = _SideRenderer(scene, pi, plot_height_m, seed=seed, frame_shape=frame_shape)
    ds = create_session(f, name, modality="side_rgb", date=date, n_frames=r.n,
                        frame_shape=(r.H, r.W, 3), plot_index=pi.astype(np.int32),
                        calibration={"mm_per_px": r.mm_per_px, "ground_row_px": r.ground_row_px},
                        compression=compression)
    chunk = max(1, int(FRAMES_PER_CHUNK_540 * (540 * 960) / (r.H * r.W)))
    top = np.empty(r.n, np.float32)
    height = np.empty(r.n, np.float32)
    for a in range(0, r.n, chunk):
        b = min(a + chunk, r.n)
        out = r.render(a, b)
        ds[a:b] = out.rgb
        top[a:b] = out.top_row_px
        height[a:b] = out.height_m
    write_truth(f, name, {"top_row_px": top, "height_m": height})


def pass_plot_index(n_plots: int, frames_per_plot: int, headland: int = 2) -> np.ndarray:
    """Plot of each frame of a random pass: headland (-1), the plots in order, headland."""
    return np.concatenate([np.full(headland, -1), np.repeat(np.arange(n_plots), frames_per_plot),
                           np.full(headland, -1)]).astype(np.int32)


def render_pass(spec: PassSpec, *, seed: int, frames_per_plot: int = 24,
                headland: int = 2) -> tuple[SideFrames, np.ndarray]:
    """All frames of a random pass: ``(frames, plot_index (N,) int32)``.

    Args:
      spec: from :func:`random_pass`.
      seed: seed of the rendering (textures, motion, noise).
      frames_per_plot: frames of each plot.
      headland: frames of no plot (-1) before and after the plots.
    """
    pi = pass_plot_index(len(spec.plot_height_m), frames_per_plot, headland)
    return render_side_frames(spec, pi, np.asarray(spec.plot_height_m), seed=seed), pi
