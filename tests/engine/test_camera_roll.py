"""A depth camera rolled about its optical axis (``camera_roll_deg``).

A mast on uneven ground leans sideways: the camera is rolled, the ground it sees tilts
from one side of the frame to the other (3 degrees: +-8 cm at the edges of set-up A's
view at the row). The synthetic rig renders the roll (:class:`~cropheight_jax.synth.
depth.Rig`'s ``camera_roll_deg``); the session's optional ``camera_roll_deg`` attribute
gives it to the engine, which deprojects with it
(:func:`~cropheight_jax.kernels.geometry.to_robot_frame`). Where the file does not give
the roll, the session's ground check finds it (``ground_check.fitted_roll_deg``) and
flags the plots ``camera_roll`` (more than ``qa.depth_roll_deg`` off the calibration's);
``depth.ground_plane="auto"`` measures them with it.
"""
import dataclasses

import h5py
import numpy as np
import pytest

from cropheight_jax.config import QAConfig, RunConfig
from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.engine.run import process_season
from cropheight_jax.io.season import SeasonFile
from cropheight_jax.io.season_writer import write_root
from cropheight_jax.kernels import geometry
from cropheight_jax.pipelines import depth as P
from cropheight_jax.pipelines.depth_calibration import (ground_offset_at, session_ground_fit,
                                                        view_edges_x)
from cropheight_jax.synth import depth as sd

ROLL = 3.0
A = sd.Rig.from_setup("A")
#: session -> (rig roll, whether the file gives it)
SESSIONS = {"level": (0.0, True), "rolled": (ROLL, True), "rolled_unknown": (-ROLL, False)}
HEIGHTS = [0.45, 1.2]          # a short plot before rows over 1.5 m, a tall one before short
BACK = [[1.7, 0.5], [1.9, 0.45]]
#: a plot's mean against its truth: the level rig's own error on these plots is up to 3.6 %
#: (the short plot's registered mean: 12 of its 15 plants seen)
TOL = 0.04


def test_a_rolled_rig_renders_a_ground_that_its_roll_makes_flat():
    """Exact z-buffer depth of a rolled rig: deprojected with the roll, the ground is flat
    (mm); without it, it tilts by the roll across the view; the fit gives the roll."""
    rig = dataclasses.replace(A, camera_roll_deg=ROLL)
    sc = sd.build_scene(plot_order=[0], plot_height_m=[0.6], setup=rig, seed=2,
                        frames_per_plot=6, alley_frames=0, frame_shape=(240, 320))
    assert sc.calibration["camera_roll_deg"] == ROLL
    depth, labels = sd.render_depth_frames(sc, noise=False, return_labels=True)
    assert depth.shape == (6, 240, 320)
    c = sc.calibration
    fit = session_ground_fit(depth, fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"],
                             depth_scale_m=c["depth_scale_m"])
    assert fit.roll_deg == pytest.approx(ROLL, abs=0.25)
    assert fit.camera_pitch_deg == pytest.approx(A.camera_pitch_deg, abs=0.3)
    assert fit.mast_height_m == pytest.approx(A.mast_height_m, abs=0.01)
    for roll, tilt in ((ROLL, False), (0.0, True)):
        calib = P.DepthCalib.from_attrs(dict(c, camera_roll_deg=roll))
        x, y, z, valid = geometry.deproject(depth[0], calib.fx, calib.fy, calib.cx, calib.cy,
                                            calib.depth_scale_m)
        X, Y, _ = (np.asarray(a) for a in geometry.to_robot_frame(
            x, y, z, calib.camera_pitch_deg, calib.mast_height_m, calib.camera_roll_deg))
        g = (labels[0] == sd.LABEL_GROUND) & np.asarray(valid)
        left, right = Y[g & (X < -0.4)].mean(), Y[g & (X > 0.4)].mean()
        if tilt:
            assert left - right > 0.05         # sin(3 deg) ~ 5 cm per metre across
        else:
            assert abs(left) < 0.005 and abs(right) < 0.005
            assert np.std(Y[g]) < 0.015        # the ground's own roughness (6 mm rms)


