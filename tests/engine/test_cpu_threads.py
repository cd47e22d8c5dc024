"""XLA's CPU intra-op pool sized by the engine (``EngineConfig.xla_cpu_threads``).

JAX sizes the pool from the CPU affinity when its backends start, so the
checks that it is sized run in fresh child processes: the pool's threads
(XLA names them ``tf_XLAEigen``) are counted after a jitted call, and every
thread of the child must have all usable cores back afterwards (nothing stays
pinned). In this test process JAX has long started: the engine must say that
it did not apply a size, and never change anything.
"""
import json
import os
import subprocess
import sys

import pytest

from cropheight_jax import cpu_pool
from cropheight_jax.config import RunConfig
from cropheight_jax.errors import ConfigError
from tests.conftest import REPO, script

N_CPU = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1

CHILD = r"""
import json, os, sys
from cropheight_jax import cpu_pool
n = json.loads(sys.argv[1])
info = cpu_pool.limit_cpu_threads(n)
import jax, jax.numpy as jnp
x = jnp.ones((2048, 2048), jnp.float32)
jax.jit(lambda a: jnp.sin(a) @ a)(x).block_until_ready()
names, masks = [], set()
for t in os.listdir("/proc/self/task"):
    try:
        names.append(open(f"/proc/self/task/{t}/comm").read().strip())
        masks.add(tuple(sorted(os.sched_getaffinity(int(t)))))
    except OSError:
        pass
print("REPORT " + json.dumps({"info": info, "pool": names.count("tf_XLAEigen"),
                              "masks": sorted(masks), "again": cpu_pool.limit_cpu_threads(None)}))
"""


LIBRARY_CHILD = r"""
import json, os, sys
from cropheight_jax.config import RunConfig
from cropheight_jax.engine.run import process_season
field, out, spec = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
cfg = RunConfig().override({"engine": {"xla_cpu_threads": spec}}) if spec is not None \
    else RunConfig()
res = process_season(field, out, config=cfg, sessions=["depth_A"], progress=False)
names = [open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task")]
print("REPORT " + json.dumps({"info": res.run_json["devices"]["xla_cpu_threads"],
                              "pool": names.count("tf_XLAEigen")}))
"""


def _child(n, code=CHILD, args=()):
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("XLA_FLAGS", None)
    out = subprocess.run([sys.executable, "-c", code, *args, json.dumps(n)], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("REPORT ")][-1]
    return json.loads(line[len("REPORT "):])


@pytest.mark.skipif(N_CPU < 2, reason="needs 2 usable cores to size the pool below them")
def test_pool_sized_and_nothing_left_pinned():
    one = _child(1)
    assert one["info"]["threads"] == 1 and one["pool"] == 1
    assert one["masks"] == [sorted(os.sched_getaffinity(0))]   # every thread: all cores back
    assert one["again"] == one["info"]                         # a later call reports the size
    default = _child(None)
    assert default["info"]["threads"] is None and default["pool"] > 1     # XLA: every core
    assert default["masks"] == [sorted(os.sched_getaffinity(0))]


def test_not_applied_once_jax_has_started(monkeypatch):
    import jax
    jax.devices()
    monkeypatch.setattr(cpu_pool, "_cpu_threads_set", None)     # nothing sized before
    before = os.sched_getaffinity(0)
    info = cpu_pool.limit_cpu_threads(1)
    assert info["threads"] is None and "not applied" in info["note"]
    assert os.sched_getaffinity(0) == before


@pytest.mark.parametrize("spec, n_cpu, plugins, platforms, want", [
    (None, 2, [], "", 1), (None, 16, [], "", 8), (None, 1, [], "", 1),
    (None, 16, ["cuda"], "", None), (None, 16, ["cuda"], "cpu", 8),
    (0, 16, [], "", None), (3, 16, ["cuda"], "", 3), (64, 16, [], "", 16)])
def test_threads_wanted(monkeypatch, spec, n_cpu, plugins, platforms, want):
    monkeypatch.setenv("JAX_PLATFORMS", platforms)
    monkeypatch.setattr(cpu_pool, "_usable_cpus", lambda: list(range(n_cpu)))
    monkeypatch.setattr(cpu_pool, "_accelerator_plugins", lambda: plugins)
    assert cpu_pool.cpu_threads_wanted(spec) == want


def test_negative_threads_is_a_config_error():
    with pytest.raises(ConfigError, match="xla_cpu_threads"):
        RunConfig().override({"engine": {"xla_cpu_threads": -1}})


@pytest.mark.skipif(N_CPU < 2, reason="needs 2 usable cores")
@pytest.mark.skipif(N_CPU < 2, reason="needs 2 usable cores to size the pool below them")
def test_library_call_applies_a_configured_size(tiny_field, tmp_path):
    """``engine.xla_cpu_threads = 1`` in a library call (a fresh process, as a notebook's
    first run) sizes the pool and run.json says so."""
    got = _child(1, LIBRARY_CHILD, (tiny_field, str(tmp_path / "out")))
    assert got["info"]["threads"] == 1 and got["pool"] == 1, got


def test_fresh_run_records_the_size(tiny_field, tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    r = subprocess.run(script("process_season.py") + [tiny_field, "--out", str(out),
                       "--sessions", "depth_A"], env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    with open(out / "run.json") as fh:
        threads = json.load(fh)["devices"]["xla_cpu_threads"]
    assert threads["threads"] == max(1, N_CPU // 2), threads


def test_unknown_backend_state_counts_as_started(monkeypatch):
    """A JAX without the (private) started-check: treated as started, so nothing is
    narrowed (never a pool sized after the fact)."""
    from jax._src import xla_bridge
    monkeypatch.delattr(xla_bridge, "backends_are_initialized")
    assert cpu_pool._backends_started() is True   # private: this fallback is the unit under test


def test_run_size_comes_from_config_or_the_entry_point(monkeypatch):
    monkeypatch.setattr(cpu_pool, "_usable_cpus", lambda: list(range(4)))
    monkeypatch.setattr(cpu_pool, "_accelerator_plugins", lambda: [])
    monkeypatch.setattr(cpu_pool, "_cpu_threads_requested", False)
    assert cpu_pool.run_cpu_threads(None) is None           # library call: pool left alone
    assert cpu_pool.run_cpu_threads(3) == 3 and cpu_pool.run_cpu_threads(0) is None
    cpu_pool.request_cpu_threads()                            # process_season.py
    assert cpu_pool.run_cpu_threads(None) == 2 and cpu_pool.run_cpu_threads(3) == 3
