"""The README's first command: ``python scripts/process_season.py --demo`` (subprocess)."""
import json
import re
import subprocess

from tests.conftest import script


def test_demo_makes_processes_and_reports_against_truth(tmp_path):
    r = subprocess.run(script("process_season.py") + ["--demo", str(tmp_path), "--quiet"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    out = tmp_path / "demo_field_results"
    for name in ("plot_heights.csv", "plot_heights.parquet", "plot_histograms.csv", "frames.h5",
                 "run.json"):
        assert (out / name).exists(), name
    assert (tmp_path / "demo_field.h5").exists()
    try:   # with the [gis] extra the demo's plots come from its field map and GNSS tracks
        import shapely  # noqa: F401
        assert (out / "plot_heights.geojson").exists()
        assert (tmp_path / "demo_field_map.geojson").exists()
    except ImportError:
        pass
    run = json.loads((out / "run.json").read_text())
    sessions = set(run["sessions"])
    # the printed error against truth: one line per (session, method)
    tail = r.stdout.split("mean absolute per-plot error against truth:")[1]
    errs = {(m.group(1), m.group(2)): float(m.group(3)) for m in
            re.finditer(r"^\s+(\S+)\s+(color|frames|registered)\s+height ([0-9.]+) %", tail,
                        re.M)}
    assert {s for s, _ in errs} == sessions
    assert {m for _, m in errs} == {"color", "frames", "registered"}
    for (s, m), e in errs.items():
        # short demo plots: within the side bound, and the depth methods within the paper's
        assert e < (1.0 if m == "color" else 3.3), (s, m, e)
    assert "plant count" in tail
