"""Tests of cropheight_jax.io.ingest: sensor recordings -> season sessions.

Inputs are small arrays written here with OpenCV (16-bit PNG depth, PNG/JPEG
images, MJPG / FFV1 AVI video), so every expected value is known exactly:

| what | expected |
| --- | --- |
| depth PNG -> season | identical uint16 frames, attrs from intrinsics.json |
| PNG side images, FFV1 video (lossless) | identical RGB frames |
| MJPG video (lossy) | mean abs pixel diff < MJPG_MEAN_ABS_TOL on smooth frames |
| plot ranges / timestamps | plot_index equal to the hand-computed one |
| failed ingest | season file byte-identical, no temporary or lock file left |
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import threading

import cv2
import h5py
import numpy as np
import pytest

from cropheight_jax.io import ingest as ing
from cropheight_jax.errors import CropHeightError
from cropheight_jax.io.season import SeasonFile
from cropheight_jax.io.season_writer import STR

#: MJPG at OpenCV's default quality on smooth 8-bit frames: measured mean
#: absolute error 1.6-1.8 grey levels (chroma subsampling and DCT quantisation);
#: a swapped channel order or a wrong frame gives > 40 on these frames.
MJPG_MEAN_ABS_TOL = 3.0

DEPTH_HW = (32, 40)
SIDE_HW = (40, 48)
INTR = {"width": DEPTH_HW[1], "height": DEPTH_HW[0], "fx": 30.5, "fy": 31.0, "ppx": 15.25,
        "ppy": 11.75, "model": "brown_conrady", "coeffs": [0.0, 0.0, 0.0, 0.0, 0.0],
        "depth_scale": 0.001}


# ----------------------------------------------------------------------------- helpers
def depth_frames(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.integers(0, 65536, (n,) + DEPTH_HW, dtype=np.uint16)
    d[0, 0, :3] = (0, 1, 65535)  # extremes survive
    return d


def write_depth_dir(path, frames, intr=INTR, names=None):
    os.makedirs(path, exist_ok=True)
    names = names or [f"depth_{i}.png" for i in range(len(frames))]
    for n, fr in zip(names, frames):
        assert cv2.imwrite(os.path.join(path, n), fr)
    if intr is not None:
        with open(os.path.join(path, "intrinsics.json"), "w") as fh:
            json.dump(intr, fh)
    return str(path)


def side_frames(n: int, hw=SIDE_HW, seed: int = 0) -> np.ndarray:
    """Smooth RGB frames (gradients and a soft moving band): codec friendly,
    every frame distinct, R and B far apart."""
    rng = np.random.default_rng(seed)
    h, w = hw
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    out = np.empty((n, h, w, 3), np.uint8)
    for i in range(n):
        band = 1.0 / (1.0 + np.exp((yy - (h * 0.3 + i * 0.7)) / 2.0))
        r = 200 - 60 * band + 10 * np.sin(xx / 9.0 + i)
        g = 90 + 80 * band + 0.5 * rng.normal()
        b = 40 + 30 * yy / h
        out[i] = np.clip(np.stack([r, g, b], -1), 0, 255).astype(np.uint8)
    return out


def write_video(path, frames, fourcc="MJPG", fps=10.0) -> bool:
    h, w = frames.shape[1:3]
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    if not wr.isOpened():
        return False
    for fr in frames:
        wr.write(cv2.cvtColor(fr, cv2.COLOR_RGB2BGR))
    wr.release()
    return True


def write_image_dir(path, frames, names=None, ext=".png"):
    os.makedirs(path, exist_ok=True)
    names = names or [f"img{i}{ext}" for i in range(len(frames))]
    for n, fr in zip(names, frames):
        assert cv2.imwrite(os.path.join(path, n), cv2.cvtColor(fr, cv2.COLOR_RGB2BGR))
    return str(path)


def write_csv(path, header, rows):
    with open(path, "w") as fh:
        fh.write(",".join(header) + "\n")
        for r in rows:
            fh.write(",".join(str(v) for v in r) + "\n")
    return str(path)


def sha(path) -> str:
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def depth_source(d, **kw):
    return ing.DepthPngSource(d, pitch_deg=kw.pop("pitch_deg", 35.0),
                              mast_height_m=kw.pop("mast_height_m", 1.8), **kw)


SIDE_CAL = {"mm_per_px": 2.5, "ground_row_px": 30.0}


def h5_content(h5, path):
    """{object path: (attrs, data)} of everything under ``path``."""
    out = {}

    def visit(name, obj):
        attrs = {k: np.asarray(v).tolist() for k, v in obj.attrs.items()}
        data = obj[()] if isinstance(obj, h5py.Dataset) else None
        out[name] = (attrs, None if data is None else np.asarray(data).tolist())
    h5[path].visititems(visit)
    out[path] = ({k: np.asarray(v).tolist() for k, v in h5[path].attrs.items()}, None)
    return out


def leftovers(directory, keep):
    return sorted(set(os.listdir(directory)) - set(keep))


# ----------------------------------------------------------------------------- units
def test_natural_key_orders_numbers_numerically():
    names = ["img10.png", "img2.png", "img1.png", "Img3.png", "a.png"]
    assert sorted(names, key=ing.natural_key) == ["a.png", "img1.png", "img2.png", "Img3.png",
                                                  "img10.png"]


def test_depth_png_round_trip_is_exact(tmp_path):
    frames = depth_frames(12)
    # natural order differs from lexicographic order here (d2 < d10)
    d = write_depth_dir(tmp_path / "png", frames, names=[f"d{i}.png" for i in range(12)])
    out = tmp_path / "field.h5"
    res = ing.ingest_session(out, depth_source(d), session="dep", date="2024-06-03",
                             plots=ing.PlotAssignment.constant("P1", "G1"), progress=False)
    assert res.created and res.n_frames == 12 and res.new_plots == ["P1"]
    with SeasonFile(out) as sf:
        s = sf.sessions["dep"]
        np.testing.assert_array_equal(s.read(0, 12), frames)
        assert s.modality == "depth" and s.date == "2024-06-03"
        assert s.calibration == {"depth_scale_m": 0.001, "fx": 30.5, "fy": 31.0, "cx": 15.25,
                                 "cy": 11.75, "camera_pitch_deg": 35.0, "mast_height_m": 1.8}
        np.testing.assert_array_equal(s.plot_index, np.zeros(12, np.int32))
        assert s.timestamp_s is None
        assert sf.plots.plot_id == ["P1"] and sf.plots.genotype == ["G1"]
        ds = s.dataset
        assert ds.chunks == (1,) + DEPTH_HW and ds.compression == "lzf"
        assert ds.maxshape == (None,) + DEPTH_HW
        assert s.group.attrs["distortion_model"] == "brown_conrady"
        assert s.group.attrs["frame_stride"] == 1


@pytest.mark.parametrize("attr,value", [("row_distance_m", 1.35), ("plant_spacing_m", 0.11)])
def test_optional_depth_attribute_is_written_only_when_given(tmp_path, attr, value):
    d = write_depth_dir(tmp_path / "png", depth_frames(2))
    out = tmp_path / "field.h5"
    ing.ingest_session(out, depth_source(d, **{attr: value}), session="with",
                       date="2024-06-03", plots=ing.PlotAssignment.constant("P1"), progress=False)
    ing.ingest_session(out, depth_source(d), session="without", date="2024-06-03",
                       plots=ing.PlotAssignment.constant("P1"), progress=False)
    with SeasonFile(out) as sf:
        w, wo = sf.sessions["with"], sf.sessions["without"]
        assert w.group.attrs[attr] == value and getattr(w, attr) == value
        assert attr not in wo.group.attrs and getattr(wo, attr) is None
        assert attr not in w.calibration  # the required set is unchanged
        assert w.calibration == wo.calibration
        assert set(w.optional_attrs) == {attr}  # the other optional attribute stays out


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), "x", True])
@pytest.mark.parametrize("attr", ["row_distance_m", "plant_spacing_m"])
def test_optional_depth_source_argument_is_checked(tmp_path, bad, attr):
    d = write_depth_dir(tmp_path / "png", depth_frames(1))
    flag = "--" + attr.replace("_", "-")
    with pytest.raises(ing.ConfigError, match=f"{flag} must be a finite number > 0"):
        depth_source(d, **{attr: bad})


def _ingest_with_and_without(tmp_path, **given):
    """A two-frame PNG session ingested twice into one file: ``with`` the source arguments
    ``given``, ``without`` them. Returns the file's path."""
    d = write_depth_dir(tmp_path / "png", depth_frames(2))
    out = tmp_path / "field.h5"
    for session, kw in (("with", given), ("without", {})):
        ing.ingest_session(out, depth_source(d, **kw), session=session, date="2024-06-03",
                           plots=ing.PlotAssignment.constant("P1"), progress=False)
    return out


