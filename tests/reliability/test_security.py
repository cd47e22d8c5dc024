"""Untrusted season files stay inside themselves.

* External links, external raw storage and virtual datasets with sources in
  other files are refused (one clear error, exit 2) unless ``--allow-external``
  is given; refused references are never opened (they point at named pipes,
  which would block the run if anything opened them).
* The input is opened read-only and is never modified (bytes and mtime).
* Session names and plot ids never become output paths: names such as ``..``,
  ``../../evil``, ``/etc/x`` or ``$(touch pwned)`` create nothing outside
  ``--out``.
* The package never unpickles, evals, execs or imports names read from files.
"""
from __future__ import annotations

import ast
import hashlib
import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.io import bad_files as B
from tests.reliability import catalogue as C

PACKAGE = C.REPO / "cropheight_jax"


def _needs(*names):
    missing = C.missing_pipelines(names)
    if missing:
        pytest.skip(f"pipelines not available yet: {missing}")


def _cli(args, *, cwd, timeout=120, inprocess=False):
    case = C.Case("security", lambda d: list(args), expect="", timeout=timeout,
                  inprocess=inprocess)
    return C.run_case(case, cwd)


# ---------------------------------------------------------------------------- external data

def _fifo_link(path: Path, fifo: Path) -> None:
    B.make_valid_depth(path)
    with h5py.File(path, "a") as f:
        del f["sessions/depth/plot_index"]
        f["sessions/depth/plot_index"] = h5py.ExternalLink(str(fifo), "/plot_index")


def _fifo_raw(path: Path, fifo: Path) -> None:
    B.make_valid_depth(path)
    with h5py.File(path, "a") as f:
        del f["sessions/depth/depth"]
        shape = (B.N_DEPTH,) + B.FRAME_HW
        f["sessions/depth"].create_dataset("depth", shape=shape, dtype=np.uint16,
                                           external=[(str(fifo), 0, int(np.prod(shape)) * 2)])


def _fifo_vds(path: Path, fifo: Path) -> None:
    B.make_valid_depth(path)
    with h5py.File(path, "a") as f:
        del f["sessions/depth/depth"]
        shape = (B.N_DEPTH,) + B.FRAME_HW
        layout = h5py.VirtualLayout(shape, np.uint16)
        layout[:] = h5py.VirtualSource(str(fifo), "frames", shape=shape, dtype=np.uint16)
        f["sessions/depth"].create_virtual_dataset("depth", layout, fillvalue=0)


@pytest.mark.parametrize("kind, maker, h5path, what", [
    ("link", _fifo_link, "/sessions/depth/plot_index", "external link to"),
    ("raw", _fifo_raw, "/sessions/depth/depth", "external raw storage"),
    ("vds", _fifo_vds, "/sessions/depth/depth", "virtual dataset with a source in"),
])
def test_external_references_are_refused_and_never_opened(tmp_path, kind, maker, h5path, what):
    fifo = tmp_path / f"secret_{kind}"
    os.mkfifo(fifo)  # opening it would block: a refused reference must not be touched
    season = tmp_path / "season.h5"
    maker(season, fifo)
    o = _cli([str(season)], cwd=tmp_path, timeout=60)
    assert not o.timed_out, "the run opened the external reference (blocked on the FIFO)"
    assert o.code == 2 and "Traceback" not in o.stderr, o.stderr
    line = o.stderr.strip()
    assert "\n" not in line and line.startswith(f"error: {season}: {h5path}: ")
    assert what in line and "--allow-external" in line
    assert not (o.out / "run.json").exists() and not (o.out / "plot_heights.csv").exists()


@pytest.mark.parametrize("name, modality", [("external_link", "side_rgb"),
                                            ("virtual_outside", "depth"),
                                            ("external_storage", "depth")])
def test_allow_external_reads_them(tmp_path, name, modality):
    _needs(modality)
    season = tmp_path / "season.h5"
    B.CASES[name][0](season)
    refused = _cli([str(season)], cwd=tmp_path / "refused", timeout=60)
    assert refused.code == 2 and "--allow-external" in refused.stderr
    o = _cli([str(season), "--allow-external"], cwd=tmp_path / "allowed", inprocess=True)
    assert o.code == 0, o.stderr
    assert "Traceback" not in o.stderr and "error" not in o.stderr
    rows = C.read_rows(o.out / "plot_heights.csv")
    assert {r["session"] for r in rows} == {"side" if modality == "side_rgb" else "depth"}
    with h5py.File(o.out / "frames.h5", "r") as f:
        n = B.N_SIDE if modality == "side_rgb" else B.N_DEPTH
        g = f["sessions"][next(iter(f["sessions"]))]
        assert g["height_m" if modality == "side_rgb" else "contour_m"].shape[0] == n


