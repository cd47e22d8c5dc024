"""Tests of the season-format validator (cropheight_jax.io.schema) and of
reading hand-written files that follow SEASON_FORMAT.md."""
from __future__ import annotations

import json
import re
import runpy
import subprocess
import sys
import tracemalloc
from pathlib import Path

import h5py
import numpy as np
import pytest

from cropheight_jax.io import schema as S
from cropheight_jax.errors import CropHeightError
from cropheight_jax.io.schema import Problem, validate
from cropheight_jax.errors import SeasonFormatError
from cropheight_jax.io.season import (CALIBRATION_ATTRS, FORMAT_NAME, FORMAT_VERSION,
                                      FRAME_DATASET, MODALITIES, OPTIONAL_ATTR_RANGES,
                                      OPTIONAL_INTEGER_ATTRS,
                                      OPTIONAL_ATTRS, SeasonFile)
from tests.io import bad_files as B

REPO = Path(__file__).resolve().parents[2]


# ---------------------------------------------------------------- valid files

@pytest.mark.parametrize("kind", sorted(B.VALID))
def test_valid_base_files_have_no_problems(tmp_path, kind):
    path = tmp_path / f"{kind}.h5"
    B.VALID[kind](path)
    assert validate(path) == []


def test_validate_accepts_an_open_file(tmp_path):
    path = tmp_path / "both.h5"
    B.make_valid_both(path)
    with h5py.File(path, "r") as f:
        assert validate(f) == []
    B.mutated("bad_date")(path)
    with h5py.File(path, "r") as f:
        from_handle = validate(f)
    assert from_handle == validate(path) != []


# ---------------------------------------------------------------- broken files

def test_catalogue_is_large_enough():
    required = {"not_hdf5", "truncated", "wrong_format", "wrong_format_version", "missing_plot_id",
                "duplicate_plot_ids", "non_utf8_plot_id", "unknown_modality", "bad_date",
                "mm_per_px_zero", "mm_per_px_nan", "mm_per_px_negative", "depth_scale_zero",
                "rgb_wrong_dtype", "rgb_wrong_rank", "depth_wrong_dtype", "plot_index_out_of_range",
                "plot_index_wrong_length", "frames_too_small", "external_link", "virtual_outside",
                "row_distance_string", "row_distance_negative", "row_distance_zero",
                "row_distance_nan", "row_distance_inf", "plant_spacing_string",
                "plant_spacing_negative", "plant_spacing_zero", "plant_spacing_nan",
                "camera_roll_nan", "camera_roll_above_45", "edge_fattening_float",
                "edge_fattening_string", "edge_fattening_negative", "edge_fattening_above_16",
                "edge_fattening_nan"}
    assert required <= set(B.CASES)


@pytest.mark.parametrize("name", sorted(B.CASES))
def test_each_broken_file_is_rejected_with_path_and_message(tmp_path, name):
    maker, h5path, substring = B.CASES[name]
    path = tmp_path / "bad.h5"
    maker(path)
    problems = validate(path)
    assert any(p.h5path == h5path and substring in p.message for p in problems), problems
    # one defect per case: nothing else is reported (no cascades)
    assert [p.h5path for p in problems] == [h5path], problems
    for p in problems:
        assert isinstance(p, Problem) and "\n" not in p.message and p.message.strip()
        assert str(p) == f"{p.h5path}: {p.message}"


@pytest.mark.parametrize("name", B.EXTERNAL_CASES)
def test_external_data_accepted_with_allow_external(tmp_path, name):
    maker, _, _ = B.CASES[name]
    path = tmp_path / "bad.h5"
    maker(path)
    assert validate(path) != []
    assert validate(path, allow_external=True) == []


def test_every_problem_is_listed_not_only_the_first(tmp_path):
    names = ["wrong_format_version", "duplicate_plot_ids", "genotype_length", "bad_date",
             "mm_per_px_nan", "rgb_wrong_dtype", "plot_index_out_of_range",
             "truth_height_wrong_length", "depth_scale_zero", "pitch_above_90",
             "plant_x_wrong_length", "external_storage"]
    path = tmp_path / "bad.h5"
    B.make_valid_both(path)
    with h5py.File(path, "a") as f:
        for name in names:
            B.MUTATIONS[name][1](f)
    problems = validate(path)
    for name in names:
        _, h5path, substring = B.CASES[name]
        assert any(p.h5path == h5path and substring in p.message for p in problems), name
    assert len(problems) == len(names), problems


