"""The two methods the engine runs: per-modality adapters between the season
reader and the jitted pipelines (each a :class:`~cropheight_jax.engine.method.Method`).

A runner knows, for one session: how to prepare session-level parameters
(the hue band from sampled frames; the depth session's measured row), the
pipeline's initial state, one jitted step per batch, which per-frame arrays it
produces, and how per-frame results become per-plot height samples. The
runners hold no season-sized data: per-frame results go to checkpoint parts on
disk and are streamed back for aggregation.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Iterable

import numpy as np

from cropheight_jax.config import RunConfig
from cropheight_jax.engine.devices import frame_sharding
from cropheight_jax.engine.method import Method, PlotResults, PlotSamples, Truth
from cropheight_jax.errors import CropHeightError, SeasonFormatError
from cropheight_jax.io.season import Session

__all__ = ["DepthRunner", "RUNNERS", "SideRunner", "check_frame_shape", "make_method",
           "sample_indices", "PlotSamples"]


#: points the session's ground check fits (``session_ground_fit``: one compiled fit for
#: every frame shape)
GROUND_CHECK_POINTS = 16384
#: entries of DepthRunner.ground (the checkpoint's ``ground__fit``)
GROUND_FIELDS = 7


def sample_indices(n: int, k: int) -> np.ndarray:
    """``k`` frame indices spread evenly over ``[0, n)`` (all of them if n <= k)."""
    if n <= k:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, k).round().astype(np.int64))


def check_frame_shape(method: Method) -> None:
    """Raises SeasonFormatError when the method's session has frames smaller than
    the pipeline's smallest frame (``method.min_frame_shape()``)."""
    min_shape = method.min_frame_shape()
    if min_shape is None:
        return
    session = method.session
    hmin, wmin = min_shape
    h, w = session.frame_shape[:2]
    if h < hmin or w < wmin:
        raise SeasonFormatError(
            f"expected frames of at least {hmin} x {wmin} pixels (H x W) for the "
            f"{session.modality} method with this config (pyramid levels and window sizes), "
            f"got {h} x {w}", file=session.season.path, h5path=session.frames_path)


