"""The CPU pools of a process: XLA's intra-op thread pool and the frame decode pool.

The rule, stated once (``EngineConfig.xla_cpu_threads`` is the setting):

* **A run** (``process_season``): XLA's pool gets ``N`` threads for ``N`` (at most
  the usable cores), XLA's default (every usable core) for ``0``, and for unset half
  the usable cores, at least 1, where an entry point owns its process
  (``process_season.py``, ``bench.py``: :func:`request_cpu_threads`); a library call
  with unset leaves the caller's pool as it is (:func:`run_cpu_threads`). Unset also
  leaves XLA's default where an accelerator plugin is installed and JAX may use it
  (``JAX_PLATFORMS`` other than ``cpu``): the host threads are left to it.
* **A Dask worker** (``engine.distributed``, sized when it joins, before its tasks):
  the same split within the worker's share of its host, unset =
  ``max(1, usable cores // (2 * worker processes on the host))`` on a cluster the run
  starts or from ``process_season.py``; ``0`` and ``N`` as above, per worker
  (:func:`worker_pool_sizes`).
* **The decoders** (``io.chunks``): one decode thread per usable core, at most
  :data:`MAX_DECODE_THREADS`; in a Dask worker whose XLA pool the rule sized, that
  number ``// worker processes on the host``, at least 1.

Half, because the decode pool runs on every core beside the jitted steps and XLA's
split of one frame's small loops over several threads costs more CPU than it saves
(``README.md``, "Speed"). Sizes change speed only, never outputs.

JAX sizes its CPU pool from the CPU affinity of the thread that starts its backends
and offers no other setting, so :func:`limit_cpu_threads` narrows the affinity while
they start; it must run before anything in the process starts JAX (else it records
the size as not applied). A leaf module: the standard library only (JAX imported
where the backends are started).

References:
  jax-ml/jax issue #1539: JAX sizes its CPU thread pool from the process's CPU
  affinity when the backend starts.
"""
from __future__ import annotations

import functools
import os
import threading

#: Most decode threads of a process.
MAX_DECODE_THREADS = 8

#: what :func:`limit_cpu_threads` set in this process (None: it set nothing)
_cpu_threads_set: dict | None = None
_cpu_threads_lock = threading.Lock()

#: whether an entry point that owns its process asked runs to size XLA's CPU pool
#: (:func:`request_cpu_threads`)
_cpu_threads_requested = False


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


# ----------------------------------------------------------------------------- the rule
def cpu_threads_wanted(spec: int | None) -> int | None:
    """XLA CPU threads that ``EngineConfig.xla_cpu_threads`` asks for in a run.

    Args:
      spec: ``None`` (auto), ``0`` or ``N``.

    Returns:
      Half the usable cores, at least 1, for ``None`` (None where an accelerator plugin
      may be used); None (XLA's default) for ``0``; ``min(N, usable cores)`` for ``N``.
    """
    n_cpu = len(_usable_cpus())
    if spec is None:
        cpu_only = os.environ.get("JAX_PLATFORMS", "").strip().lower() == "cpu"
        return None if _accelerator_plugins() and not cpu_only else max(1, n_cpu // 2)
    if spec == 0:
        return None
    return min(int(spec), n_cpu)


def worker_cpu_threads_wanted(spec: int | None, workers_on_host: int) -> int | None:
    """XLA CPU threads for one of ``workers_on_host`` Dask worker processes on a machine.

    Returns:
      ``max(1, usable cores // (2 * workers_on_host))`` for ``None`` (None where an
      accelerator plugin may be used); ``0`` and ``N`` as :func:`cpu_threads_wanted`.
    """
    if spec is None:
        if cpu_threads_wanted(None) is None:      # accelerator: host threads left alone
            return None
        return max(1, len(_usable_cpus()) // (2 * max(1, int(workers_on_host))))
    return cpu_threads_wanted(spec)


def decode_threads_wanted() -> int:
    """Decode threads of a process: one per usable core, at most :data:`MAX_DECODE_THREADS`."""
    return max(1, min(MAX_DECODE_THREADS, len(_usable_cpus())))


def worker_pool_sizes(spec: int | None, workers_on_host: int, *,
                      auto: bool) -> tuple[int | None, int | None]:
    """``(XLA threads, decode threads)`` of a Dask worker process; None = left as it is.

    Args:
      spec: ``EngineConfig.xla_cpu_threads``.
      workers_on_host: worker processes on the worker's host.
      auto: whether ``spec = None`` means the automatic size (a cluster the run started,
        or a ``process_season.py`` run) rather than leaving the worker's pools alone.

    The decode pool is sized (to ``decode_threads_wanted() // workers_on_host``, at
    least 1, from the process default, not from what an earlier run set) exactly where
    the XLA pool is.
    """
    if spec is None and not auto:
        return None, None
    xla = worker_cpu_threads_wanted(spec, workers_on_host)
    if xla is None:
        return None, None
    return xla, max(1, decode_threads_wanted() // max(1, int(workers_on_host)))


def request_cpu_threads() -> None:
    """Asks the ``process_season`` runs of this process to size XLA's CPU pool by
    ``EngineConfig.xla_cpu_threads`` also when it is None (half the cores).

    For entry points that own their process (``process_season.py``). The size is
    worked out and applied where the run starts JAX, so an early error (a bad
    file) never waits for JAX or the plugin scan.
    """
    global _cpu_threads_requested
    _cpu_threads_requested = True


def cpu_threads_requested() -> bool:
    """Whether an entry point of this process asked for the automatic size
    (:func:`request_cpu_threads`)."""
    return _cpu_threads_requested


def run_cpu_threads(spec: int | None) -> int | None:
    """The size a run applies: ``EngineConfig.xla_cpu_threads`` when set, the
    automatic size when the entry point asked for it, else None (a library call:
    the caller's pool stays as it is)."""
    if spec is None and not _cpu_threads_requested:
        return None
    return cpu_threads_wanted(spec)


# ----------------------------------------------------------------------------- applying it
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

    The affinity is narrowed to ``n`` usable cores while the backends start; then the
    caller and every thread started meanwhile (the pool's) get the caller's cores back:
    nothing stays pinned, and the masks of threads that were already running are not
    touched. Must run before anything in the process starts JAX's backends.

    Args:
      n: threads (None: leave XLA's default, the backends are not started here).

    Returns:
      ``{"threads": n or None, "note": str}`` for ``run.json``; a later call returns
      what the first one set.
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
