"""The reference per-frame implementation (cropheight_jax.bench.reference) against
the engine on the same frames: it is the benchmark's baseline and a correctness
oracle, so it must compute the same heights.

Both implement the same algorithm with the same parameters (read from the same
config dataclasses); what may differ is float rounding: OpenCV's box filter sums
in double where XLA sums in float32, the trimmed mean, the Hamming smoothing and
the L1 losses sum in another order, cos/sin of the pitch may differ by one ulp.
Those move a sub-pixel level crossing by < 1e-3 px and a depth value at the
edge of the front-row band by a few mm; only a binarisation or band decision
that lands exactly on its threshold can flip, which moves one column's boundary
by at most a mean-filter window and the frame's line by a fraction of that.

| quantity | bound | why |
| --- | --- | --- |
| side: frames with a line | identical (NaN pattern equal) | same ROI / whole-frame decisions |
| side: per-frame top row, median abs. difference | < 1e-3 px | rounding only (measured ~1e-5 px) |
| side: per-frame top row, largest abs. difference | < 0.5 px | a flipped column moves the line by < 15 px / W |
| depth: contour samples, finite in one only | < 0.1 % | a pixel on a band edge |
| depth: per-plot median of each method's samples | within 1 % (issue) | the methods' accuracy is ~1-5 % |
| depth: samples per plot and method | within 10 % (and 1) | a peak on a plateau edge can flip |
"""
import numpy as np
import pytest

from cropheight_jax.bench import harness
from cropheight_jax.bench import reference as ref
from cropheight_jax.config import RunConfig
from cropheight_jax.io.season import SeasonFile


def _sessions(path, modality):
    with SeasonFile(path) as s:
        return [n for n, x in s.sessions.items() if x.modality == modality], list(s.plots.plot_id)


def _band(engine, name):
    hb = engine["sessions"][name]["hue_band"]
    return tuple(hb[k] for k in ("h_lo", "h_hi", "s_lo", "s_hi", "v_lo", "v_hi", "level"))


def test_side_reference_matches_engine(bench_field, bench_engine):
    cfg = RunConfig().side_rgb
    names, _ = _sessions(bench_field, "side_rgb")
    assert len(names) == 3
    for name in names:
        r = harness.reference_side(bench_field, name, _band(bench_engine, name), cfg=cfg)
        e = bench_engine["frames"][name]["top_row_px"]
        assert np.isfinite(r["top_row_px"]).mean() > 0.9, name
        np.testing.assert_array_equal(np.isnan(e), np.isnan(r["top_row_px"]), err_msg=name)
        d = harness.compare_side(bench_engine["frames"][name], r)
        assert d["top_row_abs_diff_px_median"] < 1e-3, (name, d)
        assert d["top_row_abs_diff_px_max"] < 0.5, (name, d)


def test_depth_reference_matches_engine(bench_field, bench_engine):
    cfg = RunConfig().depth
    names, plot_ids = _sessions(bench_field, "depth")
    assert len(names) == 2
    for name in names:
        r = harness.reference_depth(bench_field, name, cfg=cfg)
        d = harness.compare_depth(bench_engine["rows"], name, plot_ids, r,
                                  bench_engine["frames"][name])
        assert d["contour_nan_mismatch_frac"] < 1e-3, (name, d)
        methods = {p["method"] for p in d["plots"]}
        assert methods == {"frames", "registered"}
        for p in d["plots"]:
            assert p["engine_n"] > 0, (name, p)
            assert abs(p["reference_n"] - p["engine_n"]) <= max(1, 0.1 * p["engine_n"]), (name, p)
            # the samples agree (a row's mean_m may be the method's corrected estimate)
            assert abs(p["reference_median_m"] - p["engine_median_m"]) \
                < 0.01 * p["engine_median_m"], (name, p)
        # registration shifts (NaN in alleys and on each plot's first frame) agree
        e = bench_engine["frames"][name]["shift_m"]
        np.testing.assert_array_equal(np.isnan(e), np.isnan(r["shift_m"]))
        assert np.isfinite(e).mean() > 0.6
        np.testing.assert_allclose(r["shift_m"], e, atol=1e-4)


