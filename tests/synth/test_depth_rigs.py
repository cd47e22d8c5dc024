"""Random depth rigs (synth.depth.random_session / Rig) and their season file."""
import dataclasses
import json
import math

import h5py
import numpy as np
import pytest

from cropheight_jax.io.schema import validate
from cropheight_jax.synth import depth as sd
from cropheight_jax.synth.field import make_random_depth_field


def test_random_sessions_cover_the_ranges_and_see_their_row():
    got = [sd.random_session(s) for s in range(60)]
    R = sd.RIG_RANGES
    for rs in got:
        rig = rs.rig
        for k in ("mast_height_m", "camera_pitch_deg", "row_distance_m", "row_spacing_m",
                  "hfov_deg"):
            lo, hi = R[k]
            assert lo - 1e-6 <= getattr(rig, k) <= hi + 1e-6, (k, rig)
        # _row_in_view (private) is what random_session promises; no public function states it
        assert sd._row_in_view(rig, rs.frame_shape, min(1.0, rig.mast_height_m - 0.6))
        h, b = rs.plot_height_m, rs.back_height_m
        assert sd.PLANT_SPACING_RANGE_M[0] <= rs.plant_spacing_m <= sd.PLANT_SPACING_RANGE_M[1]
        cv = rs.height_cv
        assert cv.shape == h.shape and np.all((cv >= sd.PLANT_HEIGHT_CV_RANGE[0])
                                              & (cv <= sd.PLANT_HEIGHT_CV_RANGE[1]))
        top = (rig.mast_height_m - 0.25) / (1 + 2.5 * cv.max())
        assert h.max() <= top + 1e-9 and b.max() <= top + 1e-9
        short = np.flatnonzero(h <= sd.SHORT_PLOT_M[1] + 1e-9)
        assert short.size and any(b[:, k].min() >= min(2 * h[k], top) - 1e-9 for k in short)
    # the draws are spread: both stages, priors on and off, pitches low and high
    assert {rs.stage for rs in got} == {"early", "late"}
    assert {rs.write_row_distance for rs in got} == {True, False}
    pitch = [rs.rig.camera_pitch_deg for rs in got]
    assert min(pitch) < 40 and max(pitch) > 62
    spacing = [rs.plant_spacing_m for rs in got]
    assert min(spacing) < 0.06 and max(spacing) > 0.11
    cvs = np.concatenate([rs.height_cv for rs in got])
    assert cvs.min() < 0.05 and cvs.max() > 0.1
    assert sum(rs.gap_m.max() > 0 for rs in got) > 10
    # every camera rolled about its optical axis, both ways, by up to RIG_ROLL_DEG
    roll = np.array([rs.rig.camera_roll_deg for rs in got])
    assert np.all(np.abs(roll) <= sd.RIG_ROLL_DEG) and roll.min() < -2 and roll.max() > 2
    assert [sd.rig_roll(s) for s in range(60)] == list(roll)


def test_wide_ranges_reach_beyond_the_generator_and_keep_the_other_draws():
    """ranges="wide" draws rigs and plantings from the probe's wider ranges (and beyond the
    generator's), sees its row, and leaves every draw that is not a range as it was."""
    gen = [sd.random_session(s) for s in range(40)]
    wide = [sd.random_session(s, ranges="wide") for s in range(40)]
    R, W = sd.RIG_RANGES, sd.WIDE_RIG_RANGES
    outside = set()
    for rs, rw in zip(gen, wide):
        for k in ("mast_height_m", "camera_pitch_deg", "row_distance_m", "row_spacing_m",
                  "hfov_deg"):
            v = getattr(rw.rig, k)
            assert W[k][0] - 1e-6 <= v <= W[k][1] + 1e-6, (k, rw.rig)
            if not R[k][0] <= v <= R[k][1]:
                outside.add(k)
        assert sd._row_in_view(rw.rig, rw.frame_shape, min(1.0, rw.rig.mast_height_m - 0.6))
        lo, hi = sd.WIDE_PLANT_SPACING_RANGE_M
        assert lo <= rw.plant_spacing_m <= hi
        assert np.all((rw.height_cv >= sd.WIDE_PLANT_HEIGHT_CV_RANGE[0])
                      & (rw.height_cv <= sd.WIDE_PLANT_HEIGHT_CV_RANGE[1]))
        assert (rw.frame_shape, rw.speed, rw.rig.camera_roll_deg, rw.noise_sigma_1m_m) == (
            rs.frame_shape, rs.speed, rs.rig.camera_roll_deg, rs.noise_sigma_1m_m)
        assert rw.describe()["ranges"] == "wide" and "ranges" not in rs.describe()
    assert outside == {"mast_height_m", "camera_pitch_deg", "row_distance_m", "row_spacing_m",
                       "hfov_deg"}
    with pytest.raises(ValueError, match="ranges"):
        sd.random_session(1, ranges="narrow")


