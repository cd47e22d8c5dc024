"""Validation of season files against format v1.

:func:`validate` returns every problem found, each with its HDF5 path, so a user
can fix a file in one pass; :func:`find_external_references` lists objects whose
data would be read from outside the file.

The format's names, dtypes, ranks and attribute types are not written here:
they are read from the machine-readable schema ``data_schema/season_v1.json``
(:func:`load_schema`), and this module walks it over an opened file. Only
metadata is inspected, plus the small per-plot and per-frame tables
(``plot_id``, ``plot_index``, truth indices), which are read in slices of
``READ_SLICE`` elements (only allocated chunks), so a file declaring 10^9 frames
is checked without allocating them; frame data is never read.
"""
from __future__ import annotations

import copy
import datetime
import functools
import json
import math
import os
import re
import stat
from collections import Counter
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

import h5py
import numpy as np

from cropheight_jax.errors import CropHeightError
from cropheight_jax.io.season import decode_str, hdf5plugin  # hdf5plugin registers filters

SCHEMA_FILE = "season_v1.json"
READ_SLICE = 1_000_000  # elements per read of a table whose values are checked
MAX_STRING_TABLE = 10_000_000  # string tables longer than this are reported, not read
DEFAULT_MIN_HW = (32, 32)

_PLUGIN_FILTERS = {32001: "blosc", 32004: "lz4", 32008: "bitshuffle", 32015: "zstd",
                   32026: "blosc2", 32017: "sz", 32013: "zfp", 307: "bzip2"}


class Problem(NamedTuple):
    """One way in which a file departs from the format.

    Attributes:
      h5path: the HDF5 object concerned (``/`` for the file itself); for an
        attribute, the object that carries it.
      message: one line, "expected ..., got ..." where that applies.
    """
    h5path: str
    message: str

    def __str__(self) -> str:
        return f"{self.h5path}: {self.message}"


# ---------------------------------------------------------------- the schema file

_TOP_KEYS = {"schema", "schema_version", "format", "format_version", "description", "types",
             "dimensions", "frame_dimensions", "root", "definitions"}
_GROUP_KEYS = {"kind", "required", "description", "attrs", "members", "other_datasets",
               "each_group", "variants_by", "variants"}
_DATASET_KEYS = {"kind", "required", "description", "dtype", "shape", "binds", "unique", "values"}
_ATTR_KEYS = {"type", "required", "description", "const", "enum", "format", "finite", "minimum",
              "maximum", "exclusiveMinimum", "exclusiveMaximum"}
_VARIANT_KEYS = {"description", "attrs", "members"}
_OTHER_KEYS = {"description", "shape"}
_ATTR_TYPES = ("string", "integer", "number")
_DTYPES = ("uint8", "uint16", "integer", "float", "string")
_BOUND_RE = re.compile(r"^\s*([A-Za-z_]\w*)\s*(?:([+-])\s*(\d+))?\s*$")
_DATE_RE = re.compile(r"^\d{4}-\d{2}-\d{2}$")


def schema_locations() -> list[Path]:
    """Where :func:`load_schema` looks for ``season_v1.json``, in order."""
    out = []
    try:  # a copy packaged inside cropheight_jax (installed wheels)
        out.append(Path(str(resources.files("cropheight_jax") / "data_schema" / SCHEMA_FILE)))
    except (ModuleNotFoundError, TypeError):  # pragma: no cover - odd loaders
        pass
    out.append(Path(__file__).resolve().parents[2] / "data_schema" / SCHEMA_FILE)  # source tree
    return out


@functools.lru_cache(maxsize=1)
def _schema() -> dict:
    for p in schema_locations():
        if p.is_file():
            with open(p, encoding="utf-8") as fh:
                schema = json.load(fh)
            _check_schema(schema, p)
            return schema
    raise CropHeightError(
        f"season schema {SCHEMA_FILE} not found (looked in "
        f"{', '.join(str(p) for p in schema_locations())}); the installation is incomplete",
        file=str(schema_locations()[-1]))


def load_schema() -> dict:
    """Returns (a copy of) the parsed ``data_schema/season_v1.json``."""
    return copy.deepcopy(_schema())