def test_roll_is_written_as_a_calibration_attribute_only_when_given(tmp_path):
    out = _ingest_with_and_without(tmp_path, roll_deg="-2.5")
    with SeasonFile(out) as sf:
        w, wo = sf.sessions["with"], sf.sessions["without"]
        assert w.group.attrs["camera_roll_deg"] == -2.5 and w.camera_roll_deg == -2.5
        assert w.calibration["camera_roll_deg"] == -2.5       # the depth method reads it
        assert "camera_roll_deg" not in wo.group.attrs and wo.camera_roll_deg is None
        assert "camera_roll_deg" not in wo.calibration


@pytest.mark.parametrize("bad", [46.0, -90, float("nan"), float("inf"), "x", True])
def test_roll_argument_is_checked(tmp_path, bad):
    d = write_depth_dir(tmp_path / "png", depth_frames(1))
    with pytest.raises(ing.ConfigError, match=r"--roll-deg must be a finite number in \[-45, 45\]"):
        depth_source(d, roll_deg=bad)


def test_edge_fattening_is_written_as_an_integer_only_when_given(tmp_path):
    out = _ingest_with_and_without(tmp_path, edge_fattening_px=" 3")
    with SeasonFile(out) as sf:
        w, wo = sf.sessions["with"], sf.sessions["without"]
        a = w.group.attrs["edge_fattening_px"]
        assert a == 3 and np.asarray(a).dtype.kind == "i" and w.edge_fattening_px == 3
        assert "edge_fattening_px" not in w.calibration      # not a calibration value
        assert "edge_fattening_px" not in wo.group.attrs and wo.edge_fattening_px is None
    from cropheight_jax.io.schema import validate
    assert validate(out) == []


@pytest.mark.parametrize("bad", [-1, 17, 2.5, "2.5", float("nan"), "x", "", True])
def test_edge_fattening_argument_is_checked(tmp_path, bad):
    d = write_depth_dir(tmp_path / "png", depth_frames(1))
    with pytest.raises(ing.ConfigError,
                       match=r"--edge-fattening-px must be an integer in \[0, 16\]"):
        depth_source(d, edge_fattening_px=bad)


def test_depth_png_every_and_intrinsics_elsewhere(tmp_path):
    frames = depth_frames(7, seed=1)
    d = write_depth_dir(tmp_path / "png", frames, intr=None)
    intr = tmp_path / "cam.json"
    intr.write_text(json.dumps(INTR))
    out = tmp_path / "f.h5"
    ing.ingest_session(out, depth_source(d, intrinsics=str(intr), every=3), session="s",
                       date="2024-06-03", plots=ing.PlotAssignment.constant("A"),
                       progress=False)
    with SeasonFile(out) as sf:
        np.testing.assert_array_equal(sf.sessions["s"].read(0, 10), frames[::3])


def test_side_images_exact_and_natural_order(tmp_path):
    frames = side_frames(11)
    d = write_image_dir(tmp_path / "img", frames)
    out = tmp_path / "f.h5"
    res = ing.ingest_session(out, ing.SideImagesSource(d, calibration=SIDE_CAL),
                             session="side", date="2024-06-03",
                             plots=ing.PlotAssignment.constant("A"), progress=False)
    assert res.frame_shape == SIDE_HW + (3,)
    with SeasonFile(out) as sf:
        s = sf.sessions["side"]
        np.testing.assert_array_equal(s.read(0, 11), frames)
        assert s.calibration == SIDE_CAL
        assert s.dataset.chunks == (1,) + SIDE_HW + (3,)


def test_side_jpeg_images_are_read(tmp_path):
    frames = side_frames(3)
    d = write_image_dir(tmp_path / "img", frames, ext=".jpg")
    out = tmp_path / "f.h5"
    ing.ingest_session(out, ing.SideImagesSource(d, calibration=SIDE_CAL), session="s",
                       date="2024-06-03", plots=ing.PlotAssignment.constant("A"),
                       progress=False)
    with SeasonFile(out) as sf:
        got = sf.sessions["s"].read(0, 3).astype(np.float64)
    assert np.abs(got - frames).mean() < MJPG_MEAN_ABS_TOL


@pytest.mark.parametrize("every", [1, 3])
def test_mjpg_video_close_to_frames_with_timestamps(tmp_path, every):
    frames = side_frames(20)
    v = tmp_path / "side.avi"
    assert write_video(v, frames, "MJPG", fps=10.0)
    out = tmp_path / "f.h5"
    res = ing.ingest_session(out, ing.SideVideoSource(str(v), calibration=SIDE_CAL,
                                                      every=every),
                             session="v", date="2024-06-03",
                             plots=ing.PlotAssignment.constant("A"), progress=False)
    want = frames[::every]
    assert res.n_frames == len(want)
    with SeasonFile(out) as sf:
        s = sf.sessions["v"]
        got = s.read(0, s.n_frames).astype(np.float64)
        per_frame = np.abs(got - want).mean(axis=(1, 2, 3))
        assert per_frame.max() < MJPG_MEAN_ABS_TOL, per_frame
        # BGR -> RGB: swapping R and B would be far off
        assert np.abs(got[..., ::-1] - want).mean() > 10 * MJPG_MEAN_ABS_TOL
        np.testing.assert_allclose(s.timestamp_s, np.arange(0, 20, every) / 10.0, atol=1e-9)


