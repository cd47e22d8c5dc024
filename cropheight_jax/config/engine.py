"""Engine (driver) parameters: batching, histograms, output."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass(frozen=True)
class EngineConfig:
    """How a season is driven through the pipelines.

    Attributes:
      batch_size: frames per jitted call for depth sessions (fixed shape; the last
        batch is padded). The 1-D stages (median, peaks, shift search) gain from batching.
      side_rgb_batch_size: frames per jitted call for side_rgb sessions (None = batch_size).
        Default 1: on XLA's CPU backend the image stages run fastest one frame at a
        time, intermediates staying in cache (scripts/bench.py measured the scan over a
        batch of 8 at 25-50 % more CPU per 1080p frame); raise it on a GPU.
      prefetch: batches read ahead by the reader thread.
      hist_bin_m: histogram bin width in metres; bins are aligned to multiples of it.
      checkpoint_every: batches between progress checkpoints (for ``--resume``).
      compression: filter for ``frames.h5`` datasets (none, lzf, gzip).
      band_sample_frames: frames sampled evenly over a side_rgb session to
        estimate the crop hue band ("global scan", before the main pass).
      dask_unit_frames: frames per Dask unit of work (rounded to whole batches).
      dask_warmup_frames: frames run before each Dask unit (results discarded)
        so the stateful stages enter the unit as in an uninterrupted run.
      devices: local devices of JAX's default backend the batches are sharded
        over along their frame axis (:mod:`cropheight_jax.engine.devices`):
        ``"all"`` (default) or a count ``"N"`` (the first N; a Python int is
        accepted and stored as its string). ``"1"``, or a machine with one
        device, runs unsharded. With N > 1 each batch is rounded up to a
        multiple of N frames (recorded in ``run.json``).
      xla_cpu_threads: threads of XLA's CPU intra-op pool
        (:func:`cropheight_jax.engine.devices.limit_cpu_threads`). None (default):
        ``process_season.py`` (and ``bench.py``) size it to half the usable cores,
        at least 1, so the jitted steps and the frame decode pool do not
        oversubscribe the cores (not where an accelerator plugin is installed);
        the library's ``process_season`` leaves the calling process's JAX as it
        is. 0 = XLA's own default (every usable core); N = N threads, from the CLI
        and the library alike. Only settable before JAX's backends start in the
        process, else recorded in ``run.json`` as not applied. Speed only:
        outputs do not depend on it. Dask workers (``--workers``, a scheduler
        address) size their own pools by it when they join, before their tasks
        (:mod:`cropheight_jax.engine.distributed`): None = ``max(1, usable cores
        // (2 * worker processes on that host))``, the local split (half of the
        cores to XLA, the decode pool beside it) within each worker's share of
        the machine, on a cluster the run starts or from ``process_season.py``
        (a library call on an existing cluster leaves its workers as they are);
        0 and N as above, per worker. Sized workers also decode frames with
        their share of the host's cores. What the workers applied is recorded
        in ``run.json`` under ``devices.worker_xla_cpu_threads``.
    """
    batch_size: int = 8
    side_rgb_batch_size: Optional[int] = 1
    prefetch: int = 2
    hist_bin_m: float = 0.05
    checkpoint_every: int = 16
    compression: str = "lzf"
    band_sample_frames: int = 32
    dask_unit_frames: int = 512
    dask_warmup_frames: int = 32
    devices: str = "all"
    xla_cpu_threads: Optional[int] = None

    def __post_init__(self):
        from cropheight_jax.engine.devices import parse_devices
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
