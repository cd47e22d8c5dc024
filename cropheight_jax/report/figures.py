"""The report's figures (matplotlib, Agg canvas, no pyplot state).

Every function returns a :class:`matplotlib.figure.Figure` drawn on its own
Agg canvas, so building a report never touches the caller's pyplot backend
(a notebook keeps its inline backend). :func:`save_png` writes one; photo-like
figures are palette-quantised to stay small.

matplotlib is the optional ``[report]`` extra: :func:`require_matplotlib`
turns its absence into one :class:`~cropheight_jax.errors.CropHeightError`.
"""
from __future__ import annotations

import datetime as _dt
import math

import numpy as np

from cropheight_jax.errors import CropHeightError

#: Colour and legend label of each method.
METHOD_STYLE = {
    "color": ("#d62728", "colour (side view)"),
    "frames": ("#1f77b4", "frames (method 1)"),
    "registered": ("#2ca02c", "registered (method 2)"),
}
TRUTH_COLOR = "#555555"
#: Title colour of a flagged plot's frame (QA).
FLAGGED_COLOR = "#b71c1c"
#: Dots per inch of every figure.
DPI = 80
#: Most panels in one small-multiples figure.
MAX_PANELS = 48


def require_matplotlib():
    """Imports matplotlib (Agg) or raises a one-line CropHeightError naming the extra."""
    import importlib
    try:
        matplotlib = importlib.import_module("matplotlib")
        importlib.import_module("matplotlib.backends.backend_agg")
        importlib.import_module("matplotlib.figure")
    except ImportError:
        raise CropHeightError("the report needs matplotlib, which is not installed: "
                              "pip install 'cropheight-jax[report]'") from None
    return matplotlib