class SideRunner:
    """side_rgb sessions: the colour method (``color``)."""

    modality = "side_rgb"
    methods = ("color",)

    def __init__(self, session: Session, config: RunConfig):
        from cropheight_jax.pipelines import side_rgb
        self.pipe = side_rgb
        self.session = session
        self.cfg = config.side_rgb
        self.engine_cfg = config.engine
        self.qa = config.qa
        self.band = None
        self.band_note = None
        #: the band's verification (side_band.BandEstimate), None when resumed or given
        self.band_check = None
        #: batch placement over several local devices (None: one device, nothing placed)
        self.sharding = frame_sharding(config.engine.devices)

    def min_frame_shape(self) -> tuple[int, int]:
        return self.pipe.min_frame_shape(self.cfg)

    # ---- session parameters -------------------------------------------------
    def prepare(self, saved: dict | None = None) -> dict:
        """Estimates the hue band from frames sampled over the whole session."""
        if saved is not None:
            fields = self.pipe.HueBand._fields
            self.band = self.pipe.HueBand(**{k: np.asarray(saved[f"band__{k}"]) for k in fields})
            if "bandcheck__plot" in saved:       # the band's verification, for the QA flags
                from cropheight_jax.pipelines import side_band
                self.band_check = side_band.BandEstimate.from_saved(self.band, saved)
        else:
            idx = sample_indices(self.session.n_frames, self.engine_cfg.band_sample_frames)
            # sampled frames decode in parallel (one chunk per frame)
            frames = self.session.read_frames(idx) if idx.size \
                else np.zeros((0,) + self.session.frame_shape, np.uint8)
            from cropheight_jax.pipelines import side_band
            try:
                est = side_band.estimate_band(
                    frames, cfg=self.cfg, ground_row_px=self.session.calibration["ground_row_px"],
                    plot_index=self.session.plot_index[idx] if idx.size else None)
                self.band, self.band_check = est.band, est
            except ValueError as e:
                # No crop colour in the sampled frames (grey, black, all sky): a band
                # that admits no pixel, so every frame gives NaN, never a made-up line.
                self.band_note = f"no crop colour band: {e}"
                self.band = self.pipe.HueBand.make(0, 179, 256, 255, 255, 255, 0.5)
        out = {f"band__{k}": np.asarray(v) for k, v in self.band._asdict().items()}
        if self.band_check is not None:
            out.update(self.band_check.to_saved())
        return out

    def describe(self) -> dict:
        d = {"hue_band": {k: np.asarray(v).tolist() for k, v in self.band._asdict().items()},
             "segmentation": self.cfg.segmentation}
        if self.band_check is not None:
            bc = self.band_check
            d["hue_band_check"] = {"source": bc.source, "line_rise_px": bc.line_rise_px,
                                   "background_in_band": bc.background_in_band,
                                   "texture_ratio": bc.texture_ratio}
        if self.band_note:
            d["hue_band_note"] = self.band_note
        return d

    def init_state(self):
        check_frame_shape(self)
        return self.pipe.init_state(self.session.frame_shape, cfg=self.cfg)

    def step(self, state, batch):
        arrays, band = (batch.frames, batch.valid, batch.plot_index), self.band
        if self.sharding is not None:  # frames split over the devices, state/band replicated
            state, arrays, band = self.sharding.place_step(state, arrays, band)
        # sharded: stages 1-4 vmapped over the batch, so the partitioner splits them
        fmap = "map" if self.sharding is None else "vmap"
        state, fr = self.pipe.process_batch(state, arrays[0], arrays[1], band, arrays[2],
                                            cfg=self.cfg, frame_map=fmap, diagnostics=True)
        n = batch.count
        top = np.asarray(fr.top_row_px, np.float32)[:n]
        c = self.session.calibration
        h = np.asarray(self.pipe.height_m_from_top_row(
            top, mm_per_px=c["mm_per_px"], ground_row_px=c["ground_row_px"]), np.float32)
        return state, {"top_row_px": top, "height_m": h,
                       "line_source": np.asarray(fr.line_source, np.int8)[:n],
                       "above_in_band": np.asarray(fr.above_in_band, np.float32)[:n]}

    def frame_layout(self) -> dict[str, tuple[tuple[int, ...], type]]:
        return {"top_row_px": ((), np.float32), "height_m": ((), np.float32),
                "line_source": ((), np.int8), "above_in_band": ((), np.float32)}

    @staticmethod
    def missing(arrays: dict) -> np.ndarray:
        return ~np.isfinite(arrays["height_m"])

    # ---- aggregation ----------------------------------------------------------
    def plot_results(self, parts: Iterable[dict], plot_index: np.ndarray) -> PlotResults:
        from cropheight_jax.pipelines import side_qa
        keys = ("height_m", "top_row_px", "line_source", "above_in_band")
        parts = list(parts)
        arr = {k: np.concatenate([p[k] for p in parts]) if parts and all(k in p for p in parts)
               else None for k in keys}
        h = arr["height_m"] if arr["height_m"] is not None else np.zeros(0, np.float32)
        flags = side_qa.plot_flags(arr, plot_index, band_check=self.band_check,
                                   frame_rows=self.session.frame_shape[0],
                                   calibration=self.session.calibration, qa=self.qa)
        return PlotResults([PlotSamples(int(plot), "color", h[plot_index == plot], None,
                                        qa_flags=flags.get(int(plot), ()))
                            for plot in np.unique(plot_index[plot_index >= 0])], {})

    def truth(self, plot_index: np.ndarray) -> Truth:
        t = self.session.truth("height_m")
        if t is None or len(t) != len(plot_index):
            return Truth({}, {})
        return Truth({int(p): float(np.nanmean(t[plot_index == p]))
                      for p in np.unique(plot_index[plot_index >= 0])}, {})


