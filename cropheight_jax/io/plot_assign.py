"""Plot assignment from a field map and a GNSS track, for ingest and for a
session already in a season file (``cropheight assign-plots``).

:class:`MapTrackAssignment` is the ``kind = "map"`` counterpart of
:class:`cropheight_jax.io.ingest.PlotAssignment`: the map and the track are
read (and checked) when it is made, before any frame is touched; ``apply``
writes the map's plots into ``/plots`` and the per-frame result into the
session group (see :mod:`cropheight_jax.io.geo`).

:func:`assign_plots_in_file` rewrites ``plot_index`` (and the GNSS datasets)
of existing sessions atomically, as ingest appends: on a copy beside the file,
validated, then renamed over it; on any error the file is left byte for byte
as it was.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from typing import Callable, Sequence

import h5py
import numpy as np

from cropheight_jax.io import geo
from cropheight_jax.errors import ConfigError, CropHeightError


def parse_lever_arm(text: str | Sequence[float] | None) -> tuple[float, float, float]:
    """``"F,R,U"`` (metres, antenna -> camera: forward, right, up) as a tuple."""
    if text is None:
        return (0.0, 0.0, 0.0)
    parts = text.split(",") if isinstance(text, str) else list(text)
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise ConfigError(f"--lever-arm-m must be three numbers FORWARD,RIGHT,UP in metres, "
                          f"got {text!r}")
    return vals  # type: ignore[return-value]


@dataclass
class GeoOptions:
    """How frames are placed and assigned (the command's flags).

    ``view_distance_m`` None: the session's ``row_distance_m`` attribute (depth),
    else an error. ``view_side``: ``right`` or ``left`` of the direction of travel.
    """
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    view_distance_m: float | None = None
    view_side: str = "right"
    view_forward_m: float = 0.0
    edge_buffer_m: float = 0.0
    min_fix: str = "rtk"
    drop_poor_fix: bool = False
    time_offset_s: float = 0.0
    gnss_crs: str | None = None

    def placement(self, group: h5py.Group | None, file: str | None) -> geo.Placement:
        d = self.view_distance_m
        if d is None and group is not None and "row_distance_m" in group.attrs:
            d = float(group.attrs["row_distance_m"])
        if d is None:
            raise ConfigError("give --view-distance-m (the camera's horizontal distance to the "
                              "crop it views; depth sessions default to their row_distance_m "
                              "attribute, which this one lacks)", file=file,
                              h5path=group.name if group is not None else None)
        if not np.isfinite(d) or d < 0:
            raise ConfigError(f"--view-distance-m must be a finite number >= 0, got {d!r}")
        if self.view_side not in ("right", "left"):
            raise ConfigError(f"--view-side must be right or left, got {self.view_side!r}")
        return geo.Placement(tuple(self.lever_arm_m), float(self.view_forward_m),
                             d if self.view_side == "right" else -d)


class MapTrackAssignment:
    """Plots from a field map and a GNSS track (``kind = "map"``)."""
    kind = "map"

    def __init__(self, map_path: str, track_path: str, *, id_field: str = "plot_id",
                 genotype_field: str | None = "genotype", options: GeoOptions = GeoOptions(),
                 date: str | None = None):
        self.file = os.fspath(map_path)
        self.plot_map = geo.read_plot_map(self.file, id_field=id_field,
                                          genotype_field=genotype_field)
        self.track = geo.read_track(track_path, crs=options.gnss_crs, date=date)
        self.options = options

    @property
    def plots(self) -> list[tuple[str, str | None]]:
        g = self.plot_map.columns.get("genotype")
        return [(p, (str(g[i]) or None) if g is not None else None)
                for i, p in enumerate(self.plot_map.plot_ids)]

    def apply(self, f: h5py.File, group: h5py.Group, timestamps: np.ndarray | None, *,
              file: str, log: Callable[[str], None] | None = None
              ) -> tuple[np.ndarray, list[str]]:
        """Writes ``/plots`` (map rows) and the session's assignment; returns
        (plot_index, ids new to /plots)."""
        if timestamps is None:
            raise ConfigError("plots from a map and a GNSS track need per-frame timestamps "
                              "(timestamp_s), but the session has none", file=file,
                              h5path=group.name)
        placement = self.options.placement(group, file)
        o = self.options
        a = geo.assign_frames(self.plot_map, self.track, timestamps, placement=placement,
                              edge_buffer_m=o.edge_buffer_m, min_fix=o.min_fix,
                              drop_poor_fix=o.drop_poor_fix, time_offset_s=o.time_offset_s,
                              frames_file=file, frames_h5path=f"{group.name}/timestamp_s")
        before = set(_ids(f))
        rows = geo.write_plot_map(f, self.plot_map, file=file, log=log)
        a.remap(rows)
        geo.write_assignment(group, a)
        return a.plot_index, [p for p in self.plot_map.plot_ids if p not in before]


def _ids(f: h5py.File) -> list[str]:
    from cropheight_jax.io.season import read_str_array
    return read_str_array(f["plots/plot_id"]) if "plots/plot_id" in f else []


@dataclass
class AssignResult:
    path: str
    session: str
    n_frames: int
    in_plots: int
    edge_frames: int
    poor_fix_frames: int
    agree_before: float | None  # fraction of frames whose plot_index did not change


def assign_plots_in_file(field: str, sessions: Sequence[str], map_path: str,
                         tracks: Sequence[str], *, id_field: str = "plot_id",
                         genotype_field: str | None = "genotype",
                         options: GeoOptions = GeoOptions(),
                         log: Callable[[str], None] | None = None) -> list[AssignResult]:
    """Rewrites ``plot_index`` of ``sessions`` (one track each, same order) of
    the season file ``field`` from the map and the tracks, atomically.

    Raises:
      CropHeightError: any bad input (the file is then unchanged).
    """
    from cropheight_jax.io.atomic import fsync_path, replace_into, temp_beside
    from cropheight_jax.io.ingest.writer import _validate_result, ingest_lock
    from cropheight_jax.io.season import SeasonFile
    log = log or (lambda s: None)
    target = os.fspath(field)
    if len(tracks) != len(sessions):
        raise ConfigError(f"give one --gnss track per --session ({len(sessions)} session(s), "
                          f"{len(tracks)} track(s))")
    if not os.path.isfile(target):
        raise CropHeightError("season file not found", file=target)
    real = os.path.realpath(target)
    with SeasonFile(real) as sf:
        for s in sessions:
            if s not in sf.sessions:
                have = ", ".join(sf.sessions) or "none"
                raise ConfigError(f"no session {s!r} (sessions: {have})", file=target,
                                  h5path=f"/sessions/{s}")
        dates = {s: sf.sessions[s].date for s in sessions}
    assigners = [MapTrackAssignment(map_path, t, id_field=id_field,
                                    genotype_field=genotype_field, options=options,
                                    date=dates[s]) for s, t in zip(sessions, tracks)]
    out = []
    with ingest_lock(real, log):
        d = os.path.dirname(real)
        with temp_beside(real, suffix=".assign.tmp") as tmp:
            try:
                shutil.copyfile(real, tmp)
                shutil.copymode(real, tmp)
            except OSError as e:
                raise CropHeightError(f"cannot make the temporary copy {tmp}: {e.strerror}",
                                      file=target) from None
            with h5py.File(tmp, "r+") as f:
                for s, a in zip(sessions, assigners):
                    g = f["sessions"][s]
                    old = g["plot_index"][()] if "plot_index" in g else None
                    ts = g["timestamp_s"][()] if "timestamp_s" in g else None
                    old_ids = _ids(f)
                    pidx, new = a.apply(f, g, ts, file=target, log=log)
                    agree = None
                    if old is not None and old.shape == pidx.shape:
                        ids = _ids(f)
                        o = np.array([old_ids[i] if i >= 0 else "" for i in old], object)
                        n_ = np.array([ids[i] if i >= 0 else "" for i in pidx], object)
                        agree = float(np.mean(o == n_)) if pidx.size else 1.0
                    out.append(AssignResult(target, s, int(pidx.size), int((pidx >= 0).sum()),
                                            int(g.attrs["gnss_edge_frames"]),
                                            int(g.attrs["gnss_poor_fix_frames"]), agree))
                    if new:
                        log(f"{s}: {len(new)} plot(s) new to /plots: {', '.join(new[:5])}"
                            f"{' ...' if len(new) > 5 else ''}")
            _validate_result(tmp, target, sessions[0], True, real)
            fsync_path(tmp)
            replace_into(tmp, real)
            fsync_path(d)
    return out
