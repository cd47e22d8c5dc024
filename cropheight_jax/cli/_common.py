"""What every command shares: exit codes, the ``--debug`` flag and argument types."""
from __future__ import annotations

import argparse

EXIT_OK, EXIT_USER = 0, 2


def positive_int(s: str) -> int:
    """argparse type: an integer >= 1 (else a usage error naming the value)."""
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}")
    return v


def add_common(p: argparse.ArgumentParser) -> None:
    """Adds the flags every command takes (``--debug``: tracebacks instead of one line)."""
    p.add_argument("--debug", action="store_true", help="show tracebacks for errors")


def setting(text: str) -> tuple[str, str, object]:
    """``SECTION.KEY=VALUE`` (VALUE in TOML: 0.05, true, "mode") -> (section, key, value)."""
    import tomllib
    name, sep, value = text.partition("=")
    section, dot, key = name.strip().partition(".")
    if not sep or not dot or not section or not key:
        raise argparse.ArgumentTypeError(f"expected SECTION.KEY=VALUE, got {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()           # a bare word: a string (the config says if it is one)
    return section, key.strip(), parsed


def frame_range(text: str) -> tuple[int, int]:
    """argparse type: ``START:STOP`` frame indices, ``0 <= START < STOP`` -> (start, stop)."""
    try:
        a, b = text.split(":")
        a, b = int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:STOP frame indices, got {text!r}") \
            from None
    if not 0 <= a < b:
        raise argparse.ArgumentTypeError(f"expected 0 <= START < STOP, got {text!r}")
    return a, b

