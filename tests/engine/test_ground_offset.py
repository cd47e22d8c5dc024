"""The ``ground_offset`` QA flag: a depth session whose calibration puts the ground
where the camera does not see it.

The same rendered plots in three sessions: the true calibration, a mast height set
5 cm too high (every height reads ~5 cm high: +10 % on a 0.5 m plot, and no other
flag says so), and a pitch set 1.5 degrees too steep. The engine fits the ground to
frames sampled over each session (as ``calibrate.py --depth`` does) and flags every
plot of the sessions whose calibration puts that ground more than
``qa.depth_ground_offset_m`` off at the measured row; ``depth.ground_plane`` "auto" or
"fitted" measures the heights above that fitted ground instead. Those tests measure on
the plane alone (``depth.local_ground`` off); with the local ground (default) the
heights stand on the ground seen near the row, which a wrong mast height or pitch moves
with the plants: the means come back and the flag, not needed, is not raised.
"""
import h5py
import numpy as np
import pytest

from cropheight_jax.config import QAConfig, RunConfig
from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.engine.run import process_season
from cropheight_jax.io.season_writer import write_root
from cropheight_jax.pipelines.depth_calibration import ground_offset_at
from cropheight_jax.synth import depth as sd

WRONG = {"true": {}, "mast_high": {"mast_height_m": 0.05}, "pitch_steep": {"camera_pitch_deg": 1.5}}
#: The plane alone: the check and ``ground_plane`` as they act without the local ground.
PLANE = DepthConfig(local_ground=False)


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    d = tmp_path_factory.mktemp("ground")
    path = d / "ground.h5"
    with h5py.File(path, "w") as f:
        write_root(f, ["P1", "P2"])
        for name, delta in WRONG.items():
            sd.write_depth_session(f, name, plot_order=[0, 1], plot_height_m=[0.5, 1.2],
                                   setup="A", seed=3, date="2026-08-01", frames_per_plot=16,
                                   alley_frames=3)
            for k, v in delta.items():
                f["sessions"][name].attrs[k] = float(f["sessions"][name].attrs[k]) + v
    return path


@pytest.fixture(scope="module")
def run(field):
    return process_season(str(field), str(field.parent / "out"),
                          config=RunConfig(depth=PLANE), progress=False)


@pytest.fixture(scope="module")
def run_auto(field):
    cfg = RunConfig(depth=DepthConfig(ground_plane="auto", local_ground=False))
    return process_season(str(field), str(field.parent / "out_auto"), config=cfg,
                          progress=False)


def test_a_wrong_calibration_flags_every_plot_and_the_true_one_none(run):
    flags = {(r["session"], r["plot_id"]): r["qa_flags"].split(";") for r in run.rows}
    for (session, plot), f in flags.items():
        assert ("ground_offset" in f) == (session != "true"), (session, plot, f)
    checks = {n: s["ground_check"] for n, s in run.run_json["sessions"].items()}
    assert abs(checks["true"]["offset_at_row_m"]) < 0.01
    assert checks["mast_high"]["offset_at_row_m"] == pytest.approx(0.05, abs=0.01)
    assert checks["pitch_steep"]["offset_at_row_m"] < -QAConfig().depth_ground_offset_m
    # the flag's limit for each session's noise, as run.json states it
    for n, s in run.run_json["sessions"].items():
        assert checks[n]["offset_limit_m"] == pytest.approx(QAConfig().depth_ground_offset_limit_m(
            s["depth_noise_1m_m"]["used"]), abs=2e-6)
    # the fit finds the true rig whatever the file says (no roll: these rigs have none)
    for n in WRONG:
        assert abs(checks[n]["fitted_roll_deg"]) < 0.5
        assert checks[n]["fitted_mast_height_m"] == pytest.approx(
            checks["true"]["fitted_mast_height_m"], abs=0.01)
    # what the flag guards against: the heights move with the calibration
    mean = {(r["session"], r["plot_id"]): r["mean_m"] for r in run.rows
            if r["method"] == "registered"}
    assert mean[("mast_high", "P1")] - mean[("true", "P1")] == pytest.approx(0.05, abs=0.015)


def _means(res):
    return {(r["session"], r["plot_id"], r["method"]): r["mean_m"] for r in res.rows}


