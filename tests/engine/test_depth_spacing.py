"""A depth session's ``plant_spacing_m`` attribute through the engine.

The same rendered plots (12 cm spacing) in two sessions, one carrying the trial's
``plant_spacing_m`` and one without it (the config's 6 cm default applies). The
plant counts of the per-plot estimators depend on the spacing (a gap between the
plants seen holds round(d / spacing) - 1 hidden ones), so the attribute must reach
them, and run.json must say which spacing each session used.
"""
import h5py
import numpy as np

from cropheight_jax.config import RunConfig
from cropheight_jax.engine.run import process_season
from cropheight_jax.io.season_writer import write_root
from cropheight_jax.synth import depth as sd

SPACING_M = 0.12


def _field(path):
    with h5py.File(path, "w") as f:
        write_root(f, ["P1", "P2"])
        for name, attr in (("with", True), ("without", False)):
            sd.write_depth_session(f, name, plot_order=[0, 1], plot_height_m=[0.8, 1.3],
                                   setup="A", seed=5, date="2026-08-01", frames_per_plot=24,
                                   alley_frames=3, plant_spacing_m=SPACING_M,
                                   write_plant_spacing=attr)
    return path


def test_session_spacing_reaches_the_plot_estimators_and_run_json(tmp_path):
    field = _field(tmp_path / "spacing.h5")
    with h5py.File(field, "r") as f:
        assert f["sessions/with"].attrs["plant_spacing_m"] == SPACING_M
        assert "plant_spacing_m" not in f["sessions/without"].attrs
        truth = {int(p): int(n) for p, n in zip(*np.unique(
            f["sessions/with/truth/plant_plot_index"][...], return_counts=True))}
    res = process_season(str(field), str(tmp_path / "out"), config=RunConfig(), progress=False)
    used = {name: s["plant_spacing_m"] for name, s in res.run_json["sessions"].items()}
    assert used["with"] == {"value": SPACING_M, "source": "session attribute"}
    assert used["without"] == {"value": RunConfig().depth.plant_spacing_m, "source": "config"}
    count = {(r["session"], r["plot_id"]): r["plant_count"] for r in res.rows
             if r["method"] == "registered"}
    for p, plot_id in enumerate(["P1", "P2"]):
        n_with, n_without = count[("with", plot_id)], count[("without", plot_id)]
        # the session's spacing gives the count within 25 % (10-12 plants a plot; leaves
        # arching between plants 12 cm apart pass for a plant now and then): the 95th
        # percentile of the count's per-plot error over the 256 tuning plots (rigs 900-963);
        # the 6 cm default infers a hidden plant in many 12 cm gaps: 15 % or more too many on
        # both plots, above that error's 75th percentile there (14 %) (40 % before the
        # registered peak window, whose leaf bumps the 6 cm clusters also counted)
        assert abs(n_with / truth[p] - 1) <= 0.25, (plot_id, n_with, truth[p])
        assert n_without >= 1.15 * truth[p] and n_without > n_with, (plot_id, n_without, n_with)
    # the run's summary says which session assumed the configured spacing, and only that one
    from cropheight_jax.engine.summary import format_summary
    notes = [ln for ln in format_summary(res).splitlines() if ln.startswith("note:")]
    assert len(notes) == 1 and notes[0].startswith(
        "note: without: no plant_spacing_m attribute"), notes
    assert "ingest.py --plant-spacing-m" in notes[0]