def test_missing_file_and_directory_give_one_problem_at_root(tmp_path):
    assert validate(tmp_path / "nope.h5") == [Problem("/", "file not found (expected a season "
                                                           "file: HDF5, format v1)")]
    assert validate(tmp_path) == [Problem("/", "expected an HDF5 file, got a directory")]


def test_extra_groups_datasets_and_attributes_are_ignored(tmp_path):
    path = tmp_path / "extra.h5"
    B.make_valid_both(path)
    with h5py.File(path, "a") as f:
        f.attrs["operator"] = "someone"
        f.attrs["nan_attr"] = np.nan
        f.create_group("instrument").attrs["serial"] = 42
        f["plots"].create_dataset("notes", data=np.zeros((B.P, 2)))  # (P, ...) is fine
        f["plots"].create_group("subtable")
        f["sessions"].attrs["comment"] = "x"
        f["sessions"].create_dataset("readme", data=b"not a session")
        s = f[B.SIDE]
        s.attrs["exposure_us"] = np.array([1, 2, 3])
        s.create_group("raw").create_dataset("imu", data=np.zeros((17, 6)))
        s["truth"].create_dataset("notes", data=np.zeros(3))
        s["plot_index_alias"] = h5py.SoftLink(f"{B.SIDE}/plot_index")
    assert validate(path) == []


@pytest.mark.parametrize("min_hw, expect_problem", [((32, 32), False), ((32, 40), False),
                                                     ((33, 32), True), ((32, 41), True)])
def test_min_frame_shape_is_a_parameter(tmp_path, min_hw, expect_problem):
    path = tmp_path / "both.h5"
    B.make_valid_both(path)  # frames are 32 x 40
    problems = validate(path, min_hw=min_hw)
    if expect_problem:
        assert sorted(p.h5path for p in problems) == [f"{B.DEPTH}/depth", f"{B.SIDE}/rgb"]
        assert all(f"at least {min_hw[0]} x {min_hw[1]}" in p.message and "got 32 x 40" in p.message
                   for p in problems)
    else:
        assert problems == []


@pytest.mark.parametrize("bad", [(0, 5), (5,), (32.0, 32), (True, 32)])
def test_min_hw_must_be_two_positive_ints(tmp_path, bad):
    with pytest.raises(ValueError, match="min_hw"):
        validate(tmp_path / "x.h5", min_hw=bad)


# ---------------------------------------------------------------- optional row_distance_m

def test_row_distance_present_is_accepted_and_read(tmp_path):
    path = tmp_path / "depth.h5"
    B.make_valid_depth_row_distance(path)
    with h5py.File(path, "a") as f:  # an integer, as some tools write, is a number too
        f.copy(f[B.DEPTH], "/sessions/depth_int")
        f["/sessions/depth_int"].attrs["row_distance_m"] = np.int32(2)
    assert validate(path) == []
    with SeasonFile(path) as season:
        s = season.sessions["depth"]
        assert s.row_distance_m == B.ROW_DISTANCE_M
        assert s.optional_attrs == {"row_distance_m": B.ROW_DISTANCE_M}
        assert s.calibration == B.DEPTH_CALIBRATION  # the required set is unchanged
        assert season.sessions["depth_int"].row_distance_m == 2.0


def test_row_distance_absent_is_accepted_and_reads_none(tmp_path):
    path = tmp_path / "both.h5"
    B.make_valid_both(path)
    assert validate(path) == []
    with SeasonFile(path) as season:
        for name in ("depth", "side"):
            s = season.sessions[name]
            assert s.row_distance_m is None and s.optional_attrs == {}


@pytest.mark.parametrize("value, got", [("1.2", "the string '1.2'"), (-1.2, "-1.2"),
                                        (np.nan, "nan"), (0.0, "0.0"), (np.inf, "inf"),
                                        (True, "bool True")])
