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
    """Parameters of the side-view colour method (paper defaults where it gives them).

    Attributes:
      pyramid_levels: Gaussian-pyramid levels applied before segmentation
        (5x5 Gaussian, drop even rows/columns; 1 turns 1080p into 540p). Rows
        are mapped back to full resolution. Default 1.
      segmentation: ``"hue"`` (the paper's method: hue band with saturation and
        value bounds, eq. 5) or ``"kmeans"`` (the paper's comparison: K-means
        on the RGB of each frame, crop = clusters whose centre lies in the
        hue band). Default ``"hue"``.
      hue_band: explicit band ``(h_lo, h_hi, s_lo, s_hi, v_lo, v_hi)`` in
        OpenCV 8-bit HSV units (H in [0, 180), inclusive bounds; ``h_lo >
        h_hi`` wraps around 180), optionally with a 7th value, the
        binarisation level in (0, 1). Unset (default): estimated from sample
        frames by ``estimate_hue_band`` (global scan with fault tolerance).
      band_sample_rows: ``(top, bottom)`` fractions of the frame height where
        the crop fills the frame in every sample frame (the global scan's
        first look at the crop colour). Default ``(0.55, 0.85)``.
      hue_tolerance: fault tolerance added on each side of the scanned hue
        range, hue units. Default 2.
      scan_min_saturation: pixels below this saturation have no meaningful
        hue and are ignored by the scan (0-255). Default 40.
      scan_min_value: likewise for value (0-255). Default 30.
      band_refine: after the first scan, find the boundary in the sample
        frames and move each hue / saturation bound that the background next
        to the boundary competes on to the median of 50/50 crop/background
        mixtures (so a half-covered boundary pixel is accepted with
        probability 1/2), never inside the crop's own 5-95 % range; and
        estimate the binarisation level from the crop and background
        acceptance rates. Default True.
      band_body_loss: how much of the crop body (the rows just above the ground
        row) a saturation or value lower bound may reject to shut out a
        background of the crop's hue that is less saturated or darker than the
        crop next to the boundary (the mean filter and the closing fill what
        is lost inside the crop). Default 0.25.
      interframe_window: number of consecutive valid frames summed (paper:
        frames n-2, n-1, n, i.e. 3); 1 turns the inter-frame sum off.
        Default 1, not the paper's 3: a causal sum lags the boundary by about
        one frame under camera shake and at plot changes (measured on the
        synthetic scenes: 0.15 % -> 0.56 % mean height error), while the
        mean filter already fills the holes the sum was meant to fill. Use 3
        for the paper's chain (it helps when single frames drop out).
      binarize_on: ``"mask"`` (default): the mean filter acts on the support of
        the segmented frames (where their gray level is > 0), which does not
        depend on exposure; ``"gray"``: on their gray level (eq. 6) divided by
        ``gray_reference``, the paper's literal chain, whose edge moves with
        the crop's brightness (synthetic scenes: 0.67 % against 0.15 %).
      gray_reference: gray level (0-255) that counts as full crop for
        ``binarize_on = "gray"``. Default 128.
      mean_filter_size: side of the square mean filter ("large-scale filter
        template"), pixels at the working level; odd. Default 15.
      binarize_level: binarisation threshold of the mean-filtered occupancy
        (eq. 7), in (0, 1); unset (default): the level estimated with the band
        (midpoint of crop and background occupancy, 0.5 for an ideal mask).
      morphology_size: side ``s`` of the square of the dilation then erosion
        (eq. 8), odd; 0 or 1 turns it off. Default 5.
      roi_tracking: search the height line only in ROI2, the rows within
        ``roi_half_height`` of the previous frame's line (paper). Default True.
      roi_half_height: half height of ROI2 as a fraction of the frame height.
        Default 0.08.
      roi_reacquire_frac: the line is found again on the whole frame (not in
        ROI2) when the line of the columns found in ROI2 moved by half of ROI2's
        half height or more and at least this fraction of the columns has the
        canopy outside ROI2 (crop filling it: the canopy rose above it; no crop
        in it: the canopy fell below it), so a height step between plots is
        followed at once instead of creeping. Crop-coloured clutter joined to
        the crop leaves ROI2 in its own columns without moving the others'
        line, and does not re-acquire. Default 0.15.
      roi_reacquire_on_plot_change: on the first frame of a new ``plot_index``
        a move of the line alone re-acquires it. Default True.
      boundary_rule: how a column's boundary is chosen among the horizontal
        edges of the closed image. ``"large_transition"`` (default): the lowest
        edge with at least ``min_run_frac`` of the frame height of crop below
        and of background above (inside ROI2: the top of the crop run
        connected to ROI2's bottom). ``"first_edge"``: the paper's reading, the
        first (topmost) edge from the top of ROI2 / the frame; it relies on
        the enhancement stages (inter-frame sum, mean filter, morphology, ROI)
        to remove everything crop-coloured above the crop.
      min_run_frac: run length of the ``"large_transition"`` rule, fraction of
        the frame height. Default 0.1.
      min_valid_columns: fraction of columns that must give a boundary for a
        frame to get a line (else NaN, and tracking restarts). Default 0.3.
      line_trim: fraction of column boundaries dropped at each end before the
        mean that gives the line row (a trimmed mean: the truth is the mean
        canopy top). Default 0.05.
      subpixel: refine each column's boundary to the sub-pixel crossing of the
        binarisation level in the mean-filtered image. Default True.
      kmeans_clusters: K of the K-means baseline. Default 4.
      kmeans_iters: Lloyd iterations of the K-means baseline. Default 10.
      kmeans_stride: the K-means baseline fits on every ``stride``-th row and
        column (all pixels are labelled). Default 4.
    """
    pyramid_levels: int = 1
    segmentation: Literal["hue", "kmeans"] = "hue"
    hue_band: Optional[tuple[float, ...]] = None
    band_sample_rows: tuple[float, float] = (0.55, 0.85)
    hue_tolerance: int = 2
    scan_min_saturation: int = 40
    scan_min_value: int = 30
    band_refine: bool = True
    band_body_loss: float = 0.25
    interframe_window: int = 1
    binarize_on: Literal["mask", "gray"] = "mask"
    gray_reference: float = 128.0
    mean_filter_size: int = 15
    binarize_level: Optional[float] = None
    morphology_size: int = 5
    roi_tracking: bool = True
    roi_half_height: float = 0.08
    roi_reacquire_frac: float = 0.15
    roi_reacquire_on_plot_change: bool = True
    boundary_rule: Literal["large_transition", "first_edge"] = "large_transition"
    min_run_frac: float = 0.1
    min_valid_columns: float = 0.3
    line_trim: float = 0.05
    subpixel: bool = True
    kmeans_clusters: int = 4
    kmeans_iters: int = 10
    kmeans_stride: int = 4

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