def test_lossless_video_is_exact(tmp_path):
    frames = side_frames(9)
    v = tmp_path / "side_ffv1.avi"
    if not write_video(v, frames, "FFV1"):
        pytest.skip("this OpenCV build has no FFV1 encoder")
    out = tmp_path / "f.h5"
    ing.ingest_session(out, ing.SideVideoSource(str(v), calibration=SIDE_CAL), session="v",
                       date="2024-06-03", plots=ing.PlotAssignment.constant("A"),
                       progress=False)
    with SeasonFile(out) as sf:
        np.testing.assert_array_equal(sf.sessions["v"].read(0, 9), frames)


def test_long_video_streams_in_chunks(tmp_path, monkeypatch):
    """Frames are written chunk by chunk into a growing dataset."""
    monkeypatch.setattr(ing.writer, "CHUNK_FRAMES", 4)   # the writer module reads it
    frames = side_frames(10)
    v = tmp_path / "side_ffv1.avi"
    if not write_video(v, frames, "FFV1"):
        pytest.skip("this OpenCV build has no FFV1 encoder")
    sizes = []
    real = h5py.Dataset.resize

    def spy(self, size, axis=None):
        sizes.append(size)
        return real(self, size, axis)
    monkeypatch.setattr(h5py.Dataset, "resize", spy)
    ing.ingest_session(tmp_path / "f.h5", ing.SideVideoSource(str(v), calibration=SIDE_CAL),
                       session="v", date="2024-06-03", plots=ing.PlotAssignment.constant("A"),
                       progress=False)
    assert sizes == [4, 8, 10]
    with SeasonFile(tmp_path / "f.h5") as sf:
        np.testing.assert_array_equal(sf.sessions["v"].read(0, 10), frames)


# ----------------------------------------------------------------------------- plots
def test_plots_csv_frame_ranges(tmp_path):
    d = write_depth_dir(tmp_path / "png", depth_frames(12))
    csvp = write_csv(tmp_path / "plots.csv", ["plot_id", "genotype", "frame_start", "frame_end"],
                     [["P1", "G1", 1, 3], ["P2", "G2", 4, 4], ["P1", "", 8, 10]])
    out = tmp_path / "f.h5"
    res = ing.ingest_session(out, depth_source(d), session="s", date="2024-06-03",
                             plots=ing.read_plots_csv(csvp), progress=False)
    assert res.new_plots == ["P1", "P2"] and res.frames_without_plot == 5
    with SeasonFile(out) as sf:
        np.testing.assert_array_equal(sf.sessions["s"].plot_index,
                                      [-1, 0, 0, 0, 1, -1, -1, -1, 0, 0, 0, -1])
        assert sf.plots.plot_id == ["P1", "P2"] and sf.plots.genotype == ["G1", "G2"]


def test_plots_csv_frame_ranges_count_kept_frames(tmp_path):
    d = write_depth_dir(tmp_path / "png", depth_frames(12))
    csvp = write_csv(tmp_path / "plots.csv", ["plot_id", "frame_start", "frame_end"],
                     [["A", 0, 1], ["B", 3, 3]])
    out = tmp_path / "f.h5"
    ing.ingest_session(out, depth_source(d, every=3), session="s", date="2024-06-03",
                       plots=ing.read_plots_csv(csvp), progress=False)
    with SeasonFile(out) as sf:
        np.testing.assert_array_equal(sf.sessions["s"].plot_index, [0, 0, -1, 1])
        assert sf.plots.genotype is None


def test_plots_csv_time_ranges_on_video(tmp_path):
    frames = side_frames(20)
    v = tmp_path / "side.avi"
    assert write_video(v, frames, "MJPG", fps=10.0)  # frame i at i/10 s
    csvp = write_csv(tmp_path / "plots.csv", ["plot_id", "t_start_s", "t_end_s"],
                     [["A", 0.25, 0.8], ["B", 0.8, 1.05], ["C", 1.5, 9.0]])
    out = tmp_path / "f.h5"
    ing.ingest_session(out, ing.SideVideoSource(str(v), calibration=SIDE_CAL), session="v",
                       date="2024-06-03", plots=ing.read_plots_csv(csvp), progress=False)
    t = np.arange(20) / 10.0
    want = np.full(20, -1)
    want[(t >= 0.25) & (t < 0.8)] = 0
    want[(t >= 0.8) & (t < 1.05)] = 1
    want[t >= 1.5] = 2
    with SeasonFile(out) as sf:
        np.testing.assert_array_equal(sf.sessions["v"].plot_index, want)


@pytest.mark.parametrize("with_file_column", [False, True])
def test_timestamps_csv_for_images(tmp_path, with_file_column):
    frames = side_frames(6)
    names = [f"img{i}.png" for i in range(6)]
    d = write_image_dir(tmp_path / "img", frames, names=names)
    times = [100.0, 100.5, 101.0, 101.5, 102.0, 102.5]
    if with_file_column:  # rows in another order, matched by name
        ts = write_csv(tmp_path / "ts.csv", ["file", "timestamp_s"],
                       [[n, t] for n, t in reversed(list(zip(names, times)))])
    else:
        ts = write_csv(tmp_path / "ts.csv", ["timestamp_s"], [[t] for t in times])
    csvp = write_csv(tmp_path / "plots.csv", ["plot_id", "t_start_s", "t_end_s"],
                     [["X", 100.5, 101.5], ["Y", 102.0, 103.0]])
    out = tmp_path / "f.h5"
    ing.ingest_session(out, ing.SideImagesSource(d, calibration=SIDE_CAL, every=2,
                                                 timestamps=ts),
                       session="s", date="2024-06-03", plots=ing.read_plots_csv(csvp),
                       progress=False)
    with SeasonFile(out) as sf:
        s = sf.sessions["s"]
        np.testing.assert_array_equal(s.timestamp_s, times[::2])  # 100, 101, 102
        np.testing.assert_array_equal(s.plot_index, [-1, 0, 1])


def test_second_session_reuses_and_appends_plots(tmp_path):
    out = tmp_path / "f.h5"
    d1 = write_depth_dir(tmp_path / "a", depth_frames(4, seed=1))
    csv1 = write_csv(tmp_path / "p1.csv", ["plot_id", "genotype", "frame_start", "frame_end"],
                     [["P1", "G1", 0, 1], ["P2", "", 2, 3]])
    ing.ingest_session(out, depth_source(d1), session="s1", date="2024-06-03",
                       plots=ing.read_plots_csv(csv1), progress=False)
    # an extra /plots column written by another tool must follow the new rows
    with h5py.File(out, "r+") as f:
        f["plots"].create_dataset("block", data=np.array([1, 2], np.int32))
        f["plots"].create_dataset("note", data=np.array(["x", "y"], object), dtype=STR)
    with h5py.File(out, "r") as f:
        before = h5_content(f, "sessions/s1")
    d2 = write_depth_dir(tmp_path / "b", depth_frames(5, seed=2))
    csv2 = write_csv(tmp_path / "p2.csv", ["plot_id", "genotype", "frame_start", "frame_end"],
                     [["P3", "G3", 0, 1], ["P2", "G2", 2, 2], ["P1", "G1", 3, 4]])
    res = ing.ingest_session(out, depth_source(d2), session="s2", date="2024-06-10",
                             plots=ing.read_plots_csv(csv2), progress=False)
    assert res.new_plots == ["P3"] and not res.created
    with h5py.File(out, "r") as f:
        assert h5_content(f, "sessions/s1") == before
    with SeasonFile(out) as sf:
        assert sf.plots.plot_id == ["P1", "P2", "P3"]
        assert sf.plots.genotype == ["G1", "G2", "G3"]  # empty genotype filled in
        np.testing.assert_array_equal(sf.plots.extra["block"], [1.0, 2.0, np.nan])
        assert list(sf.plots.extra["note"]) == ["x", "y", ""]
        np.testing.assert_array_equal(sf.sessions["s2"].plot_index, [2, 2, 1, 0, 0])
        np.testing.assert_array_equal(sf.sessions["s1"].plot_index, [0, 0, 1, 1])


