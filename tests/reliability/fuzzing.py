"""Mutations of a small valid season file and the oracle they must satisfy
(shared by tests/reliability/test_fuzz.py and scripts/stress.py).

Mutations: byte flips at random offsets and truncations of the file's bytes
(a bad disk or an interrupted copy), and structural edits with h5py (deleting
or retyping attributes and datasets, replacing a dataset by a group, adding
links). The oracle (:func:`exercise`): the validator returns a list of
problems and never raises; :class:`SeasonFile` opens or raises
:class:`SeasonFormatError`, nothing else; reading every table and every frame
of an opened file raises nothing but :class:`SeasonFormatError`; and validator
and reader agree (a file without problems opens).
"""
from __future__ import annotations

import os
import random
from pathlib import Path

import h5py
import numpy as np

from cropheight_jax.errors import SeasonFormatError
from cropheight_jax.io.schema import Problem, preflight, validate
from cropheight_jax.io.season import SeasonFile
from tests.io import bad_files as B

STR = B.STR

#: Objects a structural mutation may touch (attributes live on groups and datasets).
OBJECTS = ("/", "/plots", "/plots/plot_id", "/plots/genotype", "/plots/row", "/sessions",
           B.SIDE, f"{B.SIDE}/rgb", f"{B.SIDE}/plot_index", f"{B.SIDE}/timestamp_s",
           f"{B.SIDE}/truth", f"{B.SIDE}/truth/height_m", f"{B.SIDE}/truth/top_row_px",
           B.DEPTH, f"{B.DEPTH}/depth", f"{B.DEPTH}/plot_index", f"{B.DEPTH}/truth",
           f"{B.DEPTH}/truth/plant_height_m", f"{B.DEPTH}/truth/plant_plot_index",
           f"{B.DEPTH}/truth/plant_x_m")
ATTRS = ("format", "format_version", "field", "modality", "date", "mm_per_px", "ground_row_px",
         "depth_scale_m", "fx", "fy", "cx", "cy", "camera_pitch_deg", "mast_height_m")


def base_bytes(path: Path, *, large: bool = False) -> bytes:
    """Bytes of the valid two-session base file (``large``: 12 frames of 64 x 80)."""
    if not large:
        B.make_valid_both(path)
    else:
        with h5py.File(path, "w") as f:
            B.write_base_root(f)
            for name, modality, frames in (
                    ("side", "side_rgb", B.side_frames(12, (64, 80))),
                    ("depth", "depth", B.depth_frames(12, (64, 80)))):
                g = f["sessions"].create_group(name)
                g.attrs["modality"] = modality
                g.attrs["date"] = "2024-06-01"
                cal = B.SIDE_CALIBRATION if modality == "side_rgb" else B.DEPTH_CALIBRATION
                for k, v in cal.items():
                    g.attrs[k] = float(v)
                g.create_dataset("rgb" if modality == "side_rgb" else "depth", data=frames,
                                 chunks=(2,) + frames.shape[1:],
                                 compression="gzip" if modality == "depth" else "lzf")
                g.create_dataset("plot_index", data=(np.arange(12) % 4 - 1).astype(np.int32),
                                 chunks=(4,), compression="gzip")
    return Path(path).read_bytes()


# ---------------------------------------------------------------------------- byte mutations

def flip_bytes(data: bytes, flips: list[tuple[float, int]]) -> bytes:
    """XORs byte ``int(pos * len)`` with ``mask`` (1..255) for each (pos, mask)."""
    b = bytearray(data)
    for pos, mask in flips:
        i = min(int(pos * len(b)), len(b) - 1)
        b[i] ^= mask or 1
    return bytes(b)


def truncate(data: bytes, frac: float) -> bytes:
    return data[: int(frac * len(data))]


# ---------------------------------------------------------------------------- structural mutations

def random_value(rng: random.Random):
    """A value of a random type for an attribute or a dataset."""
    k = rng.randrange(12)
    if k == 0:
        return "x" * rng.randrange(0, 4)
    if k == 1:
        return np.bytes_(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 6))))
    if k == 2:
        return np.int64(rng.choice([-1, 0, 1, 2, 2**31, -(2**40)]))
    if k == 3:
        return rng.choice([0.0, -1.0, float("nan"), float("inf"), 1e300, 0.5])
    if k == 4:
        return np.arange(rng.randrange(0, 5), dtype=rng.choice([np.int8, np.float32, np.uint64]))
    if k == 5:
        return h5py.Empty(rng.choice([np.float64, np.int32, "S1"]))
    if k == 6:
        return np.array(["a", "b"], dtype=object)
    if k == 7:
        return np.zeros((2, 2), dtype=np.uint8)
    if k == 8:
        return np.bool_(rng.random() < 0.5)
    if k == 9:
        return np.array([(1, 2.0)], dtype=[("a", "i4"), ("b", "f8")])
    if k == 10:
        return np.complex64(1 + 2j)
    return np.float16(rng.choice([1.0, -0.0, 65504.0]))


