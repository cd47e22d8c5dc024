"""The bench's fixed-cost measurement (``bench.py --fixed-cost``) runs the real command
in a fresh process and splits its wall time into phases that add up."""
import json

from cropheight_jax.bench import fixed_cost
from cropheight_jax.cli.bench import bench_main


def test_fixed_cost_phases_add_up(tmp_path, capsys):
    out = tmp_path / "fixed.json"
    assert bench_main(["--fixed-cost", "--repeats", "0", "--json", str(out)]) == 0
    res = json.loads(out.read_text())["fixed_cost"]
    assert len(res["runs"]) == 1
    d = res["cold"]
    assert d["rc"] == 0
    for k in ("imports_s", "jax_start_s", "preflight_s", "sessions_s", "outputs_s"):
        assert d[k] > 0, k
    inner = d["imports_s"] + d["preflight_s"] + d["sessions_s"] + d["outputs_s"]
    assert inner <= d["in_process_s"] + 1e-6 <= d["total_s"] + 1e-6
    assert d["jax_start_s"] <= d["preflight_s"] + 1e-6      # JAX starts during the preflight
    assert abs(d["rest_s"] - (d["total_s"] - d["jax_start_s"] - d["sessions_s"])) < 1e-9
    text = capsys.readouterr().out
    assert text.strip() == fixed_cost.format_fixed_cost(res).strip()
    assert "cold" in text and "warm" in text and "preflight" in text