# ---------------------------------------------------------------------------- read-only input

def _fingerprint(path: Path) -> tuple:
    st = path.stat()
    return hashlib.sha256(path.read_bytes()).hexdigest(), st.st_size, st.st_mtime_ns


def test_input_is_opened_read_only_and_never_modified(tmp_path, monkeypatch):
    _needs("depth", "side_rgb")
    season = tmp_path / "season.h5"
    B.make_valid_both(season)
    os.utime(season, ns=(1_600_000_000_000_000_000, 1_600_000_000_000_000_000))
    before = _fingerprint(season)
    modes = []
    real_init = h5py.File.__init__

    def spy(self, name, mode="r", *args, **kwargs):
        if isinstance(name, (str, os.PathLike)) and os.path.abspath(name) == str(season):
            modes.append(mode)
        return real_init(self, name, mode, *args, **kwargs)

    monkeypatch.setattr(h5py.File, "__init__", spy)
    ok = _cli([str(season)], cwd=tmp_path / "a", inprocess=True)
    assert ok.code == 0, ok.stderr
    again = _cli([str(season), "--resume"], cwd=tmp_path / "a", inprocess=True)
    assert again.code == 0, again.stderr
    bad = _cli([str(season), "--sessions", "nope"], cwd=tmp_path / "b", inprocess=True)
    assert bad.code == 2
    assert modes and set(modes) == {"r"}, modes
    assert _fingerprint(season) == before
    # and through a subprocess, which cannot be spied on: bytes and mtime only
    sub = _cli([str(season)], cwd=tmp_path / "c", timeout=300)
    assert sub.code == 0, sub.stderr
    assert _fingerprint(season) == before


# ---------------------------------------------------------------------------- names

EVIL_SESSIONS = ("..", "...", "$(touch pwned)", "..\\..\\evil", "-rf", "~root", "nul\x01x",
                 " ", "é_ü")
EVIL_PLOT_IDS = ("../../evil", "/etc/x", "..")


def _tree(root: Path) -> set[str]:
    out = set()
    for dirpath, dirnames, filenames in os.walk(root):
        for n in dirnames + filenames:
            out.add(os.path.relpath(os.path.join(dirpath, n), root))
    return out


def test_names_never_become_paths(tmp_path, monkeypatch):
    _needs("depth")
    box = tmp_path / "box"
    cwd = box / "cwd"
    cwd.mkdir(parents=True)
    season = box / "season.h5"
    B.make_valid_depth(season)
    with h5py.File(season, "a") as f:
        for name in EVIL_SESSIONS:
            f.copy("sessions/depth", f["sessions"], name=name)
        del f["plots/plot_id"]
        f["plots"].create_dataset("plot_id", data=np.array(EVIL_PLOT_IDS, object), dtype=B.STR)
        assert set(EVIL_SESSIONS) <= set(f["sessions"])
    watched = [Path("/etc/x"), Path("/evil"), tmp_path.parent / "evil", tmp_path / "evil"]
    existed = {p: p.exists() for p in watched}
    before = _tree(box)
    monkeypatch.chdir(cwd)
    out = box / "out"
    o = C.run_case(C.Case("names", lambda d: [str(season), "--out", str(out)], expect="",
                          inprocess=True), cwd)
    assert o.code == 0, o.stderr
    created = _tree(box) - before
    assert created and all(p == "out" or p.startswith("out" + os.sep) for p in created), created
    assert {p for p in created if p.count(os.sep) == 1} <= {
        os.path.join("out", n) for n in C.OUTPUT_NAMES + (".lock",)}
    assert not any((cwd / n).exists() for n in os.listdir(cwd))
    assert {p: p.exists() for p in watched} == existed
    rows = C.read_rows(out / "plot_heights.csv")
    assert {r["session"] for r in rows} == set(EVIL_SESSIONS) | {"depth"}
    assert {r["plot_id"] for r in rows} == set(EVIL_PLOT_IDS)
    with h5py.File(out / "frames.h5", "r") as f:
        assert set(f["sessions"]) == set(EVIL_SESSIONS) | {"depth"}
    # --sessions with such a name selects it, and still writes nowhere else
    before = _tree(box)
    o = C.run_case(C.Case("names2", lambda d: [str(season), "--out", str(box / "out2"),
                                               "--sessions", "..", "$(touch pwned)"],
                          expect="", inprocess=True), cwd)
    assert o.code == 0, o.stderr
    assert all(p.startswith("out2") for p in _tree(box) - before)
    assert {r["session"] for r in C.read_rows(box / "out2" / "plot_heights.csv")} == {
        "..", "$(touch pwned)"}


# ---------------------------------------------------------------------------- code audit

