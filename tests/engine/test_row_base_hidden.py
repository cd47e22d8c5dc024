"""The ``row_base_hidden`` QA flag: a rig whose view's bottom edge passes above the
measured row's base (a mast too high or a pitch too shallow for the row's distance).

Plants shorter than the height the bottom image row sees at the row are out of view, and
a plot of them is measured on whatever the band holds: on such a rig (3.4 m mast, 35 deg,
60 deg field of view, row 1.5 m away: the view's bottom sees the row ~1 m up) a 0.5 m plot
read +98 to +154 % in a study with 0-4 deg of camera roll (docs/measurements.md), once with
no other flag. Every plot of such a session is flagged; the random rigs, which see their
row from 0.15 m up by construction, never are.
"""
import h5py
import numpy as np
import pytest

from cropheight_jax.config import QAConfig, RunConfig
from cropheight_jax.engine.run import process_season
from cropheight_jax.io.season_writer import write_root
from cropheight_jax.pipelines import depth_plots as D
from cropheight_jax.synth import depth as sd

FAR = sd.Rig(mast_height_m=3.4, camera_pitch_deg=35.0, row_distance_m=1.5, hfov_deg=60.0)


# its short plot may give no height at all (a NaN row with its count, as it should)
@pytest.mark.filterwarnings("ignore::cropheight_jax.engine.run.MissingDataWarning")
def test_a_rig_that_does_not_see_its_row_base_flags_every_plot(tmp_path):
    path = tmp_path / "far.h5"
    with h5py.File(path, "w") as f:
        write_root(f, ["P1", "P2"])
        for name, rig in (("far", FAR), ("a", "A")):
            sd.write_depth_session(f, name, plot_order=[0, 1], plot_height_m=[0.5, 1.2],
                                   setup=rig, seed=3, date="2026-08-01", frames_per_plot=10,
                                   alley_frames=2, frame_shape=(120, 160))
    res = process_season(str(path), str(tmp_path / "out"), config=RunConfig(), progress=False)
    flagged = {(r["session"], r["plot_id"]): "row_base_hidden" in r["qa_flags"].split(";")
               for r in res.rows}
    assert flagged == {("far", "P1"): True, ("far", "P2"): True,
                       ("a", "P1"): False, ("a", "P2"): False}
    with h5py.File(path, "r") as f:
        cal = dict(f["sessions/far"].attrs)
    assert D.view_bottom_height(cal, 1.5, rows=120) > 0.9      # the rig's view, as built
    off = RunConfig(qa=QAConfig(depth_view_bottom_m=np.inf))
    res = process_season(str(path), str(tmp_path / "off"), config=off, progress=False)
    assert not any("row_base_hidden" in r["qa_flags"] for r in res.rows)


def test_random_rigs_see_their_row_from_the_threshold_up():
    qa = QAConfig()
    for seed in range(300):
        rig = sd.random_rig(np.random.default_rng(seed))
        cal = dict(rig.intrinsics((480, 640)), camera_pitch_deg=rig.camera_pitch_deg,
                   mast_height_m=rig.mast_height_m)
        assert D.view_bottom_height(cal, rig.row_distance_m, rows=480) < qa.depth_view_bottom_m
