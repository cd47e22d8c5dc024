"""Everything the report reads: the output tables, ``frames.h5``, ``run.json``
and (optionally) the season file for images, plot indices and truth.

No matplotlib here: this module is plain NumPy/h5py so it can be used (and
tested) without the ``[report]`` extra.
"""
from __future__ import annotations

import csv
import json
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from cropheight_jax.config import RunConfig
from cropheight_jax.engine import qa as QA
from cropheight_jax.errors import CropHeightError

#: Columns of ``plot_heights.csv`` that are always numbers.
NUMERIC_COLUMNS = ("n", "mean_m", "std_m", "median_m", "p05_m", "p95_m", "plant_count",
                   "n_frames", "truth_mean_m", "truth_plant_count")
#: Method order (seed method of each modality first).
METHOD_ORDER = ("color", "frames", "registered")
#: Methods of each modality.
MODALITY_METHODS = {"side_rgb": ("color",), "depth": ("frames", "registered")}
#: The plot table's quality-flag column (:mod:`cropheight_jax.engine.qa`).
QA_COLUMN = "qa_flags"
#: Columns read as text, never as numbers.
TEXT_COLUMNS = ("session", "date", "modality", "method", "plot_id", "genotype", QA_COLUMN)


def _num(s: str):
    """CSV cell -> int / float / NaN (empty) / the string itself."""
    if s is None or s == "":
        return math.nan
    try:
        return int(s)
    except ValueError:
        pass
    try:
        return float(s)
    except ValueError:
        return s


def read_csv(path: str, *, numeric: tuple[str, ...] = (), required: tuple[str, ...] = ()
             ) -> list[dict]:
    """Reads an output table; ``numeric`` columns become numbers (empty = NaN).

    Raises:
      CropHeightError: the file is missing, unreadable or lacks a required column.
    """
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            cols = reader.fieldnames or []
            missing = [c for c in required if c not in cols]
            if missing:
                raise CropHeightError(f"missing column {missing[0]!r} (expected at least "
                                      f"{', '.join(required)})", file=path)
            rows = list(reader)
    except FileNotFoundError:
        raise CropHeightError("missing output table: is this a results directory written by "
                              "process_season.py?", file=path) from None
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise CropHeightError(f"cannot read the table: {e}", file=path) from None
    for r in rows:
        for k in list(r):
            if k in numeric:
                r[k] = _num(r[k])
            elif r[k] == "":
                r[k] = None
            elif k not in TEXT_COLUMNS:
                v = _num(r[k])
                r[k] = v
    return rows


@dataclass
class SessionInfo:
    """One processed session as seen by the report."""
    name: str
    modality: str
    date: str
    frames: int
    run: dict
    #: (N,) int32 plot of each frame, from the season file (None without it)
    plot_index: np.ndarray | None = None
    #: calibration attributes from the season file
    calibration: dict = field(default_factory=dict)
    #: truth arrays present in the season file (small 1-D ones only)
    truth: dict = field(default_factory=dict)


@dataclass
class ReportData:
    """The inputs of one report."""
    results_dir: str
    run: dict
    rows: list[dict]
    hists: list[dict]
    frames_path: str
    config: RunConfig
    sessions: list[SessionInfo]
    plot_ids: list[str]
    genotypes: list[str] | None
    field_path: str | None = None
    field_name: str | None = None
    #: human-readable notes about what the report could not show and why
    notes: list[str] = field(default_factory=list)
    #: the plot table has a ``qa_flags`` column (results older than the flags do not)
    has_qa: bool = False

    def plot_label(self, plot_id: str) -> str:
        """``P001 (G01)``: plot id and genotype."""
        g = self.genotype_of(plot_id)
        return f"{plot_id} ({g})" if g else str(plot_id)

    def genotype_of(self, plot_id: str) -> str | None:
        for r in self.rows:
            if r["plot_id"] == plot_id and r.get("genotype"):
                return str(r["genotype"])
        if self.genotypes is not None and plot_id in self.plot_ids:
            return self.genotypes[self.plot_ids.index(plot_id)]
        return None

    def session(self, name: str) -> SessionInfo:
        return next(s for s in self.sessions if s.name == name)