def test_genotype_conflict_is_refused(tmp_path):
    out = tmp_path / "f.h5"
    d = write_depth_dir(tmp_path / "a", depth_frames(3))
    ing.ingest_session(out, depth_source(d), session="s1", date="2024-06-03",
                       plots=ing.PlotAssignment.constant("P1", "G1"), progress=False)
    h = sha(out)
    with pytest.raises(CropHeightError, match="genotype 'G1' in the season file but 'G9'"):
        ing.ingest_session(out, depth_source(d), session="s2", date="2024-06-03",
                           plots=ing.PlotAssignment.constant("P1", "G9"), progress=False)
    assert sha(out) == h


@pytest.mark.parametrize("rows,match", [
    ([["A", 0, 5], ["B", 5, 8]], "overlap"),
    ([["A", 3, 1]], "frame_start <= frame_end"),
    ([["", 0, 1]], "empty plot_id"),
    ([["A", "x", 1]], "must be integers"),
])
def test_plots_csv_errors(tmp_path, rows, match):
    p = write_csv(tmp_path / "plots.csv", ["plot_id", "frame_start", "frame_end"], rows)
    with pytest.raises(CropHeightError, match=match) as e:
        ing.read_plots_csv(p)
    assert str(p) in str(e.value)


def test_plots_csv_needs_one_range_kind(tmp_path):
    p = write_csv(tmp_path / "plots.csv", ["plot_id", "frame_start", "frame_end", "t_start_s",
                                           "t_end_s"], [["A", 0, 1, 0, 1]])
    with pytest.raises(CropHeightError, match="exactly one pair"):
        ing.read_plots_csv(p)


def test_range_matching_no_frame_is_refused(tmp_path):
    d = write_depth_dir(tmp_path / "png", depth_frames(4))
    p = write_csv(tmp_path / "plots.csv", ["plot_id", "frame_start", "frame_end"],
                  [["A", 0, 1], ["B", 10, 12]])
    with pytest.raises(CropHeightError, match="line 3: plot 'B' frames 10..12 matches no"):
        ing.ingest_session(tmp_path / "f.h5", depth_source(d), session="s", date="2024-06-03",
                           plots=ing.read_plots_csv(p), progress=False)
    assert not (tmp_path / "f.h5").exists()
    assert leftovers(tmp_path, ["png", "plots.csv"]) == []


def test_time_ranges_need_timestamps(tmp_path):
    d = write_depth_dir(tmp_path / "png", depth_frames(4))
    p = write_csv(tmp_path / "plots.csv", ["plot_id", "t_start_s", "t_end_s"], [["A", 0, 1]])
    with pytest.raises(CropHeightError, match="--timestamps"):
        ing.ingest_session(tmp_path / "f.h5", depth_source(d), session="s", date="2024-06-03",
                           plots=ing.read_plots_csv(p), progress=False)


# ----------------------------------------------------------------------------- atomicity
def test_failed_ingest_leaves_existing_file_byte_identical(tmp_path):
    out = tmp_path / "f.h5"
    d1 = write_depth_dir(tmp_path / "a", depth_frames(3))
    ing.ingest_session(out, depth_source(d1), session="s1", date="2024-06-03",
                       plots=ing.PlotAssignment.constant("P1"), progress=False)
    h = sha(out)
    frames = side_frames(8)
    d = write_image_dir(tmp_path / "img", frames)
    # frame 5 of another size: found midway, after frames were written
    cv2.imwrite(str(tmp_path / "img" / "img5.png"), np.zeros((16, 16, 3), np.uint8))
    with pytest.raises(CropHeightError, match=r"img5\.png.*frame size 16x16x3 differs"):
        ing.ingest_session(out, ing.SideImagesSource(d, calibration=SIDE_CAL), session="s2",
                           date="2024-06-03", plots=ing.PlotAssignment.constant("P9"),
                           progress=False)
    assert sha(out) == h
    assert leftovers(tmp_path, ["f.h5", "a", "img"]) == []


def test_interrupted_ingest_leaves_file_unchanged(tmp_path, monkeypatch):
    out = tmp_path / "f.h5"
    d = write_depth_dir(tmp_path / "a", depth_frames(6))
    ing.ingest_session(out, depth_source(d), session="s1", date="2024-06-03",
                       plots=ing.PlotAssignment.constant("P1"), progress=False)
    h = sha(out)
    src = depth_source(d)
    real = src._read   # private: the fault is injected into the per-frame read
    calls = []

    def boom(path):
        calls.append(path)
        if len(calls) == 4:  # probe + 3 frames, then Ctrl-C
            raise KeyboardInterrupt
        return real(path)
    monkeypatch.setattr(src, "_read", boom)
    with pytest.raises(KeyboardInterrupt):
        ing.ingest_session(out, src, session="s2", date="2024-06-03",
                           plots=ing.PlotAssignment.constant("P2"), progress=False)
    assert sha(out) == h
    assert leftovers(tmp_path, ["f.h5", "a"]) == []


def test_invalid_result_is_refused(tmp_path, monkeypatch):
    """If validation reports a problem, nothing is replaced."""
    from cropheight_jax.io import schema
    if not hasattr(schema, "validate"):
        pytest.skip("cropheight_jax.io.schema.validate not available yet")
    out = tmp_path / "f.h5"
    d = write_depth_dir(tmp_path / "a", depth_frames(3))
    ing.ingest_session(out, depth_source(d), session="s1", date="2024-06-03",
                       plots=ing.PlotAssignment.constant("P1"), progress=False)
    h = sha(out)
    real = ing.writer._write_session   # private: the fault is injected after the session is written

    def corrupt(f, *a, **k):
        res = real(f, *a, **k)
        f["sessions/s2"].attrs["date"] = "not a date"
        return res
    monkeypatch.setattr(ing.writer, "_write_session", corrupt)
    with pytest.raises(CropHeightError, match="ingest refused"):
        ing.ingest_session(out, depth_source(d), session="s2", date="2024-06-03",
                           plots=ing.PlotAssignment.constant("P1"), progress=False)
    assert sha(out) == h
    assert leftovers(tmp_path, ["f.h5", "a"]) == []


