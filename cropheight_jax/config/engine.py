"""Engine (driver) parameters: batching, histograms, output, devices, CPU pools."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


def parse_devices(spec: str | int) -> int | None:
    """The device count asked for by ``EngineConfig.devices`` (None = all local devices).

    Raises:
      ValueError: ``spec`` is neither ``"all"`` nor a positive integer.
    """
    if isinstance(spec, bool):
        raise ValueError(f"devices must be 'all' or a positive integer, got {spec!r}")
    if isinstance(spec, int):
        n = spec
    elif isinstance(spec, str) and spec.strip().lower() == "all":
        return None
    elif isinstance(spec, str) and spec.strip().isdigit():
        n = int(spec.strip())
    else:
        raise ValueError(f"devices must be 'all' or a positive integer, got {spec!r}")
    if n < 1:
        raise ValueError(f"devices must be 'all' or a positive integer, got {spec!r}")
    return n


@dataclass(frozen=True)
class EngineConfig:
    """How a season is driven through the pipelines (``[engine]``).

    Measurements behind the defaults: ``docs/measurements.md``.
    """
    batch_size: int = 8
    """Frames per jitted call for depth sessions (>= 1; fixed shape, the last batch is
    padded). The 1-D stages (median, peaks, shift search) gain from batching."""
    side_rgb_batch_size: Optional[int] = 1
    """Frames per jitted call for side_rgb sessions (>= 1; unset = batch_size). Default 1:
    on XLA's CPU backend the image stages run fastest one frame at a time; raise it on a
    GPU."""
    prefetch: int = 2
    """Batches read ahead by the reader thread (>= 0)."""
    hist_bin_m: float = 0.05
    """Histogram bin width (m, > 0); bins are aligned to multiples of it."""
    checkpoint_every: int = 16
    """Batches between progress checkpoints, for ``--resume`` (>= 1)."""
    compression: str = "lzf"
    """Filter of the ``frames.h5`` datasets: "none", "lzf", "gzip" (level 1) or "blosc"
    (needs hdf5plugin)."""
    band_sample_frames: int = 32
    """Frames sampled evenly over a side_rgb session to estimate the crop hue band (the
    global scan, before the main pass)."""
    dask_unit_frames: int = 512
    """Frames per Dask unit of work (rounded to whole batches)."""
    dask_warmup_frames: int = 32
    """Frames run before each Dask unit, results discarded, so the stateful stages enter
    the unit as in an uninterrupted run."""
    devices: str = "all"
    """Local devices of JAX's default backend the batches are sharded over along their
    frame axis (``engine.devices``): "all" or a count "N" (the first N; an int is stored
    as its string). "1", or a machine with one device, runs unsharded; with N > 1 each
    batch is rounded up to a multiple of N frames (recorded in run.json)."""
    xla_cpu_threads: Optional[int] = None
    """Threads of XLA's CPU intra-op pool, of a run and of each Dask worker (>= 0): unset
    = the automatic size where the entry point owns its process (process_season.py,
    bench.py, a Dask cluster the run starts) and the caller's pool untouched in a library
    call; 0 = XLA's default (every usable core); N = N threads. Applied only before JAX's
    backends start in the process, else recorded in run.json as not applied. Speed only:
    outputs do not depend on it. The rule, and the decode pool beside it:
    ``cropheight_jax.cpu_pool``."""

    def __post_init__(self):
        if not isinstance(self.devices, bool) and isinstance(self.devices, int):
            object.__setattr__(self, "devices", str(self.devices))
        parse_devices(self.devices)  # ValueError names the bad value
        if self.xla_cpu_threads is not None and self.xla_cpu_threads < 0:
            raise ValueError("xla_cpu_threads must be >= 0 (0 = XLA's default)")
        if self.batch_size < 1:
            raise ValueError("batch_size must be >= 1")
        if self.side_rgb_batch_size is not None and self.side_rgb_batch_size < 1:
            raise ValueError("side_rgb_batch_size must be >= 1")
        if not self.hist_bin_m > 0:
            raise ValueError("hist_bin_m must be > 0")
        if self.prefetch < 0:
            raise ValueError("prefetch must be >= 0")
        if self.checkpoint_every < 1:
            raise ValueError("checkpoint_every must be >= 1")

    def batch_for(self, modality: str) -> int:
        """Frames per jitted call for a session of ``modality``."""
        if modality == "side_rgb" and self.side_rgb_batch_size is not None:
            return self.side_rgb_batch_size
        return self.batch_size