def _image_row(rig, frame_shape, Y, Z):
    """Image row (v) of the point at height Y, horizontal distance Z (pinhole, pitched down)."""
    i = rig.intrinsics(frame_shape)
    p = math.radians(rig.camera_pitch_deg)
    dY = Y - rig.mast_height_m
    y, z = dY * math.cos(p) + Z * math.sin(p), -dY * math.sin(p) + Z * math.cos(p)
    return i["cy"] - i["fy"] * y / z


def _top_edge_lowest(rig, frame_shape, Z):
    """The lowest height at horizontal distance Z that the rays of the frame's top edge
    (row -0.5, every column) reach, the rays taken to the robot frame by the engine's
    geometry.to_robot_frame (with the rig's roll)."""
    from cropheight_jax.kernels import geometry
    i = rig.intrinsics(frame_shape)
    u = np.linspace(-0.5, frame_shape[1] - 0.5, 2001)
    xn, yn = (u - i["cx"]) / i["fx"], np.full_like(u, (i["cy"] + 0.5) / i["fy"])
    _, dY, dZ = (np.asarray(a, np.float64) for a in geometry.to_robot_frame(
        xn.astype(np.float32), yn.astype(np.float32), np.ones_like(u, np.float32),
        rig.camera_pitch_deg, 0.0, rig.camera_roll_deg))
    return float(np.min(rig.mast_height_m + dY * Z / dZ))


def test_view_top_is_where_the_top_edge_looks():
    for s in range(20):
        level = sd.random_session(s, roll=False).rig
        for z in (0.5, 1.0, level.row_distance_m):
            top = sd.view_top_m(level, (480, 640), z)
            if math.isfinite(top):
                assert _image_row(level, (480, 640), top, z) == pytest.approx(-0.5, abs=1e-6)
        rig = sd.random_session(s).rig                 # rolled: the edge's lowest end
        assert rig == dataclasses.replace(level, camera_roll_deg=rig.camera_roll_deg)
        for z in (0.5, 1.0, rig.row_distance_m):
            top = sd.view_top_m(rig, (480, 640), z)
            if math.isfinite(top):
                assert top == pytest.approx(_top_edge_lowest(rig, (480, 640), z), abs=2e-4)
                assert top <= sd.view_top_m(level, (480, 640), z) + 1e-12
    level = sd.Rig(mast_height_m=2.0, camera_pitch_deg=20, row_distance_m=1.0, hfov_deg=90.0)
    assert sd.view_top_m(level, (480, 640), 1.0) == math.inf       # top edge looks upwards


def test_measured_plots_stay_in_view_unless_asked():
    """tops="in_view" (default) keeps the tallest measured plant inside the frame at its row;
    "any" draws the same rig and lets tall plots out of the view's top."""
    out = 0
    for s in range(60):
        rs, anyt = sd.random_session(s), sd.random_session(s, tops="any")
        grow = 1 + 2.5 * rs.height_cv.max()
        assert rs.rig == anyt.rig and rs.stage == anyt.stage
        assert rs.plant_spacing_m == anyt.plant_spacing_m
        np.testing.assert_array_equal(rs.gap_m, anyt.gap_m)
        z = rs.rig.row_distance_m + sd.VIEW_TOP_BEYOND_M
        top = sd.view_top_m(rs.rig, rs.frame_shape, z) - sd.VIEW_TOP_MARGIN_M
        assert rs.plot_height_m.max() * grow <= top + 1e-9, s
        # the tallest plant's top seen from the camera lies inside the frame (row >= 0)
        assert _image_row(rs.rig, rs.frame_shape, rs.plot_height_m.max() * grow, z) >= 0
        out += anyt.plot_height_m.max() * grow > top + 1e-9
    assert out >= 5                      # "any" does reach out of the view on some rigs
    with pytest.raises(ValueError, match="tops"):
        sd.random_session(1, tops="all")


def test_random_session_is_deterministic():
    a, b = sd.random_session(7), sd.random_session(7)
    assert a.rig == b.rig and a.describe() == b.describe()
    np.testing.assert_array_equal(a.back_height_m, b.back_height_m)
    assert sd.random_session(8).rig != a.rig


def test_rig_intrinsics():
    rig = sd.Rig(mast_height_m=2.0, camera_pitch_deg=50, row_distance_m=1.0, hfov_deg=90.0,
                 principal_offset=(0.01, -0.02))
    i = rig.intrinsics((480, 640))
    assert i["fx"] == pytest.approx(320.0)
    assert 2 * math.degrees(math.atan(320 / i["fx"])) == pytest.approx(90.0)
    assert i["cx"] == pytest.approx(319.5 + 6.4) and i["cy"] == pytest.approx(239.5 - 9.6)
    assert sd.Rig.from_setup("A").intrinsics((480, 640)) == sd.intrinsics((480, 640))


