"""The report's field map: plots drawn where they lie (from ``plot_heights.geojson``),
one panel per session coloured by its plot means, flagged plots marked.

Reads only the GeoJSON the engine wrote (plain ``json``; no shapely needed).
Coordinates are WGS84 lon/lat, drawn in local metres east/north of the field's
centre (equirectangular, exact enough over a field).
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from cropheight_jax.report import figures as F

#: Method drawn for a session: the first of these it has.
MAP_METHODS = ("color", "registered", "frames")
FLAG_COLOR = "#d62728"
EMPTY_COLOR = "#dddddd"


def load_geojson(results_dir: str) -> dict | None:
    """``plot_heights.geojson`` of a results directory, or None when absent/unreadable."""
    path = os.path.join(results_dir, "plot_heights.geojson")
    try:
        with open(path, encoding="utf-8") as fh:
            fc = json.load(fh)
    except (OSError, ValueError):
        return None
    if not isinstance(fc, dict) or not isinstance(fc.get("features"), list):
        return None
    return fc


def _rings(geom: dict) -> list[np.ndarray]:
    if geom.get("type") == "Polygon":
        polys = [geom["coordinates"]]
    elif geom.get("type") == "MultiPolygon":
        polys = geom["coordinates"]
    else:
        return []
    return [np.asarray(p[0], float)[:, :2] for p in polys if p]


def map_layers(fc: dict) -> tuple[list[tuple[str, str]], list[dict]]:
    """[(session, method)] drawn, and per plot {plot_id, rings (local m), values:
    {session: (mean or None, qa_flags)}}."""
    feats = fc["features"]
    keys = sorted({k[:-len(".mean_m")] for f in feats for k in f["properties"]
                   if k.endswith(".mean_m") and k.count(".") >= 2})
    by_session: dict[str, list[str]] = {}
    for k in keys:
        s, m = k.rsplit(".", 1)
        by_session.setdefault(s, []).append(m)
    layers = [(s, next(m for m in MAP_METHODS + tuple(ms) if m in ms))
              for s, ms in by_session.items()]
    all_xy = [r for f in feats for r in _rings(f.get("geometry") or {})]
    if not all_xy:
        return layers, []
    xy = np.concatenate(all_xy)
    lon0, lat0 = xy[:, 0].mean(), xy[:, 1].mean()
    kx, ky = 111320.0 * math.cos(math.radians(lat0)), 110540.0
    plots = []
    for f in feats:
        p = f["properties"]
        rings = [np.column_stack([(r[:, 0] - lon0) * kx, (r[:, 1] - lat0) * ky])
                 for r in _rings(f.get("geometry") or {})]
        vals = {s: (p.get(f"{s}.{m}.mean_m"), p.get(f"{s}.{m}.qa_flags") or "")
                for s, m in layers}
        plots.append({"plot_id": p.get("plot_id"), "rings": rings, "values": vals})
    return layers, plots


def plot_field_map(fc: dict, *, title: str = "Field map: plot means per session"):
    """The figure (one panel per session, its own colour scale; red outline and
    '!' = a qa_flags entry; grey = no height)."""
    import matplotlib
    from matplotlib import cm, colors
    from matplotlib.patches import Polygon
    layers, plots = map_layers(fc)
    n = max(1, len(layers))
    ncols, nrows = F._grid(n, 3)
    fig = F.new_figure(4.2 * ncols, 3.6 * nrows)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    xy = np.concatenate([r for p in plots for r in p["rings"]]) if plots else np.zeros((1, 2))
    pad = 0.05 * max(np.ptp(xy[:, 0]), np.ptp(xy[:, 1]), 1.0)
    for ax, (s, m) in zip(axes, layers):
        vals = [p["values"][s][0] for p in plots]
        good = [v for v in vals if isinstance(v, (int, float)) and math.isfinite(v)]
        lo, hi = (min(good), max(good)) if good else (0.0, 1.0)
        if hi - lo < 1e-6:
            lo, hi = lo - 0.05, hi + 0.05
        norm = colors.Normalize(lo, hi)
        cmap = matplotlib.colormaps["viridis"]
        for p, v in zip(plots, vals):
            flagged = bool(p["values"][s][1])
            ok = isinstance(v, (int, float)) and math.isfinite(v)
            for r in p["rings"]:
                ax.add_patch(Polygon(r, closed=True, facecolor=cmap(norm(v)) if ok else
                                     EMPTY_COLOR, edgecolor=FLAG_COLOR if flagged else "#333333",
                                     linewidth=2.0 if flagged else 0.6,
                                     hatch="//" if flagged else None))
            if p["rings"] and flagged:
                c = p["rings"][0].mean(axis=0)
                ax.text(c[0], c[1], "!", color=FLAG_COLOR, ha="center", va="center",
                        fontsize=12, fontweight="bold")
        ax.set_xlim(xy[:, 0].min() - pad, xy[:, 0].max() + pad)
        ax.set_ylim(xy[:, 1].min() - pad, xy[:, 1].max() + pad)
        ax.set_aspect("equal")
        ax.set_title(f"{s} ({m})", fontsize=9)
        ax.set_xlabel("east (m)", fontsize=8)
        ax.set_ylabel("north (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        sm = cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, ax=ax, shrink=0.8, label="plot mean (m)")
    for ax in axes[len(layers):]:
        ax.set_axis_off()
    fig.suptitle(title, fontsize=10)
    return fig


def field_map_section(results_dir: str, page) -> str | None:
    """The report section's HTML (a figure), or None without a usable GeoJSON."""
    fc = load_geojson(results_dir)
    if fc is None:
        return None
    layers, plots = map_layers(fc)
    if not layers or not plots:
        return None
    n_flag = sum(1 for p in plots for s, _ in layers if p["values"][s][1])
    return page.add(plot_field_map(fc), "field-map",
                    f"Plots where they lie in the field (plot_heights.geojson, WGS84; drawn in "
                    f"metres east/north of the field's centre), coloured by each session's plot "
                    f"means (its own scale); red hatched with '!': a plot row with qa_flags "
                    f"({n_flag} in all); grey: no height.")
