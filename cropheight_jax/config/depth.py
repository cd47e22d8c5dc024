"""Top-down depth method parameters (seed method 2).

A down-pointing stereo depth camera on a mast looks at the crop row next to the
robot; each frame becomes a height contour along the row (Jin, Kohavi, Ji &
Zakhor, "Top Down Approach to Height Histogram Estimation of Biomass Sorghum in
the Field", IS&T Electronic Imaging 2018, "the paper" below). Method 1 takes the
peaks of every frame's contour; method 2 registers consecutive contours into one
global contour per plot and takes its peaks (one per plant).

Defaults are the paper's values where the paper gives one, and otherwise derive
from the field's physical layout (row spacing, plant spacing); metric
parameters (``*_m``) hold for any camera distance. Each field is documented
below it; why each default is what it is: ``docs/depth_method.md``.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Literal

FrontRow = Literal["session", "mode", "radial", "none"]
Grid = Literal["metric", "columns"]
Estimator = Literal["clusters", "global"]
Strip = Literal["travel", "full"]
PlotMean = Literal["censored", "seen"]
FramesMean = Literal["censored", "samples"]
GroundPlane = Literal["calibration", "fitted", "auto"]
DepthNoise = Literal["auto", "estimate", "config"]

#: Largest edge fattening (px) a config or a session's ``edge_fattening_px`` may give.
EDGE_FATTENING_MAX_PX = 16


def _odd_samples(length_m: float, step_m: float) -> int:
    """The odd number of samples nearest to ``length_m / step_m`` (at least 1)."""
    n = int(round(length_m / step_m))
    if n % 2 == 0:
        n += 1 if length_m / step_m >= n else -1
    return max(n, 1)


@dataclass(frozen=True)
class DepthConfig:
    """Parameters of the top-down depth method (``[depth]``).

    Design and how the defaults were chosen: ``docs/depth_method.md``; measurements:
    ``docs/measurements.md``.
    """
    row_spacing_m: float = 0.75
    """Distance between crop rows (m), > 0. Sets the front-row band. Default: the paper's
    field."""
    plant_spacing_m: float = 0.06
    """Nominal (seeding) distance between plants along a row (m), > 0. Sets the plant
    clusters and the hidden-plant and gap rules (the per-plot estimators); it is not
    estimated from the data (a plot's top profile does not tell it reliably): a depth
    session's ``plant_spacing_m`` attribute, where the file has one, replaces it for that
    session. Default: biomass sorghum, ~6 cm; set your trial's."""
    front_row: FrontRow = "session"
    """How the front (measured) row's distance Z is found: "session" (one row per
    session from ``row_sample_frames`` sampled frames, the nearest mode of their pooled Z
    histogram (``row_min_prominence``) or the mode nearest the session's ``row_distance_m``
    attribute,
    followed within ``row_track_m`` and refined per frame within ``row_refine_m``;
    without a session estimate it acts as "mode"), "mode" (per frame, the nearest dense
    mode of the Z histogram of above-ground pixels), "radial" (the paper: mean Z of the
    per-column argmin of Z^2 + (h - Y)^2) or "none" (no filter, every pixel counts).
    Where each rule fails: docs/depth_method.md."""
    row_sample_frames: int = 64
    """Frames sampled evenly over a session for its row (front_row = "session"), >= 1."""
    row_track_m: float = 0.15
    """How far (m) the followed row may move from the session's row, >= 0."""
    row_refine_m: float = 0.05
    """How far (m) a frame's band centre may move from the followed row (to its own
    nearest histogram mode within that distance), >= 0."""
    estimate_row_spacing: bool = True
    """Narrow the band to the spacing between the session's first two rows when their
    pooled histogram shows them closer than ``row_spacing_m``."""
    band_near_frac: float = 0.5
    """Band kept towards the camera from the front row's Z, fraction of
    ``row_spacing_m`` (> 0). Default: up to the middle of the inter-row."""
    band_far_frac: float = 0.25
    """Band kept away from the camera from the front row's Z, fraction of
    ``row_spacing_m`` (> 0). Default: an asymmetric band that stops short of the row
    behind's leaves; 0.5 with band_near_frac 0.5 is the paper's symmetric band."""
    row_line_half_m: float = 0.0
    """Half-width (m, each side, >= 0) of a second, narrow band around the front row's
    plant line (the median Z of the highest half of the band's column tops) that replaces
    the band above. 0 = off (default)."""
    depth_smooth_radius: int = 2
    """Half-length (pixels, >= 0) of the separable edge-aware mean applied to depth before
    the contour (2 = 5 + 5 taps). 0 = off (the paper)."""
    edge_fattening_px: int = 0
    """The depth sensor's edge fattening (px of the frame, 0 to
    :data:`EDGE_FATTENING_MAX_PX`): a window-based stereo
    matcher grows every surface in front of a farther one by about this many pixels, so
    plants read taller by as many pixels. The step drops the pixels within this many
    pixels of a farther surface (``kernels.geometry.fattened_rim``) before anything else.
    0 = none (the default: a sensor whose depth is not fattened, or unknown). A depth
    session's ``edge_fattening_px`` attribute, where the file has one, replaces it for that
    session."""
    depth_smooth_k_sigma: float = 3.0
    """The edge-aware mean only averages neighbours within this many depth-noise sigma of
    the centre's depth (> 0)."""
    stereo_baseline_m: float = 0.05
    """Stereo baseline of the camera (m, > 0). With ``disparity_noise_px`` it gives the
    depth noise sigma(z) = z^2 disparity_noise_px / (fx baseline). Default: RealSense
    D435-class."""
    disparity_noise_px: float = 0.08
    """RMS sub-pixel disparity error (pixels, > 0). Default: typical of active stereo
    matching."""
    depth_noise: DepthNoise = "auto"
    """Depth noise sigma(z) = noise_1m z^2 the edge-aware mean (``depth_smooth_k_sigma``),
    the row histograms and the ground check scale with: "auto" (the stereo model
    ``disparity_noise_px`` / (fx ``stereo_baseline_m``), raised to the session's estimate
    where the sensor is noisier, ``pipelines.depth_row.session_noise``: a sensor's noise
    depends on its model, its settings and the light), "estimate" (the estimate, also
    where it is below the model) or "config" (the model only, the rule before).
    Measured: docs/measurements.md, eighth round."""
    depth_noise_lag_px: int = 2
    """Pixel lag of the second difference of inverse depth the noise is estimated from
    (``kernels.geometry.depth_noise_1m``; >= 1)."""
    ground_plane: GroundPlane = "calibration"
    """The ground that heights are measured above: "calibration" (the plane the session's
    ``mast_height_m`` and ``camera_pitch_deg`` give, as the paper; the engine checks it
    against the ground fitted to the session's frames, the ``ground_offset`` flag),
    "fitted" (the fitted plane's pitch and mast height replace the attributes wherever a
    plane is found) or "auto" (the fitted plane where the calibration's ground lies
    farther than the ``ground_offset`` limit off it at the measured row,
    ``qa.depth_ground_offset_limit_m``). The plots of a session
    measured on the fitted plane keep the ``ground_offset`` flag (the file and the frames
    disagree: check both); run.json's ``ground_check.ground_plane`` says which was used.
    Default: the calibration (where the ground is covered, a fit may find another plane)."""
    ground_clearance_m: float = 0.1
    """Pixels at or below this height (m, >= 0) count as ground and stay out of the Z
    histogram."""
    ground_search_m: float = 0.15
    """The step looks for the ground each frame sees in its front-row band within this
    (m, > 0) of the ground plane (``kernels.geometry.ground_level``; frames.h5's
    ``ground_level_m``): the ground under a row stands off the plane the vehicle rides on
    by beds, furrows and the field's undulation."""
    ground_half_width_m: float = 0.3
    """The step looks for that ground within this (m, > 0) of the camera along X: the
    ground under the plants the frame measures (its view of the row spans metres)."""
    local_ground: bool = True
    """Heights above the ground seen near the row (each frame's ``ground_level_m``,
    smoothed along the plot over ``local_ground_window_m``;
    ``pipelines.depth_plots.local_ground``) instead of above the session's ground plane
    alone. See docs/depth_method.md ("The ground under the row")."""
    local_ground_window_m: float = 0.3
    """Length of row (m, > 0) the local ground is the median over (frames by their travel)."""
    local_ground_deadband_m: float = 0.0
    """The local ground is moved this much (m, >= 0) towards the plane (levels within it
    count as the plane), for ground the level cannot tell from the plane (the crests of
    the clods an oblique camera sees read a few mm high). Default 0: docs/depth_method.md
    ("The ground under the row")."""
    local_ground_min_pixels: int = 10
    """A frame sees the ground when its level took at least this many pixels (>= 1; the
    step counts every ``pipelines.depth.GROUND_STRIDE``-th row and column)."""
    mode_bin_m: float = 0.05
    """Bin width of the Z histogram (m, > 0; max_range_m / mode_bin_m <= 4096)."""
    mode_smooth_bins: int = 2
    """Half-width of the triangular smoothing of the Z histogram (bins, >= 0)."""
    mode_min_frac: float = 0.05
    """A histogram mode counts as a row when it has at least this fraction of the highest
    mode, in (0, 1]."""
    mode_min_prominence: float = 0.5
    """A histogram mode counts as a row when its prominence is at least this fraction of
    its height, in [0, 1]."""
    row_min_prominence: float = 0.1
    """The same for the session's row (``front_row = "session"``): the nearest mode of the
    histogram pooled over the sampled frames whose prominence is at least this fraction
    of its height is the measured row, in [0, 1]; the rows behind it (the row spacing)
    keep ``mode_min_prominence``. Lower: a short row before tall rows at a narrow spacing
    is a weak mode on their flank (docs/depth_method.md, "Which row is measured")."""
    row_min_rise_m: float = 0.03
    """The session's row (``front_row = "session"``) is no mode of which fewer than half the
    pixels stand this much (m, >= 0; 0: no test) above ``ground_clearance_m`` and whose
    other pixels are spread along Z (``pipelines.depth_row.SOIL_MAX_CONCENTRATION``): soil
    that a field's relief, a bed or a ridge lifts over the clearance makes a broad plateau
    of pixels just above it, whose noise has modes nearer than the row; where every mode
    is such, the nearest is taken (docs/depth_method.md, "Which row is measured")."""
    mode_stride: int = 4
    """Pixel sub-sampling step of the Z histogram (>= 1; 4 = 1/16 of the pixels)."""
    max_range_m: float = 6.0
    """Farthest horizontal distance Z binned in the histogram (m, > 0)."""
    grid: Grid = "metric"
    """Contour sampling: "metric" (resampled onto a fixed grid along X, ``grid_step_m``
    x ``grid_size``, so windows and shifts are in metres for any camera distance) or
    "columns" (one sample per image column, the paper; the ``*_size``, ``*_px`` and
    ``peak_half_window`` windows apply)."""
    grid_step_m: float = 0.005
    """Metric grid step (m, > 0). Default: about a column's footprint at 2 m."""
    grid_size: int = 1024
    """Metric grid length K (samples; >= 3 peak windows). Default: +-2.56 m around the
    camera."""
    grid_max_span: int = 4
    """Most metric grid samples one image column may cover (>= 1)."""
    median_size: int = 11
    """Median filter length (samples, odd >= 1), columns grid. Default: the paper."""
    hamming_size: int = 11
    """Hamming smoothing length (samples, odd >= 1), columns grid."""
    peak_half_window: int = 20
    """Peak half-window L (samples, >= 1), columns grid. Default: the paper."""
    median_m: float = 0.025
    """Median filter length on the metric grid (m, > 0; rounded to an odd sample count).
    Removes spikes up to ~1 cm wide and keeps a panicle's top (~5 cm wide)."""
    hamming_m: float = 0.025
    """Hamming smoothing length on the metric grid (m, > 0; rounded to an odd sample
    count)."""
    peak_half_window_m: float = 0.01
    """Peak half-window L on the metric grid (m, > 0): a plant's apex must dominate +-L.
    Default: the gap between neighbouring panicles, so plants 6 cm apart stay separate
    peaks."""
    peak_plateaus: bool = True
    """A flat top (equal samples, e.g. of mm-quantised depth) counts as one peak at its
    first sample. False = the paper's strict rule (strictly larger than all 2L
    neighbours)."""
    max_peaks: int = 128
    """P, peaks reported per frame (>= 1; NaN-padded)."""
    frame_strip: Strip = "travel"
    """Which peaks of a frame the frames method reports: "travel" (those within half the
    travel from the previous frame of the camera, so each stretch of row belongs to the
    frame whose camera is nearest; a frame with no previous frame reports none) or "full"
    (every peak of the contour, the paper)."""
    frames_mean: FramesMean = "censored"
    """Plot mean of the frames method (the ``frames`` rows' ``mean_m``): "censored" (the
    censored-normal maximum-likelihood mean of the peaks, placed at their registered
    positions, and of the plants inferred hidden between them with the ``hidden_plants``
    gap rule, each bounded above by the median-filtered contour near it; meant for the
    metric grid) or "samples" (the mean of the peak heights, the paper; use it with grid =
    "columns"). The peak heights stay the method's samples (histogram, median,
    percentiles) either way."""
    reg_max_shift_m: float = 0.25
    """Largest shift searched between consecutive frames (m, > 0). Default: 1.5 m/s at 6
    Hz."""
    reg_baseline_m: float = 0.0
    """Long-baseline registration (m, >= 0; at most ``reg_max_shift_m``): in a run of frames
    whose median travel is at most half of it, each frame is also registered against the
    frame about this far on (0.15 m was tried), and the run's camera offsets are the
    least-squares fit of both sets of shifts (a slow pass chains many small shifts, whose
    errors add up: a plant seen by a hundred frames may be smeared over centimetres).
    Default 0: the consecutive shifts only (the paper; on the tuning rigs with their
    speeds drawn the long baseline cost a little, see ``docs/depth_method.md``). The
    metric grid only (``grid = "columns"`` keeps the chain)."""
    reg_middle_half_m: float = 0.5
    """Half-width of the contour's middle range compared between frames (m, > 0)."""
    reg_max_shift_px: int = 60
    """Largest shift searched between consecutive frames (samples, >= 1), columns grid."""
    reg_middle_frac: float = 0.5
    """Half-width of the compared middle range, fraction of K, in (0, 1]; columns grid."""
    reg_min_overlap: float = 0.5
    """Fraction of the middle range that must be finite in both contours for a shift to
    count (masked L1), in (0, 1]."""
    registered_estimator: Estimator = "clusters"
    """Estimator of the registered method: "clusters" (the peaks of all frames at their
    registered positions, clustered: one cluster = one plant, height = the cluster's
    median) or "global" (the paper: peaks of the global contour, overlaps averaged)."""
    hidden_plants: bool = True
    """Count the plants hidden in the height profile: a gap d between consecutive
    registered plants holds round(d / plant_spacing_m) - 1 of them, each end of the run's
    stretch of row round(d / plant_spacing_m - 1/2). They count in ``plant_count``; their
    heights are unknown and stay out of ``plant_height_m`` (see registered_mean)."""
    hidden_min_frac: float = 0.88
    """A plant inferred hidden in a gap (hidden_plants, frames_mean = "censored") is kept
    only where the contour's median right over it (within a quarter plant spacing) reaches
    this fraction of the median height of the plants seen; lower, the contour dips between
    the neighbours' panicles and the gap is empty row (a missing plant). In [0, 1); 0 keeps
    every gap's plants. Chosen on the random rigs' tuning seeds (docs/measurements.md)."""
    registered_mean: PlotMean = "censored"
    """Plot mean of the registered method (``RegisteredPlot.mean_height_m``): "censored"
    (maximum-likelihood normal mean of the registered plants' heights with the hidden
    plants as right-censored observations, each bounded above by the global contour's
    maximum within half a plant spacing; needs hidden_plants, else it is the seen plants'
    mean; all runs of frames of a plot are fitted together,
    ``pipelines.depth.registered_plot_mean``) or "seen" (the mean of
    ``plant_height_m``)."""
    reg_peak_frac: float = 0.25
    """Half-window of the registered method's per-frame peaks as a fraction of
    ``plant_spacing_m`` (in [0, 0.5); metric grid), where wider than
    ``peak_half_window_m``: a peak must dominate this much of the row on either side, so
    a flat stretch of leaves (noise bumps every centimetre) does not outnumber a plant's
    apex beside it. 0: ``peak_half_window_m`` only. Default: chosen on tuning seeds
    900-963 among 0.2-0.4 (``docs/measurements.md``, eleventh round)."""
    cluster_radius_frac: float = 0.5
    """A peak joins a cluster within this fraction of ``plant_spacing_m`` of its centre
    (> 0)."""
    cluster_min_support: float = 0.1
    """A cluster is a plant when at least this fraction of the frames that saw its
    position have a peak in it, in [0, 1]."""
    outlier_z: float = 3.5
    """Plants of a plot whose modified z-score 0.6745 |h - median| / MAD exceeds this are
    dropped as foreign (leaves of a neighbouring plot over its ends); the frames method
    applies the same rule per frame against the peaks of the frame's last
    ``outlier_window_m`` of its own plot. >= 0; 0 = keep all. Default: Iglewicz &
    Hoaglin's outlier rule."""
    frames_plot_outliers: bool = True
    """The frames method also drops a run's peaks that are outliers (``outlier_z``) against
    the same run's plants by the registered method before its plot mean: a peak a frame's
    own window could not judge (fewer than ``outlier_min_ref`` peaks there), such as the
    ground seen through a gap or a neighbouring plot's plant. False: per frame only (the
    rule before 2026-12-22)."""
    outlier_window_m: float = 0.5
    """Length of row (m, > 0) of the frames method's outlier reference."""
    outlier_min_ref: int = 3
    """Fewest heights for the outlier rule to apply (a plot's plants in the registered
    method, the reference peaks in the frames method), >= 1."""
    outlier_mad_floor: float = 0.02
    """Lower bound of the MAD in the outlier rule, fraction of the median (>= 0), in both
    methods."""
    gap_low_z: float = 1.0
    """A run of a plot's plants (registered method) or peaks (frames method, for its
    mean) spanning two plant spacings or more, all lower than the plants' level (the
    median of the upper half of the heights) by more than this many scales of the heights
    above the median and by 10 % of it, is an empty stretch of row with leaves
    arching over it: its heights are dropped and no hidden plant is inferred there
    (``pipelines.depth_plots.leaf_gaps``). >= 0; 0 = off."""
    leaf_off_line_m: float = 0.03
    """A plant of the registered method whose top (the median robot-frame Z of its
    peaks' highest pixels) stands more than this far (m; at least ``leaf_off_line_frac``
    of the plot's median plant height) off the plot's row line (the median Z of its
    plants' tops) is a leaf arching over an empty stretch of row, not a plant (a
    panicle stands over its stalk): it is dropped, its stretch of row (a plant spacing)
    is a gap in both methods, and it counts as a low height in ``gap_low_z``'s runs
    (``pipelines.depth_plots.leaf_tops``). >= 0; 0 = off. Default chosen on the random
    rigs' tuning seeds 900-963 (docs/measurements.md, seventh round)."""
    leaf_off_line_frac: float = 0.2
    """The leaf test's distance is at least this fraction of the plot's median plant
    height (a stalk's lean and a leaf's reach grow with the plant), >= 0."""
    leaf_off_line_sides: int = 2
    """2: tops off the row line on either side are leaves (behind it, a leaf seen
    through a gap); 1: only those in front of it (towards the camera)."""
    leaf_as: str = "gap"
    """What a leaf's stretch of row is: "gap" (empty row, no hidden plant there) or
    "hidden" (outside a run of ``gap_low_z``, the hidden-plant rule decides,
    ``hidden_min_frac``: a plant may stand under the leaf; on the tuning seeds a better
    count, worse means)."""

    def __post_init__(self):
        def need(cond, msg):
            if not cond:
                raise ValueError(msg)
        need(self.ground_plane in ("calibration", "fitted", "auto"),
             "ground_plane must be 'calibration', 'fitted' or 'auto', "
             f"got {self.ground_plane!r}")
        need(self.depth_noise in ("auto", "estimate", "config"),
             f"depth_noise must be 'auto', 'estimate' or 'config', got {self.depth_noise!r}")
        need(self.depth_noise_lag_px >= 1, "depth_noise_lag_px must be >= 1")
        need(self.front_row in ("session", "mode", "radial", "none"),
             f"front_row must be 'session', 'mode', 'radial' or 'none', got {self.front_row!r}")
        need(self.row_sample_frames >= 1, "row_sample_frames must be >= 1")
        need(self.row_track_m >= 0 and self.row_refine_m >= 0,
             "row_track_m and row_refine_m must be >= 0")
        need(isinstance(self.estimate_row_spacing, bool), "estimate_row_spacing must be a bool")
        need(0 <= self.hidden_min_frac < 1, "hidden_min_frac must be in [0, 1)")
        need(self.grid in ("metric", "columns"),
             f"grid must be 'metric' or 'columns', got {self.grid!r}")
        need(self.registered_estimator in ("clusters", "global"),
             "registered_estimator must be 'clusters' or 'global', "
             f"got {self.registered_estimator!r}")
        need(self.registered_mean in ("censored", "seen"),
             f"registered_mean must be 'censored' or 'seen', got {self.registered_mean!r}")
        need(isinstance(self.hidden_plants, bool),
             f"hidden_plants must be a bool, got {self.hidden_plants!r}")
        need(self.frames_mean in ("censored", "samples"),
             f"frames_mean must be 'censored' or 'samples', got {self.frames_mean!r}")
        need(self.frame_strip in ("travel", "full"),
             f"frame_strip must be 'travel' or 'full', got {self.frame_strip!r}")
        for name in ("row_spacing_m", "plant_spacing_m", "band_near_frac", "band_far_frac",
                     "mode_bin_m", "max_range_m", "grid_step_m", "median_m", "hamming_m",
                     "peak_half_window_m", "reg_max_shift_m", "reg_middle_half_m",
                     "cluster_radius_frac"):
            need(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)!r}")
        need(self.depth_smooth_radius >= 0, "depth_smooth_radius must be >= 0")
        need(isinstance(self.edge_fattening_px, int) and not isinstance(self.edge_fattening_px, bool)
             and 0 <= self.edge_fattening_px <= EDGE_FATTENING_MAX_PX,
             f"edge_fattening_px must be an integer in [0, {EDGE_FATTENING_MAX_PX}], "
             f"got {self.edge_fattening_px!r}")
        need(self.row_line_half_m >= 0, "row_line_half_m must be >= 0")
        for name in ("depth_smooth_k_sigma", "stereo_baseline_m", "disparity_noise_px"):
            need(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)!r}")
        need(self.outlier_z >= 0, "outlier_z must be >= 0")
        need(self.outlier_window_m > 0, "outlier_window_m must be > 0")
        need(self.outlier_min_ref >= 1, "outlier_min_ref must be >= 1")
        need(self.outlier_mad_floor >= 0, "outlier_mad_floor must be >= 0")
        need(self.gap_low_z >= 0, "gap_low_z must be >= 0")
        need(self.leaf_off_line_m >= 0, "leaf_off_line_m must be >= 0")
        need(self.leaf_off_line_sides in (1, 2), "leaf_off_line_sides must be 1 or 2")
        need(self.leaf_off_line_frac >= 0, "leaf_off_line_frac must be >= 0")
        need(self.leaf_as in ("gap", "hidden"), "leaf_as must be 'gap' or 'hidden'")
        need(self.ground_clearance_m >= 0, "ground_clearance_m must be >= 0")
        need(self.row_min_rise_m >= 0, "row_min_rise_m must be >= 0")
        need(self.ground_search_m > 0, "ground_search_m must be > 0")
        need(self.ground_half_width_m > 0, "ground_half_width_m must be > 0")
        need(isinstance(self.local_ground, bool), "local_ground must be true or false")
        need(self.local_ground_window_m > 0, "local_ground_window_m must be > 0")
        need(self.local_ground_deadband_m >= 0, "local_ground_deadband_m must be >= 0")
        need(self.local_ground_min_pixels >= 1, "local_ground_min_pixels must be >= 1")
        need(0 < self.mode_min_frac <= 1, "mode_min_frac must be in (0, 1]")
        need(0 <= self.mode_min_prominence <= 1, "mode_min_prominence must be in [0, 1]")
        need(0 <= self.row_min_prominence <= 1, "row_min_prominence must be in [0, 1]")
        need(0 < self.reg_middle_frac <= 1, "reg_middle_frac must be in (0, 1]")
        need(0 < self.reg_min_overlap <= 1, "reg_min_overlap must be in (0, 1]")
        need(0 <= self.reg_baseline_m <= self.reg_max_shift_m,
             "reg_baseline_m must be in [0, reg_max_shift_m]")
        need(0 <= self.cluster_min_support <= 1, "cluster_min_support must be in [0, 1]")
        need(0 <= self.reg_peak_frac < 0.5, "reg_peak_frac must be in [0, 0.5)")
        need(self.mode_smooth_bins >= 0, "mode_smooth_bins must be >= 0")
        for name in ("mode_stride", "grid_size", "grid_max_span", "peak_half_window",
                     "max_peaks", "reg_max_shift_px"):
            need(getattr(self, name) >= 1, f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("median_size", "hamming_size"):
            v = getattr(self, name)
            need(v >= 1 and v % 2 == 1, f"{name} must be a positive odd integer, got {v!r}")
        need(self.max_range_m / self.mode_bin_m <= 4096, "max_range_m / mode_bin_m must be <= 4096")
        need(self.grid_size >= 3 * self.samples("peak"), "grid_size is too small for the windows")

    # ---- derived sample counts (static) -------------------------------------------------
    def samples(self, what: str) -> int:
        """Window lengths in samples of the active grid.

        Args:
          what: ``"median"``, ``"hamming"`` (odd lengths), ``"peak"`` (L),
            ``"max_shift"`` (S) or ``"middle_half"``.
        """
        if self.grid == "columns":
            return {"median": self.median_size, "hamming": self.hamming_size,
                    "peak": self.peak_half_window, "max_shift": self.reg_max_shift_px,
                    "middle_half": None}[what]
        step = self.grid_step_m
        if what == "median":
            return _odd_samples(self.median_m, step)
        if what == "hamming":
            return _odd_samples(self.hamming_m, step)
        if what == "peak":
            return max(int(round(self.peak_half_window_m / step)), 1)
        if what == "max_shift":
            return max(int(round(self.reg_max_shift_m / step)), 1)
        if what == "middle_half":
            return max(int(round(self.reg_middle_half_m / step)), 1)
        raise ValueError(f"unknown window {what!r}")

    @property
    def band_near_m(self) -> float:
        """Front-row band towards the camera (m)."""
        return self.band_near_frac * self.row_spacing_m

    @property
    def band_far_m(self) -> float:
        """Front-row band away from the camera (m)."""
        return self.band_far_frac * self.row_spacing_m


#: The :class:`DepthConfig` fields only the per-plot estimators read (registration,
#: clusters, gaps, hidden plants, plot means: ``pipelines.depth_plots``); the jitted
#: per-frame step and the session's row, noise and ground estimates do not. A finished
#: run's ``frames.h5`` therefore serves any config that differs from the run's in these
#: fields (and ``[qa]``) alone: :func:`cropheight_jax.bench.accuracy.replot_random_rigs`.
#: ``tests/bench/test_replot.py`` changes them all and checks the step's outputs stay.
PLOT_STAGE_FIELDS: tuple[str, ...] = (
    "plant_spacing_m", "frames_mean", "frames_plot_outliers", "reg_baseline_m",
    "registered_estimator", "registered_mean", "hidden_plants", "hidden_min_frac",
    "reg_peak_frac", "cluster_radius_frac", "cluster_min_support", "gap_low_z",
    "leaf_off_line_m", "leaf_off_line_frac", "leaf_off_line_sides", "leaf_as",
    "local_ground", "local_ground_window_m", "local_ground_min_pixels",
    "local_ground_deadband_m")


@functools.lru_cache(maxsize=64)
def step_config(cfg: DepthConfig) -> DepthConfig:
    """The config the per-frame step is compiled for: ``cfg`` with every
    :data:`PLOT_STAGE_FIELDS` field at its default.

    Two configs that differ only in per-plot fields give the same step config, so the
    jitted step (``pipelines.depth.process_batch``) and the session's row histograms are
    traced and compiled once for both (a sweep of per-plot options, or a notebook that
    changes ``registered_mean``, does not recompile them).

    Args:
      cfg: any valid :class:`DepthConfig`.

    Returns:
      A :class:`DepthConfig` equal to ``cfg`` outside :data:`PLOT_STAGE_FIELDS`.
    """
    base = DepthConfig()
    return dataclasses.replace(cfg, **{f: getattr(base, f) for f in PLOT_STAGE_FIELDS})
