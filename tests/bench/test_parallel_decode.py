"""The reader's parallel chunk decoder (cropheight_jax.io.chunks, used by
Session.read) against h5py's own reads: bit-identical frames for every filter
pipeline it accepts, refusal of the ones it does not, and a fall-back to
h5py (with h5py's error) on a damaged chunk.

Exact equality throughout: decoding is lossless.
"""
import h5py
import numpy as np
import pytest

from cropheight_jax.io import chunks
from cropheight_jax.errors import SeasonFormatError
from cropheight_jax.io.season import SeasonFile
from cropheight_jax.io.season_writer import create_session, write_root

N, HW = 7, (32, 48)


def _smooth(rng, shape, dtype):
    """Compressible frames (a ramp plus a little noise), like real images."""
    yy, xx = np.mgrid[:shape[1], :shape[2]]
    base = (yy * 3 + xx * 2)[None, ..., None] if len(shape) == 4 else (yy * 3 + xx * 2)[None]
    x = base + rng.integers(0, 4, shape) + np.arange(shape[0]).reshape((-1,) + (1,) * (len(shape) - 1))
    return (x % np.iinfo(dtype).max).astype(dtype)


PIPELINES = [
    dict(compression="lzf"),
    dict(compression="gzip", compression_opts=1),
    dict(compression="gzip", compression_opts=4, shuffle=True),
    dict(compression="lzf", shuffle=True),
]


@pytest.mark.parametrize("kw", PIPELINES)
@pytest.mark.parametrize("dtype, per_chunk", [(np.uint8, 1), (np.uint16, 1), (">u2", 1),
                                               (np.uint16, 3)])
def test_decoder_matches_h5py(tmp_path, kw, dtype, per_chunk, rng):
    shape = (N,) + HW + ((3,) if np.dtype(dtype).itemsize == 1 else ())
    data = _smooth(rng, shape, np.dtype(dtype).newbyteorder("="))
    p = tmp_path / "d.h5"
    with h5py.File(p, "w") as f:
        f.create_dataset("x", data=data.astype(dtype), chunks=(per_chunk,) + shape[1:], **kw)
    with h5py.File(p, "r") as f:
        ds = f["x"]
        dec = chunks.ChunkDecoder.for_dataset(ds)
        assert dec is not None
        native = np.dtype(dtype).newbyteorder("=")
        for a, b in [(0, N), (0, 1), (2, 5), (1, 7), (6, 7)]:
            out = np.zeros((b - a,) + shape[1:], native)
            dec.read(a, b, out)
            np.testing.assert_array_equal(out, ds[a:b])


def test_incompressible_lzf_chunks_are_stored_raw_and_read(tmp_path, rng):
    data = rng.integers(0, 256, (N,) + HW + (3,), dtype=np.uint8)   # lzf cannot shrink noise
    p = tmp_path / "noise.h5"
    with h5py.File(p, "w") as f:
        f.create_dataset("x", data=data, chunks=(1,) + HW + (3,), compression="lzf")
    with h5py.File(p, "r") as f:
        ds = f["x"]
        mask, raw = ds.id.read_direct_chunk((0, 0, 0, 0))
        assert mask & 1 and len(raw) == data[0].nbytes      # filter skipped for the chunk
        out = np.zeros_like(data)
        chunks.ChunkDecoder.for_dataset(ds).read(0, N, out)
        np.testing.assert_array_equal(out, data)


@pytest.mark.parametrize("kw, chunk", [
    (dict(compression="lzf", fletcher32=True), (1,) + HW),    # checksum: h5py verifies it
    (dict(compression="gzip", scaleoffset=0), (1,) + HW),     # a filter not handled here
    ({}, (1,) + HW),                                          # unfiltered: h5py is fast
    (dict(compression="lzf"), (1, 16, 48)),                   # a chunk is not a whole frame
])
def test_decoder_refuses_other_layouts(tmp_path, kw, chunk):
    p = tmp_path / "o.h5"
    with h5py.File(p, "w") as f:
        f.create_dataset("x", data=np.zeros((N,) + HW, np.uint16), chunks=chunk, **kw)
    with h5py.File(p, "r") as f:
        assert chunks.ChunkDecoder.for_dataset(f["x"]) is None


def _season(path, compression="lzf"):
    rng = np.random.default_rng(3)
    frames = _smooth(rng, (N,) + HW + (3,), np.uint8)
    with h5py.File(path, "w") as f:
        write_root(f, ["P1"])
        ds = create_session(f, "s", modality="side_rgb", date="2026-07-01", n_frames=N,
                            frame_shape=HW + (3,), plot_index=np.zeros(N, np.int32),
                            calibration={"mm_per_px": 1.0, "ground_row_px": 20.0},
                            compression=compression)
        ds[...] = frames
    return frames


