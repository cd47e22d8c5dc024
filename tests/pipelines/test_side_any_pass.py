"""Side-view colour method on random passes (issue #17): a background of the crop's hue,
height steps between plots, and a background no colour band can separate (flagged).

Each pass is rendered small (360x640 or 540x960, 3 plots of 5-8 frames) and processed as
the engine does (:func:`cropheight_jax.bench.side_accuracy.run_pass`: the side runner's
band estimation, one frame per jitted call, its plot flags).

| quantity | bound |
| --- | --- |
| green rice before a green tree line, mean per-frame error, each of two scales | < 1.0 % |
| same, each plot's mean | < 2 %, no band flag |
| +35 % and -30 % step: per-frame error from the new plot's 2nd frame on | < 1.5 % |
| exact hue / saturation match behind the crop | every plot flagged band_overlaps_background |
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cropheight_jax.bench.side_accuracy import pass_errors, run_pass
from cropheight_jax.config import RunConfig
from cropheight_jax.config.qa import QAConfig
from cropheight_jax.pipelines import side_band, side_qa
from cropheight_jax.pipelines.side_rgb import SOURCE_ROI, SOURCE_WHOLE
from cropheight_jax.synth import side_rgb as ss


def _run(spec, seed, fpp):
    sf, pi = ss.render_pass(spec, seed=seed, frames_per_plot=fpp)
    r = run_pass(sf.rgb, pi, spec.calibration(), RunConfig())
    return sf, pi, r, pass_errors(r["height_m"], sf.height_m, pi, r["plots"])


@pytest.mark.parametrize("shape", [(360, 640), (540, 960)])
def test_green_rice_before_green_tree_line(shape):
    for mode, seed in (("dark", 31), ("pale", 32)):
        spec = ss.random_pass(seed, n_plots=3, frame_shape=shape, crop="rice", variant=0,
                              background="treeline", tree_mode=mode)
        _, _, r, e = _run(spec, seed, 5)
        assert e["frame_pct"] < 1.0, (shape, mode, e)
        assert max(e["plot_pct"]) < 2.0, (shape, mode, e)
        assert e["no_line_pct"] == 0.0
        assert not any("band_overlaps_background" in f for f in e["plot_flags"]), e
        # the tree line (darker or paler than the crop) is outside the band
        b = r["runner"].band_check
        assert b.source in ("fitted", "core") and b.background_in_band < 0.1, b


def test_height_steps_followed_within_two_frames():
    spec = ss.random_pass(41, n_plots=3, frame_shape=(360, 640), crop="wheat", background="sky")
    lo, hi = spec.height_range_m()
    h0 = hi / 1.36
    assert 0.945 * h0 > lo
    spec = dataclasses.replace(spec, plot_height_m=(h0, 1.35 * h0, 1.35 * 0.7 * h0))
    fpp = 8
    sf, pi, r, e = _run(spec, 41, fpp)
    err = 100 * np.abs(r["height_m"] / sf.height_m - 1)
    for p in (1, 2):
        start = int(np.flatnonzero(pi == p)[0])
        assert r["frames"]["line_source"][start] == SOURCE_WHOLE      # re-acquired at once
        assert np.all(err[start + 1:start + fpp] < 1.5), (p, err[start:start + fpp])
    assert np.mean(r["frames"]["line_source"][pi >= 0] == SOURCE_ROI) > 0.7


def test_background_matching_crop_hue_and_saturation_is_flagged():
    spec = ss.random_pass(51, n_plots=3, frame_shape=(360, 640), crop="wheat",
                          background="treeline", tree_mode="exact")
    _, _, r, e = _run(spec, 51, 6)
    assert max(e["plot_pct"]) > 10                # the band cannot separate them ...
    assert all("band_overlaps_background" in f for f in e["plot_flags"]), e   # ... flagged


def test_plot_flags_rules():
    qa = QAConfig()
    n = 12
    pi = np.repeat(np.arange(4), n)
    top = np.full(4 * n, 200.0)
    top[n:2 * n] += np.where(np.arange(n) % 2, 30.0, -30.0)     # plot 1: a hopping line
    h = (600 - top) * 2e-3
    h[2 * n:3 * n] = 3.5 * np.median(h)                          # plot 2: implausible
    src = np.full(4 * n, SOURCE_ROI, np.int8)
    above = np.full(4 * n, 0.01, np.float32)
    above[3 * n:] = 0.45                                          # plot 3: band above the line
    frames = {"height_m": h, "top_row_px": top, "line_source": src, "above_in_band": above}
    got = side_qa.plot_flags(frames, pi, band_check=None, frame_rows=720,
                             calibration={"mm_per_px": 2.0, "ground_row_px": 600.0}, qa=qa)
    assert got[0] == ()
    assert got[1] == ("line_unstable",)
    assert got[2] == ("height_implausible",)
    assert got[3] == ("band_overlaps_background",)
    # the band verification of the plot's sampled frames, and the re-acquisition rate
    check = side_band.BandEstimate(None, "fitted", 0.0, 0.0, 1.0,
                                   {0: {"background_in_band": 0.5, "texture_ratio": 1.0,
                                        "frames": 3}})
    src2 = src.copy()
    src2[5:n] = SOURCE_WHOLE
    got = side_qa.plot_flags(dict(frames, line_source=src2), pi, band_check=check,
                             frame_rows=720, calibration={}, qa=qa)
    assert got[0] == ("band_overlaps_background", "line_unstable")


def test_band_check_saved_roundtrip():
    b = side_band.BandEstimate(None, "core", 3.0, 0.01, 0.9,
                               {-1: {"background_in_band": 0.0, "texture_ratio": 1.1, "frames": 2},
                                2: {"background_in_band": 0.3, "texture_ratio": 0.2, "frames": 5}})
    back = side_band.BandEstimate.from_saved(None, b.to_saved())
    assert back == b


def test_side_qa_config_validation():
    with pytest.raises(ValueError):
        QAConfig(side_max_above_in_band=1.5)
    with pytest.raises(ValueError):
        QAConfig(side_max_height_ratio=0.5)
