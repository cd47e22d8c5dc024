"""Frame buffers that a jitted CPU call takes in place (a leaf module: NumPy only).

XLA's CPU client uses a NumPy array aligned to :data:`BUFFER_ALIGN` bytes as a jitted
call's input without a copy; NumPy's own allocations are 16-byte aligned and get copied
at every call (~0.7 ms for a batch of 8 depth frames, ~5 ms for 8 side frames, 1.6 of
1.8 ms for one 720x1280 frame). The session reader fills such buffers; the side band
estimator aligns other input once (:func:`aligned`).
"""
from __future__ import annotations

import numpy as np

#: Byte alignment of a NumPy buffer that XLA's CPU client takes in place.
BUFFER_ALIGN = 64


def aligned_zeros(shape: tuple[int, ...], dtype, *, align: int = BUFFER_ALIGN) -> np.ndarray:
    """A C-contiguous zero-filled array whose data starts on an ``align``-byte boundary.

    Args:
      shape: array shape.
      dtype: NumPy dtype.
      align: alignment in bytes (a power of two).

    Returns:
      ``np.zeros(shape, dtype)`` placed at an aligned address (a view into a
      slightly larger byte buffer).
    """
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    raw = np.zeros(nbytes + align, np.uint8)
    off = (-raw.ctypes.data) % align
    return raw[off:off + nbytes].view(dtype).reshape(shape)


def aligned(frames: np.ndarray) -> np.ndarray:
    """``frames`` itself when every ``frames[i]`` starts on a :data:`BUFFER_ALIGN`-byte
    boundary (or cannot: a frame size that is no multiple of it), else an aligned copy.

    Args:
      frames: ``(N, ...)`` array, N >= 1 (made C-contiguous).

    Returns:
      A C-contiguous array equal to ``frames``.
    """
    frames = np.ascontiguousarray(frames)
    if frames.ctypes.data % BUFFER_ALIGN == 0 or frames[0].nbytes % BUFFER_ALIGN:
        return frames
    out = aligned_zeros(frames.shape, frames.dtype)
    out[...] = frames
    return out