class DepthRunner:
    """depth sessions: individual-frame peaks (``frames``) and the registered
    global contour (``registered``)."""

    modality = "depth"
    methods = ("frames", "registered")
    #: the session's measured row (set by prepare(); None unless front_row="session")
    row = None
    #: the session's depth noise at 1 m (m; set by prepare(); NaN: the config's)
    noise_1m = math.nan

    def __init__(self, session: Session, config: RunConfig):
        from cropheight_jax.pipelines import depth
        self.pipe = depth
        self.session = session
        #: the step's config: the session's edge_fattening_px attribute, where it has one,
        #: replaces the config's
        fat = session.edge_fattening_px
        self.cfg = config.depth if fat is None else dataclasses.replace(
            config.depth, edge_fattening_px=int(fat))
        #: the per-plot estimators' config: the session's plant_spacing_m attribute, where
        #: it has one, replaces the config's (the jitted per-frame step does not use it)
        spacing = session.plant_spacing_m
        self.plot_cfg = self.cfg if spacing is None else dataclasses.replace(
            self.cfg, plant_spacing_m=float(spacing))
        self.qa = config.qa
        #: the calibration heights are measured with: the session's, its pitch and mast
        #: height replaced by the fitted ground's where ``ground_plane`` says (prepare())
        self.calibration = dict(session.calibration)
        self.calib = depth.DepthCalib.from_attrs(self.calibration)
        self._layout = None
        #: batch placement over several local devices (None: one device, nothing placed)
        self.sharding = frame_sharding(config.engine.devices)

    def min_frame_shape(self) -> None:
        return None     # any frame: the depth step has no window larger than a frame

    def prepare(self, saved: dict | None = None) -> dict:
        """Estimates the session's measured row (``front_row="session"``) from frames
        sampled over the whole session (:mod:`cropheight_jax.pipelines.depth_row`), and
        checks its calibration against the ground those frames show (:meth:`_ground_check`,
        the ``ground_offset`` flag); where ``ground_plane`` takes the fitted ground, its
        pitch and mast height replace the calibration's and the row is estimated again
        with them."""
        from cropheight_jax.pipelines import depth_row
        out = {}
        resumed = saved is not None and "row__z_m" in saved
        if saved is not None and "noise__1m" in saved:
            self.noise_1m = float(saved["noise__1m"])
        elif saved is not None and "ground__fit" in saved:
            self.noise_1m = math.nan    # a run from before the estimate: resumed as it was
        else:
            self.noise_1m = depth_row.session_noise(
                self._read_samples, self.session.n_frames,
                float(self.session.calibration["depth_scale_m"]), cfg=self.cfg)

        def estimate_row():
            if self.cfg.front_row != "session":
                return
            if resumed:
                self.row = depth_row.SessionRow.from_arrays(saved)
            else:
                self.row = depth_row.session_row(self._read_samples, self.session.n_frames,
                                                 self.calib, cfg=self.cfg,
                                                 prior_m=self.session.row_distance_m,
                                                 noise_1m=self.noise_1m)

        estimate_row()
        if saved is not None and "ground__fit" in saved:
            g = np.asarray(saved["ground__fit"], np.float64)      # older runs: no roll
            self.ground = np.concatenate([g, np.full(GROUND_FIELDS - g.size, np.nan)])
        else:
            self.ground = self._ground_check()
        if self.uses_fitted_ground:
            self.calibration.update(camera_pitch_deg=float(self.ground[0]),
                                    mast_height_m=float(self.ground[1]))
            if np.isfinite(self.ground[5]):   # older checkpoints: no roll, the file's kept
                self.calibration["camera_roll_deg"] = float(self.ground[5])
            self.calib = self.pipe.DepthCalib.from_attrs(self.calibration)
            if not resumed:     # a resumed row was saved after this replacement
                estimate_row()
        if self.row is not None:
            out.update(self.row.to_arrays())
        out["ground__fit"] = self.ground
        out["noise__1m"] = np.float64(self.noise_1m)
        return out

    @property
    def uses_fitted_ground(self) -> bool:
        """Whether heights are measured above the fitted ground (``ground_plane``
        "fitted", or "auto" with the calibration's ground off it by more than
        the ``ground_offset`` limit (``qa.depth_ground_offset_limit_m`` of the session's
        noise) or its roll by more than ``qa.depth_roll_deg``: the session's plots flagged
        ``ground_offset`` or ``camera_roll``), not the calibration's: never without a fit."""
        g = self.ground
        if not (np.isfinite(g[0]) and np.isfinite(g[1])):
            return False
        if self.cfg.ground_plane == "fitted":
            return True
        if self.cfg.ground_plane != "auto":
            return False
        q = self.qa
        return ((q.depth_ground_offset_m > 0
                 and abs(float(g[2])) > q.depth_ground_offset_limit_m(self.noise_used_1m))
                or (q.depth_roll_deg > 0 and abs(self.roll_error_deg) > q.depth_roll_deg))

    #: the ground check of prepare(): (pitch, mast height, offset at the row, inlier
    #: fraction, row distance, roll, offset at the view's edge at the row) from the fit,
    #: all NaN when unchecked or no plane (the last two also NaN in older checkpoints)
    ground = np.full(GROUND_FIELDS, np.nan)

    @property
    def roll_error_deg(self) -> float:
        """The fitted ground's camera roll minus the file's ``camera_roll_deg`` (absent: 0),
        degrees; NaN unchecked (or a checkpoint from before the roll was kept)."""
        return float(self.ground[5]) - float(self.session.calibration.get("camera_roll_deg",
                                                                          0.0))

    @property
    def noise_used_1m(self) -> float:
        """The depth noise at 1 m (m) the step uses (``noise_at_1m``: the session's estimate
        or the config's stereo model), which also widens the ``ground_offset`` limit."""
        return float(self.pipe.noise_at_1m(self.calib, cfg=self.cfg, noise_1m=self.noise_1m))

    def _ground_check(self) -> np.ndarray:
        """The ground plane fitted to frames sampled over the session
        (:func:`~cropheight_jax.pipelines.depth_calibration.estimate_pitch_and_height`, as
        ``calibrate.py --depth``) and the height the session's calibration gives it at the
        measured row (:func:`~cropheight_jax.pipelines.depth_calibration.ground_offset_at`);
        NaN when no plane is found, or when the check is off (``qa.depth_ground_offset_m
        = 0``) and ``ground_plane`` is "calibration"."""
        from cropheight_jax.calibrate import DEPTH_SAMPLE_FRAMES
        from cropheight_jax.pipelines import depth_calibration as dc
        none = np.full(GROUND_FIELDS, np.nan)
        wanted = (self.qa.depth_ground_offset_m > 0 or self.qa.depth_roll_deg > 0
                  or self.cfg.ground_plane == "fitted")
        if not wanted or self.session.n_frames == 0:
            return none
        c = self.session.calibration
        stack = self._read_samples(sample_indices(self.session.n_frames, DEPTH_SAMPLE_FRAMES))
        z = self._row_distance()
        # the sensor's own noise (the estimate; none: the fixed inlier distance)
        inlier = dc.ground_inlier_m(self.noise_1m, mast_height_m=float(c["mast_height_m"]),
                                    z_m=z)
        try:
            fit = dc.session_ground_fit(stack, fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"],
                                        depth_scale_m=c["depth_scale_m"],
                                        n_points=GROUND_CHECK_POINTS, inlier_m=inlier)
        except ValueError:           # no valid depth, or no plane: unknown, not flagged
            return none
        rig = dict(camera_pitch_deg=fit.camera_pitch_deg, mast_height_m=fit.mast_height_m)
        off = dc.ground_offset_at(c, **rig, roll_deg=fit.roll_deg, z_m=z)
        edges = [dc.ground_offset_at(c, **rig, roll_deg=fit.roll_deg, z_m=z, x_m=x)
                 for x in dc.view_edges_x(c, **rig, z_m=z,
                                          width=int(self.session.frame_shape[1]))]
        return np.array([fit.camera_pitch_deg, fit.mast_height_m, off, fit.inlier_fraction, z,
                         fit.roll_deg, max(edges, key=abs)])

    def _row_distance(self) -> float:
        """The measured row's distance (m) for the ground check: the session row, else the
        ``row_distance_m`` attribute, else where the optical axis meets the ground."""
        if self.row is not None and math.isfinite(self.row.z_m):
            return float(self.row.z_m)
        if self.session.row_distance_m is not None:
            return float(self.session.row_distance_m)
        c = self.session.calibration
        t = math.radians(float(c["camera_pitch_deg"]))
        return float(c["mast_height_m"]) / math.tan(t) if t > 0.05 else 1.0

    def _read_samples(self, idx: np.ndarray) -> np.ndarray:
        """The sampled frames for the row estimate; a damaged one counts as a frame without
        measurement here (all 0), and the main pass reports it where it stands, after the
        checkpoints before it."""
        try:
            return self.session.read_frames(idx)
        except CropHeightError:
            out = np.zeros((len(idx),) + tuple(self.session.frame_shape), np.uint16)
            for j, i in enumerate(idx):
                try:
                    out[j] = self.session.read_frames(np.array([i]))[0]
                except CropHeightError:
                    pass
            return out

    def describe(self) -> dict:
        d = {"calibration": dict(self.session.calibration)}
        if self.row is not None:
            d["measured_row"] = self.row.describe()
        used = self.noise_used_1m
        d["depth_noise_1m_m"] = {
            "used": round(used, 6), "mode": self.cfg.depth_noise,
            "estimated": round(self.noise_1m, 6) if math.isfinite(self.noise_1m) else None}
        d["frames_estimator"] = self.pipe.frames_estimator(self.plot_cfg)
        d["edge_fattening_px"] = {
            "value": self.cfg.edge_fattening_px,
            "source": "config" if self.session.edge_fattening_px is None
            else "session attribute"}
        d["plant_spacing_m"] = {
            "value": self.plot_cfg.plant_spacing_m,
            "source": "config" if self.session.plant_spacing_m is None else "session attribute"}
        g = [float(v) if math.isfinite(v) else None for v in self.ground]
        d["ground_check"] = {"fitted_camera_pitch_deg": g[0], "fitted_mast_height_m": g[1],
                             "offset_at_row_m": g[2], "inlier_fraction": g[3],
                             "row_distance_m": g[4], "fitted_roll_deg": g[5],
                             "offset_at_view_edge_m": g[6],
                             # the ground_offset flag's limit for this session's noise
                             "offset_limit_m": round(self.qa.depth_ground_offset_limit_m(used), 6)
                             if self.qa.depth_ground_offset_m > 0 else None,
                             "ground_plane": "fitted" if self.uses_fitted_ground
                             else "calibration"}
        return d

    def init_state(self):
        return self.pipe.init_state(self.session.frame_shape, cfg=self.cfg)

    def step(self, state, batch):
        B = batch.frames.shape[0]
        row = self.row.prior(batch.start, B) if self.row is not None \
            else self.pipe.no_row_prior(B, cfg=self.cfg)
        noise = np.float32(self.noise_1m)
        # the ground is measured on every GROUND_EVERY-th frame of the session, counted from
        # its first frame whatever the batches, units (Dask) or start (api.run_frames)
        state = state._replace(valid_frames=np.int32(batch.start))
        arrays, calib = (batch.frames, batch.valid, batch.plot_index, row.z_m), self.calib
        if self.sharding is not None:  # frames split over the devices, state/calib replicated
            state, arrays, calib = self.sharding.place_step(state, arrays, calib)
        # sharded: stages 1-4 as one vmapped computation, so the partitioner splits them
        fmap = "map" if self.sharding is None else "vmap"
        state, fr = self.pipe.process_batch(state, *arrays[:3], calib,
                                            self.pipe.RowPrior(arrays[3], row.spacing_m,
                                                               noise),
                                            cfg=self.cfg, frame_map=fmap)
        n = batch.count
        out = {}
        for k, v in fr._asdict().items():
            v = np.asarray(v)
            if k == "contour_x_m" and v.ndim == 1:  # one grid for every frame
                v = np.broadcast_to(v, (n,) + v.shape)
            out[k] = np.array(v[:n])
        if self._layout is None:    # the layout is the step's: no second trace to learn it
            self._layout = {k: (tuple(v.shape[1:]), v.dtype.type) for k, v in out.items()}
        return state, out

    def frame_layout(self) -> dict[str, tuple[tuple[int, ...], type]]:
        """Every per-frame array :meth:`step` returns (from the first step's output, or
        from the step's traced shapes when no step has run, e.g. a resumed session)."""
        if self._layout is None:
            import jax
            state = self.init_state()
            B = 1
            shp = jax.eval_shape(
                lambda s, d, v, p, c: self.pipe.process_batch(s, d, v, p, c, cfg=self.cfg),
                state, np.zeros((B,) + self.session.frame_shape, np.uint16), np.zeros(B, bool),
                np.zeros(B, np.int32), self.calib)[1]
            lay = {}
            for k, v in shp._asdict().items():
                per_frame = v.shape if (k == "contour_x_m" and len(v.shape) == 1) else v.shape[1:]
                lay[k] = (tuple(per_frame), np.dtype(v.dtype).type)
            self._layout = lay
        return self._layout

    @staticmethod
    def missing(arrays: dict) -> np.ndarray:
        c = arrays["contour_m"]
        return ~np.isfinite(c).any(axis=tuple(range(1, c.ndim)))

    def plot_results(self, parts: Iterable[dict], plot_index: np.ndarray) -> PlotResults:
        peaks: dict[int, list[np.ndarray]] = {}
        plants: dict[int, list[np.ndarray]] = {}
        # method 1's plants: its peaks outside the stretches of row taken for gaps
        frame_plants: dict[int, list[np.ndarray]] = {}
        counts: dict[int, int] = {}
        gaps: dict[int, list[int]] = {}
        # the long-baseline pairs' residuals against each run's offsets, pooled per plot
        drift: dict[int, list[np.ndarray]] = {}
        # per-frame QA evidence per plot: frame index, row used, band coverage, has contour
        frame_qa: dict[int, list[tuple]] = {}
        # hidden plants' upper bounds, pooled per plot (methods 1 and 2)
        bounds: dict[str, dict[int, list[np.ndarray]]] = {"frames": {}, "registered": {}}
        keys = ("contour_m", "contour_x_m", "shift_m", "peak_height_m", "peak_x_m",
                "contour_z_m", "ground_level_m", "ground_pixels")
        # the local ground per plot: frames looked at, frames that saw the ground, levels used
        ground: dict[int, list] = {}
        run_plot, run = -1, {k: [] for k in keys}
        estimator = []      # the registered estimator of the last run (run.json)

        def close_run():
            if run_plot < 0 or not run["contour_m"]:
                return
            contour_x = np.concatenate(run["contour_x_m"])
            # parts of older runs lack the tops' Z: no leaf test there
            cz = None if any(v is None for v in run["contour_z_m"]) \
                else np.concatenate(run["contour_z_m"])
            contour, shift = np.concatenate(run["contour_m"]), np.concatenate(run["shift_m"])
            ph = np.concatenate(run["peak_height_m"])
            # heights above the ground seen near the row (parts of older runs lack it)
            px = np.concatenate(run["peak_x_m"])
            gq = ground.setdefault(run_plot, [0, 0, []])
            if not any(v is None for v in run["ground_level_m"]):
                contour, ph, lg = self.pipe.above_local_ground(
                    contour, contour_x, ph, px, np.concatenate(run["ground_level_m"]),
                    np.concatenate(run["ground_pixels"]), shift, cfg=self.plot_cfg)
                if lg.x_m.size:
                    gq[2].append(lg.at(np.zeros((contour.shape[0], 1)))[:, 0])
                gq[0] += lg.frames_looked
                gq[1] += lg.frames_seen
            peaks.setdefault(run_plot, []).append(ph.ravel())
            offsets = self.pipe.run_offsets(contour, shift, cfg=self.plot_cfg)
            if offsets.check_residual is not None:
                drift.setdefault(run_plot, []).append(offsets.check_residual)
            # the plot's means are fitted once from its pooled runs (plot_mean below)
            res = self.pipe.register_plot(contour, contour_x, shift, cfg=self.plot_cfg,
                                          fit_mean=False, contour_z_m=cz, offsets=offsets)
            estimator[:] = [res.estimator]
            fp = self.pipe.frames_plot(ph, px, contour, contour_x,
                                       shift, cfg=self.plot_cfg, fit_mean=False,
                                       gaps_m=res.gaps_m, reference_m=res.plant_height_m,
                                       leaves_m=res.leaf_x_m, plants_m=res.plant_runs_m,
                                       offsets=offsets,
                                       frame_peaks=res.frame_peaks)
            frame_plants.setdefault(run_plot, []).append(
                np.asarray(fp.plant_height_m, np.float64))
            bounds["frames"].setdefault(run_plot, []).append(fp.hidden_bound_m)
            bounds["registered"].setdefault(run_plot, []).append(res.hidden_bound_m)
            plants.setdefault(run_plot, []).append(np.asarray(res.plant_height_m, np.float64))
            counts[run_plot] = counts.get(run_plot, 0) + int(res.plant_count)
            g = gaps.setdefault(run_plot, [0, 0, 0.0, 0.0])
            g[0] += res.gap_samples
            g[1] += res.low_samples
            if np.isfinite(res.stretch_m):
                g[2] += res.gap_length_m
                g[3] += res.stretch_m

        pos = 0
        for part in parts:
            n = part["contour_m"].shape[0]
            pi = plot_index[pos:pos + n]
            has = np.isfinite(part["contour_m"]).any(axis=1)
            for plot in np.unique(pi[pi >= 0]):
                sel = pi == plot
                nanf = np.full(n, np.nan, np.float32)     # parts of older runs lack these
                frame_qa.setdefault(int(plot), []).append(
                    (pos + np.flatnonzero(sel), part.get("front_row_z_m", nanf)[sel],
                     part.get("band_coverage", nanf)[sel], has[sel]))
            # split the part into contiguous runs of one plot
            edges = np.flatnonzero(np.diff(pi)) + 1
            for seg in np.split(np.arange(n), edges):
                if seg.size == 0:
                    continue
                p = int(pi[seg[0]])
                if p != run_plot:
                    close_run()
                    run_plot, run = p, {k: [] for k in keys}
                if p >= 0:
                    for k in keys:
                        run[k].append(part[k][seg] if k in part else None)
            pos += n
        close_run()

        def plot_mean(method, mean_fn, p, samples):
            """The method's plot mean over all runs of the plot (None: no sample)."""
            b = np.concatenate(bounds[method].get(p, [np.zeros(0)]))
            m = mean_fn(samples, b, cfg=self.plot_cfg)
            return m if np.isfinite(m) else None

        # the session's row per frame: the followed row, else the median row used
        zf_all = [np.concatenate([q[1] for q in v]) for v in frame_qa.values()]
        z_ref = float(np.nanmedian(np.concatenate(zf_all))) \
            if zf_all and np.isfinite(np.concatenate(zf_all)).any() else np.nan
        noise_used = self.noise_used_1m         # widens the ground_offset limit
        # each method's plot mean accounts for the plants hidden in the profile
        # (DepthConfig.frames_mean / registered_mean; run.json's estimators say how)
        out = []
        for plot in np.unique(plot_index[plot_index >= 0]):
            p = int(plot)
            pk = np.concatenate(peaks.get(p, [np.zeros(0)]))
            pl = np.concatenate(plants.get(p, [np.zeros(0)]))
            fpl = np.concatenate(frame_plants.get(p, [np.zeros(0)]))
            m1 = plot_mean("frames", self.pipe.frames_plot_mean, p, fpl)
            m2 = plot_mean("registered", self.pipe.registered_plot_mean, p, pl)
            fq = frame_qa.get(p, [])
            fidx = np.concatenate([q[0] for q in fq]) if fq else np.zeros(0, np.int64)
            zf = np.concatenate([q[1] for q in fq]) if fq else np.zeros(0)
            ref = self.row.at(fidx) if self.row is not None else np.full(zf.shape, z_ref)
            g = gaps.get(p, [0, 0, 0.0, 0.0])
            z_med = float(np.nanmedian(ref)) if np.isfinite(ref).any() else np.nan
            means = [m for m in (m1, m2) if m is not None]
            h_noise = self.pipe.row_height_noise(
                self.calibration, z_med, float(np.mean(means)) if means else np.nan,
                noise_used, smooth_radius=self.plot_cfg.depth_smooth_radius)
            ev = self.pipe.PlotEvidence(
                frames=int(fidx.size),
                frames_with_contour=int(sum(int(q[3].sum()) for q in fq)),
                row_offset_m=np.abs(zf - ref),
                band_coverage=np.concatenate([q[2] for q in fq]) if fq else np.zeros(0),
                heights_m=pl, mean_frames_m=np.nan if m1 is None else m1,
                mean_registered_m=np.nan if m2 is None else m2,
                gap_samples=g[0], low_samples=g[1],
                mast_height_m=float(self.calibration["mast_height_m"]),
                view_top_m=self.pipe.view_top_height(self.calibration, z_med),
                view_bottom_m=self.pipe.view_bottom_height(
                    self.calibration, z_med, rows=int(self.session.frame_shape[0])),
                ground_offset_m=float(self.ground[2]), roll_error_deg=self.roll_error_deg,
                drift_residual=np.concatenate(drift.get(p, [np.zeros(0)])),
                gap_cover=g[2] / g[3] if g[3] > 0 else 0.0, noise_1m_m=noise_used,
                ground_seen_frac=self._ground_seen_frac(ground.get(p)),
                height_noise_m=h_noise)
            flags = self.pipe.plot_qa(ev, qa=self.qa)
            out.append(PlotSamples(p, "frames", pk, None, m1, qa_flags=flags))
            out.append(PlotSamples(p, "registered", pl, counts.get(p, 0), m2, qa_flags=flags))
        info = {"registered_estimator": estimator[0]} if estimator else {}
        if self.plot_cfg.local_ground and ground:
            lv = [v for g in ground.values() for v in g[2]]
            lv = np.concatenate(lv) if lv else np.zeros(0)
            info["local_ground"] = {      # the ground the heights stood on, over the plots
                "frames_looked": int(sum(g[0] for g in ground.values())),
                "frames_seen": int(sum(g[1] for g in ground.values())),
                "median_m": round(float(np.median(lv)), 4) if lv.size else None,
                "max_abs_m": round(float(np.max(np.abs(lv))), 4) if lv.size else None}
        return PlotResults(out, info)

    def _ground_seen_frac(self, g) -> float:
        """The fraction of a plot's frames looked at whose heights stand on the ground they
        saw (``ground``'s [frames looked, seen, levels]; NaN with local_ground off or none)."""
        if not self.plot_cfg.local_ground or not g or not g[0] or not g[2]:
            return float("nan")
        return g[1] / g[0]

    def truth(self, plot_index: np.ndarray) -> Truth:
        h = self.session.truth("plant_height_m")
        pp = self.session.truth("plant_plot_index")
        counts = {}
        if pp is not None:
            u, c = np.unique(pp, return_counts=True)
            counts = {int(a): int(b) for a, b in zip(u, c)}
        if h is None or pp is None or len(h) != len(pp):
            return Truth({}, counts)
        return Truth({int(p): float(np.mean(h[pp == p])) for p in np.unique(pp)
                      if np.any(pp == p)}, counts)


#: the method of each session modality
RUNNERS: dict[str, type] = {"side_rgb": SideRunner, "depth": DepthRunner}


def make_method(session: Session, config: RunConfig) -> Method:
    """The method that runs ``session`` (by its modality) under ``config``."""
    return RUNNERS[session.modality](session, config)
