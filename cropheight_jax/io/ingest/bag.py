"""Depth frames from a RealSense ``.bag`` recording (optional ``pyrealsense2``)."""
from __future__ import annotations

import contextlib
import math

import numpy as np

from cropheight_jax.errors import CropHeightError
from cropheight_jax.io.ingest.calibration import depth_calibration
from cropheight_jax.io.ingest.common import FrameSource, _check_every, _need_file


REALSENSE_EXTRA = "pip install 'cropheight-jax[realsense]'"


class RealSenseBagSource(FrameSource):
    """Depth frames, intrinsics and depth scale from a RealSense ``.bag``
    recording (needs ``pyrealsense2``)."""
    modality = "depth"

    def __init__(self, path: str, *, pitch_deg: float, mast_height_m: float, every: int = 1,
                 row_distance_m: float | None = None, plant_spacing_m: float | None = None,
                 roll_deg: float | None = None, edge_fattening_px: int | None = None):
        self.path = _need_file(path, "RealSense recording")
        self.every = _check_every(every)
        self.rs = _import_realsense()
        self.pitch_deg, self.mast_height_m = pitch_deg, mast_height_m
        self.row_distance_m = row_distance_m
        self.plant_spacing_m = plant_spacing_m
        self.roll_deg = roll_deg
        self.edge_fattening_px = edge_fattening_px
        depth_calibration({"depth_scale": 1, "fx": 1, "fy": 1, "ppx": 0, "ppy": 0},
                          pitch_deg=pitch_deg, mast_height_m=mast_height_m,
                          row_distance_m=row_distance_m,
                          plant_spacing_m=plant_spacing_m, roll_deg=roll_deg,
                          edge_fattening_px=edge_fattening_px)  # checks the flags
        self.calibration, self.extra_attrs = {}, {}

    @contextlib.contextmanager
    def _pipeline(self):
        rs = self.rs
        pipe = rs.pipeline()
        cfg = rs.config()
        try:
            rs.config.enable_device_from_file(cfg, self.path, repeat_playback=False)
            cfg.enable_stream(rs.stream.depth)
            profile = pipe.start(cfg)
        except RuntimeError as e:
            raise CropHeightError(f"cannot play the recording's depth stream: {e}",
                                  file=self.path) from None
        try:
            dev = profile.get_device()
            dev.as_playback().set_real_time(False)
            scale = float(dev.first_depth_sensor().get_depth_scale())
            vsp = profile.get_stream(rs.stream.depth).as_video_stream_profile()
            it = vsp.get_intrinsics()
            intr = {"width": int(it.width), "height": int(it.height), "fx": float(it.fx),
                    "fy": float(it.fy), "ppx": float(it.ppx), "ppy": float(it.ppy),
                    "depth_scale": scale, "model": str(it.model),
                    "coeffs": [float(c) for c in it.coeffs]}
            if not all(math.isfinite(intr[k]) and intr[k] > 0 for k in ("fx", "fy",
                                                                        "depth_scale")):
                raise CropHeightError(f"the recording's depth intrinsics are not usable: {intr}",
                                      file=self.path)
            self.intrinsics = intr
            self.calibration, self.extra_attrs = depth_calibration(
                intr, pitch_deg=self.pitch_deg, mast_height_m=self.mast_height_m,
                row_distance_m=self.row_distance_m, plant_spacing_m=self.plant_spacing_m,
                roll_deg=self.roll_deg, edge_fattening_px=self.edge_fattening_px)
            yield pipe
        finally:
            pipe.stop()

    def probe(self) -> tuple[int, ...]:
        with self._pipeline() as pipe:
            ok, frames = pipe.try_wait_for_frames(5000)
            if not ok:
                raise CropHeightError("the recording holds no depth frame", file=self.path)
            return self._array(frames.get_depth_frame()).shape

    def _array(self, d) -> np.ndarray:
        a = np.asanyarray(d.get_data())
        if a.dtype != np.uint16 or a.ndim != 2:
            raise CropHeightError(f"expected z16 depth frames, got {a.dtype} {a.shape}",
                                  file=self.path)
        return np.array(a, copy=True)

    @property
    def has_timestamps(self) -> bool:
        return True

    def frames(self):
        with self._pipeline() as pipe:
            i, last = 0, None
            while True:
                ok, frames = pipe.try_wait_for_frames(5000)
                if not ok:
                    break
                d = frames.get_depth_frame()
                if not d:
                    continue
                num = d.get_frame_number()
                if num == last:  # the playback may hand a frame out twice
                    continue
                last = num
                if i % self.every == 0:
                    yield self._array(d), float(d.get_timestamp()) / 1000.0, \
                        f"{self.path} (frame {num})"
                i += 1


def _import_realsense():
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise CropHeightError(f"reading RealSense .bag recordings needs pyrealsense2: "
                              f"{REALSENSE_EXTRA}") from None
    return rs
