"""One-screen text summaries of a run (per-session speed, error against truth)."""
from __future__ import annotations

import math

import numpy as np


def roll_text(ground_check: dict) -> str:
    """``", roll +1.2 deg"`` for run.json's ``ground_check`` with a fitted roll, else ``""``
    (the run summary and the report)."""
    roll = ground_check.get("fitted_roll_deg")
    return "" if roll is None else f", roll {float(roll):+.1f} deg"


def format_summary(res) -> str:
    """Per session: frames, plots, missing, time, frames/s (steady), compile time; then a
    note for each depth session whose plant spacing is the configuration's rather than
    the session's ``plant_spacing_m`` attribute (its plant counts depend on it), and for
    each depth session measured above the ground fitted to its frames rather than the
    one its calibration gives (``depth.ground_plane``)."""
    head = f"{'session':<18}{'modality':<10}{'frames':>8}{'plots':>7}{'no result':>10}" \
           f"{'time s':>9}{'frames/s':>10}{'steady/s':>10}{'compile s':>10}"
    lines = [head, "-" * len(head)]
    for s in res.sessions:
        lines.append(f"{s.name[:17]:<18}{s.modality:<10}{s.frames:>8}{s.plots:>7}"
                     f"{s.missing_frames:>10}{s.seconds:>9.2f}{s.fps:>10.1f}"
                     f"{s.steady_fps:>10.1f}{s.compile_seconds:>10.2f}")
    for s in res.sessions:
        sp = (s.details or {}).get("plant_spacing_m")
        if isinstance(sp, dict) and sp.get("source") == "config":
            lines.append(f"note: {s.name}: no plant_spacing_m attribute; its plant counts and "
                         f"hidden plants assume the configured {sp['value']:g} m between "
                         f"plants (give the trial's: ingest.py --plant-spacing-m, or "
                         f"depth.plant_spacing_m in the config)")
        g = (s.details or {}).get("ground_check")
        if isinstance(g, dict) and g.get("ground_plane") == "fitted":
            lines.append(f"note: {s.name}: heights measured above the ground fitted to its "
                         f"frames (pitch {g['fitted_camera_pitch_deg']:.2f} deg, mast "
                         f"{g['fitted_mast_height_m']:.3f} m{roll_text(g)}), not its "
                         f"calibration's")
    return "\n".join(lines)


def truth_errors(rows) -> dict:
    """Mean absolute per-plot error (% of truth) per (session, method) where truth is known."""
    acc: dict = {}
    for r in rows:
        t, m = r.get("truth_mean_m"), r.get("mean_m")
        if t is None or m is None or not (np.isfinite(t) and np.isfinite(m)) or t <= 0:
            continue
        key = (r["session"], r["method"])
        e = acc.setdefault(key, {"height": [], "count": []})
        e["height"].append(abs(m - t) / t * 100)
        tc, c = r.get("truth_plant_count"), r.get("plant_count")
        if tc and c is not None:
            e["count"].append(abs(c - tc) / tc * 100)
    return {k: {"height_pct": float(np.mean(v["height"])),
                "count_pct": float(np.mean(v["count"])) if v["count"] else math.nan,
                "plots": len(v["height"])} for k, v in acc.items()}


def format_truth_table(rows) -> str:
    """Per plot: measured mean vs truth, then per (session, method) mean error."""
    out = [f"{'session':<18}{'method':<12}{'plot':<8}{'genotype':<10}{'n':>6}{'mean m':>9}"
           f"{'truth m':>9}{'err %':>8}{'plants':>8}{'truth':>7}"]
    for r in rows:
        t = r.get("truth_mean_m")
        m = r.get("mean_m")
        err = abs(m - t) / t * 100 if t and np.isfinite(t) and np.isfinite(m) else math.nan
        pc = "" if r.get("plant_count") is None else str(r["plant_count"])
        tc = "" if r.get("truth_plant_count") is None else str(r["truth_plant_count"])
        out.append(f"{r['session'][:17]:<18}{r['method']:<12}{r['plot_id']:<8}"
                   f"{str(r.get('genotype') or '')[:9]:<10}{r['n']:>6}{m:>9.3f}{t:>9.3f}"
                   f"{err:>8.2f}{pc:>8}{tc:>7}")
    out.append("")
    out.append("mean absolute per-plot error against truth:")
    for (sess, meth), e in truth_errors(rows).items():
        c = "" if math.isnan(e["count_pct"]) else f", plant count {e['count_pct']:.1f} %"
        out.append(f"  {sess:<18}{meth:<12} height {e['height_pct']:.2f} %{c}")
    return "\n".join(out)
