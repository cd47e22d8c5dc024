"""Batches sharded over several local devices (:mod:`cropheight_jax.engine.devices`).

No machine here has two GPUs, so a child process makes XLA's CPU backend show
two devices (``XLA_FLAGS=--xla_force_host_platform_device_count=2``, which
must be set before JAX is imported). In it: the placement of one batch is
inspected, every step of both modalities is run with a compile counter (one
compile per shape, a padded last batch included), and the season is processed
twice, sharded over the two devices and with ``devices = "1"`` (the
single-device code path) at the same batch split. The sharded run must equal
the single-device run bit for bit: the partitioner only splits the frame axis
and no float reduction crosses frames, so there is no rounding to tolerate.
"""
import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from cropheight_jax.config import EngineConfig, RunConfig
from cropheight_jax.engine import devices
from cropheight_jax.errors import ConfigError
from tests.conftest import REPO, script

#: Side batch asked for: odd, so on two devices it is rounded up to SIDE_ROUNDED.
SIDE_BATCH, SIDE_ROUNDED = 3, 4
#: Depth batch: already a multiple of two.
DEPTH_BATCH = 8

CHILD = r"""
import json, sys, warnings
import jax
import numpy as np
from jax.sharding import PartitionSpec as P
from cropheight_jax.config import RunConfig
from cropheight_jax.engine.run import process_season, run_devices, session_batch
from cropheight_jax.engine.runners import RUNNERS
from cropheight_jax.io.season import SeasonFile

field, out, side_b, depth_b, side_rounded = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:])
EVENT = "/jax/core/compile/backend_compile_duration"
n_compiles = [0]
def listener(event, duration, **kw):
    if event == EVENT:
        n_compiles[0] += 1
jax.monitoring.register_event_duration_secs_listener(listener)

def on_both(x):
    return x.sharding.is_fully_replicated and len(x.sharding.device_set) == 2

rep = {"n_devices": jax.device_count(), "placement": {}, "compiles": {}, "padded": {}}
cfg = RunConfig().override({"engine": {"side_rgb_batch_size": side_b, "batch_size": depth_b}})
devinfo = run_devices(cfg)
with SeasonFile(field) as season:
    for name, s in season.sessions.items():
        runner = RUNNERS[s.modality](s, cfg)
        runner.prepare(None)
        b = session_batch(cfg, s.modality, devinfo)["batch_size"]
        state = runner.init_state()
        first = next(iter(s.iter_batches(b, prefetch=0)))
        params = runner.band if s.modality == "side_rgb" else runner.calib
        st, arrays, pp = runner.sharding.place_step(state, (first.frames, first.valid), params)
        rep["placement"][name] = {
            "batch": b,
            "frame_split_on_frames_axis": [a.sharding.spec == P("frames") and
                                           a.sharding.mesh.axis_names == ("frames",)
                                           for a in arrays],
            "frame_shard_rows": [sorted(int(x.data.shape[0]) for x in a.addressable_shards)
                                 for a in arrays],
            "frame_shard_devices": [sorted(int(x.device.id) for x in a.addressable_shards)
                                    for a in arrays],
            "state_replicated": all(on_both(x) for x in jax.tree.leaves(st)),
            "params_replicated": all(on_both(x) for x in jax.tree.leaves(pp)),
        }
        counts = []
        for batch in s.iter_batches(b, prefetch=0):
            before = n_compiles[0]
            state, _ = runner.step(state, batch)
            counts.append(n_compiles[0] - before)
        rep["compiles"][name] = counts
        # (after the counted steps) the compiled sharded step: is the full (B, H, W[, 3]) frame array gathered
        # onto every device (each device then runs stages 1-4 on every frame)?
        gathered = {}
        for fmap in ("vmap", "map"):
            if s.modality == "side_rgb":
                low = runner.pipe.process_batch.lower(st, *arrays, pp, cfg=runner.cfg,
                                                      frame_map=fmap)
            else:
                pidx = runner.sharding.place_frames(first.plot_index)[0]
                low = runner.pipe.process_batch.lower(st, *arrays, pidx, pp, cfg=runner.cfg,
                                                      frame_map=fmap)
            hlo = low.compile().as_text()
            full = "[" + ",".join(str(d) for d in (b,) + tuple(first.frames.shape[1:])) + "]"
            gathered[fmap] = any("all-gather" in ln and full in ln.split("all-gather")[0]
                                 for ln in hlo.splitlines())
        rep["placement"][name]["frames_gathered"] = gathered
        rep["padded"][name] = bool(batch.count < b)
        # the step ran on the mesh: the state it returns lives on both devices, replicated
        rep["placement"][name]["step_state_on_mesh"] = all(
            x.sharding == runner.sharding.replicated for x in jax.tree.leaves(state))

single = RunConfig().override({"engine": {"side_rgb_batch_size": side_rounded,
                                          "batch_size": depth_b, "devices": "1"}})
rep["runs"] = {}
for tag, c in (("sharded", cfg), ("single", single)):
    logs = []
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = process_season(field, f"{out}/{tag}", config=c, progress=False, log=logs.append)
    rep["runs"][tag] = {"devices": res.run_json["devices"], "log": logs,
                        "warnings": sorted(str(x.message) for x in w),
                        "batches": {k: {f: v.get(f) for f in ("batch_size", "batch_size_requested",
                                                              "batch_note")}
                                    for k, v in res.run_json["sessions"].items()}}
print("REPORT " + json.dumps(rep))
"""


