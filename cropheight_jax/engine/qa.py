"""Quality flags of plot rows: the ``qa_flags`` column of ``plot_heights``.

A flag names a reason why a row's number may be wrong. The column is a string:
empty when nothing is suspect, otherwise the flag names joined by ``;`` in the
order of :data:`FLAGS`. Every flag a method can raise is defined here, once,
with its meaning and threshold, named by its :class:`~cropheight_jax.config.QAConfig`
field (``data_schema/README.md`` lists the same: a test holds them equal). Methods raise
flags in their ``plot_results`` (:attr:`cropheight_jax.engine.method.PlotSamples.qa_flags`).
"""
from __future__ import annotations

from typing import Iterable, Mapping, NamedTuple, Sequence


class QAFlag(NamedTuple):
    """One flag: its name, the modality that raises it, what it means, its threshold."""
    name: str
    modality: str
    meaning: str
    threshold: str


#: Every flag, in the order the column lists them.
FLAGS: dict[str, QAFlag] = {f.name: f for f in (
    QAFlag("row_moved", "depth",
           "the row distance used on the plot's frames moved away from the session's "
           "measured row (the band may have taken another row)",
           "median |Z_used - Z_session| over the plot's frames > qa.depth_row_moved_m, "
           "or more than qa.depth_row_off_frac of its frames farther than that"),
    QAFlag("few_frames", "any",
           "few frames of the plot gave a result",
           "fewer than qa.min_frames frames with a result, or less than "
           "qa.min_valid_frac of the plot's frames"),
    QAFlag("low_coverage", "depth",
           "the measured row's band held few measured pixels on the plot's frames "
           "(dropouts, a sparse or missing row)",
           "median band coverage over the plot's frames < qa.depth_min_coverage "
           "of the frame's columns"),
    QAFlag("near_camera", "depth",
           "plants reach close to the camera's height or the top edge of its view at the "
           "measured row: their tops may be cut off, heights read low",
           "95th percentile of the plot's plant heights > min(mast height, height the top "
           "image row sees at the measured row) - qa.depth_camera_margin_m"),
    QAFlag("row_base_hidden", "depth",
           "the bottom edge of the view passes above the measured row's base: plants "
           "shorter than that are not seen, and a plot of them is measured on whatever "
           "shows in its band (the row behind, leaves)",
           "height the bottom image row sees at the measured row > qa.depth_view_bottom_m"),
    QAFlag("methods_disagree", "depth",
           "the frames (method 1) and registered (method 2) plot means disagree, or only "
           "one of them found plants",
           "|mean_frames - mean_registered| > qa.depth_disagree_frac of their mean, or one "
           "mean missing"),
    QAFlag("row_gaps", "depth",
           "the measured row has empty stretches (missing plants): leaves arching into a gap "
           "pass for short plants, so the mean may be low and the count high",
           "more than qa.depth_max_gap_frac of the registered contour between the plot's first "
           "and last plant lower than 0.3 of its median plant height"),
    QAFlag("ground_offset", "depth",
           "the ground the camera sees lies above or below where the session's calibration "
           "(mast height, pitch) puts it: every height of the session is off by about that",
           "the height the calibration gives the ground plane fitted to the session's "
           "sampled frames, at the measured row, above max(qa.depth_ground_offset_m, "
           "qa.depth_ground_offset_noise x the session's depth noise at 1 m) or below its "
           "negative; not raised for a plot whose heights stand on the ground seen near the "
           "row (depth.local_ground) in at least qa.depth_min_ground_seen of the frames "
           "looked at for it"),
    QAFlag("camera_roll", "depth",
           "the camera is turned about its optical axis by more than the calibration says "
           "(a leaning mast; the file has no or a wrong camera_roll_deg): the ground tilts "
           "from one side of the frame to the other and heights read a few % off",
           "|roll of the ground plane fitted to the session's sampled frames - the "
           "calibration's camera_roll_deg (absent: 0)| > qa.depth_roll_deg"),
    QAFlag("registration_drift", "depth",
           "the chain of consecutive frame-to-frame shifts that places the plot's frames "
           "along the row drifts from the shifts measured directly over a longer baseline "
           "(a slow, noisy pass): each plant's registered positions smear, plants merge or "
           "split, and the registered count and means may be far off",
           "|median over the plot's frame pairs about 0.15 m apart of (direct shift - "
           "chained offsets) / distance travelled| > qa.depth_drift_frac (at least 10 "
           "pairs; passes faster than half the baseline per frame, 7.5 cm without the "
           "reg_baseline_m fit, are not checked)"),
    QAFlag("large_gaps", "depth",
           "the registered method took a large part of the plot's row for empty row under "
           "arching leaves: its plants there are not counted and the means stand on the "
           "rest; a run of genuinely shorter plants may have been taken for leaves",
           "the gaps cover more than qa.depth_max_gap_cover of the plot's stretch of row"),
    QAFlag("low_plants", "depth",
           "the registered method took something far lower than the plot's plants for a "
           "plant (the ground or a leaf in an empty stretch of row, or a dwarf off-type): "
           "the plot's mean may be low",
           "a registered plant lower than qa.depth_low_plant_frac of the plot's median "
           "plant height (at least 3 plants)"),
    QAFlag("noisy_depth", "depth",
           "the sensor's depth noise at the measured row, after the step's smoothing, is a "
           "large part of the plot's height: a column's maximum over noisy pixels reads "
           "high, and both methods read the plot high by about one to two times it",
           "sigma of one smoothed pixel's height at the measured row's distance and the "
           "plot's height (the step's depth noise at 1 m x depth^2, along the ray, over "
           "2 depth_smooth_radius + 1: a lower bound) > qa.depth_max_noise_frac of the "
           "plot's mean"),
    QAFlag("few_plants", "depth",
           "few plants were resolved on the plot: its mean carries large sampling error",
           "fewer than qa.depth_min_plants plants seen by the method"),
    # ---- side_rgb (pipelines/side_qa.py) ----
    QAFlag("band_overlaps_background", "side_rgb",
           "the colour band admits what lies above the canopy (a background of the crop's "
           "colour): the line may sit on the background",
           "on the plot's sampled frames more than qa.side_max_background_in_band of the "
           "pixels right above the line in the band, or the texture right below the line "
           "below qa.side_min_texture_ratio of the crop body's; or the median band "
           "occupancy one filter window above the line > qa.side_max_above_in_band"),
    QAFlag("line_unstable", "side_rgb",
           "the height line kept leaving its tracking window or jumped between frames",
           "more than qa.side_max_reacquired_frac of the plot's frames (after its first two) "
           "re-acquired on the whole frame, or the median of the line's second difference "
           "between frames (its jerk; the plot's first and last two frames left out) > "
           "qa.side_max_line_jump_frac of the frame height"),
    QAFlag("height_implausible", "side_rgb",
           "the plot's height is outside what the session makes plausible",
           "median line row within qa.side_edge_margin_frac of the frame height from the "
           "top edge, a height <= 0, or the plot's median height more than "
           "qa.side_max_height_ratio times (or less than its inverse) the session's median"),
)}