def test_session_reads_through_the_decoder(tmp_path, monkeypatch):
    p = tmp_path / "s.h5"
    frames = _season(p)
    with SeasonFile(p) as s:
        sess = s.sessions["s"]
        got = np.concatenate([b.frames[:b.count] for b in sess.iter_batches(3, prefetch=2)])
        # private: which reader the session chose is the unit under test (output is equal)
        assert isinstance(sess._decoder, chunks.ChunkDecoder)
    np.testing.assert_array_equal(got, frames)
    monkeypatch.setenv("CROPHEIGHT_PARALLEL_DECODE", "0")
    with SeasonFile(p) as s:
        sess = s.sessions["s"]
        np.testing.assert_array_equal(sess.read(0, N), frames)
        assert sess._decoder is False


def test_damaged_chunk_falls_back_to_h5py_and_its_error(tmp_path):
    p = tmp_path / "bad.h5"
    _season(p, compression="gzip")
    with h5py.File(p, "r") as f:
        info = f["sessions/s/rgb"].id.get_chunk_info(4)
    with open(p, "r+b") as fh:                      # flip bytes inside frame 4's chunk
        fh.seek(info.byte_offset + info.size // 2)
        b = fh.read(8)
        fh.seek(info.byte_offset + info.size // 2)
        fh.write(bytes(x ^ 0xFF for x in b))
    with SeasonFile(p) as s:
        sess = s.sessions["s"]
        sess.read(0, 4)                             # frames before the damage still read
        with pytest.raises(Exception):              # the decoder raises (then h5py reads)
            chunks.ChunkDecoder.for_dataset(sess.dataset).read(
                4, 5, np.zeros((1,) + HW + (3,), np.uint8))
        with pytest.raises(SeasonFormatError, match="cannot read frames 4..4") as info:
            sess.read(4, 5)
        assert info.value.h5path == "/sessions/s/rgb"


def test_decode_pool_works_in_a_forked_child(tmp_path):
    """A child forked after the pool's threads started must not wait on threads it lacks."""
    import multiprocessing as mp
    p = tmp_path / "s.h5"
    frames = _season(p)
    with SeasonFile(p) as s:
        s.sessions["s"].read(0, N)                  # the pool is running in this process
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    proc = ctx.Process(target=_read_in_child, args=(str(p), q))
    proc.start()
    proc.join(60)
    assert proc.exitcode == 0
    np.testing.assert_array_equal(q.get(timeout=5), frames)


def _read_in_child(path, q):
    with SeasonFile(path) as s:
        q.put(s.sessions["s"].read(0, N))


@pytest.mark.parametrize("batch, prefetch", [(1, 2), (2, 1), (3, 2), (1, 0), (8, 2)])
def test_grouped_read_ahead_gives_the_same_batches(tmp_path, batch, prefetch):
    """Small batches are read several at a time (their chunks decode in parallel):
    the same fixed-shape batches, padding, valid flags and plot indices as one by one."""
    p = tmp_path / "s.h5"
    frames = _season(p)
    with SeasonFile(p) as s:
        sess = s.sessions["s"]
        got = list(sess.iter_batches(batch, start=1, prefetch=prefetch))
    starts = list(range(1, N, batch))
    assert [b.start for b in got] == starts
    for b, a in zip(got, starts):
        n = min(a + batch, N) - a
        assert b.frames.shape == (batch,) + HW + (3,) and b.count == n
        np.testing.assert_array_equal(b.frames[:n], frames[a:a + n])
        np.testing.assert_array_equal(b.frames[n:], 0)
        np.testing.assert_array_equal(b.valid, np.arange(batch) < n)
        np.testing.assert_array_equal(b.plot_index, np.where(np.arange(batch) < n, 0, -1))


@pytest.mark.parametrize("env", ["1", "0"])
def test_read_frames_matches_h5py(tmp_path, monkeypatch, env):
    monkeypatch.setenv("CROPHEIGHT_PARALLEL_DECODE", env)
    p = tmp_path / "s.h5"
    frames = _season(p)
    idx = [6, 0, 3, 3, 5]
    with SeasonFile(p) as s:
        sess = s.sessions["s"]
        got = sess.read_frames(idx)
        np.testing.assert_array_equal(got, frames[idx])
        # aligned: jitted CPU calls on the samples take them without a copy
        from cropheight_jax.io.season import BUFFER_ALIGN
        assert got.ctypes.data % BUFFER_ALIGN == 0
        assert sess.read_frames([]).shape == (0,) + HW + (3,)
        with pytest.raises(SeasonFormatError, match="frame 7 is out of range"):
            sess.read_frames([1, 7])


@pytest.mark.parametrize("dtype", ["<u2", ">u2"])
def test_decoder_read_frames_several_per_chunk(tmp_path, dtype, rng):
    data = _smooth(rng, (N,) + HW, np.uint16).astype(dtype)
    p = tmp_path / "d.h5"
    with h5py.File(p, "w") as f:
        f.create_dataset("x", data=data, chunks=(3,) + HW, compression="lzf")
    with h5py.File(p, "r") as f:
        dec = chunks.ChunkDecoder.for_dataset(f["x"])
        decoded = []
        decode = dec._decode   # private: spied on to see which frames are decoded in place
        dec._decode = lambda raw, mask, dest: decoded.append(dest is None) or decode(raw, mask, dest)
        out = np.zeros((5,) + HW, np.uint16)
        dec.read_frames([5, 1, 6, 2, 5], out)
        np.testing.assert_array_equal(out, data[[5, 1, 6, 2, 5]])
        assert sorted(decoded) == [True] * 3        # chunks 0, 3, 6: each decoded once
        decoded.clear()
        whole = np.zeros((5,) + HW, np.uint16)
        dec.read_frames([0, 3, 4, 5, 1], whole)     # chunk 3 whole and in order: in place
        np.testing.assert_array_equal(whole, data[[0, 3, 4, 5, 1]])
        # in place only where the stored order is native (else decoded, then swapped)
        assert sorted(decoded) == ([False, True] if dtype == "<u2" else [True, True])


def _damage_frame(p, i):
    with h5py.File(p, "r") as f:
        info = f["sessions/s/rgb"].id.get_chunk_info(i)
    with open(p, "r+b") as fh:                      # flip bytes inside frame i's chunk
        fh.seek(info.byte_offset + info.size // 2)
        b = fh.read(8)
        fh.seek(info.byte_offset + info.size // 2)
        fh.write(bytes(x ^ 0xFF for x in b))


def test_submit_then_wait_decodes_and_waits_for_every_job_before_raising(tmp_path):
    p = tmp_path / "s.h5"
    frames = _season(p, compression="gzip")
    with h5py.File(p, "r") as f:
        dec = chunks.ChunkDecoder.for_dataset(f["sessions/s/rgb"])
        out = np.zeros((5,) + HW + (3,), np.uint8)
        futs = dec.submit(1, 6, out)
        assert len(futs) == 5
        dec.wait(futs)
        np.testing.assert_array_equal(out, frames[1:6])
    _damage_frame(p, 3)
    with h5py.File(p, "r") as f:
        dec = chunks.ChunkDecoder.for_dataset(f["sessions/s/rgb"])
        futs = dec.submit(0, N, np.zeros((N,) + HW + (3,), np.uint8))
        with pytest.raises(Exception):
            dec.wait(futs)
        assert all(fut.done() for fut in futs)      # nothing still writes into the buffer


@pytest.mark.parametrize("batch", [1, 2])
def test_damage_in_a_group_read_ahead_is_reported_after_the_good_batches(tmp_path, batch):
    """A group decoding ahead of the one handed out fails: the batches before the damage
    come out right, then h5py's error names the frames and the HDF5 path."""
    p = tmp_path / "bad.h5"
    frames = _season(p, compression="gzip")
    _damage_frame(p, 4)
    got = []
    with SeasonFile(p) as s:
        with pytest.raises(SeasonFormatError, match=r"cannot read frames \d\.\.\d") as info:
            for b in s.sessions["s"].iter_batches(batch, prefetch=2):
                got.append(b.frames[:b.count].copy())
    assert info.value.h5path == "/sessions/s/rgb"
    good = np.concatenate(got)
    assert len(good) >= 4 - batch
    np.testing.assert_array_equal(good, frames[:len(good)])


def test_reader_submits_the_next_group_before_handing_out_a_batch(tmp_path, monkeypatch):
    """The prefetching reader keeps READ_AHEAD_GROUPS groups decoding beyond the one it
    hands out, so the decode pool does not idle on a group's slowest frame."""
    from cropheight_jax.io import season as season_mod
    p = tmp_path / "s.h5"
    _season(p)
    calls = []
    real = chunks.ChunkDecoder.submit
    monkeypatch.setattr(chunks.ChunkDecoder, "submit",
                        lambda self, a, b, out: calls.append((a, b)) or real(self, a, b, out))
    with SeasonFile(p) as s:
        it = s.sessions["s"].iter_batches(2, prefetch=2)
        first = next(it)
        assert first.start == 0
        assert len(calls) >= 1 + season_mod.READ_AHEAD_GROUPS
        rest = list(it)
    assert calls[0][0] == 0 and calls[1][0] == calls[0][1]
    assert sum(b - a for a, b in calls) == N and len(rest) == -(-N // 2) - 1


def test_set_decode_threads(monkeypatch):
    monkeypatch.setattr(chunks, "_threads_set", None)
    default = chunks.decode_threads()
    assert 1 <= default <= chunks.MAX_THREADS
    chunks.set_decode_threads(3)
    assert chunks.decode_threads() == 3
    chunks.set_decode_threads(0)                    # at least one thread
    assert chunks.decode_threads() == 1
    chunks.set_decode_threads(None)
    assert chunks.decode_threads() == default
