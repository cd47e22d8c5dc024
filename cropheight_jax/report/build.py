"""Builds the season report: loads a results directory, draws the figures,
writes one static HTML page.

Layout on disk (default)::

    RESULTS_DIR/report/index.html
    RESULTS_DIR/report/index-fig-NN-<name>.png     figures, referenced relatively

With ``out_html=PATH`` the figures are written beside ``PATH`` as
``<stem>-fig-NN-<name>.png``; with ``inline=True`` they are embedded as
``data:`` URIs and only the HTML file is written. Earlier figures of the same
page (``<stem>-fig-*.png`` in that folder) are removed first.
"""
from __future__ import annotations

import functools

import datetime as _dt
import glob
import math
import os
import re
import shutil
import tempfile
import time

import numpy as np

from cropheight_jax.engine.summary import roll_text
from cropheight_jax.errors import OutputError
from cropheight_jax.report import data as D
from cropheight_jax.report import figures as F
from cropheight_jax.report import html as H

#: Frames drawn per side_rgb session, and per depth session.
MAX_SIDE_FRAMES = 4
MAX_DEPTH_FRAMES = 2
#: Plots shown in a depth session's registered-contour figure.
MAX_REGISTERED_PLOTS = 12
#: Flagged plots per session whose frame is drawn in the QA sections.
MAX_FLAGGED_PLOTS = 6
#: The mark of a flagged row (the plot table, the QA summary).
QA_MARK = "\u26a0"

_KNOWN_COLS = ("session", "date", "modality", "method", "plot_id", "genotype", "n", "mean_m",
               "std_m", "median_m", "p05_m", "p95_m", "plant_count", "n_frames",
               "truth_mean_m", "truth_plant_count", D.QA_COLUMN)


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(s))[:60] or "x"


class _Page:
    """Collects figures (files or data URIs) for one HTML page."""

    def __init__(self, html_path: str, fig_dir: str, prefix: str, inline: bool):
        self.html_path = html_path
        self.fig_dir = fig_dir
        self.prefix = prefix
        self.inline = inline
        self.files: list[str] = []

    def add(self, fig, name: str, caption: str, *, quantize: bool = False) -> str:
        path = os.path.join(self.fig_dir, f"{self.prefix}{len(self.files) + 1:02d}-{_slug(name)}.png")
        try:
            F.save_png(fig, path, quantize=quantize)
        finally:
            F.close(fig)
        self.files.append(path)
        src = H.data_uri(path) if self.inline else H.relpath(path, self.html_path)
        return H.figure(src, caption, alt=name)


# ----------------------------------------------------------------------------- sections
def _summary_section(d: D.ReportData) -> str:
    n_frames = sum(s.frames for s in d.sessions)
    missing = sum(int(s.run.get("missing_frames", 0)) for s in d.sessions)
    items = [("sessions", str(len(d.sessions))), ("plots", str(len(d.plot_ids))),
             ("frames processed", f"{n_frames:,}"),
             ("frames without a height", f"{missing:,}")]
    if d.has_qa:
        flagged = sum(1 for r in d.rows if D.row_flags(r))
        items.append(("plot rows flagged (QA)" + (f" {QA_MARK}" if flagged else ""),
                      f"{flagged} of {len(d.rows)}"))
    errs = D.error_summary(d.rows)
    by_method: dict = {}
    for e in errs:
        by_method.setdefault(e["method"], []).append(e)
    for m in D.METHOD_ORDER:
        if m in by_method:
            es = by_method[m]
            w = np.array([e["plots"] for e in es], float)
            mae = float(np.sum([e["mae_m"] * e["plots"] for e in es]) / w.sum())
            items.append((f"{F.METHOD_STYLE[m][1]}: mean |error| vs truth", f"{100 * mae:.1f} cm"))
    out = [H.cards(items)]
    sess_rows = [{"session": s.name, "date": s.date, "modality": s.modality, "frames": s.frames,
                  "plots": s.run.get("plots"), "missing": s.run.get("missing_frames")}
                 for s in d.sessions]
    out.append("<h3>Sessions</h3>" + H.table(
        [("session", "session"), ("date", "date"), ("modality", "modality"),
         ("frames", "frames"), ("plots", "plots"), ("missing", "frames without result")],
        sess_rows, text_cols=("session", "date", "modality")))
    if errs:
        out.append("<h3>Error against truth (plot means)</h3>" + H.table(
            [("session", "session"), ("method", "method"), ("plots", "plots"),
             ("mae_m", "mean |error| (m)"), ("bias_m", "mean error (m)"),
             ("mape_pct", "mean |error| (%)")], errs, text_cols=("session", "method"),
            digits={"mape_pct": 1}))
    for n in d.notes:
        out.append(H.note(n))
    return "".join(out)


def _qa_label(names) -> str:
    """A figure title's QA text (plain ASCII: every font has it)."""
    return "QA: " + ", ".join(names) if names else ""


