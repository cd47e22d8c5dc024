"""Plot assignment of ingested frames: one plot for the session, or frame / time
ranges from a plots CSV."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from cropheight_jax.errors import ConfigError
from cropheight_jax.io.ingest.common import _finite, _read_csv


@dataclass(frozen=True)
class PlotRange:
    """One row of a plots CSV: a frame range (inclusive) or a time range
    (``start <= t < end``) assigned to a plot."""
    plot_id: str
    genotype: str | None
    start: float
    end: float
    line: int


@dataclass(frozen=True)
class PlotAssignment:
    """How frames map to plots: ``kind`` is ``constant``, ``frames`` or ``time``."""
    kind: str
    ranges: tuple[PlotRange, ...]
    file: str | None = None

    @staticmethod
    def constant(plot_id: str, genotype: str | None = None) -> "PlotAssignment":
        if not isinstance(plot_id, str) or not plot_id.strip():
            raise ConfigError(f"--plot must be a non-empty plot id, got {plot_id!r}")
        return PlotAssignment("constant", (PlotRange(plot_id.strip(), genotype, 0, math.inf,
                                                     0),))

    @property
    def plots(self) -> list[tuple[str, str | None]]:
        """Distinct (plot_id, genotype) in first-appearance order."""
        seen: dict[str, str | None] = {}
        for r in self.ranges:
            if r.plot_id not in seen or seen[r.plot_id] is None:
                seen[r.plot_id] = r.genotype
        return list(seen.items())

    def assign(self, n_frames: int, timestamps: np.ndarray | None,
               plot_rows: Mapping[str, int]) -> np.ndarray:
        """(N,) int32 plot row of every frame (``-1`` outside every range)."""
        out = np.full(n_frames, -1, np.int32)
        if self.kind == "constant":
            out[:] = plot_rows[self.ranges[0].plot_id]
            return out
        if self.kind == "time":
            if timestamps is None:
                raise ConfigError("time ranges (t_start_s, t_end_s) need per-frame timestamps, "
                                  "but the source gives none (pass --timestamps FILE, or use "
                                  "frame_start, frame_end)", file=self.file)
            t = np.asarray(timestamps, np.float64)
        idx = np.arange(n_frames)
        for r in self.ranges:
            if self.kind == "frames":
                sel = (idx >= r.start) & (idx <= r.end)
                what = f"frames {int(r.start)}..{int(r.end)}"
                span = f"the session has {n_frames} frames (0..{n_frames - 1})"
            else:
                sel = (t >= r.start) & (t < r.end)
                what = f"times [{r.start:g}, {r.end:g}) s"
                span = (f"frame times span {t.min():g}..{t.max():g} s" if n_frames
                        else "no frames")
            if not sel.any():
                raise ConfigError(f"line {r.line}: plot {r.plot_id!r} {what} matches no "
                                  f"ingested frame ({span}, after --every)", file=self.file)
            out[sel] = plot_rows[r.plot_id]
        return out


def read_plots_csv(path: str) -> PlotAssignment:
    """Reads a plots CSV: ``plot_id``, optional ``genotype`` and either
    ``frame_start, frame_end`` (inclusive, ingested-frame numbers) or
    ``t_start_s, t_end_s`` (seconds, ``t_start_s <= t < t_end_s``)."""
    cols, rows = _read_csv(path, "plots file")
    if "plot_id" not in cols:
        raise ConfigError(f"plots file lacks the column 'plot_id' (columns: {', '.join(cols)})",
                          file=path)
    has_f = "frame_start" in cols or "frame_end" in cols
    has_t = "t_start_s" in cols or "t_end_s" in cols
    if has_f == has_t:
        raise ConfigError("plots file needs either the columns frame_start, frame_end or "
                          "t_start_s, t_end_s (exactly one pair)", file=path)
    a, b = ("frame_start", "frame_end") if has_f else ("t_start_s", "t_end_s")
    for c in (a, b):
        if c not in cols:
            raise ConfigError(f"plots file lacks the column {c!r}", file=path)
    if not rows:
        raise ConfigError("plots file has no rows", file=path)
    ranges = []
    genos: dict[str, str] = {}
    for line, row in rows:
        pid = row.get("plot_id") or ""
        if not pid:
            raise ConfigError(f"line {line}: empty plot_id", file=path)
        geno = row.get("genotype") or None
        if geno is not None:
            if genos.setdefault(pid, geno) != geno:
                raise ConfigError(f"line {line}: plot {pid!r} has genotype {geno!r} here but "
                                  f"{genos[pid]!r} on an earlier line", file=path)
        if has_f:
            try:
                s, e = int(row[a]), int(row[b])
            except (TypeError, ValueError):
                raise ConfigError(f"line {line}: {a}, {b} must be integers, got "
                                  f"{row.get(a)!r}, {row.get(b)!r}", file=path) from None
            if s < 0 or e < s:
                raise ConfigError(f"line {line}: expected 0 <= {a} <= {b}, got {s}, {e}",
                                  file=path)
        else:
            s = _finite(row.get(a), f"line {line}: {a}", path)
            e = _finite(row.get(b), f"line {line}: {b}", path)
            if e <= s:
                raise ConfigError(f"line {line}: expected {a} < {b}, got {s:g}, {e:g}",
                                  file=path)
        ranges.append(PlotRange(pid, geno, s, e, line))
    order = sorted(ranges, key=lambda r: (r.start, r.end))
    for p, q in zip(order, order[1:]):
        overlap = q.start <= p.end if has_f else q.start < p.end
        if overlap:
            raise ConfigError(f"lines {p.line} and {q.line}: ranges of plots {p.plot_id!r} and "
                              f"{q.plot_id!r} overlap", file=path)
    ranges = [PlotRange(r.plot_id, r.genotype or genos.get(r.plot_id), r.start, r.end, r.line)
              for r in ranges]
    return PlotAssignment("frames" if has_f else "time", tuple(ranges), path)