FORBIDDEN_CALLS = {"eval", "exec", "compile", "__import__"}
FORBIDDEN_ATTR_CALLS = {("pickle", "load"), ("pickle", "loads"), ("pickle", "Unpickler"),
                        ("cPickle", "load"), ("marshal", "load"), ("marshal", "loads"),
                        ("shelve", "open"), ("yaml", "load"), ("yaml", "unsafe_load"),
                        ("os", "system"), ("os", "popen"), ("dill", "load"), ("dill", "loads"),
                        ("joblib", "load"), ("torch", "load")}


def _python_files():
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _dotted(node) -> tuple[str, ...]:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
    return tuple(reversed(parts))


def _literal_loop_names(tree) -> set[str]:
    """Names bound by ``for NAME in ("a", "b", ...)``: a fixed list in the code."""
    out = set()
    for node in ast.walk(tree):
        if (isinstance(node, ast.For) and isinstance(node.target, ast.Name)
                and isinstance(node.iter, (ast.Tuple, ast.List))
                and all(isinstance(e, ast.Constant) and isinstance(e.value, str)
                        for e in node.iter.elts)):
            out.add(node.target.id)
    return out


def _fixed_name(arg, fixed: set[str]) -> bool:
    return (isinstance(arg, ast.Constant) and isinstance(arg.value, str)) or (
        isinstance(arg, ast.Name) and arg.id in fixed)


def _audit(path: Path) -> list[str]:
    bad = []
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    fixed = _literal_loop_names(tree)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module]
            for m in mods:
                if m and m.split(".")[0] in ("pickle", "cPickle", "marshal", "shelve", "dill"):
                    bad.append(f"{path.name}:{node.lineno}: imports {m}")
        if not isinstance(node, ast.Call):
            continue
        name = _dotted(node.func)
        kw = {k.arg: k.value for k in node.keywords}
        if len(name) == 1 and name[0] in FORBIDDEN_CALLS:
            if not (name[0] == "__import__" and node.args and _fixed_name(node.args[0], fixed)):
                bad.append(f"{path.name}:{node.lineno}: calls {name[0]}()")
        if len(name) >= 2 and tuple(name[-2:]) in FORBIDDEN_ATTR_CALLS:
            bad.append(f"{path.name}:{node.lineno}: calls {'.'.join(name)}()")
        if name[-1:] == ("import_module",) and not (node.args
                                                    and _fixed_name(node.args[0], fixed)):
            bad.append(f"{path.name}:{node.lineno}: import_module of a computed name")
        if name in (("np", "load"), ("numpy", "load")):
            ap = kw.get("allow_pickle")
            if not (isinstance(ap, ast.Constant) and ap.value is False):
                bad.append(f"{path.name}:{node.lineno}: np.load without allow_pickle=False")
        if "allow_pickle" in kw and not (isinstance(kw["allow_pickle"], ast.Constant)
                                         and kw["allow_pickle"].value is False):
            bad.append(f"{path.name}:{node.lineno}: allow_pickle not False")
        if name and name[0] == "subprocess":
            sh = kw.get("shell")
            if sh is not None and not (isinstance(sh, ast.Constant) and sh.value is False):
                bad.append(f"{path.name}:{node.lineno}: subprocess with shell=True")
    return bad


def test_package_never_unpickles_evals_or_imports_names_from_files():
    files = _python_files()
    assert len(files) > 20
    bad = [b for p in files for b in _audit(p)]
    assert not bad, "\n".join(bad)


def test_audit_catches_what_it_looks_for(tmp_path):
    p = tmp_path / "bad.py"
    p.write_text("import pickle\nimport numpy as np\nimport importlib\n"
                 "pickle.loads(b'')\nnp.load('x')\nnp.load('x', allow_pickle=True)\n"
                 "eval('1')\nexec('1')\nimportlib.import_module(name)\n"
                 "import subprocess\nsubprocess.run('ls', shell=True)\n"
                 "for m in ('cv2', 'h5py'):\n    __import__(m)\n__import__(user_text)\n")
    found = _audit(p)
    for what in ("imports pickle", "calls pickle.loads", "np.load without allow_pickle",
                 "allow_pickle not False", "calls eval", "calls exec",
                 "import_module of a computed name", "shell=True"):
        assert any(what in b for b in found), (what, found)
    assert [b for b in found if "__import__" in b] == ["bad.py:14: calls __import__()"], found


def test_checkpoints_refuse_pickled_objects(tmp_path):
    """The engine's own checkpoints refuse object arrays (a doctored .npz)."""
    from cropheight_jax.engine import run as R
    p = tmp_path / "ckpt.npz"
    np.savez(p, position=np.array([object()], dtype=object))
    with pytest.raises(ValueError, match="allow_pickle"):
        R._load_npz(str(p))   # private: the checkpoint loader itself is the unit under test
