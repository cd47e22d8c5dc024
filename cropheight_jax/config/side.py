"""Side-view colour method parameters (seed method 1).

Wang, Wang, Xiao & Qin, "Visual measurement method of crop height based on
colour feature in harvesting robot", SN Applied Sciences 5 (2023) -- a
monocular side-view camera on a rice/wheat harvester: image pyramid, hue
segmentation in HSV with a threshold from a global scan of many frames
("fault tolerance"), inter-frame sum, grayscale, large-window mean filter,
binarisation, dilation + erosion, horizontal-edge Sobel, height line tracked
from frame to frame (ROI2). See :mod:`cropheight_jax.pipelines.side_rgb`.

Window sizes are in pixels of the pyramid level the method works at
(``pyramid_levels``), fractions are of that level's frame height.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional


@dataclass(frozen=True)
class SideConfig:
    """Parameters of the side-view colour method (``[side_rgb]``; paper defaults where it gives them).

    Design and how the defaults were chosen: ``docs/side_method.md``.
    """
    pyramid_levels: int = 1
    """Gaussian-pyramid levels applied before segmentation (5x5 Gaussian, drop even rows
    and columns; 1 turns 1080p into 540p), in [0, 4]. Rows are mapped back to full
    resolution."""
    segmentation: Literal["hue", "kmeans"] = "hue"
    """"hue" (the paper's method: a hue band with saturation and value bounds, eq. 5) or
    "kmeans" (the paper's comparison: K-means on each frame's RGB, crop = the clusters
    whose centre lies in the hue band)."""
    hue_band: Optional[tuple[float, ...]] = None
    """Explicit band (h_lo, h_hi, s_lo, s_hi, v_lo, v_hi) in OpenCV 8-bit HSV units (H in
    [0, 180), inclusive bounds; h_lo > h_hi wraps around 180; 0 <= lo <= hi <= 255 for S
    and V), optionally with a 7th value, the binarisation level in (0, 1). Unset
    (default): estimated per session from sample frames
    (``pipelines.side_band.estimate_hue_band``)."""
    band_sample_rows: tuple[float, float] = (0.55, 0.85)
    """(top, bottom) fractions of the frame height, 0 <= top < bottom <= 1, where the crop
    fills every sample frame (the band scan's first look at the crop colour)."""
    hue_tolerance: int = 2
    """Fault tolerance added on each side of the scanned hue range (hue units, [0, 30])."""
    scan_min_saturation: int = 40
    """Pixels below this saturation (0-255) have no meaningful hue and are ignored by the
    band scan."""
    scan_min_value: int = 30
    """Pixels below this value (0-255) are ignored by the band scan."""
    band_refine: bool = True
    """Fit the band across the line: find the line of every sample frame with the core
    band, then move each hue bound and the saturation and value lower bounds that the
    background next to the line competes on to the median of the 50/50 crop/background
    mixtures (a half-covered boundary pixel is accepted with probability 1/2), never
    inside the crop's own 5-95 % range nor past ``band_body_loss``; keep the fit only
    where its line does not rise above the core band's; and estimate the binarisation
    level from the crop and background acceptance rates. False: the wide band (the crop
    body's 1-99 % range) at level 0.5."""
    band_body_loss: float = 0.25
    """Fraction of the crop body (the rows just above the ground row), in [0, 0.5], that a
    saturation or value lower bound may reject to shut out a background of the crop's hue
    that is less saturated or darker than the crop next to the boundary."""
    interframe_window: int = 1
    """Consecutive valid frames summed (the paper: frames n-2, n-1, n, i.e. 3), in [1, 16];
    1 turns the inter-frame sum off. Default 1, not the paper's 3: a causal sum lags the
    boundary under camera shake and at plot changes (docs/side_method.md); 3 is the
    paper's chain (it helps when single frames drop out)."""
    binarize_on: Literal["mask", "gray"] = "mask"
    """What the mean filter acts on: "mask" (the support of the segmented frames, where
    their gray level is > 0; does not depend on exposure) or "gray" (their gray level,
    eq. 6, divided by ``gray_reference``: the paper's literal chain, whose edge moves with
    the crop's brightness)."""
    gray_reference: float = 128.0
    """Gray level, in (0, 255], that counts as full crop for binarize_on = "gray"."""
    mean_filter_size: int = 15
    """Side of the square mean filter (the "large-scale filter template"), pixels at the
    working level; odd >= 1."""
    binarize_level: Optional[float] = None
    """Binarisation threshold of the mean-filtered occupancy (eq. 7), in (0, 1). Unset
    (default): the level estimated with the band (midpoint of crop and background
    occupancy, 0.5 for an ideal mask)."""
    morphology_size: int = 5
    """Side s of the square of the dilation then erosion (eq. 8): 0 or 1 (off) or odd."""
    roi_tracking: bool = True
    """Search the height line only in ROI2, the rows within ``roi_half_height`` of the
    previous frame's line (the paper)."""
    roi_half_height: float = 0.08
    """Half height of ROI2, fraction of the frame height, in (0, 0.5)."""
    roi_reacquire_frac: float = 0.15
    """The line is found again on the whole frame (not in ROI2) when the line of the
    columns found in ROI2 moved by half of ROI2's half height or more and at least this
    fraction of the columns, in (0, 1], has the canopy outside ROI2 (crop filling it, or
    no crop in it), so a height step between plots is followed at once. Crop-coloured
    clutter joined to the crop leaves ROI2 only in its own columns and does not
    re-acquire."""
    roi_reacquire_on_plot_change: bool = True
    """On the first frame of a new ``plot_index`` a move of the line alone re-acquires it."""
    boundary_rule: Literal["large_transition", "first_edge"] = "large_transition"
    """How a column's boundary is chosen among the horizontal edges of the closed image:
    "large_transition" (the lowest edge with at least ``min_run_frac`` of the frame height
    of crop below and of background above; inside ROI2 the top of the crop run connected
    to ROI2's bottom) or "first_edge" (the paper's reading: the first, topmost edge from
    the top of ROI2 or the frame)."""
    min_run_frac: float = 0.1
    """Run length of the "large_transition" rule, fraction of the frame height, in
    (0, 1)."""
    min_valid_columns: float = 0.3
    """Fraction of columns, in (0, 1], that must give a boundary for a frame to get a line
    (else NaN, and tracking restarts)."""
    line_trim: float = 0.05
    """Fraction of column boundaries, in [0, 0.5), dropped at each end before the mean that
    gives the line row (a trimmed mean)."""
    subpixel: bool = True
    """Refine each column's boundary to the sub-pixel crossing of the binarisation level
    in the mean-filtered image."""
    kmeans_clusters: int = 4
    """K of the K-means baseline, in [2, 16]."""
    kmeans_iters: int = 10
    """Lloyd iterations of the K-means baseline, in [0, 100]."""
    kmeans_stride: int = 4
    """The K-means baseline fits on every stride-th row and column (>= 1); all pixels are
    labelled."""

    def __post_init__(self):
        if not 0 <= self.pyramid_levels <= 4:
            raise ValueError("pyramid_levels must be in [0, 4]")
        if self.segmentation not in ("hue", "kmeans"):
            raise ValueError("segmentation must be 'hue' or 'kmeans'")
        if self.hue_band is not None:
            b = tuple(self.hue_band)
            if len(b) not in (6, 7):
                raise ValueError("hue_band must be (h_lo, h_hi, s_lo, s_hi, v_lo, v_hi[, level])")
            if not (0 <= b[0] < 180 and 0 <= b[1] < 180):
                raise ValueError("hue_band hue bounds must lie in [0, 180)")
            if not (0 <= b[2] <= b[3] <= 255 and 0 <= b[4] <= b[5] <= 255):
                raise ValueError("hue_band saturation/value bounds must satisfy 0 <= lo <= hi <= 255")
            if len(b) == 7 and not 0 < b[6] < 1:
                raise ValueError("hue_band level must lie in (0, 1)")
        lo, hi = self.band_sample_rows
        if not 0 <= lo < hi <= 1:
            raise ValueError("band_sample_rows must be (top, bottom) with 0 <= top < bottom <= 1")
        if not 0 <= self.hue_tolerance <= 30:
            raise ValueError("hue_tolerance must be in [0, 30]")
        if not (0 <= self.scan_min_saturation <= 255 and 0 <= self.scan_min_value <= 255):
            raise ValueError("scan_min_saturation and scan_min_value must be in [0, 255]")
        if not 0.0 <= self.band_body_loss <= 0.5:
            raise ValueError("band_body_loss must be in [0, 0.5]")
        if not 1 <= self.interframe_window <= 16:
            raise ValueError("interframe_window must be in [1, 16]")
        if self.binarize_on not in ("mask", "gray"):
            raise ValueError("binarize_on must be 'mask' or 'gray'")
        if not 0 < self.gray_reference <= 255:
            raise ValueError("gray_reference must be in (0, 255]")
        if self.mean_filter_size < 1 or self.mean_filter_size % 2 == 0:
            raise ValueError("mean_filter_size must be an odd integer >= 1")
        if self.binarize_level is not None and not 0 < self.binarize_level < 1:
            raise ValueError("binarize_level must lie in (0, 1)")
        if self.morphology_size < 0 or (self.morphology_size > 1 and self.morphology_size % 2 == 0):
            raise ValueError("morphology_size must be 0, 1 or an odd integer (an even square "
                             "moves the boundary by one pixel)")
        if not 0 < self.roi_half_height < 0.5:
            raise ValueError("roi_half_height must lie in (0, 0.5)")
        if not 0 < self.roi_reacquire_frac <= 1:
            raise ValueError("roi_reacquire_frac must lie in (0, 1]")
        if self.boundary_rule not in ("large_transition", "first_edge"):
            raise ValueError("boundary_rule must be 'large_transition' or 'first_edge'")
        if not 0 < self.min_run_frac < 1:
            raise ValueError("min_run_frac must lie in (0, 1)")
        if not 0 < self.min_valid_columns <= 1:
            raise ValueError("min_valid_columns must lie in (0, 1]")
        if not 0 <= self.line_trim < 0.5:
            raise ValueError("line_trim must lie in [0, 0.5)")
        if not 2 <= self.kmeans_clusters <= 16:
            raise ValueError("kmeans_clusters must be in [2, 16]")
        if not 0 <= self.kmeans_iters <= 100:
            raise ValueError("kmeans_iters must be in [0, 100]")
        if self.kmeans_stride < 1:
            raise ValueError("kmeans_stride must be >= 1")
