"""Fault injection for the engine (shared by tests/reliability/test_faults.py
and scripts/stress.py): SIGKILL at random moments of a run, each followed by
``--resume``, and writes that fail as on a full disk.

Kill moments are drawn from four kinds, so that every phase is hit:

* ``delay``: a random time after the start (import, compile, any batch);
* ``parts``: when the k-th checkpoint part of the run has appeared;
* ``staging``: as soon as ``OUT/.staging`` exists (the final tables are being
  written), after a random 0-30 ms;
* ``final``: as soon as ``run.json`` is in place (the work directory is being
  removed).

After every kill the output directory must be consistent: if it holds
``run.json``, the sha256 of every output matches the one run.json records.
After the last resume the tables (``plot_heights.csv``,
``plot_histograms.csv``) must be byte-identical to those of an uninterrupted
run, and every dataset of ``frames.h5`` equal (NaN where NaN).
"""
from __future__ import annotations

import hashlib
import json
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from tests.reliability.catalogue import PROCESS, subprocess_env

TABLES = ("plot_heights.csv", "plot_histograms.csv")
KINDS = ("delay", "parts", "staging", "final")
CONFIG = "[engine]\nbatch_size = 2\ncheckpoint_every = 1\n"


def make_kill_field(path: Path, *, frames_per_plot: int = 6, n_plots: int = 2,
                    side_shape=(64, 96), depth_shape=(96, 128), seed: int = 3) -> Path:
    """A small two-session field (one side_rgb, one depth session) with truth."""
    from cropheight_jax.synth.field import make_synthetic_field
    make_synthetic_field(path, modality="both", n_plots=n_plots, frames_per_plot=frames_per_plot,
                         seed=seed, side_scenes=("wheat",), depth_setups=("A",),
                         side_shape=side_shape, depth_shape=depth_shape)
    return Path(path)


def cache_env(cache_dir: Path) -> dict:
    """Environment for runs that share the CLI's persistent XLA compile cache
    in ``cache_dir``. The reference run fills it, so killed runs mostly read
    it (a kill while JAX writes an entry can leave it truncated; JAX then
    warns and recompiles, which the checks allow)."""
    return {"CROPHEIGHT_COMPILE_CACHE": str(cache_dir)}


def _cmd(field: Path, out: Path, config: Path, *, resume: bool) -> list[str]:
    return [sys.executable, str(PROCESS), str(field), "--out", str(out), "--config", str(config),
            "--quiet"] + (["--resume"] if resume else [])


def run_to_end(field: Path, out: Path, config: Path, *, env: dict, resume: bool = False,
               timeout: float = 600, preexec_fn=None) -> subprocess.CompletedProcess:
    return subprocess.run(_cmd(field, out, config, resume=resume), capture_output=True,
                          text=True, timeout=timeout, env=subprocess_env(env),
                          preexec_fn=preexec_fn)


@dataclass
class KillReport:
    kills: list[str] = field(default_factory=list)      # "kind@seconds" of each kill
    missed: int = 0                                    # runs that ended before the kill
    problems: list[str] = field(default_factory=list)  # inconsistencies found
    final_rc: int | None = None
    final_stderr: str = ""


def _count_parts(out: Path) -> int:
    """Part files of the run in ``out`` so far (0 while a fresh run replaces ``.work``:
    it renames the old one away, so a directory being listed can vanish)."""
    try:
        return len(list(out.glob(".work/s*/part_*.npz")))
    except FileNotFoundError:
        return 0


def _kill_after(p: subprocess.Popen, out: Path, kind: str, rng: random.Random,
                t_ref: float) -> str | None:
    """Waits for the kind's moment, then SIGKILLs ``p``; returns what it did, or
    None if the run ended first."""
    t0 = time.perf_counter()
    deadline = t0 + max(60.0, 4 * t_ref)
    if kind == "delay":
        wait = rng.uniform(0.05, max(0.2, t_ref))
        while time.perf_counter() - t0 < wait:
            if p.poll() is not None:
                return None
            time.sleep(0.005)
    elif kind == "parts":
        before = _count_parts(out)
        want = before + rng.randint(1, 4)
        while _count_parts(out) < want:
            if p.poll() is not None or time.perf_counter() > deadline:
                return None
            time.sleep(0.002)
    elif kind == "staging":
        staging = out / ".staging"
        while not staging.exists():
            if p.poll() is not None or time.perf_counter() > deadline:
                return None
            time.sleep(0.0005)
        time.sleep(rng.uniform(0, 0.03))
    elif kind == "final":
        run_json = out / "run.json"
        while not run_json.exists():
            if p.poll() is not None or time.perf_counter() > deadline:
                return None
            time.sleep(0.0005)
    if p.poll() is not None:
        return None
    p.send_signal(signal.SIGKILL)
    p.wait()
    return f"{kind}@{time.perf_counter() - t0:.2f}s"


