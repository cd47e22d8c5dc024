"""The bench's fixed-cost measurement runs the real command in a fresh process and
splits its wall time into phases that add up."""
from cropheight_jax.bench import fixed_cost


def test_fixed_cost_phases_add_up():
    res = fixed_cost.measure_fixed_cost(repeats=1)
    d = res["cold"]
    assert d["rc"] == 0
    for k in ("imports_s", "jax_start_s", "preflight_s", "sessions_s", "outputs_s"):
        assert d[k] > 0, k
    inner = d["imports_s"] + d["jax_start_s"] + d["preflight_s"] + d["sessions_s"] + d["outputs_s"]
    assert inner <= d["in_process_s"] + 1e-6 <= d["total_s"] + 1e-6
    assert d["jax_start_s"] <= d["preflight_s"] + 1e-6      # JAX starts during the preflight
    assert abs(d["rest_s"] - (d["total_s"] - d["jax_start_s"] - d["sessions_s"])) < 1e-9
    text = fixed_cost.format_fixed_cost(res)
    assert "cold" in text and "warm" in text and "preflight" in text
