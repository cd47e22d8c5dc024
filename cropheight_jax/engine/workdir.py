"""The output directory's work area: the run's manifest, each session's
checkpoints, per-frame parts and completion record, and resume.

Layout inside the output directory::

    OUT/.work/manifest.json   input fingerprint + config hash of the run in progress
    OUT/.work/sNNN/ckpt.npz   pipeline state + session parameters + position
    OUT/.work/sNNN/part_*.npz per-frame results, one file per checkpoint interval
    OUT/.work/sNNN/unit_*.done a finished Dask unit (distributed runs)
    OUT/.work/sNNN/done.json  the session's summary once it is complete

Every file is written to a temporary name and renamed; the work area is
renamed away before it is deleted, so a kill at any moment never leaves a
partial one that a resume would trust. Session names never become paths.
"""
from __future__ import annotations

import glob
import json
import os
import shutil
from typing import Iterator, Mapping

import numpy as np

from cropheight_jax.errors import OutputError
from cropheight_jax.io import results
from cropheight_jax.io.atomic import atomic_path

PART_PREFIX = "part_"


def makedirs(path: str) -> None:
    """Creates ``path`` (and parents); OutputError if it cannot be created or written."""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create directory: {e.strerror}", file=path) from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputError("output directory is not writable", file=path)


def save_npz(path: str, arrays: Mapping[str, np.ndarray]) -> None:
    """Writes ``arrays`` to ``path`` as .npz, atomically."""
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def load_npz(path: str) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def state_to_arrays(state) -> dict[str, np.ndarray]:
    """A pipeline state (NamedTuple of arrays) as checkpoint arrays (``state__<field>``)."""
    return {f"state__{k}": np.asarray(v) for k, v in state._asdict().items()}


def state_from_arrays(template, arrays: Mapping[str, np.ndarray]):
    """The state of ``template``'s type from checkpoint arrays."""
    return type(template)(**{k: np.asarray(arrays[f"state__{k}"]) for k in template._fields})


def remove_tree(path: str) -> None:
    """Removes a directory so that a kill half-way never leaves a partial one:
    renamed away first (atomic), then deleted."""
    parent, base = os.path.split(path)
    for old in glob.glob(os.path.join(parent, f".{base.lstrip('.')}.trash*")):
        delete(old)
    if not os.path.lexists(path):
        return
    trash = os.path.join(parent, f".{base.lstrip('.')}.trash{os.getpid()}")
    try:
        os.replace(path, trash)
    except OSError:
        trash = path
    delete(trash)


def delete(path: str) -> None:
    """Deletes a file or a directory tree, ignoring what is already gone."""
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            os.remove(path)
        except OSError:
            pass


class SessionWork:
    """One session's work directory (``OUT/.work/sNNN``)."""

    def __init__(self, path: str):
        self.path = path
        self.checkpoint_path = os.path.join(path, "ckpt.npz")
        self.done_path = os.path.join(path, "done.json")

    def create(self) -> None:
        makedirs(self.path)

    # ---- per-frame parts ------------------------------------------------------
    def part_paths(self) -> list[str]:
        """The parts' paths in frame order."""
        return sorted(glob.glob(os.path.join(self.path, f"{PART_PREFIX}*.npz")))

    @staticmethod
    def part_start(path: str) -> int:
        """The first frame of a part (from its name)."""
        return int(os.path.basename(path)[len(PART_PREFIX):len(PART_PREFIX) + 9])

    def save_part(self, start: int, arrays: Mapping[str, np.ndarray]) -> None:
        save_npz(os.path.join(self.path, f"{PART_PREFIX}{start:09d}.npz"), arrays)

    def drop_parts(self, start: int = 0, stop: int | None = None) -> None:
        """Deletes the parts that begin in ``[start, stop)`` (recomputed on resume)."""
        for p in self.part_paths():
            if start <= self.part_start(p) and (stop is None or self.part_start(p) < stop):
                os.remove(p)

    def iter_parts(self) -> Iterator[dict[str, np.ndarray]]:
        """The per-frame parts in frame order, one loaded at a time."""
        for p in self.part_paths():
            yield load_npz(p)

    # ---- checkpoint and completion -------------------------------------------
    def save_checkpoint(self, state, params: Mapping[str, np.ndarray], position: int) -> None:
        """The state after frame ``position`` with the session parameters (``state``
        None: parameters only)."""
        arrays = state_to_arrays(state) if state is not None else {}
        save_npz(self.checkpoint_path, dict(arrays, **params, position=np.int64(position)))

    def load_checkpoint(self) -> dict[str, np.ndarray] | None:
        """The last checkpoint's arrays, None if there is none."""
        return load_npz(self.checkpoint_path) if os.path.exists(self.checkpoint_path) else None

    def done(self) -> dict | None:
        """The session's summary if it is complete, else None."""
        if not os.path.exists(self.done_path):
            return None
        with open(self.done_path) as fh:
            return json.load(fh)

    def mark_done(self, summary: dict) -> None:
        results.write_json(self.done_path, summary)

    def clear(self) -> None:
        """Deletes every file of the session's work (a fresh start)."""
        for p in glob.glob(os.path.join(self.path, "*")):
            os.remove(p)

    # ---- Dask units -------------------------------------------------------------
    def unit_path(self, start: int) -> str:
        return os.path.join(self.path, f"unit_{start:09d}.done")

    def unit_records(self) -> list[dict]:
        out = []
        for p in sorted(glob.glob(os.path.join(self.path, "unit_*.done"))):
            with open(p) as fh:
                out.append(json.load(fh))
        return out


class RunWork:
    """The run's work area (``OUT/.work``): its manifest and one :class:`SessionWork` per session."""

    def __init__(self, out_dir: str):
        self.out_dir = out_dir
        self.path = os.path.join(out_dir, ".work")
        self.manifest_path = os.path.join(self.path, "manifest.json")

    def open(self, manifest: dict, *, resume: bool) -> bool:
        """Starts the run's work area, or continues the interrupted one with ``resume``.

        Returns:
          True when the run resumes (an earlier work area with the same manifest),
          False when it starts over (the old work area, if any, is removed).
        Raises:
          OutputError: ``resume`` and the interrupted run had another manifest.
        """
        if resume and os.path.exists(self.manifest_path):
            with open(self.manifest_path) as fh:
                old = json.load(fh)
            if old != manifest:
                raise OutputError("the interrupted run in this directory used another input, "
                                  "config or session list; run without --resume to start over",
                                  file=self.out_dir)
            return True
        remove_tree(self.path)
        makedirs(self.path)
        results.write_json(self.manifest_path, manifest)
        return False

    def session(self, index: int) -> SessionWork:
        """The work directory of the run's ``index``-th session (``sNNN``)."""
        return SessionWork(os.path.join(self.path, f"s{index:03d}"))

    def remove(self) -> None:
        remove_tree(self.path)
