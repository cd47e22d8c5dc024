"""Reading, validating and writing season files and results (no kernels here)."""
from cropheight_jax.errors import ConfigError, CropHeightError, OutputError, SeasonFormatError
from cropheight_jax.io.season import Batch, Plots, SeasonFile, Session, open_season

__all__ = ["Batch", "ConfigError", "CropHeightError", "OutputError", "Plots", "SeasonFile",
           "SeasonFormatError", "Session", "open_season"]
