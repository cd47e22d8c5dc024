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

On XLA's CPU backend ``process_season.py`` also sizes XLA's intra-op thread
pool (:func:`limit_cpu_threads`, ``EngineConfig.xla_cpu_threads``): by default
half the usable cores, because the frame decode pool runs on every core beside
the jitted steps, and XLA's split of one frame's small loops over several
threads costs more CPU than it saves (measured in ``README.md``, "Speed"). The
library's ``process_season`` does so only when a size is configured: the pool
is the whole process's, and a notebook's other JAX work shares it.

References:
  JAX documentation, "Distributed arrays and automatic parallelization"
  (``jax.sharding.NamedSharding``, computation follows data).
  jax-ml/jax issue #1539: JAX sizes its CPU thread pool from the process's
  CPU affinity when the backend starts.
"""
from __future__ import annotations

import functools
import os
import threading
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


#: what :func:`limit_cpu_threads` set in this process (None: it set nothing)
_cpu_threads_set: dict | None = None
_cpu_threads_lock = threading.Lock()


def _usable_cpus() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return list(range(os.cpu_count() or 1))


@functools.lru_cache(maxsize=None)
def _accelerator_plugins() -> tuple[str, ...]:
    """Installed JAX PJRT plugins (``jax_plugins`` entry points and namespace modules)."""
    import importlib.metadata
    import pkgutil
    names = [ep.name for ep in importlib.metadata.entry_points(group="jax_plugins")]
    try:
        import jax_plugins
        names += [m.name for m in pkgutil.iter_modules(jax_plugins.__path__)]
    except ImportError:
        pass
    return tuple(sorted(set(names)))


def cpu_threads_wanted(spec: int | None) -> int | None:
    """XLA CPU threads that ``EngineConfig.xla_cpu_threads`` asks for (None = XLA's default).

    ``None`` (auto) is half the usable cores, at least 1, and XLA's default
    where an accelerator plugin is installed and JAX may use it (``JAX_PLATFORMS``
    other than ``cpu``: its host threads are left as they are); ``0`` is XLA's
    default; ``N`` is N, at most the usable cores.
    """
    n_cpu = len(_usable_cpus())
    if spec is None:
        cpu_only = os.environ.get("JAX_PLATFORMS", "").strip().lower() == "cpu"
        return None if _accelerator_plugins() and not cpu_only else max(1, n_cpu // 2)
    if spec == 0:
        return None
    return min(int(spec), n_cpu)


#: whether an entry point that owns its process asked runs to size XLA's CPU pool
#: (:func:`request_cpu_threads`)
_cpu_threads_requested = False


def request_cpu_threads() -> None:
    """Asks the ``process_season`` runs of this process to size XLA's CPU pool by
    ``EngineConfig.xla_cpu_threads`` also when it is None (half the cores).

    For entry points that own their process (``process_season.py``). The size is
    worked out and applied where the run starts JAX, so an early error (a bad
    file) never waits for JAX or the plugin scan.
    """
    global _cpu_threads_requested
    _cpu_threads_requested = True


def run_cpu_threads(spec: int | None) -> int | None:
    """The size a run applies: ``EngineConfig.xla_cpu_threads`` when set, the
    automatic size when the entry point asked for it, else None (a library call:
    the caller's pool stays as it is)."""
    if spec is None and not _cpu_threads_requested:
        return None
    return cpu_threads_wanted(spec)


def _backends_started() -> bool:
    """Whether JAX's backends have started in this process (True when JAX cannot say:
    a later JAX without the private check gets nothing changed, never a wrong size)."""
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # pragma: no cover - depends on the JAX version
        return True


def limit_cpu_threads(n: int | None) -> dict:
    """Starts JAX's backends with an XLA CPU intra-op pool of ``n`` threads.

    JAX sizes that pool from the CPU affinity of the thread that starts the CPU
    backend and offers no other setting, so the affinity is narrowed to ``n``
    usable cores while the backends start; then the caller and every thread
    started meanwhile (the pool's) get the caller's cores back: nothing stays
    pinned, and the masks of threads that were already running are not touched.
    Must run before anything in the process starts JAX's backends.

    Args:
      n: threads (None: leave XLA's default, the backends are not started here).

    Returns:
      ``{"threads": n or None, "note": str}`` for ``run.json``.
    """
    global _cpu_threads_set
    with _cpu_threads_lock:       # check, narrow, start and restore as one step
        if _cpu_threads_set is not None:      # sized by an earlier call in this process
            return dict(_cpu_threads_set)
        if n is None:
            return {"threads": None, "note": "XLA's default (every usable core)"}
        if _backends_started():
            return {"threads": None, "note": f"{n} asked, not applied: JAX's backends had "
                                             f"already started in this process"}
        if not hasattr(os, "sched_setaffinity"):  # pragma: no cover - not Linux
            return {"threads": None, "note": f"{n} asked, not applied: no CPU affinity here"}
        cpus = _usable_cpus()
        if n >= len(cpus):
            _cpu_threads_set = {"threads": len(cpus), "note": "every usable core"}
            return dict(_cpu_threads_set)
        import jax
        before = set(os.listdir("/proc/self/task"))   # their masks are left as they are
        os.sched_setaffinity(0, cpus[:n])
        try:
            jax.devices()
        finally:
            os.sched_setaffinity(0, cpus)
            for tid in set(os.listdir("/proc/self/task")) - before:  # started meanwhile
                try:
                    os.sched_setaffinity(int(tid), cpus)
                except OSError:  # the thread ended meanwhile
                    pass
        _cpu_threads_set = {"threads": n,
                            "note": f"{n} of {len(cpus)} usable cores (the rest decode frames)"}
        return dict(_cpu_threads_set)


def cpu_threads_requested() -> bool:
    """Whether an entry point of this process asked for the automatic size
    (:func:`request_cpu_threads`)."""
    return _cpu_threads_requested


def worker_cpu_threads_wanted(spec: int | None, workers_on_host: int) -> int | None:
    """XLA CPU threads for one of ``workers_on_host`` Dask worker processes on a machine.

    ``None`` (auto) splits the cores as the local run splits them, within each
    worker's share: ``max(1, usable cores // (2 * workers_on_host))`` (each worker
    process has its own XLA pool and its own frame decode pool, and runs one
    task at a time), and XLA's default where an accelerator plugin may be used
    (as :func:`cpu_threads_wanted`). ``0`` and ``N`` as :func:`cpu_threads_wanted`.
    """
    if spec is None:
        if cpu_threads_wanted(None) is None:      # accelerator: host threads left alone
            return None
        return max(1, len(_usable_cpus()) // (2 * max(1, int(workers_on_host))))
    return cpu_threads_wanted(spec)
