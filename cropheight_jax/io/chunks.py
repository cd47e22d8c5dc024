"""Parallel decoding of whole-frame HDF5 chunks (a fast path of the season reader).

h5py runs every HDF5 call under one global lock, so a reader thread decodes
compressed chunks on one core at a time: for 1080p frames with LZF or gzip
the decode (~30 ms per frame on a CI core) is the whole cost of reading and
the floor of a side-view session. Here the stored bytes of each chunk are read
under that lock (``DatasetID.read_direct_chunk``: no decoding, ~1 ms) and the
filters are undone in a small thread pool with the GIL released:

* ``lzf`` (h5py's filter 32000) with the ``lzf_decompress`` that h5py's own
  extension module exports (called through :mod:`ctypes`, which releases the
  GIL; liblzf checks input and output bounds);
* ``deflate`` (gzip) with :func:`zlib.decompress`;
* ``shuffle`` with a NumPy byte transpose.

Only datasets whose chunks hold whole frames and whose filter pipeline uses
nothing else are eligible (:meth:`ChunkDecoder.for_dataset` returns None
otherwise, and the reader uses h5py's normal path). A chunk stored with a
filter skipped (HDF5's per-chunk filter mask, e.g. LZF on incompressible
data) is handled. Any problem while decoding (a damaged chunk, an
unallocated one, a decoder that returns the wrong size) raises, and the
caller falls back to h5py, which then reports the problem as it always has.
"""
from __future__ import annotations

import ctypes
import os
import threading
import zlib
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from cropheight_jax import cpu_pool

#: HDF5 filter ids handled here.
FILTER_DEFLATE, FILTER_SHUFFLE, FILTER_LZF = 1, 2, 32000
SUPPORTED_FILTERS = frozenset((FILTER_DEFLATE, FILTER_SHUFFLE, FILTER_LZF))
#: Most decode threads (one per core, at most this many: :mod:`cropheight_jax.cpu_pool`).
MAX_THREADS = cpu_pool.MAX_DECODE_THREADS

_lock = threading.Lock()
_pool: ThreadPoolExecutor | None = None
_pool_pid = -1
_lzf = None


#: threads asked for by :func:`set_decode_threads` (None: one per usable core)
_threads_set: int | None = None


def set_decode_threads(n: int | None) -> None:
    """Sizes this process's decode pool: ``n`` threads, at least 1 (None: the default,
    :func:`default_decode_threads`). Takes effect where the pool starts (the first
    frames read); the size a Dask worker sets: :mod:`cropheight_jax.cpu_pool`."""
    global _threads_set
    with _lock:
        _threads_set = None if n is None else max(1, int(n))


def decode_threads() -> int:
    """Threads of the decode pool: as :func:`set_decode_threads` asked, else
    :func:`default_decode_threads`."""
    return _threads_set if _threads_set is not None else default_decode_threads()


def default_decode_threads() -> int:
    """One decode thread per usable core, at most :data:`MAX_THREADS`
    (:func:`cropheight_jax.cpu_pool.decode_threads_wanted`)."""
    return cpu_pool.decode_threads_wanted()


def _get_pool() -> ThreadPoolExecutor:
    """The shared decode pool (a forked child gets its own: it inherits no threads)."""
    global _pool, _pool_pid
    with _lock:
        if _pool is None or _pool_pid != os.getpid():
            _pool = ThreadPoolExecutor(max_workers=decode_threads(),
                                       thread_name_prefix="season-decode")
            _pool_pid = os.getpid()
        return _pool


def _lzf_decompress():
    """h5py's ``lzf_decompress(in, in_len, out, out_len) -> bytes written`` via ctypes, or None."""
    global _lzf
    with _lock:
        if _lzf is None:
            try:
                import h5py.h5z
                fn = ctypes.CDLL(h5py.h5z.__file__).lzf_decompress
                fn.argtypes = [ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p, ctypes.c_uint]
                fn.restype = ctypes.c_uint
                _lzf = fn
            except (OSError, AttributeError, ImportError):
                _lzf = False
        return _lzf or None