def test_gap_removes_the_measured_rows_plants():
    kw = dict(plot_order=[0], plot_height_m=[1.0], setup="A", seed=3, frames_per_plot=30)
    full = sd.build_scene(**kw, missing_plant_p=0.0)
    gap = sd.build_scene(**kw, missing_plant_p=0.0, gap_m=[0.4])
    n_full = full.truth["plant_height_m"].size
    n_gap = gap.truth["plant_height_m"].size
    assert n_full - n_gap == pytest.approx(0.4 / sd.PLANT_SPACING_M, abs=1.5)
    x = np.sort(gap.truth["plant_x_m"])
    assert np.diff(x).max() > 0.35


@pytest.mark.parametrize("spacing", [0.04, 0.14])
def test_planting_follows_spacing_and_height_cv(spacing):
    """The truth's plants stand ``plant_spacing_m`` apart and their heights spread by each
    plot's ``height_cv`` (no missing plants: every gap is one spacing)."""
    cv = np.array([0.03, 0.12])
    sc = sd.build_scene(plot_order=[0, 1], plot_height_m=[0.8, 1.2], setup="A", seed=4,
                        frames_per_plot=60, missing_plant_p=0.0, plant_spacing_m=spacing,
                        height_cv=cv)
    h, pp, x = (sc.truth[k] for k in ("plant_height_m", "plant_plot_index", "plant_x_m"))
    for p, mean in enumerate([0.8, 1.2]):
        xs = np.sort(x[pp == p])
        # apexes lean by ~1-2 cm: the median gap is the spacing within 15 %
        assert np.median(np.diff(xs)) == pytest.approx(spacing, rel=0.15)
        rel = h[pp == p] / mean - 1
        n = rel.size
        assert n >= 0.9 * 60 * sd.TRAVEL_M / spacing
        # the sample s.d. of n clipped normals: within 4 standard errors of cv
        assert abs(rel.std(ddof=1) / cv[p] - 1) < 4 / np.sqrt(2 * (n - 1)) + 0.03, (p, n)
    with pytest.raises(ValueError, match="height_cv"):
        sd.build_scene(plot_order=[0], plot_height_m=[1.0], setup="A", seed=0,
                       frames_per_plot=2, height_cv=[0.05, 0.5])
    with pytest.raises(ValueError, match="plant_spacing_m"):
        sd.build_scene(plot_order=[0], plot_height_m=[1.0], setup="A", seed=0,
                       frames_per_plot=2, plant_spacing_m=0.0)


def test_plants_may_not_reach_the_camera():
    rig = sd.Rig(mast_height_m=1.9, camera_pitch_deg=50, row_distance_m=0.8)
    with pytest.raises(ValueError, match="rows behind would reach the camera"):
        sd.build_scene(plot_order=[0], plot_height_m=[0.5], setup=rig, seed=0,
                       frames_per_plot=2, back_height_m=[[1.7], [1.0]])


def test_random_field_file(tmp_path):
    p = make_random_depth_field(tmp_path / "rigs.h5", seeds=[3, 4], n_plots=2,
                                frames_per_plot=3, depth_shape=(48, 64))
    assert validate(p) == []
    with h5py.File(p, "r") as f:
        ids = [v.decode() for v in f["plots/plot_id"][:]]
        assert ids == ["R3-P1", "R3-P2", "R4-P1", "R4-P2"]
        for s, name in ((3, "rig_3"), (4, "rig_4")):
            g = f["sessions"][name]
            rs = sd.random_session(s, n_plots=2, frame_shape=(48, 64))
            assert json.loads(g.attrs["synthetic_rig"])["seed"] == s
            assert json.loads(g.attrs["synthetic_rig"])["plot_height_m"] == \
                rs.describe()["plot_height_m"]
            assert ("row_distance_m" in g.attrs) == rs.write_row_distance
            assert g.attrs["plant_spacing_m"] == rs.plant_spacing_m
            assert g.attrs["mast_height_m"] == rs.rig.mast_height_m
            pp = g["truth/plant_plot_index"][:]
            assert set(np.unique(pp)) <= {2 * (s - 3), 2 * (s - 3) + 1}


