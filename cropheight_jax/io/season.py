"""Lazy reader for season files (format v1, ``../shared/SEASON_FORMAT.md``).

Nothing is loaded until asked: opening a file reads attributes and the small
per-frame tables (``plot_index``, ``timestamp_s``); frames are read batch by
batch with :meth:`Session.iter_batches`, always in arrays of one fixed shape
(the last batch padded, with ``valid`` marking real frames) so a jitted
pipeline compiles once per session shape.

The file is always opened read-only. Structural problems raise
:class:`~cropheight_jax.errors.SeasonFormatError` naming the file and HDF5
path; :func:`cropheight_jax.io.schema.validate` lists every problem at once.
"""
from __future__ import annotations

import collections
import os
import queue
import threading
from dataclasses import dataclass, field
from typing import Any, Iterator, NamedTuple

import h5py
import numpy as np

from cropheight_jax.config.depth import EDGE_FATTENING_MAX_PX
from cropheight_jax.errors import SeasonFormatError

FORMAT_NAME = "cropheight-season"
FORMAT_VERSION = 1
MODALITIES = ("side_rgb", "depth")
FRAME_DATASET = {"side_rgb": "rgb", "depth": "depth"}
CALIBRATION_ATTRS = {
    "side_rgb": ("mm_per_px", "ground_row_px"),
    "depth": ("depth_scale_m", "fx", "fy", "cx", "cy", "camera_pitch_deg", "mast_height_m"),
}
#: Optional session attributes per modality (each a finite number, > 0 unless
#: :data:`OPTIONAL_ATTR_RANGES` gives its range, where present), kept apart from the
#: required CALIBRATION_ATTRS: ``row_distance_m`` is the rig's nominal horizontal distance
#: Z (m) from the camera to the measured (nearest) row, a prior, not a per-frame
#: constraint; ``plant_spacing_m`` is the trial's nominal (seeding) distance between
#: plants along the measured row (m); ``camera_roll_deg`` is the depth camera's roll about
#: its optical axis (degrees, absent = 0; a calibration attribute: where present it is
#: also in :attr:`Session.calibration`); ``edge_fattening_px`` is the depth sensor's edge
#: fattening (an integer number of pixels, absent = none). Read them with
#: :attr:`Session.optional_attrs`, :attr:`Session.row_distance_m`,
#: :attr:`Session.plant_spacing_m`, :attr:`Session.camera_roll_deg` or
#: :attr:`Session.edge_fattening_px`.
OPTIONAL_ATTRS = {
    "side_rgb": (),
    "depth": ("row_distance_m", "plant_spacing_m", "camera_roll_deg", "edge_fattening_px"),
}
#: Closed range [lo, hi] of the optional attributes that may be 0 or negative.
OPTIONAL_ATTR_RANGES = {"camera_roll_deg": (-45.0, 45.0),
                        "edge_fattening_px": (0, EDGE_FATTENING_MAX_PX)}
#: The optional attributes that are integers (an integer dtype in the file).
OPTIONAL_INTEGER_ATTRS = ("edge_fattening_px",)
#: The optional attributes that are calibration values (copied into Session.calibration).
OPTIONAL_CALIBRATION_ATTRS = ("camera_roll_deg",)


def optional_attr_expectation(key: str) -> str:
    """What an optional attribute must be, as the reader's errors say it."""
    if key in OPTIONAL_INTEGER_ATTRS:
        lo, hi = OPTIONAL_ATTR_RANGES[key]
        return f"a finite integer in [{lo:g}, {hi:g}]"
    if key in OPTIONAL_ATTR_RANGES:
        lo, hi = OPTIONAL_ATTR_RANGES[key]
        return f"a finite number in [{lo:g}, {hi:g}]"
    return "a finite number > 0"


def optional_attr_ok(key: str, value: float) -> bool:
    """Whether ``value`` is a valid value of the optional attribute ``key``."""
    if not np.isfinite(value):
        return False
    if key in OPTIONAL_ATTR_RANGES:
        lo, hi = OPTIONAL_ATTR_RANGES[key]
        return lo <= value <= hi
    return value > 0

from cropheight_jax.buffers import BUFFER_ALIGN, aligned_zeros  # noqa: F401 - the reader's buffers

try:  # optional: lets h5py read blosc/zstd/lz4-compressed files written elsewhere
    import hdf5plugin  # noqa: F401
