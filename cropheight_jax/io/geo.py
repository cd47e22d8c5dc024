"""Plots from a field map and a GNSS track (optional extra ``[gis]``).

Which plot a frame shows follows from where the camera was and where it looked:

* **Field map** (:func:`read_plot_map`): plot polygons with a plot id and any
  other properties (genotype, rep, block, ...). A GeoJSON FeatureCollection in
  the CRS its ``crs`` member names (RFC 7946 WGS84 lon/lat by default), or a
  GeoPackage / shapefile through ``pyogrio``. Ids must be unique and polygons
  must not overlap (touching edges are fine).
* **Track** (:func:`read_track`): NMEA 0183 ``GGA`` / ``RMC`` sentences (parsed
  with ``pynmea2``; GGA's fix quality kept, RMC gives the date; without RMC the
  session's date is used, UTC) or a CSV with a time column (``timestamp_s``,
  ``time_s`` or ``time``: seconds in the frames' clock, or ISO 8601 with a
  zone), ``lat``/``lon`` (or ``latitude``/``longitude``) or
  ``easting``/``northing`` in a CRS given on the command line, and optionally
  ``fix_quality`` (GGA codes) and ``heading_deg`` (clockwise from north).
* **Placement** (:class:`Placement`): positions are interpolated linearly at
  each frame's ``timestamp_s`` (plus ``time_offset_s``) in the UTM zone of the
  track's mean position. The heading is the logged one where the CSV has
  ``heading_deg``, otherwise the direction of travel over
  ``HEADING_BASELINE_M`` either side of the frame along the track. The camera
  sits at the lever arm (forward, right, up; metres, vehicle frame, from the
  antenna) from the antenna; the **view point** is ``view_forward_m`` ahead of
  and ``view_right_m`` to the right of the camera (negative = left): for the
  depth camera the measured row's horizontal distance, for the side camera its
  viewing distance. The up component is stored but not used (plots are 2-D).
* ``plot_index`` = the plot whose polygon contains the view point (an STRtree
  query over all frames at once), ``-1`` elsewhere and within
  ``edge_buffer_m`` of a polygon's edge. Frames whose fix is worse than
  ``min_fix`` (``rtk`` fixed by default; then ``float``, ``dgps``, ``gps``) are
  marked (``poor_fix``) and, with ``drop_poor_fix``, left out (``-1``).

Every bad input raises :class:`~cropheight_jax.errors.ConfigError` (one
line naming the file and what was expected); nothing here writes files.
"""
from __future__ import annotations

import datetime
import json
import math
import os
from dataclasses import dataclass, field
from typing import Sequence

import h5py
import numpy as np

from cropheight_jax.errors import ConfigError, CropHeightError

GIS_EXTRA = "pip install 'cropheight-jax[gis]'"
#: Distance (m) along the track either side of a frame over which the heading is taken.
HEADING_BASELINE_M = 1.0
#: Largest time between two track samples that a frame may fall between (s).
MAX_GAP_S = 2.0
#: Fix classes, best first, and the GGA fix-quality codes in each.
FIX_CLASSES = {"rtk": (4,), "float": (5,), "dgps": (2, 3, 9), "gps": (1,)}
#: Rank of each GGA code (higher is better); codes not listed (0, 6, 7, 8) rank 0.
FIX_RANK = {4: 4, 5: 3, 2: 2, 3: 2, 9: 2, 1: 1}
MIN_FIX_RANK = {"rtk": 4, "float": 3, "dgps": 2, "gps": 1}
#: CRS of the geometry stored in ``/plots/geometry_wkt`` and written to GeoJSON.
WGS84 = "OGC:CRS84"
#: Per-frame datasets written beside ``plot_index``.
FRAME_DATASETS = ("easting_m", "northing_m", "lat", "lon", "fix_quality", "poor_fix")


def require_gis(what: str = "this feature"):
    """Imports shapely, pyproj, pynmea2; a one-line ConfigError naming the extra when missing."""
    try:
        import pynmea2  # noqa: F401
        import pyproj  # noqa: F401
        import shapely  # noqa: F401
    except ImportError as e:
        raise ConfigError(f"{what} needs the GIS libraries ({e.name} is not installed): "
                          f"{GIS_EXTRA}") from None
    if int(shapely.__version__.split(".")[0]) < 2:
        raise ConfigError(f"{what} needs shapely >= 2 (found {shapely.__version__}): "
                          f"{GIS_EXTRA}")


