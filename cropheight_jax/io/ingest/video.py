"""Side-view frames from a video file."""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from cropheight_jax.errors import CropHeightError
from cropheight_jax.io.ingest.common import FrameSource, _check_every, _need_file


class SideVideoSource(FrameSource):
    """Side-view frames from a video file (:class:`cv2.VideoCapture`), RGB."""
    modality = "side_rgb"

    def __init__(self, path: str, *, calibration: Mapping[str, float], every: int = 1):
        self.path = _need_file(path, "video")
        self.every = _check_every(every)
        self.calibration = dict(calibration)
        self.extra_attrs = {}

    def _open(self):
        import cv2
        cap = cv2.VideoCapture(self.path)
        if not cap.isOpened():
            cap.release()
            raise CropHeightError("cannot open as a video (unknown container or codec)",
                                  file=self.path)
        return cap

    def probe(self) -> tuple[int, ...]:
        cap = self._open()
        try:
            ok, frame = cap.read()
        finally:
            cap.release()
        if not ok or frame is None:
            raise CropHeightError("cannot decode any frame of the video", file=self.path)
        return self._check(frame, 0).shape

    def _check(self, frame: np.ndarray, i: int) -> np.ndarray:
        import cv2
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise CropHeightError(f"frame {i}: expected 8-bit colour frames, got "
                                  f"{frame.dtype} {frame.shape}", file=self.path)
        return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)

    def estimate_frames(self) -> int | None:
        import cv2
        cap = self._open()
        try:
            n = cap.get(cv2.CAP_PROP_FRAME_COUNT)
        finally:
            cap.release()
        return int(math.ceil(n / self.every)) if n and n > 0 else None

    @property
    def has_timestamps(self) -> bool:
        return True

    def frames(self):
        import cv2
        cap = self._open()
        try:
            i = 0
            while True:
                if not cap.grab():
                    break
                if i % self.every == 0:
                    t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                    ok, frame = cap.retrieve()
                    if not ok or frame is None:
                        raise CropHeightError(f"cannot decode frame {i} of the video",
                                              file=self.path)
                    yield self._check(frame, i), t, f"{self.path} (frame {i})"
                i += 1
        finally:
            cap.release()