def test_ground_offset_at_with_roll_matches_the_robot_frame_kernel():
    """The offset at (x, z) is the file calibration's height of the fitted ground's point
    there: put that point in the fitted (rolled) camera's coordinates, take it to the robot
    frame with the file's calibration (:func:`geometry.to_robot_frame`)."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        tg, hg, rg = rng.uniform(25, 75), rng.uniform(1.5, 4.0), rng.uniform(-5, 5)
        tf, hf, rf = tg + rng.normal(0, 2), hg + rng.normal(0, 0.1), rg + rng.normal(0, 2)
        x, z = rng.uniform(-1, 1), rng.uniform(0.4, 2.0)
        a, r = np.radians(tg), np.radians(rg)
        yl, zc = -hg * np.cos(a) + z * np.sin(a), hg * np.sin(a) + z * np.cos(a)
        xc, yc = x * np.cos(r) + yl * np.sin(r), -x * np.sin(r) + yl * np.cos(r)
        # the fitted rig's own frame gives the point back
        back = geometry.to_robot_frame(np.float32(xc), np.float32(yc), np.float32(zc), tg, hg, rg)
        np.testing.assert_allclose([float(v) for v in back], [x, 0.0, z], atol=1e-5)
        want = float(geometry.to_robot_frame(np.float32(xc), np.float32(yc), np.float32(zc),
                                             tf, hf, rf)[1])
        cal = {"camera_pitch_deg": tf, "mast_height_m": hf, "camera_roll_deg": rf}
        got = ground_offset_at(cal, camera_pitch_deg=tg, mast_height_m=hg, roll_deg=rg, z_m=z,
                               x_m=x)
        assert got == pytest.approx(want, abs=2e-5)
        same = {"camera_pitch_deg": tg, "mast_height_m": hg, "camera_roll_deg": rg}
        assert ground_offset_at(same, camera_pitch_deg=tg, mast_height_m=hg, roll_deg=rg,
                                z_m=z, x_m=x) == pytest.approx(0.0, abs=1e-12)
    # a roll off by dr: the edges at +-x read about +-x sin(dr)
    cal = {"camera_pitch_deg": 45.0, "mast_height_m": 3.0}
    for x in (-0.8, 0.8):
        off = ground_offset_at(cal, camera_pitch_deg=45.0, mast_height_m=3.0, roll_deg=2.0,
                               z_m=1.2, x_m=x)
        assert off == pytest.approx(-x * np.sin(np.radians(2.0)) * np.cos(np.radians(45.0)),
                                    rel=0.05)
    lo, hi = view_edges_x({"fx": 380.0, "cx": 319.5}, camera_pitch_deg=45.0,
                          mast_height_m=3.0, z_m=1.2, width=640)
    assert lo == pytest.approx(-hi) and hi == pytest.approx(
        (3.0 * np.sin(np.pi / 4) + 1.2 * np.cos(np.pi / 4)) * 320 / 380)


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    path = tmp_path_factory.mktemp("roll") / "roll.h5"
    with h5py.File(path, "w") as f:
        write_root(f, ["P1", "P2"])
        for name, (roll, known) in SESSIONS.items():
            sd.write_depth_session(f, name, plot_order=[0, 1], plot_height_m=HEIGHTS,
                                   setup=dataclasses.replace(A, camera_roll_deg=roll), seed=4,
                                   date="2026-08-01", frames_per_plot=18, alley_frames=3,
                                   back_height_m=BACK)
            attrs = f["sessions"][name].attrs
            assert ("camera_roll_deg" in attrs) == (roll != 0)
            if not known and "camera_roll_deg" in attrs:
                del attrs["camera_roll_deg"]
    return path


@pytest.fixture(scope="module")
def runs(field):
    plain = process_season(str(field), str(field.parent / "out"), config=RunConfig(),
                           progress=False)
    auto = process_season(str(field), str(field.parent / "out_auto"),
                          config=RunConfig(depth=DepthConfig(ground_plane="auto")),
                          progress=False)
    return plain, auto


def _rows(res):
    return {(r["session"], r["plot_id"], r["method"]): r for r in res.rows}


def test_the_roll_attribute_is_read_and_checked(field):
    with SeasonFile(str(field)) as sf:
        assert sf.sessions["rolled"].camera_roll_deg == ROLL
        assert sf.sessions["rolled"].calibration["camera_roll_deg"] == ROLL
        assert sf.sessions["rolled_unknown"].camera_roll_deg is None
        assert "camera_roll_deg" not in sf.sessions["level"].calibration


def test_a_rolled_rig_with_its_roll_is_measured_as_a_level_one(runs):
    """Both plots (a short one before rows over 1.5 m, a tall one before short rows)
    within TOL in both methods, level or rolled by 3 degrees, no ground_offset flag; the
    ground check finds the roll."""
    plain, _ = runs
    rows = _rows(plain)
    for (session, plot, method), r in rows.items():
        if session == "rolled_unknown":
            continue
        assert r["mean_m"] == pytest.approx(r["truth_mean_m"], rel=TOL), (session, plot, method)
        assert not {"ground_offset", "camera_roll"} & set(r["qa_flags"].split(";")), \
            (session, plot)
    checks = {n: s["ground_check"] for n, s in plain.run_json["sessions"].items()}
    assert checks["rolled"]["fitted_roll_deg"] == pytest.approx(ROLL, abs=0.4)
    assert checks["rolled_unknown"]["fitted_roll_deg"] == pytest.approx(-ROLL, abs=0.4)
    assert abs(checks["level"]["fitted_roll_deg"]) < 0.4
    for n in ("level", "rolled"):
        assert abs(checks[n]["offset_at_view_edge_m"]) < 0.01, n
        assert abs(checks[n]["offset_at_row_m"]) < 0.01, n
    assert plain.run_json["sessions"]["rolled"]["calibration"]["camera_roll_deg"] == ROLL


def test_an_unknown_roll_is_flagged_and_auto_measures_with_the_fitted_one(runs):
    """The file without the roll: camera_roll on every plot of the session (the ground at
    the frame's edges is several cm off, on the optical axis's plane it is not: no
    ground_offset); "auto" measures the session with the fitted roll (within TOL of the
    truth)."""
    plain, auto = runs
    g = plain.run_json["sessions"]["rolled_unknown"]["ground_check"]
    assert abs(g["offset_at_row_m"]) < QAConfig().depth_ground_offset_m
    assert abs(g["offset_at_view_edge_m"]) > 0.05              # 3 deg over ~2.6 m
    for (session, plot, method), r in _rows(plain).items():
        flags = set(r["qa_flags"].split(";"))
        assert ("camera_roll" in flags) == (session == "rolled_unknown"), (session, plot)
        assert "ground_offset" not in flags
    used = {n: s["ground_check"]["ground_plane"] for n, s in auto.run_json["sessions"].items()}
    assert used == {"level": "calibration", "rolled": "calibration",
                    "rolled_unknown": "fitted"}
    for (session, plot, method), r in _rows(auto).items():
        assert r["mean_m"] == pytest.approx(r["truth_mean_m"], rel=TOL), (session, plot, method)
