"""Whole synthetic season files (both modalities) with known truth.

A field of ``n_plots`` plots (genotypes) measured by side-view colour sessions
(one per scene: wheat under sky, rice under a tree line, a cluttered handheld
scene) and by top-down depth sessions (two mast/pitch set-ups). Depth genotype
means spread over 0.6-2.4 m, ordered so short plots stand next to tall ones.
"""
from __future__ import annotations

import contextlib
import os

import h5py
import numpy as np

from cropheight_jax.io.atomic import replace_into, temp_beside
from cropheight_jax.io.season_writer import write_root

#: Mean crop height (m) of each side-view scene; genotypes vary around it.
SIDE_SCENE_HEIGHT_M = {"wheat": 0.67, "rice": 1.0, "cluttered": 0.8}
#: Relative spread of genotype heights in the side-view scenes (fraction of the mean).
SIDE_GENOTYPE_SPREAD = 0.08
#: Range of depth-plot genotype mean heights (m).
DEPTH_HEIGHT_RANGE_M = (0.6, 2.4)


def depth_plot_heights(n_plots: int) -> np.ndarray:
    """Genotype means over DEPTH_HEIGHT_RANGE_M, alternating short and tall."""
    lo, hi = DEPTH_HEIGHT_RANGE_M
    h = np.linspace(lo, hi, n_plots) if n_plots > 1 else np.array([(lo + hi) / 2])
    order = np.empty(n_plots, np.int64)
    order[0::2] = np.arange((n_plots + 1) // 2)
    order[1::2] = np.arange(n_plots - 1, (n_plots + 1) // 2 - 1, -1)
    return h[order]


def side_plot_index(n_plots: int, frames_per_plot: int, headland: int = 2) -> np.ndarray:
    """Plot of each side frame: headland (-1), the plots in order, headland."""
    return np.concatenate([np.full(headland, -1), np.repeat(np.arange(n_plots), frames_per_plot),
                           np.full(headland, -1)]).astype(np.int32)


def make_synthetic_field(path: str | os.PathLike, *, modality: str = "both", n_plots: int = 7,
                         frames_per_plot: int = 30, seed: int = 0,
                         side_scenes=("wheat", "rice", "cluttered"), depth_setups=("A", "B"),
                         side_shape=None, depth_shape=(480, 640),
                         compression: str = "lzf", geo: bool = False,
                         random_passes: int = 0) -> str:
    """Writes a synthetic season file with truth (atomically) and returns its path.

    Args:
      path: output ``.h5``.
      modality: ``side_rgb``, ``depth`` or ``both``.
      n_plots: plots in the field (P).
      frames_per_plot: side frames per plot; depth frames per plot (~5 cm travel each).
      seed: random seed (the file is a deterministic function of the arguments).
      side_shape, depth_shape: (H, W) of the frames (side default: 540x960 for the
        scenes, 720x1280 for random passes).
      random_passes: 0 (default): one side session per scene of ``side_scenes``; N > 0:
        N random side passes instead (:func:`cropheight_jax.synth.side_rgb.random_pass`
        of seed ``seed * 100 + i``, sessions ``pass_<i>``), each over the first
        ``min(n_plots, 4)`` plots with its own heights.
      geo: also write a field map and GNSS tracks beside ``path`` and POSIX
        frame times (:func:`cropheight_jax.synth.geo.add_geo`; needs ``[gis]``).
    """
    from cropheight_jax.synth.depth import write_depth_session
    from cropheight_jax.synth.side_rgb import (PASS_SHAPE, pass_plot_index, random_pass,
                                               write_side_session)

    if modality not in ("side_rgb", "depth", "both"):
        raise ValueError(f"modality must be side_rgb, depth or both, got {modality!r}")
    if n_plots < 1 or frames_per_plot < 1:
        raise ValueError("n_plots and frames_per_plot must be >= 1")
    if random_passes < 0:
        raise ValueError("random_passes must be >= 0")
    path = os.fspath(path)
    rng = np.random.default_rng(seed)
    plot_ids = [f"P{i + 1:03d}" for i in range(n_plots)]
    genotypes = [f"G{i + 1:02d}" for i in range(n_plots)]
    side_factor = 1.0 + SIDE_GENOTYPE_SPREAD * rng.uniform(-1, 1, n_plots)
    with _atomic_h5(path) as f:
        write_root(f, plot_ids, genotypes, field=f"synthetic field (seed {seed})",
                   extra={"block": np.arange(n_plots, dtype=np.int32) % 2 + 1})
        k = 0
        if modality in ("side_rgb", "both") and random_passes > 0:
            shape = tuple(side_shape) if side_shape is not None else PASS_SHAPE
            for i in range(random_passes):
                spec = random_pass(seed * 100 + i, n_plots=min(n_plots, 4), frame_shape=shape)
                write_side_session(
                    f, f"pass_{i}", scene=spec,
                    plot_index=pass_plot_index(len(spec.plot_height_m), frames_per_plot),
                    plot_height_m=np.asarray(spec.plot_height_m), seed=seed * 100 + i,
                    date=f"2026-07-{1 + i % 28:02d}", compression=compression)
                k += 1
        elif modality in ("side_rgb", "both"):
            side_shape = (540, 960) if side_shape is None else side_shape
            pidx = side_plot_index(n_plots, frames_per_plot)
            for j, scene in enumerate(side_scenes):
                write_side_session(
                    f, f"{scene}_side", scene=scene, plot_index=pidx,
                    plot_height_m=SIDE_SCENE_HEIGHT_M[scene] * side_factor,
                    seed=seed * 1000 + k, date=f"2026-07-{1 + 7 * j:02d}",
                    frame_shape=tuple(side_shape), compression=compression)
                k += 1
        if modality in ("depth", "both"):
            heights = depth_plot_heights(n_plots)
            for j, setup in enumerate(depth_setups):
                write_depth_session(
                    f, f"depth_{setup}", plot_order=list(range(n_plots)),
                    plot_height_m=heights, setup=setup, seed=seed * 1000 + k,
                    date=f"2026-08-{1 + 14 * j:02d}", frames_per_plot=frames_per_plot,
                    frame_shape=tuple(depth_shape), compression=compression)
                k += 1
        if geo:
            from cropheight_jax.synth import depth as _depth
            from cropheight_jax.synth.geo import add_geo
            add_geo(f, path, plot_ids=plot_ids, genotypes=genotypes,
                    extra={"block": np.arange(n_plots) % 2 + 1}, seed=seed,
                    view_right_m={f"depth_{s}": _depth.SETUPS[s]["row_distance_m"]
                                  for s in depth_setups})
    return path


def make_random_depth_field(path: str | os.PathLike, *, seeds, n_plots: int = 4,
                            frames_per_plot: int = 30, depth_shape=None,
                            compression: str = "lzf", tops: str = "in_view",
                            calibration_error: bool = False, roll: bool = True,
                            noise: bool = True, travel: float | None = None,
                            ranges: str = "generator", relief: bool = True,
                            edge_fattening: bool = False) -> str:
    """Writes a season file of random depth rigs (one session per seed) and returns its path.

    Session ``rig_<seed>`` is :func:`cropheight_jax.synth.depth.random_session` of that
    seed (a random rig, season stage, short and tall plots before rows of other
    heights, gaps and missing plants), with its own ``n_plots`` plots
    ``R<seed>-P<k>`` in ``/plots``; half the sessions carry the nominal
    ``row_distance_m``, every session its drawn ``plant_spacing_m``; ``tops`` is :func:`~cropheight_jax.synth.depth.random_session`'s
    (``"any"``: tall plots may reach out of the view). ``calibration_error``: the
    session's ``mast_height_m`` and ``camera_pitch_deg`` attributes are off the rig that
    rendered it by :func:`cropheight_jax.synth.depth.calibration_error` of its seed (a
    nominal calibration, as a real rig has), and its ``camera_roll_deg`` is left out (the
    roll is unknown). ``roll``: the rigs' cameras are rolled (:func:`cropheight_jax.synth.
    depth.rig_roll`; False: level). ``noise``: the sensors' noise levels are drawn
    (:func:`cropheight_jax.synth.depth.rig_noise`, 0.5-4 times the nominal; False: the
    nominal). ``depth_shape``: every session's frame size ``(H, W)``; None (default):
    each rig's own (:func:`cropheight_jax.synth.depth.rig_frame_shape`). ``travel``: every
    pass's steady travel per frame (m); None (default): each rig's own speed
    (:func:`cropheight_jax.synth.depth.rig_speed`: travel per frame, swing, stop), with
    ``frames_per_plot`` counted at 5 cm per frame (plots keep their length). The rig's
    conditions are in the session's ``synthetic_rig`` attribute (JSON, with
    ``calibration_error`` when drawn). ``ranges``: the generator's or the probe's wider
    ones (:data:`cropheight_jax.synth.depth.RANGES`). ``relief``: the ground under the
    rows undulates (:func:`cropheight_jax.synth.depth.rig_relief`; False: flat).
    ``edge_fattening``: the sensors fatten edges (:func:`cropheight_jax.synth.depth.
    rig_edge_fattening`; False, the default: they do not), and every session then says
    how far in its ``edge_fattening_px`` attribute (the sensor's, known as its matcher's
    window is). Written atomically.
    """
    import json

    from cropheight_jax.synth import depth as sd

    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError("seeds must be distinct and at least one")
    path = os.fspath(path)
    plot_ids = [f"R{s}-P{k + 1}" for s in seeds for k in range(n_plots)]
    with _atomic_h5(path) as f:
        write_root(f, plot_ids, None, field=f"random depth rigs (seeds {seeds})")
        for j, s in enumerate(seeds):
            rs = sd.random_session(s, n_plots=n_plots, frame_shape=depth_shape,
                                   tops=tops, roll=roll, noise=noise, travel=travel,
                                   ranges=ranges, relief=relief,
                                   edge_fattening=edge_fattening)
            fpp, alley = sd.pass_frames(rs.speed, frames_per_plot, 4)
            name = f"rig_{s}"
            sd.write_depth_session(
                f, name, plot_order=list(range(j * n_plots, (j + 1) * n_plots)),
                plot_height_m=np.concatenate([np.full(j * n_plots, 1.0), rs.plot_height_m]),
                setup=rs.rig, seed=s, date="2026-08-01", frames_per_plot=fpp,
                alley_frames=alley, frame_shape=rs.frame_shape, compression=compression,
                back_height_m=rs.back_height_m, gap_m=rs.gap_m,
                missing_plant_p=rs.missing_plant_p, plant_spacing_m=rs.plant_spacing_m,
                height_cv=np.concatenate([np.full(j * n_plots, sd.PLANT_HEIGHT_CV),
                                          rs.height_cv]),
                write_row_distance=rs.write_row_distance, write_plant_spacing=True,
                write_edge_fattening=rs.edge_fattening_px is not None,
                noise_sigma_1m_m=sd.NOISE_SIGMA_1M_M if rs.noise_sigma_1m_m is None
                else rs.noise_sigma_1m_m, speed=rs.speed, relief=rs.relief,
                edge_fattening_px=rs.edge_fattening_px or 0)
            a = f["sessions"][name].attrs
            if calibration_error:
                dh, dp = sd.calibration_error(s)
                a["mast_height_m"] = float(a["mast_height_m"]) + dh
                a["camera_pitch_deg"] = float(a["camera_pitch_deg"]) + dp
                if "camera_roll_deg" in a:
                    del a["camera_roll_deg"]
            a["synthetic_rig"] = json.dumps(
                rs.describe(with_calibration_error=calibration_error))
    return path


@contextlib.contextmanager
def _atomic_h5(path: str):
    """An h5py file written beside ``path`` and renamed onto it when complete."""
    with temp_beside(path, prefix=".synth.", suffix=".h5.tmp") as tmp:
        with h5py.File(tmp, "w") as f:
            yield f
        replace_into(tmp, path)