def _qa_summary_section(d: D.ReportData, qs: list[dict]) -> str:
    """The page's first section: what is flagged, what each flag means."""
    if not d.has_qa:
        return H.note("No QA flags in these results: plot_heights.csv has no qa_flags column "
                      "(it was written by a cropheight_jax without quality flags), so no row "
                      "was checked. Rows are shown unflagged; that does not mean they passed.")
    total = sum(q["rows"] for q in qs)
    flagged = sum(q["rows_flagged"] for q in qs)
    out = []
    if flagged == 0:
        out.append(H.note(f"No plot row is flagged: none of the {total} plot rows of "
                          f"{len(qs)} session(s) tripped a quality check.", "ok"))
    else:
        n_plots = sum(len(q["plots"]) for q in qs)
        n_sess = sum(1 for q in qs if q["rows_flagged"])
        out.append(H.note(
            f"{QA_MARK} {flagged} of {total} plot rows are flagged ({n_plots} plot(s) of "
            f"{n_sess} session(s)). A flagged row's numbers may be wrong: do not use them "
            "without checking. The flags and what they mean are listed below; the rows are "
            f"marked {QA_MARK} in the plot table (Season) and a frame of each flagged plot is "
            "drawn in the QA sections.", "warn"))
    srows = []
    for q in qs:
        srows.append({
            "session": q["session"], "date": q["date"], "modality": q["modality"],
            "flagged": f"{q['rows_flagged']} of {q['rows']}",
            "plots": ", ".join(str(p["plot_id"]) for p in q["plots"]),
            "flags": ", ".join(f"{n} \u00d7{c}" for n, c in q["by_flag"].items()),
            "_cls": "flagged" if q["rows_flagged"] else None})
    out.append("<h3>Flagged plot rows per session</h3>" + H.table(
        [("session", "session"), ("date", "date"), ("modality", "modality"),
         ("flagged", "rows flagged"), ("plots", "flagged plots"), ("flags", "flags (rows)")],
        srows, text_cols=("session", "date", "modality", "flagged", "plots", "flags"),
        row_class=lambda r: r["_cls"], col_class={"flags": "qa wrap", "plots": "wrap"}))
    by: dict = {}
    for q in qs:
        for n, c in q["by_flag"].items():
            by.setdefault(n, []).append((q["session"], c))
    if by:
        frows = []
        for n in D.flag_order(by):
            f = D.flag_info(n)
            vals = D.threshold_values(f.threshold, getattr(d.config, "qa", None))
            frows.append({"flag": n, "modality": f.modality,
                          "rows": sum(c for _, c in by[n]),
                          "sessions": ", ".join(f"{s} ({c})" for s, c in by[n]),
                          "meaning": f.meaning,
                          "threshold": f.threshold + (f" (this run: {vals})" if vals else "")})
        out.append("<h3>The flags raised</h3>" + H.table(
            [("flag", "flag"), ("modality", "raised on"), ("rows", "rows"),
             ("sessions", "sessions (rows)"), ("meaning", "meaning"),
             ("threshold", "threshold")], frows,
            text_cols=("flag", "modality", "sessions", "meaning", "threshold"),
            row_class=lambda r: "flagged", col_class={"flag": "qa", "meaning": "wrap",
                                                       "threshold": "wrap"}))
    for q in qs:
        rec = q["recorded"]
        if rec is not None and rec.get("rows_flagged") != q["rows_flagged"]:
            out.append(H.note(f"{q['session']}: run.json records {rec.get('rows_flagged')} "
                              f"flagged rows, plot_heights.csv has {q['rows_flagged']}; the "
                              "table's flags are shown."))
    every = [{"flag": f.name, "modality": f.modality, "meaning": f.meaning,
              "threshold": f.threshold} for f in D.QA.FLAGS.values()]
    out.append("<details><summary>every check this cropheight_jax makes</summary>" + H.table(
        [("flag", "flag"), ("modality", "raised on"), ("meaning", "meaning"),
         ("threshold", "threshold")], every, text_cols=("flag", "modality", "meaning", "threshold"),
        col_class={"meaning": "wrap", "threshold": "wrap"}) + "</details>")
    return "".join(out)


