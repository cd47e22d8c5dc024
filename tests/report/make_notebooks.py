"""Generates the research notebooks in ``notebooks/`` (outputs stripped).

    python tests/report/make_notebooks.py          # (re)writes notebooks/*.ipynb
    python tests/report/make_notebooks.py --check  # exit 1 if they are out of date

The notebooks only call the package (public kernels, pipeline functions and
the API); nothing is defined in them but plotting helpers. Their field size
comes from the environment (``CROPHEIGHT_NB_PLOTS``, ``CROPHEIGHT_NB_FRAMES``)
so tests can run them on a tiny field.
"""
from __future__ import annotations

import os
import sys

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
NB_DIR = os.path.join(ROOT, "notebooks")

SETUP_NOTE = """\
The field is synthetic, written to a temporary directory, with truth known by
construction. Its size comes from the environment so the notebook runs in well
under a minute on a laptop CPU (first calls include JAX compilation):
`CROPHEIGHT_NB_PLOTS` (plots, default 3) and `CROPHEIGHT_NB_FRAMES` (frames per plot,
default 10)."""


def side_notebook():
    c = []
    c.append(new_markdown_cell("""\
# Side-view colour method, stage by stage

Seed method 1 (Wang et al., *Visual measurement method of crop height based on colour
feature in harvesting robot*, SN Applied Sciences 2023): a side-view camera sees the
crop; the crop's upper boundary row in the image, through the calibration, gives the
crop height. This notebook follows one frame through every stage with the package's
public kernels (`cropheight_jax.kernels.*`) and pipeline functions, then runs the whole
session with `cropheight_jax.run_frames` and compares it with the truth.

""" + SETUP_NOTE))
    c.append(new_code_cell("""\
import os
import tempfile

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import cropheight_jax as ch
from cropheight_jax.kernels import color, contours, filters, morphology, pyramid
from cropheight_jax.pipelines import side_rgb

# Kernels are pure functions with static options: jitting a call compiles it once, which
# is much faster than running its dozens of operations one by one (eager mode).
def jit(fn, *static):
    return jax.jit(fn, static_argnames=static)

N_PLOTS = int(os.environ.get("CROPHEIGHT_NB_PLOTS", "3"))
FRAMES_PER_PLOT = int(os.environ.get("CROPHEIGHT_NB_FRAMES", "10"))
SCENE = "cluttered"   # a brown hillside right above the crop: the hardest scene

workdir = tempfile.mkdtemp(prefix="cropheight_nb01_")
field = ch.make_synthetic_field(os.path.join(workdir, "field.h5"), modality="side_rgb",
                                n_plots=N_PLOTS, frames_per_plot=FRAMES_PER_PLOT,
                                side_scenes=(SCENE,), side_shape=(360, 640), seed=1)
season = ch.open_season(field)
session = season.sessions[f"{SCENE}_side"]
cfg = ch.SideConfig()          # the paper's parameters
calib = session.calibration    # mm_per_px, ground_row_px
truth_top = session.truth("top_row_px")
truth_h = session.truth("height_m")
print(session.n_frames, "frames of", session.frame_shape, "calibration", calib)"""))
    c.append(new_markdown_cell("""\
## 1. The crop's colour band: a global scan over many frames

`estimate_hue_band` votes the crop hue from the rows where the crop fills the frame in
frames sampled over the whole session (the engine passes 32), then places the
saturation / value bounds between the crop and the background just above it (the
fault tolerance of the paper's global scan)."""))
    c.append(new_code_cell("""\
idx = np.linspace(0, session.n_frames - 1, min(16, session.n_frames)).round().astype(int)
sample = np.stack([session.read(i, i + 1)[0] for i in idx])
band = side_rgb.estimate_hue_band(sample, cfg=cfg)
print("band (h_lo, h_hi, s_lo, s_hi, v_lo, v_hi, level):", band.as_tuple())"""))
    c.append(new_markdown_cell("""\
## 2. Pyramid, HSV and hue segmentation (eq. 5)

The inter-frame sum needs the last `cfg.interframe_window` frames (the paper sums frames
n-2, n-1, n); everything runs at pyramid level `cfg.pyramid_levels` on planar channels."""))
    c.append(new_code_cell("""\
n = session.n_frames // 2
w = cfg.interframe_window
window = session.read(n - w + 1, n + 1)                        # frames n-w+1 .. n, uint8
pyr = jit(pyramid.pyr_down_levels, "levels")
r, g, b = (pyr(jnp.asarray(window[..., k]), levels=cfg.pyramid_levels) for k in range(3))
hue, sat, val = jit(color.rgb_to_hsv_planes)(r, g, b)
lo, hi = band.bounds()
mask = jit(color.hue_band_mask)(hue, sat, val, lo, hi)         # eq. 5, (w, h, w') bool
gray = jit(color.gray_planes)(r, g, b)                         # eq. 6
segmented = jnp.where(mask, jnp.maximum(gray, 1), 0)

fig, ax = plt.subplots(1, 4, figsize=(16, 3.2))
ax[0].imshow(window[-1]); ax[0].set_title(f"frame {n}")
ax[1].imshow(np.asarray(hue[-1]), cmap="hsv", vmin=0, vmax=180); ax[1].set_title("hue (OpenCV 0-180)")
ax[2].imshow(np.asarray(mask[-1]), cmap="gray"); ax[2].set_title("in the colour band")
ax[3].imshow(np.asarray(segmented[-1]), cmap="gray"); ax[3].set_title("segmented gray")
for a in ax: a.set_axis_off()
plt.show()"""))
    c.append(new_markdown_cell("""\
## 3. Inter-frame sum, large-window mean filter, binarisation (eq. 7), closing (eq. 8)

The normalised sum of the segmented frames of the window turns isolated false positives
and holes into densities; the mean filter and the band's binarisation level keep regions
where the crop dominates; dilation then erosion fills gaps narrower than the square."""))
    c.append(new_code_cell("""\
occupancy = mask.astype(jnp.float32).mean(axis=0)              # inter-frame sum / w
smoothed = jit(filters.box_mean, "size")(occupancy, size=cfg.mean_filter_size)
binary = smoothed >= band.level                                # eq. 7
closed = jit(morphology.close, "size")(binary, size=cfg.morphology_size)   # eq. 8

fig, ax = plt.subplots(1, 4, figsize=(16, 3.2))
for a, (im, t) in zip(ax, [(occupancy, "inter-frame sum (share of frames)"),
                           (smoothed, f"{cfg.mean_filter_size}x{cfg.mean_filter_size} mean"),
                           (binary, f"binarised at {float(band.level):.2f}"),
                           (closed, f"closed ({cfg.morphology_size}x{cfg.morphology_size})")]):
    a.imshow(np.asarray(im), cmap="gray"); a.set_title(t); a.set_axis_off()
plt.show()"""))
    c.append(new_markdown_cell("""\
## 4. Horizontal-edge Sobel and the height line

A column's boundary is a rising transition of the closed image that the Sobel dy
operator sees as a horizontal edge, at the top of the lowest long run of crop (the
whole-frame rule; the pipeline additionally tracks the line from frame to frame in an
ROI and interpolates the crossing to sub-pixel). The frame's line is a trimmed mean over
columns, mapped back to full resolution; the calibration turns it into metres."""))
    c.append(new_code_cell("""\
sobel = jit(filters.sobel_dy)(closed)
edges = jit(contours.rising_edges)(closed) & (sobel > 0)
h_work = closed.shape[0]
long_run = jit(contours.long_run_below, "min_run")(
    closed, min_run=max(1, round(cfg.min_run_frac * h_work)))
starts = edges & long_run
col_top = jnp.where(starts.any(axis=0), jit(contours.last_true_row)(starts), h_work)
col_ok = (col_top > 0) & (col_top < h_work)
line = jit(contours.trimmed_mean, "trim")(col_top.astype(jnp.float32), col_ok, trim=cfg.line_trim)
top_row = float(pyramid.rows_to_full(line, levels=cfg.pyramid_levels))
height = float(side_rgb.height_m_from_top_row(np.float32(top_row), **calib))
print(f"frame {n}: height line at row {top_row:.1f} (truth {truth_top[n]:.1f}), "
      f"height {height:.3f} m (truth {truth_h[n]:.3f} m)")

scale = 2 ** cfg.pyramid_levels
fig, ax = plt.subplots(1, 2, figsize=(14, 3.6))
ax[0].imshow(np.asarray(sobel), cmap="RdBu_r"); ax[0].set_title("Sobel dy of the closed image")
ax[1].imshow(window[-1])
cols = np.flatnonzero(np.asarray(col_ok))
ax[1].plot(cols * scale, pyramid.rows_to_full(col_top[cols].astype(jnp.float32),
                                              levels=cfg.pyramid_levels), ",", color="yellow")
ax[1].axhline(top_row, color="red", label="height line")
ax[1].axhline(truth_top[n], color="cyan", ls="--", label="truth")
ax[1].legend(loc="lower right"); ax[1].set_title("per-column boundary and the frame's line")
for a in ax: a.set_axis_off()
plt.show()"""))
    c.append(new_markdown_cell("""\
## 5. The whole session with the jitted pipeline

`cropheight_jax.prepare_session` estimates the session's hue band once (from frames
sampled over the whole session); `cropheight_jax.run_frames` then streams the session
through `side_rgb.process_batch` in fixed-shape batches (ROI tracking and the
inter-frame ring carried across batches)."""))
    c.append(new_code_cell("""\
prepared = ch.prepare_session(session)
print("hue band of the session:", prepared.hue_band)
res = ch.run_frames(prepared)
err = res["height_m"] - truth_h
print(f"frame {n} through the pipeline: row {res['top_row_px'][n]:.1f} (stage by stage above: {top_row:.1f})")
print(f"per-frame error: mean {np.nanmean(err) * 100:+.2f} cm, mean |error| "
      f"{np.nanmean(np.abs(err)) * 100:.2f} cm, frames without a line: {int(np.isnan(err).sum())}")

pidx = session.plot_index
fig, ax = plt.subplots(figsize=(12, 3.5))
ax.plot(truth_h, "k--", label="truth")
ax.plot(res["height_m"], ".-", color="tab:red", label="measured")
for p in np.unique(pidx[pidx >= 0]):
    f = np.flatnonzero(pidx == p)
    ax.axvspan(f[0] - 0.5, f[-1] + 0.5, color="tab:blue", alpha=0.06 + 0.06 * (p % 2))
ax.set_xlabel("frame"); ax.set_ylabel("crop height (m)"); ax.legend(); ax.grid(alpha=0.3)
plt.show()"""))
    c.append(new_code_cell("""\
rows = ch.run_plots(prepared, frames=res).rows     # the season run's rows for this session
print(f"{'plot':6s} {'genotype':8s} {'n':>3s} {'mean m':>8s} {'truth m':>8s} {'error cm':>9s}")
for r in rows:
    print(f"{r['plot_id']:6s} {r['genotype']:8s} {r['n']:3d} {r['mean_m']:8.3f} "
          f"{r['truth_mean_m']:8.3f} {(r['mean_m'] - r['truth_mean_m']) * 100:+9.2f}")
season.close()"""))
    c.append(new_markdown_cell("""\
## 6. The plots on the field map

With the `[gis]` extra, the synthetic field also comes with a field map (plot polygons,
GeoJSON) and the rig's RTK GNSS track (NMEA). `plot_index` is then rewritten from where
the camera looked (`cropheight assign-plots`), the session processed, and the plot means
drawn where the plots lie (`plot_heights.geojson`, the report's field map)."""))
    c.append(new_code_cell("""\
try:
    import pynmea2, pyproj, shapely  # the [gis] extra
except ImportError:
    print("pip install 'cropheight-jax[gis]' for this section")
else:
    from IPython.display import display
    from cropheight_jax.engine.run import process_season
    from cropheight_jax.report.fieldmap import load_geojson, plot_field_map
    from cropheight_jax.synth.geo import assign_generated
    geo_field = ch.make_synthetic_field(os.path.join(workdir, "geo.h5"), modality="side_rgb",
                                        n_plots=N_PLOTS, frames_per_plot=FRAMES_PER_PLOT,
                                        side_scenes=(SCENE,), side_shape=(360, 640), seed=1,
                                        geo=True)
    agree = assign_generated(geo_field)   # map + NMEA track -> plot_index
    print({s: f"{100 * a:.1f} % of frames as the generator placed them" for s, a in agree.items()})
    geo_res = process_season(geo_field, os.path.join(workdir, "geo_results"), progress=False)
    display(plot_field_map(load_geojson(geo_res.out_dir)))"""))
    return _notebook(c)


