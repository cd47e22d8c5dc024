"""The benchmark driver (cropheight_jax.bench.harness.run_bench) end to end on a
few frames: every measurement of both modalities is present and positive, the
engine and the reference agree, and the report prints its table and summary.
No timing is asserted (the machine is shared)."""
import io
import math

import pytest

from cropheight_jax.bench import harness


def test_run_bench_measures_both_modalities(bench_field, tmp_path):
    small = harness.truncate_field(bench_field, str(tmp_path / "small.h5"), 6)
    res = harness.run_bench(small, repeats=1, do_stages=False, log=lambda s: None)
    assert set(res["modalities"]) == {"side_rgb", "depth"}
    for mod, r in res["modalities"].items():
        en = r["engine"]
        for key in ("loop_fps", "inner_loop_fps", "cpu_ms_per_frame", "prepare_seconds_warm"):
            assert math.isfinite(en[key]) and en[key] >= 0, (mod, key)
        assert r["read_floor"]["frames"] == 6
        assert r["reference"]["frames"] == 6
        assert r["ratio_engine_vs_reference"] > 0 and r["ratio_engine_vs_read_floor"] > 0
    assert res["modalities"]["side_rgb"]["diff"]["nan_mismatch"] == 0
    out = io.StringIO()
    harness.print_report(res, file=out)
    text = out.getvalue()
    last = text.rstrip().splitlines()[-1]
    assert "eng/ref" in text and last.startswith("SUMMARY ")
    assert "side_rgb: engine" in last and "depth: engine" in last


@pytest.mark.filterwarnings("ignore::cropheight_jax.engine.run.MissingDataWarning")  # tiny plots
def test_run_scale_repeats_both_sizes_and_keeps_the_best(tmp_path):
    """``--scale``: both sizes run ``repeats`` times each (all times kept, the fastest
    reported) beside their read floors; the ratios are those of the reported runs."""
    logs = []
    res = harness.run_scale("depth", 12, factor=2, repeats=2, workdir=str(tmp_path),
                            log=logs.append)
    small, big = res["runs"]
    assert big["frames"] > small["frames"] > 0
    for r in res["runs"]:
        times = res["all_seconds"][str(r["frames"])]
        assert len(times) == 2 and r["seconds"] == min(times)
        assert r["loop_fps"] > 0 and r["floor_fps"] > 0
    assert math.isclose(res["fps_ratio"], big["loop_fps"] / small["loop_fps"])
    assert math.isclose(res["floor_fps_ratio"], big["floor_fps"] / small["floor_fps"])
    assert sum("repeat" in m for m in logs) == 2


def test_bench_memory_reports_peak_and_growth(capsys):
    """``--memory`` (scripts/bench_memory.py) on two tiny seasons of the same plot length:
    each in a fresh process, its peak and its resident set at the first and last
    checkpoint printed."""
    import pathlib
    import runpy
    script = pathlib.Path(__file__).parents[2] / "scripts" / "bench_memory.py"
    mod = runpy.run_path(str(script), run_name="bench_memory")
    assert mod["main"](["--frames", "8", "--factor", "2", "--frames-per-plot", "4",
                        "--batch", "2"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    rows = [ln.split() for ln in lines[1:3]]
    assert [r[1:3] for r in rows] == [["2", "4"], ["4", "4"]]      # plots, frames per plot
    assert int(rows[1][0]) > int(rows[0][0])
    for r in rows:
        peak, first, last = float(r[3]), float(r[4]), float(r[6])
        assert 0 < first <= peak and 0 < last <= peak
    assert lines[-1].startswith("peak difference") and "growth during the long session" in lines[-1]