def test_calibration_error_is_drawn_apart_and_written_when_asked(tmp_path):
    errs = [sd.calibration_error(s) for s in range(1, 41)]
    assert errs == [sd.calibration_error(s) for s in range(1, 41)]          # deterministic
    dh, dp = np.array(errs).T
    assert np.all(np.abs(dh) <= sd.CALIBRATION_ERROR_MAST_M)
    assert np.all(np.abs(dp) <= sd.CALIBRATION_ERROR_PITCH_DEG)
    assert dh.min() < -0.03 < 0.03 < dh.max() and dp.min() < -0.75 < 0.75 < dp.max()
    plain = make_random_depth_field(tmp_path / "a.h5", seeds=[3], n_plots=2,
                                    frames_per_plot=3, depth_shape=(48, 64))
    off = make_random_depth_field(tmp_path / "b.h5", seeds=[3], n_plots=2,
                                  frames_per_plot=3, depth_shape=(48, 64),
                                  calibration_error=True)
    assert validate(off) == []
    with h5py.File(plain, "r") as a, h5py.File(off, "r") as b:
        ga, gb = a["sessions/rig_3"], b["sessions/rig_3"]
        e = sd.calibration_error(3)
        assert gb.attrs["mast_height_m"] == pytest.approx(ga.attrs["mast_height_m"] + e[0])
        assert gb.attrs["camera_pitch_deg"] == pytest.approx(ga.attrs["camera_pitch_deg"] + e[1])
        np.testing.assert_array_equal(ga["depth"][...], gb["depth"][...])    # same frames
        ra, rb = (json.loads(g.attrs["synthetic_rig"]) for g in (ga, gb))
        # the roll is left out of the file (unknown, read as 0): the error is minus the roll
        roll = sd.rig_roll(3)
        assert ga.attrs["camera_roll_deg"] == roll and "camera_roll_deg" not in gb.attrs
        assert rb.pop("calibration_error") == {"mast_height_m": e[0], "camera_pitch_deg": e[1],
                                               "camera_roll_deg": -roll}
        assert ra == rb                                                      # same rig


def test_random_field_file_out_of_view(tmp_path):
    """``tops="any"`` reaches the sessions: their plots are random_session(tops="any")'s."""
    seeds = [6, 11]                     # rigs whose view tops cut the measured row's plots
    p = make_random_depth_field(tmp_path / "any.h5", seeds=seeds, n_plots=4,
                                frames_per_plot=2, depth_shape=(48, 64), tops="any")
    with h5py.File(p, "r") as f:
        for s in seeds:
            got = json.loads(f["sessions"][f"rig_{s}"].attrs["synthetic_rig"])["plot_height_m"]
            want = sd.random_session(s, frame_shape=(48, 64), tops="any")
            assert got == want.describe()["plot_height_m"]
            assert got != sd.random_session(s, frame_shape=(48, 64)).describe()["plot_height_m"]


def test_sensor_noise_is_drawn_apart_and_rendered():
    """Each random rig's sensor noise comes from a stream of its own (the rig and its
    planting are those of the nominal-noise session), log-uniform over NOISE_FACTOR_RANGE,
    and the frames carry it: the noise the engine estimates from them is the drawn one."""
    from cropheight_jax.kernels import geometry
    noise = np.array([sd.rig_noise(s) for s in range(1, 61)])
    assert np.array_equal(noise, [sd.rig_noise(s) for s in range(1, 61)])   # deterministic
    lo, hi = (f * sd.NOISE_SIGMA_1M_M for f in sd.NOISE_FACTOR_RANGE)
    assert np.all((noise >= lo * 0.999) & (noise <= hi * 1.001))
    assert noise.min() < 0.8 * sd.NOISE_SIGMA_1M_M and noise.max() > 2.5 * sd.NOISE_SIGMA_1M_M
    a, b = sd.random_session(5), sd.random_session(5, noise=False)
    assert a.rig == b.rig and a.noise_sigma_1m_m == sd.rig_noise(5)
    assert b.noise_sigma_1m_m is None and "noise_sigma_1m_m" not in b.describe()
    da, db = dict(a.describe()), b.describe()
    assert da.pop("noise_sigma_1m_m") == a.noise_sigma_1m_m and da == db
    for rs in (dataclasses.replace(a, noise_sigma_1m_m=0.001),
               dataclasses.replace(a, noise_sigma_1m_m=0.008)):
        scene = sd.build_random_scene(rs, frames_per_plot=2, alley_frames=0)
        d = sd.render_depth_frames(scene, [0, 1])
        est = np.median([float(geometry.depth_noise_1m(x, scene.calibration["depth_scale_m"]))
                         for x in d])
        assert est == pytest.approx(rs.noise_sigma_1m_m, rel=0.15)   # 3-15 % high: curvature
    with pytest.raises(ValueError, match="noise_sigma_1m_m"):
        sd.build_scene(plot_order=[0], plot_height_m=[1.0], setup="A", seed=0,
                       frames_per_plot=2, noise_sigma_1m_m=0.0)


