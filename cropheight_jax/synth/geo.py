"""A field map and RTK GNSS tracks for a synthetic season file (needs ``[gis]``).

The plots lie in one line along the direction of travel (bearing
``BEARING_DEG``), each ``PLOT_LENGTH_M`` long and ``PLOT_WIDTH_M`` wide with
``ALLEY_M`` between them, near ``ORIGIN_LONLAT``. For every session, frame
``i`` of the generator's truth ``plot_index`` is placed so that its **view
point** (the crop the camera looks at: ``view_right_m`` to the right of the
camera, which sits at ``LEVER_ARM_M`` from the antenna) lies inside its
plot's polygon, at least ``FRAME_MARGIN_M`` from the plot's ends (alley and
headland frames at least that far from every plot). The map's scale is its
own: a frame's place in the map follows its truth plot, not the rendering's
metres of travel.

The antenna track: fixes at ``TRACK_RATE_HZ`` from ``LEAD_S`` before the
first frame to a U-turn (radius ``TURN_RADIUS_M``) at the headland after the
last one; RTK fixed (GGA quality 4) with ``RTK_SIGMA_M`` noise per axis,
except ``FLOAT_S`` seconds of RTK float (quality 5, noise ``FLOAT_SIGMA_M``)
in the middle of the session. Frame times become POSIX seconds (the session's
date, ``START_UTC_H`` UTC), so an NMEA log (GGA + RMC) and a CSV carry the
same track.
"""
from __future__ import annotations

import datetime
import json
import math
import os

import numpy as np

#: Map layout (m, degrees).
ORIGIN_LONLAT = (-88.2272, 40.0652)
BEARING_DEG = 72.0
PLOT_LENGTH_M = 3.0
PLOT_WIDTH_M = 1.5
ALLEY_M = 1.0
FRAME_MARGIN_M = 0.3
#: Antenna -> camera (forward, right, up), metres.
LEVER_ARM_M = (0.4, -0.25, 1.6)
#: Side camera's viewing distance (m); depth sessions use their row_distance_m.
SIDE_VIEW_DISTANCE_M = 1.5
#: Side-view frame rate of the timestamps added to side sessions (Hz).
SIDE_FRAME_RATE_HZ = 4.0
TRACK_RATE_HZ = 10.0
LEAD_S = 3.0
TURN_RADIUS_M = 2.5
RTK_SIGMA_M = 0.015
FLOAT_S = 2.0
FLOAT_SIGMA_M = 0.05
START_UTC_H = 10


def _frame_u(pidx: np.ndarray, plot_u0: np.ndarray) -> np.ndarray:
    """Along-line position of each frame's view point (see the module docstring)."""
    n = pidx.size
    u = np.empty(n)
    runs = []
    i = 0
    while i < n:
        j = i
        while j < n and pidx[j] == pidx[i]:
            j += 1
        runs.append((i, j, int(pidx[i])))
        i = j
    for r, (a, b, p) in enumerate(runs):
        c = b - a
        if p >= 0:
            lo, hi = plot_u0[p] + FRAME_MARGIN_M, plot_u0[p] + PLOT_LENGTH_M - FRAME_MARGIN_M
            u[a:b] = lo + (np.arange(c) + 0.5) * (hi - lo) / c
            continue
        prev = next((q for _, _, q in reversed(runs[:r]) if q >= 0), None)
        nxt = next((q for _, _, q in runs[r + 1:] if q >= 0), None)
        if prev is not None and nxt is not None:
            lo, hi = plot_u0[prev] + PLOT_LENGTH_M, plot_u0[nxt]
            u[a:b] = lo + (np.arange(1, c + 1)) * (hi - lo) / (c + 1)
        elif nxt is not None:   # headland before
            u[a:b] = plot_u0[nxt] - FRAME_MARGIN_M - 0.3 * np.arange(c, 0, -1) + 0.3
        elif prev is not None:  # headland after
            u[a:b] = plot_u0[prev] + PLOT_LENGTH_M + FRAME_MARGIN_M + 0.3 * np.arange(c)
        else:
            u[a:b] = -FRAME_MARGIN_M - 0.3 * np.arange(c, 0, -1)
    return u