def _load_run_json(results_dir: str) -> dict:
    path = os.path.join(results_dir, "run.json")
    if not os.path.isdir(results_dir):
        raise CropHeightError("no such results directory", file=results_dir)
    try:
        with open(path, encoding="utf-8") as fh:
            run = json.load(fh)
    except FileNotFoundError:
        raise CropHeightError("no run.json: not a complete results directory (run "
                              "process_season.py first, or finish it with --resume)",
                              file=path) from None
    except (OSError, ValueError) as e:
        raise CropHeightError(f"cannot read run.json: {e}", file=path) from None
    if not isinstance(run, dict) or not isinstance(run.get("sessions"), dict):
        raise CropHeightError("run.json has no 'sessions' table", file=path)
    return run


def _config_from_run(run: dict, path: str) -> RunConfig:
    cfg = run.get("config")
    if not isinstance(cfg, dict):
        return RunConfig()
    try:
        return RunConfig().override(cfg, source=path)
    except CropHeightError:
        raise
    except (TypeError, ValueError) as e:
        raise CropHeightError(f"config in run.json is not valid: {e}", file=path) from None


def _fingerprint_matches(path: str, recorded: dict) -> bool:
    try:
        st = os.stat(path)
    except OSError:
        return False
    size, mtime = recorded.get("size_bytes"), recorded.get("mtime_ns")
    return (size is None or st.st_size == size) and (mtime is None or st.st_mtime_ns == mtime)


def load(results_dir: str, *, field_path: str | None = None) -> ReportData:
    """Reads a results directory (and the season file, when found) for the report.

    Args:
      results_dir: the directory ``process_season.py --out`` wrote.
      field_path: the season file; default ``run.json["input"]["path"]`` when it exists.

    Raises:
      CropHeightError: missing or unreadable outputs, or an explicit field path that
        cannot be opened.
    """
    import h5py

    results_dir = os.path.abspath(os.fspath(results_dir))
    run = _load_run_json(results_dir)
    run_path = os.path.join(results_dir, "run.json")
    config = _config_from_run(run, run_path)
    rows = read_csv(os.path.join(results_dir, "plot_heights.csv"), numeric=NUMERIC_COLUMNS,
                    required=("session", "method", "plot_id", "mean_m"))
    has_qa = bool(rows) and QA_COLUMN in rows[0]
    hists = read_csv(os.path.join(results_dir, "plot_histograms.csv"),
                     numeric=("bin_lo_m", "bin_hi_m", "count"),
                     required=("session", "plot_id", "method", "bin_lo_m", "bin_hi_m", "count"))
    frames_path = os.path.join(results_dir, "frames.h5")
    if not os.path.exists(frames_path):
        raise CropHeightError("missing frames.h5", file=frames_path)
    notes: list[str] = []
    sessions: list[SessionInfo] = []
    date_of = {r["session"]: r.get("date") for r in rows}
    try:
        with h5py.File(frames_path, "r") as f:
            for name, info in run["sessions"].items():
                g = f.get(f"sessions/{name}")
                if g is None:
                    notes.append(f"{name}: no per-frame results in frames.h5")
                    n = int(info.get("frames", 0))
                else:
                    first = next(iter(g.values()), None)
                    n = int(first.shape[0]) if first is not None else 0
                sessions.append(SessionInfo(name=name, modality=info.get("modality", "?"),
                                            date=str(date_of.get(name) or ""), frames=n,
                                            run=info))
    except OSError as e:
        raise CropHeightError(f"cannot read frames.h5: {e}", file=frames_path) from None

    recorded = run.get("input") or {}
    explicit = field_path is not None
    if field_path is None and recorded.get("path") and os.path.exists(recorded["path"]):
        field_path = recorded["path"]
    plot_ids: list[str] = []
    genotypes = None
    field_name = None
    if field_path is not None:
        field_path = os.path.abspath(os.fspath(field_path))
        if not os.path.exists(field_path):
            raise CropHeightError("no such season file", file=field_path)
        if not _fingerprint_matches(field_path, recorded):
            notes.append("the season file's size or modification time differs from the one "
                         "recorded in run.json: images and truth may not match the results")
        try:
            plot_ids, genotypes, field_name = _read_field(field_path, sessions, notes)
        except CropHeightError as e:
            if explicit:
                raise
            notes.append(f"cannot read the season file recorded in run.json ({e}): no frame "
                         f"images, plot boundaries or truth")
            field_path = None
            for s in sessions:
                s.plot_index, s.calibration, s.truth = None, {}, {}
    else:
        notes.append("season file not found (pass --field FIELD.h5): no frame images, plot "
                     "boundaries, registered contours or truth histograms")
    if not plot_ids:
        seen = []
        for r in rows:
            if r["plot_id"] not in seen:
                seen.append(r["plot_id"])
        plot_ids = seen
    sessions.sort(key=lambda s: (s.date or "", s.name))
    return ReportData(results_dir=results_dir, run=run, rows=rows, hists=hists,
                      frames_path=frames_path, config=config, sessions=sessions,
                      plot_ids=plot_ids, genotypes=genotypes, field_path=field_path,
                      field_name=field_name, notes=notes, has_qa=has_qa)


