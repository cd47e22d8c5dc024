"""Season report: a static HTML page (figures as local PNGs, no network) from a
results directory written by ``process_season.py``.

Usage::

    python scripts/report.py RESULTS_DIR [--field FIELD.h5] [--out report.html] [--inline]

or from Python::

    from cropheight_jax.report import write_report
    html_path = write_report("field_results")

matplotlib is the optional extra ``[report]`` (``pip install 'cropheight-jax[report]'``);
it is imported only when a report is built.
"""
from __future__ import annotations

__all__ = ["write_report"]


def write_report(results_dir, *, field_path=None, out_html=None, inline: bool = False,
                 log=None) -> str:
    """Writes the season report of ``results_dir``; returns the HTML file's path.

    See :func:`cropheight_jax.report.build.write_report`.
    """
    from cropheight_jax.report.build import write_report as _write
    return _write(results_dir, field_path=field_path, out_html=out_html, inline=inline, log=log)


def __getattr__(name: str):
    # the command line moved to cropheight_jax.cli.report; these names still resolve
    if name in ("build_parser", "report_main"):
        from cropheight_jax.cli import report as cli_report
        return getattr(cli_report, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