def test_frame_size_is_drawn_apart_and_written(tmp_path):
    """Each random rig's depth frame size is one of FRAME_SHAPES, from a stream of its own:
    the planting, roll and noise are the pinned session's, the rig sees its row in frames
    of that size, and the field writes each session at its own size."""
    shapes = [sd.rig_frame_shape(s) for s in range(1, 121)]
    assert shapes == [sd.rig_frame_shape(s) for s in range(1, 121)]          # deterministic
    assert set(shapes) == set(sd.FRAME_SHAPES)                                # all drawn
    for s in range(1, 31):
        rs, pinned = sd.random_session(s), sd.random_session(s, frame_shape=(480, 640))
        assert rs.frame_shape == sd.rig_frame_shape(s)
        assert rs.describe()["frame_shape"] == list(rs.frame_shape)
        assert pinned.describe()["frame_shape"] == [480, 640]
        assert sd._row_in_view(rs.rig, rs.frame_shape, min(1.0, rs.rig.mast_height_m - 0.6))
        assert rs.plant_spacing_m == pinned.plant_spacing_m
        np.testing.assert_array_equal(rs.height_cv, pinned.height_cv)
        assert rs.rig.camera_roll_deg == pinned.rig.camera_roll_deg == sd.rig_roll(s)
        assert rs.noise_sigma_1m_m == pinned.noise_sigma_1m_m == sd.rig_noise(s)
    # the draws of seeds 4 and 1 (the README's table has them): two small frames, fast
    seeds = [4, 1]
    assert [sd.rig_frame_shape(s) for s in seeds] == [(240, 424), (400, 640)]
    p = make_random_depth_field(tmp_path / "sizes.h5", seeds=seeds, n_plots=2,
                                frames_per_plot=1)
    assert validate(p) == []
    with h5py.File(p, "r") as f:
        for s in seeds:
            g = f["sessions"][f"rig_{s}"]
            h, w = sd.rig_frame_shape(s)
            assert g["depth"].shape[1:] == (h, w)
            assert json.loads(g.attrs["synthetic_rig"]) == json.loads(json.dumps(
                sd.random_session(s, n_plots=2).describe()))
            want = sd.random_session(s, n_plots=2).rig.intrinsics((h, w))
            assert g.attrs["fx"] == pytest.approx(want["fx"])
            assert g.attrs["cy"] == pytest.approx(want["cy"])


def test_synth_command_draws_or_pins_the_random_rigs_frame_size(tmp_path, capsys):
    """``cropheight synth --random-rigs`` writes each rig at its drawn frame size, or every
    one at ``--depth-shape``; a frame too small for any rig is exit 2."""
    from cropheight_jax.cli import main
    argv = ["--random-rigs", "1", "--seed", "4", "--plots", "2", "--frames-per-plot", "1"]
    drawn, pinned = tmp_path / "drawn.h5", tmp_path / "pinned.h5"
    assert main(["synth", str(drawn), *argv]) == 0
    assert main(["synth", str(pinned), *argv, "--depth-shape", "48", "64"]) == 0
    with h5py.File(drawn, "r") as a, h5py.File(pinned, "r") as b:
        assert a["sessions/rig_4/depth"].shape[1:] == sd.rig_frame_shape(4) == (240, 424)
        assert b["sessions/rig_4/depth"].shape[1:] == (48, 64)
    with pytest.raises(ValueError, match="H, W >= 8"):
        sd.random_session(4, frame_shape=(4, 64))
    steady = tmp_path / "steady.h5"
    assert main(["synth", str(steady), *argv, "--depth-shape", "48", "64",
                 "--rig-travel", "0.1"]) == 0
    with h5py.File(steady, "r") as f:
        rig = json.loads(f["sessions/rig_4"].attrs["synthetic_rig"])
        assert rig["travel_m"] == 0.1 and rig["stop_frames"] == 0
        cams = f["sessions/rig_4/truth/camera_x_m"][:]
        assert np.median(np.diff(cams)) == pytest.approx(0.1, rel=0.15)
    for bad in ("0", "-1", "nan"):
        with pytest.raises(SystemExit) as e:
            main(["synth", str(steady), *argv, "--rig-travel", bad])
        assert e.value.code == 2
    wide = tmp_path / "wide.h5"
    assert main(["synth", str(wide), *argv, "--depth-shape", "48", "64",
                 "--rig-ranges", "wide"]) == 0
    with h5py.File(wide, "r") as f:
        rig = json.loads(f["sessions/rig_4"].attrs["synthetic_rig"])
        want = sd.random_session(4, n_plots=2, frame_shape=(48, 64), ranges="wide")
        assert rig["ranges"] == "wide" and rig["mast_height_m"] == want.rig.mast_height_m
    with pytest.raises(SystemExit) as e:
        main(["synth", str(wide), *argv, "--rig-ranges", "narrow"])
    assert e.value.code == 2
    flat = tmp_path / "flat.h5"
    assert main(["synth", str(flat), *argv, "--depth-shape", "48", "64", "--rig-flat"]) == 0
    with h5py.File(drawn, "r") as a, h5py.File(flat, "r") as b:
        assert "relief_rms_m" in json.loads(a["sessions/rig_4"].attrs["synthetic_rig"])
        assert "relief_rms_m" not in json.loads(b["sessions/rig_4"].attrs["synthetic_rig"])
    fat = tmp_path / "fat.h5"
    assert main(["synth", str(fat), *argv, "--depth-shape", "48", "64",
                 "--rig-edge-fattening"]) == 0
    with h5py.File(drawn, "r") as a, h5py.File(fat, "r") as b:
        assert "edge_fattening_px" not in json.loads(a["sessions/rig_4"].attrs["synthetic_rig"])
        got = json.loads(b["sessions/rig_4"].attrs["synthetic_rig"])
        assert got["edge_fattening_px"] == sd.rig_edge_fattening(4)
    capsys.readouterr()


