"""Terminal reporting of user errors (moves into the CLI); the exception classes
live in :mod:`cropheight_jax.errors`."""
from __future__ import annotations

import sys
import warnings
from typing import Callable

from cropheight_jax.errors import ConfigError, CropHeightError, OutputError, SeasonFormatError


def run_reporting_errors(fn: Callable[[], int], *, debug: bool = False,
                         interrupted: str = "interrupted") -> int:
    """Runs a command body; user errors become one ``error:`` line and their exit code.

    Warnings are printed as one ``warning:`` line each. With ``debug`` nothing is
    caught (tracebacks shown). Ctrl-C prints ``interrupted`` and returns 130.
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