def _crs(value, file: str, what: str):
    import pyproj
    try:
        return pyproj.CRS.from_user_input(value)
    except (pyproj.exceptions.CRSError, TypeError, ValueError) as e:
        raise ConfigError(f"cannot read the {what} CRS {value!r} (expected e.g. EPSG:4326, "
                          f"EPSG:32616 or urn:ogc:def:crs:EPSG::32616): "
                          f"{str(e).splitlines()[0]}", file=file) from None


def utm_crs(lon: float, lat: float):
    """The WGS84 UTM zone CRS (EPSG 326zz north, 327zz south) at ``lon, lat``."""
    import pyproj
    zone = int(min(max((lon + 180.0) // 6.0 + 1, 1), 60))
    return pyproj.CRS.from_epsg((32600 if lat >= 0 else 32700) + zone)


def _transformer(src, dst):
    import pyproj
    return pyproj.Transformer.from_crs(src, dst, always_xy=True)


def _transform_geoms(geoms, src, dst):
    import shapely
    tr = _transformer(src, dst)

    def fn(xy):
        x, y = tr.transform(xy[:, 0], xy[:, 1])
        return np.column_stack([x, y])
    return shapely.transform(geoms, fn)


# ----------------------------------------------------------------------------- map
@dataclass
class PlotMap:
    """Plot polygons of a field map.

    Attributes:
      path: the map file.
      plot_ids: (P,) unique ids, file order.
      columns: other properties, each a (P,) array (float64 for numbers with
        NaN where missing, int64 for whole numbers without gaps, object
        strings with "" where missing); ``genotype`` among them when given.
      geoms: (P,) shapely polygons in lon/lat (``WGS84``).
    """
    path: str
    plot_ids: list[str]
    columns: dict[str, np.ndarray]
    geoms: np.ndarray

    def wkt(self) -> list[str]:
        import shapely
        return list(shapely.to_wkt(self.geoms, rounding_precision=9, trim=True))


def _column(values: list) -> np.ndarray:
    nums = [v for v in values if v is not None and v != ""]
    if nums and all(isinstance(v, (int, float, np.integer, np.floating)) and
                    not isinstance(v, bool) for v in nums):
        if len(nums) == len(values) and all(float(v).is_integer() for v in nums):
            return np.array([int(v) for v in values], np.int64)
        return np.array([np.nan if v is None or v == "" else float(v) for v in values])
    return np.array(["" if v is None else str(v) for v in values], dtype=object)


def _read_geojson(path: str):
    import shapely
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, UnicodeDecodeError) as e:
        raise CropHeightError(f"cannot read the plot map: {e}", file=path) from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"plot map is not valid JSON ({e}); expected a GeoJSON "
                          f"FeatureCollection", file=path) from None
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection" or \
            not isinstance(data.get("features"), list):
        raise ConfigError("plot map: expected a GeoJSON FeatureCollection with a 'features' "
                          "list", file=path)
    crs = WGS84
    if "crs" in data and data["crs"] is not None:
        c = data["crs"]
        name = c.get("properties", {}).get("name") if isinstance(c, dict) else None
        if not isinstance(name, str):
            raise ConfigError("plot map: cannot read the CRS: expected \"crs\": {\"type\": "
                              "\"name\", \"properties\": {\"name\": \"EPSG:...\"}}", file=path)
        crs = name
    props, geoms = [], []
    for i, feat in enumerate(data["features"]):
        if not isinstance(feat, dict) or not isinstance(feat.get("geometry"), dict):
            raise ConfigError(f"plot map: feature {i} has no geometry (expected a Polygon or "
                              f"MultiPolygon)", file=path)
        try:
            geoms.append(shapely.geometry.shape(feat["geometry"]))
        except (shapely.errors.GEOSException, ValueError, TypeError, KeyError,
                AttributeError, IndexError) as e:
            raise ConfigError(f"plot map: feature {i}: unreadable geometry ({e})",
                              file=path) from None
        props.append(feat.get("properties") or {})
    return crs, props, geoms


def _read_ogr(path: str):
    import shapely
    try:
        import pyogrio.raw
    except ImportError:
        raise ConfigError(f"reading a GeoPackage or shapefile needs pyogrio: {GIS_EXTRA}",
                          file=path) from None
    try:
        meta, _fids, wkb, fields = pyogrio.raw.read(path)
    except Exception as e:  # pyogrio's errors have no common base
        raise ConfigError(f"cannot read the plot map ({str(e).splitlines()[0]}); expected a "
                          f"GeoJSON, GeoPackage or shapefile", file=path) from None
    crs = meta.get("crs") or WGS84
    names = list(meta.get("fields", []))
    geoms = list(shapely.from_wkb(wkb))
    props = [{n: (None if _isnan(fields[j][i]) else _py(fields[j][i]))
              for j, n in enumerate(names)} for i in range(len(geoms))]
    return crs, props, geoms


def _py(v):
    return v.item() if hasattr(v, "item") else v


def _isnan(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def read_plot_map(path: str, *, id_field: str = "plot_id",
                  genotype_field: str | None = "genotype") -> PlotMap:
    """Reads a field map (see the module docstring).

    Args:
      path: ``.geojson``/``.json`` (read directly), ``.gpkg``/``.shp``/other
        (through pyogrio).
      id_field: the property holding the plot id (required in every feature).
      genotype_field: property copied to the ``genotype`` column (when present).

    Raises:
      ConfigError: unreadable file or CRS, no features, a feature without the
        id, duplicate ids, a geometry that is not a valid polygon, overlapping
        polygons.
    """
    require_gis("--plot-map")
    import shapely
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CropHeightError("plot map not found (expected a GeoJSON, GeoPackage or "
                              "shapefile)", file=path)
    if path.lower().endswith((".geojson", ".json")):
        crs_in, props, geoms = _read_geojson(path)
    else:
        crs_in, props, geoms = _read_ogr(path)
    crs = _crs(crs_in, path, "plot map's")
    if not geoms:
        raise ConfigError("plot map has no features (expected one polygon per plot)", file=path)
    ids = []
    for i, p in enumerate(props):
        v = p.get(id_field)
        if v is None or str(v).strip() == "":
            have = ", ".join(sorted(p)) or "none"
            raise ConfigError(f"plot map: feature {i} has no {id_field!r} property (expected "
                              f"the plot id there, or name its property with --plot-id-field; "
                              f"properties: {have})", file=path)
        ids.append(str(v).strip() if not isinstance(v, float) or not v.is_integer()
                   else str(int(v)))
    seen: dict[str, int] = {}
    for i, pid in enumerate(ids):
        if pid in seen:
            raise ConfigError(f"plot map: duplicate plot id {pid!r} (features {seen[pid]} and "
                              f"{i}; expected unique {id_field!r} values)", file=path)
        seen[pid] = i
    g = np.array(geoms, dtype=object)
    for i, geom in enumerate(g):
        if geom is None or geom.is_empty or geom.geom_type not in ("Polygon", "MultiPolygon"):
            kind = "empty" if geom is None or geom.is_empty else geom.geom_type
            raise ConfigError(f"plot map: plot {ids[i]!r} has a {kind} geometry (expected a "
                              f"Polygon or MultiPolygon)", file=path)
        if not geom.is_valid:
            raise ConfigError(f"plot map: plot {ids[i]!r} has an invalid polygon "
                              f"({shapely.is_valid_reason(geom)})", file=path)
    try:
        ll = _transform_geoms(g, crs, WGS84)
    except Exception as e:  # pyproj raises its own errors for impossible transforms
        raise ConfigError(f"plot map: cannot transform its CRS {crs.to_string()} to WGS84 "
                          f"({e})", file=path) from None
    if not np.all(np.isfinite(shapely.get_coordinates(ll))):
        raise ConfigError(f"plot map: coordinates are not valid in its CRS {crs.to_string()} "
                          f"(a projected map without its 'crs' member?)", file=path)
    b = shapely.bounds(ll)
    if b[:, [1, 3]].min() < -90 or b[:, [1, 3]].max() > 90:
        raise ConfigError(f"plot map: latitudes outside [-90, 90] in CRS {crs.to_string()} (a "
                          f"projected map without its 'crs' member?)", file=path)
    _check_overlaps(ll, ids, path)
    keys: list[str] = []
    for p in props:
        for k in p:
            if k != id_field and k not in keys:
                keys.append(k)
    cols = {}
    for k in keys:
        out = "genotype" if genotype_field and k == genotype_field else k
        if out in ("plot_id", "geometry_wkt"):
            continue
        cols[out] = _column([p.get(k) for p in props])
    return PlotMap(path, ids, cols, ll)


def _check_overlaps(ll, ids: list[str], path: str) -> None:
    import shapely
    c = shapely.centroid(shapely.union_all(ll))
    metric = _transform_geoms(ll, WGS84, utm_crs(c.x, c.y))
    tree = shapely.STRtree(metric)
    a, b = tree.query(metric, predicate="intersects")
    keep = a < b
    a, b = a[keep], b[keep]
    if a.size:
        area = shapely.area(shapely.intersection(metric[a], metric[b]))
        bad = np.flatnonzero(area > 1e-4)   # more than 1 cm^2: not just a shared edge
        if bad.size:
            i, j = int(a[bad[0]]), int(b[bad[0]])
            raise ConfigError(f"plot map: plots {ids[i]!r} and {ids[j]!r} overlap "
                              f"({area[bad[0]]:.3g} m^2; expected disjoint plot polygons)",
                              file=path)


# ----------------------------------------------------------------------------- track
@dataclass
class Track:
    """A GNSS antenna track.

    Attributes:
      t: (T,) seconds, strictly increasing (POSIX seconds for NMEA, the CSV's
        clock for CSV tracks).
      x, y: (T,) coordinates in ``crs`` (lon, lat for a geographic CRS).
      fix: (T,) int GGA fix quality, -1 where unknown.
      heading_deg: (T,) logged heading (clockwise from north) or None.
    """
    path: str
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    crs: object
    fix: np.ndarray
    heading_deg: np.ndarray | None = None


def _date_of(date) -> datetime.date | None:
    if date is None:
        return None
    if isinstance(date, datetime.date):
        return date
    return datetime.date.fromisoformat(str(date))


def read_nmea(path: str, *, date=None) -> Track:
    """Reads GGA (position, fix quality) and RMC (date, and position where there
    is no GGA) sentences; other sentences are skipped. ``date`` (ISO) dates GGA
    fixes logged before any RMC (or in a log without RMC), UTC."""
    require_gis("--gnss")
    try:
        import pynmea2
    except ImportError:
        raise ConfigError(f"reading NMEA needs pynmea2: {GIS_EXTRA}", file=path) from None
    gga, rmc = [], []
    day = None
    pending = []
    try:
        fh = open(path, encoding="ascii", errors="strict")
    except OSError as e:
        raise CropHeightError(f"cannot read the GNSS track: {e.strerror}", file=path) from None
    with fh:
        try:
            for n, line in enumerate(fh, 1):
                line = line.strip()
                if not line:
                    continue
                if not line.startswith(("$", "!")):
                    raise ConfigError(f"line {n}: not an NMEA 0183 sentence (expected '$..GGA' "
                                      f"or '$..RMC' lines, or a CSV track with a .csv name)",
                                      file=path)
                try:
                    msg = pynmea2.parse(line, check=True)
                except (pynmea2.ParseError, pynmea2.ChecksumError, ValueError) as e:
                    raise ConfigError(f"line {n}: bad NMEA sentence ({str(e).splitlines()[0][:80]})",
                                      file=path) from None
                kind = getattr(msg, "sentence_type", "")
                if kind == "RMC":
                    if msg.datestamp is None or msg.timestamp is None:
                        continue
                    day = msg.datestamp
                    if msg.latitude is not None and msg.lat:
                        rmc.append((datetime.datetime.combine(day, msg.timestamp),
                                    msg.latitude, msg.longitude, 1 if msg.status == "A" else 0))
                    for rec in pending:
                        gga.append((datetime.datetime.combine(day, rec[0]),) + rec[1:])
                    pending = []
                elif kind == "GGA":
                    if msg.timestamp is None or not msg.lat:
                        continue
                    q = int(msg.gps_qual or 0)
                    rec = (msg.timestamp, msg.latitude, msg.longitude, q)
                    if day is None:
                        pending.append(rec)
                    else:
                        gga.append((datetime.datetime.combine(day, rec[0]),) + rec[1:])
        except UnicodeDecodeError:
            raise ConfigError("not an NMEA 0183 log (non-ASCII bytes)", file=path) from None
    if pending:
        d = _date_of(date)
        if d is None:
            raise ConfigError("GGA sentences without a date (no RMC in the log and no session "
                              "date)", file=path)
        gga = [(datetime.datetime.combine(d, r[0]),) + r[1:] for r in pending] + gga
    recs = gga or rmc
    if len(recs) < 2:
        raise ConfigError(f"GNSS track has {len(recs)} position fix(es) (expected GGA or RMC "
                          f"sentences with positions)", file=path)
    utc = datetime.timezone.utc
    t = []
    prev = None
    roll = 0.0
    for r in recs:
        dt = r[0] if r[0].tzinfo else r[0].replace(tzinfo=utc)
        s = dt.timestamp() + roll
        if prev is not None and s < prev - 43200 and not rmc:  # GGA-only log past midnight
            roll += 86400.0
            s += 86400.0
        t.append(s)
        prev = s
    lat = np.array([r[1] for r in recs], np.float64)
    lon = np.array([r[2] for r in recs], np.float64)
    fix = np.array([r[3] for r in recs], np.int64)
    import pyproj
    return _finish_track(path, np.array(t), lon, lat, pyproj.CRS.from_user_input(WGS84), fix,
                         None)


_TIME_COLS = ("timestamp_s", "time_s", "time")
_LAT_COLS, _LON_COLS = ("lat", "latitude"), ("lon", "longitude", "lng")
_E_COLS, _N_COLS = ("easting", "easting_m", "x"), ("northing", "northing_m", "y")


def _pick(cols: Sequence[str], names: Sequence[str]) -> str | None:
    low = {c.lower(): c for c in cols}
    for n in names:
        if n in low:
            return low[n]
    return None


def _time_value(s: str, line: int, path: str) -> float:
    try:
        return float(s)
    except ValueError:
        pass
    try:
        dt = datetime.datetime.fromisoformat(s.replace("Z", "+00:00"))
    except ValueError:
        raise ConfigError(f"line {line}: time {s!r} is neither seconds nor an ISO 8601 time",
                          file=path) from None
    if dt.tzinfo is None:
        raise ConfigError(f"line {line}: ISO time {s!r} has no time zone (expected e.g. "
                          f"2026-08-01T10:00:00Z)", file=path)
    return dt.timestamp()


def read_track_csv(path: str, *, crs=None) -> Track:
    """Reads a CSV track (see the module docstring); ``crs`` is the CRS of
    easting/northing columns (lat/lon columns are WGS84)."""
    require_gis("--gnss")
    import pyproj
    from cropheight_jax.io.ingest import _read_csv
    cols, rows = _read_csv(path, "GNSS track")
    tc = _pick(cols, _TIME_COLS)
    la, lo = _pick(cols, _LAT_COLS), _pick(cols, _LON_COLS)
    ea, no = _pick(cols, _E_COLS), _pick(cols, _N_COLS)
    if tc is None:
        raise ConfigError(f"GNSS track lacks a time column (expected one of "
                          f"{', '.join(_TIME_COLS)}; columns: {', '.join(cols)})", file=path)
    if la and lo:
        xc, yc = lo, la
        src = pyproj.CRS.from_user_input(WGS84)
    elif ea and no:
        if crs is None:
            raise ConfigError("GNSS track has easting/northing columns: give their CRS with "
                              "--gnss-crs (e.g. EPSG:32616)", file=path)
        xc, yc = ea, no
        src = _crs(crs, path, "--gnss-crs")
    else:
        raise ConfigError(f"GNSS track lacks positions (expected lat, lon or easting, northing "
                          f"columns; columns: {', '.join(cols)})", file=path)
    fc, hc = _pick(cols, ("fix_quality", "fix", "quality")), _pick(cols, ("heading_deg",
                                                                           "heading"))
    t, x, y, fix, head = [], [], [], [], []
    for line, r in rows:
        t.append(_time_value(r.get(tc, ""), line, path))
        for col, out in ((xc, x), (yc, y)):
            try:
                v = float(r.get(col, ""))
            except ValueError:
                raise ConfigError(f"line {line}: {col} {r.get(col)!r} is not a number",
                                  file=path) from None
            if not math.isfinite(v):
                raise ConfigError(f"line {line}: {col} must be finite", file=path)
            out.append(v)
        if fc:
            try:
                fix.append(int(float(r.get(fc) or -1)))
            except ValueError:
                raise ConfigError(f"line {line}: {fc} {r.get(fc)!r} is not a GGA fix quality "
                                  f"code (0-9)", file=path) from None
        if hc:
            try:
                head.append(float(r.get(hc)))
            except (TypeError, ValueError):
                raise ConfigError(f"line {line}: {hc} {r.get(hc)!r} is not a number",
                                  file=path) from None
    if len(t) < 2:
        raise ConfigError(f"GNSS track has {len(t)} row(s) (expected at least 2 fixes)",
                          file=path)
    fixa = np.array(fix, np.int64) if fc else np.full(len(t), -1, np.int64)
    return _finish_track(path, np.array(t, np.float64), np.array(x), np.array(y), src, fixa,
                         np.array(head) if hc else None)


def _finish_track(path, t, x, y, crs, fix, head) -> Track:
    if crs.is_geographic:
        if np.abs(y).max() > 90 or np.abs(x).max() > 360:
            raise ConfigError("GNSS track: latitude/longitude out of range (easting/northing "
                              "in lat/lon columns?)", file=path)
    d = np.diff(t)
    if np.any(d < 0):
        i = int(np.flatnonzero(d < 0)[0]) + 1
        raise ConfigError(f"GNSS track: time goes backwards at fix {i} (expected fixes in "
                          f"time order)", file=path)
    keep = np.concatenate([[True], d > 0])   # repeated times (GGA + RMC pairs): first kept
    return Track(path, t[keep], x[keep], y[keep], crs, fix[keep],
                 None if head is None else head[keep])


def read_track(path: str, *, crs=None, date=None) -> Track:
    """A CSV track (``.csv``/``.txt`` with a header) or an NMEA log (anything else)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CropHeightError("GNSS track not found (expected an NMEA log or a CSV)", file=path)
    if path.lower().endswith((".csv", ".tsv")):
        return read_track_csv(path, crs=crs)
    return read_nmea(path, date=date)


# ----------------------------------------------------------------------------- assignment
@dataclass(frozen=True)
class Placement:
    """Where the view point is relative to the GNSS antenna (vehicle frame:
    forward along the heading, right, up; metres).

    ``lever_arm_m``: antenna -> camera optical centre. ``view_forward_m``,
    ``view_right_m``: camera -> view point (the measured row for the depth
    camera, the viewed crop for the side camera; negative right = left).
    """
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    view_forward_m: float = 0.0
    view_right_m: float = 0.0

    def attrs(self) -> dict:
        return {"gnss_lever_arm_m": np.asarray(self.lever_arm_m, np.float64),
                "gnss_view_forward_m": float(self.view_forward_m),
                "gnss_view_right_m": float(self.view_right_m)}


@dataclass
class Assignment:
    """Per-frame result of :func:`assign_frames` (all (N,))."""
    plot_index: np.ndarray       # int32, rows of the map (or of /plots after remap)
    easting_m: np.ndarray        # view point, in ``crs``
    northing_m: np.ndarray
    lat: np.ndarray              # view point, WGS84
    lon: np.ndarray
    fix_quality: np.ndarray      # int8 GGA code of the worse neighbouring fix, -1 unknown
    poor_fix: np.ndarray         # bool
    crs: str                     # metric CRS of easting/northing ("EPSG:326zz")
    edge_frames: int = 0
    attrs: dict = field(default_factory=dict)

    def remap(self, rows: Sequence[int]) -> "Assignment":
        """plot_index through ``rows`` (map row -> /plots row)."""
        r = np.asarray(rows, np.int32)
        self.plot_index = np.where(self.plot_index >= 0, r[np.maximum(self.plot_index, 0)],
                                   -1).astype(np.int32)
        return self


def _fmt_time(s: float) -> str:
    if 1e8 < s < 1e10:
        return datetime.datetime.fromtimestamp(s, datetime.timezone.utc).strftime(
            "%Y-%m-%d %H:%M:%S UTC")
    return f"{s:.3f} s"


def assign_frames(plot_map: PlotMap, track: Track, timestamps: np.ndarray, *,
                  placement: Placement = Placement(), edge_buffer_m: float = 0.0,
                  min_fix: str = "rtk", drop_poor_fix: bool = False,
                  time_offset_s: float = 0.0, max_gap_s: float = MAX_GAP_S,
                  frames_file: str | None = None, frames_h5path: str | None = None
                  ) -> Assignment:
    """Plot of every frame from the map and the track (see the module docstring).

    Args:
      timestamps: (N,) frame times; ``timestamps + time_offset_s`` is on the
        track's clock.
      edge_buffer_m: frames whose view point is closer than this to the edge
        of its polygon get ``-1``.
      min_fix: ``rtk``, ``float``, ``dgps`` or ``gps``: worse fixes are poor.
      drop_poor_fix: poor-fix frames get ``-1`` (else only marked).
      frames_file, frames_h5path: named in errors about the frames' times.

    Raises:
      ConfigError: the track does not cover the frames' times (or not at all:
        another clock), has a gap longer than ``max_gap_s`` at a frame, bad
        options.
    """
    require_gis("--gnss")
    import shapely
    if min_fix not in MIN_FIX_RANK:
        raise ConfigError(f"--min-fix must be one of {', '.join(MIN_FIX_RANK)}, got {min_fix!r}")
    if not (math.isfinite(edge_buffer_m) and edge_buffer_m >= 0):
        raise ConfigError(f"--edge-buffer-m must be a finite number >= 0, got {edge_buffer_m!r}")
    tf = np.asarray(timestamps, np.float64) + float(time_offset_s)
    n = tf.size
    t = track.t
    if n and not np.all(np.isfinite(tf)):
        raise ConfigError("timestamp_s has non-finite values (expected a capture time per "
                          "frame)", file=frames_file, h5path=frames_h5path)
    if n and (tf.max() < t[0] or tf.min() > t[-1]):
        raise ConfigError(f"the track's times ({_fmt_time(t[0])} .. {_fmt_time(t[-1])}) do not "
                          f"overlap the frames' ({_fmt_time(tf.min())} .. {_fmt_time(tf.max())}"
                          f" of {frames_h5path or 'timestamp_s'}): another clock? (expected "
                          f"the same clock, or --gnss-time-offset-s)", file=track.path)
    out = (tf < t[0]) | (tf > t[-1])
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise ConfigError(f"the track ({_fmt_time(t[0])} .. {_fmt_time(t[-1])}) does not cover "
                          f"{int(out.sum())} of {n} frames (first: frame {i} at "
                          f"{_fmt_time(tf[i])}); expected a track over the whole session",
                          file=track.path)
    j = np.clip(np.searchsorted(t, tf, side="right"), 1, t.size - 1)
    gap = t[j] - t[j - 1]
    if n and gap.max() > max_gap_s:
        i = int(np.argmax(gap))
        raise ConfigError(f"the track has a gap of {gap[i]:.3g} s at frame {i} "
                          f"({_fmt_time(tf[i])}; expected fixes at most {max_gap_s:g} s apart)",
                          file=track.path)
    # metric CRS from the track
    if track.crs.is_geographic:
        lon0, lat0 = float(np.mean(track.x)), float(np.mean(track.y))
    else:
        lon0, lat0 = _transformer(track.crs, WGS84).transform(float(np.mean(track.x)),
                                                             float(np.mean(track.y)))
    metric = utm_crs(lon0, lat0)
    te, tn = _transformer(track.crs, metric).transform(track.x, track.y)
    te, tn = np.asarray(te, np.float64), np.asarray(tn, np.float64)
    ae, an = np.interp(tf, t, te), np.interp(tf, t, tn)
    head = _heading(t, te, tn, tf, track.heading_deg)
    s, c = np.sin(head), np.cos(head)
    fwd = placement.lever_arm_m[0] + placement.view_forward_m
    right = placement.lever_arm_m[1] + placement.view_right_m
    ve = ae + fwd * s + right * c
    vn = an + fwd * c - right * s
    lon, lat = _transformer(metric, WGS84).transform(ve, vn)
    # fix quality: the worse of the two fixes around each frame
    q0, q1 = track.fix[j - 1], track.fix[j]
    rank = np.vectorize(lambda q: FIX_RANK.get(int(q), 0), otypes=[np.int64])
    if n:
        r0, r1 = rank(q0), rank(q1)
        known = (q0 >= 0) & (q1 >= 0)
        fq = np.where(known, np.where(r0 <= r1, q0, q1), -1).astype(np.int8)
        poor = known & (np.minimum(r0, r1) < MIN_FIX_RANK[min_fix])
    else:
        fq, poor = np.zeros(0, np.int8), np.zeros(0, bool)
    # point in polygon
    polys = _transform_geoms(plot_map.geoms, WGS84, metric)
    pts = shapely.points(ve, vn)
    tree = shapely.STRtree(polys)
    fi, pi = tree.query(pts, predicate="within")
    pidx = np.full(n, -1, np.int32)
    pidx[fi] = pi
    edge = 0
    if edge_buffer_m > 0 and fi.size:
        d = shapely.distance(shapely.boundary(polys[pi]), pts[fi])
        near = fi[d < edge_buffer_m]
        edge = int(near.size)
        pidx[near] = -1
    if drop_poor_fix:
        pidx[poor] = -1
    attrs = dict(placement.attrs())
    attrs.update({"gnss_crs": metric.to_string(), "gnss_edge_buffer_m": float(edge_buffer_m),
                  "gnss_min_fix": min_fix, "gnss_drop_poor_fix": bool(drop_poor_fix),
                  "gnss_time_offset_s": float(time_offset_s),
                  "gnss_heading": "logged" if track.heading_deg is not None else
                  f"from track, +-{HEADING_BASELINE_M:g} m",
                  "gnss_track_file": os.path.basename(track.path),
                  "plot_map_file": os.path.basename(plot_map.path),
                  "gnss_poor_fix_frames": np.int64(poor.sum()),
                  "gnss_edge_frames": np.int64(edge)})
    return Assignment(pidx, ve, vn, np.asarray(lat), np.asarray(lon), fq, poor,
                      metric.to_string(), edge, attrs)


def _heading(t, e, n, tf, logged) -> np.ndarray:
    """Heading (radians, clockwise from north) at times ``tf``."""
    if logged is not None:
        h = np.unwrap(np.radians(logged))
        return np.interp(tf, t, h)
    step = np.hypot(np.diff(e), np.diff(n))
    cum = np.concatenate([[0.0], np.cumsum(step)])
    cu = cum + np.arange(cum.size) * 1e-9          # strictly increasing for the inverse
    cf = np.interp(tf, t, cu)
    a, b = cf - HEADING_BASELINE_M, cf + HEADING_BASELINE_M
    de = np.interp(b, cu, e) - np.interp(a, cu, e)
    dn = np.interp(b, cu, n) - np.interp(a, cu, n)
    return np.arctan2(de, dn)


# ----------------------------------------------------------------------------- writing
def _merge_column(old: np.ndarray | None, new: np.ndarray, rows: np.ndarray, P: int):
    """A (P,) column: ``old`` (or missing values) with ``new`` put at ``rows``."""
    text = new.dtype == object or (old is not None and old.dtype.kind in "OSU")
    if text:
        out = np.array([""] * P, dtype=object)
        if old is not None:
            out[:old.shape[0]] = [v.decode() if isinstance(v, bytes) else str(v) for v in old]
        out[rows] = [str(v) for v in new]
        return out
    if old is not None and old.dtype.kind in "iu" and new.dtype.kind in "iu" and \
            old.shape[0] == P:
        out = old.astype(np.int64)
        out[rows] = new
        return out
    out = np.full(P, np.nan)
    if old is not None and old.dtype.kind in "iuf":
        out[:old.shape[0]] = old
    out[rows] = new
    if np.all(np.isfinite(out)) and np.all(out == np.round(out)) and new.dtype.kind in "iu":
        return out.astype(np.int64)
    return out


def write_plot_map(f, plot_map: PlotMap, *, file: str, log=None) -> np.ndarray:
    """Puts the map's plots into ``/plots`` of an open season file: ids
    matched to existing rows, new ones appended (genotypes checked as ingest
    does), the map's properties and ``geometry_wkt`` (WGS84 lon/lat WKT, attr
    ``crs``) written for the map's plots (the map wins where a column exists).
    Returns the ``/plots`` row of every map plot."""
    from cropheight_jax.io.ingest import _update_plots
    from cropheight_jax.io.season import read_str_array
    from cropheight_jax.io.season_writer import STR
    log = log or (lambda s: None)
    geno = plot_map.columns.get("genotype")
    plots = [(pid, (str(geno[i]) or None) if geno is not None else None)
             for i, pid in enumerate(plot_map.plot_ids)]
    rows_by_id, _new = _update_plots(f, plots, file, log)
    rows = np.array([rows_by_id[p] for p in plot_map.plot_ids], np.int64)
    g = f["plots"]
    P = g["plot_id"].shape[0]
    cols = {k: v for k, v in plot_map.columns.items() if k != "genotype"}
    cols["geometry_wkt"] = np.array(plot_map.wkt(), dtype=object)
    for name, new in cols.items():
        old = None
        if name in g and isinstance(g[name], h5py.Dataset) and g[name].ndim == 1:
            ds = g[name]
            old = (np.array(read_str_array(ds), dtype=object)
                   if h5py.check_string_dtype(ds.dtype) is not None else ds[()])
            attrs = dict(ds.attrs)
            del g[name]
        elif name in g:
            log(f"note: /plots/{name} is not a 1-D column; map property {name!r} not written")
            continue
        else:
            attrs = {}
        data = _merge_column(old, new, rows, P)
        ds = g.create_dataset(name, data=data, **({"dtype": STR} if data.dtype == object
                                                  else {}))
        for k, v in attrs.items():
            ds.attrs[k] = v
    g["geometry_wkt"].attrs["crs"] = WGS84
    return rows


def write_assignment(group, a: Assignment) -> None:
    """Replaces ``plot_index`` and writes the optional per-frame GNSS datasets
    (``easting_m``, ``northing_m`` in ``gnss_crs``; ``lat``, ``lon`` WGS84 of
    the view point; ``fix_quality`` GGA code, -1 unknown; ``poor_fix`` uint8)
    and the placement attributes of a session group."""
    data = {"plot_index": a.plot_index.astype(np.int32), "easting_m": a.easting_m,
            "northing_m": a.northing_m, "lat": a.lat, "lon": a.lon,
            "fix_quality": a.fix_quality.astype(np.int8),
            "poor_fix": a.poor_fix.astype(np.uint8)}
    for k, v in data.items():
        if k in group:
            del group[k]
        group.create_dataset(k, data=v)
    for k, v in a.attrs.items():
        group.attrs[k] = v
