"""Errors a user can cause, each rendered as one line that names the file,
the HDF5 path inside it and what was expected.

A leaf module: it imports nothing from the package, so every layer (kernels,
config, io, engine) can raise these. The CLI turns :class:`CropHeightError`
into that line on stderr and exit code 2; anything else is a bug and keeps
its traceback.
"""
from __future__ import annotations

import os


class CropHeightError(Exception):
    """A problem with the user's input or environment (exit code 2).

    Args:
      message: what is wrong and what was expected, one sentence.
      file: the file concerned (input, config or output path), if any.
      h5path: the HDF5 object inside ``file``, if any (``/sessions/a/rgb``).
    """

    exit_code = 2

    def __init__(self, message: str, *, file: str | os.PathLike | None = None,
                 h5path: str | None = None):
        super().__init__(message)
        self.message = " ".join(str(message).split())
        self.file = None if file is None else os.fspath(file)
        self.h5path = h5path

    def __str__(self) -> str:
        parts = [p for p in (self.file, self.h5path) if p]
        prefix = ": ".join(parts)
        return f"{prefix}: {self.message}" if prefix else self.message


class SeasonFormatError(CropHeightError):
    """The season file does not follow SEASON_FORMAT.md (or cannot be read)."""


class ConfigError(CropHeightError):
    """A parameter file or command-line value is not acceptable."""


class OutputError(CropHeightError):
    """The output directory cannot be written, or is in use."""


class CalibrationError(CropHeightError, ValueError):
    """A session's calibration values cannot be used (missing, not a finite number, out
    of range). Also a :class:`ValueError`, the error of every other invalid input to the
    pure pipelines (:mod:`cropheight_jax.pipelines`), so their callers catch it alike."""


__all__ = ["CalibrationError", "ConfigError", "CropHeightError", "OutputError",
           "SeasonFormatError"]
