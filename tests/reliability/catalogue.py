"""The catalogue of bad inputs: every one goes through the real command line
(``scripts/process_season.py``) and must end in its documented behaviour.

A :class:`Case` is data: a maker that writes the inputs into an empty
directory and returns the command-line arguments, the expected exit code, the
substrings the error line must hold, the HDF5 path it must name and, for
inputs that are not errors (no crop, no valid depth), the check that the tables
hold only ``n = 0`` rows. :func:`run_case` runs a case (in a subprocess, or
in-process through :func:`cropheight_jax.cli.main` where the suite wants
speed) and :func:`check` lists every way the outcome departs from the case;
``tests/reliability/test_catalogue.py`` and ``scripts/stress.py`` share them.

Rules every error case must meet (:func:`check`):

* exit code 2 (argparse's own errors also exit 2);
* no ``Traceback`` on stderr (``--debug`` shows one);
* exactly one ``error:`` line, naming the file (input, config or output
  path), the HDF5 path where there is one, and what was expected; any other
  line is a ``warning:`` (argparse adds its ``usage:`` line);
* nothing in ``--out`` that looks complete: no ``run.json``,
  ``plot_heights.csv``, ``plot_heights.parquet``, ``plot_histograms.csv`` or
  ``frames.h5``.

Inputs that are not errors (all-zero depth, side frames without crop, N = 0)
exit 0 with a ``warning:`` giving counts, complete outputs, and table rows
with ``n = 0`` and empty statistics: a missing height is NaN, never invented.

Frames are tiny (32 x 40, the validator's minimum is 32 x 32) so that one case
costs one interpreter start, plus one compile per session shape when it
reaches a pipeline.
"""
from __future__ import annotations

import contextlib
import csv
import io
import os
import resource
import signal
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import h5py
import numpy as np

from tests.io import bad_files as B

REPO = Path(__file__).resolve().parents[2]
PROCESS = REPO / "scripts" / "process_season.py"
OUTPUT_NAMES = ("run.json", "plot_heights.csv", "plot_heights.parquet", "plot_histograms.csv",
                "frames.h5")
GiB = 1 << 30
STR = B.STR
HW = B.FRAME_HW


# ---------------------------------------------------------------------------- the case type

@dataclass(frozen=True)
class Case:
    """One catalogue entry.

    Attributes:
      name: unique identifier.
      make: ``make(dir) -> args`` writes the inputs into the empty directory
        ``dir`` and returns the arguments after ``process_season.py``; the
        runner adds ``--out dir/out --quiet`` unless ``--out`` is there.
      expect: the expected behaviour in words (printed by scripts/stress.py).
      exit_code: expected exit status.
      stderr: substrings the error line (exit != 0) or stderr (exit 0) holds.
      h5path: the HDF5 path the error line names (``file: h5path: message``).
      names: what the error line names first: ``"input"`` (the season file),
        ``"config"``, ``"out"`` or ``None`` (argparse errors name the option).
      argparse: the error comes from argparse (a ``usage:`` line precedes it).
      needs: pipelines the case reaches (skipped while they are missing).
      nan_tables: exit 0, every plot row has n = 0 and frames.h5 holds only NaN.
      min_rows: exit 0: at least this many plot rows.
      midrun: the error surfaces while frames are read, after a checkpoint.
      memory_limit: RLIMIT_AS of the subprocess (bytes), or None.
      timeout: seconds before the run counts as hung.
      inprocess: the suite runs it in-process through ``cli.main`` (shares the
        jit caches: engine-level cases only); stress.py runs every case in a
        subprocess.
      known_issue: a defect outside this suite's files that the case exposes
        (the suite marks it xfail strict until it is fixed).
      env: extra environment variables of the run.
    """
    name: str
    make: Callable[[Path], list[str]]
    expect: str
    exit_code: int = 2
    stderr: tuple[str, ...] = ()
    h5path: str | None = None
    names: str | None = "input"
    argparse: bool = False
    needs: tuple[str, ...] = ()
    nan_tables: bool = False
    min_rows: int = 0
    midrun: bool = False
    memory_limit: int | None = None
    timeout: float = 180.0
    inprocess: bool = False
    known_issue: str | None = None
    env: tuple[tuple[str, str], ...] = ()


@dataclass
class Outcome:
    """What a run did."""
    case: str
    code: int | None
    stdout: str
    stderr: str
    seconds: float
    dir: Path
    out: Path
    args: list[str]
    input: str | None
    config: str | None
    crashed: bool = False  # an exception escaped main() / the process died of a signal
    timed_out: bool = False


# ---------------------------------------------------------------------------- makers

def _season(maker: Callable, *extra: str, name: str = "season.h5") -> Callable[[Path], list]:
    """A maker of one season file ``dir/season.h5``, then ``extra`` arguments."""

    def make(d: Path) -> list[str]:
        p = d / name
        maker(p)
        return [str(p), *extra]

    make.__name__ = getattr(maker, "__name__", "make")
    return make


def _with_config(maker: Callable, toml: str, *extra: str) -> Callable[[Path], list]:
    def make(d: Path) -> list[str]:
        p = d / "season.h5"
        maker(p)
        c = d / "params.toml"
        c.write_text(toml)
        return [str(p), "--config", str(c), *extra]
    return make


def _session_group(f: h5py.File, name: str, modality: str, *, calibration=None,
                   date: str = "2024-06-01") -> h5py.Group:
    g = f["sessions"].create_group(name)
    g.attrs["modality"] = modality
    g.attrs["date"] = date
    cal = calibration or (B.SIDE_CALIBRATION if modality == "side_rgb" else B.DEPTH_CALIBRATION)
    for k, v in cal.items():
        g.attrs[k] = float(v)
    return g