def join_flags(flags: Iterable[str]) -> str:
    """The ``qa_flags`` cell: the distinct flags in :data:`FLAGS` order, ``;``-joined.

    Raises:
      KeyError: a flag that :data:`FLAGS` does not define.
    """
    got = set(flags)
    unknown = got - FLAGS.keys()
    if unknown:
        raise KeyError(f"undefined qa flag(s): {', '.join(sorted(unknown))}")
    return ";".join(name for name in FLAGS if name in got)


def split_flags(cell: str | None) -> list[str]:
    """The flag names of a ``qa_flags`` cell (empty or None: none)."""
    return [f for f in (cell or "").split(";") if f]


def count_flags(rows: Sequence[Mapping]) -> dict:
    """QA counts of a session's plot rows, for run.json.

    Returns:
      ``{"rows": R, "rows_flagged": F, "plots_flagged": [plot ids with a flagged row],
      "by_flag": {name: rows}}`` (flags that no row carries are left out).
    """
    by: dict[str, int] = {}
    flagged, plots = 0, []
    for r in rows:
        names = split_flags(r.get("qa_flags"))
        if names:
            flagged += 1
            if r.get("plot_id") not in plots:
                plots.append(r.get("plot_id"))
        for n in names:
            by[n] = by.get(n, 0) + 1
    return {"rows": len(rows), "rows_flagged": flagged, "plots_flagged": plots,
            "by_flag": {n: by[n] for n in FLAGS if n in by}}


def markdown_table(modalities: Sequence[str] = ("any", "depth", "side_rgb")) -> str:
    """The flags as a Markdown table (the data_schema README's and the README's)."""
    lines = ["| flag | raised on | meaning | threshold |", "| --- | --- | --- | --- |"]
    for m in modalities:
        for f in FLAGS.values():
            if f.modality == m:
                lines.append(f"| `{f.name}` | {f.modality} | {f.meaning} | {f.threshold} |")
    return "\n".join(lines)


def few_frames(n_result: int, n_frames: int, cfg) -> bool:
    """The ``few_frames`` test: fewer than ``cfg.min_frames`` frames of a plot with a
    result, or less than ``cfg.min_valid_frac`` of its ``n_frames`` (``cfg``: QAConfig)."""
    return n_result < cfg.min_frames or n_result < cfg.min_valid_frac * n_frames
