"""Tests of the season-file reader's errors (cropheight_jax.io.season)."""
from __future__ import annotations

import threading

import h5py
import numpy as np
import pytest

from cropheight_jax.errors import CropHeightError, SeasonFormatError
from cropheight_jax.io.season import SeasonFile, prefetched
from tests.io import bad_files as B


def _open_and_read_all(path, **kwargs) -> None:
    with SeasonFile(path, **kwargs) as season:
        for sess in season.sessions.values():
            for _ in sess.iter_batches(4):
                pass
            sess.timestamp_s


@pytest.mark.parametrize("name, h5path, match", [
    ("not_hdf5", None, "not an HDF5 file"),
    ("empty_file", None, "not an HDF5 file"),
    ("truncated", None, "truncated"),
    ("wrong_format", "/", "attribute 'format' must be 'cropheight-season'"),
    ("missing_format", "/", "missing attribute 'format'"),
    ("wrong_format_version", "/", "'format_version' must be the integer 1"),
    ("missing_plot_id", "/plots/plot_id", "missing dataset"),
    ("missing_sessions", "/sessions", "missing group"),
    ("missing_modality", B.SIDE, "missing attribute 'modality'"),
    ("unknown_modality", B.SIDE, "'modality' must be one of"),
    ("missing_date", B.SIDE, "missing attribute 'date'"),
    ("missing_ground_row_px", B.SIDE, "missing attribute 'ground_row_px'"),
    ("missing_fx", B.DEPTH, "missing attribute 'fx'"),
    ("missing_rgb", f"{B.SIDE}/rgb", "missing dataset 'rgb'"),
    ("missing_plot_index", f"{B.SIDE}/plot_index", "missing dataset 'plot_index'"),
])
def test_reader_error_names_file_and_h5path(tmp_path, name, h5path, match):
    path = tmp_path / "bad.h5"
    B.CASES[name][0](path)
    with pytest.raises(SeasonFormatError, match=match) as info:
        _open_and_read_all(path, validate=False)  # the reader's own checks
    e = info.value
    assert isinstance(e, CropHeightError) and e.exit_code == 2
    assert e.file == str(path) and e.h5path == h5path
    prefix = f"{path}: {h5path}: " if h5path else f"{path}: "
    assert str(e).startswith(prefix) and "\n" not in str(e)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(SeasonFormatError, match="file not found") as info:
        SeasonFile(tmp_path / "nope.h5")
    assert str(info.value).startswith(str(tmp_path / "nope.h5"))
    with pytest.raises(SeasonFormatError, match="expected an HDF5 file, got a directory") as info:
        SeasonFile(tmp_path)
    assert str(info.value).startswith(str(tmp_path))


@pytest.mark.parametrize("name", sorted(B.CASES))
def test_reader_raises_only_season_format_errors(tmp_path, name):
    """On every broken file the reader either reads or raises SeasonFormatError."""
    path = tmp_path / "bad.h5"
    B.CASES[name][0](path)
    try:
        _open_and_read_all(path)
    except SeasonFormatError as e:
        assert e.file == str(path)


# ---------------------------------------------------------------- external data

def test_external_link_refused_unless_allowed(tmp_path):
    path = tmp_path / "bad.h5"
    B.CASES["external_link"][0](path)
    with pytest.raises(SeasonFormatError, match="external link to 'bad_ext.h5'") as info:
        SeasonFile(path)
    assert info.value.h5path == f"{B.SIDE}/plot_index"
    assert "--allow-external" in str(info.value)
    with SeasonFile(path, allow_external=True) as season:
        np.testing.assert_array_equal(season.sessions["side"].plot_index, B.SIDE_PLOT_INDEX)


@pytest.mark.parametrize("name, match", [("virtual_outside", "virtual dataset with a source"),
                                         ("external_storage", "external raw storage")])
def test_external_frames_refused_unless_allowed(tmp_path, name, match):
    path = tmp_path / "bad.h5"
    B.CASES[name][0](path)
    with pytest.raises(SeasonFormatError, match=match) as info:
        SeasonFile(path)
    assert info.value.h5path == f"{B.DEPTH}/depth"
    with SeasonFile(path, allow_external=True) as season:
        sess = season.sessions["depth"]
        got = np.concatenate([b.frames[:b.count] for b in sess.iter_batches(4)])
    np.testing.assert_array_equal(got, B.depth_frames())


# ---------------------------------------------------------------- errors while reading

def _corrupt_chunk(path, dataset: str, frame: int) -> None:
    """Overwrites the stored (gzip) bytes of one frame's chunk with zeros."""
    with h5py.File(path, "r") as f:
        info = f[dataset].id.get_chunk_info_by_coord((frame,) + (0,) * (f[dataset].ndim - 1))
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset)
        fh.write(b"\0" * info.size)


