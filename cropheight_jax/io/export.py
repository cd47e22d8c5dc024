"""Plot heights out to GIS and breeding databases.

* :func:`plot_geojson`: ``plot_heights.geojson`` (written by the engine beside
  ``plot_heights.csv`` when ``/plots`` has ``geometry_wkt``): one Feature per
  plot, WGS84 lon/lat, properties ``plot_id``, ``genotype``, the plot's extra
  columns and, per session and method, ``<session>.<method>.mean_m``,
  ``.n`` and ``.qa_flags``.
* :func:`brapi_observations`: BrAPI v2 ``ObservationNewRequest`` objects, one
  per plot row with a mean (``value`` the mean in metres as a string,
  ``observationUnitDbId``/``Name`` the plot id, ``germplasmName`` the genotype,
  variable / study / season from ``[brapi]`` (:class:`BrAPIConfig`),
  ``observationTimeStamp`` the mean frame time of the plot in the session
  (POSIX ``timestamp_s`` in the season file) or the session's date at 00:00 UTC,
  ``geoCoordinates`` the plot centroid where the plot has geometry;
  ``additionalInfo`` (strings only, as the schema says) session, method, n,
  sd_m, qa_flags, modality).
* :func:`fieldbook_rows`: ``plot_id, trait, value, timestamp, session, method,
  n, qa_flags`` -- the plot/trait/value/timestamp layout of Field Book exports
  and database upload templates.
"""
from __future__ import annotations

import csv
import datetime
import io
import json
import math
import os
from typing import Mapping, Sequence

import numpy as np

from cropheight_jax.errors import ConfigError, CropHeightError

#: The plot_heights columns that are not plot attributes.
_ROW_ONLY = {"session", "date", "modality", "method", "n", "mean_m", "std_m", "median_m",
             "p05_m", "p95_m", "plant_count", "qa_flags", "n_frames", "truth_mean_m",
             "truth_plant_count", "geometry_wkt"}
FIELDBOOK_COLUMNS = ("plot_id", "trait", "value", "timestamp", "session", "method", "n",
                     "qa_flags")


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "item"):
        return _clean(v.item())
    return v


def plot_geojson(rows: Sequence[Mapping]) -> dict | None:
    """The GeoJSON FeatureCollection of plot rows carrying ``geometry_wkt``
    (None when no row has one). Needs shapely (the ``[gis]`` extra)."""
    import shapely
    by_plot: dict[str, dict] = {}
    for r in rows:
        wkt = r.get("geometry_wkt")
        if not wkt or not isinstance(wkt, str):
            continue
        pid = str(r["plot_id"])
        f = by_plot.get(pid)
        if f is None:
            geom = shapely.from_wkt(wkt)
            props = {"plot_id": pid, "genotype": _clean(r.get("genotype"))}
            for k, v in r.items():
                if k not in _ROW_ONLY and k not in props:
                    props[k] = _clean(v)
            f = by_plot[pid] = {"type": "Feature", "properties": props,
                                "geometry": json.loads(shapely.to_geojson(geom))}
        key = f"{r['session']}.{r['method']}"
        p = f["properties"]
        p[f"{key}.mean_m"] = _clean(r.get("mean_m")) if r.get("n") else None
        p[f"{key}.n"] = _clean(r.get("n"))
        p[f"{key}.qa_flags"] = r.get("qa_flags") or ""
    if not by_plot:
        return None
    return {"type": "FeatureCollection", "features": list(by_plot.values())}


def write_plot_geojson(path: str, rows: Sequence[Mapping]) -> bool:
    """Writes :func:`plot_geojson` atomically; False when shapely is missing or no
    row has geometry."""
    try:
        import shapely  # noqa: F401
    except ImportError:
        return False
    fc = plot_geojson(rows)
    if fc is None:
        return False
    from cropheight_jax.io.atomic import write_bytes_atomic
    write_bytes_atomic(path, json.dumps(fc, allow_nan=False).encode())
    return True