def two_device_env() -> dict:
    """This environment with XLA's CPU backend split into two devices (read at JAX import)."""
    return dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
                JAX_PLATFORMS="cpu",
                PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))


@pytest.fixture(scope="module")
def two_devices(tiny_field, tmp_path_factory):
    """The child's report and output directory (one child for every check)."""
    out = tmp_path_factory.mktemp("sharding")
    env = two_device_env()
    r = subprocess.run([sys.executable, "-c", CHILD, tiny_field, str(out), str(SIDE_BATCH),
                        str(DEPTH_BATCH), str(SIDE_ROUNDED)], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-4000:]
    line = [x for x in r.stdout.splitlines() if x.startswith("REPORT ")][-1]
    return json.loads(line[len("REPORT "):]), out


@pytest.fixture(scope="module")
def two_devices_cli(two_devices, tiny_field):
    """scripts/process_season.py on two devices, the side batch set in a --config file."""
    _, out = two_devices
    params = out / "params.toml"
    params.write_text(f"[engine]\nside_rgb_batch_size = {SIDE_BATCH}\nbatch_size = {DEPTH_BATCH}\n")
    env = two_device_env()
    r = subprocess.run(script("process_season.py") + [tiny_field, "--out", str(out / "cli"),
                                                      "--config", str(params)],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-4000:]
    return out / "cli", r.stderr


def _modality(name):
    return "depth" if name.startswith("depth") else "side_rgb"


def test_child_sees_two_devices(two_devices):
    rep, _ = two_devices
    assert rep["n_devices"] == 2
    assert set(map(_modality, rep["placement"])) == {"side_rgb", "depth"}


