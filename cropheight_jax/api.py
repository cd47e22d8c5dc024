"""The notebook API: open a season, prepare a session's method once, run it on
the session or a frame range, get typed per-frame arrays and plot tables back.

Example::

    import cropheight_jax as ch
    with ch.open_season("field.h5") as season:
        prepared = ch.prepare_session(season.sessions["wheat_side"])   # hue band estimated once
        prepared.hue_band                                              # read it, or set it
        frames = ch.run_frames(prepared, start=0, stop=200)            # FrameResults
        plots = ch.run_plots(prepared)                                 # PlotTables
        table = ch.to_table(plots.rows)                                # pyarrow.Table
    result = ch.process_season("field.h5", "field_results")     # the CLI's job
    df = ch.to_table(result.rows).to_pandas()

Method names: a session's *modality* is ``side_rgb`` (the side-view colour
method) or ``depth`` (the top-down depth method); the table rows' ``method`` is
``color`` (side view), ``frames`` (depth, per-frame peaks: the depth paper's
method 1) or ``registered`` (depth, registered global contour: its method 2).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, NamedTuple, Sequence

import numpy as np

from cropheight_jax.config import RunConfig
from cropheight_jax.engine.method import Method, concat_arrays, iter_steps
from cropheight_jax.engine.run import session_tables
from cropheight_jax.engine.runners import make_method
from cropheight_jax.io.results import PLOT_HEIGHT_COLUMNS, table_columns
from cropheight_jax.io.season import Session

__all__ = ["FrameResults", "PlotTables", "PreparedSession", "prepare_session", "run_frames",
           "run_plots", "to_table"]


@dataclass
class PreparedSession:
    """A session with its method prepared (session-level parameters estimated once).

    Attributes:
      session: the session (of an open :class:`SeasonFile`).
      config: the effective configuration.
      method: the prepared :class:`~cropheight_jax.engine.method.Method`.
    """
    session: Session
    config: RunConfig
    method: Method

    @property
    def hue_band(self):
        """The side-view hue band (:class:`cropheight_jax.pipelines.side_rgb.HueBand`) the
        method segments with; None for a depth session. Settable: a band given here is
        used as is (e.g. one estimated on another session)."""
        return self.method.band if self.session.modality == "side_rgb" else None

    @hue_band.setter
    def hue_band(self, band) -> None:
        if self.session.modality != "side_rgb":
            raise ValueError(f"a {self.session.modality} session has no hue band")
        self.method.band = band
        self.method.band_check = None   # a given band is not verified against this session

    @property
    def parameters(self) -> dict:
        """The session-level parameters, as ``run.json`` records them."""
        return self.method.describe()


class FrameResults(NamedTuple):
    """Per-frame arrays of frames ``[start, stop)`` of one session.

    Attributes:
      start, stop: the frame range.
      arrays: name -> array with leading dimension ``stop - start``: ``top_row_px``,
        ``height_m`` (m), ... for side_rgb; ``contour_m``, ``contour_x_m``,
        ``peak_height_m``, ``shift_m``, ... for depth (``frames.h5``'s datasets).
    """
    start: int
    stop: int
    arrays: dict[str, np.ndarray]

    def __getitem__(self, key):       # frames["height_m"]; a tuple index still works
        return self.arrays[key] if isinstance(key, str) else tuple.__getitem__(self, key)


class PlotTables(NamedTuple):
    """One session's plot-level results, as the season run writes them.

    Attributes:
      rows: plot rows (the columns of ``plot_heights.csv``), one per plot and method.
      histograms: histogram rows (``plot_histograms.csv``).
      info: the session's ``run.json`` details (parameters, QA flag counts, ...).
    """
    rows: list[dict]
    histograms: list[dict]
    info: dict


def prepare_session(session: Session, *, config: RunConfig | None = None) -> PreparedSession:
    """Prepares ``session``'s method: estimates its session-level parameters once (the
    side hue band from frames sampled over the session; the depth session's row).

    Args:
      session: a session of an open :class:`SeasonFile`.
      config: effective configuration (default: the papers' values).
    Returns:
      :class:`PreparedSession` for :func:`run_frames` and :func:`run_plots`.
    """
    config = config or RunConfig()
    method = make_method(session, config)
    method.prepare(None)
    return PreparedSession(session, config, method)


def _prepared(session: Session | PreparedSession, config: RunConfig | None) -> PreparedSession:
    if isinstance(session, PreparedSession):
        return session
    return prepare_session(session, config=config)


def run_frames(session: Session | PreparedSession, *, config: RunConfig | None = None,
               start: int = 0, stop: int | None = None,
               batch_size: int | None = None) -> FrameResults:
    """Runs the session's method over frames ``[start, stop)`` in memory.

    Args:
      session: a :class:`PreparedSession`, or a session (then prepared here).
      config: effective configuration for a session not yet prepared.
      start, stop: frame range (stop defaults to the end).
      batch_size: frames per jitted call (default from ``config.engine``).
    Returns:
      :class:`FrameResults` of the range.
    """
    p = _prepared(session, config)
    sess, eng = p.session, p.config.engine
    stop = sess.n_frames if stop is None else min(stop, sess.n_frames)
    b = batch_size or eng.batch_for(sess.modality)
    steps = iter_steps(sess, p.method, p.method.init_state(), batch_size=b, start=start,
                       stop=stop, prefetch=eng.prefetch)
    return FrameResults(start, stop, concat_arrays((s.arrays for s in steps),
                                                   p.method.frame_layout()))


def run_plots(session: Session | PreparedSession, *, config: RunConfig | None = None,
              frames: FrameResults | None = None) -> PlotTables:
    """Processes one whole session in memory: its plot and histogram rows.

    Args:
      session: a :class:`PreparedSession`, or a session (then prepared here).
      config: effective configuration for a session not yet prepared.
      frames: the session's :func:`run_frames` over all its frames, if already run.
    Returns:
      :class:`PlotTables`, equal to the season run's rows for this session.
    """
    p = _prepared(session, config)
    if frames is None:
        frames = run_frames(p)
    elif (frames.start, frames.stop) != (0, p.session.n_frames):
        raise ValueError(f"run_plots needs the frames of the whole session (0, "
                         f"{p.session.n_frames}), got ({frames.start}, {frames.stop})")
    rows, hists, info = session_tables(p.session.season, p.session, p.method, [frames.arrays],
                                       bin_m=p.config.engine.hist_bin_m)
    return PlotTables(rows, hists, info)


def to_table(rows: Sequence[Mapping], columns: Sequence[str] | None = None):
    """Rows (as in ``plot_heights.csv``) as a ``pyarrow.Table`` (``.to_pandas()`` for pandas)."""
    import pyarrow as pa
    cols = list(columns) if columns else table_columns(rows, PLOT_HEIGHT_COLUMNS
                                                       if rows and "mean_m" in rows[0] else ())
    return pa.table({c: [r.get(c) for r in rows] for c in cols})