def smooth_depth_frames(n: int, hw=HW, seed: int = 3) -> np.ndarray:
    """(n, H, W) uint16: a plausible depth scene (ground plane + plants), compressible."""
    rng = np.random.default_rng(seed)
    H, W = hw
    v = np.arange(H, dtype=np.float64)[:, None]
    base = 1500 + 40 * v + 0 * np.arange(W)[None, :]
    out = np.empty((n, H, W), np.uint16)
    for i in range(n):
        bumps = 300 * np.exp(-((np.arange(W) - rng.uniform(0, W)) / 4.0) ** 2)[None, :]
        out[i] = np.clip(base - bumps * (v < H / 2), 1, 60000).astype(np.uint16)
    return out


def sky_frames(n: int, hw=HW, seed: int = 4) -> np.ndarray:
    """(n, H, W, 3) uint8: blue sky with noise, no crop anywhere."""
    rng = np.random.default_rng(seed)
    sky = np.array([110, 160, 230], np.int16)
    f = sky + rng.integers(-6, 7, (n,) + tuple(hw) + (3,), dtype=np.int16)
    return np.clip(f, 0, 255).astype(np.uint8)


def crop_frames(n: int, hw=HW, seed: int = 5) -> np.ndarray:
    """(n, H, W, 3) uint8: sky above a golden crop whose top is near row H/3."""
    f = sky_frames(n, hw, seed)
    rng = np.random.default_rng(seed)
    H, W = hw
    for i in range(n):
        top = int(H // 3 + rng.integers(-2, 3))
        f[i, top:] = np.clip(np.array([200, 160, 60]) + rng.integers(-10, 11, (H - top, W, 3)),
                             0, 255)
    return f


def write_side_file(path, frames: np.ndarray, plot_index: np.ndarray, *, compression="lzf",
                    chunks=True, name="side") -> None:
    with h5py.File(path, "w") as f:
        B.write_base_root(f)
        g = _session_group(f, name, "side_rgb")
        n = frames.shape[0]
        kw = dict(chunks=(1,) + frames.shape[1:], maxshape=(None,) + frames.shape[1:]) \
            if chunks else {}
        if compression:
            kw["compression"] = compression
        g.create_dataset("rgb", data=frames, **kw)
        g.create_dataset("plot_index", data=np.asarray(plot_index, np.int32))
        if n:
            g.create_dataset("timestamp_s", data=np.arange(n, dtype=np.float64) * 0.1)


def write_depth_file(path, frames: np.ndarray, plot_index: np.ndarray, *, compression="lzf",
                     truth: bool = True, name="depth") -> None:
    with h5py.File(path, "w") as f:
        B.write_base_root(f)
        g = _session_group(f, name, "depth", date="2024-06-02")
        kw = dict(chunks=(1,) + frames.shape[1:], maxshape=(None,) + frames.shape[1:])
        if compression:
            kw["compression"] = compression
        g.create_dataset("depth", data=frames, **kw)
        g.create_dataset("plot_index", data=np.asarray(plot_index, np.int32))
        if truth:
            t = g.create_group("truth")
            t.create_dataset("plant_height_m", data=np.linspace(0.5, 0.8, B.M).astype(np.float32),
                             chunks=(2,), compression="gzip")
            t.create_dataset("plant_plot_index", data=B.PLANT_PLOT_INDEX)


def flip_chunk_bytes(path, h5path: str, chunk: int, *, nbytes: int = 8) -> int:
    """Flips ``nbytes`` bytes in the middle of chunk ``chunk`` of a chunked,
    compressed dataset (in the file's bytes, as a bad disk sector would).
    Returns the file offset of the first flipped byte."""
    with h5py.File(path, "r") as f:
        info = f[h5path].id.get_chunk_info(chunk)
        off, size = int(info.byte_offset), int(info.size)
    at = off + size // 2 - nbytes // 2
    with open(path, "r+b") as fh:
        fh.seek(at)
        b = bytearray(fh.read(nbytes))
        fh.seek(at)
        fh.write(bytes(x ^ 0xA5 for x in b))
    return at


# ---- corrupted compressed data (surfaces when frames are read, mid-run)

N_CORRUPT = 10


def make_corrupt_depth_chunk(path) -> None:
    """gzip depth frames, frame 7's chunk damaged: frames 0-6 process first."""
    write_depth_file(path, smooth_depth_frames(N_CORRUPT),
                     np.repeat(np.arange(B.P), 4)[:N_CORRUPT], compression="gzip")
    flip_chunk_bytes(path, "/sessions/depth/depth", 7)


def make_corrupt_side_chunk(path) -> None:
    """gzip rgb frames, frame 7's chunk damaged (not one of the band-sample frames)."""
    write_side_file(path, crop_frames(N_CORRUPT), np.repeat(np.arange(B.P), 4)[:N_CORRUPT],
                    compression="gzip")
    flip_chunk_bytes(path, "/sessions/side/rgb", 7)


def make_corrupt_lzf_chunk(path) -> None:
    """lzf + fletcher32 rgb frames, frame 3's chunk damaged (checksum catches it)."""
    frames = crop_frames(6)
    with h5py.File(path, "w") as f:
        B.write_base_root(f)
        g = _session_group(f, "side", "side_rgb")
        g.create_dataset("rgb", data=frames, chunks=(1,) + frames.shape[1:], compression="lzf",
                         fletcher32=True)
        g.create_dataset("plot_index", data=np.array([0, 0, 1, 1, 2, 2], np.int32))
    flip_chunk_bytes(path, "/sessions/side/rgb", 3)


def make_corrupt_plot_index_chunk(path) -> None:
    """plot_index gzip-compressed in chunks of 2, one chunk damaged."""
    B.make_valid_depth(path)
    with h5py.File(path, "a") as f:
        g = f["sessions/depth"]
        del g["plot_index"]
        g.create_dataset("plot_index", data=B.DEPTH_PLOT_INDEX, chunks=(2,), compression="gzip")
    flip_chunk_bytes(path, "/sessions/depth/plot_index", 1, nbytes=4)


def make_corrupt_truth_chunk(path) -> None:
    """Valid frames; the optional truth/plant_height_m has a damaged gzip chunk."""
    write_depth_file(path, smooth_depth_frames(B.N_DEPTH), B.DEPTH_PLOT_INDEX)
    flip_chunk_bytes(path, "/sessions/depth/truth/plant_height_m", 1, nbytes=4)


def make_heap_loop(path) -> None:
    """A global-heap object header zeroed (index 0, size 0): libhdf5 2.0 loops
    forever on any variable-length string read of this file."""
    B.make_valid_depth(path)
    raw = bytearray(Path(path).read_bytes())
    at = raw.find(b"GCOL")
    raw[at + 16:at + 18] = b"\0\0"
    raw[at + 24:at + 32] = b"\0" * 8
    Path(path).write_bytes(bytes(raw))


def make_truncated_tail(path) -> None:
    """A valid file with its last 10 % cut off (metadata intact, data gone)."""
    write_depth_file(path, smooth_depth_frames(12), np.repeat(np.arange(B.P), 4),
                     compression=None)
    data = Path(path).read_bytes()
    Path(path).write_bytes(data[: int(len(data) * 0.9)])


# ---- absurd declared shapes (never written: must not allocate)

def make_absurd_frame_count(path) -> None:
    """10^9 declared frames (chunked, never written), plot_index likewise."""
    n = 10**9
    with h5py.File(path, "w") as f:
        B.write_base_root(f)
        g = _session_group(f, "huge", "side_rgb")
        g.create_dataset("rgb", shape=(n,) + HW + (3,), dtype=np.uint8, chunks=(1,) + HW + (3,),
                         compression="lzf")
        g.create_dataset("plot_index", shape=(n,), dtype=np.int32, chunks=(1 << 20,), fillvalue=0)


def make_absurd_frame_size(path) -> None:
    """Two declared depth frames of 10^5 x 10^5 pixels (40 GB), never written."""
    with h5py.File(path, "w") as f:
        B.write_base_root(f)
        g = _session_group(f, "huge", "depth")
        g.create_dataset("depth", shape=(2, 100_000, 100_000), dtype=np.uint16,
                         chunks=(1, 1024, 1024), compression="gzip")
        g.create_dataset("plot_index", data=np.array([0, 1], np.int32))


def make_partially_written_frames(path) -> None:
    """An interrupted writer: 12 frames declared, only the first 5 written."""
    with h5py.File(path, "w") as f:
        B.write_base_root(f)
        g = _session_group(f, "depth", "depth")
        ds = g.create_dataset("depth", shape=(12,) + HW, dtype=np.uint16, chunks=(1,) + HW,
                              compression="lzf")
        ds[:5] = smooth_depth_frames(5)
        g.create_dataset("plot_index", data=np.repeat(np.arange(B.P), 4).astype(np.int32))


# ---- strings and names

def _mutate(base: Callable, fn: Callable[[h5py.File], None]) -> Callable:
    def make(path) -> None:
        base(path)
        with h5py.File(path, "a") as f:
            fn(f)
    return make


def _non_utf8_session_name(f: h5py.File) -> None:
    h5py.h5o.link(f["sessions/depth"].id, f["sessions"].id, b"dep\xffth")
    del f["sessions/depth"]


def _non_utf8_attr(path: str, key: str) -> Callable[[h5py.File], None]:
    def fn(f):
        f[path].attrs[key] = np.bytes_(b"side\xff_rgb")
    return fn


def _hard_link_cycle(f: h5py.File) -> None:
    g = f.create_group("extra")
    g.create_group("inner")["loop"] = g  # /extra/inner/loop -> /extra


def _soft_link_dangling(f: h5py.File) -> None:
    del f["sessions/depth/plot_index"]
    f["sessions/depth/plot_index"] = h5py.SoftLink("/nowhere/plot_index")


def _soft_link_loop(f: h5py.File) -> None:
    del f["sessions/depth/plot_index"]
    f["sessions/depth/plot_index"] = h5py.SoftLink("/sessions/depth/plot_index")


def _null_rgb(f: h5py.File) -> None:
    del f["sessions/side/rgb"]
    f["sessions/side"].create_dataset("rgb", data=h5py.Empty(np.uint8))


def _scalar_depth(f: h5py.File) -> None:
    del f["sessions/depth/depth"]
    f["sessions/depth"].create_dataset("depth", data=np.uint16(7))


def _sessions_is_dataset(f: h5py.File) -> None:
    del f["sessions"]
    f.create_dataset("sessions", data=np.arange(3))


def _rgb_compound(f: h5py.File) -> None:
    del f["sessions/side/rgb"]
    dt = np.dtype([("r", "u1"), ("g", "u1"), ("b", "u1")])
    f["sessions/side"].create_dataset("rgb", shape=(B.N_SIDE,) + HW, dtype=dt)


def _date_bytes_non_utf8(f: h5py.File) -> None:
    f["sessions/depth"].attrs["date"] = np.bytes_(b"2024-06-\xff2")


def _genotype_non_utf8(f: h5py.File) -> None:
    del f["plots/genotype"]
    f["plots"].create_dataset("genotype", data=np.array([b"A", b"\xc3(", b"C"]))


def _modality_array(f: h5py.File) -> None:
    f["sessions/depth"].attrs["modality"] = np.array(["depth", "depth"], dtype=object)


def _pitch_string(f: h5py.File) -> None:
    f["sessions/depth"].attrs["camera_pitch_deg"] = "thirty"


def _format_version_array(f: h5py.File) -> None:
    f.attrs["format_version"] = np.array([1, 1])


# ---- not errors: no measurement at all, N = 0, one frame, odd but valid content

def make_all_zero_depth(path) -> None:
    """A depth session whose every pixel is 0 (no measurement)."""
    write_depth_file(path, np.zeros((B.N_DEPTH,) + HW, np.uint16), B.DEPTH_PLOT_INDEX)


def make_all_zero_depth_row_distance(path) -> None:
    """:func:`make_all_zero_depth` with the optional ``row_distance_m`` attribute set."""
    make_all_zero_depth(path)
    with h5py.File(path, "a") as f:
        f["sessions/depth"].attrs["row_distance_m"] = B.ROW_DISTANCE_M


def make_all_sky_side(path) -> None:
    """Side frames of sky only: no crop anywhere."""
    write_side_file(path, sky_frames(B.N_SIDE), B.SIDE_PLOT_INDEX)


def make_gray_side(path) -> None:
    """Side frames without any colour (a grey card / lens cap): no crop hue to find."""
    g = np.random.default_rng(6).integers(90, 110, (B.N_SIDE,) + HW + (1,), dtype=np.uint8)
    write_side_file(path, np.repeat(g, 3, axis=-1), B.SIDE_PLOT_INDEX)


def make_black_side(path) -> None:
    """All-black side frames (lens cap, night): no chromatic pixel at all."""
    write_side_file(path, np.zeros((B.N_SIDE,) + HW + (3,), np.uint8), B.SIDE_PLOT_INDEX)


def make_empty_side_session(path) -> None:
    """A side_rgb session with N = 0 frames."""
    write_side_file(path, np.zeros((0,) + HW + (3,), np.uint8), np.zeros(0, np.int32))


def make_empty_depth_session(path) -> None:
    """A depth session with N = 0 frames (and no truth)."""
    write_depth_file(path, np.zeros((0,) + HW, np.uint16), np.zeros(0, np.int32), truth=False)


def make_one_frame_side(path) -> None:
    write_side_file(path, crop_frames(1), np.array([1], np.int32))


def make_one_frame_depth(path) -> None:
    write_depth_file(path, smooth_depth_frames(1), np.array([1], np.int32), truth=False)


def make_extra_columns_shadowing(path) -> None:
    """/plots carries extra columns named like output columns (mean_m, n, session)
    and a 2-D one: they must not overwrite measured values."""
    make_all_zero_depth(path)
    with h5py.File(path, "a") as f:
        g = f["plots"]
        g.create_dataset("mean_m", data=np.full(B.P, 9.0))
        g.create_dataset("n", data=np.full(B.P, 99, np.int32))
        g.create_dataset("session", data=np.array(["x"] * B.P, object), dtype=STR)
        g.create_dataset("xy", data=np.zeros((B.P, 2)))


def make_hard_link_cycle(path) -> None:
    make_all_zero_depth(path)
    with h5py.File(path, "a") as f:
        _hard_link_cycle(f)


# ---- command lines

def _valid_depth(d: Path) -> Path:
    p = d / "season.h5"
    B.make_valid_depth(p)
    return p


def args_nonexistent(d: Path) -> list[str]:
    return [str(d / "no_such_file.h5")]


def args_directory(d: Path) -> list[str]:
    (d / "a_dir.h5").mkdir()
    return [str(d / "a_dir.h5")]


def args_fifo(d: Path) -> list[str]:
    os.mkfifo(d / "pipe.h5")  # opening it for reading would block until a writer comes
    return [str(d / "pipe.h5")]


def args_device(d: Path) -> list[str]:
    return ["/dev/zero"]


def args_batch_zero(d: Path) -> list[str]:
    return [str(_valid_depth(d)), "--batch", "0"]


def args_batch_text(d: Path) -> list[str]:
    return [str(_valid_depth(d)), "--batch", "eight"]


def _config(d: Path, text: str) -> list[str]:
    c = d / "params.toml"
    c.write_text(text)
    return [str(_valid_depth(d)), "--config", str(c)]


def args_unknown_config_key(d: Path) -> list[str]:
    return _config(d, "[engine]\nbatch_sise = 4\n")


def args_unknown_config_table(d: Path) -> list[str]:
    return _config(d, "[engines]\nbatch_size = 4\n")


def args_bad_toml(d: Path) -> list[str]:
    return _config(d, "[engine\nbatch_size = = 4\n")


def args_config_wrong_type(d: Path) -> list[str]:
    return _config(d, '[engine]\nbatch_size = "four"\n')


def args_config_bad_value(d: Path) -> list[str]:
    return _config(d, "[engine]\nbatch_size = 0\n")


def args_config_missing(d: Path) -> list[str]:
    return [str(_valid_depth(d)), "--config", str(d / "missing.toml")]


def args_config_not_utf8(d: Path) -> list[str]:
    c = d / "params.toml"
    c.write_bytes(b"[engine]\nbatch_size = 4 # \xff\xfe\n")
    return [str(_valid_depth(d)), "--config", str(c)]


def args_unknown_session(d: Path) -> list[str]:
    return [str(_valid_depth(d)), "--sessions", "depth", "nope"]


def args_out_parent_is_file(d: Path) -> list[str]:
    (d / "afile").write_text("x")
    return [str(_valid_depth(d)), "--out", str(d / "afile" / "out")]


def args_out_is_file(d: Path) -> list[str]:
    (d / "out").write_text("x")
    return [str(_valid_depth(d)), "--out", str(d / "out")]


def args_out_in_proc(d: Path) -> list[str]:
    return [str(_valid_depth(d)), "--out", "/proc/cropheight_out"]


def args_no_field(d: Path) -> list[str]:
    return []


# ---------------------------------------------------------------------------- the catalogue

def _from_bad_files() -> list[Case]:
    """Every broken file of tests/io/bad_files.py (rejected before any pipeline runs)."""
    out = []
    for name, (maker, h5path, message) in B.CASES.items():
        out.append(Case(f"bf_{name}", _season(maker), expect=f"error at {h5path}: {message}",
                        stderr=(message,), h5path=h5path))
    return out


DEPTH, SIDE = "/sessions/depth", "/sessions/side"
CFG_MIDRUN = "[engine]\nbatch_size = 1\ncheckpoint_every = 1\nprefetch = 0\nband_sample_frames = 2\n"

CASES_LIST: list[Case] = _from_bad_files() + [
    # ---- damaged data, found while frames are read
    Case("corrupt_depth_chunk", _with_config(make_corrupt_depth_chunk, CFG_MIDRUN),
         expect="gzip chunk of frame 7 damaged: error when frame 7 is read, after checkpoints",
         stderr=("cannot read frames 7..7",), h5path=f"{DEPTH}/depth", needs=("depth",),
         midrun=True),
    Case("corrupt_side_chunk", _with_config(make_corrupt_side_chunk, CFG_MIDRUN),
         expect="gzip chunk of frame 7 damaged: error when frame 7 is read, after checkpoints",
         stderr=("cannot read frames 7..7",), h5path=f"{SIDE}/rgb", needs=("side_rgb",),
         midrun=True),
    Case("corrupt_lzf_fletcher32_chunk", _season(make_corrupt_lzf_chunk),
         expect="lzf + fletcher32 chunk damaged: checksum error when the frame is read",
         stderr=("cannot read frames",), h5path=f"{SIDE}/rgb", needs=("side_rgb",),
         inprocess=True),
    Case("corrupt_plot_index_chunk", _season(make_corrupt_plot_index_chunk),
         expect="plot_index chunk damaged: error at validation",
         stderr=("cannot read",), h5path=f"{DEPTH}/plot_index"),
    Case("corrupt_truth_chunk", _season(make_corrupt_truth_chunk),
         expect="optional truth table damaged: error naming it, no tables",
         stderr=("cannot read",), h5path=f"{DEPTH}/truth/plant_height_m", needs=("depth",),
         inprocess=True),
    Case("heap_loop", _season(make_heap_loop),
         expect="damaged global heap that hangs libhdf5: the isolated pre-flight gives up "
                "after its time limit (5 s here) with one error",
         stderr=("could not read within 5 s",), h5path="/", timeout=60,
         env=(("CROPHEIGHT_PREFLIGHT_TIMEOUT_S", "5"),)),
    Case("truncated_tail", _season(make_truncated_tail),
         expect="last 10 % of the file missing: error at open, no tables",
         stderr=("truncated file",), h5path="/"),
    # ---- absurd declared shapes: refused without allocating (4 GiB address-space limit)
    Case("absurd_frame_count", _season(make_absurd_frame_count),
         expect="10^9 frames declared, none written: refused at validation, no allocation",
         stderr=("0 of 1000000000 chunks written",), h5path="/sessions/huge/rgb",
         memory_limit=4 * GiB, timeout=60),
    Case("absurd_frame_size", _season(make_absurd_frame_size),
         expect="2 frames of 10^5 x 10^5 declared, none written: refused, no allocation",
         stderr=("chunks written",), h5path="/sessions/huge/depth",
         memory_limit=4 * GiB, timeout=60),
    Case("partially_written_frames", _season(make_partially_written_frames),
         expect="interrupted writer (5 of 12 frames written): refused, unwritten frames "
                "are not read as fill values",
         stderr=("5 of 12 chunks written",), h5path=f"{DEPTH}/depth"),
    # ---- strings, names, links, odd dataspaces
    Case("non_utf8_session_name", _season(_mutate(B.make_valid_depth, _non_utf8_session_name)),
         expect="session name not UTF-8: error at /sessions",
         stderr=("UTF-8",), h5path="/sessions"),
    Case("non_utf8_modality", _season(_mutate(B.make_valid_side, _non_utf8_attr(SIDE, "modality"))),
         expect="modality attribute bytes not UTF-8: error", stderr=("not UTF-8",), h5path=SIDE),
    Case("non_utf8_date", _season(_mutate(B.make_valid_depth, _date_bytes_non_utf8)),
         expect="date attribute bytes not UTF-8: error", stderr=("not UTF-8",), h5path=DEPTH),
    Case("non_utf8_genotype", _season(_mutate(B.make_valid_depth, _genotype_non_utf8)),
         expect="genotype bytes not UTF-8: error", stderr=("not UTF-8",),
         h5path="/plots/genotype"),
    Case("modality_array", _season(_mutate(B.make_valid_depth, _modality_array)),
         expect="modality is an array of strings: error", stderr=("modality",), h5path=DEPTH),
    Case("pitch_string", _season(_mutate(B.make_valid_depth, _pitch_string)),
         expect="camera_pitch_deg is a string: error",
         stderr=("'camera_pitch_deg': expected a finite number",), h5path=DEPTH),
    Case("format_version_array", _season(_mutate(B.make_valid_depth, _format_version_array)),
         expect="format_version is an array: error", stderr=("format_version",), h5path="/"),
    Case("dangling_soft_link", _season(_mutate(B.make_valid_depth, _soft_link_dangling)),
         expect="plot_index is a dangling soft link: error", stderr=("dangling",),
         h5path=f"{DEPTH}/plot_index"),
    Case("soft_link_loop", _season(_mutate(B.make_valid_depth, _soft_link_loop)),
         expect="plot_index is a soft link to itself: error", stderr=("cannot read",),
         h5path=f"{DEPTH}/plot_index"),
    Case("null_dataspace_rgb", _season(_mutate(B.make_valid_side, _null_rgb)),
         expect="rgb has a null dataspace: error", stderr=("null",), h5path=f"{SIDE}/rgb"),
    Case("scalar_depth", _season(_mutate(B.make_valid_depth, _scalar_depth)),
         expect="depth is a scalar: error", stderr=("rank 3",), h5path=f"{DEPTH}/depth"),
    Case("rgb_compound", _season(_mutate(B.make_valid_side, _rgb_compound)),
         expect="rgb has a compound dtype: error", stderr=("expected dtype uint8",),
         h5path=f"{SIDE}/rgb"),
    Case("sessions_is_dataset", _season(_mutate(B.make_valid_depth, _sessions_is_dataset)),
         expect="/sessions is a dataset: error", stderr=("expected a group",), h5path="/sessions"),
    Case("side_too_small_for_config",
         _with_config(B.make_valid_side, "[side_rgb]\npyramid_levels = 2\n"),
         expect="32 x 40 frames, config needs 57 x 57 (2 pyramid levels): error before any work",
         stderr=("expected frames of at least 57 x 57", "got 32 x 40"), h5path=f"{SIDE}/rgb",
         needs=("side_rgb",), inprocess=True),
    # ---- not errors
    Case("all_zero_depth", _season(make_all_zero_depth),
         expect="every depth pixel 0: exit 0, warning with counts, rows with n = 0, NaN frames",
         exit_code=0, stderr=("6 of 6 frames gave no height",), needs=("depth",),
         nan_tables=True, min_rows=6, inprocess=True),
    Case("depth_with_row_distance", _season(make_all_zero_depth_row_distance),
         expect="optional row_distance_m on an all-zero depth session: accepted, exit 0, "
                "rows with n = 0, NaN frames",
         exit_code=0, stderr=("6 of 6 frames gave no height",), needs=("depth",),
         nan_tables=True, min_rows=6, inprocess=True),
    Case("all_sky_side", _season(make_all_sky_side),
         expect="no crop in any frame: exit 0, warning with counts, rows with n = 0, NaN frames",
         exit_code=0, stderr=("of 5 frames gave no height",), needs=("side_rgb",),
         nan_tables=True, min_rows=3, inprocess=True),
    Case("gray_side", _season(make_gray_side),
         expect="colourless side frames (no hue to scan): exit 0, warning with counts, "
                "rows with n = 0, NaN frames",
         exit_code=0, stderr=("5 of 5 frames gave no height",), needs=("side_rgb",),
         nan_tables=True, min_rows=3, inprocess=True),
    Case("black_side", _season(make_black_side),
         expect="all-black side frames: exit 0, warning with counts, rows with n = 0, NaN frames",
         exit_code=0, stderr=("5 of 5 frames gave no height",), needs=("side_rgb",),
         nan_tables=True, min_rows=3, inprocess=True),
    Case("empty_side_session", _season(make_empty_side_session),
         expect="side session with N = 0: exit 0, warning 'no frames', no rows for it",
         exit_code=0, stderr=("no frames (N = 0)",), needs=("side_rgb",), inprocess=True),
    Case("empty_depth_session", _season(make_empty_depth_session),
         expect="depth session with N = 0: exit 0, warning 'no frames', no rows for it",
         exit_code=0, stderr=("no frames (N = 0)",), needs=("depth",), inprocess=True),
    Case("one_frame_side", _season(make_one_frame_side),
         expect="one side frame: processed normally, one row", exit_code=0,
         needs=("side_rgb",), min_rows=1, inprocess=True),
    Case("one_frame_depth", _season(make_one_frame_depth),
         expect="one depth frame: processed normally, rows for its plot", exit_code=0,
         needs=("depth",), min_rows=2, inprocess=True),
    Case("extra_columns_shadowing", _season(make_extra_columns_shadowing),
         expect="/plots/mean_m, n, session and a 2-D column: measured columns kept, "
                "extras renamed plots_*, still n = 0 rows", exit_code=0,
         stderr=("6 of 6 frames gave no height",), needs=("depth",), nan_tables=True,
         min_rows=6, inprocess=True),
    Case("hard_link_cycle", _season(make_hard_link_cycle),
         expect="an extra group containing a hard link to itself: ignored, exit 0",
         exit_code=0, stderr=("6 of 6 frames gave no height",), needs=("depth",),
         nan_tables=True, min_rows=6, inprocess=True),
    # ---- command lines
    Case("cli_nonexistent_file", args_nonexistent, expect="no such file: error naming it",
         stderr=("file not found",), h5path="/"),
    Case("cli_directory", args_directory, expect="a directory as input: error",
         stderr=("got a directory",), h5path="/"),
    Case("cli_fifo_input", args_fifo, expect="a named pipe as input: error, never opened",
         stderr=("expected a regular HDF5 file, got a FIFO",), h5path="/", timeout=30),
    Case("cli_device_input", args_device, expect="/dev/zero as input: error",
         stderr=("got a character device",), h5path="/", timeout=30),
    Case("cli_no_field", args_no_field, expect="no season file given: error", names=None,
         stderr=("no season file given",)),
    Case("cli_batch_zero", args_batch_zero, expect="--batch 0: argparse error", names=None,
         argparse=True, stderr=("--batch", "expected a positive integer, got '0'")),
    Case("cli_batch_text", args_batch_text, expect="--batch eight: argparse error", names=None,
         argparse=True, stderr=("--batch", "expected a positive integer, got 'eight'")),
    Case("cli_unknown_config_key", args_unknown_config_key, names="config",
         expect="unknown key in --config: error naming key and file",
         stderr=("unknown key 'engine.batch_sise'", "batch_size")),
    Case("cli_unknown_config_table", args_unknown_config_table, names="config",
         expect="unknown table in --config: error", stderr=("unknown table [engines]",)),
    Case("cli_bad_toml", args_bad_toml, names="config", expect="TOML syntax error: error",
         stderr=("not valid TOML",)),
    Case("cli_config_wrong_type", args_config_wrong_type, names="config",
         expect="batch_size = \"four\": error", stderr=("must be an integer",)),
    Case("cli_config_bad_value", args_config_bad_value, names="config",
         expect="batch_size = 0: error", stderr=("batch_size must be >= 1",)),
    Case("cli_config_missing", args_config_missing, names="config",
         expect="--config file missing: error", stderr=("config file not found",)),
    Case("cli_config_not_utf8", args_config_not_utf8, names="config",
         expect="--config not UTF-8: error", stderr=("not valid TOML",)),
    Case("cli_unknown_session", args_unknown_session,
         expect="--sessions nope: error listing the sessions",
         stderr=("no session named 'nope'", "depth"), h5path="/sessions"),
    Case("cli_out_parent_is_file", args_out_parent_is_file, names="out",
         expect="--out under a regular file: error", stderr=("cannot create directory",)),
    Case("cli_out_is_file", args_out_is_file, names="out",
         expect="--out is a regular file: error", stderr=("cannot create directory",)),
    Case("cli_out_in_proc", args_out_in_proc, names="out",
         expect="--out in /proc (not writable, even as root): error",
         stderr=("cannot create directory",)),
]

CASES: dict[str, Case] = {c.name: c for c in CASES_LIST}
assert len(CASES) == len(CASES_LIST), "duplicate case names"


# ---------------------------------------------------------------------------- running

def missing_pipelines(needs: Sequence[str]) -> list[str]:
    """The pipelines among ``needs`` that cannot be imported (yet)."""
    import importlib
    out = []
    for n in needs:
        try:
            importlib.import_module(f"cropheight_jax.pipelines.{n}")
        except ImportError:
            out.append(n)
    return out


def subprocess_env(extra: dict | None = None) -> dict:
    """The environment of a CLI subprocess: this checkout first on the path, and the
    test session's persistent compile cache (``CROPHEIGHT_TEST_COMPILE_CACHE``, made by
    tests/conftest.py: the cases that run their pipelines compile each shape once) or,
    outside the tests (scripts/stress.py), none: never the user's ~/.cache."""
    env = dict(os.environ)
    env["CROPHEIGHT_COMPILE_CACHE"] = os.environ.get("CROPHEIGHT_TEST_COMPILE_CACHE") or "off"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + ([env["PYTHONPATH"]]
                                                       if env.get("PYTHONPATH") else []))
    env.setdefault("JAX_PLATFORMS", "cpu")
    env.update(extra or {})
    return env