except ImportError:  # pragma: no cover - depends on the environment
    hdf5plugin = None

#: Groups of frames a prefetching reader keeps decoding beyond the one it hands out.
READ_AHEAD_GROUPS = 1


def decode_str(value: Any) -> str:
    """Returns an HDF5 string attribute/element as ``str`` (UTF-8, strict)."""
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.bytes_):
        return bytes(value).decode("utf-8")
    if isinstance(value, (str, np.str_)):
        return str(value)
    raise TypeError(f"not a string: {type(value).__name__}")


def read_str_array(ds: h5py.Dataset) -> list[str]:
    """Reads a 1-D string dataset as a list of ``str`` (UTF-8, strict)."""
    raw = ds[()]
    if np.ndim(raw) != 1:
        raise TypeError(f"expected a 1-D string dataset, got shape {np.shape(raw)}")
    if raw.dtype.kind not in "SUO":
        raise TypeError(f"expected strings, got dtype {raw.dtype}")
    return [decode_str(v) for v in raw]


class Batch(NamedTuple):
    """A fixed-shape batch of frames.

    Attributes:
      start: index of the first frame in the session.
      frames: (B, H, W, 3) uint8 or (B, H, W) uint16; rows past ``count`` are zero.
      valid: (B,) bool, True for real frames.
      plot_index: (B,) int32, ``-1`` for padding and for frames of no plot.
      count: number of real frames.
    """
    start: int
    frames: np.ndarray
    valid: np.ndarray
    plot_index: np.ndarray
    count: int


@dataclass
class Plots:
    """The ``/plots`` table: ids, optional genotypes and any extra columns."""
    plot_id: list[str]
    genotype: list[str] | None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.plot_id)