#: truth datasets the report reads (1-D, small)
TRUTH_KEYS = ("height_m", "top_row_px", "plant_height_m", "plant_plot_index", "plant_x_m",
              "camera_x_m")


def _read_field(path: str, sessions: list[SessionInfo], notes: list[str]):
    from cropheight_jax.io.season import SeasonFile
    with SeasonFile(path, validate=False) as season:
        plot_ids = list(season.plots.plot_id)
        genotypes = list(season.plots.genotype) if season.plots.genotype is not None else None
        field_name = season.h5.attrs.get("field")
        field_name = field_name.decode() if isinstance(field_name, bytes) else field_name
        for s in sessions:
            ss = season.sessions.get(s.name)
            if ss is None:
                notes.append(f"{s.name}: not in the season file")
                continue
            if ss.n_frames != s.frames:
                notes.append(f"{s.name}: the season file has {ss.n_frames} frames, frames.h5 "
                             f"{s.frames}: images and truth of this session are not shown")
                continue
            s.plot_index = ss.plot_index.copy()
            s.calibration = dict(ss.calibration)
            if not s.date:
                s.date = ss.date
            for k in TRUTH_KEYS:
                t = ss.truth(k)
                if t is not None and np.ndim(t) == 1:
                    s.truth[k] = np.asarray(t)
    return plot_ids, genotypes, (str(field_name) if field_name else None)


def read_frames(field_path: str, session: str, indices) -> np.ndarray:
    """Frames ``indices`` of a session of the season file, (n, H, W[, 3])."""
    from cropheight_jax.io.season import SeasonFile
    with SeasonFile(field_path, validate=False) as season:
        return season.sessions[session].read_frames(indices)


def read_frame_results(frames_path: str, session: str, keys=None, start: int = 0,
                       stop: int | None = None) -> dict[str, np.ndarray]:
    """Per-frame arrays ``[start, stop)`` of one session from ``frames.h5`` (all, or ``keys``)."""
    import h5py
    with h5py.File(frames_path, "r") as f:
        g = f.get(f"sessions/{session}")
        if g is None:
            return {}
        out = {}
        for k in g:
            ds = g[k]
            if (keys is not None and k not in keys) or not isinstance(ds, h5py.Dataset) \
                    or ds.ndim < 1:
                continue
            # a 1-D contour_x_m is the sample grid shared by every frame (SEASON_FORMAT)
            out[k] = ds[()] if k in GRID_DATASETS and ds.ndim == 1 else ds[start:stop]
        return out


#: Datasets of frames.h5 that may be one array for all frames instead of per frame.
GRID_DATASETS = ("contour_x_m",)


#: Frames read at a time when a session's contours are scanned.
SCAN_CHUNK = 2048


def frame_summary(frames_path: str, session: str) -> dict[str, np.ndarray]:
    """The small per-frame arrays of a session, with ``contour_empty`` (N,) bool for
    depth sessions (contours scanned in chunks, never loaded whole)."""
    import h5py
    out: dict[str, np.ndarray] = {}
    with h5py.File(frames_path, "r") as f:
        g = f.get(f"sessions/{session}")
        if g is None:
            return out
        for k in g:
            ds = g[k]
            if isinstance(ds, h5py.Dataset) and ds.ndim == 1 and k not in GRID_DATASETS:
                out[k] = ds[()]
        if "contour_m" in g:
            c = g["contour_m"]
            empty = np.zeros(c.shape[0], bool)
            for a in range(0, c.shape[0], SCAN_CHUNK):
                blk = c[a:a + SCAN_CHUNK]
                empty[a:a + blk.shape[0]] = ~np.isfinite(blk).any(axis=tuple(range(1, blk.ndim)))
            out["contour_empty"] = empty
    return out


def runs_of(plot_index: np.ndarray) -> list[tuple[int, int, int]]:
    """Contiguous runs ``(plot, start, stop)`` of frames of one plot (plot >= 0)."""
    pi = np.asarray(plot_index)
    if pi.size == 0:
        return []
    edges = np.flatnonzero(np.diff(pi)) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [pi.size]])
    return [(int(pi[a]), int(a), int(b)) for a, b in zip(starts, stops) if pi[a] >= 0]