def test_symlinked_file_is_updated_in_place_of_its_target(tmp_path):
    real_dir = tmp_path / "store"
    real_dir.mkdir()
    link = tmp_path / "field.h5"
    link.symlink_to(real_dir / "field.h5")  # dangling: the first ingest creates the target
    d = write_depth_dir(tmp_path / "png", depth_frames(3))
    for name in ("s1", "s2"):
        ing.ingest_session(link, depth_source(d), session=name, date="2024-06-03",
                           plots=ing.PlotAssignment.constant("P1"), progress=False)
    assert link.is_symlink()
    with SeasonFile(real_dir / "field.h5") as sf:
        assert sorted(sf.sessions) == ["s1", "s2"]
    assert leftovers(real_dir, ["field.h5"]) == []


def test_concurrent_ingests_keep_both_sessions(tmp_path):
    """Two ingests into the same (new) file queue on the lock: none is lost."""
    out = tmp_path / "f.h5"
    dirs = [write_depth_dir(tmp_path / f"d{i}", depth_frames(6, seed=i)) for i in range(2)]
    errors = []

    def work(i):
        try:
            ing.ingest_session(out, depth_source(dirs[i]), session=f"s{i}", date="2024-06-03",
                               plots=ing.PlotAssignment.constant(f"P{i}"), progress=False)
        except BaseException as e:  # pragma: no cover - reported below
            errors.append(e)
    ts = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert errors == []
    with SeasonFile(out) as sf:
        assert sorted(sf.sessions) == ["s0", "s1"]
        assert sorted(sf.plots.plot_id) == ["P0", "P1"]
        for i in range(2):
            s = sf.sessions[f"s{i}"]
            np.testing.assert_array_equal(s.read(0, 6), depth_frames(6, seed=i))
            assert sf.plots.plot_id[s.plot_index[0]] == f"P{i}"
    assert leftovers(tmp_path, ["f.h5", "d0", "d1"]) == []


# ----------------------------------------------------------------------------- CLI
def run_cli(argv, capsys):
    rc = ing.ingest_main([str(a) for a in argv])
    return rc, capsys.readouterr().err if capsys is not None else ""


def test_cli_side_video_with_calibration_json_then_depth(tmp_path, capsys):
    v = tmp_path / "side.avi"
    assert write_video(v, side_frames(6), "MJPG")
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"mm_per_px": 1.25, "ground_row_px": 31.5, "note": "x"}))
    out = tmp_path / "f.h5"
    rc, err = run_cli([out, "--session", "v1", "--date", "2024-07-01", "--side-video", v,
                       "--calibration", cal, "--plot", "P1", "--genotype", "G1", "--quiet"],
                      capsys)
    assert rc == 0 and err == ""
    d = write_depth_dir(tmp_path / "png", depth_frames(3))
    rc, err = run_cli([out, "--session", "d1", "--date", "2024-07-01", "--depth-png", d,
                       "--pitch-deg", "40", "--mast-height-m", "2.1", "--plot", "P1"], capsys)
    assert rc == 0 and "added session 'd1'" in err
    with SeasonFile(out) as sf:
        assert sf.sessions["v1"].calibration == {"mm_per_px": 1.25, "ground_row_px": 31.5}
        assert sf.sessions["d1"].calibration["camera_pitch_deg"] == 40.0
        assert sf.sessions["d1"].row_distance_m is None
        assert sf.plots.plot_id == ["P1"]


def test_cli_row_distance_and_plant_spacing_are_written(tmp_path, capsys):
    d = write_depth_dir(tmp_path / "png", depth_frames(2))
    out = tmp_path / "f.h5"
    rc, err = run_cli([out, "--session", "d1", "--date", "2024-07-01", "--depth-png", d,
                       "--pitch-deg", "40", "--mast-height-m", "2.1", "--row-distance-m", "1.2",
                       "--plant-spacing-m", " 0.095", "--plot", "P1", "--quiet"], capsys)
    assert rc == 0 and err == ""
    with SeasonFile(out) as sf:
        s = sf.sessions["d1"]
        assert s.row_distance_m == 1.2 and s.group.attrs["row_distance_m"] == 1.2
        assert s.plant_spacing_m == 0.095 and s.group.attrs["plant_spacing_m"] == 0.095
    from cropheight_jax.io.schema import validate
    assert validate(out) == []
    helptext = ing.build_ingest_parser().format_help()
    assert "--row-distance-m" in helptext and "--plant-spacing-m" in helptext


#: the optional depth flags and what their error line says is expected
OPTIONAL_DEPTH_FLAGS = {
    "--row-distance-m": "metres, horizontally from the camera to the measured row",
    "--plant-spacing-m": "metres between plants along the row, the seeding distance"}


@pytest.mark.parametrize("bad", ["0", "-1.2", "nan", "inf", "-inf", "1.2m", ""])
@pytest.mark.parametrize("flag", sorted(OPTIONAL_DEPTH_FLAGS))
def test_cli_bad_optional_depth_flag_is_refused_and_nothing_written(tmp_path, capsys, bad,
                                                                    flag):
    d = write_depth_dir(tmp_path / "png", depth_frames(2))
    out = tmp_path / "f.h5"
    argv = [out, "--session", "d1", "--date", "2024-07-01", "--depth-png", d, "--pitch-deg",
            "40", "--mast-height-m", "2.1", f"{flag}={bad}", "--plot", "P1"]
    rc, err = run_cli(argv, capsys)
    assert rc == 2
    assert err.strip().splitlines() == [
        f"error: {flag} must be a finite number > 0 ({OPTIONAL_DEPTH_FLAGS[flag]}), "
        f"got {bad!r}"]
    assert sorted(os.listdir(tmp_path)) == ["png"]  # no file, no temporary, no lock
    # an existing file is left byte for byte as it was
    assert run_cli([out, "--session", "d0", "--date", "2024-07-01", "--depth-png", d,
                    "--pitch-deg", "40", "--mast-height-m", "2.1", "--plot", "P1", "--quiet"],
                   capsys)[0] == 0
    h = sha(out)
    rc, _ = run_cli(argv, capsys)
    assert rc == 2 and sha(out) == h


