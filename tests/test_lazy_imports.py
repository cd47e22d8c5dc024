"""Import isolation, checked in fresh interpreters (this process has imported everything).

Importing any module under ``cropheight_jax.kernels`` loads neither h5py nor
``cropheight_jax.io`` nor ``cropheight_jax.engine``; ``import cropheight_jax`` alone
loads none of its heavy submodules; the public names of the root still resolve."""
import json
import os
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

FORBIDDEN_FOR_KERNELS = ("h5py", "cropheight_jax.io", "cropheight_jax.engine")


def _run(code: str) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = REPO + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, cwd=REPO, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def _loaded(names):
    """Code fragment: the entries of ``names`` (or their submodules) now in sys.modules."""
    return (f"sorted(m for m in sys.modules for f in {tuple(names)!r} "
            f"if m == f or m.startswith(f + '.'))")


def test_kernels_import_no_io_engine_or_h5py():
    # pkgutil lists the modules, so a new kernel module is covered without editing this test.
    # Each is imported in turn and sys.modules checked after each, so the first module that
    # pulls in a forbidden one is the one named.
    code = f"""
import importlib, json, pkgutil, sys
import cropheight_jax.kernels as K
names = sorted(m.name for m in pkgutil.walk_packages(K.__path__, K.__name__ + "."))
report = {{"modules": names, "bad": {{}}}}
for name in names:
    importlib.import_module(name)
    loaded = {_loaded(FORBIDDEN_FOR_KERNELS)}
    if loaded:
        report["bad"][name] = loaded
        break
print(json.dumps(report))
"""
    report = _run(code)
    assert "cropheight_jax.kernels.signal1d" in report["modules"]
    assert len(report["modules"]) >= 11, report["modules"]
    assert report["bad"] == {}, report["bad"]


def test_package_root_imports_nothing_heavy():
    heavy = ("h5py", "jax", "numpy", "cropheight_jax.api", "cropheight_jax.config",
             "cropheight_jax.engine", "cropheight_jax.io", "cropheight_jax.synth",
             "cropheight_jax.pipelines", "cropheight_jax.kernels")
    report = _run(f"""
import json, sys
import cropheight_jax
print(json.dumps({_loaded(heavy)}))
""")
    assert report == []


def test_io_package_imports_h5py_only_when_asked():
    report = _run(f"""
import json, sys
import cropheight_jax.io.chunks
print(json.dumps({_loaded(("h5py", "cropheight_jax.io.season"))}))
""")
    assert report == []


def test_public_names_resolve_to_their_definitions():
    report = _run("""
import json, sys
import cropheight_jax
from cropheight_jax import *   # noqa: F403
from cropheight_jax import process_season, SeasonFile, RunConfig, make_synthetic_field
from cropheight_jax.engine.run import process_season as ps
from cropheight_jax.io.season import SeasonFile as SF
from cropheight_jax.config import RunConfig as RC
same = process_season is ps and SeasonFile is SF and RunConfig is RC
names = cropheight_jax.__all__
resolved = [n for n in names if n in globals() and getattr(cropheight_jax, n) is globals()[n]]
try:
    cropheight_jax.no_such_name
    missing_raises = False
except AttributeError:
    missing_raises = True
print(json.dumps({"same": same, "names": sorted(names), "resolved": sorted(resolved),
                  "dir_has_all": set(names) <= set(dir(cropheight_jax)),
                  "missing_raises": missing_raises}))
""")
    assert report["same"]
    assert report["resolved"] == report["names"]
    assert {"process_season", "open_season", "prepare_session", "run_frames", "run_plots",
            "calibrate_session", "SeasonFile", "RunConfig",
            "ConfigError", "__version__"} <= set(report["names"])
    assert report["dir_has_all"]
    assert report["missing_raises"]