def test_pass_speed_is_drawn_apart_and_moves_the_camera():
    """Each random pass's speed comes from a stream of its own (the rig, planting, roll,
    noise and frame size are the pinned pass's): the travel per frame log-uniform over
    TRAVEL_RANGE_M, a swing up to SPEED_SWING_MAX, a stop in about STOP_P of the passes;
    the camera moves so (plots keep their length in metres), and a pinned 5 cm per frame
    is the pass of the generator before it, plant by plant."""
    speeds = [sd.rig_speed(s) for s in range(1, 121)]
    assert speeds == [sd.rig_speed(s) for s in range(1, 121)]                # deterministic
    t = np.array([v.travel_m for v in speeds])
    lo, hi = sd.TRAVEL_RANGE_M
    assert np.all((t >= lo * 0.999) & (t <= hi * 1.001))
    assert t.min() < 0.015 and t.max() > 0.1 and 0.02 < np.median(t) < 0.06
    assert all(0 <= v.swing <= sd.SPEED_SWING_MAX for v in speeds)
    stops = [v for v in speeds if v.stop_frames]
    assert 0.15 < len(stops) / len(speeds) < 0.45
    assert all(sd.STOP_FRAMES[0] <= v.stop_frames <= sd.STOP_FRAMES[1] for v in stops)
    for s in range(1, 21):
        rs, pinned = sd.random_session(s), sd.random_session(s, travel=0.05)
        assert rs.rig == pinned.rig and rs.frame_shape == pinned.frame_shape
        assert rs.plant_spacing_m == pinned.plant_spacing_m
        np.testing.assert_array_equal(rs.plot_height_m, pinned.plot_height_m)
        assert rs.speed.travel_m == sd.rig_speed(s).travel_m
        assert 0 <= rs.speed.stop_plot < 4
        d = rs.describe()
        assert d["travel_m"] == rs.speed.travel_m and d["stop_frames"] == rs.speed.stop_frames
    # a slow pass that stops, and a fast one (scenes only: no rendering)
    slow = sd.PassSpeed(travel_m=0.012, swing=0.3, period_m=3.0, stop_plot=1, stop_at=0.4,
                        stop_frames=10)
    fast = sd.PassSpeed(travel_m=0.14)
    base = sd.random_session(3, n_plots=3)
    lengths = {}
    for sp in (slow, fast):
        rs = dataclasses.replace(base, speed=sp)
        sc = sd.build_random_scene(rs)
        fpp, alley = sd.pass_frames(sp, 30, 4)
        steps = np.diff(sc.x_cam_m)
        counts = np.bincount(sc.plot_index[sc.plot_index >= 0], minlength=3)
        assert list(counts) == [fpp + (sp.stop_frames if k == sp.stop_plot else 0)
                                for k in range(3)]
        moving = np.abs(steps) > 5 * sd.STOP_JITTER_M
        assert np.median(steps[moving]) == pytest.approx(sp.travel_m, rel=0.1)
        assert (~moving).sum() == sp.stop_frames
        if sp.stop_frames:
            still = np.flatnonzero(~moving)
            assert np.all(sc.plot_index[still + 1] == sp.stop_plot)   # the stop is in its plot
        lengths[sp.travel_m] = np.diff(sc.plot_x_m, axis=1).ravel()
    # plots as long (m) at either speed as at 5 cm per frame, within the swing
    assert np.all(np.abs(lengths[0.012] / 1.5 - 1) < 0.4)
    assert np.all(np.abs(lengths[0.14] / 1.5 - 1) < 0.15)
    a = sd.build_random_scene(sd.random_session(5, travel=0.05))
    b = sd.build_random_scene(dataclasses.replace(sd.random_session(5), speed=None))
    np.testing.assert_array_equal(a.x_cam_m, b.x_cam_m)
    for k in a.plants:
        np.testing.assert_array_equal(a.plants[k], b.plants[k])
    # the scene of the generator before the speed was drawn (cdf1902), by its sums
    for fpp, cams, heights in ((30, 427.9496254401534, 133.75691918730462),
                               (1, 5.963929728627783, 12.03301680706855)):
        sc = sd.build_random_scene(sd.random_session(5, travel=0.05), frames_per_plot=fpp)
        assert float(sc.x_cam_m.sum()) == pytest.approx(cams, rel=1e-12)
        assert float(sc.plants["height"].sum()) == pytest.approx(heights, rel=1e-12)
    for bad in (dict(travel_m=0.0), dict(swing=1.0), dict(period_m=0.0), dict(stop_at=1.5),
                dict(stop_frames=-1)):
        with pytest.raises(ValueError, match="PassSpeed"):
            sd.PassSpeed(**bad)
    for bad in (0.0, -0.05, float("nan"), 2.0):
        with pytest.raises(ValueError, match="travel"):
            sd.random_session(5, travel=bad)