def _season_section(d: D.ReportData, page: _Page) -> str:
    out = [page.add(F.plot_growth(D.genotype_stats(d.rows)), "growth",
                    "Mean height per genotype at each session date (all plots of the genotype "
                    "pooled), ± 1 sd of the height samples; dotted: the truth mean.")]
    rows = []
    extra = []
    for r in d.rows:
        for k in r:
            if k not in _KNOWN_COLS and k not in extra and k != "geometry_wkt":
                extra.append(k)
    for r in d.rows:
        rr = dict(r)
        m, t = r.get("mean_m"), r.get("truth_mean_m")
        rr["error_m"] = (m - t) if isinstance(m, float) and isinstance(t, float) else math.nan
        names = D.row_flags(r)
        rr["_qa"] = f"{QA_MARK} {'; '.join(names)}" if names else ""
        rr["_qa_tip"] = " | ".join(f"{n}: {D.flag_info(n).meaning}" for n in names)
        rows.append(rr)
    qa_col = [("_qa", "QA")] if d.has_qa else []
    cols = [("session", "session"), ("date", "date"), ("method", "method"),
            ("plot_id", "plot"), ("genotype", "genotype")] + qa_col + [
            ("n", "n"), ("mean_m", "mean (m)"),
            ("std_m", "sd (m)"), ("median_m", "median (m)"), ("p05_m", "p05 (m)"),
            ("p95_m", "p95 (m)"), ("plant_count", "plants"), ("truth_mean_m", "truth (m)"),
            ("error_m", "error (m)"), ("truth_plant_count", "true plants"),
            ("n_frames", "frames")] + [(k, k) for k in extra]
    n_flagged = sum(1 for r in rows if r["_qa"])
    qa_text = (f" Rows marked {QA_MARK} (red) are flagged ({n_flagged} of {len(rows)}): their "
               "numbers may be wrong, check them first (hover the QA cell for the reason; sort "
               "by the QA column, or type a flag name, to list them together)." if n_flagged else
               " No row is flagged." if d.has_qa else " No QA flags in these results.")
    out.append("<h3>Plot by plot</h3><p class=\"muted\">Click a column header to sort; "
               "type to filter." + H.esc(qa_text) + "</p>" + H.filter_box("plots") +
               H.table(cols, rows, sortable=True, table_id="plots",
                       text_cols=("session", "date", "method", "plot_id", "genotype", "_qa"),
                       digits={"n": 0, "plant_count": 0, "truth_plant_count": 0, "n_frames": 0},
                       row_class=lambda r: "flagged" if r["_qa"] else None,
                       col_class={"_qa": "qa"}, titles={"_qa": "_qa_tip"}))
    return "".join(out)


def _hist_panels(d: D.ReportData, s: D.SessionInfo) -> list[dict]:
    bin_m = d.config.engine.hist_bin_m
    hist: dict = {}
    for h in d.hists:
        if h["session"] == s.name:
            hist.setdefault(h["plot_id"], {}).setdefault(h["method"], []).append(h)
    order = []
    for r in d.rows:
        if r["session"] == s.name and r["plot_id"] not in order:
            order.append(r["plot_id"])
    panels = []
    for pid in order:
        methods = {}
        for m, hs in hist.get(pid, {}).items():
            lo = np.array([h["bin_lo_m"] for h in hs], float)
            c = np.array([h["count"] for h in hs], float)
            idx = np.round(lo / bin_m).astype(np.int64)
            i0 = int(idx.min())
            counts = np.zeros(int(idx.max()) - i0 + 1)
            np.add.at(counts, idx - i0, c)
            methods[m] = ((np.arange(counts.size + 1) + i0) * bin_m, counts)
        methods = {m: methods[m] for m in D.METHOD_ORDER if m in methods} | \
            {m: v for m, v in methods.items() if m not in D.METHOD_ORDER}
        truth = _plot_truth(d, s, pid)
        means = {r["method"]: r["mean_m"] for r in d.rows
                 if r["session"] == s.name and r["plot_id"] == pid and _is_num(r["mean_m"])}
        panels.append({"plot_id": pid, "title": d.plot_label(pid), "methods": methods,
                       "truth": truth, "means": means})
    return panels


def _plot_truth(d: D.ReportData, s: D.SessionInfo, pid: str):
    if pid not in d.plot_ids:
        return None
    p = d.plot_ids.index(pid)
    if s.modality == "side_rgb":
        t = s.truth.get("height_m")
        if t is not None and s.plot_index is not None and len(t) == len(s.plot_index):
            return t[s.plot_index == p]
    else:
        h, pp = s.truth.get("plant_height_m"), s.truth.get("plant_plot_index")
        if h is not None and pp is not None and len(h) == len(pp):
            return h[pp == p]
    return None


def _hist_section(d: D.ReportData, page: _Page) -> str:
    out = []
    bin_m = d.config.engine.hist_bin_m
    for s in d.sessions:
        panels = _hist_panels(d, s)
        if not panels:
            continue
        has_truth = any(p["truth"] is not None and len(p["truth"]) for p in panels)
        title = f"{s.name} ({s.modality}, {s.date}): height histograms per plot"
        cap = (f"Share of each method's height samples per {100 * bin_m:.0f} cm bin "
               "(dashed: the plot mean)"
               + ("; grey: truth, dotted its mean" + (" (per-frame crop height)" if s.modality == "side_rgb"
                                     else " (height of every plant of the measured row)")
                  if has_truth else "") + ".")
        out.append(f"<h3>{H.esc(s.name)}</h3>" + page.add(
            F.plot_histograms(panels, bin_m=bin_m, title=title), f"hist-{s.name}", cap))
    return "".join(out) or "<p>No histograms.</p>"


def _labels(d: D.ReportData) -> dict[int, str]:
    return {i: p for i, p in enumerate(d.plot_ids)}