class ChunkDecoder:
    """Reads frames ``[start, stop)`` of a dataset whose chunks hold whole frames.

    Use :meth:`for_dataset`; :meth:`read` raises on anything unexpected (the
    caller then reads through h5py).
    """

    def __init__(self, ds, filters: list[int]):
        self.ds = ds
        self.filters = filters                      # in the order they were applied on write
        self.frames_per_chunk = int(ds.chunks[0])
        self.frame_shape = tuple(int(s) for s in ds.shape[1:])
        self.stored = ds.dtype                      # may be non-native byte order
        self.frame_bytes = int(np.prod(self.frame_shape, dtype=np.int64)) * self.stored.itemsize
        self.chunk_bytes = self.frame_bytes * self.frames_per_chunk
        self.native = self.stored.isnative
        self.lzf = _lzf_decompress() if FILTER_LZF in filters else None

    @classmethod
    def for_dataset(cls, ds) -> "ChunkDecoder | None":
        """A decoder for ``ds``, or None when the fast path does not apply
        (or ``CROPHEIGHT_PARALLEL_DECODE=0`` is set)."""
        if os.environ.get("CROPHEIGHT_PARALLEL_DECODE", "1") == "0":
            return None
        try:
            if ds.chunks is None or ds.ndim < 2 or tuple(ds.chunks[1:]) != tuple(ds.shape[1:]):
                return None
            if ds.dtype.kind not in "biuf" or ds.is_virtual or ds.external:
                return None
            plist = ds.id.get_create_plist()
            filters = [plist.get_filter(i)[0] for i in range(plist.get_nfilters())]
        except (AttributeError, OSError, RuntimeError, ValueError, TypeError):
            return None
        if not filters or any(f not in SUPPORTED_FILTERS for f in filters):
            return None   # unfiltered data reads at memory speed through h5py already
        if FILTER_LZF in filters and _lzf_decompress() is None:
            return None
        return cls(ds, filters)

    # ---- one chunk ----------------------------------------------------------------------
    def _decode(self, raw: bytes, mask: int, dest: np.ndarray | None) -> np.ndarray:
        """Undoes the filters of one chunk; writes into ``dest`` (uint8, chunk_bytes) if given."""
        data: bytes | np.ndarray = raw
        for i in range(len(self.filters) - 1, -1, -1):
            if mask & (1 << i):                      # this filter was skipped for the chunk
                continue
            f = self.filters[i]
            last = i == 0 or all(mask & (1 << j) for j in range(i))
            if f == FILTER_LZF:
                src = np.frombuffer(data, np.uint8) if not isinstance(data, np.ndarray) else data
                out = dest if (last and dest is not None) else np.empty(self.chunk_bytes, np.uint8)
                got = self.lzf(src.ctypes.data, src.nbytes, out.ctypes.data, self.chunk_bytes)
                if got != self.chunk_bytes:
                    raise ValueError(f"lzf decoded {got} bytes, expected {self.chunk_bytes}")
                data = out
            elif f == FILTER_DEFLATE:
                # bounded: a damaged or hostile chunk cannot expand past one chunk
                d = zlib.decompressobj()
                data = d.decompress(bytes(data) if isinstance(data, np.ndarray) else data,
                                    self.chunk_bytes + 1)
                if len(data) != self.chunk_bytes or d.unconsumed_tail:
                    raise ValueError("deflate decoded a chunk of the wrong size")
            else:  # FILTER_SHUFFLE: bytes were grouped by byte position within each element
                size = self.stored.itemsize
                b = np.frombuffer(data, np.uint8) if not isinstance(data, np.ndarray) else data
                if b.size != self.chunk_bytes:
                    raise ValueError("shuffled chunk of the wrong size")
                if size > 1:
                    b = b.reshape(size, -1).T
                data = np.ascontiguousarray(b).reshape(-1)
        arr = np.frombuffer(data, np.uint8) if not isinstance(data, np.ndarray) else data
        if arr.size != self.chunk_bytes:
            raise ValueError("decoded chunk of the wrong size")
        if dest is not None and arr is not dest:
            dest[...] = arr
            return dest
        return arr

    def _plan(self, frames: Sequence[int], out: np.ndarray):
        """The stored bytes of the chunks holding ``frames`` (read under h5py's lock, each
        chunk once) as decode jobs, and the function that decodes one job into ``out``
        (``out[k]`` = frame ``frames[k]``)."""
        if out.shape != (len(frames),) + self.frame_shape or not out.flags.c_contiguous:
            raise ValueError("output buffer of the wrong shape or layout")
        if any(not 0 <= i < self.ds.shape[0] for i in frames):
            raise ValueError("frame index out of range")
        c = self.frames_per_chunk
        wanted: dict[int, list[tuple[int, int]]] = {}   # chunk start -> [(k, offset in chunk)]
        for k, i in enumerate(frames):
            wanted.setdefault(i - i % c, []).append((k, i % c))
        zeros = (0,) * len(self.frame_shape)
        direct = self.native and out.dtype == self.stored
        jobs = []
        for c0, pairs in wanted.items():
            mask, raw = self.ds.id.read_direct_chunk((c0,) + zeros)   # under h5py's lock
            k0 = pairs[0][0]
            # the whole chunk, in order, to consecutive frames of out: decoded in place
            whole = direct and pairs == [(k0 + j, j) for j in range(c)]
            jobs.append((k0 if whole else None, pairs, mask, raw))
        flat = out.reshape(-1).view(np.uint8) if direct else None

        def work(job):
            k0, pairs, mask, raw = job
            if k0 is not None:
                o = k0 * self.frame_bytes
                self._decode(raw, mask, flat[o:o + self.chunk_bytes])
                return
            arr = self._decode(raw, mask, None).view(self.stored)
            arr = arr.reshape((c,) + self.frame_shape)
            for k, j in pairs:
                out[k] = arr[j]

        return work, jobs

    def read(self, start: int, stop: int, out: np.ndarray) -> None:
        """Decodes frames ``[start, stop)`` into ``out`` ((stop - start, *frame_shape), native dtype)."""
        if stop - start <= 0:
            return
        self._run(*self._plan(range(start, stop), out))

    def submit(self, start: int, stop: int, out: np.ndarray) -> list[Future]:
        """Like :meth:`read`, but returns at once: the chunks' stored bytes are read and
        their decoding is queued in the pool. Pass the result to :meth:`wait`; ``out``
        must not be used before. Lets a reader keep the pool busy with the next frames
        while it hands out the last ones."""
        if stop - start <= 0:
            return []
        work, jobs = self._plan(range(start, stop), out)
        pool = _get_pool()
        return [pool.submit(work, j) for j in jobs]

    @staticmethod
    def wait(futures: list[Future]) -> None:
        """Waits for every decode job of :meth:`submit`; then raises the first error, if any
        (so that no job still writes into the buffer when the caller falls back to h5py)."""
        err = None
        for fut in futures:
            try:
                fut.result()
            except Exception as e:  # noqa: BLE001 - re-raised below, after all have ended
                err = err or e
        if err is not None:
            raise err

    def read_frames(self, frames, out: np.ndarray) -> None:
        """Decodes the frames of index ``frames`` (any order, repeats allowed) into ``out``
        ((len, *frame_shape)); each chunk holding one of them is decoded once."""
        self._run(*self._plan([int(i) for i in frames], out))

    @staticmethod
    def _run(work, jobs) -> None:
        """``work(job)`` for every job, in the decode pool when there are several."""
        if len(jobs) == 1:
            work(jobs[0])
            return
        pool = _get_pool()
        ChunkDecoder.wait([pool.submit(work, j) for j in jobs])