def test_relief_is_drawn_apart_and_the_plants_stand_on_the_ground():
    """Each random rig's relief comes from a stream of its own (the rig, its planting and
    its noise are the flat session's), within RELIEF_RMS_RANGE_M; the ground the frames show
    and every plant's base follow it, and the truth stays each plant's height above its
    own base."""
    reliefs = [sd.rig_relief(s) for s in range(1, 41)]
    assert reliefs == [sd.rig_relief(s) for s in range(1, 41)]              # deterministic
    rms = np.array([r.rms_m for r in reliefs])
    lo, hi = sd.RELIEF_RMS_RANGE_M
    assert np.all((rms >= lo - 1e-4) & (rms <= hi + 1e-4)) and np.ptp(rms) > 0.5 * (hi - lo)
    lam = np.concatenate([r.wavelength_m for r in reliefs])
    assert lam.min() >= sd.RELIEF_WAVELENGTH_RANGE_M[0] and lam.max() <= sd.RELIEF_WAVELENGTH_RANGE_M[1]
    a, b = sd.random_session(7, roll=False), sd.random_session(7, roll=False, relief=False)
    assert a.relief == sd.rig_relief(7) and b.relief is None
    assert a.rig == b.rig and a.noise_sigma_1m_m == b.noise_sigma_1m_m
    da = dict(a.describe())
    assert da.pop("relief_rms_m") == a.relief.rms_m and da.pop("relief_row_rms_m") > 0
    assert da == b.describe()
    # the vehicle rides the ground under the camera: no relief there
    x = np.linspace(0, 10, 50)
    np.testing.assert_allclose(a.relief.height(x, 0.0), 0.0, atol=1e-12)
    sa, sb = sd.build_random_scene(a), sd.build_random_scene(b)
    np.testing.assert_array_equal(sa.truth["plant_height_m"], sb.truth["plant_height_m"])
    P = sa.plants
    np.testing.assert_allclose(P["base_y"], a.relief.height(P["x"], P["z"]), atol=1e-12)
    np.testing.assert_array_equal(sb.plants["base_y"], 0.0)
    # a noise-free frame (level camera: its z-buffer is its image): the ground pixels lie
    # on the relief at their place, up to the roughness (clods under half a metre)
    from cropheight_jax.pipelines import depth as PD
    d = sd.render_depth_frames(sa, [5], noise=False)[0]
    X, Y, Z, _, valid = (np.asarray(v) for v in PD.robot_planes(
        d, PD.DepthCalib.from_attrs(sa.calibration), cfg=PD.DepthConfig()))
    lab = sd._zbuffer(sa, 5) & np.uint32(0xFF)
    g = valid & (lab == sd.LABEL_GROUND) & (Z > 0.3) & (Z < 2.5)
    Xw = X[g] + sa.x_cam_m[5]
    d = Y[g] - a.relief.height(Xw, Z[g])
    assert abs(np.median(d)) < 0.002 and np.std(d) < 2 * sd.GROUND_RMS_M, (np.median(d),
                                                                            np.std(d))


def _np_fatten(keys, k):
    """Per-pixel reference of synth.depth.fatten_edges: the nearest surface in the
    (2k+1)^2 window (the smallest key: depth, then label), taken where it is nearer than
    the pixel's own by more than a discontinuity."""
    H, W = keys.shape
    out = keys.copy()
    for r in range(H):
        for c in range(W):
            if keys[r, c] == sd._NO_HIT:
                continue
            win = keys[max(r - k, 0):r + k + 1, max(c - k, 0):c + k + 1]
            best = int(win.min())
            z, zn = int(keys[r, c]) >> 8, best >> 8
            gap_m, zn_m = (z - zn) * sd.DEPTH_SCALE_M, zn * sd.DEPTH_SCALE_M
            if gap_m > sd.EDGE_JUMP_ABS_M + sd.EDGE_JUMP_REL * zn_m:
                out[r, c] = best
    return out