def test_scripts_wrapper_runs(tmp_path):
    import subprocess
    d = write_depth_dir(tmp_path / "png", depth_frames(2))
    out = tmp_path / "f.h5"
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    r = subprocess.run([sys.executable, os.path.join(root, "scripts", "ingest.py"), str(out),
                        "--session", "s", "--date", "2024-07-01", "--depth-png", d,
                        "--pitch-deg", "30", "--mast-height-m", "2", "--plot", "A"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, os.path.join(root, "scripts", "ingest.py"), str(out),
                        "--session", "s", "--date", "2024-07-01", "--depth-png", d,
                        "--pitch-deg", "30", "--mast-height-m", "2", "--plot", "A"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"error: {out}: /sessions/s: a session named 's' already exists (choose another "
        f"--session name)"]


def _bad_cases(tmp):
    """(argv, substring of the error line) pairs, inputs built under ``tmp``."""
    out = tmp / "f.h5"
    good = write_depth_dir(tmp / "good", depth_frames(3))
    png8 = tmp / "png8"
    png8.mkdir()
    cv2.imwrite(str(png8 / "a.png"), np.zeros(DEPTH_HW, np.uint8))
    (png8 / "intrinsics.json").write_text(json.dumps(INTR))
    nokeys = write_depth_dir(tmp / "nokeys", depth_frames(2),
                             intr={k: v for k, v in INTR.items() if k != "fy"})
    wrongw = write_depth_dir(tmp / "wrongw", depth_frames(2), intr=dict(INTR, width=48))
    junk = tmp / "junk.avi"
    junk.write_text("not a video")
    empty = tmp / "empty"
    empty.mkdir()
    img = write_image_dir(tmp / "img", side_frames(2))
    badjson = tmp / "bad.json"
    badjson.write_text("{")
    zero_cal = tmp / "zero.json"
    zero_cal.write_text(json.dumps({"mm_per_px": 0, "ground_row_px": 10}))
    base = [out, "--session", "s", "--date", "2024-06-03"]
    dep = ["--pitch-deg", "30", "--mast-height-m", "2", "--plot", "A"]
    side = ["--mm-per-px", "2", "--ground-row-px", "20", "--plot", "A"]
    return [
        (base + ["--depth-png", tmp / "nope"] + dep, f"{tmp / 'nope'}: depth PNG directory "
                                                     f"not found"),
        (base + ["--side-video", tmp / "nope.avi"] + side, f"{tmp / 'nope.avi'}: video not "
                                                           f"found"),
        (base + ["--side-video", junk] + side, f"{junk}: cannot open as a video"),
        (base + ["--depth-png", png8] + dep, f"{png8 / 'a.png'}: expected a 16-bit "
                                             f"single-channel depth PNG, got 8-bit"),
        (base + ["--depth-png", nokeys] + dep, "intrinsics lack 'fy'"),
        (base + ["--depth-png", wrongw] + dep, "is 40x32 (WxH) but"),
        (base + ["--depth-png", empty] + dep, f"{empty}: no depth PNG files"),
        (base + ["--side-images", empty] + side, f"{empty}: no image files"),
        ([out, "--session", "s", "--date", "2024-13-01", "--depth-png", good] + dep,
         "not a valid date"),
        ([out, "--session", "s", "--date", "06/03/2024", "--depth-png", good] + dep,
         "--date must be an ISO date YYYY-MM-DD"),
        ([out, "--session", "a/b", "--date", "2024-06-03", "--depth-png", good] + dep,
         "--session must be a non-empty name without '/'"),
        (base + ["--side-images", img, "--mm-per-px", "-1", "--ground-row-px", "20",
                 "--plot", "A"], "mm_per_px must be positive"),
        (base + ["--side-images", img, "--mm-per-px", "2", "--ground-row-px", "0",
                 "--plot", "A"], "ground_row_px must be positive"),
        (base + ["--side-images", img, "--calibration", zero_cal, "--plot", "A"],
         f"{zero_cal}: mm_per_px must be positive"),
        (base + ["--side-images", img, "--calibration", badjson, "--plot", "A"],
         f"{badjson}: calibration file is not valid JSON"),
        (base + ["--side-images", img, "--ground-row-px", "20", "--plot", "A"],
         "need --mm-per-px"),
        (base + ["--depth-png", good, "--mm-per-px", "2"] + dep,
         "--mm-per-px does not apply to --depth-png"),
        (base + ["--depth-png", good, "--side-images", img] + dep, "exactly one source"),
        (base + ["--depth-png", good, "--mast-height-m", "2", "--plot", "A"],
         "need --pitch-deg"),
        (base + ["--depth-png", good, "--pitch-deg", "30", "--mast-height-m", "0",
                 "--plot", "A"], "--mast-height-m must be positive"),
        (base + ["--depth-png", good, "--pitch-deg", "30", "--mast-height-m", "2"],
         "exactly one of --plots-csv FILE, --plot ID or --plot-map"),
        (base + ["--depth-png", good, "--every", "0"] + dep, "--every must be a positive"),
        (base + ["--depth-png", good, "--plots-csv", tmp / "none.csv", "--pitch-deg", "30",
                 "--mast-height-m", "2"], f"{tmp / 'none.csv'}: plots file not found"),
        (base + ["--side-video", junk, "--timestamps", tmp / "t.csv"] + side,
         "--timestamps applies to --side-images and --depth-png only"),
        (base + ["--side-images", img, "--row-distance-m", "1.2"] + side,
         "--row-distance-m does not apply to --side-images"),
        (base + ["--depth-png", good, "--row-distance-m", "0"] + dep,
         "--row-distance-m must be a finite number > 0"),
        (base + ["--side-video", junk, "--plant-spacing-m", "0.06"] + side,
         "--plant-spacing-m does not apply to --side-video"),
        (base + ["--depth-png", good, "--plant-spacing-m", "-0.06"] + dep,
         "--plant-spacing-m must be a finite number > 0"),
        (base + ["--side-images", img, "--edge-fattening-px", "2"] + side,
         "--edge-fattening-px does not apply to --side-images"),
        (base + ["--depth-png", good, "--edge-fattening-px", "1.5"] + dep,
         "--edge-fattening-px must be an integer in [0, 16]"),
    ]


def test_cli_user_errors_are_one_line(tmp_path, capsys):
    for argv, want in _bad_cases(tmp_path):
        rc, err = run_cli(argv, capsys)
        lines = err.strip().splitlines()
        assert rc == 2, (argv, err)
        assert len(lines) == 1 and lines[0].startswith("error: "), (argv, err)
        assert want in lines[0], (argv, err)
        assert not (tmp_path / "f.h5").exists(), argv
    names = os.listdir(tmp_path)
    assert not [n for n in names if n.endswith(".tmp") or n.endswith("lock")], names


def test_cli_existing_session_and_non_season_file(tmp_path, capsys):
    out = tmp_path / "f.h5"
    d = write_depth_dir(tmp_path / "png", depth_frames(2))
    args = ["--date", "2024-06-03", "--depth-png", d, "--pitch-deg", "30",
            "--mast-height-m", "2", "--plot", "A", "--quiet"]
    assert run_cli([out, "--session", "s"] + args, capsys)[0] == 0
    h = sha(out)
    rc, err = run_cli([out, "--session", "s"] + args, capsys)
    assert rc == 2 and "a session named 's' already exists" in err and sha(out) == h
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["x"] = 1
    rc, err = run_cli([other, "--session", "s"] + args, capsys)
    assert rc == 2 and f"error: {other}: /: missing attribute 'format'" in err


def test_cli_debug_shows_traceback(tmp_path):
    with pytest.raises(CropHeightError):
        ing.ingest_main([str(tmp_path / "f.h5"), "--session", "s", "--date", "bad",
                         "--depth-png", str(tmp_path), "--debug"])


# ----------------------------------------------------------------------------- RealSense
def test_realsense_missing_names_the_extra(tmp_path, monkeypatch, capsys):
    bag = tmp_path / "rec.bag"
    bag.write_bytes(b"")
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails
    rc, err = run_cli([tmp_path / "f.h5", "--session", "s", "--date", "2024-06-03",
                       "--realsense-bag", bag, "--pitch-deg", "30", "--mast-height-m", "2",
                       "--plot", "A"], capsys)
    assert rc == 2
    assert "pyrealsense2" in err and "pip install 'cropheight-jax[realsense]'" in err


class FakeRealSense:
    """The slice of the pyrealsense2 API that RealSenseBagSource uses, playing
    back given frames (lets the reader's logic run without the SDK)."""

    def __init__(self, frames, numbers, stamps_ms):
        self.played = list(zip(frames, numbers, stamps_ms))
        self.stream = type("stream", (), {"depth": "depth"})
        self.opened = []
        fake = self

        class Intr:
            width, height = DEPTH_HW[1], DEPTH_HW[0]
            fx, fy, ppx, ppy = INTR["fx"], INTR["fy"], INTR["ppx"], INTR["ppy"]
            model, coeffs = "distortion.brown_conrady", [0.0] * 5

        class Frame:
            def __init__(self, a, n, t):
                self.a, self.n, self.t = a, n, t

            def __bool__(self):
                return True

            def get_data(self):
                return self.a

            def get_frame_number(self):
                return self.n

            def get_timestamp(self):
                return self.t

        class FrameSet:
            def __init__(self, item):
                self.item = item

            def get_depth_frame(self):
                return Frame(*self.item)

        class Dev:
            def as_playback(self):
                return type("pb", (), {"set_real_time": lambda self, rt: None})()

            def first_depth_sensor(self):
                return type("ds", (), {"get_depth_scale": lambda self: 0.00025})()

        class Profile:
            def get_device(self):
                return Dev()

            def get_stream(self, s):
                assert s == "depth"
                vsp = type("vsp", (), {"get_intrinsics": lambda self: Intr()})()
                return type("sp", (), {"as_video_stream_profile": lambda self: vsp})()

        class config:
            def __init__(self):
                self.path = None

            @staticmethod
            def enable_device_from_file(cfg, path, repeat_playback=True):
                assert repeat_playback is False
                cfg.path = path

            def enable_stream(self, s):
                assert s == "depth"

        class pipeline:
            def start(self, cfg):
                fake.opened.append(cfg.path)
                self.queue = list(fake.played)
                return Profile()

            def try_wait_for_frames(self, timeout_ms):
                if not self.queue:
                    return False, None
                return True, FrameSet(self.queue.pop(0))

            def stop(self):
                pass

        self.config, self.pipeline = config, pipeline


def test_realsense_reader_logic_with_a_fake_sdk(tmp_path, monkeypatch):
    frames = depth_frames(6, seed=4)
    numbers = [10, 11, 11, 12, 13, 14]  # frame 11 handed out twice by the playback
    stamps = [1000.0, 1033.0, 1033.0, 1066.0, 1100.0, 1133.0]
    fake = FakeRealSense(frames, numbers, stamps)
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake)
    bag = tmp_path / "rec.bag"
    bag.write_bytes(b"x")
    out = tmp_path / "f.h5"
    rc, err = run_cli([out, "--session", "s", "--date", "2024-06-03", "--realsense-bag", bag,
                       "--every", "2", "--pitch-deg", "30", "--mast-height-m", "2",
                       "--row-distance-m", "0.9", "--plot", "A", "--quiet"], None)
    assert rc == 0, err
    keep = [0, 1, 3, 4, 5][::2]  # duplicates dropped, then every 2nd
    with SeasonFile(out) as sf:
        s = sf.sessions["s"]
        np.testing.assert_array_equal(s.read(0, 10), frames[keep])
        np.testing.assert_allclose(s.timestamp_s, np.array(stamps)[keep] / 1000)
        assert s.calibration == {"depth_scale_m": 0.00025, "fx": INTR["fx"], "fy": INTR["fy"],
                                 "cx": INTR["ppx"], "cy": INTR["ppy"], "camera_pitch_deg": 30.0,
                                 "mast_height_m": 2.0}
        assert s.row_distance_m == 0.9
        assert s.group.attrs["distortion_model"] == "distortion.brown_conrady"
    assert fake.opened and set(fake.opened) == {str(bag)}