def test_bad_row_distance_is_a_problem_naming_path_and_attribute(tmp_path, value, got):
    path = tmp_path / "depth.h5"
    B.make_valid_depth(path)
    with h5py.File(path, "a") as f:
        f[B.DEPTH].attrs["row_distance_m"] = value
    problems = validate(path)
    assert [p.h5path for p in problems] == ["/sessions/depth"], problems
    msg = problems[0].message
    assert msg.startswith(f"attribute 'row_distance_m': expected a finite number > 0, got {got}")
    assert "optional" in msg
    # the reader refuses it too, also without the validator
    with pytest.raises(SeasonFormatError, match="row_distance_m") as e:
        SeasonFile(path, validate=False)
    assert e.value.h5path == "/sessions/depth" and e.value.file == str(path)


def test_row_distance_on_a_side_session_is_ignored(tmp_path):
    path = tmp_path / "side.h5"
    B.make_valid_side(path)
    with h5py.File(path, "a") as f:
        f[B.SIDE].attrs["row_distance_m"] = -1.0  # not an attribute of side_rgb: ignored
    assert validate(path) == []
    with SeasonFile(path) as season:
        assert season.sessions["side"].row_distance_m is None


def test_validate_command_reports_a_bad_row_distance(tmp_path, capsys):
    from cropheight_jax.cli import main
    path = tmp_path / "bad.h5"
    B.mutated("row_distance_negative")(path)
    assert main(["validate", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out.strip().splitlines() == [
        f"{path}: /sessions/depth: attribute 'row_distance_m': expected a finite number > 0, "
        f"got -1.2 (optional: leave it out if not known)"]
    assert "1 problem(s) found" in err


# ---------------------------------------------------------------- huge / partial tables

@pytest.mark.parametrize("layout", ["chunked", "contiguous"])
def test_huge_declared_shape_is_checked_without_allocating(tmp_path, layout):
    n = 10**9
    path = tmp_path / "huge.h5"
    with h5py.File(path, "w") as f:
        B.write_base_root(f)
        g = f["sessions"].create_group("huge")
        g.attrs.update(modality="side_rgb", date="2024-06-01", **B.SIDE_CALIBRATION)
        g.create_dataset("rgb", shape=(n, 1080, 1920, 3), dtype=np.uint8,
                         chunks=(1, 1080, 1920, 3), compression="lzf")
        kw = {"chunks": (1 << 20,)} if layout == "chunked" else {}
        g.create_dataset("plot_index", shape=(n,), dtype=np.int32, fillvalue=-1, **kw)
        g.create_dataset("timestamp_s", shape=(n,), dtype=np.float64, chunks=(1 << 20,))
    assert path.stat().st_size < 10**6  # nothing was written
    tracemalloc.start()
    try:
        problems = validate(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert problems == []
    assert peak < 64 * 2**20, peak  # 10^9 int32 would be 4 GB
    if layout == "chunked":  # one chunk written with a value out of range: found
        with h5py.File(path, "a") as f:
            f["sessions/huge/plot_index"][5 << 20: (5 << 20) + 3] = [0, B.P, 1]
        assert validate(path) == [Problem("/sessions/huge/plot_index",
                                          "expected values in [-1, P-1] = [-1, 2], got values "
                                          "outside it (min -1, max 3)")]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("read_slice", [7, 10**6])
def test_plot_index_range_matches_numpy_on_partially_written_chunks(tmp_path, monkeypatch,
                                                                    seed, read_slice):
    monkeypatch.setattr(S, "READ_SLICE", read_slice)
    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 60))
    chunk = int(rng.integers(1, 9))
    fill = int(rng.choice([-2, -1, 0, B.P - 1, B.P]))
    path = tmp_path / "partial.h5"
    with h5py.File(path, "w") as f:
        B.write_base_root(f)
        g = f["sessions"].create_group("s")
        g.attrs.update(modality="side_rgb", date="2024-06-01", **B.SIDE_CALIBRATION)
        g.create_dataset("rgb", shape=(n, 32, 32, 3), dtype=np.uint8, chunks=(1, 32, 32, 3))
        contiguous = seed % 3 == 0
        ds = g.create_dataset("plot_index", shape=(n,), dtype=np.int32, fillvalue=fill,
                              chunks=None if contiguous else (chunk,))
        for _ in range(int(rng.integers(0, 4))):
            s = int(rng.integers(0, n))
            e = min(n, s + int(rng.integers(1, 6)))
            ds[s:e] = rng.integers(-2, B.P + 1, e - s)
        ref = ds[()]
    problems = validate(path)
    bad = ref.min() < -1 or ref.max() > B.P - 1
    assert bool(problems) == bad, (ref, problems)
    if bad:
        assert [p.h5path for p in problems] == ["/sessions/s/plot_index"]
        assert f"(min {ref.min()}, max {ref.max()})" in problems[0].message


# ---------------------------------------------------------------- filters

def test_unavailable_filter_is_reported_not_raised(tmp_path):
    hdf5plugin = pytest.importorskip("hdf5plugin")
    path = tmp_path / "blosc.h5"
    B.make_valid_side(path)
    with h5py.File(path, "a") as f:
        B._replace(f[B.SIDE], "rgb", data=B.side_frames(), chunks=(1,) + B.FRAME_HW + (3,),
                   **hdf5plugin.Blosc(cname="lz4"))
    assert validate(path) == []  # filter registered in this process
    code = ("import sys; sys.modules['hdf5plugin'] = None; import h5py\n"
            "if h5py.h5z.filter_avail(32001): print('AVAILABLE'); raise SystemExit\n"
            "from cropheight_jax.io.schema import validate\n"
            "for p in validate(sys.argv[1]): print(p)\n")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True,
                         check=True, cwd=REPO, timeout=120).stdout
    if out.strip() == "AVAILABLE":
        pytest.skip("blosc is registered through HDF5_PLUGIN_PATH here")
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    assert lines[0].startswith(f"{B.SIDE}/rgb: expected a filter h5py can decode, got filter 32001")
    assert "not available (install hdf5plugin)" in lines[0]