@pytest.mark.parametrize("k", [1, 2, 3, 5, 12])
def test_edge_fattening_matches_a_per_pixel_reference(k):
    """fatten_edges against a per-pixel loop on fresh random z-buffers (exact, windows cut
    at the borders, k up to beyond the frame): a pixel within k px of a surface nearer by
    more than a discontinuity takes that surface's key; pixels without a surface stay so;
    k = 0 is the identity."""
    rng = np.random.default_rng(1000 + k)
    for _ in range(3):
        H, W = rng.integers(3, 30, 2)
        z = rng.choice([800, 1500, 1520, 3000], size=(H, W)) + rng.integers(0, 20, (H, W))
        keys = ((z.astype(np.uint32) << np.uint32(8)) | rng.integers(0, 30, (H, W)).astype(
            np.uint32)).astype(np.uint32)
        keys[rng.random((H, W)) < 0.1] = sd._NO_HIT
        got = sd.fatten_edges(keys, k)
        assert got.dtype == keys.dtype
        np.testing.assert_array_equal(got, _np_fatten(keys, k))
        np.testing.assert_array_equal(sd.fatten_edges(keys, 0), keys)


def test_edge_fattening_grows_a_near_surface_by_k_pixels():
    """A hand-made z-buffer: a near pixel (1 m) over a far ground (3 m) grows into a
    (2k+1)^2 square carrying its own label; a 20 mm step, under the discontinuity (6 cm at
    1 m), is not fattened; pixels without a surface stay without."""
    def key(mm, lab):
        return np.uint32((mm << 8) | lab)
    keys = np.full((15, 15), key(3000, 1), np.uint32)
    keys[7, 7] = key(1000, 9)
    keys[0, :] = key(2980, 2)                      # 2 cm nearer than the ground
    keys[14, 14] = sd._NO_HIT
    for k in (1, 2, 3):
        out = sd.fatten_edges(keys, k)
        near = out == key(1000, 9)
        assert near.sum() == (2 * k + 1) ** 2 and near[7 - k:8 + k, 7 - k:8 + k].all()
        assert np.array_equal(out[0], keys[0]) and (out[1:6, :] != key(2980, 2)).all()
        assert out[14, 14] == sd._NO_HIT


def test_edge_fattening_is_drawn_apart_only_when_asked():
    """The random rigs' edge fattening comes from a stream of its own, 0-3 px, only with
    edge_fattening=True (the default rigs' conditions and frames are those before it);
    a fattened frame's nearer surfaces cover more pixels; bad values are refused."""
    ks = [sd.rig_edge_fattening(s) for s in range(1, 61)]
    assert ks == [sd.rig_edge_fattening(s) for s in range(1, 61)]
    assert set(ks) == set(range(sd.EDGE_FATTENING_RANGE_PX + 1))
    a, b = sd.random_session(7, edge_fattening=True), sd.random_session(7)
    assert b.edge_fattening_px is None and "edge_fattening_px" not in b.describe()
    da = dict(a.describe())
    assert da.pop("edge_fattening_px") == sd.rig_edge_fattening(7) and da == b.describe()
    rs = dataclasses.replace(b, relief=None)
    plain = sd.build_random_scene(rs, frames_per_plot=2, alley_frames=0)
    fat = sd.build_random_scene(dataclasses.replace(rs, edge_fattening_px=3),
                                frames_per_plot=2, alley_frames=0)
    assert plain.edge_fattening_px == 0 and fat.edge_fattening_px == 3
    d0 = sd.render_depth_frames(plain, [1])
    d1 = sd.render_depth_frames(fat, [1])
    near0 = (d0 > 0) & (d0 < np.percentile(d0[d0 > 0], 20))
    near1 = (d1 > 0) & (d1 < np.percentile(d0[d0 > 0], 20))
    assert near1.sum() > 1.05 * near0.sum()          # the nearer surfaces grew
    with pytest.raises(ValueError, match="edge_fattening_px"):
        sd.build_scene(plot_order=[0], plot_height_m=[1.0], setup="A", seed=0,
                       frames_per_plot=2, edge_fattening_px=-1)
    for bad in (1.5, True, sd.EDGE_FATTENING_MAX_PX + 1):
        with pytest.raises(ValueError, match="edge_fattening_px"):
            sd.build_scene(plot_order=[0], plot_height_m=[1.0], setup="A", seed=0,
                           frames_per_plot=2, edge_fattening_px=bad)