def _check_schema(schema: dict, where: Path) -> None:
    """Rejects unknown keys and types so a typo in the schema cannot disable a check."""

    def fail(at: str, msg: str):
        raise ValueError(f"{where}: {at}: {msg}")

    def keys(node: Any, allowed: set, at: str):
        if not isinstance(node, dict):
            fail(at, f"expected an object, got {type(node).__name__}")
        extra = set(node) - allowed
        if extra:
            fail(at, f"unknown keys {sorted(extra)}")

    keys(schema, _TOP_KEYS, "top level")
    dims = schema.get("dimensions", {})
    defs = schema.get("definitions", {})
    for d in schema.get("frame_dimensions", []):
        if d not in dims:
            fail("frame_dimensions", f"undeclared dimension {d!r}")

    def bound(v: Any, at: str):
        if isinstance(v, str):
            m = _BOUND_RE.match(v)
            if not m or m.group(1) not in dims:
                fail(at, f"bad bound {v!r} (a number or 'DIM-k' with a declared DIM)")
        elif not isinstance(v, (int, float)) or isinstance(v, bool):
            fail(at, f"bad bound {v!r}")

    def attr(node: dict, at: str):
        keys(node, _ATTR_KEYS, at)
        if node.get("type") not in _ATTR_TYPES:
            fail(at, f"type must be one of {_ATTR_TYPES}")
        if node.get("format") not in (None, "date"):
            fail(at, "format must be 'date'")
        for k in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"):
            if k in node:
                bound(node[k], f"{at}.{k}")

    def dataset(node: dict, at: str, *, other: bool = False):
        keys(node, _OTHER_KEYS if other else _DATASET_KEYS, at)
        if not other and node.get("dtype") not in _DTYPES:
            fail(at, f"dtype must be one of {_DTYPES}")
        shape = node.get("shape")
        if not isinstance(shape, list):
            fail(at, "shape must be a list")
        for i, s in enumerate(shape):
            if s == "..." and i == len(shape) - 1:
                continue
            if isinstance(s, str) and s not in dims:
                fail(at, f"undeclared dimension {s!r}")
            if not isinstance(s, (str, int)) or isinstance(s, bool):
                fail(at, f"bad shape entry {s!r}")
        for d in node.get("binds", []):
            if d not in shape:
                fail(at, f"binds {d!r} which is not in its shape")
        for k, v in node.get("values", {}).items():
            if k not in ("minimum", "maximum"):
                fail(at, f"unknown values key {k!r}")
            bound(v, f"{at}.values.{k}")

    def members(mem: dict, at: str):
        for name, sub in mem.items():
            kind = sub.get("kind") if isinstance(sub, dict) else None
            if kind == "group":
                group(sub, f"{at}/{name}")
            elif kind == "dataset":
                dataset(sub, f"{at}/{name}")
            else:
                fail(f"{at}/{name}", "kind must be 'group' or 'dataset'")

    def group(node: dict, at: str):
        keys(node, _GROUP_KEYS, at)
        for name, a in node.get("attrs", {}).items():
            attr(a, f"{at}@{name}")
        members(node.get("members", {}), at)
        if "other_datasets" in node:
            dataset(node["other_datasets"], f"{at}/*", other=True)
        if "each_group" in node and node["each_group"] not in defs:
            fail(at, f"each_group names an undefined definition {node['each_group']!r}")
        if "variants" in node:
            sel = node.get("attrs", {}).get(node.get("variants_by"))
            if sel is None or "enum" not in sel:
                fail(at, "variants_by must name one of its attrs that has an enum")
            for value, var in node["variants"].items():
                if value not in sel["enum"]:
                    fail(at, f"variant {value!r} is not in the enum of {node['variants_by']!r}")
                keys(var, _VARIANT_KEYS, f"{at}[{value}]")
                for name, a in var.get("attrs", {}).items():
                    attr(a, f"{at}[{value}]@{name}")
                members(var.get("members", {}), f"{at}[{value}]")

    group(schema["root"], "root")
    for name, node in defs.items():
        group(node, f"definitions/{name}")


# ---------------------------------------------------------------- external data

def find_external_references(h5: h5py.File) -> list[tuple[str, str]]:
    """Lists (path, description) of external links, external storage and
    virtual datasets whose sources lie outside the file."""
    return _walk_links(h5)[0]


def _walk_links(h5: h5py.File) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """Visits every object reachable through hard links once (a group that
    links to itself or an ancestor is not entered twice) and returns
    ``(external, bad_names)``: external references as for
    :func:`find_external_references`, and ``(group path, name)`` of links whose
    names are not UTF-8 (never followed)."""
    found: list[tuple[str, str]] = []
    bad_names: list[tuple[str, str]] = []
    seen: set = set()

    def visit(group: h5py.Group, prefix: str):
        try:
            names = list(group)
        except (OSError, RuntimeError, KeyError):
            return
        for name in names:
            if isinstance(name, bytes):  # h5py returns names that are not UTF-8 as bytes
                bad_names.append((prefix, repr(name)))
                continue
            path = f"{prefix.rstrip('/')}/{name}"
            try:
                link = group.get(name, getlink=True)
            except (OSError, RuntimeError, KeyError, ValueError):
                continue
            if isinstance(link, h5py.ExternalLink):
                found.append((path, f"external link to {link.filename!r}:{link.path}"))
                continue
            if isinstance(link, h5py.SoftLink):
                continue
            try:
                obj = group[name]
            except (KeyError, OSError, RuntimeError, ValueError):
                continue
            if isinstance(obj, h5py.Group):
                if obj.id in seen:  # hard-link cycle (or a group linked twice)
                    continue
                seen.add(obj.id)
                visit(obj, path)
            elif isinstance(obj, h5py.Dataset):
                if obj.external:
                    found.append((path, "dataset with external raw storage"))
                elif obj.is_virtual:
                    for src in obj.virtual_sources():
                        if src.file_name not in (".", ""):
                            found.append((path, f"virtual dataset with a source in "
                                                f"{src.file_name!r}"))
                            break

    seen.add(h5["/"].id)
    visit(h5, "/")
    return found, bad_names


