"""cropheight_jax: crop height from field imagery, as batched JAX kernels.

Public API (see :mod:`cropheight_jax.api`): open a season, run a method, get tables.

The public names are imported lazily (PEP 562): ``import cropheight_jax.kernels.<any>``
loads neither h5py nor the engine nor ``cropheight_jax.io``; ``from cropheight_jax import
process_season`` imports what that name needs on first use.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.1.0"

# public name -> the module that defines it
_LAZY = {
    "FrameResults": "cropheight_jax.api",
    "PlotTables": "cropheight_jax.api",
    "PreparedSession": "cropheight_jax.api",
    "calibrate_session": "cropheight_jax.calibrate",
    "prepare_session": "cropheight_jax.api",
    "run_frames": "cropheight_jax.api",
    "run_plots": "cropheight_jax.api",
    "to_table": "cropheight_jax.api",
    "DepthConfig": "cropheight_jax.config",
    "EngineConfig": "cropheight_jax.config",
    "RunConfig": "cropheight_jax.config",
    "SideConfig": "cropheight_jax.config",
    "RunResult": "cropheight_jax.engine.run",
    "process_season": "cropheight_jax.engine.run",
    "ConfigError": "cropheight_jax.errors",
    "CropHeightError": "cropheight_jax.errors",
    "OutputError": "cropheight_jax.errors",
    "SeasonFormatError": "cropheight_jax.errors",
    "SeasonFile": "cropheight_jax.io.season",
    "Session": "cropheight_jax.io.season",
    "open_season": "cropheight_jax.io.season",
    "make_synthetic_field": "cropheight_jax.synth.field",
}

if TYPE_CHECKING:  # for type checkers and IDEs; at run time __getattr__ below
    from cropheight_jax.api import (FrameResults, PlotTables, PreparedSession, prepare_session,
                                    run_frames, run_plots, to_table)
    from cropheight_jax.calibrate import calibrate_session
    from cropheight_jax.config import DepthConfig, EngineConfig, RunConfig, SideConfig
    from cropheight_jax.engine.run import RunResult, process_season
    from cropheight_jax.errors import ConfigError, CropHeightError, OutputError, SeasonFormatError
    from cropheight_jax.io.season import SeasonFile, Session, open_season
    from cropheight_jax.synth.field import make_synthetic_field

__all__ = [
    "ConfigError", "CropHeightError", "DepthConfig", "EngineConfig", "FrameResults",
    "OutputError", "PlotTables", "PreparedSession", "RunConfig", "RunResult", "SeasonFile",
    "SeasonFormatError", "Session", "SideConfig", "__version__", "calibrate_session",
    "make_synthetic_field", "open_season", "prepare_session", "process_season", "run_frames",
    "run_plots", "to_table",
]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(_import(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


def _import(module: str):
    """The module behind a public name; each one a literal import (the security audit
    refuses importing computed names)."""
    if module == "cropheight_jax.api":
        from cropheight_jax import api as m
    elif module == "cropheight_jax.calibrate":
        from cropheight_jax import calibrate as m
    elif module == "cropheight_jax.config":
        from cropheight_jax import config as m
    elif module == "cropheight_jax.engine.run":
        from cropheight_jax.engine import run as m
    elif module == "cropheight_jax.errors":
        from cropheight_jax import errors as m
    elif module == "cropheight_jax.io.season":
        from cropheight_jax.io import season as m
    elif module == "cropheight_jax.synth.field":
        from cropheight_jax.synth import field as m
    else:  # pragma: no cover - _LAZY names only these
        raise AttributeError(module)
    return m
