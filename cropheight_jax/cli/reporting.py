"""Terminal reporting for every command: a user error (:class:`CropHeightError`)
becomes one ``error:`` line on stderr and its exit code, a warning one
``warning:`` line; anything else is a bug and keeps its traceback."""
from __future__ import annotations

import sys
import warnings
from typing import Callable

from cropheight_jax.errors import CropHeightError


def run_reporting_errors(fn: Callable[[], int], *, debug: bool = False,
                         interrupted: str = "interrupted") -> int:
    """Runs a command body; user errors become one ``error:`` line and their exit code.

    Warnings are printed as one ``warning:`` line each. With ``debug`` nothing is
    caught (tracebacks shown). Ctrl-C prints ``interrupted`` and returns 130.

    Args:
      fn: the command body; returns its exit code.
      debug: let every exception through (``--debug``).
      interrupted: the line printed on Ctrl-C.

    Returns:
      ``fn()``'s exit code, the error's ``exit_code`` (2) or 130 on Ctrl-C.
    """
    if debug:
        return fn()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            warnings.showwarning = _show_warning
            return fn()
    except CropHeightError as e:
        print(f"error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(interrupted, file=sys.stderr)
        return 130


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr)


def guard(args, fn: Callable[[], int]) -> int:
    """Runs ``fn`` as a run command (process, validate, ...): user errors become one line
    on stderr and exit code 2, Ctrl-C suggests ``--resume``.

    Args:
      args: the parsed arguments (their ``debug`` flag, if any, is honoured).
      fn: the command body; returns its exit code.

    Returns:
      The exit code.
    """
    return run_reporting_errors(fn, debug=getattr(args, "debug", False),
                                interrupted="interrupted (run again with --resume to continue)")
