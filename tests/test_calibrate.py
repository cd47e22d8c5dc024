"""cropheight_jax.calibrate.calibrate_session: the calibration workflow, called from Python."""
import json

import numpy as np
import pytest

from cropheight_jax.calibrate import (DepthCalibrationResult, SideCalibrationResult,
                                      calibrate_session)
from cropheight_jax.cli import main
from cropheight_jax.errors import ConfigError, CropHeightError
from cropheight_jax.io.season import SeasonFile


def test_side_target_from_python(tiny_field):
    with SeasonFile(tiny_field) as s:
        c = s.sessions["cluttered_side"].calibration
    top = c["ground_row_px"] - 500.0 / c["mm_per_px"]  # a 0.5 m target
    res = calibrate_session(tiny_field, "cluttered_side", target_height_m=0.5,
                            target_top_row_px=top, ground_row_px=c["ground_row_px"])
    assert isinstance(res, SideCalibrationResult)
    assert res.mm_per_px == pytest.approx(c["mm_per_px"], rel=1e-6)
    assert res.ground_row_px == c["ground_row_px"]
    assert (res.file_mm_per_px, res.file_ground_row_px) == (c["mm_per_px"], c["ground_row_px"])


def test_depth_from_python_is_what_the_cli_prints(tiny_field, capsys):
    res = calibrate_session(tiny_field, "depth_A", depth=True)
    assert isinstance(res, DepthCalibrationResult)
    assert abs(res.camera_pitch_deg - res.file_camera_pitch_deg) < 1.0
    assert abs(res.mast_height_m - res.file_mast_height_m) < 0.03
    assert main(["calibrate", tiny_field, "--session", "depth_A", "--depth"]) == 0
    assert json.loads(capsys.readouterr().out) == res._asdict()


def test_heights_as_arrays_equal_the_csv(tiny_field, tmp_path):
    with SeasonFile(tiny_field) as s:
        truth = s.sessions["cluttered_side"].truth("height_m")
    frames = [2, 13]                                   # one frame of each plot
    heights = [float(f"{truth[i]:.4f}") for i in frames]
    csv = tmp_path / "h.csv"
    csv.write_text("frame,height_m\n" + "".join(f"{i},{h}\n" for i, h in zip(frames, heights)))
    from_csv = calibrate_session(tiny_field, "cluttered_side", heights=csv)
    from_arrays = calibrate_session(tiny_field, "cluttered_side",
                                    heights=(np.array(frames), heights))
    assert from_arrays == from_csv


@pytest.mark.parametrize("kw,err,needle", [
    (dict(session="nope"), CropHeightError, "no session named"),
    (dict(session="depth_A"), ConfigError, "add --depth"),
    (dict(session="cluttered_side", depth=True), ConfigError, "needs a depth session"),
    (dict(session="cluttered_side", frames=(0, 10_000)), ConfigError, "past the session"),
    (dict(session="cluttered_side", heights=([], [])), ConfigError, "no rows"),
])
def test_user_errors_raise(tiny_field, kw, err, needle):
    with pytest.raises(err, match=needle):
        calibrate_session(tiny_field, **kw)
