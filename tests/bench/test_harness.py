"""The benchmark driver (cropheight_jax.bench.harness.run_bench) end to end on a
few frames: every measurement of both modalities is present and positive, the
engine and the reference agree, and the report prints its table and summary.
No timing is asserted (the machine is shared)."""
import io
import math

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
