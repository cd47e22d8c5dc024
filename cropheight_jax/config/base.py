"""Frozen, hashable configs and their TOML form.

Every method config is a frozen dataclass of scalars and tuples, so it can be a
static argument of ``jax.jit`` (hashable) and round-trips through TOML. Unknown
keys are an error that names the key.

Each field is documented by the string literal right below it (an attribute
docstring: what it is, units, what the default means, allowed values);
:func:`field_docs` reads them and :func:`to_toml` writes them as ``#`` comments
above the fields, so ``--print-config`` is the parameter reference.
"""
from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import math
import textwrap
import tomllib
import typing
from typing import Any, Mapping

from cropheight_jax.errors import ConfigError


def _coerce(value: Any, ftype: Any, key: str, source: str | None):
    origin = typing.get_origin(ftype)
    args = typing.get_args(ftype)
    if origin is typing.Union or (origin is not None and type(None) in args):
        if value is None or (isinstance(value, str) and value == ""):
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], key, source)
    if ftype is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"key {key!r} must be true or false, got {value!r}", file=source)
        return value
    if ftype is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"key {key!r} must be an integer, got {value!r}", file=source)
        return value
    if ftype is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"key {key!r} must be a number, got {value!r}", file=source)
        return float(value)
    if ftype is str:
        if not isinstance(value, str):
            raise ConfigError(f"key {key!r} must be a string, got {value!r}", file=source)
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"key {key!r} must be a list, got {value!r}", file=source)
        elem = args[0] if args else float
        return tuple(_coerce(v, elem, key, source) for v in value)
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"key {key!r} must be one of {list(args)}, got {value!r}", file=source)
        return value
    return value


def replace_from_mapping(cfg, values: Mapping[str, Any], *, section: str = "",
                         source: str | None = None):
    """Returns ``cfg`` with the fields in ``values`` replaced (types checked)."""
    hints = typing.get_type_hints(type(cfg))
    names = {f.name for f in dataclasses.fields(cfg)}
    changes = {}
    for key, value in values.items():
        full = f"{section}.{key}" if section else key
        if key not in names:
            raise ConfigError(
                f"unknown key {full!r}; known keys: {', '.join(sorted(names))}", file=source)
        changes[key] = _coerce(value, hints[key], full, source)
    try:
        return dataclasses.replace(cfg, **changes)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"[{section}] {e}", file=source) from None


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


@functools.lru_cache(maxsize=None)
def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of the fields of dataclass ``cls``.

    Returns:
      ``{field name: cleaned docstring}`` for every field documented by a string
      literal right below its annotated assignment in the class body; fields
      without one are absent. Empty where the source cannot be read.
    """
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):  # pragma: no cover - no source (frozen app)
        return {}
    body = next(n for n in tree.body if isinstance(n, ast.ClassDef)).body
    docs = {}
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


def _comment(doc: str, width: int = 88) -> list[str]:
    """``doc`` as ``#`` lines, each paragraph re-wrapped to ``width`` columns."""
    out = []
    for para in doc.split("\n\n"):
        out += ["# " + ln for ln in textwrap.wrap(" ".join(para.split()), width - 2,
                                                  break_on_hyphens=False)] + ["#"]
    return out[:-1]


def to_toml(sections: Mapping[str, Any], *, comments: bool = False) -> str:
    """Renders ``{section: dataclass}`` as TOML (``None`` fields are written commented out).

    Args:
      sections: table name -> config dataclass instance.
      comments: write each field's docstring (:func:`field_docs`) as ``#`` lines
        above it. Comments do not change what :func:`load_toml` reads back.
    """
    lines = []
    for name, cfg in sections.items():
        docs = field_docs(type(cfg)) if comments else {}
        if comments and type(cfg).__doc__:
            lines.append(f"# {type(cfg).__name__}: {type(cfg).__doc__.strip().splitlines()[0]}")
        lines.append(f"[{name}]")
        for f in dataclasses.fields(cfg):
            v = getattr(cfg, f.name)
            if f.name in docs:
                lines += [""] + _comment(docs[f.name])
            if v is None:
                lines.append(f"# {f.name} = (unset)")
                continue
            lines.append(f"{f.name} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)


def load_toml(path) -> dict:
    """Parses a TOML file into a dict, with a one-line error on bad syntax."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError("config file not found", file=path) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML: {e}", file=path) from None
    except UnicodeDecodeError:
        raise ConfigError("not valid TOML: the file is not UTF-8 text", file=path) from None
    except OSError as e:
        raise ConfigError(f"cannot read config: {e.strerror}", file=path) from None