# ---------------------------------------------------------------- the schema file

def test_schema_agrees_with_the_reader_constants():
    s = S.load_schema()
    assert s["format"] == FORMAT_NAME and s["format_version"] == FORMAT_VERSION
    assert s["root"]["attrs"]["format"]["const"] == FORMAT_NAME
    assert s["root"]["attrs"]["format_version"]["const"] == FORMAT_VERSION
    session = s["definitions"]["session"]
    assert tuple(session["attrs"]["modality"]["enum"]) == MODALITIES
    for m in MODALITIES:
        var = session["variants"][m]
        required = tuple(k for k, a in var["attrs"].items() if a["required"])
        optional = tuple(k for k, a in var["attrs"].items() if not a["required"])
        assert required == CALIBRATION_ATTRS[m]
        assert optional == OPTIONAL_ATTRS[m]
        for k in optional:  # the reader's check of an optional attribute: finite, in range
            a = var["attrs"][k]
            kind = "integer" if k in OPTIONAL_INTEGER_ATTRS else "number"
            assert a["type"] == kind and a["finite"], k
            if k in OPTIONAL_ATTR_RANGES:
                assert (a["minimum"], a["maximum"]) == OPTIONAL_ATTR_RANGES[k], k
            else:
                assert a["exclusiveMinimum"] == 0, k
        assert FRAME_DATASET[m] in var["members"]


def test_schema_is_read_from_data_schema():
    assert any(p == REPO / "data_schema" / S.SCHEMA_FILE for p in S.schema_locations())
    on_disk = json.loads((REPO / "data_schema" / S.SCHEMA_FILE).read_text(encoding="utf-8"))
    assert S.load_schema() == on_disk


def test_schema_change_changes_the_validator(tmp_path, monkeypatch):
    """The validator has no format names of its own: edit the schema, the checks follow."""
    s = S.load_schema()
    s["definitions"]["session"]["variants"]["side_rgb"]["attrs"]["exposure_us"] = {
        "type": "number", "required": True}
    s["definitions"]["session"]["variants"]["side_rgb"]["attrs"]["mm_per_px"] = {
        "type": "number", "required": True}
    alt = tmp_path / "alt.json"
    alt.write_text(json.dumps(s))
    path = tmp_path / "side.h5"
    B.mutated("mm_per_px_zero")(path)
    assert validate(path) != []
    monkeypatch.setattr(S, "schema_locations", lambda: [alt])
    S._schema.cache_clear()   # private cache: dropped so the patched location is read
    try:
        assert validate(path) == [Problem(B.SIDE, "missing attribute 'exposure_us': expected a "
                                                  "number")]
    finally:
        S._schema.cache_clear()