def test_realsense_bag_round_trip(tmp_path):
    rs = pytest.importorskip("pyrealsense2")
    # record a few synthetic frames with the SDK's software device
    frames = depth_frames(5)
    bag = str(tmp_path / "rec.bag")
    sd = rs.software_device()
    sensor = sd.add_sensor("Depth")
    intr = rs.intrinsics()
    intr.width, intr.height = DEPTH_HW[1], DEPTH_HW[0]
    intr.fx, intr.fy, intr.ppx, intr.ppy = INTR["fx"], INTR["fy"], INTR["ppx"], INTR["ppy"]
    intr.model = rs.distortion.none
    intr.coeffs = [0.0] * 5
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = rs.stream.depth, 0, 0
    vs.width, vs.height, vs.fps, vs.bpp = intr.width, intr.height, 30, 2
    vs.fmt, vs.intrinsics = rs.format.z16, intr
    profile = sensor.add_video_stream(vs)
    sensor.add_read_only_option(rs.option.depth_units, 0.001)
    rec = rs.recorder(bag, sd)
    sensor.open(profile)
    q = rs.frame_queue()
    sensor.start(q)
    for i, fr in enumerate(frames):
        f = rs.software_video_frame()
        f.pixels = fr.copy()
        f.stride, f.bpp = intr.width * 2, 2
        f.timestamp, f.frame_number = i * 100.0, i
        f.domain, f.profile = rs.timestamp_domain.hardware_clock, profile.as_video_stream_profile()
        sensor.on_video_frame(f)
    sensor.stop()
    sensor.close()
    rec.pause()
    del rec
    out = tmp_path / "f.h5"
    ing.ingest_session(out, ing.RealSenseBagSource(bag, pitch_deg=30, mast_height_m=2),
                       session="s", date="2024-06-03", plots=ing.PlotAssignment.constant("A"),
                       progress=False)
    with SeasonFile(out) as sf:
        s = sf.sessions["s"]
        np.testing.assert_array_equal(s.read(0, s.n_frames), frames[:s.n_frames])
        assert s.calibration["fx"] == pytest.approx(INTR["fx"])


# ----------------------------------------------------------------------------- end to end
#: MJPG end to end, in full-resolution rows of the top boundary (x mm_per_px for
#: heights). Measured over synthetic seeds 3-14 (136 x 240 wheat scene): with the
#: same hue band the codec moves the line by <= 0.15 rows; in 2 of 12 seeds the
#: band estimated from the MJPG frames moved (saturation bound 126 -> 89), which
#: shifted every frame by up to 1.6 rows. 2 rows covers both, and a wrong frame
#: order, channel order or calibration is far outside it.
MJPG_MAX_ROWS = 2.0
MJPG_PLOT_MEAN_ROWS = 2.0
#: Synthetic field of the end-to-end tests: one side-view scene, one depth set-up.
#: Even frame sizes: OpenCV's FFmpeg VideoWriter crops odd sizes to even ones.
E2E_FIELD = dict(modality="both", n_plots=3, frames_per_plot=8, seed=3, side_scenes=("wheat",),
                 depth_setups=("A",), side_shape=(136, 240), depth_shape=(120, 160))


@pytest.fixture(scope="module")
def synth_field(tmp_path_factory):
    from cropheight_jax.synth.field import make_synthetic_field
    path = tmp_path_factory.mktemp("e2e") / "synthetic.h5"
    make_synthetic_field(path, **E2E_FIELD)
    return path


