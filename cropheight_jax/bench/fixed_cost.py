"""The fixed cost of a run: ``process_season.py`` on a one-plot, few-frame field of
both modalities, in fresh processes, split into its phases.

Each repeat is a fresh interpreter (as a user's command is), which measures:

* ``python_s``: the interpreter's own start (``python -c pass``, a separate process);
* ``imports_s``: the package modules the command imports before it runs (CLI, engine);
* ``preflight_s``: the file's validation and metadata reads in a child process, while
  the run starts JAX (so at least ``jax_start_s``);
* ``jax_start_s``: importing JAX and starting its CPU backend (within the preflight);
* ``sessions_s``: each session's method prepared, traced (compiled, or loaded from the
  persistent compile cache) and run over its few frames, plus its tables;
* ``outputs_s``: staging and renaming the output files;
* ``total_s``: the command's wall time as the parent sees it (interpreter start included).

``rest_s = total_s - jax_start_s - sessions_s`` is the fixed cost the engine adds
around the methods (interpreter, imports, preflight, outputs). The phases are
timed by wrapping the engine's functions inside the child only; the engine is unchanged.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

FIXED_PLOTS = 1
FIXED_FRAMES_PER_PLOT = 4

_CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import cropheight_jax.cli as cli
import cropheight_jax.cli.process, cropheight_jax.engine.run
t1 = time.perf_counter()
from cropheight_jax.engine import run as R
phases = {"preflight_s": 0.0, "jax_start_s": 0.0, "sessions_s": 0.0, "outputs_s": 0.0}
def timed(name, fn):
    def wrapper(*a, **k):
        t = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            phases[name] += time.perf_counter() - t
    return wrapper
R.preflight_season = timed("preflight_s", R.preflight_season)
R.run_devices_info = timed("jax_start_s", R.run_devices_info)
R.run_one_session = timed("sessions_s", R.run_one_session)
R.write_outputs = timed("outputs_s", R.write_outputs)
rc = cli.main(["process", sys.argv[1], "--out", sys.argv[2], "--quiet"])
t2 = time.perf_counter()
print(json.dumps(dict(phases, rc=rc, imports_s=t1 - t0, in_process_s=t2 - t0)))
cli.exit_now(rc)                    # as scripts/process_season.py ends
"""

def make_fixed_field(path: str) -> str:
    """The fixed-cost field: one plot, a few frames, one side (wheat) and one depth (A) session."""
    from cropheight_jax.synth.field import make_synthetic_field
    return make_synthetic_field(path, modality="both", n_plots=FIXED_PLOTS,
                                frames_per_plot=FIXED_FRAMES_PER_PLOT, side_scenes=("wheat",),
                                depth_setups=("A",))


def _python_start() -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], check=True)
    return time.perf_counter() - t


def measure_fixed_cost(*, repeats: int = 3, field: str | None = None,
                       env: dict | None = None) -> dict:
    """Times ``process_season.py`` on the fixed-cost field in ``repeats`` fresh processes.

    Args:
      repeats: fresh processes (the first one may fill the persistent compile cache;
        the best of the later ones is reported as warm, the first as cold).
      field: a field to use instead of :func:`make_fixed_field`'s.
      env: the children's environment (default: this one's).
    Returns:
      ``{"runs": [per-run phases (s)], "cold": first run, "warm": best later run (the
      fastest by ``total_s``), "python_s": interpreter start}``, each run with
      ``rest_s`` (total minus JAX start and sessions).
    """
    tmp = tempfile.mkdtemp(prefix="cropheight-fixed-")
    try:
        field = field or make_fixed_field(os.path.join(tmp, "fixed.h5"))
        runs = []
        for i in range(max(1, repeats)):
            out = os.path.join(tmp, f"out{i}")
            t = time.perf_counter()
            r = subprocess.run([sys.executable, "-c", _CHILD, field, out], capture_output=True,
                               text=True, env=env)
            total = time.perf_counter() - t
            if r.returncode != 0:
                raise RuntimeError(f"fixed-cost run failed ({r.returncode}): {r.stderr[-2000:]}")
            d = json.loads(r.stdout.strip().splitlines()[-1])
            d["total_s"] = total
            d["rest_s"] = total - d["jax_start_s"] - d["sessions_s"]
            runs.append(d)
        warm = min(runs[1:], key=lambda d: d["total_s"]) if len(runs) > 1 else runs[0]
        return {"runs": runs, "cold": runs[0], "warm": warm, "python_s": _python_start()}
    finally:
        import shutil
        shutil.rmtree(tmp, ignore_errors=True)


def format_fixed_cost(res: dict) -> str:
    """A few lines for the bench printout."""
    keys = ("total_s", "python_s", "imports_s", "preflight_s", "jax_start_s", "sessions_s",
            "outputs_s", "rest_s")
    lines = [f"fixed cost: process_season.py on {FIXED_PLOTS} plot x {FIXED_FRAMES_PER_PLOT} "
             f"frames per plot, both modalities (fresh process each; seconds)"]
    lines.append("  " + " " * 5 + "".join(f"{k[:-2]:>11s}" for k in keys))
    for label in ("cold", "warm"):
        d = dict(res[label], python_s=res["python_s"])
        lines.append(f"  {label:5s}" + "".join(f"{d[k]:11.2f}" for k in keys))
    return "\n".join(lines)