# ----------------------------------------------------------------------------- BrAPI
def _iso(t: float) -> str:
    return datetime.datetime.fromtimestamp(t, datetime.timezone.utc).strftime(
        "%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def plot_times(field_path: str | None, rows: Sequence[Mapping]) -> dict[tuple[str, str], str]:
    """{(session, plot_id): ISO time} from the mean ``timestamp_s`` of each plot's
    frames, where the season file exists and its times are POSIX seconds."""
    out: dict[tuple[str, str], str] = {}
    if not field_path or not os.path.isfile(field_path):
        return out
    import h5py
    from cropheight_jax.io.season import read_str_array
    try:
        with h5py.File(field_path, "r") as f:
            ids = read_str_array(f["plots/plot_id"])
            for s in {r["session"] for r in rows}:
                g = f.get(f"sessions/{s}")
                if g is None or "timestamp_s" not in g or "plot_index" not in g:
                    continue
                ts, pi = g["timestamp_s"][()], g["plot_index"][()]
                if ts.shape != pi.shape:
                    continue
                for k in np.unique(pi[pi >= 0]):
                    t = float(np.mean(ts[pi == k]))
                    if 1e8 < t < 1e10:
                        out[(s, ids[int(k)])] = _iso(t)
    except (OSError, KeyError, ValueError):
        return {}
    return out


def brapi_observations(rows: Sequence[Mapping], cfg, *, times: Mapping | None = None
                       ) -> list[dict]:
    """BrAPI v2 ObservationNewRequest objects (see the module docstring)."""
    times = times or {}
    out = []
    centroids: dict[str, list[float]] = {}
    for r in rows:
        n = r.get("n")
        mean = r.get("mean_m")
        if not n or mean is None or (isinstance(mean, float) and not math.isfinite(mean)):
            continue
        pid = str(r["plot_id"])
        date = str(r.get("date") or "")
        ts = times.get((r["session"], pid)) or (f"{date}T00:00:00.000Z" if date else None)
        info = {"session": str(r["session"]), "method": str(r["method"]),
                "modality": str(r.get("modality") or ""), "n": str(int(n)),
                "sd_m": "" if _clean(r.get("std_m")) is None else f"{float(r['std_m']):.4f}",
                "qa_flags": str(r.get("qa_flags") or ""), "unit": "m"}
        o = {"observationUnitDbId": pid, "observationUnitName": pid,
             "observationVariableName": cfg.observation_variable_name,
             "value": f"{float(mean):.4f}", "collector": cfg.collector,
             "additionalInfo": info}
        if r.get("genotype"):
            o["germplasmName"] = str(r["genotype"])
        if cfg.observation_variable_db_id:
            o["observationVariableDbId"] = cfg.observation_variable_db_id
        if cfg.study_db_id:
            o["studyDbId"] = cfg.study_db_id
        if ts:
            o["observationTimeStamp"] = ts
        season = cfg.season_db_id or date[:4]
        if season:
            o["season"] = {"seasonDbId": season, "seasonName": season}
            if date[:4].isdigit():
                o["season"]["year"] = int(date[:4])
        wkt = r.get("geometry_wkt")
        if isinstance(wkt, str) and wkt:
            if pid not in centroids:
                import shapely
                c = shapely.centroid(shapely.from_wkt(wkt))
                centroids[pid] = [round(c.x, 9), round(c.y, 9)]
            o["geoCoordinates"] = {"type": "Feature", "geometry": {
                "type": "Point", "coordinates": centroids[pid]}}
        out.append(o)
    return out


def fieldbook_rows(obs: Sequence[Mapping]) -> list[dict]:
    """Field-book CSV rows from BrAPI observations."""
    return [{"plot_id": o["observationUnitName"], "trait": o["observationVariableName"],
             "value": o["value"], "timestamp": o.get("observationTimeStamp", ""),
             "session": o["additionalInfo"]["session"], "method": o["additionalInfo"]["method"],
             "n": o["additionalInfo"]["n"], "qa_flags": o["additionalInfo"]["qa_flags"]}
            for o in obs]


def export_results(results_dir: str, *, brapi: str | None = None, fieldbook: str | None = None,
                   config: str | None = None, methods: Sequence[str] | None = None
                   ) -> dict[str, int]:
    """Writes the BrAPI JSON and/or field-book CSV of a results directory
    (atomically); returns {path: observations}."""
    from cropheight_jax.io.atomic import write_bytes_atomic
    from cropheight_jax.report.data import (NUMERIC_COLUMNS, _config_from_run, _load_run_json,
                                            read_csv)
    run = _load_run_json(results_dir)
    run_json = os.path.join(results_dir, "run.json")
    cfg = _config_from_run(run, run_json)
    if config:
        cfg = cfg.override(_brapi_only(config), source=config)
    rows = read_csv(os.path.join(results_dir, "plot_heights.csv"), numeric=NUMERIC_COLUMNS,
                    required=("session", "method", "plot_id", "n", "mean_m"))
    if methods:
        known = sorted({r["method"] for r in rows})
        bad = [m for m in methods if m not in known]
        if bad:
            raise ConfigError(f"--method {bad[0]!r} is not in the results (methods: "
                              f"{', '.join(known)})", file=results_dir)
        rows = [r for r in rows if r["method"] in methods]
    field_path = (run.get("input") or {}).get("path")
    obs = brapi_observations(rows, cfg.brapi, times=plot_times(field_path, rows))
    done = {}
    for path in (brapi, fieldbook):
        if path and os.path.isdir(path):
            raise CropHeightError("expected an output file name, got a directory", file=path)
    try:
        if brapi:
            write_bytes_atomic(brapi, json.dumps(obs, indent=1,
                                                         allow_nan=False).encode())
            done[brapi] = len(obs)
        if fieldbook:
            buf = io.StringIO()
            w = csv.DictWriter(buf, fieldnames=FIELDBOOK_COLUMNS, lineterminator="\n")
            w.writeheader()
            w.writerows(fieldbook_rows(obs))
            write_bytes_atomic(fieldbook, buf.getvalue().encode())
            done[fieldbook] = len(obs)
    except OSError as e:
        raise CropHeightError(f"cannot write the export: {e.strerror}",
                              file=e.filename or brapi or fieldbook) from None
    return done


def _brapi_only(path: str) -> dict:
    from cropheight_jax.config import load_toml
    data = load_toml(path)
    return {"brapi": data["brapi"]} if "brapi" in data else {}
