"""The built-in demo field: small enough to make and process in about a minute."""
from __future__ import annotations

from cropheight_jax.synth.field import make_synthetic_field

#: Arguments of the demo field (4 plots, every scene and both depth set-ups).
DEMO_FIELD = dict(modality="both", n_plots=4, frames_per_plot=20, seed=2026,
                  side_shape=(540, 960), depth_shape=(480, 640))


def make_demo_field(path, *, geo: bool = False) -> str:
    """Writes the demo field to ``path`` and returns it; ``geo``: with a field map
    and GNSS tracks beside it (``[gis]`` extra, :mod:`cropheight_jax.synth.geo`)."""
    return make_synthetic_field(path, **DEMO_FIELD, geo=geo)