def consistency_problems(out: Path) -> list[str]:
    """A directory with run.json must hold exactly the outputs it records."""
    rj = out / "run.json"
    if not rj.exists():
        return []
    try:
        recorded = json.loads(rj.read_text())["outputs"]
    except (ValueError, KeyError) as e:
        return [f"run.json unreadable: {e}"]
    bad = []
    for name, sha in recorded.items():
        p = out / name
        if not p.exists():
            bad.append(f"run.json lists {name} which is missing")
        elif hashlib.sha256(p.read_bytes()).hexdigest() != sha:
            bad.append(f"{name} does not match the sha256 in run.json")
    return bad


def kill_and_resume(field: Path, out: Path, config: Path, *, kills: int, seed: int, env: dict,
                    t_ref: float, kinds=KINDS) -> KillReport:
    """Runs ``field`` into ``out``, SIGKILLing it ``kills`` times at random moments
    and resuming after each; finishes with an uninterrupted ``--resume``."""
    rng = random.Random(seed)
    rep = KillReport()
    plan = [kinds[i % len(kinds)] for i in range(kills)]
    rng.shuffle(plan)
    first = True
    attempts = 0
    while len(rep.kills) < kills and attempts < 3 * kills:
        kind = plan[len(rep.kills)]
        attempts += 1
        p = subprocess.Popen(_cmd(field, out, config, resume=not first),
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             env=subprocess_env(env))
        try:
            did = _kill_after(p, out, kind, rng, t_ref)
        except BaseException:       # never leave the run behind (its pipe open)
            p.kill()
            p.communicate()
            raise
        err = p.communicate()[1]
        if did is None:
            rep.missed += 1
            if p.returncode != 0:
                rep.problems.append(f"run ended with {p.returncode} before a {kind} kill: "
                                    f"{err.strip()[-300:]}")
            # it completed: start the next attempt from scratch so kills still land mid-run
            first = True
            continue
        first = False
        rep.kills.append(did)
        rep.problems += [f"after kill {did}: {b}" for b in consistency_problems(out)]
    r = run_to_end(field, out, config, env=env, resume=not first)
    rep.final_rc, rep.final_stderr = r.returncode, r.stderr
    rep.problems += consistency_problems(out)
    return rep


def table_mismatches(ref: Path, out: Path) -> list[str]:
    """Byte differences of the tables, and value differences of frames.h5 datasets."""
    bad = []
    for name in TABLES:
        if not (out / name).exists():
            bad.append(f"{name} missing")
        elif (out / name).read_bytes() != (ref / name).read_bytes():
            bad.append(f"{name} differs from the uninterrupted run")
    if not (out / "frames.h5").exists():
        return bad + ["frames.h5 missing"]
    with h5py.File(ref / "frames.h5", "r") as fa, h5py.File(out / "frames.h5", "r") as fb:
        names_a, names_b = [], []
        fa.visit(names_a.append)
        fb.visit(names_b.append)
        if sorted(names_a) != sorted(names_b):
            bad.append(f"frames.h5 objects differ: {sorted(set(names_a) ^ set(names_b))}")
        for n in names_a:
            if isinstance(fa[n], h5py.Dataset) and n in fb:
                a, b = fa[n][()], fb[n][()]
                if a.shape != b.shape or a.dtype != b.dtype or not np.array_equal(
                        a, b, equal_nan=a.dtype.kind == "f"):
                    bad.append(f"frames.h5 {n} differs")
    return bad


def disk_full_preexec(limit_bytes: int):
    """``preexec_fn``: writes past ``limit_bytes`` fail with EFBIG (SIGXFSZ ignored)."""
    import resource

    def fn():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return fn


def snapshot(out: Path) -> dict[str, str]:
    """sha256 of every regular file directly in ``out`` (not the lock)."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.iterdir())
            if p.is_file() and p.name != ".lock"}


def write_config(path: Path, text: str = CONFIG) -> Path:
    Path(path).write_text(text)
    return Path(path)




