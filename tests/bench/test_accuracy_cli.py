"""``cropheight accuracy`` / ``scripts/depth_accuracy.py``: the depth accuracy figures the
docs quote are reproducible with any configuration (tiny sessions here; the accuracy
itself is asserted in tests/pipelines/test_depth.py)."""
import json
import math

import numpy as np
import pytest

from cropheight_jax.bench import accuracy
from cropheight_jax.cli import main
from cropheight_jax.config.depth import DepthConfig
from cropheight_jax.synth import depth as sd
from cropheight_jax import cpu_pool

TINY = ["--seeds", "1", "--setups", "A", "--frames-per-plot", "5", "--plots", "2", "--rigs", "0"]


@pytest.fixture(autouse=True)
def _own_cpu_threads_request(monkeypatch):
    """The command asks for the automatic XLA pool as process_season.py does; keep that
    request from outliving the test (later in-process runs are library calls)."""
    monkeypatch.setattr(cpu_pool, "_cpu_threads_requested", False)


def test_accuracy_command_writes_what_it_measured(tmp_path, capsys):
    out = tmp_path / "acc.json"
    assert main(["accuracy", *TINY, "--set", "depth.row_line_half_m=0.05",
                 "--set", "depth.frames_mean=samples", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    res = json.loads(out.read_text())
    assert "row_line_half_m = 0.05" in res["config"]
    # what the step's CPU time ran on (JAX has started in the test process: not applied)
    assert res["xla_cpu_threads"]["threads"] is None
    assert "not applied" in res["xla_cpu_threads"]["note"]
    assert 'frames_mean = "samples"' in res["config"]
    (row,) = res["sessions"]
    assert (row["seed"], row["setup"]) == (1, "A") and row["frames"] >= 2 * 5   # + alleys
    assert row["step_cpu_ms_per_frame"] > 0
    for k in ("method1_pct", "method2_pct", "count_pct"):
        assert np.isfinite(row[k]) and row[k] >= 0     # tiny sessions: far from accurate
        assert res["summary"][k + "_mean"] == res["summary"][k + "_worst"] == row[k]
    assert f"method 1 {row['method1_pct']:.2f} %" in printed.splitlines()[-1]
    # the same numbers as the library function with that config
    lib = accuracy.depth_accuracy(DepthConfig(row_line_half_m=0.05, frames_mean="samples"),
                                  seeds=[1], setups=["A"], frames_per_plot=5, n_plots=2)
    for k in ("method1_pct", "method2_pct", "count_pct"):
        np.testing.assert_allclose(lib["sessions"][0][k], row[k], rtol=1e-6)


def test_random_rigs_through_the_engine(tmp_path, capsys):
    """The random rigs go through the whole engine; every plot's errors and flags are
    reported, and a second run reuses the field in --workdir."""
    out, wd = tmp_path / "rigs.json", tmp_path / "wd"
    argv = ["accuracy", "--setups", "--rig-seeds", "5", "--plots", "2",
            "--frames-per-plot", "5", "--workdir", str(wd), "--json", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out.splitlines()
    rr = json.loads(out.read_text())["random_rigs"]
    (rig,) = rr["rigs"]
    assert rig["seed"] == 5 and rig["session"] == "rig_5"
    assert len(rr["plots"]) == 2 and rr["summary"]["plots"] == 2
    for p in rr["plots"]:
        assert isinstance(p["qa_flags"], str) and p["truth_m"] > 0
        # a method without a result on the plot (JSON null) counts as wrong; so it must
        # be flagged (these plots are 25 cm long: a short one holds two plants)
        err = [math.inf if p[k] is None else abs(p[k]) for k in ("method1_pct", "method2_pct")]
        assert p["wrong"] == (max(err) > 10)
        if math.isinf(max(err)):
            assert p["qa_flags"]
    s = rr["summary"]
    assert s["wrong_flagged"] <= s["wrong"] and s["false_alarms"] <= s["flagged"]
    assert s["good_flagged"] <= min(s["good"], s["false_alarms"])
    assert s["good"] == sum(p["good"] for p in rr["plots"])
    assert printed[-1].startswith("RIGS 1 random rigs, 2 plots")
    fields = list(wd.glob("*.h5"))
    assert len(fields) == 1
    mtime = fields[0].stat().st_mtime_ns
    assert main(argv) == 0
    assert fields[0].stat().st_mtime_ns == mtime                 # reused, not re-rendered
    assert json.loads(out.read_text())["random_rigs"]["plots"] == rr["plots"]
    # --floor: method 2's oracle floor per plot, and its mean
    capsys.readouterr()
    assert main(argv + ["--floor"]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith(
        "FLOOR method 2 with every plant it saw measured exactly: ")
    fr = json.loads(out.read_text())["random_rigs"]
    floors = [p["method2_floor_pct"] for p in fr["plots"]]
    assert all(np.isfinite(floors)) and all(abs(f) < 20 for f in floors)
    assert fr["summary"]["method2_floor_pct_mean"] == pytest.approx(np.mean(np.abs(floors)))
    assert [{k: v for k, v in p.items() if k != "method2_floor_pct"}
            for p in fr["plots"]] == rr["plots"]                   # nothing else changes
    # --rig-calibration-error: another field (the same frames, the calibration off by the
    # seed's draw), kept beside the first; ground_offset is a session's flag
    assert main(argv + ["--rig-calibration-error"]) == 0
    ce = json.loads(out.read_text())["random_rigs"]
    assert ce["rigs"][0]["calibration_error"] == {      # the file's roll dropped too
        **dict(zip(("mast_height_m", "camera_pitch_deg"), sd.calibration_error(5))),
        "camera_roll_deg": -sd.rig_roll(5)}
    assert len(list(wd.glob("*.h5"))) == 2
    g = {"ground_offset" in p["qa_flags"] for p in ce["plots"]}
    assert len(g) == 1


def test_rig_summary_counts_wrong_good_and_flagged_plots():
    """The QA counts on hand-made plot rows: > 10 % off in either method is wrong, within
    5 % in both is good; a flag on a plot that is neither is a false alarm, not a good
    plot's."""
    truth = 1.0
    # (frames, registered, flags): wrong+flagged, wrong unflagged, 5-10 % flagged,
    # good flagged, good unflagged, a method without a result (wrong, flagged)
    cases = [(1.12, 1.0, "row_gaps"), (0.95, 0.88, ""), (1.07, 1.0, "noisy_depth"),
             (1.0, 1.04, "few_plants"), (0.96, 1.02, ""), (math.nan, 1.0, "few_frames")]
    rows = []
    for i, (m1, m2, flags) in enumerate(cases):
        for method, m in (("frames", m1), ("registered", m2)):
            rows.append({"session": "rig_1", "plot_id": f"P{i}", "truth_mean_m": truth,
                         "qa_flags": flags, "method": method, "mean_m": m,
                         "plant_count": 10, "truth_plant_count": 10})
    rr = accuracy._rig_results(rows, {"rig_1": {"seed": 1}}, None)
    s = rr["summary"]
    assert [p["wrong"] for p in rr["plots"]] == [True, True, False, False, False, True]
    assert [p["good"] for p in rr["plots"]] == [False, False, False, True, True, False]
    assert (s["plots"], s["wrong"], s["wrong_flagged"], s["flagged"]) == (6, 3, 2, 4)
    assert (s["false_alarms"], s["good"], s["good_flagged"]) == (2, 2, 1)


@pytest.mark.parametrize("bad, msg", [
    (["--set", "depth.nope=1"], "unknown key 'depth.nope'"),
    (["--set", "depth.front_row=sideways"], "must be one of"),
    (["--json", "/nonexistent-dir/a.json"], "output directory does not exist"),
])
def test_accuracy_command_rejects_bad_input_in_one_line(capsys, bad, msg):
    assert main(["accuracy", *TINY, *bad]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0], err


def test_setting_syntax(capsys):
    with pytest.raises(SystemExit) as e:
        main(["accuracy", *TINY, "--set", "row_line_half_m=0.05"])   # no section
    assert e.value.code == 2
    assert "expected SECTION.KEY=VALUE" in capsys.readouterr().err


def test_set_up_b_keeps_its_seed_whatever_is_asked():
    """B of the pair of seed s is seed s + 1 also when B is asked alone or first."""
    kw = dict(seeds=[1], frames_per_plot=4, n_plots=2)
    alone = accuracy.depth_accuracy(DepthConfig(), setups=["B"], **kw)["sessions"]
    both = accuracy.depth_accuracy(DepthConfig(), setups=["B", "A", "B"], **kw)["sessions"]
    assert [(r["seed"], r["setup"]) for r in alone] == [(2, "B")]
    assert [(r["seed"], r["setup"]) for r in both] == [(1, "A"), (2, "B")]
    assert both[1]["method2_pct"] == alone[0]["method2_pct"]
    with pytest.raises(ValueError, match="unknown set-up"):
        accuracy.depth_accuracy(DepthConfig(), setups=["C"], **kw)


def _record(monkeypatch, key: str) -> list:
    """Replaces accuracy.random_rig_accuracy by a fake that records the ``key`` argument the
    CLI passed and stops before any rendering; returns the list it appends to."""
    seen = []

    def fake(config, **kw):
        seen.append(kw[key])
        raise SystemExit(0)
    monkeypatch.setattr(accuracy, "random_rig_accuracy", fake)
    return seen


def test_rig_tops_reaches_the_generator(monkeypatch, capsys):
    """``--rig-tops any`` asks the random rigs for plots that may reach out of the view
    (default ``in_view``); anything else is refused by the parser."""
    seen = _record(monkeypatch, "tops")
    base = ["accuracy", "--setups", "--rig-seeds", "5", "--plots", "2"]
    for extra, want in (([], "in_view"), (["--rig-tops", "any"], "any")):
        with pytest.raises(SystemExit):
            main(base + extra)
        assert seen[-1] == want
    with pytest.raises(SystemExit) as e:
        main(base + ["--rig-tops", "sky"])
    assert e.value.code == 2 and "invalid choice" in capsys.readouterr().err


def test_rig_nominal_noise_reaches_the_generator(monkeypatch, tmp_path):
    """``--rig-nominal-noise`` asks the random rigs for the nominal sensor noise (default:
    each rig's drawn); a field of one kind is not reused for the other."""
    seen = _record(monkeypatch, "noise")
    base = ["accuracy", "--setups", "--rig-seeds", "5", "--plots", "2"]
    for extra, want in (([], True), (["--rig-nominal-noise"], False)):
        with pytest.raises(SystemExit):
            main(base + extra)
        assert seen[-1] is want
    monkeypatch.undo()
    from cropheight_jax.synth.field import make_random_depth_field
    field = make_random_depth_field(tmp_path / "n.h5", seeds=[5], n_plots=2,
                                    frames_per_plot=2, depth_shape=(48, 64), noise=False)
    kw = dict(n_plots=2, tops="in_view", frame_shape=(48, 64))
    assert accuracy._field_matches(field, [5], noise=False, **kw)
    assert not accuracy._field_matches(field, [5], **kw)


def test_rig_edge_fattening_reaches_the_generator(monkeypatch, tmp_path):
    """``--rig-edge-fattening`` asks the random rigs for a drawn stereo edge fattening
    (default: none); a field of one kind is not reused for the other."""
    seen = _record(monkeypatch, "edge_fattening")
    base = ["accuracy", "--setups", "--rig-seeds", "5", "--plots", "2"]
    for extra, want in (([], False), (["--rig-edge-fattening"], True)):
        with pytest.raises(SystemExit):
            main(base + extra)
        assert seen[-1] is want
    monkeypatch.undo()
    from cropheight_jax.synth.field import make_random_depth_field
    field = make_random_depth_field(tmp_path / "f.h5", seeds=[5], n_plots=2,
                                    frames_per_plot=2, depth_shape=(48, 64),
                                    edge_fattening=True)
    kw = dict(n_plots=2, tops="in_view", frame_shape=(48, 64))
    assert accuracy._field_matches(field, [5], edge_fattening=True, **kw)
    assert not accuracy._field_matches(field, [5], **kw)
    # the sessions say how far their sensors fatten; a field without it (as written
    # before the engine read it) is not reused: its frames would be measured uncorrected
    import h5py
    from cropheight_jax.synth import depth as sd
    with h5py.File(field, "r+") as f:
        assert f["sessions/rig_5"].attrs["edge_fattening_px"] == sd.rig_edge_fattening(5)
        del f["sessions/rig_5"].attrs["edge_fattening_px"]
    assert not accuracy._field_matches(field, [5], edge_fattening=True, **kw)


def test_rig_frame_size_reaches_the_generator(monkeypatch, tmp_path, capsys):
    """``--rig-frame-size H W`` pins every random rig's depth frames (default: each rig's
    own, None); a field of one frame size is not reused for another."""
    seen = _record(monkeypatch, "frame_shape")
    base = ["accuracy", "--setups", "--rig-seeds", "5", "--plots", "2"]
    for extra, want in (([], None), (["--rig-frame-size", "240", "424"], (240, 424))):
        with pytest.raises(SystemExit):
            main(base + extra)
        assert seen[-1] == want
    for bad in (["--rig-frame-size", "240"], ["--rig-frame-size", "0", "424"],
                ["--rig-frame-size", "4", "424"]):
        with pytest.raises(SystemExit) as e:
            main(base + bad)
        assert e.value.code == 2
    capsys.readouterr()
    monkeypatch.undo()
    from cropheight_jax.synth.field import make_random_depth_field
    field = make_random_depth_field(tmp_path / "s.h5", seeds=[5], n_plots=2,
                                    frames_per_plot=1, depth_shape=(48, 64))
    assert accuracy._field_matches(field, [5], n_plots=2, tops="in_view", frame_shape=(48, 64))
    assert not accuracy._field_matches(field, [5], n_plots=2, tops="in_view")
    assert not accuracy._field_matches(field, [5], n_plots=2, tops="in_view",
                                       frame_shape=(64, 48))


def test_rig_travel_reaches_the_generator(monkeypatch, tmp_path, capsys):
    """``--rig-travel M`` pins every random pass's travel per frame (default: each pass's
    own speed, None); anything not in (0, 1] m is exit 2; a field of one travel is not
    reused for another."""
    seen = _record(monkeypatch, "travel")
    base = ["accuracy", "--setups", "--rig-seeds", "5", "--plots", "2"]
    for extra, want in (([], None), (["--rig-travel", "0.05"], 0.05)):
        with pytest.raises(SystemExit):
            main(base + extra)
        assert seen[-1] == want
    for bad in ("0", "-0.1", "nan", "1.5", "fast"):
        with pytest.raises(SystemExit) as e:
            main(base + ["--rig-travel", bad])
        assert e.value.code == 2
    capsys.readouterr()
    monkeypatch.undo()
    from cropheight_jax.synth.field import make_random_depth_field
    field = make_random_depth_field(tmp_path / "t.h5", seeds=[5], n_plots=2,
                                    frames_per_plot=1, depth_shape=(48, 64), travel=0.1)
    assert accuracy._field_matches(field, [5], n_plots=2, tops="in_view", frame_shape=(48, 64),
                                   travel=0.1)
    assert not accuracy._field_matches(field, [5], n_plots=2, tops="in_view",
                                       frame_shape=(48, 64))


def test_a_stale_rig_field_is_rendered_again(tmp_path, capsys):
    """A field in --workdir that the generator would no longer draw (another version's
    plot heights) is not reused: it is rendered again and its old results dropped."""
    import h5py
    out, wd = tmp_path / "rigs.json", tmp_path / "wd"
    argv = ["accuracy", "--setups", "--rig-seeds", "5", "--plots", "2",
            "--frames-per-plot", "5", "--workdir", str(wd), "--json", str(out), "--quiet"]
    assert main(argv) == 0
    first = json.loads(out.read_text())["random_rigs"]["plots"]
    (field,) = wd.glob("*.h5")
    with h5py.File(field, "r+") as f:
        g = f["sessions/rig_5"]
        rig = json.loads(g.attrs["synthetic_rig"])
        rig["plot_height_m"] = [h + 0.1 for h in rig["plot_height_m"]]
        g.attrs["synthetic_rig"] = json.dumps(rig)
    # _field_matches (private) is the reuse test itself; no public name states it
    assert not accuracy._field_matches(str(field), [5], n_plots=2, tops="in_view")
    assert main(argv) == 0
    assert accuracy._field_matches(str(field), [5], n_plots=2, tops="in_view")
    assert json.loads(out.read_text())["random_rigs"]["plots"] == first
    capsys.readouterr()