def _flagged_picks(d: D.ReportData, s: D.SessionInfo) -> tuple[list[dict], str]:
    """The session's flagged plots and the frame of each that its QA section draws first.

    Returns:
      ``[{"frame", "plot_id", "flags"}]`` (at most :data:`MAX_FLAGGED_PLOTS`, the
      middle frame of each plot's longest run), and the HTML that lists every flagged
      plot with what was drawn of it (empty when none is flagged).
    """
    plots = D.flagged_plots(d.rows, s.name)
    if not plots:
        return [], ""
    picks, lrows = [], []
    for k, fp in enumerate(plots):
        pid = fp["plot_id"]
        row = {"plot": d.plot_label(pid),
               "flags": "; ".join(f"{m}: {', '.join(n)}" for m, n in fp["by_method"].items())}
        if k >= MAX_FLAGGED_PLOTS:
            row["frame"] = f"not drawn (at most {MAX_FLAGGED_PLOTS} per session)"
        elif d.field_path is None or s.plot_index is None:
            row["frame"] = "not drawn (no season file with this session's plot_index)"
        else:
            f = D.plot_frame(s.plot_index, d.plot_ids.index(pid)) if pid in d.plot_ids else None
            if f is None:
                row["frame"] = "not drawn (no frame of the plot in the season file)"
            else:
                row["frame"] = f"frame {f}"
                picks.append({"frame": f, "plot_id": pid, "flags": fp["flags"]})
        lrows.append(row)
    left = len(plots) - MAX_FLAGGED_PLOTS
    text = (f"{len(plots)} plot(s) of this session have a flagged row: their numbers may be "
            "wrong. One frame of each (the middle of its longest run of frames) is drawn "
            "first below, titled with the plot and its flags."
            + (f" {left} more flagged plot(s) are left out of the figures (at most "
               f"{MAX_FLAGGED_PLOTS} per session)." if left > 0 else ""))
    html = (f"<h4>{QA_MARK} Flagged plots</h4>" + H.note(text, "warn") + H.table(
        [("plot", "plot"), ("flags", "flags (per method)"), ("frame", "frame drawn")], lrows,
        text_cols=("plot", "flags", "frame"), row_class=lambda r: "flagged",
        col_class={"flags": "qa"}))
    return picks, html


def _flags_caption(d: D.ReportData, picks: list[dict]) -> str:
    return "; ".join(f"{d.plot_label(p['plot_id'])}: {', '.join(p['flags'])} (frame {p['frame']})"
                     for p in picks)


def _frame_plot_id(d: D.ReportData, pi, f: int) -> str | None:
    """The plot id of frame ``f`` (None: not in a plot, or no plot_index)."""
    p = int(pi[f]) if pi is not None else -1
    return d.plot_ids[p] if 0 <= p < len(d.plot_ids) else None


def _plot_title(d: D.ReportData, pi, f: int, flags_of: dict, none: str) -> str:
    """A frame panel's plot label: ``P001 (G01)`` and, on a second line, its flags."""
    pid = _frame_plot_id(d, pi, f)
    if pid is None:
        return none
    fl = flags_of.get(pid)
    return d.plot_label(pid) + (f"\n{_qa_label(fl)}" if fl else "")


def _side_qa(d: D.ReportData, s: D.SessionInfo, page: _Page) -> str:
    arr = D.read_frame_results(d.frames_path, s.name, ("top_row_px", "height_m"))
    if "height_m" not in arr:
        return "<p>No per-frame results.</p>"
    out = []
    pi = s.plot_index
    h_truth = s.truth.get("height_m")
    top_truth = s.truth.get("top_row_px")
    picks, listing = _flagged_picks(d, s)
    out.append(listing)
    flags_of = {p["plot_id"]: p["flags"] for p in D.flagged_plots(d.rows, s.name)}

    def items_of(idx):
        return [{"frame": int(i), "label": _plot_title(d, pi, int(i), flags_of, "headland"),
                 "top": float(arr["top_row_px"][i]), "height": float(arr["height_m"][i]),
                 "truth": float(top_truth[i]) if top_truth is not None else None,
                 "truth_height": float(h_truth[i]) if h_truth is not None else None,
                 "flagged": _frame_plot_id(d, pi, int(i)) in flags_of}
                for i in idx]

    if d.field_path is not None and pi is not None:
        fidx = [p["frame"] for p in picks]
        if fidx:
            out.append(page.add(F.plot_side_frames(
                D.read_frames(d.field_path, s.name, fidx), items_of(fidx),
                ground_row_px=s.calibration.get("ground_row_px"),
                title=f"{s.name}: frames of flagged plots"), f"qa-flagged-{s.name}",
                f"{QA_MARK} Flagged plots, one frame each: {_flags_caption(d, picks)}. Check "
                "the detected crop upper boundary (the height line) against the crop before "
                "using these plots' numbers.", quantize=True))
        idx = [int(i) for i in D.sample_frames(pi, s.frames, MAX_SIDE_FRAMES) if i not in fidx]
        if idx:
            out.append(page.add(F.plot_side_frames(
                D.read_frames(d.field_path, s.name, idx), items_of(idx),
                ground_row_px=s.calibration.get("ground_row_px"),
                title=f"{s.name}: sampled frames"), f"side-frames-{s.name}",
                "Frames sampled evenly over the session's plots, with the detected crop "
                "upper boundary (the height line, frames.h5 top_row_px) and the true one.",
                quantize=True))
    runs = D.runs_of(pi) if pi is not None else []
    cal = s.calibration or None
    out.append(page.add(F.plot_side_trend(
        np.asarray(arr["height_m"], float),
        truth_m=np.asarray(h_truth, float) if h_truth is not None else None, runs=runs,
        labels=_labels(d), calibration=cal,
        title=f"{s.name}: height line over the session"), f"side-trend-{s.name}",
        "Per-frame crop height (left axis) and height-line row (right axis) over the "
        "session; shaded bands are plots, × marks frames where no line was found."))
    return "".join(out)