def sample_frames(plot_index: np.ndarray | None, n_frames: int, k: int) -> np.ndarray:
    """Up to ``k`` frame indices spread over the session, preferring frames in plots."""
    if n_frames <= 0 or k <= 0:
        return np.zeros(0, np.int64)
    cand = np.arange(n_frames)
    if plot_index is not None and np.any(plot_index >= 0):
        cand = cand[plot_index >= 0]
    if cand.size <= k:
        return cand
    pos = np.linspace(0, cand.size - 1, k + 2)[1:-1].round().astype(np.int64)
    return np.unique(cand[pos])


def genotype_stats(rows: list[dict]) -> dict:
    """Per (method, genotype, session): pooled mean and sd of the plots' samples.

    Plots of one genotype are pooled from their (n, mean, sd with ddof=1): the
    mean over all samples and the sample sd (ddof=1) of all samples together
    (within + between plots), exactly as if the samples were concatenated. Truth means are averaged
    over plots. Returns ``{method: {genotype: [(date, session, mean, sd, truth), ...]}}``
    sorted by date.
    """
    groups: dict = {}
    for r in rows:
        g = r.get("genotype") or r["plot_id"]
        key = (r["method"], str(g), r["session"], r.get("date") or "")
        groups.setdefault(key, []).append(r)
    out: dict = {}
    for (method, g, session, date), rs in groups.items():
        n = np.array([r["n"] if isinstance(r["n"], (int, float)) else 0 for r in rs], float)
        m = np.array([r["mean_m"] for r in rs], float)
        sd = np.array([r["std_m"] for r in rs], float)
        ok = (n > 0) & np.isfinite(m)
        if ok.any():
            N = n[ok].sum()
            M = float((n[ok] * m[ok]).sum() / N)
            within = np.where(n[ok] > 1, (n[ok] - 1) * np.nan_to_num(sd[ok]) ** 2, 0.0)
            ss = float((within + n[ok] * (m[ok] - M) ** 2).sum())
            S = math.sqrt(ss / (N - 1)) if N > 1 else math.nan
        else:
            M, S = math.nan, math.nan
        tr = np.array([r.get("truth_mean_m", math.nan) for r in rs], float)
        T = float(np.nanmean(tr)) if np.isfinite(tr).any() else math.nan
        out.setdefault(method, {}).setdefault(g, []).append((date, session, M, S, T))
    for method in out:
        for g in out[method]:
            out[method][g].sort()
    return out


def error_summary(rows: list[dict]) -> list[dict]:
    """Per (session, method): plots with truth, mean |error|, mean error (bias), in metres."""
    acc: dict = {}
    for r in rows:
        t, m = r.get("truth_mean_m"), r.get("mean_m")
        if not (isinstance(t, float) and isinstance(m, float) and math.isfinite(t)
                and math.isfinite(m)):
            continue
        acc.setdefault((r["session"], r["method"]), []).append((m - t, t))
    out = []
    for (s, meth), v in acc.items():
        e = np.array([a for a, _ in v])
        t = np.array([b for _, b in v])
        out.append({"session": s, "method": meth, "plots": len(v),
                    "mae_m": float(np.abs(e).mean()), "bias_m": float(e.mean()),
                    "mape_pct": float(100 * np.mean(np.abs(e) / np.maximum(t, 1e-9)))})
    return out


def missing_reasons(modality: str, arrays: dict, plot_index: np.ndarray | None) -> list[dict]:
    """Frames without a result grouped by reason: ``[{"reason", "count", "frames"}, ...]``.

    Args:
      modality: the session's modality.
      arrays: per-frame arrays: ``height_m`` (side_rgb); ``contour_empty`` (or
        ``contour_m``), optional ``front_row_z_m`` and ``n_peaks`` (depth).
      plot_index: (N,) plot of each frame, or None when unknown.
    """
    out = []
    where = (lambda m: m & (plot_index >= 0)) if plot_index is not None else (lambda m: m)

    def add(reason, mask):
        idx = np.flatnonzero(mask)
        if idx.size:
            out.append({"reason": reason, "count": int(idx.size), "frames": idx[:30].tolist()})

    if modality == "side_rgb" and "height_m" in arrays:
        miss = ~np.isfinite(arrays["height_m"])
        add("no height line found (too few columns with a crop boundary)", where(miss))
        if plot_index is not None:
            add("no height line found, headland frames (not in any plot)",
                miss & (plot_index < 0))
    elif modality == "depth" and ("contour_empty" in arrays or "contour_m" in arrays):
        empty = arrays.get("contour_empty")
        if empty is None:
            c = arrays["contour_m"]
            empty = ~np.isfinite(c).any(axis=tuple(range(1, c.ndim)))
        zf = arrays.get("front_row_z_m")
        if zf is not None:
            add("no front row found (no above-ground pixels with enough density)",
                where(empty & ~np.isfinite(zf)))
            add("no measurement in the front-row band", where(empty & np.isfinite(zf)))
        else:
            add("empty height contour", where(empty))
        if plot_index is not None:
            add("empty contour, alley frames (not in any plot)", empty & (plot_index < 0))
        npk = arrays.get("n_peaks")
        if npk is not None:
            add("contour but no peak in the frame's strip (method 1 gets no sample from this "
                "frame; normal where plants are sparser than the travel per frame)",
                where(~empty & (npk == 0)))
    return out


