"""Every case of the bad-input catalogue (tests/reliability/catalogue.py)
through the real command line: a clear one-line error with exit code 2 and no
complete-looking output, or, for inputs that are not errors, NaN rows with a
warning. Cases that stop at validation run as subprocesses of
``scripts/process_season.py``; most engine-level cases run in-process through
``cropheight_jax.cli.main`` (sharing the jit caches), the mid-run corruption
and memory-limited ones as subprocesses."""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import pytest

from tests.reliability import catalogue as C


@pytest.fixture(scope="module")
def subprocess_outcomes(request, tmp_path_factory):
    """Runs the selected subprocess cases two at a time (each is one or two
    interpreter starts, mostly waiting on imports), before their tests check
    them; in-process cases run in their own tests."""
    selected = [item.callspec.params["case"] for item in request.session.items
                if getattr(item, "originalname", None) == "test_catalogue_case"
                and hasattr(item, "callspec")]
    todo = [c for c in selected if not c.inprocess and not c.known_issue
            and not C.missing_pipelines(c.needs)]
    root = tmp_path_factory.mktemp("catalogue")
    # every input is written before the first child starts: a child forked while a
    # thread holds an HDF5 file open inherits its descriptor (and its lock) until it
    # closes its descriptors, and the thread's next open of that file fails (EAGAIN)
    made = {c.name: C.make_case(c, root / c.name) for c in todo}
    with ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        futures = {c.name: pool.submit(C.run_case, c, root / c.name, made=made[c.name])
                   for c in todo}
        return {name: f.result() for name, f in futures.items()}


def _param(case: C.Case):
    marks = []
    if case.known_issue:
        marks.append(pytest.mark.xfail(strict=True, reason=case.known_issue))
    return pytest.param(case, id=case.name, marks=marks)


@pytest.mark.parametrize("case", [_param(c) for c in C.CASES_LIST])
def test_catalogue_case(case, tmp_path, subprocess_outcomes):
    missing = C.missing_pipelines(case.needs)
    if missing:
        pytest.skip(f"pipelines not available yet: {missing}")
    outcome = subprocess_outcomes.get(case.name) or C.run_case(case, tmp_path)
    problems = C.check(case, outcome)
    assert not problems, f"{case.name} ({case.expect}): " + "; ".join(problems)


def test_catalogue_covers_the_required_inputs():
    names = set(C.CASES)
    assert len(C.CASES_LIST) >= 30 and len(names) == len(C.CASES_LIST)
    required = [
        "bf_not_hdf5", "bf_truncated", "corrupt_depth_chunk", "bf_wrong_format",
        "bf_wrong_format_version", "bf_missing_modality", "bf_mm_per_px_string",
        "bf_mm_per_px_nan", "bf_mm_per_px_inf", "bf_mm_per_px_negative", "bf_mm_per_px_zero",
        "bf_rgb_wrong_dtype", "bf_depth_wrong_rank", "bf_frames_too_small",
        "side_too_small_for_config", "bf_plot_index_out_of_range", "bf_plot_index_wrong_length",
        "bf_duplicate_plot_ids", "bf_non_utf8_plot_id", "non_utf8_session_name",
        "empty_side_session", "empty_depth_session", "one_frame_side", "one_frame_depth",
        "absurd_frame_count", "all_zero_depth", "all_sky_side", "cli_nonexistent_file",
        "cli_batch_zero", "cli_unknown_config_key", "cli_bad_toml", "cli_unknown_session",
        "cli_out_parent_is_file"]
    assert not [n for n in required if n not in names]
    for c in C.CASES_LIST:
        assert c.expect and (c.exit_code == 0 or c.stderr or c.h5path), c.name
        if c.exit_code == 0:
            assert c.needs, c.name  # a successful run reaches a pipeline
    assert C.CASES["absurd_frame_count"].memory_limit <= 6 * C.GiB


@pytest.mark.parametrize("name", ["bf_truncated", "corrupt_plot_index_chunk",
                                  "cli_unknown_config_key"])
def test_debug_shows_the_traceback(name, tmp_path):
    case = C.CASES[name]
    o = C.run_case(case, tmp_path, inprocess=False, debug=True)
    assert o.code not in (0, None) and not o.timed_out
    assert "Traceback (most recent call last)" in o.stderr
    assert "CropHeightError" in o.stderr or "SeasonFormatError" in o.stderr \
        or "ConfigError" in o.stderr
