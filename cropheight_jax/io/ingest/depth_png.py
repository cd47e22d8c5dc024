"""Depth frames from a directory of 16-bit PNGs with RealSense ``intrinsics.json``."""
from __future__ import annotations

import os

import numpy as np

from cropheight_jax.errors import CropHeightError
from cropheight_jax.io.ingest.calibration import (check_plant_spacing, check_row_distance,
                                                  depth_calibration, read_intrinsics_json)
from cropheight_jax.io.ingest.common import _DirSource


class DepthPngSource(_DirSource):
    """Depth frames from a directory of 16-bit PNGs plus RealSense intrinsics."""
    modality = "depth"
    extensions = (".png",)
    kind = "depth PNG"

    def __init__(self, directory: str, *, pitch_deg: float, mast_height_m: float,
                 intrinsics: str | None = None, every: int = 1,
                 timestamps: str | None = None, row_distance_m: float | None = None,
                 plant_spacing_m: float | None = None, roll_deg: float | None = None,
                 edge_fattening_px: int | None = None):
        if row_distance_m is not None:
            check_row_distance(row_distance_m)
        if plant_spacing_m is not None:
            check_plant_spacing(plant_spacing_m)
        self._list(directory, every, timestamps)
        self.intrinsics_path = os.fspath(intrinsics) if intrinsics is not None else \
            os.path.join(self.directory, "intrinsics.json")
        self.intrinsics = read_intrinsics_json(self.intrinsics_path)
        self.calibration, self.extra_attrs = depth_calibration(
            self.intrinsics, pitch_deg=pitch_deg, mast_height_m=mast_height_m,
            row_distance_m=row_distance_m, plant_spacing_m=plant_spacing_m,
            roll_deg=roll_deg, edge_fattening_px=edge_fattening_px,
            file=self.intrinsics_path)

    def _read(self, path: str) -> np.ndarray:
        import cv2
        img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CropHeightError("cannot read as a PNG (damaged?)", file=path)
        if img.dtype != np.uint16 or img.ndim != 2:
            bits = {np.dtype(np.uint8): "8-bit", np.dtype(np.uint16): "16-bit"}.get(
                img.dtype, str(img.dtype))
            ch = 1 if img.ndim == 2 else img.shape[2]
            raise CropHeightError(f"expected a 16-bit single-channel depth PNG, got {bits} "
                                  f"{ch}-channel", file=path)
        want = (self.intrinsics["height"], self.intrinsics["width"])
        if img.shape != want:
            raise CropHeightError(f"depth image is {img.shape[1]}x{img.shape[0]} (WxH) but "
                                  f"{self.intrinsics_path} gives width {want[1]}, height "
                                  f"{want[0]}", file=path)
        return img