@functools.cache
def _frame_planes_jit():
    import jax

    from cropheight_jax.pipelines.depth import frame_planes
    return jax.jit(frame_planes, static_argnames=("cfg",))


def _depth_planes(depth: np.ndarray, calib: dict, cfg):
    """Y, Z, valid, band planes and Z_fr of one depth frame, exactly as the
    pipeline computes them (:func:`cropheight_jax.pipelines.depth.frame_planes`)."""
    import jax.numpy as jnp

    from cropheight_jax.pipelines.depth import DepthCalib
    p = _frame_planes_jit()(jnp.asarray(depth), DepthCalib.from_attrs(calib), cfg=cfg)
    return (np.asarray(p.Y), np.asarray(p.Z), np.asarray(p.valid), np.asarray(p.kept),
            float(p.z_front))


def _row(a: np.ndarray, i: int) -> np.ndarray:
    a = np.asarray(a)
    return a[i] if a.ndim == 2 else a


def _measured_calibration(s: D.SessionInfo) -> dict:
    """The depth calibration the session's heights were measured with: the session's, its
    pitch, mast height and roll the fitted ground's where run.json's ``ground_check`` says
    the run used that (``depth.ground_plane``)."""
    calib = dict(s.calibration or s.run.get("calibration") or {})
    g = s.run.get("ground_check") or {}
    if g.get("ground_plane") == "fitted" and calib:
        calib.update(camera_pitch_deg=g["fitted_camera_pitch_deg"],
                     mast_height_m=g["fitted_mast_height_m"])
        if g.get("fitted_roll_deg") is not None:
            calib["camera_roll_deg"] = g["fitted_roll_deg"]
    return calib


def _ground_text(g: dict) -> str | None:
    """The session parameters' line for run.json's ``ground_check`` (None: not checked)."""
    if not isinstance(g, dict) or g.get("offset_at_row_m") is None:
        return None
    used = ("heights measured above the fitted ground" if g.get("ground_plane") == "fitted"
            else "heights measured above the calibration's ground")
    edge = g.get("offset_at_view_edge_m")
    edge = "" if edge is None else f", {100 * float(edge):+.1f} cm at the frame's edge"
    lim = g.get("offset_limit_m")        # absent in runs before the noise-wide limit
    lim = "" if lim is None else f" (flagged beyond {100 * float(lim):.1f} cm)"
    return (f"fitted pitch {float(g['fitted_camera_pitch_deg']):.2f} deg, mast "
            f"{float(g['fitted_mast_height_m']):.3f} m{roll_text(g)}; the calibration puts "
            f"that ground {100 * float(g['offset_at_row_m']):+.1f} cm off at the measured row "
            f"({float(g['row_distance_m']):.2f} m){lim}{edge}; {used}")


