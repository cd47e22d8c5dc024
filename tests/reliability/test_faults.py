"""Faults: SIGKILL at 10 random moments of a run (during batches, checkpoint
writes, the final table writes and the clean-up), each followed by
``--resume``, must end with tables byte-identical to an uninterrupted run; a
full disk must give one clear error line (exit 2) and leave the earlier
complete outputs untouched."""
from __future__ import annotations

import shutil
import time
from types import SimpleNamespace

import pytest

from tests.reliability import catalogue as C
from tests.reliability import faults as F


@pytest.fixture(scope="module")
def kill_setup(tmp_path_factory):
    missing = C.missing_pipelines(("side_rgb", "depth"))
    if missing:
        pytest.skip(f"pipelines not available yet: {missing}")
    d = tmp_path_factory.mktemp("faults")
    field = F.make_kill_field(d / "field.h5")
    config = F.write_config(d / "params.toml")
    env = F.cache_env(d / "jaxcache")
    # A first run fills the compile cache; the reference is a second, warm run, as long as
    # the runs that are killed (they all read that cache). Timed cold (compiles included,
    # ~3x longer), "delay" kills mostly drew moments after a warm run had ended: missed
    # attempts, each a whole run, before ten kills landed.
    r = F.run_to_end(field, d / "cold", config, env=env)
    assert r.returncode == 0, r.stderr
    t0 = time.perf_counter()
    r = F.run_to_end(field, d / "ref", config, env=env)
    assert r.returncode == 0, r.stderr
    t_ref = time.perf_counter() - t0
    assert not F.table_mismatches(d / "cold", d / "ref")     # a warm run equals a cold one
    return SimpleNamespace(dir=d, field=field, config=config, env=env, ref=d / "ref",
                           t_ref=t_ref)


def test_reference_run_measures_something(kill_setup):
    rows = C.read_rows(kill_setup.ref / "plot_heights.csv")
    assert {r["modality"] for r in rows} == {"side_rgb", "depth"}
    assert any(int(r["n"]) > 0 for r in rows if r["modality"] == "side_rgb")
    assert any(int(r["n"]) > 0 for r in rows if r["modality"] == "depth")
    assert not F.consistency_problems(kill_setup.ref)


def test_ten_kills_then_resume_equal_an_uninterrupted_run(kill_setup, tmp_path):
    out = tmp_path / "out"
    rep = F.kill_and_resume(kill_setup.field, out, kill_setup.config, kills=10, seed=2026,
                            env=kill_setup.env, t_ref=kill_setup.t_ref)
    assert len(rep.kills) == 10, rep
    assert {k.split("@")[0] for k in rep.kills} == set(F.KINDS), rep.kills
    assert rep.final_rc == 0, rep.final_stderr
    assert "Traceback" not in rep.final_stderr
    assert not rep.problems, rep.problems
    assert not F.table_mismatches(kill_setup.ref, out)
    assert not (out / ".work").exists() and not (out / ".staging").exists()


@pytest.mark.parametrize("limit", [3_000, 40_000])
def test_full_disk_is_a_clear_error_and_keeps_earlier_outputs(kill_setup, tmp_path, limit):
    out = tmp_path / "out"
    shutil.copytree(kill_setup.ref, out)  # an earlier complete run
    before = F.snapshot(out)
    assert "run.json" in before and "plot_heights.csv" in before
    r = F.run_to_end(kill_setup.field, out, kill_setup.config, env=kill_setup.env,
                     preexec_fn=F.disk_full_preexec(limit))
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error: ")]
    others = [ln for ln in r.stderr.splitlines() if ln.strip() and ln not in errors
              and not ln.startswith("warning: ")]
    assert len(errors) == 1 and not others, r.stderr
    assert "File too large" in errors[0] and str(out) in errors[0], errors[0]
    assert F.snapshot(out) == before
    assert not F.consistency_problems(out)
    if limit == 40_000:  # once there is room again, the same directory completes
        r = F.run_to_end(kill_setup.field, out, kill_setup.config, env=kill_setup.env)
        assert r.returncode == 0, r.stderr
        assert not F.table_mismatches(kill_setup.ref, out)


def test_unwritable_out_keeps_earlier_outputs(kill_setup, tmp_path):
    """Root ignores permissions, so unwritable places are made of files: --out
    below a regular file, --out that is a regular file, and an earlier complete
    output directory whose lock cannot be created (a directory holds its name)."""
    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    out = tmp_path / "out"
    shutil.copytree(kill_setup.ref, out)
    (out / ".lock").unlink()
    (out / ".lock").mkdir()
    before = F.snapshot(out)
    for target, what in ((blocker / "out", "cannot create directory"),
                         (blocker, "cannot create directory"), (out, "cannot lock")):
        r = F.run_to_end(kill_setup.field, target, kill_setup.config, env={})
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        line = r.stderr.strip()
        assert "\n" not in line and line.startswith("error: ") and str(target) in line, line
        assert what in line, line
    assert blocker.read_text() == "keep me"
    assert F.snapshot(out) == before and not F.consistency_problems(out)
