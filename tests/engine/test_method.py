"""The engine's seam to a method (engine/method.py): both runners provide every
member of the Method protocol, the engine never probes a method for optional
members, and the notebook API reuses one prepared session and gives the season
run's rows."""
from __future__ import annotations

import inspect
import os
import re

import numpy as np
import pytest

import cropheight_jax as ch
from cropheight_jax.engine import method as M
from cropheight_jax.engine.runners import RUNNERS, DepthRunner, SideRunner

ENGINE_DIR = os.path.join(os.path.dirname(ch.__file__), "engine")


def protocol_members(proto) -> set[str]:
    """The names a Protocol class declares: annotated attributes and methods."""
    names = set(getattr(proto, "__annotations__", {}))
    names |= {k for k, v in vars(proto).items() if inspect.isfunction(v)}
    return {n for n in names if not n.startswith("_")}


@pytest.mark.parametrize("runner", [SideRunner, DepthRunner], ids=["side_rgb", "depth"])
def test_runners_provide_every_member_of_the_protocol(runner):
    members = protocol_members(M.Method)
    assert {"prepare", "init_state", "step", "frame_layout", "missing", "plot_results",
            "truth", "describe", "min_frame_shape", "sharding", "session"} <= members
    class_members = set(dir(runner))
    instance_attrs = {"session", "sharding"}        # set in __init__
    missing = members - class_members - instance_attrs
    assert not missing, f"{runner.__name__} lacks {sorted(missing)}"
    for name, fn in vars(M.Method).items():        # same parameters as the protocol's
        if inspect.isfunction(fn) and not name.startswith("_"):
            want = [p for p in inspect.signature(fn).parameters if p != "self"]
            have = [p for p in inspect.signature(getattr(runner, name)).parameters
                    if p != "self"]
            assert len(have) == len(want), (runner.__name__, name, want, have)
    assert RUNNERS[runner.modality] is runner


def test_engine_never_probes_a_method_for_members():
    """No hasattr/getattr on a method, runner or pipeline in the engine: the protocol says
    what is there (the grep the issue asks for)."""
    hits = []
    for fn in sorted(os.listdir(ENGINE_DIR)):
        if not fn.endswith(".py"):
            continue
        with open(os.path.join(ENGINE_DIR, fn)) as fh:
            for i, line in enumerate(fh, 1):
                if re.search(r"\b(hasattr|getattr)\((runner|method|pipe|self\.pipe|executor)\b",
                             line):
                    hits.append(f"{fn}:{i}: {line.strip()}")
    assert not hits, hits


def test_iter_steps_covers_the_range_in_order(tmp_path):
    path = ch.make_synthetic_field(tmp_path / "f.h5", modality="depth", n_plots=1,
                                   frames_per_plot=5, depth_setups=("A",), depth_shape=(60, 80))
    with ch.open_season(path) as season:
        session = next(iter(season.sessions.values()))
        prepared = ch.prepare_session(session)
        steps = list(M.iter_steps(session, prepared.method, prepared.method.init_state(),
                                  batch_size=4, start=1, stop=session.n_frames, prefetch=0))
        starts = [s.batch.start for s in steps]
        assert starts == list(range(1, session.n_frames, 4))
        assert sum(s.batch.count for s in steps) == session.n_frames - 1
        assert all(s.seconds >= 0 for s in steps)
        got = ch.run_frames(prepared, start=1, batch_size=4)
        assert got.start == 1 and got.stop == session.n_frames
        joined = M.concat_arrays(s.arrays for s in steps)
        for k, v in got.arrays.items():
            np.testing.assert_array_equal(v, joined[k])


def test_depth_ground_frames_follow_the_session_not_the_batches(tmp_path):
    """The depth step measures the ground on every GROUND_EVERY-th frame of the session:
    the same frames from any start and batch size (a Dask unit's, run_frames')."""
    from cropheight_jax.pipelines.depth import GROUND_EVERY
    path = ch.make_synthetic_field(tmp_path / "f.h5", modality="depth", n_plots=1,
                                   frames_per_plot=14, depth_setups=("A",), depth_shape=(60, 80))
    with ch.open_season(path) as season:
        prepared = ch.prepare_session(next(iter(season.sessions.values())))
        full = ch.run_frames(prepared, batch_size=4)["ground_pixels"]
        looked = np.flatnonzero(np.isfinite(full))
        assert looked.size and np.all(looked % GROUND_EVERY == 0)
        for start, b in ((3, 6), (5, 4), (2, 3)):
            got = ch.run_frames(prepared, start=start, batch_size=b)["ground_pixels"]
            np.testing.assert_array_equal(got, full[start:])


def test_notebook_api_prepares_once_and_equals_the_season_run(tmp_path, monkeypatch):
    """run_plots of a prepared session: the same rows as the season run (bit for bit),
    with the hue band estimated once (the old session_rows estimated it twice)."""
    from cropheight_jax.pipelines import side_band
    path = ch.make_synthetic_field(tmp_path / "f.h5", modality="side_rgb", n_plots=2,
                                   frames_per_plot=3, side_scenes=("wheat",),
                                   side_shape=(180, 320))
    res = ch.process_season(path, tmp_path / "out", progress=False)
    calls = []
    real = side_band.estimate_band
    monkeypatch.setattr(side_band, "estimate_band",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    with ch.open_season(path) as season:
        prepared = ch.prepare_session(season.sessions["wheat_side"])
        band = prepared.hue_band
        assert band is not None and "hue_band" in prepared.parameters
        frames = ch.run_frames(prepared)
        assert frames["height_m"].shape == (season.sessions["wheat_side"].n_frames,)
        plots = ch.run_plots(prepared, frames=frames)
        assert len(calls) == 1
        assert isinstance(plots, ch.PlotTables) and plots.info["qa"] is not None
        want = [r for r in res.rows if r["session"] == "wheat_side"]
        assert plots.rows == want
        # a band set by hand is the one used, and recorded
        from cropheight_jax.pipelines.side_rgb import HueBand
        prepared.hue_band = HueBand.make(0, 179, 256, 255, 255, 255)    # admits no pixel
        none = ch.run_frames(prepared, stop=2)
        assert np.isnan(none["height_m"]).all()
        with pytest.raises(ValueError, match="whole session"):
            ch.run_plots(prepared, frames=none)
        assert len(calls) == 1
