"""The per-plot stage run again on a finished run (bench.accuracy.replot_random_rigs).

| what | reference | tolerance |
| --- | --- | --- |
| per-frame step outputs (every array) and the session's row with every field of ``PLOT_STAGE_FIELDS`` changed | the same step under the defaults | exact |
| replot of a run under its own config | the engine's plots and summary (random_rig_accuracy) | exact |
| replot under a per-plot or [qa] change | runs; a [depth] field outside PLOT_STAGE_FIELDS, or a field modified since the run | ValueError naming it |
"""
import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest

from cropheight_jax.bench import accuracy as A
from cropheight_jax.config import RunConfig
from cropheight_jax.config.depth import PLOT_STAGE_FIELDS, DepthConfig
from cropheight_jax.io.season import SeasonFile

#: A value other than the default for every per-plot field (a new field needs one here).
OTHER = {"plant_spacing_m": 0.11, "frames_mean": "samples", "frames_plot_outliers": False,
         "reg_baseline_m": 0.1, "registered_estimator": "global", "registered_mean": "seen",
         "hidden_plants": False, "hidden_min_frac": 0.5, "reg_peak_frac": 0.1,
         "cluster_radius_frac": 0.3, "cluster_min_support": 0.3, "gap_low_z": 2.0,
         "leaf_off_line_m": 0.1, "leaf_off_line_frac": 0.5, "leaf_off_line_sides": 1,
         "leaf_as": "hidden", "local_ground": False, "local_ground_window_m": 1.0,
         "local_ground_min_pixels": 5, "local_ground_deadband_m": 0.004}


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory):
    wd = tmp_path_factory.mktemp("rigs")
    res = A.random_rig_accuracy(RunConfig(), seeds=[5], n_plots=2, frames_per_plot=5,
                                workdir=str(wd))
    (field,) = wd.glob("*.h5")
    return res, str(field)


def test_plot_stage_fields_leave_the_step_and_the_row_alone(rig_run):
    assert set(OTHER) == set(PLOT_STAGE_FIELDS)
    base = DepthConfig()
    assert all(getattr(base, k) != v for k, v in OTHER.items())
    with SeasonFile(rig_run[1]) as sf:      # the rig's own frames (the step compiled once)
        (s,) = sf.sessions.values()
        depth, pidx, calib = s.read(0, s.n_frames), s.plot_index, dict(s.calibration)
        prior = s.row_distance_m
    outs = [A.run_depth_session(depth, pidx, calib, cfg, row_distance_m=prior)[1]
            for cfg in (base, dataclasses.replace(base, **OTHER))]
    assert set(outs[0]) == set(outs[1]) and "contour_m" in outs[0]
    assert np.isfinite(outs[0]["contour_m"]).any()
    for k in outs[0]:
        np.testing.assert_array_equal(outs[0][k], outs[1][k], err_msg=k)


def test_replot_under_the_run_config_is_the_engine(rig_run):
    res, field = rig_run
    again = A.replot_random_rigs(RunConfig(), field)
    # NaN (the summary of unflagged plots when every plot is flagged) compares equal
    assert json.dumps(again, sort_keys=True) == json.dumps(res, sort_keys=True)


def test_replot_takes_per_plot_and_qa_changes_and_refuses_step_ones(rig_run):
    res, field = rig_run
    cfg = RunConfig()
    glob_ = A.replot_random_rigs(dataclasses.replace(
        cfg, depth=dataclasses.replace(cfg.depth, registered_estimator="global")), field)
    # method 2 from the global contour's peaks instead of the clusters: other heights
    # (these plots hold two plants each and no hidden one: the hidden-plant options do not
    # show here)
    assert [p["plot_id"] for p in glob_["plots"]] == [p["plot_id"] for p in res["plots"]]
    assert any(p["registered_m"] != q["registered_m"]
               for p, q in zip(glob_["plots"], res["plots"]))
    strict = A.replot_random_rigs(dataclasses.replace(
        cfg, qa=dataclasses.replace(cfg.qa, min_frames=10**6)), field)
    assert all("few_frames" in p["qa_flags"] for p in strict["plots"])
    with pytest.raises(ValueError, match=r"depth\.outlier_z"):
        A.replot_random_rigs(dataclasses.replace(
            cfg, depth=dataclasses.replace(cfg.depth, outlier_z=2.0)), field)
    st = os.stat(field)
    try:    # a field written again since the run (its frames.h5 is of the old one)
        os.utime(field, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
        with pytest.raises(ValueError, match="another input"):
            A.replot_random_rigs(cfg, field)
    finally:
        os.utime(field, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_accuracy_command_replot(rig_run, tmp_path, capsys, monkeypatch):
    from cropheight_jax import cpu_pool
    from cropheight_jax.cli import main
    # the command asks for the automatic XLA pool; keep the request from outliving the test
    monkeypatch.setattr(cpu_pool, "_cpu_threads_requested", False)
    res, field = rig_run
    wd, out = str(Path(field).parent), tmp_path / "acc.json"
    argv = ["accuracy", "--setups", "--rig-seeds", "5", "--plots", "2", "--frames-per-plot",
            "5", "--workdir", wd, "--replot", "--json", str(out), "--quiet"]
    assert main(argv) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("RIGS 1 random rigs, 2 plots")
    got = json.loads(out.read_text())["random_rigs"]
    assert json.dumps(got["plots"], sort_keys=True) == json.dumps(res["plots"], sort_keys=True)
    assert main(argv + ["--set", "depth.outlier_z=2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "depth.outlier_z" in err[0] and "run the engine again" in err[0]
    assert main(argv[:-6] + ["--workdir", str(tmp_path), "--replot", "--quiet"]) == 2
    assert "no finished run of these rigs" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main([a for a in argv if a not in ("--workdir", wd)])
    assert e.value.code == 2 and "--replot needs --workdir" in capsys.readouterr().err
