"""Peak memory of the engine against season length (issue: memory bounded by the batch).

Makes two synthetic fields of one modality with the same frame size and the same
plots (``--frames-per-plot``), one with 10x the plots (so 10x the frames) of the
other, processes each in a fresh subprocess and prints the peak RSS of each, their
difference and the size of one batch of frames. The plot length is held fixed
because depth method 2 registers a plot's frames together: the engine holds one
plot's per-frame contours at a time (bounded by the plot, not by the season).

    python scripts/bench_memory.py [--modality depth|side_rgb] [--frames 200]
        [--frames-per-plot 50] [--batch 8]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))

#: run in a fresh process: process_season on argv[1] into argv[2] with batches of
#: argv[3]; prints {"peak_mb", "first_mb", "last_mb"} (VmRSS at the checkpoints)
_HELPER = """
import json, resource, sys
from cropheight_jax.config import RunConfig
from cropheight_jax.engine import devices, run
devices.request_cpu_threads()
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modality", choices=("depth", "side_rgb"), default="depth")
    ap.add_argument("--frames", type=int, default=200, help="frames of the short season")
    ap.add_argument("--factor", type=int, default=10, help="long season = factor x frames")
    ap.add_argument("--frames-per-plot", type=int, default=50,
                    help="frames of each plot, the same in both seasons")
    ap.add_argument("--batch", type=int, default=8)
    args = ap.parse_args(argv)
    from cropheight_jax.synth.field import make_synthetic_field
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for n in (args.frames, args.frames * args.factor):
            fpp = max(1, min(args.frames_per_plot, n))
            plots = max(1, n // fpp)
            path = os.path.join(d, f"f{n}.h5")
            kw = dict(side_scenes=("wheat",)) if args.modality == "side_rgb" else \
                dict(depth_setups=("A",))
            make_synthetic_field(path, modality=args.modality, n_plots=plots,
                                 frames_per_plot=fpp, seed=1, **kw)
            # a fresh process per season: the engine as process_season.py runs it, with the
            # resident set sampled at every checkpoint (growth during the session) and
            # the peak (RUSAGE_SELF is a running maximum of this process only)
            helper = [sys.executable, "-c", _HELPER, path, os.path.join(d, f"out{n}"),
                      str(args.batch)]
            out = subprocess.run(helper, capture_output=True, text=True, check=True)
            rss = json.loads(out.stdout.strip().splitlines()[-1])
            from cropheight_jax.io.season import SeasonFile
            with SeasonFile(path) as s:
                sess = next(iter(s.sessions.values()))
                frame_bytes = int(np.prod(sess.frame_shape)) * sess.dataset.dtype.itemsize
                frames = sess.n_frames
            rows.append((frames, rss, frame_bytes, plots, fpp))
    batch_mb = rows[0][2] * args.batch / 2**20
    print(f"{'frames':>8} {'plots':>6} {'frames/plot':>12} {'peak RSS MB':>12} "
          f"{'RSS at 1st / last checkpoint MB':>32}")
    for f, r, _, plots, fpp in rows:
        print(f"{f:>8} {plots:>6} {fpp:>12} {r['peak_mb']:>12.1f} "
              f"{r['first_mb']:>18.1f} / {r['last_mb']:.1f}")
    diff = rows[1][1]["peak_mb"] - rows[0][1]["peak_mb"]
    grow = rows[1][1]["last_mb"] - rows[1][1]["first_mb"]
    print(f"peak difference {diff:.1f} MB; one batch of frames = {batch_mb:.1f} MB "
          f"({diff / batch_mb:.2f} batches); growth during the long session {grow:.1f} MB "
          f"(separate processes differ by tens of MB in their malloc arenas alone)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