def test_reference_states_the_registration_constants_as_the_engine():
    """The reference restates depth_plots' registration constants (its own statement of
    the method): a change to one must be made to both."""
    from cropheight_jax.pipelines import depth_plots as DP
    assert ref.STANDING_STEP_M == DP.STANDING_STEP_M
    assert ref.BASELINE_GATE_M == DP.REG_BASELINE_GATE_M
    assert ref.MISSING_WEIGHT == DP.REG_MISSING_WEIGHT
    assert ref.BASELINE_MAX_FRAMES == DP.REG_BASELINE_MAX_FRAMES


def test_reference_helpers_against_numpy(rng):
    """The reference's own 1-D building blocks against plain NumPy definitions."""
    x = rng.normal(size=200).astype(np.float32)
    x[rng.random(200) < 0.1] = np.nan
    med = ref._odd_window_median(x, 5)   # private: the reference's building block is the unit
    for i in rng.choice(200, 20, replace=False):
        w = x[max(i - 2, 0):i + 3]
        want = np.nan if np.isnan(x[i]) else np.median(w[np.isfinite(w)])
        np.testing.assert_allclose(med[i], want, rtol=1e-6, equal_nan=True)
    pk = ref.local_peaks(np.nan_to_num(x, nan=-5.0), 3, plateaus=False)
    xf = np.nan_to_num(x, nan=-5.0)
    want = np.array([3 <= i < 197 and all(xf[i] > xf[j] for j in range(i - 3, i + 4) if j != i)
                     for i in range(200)])
    np.testing.assert_array_equal(pk, want)
    assert ref.plot_runs(np.array([-1, 0, 0, -1, 1, 1, 1, 0])) == [(0, 1, 3), (1, 4, 7), (0, 7, 8)]


def test_reference_refuses_what_it_does_not_implement():
    from cropheight_jax.config.depth import DepthConfig
    from cropheight_jax.config.side import SideConfig
    with pytest.raises(NotImplementedError):
        ref.SideReference((20, 30, 100, 255, 40, 255, 0.5), (64, 64, 3),
                          cfg=SideConfig(segmentation="kmeans"))
    calib = dict(fx=380.0, fy=380.0, cx=320.0, cy=240.0, depth_scale_m=0.001,
                 camera_pitch_deg=45.0, mast_height_m=3.0)
    with pytest.raises(NotImplementedError):
        ref.DepthReference(calib, (48, 64), cfg=DepthConfig(grid="columns"))


def test_depth_reference_drops_the_fattened_rims_as_the_engine():
    """The reference's rim (SciPy maximum filters, float64) is the kernel's on a frame of
    a sensor fattening by 2 px; the pixels within 1e-5 m of the jump aside."""
    from cropheight_jax.config.depth import DepthConfig
    from cropheight_jax.kernels import geometry
    from cropheight_jax.synth import depth as sd
    scene = sd.build_scene(plot_order=[0], plot_height_m=[0.8], setup="A", seed=5,
                           frames_per_plot=6, alley_frames=0, frame_shape=(120, 160),
                           edge_fattening_px=2)
    frames = sd.render_depth_frames(scene, [1, 4])
    r = ref.DepthReference(scene.calibration, frames.shape[1:],
                           cfg=DepthConfig(edge_fattening_px=2), noise_1m=0.003)
    scale = np.float32(scene.calibration["depth_scale_m"])
    for d in frames:
        want = r._fattened_rim(d)
        got = np.asarray(geometry.fattened_rim(d, np.float32(r.noise_1m), scale, k=2))
        assert want.sum() > 100
        assert (got != want).sum() <= 2, (got != want).sum()
