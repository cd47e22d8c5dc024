"""Frozen, documented configs for each method and the engine, with TOML I/O.

A parameter file has one table per config::

    [side_rgb]   # SideConfig
    [depth]      # DepthConfig
    [engine]     # EngineConfig
    [qa]         # QAConfig (when a plot row is flagged)
    [brapi]      # BrAPIConfig (identifiers of cropheight export)
"""
from __future__ import annotations

from dataclasses import dataclass, field

from cropheight_jax.config.brapi import BrAPIConfig
from cropheight_jax.config.base import load_toml, replace_from_mapping, to_toml
from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.config.engine import EngineConfig
from cropheight_jax.config.qa import QAConfig
from cropheight_jax.config.side import SideConfig
from cropheight_jax.errors import ConfigError

SECTIONS = {"side_rgb": SideConfig, "depth": DepthConfig, "engine": EngineConfig,
            "qa": QAConfig, "brapi": BrAPIConfig}


@dataclass(frozen=True)
class RunConfig:
    """The effective configuration of a run: one config per section."""
    side_rgb: SideConfig = field(default_factory=SideConfig)
    """``[side_rgb]``: the side-view colour method."""
    depth: DepthConfig = field(default_factory=DepthConfig)
    """``[depth]``: the top-down depth method."""
    engine: EngineConfig = field(default_factory=EngineConfig)
    """``[engine]``: batching, output, devices and CPU pools of a run."""
    qa: QAConfig = field(default_factory=QAConfig)
    """``[qa]``: when a plot row is flagged as possibly wrong."""
    brapi: BrAPIConfig = field(default_factory=BrAPIConfig)
    """``[brapi]``: identifiers ``cropheight export`` writes."""

    def to_toml(self, *, comments: bool = True) -> str:
        """The parameter file of this configuration (``--print-config``): every field,
        each under its documentation as ``#`` comments (``comments=False``: values only).
        :meth:`from_toml` reads it back to an equal config."""
        return to_toml({k: getattr(self, k) for k in SECTIONS}, comments=comments)

    def to_dict(self) -> dict:
        import dataclasses
        return {k: dataclasses.asdict(getattr(self, k)) for k in SECTIONS}

    def override(self, data: dict, *, source: str | None = None) -> "RunConfig":
        """Returns a copy with the tables of ``data`` applied (unknown keys are errors)."""
        new = {}
        for section, values in data.items():
            if section not in SECTIONS:
                raise ConfigError(f"unknown table [{section}]; known tables: "
                                  f"{', '.join('[' + s + ']' for s in SECTIONS)}", file=source)
            if not isinstance(values, dict):
                raise ConfigError(f"{section!r} must be a table", file=source)
            new[section] = replace_from_mapping(getattr(self, section), values,
                                                section=section, source=source)
        import dataclasses
        return dataclasses.replace(self, **new)

    @classmethod
    def from_toml(cls, path) -> "RunConfig":
        return cls().override(load_toml(path), source=str(path))


__all__ = ["DepthConfig", "EngineConfig", "QAConfig", "RunConfig", "SideConfig", "load_toml", "to_toml"]