class Session:
    """One pass of one sensor (``/sessions/<name>``), read lazily."""

    def __init__(self, season: "SeasonFile", name: str):
        self.season = season
        self.name = name
        self.path = f"/sessions/{name}"
        g = season.h5[self.path]
        self.group = g
        self.modality = self._str_attr(g, "modality")
        if self.modality not in MODALITIES:
            raise season.error(f"attribute 'modality' must be one of {list(MODALITIES)}, "
                               f"got {self.modality!r}", self.path)
        self.date = self._str_attr(g, "date")
        ds_name = FRAME_DATASET[self.modality]
        if ds_name not in g or not isinstance(g[ds_name], h5py.Dataset):
            raise season.error(f"missing dataset {ds_name!r} for a {self.modality} session",
                               f"{self.path}/{ds_name}")
        self.frames_path = f"{self.path}/{ds_name}"
        self.dataset: h5py.Dataset = g[ds_name]
        #: frame dtype in native byte order (files may store big-endian data)
        self.dtype = self.dataset.dtype.newbyteorder("=")
        self.n_frames = int(self.dataset.shape[0]) if self.dataset.ndim else 0
        self.frame_shape = tuple(int(s) for s in self.dataset.shape[1:])
        self.calibration: dict[str, float] = {}
        for key in CALIBRATION_ATTRS[self.modality]:
            if key not in g.attrs:
                raise season.error(f"missing attribute {key!r}", self.path)
            try:
                self.calibration[key] = float(np.asarray(g.attrs[key]).reshape(()))
            except (TypeError, ValueError):
                raise season.error(f"attribute {key!r} must be a number", self.path) from None
        #: the optional attributes of OPTIONAL_ATTRS that the session has (absent: not a key)
        self.optional_attrs: dict[str, float | int] = {}
        for key in OPTIONAL_ATTRS[self.modality]:
            if key not in g.attrs:
                continue
            try:
                a = np.asarray(g.attrs[key])
                if key in OPTIONAL_INTEGER_ATTRS:     # a scalar of an integer type
                    if a.shape != () or a.dtype.kind not in "iu":
                        raise TypeError(key)
                    value = int(a)
                else:
                    if a.size != 1 or a.dtype.kind not in "iuf":
                        raise TypeError(key)
                    value = float(a.reshape(()))
            except (TypeError, ValueError):
                raise season.error(f"attribute {key!r}: expected "
                                   f"{optional_attr_expectation(key)}, got "
                                   f"{_short_attr(g.attrs[key])}", self.path) from None
            if not optional_attr_ok(key, value):
                raise season.error(f"attribute {key!r}: expected "
                                   f"{optional_attr_expectation(key)}, got {value!r}", self.path)
            self.optional_attrs[key] = value
            if key in OPTIONAL_CALIBRATION_ATTRS:
                self.calibration[key] = value
        if "plot_index" not in g:
            raise season.error("missing dataset 'plot_index'", f"{self.path}/plot_index")
        self._plot_index: np.ndarray | None = None

    def _str_attr(self, g, key: str) -> str:
        if key not in g.attrs:
            raise self.season.error(f"missing attribute {key!r}", self.path)
        try:
            return decode_str(g.attrs[key])
        except (TypeError, UnicodeDecodeError):
            raise self.season.error(f"attribute {key!r} must be a UTF-8 string", self.path) from None

    @property
    def row_distance_m(self) -> float | None:
        """The optional ``row_distance_m`` attribute of a depth session: the rig's nominal
        horizontal distance Z (m) from the camera to the measured (nearest) row, finite and
        > 0; a prior for finding the row, not a per-frame constraint. None when the file
        does not give it (and for side_rgb sessions)."""
        return self.optional_attrs.get("row_distance_m")

    @property
    def plant_spacing_m(self) -> float | None:
        """The optional ``plant_spacing_m`` attribute of a depth session: the trial's nominal
        (seeding) distance between plants along the measured row (m), finite and > 0; the
        depth method uses it instead of ``DepthConfig.plant_spacing_m``. None when the
        file does not give it (and for side_rgb sessions)."""
        return self.optional_attrs.get("plant_spacing_m")

    @property
    def camera_roll_deg(self) -> float | None:
        """The optional ``camera_roll_deg`` attribute of a depth session: the camera's roll
        about its optical axis (degrees, in [-45, 45]; the depth method then deprojects
        with it, :func:`~cropheight_jax.kernels.geometry.to_robot_frame`). None when the
        file does not give it (roll 0 is assumed)."""
        return self.optional_attrs.get("camera_roll_deg")

    @property
    def edge_fattening_px(self) -> int | None:
        """The optional ``edge_fattening_px`` attribute of a depth session: the sensor's
        edge fattening (an integer number of pixels in [0, 16]; the depth method then drops
        the fattened rims, :attr:`~cropheight_jax.config.DepthConfig.edge_fattening_px`).
        None when the file does not give it (the config's value is used)."""
        v = self.optional_attrs.get("edge_fattening_px")
        return None if v is None else int(v)

    @property
    def plot_index(self) -> np.ndarray:
        """(N,) int32 plot row of every frame, ``-1`` for none."""
        if self._plot_index is None:
            ds = self.group["plot_index"]
            if ds.shape != (self.n_frames,) or ds.dtype.kind not in "iu":
                raise self.season.error(
                    f"expected an integer dataset of shape ({self.n_frames},), "
                    f"got {ds.dtype} {ds.shape}", f"{self.path}/plot_index")
            self._plot_index = self._read_table("plot_index").astype(np.int32)
        return self._plot_index

    def _read_table(self, rel: str) -> np.ndarray:
        """Reads the small dataset ``<session>/<rel>`` whole; damage becomes a SeasonFormatError."""
        try:
            return self.group[rel][()]
        except (OSError, RuntimeError, ValueError, KeyError, MemoryError) as e:
            raise self.season.error(f"cannot read: {_h5_reason(e)}", f"{self.path}/{rel}") from None

    @property
    def timestamp_s(self) -> np.ndarray | None:
        if "timestamp_s" not in self.group:
            return None
        return self._read_table("timestamp_s").astype(np.float64)

    @property
    def has_truth(self) -> bool:
        return "truth" in self.group and isinstance(self.group["truth"], h5py.Group)

    def truth(self, key: str) -> np.ndarray | None:
        """Reads ``truth/<key>`` if present, else None."""
        if not self.has_truth or key not in self.group["truth"]:
            return None
        return self._read_table(f"truth/{key}")

    def read(self, start: int, stop: int, out: np.ndarray | None = None) -> np.ndarray:
        """Reads frames ``[start, stop)`` (into ``out`` if given)."""
        stop = min(stop, self.n_frames)
        n = max(stop - start, 0)
        if out is None:
            out = np.empty((n,) + self.frame_shape, self.dtype)
        if n == 0:
            return out[:0]
        if self._fast_read(start, stop, out[:n]):
            return out[:n]
        return self._h5_read(start, stop, out)

    def _h5_read(self, start: int, stop: int, out: np.ndarray) -> np.ndarray:
        """Reads frames ``[start, stop)`` into ``out`` through h5py (which reports any damage)."""
        n = stop - start
        try:
            self.dataset.read_direct(out, np.s_[start:stop], np.s_[0:n])
        except (OSError, ValueError, RuntimeError) as e:
            raise self.season.error(
                f"cannot read frames {start}..{stop - 1}: {_h5_reason(e)}", self.frames_path
            ) from None
        return out[:n]

    def read_frames(self, frames) -> np.ndarray:
        """Reads the frames of index ``frames`` (e.g. a sample spread over the session),
        decoding their chunks in parallel where :mod:`cropheight_jax.io.chunks` applies.

        Returns:
          ``(len(frames), *frame_shape)`` array in native byte order.
        """
        frames = [int(i) for i in frames]
        out = aligned_zeros((len(frames),) + self.frame_shape, self.dtype)
        bad = [i for i in frames if not 0 <= i < self.n_frames]
        if bad:
            raise self.season.error(f"frame {bad[0]} is out of range (the session has "
                                    f"{self.n_frames} frames)", self.frames_path)
        dec = self._chunk_decoder()
        if dec and len(frames) > 1:
            try:
                dec.read_frames(frames, out)
                return out
            except Exception:  # noqa: BLE001 - the normal path reads and reports any damage
                pass
        for k, i in enumerate(frames):
            self.read(i, i + 1, out=out[k:k + 1])
        return out

    def _fast_read(self, start: int, stop: int, out: np.ndarray) -> bool:
        """Decodes compressed whole-frame chunks in parallel (:mod:`cropheight_jax.io.chunks`);
        False where that does not apply or fails (h5py then reads, and reports any damage)."""
        dec = self._chunk_decoder()
        if not dec or out.dtype != self.dtype:
            return False
        try:
            dec.read(start, stop, out)
        except Exception:  # noqa: BLE001 - any problem: the normal path reads and reports it
            return False
        return True

    def _start_read(self, start: int, stop: int, out: np.ndarray):
        """Starts reading frames ``[start, stop)`` into ``out``; returns the function that
        completes the read (``out`` is filled once it returns). With the parallel decoder
        the chunks decode in the pool meanwhile; elsewhere, and after a failed decode,
        the completion reads through h5py."""
        dec = self._chunk_decoder()
        futures = None
        if dec and out.dtype == self.dtype and stop > start:
            try:
                futures = dec.submit(start, stop, out)
            except Exception:  # noqa: BLE001 - the normal path reads and reports it
                futures = None
        if futures is None:
            return lambda: self.read(start, stop, out=out)

        def finish():
            try:
                dec.wait(futures)
            except Exception:  # noqa: BLE001 - every job has ended: h5py reads and reports
                self._h5_read(start, stop, out)
        return finish

    def _chunk_decoder(self):
        """The session's :class:`~cropheight_jax.io.chunks.ChunkDecoder`, or False (made once)."""
        dec = getattr(self, "_decoder", None)
        if dec is None:
            from cropheight_jax.io.chunks import ChunkDecoder
            dec = self._decoder = ChunkDecoder.for_dataset(self.dataset) or False
        return dec

    def _decode_parallelism(self) -> int:
        """Frames the parallel decoder decodes at once: its threads for one frame per
        chunk (the project's files), else 1."""
        dec = self._chunk_decoder()
        if not dec or dec.frames_per_chunk != 1:
            return 1
        from cropheight_jax.io.chunks import decode_threads
        return decode_threads()

    def iter_batches(self, batch_size: int, *, start: int = 0, stop: int | None = None,
                     prefetch: int = 2) -> Iterator[Batch]:
        """Yields fixed-shape batches of frames ``[start, stop)``.

        With ``prefetch > 0`` and batches smaller than the decode pool (e.g. one
        1080p frame per batch), the reader thread reads several consecutive
        batches in one call so that their chunks decode in parallel; while it
        hands out one group, the next :data:`READ_AHEAD_GROUPS` groups decode
        (the pool never idles on a group's slowest frame). At most ``prefetch``
        batches wait in the queue, plus the groups being decoded. Batches are
        fresh arrays aligned to :data:`BUFFER_ALIGN` bytes (a jitted CPU call
        takes them without a copy); the reader never writes to one it handed out.

        Args:
          batch_size: B, frames per batch.
          start, stop: frame range (``stop`` defaults to the session's end).
          prefetch: batches read ahead by a background thread (0 = synchronous).
        """
        stop = self.n_frames if stop is None else min(stop, self.n_frames)
        pidx = self.plot_index
        starts = list(range(start, stop, batch_size))

        def start_group(ss: list[int]):
            e = min(ss[-1] + batch_size, stop)
            # fresh (never reused) and aligned: each batch goes to the jitted step in place
            buf = aligned_zeros((len(ss) * batch_size,) + self.frame_shape, self.dtype)
            return ss, buf, self._start_read(ss[0], e, buf[:e - ss[0]])

        def finish_group(ss: list[int], buf: np.ndarray, finish) -> list[Batch]:
            finish()
            out = []
            for i, s in enumerate(ss):
                n = min(s + batch_size, stop) - s
                valid = np.zeros(batch_size, bool)
                valid[:n] = True
                pi = np.full(batch_size, -1, np.int32)
                pi[:n] = pidx[s:s + n]
                out.append(Batch(s, buf[i * batch_size:(i + 1) * batch_size], valid, pi, n))
            return out

        if prefetch <= 0:
            for s in starts:
                yield finish_group(*start_group([s]))[0]
            return
        group = -(-self._decode_parallelism() // batch_size)   # ceil: batches per read

        def produce():
            # READ_AHEAD_GROUPS groups decode while the oldest one is handed out, so the
            # pool never waits for the slowest frame of a group
            inflight: collections.deque = collections.deque()
            for a in range(0, len(starts), group):
                inflight.append(start_group(starts[a:a + group]))
                if len(inflight) > READ_AHEAD_GROUPS:
                    yield from finish_group(*inflight.popleft())
            while inflight:
                yield from finish_group(*inflight.popleft())

        yield from prefetched(produce(), depth=prefetch)


def prefetched(items: Iterator, *, depth: int = 2) -> Iterator:
    """Runs ``items`` in a background thread, ``depth`` items ahead.

    Exceptions raised while producing an item are re-raised in the consumer.
    h5py serialises its own calls, so one reader thread overlaps decoding with
    the caller's compute (jitted XLA code releases the GIL).
    """
    q: queue.Queue = queue.Queue(maxsize=max(depth, 1))
    stop = threading.Event()
    done = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def worker():
        try:
            for it in items:
                if not put(("item", it)):
                    return
            put(("done", done))
        except BaseException as e:  # re-raised in the consumer
            put(("error", e))

    t = threading.Thread(target=worker, name="season-prefetch", daemon=True)
    t.start()
    try:
        while True:
            kind, val = q.get()
            if kind == "done":
                break
            if kind == "error":
                raise val
            yield val
    finally:
        stop.set()
        t.join(timeout=5)


def _short_attr(value: Any) -> str:
    """A short description of an attribute value for an error message."""
    if isinstance(value, (str, np.str_)):
        text = f"the string {str(value)!r}"
    elif isinstance(value, np.ndarray):
        text = f"{value.dtype} array of shape {value.shape}"
    else:
        text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _h5_reason(e: Exception) -> str:
    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return msg[:200]


class SeasonFile:
    """An open season file (read-only). Use as a context manager.

    Args:
      path: the ``.h5`` file.
      allow_external: allow external links, external raw storage and virtual
        datasets whose sources lie outside the file (refused by default).
      validate: check the whole file against format v1 first (metadata only)
        and raise on the first problem.
    """

    def __init__(self, path: str | os.PathLike, *, allow_external: bool = False,
                 validate: bool = True):
        self.path = os.fspath(path)
        self.allow_external = allow_external
        if not os.path.exists(self.path):
            raise SeasonFormatError("file not found", file=self.path)
        if os.path.isdir(self.path):
            raise SeasonFormatError("expected an HDF5 file, got a directory", file=self.path)
        from cropheight_jax.io.schema import special_file_kind
        special = special_file_kind(self.path)
        if special:  # opening a FIFO would block
            raise SeasonFormatError(f"expected a regular HDF5 file, got {special}", file=self.path)
        try:
            is_h5 = h5py.is_hdf5(self.path)
        except OSError as e:
            raise SeasonFormatError(f"cannot open: {_h5_reason(e)}", file=self.path) from None
        if not is_h5:
            raise SeasonFormatError("not an HDF5 file (expected a season file, format v1)",
                                    file=self.path)
        try:
            self.h5 = h5py.File(self.path, "r", locking=False)
        except OSError as e:
            raise SeasonFormatError(
                f"cannot open as HDF5 (truncated or damaged?): {_h5_reason(e)}",
                file=self.path) from None
        try:
            if validate:
                from cropheight_jax.io.schema import validate as _validate
                problems = _validate(self.h5, allow_external=allow_external)
                if problems:
                    more = (f" (and {len(problems) - 1} more; run validate_season.py to list "
                            f"them)" if len(problems) > 1 else "")
                    raise self.error(problems[0].message + more, problems[0].h5path)
            self._check_root()
            self.plots = self._read_plots()
            self.sessions = self._read_sessions()
        except BaseException:
            self.h5.close()
            raise

    def error(self, message: str, h5path: str | None = None) -> SeasonFormatError:
        return SeasonFormatError(message, file=self.path, h5path=h5path)

    def _check_root(self):
        a = self.h5.attrs
        if "format" not in a:
            raise self.error(f"missing attribute 'format' (expected {FORMAT_NAME!r})", "/")
        try:
            fmt = decode_str(a["format"])
        except (TypeError, UnicodeDecodeError):
            raise self.error(f"attribute 'format' must be the string {FORMAT_NAME!r}", "/") from None
        if fmt != FORMAT_NAME:
            raise self.error(f"attribute 'format' must be {FORMAT_NAME!r}, got {fmt!r}", "/")
        if "format_version" not in a:
            raise self.error("missing attribute 'format_version' (expected 1)", "/")
        v = np.asarray(a["format_version"])
        if v.shape != () or v.dtype.kind not in "iu" or int(v) != FORMAT_VERSION:
            raise self.error(f"attribute 'format_version' must be the integer {FORMAT_VERSION}, "
                             f"got {a['format_version']!r}", "/")
        if not self.allow_external:
            from cropheight_jax.io.schema import find_external_references
            refs = find_external_references(self.h5)
            if refs:
                p, what = refs[0]
                raise self.error(f"{what}; refused for safety (pass --allow-external "
                                 f"to read it)", p)

    def _read_plots(self) -> Plots:
        if "plots" not in self.h5 or "plot_id" not in self.h5["plots"]:
            raise self.error("missing dataset '/plots/plot_id'", "/plots/plot_id")
        g = self.h5["plots"]
        try:
            ids = read_str_array(g["plot_id"])
        except (TypeError, UnicodeDecodeError, AttributeError) as e:
            raise self.error(f"expected a 1-D UTF-8 string dataset: {e}", "/plots/plot_id") from None
        geno = None
        if "genotype" in g:
            try:
                geno = read_str_array(g["genotype"])
            except (TypeError, UnicodeDecodeError, AttributeError) as e:
                raise self.error(f"expected a 1-D UTF-8 string dataset: {e}",
                                 "/plots/genotype") from None
        extra = {}
        for k, ds in g.items():
            if k in ("plot_id", "genotype") or not isinstance(ds, h5py.Dataset):
                continue
            if ds.shape == (len(ids),):
                try:
                    extra[k] = (np.array(read_str_array(ds), dtype=object)
                                if ds.dtype.kind in "SO" else ds[()])
                except (TypeError, UnicodeDecodeError):
                    continue
        return Plots(ids, geno, extra)

    def _read_sessions(self) -> dict[str, Session]:
        if "sessions" not in self.h5 or not isinstance(self.h5["sessions"], h5py.Group):
            raise self.error("missing group '/sessions'", "/sessions")
        out = {}
        for name in self.h5["sessions"]:
            if isinstance(name, bytes):  # h5py gives names that are not UTF-8 as bytes
                raise self.error(f"expected UTF-8 session names, got {name!r}", "/sessions")
            if not isinstance(self.h5["sessions"][name], h5py.Group):
                continue
            out[name] = Session(self, name)
        return out

    def close(self):
        self.h5.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_season(path, *, allow_external: bool = False, validate: bool = True) -> SeasonFile:
    """Opens a season file read-only (see :class:`SeasonFile`)."""
    return SeasonFile(path, allow_external=allow_external, validate=validate)
