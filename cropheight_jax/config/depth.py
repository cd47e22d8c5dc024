"""Top-down depth method parameters (seed method 2).

A down-pointing stereo depth camera on a mast looks at the crop row next to the
robot; each frame becomes a height contour along the row (Jin, Kohavi, Ji &
Zakhor, "Top Down Approach to Height Histogram Estimation of Biomass Sorghum in
the Field", IS&T Electronic Imaging 2018, "the paper" below). Method 1 takes the
peaks of every frame's contour; method 2 registers consecutive contours into one
global contour per plot and takes its peaks (one per plant).

Defaults are the paper's values where the paper gives one, and otherwise derive
from the field's physical layout (row spacing, plant spacing); metric
parameters (``*_m``) hold for any camera distance.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

FrontRow = Literal["session", "mode", "radial", "none"]
Grid = Literal["metric", "columns"]
Estimator = Literal["clusters", "global"]
Strip = Literal["travel", "full"]
PlotMean = Literal["censored", "seen"]
FramesMean = Literal["censored", "samples"]


def _odd_samples(length_m: float, step_m: float) -> int:
    """The odd number of samples nearest to ``length_m / step_m`` (at least 1)."""
    n = int(round(length_m / step_m))
    if n % 2 == 0:
        n += 1 if length_m / step_m >= n else -1
    return max(n, 1)


@dataclass(frozen=True)
class DepthConfig:
    """Parameters of the top-down depth method.

    Attributes:
      row_spacing_m: distance between crop rows (m). Default 0.75 (the paper's
        field). Sets the front-row band.
      plant_spacing_m: nominal distance between plants along a row (m). Default
        0.06 (biomass sorghum, ~6 cm; the paper's L = 20 columns merges such
        neighbours). Sets the metric peak window and the plant clusters.
      front_row: how the front (measured) row is found. ``"session"`` (default):
        the row is estimated once from ``row_sample_frames`` frames spread over the
        session (the nearest prominent mode of their pooled Z histogram, or the
        mode nearest the session's ``row_distance_m`` attribute when it has one),
        followed slowly along the session (within ``row_track_m``), and each
        frame's band is centred within ``row_refine_m`` of it
        (:mod:`cropheight_jax.pipelines.depth_row`): a frame's row never jumps to
        the row behind because its own plot is short or missing. Without a
        session estimate (``process_batch`` called without ``row``) it acts as
        ``"mode"``. ``"mode"``: per frame, the nearest dense mode of a histogram
        of Z over above-ground pixels (fails when the measured plot is short and
        sparse in front of a tall, dense row: the frame's mode jumps to that row).
        ``"radial"``: the
        paper's rule, the mean Z of the per-column argmin of the radial image
        ``Z^2 + (h - Y)^2`` (fails when the row behind is much taller: the closest
        pixels then lie on it). ``"none"``: no filter (every pixel counts).
      row_sample_frames: frames sampled evenly over a session for its row
        (``"session"``). Default 64.
      row_track_m: how far (m) the followed row may move from the session's row.
        Default 0.15 (a rig's distance to its row changes by centimetres; rows
        stand at least 0.5 m apart).
      row_refine_m: how far (m) a frame's band centre may move from the followed
        row (its own nearest histogram mode within that distance). Default 0.05.
      estimate_row_spacing: narrow the band to the spacing between the session's
        first two rows when their histogram shows them closer than
        ``row_spacing_m``. Default True.
      band_near_frac: band kept towards the camera from the front row's Z, as a
        fraction of ``row_spacing_m``. Default 0.5 (up to the middle of the
        inter-row, where front-row leaves end).
      band_far_frac: band kept away from the camera, as a fraction of
        ``row_spacing_m``. Default 0.25: stalks and panicles of the front row lie
        within a few cm of its line, while leaves of the row behind reach up to
        about half a spacing towards it, so the band stops well short of them
        (asymmetric band). Use 0.5 / 0.5 for the paper's symmetric band.
      row_line_half_m: if > 0, a second, narrow band (m, each side) around the
        front row's plant line replaces the band above: the line is the median
        Z of the highest half of the band's column tops (panicles stand over
        the stalks; the histogram mode lies a few cm in front of the line, on
        the near sides of the plants). Leaves of the row that reach behind or
        in front of the line then no longer hide shorter plants. Default 0.0
        (off). With 0.05 on the 8 synthetic sessions
        (``python scripts/depth_accuracy.py --set depth.row_line_half_m=0.05``,
        against the defaults, 2026-12-13): method 1 1.12 -> 1.44 %, method 2
        0.79 -> 0.88 %, count 4.71 -> 4.24 % (worst session 6.46 -> 7.37 %),
        and the per-frame step 1.28 -> 1.74 CPU-ms (a second column maximum).
      depth_smooth_radius: half-length (pixels) of the separable edge-aware mean
        applied to depth before the contour. Default 2 (5 + 5 taps): the column
        maximum of noisy heights is biased upwards by 1-2 σ of the depth noise
        (several cm for a short plant seen from 3 m); averaging cuts σ by ~5.
        0 = off (the paper).
      depth_smooth_k_sigma: the mean only averages neighbours within this many
        noise σ of the centre's depth. Default 3.
      stereo_baseline_m: stereo baseline of the camera (m). Default 0.05
        (RealSense D435-class). With ``disparity_noise_px`` it gives the depth
        noise ``σ(z) = z² disparity_noise_px / (fx baseline)``.
      disparity_noise_px: RMS sub-pixel disparity error (pixels). Default 0.08
        (typical of active stereo matching).
      ground_clearance_m: pixels at or below this height count as ground in the
        mode histogram (m). Default 0.1 (above ground roughness + depth noise).
      mode_bin_m: bin width of the Z histogram (m). Default 0.05 (row spacing / 15).
      mode_smooth_bins: triangular smoothing half-width of the histogram (bins).
        Default 2 (±0.1 m, the scale of a row's stalk line + panicles).
      mode_min_frac: a mode needs this fraction of the highest mode to count as a
        row. Default 0.05 (only stray pixels are below; a short front row can have
        a sixth of the pixels of a tall row behind it).
      mode_min_prominence: a mode needs a prominence of at least this fraction of
        its height (rows are separated by the inter-row gap; bumps of leaf clutter
        on a row's flank are not). Default 0.5.
      mode_stride: pixel sub-sampling step of the histogram. Default 4 (1/16 of
        the pixels; the mode is a statistic of ~20k pixels).
      max_range_m: farthest horizontal distance Z binned (m). Default 6.0.
      grid: contour sampling. ``"metric"`` (default): resampled onto a fixed grid
        along X (``grid_step_m``, ``grid_size``), so windows, the band and shifts
        are in metres for any camera distance. ``"columns"``: one sample per
        image column (the paper); ``contour_x_m`` then gives each column's X.
      grid_step_m: metric grid step (m). Default 0.005 (about a column's
        footprint, z / fx, at 2 m).
      grid_size: metric grid length K. Default 1024 (±2.56 m around the camera).
      grid_max_span: most grid samples one column may cover. Default 4.
      median_size: median filter length in samples, columns grid. Default 11 (paper).
      hamming_size: Hamming smoothing length in samples, columns grid. Default 11.
      peak_half_window: L in samples, columns grid. Default 20 (paper).
      median_m: median filter length on the metric grid (m). Default 0.025:
        removes spikes up to ~1 cm wide while keeping the top of a panicle
        (~5 cm wide); the paper's 11 columns of ~5 mm (5.5 cm) flatten it.
      hamming_m: Hamming smoothing length on the metric grid (m). Default 0.025
        (same reasoning).
      peak_half_window_m: L on the metric grid (m). Default 0.01: a plant's apex
        must dominate ±1 cm, the gap that remains between neighbouring panicles
        (plant spacing ~6 cm minus a panicle width ~5 cm), so neighbours stay
        separate peaks; the paper's 20 columns (~0.1 m) merge plants 6 cm apart.
      peak_plateaus: a flat top (equal samples, e.g. of mm-quantised depth)
        counts as one peak at its first sample. Default True; False = the
        paper's strict rule (strictly larger than all 2L neighbours).
      max_peaks: P, peaks reported per frame (NaN-padded). Default 128.
      frame_strip: which peaks of a frame method 1 reports. ``"travel"``
        (default): those within half the travel from the previous frame (the
        registration shift) of the camera, so each stretch of row is attributed
        to the frame whose camera is nearest and a frame's peaks belong to its
        plot even when the view spans neighbouring plots; a frame with no
        previous frame reports none. ``"full"``: every peak of the contour (the
        paper).
      frames_mean: the plot mean of method 1 (the ``frames`` rows' ``mean_m``).
        ``"censored"`` (default): a frame's peaks are the plants standing out
        of its profile, the taller ones (~0.55 peaks per plant on the
        synthetic fields), so their mean is biased upwards (+2.8 %, 8
        synthetic sessions). The peaks of a plot's frames are placed at their
        registered positions (X + the frame camera's cumulative shift); the
        plants hidden in the gaps between them are inferred with the gap rule
        of ``hidden_plants`` (``plant_spacing_m``), each bounded above by the
        median-filtered contour within half a spacing of it in the frame whose
        camera is nearest, and the plot mean is the censored-normal
        maximum-likelihood mean of the peaks and the hidden plants (as
        ``registered_mean``). Measured on the 8 synthetic sessions
        (``python scripts/depth_accuracy.py``, and with ``--set
        depth.frames_mean=samples``): mean |error| 2.84 -> 1.12 % (worst
        session 3.56 -> 1.85 %). The peak heights
        stay the method's samples (histogram, median, percentiles). Computed
        per plot from the per-frame outputs (no per-frame cost). Meant for the
        metric grid: with ``grid="columns"`` the paper's 11-column median
        flattens the apexes (the contour over a hidden plant is then no upper
        bound) and L = 20 columns keeps peaks ~10 cm apart, so few peaks face
        many hidden plants (8 synthetic sessions with ``--set depth.grid=columns``:
        15.2 % against 10.0 % for ``"samples"``, worst session 37.7 % against
        19.0 %); use ``"samples"`` there. ``"samples"``: the mean of the peak heights (the
        paper).
      reg_max_shift_m: largest shift searched between consecutive frames (m).
        Default 0.25 (robot speed 1.5 m/s at 6 Hz).
      reg_middle_half_m: half-width of the compared middle range (m). Default 0.5.
      reg_max_shift_px, reg_middle_frac: the same for the columns grid
        (samples; fraction of K). Defaults 60 and 0.5.
      reg_min_overlap: fraction of the middle range that must be finite in both
        contours for a shift to count (masked L1, robust to dropouts). Default 0.5.
      registered_estimator: estimator of the ``registered`` output.
        ``"clusters"`` (default, the most accurate on synthetic truth): the peaks
        of all frames, placed at their registered positions, are clustered (one
        cluster = one plant, height = median of the cluster). ``"global"``: the
        paper's, peaks of the global contour (overlaps averaged).
      hidden_plants: count the plants hidden in the height profile (default
        True). On the synthetic canopy only ~3/4 of the plants have their apex
        on the per-column maximum (a taller neighbour's panicle or leaves lie
        above the others at the same X), so peak counting misses ~1/4. A gap
        ``d`` between consecutive registered plants holds
        ``round(d / plant_spacing_m) - 1`` hidden plants, and the ends of the
        run's stretch of row (first camera - half a travel to the first plant,
        last plant to last camera + half a travel) hold
        ``round(d / plant_spacing_m - 1/2)`` (the first plant of a regular
        row lies half a spacing in). They are counted in ``plant_count``; their
        heights are unknown and stay out of ``plant_height_m`` (see
        ``registered_mean``). Set ``plant_spacing_m`` to the seeding spacing.
        The spacing is not estimated from the data: with a quarter of the
        plants hidden and apexes scattered by ~2 cm (sowing jitter, lean), the
        spacing of the registered plants measured 4 % s.d. per plot and gave a
        worse count (7.3 % vs 4.7 % mean error, 8 synthetic sessions, with a
        version that estimated it; that estimate is no longer an option).
      registered_mean: the plot mean of method 2 (``RegisteredPlot.mean_height_m``).
        ``"censored"`` (default): maximum-likelihood normal mean of the
        registered plants' heights together with the hidden plants
        (``hidden_plants``) as right-censored observations, each bounded
        above by the global contour's maximum within half a plant spacing of
        its inferred position (a hidden apex lies below whatever covers it).
        Taller plants hide shorter ones, so the mean of the seen plants is
        biased upwards (+1.1 % on the synthetic fields); the censored mean
        corrects most of it (needs ``hidden_plants``; without it the mean
        is that of the seen plants). ``"seen"``: the mean of ``plant_height_m``.
        The engine fits all runs of frames of a plot together
        (:func:`~cropheight_jax.pipelines.depth.registered_plot_mean`).
      cluster_radius_frac: a peak joins a cluster within this fraction of
        ``plant_spacing_m`` of its centre. Default 0.5.
      cluster_min_support: a cluster is a plant when at least this fraction of
        the frames that saw its position have a peak in it. Default 0.1
        (registered noise peaks scatter; a plant recurs at one position even when
        only a tenth of the views single it out).
      hidden_min_frac: a plant inferred hidden in a gap between the plants seen
        (``hidden_plants``, ``frames_mean="censored"``) is kept only where the
        contour over it reaches this fraction of the median height of the plants
        seen; lower, the gap is empty row (missing plants), not a plant under a
        taller neighbour: a plant hides under a neighbour's panicle, not under
        leaves. Default 0.95 (chosen on the random rigs' tuning seeds, where 0.6,
        0.8, 0.9 and 0.95 gave counts 10 / 9.6 / 8.5 / 6.9 % off); 0 keeps every
        gap's plants.
      outlier_z: plants of a plot whose modified z-score ``0.6745 |h - median| /
        MAD`` exceeds this are dropped as foreign (leaves of a taller
        neighbouring plot hanging over the plot's ends). Default 3.5 (Iglewicz &
        Hoaglin's outlier rule); 0 = keep all. Method 1 applies the same rule
        per frame against the peaks of the frame's last ``outlier_window_m`` of
        its own plot (completed ahead of the camera early in a plot).
      outlier_window_m: length of row of the method-1 reference (m). Default 0.5
        (about 8 plant spacings: enough peaks for a median, short against a plot).
      outlier_min_ref: fewest heights for the rule to apply (a plot's plants in
        method 2, the reference peaks in method 1). Default 3.
      outlier_mad_floor: lower bound of the MAD as a fraction of the median, in
        both methods. Default 0.02 (a genotype's plant heights vary by several %).
      gap_low_z: a run of a plot's plants (method 2) or peaks (method 1, for its
        mean) spanning two plant spacings or more, all lower than the median by more
        than this many scales of the heights above the median, is an empty stretch
        of row with leaves arching over it: its heights are dropped and no hidden
        plant is inferred there (:func:`~cropheight_jax.pipelines.depth_plots.leaf_gaps`).
        Default 1.0 (chosen on the random rigs' tuning seeds); 0 = off.
    """
    row_spacing_m: float = 0.75
    plant_spacing_m: float = 0.06
    front_row: FrontRow = "session"
    row_sample_frames: int = 64
    row_track_m: float = 0.15
    row_refine_m: float = 0.05
    estimate_row_spacing: bool = True
    band_near_frac: float = 0.5
    band_far_frac: float = 0.25
    row_line_half_m: float = 0.0
    depth_smooth_radius: int = 2
    depth_smooth_k_sigma: float = 3.0
    stereo_baseline_m: float = 0.05
    disparity_noise_px: float = 0.08
    ground_clearance_m: float = 0.1
    mode_bin_m: float = 0.05
    mode_smooth_bins: int = 2
    mode_min_frac: float = 0.05
    mode_min_prominence: float = 0.5
    mode_stride: int = 4
    max_range_m: float = 6.0
    grid: Grid = "metric"
    grid_step_m: float = 0.005
    grid_size: int = 1024
    grid_max_span: int = 4
    median_size: int = 11
    hamming_size: int = 11
    peak_half_window: int = 20
    median_m: float = 0.025
    hamming_m: float = 0.025
    peak_half_window_m: float = 0.01
    peak_plateaus: bool = True
    max_peaks: int = 128
    frame_strip: Strip = "travel"
    frames_mean: FramesMean = "censored"
    reg_max_shift_m: float = 0.25
    reg_middle_half_m: float = 0.5
    reg_max_shift_px: int = 60
    reg_middle_frac: float = 0.5
    reg_min_overlap: float = 0.5
    registered_estimator: Estimator = "clusters"
    hidden_plants: bool = True
    hidden_min_frac: float = 0.95
    registered_mean: PlotMean = "censored"
    cluster_radius_frac: float = 0.5
    cluster_min_support: float = 0.1
    outlier_z: float = 3.5
    outlier_window_m: float = 0.5
    outlier_min_ref: int = 3
    outlier_mad_floor: float = 0.02
    gap_low_z: float = 1.0

    def __post_init__(self):
        def need(cond, msg):
            if not cond:
                raise ValueError(msg)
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
        need(self.row_line_half_m >= 0, "row_line_half_m must be >= 0")
        for name in ("depth_smooth_k_sigma", "stereo_baseline_m", "disparity_noise_px"):
            need(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)!r}")
        need(self.outlier_z >= 0, "outlier_z must be >= 0")
        need(self.outlier_window_m > 0, "outlier_window_m must be > 0")
        need(self.outlier_min_ref >= 1, "outlier_min_ref must be >= 1")
        need(self.outlier_mad_floor >= 0, "outlier_mad_floor must be >= 0")
        need(self.gap_low_z >= 0, "gap_low_z must be >= 0")
        need(self.ground_clearance_m >= 0, "ground_clearance_m must be >= 0")
        need(0 < self.mode_min_frac <= 1, "mode_min_frac must be in (0, 1]")
        need(0 <= self.mode_min_prominence <= 1, "mode_min_prominence must be in [0, 1]")
        need(0 < self.reg_middle_frac <= 1, "reg_middle_frac must be in (0, 1]")
        need(0 < self.reg_min_overlap <= 1, "reg_min_overlap must be in (0, 1]")
        need(0 <= self.cluster_min_support <= 1, "cluster_min_support must be in [0, 1]")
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