def _depth_qa(d: D.ReportData, s: D.SessionInfo, page: _Page) -> str:
    small = D.frame_summary(d.frames_path, s.name)
    if "contour_empty" not in small:
        return "<p>No per-frame results.</p>"
    cfg = d.config.depth
    out = []
    pi = s.plot_index
    calib = _measured_calibration(s)
    truth_h, truth_x = s.truth.get("plant_height_m"), s.truth.get("plant_x_m")
    cam_x = s.truth.get("camera_x_m")
    runs = D.runs_of(pi) if pi is not None else []
    picks, listing = _flagged_picks(d, s)
    out.append(listing)
    flags_of = {p["plot_id"]: p["flags"] for p in D.flagged_plots(d.rows, s.name)}
    pick_of = {p["frame"]: p for p in picks}
    if runs:
        pick = np.unique(np.linspace(0, len(runs) - 1, min(MAX_DEPTH_FRAMES, len(runs)))
                         .round().astype(int))
        idx = [(runs[j][1] + runs[j][2]) // 2 for j in pick]
    else:
        idx = list(D.sample_frames(None, s.frames, MAX_DEPTH_FRAMES))
    # the flagged plots' frames first, then the sample (a frame once)
    idx = list(pick_of) + [int(f) for f in idx if int(f) not in pick_of]
    if d.field_path is not None and idx and calib:
        depth = D.read_frames(d.field_path, s.name, idx)
        for k, f in enumerate(idx):
            fr = D.read_frame_results(d.frames_path, s.name, start=f, stop=f + 1)
            Y, Z, valid, band, zf = _depth_planes(depth[k], calib, cfg)
            cx = _row(fr["contour_x_m"], 0)
            tx = th = None
            if truth_h is not None and truth_x is not None and cam_x is not None \
                    and len(cam_x) == s.frames:
                rel = truth_x - cam_x[f]
                fin = cx[np.isfinite(cx)]
                if fin.size:
                    inview = (rel >= fin.min()) & (rel <= fin.max())
                    tx, th = rel[inview], truth_h[inview]
            sh = small.get("shift_m")
            strip = (0.5 * abs(float(sh[f])) if cfg.frame_strip == "travel" and sh is not None
                     and np.isfinite(sh[f]) else None)
            lab = _plot_title(d, pi, f, flags_of, "alley")
            flagged = f in pick_of
            cap = ("Top: height above ground of every measured pixel, and of the pixels kept "
                   "as the front row (Z_fr as the pipeline finds it). Bottom: the point "
                   "cloud seen along the row with the band, and the frame's height contour "
                   "with its method-1 peaks (true plants in view: ×; shaded: the frame's "
                   "strip, where its peaks count).")
            if flagged:
                cap = (f"{QA_MARK} Flagged plot {_flags_caption(d, [pick_of[f]])}: check this "
                       "frame before using the plot's numbers. " + cap)
            out.append(page.add(F.plot_depth_frame(
                Y=Y, Z=Z, valid=valid, band=band, z_front=zf,
                band_m=(cfg.band_near_m, cfg.band_far_m), contour_x=cx,
                contour=fr["contour_m"][0], peak_x=fr["peak_x_m"][0],
                peak_h=fr["peak_height_m"][0], truth_x=tx, truth_h=th, strip_half_m=strip,
                title=f"{s.name}: frame {f} · {lab}",
                flagged=_frame_plot_id(d, pi, f) in flags_of),
                (f"qa-flagged-{s.name}-{pick_of[f]['plot_id']}" if flagged
                 else f"depth-frame-{s.name}-{f}"), cap, quantize=True))
    if runs:
        out.append(_registered(d, s, runs, page))
    elif pi is None:
        out.append("<p class=\"muted\">Registered contours need the season file's plot_index "
                   "(pass --field).</p>")
    return "".join(out)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def registered_panels(d: D.ReportData, s: D.SessionInfo, runs) -> list[dict]:
    """Method 2 recomputed per plot (its longest run of frames) for the figure.

    Returns:
      one dict per plot (plot order, at most :data:`MAX_REGISTERED_PLOTS`):
      ``plot_id, plant_count, title, x, contour, plant_x, plant_h, truth_x,
      truth_h, xlim`` (truth positions in the run's registered frame).
    """
    from cropheight_jax.pipelines.depth import above_local_ground, register_plot
    cfg = d.config.depth
    truth_h, truth_x = s.truth.get("plant_height_m"), s.truth.get("plant_x_m")
    truth_p, cam_x = s.truth.get("plant_plot_index"), s.truth.get("camera_x_m")
    longest: dict = {}
    for p, a, b in runs:
        if p not in longest or b - a > longest[p][1] - longest[p][0]:
            longest[p] = (a, b)
    rows_by = {(r["plot_id"], r["method"]): r for r in d.rows if r["session"] == s.name}
    flags_of = {p["plot_id"]: p["flags"] for p in D.flagged_plots(d.rows, s.name)}
    panels = []
    for p in sorted(longest)[:MAX_REGISTERED_PLOTS]:
        a, b = longest[p]
        arr = D.read_frame_results(d.frames_path, s.name, ("contour_m", "contour_x_m", "shift_m",
                                                            "contour_z_m", "ground_level_m",
                                                            "ground_pixels"), start=a, stop=b)
        contour = arr["contour_m"]
        if "ground_level_m" in arr and "ground_pixels" in arr:    # as the engine measured it
            contour, _, _ = above_local_ground(
                contour, arr["contour_x_m"], np.zeros((len(contour), 0), np.float32),
                np.zeros((len(contour), 0), np.float32), arr["ground_level_m"],
                arr["ground_pixels"], arr["shift_m"], cfg=cfg)
        r = register_plot(contour, arr["contour_x_m"], arr["shift_m"], cfg=cfg,
                          contour_z_m=arr.get("contour_z_m"))
        pid = d.plot_ids[p] if p < len(d.plot_ids) else str(p)
        tx = th = None
        if truth_h is not None and truth_x is not None and truth_p is not None \
                and cam_x is not None and len(cam_x) == s.frames:
            sel = truth_p == p
            tx, th = truth_x[sel] - cam_x[a], truth_h[sel]
        ok = np.isfinite(r.global_contour_m)
        xlim = (float(r.global_x_m[ok].min()), float(r.global_x_m[ok].max())) if ok.any() else None
        row = rows_by.get((pid, "registered"), {})
        tc, tm, pc = row.get("truth_plant_count"), row.get("truth_mean_m"), row.get("plant_count")
        mh = float(r.mean_height_m)
        title = (f"{d.plot_label(pid)}: {r.plant_count} plants"
                 + (f" (table: {int(pc)})" if _is_num(pc) and int(pc) != r.plant_count else "")
                 + (f" (truth {int(tc)})" if _is_num(tc) else "")
                 + (f", mean {mh:.2f} m" if np.isfinite(mh) else "")
                 + (f" (truth {tm:.2f})" if _is_num(tm) else "")
                 + (f"\n{_qa_label(flags_of[pid])}" if pid in flags_of else ""))
        panels.append({"plot_id": pid, "plant_count": int(r.plant_count), "title": title,
                       "x": r.global_x_m, "contour": r.global_contour_m,
                       "plant_x": r.plant_x_m, "plant_h": r.plant_height_m,
                       "hidden_x": r.hidden_x_m, "hidden_bound": r.hidden_bound_m, "truth_x": tx,
                       "truth_h": th, "xlim": xlim, "n_plots": len(longest)})
    return panels


def _registered(d: D.ReportData, s: D.SessionInfo, runs, page: _Page) -> str:
    panels = registered_panels(d, s, runs)
    if not panels:
        return ""
    n = panels[0]["n_plots"]
    more = (f" Only the first {MAX_REGISTERED_PLOTS} of {n} plots are drawn."
            if n > MAX_REGISTERED_PLOTS else "")
    return page.add(F.plot_registered(panels, title=f"{s.name}: registered global contours",
                                      max_panels=MAX_REGISTERED_PLOTS),
                    f"depth-registered-{s.name}",
                    "Method 2: each plot's frames registered into one global contour "
                    f"(estimator {d.config.depth.registered_estimator!r}), the plants seen on it "
                    "(filled), the plants inferred hidden under it (open, drawn at the "
                    "contour that covers them; counted, without a height) and, when known, the true plants; recomputed from frames.h5 with the "
                    "installed cropheight_jax (a count that differs from plot_heights.csv is "
                    "shown as 'table: N')." + more)


def _qa_section(d: D.ReportData, page: _Page, modality: str) -> str:
    out = []
    for s in d.sessions:
        if s.modality != modality:
            continue
        body = _side_qa(d, s, page) if modality == "side_rgb" else _depth_qa(d, s, page)
        out.append(f"<h3>{H.esc(s.name)} <span class=\"muted\">{H.esc(s.date)}</span></h3>"
                   + body)
    return "".join(out)


def _run_section(d: D.ReportData) -> str:
    run = d.run
    inp = run.get("input") or {}
    meta = [("cropheight_jax version", run.get("cropheight_jax_version", "?")),
            ("input", inp.get("path", "?")),
            ("input size", f"{inp.get('size_bytes', 0) / 1e6:.1f} MB" if inp.get("size_bytes")
             else "?"),
            ("input modified", inp.get("mtime", "?")),
            ("season file used for images and truth", d.field_path or "none"),
            ("results directory", d.results_dir)]
    out = [H.table([("k", "item"), ("v", "value")], [{"k": k, "v": str(v)} for k, v in meta],
                   text_cols=("k", "v"))]
    srows = []
    for s in d.sessions:
        r = s.run
        srows.append({"session": s.name, "modality": s.modality, "frames": r.get("frames"),
                      "plots": r.get("plots"), "missing": r.get("missing_frames"),
                      "seconds": r.get("seconds"), "compile": r.get("compile_seconds"),
                      "fps": r.get("frames_per_s"), "steady": r.get("steady_frames_per_s")})
    out.append("<h3>Timing</h3>" + H.table(
        [("session", "session"), ("modality", "modality"), ("frames", "frames"),
         ("plots", "plots"), ("missing", "no result"), ("seconds", "time (s)"),
         ("compile", "first batch (s)"), ("fps", "frames/s"), ("steady", "steady frames/s")],
        srows, text_cols=("session", "modality"),
        digits={"seconds": 2, "compile": 2, "fps": 1, "steady": 1}))
    # frames without a result and why
    why = []
    for s in d.sessions:
        arr = D.frame_summary(d.frames_path, s.name)
        for item in D.missing_reasons(s.modality, arr, s.plot_index):
            why.append({"session": s.name, "reason": item["reason"], "count": item["count"],
                        "frames": ", ".join(map(str, item["frames"]))
                        + (" ..." if item["count"] > len(item["frames"]) else "")})
        for pm in s.run.get("plots_without_result") or []:
            why.append({"session": s.name, "reason": "plot/method with no height sample (n = 0)",
                        "count": 1, "frames": pm})
    out.append("<h3>Frames and plots without a result</h3>")
    out.append(H.table([("session", "session"), ("reason", "reason"), ("count", "frames"),
                        ("frames", "frame indices")], why,
                       text_cols=("session", "reason", "frames")) if why
               else "<p>Every frame gave a result.</p>")
    # session-level parameters
    par = []
    for s in d.sessions:
        r = s.run
        if "hue_band" in r:
            b = r["hue_band"]
            par.append({"session": s.name, "what": "hue band (OpenCV HSV) / level",
                        "value": (f"H {b.get('h_lo')}–{b.get('h_hi')}, S {b.get('s_lo')}–"
                                  f"{b.get('s_hi')}, V {b.get('v_lo')}–{b.get('v_hi')}, level "
                                  f"{float(b.get('level', math.nan)):.3f}; segmentation "
                                  f"{r.get('segmentation', '?')}")})
        if "calibration" in r:
            par.append({"session": s.name, "what": "calibration",
                        "value": ", ".join(f"{k}={v:g}" if isinstance(v, (int, float)) else
                                           f"{k}={v}" for k, v in r["calibration"].items())})
        for key, what in (("frames_estimator", "frames estimator"),
                          ("registered_estimator", "registered estimator")):
            if key in r:
                par.append({"session": s.name, "what": what, "value": r[key]})
        gt = _ground_text(r.get("ground_check"))
        if gt is not None:
            par.append({"session": s.name, "what": "ground check", "value": gt})
        sp = r.get("plant_spacing_m")
        if isinstance(sp, dict) and "value" in sp:
            src = ("the session's plant_spacing_m attribute"
                   if sp.get("source") == "session attribute" else
                   "the configuration's (the session has no plant_spacing_m attribute: the "
                   "plant counts assume it)")
            par.append({"session": s.name, "what": "plant spacing",
                        "value": f"{float(sp['value']):g} m, {src}"})
        fat = r.get("edge_fattening_px")
        if isinstance(fat, dict) and fat.get("value"):
            src = ("the session's edge_fattening_px attribute"
                   if fat.get("source") == "session attribute" else "the configuration's")
            par.append({"session": s.name, "what": "edge fattening",
                        "value": f"{int(fat['value'])} px dropped at depth edges, {src}"})
    if par:
        out.append("<h3>Session parameters</h3>" + H.table(
            [("session", "session"), ("what", "parameter"), ("value", "value")], par,
            text_cols=("session", "what", "value")))
    try:
        toml = d.config.to_toml()
    except Exception:  # pragma: no cover - config always serialises
        toml = str(run.get("config"))
    out.append(f"<h3>Configuration</h3><details><summary>effective configuration (TOML, "
               f"<code>--config</code> accepts it)</summary><pre>{H.esc(toml)}</pre></details>")
    return "".join(out)


# ----------------------------------------------------------------------------- entry point
def write_report(results_dir, *, field_path=None, out_html=None, inline: bool = False,
                 log=None) -> str:
    """Writes the season report of a results directory; returns the HTML path.

    Args:
      results_dir: the output directory of ``process_season.py`` (with run.json,
        plot_heights.csv, plot_histograms.csv, frames.h5).
      field_path: the season file for frame images, plot boundaries and truth
        (default: ``run.json["input"]["path"]`` if that file exists).
      out_html: the HTML file (default ``RESULTS_DIR/report/index.html``); the
        figures go beside it.
      inline: embed the figures in the HTML (one self-contained file).
      log: called with status lines.

    Raises:
      CropHeightError: matplotlib is missing, the results directory is
        incomplete, or the page cannot be written.
    """
    F.require_matplotlib()
    t0 = time.perf_counter()
    log = log or (lambda s: None)
    d = D.load(results_dir, field_path=field_path)
    if out_html is None:
        out_html = os.path.join(d.results_dir, "report", "index.html")
    out_html = os.path.abspath(os.fspath(out_html))
    html_dir = os.path.dirname(out_html)
    try:
        os.makedirs(html_dir, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create the report folder: {e.strerror}", file=html_dir) from None
    if not os.access(html_dir, os.W_OK | os.X_OK):
        raise OutputError("the report folder is not writable", file=html_dir)
    stem = os.path.splitext(os.path.basename(out_html))[0]
    prefix = f"{_slug(stem)}-fig-"
    for old in glob.glob(os.path.join(glob.escape(html_dir), prefix + "*.png")):
        try:
            os.remove(old)
        except OSError:
            pass
    tmpdir = tempfile.mkdtemp(prefix=".report.", dir=html_dir) if inline else None
    page = _Page(out_html, tmpdir or html_dir, prefix, inline)
    try:
        sections = [("qa-flags", "Quality flags", _qa_summary_section(d, D.qa_summary(d))),
                    ("summary", "Summary", _summary_section(d)),
                    ("season", "Season", _season_section(d, page)),
                    ("histograms", "Histograms", _hist_section(d, page))]
        from cropheight_jax.report.fieldmap import field_map_section
        fmap = field_map_section(d.results_dir, page)   # plots with geometry (#19)
        if fmap:
            sections.insert(2, ("field-map", "Field map", fmap))
        log(f"report: tables and histograms ({time.perf_counter() - t0:.1f} s)")
        if any(s.modality == "side_rgb" for s in d.sessions):
            sections.append(("qa-side", "QA: side view", _qa_section(d, page, "side_rgb")))
        if any(s.modality == "depth" for s in d.sessions):
            sections.append(("qa-depth", "QA: depth", _qa_section(d, page, "depth")))
        log(f"report: QA figures ({time.perf_counter() - t0:.1f} s)")
        sections.append(("run", "Run", _run_section(d)))
        now = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
        title = f"Crop height season report — {d.field_name or os.path.basename(d.results_dir)}"
        subtitle = (f"{len(d.sessions)} sessions · {len(d.plot_ids)} plots · cropheight_jax "
                    f"{d.run.get('cropheight_jax_version', '?')} · generated {now}")
        doc = H.page(title=title, subtitle=subtitle, sections=sections)
        from cropheight_jax.io.atomic import write_bytes_atomic
        write_bytes_atomic(out_html, doc.encode("utf-8"))
    finally:
        if tmpdir:
            shutil.rmtree(tmpdir, ignore_errors=True)
    log(f"report: {out_html} ({len(page.files)} figures, {time.perf_counter() - t0:.1f} s)")
    return out_html
