"""Command-line interface: argument parsing and validation, then calls into
engine / io / synth. Nothing else lives here: every ``argparse`` parser of the
package is in this package (one module per command or group of commands).

Every user mistake (bad file, bad flag value, unwritable output) ends as one
line on stderr and exit code 2; ``--debug`` shows the traceback instead
(:mod:`cropheight_jax.cli.reporting`).
"""
from __future__ import annotations

import os
import sys
from typing import Callable, NoReturn, Sequence

from cropheight_jax.cli._common import EXIT_OK, EXIT_USER

#: command -> (module of this package, function): a command's module (and what it
#: imports) loads only when that command runs
_COMMANDS = {"process": ("process", "cmd_process"), "validate": ("validate", "cmd_validate"),
             "synth": ("synth", "cmd_synth"), "ingest": ("ingest", "cmd_ingest"),
             "calibrate": ("calibrate", "cmd_calibrate"), "report": ("report", "cmd_report"),
             "accuracy": ("accuracy", "cmd_accuracy"),
             "side-accuracy": ("accuracy", "cmd_side_accuracy"),
             "assign-plots": ("ingest", "cmd_assign_plots"), "export": ("export", "cmd_export")}


def _module(short: str):
    """This package's module ``short``, imported on first use (fixed import statements:
    no module name is ever computed from input)."""
    if short == "process":
        from cropheight_jax.cli import process as m
    elif short == "validate":
        from cropheight_jax.cli import validate as m
    elif short == "synth":
        from cropheight_jax.cli import synth as m
    elif short == "ingest":
        from cropheight_jax.cli import ingest as m
    elif short == "calibrate":
        from cropheight_jax.cli import calibrate as m
    elif short == "report":
        from cropheight_jax.cli import report as m
    elif short == "accuracy":
        from cropheight_jax.cli import accuracy as m
    elif short == "export":
        from cropheight_jax.cli import export as m
    else:
        raise KeyError(short)
    return m


def command(name: str) -> Callable[[Sequence[str]], int]:
    """The function running ``cropheight NAME ARGS...``: takes ARGS, returns the exit code."""
    module, fn = _COMMANDS[name]
    return getattr(_module(module), fn)


COMMANDS = tuple(_COMMANDS)

#: names ``cropheight_jax.cli`` had as one module, now in the command modules
_MOVED = {"build_process_parser": "process", "effective_config": "process",
          "cmd_process": "process", "cmd_validate": "validate", "cmd_synth": "synth",
          "cmd_accuracy": "accuracy", "cmd_side_accuracy": "accuracy",
          "build_calibrate_parser": "calibrate", "cmd_calibrate": "calibrate",
          "cmd_report": "report", "cmd_ingest": "ingest", "build_assign_parser": "ingest",
          "cmd_assign_plots": "ingest", "build_export_parser": "export", "cmd_export": "export"}


def __getattr__(name: str):
    if name in _MOVED:
        return getattr(_module(_MOVED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def enable_compile_cache() -> None:
    """Keeps compiled functions on disk between runs (XLA compile is ~1 s per pipeline shape).

    ``CROPHEIGHT_COMPILE_CACHE`` names the directory (default
    ``$XDG_CACHE_HOME/cropheight_jax/xla``); set it to ``off`` to disable.
    """
    where = os.environ.get("CROPHEIGHT_COMPILE_CACHE")
    if where == "off":
        return
    if not where:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        where = os.path.join(base, "cropheight_jax", "xla")
    try:
        os.makedirs(where, exist_ok=True)
    except OSError:
        return  # a cache is an optimisation: never fail a run over it
    # JAX reads these when it is first imported: no import (and no cost) for
    # commands that never compile anything.
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", where)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")   # every jit: ~0.8 s a run


def exit_now(code: int) -> NoReturn:
    """Ends a finished command's process with ``code``, skipping the interpreter's
    tear-down (JAX clearing its caches and Python freeing every module: about 0.6 s).

    Only for a command that returned: every output is closed and renamed by then, and
    standard output and error are flushed here.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):   # a closed pipe: nothing left to say
            pass
    os._exit(code)


def entry() -> NoReturn:
    """The ``cropheight`` console script: :func:`main`, then :func:`exit_now`."""
    exit_now(main())


def main(argv: Sequence[str] | None = None) -> int:
    """``cropheight COMMAND ...`` (process, validate, synth, ...)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    enable_compile_cache()
    cmds = COMMANDS
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in cmds:
        print("usage: cropheight {" + ",".join(cmds) + "} ...", file=sys.stderr)
        if argv and argv[0] not in ("-h", "--help"):
            print(f"error: unknown command {argv[0]!r}", file=sys.stderr)
            return EXIT_USER
        return EXIT_OK if argv else EXIT_USER
    return command(argv[0])(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
