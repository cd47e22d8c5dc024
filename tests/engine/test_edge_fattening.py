"""A depth sensor that fattens edges (``edge_fattening_px``).

A window-based stereo matcher grows every surface in front of a farther one by about
``k`` px (:func:`cropheight_jax.synth.depth.fatten_edges` renders it), so a plant's top
reads ``k`` px higher. The session's optional ``edge_fattening_px`` attribute gives ``k``
to the engine, whose step then drops the pixels within ``k`` px of a farther surface
(:func:`cropheight_jax.kernels.geometry.fattened_rim`); without it the heights stand as
measured.
"""

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cropheight_jax.config import RunConfig
from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.engine.run import process_season
from cropheight_jax.io.season import SeasonFile
from cropheight_jax.io.season_writer import write_root
from cropheight_jax.pipelines import depth as P
from cropheight_jax.synth import depth as sd

K = 3
#: session -> (the sensor's fattening, whether the file gives it)
SESSIONS = {"sharp": (0, False), "fattened": (K, True), "fattened_unknown": (K, False)}
HEIGHTS = [0.45, 1.2]          # a short plot before rows over 1.5 m, a tall one before short
BACK = [[1.7, 0.5], [1.9, 0.45]]
#: a plot's mean against its truth: the sharp sensor's own error on these plots is up to
#: 2.6 %; the rims dropped, gaps narrower than 2k + 1 px between leaves stay filled (no
#: farther pixel is left in them), which lifts the short plot's hidden plants' bounds:
#: its registered mean reads 5 % high at k = 3 (2.6 % with the sharp sensor)
TOL = 0.06
SCENE = dict(plot_order=[0, 1], plot_height_m=HEIGHTS, setup="A", seed=4, frames_per_plot=18,
             alley_frames=3, back_height_m=BACK)


#: the lift (m) of the plants' tops that a fattening of k px gives these frames (the
#: sharp sensor's against the same frames fattened: docs/measurements.md, twentieth round)
LIFT = {1: (0.0005, 0.004), 2: (0.006, 0.013), 3: (0.013, 0.025)}


@pytest.mark.parametrize("k", [1, 2, 3])
def test_the_step_takes_the_fattened_rim_off_the_plants_tops(k):
    """Frame by frame, on both plots: the contour's top tenth (the plants' tops) of a
    sensor fattening by k px stands LIFT[k] over the sharp sensor's; with the rim dropped,
    within 3 mm of it (at 1 px a little low: where the rim's own outer pixel was dropped
    the stand-in takes off a true edge pixel too)."""
    sharp = sd.build_scene(**SCENE)
    fat = sd.build_scene(**SCENE, edge_fattening_px=k)
    calib = P.DepthCalib.from_attrs(sharp.calibration)
    z = jnp.float32(sharp.row_z_m[0])

    def contour(cfg):
        return jax.jit(lambda d: P.frame_contour(d, calib, cfg=cfg, z_prior=z)[0])

    plain, fixed = contour(DepthConfig()), contour(DepthConfig(edge_fattening_px=k))
    frames = np.flatnonzero(sharp.plot_index >= 0)
    lift_raw, lift_fixed = [], []
    for a, b in zip(sd.render_depth_frames(sharp, frames), sd.render_depth_frames(fat, frames)):
        c0, cr, cf = (np.asarray(f(jnp.asarray(d))) for f, d in
                      ((plain, a), (plain, b), (fixed, b)))
        ok = np.isfinite(c0) & np.isfinite(cr) & np.isfinite(cf)
        top = ok & (c0 >= np.percentile(c0[ok], 90))
        lift_raw.append(np.median(cr[top] - c0[top]))
        lift_fixed.append(np.median(cf[top] - c0[top]))
    lo, hi = LIFT[k]
    assert lo < np.mean(lift_raw) < hi, np.mean(lift_raw)
    assert abs(np.mean(lift_fixed)) < 0.003, np.mean(lift_fixed)


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    path = tmp_path_factory.mktemp("fat") / "fat.h5"
    with h5py.File(path, "w") as f:
        write_root(f, ["P1", "P2"])
        for name, (k, known) in SESSIONS.items():
            sd.write_depth_session(f, name, **SCENE, date="2026-08-01", edge_fattening_px=k,
                                   write_edge_fattening=known)
    return path


@pytest.fixture(scope="module")
def run(field):
    return process_season(str(field), str(field.parent / "out"), config=RunConfig(),
                          progress=False)


def _rows(res):
    return {(r["session"], r["plot_id"], r["method"]): r for r in res.rows}


def test_the_attribute_is_read_and_reported(field, run):
    with SeasonFile(str(field)) as sf:
        assert sf.sessions["fattened"].edge_fattening_px == K
        assert sf.sessions["fattened_unknown"].edge_fattening_px is None
    with h5py.File(field, "r") as f:
        assert f["sessions/fattened"].attrs["edge_fattening_px"].dtype.kind == "i"
    js = run.run_json["sessions"]
    assert js["fattened"]["edge_fattening_px"] == {"value": K, "source": "session attribute"}
    assert js["sharp"]["edge_fattening_px"] == {"value": 0, "source": "config"}


def test_a_fattening_sensor_with_its_fattening_is_measured_within_tol(run):
    """Both plots in both methods within TOL of the truth (and of the sharp sensor's
    reading) and nearer to it than the same sensor without the attribute, which reads
    them higher on the whole (by 1.3 cm here); the tall plot within 1 %."""
    rows = _rows(run)
    lifts = []
    for plot in ("P1", "P2"):
        for method in ("frames", "registered"):
            sharp = rows[("sharp", plot, method)]["mean_m"]
            fixed = rows[("fattened", plot, method)]["mean_m"]
            raw = rows[("fattened_unknown", plot, method)]["mean_m"]
            truth = rows[("fattened", plot, method)]["truth_mean_m"]
            assert fixed == pytest.approx(truth, rel=TOL), (plot, method)
            assert fixed == pytest.approx(sharp, rel=TOL), (plot, method)
            assert abs(fixed - truth) < abs(raw - truth), (plot, method)
            if plot == "P2":
                assert fixed == pytest.approx(truth, rel=0.01), method
            lifts.append(raw - fixed)
    assert np.mean(lifts) > 0.006, lifts


@pytest.mark.parametrize("bad", [-1, 17, 2.0, True, "2"])
def test_the_config_refuses_a_fattening_that_is_no_pixel_count(bad):
    with pytest.raises(ValueError, match=r"edge_fattening_px must be an integer in \[0, 16\]"):
        DepthConfig(edge_fattening_px=bad)
    assert DepthConfig(edge_fattening_px=16).edge_fattening_px == 16


def test_the_report_names_the_fattening_it_dropped(run, field):
    """The report's session parameters say how far the rims were dropped and who said so;
    a sensor with none gets no such line."""
    import html
    pytest.importorskip("matplotlib")
    from cropheight_jax.report import write_report
    with open(write_report(str(field.parent / "out")), encoding="utf-8") as fh:
        page = fh.read()
    line = f"{K} px dropped at depth edges, the session's edge_fattening_px attribute"
    assert html.escape(line) in page
    assert page.count("px dropped at depth edges") == 1