@pytest.mark.parametrize("edit, match", [
    (lambda s: s["root"]["members"]["plots"].update(requird=True), "unknown keys"),
    (lambda s: s["definitions"]["session"]["members"]["plot_index"].update(dtype="int9"), "dtype"),
    (lambda s: s["definitions"]["session"]["members"]["timestamp_s"].update(shape=["Q"]),
     "undeclared dimension 'Q'"),
    (lambda s: s["definitions"]["session"]["members"]["plot_index"]["values"].update(
        maximum="X-1"), "bad bound"),
    (lambda s: s["root"]["attrs"]["format"].update(type="str"), "type must be"),
    (lambda s: s["root"]["members"]["sessions"].update(each_group="sesion"), "undefined"),
])
def test_schema_loader_rejects_typos(tmp_path, edit, match):
    s = S.load_schema()
    edit(s)
    with pytest.raises(ValueError, match=match):
        S._check_schema(s, tmp_path / "x.json")   # private: the loader's checker is the unit


def test_missing_schema_file_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(S, "schema_locations", lambda: [tmp_path / "nope" / S.SCHEMA_FILE])
    S._schema.cache_clear()
    try:
        with pytest.raises(CropHeightError, match="season schema season_v1.json not found"):
            validate(tmp_path / "x.h5")
    finally:
        S._schema.cache_clear()