def test_batch_arrays_are_sharded_over_both_devices(two_devices):
    rep, _ = two_devices
    for name, p in rep["placement"].items():
        b = p["batch"]
        assert b == (SIDE_ROUNDED if _modality(name) == "side_rgb" else DEPTH_BATCH)
        assert p["frame_split_on_frames_axis"] == [True, True], name
        assert p["frame_shard_rows"] == [[b // 2, b // 2]] * 2, name
        assert p["frame_shard_devices"] == [[0, 1]] * 2, name
        assert p["state_replicated"] and p["params_replicated"], name
        assert p["step_state_on_mesh"], name


def test_per_frame_stages_are_split_not_gathered(two_devices):
    """The engine's sharded step (frame_map="vmap") keeps each device on its own frames;
    the CPU layout (a sequential map / the whole chain in the scan) would gather the batch
    onto every device, which this check sees (so it can fail)."""
    rep, _ = two_devices
    for name, p in rep["placement"].items():
        assert p["frames_gathered"] == {"vmap": False, "map": True}, name


def test_odd_batch_is_rounded_up_and_recorded(two_devices):
    rep, _ = two_devices
    run = rep["runs"]["sharded"]
    devs = dict(run["devices"])                   # the module's report stays as it is
    threads = devs.pop("xla_cpu_threads")
    assert devs == {"platform": "cpu", "count": 2, "ids": [0, 1], "sharded": True}
    # a library call with the default setting leaves the child's XLA pool as it is
    assert threads == {"threads": None, "note": "XLA's default (every usable core)"}
    assert any("sharded over 2 cpu devices" in s for s in run["log"])
    for name, b in run["batches"].items():
        if _modality(name) == "side_rgb":
            assert b["batch_size"] == SIDE_ROUNDED and b["batch_size_requested"] == SIDE_BATCH
            assert f"from {SIDE_BATCH} to {SIDE_ROUNDED}" in b["batch_note"]
            assert any(name in s and "rounded up" in s for s in run["log"])
        else:
            assert b == {"batch_size": DEPTH_BATCH, "batch_size_requested": DEPTH_BATCH,
                         "batch_note": None}
    single = rep["runs"]["single"]
    devs = dict(single["devices"])
    assert devs.pop("xla_cpu_threads") == threads
    assert devs == {"platform": "cpu", "count": 1, "ids": [0], "sharded": False}
    assert all(b["batch_note"] is None for b in single["batches"].values())
    assert not any("sharded" in s for s in single["log"])


def test_sharded_step_compiles_once_per_shape(two_devices):
    rep, _ = two_devices
    for name, counts in rep["compiles"].items():
        assert len(counts) >= 3 and rep["padded"][name], (name, counts)
        assert counts[0] >= 1, (name, counts)
        assert sum(counts[1:]) == 0, f"{name}: compiles per batch {counts}"


def test_sharded_run_equals_single_device_run(two_devices):
    rep, out = two_devices
    a, b = out / "sharded", out / "single"
    assert rep["runs"]["sharded"]["warnings"] == rep["runs"]["single"]["warnings"]
    for table in ("plot_heights.csv", "plot_histograms.csv"):
        assert (a / table).read_text() == (b / table).read_text(), table
    with h5py.File(a / "frames.h5") as fa, h5py.File(b / "frames.h5") as fb:
        assert set(fa["sessions"]) == set(fb["sessions"]) == set(rep["placement"])
        for name in fa["sessions"]:
            ga, gb = fa["sessions"][name], fb["sessions"][name]
            assert set(ga) == set(gb)
            for k in ga:
                x, y = ga[k][()], gb[k][()]
                assert x.dtype == y.dtype and x.shape == y.shape, (name, k)
                np.testing.assert_array_equal(x, y, err_msg=f"{name}/{k}")  # NaN == NaN here
            key = "height_m" if "height_m" in ga else "contour_m"
            assert np.isfinite(ga[key][()]).any(), f"{name}: nothing measured, nothing compared"


# ----------------------------------------------------------------------------- in this process
@pytest.mark.parametrize("b, n, want", [(1, 2, 2), (3, 2, 4), (8, 2, 8), (5, 4, 8), (7, 1, 7),
                                        (1, 8, 8), (9, 8, 16)])
def test_round_batch(b, n, want):
    assert devices.round_batch(b, n) == want


def test_devices_config_validates_and_round_trips(tmp_path):
    assert EngineConfig().devices == "all"
    assert EngineConfig(devices=2).devices == "2"          # an int is stored as its string
    assert hash(EngineConfig(devices=2)) == hash(EngineConfig(devices="2"))
    for bad in ("x", "0", 0, -1, "-1", True, "1.5", ""):
        with pytest.raises(ValueError, match="devices"):
            EngineConfig(devices=bad)
    cfg = RunConfig().override({"engine": {"devices": "2"}})
    p = tmp_path / "p.toml"
    p.write_text(cfg.to_toml())
    assert 'devices = "2"' in p.read_text()
    assert RunConfig.from_toml(p) == cfg
    p.write_text('[engine]\ndevices = "none"\n')
    with pytest.raises(ConfigError, match="devices"):
        RunConfig.from_toml(p)


def test_one_device_places_nothing(tiny_field):
    import jax
    from cropheight_jax.engine.run import run_devices, session_batch
    from cropheight_jax.engine.runners import RUNNERS
    from cropheight_jax.io.season import SeasonFile
    if jax.device_count() != 1:
        pytest.skip("this process sees several devices")
    cfg = RunConfig()
    assert devices.frame_sharding("all") is None and devices.frame_sharding("1") is None
    info = run_devices(cfg)
    assert info["count"] == 1 and info["sharded"] is False
    assert session_batch(cfg, "side_rgb", info) == {"batch_size": cfg.engine.side_rgb_batch_size,
                                                    "batch_size_requested":
                                                    cfg.engine.side_rgb_batch_size}
    with SeasonFile(tiny_field) as season:
        for s in season.sessions.values():
            assert RUNNERS[s.modality](s, cfg).sharding is None
    with pytest.raises(ConfigError, match="only 1 cpu device"):
        run_devices(RunConfig().override({"engine": {"devices": "2"}}))


def test_cli_run_on_two_devices_says_so_and_equals_api_run(two_devices, two_devices_cli):
    _, out = two_devices
    cli, stderr = two_devices_cli
    assert "batches sharded over 2 cpu devices" in stderr
    assert f"batch rounded up from {SIDE_BATCH} to {SIDE_ROUNDED} frames" in stderr
    run = json.loads((cli / "run.json").read_text())
    assert run["devices"]["count"] == 2 and run["config"]["engine"]["devices"] == "all"
    for table in ("plot_heights.csv", "plot_histograms.csv"):
        assert (cli / table).read_text() == (out / "sharded" / table).read_text(), table
