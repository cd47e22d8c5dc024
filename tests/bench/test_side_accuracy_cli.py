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


def test_exact_tree_line_passes_are_drawn_and_flagged(tmp_path, capsys):
    """--tree-mode exact: every pass before a tree line of the crop's own colour; its plots
    are off and must be flagged (the README's "backgrounds no band can separate" row)."""
    out = tmp_path / "exact.json"
    assert main(["side-accuracy", "--seeds", "5", "--shape", "360", "640", "--frames-per-plot",
                 "6", "--plots", "2", "--methods", "hue", "--tree-mode", "exact",
                 "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())["passes"]
    assert "treeline/exact" in row["pass"]
    pcts, flags = row["hue"]["plot_pct"], row["hue"]["plot_flags"]
    assert max(pcts) > 10, pcts     # the line sits on the trees
    for pct, f in zip(pcts, flags):
        assert pct <= 10 or "band_overlaps_background" in f, (pct, f)


def test_tree_mode_needs_a_tree_line(capsys):
    with pytest.raises(SystemExit) as e:
        main(["side-accuracy", "--tree-mode", "exact", "--background", "sky"])
    assert e.value.code == 2
    assert "--tree-mode needs --background treeline" in capsys.readouterr().err
    from cropheight_jax.synth import side_rgb
    with pytest.raises(ValueError, match="tree_mode"):
        side_rgb.random_pass(1, tree_mode="grey")