def test_readme_example_writes_a_valid_file(tmp_path, monkeypatch):
    text = (REPO / "data_schema" / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1
    script = tmp_path / "example.py"
    script.write_text(blocks[0])
    monkeypatch.chdir(tmp_path)
    runpy.run_path(str(script))
    assert validate(tmp_path / "example_season.h5") == []
    with SeasonFile(tmp_path / "example_season.h5") as season:
        assert sorted(season.sessions) == ["2024-06-01_side", "2024-06-02_depth"]
        assert season.plots.plot_id == ["P-001", "P-002", "P-003"]


# ---------------------------------------------------------------- hand-written files

def _compression(name: str) -> dict:
    if name == "none":
        return {}
    if name == "lzf":
        return {"compression": "lzf"}
    if name == "gzip":
        return {"compression": "gzip", "compression_opts": 4, "shuffle": True}
    hdf5plugin = pytest.importorskip("hdf5plugin")
    return dict(hdf5plugin.Zstd(clevel=3))


HAND_SIDE, HAND_DEPTH = "2024-06-01 side, pass 1", "depth_A"


def write_hand_file(path, compression: str):
    """Writes a season file by hand from SEASON_FORMAT.md, with choices the
    package's own writer never makes; returns the frames and plot indices."""
    rng = np.random.default_rng(7)
    side = rng.integers(0, 256, (7, 36, 48, 3), dtype=np.uint8)
    depth = rng.integers(0, 65536, (5, 33, 41), dtype=np.uint16)
    side_pi = np.array([-1, 0, 0, 1, 2, 3, -1], np.int64)
    depth_pi = np.array([3, 2, -1, 1, 0], np.int32)
    comp = _compression(compression)
    with h5py.File(path, "w") as f:
        f.attrs["format"] = np.bytes_(b"cropheight-season")  # fixed-length ASCII
        f.attrs["format_version"] = np.int32(1)
        f.attrs["creator"] = "hand-written test file"
        plots = f.create_group("plots")
        plots["plot_id"] = np.array([b"A-01", b"A-02", b"B-01", b"B-02"])  # fixed-length
        plots.create_dataset("genotype", data=["\u00d6land", "Zhenmai", "\u00d6land", "\u03a8-7"],
                             dtype=h5py.string_dtype("utf-8"))
        plots["block"] = np.array([1, 1, 2, 2], np.int16)
        plots["matrix"] = np.zeros((4, 2))
        f.create_group("calibration_raw").attrs["operator"] = "anon"
        s = f.create_group(f"sessions/{HAND_SIDE}")
        s.attrs["modality"] = np.bytes_(b"side_rgb")
        s.attrs["date"] = "2024-06-01"
        s.attrs["mm_per_px"] = np.float32(0.75)
        s.attrs["ground_row_px"] = np.int64(34)
        s.attrs["weather"] = "overcast"
        s.create_dataset("rgb", data=side, chunks=(3, 12, 16, 3), **comp)
        s.create_dataset("plot_index", data=side_pi, chunks=(4,), **comp)
        s.create_dataset("timestamp_s", data=1.7e9 + np.arange(7.0))
        s.create_group("notes")
        d = f.create_group(f"sessions/{HAND_DEPTH}")
        d.attrs.update(modality="depth", date="2024-06-02", depth_scale_m=0.00025,
                       fy=np.float32(381.5), cx=np.int16(20), cy=20.5, camera_pitch_deg=0.0,
                       mast_height_m=np.float64(1.25))
        d.attrs["fx"] = np.array([380.25])  # a single-element array, as some tools write
        d.create_dataset("depth", data=depth, chunks=(2, 33, 41), **comp)
        d.create_dataset("plot_index", data=depth_pi)
        f["sessions"].attrs["comment"] = "two passes"
    return {HAND_SIDE: (side, side_pi), HAND_DEPTH: (depth, depth_pi)}


@pytest.mark.parametrize("compression", ["none", "lzf", "gzip", "zstd"])
def test_hand_written_file_validates_and_reads(tmp_path, compression):
    path = tmp_path / "hand.h5"
    expected = write_hand_file(path, compression)
    assert validate(path) == []
    with SeasonFile(path) as season:
        assert season.plots.plot_id == ["A-01", "A-02", "B-01", "B-02"]
        assert season.plots.genotype == ["\u00d6land", "Zhenmai", "\u00d6land", "\u03a8-7"]
        assert sorted(season.plots.extra) == ["block"]
        np.testing.assert_array_equal(season.plots.extra["block"], [1, 1, 2, 2])
        assert sorted(season.sessions) == sorted(expected)
        side, depth = season.sessions[HAND_SIDE], season.sessions[HAND_DEPTH]
        assert (side.modality, side.date, side.frame_shape) == ("side_rgb", "2024-06-01",
                                                                (36, 48, 3))
        assert side.calibration == {"mm_per_px": 0.75, "ground_row_px": 34.0}
        assert depth.calibration == {"depth_scale_m": 0.00025, "fx": 380.25, "fy": 381.5,
                                     "cx": 20.0, "cy": 20.5, "camera_pitch_deg": 0.0,
                                     "mast_height_m": 1.25}
        np.testing.assert_array_equal(side.timestamp_s, 1.7e9 + np.arange(7.0))
        assert depth.timestamp_s is None and not depth.has_truth


@pytest.mark.parametrize("prefetch", [0, 2])
@pytest.mark.parametrize("session", [HAND_SIDE, HAND_DEPTH])
def test_iter_batches_returns_exact_frames_with_padding(tmp_path, session, prefetch):
    path = tmp_path / "hand.h5"
    frames, pidx = write_hand_file(path, "gzip")[session]
    n = len(frames)
    with SeasonFile(path) as season:
        sess = season.sessions[session]
        assert sess.n_frames == n
        for bs in (1, 3, n + 2):
            batches = list(sess.iter_batches(bs, prefetch=prefetch))
            assert [b.start for b in batches] == list(range(0, n, bs))
            for b in batches:
                count = min(bs, n - b.start)
                assert b.count == count
                assert b.frames.shape == (bs,) + frames.shape[1:]
                assert b.frames.dtype == frames.dtype
                assert b.valid.dtype == np.bool_ and b.plot_index.dtype == np.int32
                np.testing.assert_array_equal(b.valid, np.arange(bs) < count)
                np.testing.assert_array_equal(b.frames[:count], frames[b.start:b.start + count])
                assert not b.frames[count:].any()
                np.testing.assert_array_equal(b.plot_index[:count],
                                              pidx[b.start:b.start + count])
                assert (b.plot_index[count:] == -1).all()
            got = np.concatenate([b.frames[:b.count] for b in batches])
            np.testing.assert_array_equal(got, frames)
