"""Thresholds of the plot rows' quality flags (``qa_flags``, :mod:`cropheight_jax.engine.qa`)."""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class QAConfig:
    """When a plot row is flagged as possibly wrong (each flag's meaning: ``engine.qa.FLAGS``).

    The defaults were chosen on the training seeds of the random rigs, never on the
    seeds that are reported (``docs/measurements.md``, ``docs/side_method.md``).
    """
    min_frames: int = 5
    """few_frames: fewer frames of a plot with a result than this."""
    min_valid_frac: float = 0.5
    """few_frames: a smaller fraction of a plot's frames with a result than this."""
    depth_row_moved_m: float = 0.15
    """row_moved: the row distance used (Z, m) counts as moved when farther than this from
    the session's row."""
    depth_row_off_frac: float = 0.2
    """row_moved: flagged when more than this fraction of a plot's frames moved, or their
    median moved."""
    depth_min_coverage: float = 0.3
    """low_coverage: median over a plot's frames of the fraction of contour samples with a
    measurement, below this."""
    depth_camera_margin_m: float = 0.05
    """near_camera: the plot's 95th-percentile plant height within this (m) of the mast
    height or of the top of the view at the measured row."""
    depth_view_bottom_m: float = 0.15
    """row_base_hidden: the frame's bottom edge looks at the measured row higher than this
    (m) above the ground (plants shorter than that are out of view there); inf: no check.
    The random rigs see their row from 0.15 m up by construction."""
    depth_disagree_frac: float = 0.07
    """methods_disagree: |frames - registered| over their mean above this. Chosen on the
    384 plots of tuning seeds 900-995 (twelfth round): at most 2 of their good plots (0.5 %)
    above it (their third-largest 0.068); their plots more than 10 % off flagged by it
    stand at 0.075 and 0.106."""
    depth_min_plants: int = 5
    """few_plants: fewer plants seen on a plot by the registered method than this."""
    depth_ground_offset_m: float = 0.02
    """ground_offset: the ground plane fitted to the session's frames lies farther than
    this (m), or than ``depth_ground_offset_noise`` times the session's depth noise at
    1 m if that is more, above or below the calibration's ground at the measured row (0:
    no check; with exact calibrations the fit was within 4.7 mm on the 96 random rigs of
    the fourth round, within 2.5 cm on the noisiest rigs since)."""
    depth_ground_offset_noise: float = 3.0
    """ground_offset: the limit grows with the sensor's noise: at least this many times the
    session's depth noise at 1 m (m; the noise the engine used, ``depth_noise_1m_m`` in
    run.json), since the fit's own error does (0: the fixed ``depth_ground_offset_m``).
    Chosen on the 160 tuning sessions (seeds 900-995, 1201-1232, 1301-1332, exact
    calibrations; thirteenth round) by the flags' rule (at most 0.5 % of the plots falsely
    flagged, raised only): the fit's offset reached 2.7 times the noise (the largest,
    0.0246 m, at 0.0095 m: 2.6), and at 3 the calibration-error probe's flagged sessions
    are those of the fixed 2 cm (their offsets 2.5-7.8 cm); docs/measurements.md."""

    def depth_ground_offset_limit_m(self, noise_1m_m: float) -> float:
        """The ``ground_offset`` limit (m) of a session whose depth noise at 1 m is
        ``noise_1m_m`` (m; not finite: the fixed ``depth_ground_offset_m``)."""
        k = self.depth_ground_offset_noise * float(noise_1m_m)
        if not math.isfinite(k):
            return self.depth_ground_offset_m
        return max(self.depth_ground_offset_m, k)
    depth_min_ground_seen: float = 0.5
    """ground_offset: not raised for a plot whose heights stand on the ground seen near the
    row (``depth.local_ground``) in at least this fraction of the frames the step looked
    for it on (every ``pipelines.depth.GROUND_EVERY``-th; > 1: always checked): a mast
    height or pitch off the rig's moves that ground and the plants at the row by the same
    height, which the local ground takes out."""
    depth_roll_deg: float = 2.0
    """camera_roll: the ground fitted to the session's frames gives the camera a roll about
    its optical axis farther than this (degrees) from the calibration's (its
    ``camera_roll_deg``, absent = 0) (0: no check). Chosen on set-up A, not on the reported
    rigs: an unknown roll of 2 deg moved a short plot's mean <= 2.7 %, 4 deg <= 5.1 %; the
    fit finds the roll within 0.25 deg."""
    depth_drift_frac: float = 0.025
    """registration_drift: the chained offsets of the plot's frames disagree with direct
    shifts over about 0.15 m by more than this fraction of the distance travelled (median
    over the plot's pairs; 0: no check). Chosen on the 640 plots of tuning seeds 900-995,
    1201-1232 and 1301-1332 (thirteenth round; 0.015 on 900-963 before): at most 3 of
    their good plots (0.5 %) above it (their fourth-largest 0.0245); none of their plots
    more than 10 % off needs it (the largest such 0.016, flagged otherwise)."""
    depth_max_gap_cover: float = 0.45
    """large_gaps: the registered method took more than this fraction of the plot's
    stretch of row for gaps (empty row under arching leaves; 1: no check). Chosen on the
    384 plots of tuning seeds 900-995 (twelfth round; 0.4 on 900-963 before): at most 2 of
    their good plots above it (their third-largest 0.44); the generator's gaps cover at
    most a third of a plot."""
    depth_low_plant_frac: float = 0.5
    """low_plants: a registered plant lower than this fraction of the plot's median plant
    height (at least 3 plants; 0: no check). Chosen on tuning seeds 900-963, where no plot
    has one (dropping such plants changed no tuning plot, tenth round)."""
    depth_max_noise_frac: float = 0.04
    """noisy_depth: the height noise of one smoothed pixel at the measured row
    (:func:`cropheight_jax.pipelines.depth_plots.row_height_noise`) above this fraction of
    the plot's mean height (0: no check). Chosen on the wide probe's tuning seeds
    7001-7032 (seventeenth round): the plots above 4 % read +5 to +14 % (both methods),
    below it the signed means stay within 3 %; no plot of the generator's tuning seeds
    900-931 reaches 3 %."""
    depth_max_gap_frac: float = 0.13
    """row_gaps: more than this fraction of a plot's registered contour, between its first
    and last plant, lower than 0.3 of its median plant height (empty row). Chosen on the
    384 plots of tuning seeds 900-995 (twelfth round; 0.1 before): at most 2 of their good
    plots above it (their third-largest 0.124)."""
    # ---- side_rgb ----
    side_max_background_in_band: float = 0.25
    """band_overlaps_background: fraction of the background pixels right above the line
    (sampled frames of the plot) that the band accepts, above this."""
    side_min_texture_ratio: float = 0.4
    """band_overlaps_background: texture anisotropy right below the line over the crop
    body's (sampled frames of the plot), below this."""
    side_max_above_in_band: float = 0.3
    """band_overlaps_background: median over the plot's frames of the band occupancy one
    mean-filter window above the line, above this."""
    side_max_reacquired_frac: float = 0.2
    """line_unstable: fraction of the plot's frames (after its first two) whose line was
    re-acquired on the whole frame, above this."""
    side_max_line_jump_frac: float = 0.02
    """line_unstable: median of the line's second difference between frames within the
    plot (first and last two frames left out), fraction of the frame height, above this."""
    side_edge_margin_frac: float = 0.03
    """height_implausible: median line row closer to the frame's top edge than this
    fraction of the frame height."""
    side_max_height_ratio: float = 2.5
    """height_implausible: plot median height more than this times (or less than its
    inverse) the session's median height."""

    def __post_init__(self):
        if self.min_frames < 0:
            raise ValueError("min_frames must be >= 0")
        for k in ("min_valid_frac", "depth_row_off_frac", "depth_min_coverage",
                  "depth_max_gap_frac", "depth_low_plant_frac", "depth_max_gap_cover",
                  "depth_max_noise_frac"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                raise ValueError(f"{k} must be in [0, 1]")
        for k in ("depth_row_moved_m", "depth_camera_margin_m", "depth_disagree_frac",
                  "depth_min_ground_seen",
                  "depth_ground_offset_m", "depth_ground_offset_noise", "depth_roll_deg",
                  "depth_drift_frac"):
            if not getattr(self, k) >= 0:
                raise ValueError(f"{k} must be >= 0")
        # ---- side_rgb ----
        for k in ("side_max_background_in_band", "side_max_above_in_band",
                  "side_max_reacquired_frac", "side_max_line_jump_frac", "side_edge_margin_frac"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                raise ValueError(f"{k} must be in [0, 1]")
        if not self.side_min_texture_ratio >= 0:
            raise ValueError("side_min_texture_ratio must be >= 0")
        if not self.side_max_height_ratio >= 1:
            raise ValueError("side_max_height_ratio must be >= 1")
