"""Shared fixtures: small synthetic fields made once per test session."""
import os
import sys

import pytest

# Runs must not depend on what an earlier run left in a persistent compile cache.
os.environ["CROPHEIGHT_COMPILE_CACHE"] = "off"

# JAX starts here, before any test: a CLI entry point called in this process (which
# sizes XLA's CPU pool when it starts JAX itself) then leaves the pool as it is.
import jax  # noqa: E402

jax.devices()

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = os.path.join(REPO, "scripts")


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