# ---------------------------------------------------------------- the validator

def validate(path: str | os.PathLike | h5py.File, *, allow_external: bool = False,
             min_hw: tuple[int, int] = DEFAULT_MIN_HW,
             require_stored: bool = False) -> list[Problem]:
    """Lists every way in which a season file departs from format v1.

    Never raises for a bad file: a path that is missing, a directory, not HDF5,
    truncated or unreadable yields one :class:`Problem` at ``/``. Extra groups,
    datasets and attributes are ignored; any chunking and any filter h5py can
    decode is accepted. Only metadata and the small tables are read.

    Args:
      path: the season file (or an open :class:`h5py.File`).
      allow_external: accept external links, external raw storage and virtual
        datasets with sources in other files (reported as problems otherwise,
        and never followed).
      min_hw: smallest frame (H, W) the pipelines' windows accept.
      require_stored: also report format datasets with elements that were never
        written (unallocated chunks or contiguous storage, e.g. a writer killed
        half-way, or 10^9 frames declared and none stored): reading them would
        give fill values, data the file does not hold. The engine sets it.

    Returns:
      The problems in the order found (root, plots, sessions); empty if valid.
    """
    if (len(min_hw) != 2 or any(not isinstance(v, (int, np.integer)) or isinstance(v, bool)
                                or v < 1 for v in min_hw)):
        raise ValueError(f"min_hw must be two positive integers, got {min_hw!r}")
    schema = _schema()
    if isinstance(path, h5py.File):
        return _Walker(path, schema, allow_external=allow_external, min_hw=min_hw,
                       require_stored=require_stored).run()
    p = os.fspath(path)
    first = validate_path_only(p)  # opening a FIFO would block; devices are no season files
    if first is not None:
        return first
    try:
        is_h5 = h5py.is_hdf5(p)
    except OSError as e:
        return [Problem("/", f"cannot open: {_reason(e)}")]
    if not is_h5:
        return [Problem("/", "not an HDF5 file (expected a season file: HDF5, format v1)")]
    try:
        f = h5py.File(p, "r", locking=False)
    except OSError as e:
        return [Problem("/", f"cannot open as HDF5: {_reason(e)}")]
    with f:
        return _Walker(f, schema, allow_external=allow_external, min_hw=min_hw,
                       require_stored=require_stored).run()


_READ_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError)


