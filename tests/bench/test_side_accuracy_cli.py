"""``cropheight side-accuracy`` / ``scripts/side_accuracy.py``: the side accuracy table is
reproducible with any configuration (one tiny pass here; the accuracy itself is asserted in
tests/pipelines/test_side_any_pass.py)."""
import json

import pytest

from cropheight_jax.bench import side_accuracy
from cropheight_jax.cli import main
from cropheight_jax import cpu_pool


@pytest.fixture(autouse=True)
def _own_cpu_threads_request(monkeypatch):
    """As in test_accuracy_cli: the command's XLA pool request must not outlive the test."""
    monkeypatch.setattr(cpu_pool, "_cpu_threads_requested", False)


def test_side_accuracy_command_writes_what_it_measured(tmp_path, capsys):
    out = tmp_path / "side.json"
    assert main(["side-accuracy", "--seeds", "3", "--shape", "180", "320", "--frames-per-plot",
                 "3", "--plots", "2", "--methods", "hue", "--set",
                 "qa.side_max_height_ratio=3.0", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "SUMMARY hue: 1 passes" in printed and "seed     3" in printed
    res = json.loads(out.read_text())
    assert res["seeds"] == [3]
    (row,) = res["passes"]
    assert row["seed"] == 3 and len(row["hue"]["plot_pct"]) == 2
    s = res["summary"]["hue"]
    assert s["frame_pct_mean"] == s["frame_pct_worst"] == row["hue"]["frame_pct"]
    assert s["plots"] == 2 and s["band_s_median"] > 0 and s["step_ms_median"] > 0


def test_tune_and_report_seeds_are_disjoint():
    assert not set(side_accuracy.TUNE_SEEDS) & set(side_accuracy.REPORT_SEEDS)
    assert len(side_accuracy.REPORT_SEEDS) >= 12
