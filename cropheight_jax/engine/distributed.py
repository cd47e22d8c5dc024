"""Fan a season out over Dask distributed workers.

Units of work are (session, frame range). A unit starting at frame ``a``
first runs ``dask_warmup_frames`` frames before ``a`` and discards their
results, so the stateful stages (inter-frame sum, ROI tracking, registration
against the previous frame) enter the range in the state an uninterrupted run
would have; the units' per-frame parts are then merged in frame order by the
same aggregation as the local run. Session-level parameters (the hue band) are
estimated once on the client and sent to every unit.

Workers must see the season file and the output directory at the same paths
(a local cluster, or a shared file system).

Each worker process sizes its XLA CPU pool and its frame decode pool when it joins,
before its tasks (:class:`XlaCpuThreadsPlugin`, registered before any task is sent, so
it runs before anything in the worker starts JAX), by the rule of
:mod:`cropheight_jax.cpu_pool`; a size applied lasts for the worker process's life.
The worker count per host is taken when the run starts (a worker that joins later on
a new host counts as alone there). What the workers applied is recorded in
``run.json`` under ``devices.worker_xla_cpu_threads`` (a worker whose JAX had
already started reports the XLA size as not applied).
"""
from __future__ import annotations

import asyncio
import json
import os
import time
from collections import Counter

import numpy as np

from cropheight_jax import cpu_pool
from cropheight_jax.config import RunConfig
from cropheight_jax.engine import run as _run
from cropheight_jax.engine.method import StepTimes, concat_arrays, iter_steps
from cropheight_jax.engine.runners import make_method
from cropheight_jax.engine.workdir import SessionWork
from cropheight_jax.io import results
from cropheight_jax.errors import ConfigError
from cropheight_jax.io.season import SeasonFile

try:
    from distributed import WorkerPlugin
except ImportError:  # Dask is optional: process_season_dask says what to install
    WorkerPlugin = object

#: name of :class:`XlaCpuThreadsPlugin` on the cluster
CPU_THREADS_PLUGIN = "cropheight-xla-cpu-threads"


def _address_host(address: str) -> str:
    from distributed.comm import get_address_host
    return get_address_host(address)


class XlaCpuThreadsPlugin(WorkerPlugin):
    """Sizes XLA's CPU pool and the frame decode pool in each worker process when it
    joins (before its tasks), as :func:`cropheight_jax.cpu_pool.worker_pool_sizes` says.

    Args:
      spec: ``EngineConfig.xla_cpu_threads``.
      auto: whether None means the automatic size (else the pools are left as they are).
      hosts: worker processes per host when the plugin is registered (a host not
        in it, one that joined later: 1).

    ``info`` (in the worker): what :func:`~cropheight_jax.cpu_pool.limit_cpu_threads`
    reported, with ``workers_on_host`` and ``decode_threads`` (where it sized the pools).
    """

    def __init__(self, spec: int | None, auto: bool, hosts: dict[str, int]):
        self.spec, self.auto, self.hosts = spec, auto, dict(hosts)
        self.info: dict | None = None

    async def setup(self, worker):
        # JAX's import and start take a while: off the worker's event loop (the
        # affinity narrowed is the calling thread's, which starts the backends)
        self.info = await asyncio.get_running_loop().run_in_executor(
            None, self.apply, _address_host(worker.address))

    def apply(self, host: str) -> dict:
        w = self.hosts.get(host, 1)
        xla, decode = cpu_pool.worker_pool_sizes(self.spec, w, auto=self.auto)
        rec = dict(cpu_pool.limit_cpu_threads(xla), workers_on_host=w)
        if decode is not None:
            from cropheight_jax.io import chunks
            chunks.set_decode_threads(decode)
            rec["decode_threads"] = chunks.decode_threads()
        return rec


def _worker_threads_info(dask_worker) -> dict | None:
    plugin = dask_worker.plugins.get(CPU_THREADS_PLUGIN)
    return None if plugin is None else plugin.info


def size_worker_cpu_threads(client, spec: int | None, *, auto: bool) -> None:
    """Registers :class:`XlaCpuThreadsPlugin` on the cluster of ``client`` (it runs in
    every current worker now and in every worker that joins later)."""
    hosts = Counter(_address_host(a) for a in client.nthreads())
    client.register_plugin(XlaCpuThreadsPlugin(spec, auto, hosts), name=CPU_THREADS_PLUGIN)


def worker_cpu_threads(client) -> list[dict]:
    """The distinct records of the workers' XLA CPU pools (``{"threads", "note",
    "workers_on_host", "decode_threads", "workers"}``, ``workers`` = how many reported
    it; ``decode_threads`` where the run sized the workers)."""
    seen: dict[str, dict] = {}
    for info in client.run(_worker_threads_info, on_error="return").values():
        if isinstance(info, BaseException):     # a worker lost meanwhile: no record
            continue
        rec = seen.setdefault(json.dumps(info, sort_keys=True), dict(info or {}, workers=0))
        rec["workers"] += 1
    return [seen[k] for k in sorted(seen)]


