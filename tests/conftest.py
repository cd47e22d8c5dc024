"""Shared fixtures: small synthetic fields made once per test session (once per
worker process under pytest-xdist), the compile cache of the command-line runs the
tests start, and the order in which xdist hands out the test files."""
import atexit
import os
import shutil
import sys
import tempfile

import pytest

# The command-line runs that the tests start (scripts/*.py as subprocesses) share one
# persistent XLA compile cache: a fresh directory made here by the test session's first
# process (under pytest-xdist the controller; its workers inherit it through
# CROPHEIGHT_TEST_COMPILE_CACHE) and removed when that process ends (never the user's
# ~/.cache), so no run depends on what an earlier session left; a run of a field and
# configuration that an earlier run of this session compiled, on any worker, skips the
# compile (~20 s for the tiny field's runs). Runs of two workers read and write it at the
# same time: JAX_COMPILATION_CACHE_MAX_SIZE turns on JAX's file lock around each entry,
# so none reads an entry another is still writing. Only the CLI reads
# CROPHEIGHT_COMPILE_CACHE: this process and its library children (``python -c``, Dask
# workers, notebook kernels) compile as before; the catalogue's runs take this cache
# (tests/reliability/catalogue.py::subprocess_env), the kill tests bring their own
# (tests/reliability/faults.py::cache_env).
_INHERITED = os.environ.get("CROPHEIGHT_TEST_COMPILE_CACHE")
OWNS_COMPILE_CACHE = not (os.environ.get("PYTEST_XDIST_WORKER") and _INHERITED
                          and os.path.isdir(_INHERITED))
if OWNS_COMPILE_CACHE:
    CLI_COMPILE_CACHE = tempfile.mkdtemp(prefix="cropheight-test-xla-")
    atexit.register(shutil.rmtree, CLI_COMPILE_CACHE, ignore_errors=True)
else:
    CLI_COMPILE_CACHE = _INHERITED
os.environ["CROPHEIGHT_TEST_COMPILE_CACHE"] = CLI_COMPILE_CACHE
os.environ["CROPHEIGHT_COMPILE_CACHE"] = CLI_COMPILE_CACHE
#: the cache's size limit (bytes): with a limit JAX locks the directory per entry
os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"] = str(8 << 30)
#: what cropheight_jax.cli.enable_compile_cache sets for JAX (which reads them when it is
#: imported): none here, and dropped again after each test that ran cli.main in this
#: process (_no_jax_cache_for_library_children)
JAX_CACHE_VARS = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")
for _k in JAX_CACHE_VARS:
    os.environ.pop(_k, None)

# JAX starts here, before any test: a CLI entry point called in this process (which
# sizes XLA's CPU pool when it starts JAX itself) then leaves the pool as it is. JAX
# reads its compile-cache settings now: this process never has a persistent cache (the
# workers sharing the session's cache saved no compile time: docs/measurements.md).
import jax  # noqa: E402

jax.devices()

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = os.path.join(REPO, "scripts")


def pytest_unconfigure(config):
    if OWNS_COMPILE_CACHE:      # a worker leaves the session's cache to the controller
        shutil.rmtree(CLI_COMPILE_CACHE, ignore_errors=True)


@pytest.fixture(autouse=True)
def _no_jax_cache_for_library_children():
    """``cli.main`` called in this process (``main(["calibrate", ...])``) puts JAX's
    compile-cache variables into os.environ: no effect here (JAX has started), but the
    children started later would inherit them. Dropped after each test."""
    yield
    for k in JAX_CACHE_VARS:
        os.environ.pop(k, None)


@pytest.fixture(scope="session")
def small_field(tmp_path_factory):
    """Both modalities, 3 plots: the engine's end-to-end field."""
    from cropheight_jax.synth.field import make_synthetic_field
    p = tmp_path_factory.mktemp("fields") / "small.h5"
    return str(make_synthetic_field(p, modality="both", n_plots=3, frames_per_plot=14, seed=7))


@pytest.fixture(scope="session")
def tiny_field(tmp_path_factory):
    """Both modalities, 2 plots, few frames: for invariance and resume tests."""
    from cropheight_jax.synth.field import make_synthetic_field
    p = tmp_path_factory.mktemp("fields") / "tiny.h5"
    return str(make_synthetic_field(p, modality="both", n_plots=2, frames_per_plot=9, seed=11,
                                    side_scenes=("cluttered",), depth_setups=("A",),
                                    side_shape=(270, 480)))


def script(name: str) -> list[str]:
    return [sys.executable, os.path.join(SCRIPTS, name)]


@pytest.fixture
def rng(request):
    """A fresh NumPy Generator; its seed is printed when the test fails, and
    ``CROPHEIGHT_TEST_SEED=N`` replays it."""
    env = os.environ.get("CROPHEIGHT_TEST_SEED")
    seed = int(env) if env else int.from_bytes(os.urandom(4), "little")
    request.node._rng_seed = seed
    import numpy as np
    return np.random.default_rng(seed)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    seed = getattr(item, "_rng_seed", None)
    if seed is not None and rep.failed:
        rep.sections.append(("rng seed", f"rng seed {seed}: rerun with CROPHEIGHT_TEST_SEED={seed}"))


# ----------------------------------------------------------------------------- pytest-xdist
#: Work units handed out first under ``--dist loadfile`` (pyproject.toml): the longest
#: (1-5 min each on 2 cores), so that none starts near the end while the other workers
#: have run out of work (xdist's own order is by number of tests). Only an order: an
#: entry that is no longer slow costs a little time, never a test.
LONGEST_FIRST = ("tests/engine/test_engine_e2e.py", "tests/bench/",
                 "tests/reliability/test_catalogue.py", "tests/pipelines/test_depth.py",
                 "tests/reliability/test_faults.py", "tests/engine/test_demo.py",
                 "tests/kernels/test_pyramid.py", "tests/pipelines/test_side_rgb.py",
                 "tests/engine/test_sharding.py", "tests/test_notebooks.py",
                 "tests/report/test_report.py", "tests/engine/test_cpu_threads.py")
#: Paths (a folder, or files) that xdist runs as one work unit, so on one worker:
#: tests/bench shares session fixtures (a field and an engine run over it: made once, not
#: once per worker); the two files that start Dask clusters never run at the same time
#: (a cluster's scheduler binds the HTTP port 8787; a second one at the same time warns
#: that it is taken, an error here).
ONE_UNIT = {"tests/bench/": "tests/bench/",
            "tests/engine/test_engine_e2e.py": "tests/engine/test_engine_e2e.py",
            "tests/engine/test_dask_cpu_threads.py": "tests/engine/test_engine_e2e.py"}


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """``--dist loadfile`` with the paths of ONE_UNIT joined into their units and the
    units of LONGEST_FIRST handed out first; any other --dist is xdist's own."""
    if config.getvalue("dist") != "loadfile":
        return None
    from collections import OrderedDict

    from xdist.scheduler import LoadFileScheduling

    class LongestFirst(OrderedDict):
        def popitem(self, last=True):
            if not last:
                for scope in LONGEST_FIRST:
                    if scope in self:
                        return scope, self.pop(scope)
            return super().popitem(last)

    class Scheduling(LoadFileScheduling):
        def __init__(self, config, log=None):
            super().__init__(config, log)
            self.workqueue = LongestFirst()

        def _split_scope(self, nodeid):
            path = super()._split_scope(nodeid)
            for prefix, unit in ONE_UNIT.items():
                if path.startswith(prefix):
                    return unit
            return path

    return Scheduling(config, log)
