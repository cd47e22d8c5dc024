"""cropheight_jax: crop height from field imagery, as batched JAX kernels.

Public API (see :mod:`cropheight_jax.api`): open a season, run a method, get tables.

The public names are imported lazily (PEP 562): ``import cropheight_jax.kernels.<any>``
loads neither h5py nor the engine nor ``cropheight_jax.io``; ``from cropheight_jax import
process_season`` imports what that name needs on first use.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

# public name -> the module that defines it
_LAZY = {
    "run_method": "cropheight_jax.api",
    "session_rows": "cropheight_jax.api",
    "session_table": "cropheight_jax.api",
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
    from cropheight_jax.api import run_method, session_rows, session_table, to_table
    from cropheight_jax.config import DepthConfig, EngineConfig, RunConfig, SideConfig
    from cropheight_jax.engine.run import RunResult, process_season
    from cropheight_jax.errors import ConfigError, CropHeightError, OutputError, SeasonFormatError
    from cropheight_jax.io.season import SeasonFile, Session, open_season
    from cropheight_jax.synth.field import make_synthetic_field

__all__ = [
    "ConfigError", "CropHeightError", "DepthConfig", "EngineConfig", "OutputError",
    "RunConfig", "RunResult", "SeasonFile", "SeasonFormatError", "Session", "SideConfig",
    "__version__", "make_synthetic_field", "open_season", "process_season", "run_method",
    "session_rows", "session_table", "to_table",
]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
