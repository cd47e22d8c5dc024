"""The depth method on rigs it was not built on: short plots before tall rows, and back.

Each rig of :data:`RIGS` (a steep 70 deg pitch, a 90 deg field of view, a 1.9 m mast, a
row 0.5 m from the camera; and the 90 deg rig at 424 x 240 px, :data:`RIG_FRAME_SHAPE`,
the smallest frames the random rigs draw) passes a 0.3-0.5 m plot in front of rows over
1.5 m tall and a tall plot in front of short rows; the session's row is estimated as the
engine does
(``front_row="session"``). Truth is known by construction (synth.depth).

| what | reference | tolerance |
| --- | --- | --- |
| front-row distance used, every frame | the rig's row distance | 0.12 m (plants stand +-1.5 cm around it; the band centre is the near side of the plants) |
| plot mean, method 2 (registered) | mean of the plot's true plant heights | 3 %; 5 % at 424 x 240 px (a pixel there spans 1.2 cm at the plants, 3 % of a 0.4 m plant, and the 5-tap edge-aware mean 2.4 cm each side: the short plot reads -3.4 / -1.3 % on seeds 3 / 4, -1.6 / +0.8 % at 480 x 640; docs/measurements.md, ninth round) |
| plot mean, method 1 (frames) | the same | 5 % (its peaks read short plants 2-4 % low at 90 deg and 0.5 m rows); 6 % on the 90 deg rig at 480 x 640 (-4.6 % on the plane alone, -5.6 % with the local ground, which the visible soil there puts 3.7 mm above the plants' bases: an oblique view sees the crests of the clods more than their troughs) |
"""
import numpy as np
import pytest

from cropheight_jax.bench import accuracy as A
from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.synth import depth as sd

RIGS = {
    "steep_70deg": sd.Rig(mast_height_m=3.0, camera_pitch_deg=70.0, row_distance_m=0.9,
                          row_spacing_m=0.7, hfov_deg=70.0),
    "wide_90deg": sd.Rig(mast_height_m=2.6, camera_pitch_deg=50.0, row_distance_m=1.2,
                         row_spacing_m=0.75, hfov_deg=90.0, principal_offset=(0.02, -0.02)),
    "mast_1.9m": sd.Rig(mast_height_m=1.9, camera_pitch_deg=48.0, row_distance_m=0.8,
                        row_spacing_m=0.7, hfov_deg=80.0),
    "row_0.5m": sd.Rig(mast_height_m=2.5, camera_pitch_deg=60.0, row_distance_m=0.5,
                       row_spacing_m=0.65, hfov_deg=80.0),
}
RIGS["wide_90deg_424x240"] = RIGS["wide_90deg"]
#: Depth frame sizes (H, W) of the rigs that are not 480 x 640 (a RealSense's modes).
RIG_FRAME_SHAPE = {"wide_90deg_424x240": (240, 424)}
#: Method 2's tolerance where it is not 3 %, method 1's where it is not 5 % (the table above).
METHOD2_TOL = {"wide_90deg_424x240": 0.05}
METHOD1_TOL = {"wide_90deg": 0.06}


def _scene(rig, seed, frame_shape=(480, 640)):
    tall = min(1.4, (rig.mast_height_m - 0.25) / (1 + 2.5 * sd.PLANT_HEIGHT_CV))
    behind_short = min(1.6, (rig.mast_height_m - 0.12) / (1 + 2.5 * sd.PLANT_HEIGHT_CV))
    assert behind_short > 1.5
    back = np.array([[behind_short, 0.45], [behind_short, 0.5]])
    return sd.build_scene(plot_order=[0, 1], plot_height_m=[0.4, tall], setup=rig, seed=seed,
                          frames_per_plot=20, alley_frames=3, back_height_m=back,
                          frame_shape=frame_shape)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(RIGS))
def test_short_before_tall_and_tall_before_short(name):
    rig = RIGS[name]
    sc = _scene(rig, seed=3, frame_shape=RIG_FRAME_SHAPE.get(name, (480, 640)))
    # private precondition of the synthetic rig (no public function states it): row in view
    assert sd._row_in_view(rig, sc.frame_shape, 1.0)
    depth = sd.render_depth_frames(sc)
    cfg = DepthConfig()
    _, res, _ = A.run_depth_session(depth, sc.plot_index, sc.calibration, cfg)
    zf = res["front_row_z_m"][sc.plot_index >= 0]
    assert np.all(np.abs(zf - rig.row_distance_m) < 0.12), (zf.min(), zf.max())
    e1, e2, _ = A.plot_errors(res, sc.plot_index, sc.truth, cfg, signed=True)
    assert np.all(np.abs(e2) < METHOD2_TOL.get(name, 0.03)), (e1, e2)
    assert np.all(np.abs(e1) < METHOD1_TOL.get(name, 0.05)), (e1, e2)


#: A high mast over narrow rows (0.47 m apart): a probe rig outside the random rigs' ranges
#: (rig 7013 of the probe, docs/measurements.md, fifteenth round).
NARROW_RIG = sd.Rig(mast_height_m=4.1, camera_pitch_deg=54.0, row_distance_m=1.64,
                    row_spacing_m=0.47, hfov_deg=88.0)


@pytest.mark.slow
def test_short_plots_before_tall_rows_at_a_narrow_row_spacing():
    """Every plot short (0.40-0.50 m) before rows 1.7-2.2 m tall, rows 0.47 m apart: the
    measured row is a weak mode on the flank of the row behind (0.2 of its height above
    the dip between them), which a single frame's prominence rule passes over. The
    session's row (``row_min_prominence``) is the front row on every frame, and both
    methods measure it within 8 % (2.9 m from the camera a pixel spans 8 mm, 2 % of a
    0.4 m plant: these plots read 1-6 % low); with ``mode_min_prominence``'s 0.5 for the
    row, the row behind was measured (+280-390 %)."""
    import dataclasses
    seed = 3      # seed 4 too when this was written (-2.4 to -5.7 %); one keeps the suite short
    back = np.array([[1.9, 2.1, 1.8], [2.0, 1.7, 2.2]])
    sc = sd.build_scene(plot_order=[0, 1, 2], plot_height_m=[0.4, 0.5, 0.45], setup=NARROW_RIG,
                        seed=seed, frames_per_plot=20, alley_frames=3, back_height_m=back)
    assert sd._row_in_view(NARROW_RIG, sc.frame_shape, 1.0)
    depth = sd.render_depth_frames(sc)
    for cfg, right in ((DepthConfig(), True),
                       (dataclasses.replace(DepthConfig(), row_min_prominence=0.5), False)):
        _, res, _ = A.run_depth_session(depth, sc.plot_index, sc.calibration, cfg)
        zf = res["front_row_z_m"][sc.plot_index >= 0]
        e1, e2, _ = A.plot_errors(res, sc.plot_index, sc.truth, cfg, signed=True)
        if right:
            assert np.all(np.abs(zf - NARROW_RIG.row_distance_m) < 0.12), (zf.min(), zf.max())
            assert np.all(np.abs(e1) < 0.08) and np.all(np.abs(e2) < 0.08), (e1, e2)
        else:   # the old rule: the row behind, and the test scene shows it
            assert np.all(np.abs(zf - NARROW_RIG.row_distance_m - NARROW_RIG.row_spacing_m)
                          < 0.12), (zf.min(), zf.max())
            assert np.all(e2 > 1.0), e2