def limits(memory_limit: int | None = None, fsize_limit: int | None = None):
    """A ``preexec_fn`` setting RLIMIT_AS / RLIMIT_FSIZE (SIGXFSZ ignored, so a
    write past the limit fails with EFBIG, as on a full disk); None if neither
    is set (a plain spawn: no fork of a process that may run JAX threads)."""
    if memory_limit is None and fsize_limit is None:
        return None

    def fn():
        if memory_limit:
            resource.setrlimit(resource.RLIMIT_AS, (memory_limit, memory_limit))
        if fsize_limit is not None:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize_limit, fsize_limit))
    return fn


def _finish_args(case: Case, d: Path, args: list[str], debug: bool) -> tuple[list[str], Path]:
    args = list(args)
    if "--out" in args:
        out = Path(args[args.index("--out") + 1])
    else:
        out = d / "out"
        args += ["--out", str(out)]
    if "--quiet" not in args:
        args.append("--quiet")
    if debug:
        args.append("--debug")
    return args, out


def make_case(case: Case, d: Path, *, debug: bool = False) -> tuple[list[str], Path]:
    """Makes the case's inputs in the (empty) directory ``d``: the CLI's arguments and
    its output directory."""
    d = Path(d)
    d.mkdir(parents=True, exist_ok=True)
    return _finish_args(case, d, case.make(d), debug)


