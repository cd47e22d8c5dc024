"""Both pipelines' ``process_batch`` accept only the frame maps of
:data:`cropheight_jax.pipelines.frame_map.FRAME_MAPS` (one shared definition);
"map" and "vmap" giving the same results is tested in tests/engine/test_sharding.py."""
import numpy as np
import pytest

from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.config.side import SideConfig
from cropheight_jax.pipelines import depth as dp
from cropheight_jax.pipelines import side_rgb as sp
from cropheight_jax.pipelines.frame_map import FRAME_MAPS, check_frame_map

CALIB = dict(fx=385.2, fy=384.6, cx=31.5, cy=23.5, depth_scale_m=0.001,
             camera_pitch_deg=45.0, mast_height_m=3.2)


def test_check_frame_map():
    for m in FRAME_MAPS:
        check_frame_map(m)
    with pytest.raises(ValueError, match="frame_map must be one of"):
        check_frame_map("scan")


def test_depth_process_batch_rejects_an_unknown_frame_map():
    cfg = DepthConfig()
    st = dp.init_state((48, 64), cfg=cfg)
    frames = np.zeros((1, 48, 64), np.uint16)
    with pytest.raises(ValueError, match="frame_map must be one of"):
        dp.process_batch(st, frames, np.ones(1, bool), np.zeros(1, np.int32),
                         dp.DepthCalib.from_attrs(CALIB), cfg=cfg, frame_map="scan")


def test_side_process_batch_rejects_an_unknown_frame_map():
    cfg = SideConfig()
    frames = np.zeros((1, 240, 320, 3), np.uint8)
    st = sp.init_state(frames.shape[1:], cfg=cfg)
    band = sp.HueBand(*(np.int32(v) for v in (30, 90, 40, 255, 40, 255)), np.float32(0.5))
    with pytest.raises(ValueError, match="frame_map must be one of"):
        sp.process_batch(st, frames, np.ones(1, bool), band, cfg=cfg, frame_map="scan")
