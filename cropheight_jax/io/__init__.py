"""Reading, validating and writing season files and results (no kernels here).

The names below are imported on first use (PEP 562), so importing one submodule
(``cropheight_jax.io.geo``, ``cropheight_jax.io.chunks``) does not load h5py through
``io.season``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # for type checkers and IDEs; at run time __getattr__ below
    from cropheight_jax.errors import ConfigError, CropHeightError, OutputError, SeasonFormatError
    from cropheight_jax.io.season import Batch, Plots, SeasonFile, Session, open_season

_LAZY = {
    "ConfigError": "cropheight_jax.errors",
    "CropHeightError": "cropheight_jax.errors",
    "OutputError": "cropheight_jax.errors",
    "SeasonFormatError": "cropheight_jax.errors",
    "Batch": "cropheight_jax.io.season",
    "Plots": "cropheight_jax.io.season",
    "SeasonFile": "cropheight_jax.io.season",
    "Session": "cropheight_jax.io.season",
    "open_season": "cropheight_jax.io.season",
}

__all__ = ["Batch", "ConfigError", "CropHeightError", "OutputError", "Plots", "SeasonFile",
           "SeasonFormatError", "Session", "open_season"]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    if module == "cropheight_jax.errors":      # literal imports: the audit refuses computed ones
        from cropheight_jax import errors as m
    else:
        from cropheight_jax.io import season as m
    value = getattr(m, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