class _Frame:
    """Local (u along travel, v right) <-> UTM <-> lon/lat."""

    def __init__(self):
        import pyproj
        from cropheight_jax.io.geo import WGS84, utm_crs
        self.utm = utm_crs(*ORIGIN_LONLAT)
        self.fwd = pyproj.Transformer.from_crs(WGS84, self.utm, always_xy=True)
        self.inv = pyproj.Transformer.from_crs(self.utm, WGS84, always_xy=True)
        self.e0, self.n0 = self.fwd.transform(*ORIGIN_LONLAT)
        b = math.radians(BEARING_DEG)
        self.s, self.c = math.sin(b), math.cos(b)

    def en(self, u, v):
        u, v = np.asarray(u, float), np.asarray(v, float)
        return self.e0 + u * self.s + v * self.c, self.n0 + u * self.c - v * self.s

    def lonlat(self, u, v):
        e, n = self.en(u, v)
        lon, lat = self.inv.transform(e, n)
        return np.asarray(lon), np.asarray(lat)


def plot_u0(n_plots: int) -> np.ndarray:
    """Start of each plot along the line (m)."""
    return np.arange(n_plots) * (PLOT_LENGTH_M + ALLEY_M)


def field_map(n_plots: int, plot_ids, genotypes, extra: dict | None = None) -> dict:
    """The GeoJSON FeatureCollection (WGS84 lon/lat) of the field's plots."""
    fr = _Frame()
    feats = []
    for k, u0 in enumerate(plot_u0(n_plots)):
        uu = [u0, u0 + PLOT_LENGTH_M, u0 + PLOT_LENGTH_M, u0, u0]
        vv = [-PLOT_WIDTH_M / 2, -PLOT_WIDTH_M / 2, PLOT_WIDTH_M / 2, PLOT_WIDTH_M / 2,
              -PLOT_WIDTH_M / 2]
        lon, lat = fr.lonlat(uu, vv)
        if np.sum(np.diff(lon) * (lat[1:] + lat[:-1])) > 0:  # RFC 7946: exterior anticlockwise
            lon, lat = lon[::-1], lat[::-1]
        props = {"plot_id": str(plot_ids[k]), "genotype": str(genotypes[k]),
                 "rep": 1 + k // 2}
        for name, col in (extra or {}).items():
            v = np.asarray(col)[k]
            props[name] = v.item() if hasattr(v, "item") else v
        feats.append({"type": "Feature", "properties": props,
                      "geometry": {"type": "Polygon", "coordinates": [
                          [[round(float(x), 9), round(float(y), 9)] for x, y in zip(lon, lat)]]}})
    return {"type": "FeatureCollection", "features": feats}


def session_track(pidx: np.ndarray, timestamp_s: np.ndarray, *, view_right_m: float,
                  seed: int) -> dict:
    """Antenna track of one session: ``t`` (POSIX s), ``lon``, ``lat``, ``fix``
    (GGA quality), plus the frames' true view points ``vp_lon``, ``vp_lat``."""
    fr = _Frame()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x6E0]))
    pidx = np.asarray(pidx)
    tf = np.asarray(timestamp_s, np.float64)
    u_vp = _frame_u(pidx, plot_u0(int(pidx.max()) + 1 if pidx.size else 1))
    lf, lr, _ = LEVER_ARM_M
    # antenna on the straight: behind the view point by the lever arm, left by lever + view
    u_a, v_a = u_vp - lf, -(lr + view_right_m)
    dt = 1.0 / TRACK_RATE_HZ
    t0 = math.floor((tf[0] - LEAD_S) / dt) * dt
    v0 = (u_a[-1] - u_a[0]) / max(tf[-1] - tf[0], 1e-6) if tf.size > 1 else 1.0
    v0 = max(v0, 0.3)
    t_straight_end = tf[-1] + 2.0 / v0
    t_turn = math.pi * TURN_RADIUS_M / v0
    t1 = t_straight_end + t_turn + 2.0
    t = t0 + dt * np.arange(int(round((t1 - t0) / dt)) + 1)
    u = np.interp(t, tf, u_a, left=np.nan, right=np.nan)
    before = t < tf[0]
    u[before] = u_a[0] - v0 * (tf[0] - t[before])
    v = np.full(t.size, v_a)
    after = t > tf[-1]
    ta = t[after] - tf[-1]
    ua = u_a[-1] + v0 * ta
    uv = np.column_stack([ua, np.full(ta.size, v_a)])
    turn = ta > 2.0 / v0
    phi = np.minimum((ta[turn] - 2.0 / v0) * v0 / TURN_RADIUS_M, math.pi)
    cu = u_a[-1] + 2.0                  # turn centre (left of travel: towards -v)
    cv = v_a - TURN_RADIUS_M
    uv[turn, 0] = cu + TURN_RADIUS_M * np.sin(phi)
    uv[turn, 1] = cv + TURN_RADIUS_M * np.cos(phi)
    back = (ta[turn] - 2.0 / v0) * v0 / TURN_RADIUS_M > math.pi
    extra = (ta[turn][back] - 2.0 / v0 - t_turn) * v0
    uv[np.flatnonzero(turn)[back], 0] = cu - extra
    u[after], v[after] = uv[:, 0], uv[:, 1]
    fix = np.full(t.size, 4, np.int64)
    sigma = np.full(t.size, RTK_SIGMA_M)
    if tf.size > 1:
        mid = tf[tf.size // 2]
        flt = (t >= mid - FLOAT_S / 2) & (t < mid + FLOAT_S / 2)
        fix[flt] = 5
        sigma[flt] = FLOAT_SIGMA_M
    e, n = fr.en(u, v)
    e = e + sigma * rng.standard_normal(t.size)
    n = n + sigma * rng.standard_normal(t.size)
    lon, lat = fr.inv.transform(e, n)
    vlon, vlat = fr.lonlat(u_vp, np.zeros_like(u_vp))
    return {"t": t, "lon": np.asarray(lon), "lat": np.asarray(lat), "fix": fix,
            "vp_lon": vlon, "vp_lat": vlat}


def _nmea_latlon(lat: float, lon: float):
    la, lo = abs(lat), abs(lon)
    return (f"{int(la):02d}{(la - int(la)) * 60:011.8f}", "N" if lat >= 0 else "S",
            f"{int(lo):03d}{(lo - int(lo)) * 60:011.8f}", "E" if lon >= 0 else "W")


def nmea_text(track: dict) -> str:
    """The track as NMEA 0183: an RMC and a GGA sentence per fix."""
    import pynmea2
    lines = []
    for t, la, lo, q in zip(track["t"], track["lat"], track["lon"], track["fix"]):
        dt = datetime.datetime.fromtimestamp(round(float(t), 2), datetime.timezone.utc)
        hms = dt.strftime("%H%M%S.") + f"{dt.microsecond // 10000:02d}"
        lat_s, ns, lon_s, ew = _nmea_latlon(float(la), float(lo))
        rmc = pynmea2.RMC("GN", "RMC", (hms, "A", lat_s, ns, lon_s, ew, "2.1", "72.0",
                                        dt.strftime("%d%m%y"), "", "", "R"))
        gga = pynmea2.GGA("GN", "GGA", (hms, lat_s, ns, lon_s, ew, str(int(q)), "18", "0.6",
                                        "221.400", "M", "-33.100", "M", "1.0", "0000"))
        lines += [str(rmc), str(gga)]
    return "\r\n".join(lines) + "\r\n"


def csv_text(track: dict) -> str:
    """The track as CSV: time_s (POSIX), lat, lon, fix_quality."""
    rows = ["time_s,lat,lon,fix_quality"]
    rows += [f"{t:.3f},{la:.9f},{lo:.9f},{int(q)}"
             for t, la, lo, q in zip(track["t"], track["lat"], track["lon"], track["fix"])]
    return "\n".join(rows) + "\n"


def add_geo(f, h5_path: str, *, plot_ids, genotypes, extra, seed: int,
            view_right_m: dict) -> dict:
    """The generator's hook: gives every session POSIX ``timestamp_s`` (side
    sessions at ``SIDE_FRAME_RATE_HZ``), and writes beside ``h5_path``
    ``<stem>_map.geojson`` and per session ``<stem>_<session>.nmea`` and
    ``.csv`` (atomically); ``view_right_m`` maps a session to its camera's
    viewing distance (default ``SIDE_VIEW_DISTANCE_M``). Returns ``{"map": path, "tracks": {session: (nmea,
    csv)}, "view_right_m": {session: m}}``; frame truth stays ``plot_index``."""
    from cropheight_jax.io.atomic import write_bytes_atomic
    stem = os.path.splitext(os.path.abspath(h5_path))[0]
    n = len(plot_ids)
    out = {"map": f"{stem}_map.geojson", "tracks": {}, "view_right_m": {}}
    write_bytes_atomic(out["map"], json.dumps(field_map(n, plot_ids, genotypes, extra),
                                              indent=1).encode())
    for k, (name, g) in enumerate(f["sessions"].items()):
        date = datetime.date.fromisoformat(str(g.attrs["date"]))
        start = datetime.datetime.combine(date, datetime.time(START_UTC_H),
                                          datetime.timezone.utc).timestamp()
        pidx = g["plot_index"][()]
        if "timestamp_s" in g:
            ts = g["timestamp_s"][()] + start
            del g["timestamp_s"]
        else:
            ts = start + np.arange(pidx.size) / SIDE_FRAME_RATE_HZ
        g.create_dataset("timestamp_s", data=ts.astype(np.float64))
        view = float(view_right_m.get(name, SIDE_VIEW_DISTANCE_M))
        tr = session_track(pidx, ts, view_right_m=view, seed=seed * 100 + k)
        nm, cs = f"{stem}_{name}.nmea", f"{stem}_{name}.csv"
        write_bytes_atomic(nm, nmea_text(tr).encode("ascii"))
        write_bytes_atomic(cs, csv_text(tr).encode())
        out["tracks"][name] = (nm, cs)
        out["view_right_m"][name] = view
    return out


def assign_generated(h5_path: str, *, edge_buffer_m: float = 0.1, log=None) -> dict:
    """Rewrites every session's ``plot_index`` of a field written with
    ``geo=True`` from its map and NMEA tracks (the generator's lever arm and
    viewing distances); returns {session: fraction of frames unchanged}."""
    from cropheight_jax.io.plot_assign import GeoOptions, assign_plots_in_file
    from cropheight_jax.synth import depth as _depth
    stem = os.path.splitext(os.path.abspath(h5_path))[0]
    import h5py
    with h5py.File(h5_path, "r") as f:
        names = list(f["sessions"])
    out = {}
    for name in names:
        setup = name[len("depth_"):] if name.startswith("depth_") else None
        view = (_depth.SETUPS[setup]["row_distance_m"] if setup in _depth.SETUPS
                else SIDE_VIEW_DISTANCE_M)
        opts = GeoOptions(lever_arm_m=LEVER_ARM_M, view_distance_m=view,
                          edge_buffer_m=edge_buffer_m)
        r = assign_plots_in_file(h5_path, [name], f"{stem}_map.geojson", [f"{stem}_{name}.nmea"],
                                 options=opts, log=log)[0]
        out[name] = r.agree_before
    return out
