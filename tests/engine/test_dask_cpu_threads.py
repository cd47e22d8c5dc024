"""XLA's CPU pool sized in Dask worker processes (``EngineConfig.xla_cpu_threads``).

The workers are real processes of a local cluster that the test starts (so it
can look inside them after the run): each one's pool threads (``tf_XLAEigen``)
are counted, every thread must have all usable cores back, and ``run.json``
must record what the workers applied. A worker whose JAX started before the
run must report the size as not applied.
"""
import json
import os

import pytest

from cropheight_jax import cpu_pool
from cropheight_jax.config import RunConfig

distributed = pytest.importorskip("dask.distributed")

N_CPU = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
WORKERS = 2


def _inside():
    """In a worker, after a jitted call: its XLA pool threads and the CPU masks of its threads."""
    import jax
    import jax.numpy as jnp
    jax.jit(lambda a: jnp.sin(a) @ a)(jnp.ones((512, 512), jnp.float32)).block_until_ready()
    names, masks = [], set()
    for t in os.listdir("/proc/self/task"):
        try:
            names.append(open(f"/proc/self/task/{t}/comm").read().strip())
            masks.add(tuple(sorted(os.sched_getaffinity(int(t)))))
        except OSError:  # the thread ended meanwhile
            pass
    from cropheight_jax.io import chunks
    # the live pool (private): decode_threads() is only the setting, not what was started
    return {"pool": names.count("tf_XLAEigen"), "masks": [list(m) for m in sorted(masks)],
            "decode": chunks._pool._max_workers if chunks._pool is not None else None}


def _start_jax():
    import jax
    return len(jax.devices())


@pytest.mark.skipif(N_CPU < 2, reason="needs 2 usable cores to size the pool below them")
def test_workers_size_their_pool_and_run_json_records_it(tiny_field, tmp_path, monkeypatch):
    """Two workers: one fresh (sized by the automatic rule), one whose JAX had started
    before the run (recorded as not applied); run.json lists both records."""
    from cropheight_jax.engine.distributed import CPU_THREADS_PLUGIN, process_season_dask
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")      # the workers inherit it
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(cpu_pool, "_cpu_threads_requested", False)
    cpu_pool.request_cpu_threads()          # as process_season.py: None = the automatic size
    want = max(1, N_CPU // (2 * WORKERS))
    decode = max(1, min(8, N_CPU) // WORKERS)       # each worker's share of the cores
    cfg = RunConfig().override({"engine": {"batch_size": 4, "dask_unit_frames": 8}})
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=WORKERS, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c, distributed.Client(c) as client:
        client.wait_for_workers(WORKERS)
        fresh, started = sorted(client.nthreads())
        client.run(_start_jax, workers=[started])
        res = process_season_dask(tiny_field, str(out), config=cfg, sessions=["depth_A"],
                                  scheduler=c.scheduler_address, progress=False)
        inside = client.run(_inside)
        plugins = client.run(lambda dask_worker: list(dask_worker.plugins))
    with open(out / "run.json") as fh:
        record = json.load(fh)["devices"]["worker_xla_cpu_threads"]
    assert record == res.run_json["devices"]["worker_xla_cpu_threads"]
    assert sorted(record, key=lambda r: r["threads"] is None) == [
        {"threads": want, "note": f"{want} of {N_CPU} usable cores (the rest decode frames)",
         "workers_on_host": WORKERS, "decode_threads": decode, "workers": 1},
        {"threads": None, "note": f"{want} asked, not applied: JAX's backends had already "
                                  f"started in this process", "workers_on_host": WORKERS,
         "decode_threads": decode,
         "workers": 1}], record
    assert inside[fresh]["pool"] == want and inside[started]["pool"] > want, inside
    assert {w["decode"] for w in inside.values()} == {decode}, inside   # the pool the run used
    for w in inside.values():              # nothing left pinned in either worker
        assert w["masks"] == [sorted(os.sched_getaffinity(0))], inside
    # the run's plugin is gone from the cluster it did not start
    assert all(CPU_THREADS_PLUGIN not in names for names in plugins.values()), plugins


@pytest.mark.parametrize("spec, n_cpu, workers, plugins, want", [
    (None, 2, 2, [], 1), (None, 16, 2, [], 4), (None, 16, 1, [], 8), (None, 16, 3, [], 2),
    (None, 4, 8, [], 1), (None, 16, 2, ["cuda"], None), (0, 16, 2, [], None),
    (3, 16, 4, [], 3), (64, 16, 2, [], 16)])
def test_worker_threads_wanted(monkeypatch, spec, n_cpu, workers, plugins, want):
    monkeypatch.setenv("JAX_PLATFORMS", "")
    monkeypatch.setattr(cpu_pool, "_usable_cpus", lambda: list(range(n_cpu)))
    monkeypatch.setattr(cpu_pool, "_accelerator_plugins", lambda: plugins)
    assert cpu_pool.worker_cpu_threads_wanted(spec, workers) == want


def test_a_second_run_on_a_worker_does_not_shrink_its_decode_pool(monkeypatch):
    """The plugin sizes the decode pool from the default, not from what an earlier run
    on the same (long-lived) worker set."""
    from cropheight_jax.engine.distributed import XlaCpuThreadsPlugin
    from cropheight_jax.io import chunks
    monkeypatch.setattr(chunks, "_threads_set", None)
    monkeypatch.setattr(cpu_pool, "_usable_cpus", lambda: list(range(8)))   # decode default 8
    plugin = XlaCpuThreadsPlugin(None, True, {"h": 2})
    for _ in range(2):
        rec = plugin.apply("h")
        assert rec["decode_threads"] == chunks.decode_threads() == 4, rec


@pytest.mark.parametrize("spec, auto, workers, want", [
    (None, False, 2, (None, None)),     # a library call on an existing cluster: untouched
    (None, True, 2, (4, 4)), (None, True, 1, (8, 8)), (None, True, 3, (2, 2)),
    (0, True, 2, (None, None)),          # XLA's default: the decode pool is left too
    (3, False, 4, (3, 2)), (64, False, 2, (16, 4))])
def test_worker_pool_sizes(monkeypatch, spec, auto, workers, want):
    """The XLA and decode pools of a worker on a 16-core host (decode default: 8)."""
    monkeypatch.setenv("JAX_PLATFORMS", "")
    monkeypatch.setattr(cpu_pool, "_usable_cpus", lambda: list(range(16)))
    monkeypatch.setattr(cpu_pool, "_accelerator_plugins", lambda: ())
    assert cpu_pool.worker_pool_sizes(spec, workers, auto=auto) == want