def run_case(case: Case, d: Path, *, inprocess: bool | None = None, debug: bool = False,
             env: dict | None = None, made: tuple[list[str], Path] | None = None) -> Outcome:
    """Makes the case's inputs in the (empty) directory ``d`` (unless ``made``, what
    :func:`make_case` returned for ``d``) and runs the CLI on them."""
    d = Path(d)
    args, out = made if made is not None else make_case(case, d, debug=debug)
    inp = args[0] if args and not args[0].startswith("-") else None
    cfg = args[args.index("--config") + 1] if "--config" in args else None
    inprocess = case.inprocess if inprocess is None else inprocess
    env = dict(case.env, **(env or {}))
    t0 = time.perf_counter()
    if inprocess:
        code, so, se, crashed = _run_inprocess(args)
        return Outcome(case.name, code, so, se, time.perf_counter() - t0, d, out, args, inp, cfg,
                       crashed=crashed)
    cmd = [sys.executable, str(PROCESS), *args]
    p = subprocess.Popen(cmd, cwd=d, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=subprocess_env(env), start_new_session=True,
                         preexec_fn=limits(case.memory_limit))
    timed_out = False
    try:
        so, se = p.communicate(timeout=case.timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        so, se = p.communicate()
        timed_out = True
    code = p.returncode
    crashed = code is not None and code < 0 and not timed_out  # died of a signal
    return Outcome(case.name, code, so, se, time.perf_counter() - t0, d, out, args, inp, cfg,
                   crashed=crashed, timed_out=timed_out)


def _run_inprocess(args: list[str]) -> tuple[int | None, str, str, bool]:
    from cropheight_jax.cli import main
    so, se = io.StringIO(), io.StringIO()
    crashed = False
    old = os.environ.get("CROPHEIGHT_COMPILE_CACHE")
    os.environ["CROPHEIGHT_COMPILE_CACHE"] = "off"  # never a cache in the test process
    with _restore_env("CROPHEIGHT_COMPILE_CACHE", old), contextlib.redirect_stdout(so), \
            contextlib.redirect_stderr(se):
        try:
            code = main(["process", *args])
        except SystemExit as e:  # argparse
            code = e.code if isinstance(e.code, int) else 2
        except BaseException:  # noqa: BLE001 - a crash is what we are looking for
            traceback.print_exc(file=se)
            code, crashed = 1, True
    return code, so.getvalue(), se.getvalue(), crashed


@contextlib.contextmanager
def _restore_env(key: str, old: str | None):
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = old


# ---------------------------------------------------------------------------- checking

def read_rows(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _named(case: Case, o: Outcome) -> str | None:
    return {"input": o.input, "config": o.config, "out": str(o.out), None: None}[case.names]


def check(case: Case, o: Outcome) -> list[str]:
    """Every way in which outcome ``o`` departs from ``case`` (empty: as documented)."""
    bad = []
    if o.timed_out:
        return [f"timed out after {case.timeout} s"]
    if o.crashed:
        bad.append(f"crashed (exit {o.code})")
    if "Traceback" in o.stderr:
        bad.append("traceback on stderr")
    if o.code != case.exit_code:
        bad.append(f"exit code {o.code}, expected {case.exit_code}")
    lines = [ln for ln in o.stderr.splitlines() if ln.strip()]
    if case.exit_code != 0:
        errors = [ln for ln in lines if ln.startswith("error: ") or ": error: " in ln]
        others = [ln for ln in lines if ln not in errors and not ln.startswith("warning: ")
                  and not (case.argparse and (ln.startswith("usage:") or ln.startswith(" ")))]
        if len(errors) != 1:
            bad.append(f"expected one error line, got {len(errors)}")
        if others:
            bad.append(f"stderr lines that are neither error nor warning: {others[:3]}")
        err = errors[0] if errors else ""
        named = _named(case, o)
        if named is not None and named not in err:
            bad.append(f"error line does not name {named!r}")
        if case.h5path is not None and f": {case.h5path}: " not in err:
            bad.append(f"error line does not name the HDF5 path {case.h5path!r}")
        for s in case.stderr:
            if s not in err:
                bad.append(f"error line lacks {s!r}")
        for name in OUTPUT_NAMES:
            if (o.out / name).exists() and o.out.is_dir():
                bad.append(f"{name} written although the run failed")
        if case.midrun:
            parts = list(o.out.glob(".work/s*/part_*.npz"))
            if not parts:
                bad.append("error did not surface mid-run (no checkpoint part before it)")
    else:
        for s in case.stderr:
            if s not in o.stderr:
                bad.append(f"stderr lacks {s!r}")
        if [ln for ln in lines if ln.startswith("error")]:
            bad.append("error line on a successful run")
        for name in OUTPUT_NAMES:
            if not (o.out / name).exists():
                bad.append(f"{name} missing after a successful run")
        if not bad:
            bad += _check_tables(case, o)
    if bad:
        tail = o.stderr.strip().splitlines()[-6:]
        bad.append("stderr tail: " + " | ".join(tail))
    return bad


def _check_tables(case: Case, o: Outcome) -> list[str]:
    bad = []
    rows = read_rows(o.out / "plot_heights.csv")
    if len(rows) < case.min_rows:
        bad.append(f"{len(rows)} plot rows, expected at least {case.min_rows}")
    for r in rows:
        for col in ("n", "mean_m"):
            if col not in r:
                bad.append(f"column {col} missing")
                return bad
    if case.nan_tables:
        for r in rows:
            if r["n"] != "0" or any(r[c] for c in ("mean_m", "std_m", "median_m", "p05_m",
                                                    "p95_m")):
                bad.append(f"row with a height where there is none: {r}")
                break
        hist = read_rows(o.out / "plot_histograms.csv")
        if hist:
            bad.append(f"{len(hist)} histogram rows where no height exists")
        with h5py.File(o.out / "frames.h5", "r") as f:
            for name, g in f["sessions"].items():
                for k in ("height_m", "top_row_px", "contour_m", "peak_height_m"):
                    if k in g and np.isfinite(g[k][()]).any():
                        bad.append(f"frames.h5 {name}/{k} holds finite values")
        if "warning:" not in o.stderr:
            bad.append("no warning for the missing heights")
    return bad