def test_auto_measures_a_wrong_calibration_on_the_fitted_ground(run, run_auto):
    """``ground_plane="auto"``: the sessions whose calibration is off are measured above
    the fitted ground (their heights come back to the true session's, their plots keep
    the flag); the true session is measured as before."""
    plain, auto = _means(run), _means(run_auto)
    used = {n: s["ground_check"]["ground_plane"] for n, s in run_auto.run_json["sessions"].items()}
    assert used == {"true": "calibration", "mast_high": "fitted", "pitch_steep": "fitted"}
    assert {s["ground_check"]["ground_plane"] for s in run.run_json["sessions"].values()} \
        == {"calibration"}
    for (session, plot, method), m in auto.items():
        truth = plain[("true", plot, method)]
        if session == "true":
            assert m == plain[(session, plot, method)]
        else:   # back at the true calibration's, which the file's missed by 4-10 %: the
            # fitted ground differs from the rig's by a few mm and hundredths of a degree,
            # which moves the means by <= 0.7 % here (0.2 % before the ground's roughness lost
            # its long components, whose plane the fit had followed); method 1's few peaks on
            # the short plot can move more (2.0 % then: a tiny change of the ground moves
            # which ones count)
            rel = 0.01 if method == "registered" else 0.025
            assert m == pytest.approx(truth, rel=rel), (session, plot, method)
    assert abs(plain[("mast_high", "P1", "registered")] / plain[("true", "P1", "registered")]
               - 1) > 0.05
    assert [r["qa_flags"] for r in run_auto.rows] == [r["qa_flags"] for r in run.rows]
    from cropheight_jax.engine.summary import format_summary
    notes = [ln for ln in format_summary(run_auto).splitlines() if "fitted to its" in ln]
    assert [n.split(":")[1].strip() for n in notes] == ["mast_high", "pitch_steep"]
    assert not [ln for ln in format_summary(run).splitlines() if "fitted to its" in ln]
    # the file's calibration is what run.json states; the check is the same
    for n, s in run_auto.run_json["sessions"].items():
        assert s["calibration"] == run.run_json["sessions"][n]["calibration"]
        assert s["ground_check"]["offset_at_row_m"] == pytest.approx(
            run.run_json["sessions"][n]["ground_check"]["offset_at_row_m"], abs=1e-9)


def test_fitted_always_replaces_the_calibration(field, run):
    """``ground_plane="fitted"`` measures every session above its fitted ground, the
    exact one too (within the fit's few millimetres), even with the check off."""
    cfg = RunConfig(depth=DepthConfig(ground_plane="fitted", local_ground=False),
                    qa=QAConfig(depth_ground_offset_m=0.0, depth_roll_deg=0.0))
    res = process_season(str(field), str(field.parent / "out_fitted"), config=cfg,
                         progress=False)
    assert {s["ground_check"]["ground_plane"] for s in res.run_json["sessions"].values()} \
        == {"fitted"}
    plain = _means(run)
    for (session, plot, method), m in _means(res).items():
        assert m == pytest.approx(plain[("true", plot, method)], abs=0.012)
    assert all("ground_offset" not in r["qa_flags"] for r in res.rows)     # check off


def test_the_local_ground_takes_a_wrong_calibration_out(field, run):
    """Default config: each frame's heights stand on the ground it sees near the row, so a
    mast 5 cm high or a pitch 1.5 deg steep moves that ground and the plants alike; every
    plot's mean comes back to the true calibration's and no plot is flagged
    ``ground_offset`` (run.json's check still states the offsets). The mast's offset
    cancels exactly; the pitch's moves the heights by ``-Z dtheta``, which the ground's line
    in Z takes out at the row within 1 % for the registered means and 5 % for method 1's
    few peaks on the short plot (-4.1 % here against the true calibration's, -9.2 % on the
    plane alone)."""
    res = process_season(str(field), str(field.parent / "out_local"), config=RunConfig(),
                         progress=False)
    local, plane = _means(res), _means(run)
    for (session, plot, method), m in local.items():
        truth = local[("true", plot, method)]
        rel = 0.01 if method == "registered" else 0.05
        assert m == pytest.approx(truth, rel=rel), (session, plot, method, m, truth)
        if session == "mast_high":
            assert m == pytest.approx(truth, abs=1e-4)
    assert abs(plane[("mast_high", "P1", "registered")]
               / plane[("true", "P1", "registered")] - 1) > 0.05        # on the plane alone
    assert all("ground_offset" not in r["qa_flags"] for r in res.rows)
    for n, s in res.run_json["sessions"].items():
        assert s["ground_check"]["offset_at_row_m"] == pytest.approx(
            run.run_json["sessions"][n]["ground_check"]["offset_at_row_m"], abs=1e-9)


