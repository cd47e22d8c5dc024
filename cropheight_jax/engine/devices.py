"""Data parallelism over the local devices: each batch sharded along its frame axis.

When several devices of JAX's default backend are visible on one machine (GPUs,
or CPU devices faked with ``XLA_FLAGS=--xla_force_host_platform_device_count=N``),
the engine builds a 1-D :class:`jax.sharding.Mesh` over them with the axis
``"frames"`` and places every batch's per-frame arrays (frames, valid mask,
plot index) with ``NamedSharding(mesh, PartitionSpec("frames"))``; the
pipeline state and the session parameters (hue band, depth calibration) are
replicated. The jitted pipeline step is unchanged: XLA's SPMD partitioner
splits the frame-parallel work of the step across the devices and inserts the
collectives the carried state needs. Placements are the same for every batch
of a shape, so the step compiles once per shape, as on one device.

The batch must be a whole number of frames per device: :func:`round_batch`
rounds the configured batch up to a multiple of the device count (the engine
records both in ``run.json``). With one device nothing is placed and the
engine's code path is the single-device one.

XLA's CPU thread pool and the decode pool are sized by :mod:`cropheight_jax.cpu_pool`
(the rule for a run, a Dask worker and the decoders); its entry points are
re-exported here.

References:
  JAX documentation, "Distributed arrays and automatic parallelization"
  (``jax.sharding.NamedSharding``, computation follows data).
"""
from __future__ import annotations

import functools
from typing import Any, Sequence

from cropheight_jax.config.engine import parse_devices  # noqa: F401 - part of this API

#: Name of the mesh axis the batches' frame axis is split over.
FRAME_AXIS = "frames"


def select_devices(spec: str | int = "all") -> list:
    """The local devices of the default backend that ``spec`` names (the first N, or all).

    Raises:
      ValueError: more devices asked for than the machine has.
    """
    import jax
    n = parse_devices(spec)
    local = jax.local_devices()
    if n is None:
        return list(local)
    if n > len(local):
        raise ValueError(f"devices = {n} asked for, but only {len(local)} "
                         f"{local[0].platform} device(s) are visible to JAX")
    return list(local[:n])


def round_batch(batch_size: int, n_devices: int) -> int:
    """``batch_size`` rounded up to a multiple of ``n_devices`` (whole frames per device)."""
    return -(-int(batch_size) // int(n_devices)) * int(n_devices)


class FrameSharding:
    """Placement of a batch over a 1-D device mesh along the frame axis.

    Attributes:
      devices: the mesh's devices (two or more).
      mesh: ``Mesh(devices, ("frames",))``.
      frames: ``NamedSharding(mesh, P("frames"))`` for arrays with a leading frame axis.
      replicated: ``NamedSharding(mesh, P())`` for state and session parameters.
    """

    def __init__(self, devices: Sequence):
        import numpy as np
        from jax.sharding import Mesh, NamedSharding, PartitionSpec
        if len(devices) < 2:
            raise ValueError("FrameSharding needs two or more devices (one device: no sharding)")
        self.devices = list(devices)
        self.mesh = Mesh(np.array(self.devices, dtype=object), (FRAME_AXIS,))
        self.frames = NamedSharding(self.mesh, PartitionSpec(FRAME_AXIS))
        self.replicated = NamedSharding(self.mesh, PartitionSpec())
        self._params = None  # (source, placed): session parameters replicated once

    @property
    def count(self) -> int:
        return len(self.devices)

    @property
    def platform(self) -> str:
        return self.devices[0].platform

    def can_split(self, batch_size: int) -> bool:
        """True where a batch of ``batch_size`` frames splits evenly over the devices."""
        return batch_size % self.count == 0

    def place_frames(self, *arrays):
        """Each array (leading axis = frames) split over the devices along that axis."""
        import jax
        return tuple(jax.device_put(a, self.frames) for a in arrays)

    def replicate(self, tree: Any):
        """Every leaf of ``tree`` (state, hue band, calibration) copied to every device.

        Leaves already replicated on this mesh are passed through unchanged.
        """
        import jax
        return jax.device_put(tree, self.replicated)

    def place_step(self, state, frame_arrays: tuple, params):
        """The arguments of one jitted step, placed: ``(state, frame_arrays, params)``.

        ``frame_arrays`` (each ``(B, ...)``) are split along the frame axis;
        ``state`` and ``params`` (hue band or depth calibration) are
        replicated, ``params`` once per session (the last object is kept).
        A batch whose ``B`` does not split evenly is returned unplaced (the
        engine rounds batches up, so this only happens where a caller did not).
        """
        if not self.can_split(int(frame_arrays[0].shape[0])):
            return state, frame_arrays, params
        if self._params is None or self._params[0] is not params:
            self._params = (params, self.replicate(params))
        return self.replicate(state), self.place_frames(*frame_arrays), self._params[1]

    def __repr__(self) -> str:
        return f"FrameSharding({self.count} {self.platform} devices)"


@functools.lru_cache(maxsize=None)
def frame_sharding(spec: str | int = "all") -> FrameSharding | None:
    """The batch placement for ``EngineConfig.devices``: None with one device
    (the engine then places nothing: the single-device code path). One per spec
    and process (the local devices do not change), shared by every session."""
    devs = select_devices(spec)
    return FrameSharding(devs) if len(devs) > 1 else None


def describe_devices(spec: str | int = "all") -> dict:
    """``{"platform", "count", "ids", "sharded"}`` of the devices a run uses (for run.json)."""
    devs = select_devices(spec)
    return {"platform": devs[0].platform, "count": len(devs),
            "ids": [int(d.id) for d in devs], "sharded": len(devs) > 1}