def new_figure(width_in: float, height_in: float):
    """A Figure on its own Agg canvas (constrained layout)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_png(fig, path: str, *, quantize: bool = False) -> str:
    """Writes ``fig`` as PNG (atomically); ``quantize``: 256-colour palette (photos, images)."""
    from cropheight_jax.io.atomic import atomic_path
    with atomic_path(path, suffix=".png") as tmp:
        if quantize:
            from PIL import Image
            fig.canvas.draw()
            rgba = np.asarray(fig.canvas.buffer_rgba())
            img = Image.fromarray(np.ascontiguousarray(rgba[..., :3]))
            img = img.quantize(colors=256, method=Image.Quantize.FASTOCTREE)
            img.save(tmp, format="PNG", optimize=True)
        else:
            fig.savefig(tmp, format="png", dpi=DPI)
    return path


def _grid(n: int, ncols_max: int):
    ncols = max(1, min(ncols_max, n))
    return ncols, int(math.ceil(n / ncols))


def _dates(labels):
    """ISO dates -> datetime.date list, or None if any does not parse."""
    try:
        return [_dt.date.fromisoformat(str(d)) for d in labels]
    except ValueError:
        return None


# ----------------------------------------------------------------------------- histograms
def plot_histograms(panels: list[dict], *, bin_m: float, title: str):
    """Small multiples: one panel per plot, methods overlaid, truth filled grey.

    Args:
      panels: ``[{"title": str, "methods": {method: (edges (k+1,), counts (k,))},
        "truth": (n,) array or None, "means": {method: mean}}, ...]`` (at most
        :data:`MAX_PANELS` drawn); means are drawn dashed, the truth mean dotted.
      bin_m: histogram bin width (truth is binned on the same aligned bins).
      title: figure title.
    """
    n = min(len(panels), MAX_PANELS)
    ncols, nrows = _grid(n, 4)
    fig = new_figure(2.9 * ncols + 0.3, 2.1 * nrows + 0.7)
    axes = fig.subplots(nrows, ncols, squeeze=False)   # own x range: plots differ a lot
    handles = {}
    for i, ax in enumerate(axes.ravel()):
        if i >= n:
            ax.set_visible(False)
            continue
        p = panels[i]
        t = p.get("truth")
        if t is not None:
            t = np.asarray(t, float)
            t = t[np.isfinite(t)]
        if t is not None and t.size:
            lo = int(np.floor(t.min() / bin_m + 1e-9))
            hi = int(np.floor(t.max() / bin_m + 1e-9)) + 1
            edges = np.arange(lo, hi + 1) * bin_m
            c, _ = np.histogram(t, bins=edges)
            handles["truth"] = ax.stairs(100.0 * c / t.size, edges, fill=True,
                                         color=TRUTH_COLOR, alpha=0.25, label="truth")
            ax.axvline(float(t.mean()), color=TRUTH_COLOR, ls=":", lw=1.2)
        for method, (edges, counts) in p["methods"].items():
            tot = counts.sum()
            if tot <= 0:
                continue
            color, label = METHOD_STYLE.get(method, ("k", method))
            handles[method] = ax.stairs(100.0 * counts / tot, edges, color=color, lw=1.6,
                                        label=label)
            if method in p.get("means", {}):
                ax.axvline(p["means"][method], color=color, ls="--", lw=1.0)
        lo_hi = [(e[0], e[-1]) for e, c in p["methods"].values() if c.sum() > 0]
        if t is not None and t.size:
            lo_hi.append((t.min(), t.max()))
        if lo_hi:
            lo, hi = min(a for a, _ in lo_hi), max(b for _, b in lo_hi)
            ax.set_xlim(lo - 2 * bin_m, hi + 2 * bin_m)
        ax.set_title(p["title"], fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
        if i % ncols == 0:
            ax.set_ylabel("% of samples", fontsize=8)
        if i + ncols >= n:
            ax.set_xlabel("height (m)", fontsize=8)
    sup = title if len(panels) <= MAX_PANELS else f"{title} (first {MAX_PANELS} of {len(panels)} plots)"
    fig.suptitle(sup, fontsize=11)
    if handles:
        order = [k for k in ("truth", *METHOD_STYLE) if k in handles]
        fig.legend([handles[k] for k in order], [handles[k].get_label() for k in order],
                   loc="outside lower center", ncols=len(order), fontsize=8, frameon=False)
    return fig


# ----------------------------------------------------------------------------- season view
def plot_growth(stats: dict, *, title: str = "Height per genotype over the season"):
    """Per-genotype mean ± sd over session dates, one panel per method.

    Args:
      stats: :func:`cropheight_jax.report.data.genotype_stats` output.
    """
    methods = [m for m in ("color", "frames", "registered") if m in stats] + \
        [m for m in stats if m not in METHOD_STYLE]
    n = max(len(methods), 1)
    fig = new_figure(min(4.6 * n, 14) + 1.6, 3.6)
    axes = fig.subplots(1, n, squeeze=False)[0]
    import matplotlib as mpl
    cmap = mpl.colormaps["tab20" if _n_genotypes(stats) > 10 else "tab10"]
    gen_index = {g: i for i, g in enumerate(sorted({g for m in stats.values() for g in m}))}
    lines = {}
    for ax, method in zip(axes, methods):
        for g, pts in sorted(stats[method].items()):
            labels = [p[0] or p[1] for p in pts]
            xd = _dates(labels)
            x = xd if xd is not None else list(range(len(pts)))
            m = np.array([p[2] for p in pts])
            s = np.array([p[3] for p in pts])
            t = np.array([p[4] for p in pts])
            c = cmap(gen_index[g] % cmap.N)
            eb = ax.errorbar(x, m, yerr=np.where(np.isfinite(s), s, 0.0), color=c, marker="o",
                             ms=4, lw=1.4, capsize=3, label=g)
            lines.setdefault(g, eb)
            if np.isfinite(t).any():
                ax.plot(x, t, color=c, ls=":", marker="x", ms=5, lw=1.0)
            if xd is None:
                ax.set_xticks(range(len(pts)), labels, rotation=30, fontsize=7)
        ax.set_title(METHOD_STYLE.get(method, ("k", method))[1], fontsize=10)
        ax.set_ylabel("height (m)")
        ax.grid(alpha=0.3)
        ax.tick_params(axis="x", labelrotation=30, labelsize=8)
    if not methods:
        axes[0].text(0.5, 0.5, "no plot rows", ha="center", va="center")
    fig.suptitle(title + "  (error bars: ±1 sd; dotted ×: truth)", fontsize=11)
    if lines:
        keys = list(lines)[:20]
        fig.legend([lines[k] for k in keys], keys, loc="outside right upper", fontsize=8,
                   title="genotype", title_fontsize=8, frameon=False)
    return fig


def _n_genotypes(stats) -> int:
    return len({g for m in stats.values() for g in m})


# ----------------------------------------------------------------------------- side view QA
def plot_side_frames(frames: np.ndarray, items: list[dict], *, ground_row_px: float | None,
                     title: str):
    """Sampled side-view frames with the detected height line (red) and truth (cyan).

    Args:
      frames: (k, H, W, 3) uint8 RGB.
      items: per frame ``{"frame": int, "label": str, "top": float, "truth": float|None,
        "height": float, "truth_height": float|None}`` and optionally ``"flagged": bool``
        (a frame of a plot with QA flags: its title in red).
      ground_row_px: the calibration's root row (dotted, if inside the frame).
    """
    k = len(frames)
    ncols, nrows = _grid(k, 2)
    h, w = frames.shape[1:3]
    aspect = h / w
    pw = 5.2
    fig = new_figure(pw * ncols, pw * aspect * nrows + 0.9)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    stride = max(1, int(math.ceil(w / 520)))
    for i, ax in enumerate(axes.ravel()):
        ax.set_axis_off()
        if i >= k:
            continue
        it = items[i]
        ax.imshow(frames[i, ::stride, ::stride], extent=(-0.5, w - 0.5, h - 0.5, -0.5),
                  interpolation="antialiased")
        if it.get("truth") is not None and np.isfinite(it["truth"]):
            ax.axhline(it["truth"], color="cyan", ls="--", lw=1.6, label="truth")
        if np.isfinite(it["top"]):
            ax.axhline(it["top"], color="red", lw=1.6, label="detected")
        if ground_row_px is not None and 0 <= ground_row_px < h:
            ax.axhline(ground_row_px, color="white", ls=":", lw=1.0)
        ht = f"{it['height']:.3f} m" if np.isfinite(it["height"]) else "no line"
        tt = (f" (truth {it['truth_height']:.3f})" if it.get("truth_height") is not None
              and np.isfinite(it["truth_height"]) else "")
        ax.set_title(f"frame {it['frame']} · {it['label']} · {ht}{tt}", fontsize=8,
                     **({"color": FLAGGED_COLOR} if it.get("flagged") else {}))
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
    sep = "\n" if ncols == 1 else "  "          # one panel: too narrow for one line
    fig.suptitle(title + sep + "(red: detected height line, cyan dashed: truth)", fontsize=10)
    return fig


def _plot_spans(ax, runs, labels, *, y_text: float | None = None):
    for j, (plot, a, b) in enumerate(runs):
        ax.axvspan(a - 0.5, b - 0.5, color="#e8eef8" if j % 2 == 0 else "#f4f4f4", zorder=0)
        ax.text((a + b - 1) / 2, 1.0, labels.get(plot, str(plot)), transform=ax.get_xaxis_transform(),
                ha="center", va="bottom", fontsize=7, clip_on=False)


def plot_side_trend(height_m: np.ndarray, *, truth_m: np.ndarray | None, runs, labels: dict,
                    calibration: dict | None, title: str):
    """Per-frame height over the session (detected vs truth), plots shaded.

    Args:
      height_m: (N,) detected height per frame (NaN: no line).
      truth_m: (N,) truth height or None.
      runs: ``[(plot, start, stop), ...]`` contiguous frames of each plot.
      labels: plot index -> label.
      calibration: ``{"mm_per_px", "ground_row_px"}`` for a row axis on the right.
    """
    n = len(height_m)
    fig = new_figure(11.0, 3.4)
    ax = fig.subplots()
    x = np.arange(n)
    _plot_spans(ax, runs, labels)
    if truth_m is not None:
        ax.plot(x, truth_m, color="k", ls="--", lw=1.2, label="truth")
    ax.plot(x, height_m, color=METHOD_STYLE["color"][0], lw=1.3, marker=".", ms=3,
            label="detected")
    miss = ~np.isfinite(height_m)
    if miss.any():
        ax.plot(x[miss], np.zeros(miss.sum()), "x", color="red", transform=ax.get_xaxis_transform(),
                clip_on=False, label=f"no line ({miss.sum()})")
    ax.set_xlim(-0.5, max(n - 0.5, 0.5))
    ax.set_xlabel("frame")
    ax.set_ylabel("crop height (m)")
    ax.grid(alpha=0.3)
    if calibration and calibration.get("mm_per_px"):
        s = calibration["mm_per_px"] / 1000.0
        g = calibration["ground_row_px"]
        sec = ax.secondary_yaxis("right", functions=(lambda hm: g - hm / s, lambda r: (g - r) * s))
        sec.set_ylabel("height line row (px)")
    ax.legend(loc="lower right", fontsize=8, ncols=3)
    ax.set_title(title, fontsize=10, pad=14)
    return fig


# ----------------------------------------------------------------------------- depth QA
def plot_depth_frame(*, Y: np.ndarray, Z: np.ndarray, valid: np.ndarray, band: np.ndarray,
                     z_front: float, band_m: tuple[float, float], contour_x: np.ndarray,
                     contour: np.ndarray, peak_x: np.ndarray, peak_h: np.ndarray,
                     truth_x: np.ndarray | None, truth_h: np.ndarray | None,
                     strip_half_m: float | None, title: str, flagged: bool = False):
    """One depth frame: height image, front-row band, Z-Y profile, contour with peaks.

    Args:
      Y, Z: (H, W) height above ground and horizontal distance (m) per pixel.
      valid: (H, W) pixels with a measurement; band: (H, W) pixels in the front-row band.
      z_front: the front row's distance Z_fr (NaN: none); band_m: (near, far) extent.
      contour_x, contour: (K,) the frame's height contour.
      peak_x, peak_h: method-1 peaks (NaN-padded).
      truth_x, truth_h: plants of the measured row in view (frame X) or None.
      strip_half_m: half width of the frame's peak strip (|X| <= it), or None.
      flagged: a frame of a plot with QA flags (its title in red).
    """
    fig = new_figure(11.5, 7.4)
    (a0, a1), (a2, a3) = fig.subplots(2, 2)
    hv = Y[band] if band.any() else Y[valid] if valid.any() else np.array([1.0])
    vmax = float(np.nanpercentile(hv, 99.5)) * 1.05 if hv.size else 1.0
    vmax = max(vmax, 0.1)
    import matplotlib as mpl
    cmap = mpl.colormaps["viridis"].with_extremes(bad="#dddddd")
    im = a0.imshow(np.where(valid, Y, np.nan), cmap=cmap, vmin=0, vmax=vmax,
                   interpolation="nearest")
    a0.set_title("height above ground Y (m), all measured pixels", fontsize=9)
    fig.colorbar(im, ax=a0, shrink=0.85)
    a1.imshow(np.where(band, Y, np.nan), cmap=cmap, vmin=0, vmax=vmax, interpolation="nearest")
    zt = f"Z_fr = {z_front:.2f} m, band {z_front - band_m[0]:.2f}–{z_front + band_m[1]:.2f} m" \
        if np.isfinite(z_front) else "no front row found"
    a1.set_title(f"front-row band ({zt})", fontsize=9)
    for a in (a0, a1):
        a.set_xlabel("column u", fontsize=8)
        a.set_ylabel("row v", fontsize=8)
        a.tick_params(labelsize=7)
    # Z-Y profile of a pixel subsample (looking along the row)
    vv = np.flatnonzero(valid.ravel())
    if vv.size:
        step = max(1, vv.size // 20000)
        sel = vv[::step]
        inb = band.ravel()[sel]
        a2.scatter(Z.ravel()[sel][~inb], Y.ravel()[sel][~inb], s=1, c="#aaaaaa", lw=0,
                   rasterized=True, label="other rows / ground")
        a2.scatter(Z.ravel()[sel][inb], Y.ravel()[sel][inb], s=1, c="#2ca02c", lw=0,
                   rasterized=True, label="front-row band")
    if np.isfinite(z_front):
        for zz in (z_front - band_m[0], z_front + band_m[1]):
            a2.axvline(zz, color="k", ls="--", lw=0.8)
        a2.axvline(z_front, color="k", lw=1.0)
    a2.set_xlabel("horizontal distance Z (m)", fontsize=8)
    a2.set_ylabel("height Y (m)", fontsize=8)
    a2.set_title("point cloud seen along the row", fontsize=9)
    a2.legend(loc="upper right", fontsize=7, markerscale=6)
    a2.grid(alpha=0.3)
    # contour and peaks
    ok = np.isfinite(contour) & np.isfinite(contour_x)
    xs = np.isfinite(contour_x)                     # NaN heights break the line (no measurement)
    a3.plot(contour_x[xs], contour[xs], color="#1f77b4", lw=1.0, label="height contour")
    pk = np.isfinite(peak_x) & np.isfinite(peak_h)
    a3.plot(peak_x[pk], peak_h[pk], "v", color="#d62728", ms=6, label=f"peaks ({pk.sum()})")
    if truth_x is not None and truth_h is not None and len(truth_x):
        a3.plot(truth_x, truth_h, "x", color="k", ms=6, label=f"true plants ({len(truth_x)})")
    if strip_half_m is not None and np.isfinite(strip_half_m):
        a3.axvspan(-strip_half_m, strip_half_m, color="#fff2cc", zorder=0, label="frame strip")
    if ok.any():
        a3.set_xlim(float(contour_x[ok].min()), float(contour_x[ok].max()))
    a3.set_xlabel("X along travel, relative to the camera (m)", fontsize=8)
    a3.set_ylabel("height (m)", fontsize=8)
    a3.set_title("frame contour and method-1 peaks", fontsize=9)
    a3.legend(loc="lower right", fontsize=7)
    a3.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10, **({"color": FLAGGED_COLOR} if flagged else {}))
    return fig


def plot_registered(panels: list[dict], *, title: str, max_panels: int = 12):
    """Each plot's registered global contour with the counted plants.

    Args:
      panels: ``[{"title", "x" (G,), "contour" (G,), "plant_x" (M,), "plant_h" (M,),
        "hidden_x" (Q,) and "hidden_bound" (Q,) (optional: plants inferred under the
        profile, drawn at the contour that covers them),
        "truth_x" (T,) or None, "truth_h" (T,) or None, "xlim" (lo, hi) or None}, ...]``.
    """
    n = min(len(panels), max_panels)
    ncols, nrows = _grid(n, 2)
    fig = new_figure(6.2 * ncols, 2.3 * nrows + 0.7)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    handles = {}
    for i, ax in enumerate(axes.ravel()):
        if i >= n:
            ax.set_visible(False)
            continue
        p = panels[i]
        handles["c"], = ax.plot(p["x"], p["contour"], color="#2ca02c", lw=1.0,
                                label="global contour")     # NaN (no frame covers it) breaks
        handles["p"], = ax.plot(p["plant_x"], p["plant_h"], "v", color="#d62728", ms=6,
                                label="plants seen")
        if p.get("hidden_x") is not None and len(p["hidden_x"]):
            handles["h"], = ax.plot(p["hidden_x"], p["hidden_bound"], "v", mfc="none",
                                    color="#d62728", ms=5, label="hidden plants (inferred)")
        if p.get("truth_x") is not None and len(p["truth_x"]):
            handles["t"], = ax.plot(p["truth_x"], p["truth_h"], "x", color="k", ms=6,
                                    label="true plants")
        if p.get("xlim") is not None:
            ax.set_xlim(*p["xlim"])
        ax.set_title(p["title"], fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.set_ylabel("height (m)", fontsize=8)
        if i + ncols >= n:
            ax.set_xlabel("registered X from the plot's first frame (m)", fontsize=8)
    sup = title if len(panels) <= max_panels else f"{title} (first {max_panels} of {len(panels)} plots)"
    fig.suptitle(sup, fontsize=10)
    if handles:
        fig.legend(list(handles.values()), [h.get_label() for h in handles.values()],
                   loc="outside lower center", ncols=len(handles), fontsize=8, frameon=False)
    return fig


def close(fig) -> None:
    """Releases a figure's memory (no pyplot registry involved)."""
    fig.clear()


__all__ = ["METHOD_STYLE", "close", "new_figure", "plot_depth_frame", "plot_growth",
           "plot_histograms", "plot_registered", "plot_side_frames", "plot_side_trend",
           "require_matplotlib", "save_png"]
