"""Side-view frames from a directory of PNG/JPEG images."""
from __future__ import annotations

from typing import Mapping

import numpy as np

from cropheight_jax.errors import CropHeightError
from cropheight_jax.io.ingest.common import _DirSource


#: Image file extensions taken from a side-view image directory.
SIDE_IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")


class SideImagesSource(_DirSource):
    """Side-view frames from a directory of PNG/JPEG images, RGB."""
    modality = "side_rgb"
    extensions = SIDE_IMAGE_EXTENSIONS

    def __init__(self, directory: str, *, calibration: Mapping[str, float], every: int = 1,
                 timestamps: str | None = None):
        self._list(directory, every, timestamps)
        self.calibration = dict(calibration)
        self.extra_attrs = {}

    def _read(self, path: str) -> np.ndarray:
        import cv2
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        if img is None:
            raise CropHeightError("cannot read as an image (damaged or not PNG/JPEG)",
                                  file=path)
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
