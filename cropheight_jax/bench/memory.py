"""Peak memory of the engine against season length (memory bounded by the batch).

Two synthetic fields of one modality with the same frame size and the same plot
length, one with ``factor`` x the plots (so the frames) of the other, each processed
in a fresh subprocess. The plot length is held fixed because depth method 2
registers a plot's frames together: the engine holds one plot's per-frame contours
at a time (bounded by the plot, not by the season).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from typing import NamedTuple

import numpy as np

#: run in a fresh process: process_season on argv[1] into argv[2] with batches of
#: argv[3]; prints {"peak_mb", "first_mb", "last_mb"} (VmRSS at the checkpoints)
_HELPER = """
import json, resource, sys
from cropheight_jax.config import RunConfig
from cropheight_jax import cpu_pool
from cropheight_jax.engine import run
cpu_pool.request_cpu_threads()
def rss():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024
pts = []
b = int(sys.argv[3])
cfg = RunConfig().override({"engine": {"batch_size": b, "side_rgb_batch_size": b}})
run.process_season(sys.argv[1], sys.argv[2], config=cfg, progress=False,
                   on_checkpoint=lambda s, n: pts.append(rss()))
print(json.dumps({"peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "first_mb": pts[0], "last_mb": pts[-1]}))
"""


class MemoryRun(NamedTuple):
    """One season's run in its own process."""
    frames: int            #: frames of the season
    rss: dict              #: ``peak_mb``, ``first_mb``, ``last_mb`` (MiB; VmRSS at checkpoints)
    frame_bytes: int       #: bytes of one stored frame
    plots: int             #: plots of the season
    frames_per_plot: int   #: frames of each plot


def memory_runs(*, modality: str = "depth", frames: int = 200, factor: int = 10,
                frames_per_plot: int = 50, batch: int = 8) -> list[MemoryRun]:
    """Processes a short and a ``factor`` x longer synthetic season, each in a fresh process.

    Args:
      modality: ``depth`` or ``side_rgb``.
      frames: frames of the short season.
      factor: the long season has ``factor * frames`` frames.
      frames_per_plot: frames of each plot, the same in both seasons.
      batch: frames per jitted call.

    Returns:
      The short season's run, then the long one's.
    """
    from cropheight_jax.io.season import SeasonFile
    from cropheight_jax.synth.field import make_synthetic_field
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for n in (frames, frames * factor):
            fpp = max(1, min(frames_per_plot, n))
            plots = max(1, n // fpp)
            path = os.path.join(d, f"f{n}.h5")
            kw = dict(side_scenes=("wheat",)) if modality == "side_rgb" else \
                dict(depth_setups=("A",))
            make_synthetic_field(path, modality=modality, n_plots=plots,
                                 frames_per_plot=fpp, seed=1, **kw)
            # a fresh process per season: the engine as process_season.py runs it, with the
            # resident set sampled at every checkpoint (growth during the session) and
            # the peak (RUSAGE_SELF is a running maximum of this process only)
            helper = [sys.executable, "-c", _HELPER, path, os.path.join(d, f"out{n}"),
                      str(batch)]
            out = subprocess.run(helper, capture_output=True, text=True, check=True)
            rss = json.loads(out.stdout.strip().splitlines()[-1])
            with SeasonFile(path) as s:
                sess = next(iter(s.sessions.values()))
                frame_bytes = int(np.prod(sess.frame_shape)) * sess.dataset.dtype.itemsize
                n_frames = sess.n_frames
            rows.append(MemoryRun(n_frames, rss, frame_bytes, plots, fpp))
    return rows