@pytest.mark.parametrize("prefetch", [0, 1, 3])
def test_read_error_in_prefetch_thread_is_reraised(tmp_path, prefetch):
    path = tmp_path / "corrupt.h5"
    B.make_valid_depth(path)
    with h5py.File(path, "a") as f:
        B._replace(f[B.DEPTH], "depth", data=B.depth_frames(), chunks=(1,) + B.FRAME_HW,
                   compression="gzip")
    _corrupt_chunk(path, f"{B.DEPTH}/depth", 3)
    got = []
    with SeasonFile(path) as season:
        it = season.sessions["depth"].iter_batches(2, prefetch=prefetch)
        with pytest.raises(SeasonFormatError, match="cannot read frames 2..3") as info:
            for b in it:
                got.append(b)
    assert info.value.h5path == f"{B.DEPTH}/depth" and info.value.file == str(path)
    assert [b.start for b in got] == [0]
    np.testing.assert_array_equal(got[0].frames, B.depth_frames()[:2])


def test_prefetched_reraises_producer_exceptions_in_order():
    def items():
        yield 1
        yield 2
        raise ValueError("boom at 3")

    seen = []
    with pytest.raises(ValueError, match="boom at 3"):
        for v in prefetched(items(), depth=1):
            seen.append(v)
    assert seen == [1, 2]


def _prefetch_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t.name == "season-prefetch" and t.is_alive()}


def test_closing_prefetched_early_stops_its_thread():
    exhausted = threading.Event()

    def items():
        yield 1
        yield 2
        exhausted.set()  # the worker has asked for a 3rd item: all are produced

    before = _prefetch_threads()
    gen = prefetched(items(), depth=1)
    assert next(gen) == 1
    assert exhausted.wait(timeout=60)
    gen.close()  # the consumer stops early, item 2 still queued
    assert not (_prefetch_threads() - before)


def test_big_endian_frames_are_returned_in_native_order(tmp_path):
    path = tmp_path / "be.h5"
    B.make_valid_depth(path)
    with h5py.File(path, "a") as f:
        B._replace(f[B.DEPTH], "depth", data=B.depth_frames().astype(">u2"),
                   chunks=(2, 16, 16))
    with SeasonFile(path) as season:
        b = next(season.sessions["depth"].iter_batches(4))
    np.testing.assert_array_equal(b.frames, B.depth_frames()[:4])
    assert b.frames.dtype == np.dtype(np.uint16)


@pytest.mark.parametrize("name", sorted(B.CASES))
def test_reader_validates_on_open_by_default(tmp_path, name):
    """Opening a broken file raises the validator's first problem, as one line."""
    from cropheight_jax.io.schema import validate
    path = tmp_path / "bad.h5"
    B.CASES[name][0](path)
    problems = validate(path)
    assert problems
    with pytest.raises(SeasonFormatError) as info:
        _open_and_read_all(path)
    e = info.value
    assert e.file == str(path) and "\n" not in str(e)
    if e.h5path is not None and problems[0].h5path != "/":
        assert e.h5path == problems[0].h5path


@pytest.mark.parametrize("shape, dtype", [((3, 5), np.uint8), ((2, 7, 3), np.uint16),
                                          ((1,), np.int64)])
def test_aligned_zeros_is_aligned_zero_and_contiguous(shape, dtype):
    from cropheight_jax.io.season import BUFFER_ALIGN, aligned_zeros
    for _ in range(4):   # several allocations: numpy's own are only 16-byte aligned
        a = aligned_zeros(shape, dtype)
        assert a.shape == shape and a.dtype == np.dtype(dtype)
        assert a.flags.c_contiguous and a.flags.writeable
        assert a.ctypes.data % BUFFER_ALIGN == 0
        assert not a.any()


def test_aligned_copies_only_where_needed(rng):
    from cropheight_jax.buffers import BUFFER_ALIGN, aligned
    frames = rng.integers(0, 256, (3, 16, 24, 3), dtype=np.uint8)    # 1152 bytes a frame
    buf = np.empty(frames.nbytes + BUFFER_ALIGN + 1, np.uint8)
    off = (-buf.ctypes.data) % BUFFER_ALIGN + 1                      # misaligned on purpose
    mis = buf[off:off + frames.nbytes].reshape(frames.shape)
    mis[...] = frames
    got = aligned(mis)
    assert got.ctypes.data % BUFFER_ALIGN == 0 and got is not mis
    np.testing.assert_array_equal(got, frames)
    assert aligned(got) is got
    # 105 bytes a frame: later frames could not all be aligned, so no copy is made
    odd = buf[off:off + 3 * 105].reshape(3, 5, 7, 3)
    assert odd.ctypes.data % BUFFER_ALIGN and aligned(odd) is odd


@pytest.mark.parametrize("prefetch", [0, 2])
def test_batches_are_aligned_and_taken_in_place_by_jax(tmp_path, prefetch):
    """The reader's batch buffers are used by a jitted CPU call without a copy."""
    import jax
    from cropheight_jax.io.season import BUFFER_ALIGN
    path = tmp_path / "d.h5"
    B.make_valid_depth(path)
    with SeasonFile(path) as season:
        batches = list(season.sessions["depth"].iter_batches(4, prefetch=prefetch))
    for b in batches:
        assert b.frames.ctypes.data % BUFFER_ALIGN == 0
    if jax.default_backend() == "cpu":
        x = jax.device_put(batches[0].frames)
        assert x.unsafe_buffer_pointer() == batches[0].frames.ctypes.data
        np.testing.assert_array_equal(np.asarray(x), batches[0].frames)