def special_file_kind(path: str) -> str | None:
    """``"a FIFO"``, ``"a character device"``, ... for a path that exists but is
    neither a regular file nor a directory; None otherwise."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return None
    for test, kind in ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "a special file"


def _reason(e: BaseException) -> str:
    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return msg[:200]


def _join(path: str, name: str) -> str:
    return f"{path.rstrip('/')}/{name}"


def _short(value: Any) -> str:
    if isinstance(value, np.ndarray):
        text = f"{value.dtype} array of shape {value.shape}"
    elif isinstance(value, (np.bytes_, bytes)):
        text = repr(bytes(value))
    elif isinstance(value, np.generic):
        text = f"{value.dtype} {value.item()!r}"
    elif isinstance(value, str):
        text = f"the string {value!r}"
    else:
        text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _fmt_shape(shape) -> str:
    items = [str(s) for s in shape]
    return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"


def _dtype_name(dt: np.dtype) -> str:
    info = h5py.check_string_dtype(dt)
    if info is not None:
        return f"string ({info.encoding})"
    if dt.names:
        return "compound"
    name = dt.name
    if dt.byteorder == ">":
        name += " (big-endian)"
    return name


class _Walker:
    """Walks the schema over one open file, collecting problems."""

    def __init__(self, h5: h5py.File, schema: dict, *, allow_external: bool,
                 min_hw: tuple[int, int], require_stored: bool = False):
        self.h5 = h5
        self.require_stored = require_stored
        self.schema = schema
        self.allow_external = allow_external
        self.min_hw = (int(min_hw[0]), int(min_hw[1]))
        self.problems: list[Problem] = []
        self.external: set[str] = set()

    def add(self, h5path: str, message: str) -> None:
        self.problems.append(Problem(h5path, " ".join(message.split())))

    def run(self) -> list[Problem]:
        try:
            refs, bad_names = _walk_links(self.h5)
        except _READ_ERRORS as e:
            self.add("/", f"cannot list the file's objects: {_reason(e)}")
            refs, bad_names = [], []
        for group, name in bad_names:
            self.add(group, f"expected UTF-8 object names, got the name {name} "
                            f"(not UTF-8; such objects are not read)")
        self.external = {p for p, _ in refs}
        if not self.allow_external:
            for p, what in refs:
                self.add(p, f"expected data stored in this file, got {what} "
                            f"(accepted only with allow_external=True / --allow-external)")
        try:
            self.group(self.h5, "/", self.schema["root"], {})
        except _READ_ERRORS as e:
            self.add("/", f"cannot read: {_reason(e)}")
        return self.problems

    # ---------------------------------------------------------------- groups

    def group(self, g: h5py.Group, path: str, node: dict, dims: dict) -> None:
        attrs = dict(node.get("attrs", {}))
        values = self.attrs(g, path, attrs)
        members = dict(node.get("members", {}))
        sel = node.get("variants_by")
        if sel is not None and values.get(sel) in node.get("variants", {}):
            var = node["variants"][values[sel]]
            self.attrs(g, path, var.get("attrs", {}))
            members.update(var.get("members", {}))
        ordered = ([k for k, v in members.items() if v.get("binds")]
                   + [k for k, v in members.items() if not v.get("binds")])
        for name in ordered:
            p = _join(path, name)
            try:
                self.member(g, p, name, members[name], dims)
            except _READ_ERRORS as e:
                self.add(p, f"cannot read: {_reason(e)}")
        if "other_datasets" in node:
            for name in g:
                if name in members or isinstance(name, bytes):  # bytes: reported in run()
                    continue
                p = _join(path, name)
                try:
                    obj = self.deref(g, name)
                    if isinstance(obj, h5py.Dataset):
                        self.shape(obj, p, node["other_datasets"]["shape"], dims)
                except _READ_ERRORS as e:
                    self.add(p, f"cannot read: {_reason(e)}")
        if "each_group" in node:
            sub = self.schema["definitions"][node["each_group"]]
            for name in g:
                if isinstance(name, bytes):  # not UTF-8: reported in run()
                    continue
                p = _join(path, name)
                try:
                    obj = self.deref(g, name)
                    if isinstance(obj, h5py.Group):
                        self.group(obj, p, sub, dict(dims))
                except _READ_ERRORS as e:
                    self.add(p, f"cannot read: {_reason(e)}")

    def deref(self, g: h5py.Group, name: str):
        """Opens member ``name``; None for a refused external link."""
        link = g.get(name, getlink=True)
        if isinstance(link, h5py.ExternalLink) and not self.allow_external:
            return None
        return g[name]

    def member(self, g: h5py.Group, p: str, name: str, node: dict, dims: dict):
        kind = node["kind"]
        link = g.get(name, getlink=True)
        if link is None:
            if node.get("required"):
                what = _describe_dataset(node) if kind == "dataset" else "a group"
                self.add(p, f"missing {kind}: expected {what}")
            return
        if isinstance(link, h5py.ExternalLink) and not self.allow_external:
            return  # reported by find_external_references, never followed
        try:
            obj = g[name]
        except (KeyError, OSError) as e:
            self.add(p, f"cannot open (dangling link?): {_reason(e)}")
            return
        if kind == "group":
            if not isinstance(obj, h5py.Group):
                self.add(p, "expected a group, got a dataset")
                return
            self.group(obj, p, node, dims)
        else:
            if not isinstance(obj, h5py.Dataset):
                self.add(p, f"expected a dataset ({_describe_dataset(node)}), got a group")
                return
            self.dataset(obj, p, node, dims)

    # ---------------------------------------------------------------- datasets

    def dataset(self, ds: h5py.Dataset, p: str, node: dict, dims: dict) -> None:
        dtype_ok = self.dtype(ds, p, node["dtype"])
        self.filters(ds, p)
        rank_ok = self.shape(ds, p, node["shape"], dims)
        if not (dtype_ok and rank_ok):
            return
        frame_dims = self.schema.get("frame_dimensions", [])
        if frame_dims and all(d in node.get("binds", ()) for d in frame_dims):
            hw = tuple(dims[d] for d in frame_dims)
            if any(v < m for v, m in zip(hw, self.min_hw)):
                self.add(p, f"expected frames of at least {self.min_hw[0]} x {self.min_hw[1]} "
                            f"pixels ({' x '.join(frame_dims)}), got {hw[0]} x {hw[1]}: "
                            f"H or W too small for the pipeline's windows")
        if p in self.external and not self.allow_external:
            return  # values would be read from another file
        if self.require_stored:
            gap = _unwritten(ds)
            if gap is not None:
                self.add(p, f"expected every element of shape {_fmt_shape(ds.shape)} stored in "
                            f"the file, got {gap[0]} of {gap[1]} chunks written (unwritten "
                            f"elements would read as the fill value; was the writer "
                            f"interrupted?)")
                return
        if node["dtype"] == "string":
            self.strings(ds, p, unique=bool(node.get("unique")))
        if "values" in node and ds.ndim == 1:
            self.int_range(ds, p, node["values"], dims)

    def dtype(self, ds: h5py.Dataset, p: str, want: str) -> bool:
        dt = ds.dtype
        is_str = h5py.check_string_dtype(dt) is not None
        if want == "string":
            ok, expect = is_str, "UTF-8 strings"
        elif want == "integer":
            ok, expect = (not is_str and dt.kind in "iu"), "an integer dtype (int32)"
        elif want == "float":
            ok, expect = (not is_str and dt.kind == "f"), "a floating-point dtype"
        else:
            ref = np.dtype(want)
            ok = not is_str and dt.kind == ref.kind and dt.itemsize == ref.itemsize
            expect = f"dtype {want}"
        if not ok:
            self.add(p, f"expected {expect}, got {_dtype_name(dt)}")
        return ok

    def filters(self, ds: h5py.Dataset, p: str) -> None:
        plist = ds.id.get_create_plist()
        for i in range(plist.get_nfilters()):
            code, _flags, _vals, name = plist.get_filter(i)
            if not h5py.h5z.filter_avail(code):
                label = name.decode("utf-8", "replace") if isinstance(name, bytes) else str(name)
                plugin = code in _PLUGIN_FILTERS and hdf5plugin is None
                hint = " (install hdf5plugin)" if plugin else ""
                self.add(p, f"expected a filter h5py can decode, got filter {code} "
                            f"({label or _PLUGIN_FILTERS.get(code, 'unknown')}) which is not "
                            f"available{hint}")

    def shape(self, ds: h5py.Dataset, p: str, spec: list, dims: dict) -> bool:
        """Checks rank and extents; binds dimensions. Returns whether the rank is right."""
        actual = ds.shape
        ellipsis = bool(spec) and spec[-1] == "..."
        fixed = spec[:-1] if ellipsis else spec
        sym = _fmt_shape(list(fixed) + (["..."] if ellipsis else []))
        known = [str(dims[s]) if isinstance(s, str) and s in dims else
                 (str(s) if isinstance(s, int) else "?") for s in fixed]
        if any(isinstance(s, str) and s in dims for s in fixed):
            expect = f"{sym} = {_fmt_shape(known + (['...'] if ellipsis else []))}"
        else:
            expect = sym
        if actual is None:
            self.add(p, f"expected shape {expect}, got an empty (null) dataspace")
            return False
        if len(actual) != len(fixed) and not (ellipsis and len(actual) >= len(fixed)):
            self.add(p, f"expected shape {expect} (rank {len(fixed)}), got {_fmt_shape(actual)}")
            return False
        bad = False
        for s, n in zip(fixed, actual):
            if isinstance(s, int):
                bad |= n != s
            elif s in dims:
                bad |= n != dims[s]
            else:  # first use binds (datasets with "binds" are checked first)
                dims[s] = int(n)
        if bad:
            self.add(p, f"expected shape {expect}, got {_fmt_shape(actual)}")
        return True

    def strings(self, ds: h5py.Dataset, p: str, *, unique: bool) -> None:
        if ds.ndim != 1:
            return
        n = int(ds.shape[0])
        if n > MAX_STRING_TABLE:
            self.add(p, f"expected at most {MAX_STRING_TABLE} entries, got {n} (too large to read)")
            return
        bad_at, bad_val, n_bad = None, None, 0
        counts: Counter = Counter()
        for s in range(0, n, READ_SLICE):
            for i, v in enumerate(ds[s:s + READ_SLICE]):
                try:
                    text = decode_str(v)
                except (TypeError, UnicodeDecodeError):
                    n_bad += 1
                    if bad_at is None:
                        bad_at, bad_val = s + i, v
                    continue
                counts[text] += 1
        if n_bad:
            self.add(p, f"expected UTF-8 strings, got {n_bad} value(s) that are not UTF-8, "
                        f"first at index {bad_at}: {_short(bad_val)}")
        if unique:
            dup = [f"{k!r} (x{c})" for k, c in counts.items() if c > 1]
            if dup:
                more = f" and {len(dup) - 5} more" if len(dup) > 5 else ""
                self.add(p, f"expected unique values, got {len(dup)} duplicated: "
                            f"{', '.join(dup[:5])}{more}")

    def int_range(self, ds: h5py.Dataset, p: str, spec: dict, dims: dict) -> None:
        lo_spec, hi_spec = spec.get("minimum"), spec.get("maximum")
        lo, hi = _resolve(lo_spec, dims), _resolve(hi_spec, dims)
        if lo is None and hi is None:
            return
        mm = _int_minmax(ds)
        if mm is None:
            return
        mn, mx = mm
        if (lo is not None and mn < lo) or (hi is not None and mx > hi):
            sym = f"[{_bound_text(lo_spec, '-inf')}, {_bound_text(hi_spec, 'inf')}]"
            num = f"[{_bound_text(lo, '-inf')}, {_bound_text(hi, 'inf')}]"
            expect = sym if sym == num else f"{sym} = {num}"
            self.add(p, f"expected values in {expect}, got values outside it "
                        f"(min {mn}, max {mx})")

    # ---------------------------------------------------------------- attributes

    def attrs(self, obj, path: str, specs: dict) -> dict:
        """Checks ``specs`` on ``obj.attrs``; returns the values that passed."""
        good = {}
        for name, spec in specs.items():
            expect = _describe_attr(spec)
            try:
                present = name in obj.attrs
            except _READ_ERRORS as e:
                self.add(path, f"cannot read attributes: {_reason(e)}")
                return good
            if not present:
                if spec.get("required"):
                    self.add(path, f"missing attribute {name!r}: expected {expect}")
                continue
            try:
                raw = obj.attrs[name]
            except _READ_ERRORS as e:
                self.add(path, f"attribute {name!r}: expected {expect}, got an unreadable "
                               f"value ({_reason(e)})")
                continue
            value, got = _coerce(raw, spec["type"])
            if got is None and not _satisfies(value, spec):
                got = repr(value)
            if got is not None:
                hint = "" if spec.get("required") else " (optional: leave it out if not known)"
                self.add(path, f"attribute {name!r}: expected {expect}, got {got}{hint}")
                continue
            good[name] = value
        return good


def _coerce(raw: Any, kind: str) -> tuple[Any, str | None]:
    """(value, None) if ``raw`` has the attribute type, else (None, what it is)."""
    if isinstance(raw, h5py.Empty):
        return None, "an empty attribute"
    if kind == "string":
        try:
            return decode_str(raw), None
        except UnicodeDecodeError:
            return None, f"bytes that are not UTF-8: {_short(raw)}"
        except TypeError:
            return None, _short(raw)
    a = np.asarray(raw)
    if kind == "integer":
        if a.shape == () and a.dtype.kind in "iu":
            return int(a), None
        return None, _short(raw)
    if a.size == 1 and a.dtype.kind in "iuf":  # number
        return float(a.reshape(())), None
    return None, _short(raw)


def _satisfies(value: Any, spec: dict) -> bool:
    if "const" in spec and value != spec["const"]:
        return False
    if "enum" in spec and value not in spec["enum"]:
        return False
    if spec.get("format") == "date":
        if not _DATE_RE.match(value):
            return False
        try:
            datetime.date.fromisoformat(value)
        except ValueError:
            return False
    if spec["type"] in ("integer", "number"):
        if spec.get("finite") and not math.isfinite(value):
            return False
        if math.isnan(value) and any(k in spec for k in ("minimum", "maximum", "exclusiveMinimum",
                                                          "exclusiveMaximum")):
            return False
        if "minimum" in spec and not value >= spec["minimum"]:
            return False
        if "exclusiveMinimum" in spec and not value > spec["exclusiveMinimum"]:
            return False
        if "maximum" in spec and not value <= spec["maximum"]:
            return False
        if "exclusiveMaximum" in spec and not value < spec["exclusiveMaximum"]:
            return False
    return True


def _num(v) -> str:
    return str(int(v)) if float(v).is_integer() else str(v)


def _describe_attr(spec: dict) -> str:
    kind = spec["type"]
    if "const" in spec:
        return {"string": f"the string {spec['const']!r}",
                "integer": f"the integer {spec['const']}"}.get(kind, f"{spec['const']!r}")
    if "enum" in spec:
        return "one of " + ", ".join(repr(v) for v in spec["enum"])
    if spec.get("format") == "date":
        return "an ISO date string YYYY-MM-DD (a real calendar date)"
    if kind == "string":
        return "a UTF-8 string"
    words = ("a finite " if spec.get("finite") else "a ") + kind
    lo = ("(", spec["exclusiveMinimum"]) if "exclusiveMinimum" in spec else \
        ("[", spec["minimum"]) if "minimum" in spec else None
    hi = (")", spec["exclusiveMaximum"]) if "exclusiveMaximum" in spec else \
        ("]", spec["maximum"]) if "maximum" in spec else None
    if lo and hi:
        words += f" in {lo[0]}{_num(lo[1])}, {_num(hi[1])}{hi[0]}"
    elif lo:
        words += f" {'>' if lo[0] == '(' else '>='} {_num(lo[1])}"
    elif hi:
        words += f" {'<' if hi[0] == ')' else '<='} {_num(hi[1])}"
    return words


def _describe_dataset(node: dict) -> str:
    shape = _fmt_shape([s for s in node["shape"]])
    return {"string": f"UTF-8 strings {shape}", "integer": f"integers {shape} (int32)",
            "float": f"floats {shape}"}.get(node["dtype"], f"{node['dtype']} {shape}")


def _resolve(bound: Any, dims: dict) -> float | None:
    if bound is None or not isinstance(bound, str):
        return bound
    m = _BOUND_RE.match(bound)
    if m.group(1) not in dims:
        return None
    off = int(m.group(3) or 0) * (-1 if m.group(2) == "-" else 1)
    return dims[m.group(1)] + off


def _bound_text(bound: Any, none: str) -> str:
    if bound is None:
        return none
    return _num(bound) if isinstance(bound, (int, float)) else str(bound).replace(" ", "")


def _unwritten(ds: h5py.Dataset) -> tuple[int, int] | None:
    """``(written, total)`` chunks of a dataset some of whose storage was never
    written, else None (also for virtual, external and empty datasets)."""
    if ds.shape is None or ds.size == 0 or ds.is_virtual or ds.external:
        return None
    dsid = ds.id
    if ds.chunks is None:
        layout = dsid.get_create_plist().get_layout()
        if layout == h5py.h5d.CONTIGUOUS and dsid.get_storage_size() == 0:
            return 0, 1
        return None
    total = 1
    for n, c in zip(ds.shape, ds.chunks):
        total *= -(-int(n) // int(c))
    written = int(dsid.get_num_chunks())
    return (written, total) if written < total else None


def _int_minmax(ds: h5py.Dataset) -> tuple[int, int] | None:
    """Min and max of a 1-D integer dataset, reading only allocated storage in
    slices of ``READ_SLICE`` (unallocated chunks hold the fill value)."""
    n = int(ds.shape[0])
    if n == 0:
        return None
    fill = int(np.asarray(ds.fillvalue).reshape(()))
    lo, hi = math.inf, -math.inf

    def take(block):
        nonlocal lo, hi
        if block.size:
            lo, hi = min(lo, int(block.min())), max(hi, int(block.max()))

    dsid = ds.id
    if ds.chunks is None:
        if not ds.is_virtual and not ds.external and dsid.get_storage_size() == 0:
            return fill, fill  # contiguous, never written
        for s in range(0, n, READ_SLICE):
            take(ds[s:s + READ_SLICE])
        return int(lo), int(hi)
    c = int(ds.chunks[0])
    total = -(-n // c)
    allocated = dsid.get_num_chunks()
    if allocated >= total:
        step = max(c, (READ_SLICE // c) * c)
        for s in range(0, n, step):
            take(ds[s:s + step])
    else:
        for i in range(allocated):
            off = dsid.get_chunk_info(i).chunk_offset[0]
            take(ds[off:off + c])
        lo, hi = min(lo, fill), max(hi, fill)
    return int(lo), int(hi)


# ---------------------------------------------------------------- isolated pre-flight

#: Seconds the pre-flight child may take before the file counts as unreadable
#: (environment variable ``CROPHEIGHT_PREFLIGHT_TIMEOUT_S`` overrides it).
PREFLIGHT_TIMEOUT_S = 600.0


def preflight(path: str | os.PathLike, *, allow_external: bool = False,
              require_stored: bool = False, min_hw: tuple[int, int] = DEFAULT_MIN_HW,
              timeout_s: float | None = None) -> list[Problem]:
    """:func:`validate`, then the reader's open and its reads of every small
    table and of each session's first and last frame, in a child process.

    The HDF5 C library is not hardened against damaged files: a flipped byte
    in a global heap (where variable-length strings live) makes it loop
    forever (libhdf5 2.0.0, ``H5HG__cache_heap_deserialize``), and other damage
    can crash it. Run in a child with a time limit, such a file becomes one
    :class:`Problem` at ``/`` instead of a hung or crashed engine; a file that
    passes has had every metadata read the engine makes done once already.

    Args:
      path: the season file.
      allow_external, require_stored, min_hw: as for :func:`validate`.
      timeout_s: limit for the child (default ``PREFLIGHT_TIMEOUT_S`` or the
        environment variable ``CROPHEIGHT_PREFLIGHT_TIMEOUT_S``).

    Returns:
      The problems, as :func:`validate` lists them (empty if valid).
    """
    return Preflight(path, allow_external=allow_external, require_stored=require_stored,
                     min_hw=min_hw, timeout_s=timeout_s).problems()


class Preflight:
    """:func:`preflight` started in the background: the child runs while the caller does
    other work (the season run starts JAX meanwhile); :meth:`problems` waits for it.

    Args: as for :func:`preflight`.
    """

    def __init__(self, path: str | os.PathLike, *, allow_external: bool = False,
                 require_stored: bool = False, min_hw: tuple[int, int] = DEFAULT_MIN_HW,
                 timeout_s: float | None = None):
        import subprocess
        import sys
        import time

        p = os.fspath(path)
        if timeout_s is None:
            try:
                timeout_s = float(os.environ.get("CROPHEIGHT_PREFLIGHT_TIMEOUT_S",
                                                 PREFLIGHT_TIMEOUT_S))
            except ValueError:
                timeout_s = PREFLIGHT_TIMEOUT_S
        self.timeout_s = timeout_s
        self._done = validate_path_only(p)
        self._child = None
        if self._done is not None:
            return
        spec = json.dumps({"path": os.path.abspath(p), "allow_external": bool(allow_external),
                           "require_stored": bool(require_stored), "min_hw": list(min_hw)})
        cmd = [sys.executable, "-c", "import sys; from cropheight_jax.io.schema import "
               "_preflight_child as c; sys.exit(c(sys.argv[1]))", spec]
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = os.pathsep.join([root] + ([env["PYTHONPATH"]]
                                                      if env.get("PYTHONPATH") else []))
        self._t0 = time.monotonic()
        self._child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                       stdin=subprocess.DEVNULL, text=True, env=env)

    def cancel(self) -> None:
        """Stops the child (the caller was interrupted)."""
        child, self._child = self._child, None
        if child is not None:
            child.kill()
            child.communicate()
        self._done = self._done or []

    def problems(self) -> list[Problem]:
        """Waits for the child (at most the time limit from its start); its problems."""
        import subprocess
        import time

        if self._done is not None:
            return self._done
        child, self._child = self._child, None
        left = max(0.0, self.timeout_s - (time.monotonic() - self._t0))
        try:
            stdout, stderr = child.communicate(timeout=left)
        except subprocess.TimeoutExpired:
            child.kill()
            child.communicate()
            self._done = [Problem("/", f"expected a readable HDF5 file, got one whose metadata "
                                       f"the HDF5 library could not read within "
                                       f"{self.timeout_s:g} s (it loops on damaged metadata: "
                                       f"a damaged file?)")]
            return self._done
        self._done = _child_problems(child.returncode, stdout, stderr)
        return self._done


def _child_problems(returncode: int, stdout: str, stderr: str) -> list[Problem]:
    """The problems the preflight child reported (or how it died)."""
    if returncode < 0:
        import signal as _signal
        try:
            name = _signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return [Problem("/", f"expected a readable HDF5 file, got one that crashes the HDF5 "
                             f"library ({name}) when its metadata is read: a damaged file?")]
    try:
        out = json.loads(stdout.strip().splitlines()[-1])
        return [Problem(str(a), str(b)) for a, b in out["problems"]]
    except (ValueError, KeyError, IndexError, TypeError):
        last = (stderr.strip().splitlines() or ["no output"])[-1]
        return [Problem("/", f"cannot check the file: {last[:200]}")]


def validate_path_only(p: str) -> list[Problem] | None:
    """The checks of :func:`validate` on the path itself (exists, regular file,
    HDF5 signature); None if they pass."""
    if not os.path.exists(p):
        return [Problem("/", "file not found (expected a season file: HDF5, format v1)")]
    if os.path.isdir(p):
        return [Problem("/", "expected an HDF5 file, got a directory")]
    special = special_file_kind(p)
    if special:
        return [Problem("/", f"expected a regular HDF5 file, got {special}")]
    return None


def _preflight_child(spec_json: str) -> int:
    """The child of :func:`preflight`: prints ``{"problems": [[h5path, message], ...]}``."""
    from cropheight_jax.errors import SeasonFormatError
    from cropheight_jax.io.season import SeasonFile

    spec = json.loads(spec_json)
    problems = validate(spec["path"], allow_external=spec["allow_external"],
                        require_stored=spec["require_stored"], min_hw=tuple(spec["min_hw"]))
    if not problems:
        try:
            with SeasonFile(spec["path"], allow_external=spec["allow_external"],
                            validate=False) as season:   # validated just above
                for sess in season.sessions.values():
                    sess.plot_index
                    sess.timestamp_s
                    if sess.has_truth:
                        for key in sess.group["truth"]:
                            if isinstance(key, str) and isinstance(sess.group["truth"][key],
                                                                   h5py.Dataset):
                                sess.truth(key)
                    if sess.n_frames:
                        sess.read(0, 1)
                        sess.read(sess.n_frames - 1, sess.n_frames)
        except SeasonFormatError as e:
            problems = [Problem(e.h5path or "/", e.message)]
    print(json.dumps({"problems": [list(p) for p in problems]}))
    return 0