def depth_notebook():
    c = []
    c.append(new_markdown_cell("""\
# Top-down depth method, stage by stage

Seed method 2 (Jin et al., *Top Down Approach to Height Histogram Estimation of
Biomass Sorghum in the Field*, IS&T Electronic Imaging 2018): a depth camera on a mast
looks down at the rows; the nearest row is kept, its height contour is extracted per
frame, and plant heights come either from the peaks of each frame's contour
(method 1, `frames`) or from the peaks of a global contour registered over all frames
of a plot (method 2, `registered`). One frame goes through every stage with the public
kernels (`cropheight_jax.kernels.geometry`, `peaks`) and pipeline functions, then the
whole session runs with `cropheight_jax.run_frames`.

""" + SETUP_NOTE))
    c.append(new_code_cell("""\
import os
import tempfile

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import cropheight_jax as ch
from cropheight_jax.kernels import geometry, peaks
from cropheight_jax.pipelines import depth

# Kernels are pure functions with static options: jitting a call compiles it once, which
# is much faster than running its dozens of operations one by one (eager mode).
def jit(fn, *static):
    return jax.jit(fn, static_argnames=static)

N_PLOTS = int(os.environ.get("CROPHEIGHT_NB_PLOTS", "3"))
FRAMES_PER_PLOT = int(os.environ.get("CROPHEIGHT_NB_FRAMES", "10"))

workdir = tempfile.mkdtemp(prefix="cropheight_nb02_")
field = ch.make_synthetic_field(os.path.join(workdir, "field.h5"), modality="depth",
                                n_plots=N_PLOTS, frames_per_plot=FRAMES_PER_PLOT,
                                depth_setups=("A",), seed=3)
season = ch.open_season(field)
session = season.sessions["depth_A"]
cfg = ch.DepthConfig()
calib = depth.DepthCalib.from_attrs(session.calibration)
plant_h = session.truth("plant_height_m")
plant_plot = session.truth("plant_plot_index")
pidx = session.plot_index
print(session.n_frames, "frames of", session.frame_shape, "calibration", session.calibration)"""))
    c.append(new_markdown_cell("""\
## 1. Point cloud: deprojection and the robot frame

Pinhole deprojection (`x = (u - cx) z / fx`, `y = -(v - cy) z / fy`), then the pitch and
mast height: `Y = h + y cos θ - z sin θ` (height above ground) and `Z = y sin θ + z cos θ`
(horizontal distance towards the rows)."""))
    c.append(new_code_cell("""\
f = int(np.flatnonzero(pidx == min(1, N_PLOTS - 1)).mean())    # middle frame of the 2nd plot
d = jnp.asarray(session.read(f, f + 1)[0])
x, y, z, valid = jit(geometry.deproject)(d, calib.fx, calib.fy, calib.cx, calib.cy,
                                         calib.depth_scale_m)
if getattr(cfg, "depth_smooth_radius", 0) > 0:
    # stereo noise reduction: edge-aware mean of z (tolerance grows with z^2), then x, y
    # again; the noise is the session's, estimated from its frames (the stereo model's at least)
    from cropheight_jax.pipelines import depth_row
    est = depth_row.session_noise(session.read_frames, session.n_frames,
                                  session.calibration["depth_scale_m"], cfg=cfg)
    noise_1m = depth.noise_at_1m(calib, cfg=cfg, noise_1m=est)
    print(f"depth noise at 1 m: estimated {1e3 * est:.2f} mm, smoothing with {1e3 * float(noise_1m):.2f} mm")
    z = jit(geometry.edge_aware_mean, "radius", "k_sigma")(
        z, valid, noise_1m, radius=cfg.depth_smooth_radius, k_sigma=cfg.depth_smooth_k_sigma)
    x, y = jit(geometry.camera_xy)(z, calib.fx, calib.fy, calib.cx, calib.cy)
X, Y, Z = jit(geometry.to_robot_frame)(x, y, z, calib.camera_pitch_deg, calib.mast_height_m)
Yn, Zn, Xn, vn = (np.asarray(a) for a in (Y, Z, X, valid))

sub = np.flatnonzero(vn.ravel())[::8]
fig, ax = plt.subplots(1, 3, figsize=(17, 3.8))
ax[0].imshow(np.where(vn, np.asarray(d), np.nan), cmap="magma"); ax[0].set_title(f"depth, frame {f}")
im = ax[1].imshow(np.where(vn, Yn, np.nan), cmap="viridis", vmin=0); ax[1].set_title("height above ground Y (m)")
plt.colorbar(im, ax=ax[1])
ax[2].scatter(Zn.ravel()[sub], Yn.ravel()[sub], s=0.3, c=Xn.ravel()[sub], cmap="coolwarm")
ax[2].set_xlabel("Z (m)"); ax[2].set_ylabel("Y (m)"); ax[2].set_title("point cloud seen along the row")
plt.show()"""))
    c.append(new_markdown_cell("""\
## 2. The front-row filter

The paper's rule takes the mean Z of each column's minimum of the radial image
`Z² + (h - Y)²`; the package's default (`cfg.front_row = "mode"`) takes the nearest dense
mode of Z over above-ground pixels, which a tall row behind a short one does not move.
Pixels in a band around the front row's distance are kept."""))
    c.append(new_code_cell("""\
radial = jit(geometry.radial_image)(Y, Z, calib.mast_height_m)
z_radial = jit(geometry.front_row_radial)(radial, Z, valid)
z_mode = jit(geometry.front_row_mode, "bin_m", "z_max_m", "ground_m", "min_frac", "min_prominence",
             "smooth_bins", "stride")(Y, Z, valid, bin_m=cfg.mode_bin_m, z_max_m=cfg.max_range_m,
                       ground_m=cfg.ground_clearance_m, min_frac=cfg.mode_min_frac,
                       min_prominence=cfg.mode_min_prominence,
                       smooth_bins=cfg.mode_smooth_bins, stride=cfg.mode_stride)
band = jit(geometry.band_mask, "near_m", "far_m")(Z, valid, z_mode, near_m=cfg.band_near_m,
                                                  far_m=cfg.band_far_m)
print(f"front row: radial rule Z = {float(z_radial):.3f} m, mode rule Z = {float(z_mode):.3f} m")

fig, ax = plt.subplots(1, 2, figsize=(13, 3.8))
ax[0].imshow(np.where(np.asarray(band), Yn, np.nan), cmap="viridis", vmin=0)
ax[0].set_title("front-row band: height Y (m)")
ax[1].hist(Zn[vn & (Yn > cfg.ground_clearance_m)], bins=120, range=(0, 6), color="grey")
for zz, lab in [(float(z_mode), "mode"), (float(z_radial), "radial")]:
    ax[1].axvline(zz, ls="--", label=f"{lab}: {zz:.2f} m")
ax[1].set_xlabel("Z of above-ground pixels (m)"); ax[1].legend()
plt.show()"""))
    c.append(new_markdown_cell("""\
## 3. The height contour

Per column, the highest kept pixel; on the default metric grid each column's footprint
is resampled onto `cfg.grid_size` samples of `cfg.grid_step_m` along X. The pipeline's
`depth.frame_contour` does the same in one call."""))
    c.append(new_code_cell("""\
ymax, x_at, z_at = jit(geometry.column_max)(Y, band, X, z)
grid = depth.metric_grid(cfg)
contour = jit(geometry.grid_resample, "x0_m", "step_m", "size", "max_span")(
    ymax, x_at, 0.5 * z_at / calib.fx, x0_m=float(grid[0]), step_m=cfg.grid_step_m,
    size=cfg.grid_size, max_span=cfg.grid_max_span)
pipe_contour, pipe_x, pipe_z = jit(depth.frame_contour, "cfg")(d, calib, cfg=cfg)[:3]
a, b = np.asarray(contour), np.asarray(pipe_contour)
print(f"{np.isfinite(a).sum()} of {a.size} grid samples measured; same samples as "
      f"depth.frame_contour: {np.array_equal(np.isfinite(a), np.isfinite(b))}, largest "
      f"difference {np.nanmax(np.abs(a - b)) * 1000:.3f} mm")

fig, ax = plt.subplots(figsize=(12, 3))
ax.plot(grid, a, lw=0.8)
ax.set_xlabel("X relative to the camera (m)"); ax.set_ylabel("height (m)"); ax.grid(alpha=0.3)
ax.set_title(f"height contour of frame {f}")
plt.show()"""))
    c.append(new_markdown_cell("""\
## 4. Method 1 on this frame: median filter, Hamming smoothing, peaks

Peaks are samples larger than their ±L neighbours on the smoothed contour; their heights
are read on the median-filtered one. (In the pipeline each frame keeps only the peaks of
the strip it is responsible for, `cfg.frame_strip = "travel"`, so neighbouring frames do
not count a plant twice.)"""))
    c.append(new_code_cell("""\
med, smooth = jit(depth.smooth_contours, "cfg")(contour, cfg=cfg)
pk = np.asarray(jit(peaks.local_peaks, "half_window")(smooth, half_window=cfg.samples("peak")))
cam_x = session.truth("camera_x_m")
fig, ax = plt.subplots(figsize=(12, 3.6))
ax.plot(grid, np.asarray(contour), lw=0.8, color="grey", label="contour")
ax.plot(grid, np.asarray(med), lw=1.2, label="median filtered")
ax.plot(grid[pk], np.asarray(med)[pk], "v", color="tab:red", label=f"peaks ({pk.sum()})")
if cam_x is not None:
    rel = session.truth("plant_x_m") - cam_x[f]
    inview = (rel > grid[0]) & (rel < grid[-1])
    ax.plot(rel[inview], plant_h[inview], "x", color="k", label="true plants")
ax.set_xlabel("X relative to the camera (m)"); ax.set_ylabel("height (m)"); ax.legend(); ax.grid(alpha=0.3)
plt.show()"""))
    c.append(new_markdown_cell("""\
## 5. The whole session: depth method 1 (`frames`) vs method 2 (`registered`)

`run_frames` gives every frame's contour, peaks and registration shift; method 2
registers each plot's frames (`depth.register_plot`) into a global contour and counts
its plants."""))
    c.append(new_code_cell("""\
prepared = ch.prepare_session(session)
res = ch.run_frames(prepared)
plots = np.unique(pidx[pidx >= 0])
fig, ax = plt.subplots(1, len(plots), figsize=(4.2 * len(plots), 3.2), squeeze=False)
for a, p in zip(ax[0], plots):
    fr = pidx == p
    m1 = res["peak_height_m"][fr].ravel()
    m1 = m1[np.isfinite(m1)]
    reg = depth.register_plot(res["contour_m"][fr], res["contour_x_m"][fr], res["shift_m"][fr], cfg=cfg)
    truth = plant_h[plant_plot == p]
    bins = np.arange(0, 3.05, 0.05)
    a.hist(truth, bins=bins, color="grey", alpha=0.4, label=f"truth ({truth.size} plants)")
    a.hist(m1, bins=bins, histtype="step", lw=1.5, label=f"method 1 ({m1.size} peaks)")
    a.hist(reg.plant_height_m, bins=bins, histtype="step", lw=1.5,
           label=f"method 2 ({reg.plant_count} plants)")
    lo, hi = np.percentile(np.concatenate([truth, m1, reg.plant_height_m]), [1, 99])
    a.set_xlim(lo - 0.2, hi + 0.2)
    a.set_title(season.plots.plot_id[p]); a.set_xlabel("height (m)"); a.legend(fontsize=7)
plt.show()"""))
    c.append(new_code_cell("""\
rows = ch.run_plots(prepared, frames=res).rows
print(f"{'plot':6s} {'method':10s} {'n':>4s} {'mean m':>7s} {'truth m':>7s} {'plants':>6s} {'true':>5s}")
for r in rows:
    pc = "" if r["plant_count"] is None else r["plant_count"]
    tc = "" if r["truth_plant_count"] is None else r["truth_plant_count"]
    print(f"{r['plot_id']:6s} {r['method']:10s} {r['n']:4d} {r['mean_m']:7.3f} "
          f"{r['truth_mean_m']:7.3f} {pc!s:>6s} {tc!s:>5s}")
season.close()"""))
    return _notebook(c)


def _notebook(cells):
    nb = new_notebook(cells=cells)
    nb.metadata = {"kernelspec": {"display_name": "Python 3", "language": "python",
                                  "name": "python3"},
                   "language_info": {"name": "python"}}
    for i, cell in enumerate(nb.cells):
        cell["id"] = f"cell-{i:02d}"      # stable ids: regenerating gives identical files
        if cell.cell_type == "code":
            cell.outputs = []
            cell.execution_count = None
    nbformat.validate(nb)
    return nb


NOTEBOOKS = {"01_side_view_walkthrough.ipynb": side_notebook,
             "02_depth_walkthrough.ipynb": depth_notebook}


def render(name: str) -> str:
    return nbformat.writes(NOTEBOOKS[name](), version=4) + "\n"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    check = "--check" in argv
    stale = []
    os.makedirs(NB_DIR, exist_ok=True)
    for name in NOTEBOOKS:
        path = os.path.join(NB_DIR, name)
        text = render(name)
        old = open(path, encoding="utf-8").read() if os.path.exists(path) else None
        if old != text:
            stale.append(name)
            if not check:
                with open(path, "w", encoding="utf-8") as fh:
                    fh.write(text)
    if check and stale:
        print("out of date: " + ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
