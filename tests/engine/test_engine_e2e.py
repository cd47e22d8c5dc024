"""End to end: synthetic fields through scripts/process_season.py.

Checks the output contract (columns, one row per session/plot/method), the
error against truth, invariance to the batch size, kill-and-resume and the
Dask fan-out.
"""
import csv
import json
import os
import signal
import subprocess
import time

import h5py
import numpy as np
import pytest

from cropheight_jax.config import RunConfig
from cropheight_jax.engine.run import process_season
from cropheight_jax.engine.summary import truth_errors
from cropheight_jax.io.results import HISTOGRAM_COLUMNS, PLOT_HEIGHT_COLUMNS
from cropheight_jax.io.season import SeasonFile
from tests.conftest import script

TABLES = ("plot_heights.csv", "plot_histograms.csv")


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def cfg_with(**engine):
    return RunConfig().override({"engine": engine})


@pytest.fixture(scope="module")
def e2e_run(small_field, tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e") / "out"
    r = subprocess.run(script("process_season.py") + [small_field, "--out", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    return out, r


def test_outputs_follow_contract(e2e_run, small_field):
    out, _ = e2e_run
    for name in ("plot_heights.csv", "plot_heights.parquet", "plot_histograms.csv", "frames.h5",
                 "run.json"):
        assert (out / name).exists(), name
    assert not (out / ".work").exists() and not (out / ".staging").exists()
    rows = read_csv(out / "plot_heights.csv")
    assert set(PLOT_HEIGHT_COLUMNS) <= set(rows[0])
    keys = [(r["session"], r["plot_id"], r["method"]) for r in rows]
    assert len(keys) == len(set(keys))
    with SeasonFile(small_field) as s:
        expect = set()
        for name, sess in s.sessions.items():
            methods = ("color",) if sess.modality == "side_rgb" else ("frames", "registered")
            for p in np.unique(sess.plot_index[sess.plot_index >= 0]):
                for m in methods:
                    expect.add((name, s.plots.plot_id[p], m))
        n_frames = {k: v.n_frames for k, v in s.sessions.items()}
        modality = {k: v.modality for k, v in s.sessions.items()}
    assert set(keys) == expect
    for r in rows:
        assert (r["plant_count"] == "") == (r["method"] != "registered")
    hist = read_csv(out / "plot_histograms.csv")
    assert list(hist[0]) == list(HISTOGRAM_COLUMNS)
    # histogram counts add up to n
    tot = {}
    for h in hist:
        k = (h["session"], h["plot_id"], h["method"])
        tot[k] = tot.get(k, 0) + int(h["count"])
    for r in rows:
        assert tot.get((r["session"], r["plot_id"], r["method"]), 0) == int(r["n"])
    with h5py.File(out / "frames.h5", "r") as f:
        for name, n in n_frames.items():
            g = f["sessions"][name]
            if modality[name] == "side_rgb":
                assert g["top_row_px"].shape == (n,) and g["height_m"].dtype == np.float32
            else:
                assert g["contour_m"].shape[0] == n and g["contour_m"].dtype == np.float32
    run = json.loads((out / "run.json").read_text())
    assert run["input"]["size_bytes"] == os.path.getsize(small_field)
    assert set(run["sessions"]) == set(n_frames)
    import pyarrow.parquet as pq
    t = pq.read_table(out / "plot_heights.parquet")
    assert t.num_rows == len(rows) and set(PLOT_HEIGHT_COLUMNS) <= set(t.column_names)


def _errors(out, methods=("color", "frames", "registered")):
    rows = []
    for r in read_csv(out / "plot_heights.csv"):
        r = dict(r)
        for k in ("mean_m", "truth_mean_m"):
            r[k] = float(r[k]) if r[k] else float("nan")
        for k in ("plant_count", "truth_plant_count"):
            r[k] = int(r[k]) if r[k] else None
        rows.append(r)
    errs = truth_errors(rows)
    by = {m: [e for (s, mm), e in errs.items() if mm == m] for m in methods}
    assert all(by.values()), errs
    return by


def test_color_error_against_truth_within_method_bounds(e2e_run):
    """Issue 3's bounds: < 0.5 % over all scenes, < 1.0 % in the worst scene."""
    color = [e["height_pct"] for e in _errors(e2e_run[0])["color"]]
    assert max(color) < 1.0 and np.mean(color) < 0.5, color


def test_depth_error_against_truth_no_worse_than_the_paper(e2e_run):
    """Regression guard at the paper's reported errors (3.3 % / 1.7 %)."""
    by = _errors(e2e_run[0])
    assert np.mean([e["height_pct"] for e in by["frames"]]) < 3.3, by["frames"]
    assert np.mean([e["height_pct"] for e in by["registered"]]) < 1.7, by["registered"]


@pytest.fixture(scope="module")
def depth_e2e_run(tmp_path_factory):
    """The depth accuracy field of issue 4 (7 plots of 30 frames, set-ups A and B) through
    scripts/process_season.py: plots of ~25 plants, so the per-plot sampling error of a
    plot mean stays well under the 1 % bound (the 3-plot small_field's plots have ~12)."""
    from cropheight_jax.synth.field import make_synthetic_field
    d = tmp_path_factory.mktemp("depth_e2e")
    field = make_synthetic_field(d / "depth.h5", modality="depth", n_plots=7,
                                 frames_per_plot=30, seed=1)
    out = d / "out"
    r = subprocess.run(script("process_season.py") + [str(field), "--out", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    return out, r


def test_depth_registered_error_against_truth_within_method_bounds(depth_e2e_run):
    """Issue 4's method-2 targets through the engine: mean height < 1.0 %, count < 8 %.

    Measured: 0.71 % / 3.6 % for this seed (1), 0.79 % / 5.4 % for seed 2."""
    by = _errors(depth_e2e_run[0], methods=("frames", "registered"))
    assert np.mean([e["height_pct"] for e in by["registered"]]) < 1.0, by["registered"]
    assert np.mean([e["count_pct"] for e in by["registered"]]) < 8.0, by["registered"]


def test_depth_frames_error_against_truth_within_method_bounds(depth_e2e_run):
    """Issue 4's method-1 target through the engine: mean height < 1.5 %.

    The ``frames`` rows' mean_m is the censored mean of the frames' peaks and the
    plants hidden between them (``DepthConfig.frames_mean``; the peaks' own mean
    is +2.8 % biased). Measured: 1.14 / 0.75 % (A / B, mean 0.94 %) for this seed
    (1), 1.06 / 1.86 % (mean 1.46 %) for seed 2; see tests/pipelines/test_depth.py.
    """
    by = _errors(depth_e2e_run[0], methods=("frames", "registered"))
    assert np.mean([e["height_pct"] for e in by["frames"]]) < 1.5, by["frames"]
    run = json.loads((depth_e2e_run[0] / "run.json").read_text())
    for s in run["sessions"].values():
        assert s["frames_estimator"].startswith("censored"), s


def _tables(out):
    return {name: (out / name).read_bytes() for name in TABLES}


def _close_tables(a, b):
    ra, rb = (read_csv(a / "plot_heights.csv"), read_csv(b / "plot_heights.csv"))
    assert len(ra) == len(rb)
    for x, y in zip(ra, rb):
        for k in x:
            try:
                fx, fy = float(x[k]), float(y[k])
            except ValueError:
                assert x[k] == y[k], k
                continue
            np.testing.assert_allclose(fx, fy, rtol=1e-5, atol=1e-6, err_msg=k)


def test_results_do_not_depend_on_batch_size(tiny_field, tmp_path):
    outs = []
    for b in (1, 7, 64):
        o = tmp_path / f"b{b}"
        process_season(tiny_field, str(o), config=cfg_with(batch_size=b, side_rgb_batch_size=b),
                       progress=False)
        outs.append(o)
    for o in outs[1:]:
        _close_tables(outs[0], o)
        with h5py.File(outs[0] / "frames.h5") as fa, h5py.File(o / "frames.h5") as fb:
            for name in fa["sessions"]:
                for k in fa["sessions"][name]:
                    np.testing.assert_allclose(fa["sessions"][name][k][()],
                                               fb["sessions"][name][k][()],
                                               rtol=1e-5, atol=1e-5, equal_nan=True)


def test_kill_then_resume_equals_uninterrupted(tiny_field, tmp_path):
    ref = tmp_path / "ref"
    params = tmp_path / "p.toml"
    params.write_text("[engine]\nbatch_size = 2\nside_rgb_batch_size = 2\ncheckpoint_every = 1\n")
    args = ["--config", str(params), "--quiet"]
    r = subprocess.run(script("process_season.py") + [tiny_field, "--out", str(ref)] + args,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "killed"
    p = subprocess.Popen(script("process_season.py") + [tiny_field, "--out", str(out)] + args,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    work = out / ".work"
    while time.time() < deadline:  # wait for a few checkpoints of the first session
        parts = list(work.glob("s000/part_*.npz")) if work.exists() else []
        if len(parts) >= 3 or p.poll() is not None:
            break
        time.sleep(0.05)
    assert p.poll() is None, "run finished before it could be killed"
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not (out / "run.json").exists() and not (out / "plot_heights.csv").exists()
    r = subprocess.run(script("process_season.py") + [tiny_field, "--out", str(out), "--resume"]
                       + args, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert _tables(out) == _tables(ref)


def test_second_run_into_locked_out_is_refused(tiny_field, tmp_path):
    import fcntl
    out = tmp_path / "locked"
    out.mkdir()
    with open(out / ".lock", "a+") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        r = subprocess.run(script("process_season.py") + [tiny_field, "--out", str(out),
                                                          "--quiet"],
                           capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    assert "lock" in r.stderr and "Traceback" not in r.stderr
    assert not (out / "plot_heights.csv").exists()


def test_dask_local_cluster_equals_local_run(tiny_field, tmp_path):
    pytest.importorskip("dask.distributed")
    from cropheight_jax.engine.distributed import process_season_dask
    cfg = RunConfig().override({"engine": {"batch_size": 4, "dask_unit_frames": 8}})
    local = tmp_path / "local"
    process_season(tiny_field, str(local), config=cfg, progress=False)
    dist = tmp_path / "dask"
    process_season_dask(tiny_field, str(dist), config=cfg, workers=2, progress=False)
    _close_tables(local, dist)