# ----------------------------------------------------------------------------- quality flags
def row_flags(row: dict) -> list[str]:
    """The flag names of a plot row (none when the row has no ``qa_flags`` cell)."""
    v = row.get(QA_COLUMN)
    return QA.split_flags(v) if isinstance(v, str) else []


def flag_info(name: str) -> QA.QAFlag:
    """The registry's entry of a flag; one that names only itself for a flag this
    cropheight_jax does not define (results of another version)."""
    f = QA.FLAGS.get(name)
    if f is not None:
        return f
    return QA.QAFlag(name, "?", "not defined by the installed cropheight_jax (the results "
                     "were written by another version)", "?")


def flag_order(names) -> list[str]:
    """Distinct flag names: the registry's order first, then unknown ones as they come."""
    names = list(dict.fromkeys(names))
    return [n for n in QA.FLAGS if n in names] + [n for n in names if n not in QA.FLAGS]


def threshold_values(threshold: str, qa_cfg) -> str:
    """``min_frames = 5, min_valid_frac = 0.5``: the values, in ``qa_cfg`` (the run's
    QAConfig), of the ``qa.<field>`` settings a flag's threshold names."""
    names = dict.fromkeys(re.findall(r"\bqa\.([A-Za-z_]\w*)", threshold or ""))
    return ", ".join(f"{n} = {getattr(qa_cfg, n)!r}" for n in names
                     if qa_cfg is not None and hasattr(qa_cfg, n))


def flagged_plots(rows: list[dict], session: str) -> list[dict]:
    """Plots of ``session`` with a flagged row, in table order:
    ``[{"plot_id", "flags": [names], "by_method": {method: [names]}}]``."""
    out: dict = {}
    for r in rows:
        if r.get("session") != session:
            continue
        names = row_flags(r)
        if names:
            p = out.setdefault(r["plot_id"], {"plot_id": r["plot_id"], "flags": [],
                                                "by_method": {}})
            p["by_method"][r.get("method")] = names
            p["flags"] = flag_order(p["flags"] + names)
    return list(out.values())


def qa_summary(d: ReportData) -> list[dict]:
    """Per session (report order, then any other session of the table): QA counts of
    its plot rows as the table has them: ``{"session", "date", "modality", "rows",
    "rows_flagged", "by_flag": {name: rows}, "plots": flagged_plots(...),
    "recorded": run.json's qa counts or None}``."""
    names = [s.name for s in d.sessions]
    for r in d.rows:
        if r["session"] not in names:
            names.append(r["session"])
    info = {s.name: s for s in d.sessions}
    out = []
    for name in names:
        rows = [r for r in d.rows if r["session"] == name]
        by: dict = {}
        flagged = 0
        for r in rows:
            fl = row_flags(r)
            flagged += bool(fl)
            for n in fl:
                by[n] = by.get(n, 0) + 1
        s = info.get(name)
        rec = s.run.get("qa") if s is not None else None
        out.append({"session": name, "date": s.date if s else (rows[0].get("date") or ""),
                    "modality": s.modality if s else (rows[0].get("modality") or "?"),
                    "rows": len(rows), "rows_flagged": flagged,
                    "by_flag": {n: by[n] for n in flag_order(by)},
                    "plots": flagged_plots(d.rows, name),
                    "recorded": rec if isinstance(rec, dict) else None})
    return out


def plot_frame(plot_index: np.ndarray | None, plot: int) -> int | None:
    """A frame of ``plot`` to show: the middle one of its longest run of frames
    (None when no frame is in the plot)."""
    if plot_index is None:
        return None
    best = None
    for p, a, b in runs_of(plot_index):
        if p == plot and (best is None or b - a > best[1] - best[0]):
            best = (a, b)
    return None if best is None else (best[0] + best[1]) // 2
