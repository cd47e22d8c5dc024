"""cropheight_jax: crop height from field imagery, as batched JAX kernels.

Public API (see :mod:`cropheight_jax.api`): open a season, run a method, get tables.
"""
__version__ = "0.1.0"

from cropheight_jax.api import (FrameResults, PlotTables, PreparedSession, prepare_session,
                                run_frames, run_plots, to_table)
from cropheight_jax.config import DepthConfig, EngineConfig, RunConfig, SideConfig
from cropheight_jax.engine.run import RunResult, process_season
from cropheight_jax.errors import ConfigError, CropHeightError, OutputError, SeasonFormatError
from cropheight_jax.io.season import SeasonFile, Session, open_season
from cropheight_jax.synth.field import make_synthetic_field

__all__ = [
    "ConfigError", "CropHeightError", "DepthConfig", "EngineConfig", "FrameResults",
    "OutputError", "PlotTables", "PreparedSession", "RunConfig", "RunResult", "SeasonFile",
    "SeasonFormatError", "Session", "SideConfig", "__version__", "make_synthetic_field",
    "open_season", "prepare_session", "process_season", "run_frames", "run_plots", "to_table",
]