def plan_units(n_frames: int, *, unit_frames: int, batch_size: int) -> list[tuple[int, int]]:
    """Splits ``[0, n)`` into ranges of about ``unit_frames`` (multiples of the batch)."""
    step = max(batch_size, (unit_frames // batch_size) * batch_size)
    return [(a, min(a + step, n_frames)) for a in range(0, n_frames, step)]


def run_unit(path: str, allow_external: bool, session_name: str, config_dict: dict,
             prep: dict, start: int, stop: int, warmup: int, workdir: str,
             batch_size: int, checkpoint_every: int) -> dict:
    """Processes frames ``[start, stop)`` of one session on a worker.

    Writes ``part_<first frame>.npz`` files and ``unit_<start>.done``; returns
    the unit's counts and timings.
    """
    config = RunConfig().override(config_dict)
    work = SessionWork(workdir)
    with SeasonFile(path, allow_external=allow_external) as season:
        session = season.sessions[session_name]
        method = make_method(session, config)
        method.prepare(prep or None)
        times = StepTimes()
        pending, pending_start, nb = [], start, 0
        for step in iter_steps(session, method, method.init_state(), batch_size=batch_size,
                               start=max(0, start - warmup), stop=stop, prefetch=2):
            times.add(step)
            lo = max(start - step.batch.start, 0)  # drop warm-up frames
            if lo < step.batch.count:
                pending.append({k: v[lo:] for k, v in step.arrays.items()})
            nb += 1
            end = step.batch.start + step.batch.count
            if pending and (nb % checkpoint_every == 0 or end >= stop):
                work.save_part(pending_start, concat_arrays(pending))
                pending, pending_start = [], end
    results.write_json(work.unit_path(start),
                       {"start": start, "stop": stop, "compile_s": times.compile_s,
                        "steady_s": times.steady_s, "steady_n": times.steady_frames})
    return {"start": start, "stop": stop}


class DaskExecutor:
    """Runs each session as Dask tasks (an :class:`cropheight_jax.engine.run.Executor`)."""

    def __init__(self, client, path: str, *, config: RunConfig, allow_external: bool):
        #: added to run.json["devices"] by process_season
        self.devices_info: dict = {}
        self.client = client
        self.path = os.path.abspath(path)
        self.config = config
        self.allow_external = allow_external

    def __call__(self, session, method, work: SessionWork, *, batch_size, prefetch,
                 checkpoint_every, resume, progress, on_checkpoint=None):
        from dask.distributed import as_completed
        from tqdm.auto import tqdm

        work = SessionWork(work) if isinstance(work, str) else work
        work.create()
        if resume and (done := work.done()) is not None:
            method.prepare(work.load_checkpoint())
            return _run.SessionSummary(**done)
        saved = work.load_checkpoint() if resume else None
        if saved is not None:
            prep = method.prepare(saved)
        else:
            work.clear()
            prep = method.prepare(None)
            work.save_checkpoint(None, prep, 0)
        t0 = time.perf_counter()
        eng = self.config.engine
        units = plan_units(session.n_frames, unit_frames=eng.dask_unit_frames,
                           batch_size=batch_size)
        todo = [u for u in units if not os.path.exists(work.unit_path(u[0]))]
        for a, b in todo:  # parts of unfinished units are recomputed
            work.drop_parts(a, b)
        futures = [self.client.submit(
            run_unit, self.path, self.allow_external, session.name, self.config.to_dict(),
            prep, a, b, eng.dask_warmup_frames, work.path, batch_size, checkpoint_every,
            pure=False) for a, b in todo]
        bar = tqdm(total=len(units), initial=len(units) - len(todo), unit="unit",
                   desc=f"{session.name} (dask)", disable=None if progress else True)
        try:
            for fut in as_completed(futures):
                r = fut.result()
                bar.update(1)
                if on_checkpoint is not None:
                    on_checkpoint(session.name, r["stop"])
        finally:
            bar.close()
        stats = work.unit_records()
        steady_s = sum(s["steady_s"] for s in stats)
        steady_n = sum(s["steady_n"] for s in stats)
        missing = sum(int(method.missing(part).sum()) for part in work.iter_parts())
        summ = _run.SessionSummary(
            name=session.name, modality=session.modality, frames=session.n_frames,
            plots=int(len(np.unique(session.plot_index[session.plot_index >= 0]))),
            missing_frames=missing, seconds=time.perf_counter() - t0,
            compile_seconds=max([s["compile_s"] for s in stats] or [0.0]),
            steady_fps=steady_n / steady_s if steady_s > 0 else float("nan"))
        work.mark_done(dict(summ.__dict__))
        return summ


def process_season_dask(path, out_dir=None, *, config: RunConfig | None = None, sessions=None,
                        resume=False, allow_external=False, workers: int | None = None,
                        scheduler: str | None = None, progress=True, log=None):
    """:func:`cropheight_jax.engine.run.process_season` with the sessions' frame
    ranges fanned out over Dask workers (a local cluster of ``workers``
    processes, or the cluster at ``scheduler``)."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError("--workers/--dask-scheduler need Dask distributed "
                          "(pip install 'cropheight-jax[dask]')") from None
    config = config or RunConfig()
    if scheduler:
        client, cluster = Client(scheduler), None
    else:
        cluster = LocalCluster(n_workers=workers or 2, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
        client.wait_for_workers(workers or 2)
    try:
        # the run's own workers, or the CLI's run: None is the automatic size
        size_worker_cpu_threads(client, config.engine.xla_cpu_threads,
                                auto=cluster is not None or cpu_pool.cpu_threads_requested())
        ex = DaskExecutor(client, path, config=config, allow_external=allow_external)
        # the plugin has run in every worker when register_plugin returns
        ex.devices_info = {"worker_xla_cpu_threads": worker_cpu_threads(client)}
        return _run.process_season(path, out_dir, config=config, sessions=sessions,
                                   resume=resume, progress=progress,
                                   allow_external=allow_external, log=log, executor=ex)
    finally:
        if cluster is None:   # an existing cluster: later workers are not sized by this run
            try:
                client.unregister_worker_plugin(CPU_THREADS_PLUGIN)
            except Exception:  # noqa: BLE001 - never registered, or the scheduler is gone
                pass
        client.close()
        if cluster is not None:
            cluster.close()