def test_the_check_can_be_turned_off(tmp_path):
    path = tmp_path / "g.h5"
    with h5py.File(path, "w") as f:
        write_root(f, ["P1"])
        sd.write_depth_session(f, "s", plot_order=[0], plot_height_m=[0.6], setup="B", seed=1,
                               date="2026-08-01", frames_per_plot=8, alley_frames=2)
        f["sessions/s"].attrs["mast_height_m"] = float(f["sessions/s"].attrs["mast_height_m"]) + 0.1
    cfg = RunConfig(qa=QAConfig(depth_ground_offset_m=0.0, depth_roll_deg=0.0))
    res = process_season(str(path), str(tmp_path / "out"), config=cfg, progress=False)
    assert all("ground_offset" not in r["qa_flags"] for r in res.rows)
    assert res.run_json["sessions"]["s"]["ground_check"]["offset_at_row_m"] is None


def test_ground_offset_at_matches_a_deprojected_point():
    """The offset is the height the file's calibration gives the fitted ground's point at
    the row: deproject that point with the fitted rig, reproject it with the file's."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        tf, hf = rng.uniform(25, 75), rng.uniform(1.5, 4.0)
        tg, hg = tf + rng.normal(0, 2), hf + rng.normal(0, 0.1)
        z = rng.uniform(0.4, 2.0)
        a, b = np.radians(tg), np.radians(tf)
        cam_y = (0 - hg) * np.cos(a) + z * np.sin(a)
        cam_z = (hg - 0) * np.sin(a) + z * np.cos(a)
        want = hf + cam_y * np.cos(b) - cam_z * np.sin(b)
        got = ground_offset_at({"camera_pitch_deg": tf, "mast_height_m": hf},
                               camera_pitch_deg=tg, mast_height_m=hg, z_m=z)
        assert got == pytest.approx(want, abs=1e-12)
        assert ground_offset_at({"camera_pitch_deg": tf, "mast_height_m": hf},
                                camera_pitch_deg=tf, mast_height_m=hf, z_m=z) == \
            pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("roll", [-3.0, 2.0])
def test_the_fit_measures_a_roll_about_the_optical_axis(roll):
    """Frames of a camera rolled about its optical axis (rendered on a wider canvas, the
    image turned by ``roll`` degrees about the principal point, OpenCV's sign: counter-
    clockwise, and cut back): the session's ground fit gives the roll (run.json's
    ``ground_check.fitted_roll_deg``, opposite sign) and the rig's pitch and height."""
    import dataclasses
    import cv2
    from cropheight_jax.pipelines.depth_calibration import session_ground_fit
    m = 24
    sc = sd.build_scene(plot_order=[0], plot_height_m=[0.6], setup="A", seed=2,
                        frames_per_plot=8, alley_frames=0, frame_shape=(240, 320))
    c = sc.cam
    sc.cam = dataclasses.replace(c, H=c.H + 2 * m, W=c.W + 2 * m, cx=c.cx + m, cy=c.cy + m)
    sc.frame_shape = (c.H + 2 * m, c.W + 2 * m)
    turn = cv2.getRotationMatrix2D((c.cx + m, c.cy + m), roll, 1.0)
    frames = np.stack([cv2.warpAffine(big, turn, big.shape[::-1], flags=cv2.INTER_NEAREST)
                       [m:m + c.H, m:m + c.W] for big in sd.render_depth_frames(sc)])
    cal = sc.calibration
    fit = session_ground_fit(frames, fx=cal["fx"], fy=cal["fy"], cx=cal["cx"], cy=cal["cy"],
                             depth_scale_m=cal["depth_scale_m"])
    assert fit.roll_deg == pytest.approx(-roll, abs=0.4)
    assert fit.camera_pitch_deg == pytest.approx(cal["camera_pitch_deg"], abs=0.5)
    assert fit.mast_height_m == pytest.approx(cal["mast_height_m"], abs=0.02)