def plots_csv_from(sf, session, path) -> str:
    """The session's plot_index as a frame-range plots CSV (ids, genotypes)."""
    pi = session.plot_index
    edges = np.flatnonzero(np.diff(pi)) + 1
    rows = []
    for seg in np.split(np.arange(len(pi)), edges):
        p = int(pi[seg[0]])
        if p >= 0:
            rows.append([sf.plots.plot_id[p], sf.plots.genotype[p], int(seg[0]), int(seg[-1])])
    return write_csv(path, ["plot_id", "genotype", "frame_start", "frame_end"], rows)


def export_depth_session(sf, s, directory) -> tuple[str, str]:
    """Writes the session as a RealSense-style PNG directory + timestamps CSV."""
    frames = s.read(0, s.n_frames)
    H, W = s.frame_shape
    c = s.calibration
    intr = {"width": W, "height": H, "fx": c["fx"], "fy": c["fy"], "ppx": c["cx"],
            "ppy": c["cy"], "model": "brown_conrady", "coeffs": [0.0] * 5,
            "depth_scale": c["depth_scale_m"]}
    d = write_depth_dir(directory, frames, intr=intr,
                        names=[f"Depth_{i + 1}.png" for i in range(len(frames))])
    ts = write_csv(os.path.join(d, "..", "depth_ts.csv"), ["file", "timestamp_s"],
                   [[f"Depth_{i + 1}.png", repr(float(t))] for i, t in enumerate(s.timestamp_s)])
    return d, ts


def process(path, out, sessions):
    """Runs the engine; returns ({(session, plot_id, method): row}, frames.h5 arrays)."""
    import warnings
    from cropheight_jax.engine.run import MissingDataWarning, process_season
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MissingDataWarning)
        res = process_season(str(path), str(out), sessions=sessions, progress=False)
    rows = {(r["session"], r["plot_id"], r["method"]): r for r in res.rows}
    with h5py.File(os.path.join(str(out), "frames.h5"), "r") as f:
        frames = {s: {k: f["sessions"][s][k][()] for k in f["sessions"][s]} for s in sessions}
    return rows, frames


def test_e2e_depth_pngs_give_the_same_heights(synth_field, tmp_path):
    pytest.importorskip("cropheight_jax.pipelines.depth",
                        reason="cropheight_jax.pipelines.depth is not written yet")
    with SeasonFile(synth_field) as sf:
        s = sf.sessions["depth_A"]
        d, ts = export_depth_session(sf, s, tmp_path / "png")
        csvp = plots_csv_from(sf, s, tmp_path / "plots.csv")
        want_frames, want_pi = s.read(0, s.n_frames), s.plot_index
        want_cal, want_ts = dict(s.calibration), s.timestamp_s
    out = tmp_path / "ingested.h5"
    rc = ing.ingest_main([str(out), "--session", "depth_A", "--date", "2026-08-01",
                          "--depth-png", d, "--timestamps", ts, "--plots-csv", csvp,
                          "--pitch-deg", str(want_cal["camera_pitch_deg"]),
                          "--mast-height-m", str(want_cal["mast_height_m"]), "--quiet"])
    assert rc == 0
    with SeasonFile(out) as sf:
        s = sf.sessions["depth_A"]
        np.testing.assert_array_equal(s.read(0, s.n_frames), want_frames)
        np.testing.assert_array_equal(s.plot_index, want_pi)
        np.testing.assert_array_equal(s.timestamp_s, want_ts)
        assert s.calibration == want_cal
    rows0, frames0 = process(synth_field, tmp_path / "out0", ["depth_A"])
    rows1, frames1 = process(out, tmp_path / "out1", ["depth_A"])
    assert rows0.keys() == rows1.keys() and {k[2] for k in rows0} == {"frames", "registered"}
    assert sum(np.isfinite(r["mean_m"]) for r in rows0.values()) >= 3  # not a NaN == NaN test
    assert np.isfinite(frames0["depth_A"]["contour_m"]).any()
    for k in rows0:
        for col in ("n", "mean_m", "std_m", "median_m", "p05_m", "p95_m", "plant_count"):
            assert rows1[k][col] == rows0[k][col] or (
                rows0[k][col] != rows0[k][col] and rows1[k][col] != rows1[k][col]), (k, col)
    for key in frames0["depth_A"]:
        np.testing.assert_array_equal(frames1["depth_A"][key], frames0["depth_A"][key])


def test_e2e_side_video_gives_the_same_heights(synth_field, tmp_path):
    pytest.importorskip("cropheight_jax.pipelines.side_rgb",
                        reason="cropheight_jax.pipelines.side_rgb is not written yet")
    with SeasonFile(synth_field) as sf:
        s = sf.sessions["wheat_side"]
        frames = s.read(0, s.n_frames)
        csvp = plots_csv_from(sf, s, tmp_path / "plots.csv")
        cal = dict(s.calibration)
        want_pi = s.plot_index
    out = tmp_path / "ingested.h5"
    sessions = {}
    for fourcc in ("FFV1", "MJPG"):
        v = tmp_path / f"side_{fourcc}.avi"
        if not write_video(v, frames, fourcc):
            continue
        name = f"wheat_{fourcc}"
        rc = ing.ingest_main([str(out), "--session", name, "--date", "2026-07-01",
                              "--side-video", str(v), "--plots-csv", csvp,
                              "--mm-per-px", repr(cal["mm_per_px"]),
                              "--ground-row-px", repr(cal["ground_row_px"]), "--quiet"])
        assert rc == 0
        sessions[fourcc] = name
    assert "MJPG" in sessions
    with SeasonFile(out) as sf:
        for name in sessions.values():
            assert sf.sessions[name].calibration == cal
            np.testing.assert_array_equal(sf.sessions[name].plot_index, want_pi)
        if "FFV1" in sessions:
            np.testing.assert_array_equal(sf.sessions[sessions["FFV1"]].read(0, len(frames)),
                                          frames)
    rows0, frames0 = process(synth_field, tmp_path / "out0", ["wheat_side"])
    rows1, frames1 = process(out, tmp_path / "out1", list(sessions.values()))
    h0 = frames0["wheat_side"]["height_m"]
    if "FFV1" in sessions:  # lossless: identical results
        np.testing.assert_array_equal(frames1[sessions["FFV1"]]["height_m"], h0)
    h1 = frames1[sessions["MJPG"]]["height_m"]
    assert np.isfinite(h0).all() and np.isfinite(h1).all()
    dh = np.abs(h1 - h0)
    print(f"MJPG vs original: |dh| mean {dh.mean() * 1000:.2f} mm, max {dh.max() * 1000:.2f} mm,"
          f" {cal['mm_per_px']} mm per row")
    assert dh.max() <= MJPG_MAX_ROWS * cal["mm_per_px"] / 1000 + 1e-6
    for (sess, plot, method), r in rows0.items():
        r1 = rows1[(sessions["MJPG"], plot, method)]
        assert r1["n"] == r["n"]
        assert abs(r1["mean_m"] - r["mean_m"]) <= MJPG_PLOT_MEAN_ROWS * cal["mm_per_px"] / 1000
