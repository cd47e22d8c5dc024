"""The methods' pure layer: the jitted per-frame steps and the host-side per-session and
per-plot estimators, functions of arrays and configs (no files, no engine, no output).

Errors: invalid input (a shape, a dtype, a value out of range, frames without a crop
colour) raises :class:`ValueError` naming what is wrong; the caller that knows where the
input came from (the engine's runners, the CLI) adds the file and the HDF5 path and
turns it into a :class:`~cropheight_jax.errors.CropHeightError`, the one-line user error.
Calibration read from a session's attributes (``depth.DepthCalib.from_attrs``, which is
told the file) raises :class:`~cropheight_jax.errors.CalibrationError`, both a
``ValueError`` and a ``CropHeightError``. Nothing here prints or exits.
"""
