"""A noisier depth sensor than the config's stereo model: the engine estimates each
session's noise from its frames (``depth.depth_noise = "auto"``) and smooths with it.

The same plots rendered twice by set-up A's rig, with the nominal sensor noise (2.5 mm
at 1 m, under the model's ~4.2 mm at its lens) and four times it (10 mm). run.json
records the estimate; with the nominal noise the model is kept (the estimate is its
floor only from above); with the noisy sensor the estimate is used, the heights stay
within 8 % of the truth where the model alone reads the 0.5 m plot 20-30 % high, and the
ground check (its inlier distance widened with the noise) flags no plot of the exact
calibration.
"""
import h5py
import numpy as np
import pytest

from cropheight_jax.config import RunConfig
from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.engine.run import process_season
from cropheight_jax.io.season_writer import write_root
from cropheight_jax.synth import depth as sd

NOISE = {"nominal": sd.NOISE_SIGMA_1M_M, "noisy": 4 * sd.NOISE_SIGMA_1M_M}


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    path = tmp_path_factory.mktemp("noise") / "noise.h5"
    with h5py.File(path, "w") as f:
        write_root(f, ["P1", "P2"])
        for name, sigma in NOISE.items():
            sd.write_depth_session(f, name, plot_order=[0, 1], plot_height_m=[0.5, 1.1],
                                   setup="A", seed=5, date="2026-08-01", frames_per_plot=16,
                                   alley_frames=3, noise_sigma_1m_m=sigma)
    return path


def _run(field, mode):
    cfg = RunConfig(depth=DepthConfig(depth_noise=mode))
    return process_season(str(field), str(field.parent / f"out_{mode}"), config=cfg,
                          progress=False)


def _errors(res, field, session):
    with h5py.File(field, "r") as f:
        t = f["sessions"][session]["truth"]
        h, p = t["plant_height_m"][()], t["plant_plot_index"][()]
    ids = ["P1", "P2"]
    return np.array([r["mean_m"] / h[p == ids.index(r["plot_id"])].mean() - 1
                     for r in res.rows if r["session"] == session])


def test_the_session_noise_is_estimated_and_used(field):
    auto, config = _run(field, "auto"), _run(field, "config")
    noise = {n: s["depth_noise_1m_m"] for n, s in auto.run_json["sessions"].items()}
    for n, sigma in NOISE.items():
        assert noise[n]["mode"] == "auto"
        assert noise[n]["estimated"] == pytest.approx(sigma, rel=0.15)
    model = config.run_json["sessions"]["noisy"]["depth_noise_1m_m"]
    assert model["estimated"] is None and model["mode"] == "config"
    # the nominal sensor is quieter than the model: the model is kept, the same numbers
    assert noise["nominal"]["used"] == pytest.approx(model["used"])
    np.testing.assert_array_equal(_errors(auto, field, "nominal"),
                                  _errors(config, field, "nominal"))
    # the noisy one: smoothed with its own noise, the heights stay near the truth
    assert noise["noisy"]["used"] == pytest.approx(noise["noisy"]["estimated"])
    e_auto, e_model = _errors(auto, field, "noisy"), _errors(config, field, "noisy")
    assert e_model[:2].min() > 0.15           # the model alone: the 0.5 m plot 20-30 % high
    assert np.abs(e_auto).max() < 0.08        # the frames method's 0.5 m plot, ~+6 %
    assert np.abs(e_auto).mean() < 0.5 * np.abs(e_model).mean()
    assert not any("ground_offset" in r["qa_flags"] for r in auto.rows)