def mutate_structure(path: Path, ops: list[tuple[int, int, int]], seed: int) -> list[str]:
    """Applies structural edits ``(op, object index, attribute index)``; returns
    what was done (for the failure message)."""
    rng = random.Random(seed)
    done = []
    with h5py.File(path, "a") as f:
        for op, oi, ai in ops:
            p = OBJECTS[oi % len(OBJECTS)]
            parent, _, name = p.rpartition("/")
            parent = parent or "/"
            op %= 9
            try:
                if p not in f:
                    continue
                obj = f[p]
                if op == 0 and len(obj.attrs):  # delete an attribute
                    key = sorted(obj.attrs)[ai % len(obj.attrs)]
                    del obj.attrs[key]
                    done.append(f"del {p}@{key}")
                elif op == 1:  # (re)type an attribute
                    key = ATTRS[ai % len(ATTRS)]
                    obj.attrs[key] = random_value(rng)
                    done.append(f"set {p}@{key}")
                elif op == 2 and p != "/":  # delete the object
                    del f[p]
                    done.append(f"del {p}")
                elif op == 3 and isinstance(obj, h5py.Dataset):  # retype / reshape the dataset
                    attrs = dict(obj.attrs)
                    del f[p]
                    v = random_value(rng)
                    if isinstance(v, str):
                        v = np.array([v], dtype=object)
                    ds = f[parent].create_dataset(name, data=v)
                    for k, val in attrs.items():
                        ds.attrs[k] = val
                    done.append(f"retype {p}")
                elif op == 4 and isinstance(obj, h5py.Dataset):  # dataset -> group
                    del f[p]
                    f[parent].create_group(name)
                    done.append(f"group {p}")
                elif op == 5 and isinstance(obj, h5py.Dataset) and obj.ndim >= 1 \
                        and obj.shape[0] > 1:  # shorten along the first axis
                    data = obj[: obj.shape[0] // 2]
                    del f[p]
                    f[parent].create_dataset(name, data=data)
                    done.append(f"shorten {p}")
                elif op == 6 and isinstance(obj, h5py.Group):  # a hard-link cycle
                    obj[f"loop{ai}"] = obj
                    done.append(f"cycle {p}")
                elif op == 7 and p != "/":  # replace by a soft link (dangling or to a sibling)
                    target = rng.choice(["/nowhere", "/plots/plot_id", p, "/sessions"])
                    del f[p]
                    f[p] = h5py.SoftLink(target)
                    done.append(f"softlink {p} -> {target}")
                elif op == 8 and isinstance(obj, h5py.Group):  # an extra member, any name
                    nm = rng.choice(["extra", "..", "rgb", "depth", "plot_index", "truth"])
                    if nm not in obj:
                        obj.create_dataset(nm, data=random_value(rng)
                                           if rng.random() < 0.5 else np.zeros(3))
                        done.append(f"add {p}/{nm}")
            except (TypeError, ValueError, KeyError, OSError, RuntimeError) as e:
                done.append(f"(skipped {op} on {p}: {type(e).__name__})")
    return done


# ---------------------------------------------------------------------------- the oracle

class OracleFailure(AssertionError):
    """The reader or validator did something other than its documented errors."""


def exercise(path: Path, *, isolated: bool = False, prefetch: int = 0,
             timeout_s: float = 30.0) -> str:
    """Runs validator and reader over ``path``; returns ``"valid"``, ``"refused"``
    (problems found / SeasonFormatError) or ``"read-error"`` (frames or tables
    raised SeasonFormatError). Raises :class:`OracleFailure` otherwise.

    ``isolated``: validate with :func:`~cropheight_jax.io.schema.preflight` (a
    child process with a time limit, as the engine does) and open the file
    in-process only if it passes: for byte-level damage, which can make the
    HDF5 library itself loop forever. Otherwise (files h5py wrote) everything
    runs in-process, :func:`validate` and :class:`SeasonFile` on every file.
    """
    try:
        if isolated:
            problems = preflight(path, timeout_s=timeout_s)
            stored = preflight(path, require_stored=True, timeout_s=timeout_s) \
                if not problems else problems
        else:
            problems = validate(path)
            stored = validate(path, require_stored=True)
    except Exception as e:  # noqa: BLE001
        raise OracleFailure(f"validate raised {type(e).__name__}: {e}") from e
    for probs in (problems, stored):
        if not isinstance(probs, list) or not all(isinstance(p, Problem) for p in probs):
            raise OracleFailure(f"validate returned {probs!r}")
        for p in probs:
            if not isinstance(p.h5path, str) or "\n" in p.message:
                raise OracleFailure(f"malformed problem {p!r}")
    if isolated and problems:
        return "refused"
    try:
        season = SeasonFile(path)
    except SeasonFormatError as e:
        if not problems:
            raise OracleFailure(f"validate found no problem but the reader refused: {e}") from e
        _check_message(e)
        return "refused"
    except Exception as e:  # noqa: BLE001
        raise OracleFailure(f"SeasonFile raised {type(e).__name__}: {e}") from e
    if problems:
        season.close()
        raise OracleFailure(f"validate found {problems[:2]} but the reader opened the file")
    try:
        with season:
            for sess in season.sessions.values():
                sess.plot_index
                sess.timestamp_s
                for key in ("height_m", "top_row_px", "plant_height_m", "plant_plot_index"):
                    sess.truth(key)
                if stored:
                    continue  # the engine refuses these before reading frames
                for _ in sess.iter_batches(4, prefetch=prefetch):
                    pass
    except SeasonFormatError as e:
        _check_message(e)
        return "read-error"
    except Exception as e:  # noqa: BLE001
        raise OracleFailure(f"reading raised {type(e).__name__}: {e}") from e
    return "valid"


def _check_message(e: SeasonFormatError) -> None:
    text = str(e)
    if "\n" in text or not e.file:
        raise OracleFailure(f"error is not one line naming the file: {text!r}")


def exercise_bytes(data: bytes, workdir: Path, name: str = "fuzz.h5", **kw) -> str:
    p = Path(workdir) / name
    p.write_bytes(data)
    try:
        return exercise(p, **kw)
    finally:
        for q in Path(workdir).glob(f"{Path(name).stem}*"):
            try:
                os.remove(q)
            except OSError:
                pass
