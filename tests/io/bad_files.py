"""Deliberately broken season files, one defect each, for the validator and
reader tests (and the reliability catalogue).

Every case starts from a valid base file written here with plain h5py (no
dependency on the package's writers or synth) and breaks one thing. ``CASES``
maps a case name to ``(maker, expected_h5path, expected_message_substring)``;
``maker(path)`` writes the file (some cases also write a sibling
``<stem>_ext.h5`` / ``<stem>_ext.raw`` next to it). For cases built by
mutating a base file, ``MUTATIONS`` maps the name to ``(base, mutate(f))`` so
several defects can be combined in one file.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import h5py
import numpy as np

STR = h5py.string_dtype("utf-8")

PLOT_IDS = ("p1", "p2", "p3")
GENOTYPES = ("Alpha", "Beta", "Alpha")
P = len(PLOT_IDS)
FRAME_HW = (32, 40)
SIDE = "/sessions/side"
DEPTH = "/sessions/depth"
SIDE_PLOT_INDEX = np.array([0, 0, 1, -1, 2], np.int32)
DEPTH_PLOT_INDEX = np.array([0, 1, 1, -1, 2, 2], np.int32)
N_SIDE, N_DEPTH = len(SIDE_PLOT_INDEX), len(DEPTH_PLOT_INDEX)
SIDE_CALIBRATION = {"mm_per_px": 0.8, "ground_row_px": 30.0}
DEPTH_CALIBRATION = {"depth_scale_m": 0.001, "fx": 380.0, "fy": 380.0, "cx": 20.0, "cy": 16.0,
                     "camera_pitch_deg": 35.0, "mast_height_m": 1.6}
ROW_DISTANCE_M = 1.1  # the optional depth attribute row_distance_m, where a base sets it
PLANT_PLOT_INDEX = np.array([0, 1, 1, 2], np.int32)
M = len(PLANT_PLOT_INDEX)


def side_frames(n: int = N_SIDE, hw: tuple[int, int] = FRAME_HW) -> np.ndarray:
    """(n, H, W, 3) uint8 deterministic frames of the base side session."""
    return np.random.default_rng(1).integers(0, 256, (n,) + tuple(hw) + (3,), dtype=np.uint8)


def depth_frames(n: int = N_DEPTH, hw: tuple[int, int] = FRAME_HW) -> np.ndarray:
    """(n, H, W) uint16 deterministic frames of the base depth session."""
    return np.random.default_rng(2).integers(0, 4000, (n,) + tuple(hw), dtype=np.uint16)


# ---------------------------------------------------------------- valid bases

def write_base_root(f: h5py.File) -> None:
    """Root attributes, the 3-plot table (plot_id, genotype, row) and /sessions."""
    f.attrs["format"] = "cropheight-season"
    f.attrs["format_version"] = np.int64(1)
    f.attrs["field"] = "test field"
    g = f.create_group("plots")
    g.create_dataset("plot_id", data=np.array(PLOT_IDS, dtype=object), dtype=STR)
    g.create_dataset("genotype", data=np.array(GENOTYPES, dtype=object), dtype=STR)
    g.create_dataset("row", data=np.arange(P, dtype=np.int32))
    f.create_group("sessions")


def _side(f: h5py.File, name: str = "side") -> None:
    g = f["sessions"].create_group(name)
    g.attrs["modality"] = "side_rgb"
    g.attrs["date"] = "2024-06-01"
    for k, v in SIDE_CALIBRATION.items():
        g.attrs[k] = float(v)
    g.create_dataset("rgb", data=side_frames(), chunks=(1,) + FRAME_HW + (3,), compression="lzf")
    g.create_dataset("plot_index", data=SIDE_PLOT_INDEX)
    g.create_dataset("timestamp_s", data=np.arange(N_SIDE, dtype=np.float64) * 0.1)
    t = g.create_group("truth")
    t.create_dataset("top_row_px", data=np.full(N_SIDE, 10.0, np.float32))
    t.create_dataset("height_m", data=np.full(N_SIDE, 0.016, np.float32))


def _depth(f: h5py.File, name: str = "depth") -> None:
    g = f["sessions"].create_group(name)
    g.attrs["modality"] = "depth"
    g.attrs["date"] = "2024-06-02"
    for k, v in DEPTH_CALIBRATION.items():
        g.attrs[k] = float(v)
    g.create_dataset("depth", data=depth_frames(), chunks=(1,) + FRAME_HW, compression="lzf")
    g.create_dataset("plot_index", data=DEPTH_PLOT_INDEX)
    t = g.create_group("truth")
    t.create_dataset("plant_height_m", data=np.linspace(0.5, 0.8, M).astype(np.float32))
    t.create_dataset("plant_plot_index", data=PLANT_PLOT_INDEX)
    t.create_dataset("plant_x_m", data=np.linspace(0.1, 2.0, M).astype(np.float32))


def make_valid_side(path) -> None:
    """A valid file with one side_rgb session ``/sessions/side``."""
    with h5py.File(path, "w") as f:
        write_base_root(f)
        _side(f)


def make_valid_depth(path) -> None:
    """A valid file with one depth session ``/sessions/depth``."""
    with h5py.File(path, "w") as f:
        write_base_root(f)
        _depth(f)


def make_valid_depth_row_distance(path) -> None:
    """:func:`make_valid_depth` with the optional ``row_distance_m`` = ROW_DISTANCE_M."""
    make_valid_depth(path)
    with h5py.File(path, "a") as f:
        f[DEPTH].attrs["row_distance_m"] = ROW_DISTANCE_M


def make_valid_both(path) -> None:
    """A valid file with ``/sessions/side`` (side_rgb) and ``/sessions/depth``."""
    with h5py.File(path, "w") as f:
        write_base_root(f)
        _side(f)
        _depth(f)


VALID = {"side_rgb": make_valid_side, "depth": make_valid_depth, "both": make_valid_both,
         "depth_row_distance": make_valid_depth_row_distance}


# ---------------------------------------------------------------- mutations

def _replace(g: h5py.Group, name: str, **kwargs) -> None:
    del g[name]
    g.create_dataset(name, **kwargs)


def _sibling(f: h5py.File, suffix: str) -> Path:
    p = Path(f.filename)
    return p.with_name(f"{p.stem}_ext{suffix}")


def _set(path: str, key: str, value) -> Callable[[h5py.File], None]:
    def mutate(f: h5py.File) -> None:
        f[path].attrs[key] = value
    return mutate


def _delattr(path: str, key: str) -> Callable[[h5py.File], None]:
    def mutate(f: h5py.File) -> None:
        del f[path].attrs[key]
    return mutate


def _delete(path: str) -> Callable[[h5py.File], None]:
    def mutate(f: h5py.File) -> None:
        del f[path]
    return mutate


def _dataset(path: str, **kwargs) -> Callable[[h5py.File], None]:
    def mutate(f: h5py.File) -> None:
        parent, name = path.rsplit("/", 1)
        _replace(f[parent], name, **kwargs)
    return mutate


def _plot_ids(values, dtype=None) -> Callable[[h5py.File], None]:
    return _dataset("/plots/plot_id", data=values, **({"dtype": dtype} if dtype else {}))


def mut_external_link(f: h5py.File) -> None:
    """``/sessions/side/plot_index`` becomes a link into a sibling file."""
    ext = _sibling(f, ".h5")
    with h5py.File(ext, "w") as e:
        e.create_dataset("plot_index", data=SIDE_PLOT_INDEX)
    del f[SIDE]["plot_index"]
    f[SIDE]["plot_index"] = h5py.ExternalLink(ext.name, "/plot_index")


def mut_virtual_outside(f: h5py.File) -> None:
    """``/sessions/depth/depth`` becomes a virtual dataset over a sibling file."""
    ext = _sibling(f, ".h5")
    frames = depth_frames()
    with h5py.File(ext, "w") as e:
        e.create_dataset("frames", data=frames)
    del f[DEPTH]["depth"]
    layout = h5py.VirtualLayout(frames.shape, np.uint16)
    layout[:] = h5py.VirtualSource(ext.name, "frames", shape=frames.shape)
    f[DEPTH].create_virtual_dataset("depth", layout, fillvalue=0)


def mut_external_storage(f: h5py.File) -> None:
    """``/sessions/depth/depth`` stored raw in a sibling ``.raw`` file."""
    raw = _sibling(f, ".raw")
    frames = depth_frames()
    del f[DEPTH]["depth"]
    ds = f[DEPTH].create_dataset("depth", shape=frames.shape, dtype=np.uint16,
                                 external=[(os.fspath(raw.resolve()), 0, frames.nbytes)])
    ds[...] = frames


MUTATIONS: dict[str, tuple[Callable, Callable[[h5py.File], None]]] = {
    # root
    "wrong_format": (make_valid_side, _set("/", "format", "cropheight-seasons")),
    "format_not_string": (make_valid_side, _set("/", "format", np.int64(5))),
    "missing_format": (make_valid_side, _delattr("/", "format")),
    "wrong_format_version": (make_valid_side, _set("/", "format_version", np.int64(2))),
    "format_version_float": (make_valid_side, _set("/", "format_version", 1.0)),
    # plots
    "missing_plot_id": (make_valid_side, _delete("/plots/plot_id")),
    "duplicate_plot_ids": (make_valid_side, _plot_ids(np.array(["p1", "p2", "p1"], object), STR)),
    "non_utf8_plot_id": (make_valid_side, _plot_ids(np.array([b"p1", b"p\xff\xfe", b"p3"]))),
    "plot_id_not_strings": (make_valid_side, _plot_ids(np.arange(P))),
    "plot_id_2d": (make_valid_side, _plot_ids(np.array([["p1", "p2", "p3"]], object), STR)),
    "genotype_length": (make_valid_side, _dataset("/plots/genotype",
                                                  data=np.array(["a", "b"], object), dtype=STR)),
    "plots_extra_length": (make_valid_side, _dataset("/plots/row", data=np.arange(P + 1))),
    "missing_sessions": (make_valid_side, _delete("/sessions")),
    # session attributes
    "unknown_modality": (make_valid_side, _set(SIDE, "modality", "lidar")),
    "missing_modality": (make_valid_side, _delattr(SIDE, "modality")),
    "missing_date": (make_valid_side, _delattr(SIDE, "date")),
    "bad_date": (make_valid_side, _set(SIDE, "date", "2024-02-30")),
    "date_not_iso": (make_valid_side, _set(SIDE, "date", "01/06/2024")),
    "missing_ground_row_px": (make_valid_side, _delattr(SIDE, "ground_row_px")),
    "mm_per_px_zero": (make_valid_side, _set(SIDE, "mm_per_px", 0.0)),
    "mm_per_px_nan": (make_valid_side, _set(SIDE, "mm_per_px", np.nan)),
    "mm_per_px_negative": (make_valid_side, _set(SIDE, "mm_per_px", -0.8)),
    "mm_per_px_inf": (make_valid_side, _set(SIDE, "mm_per_px", np.inf)),
    "mm_per_px_string": (make_valid_side, _set(SIDE, "mm_per_px", "0.8")),
    "ground_row_px_nan": (make_valid_side, _set(SIDE, "ground_row_px", np.nan)),
    "depth_scale_zero": (make_valid_depth, _set(DEPTH, "depth_scale_m", 0.0)),
    "depth_scale_negative": (make_valid_depth, _set(DEPTH, "depth_scale_m", -0.001)),
    "fx_zero": (make_valid_depth, _set(DEPTH, "fx", 0.0)),
    "fy_negative": (make_valid_depth, _set(DEPTH, "fy", -380.0)),
    "cx_nan": (make_valid_depth, _set(DEPTH, "cx", np.nan)),
    "cy_inf": (make_valid_depth, _set(DEPTH, "cy", -np.inf)),
    "pitch_minus_90": (make_valid_depth, _set(DEPTH, "camera_pitch_deg", -90.0)),
    "pitch_above_90": (make_valid_depth, _set(DEPTH, "camera_pitch_deg", 90.5)),
    "mast_height_zero": (make_valid_depth, _set(DEPTH, "mast_height_m", 0.0)),
    "missing_fx": (make_valid_depth, _delattr(DEPTH, "fx")),
    # the optional depth attribute row_distance_m (absent is valid; present: finite, > 0)
    "row_distance_string": (make_valid_depth, _set(DEPTH, "row_distance_m", "1.2")),
    "row_distance_negative": (make_valid_depth, _set(DEPTH, "row_distance_m", -1.2)),
    "row_distance_zero": (make_valid_depth, _set(DEPTH, "row_distance_m", 0.0)),
    "row_distance_nan": (make_valid_depth, _set(DEPTH, "row_distance_m", np.nan)),
    "row_distance_inf": (make_valid_depth, _set(DEPTH, "row_distance_m", np.inf)),
    # the optional depth attribute plant_spacing_m (absent is valid; present: finite, > 0)
    "plant_spacing_string": (make_valid_depth, _set(DEPTH, "plant_spacing_m", "0.06")),
    "plant_spacing_negative": (make_valid_depth, _set(DEPTH, "plant_spacing_m", -0.06)),
    "plant_spacing_zero": (make_valid_depth, _set(DEPTH, "plant_spacing_m", 0.0)),
    "plant_spacing_nan": (make_valid_depth, _set(DEPTH, "plant_spacing_m", np.nan)),
    # the optional depth attribute camera_roll_deg (absent is valid; present: in [-45, 45])
    "camera_roll_nan": (make_valid_depth, _set(DEPTH, "camera_roll_deg", np.nan)),
    "camera_roll_above_45": (make_valid_depth, _set(DEPTH, "camera_roll_deg", 60.0)),
    # the optional depth attribute edge_fattening_px (absent is valid; present: an integer
    # in [0, 16])
    "edge_fattening_float": (make_valid_depth, _set(DEPTH, "edge_fattening_px", 2.0)),
    "edge_fattening_string": (make_valid_depth, _set(DEPTH, "edge_fattening_px", "2")),
    "edge_fattening_negative": (make_valid_depth,
                                _set(DEPTH, "edge_fattening_px", np.int64(-1))),
    "edge_fattening_above_16": (make_valid_depth,
                                _set(DEPTH, "edge_fattening_px", np.int64(17))),
    "edge_fattening_nan": (make_valid_depth, _set(DEPTH, "edge_fattening_px", np.nan)),
    "edge_fattening_bool": (make_valid_depth, _set(DEPTH, "edge_fattening_px", np.bool_(True))),
    "edge_fattening_array": (make_valid_depth,
                             _set(DEPTH, "edge_fattening_px", np.array([3], np.int64))),
    # frames
    "missing_rgb": (make_valid_side, _delete(f"{SIDE}/rgb")),
    "rgb_wrong_dtype": (make_valid_side, _dataset(f"{SIDE}/rgb",
                                                  data=side_frames().astype(np.uint16))),
    "rgb_wrong_rank": (make_valid_side, _dataset(f"{SIDE}/rgb", data=side_frames()[..., 0])),
    "rgb_four_channels": (make_valid_side, _dataset(f"{SIDE}/rgb",
                                                    data=np.zeros((N_SIDE,) + FRAME_HW + (4,),
                                                                  np.uint8))),
    "missing_depth": (make_valid_depth, _delete(f"{DEPTH}/depth")),
    "depth_wrong_dtype": (make_valid_depth, _dataset(f"{DEPTH}/depth",
                                                     data=depth_frames().astype(np.float32))),
    "depth_wrong_rank": (make_valid_depth, _dataset(f"{DEPTH}/depth",
                                                    data=depth_frames()[..., None])),
    "frames_too_small": (make_valid_side, _dataset(f"{SIDE}/rgb",
                                                   data=side_frames(hw=(8, 8)))),
    # per-frame tables
    "missing_plot_index": (make_valid_side, _delete(f"{SIDE}/plot_index")),
    "plot_index_out_of_range": (make_valid_side, _dataset(
        f"{SIDE}/plot_index", data=np.array([0, 0, 1, -1, P], np.int32))),
    "plot_index_below_minus_one": (make_valid_side, _dataset(
        f"{SIDE}/plot_index", data=np.array([0, -2, 1, -1, 2], np.int32))),
    "plot_index_wrong_length": (make_valid_side, _dataset(f"{SIDE}/plot_index",
                                                          data=SIDE_PLOT_INDEX[:-1])),
    "plot_index_float": (make_valid_side, _dataset(f"{SIDE}/plot_index",
                                                   data=SIDE_PLOT_INDEX.astype(np.float64))),
    "timestamp_wrong_length": (make_valid_side, _dataset(f"{SIDE}/timestamp_s",
                                                         data=np.arange(N_SIDE + 1, dtype=float))),
    # truth
    "truth_height_wrong_length": (make_valid_side, _dataset(f"{SIDE}/truth/height_m",
                                                            data=np.zeros(N_SIDE - 1, np.float32))),
    "truth_top_row_int": (make_valid_side, _dataset(f"{SIDE}/truth/top_row_px",
                                                    data=np.zeros(N_SIDE, np.int32))),
    "plant_plot_index_float": (make_valid_depth, _dataset(
        f"{DEPTH}/truth/plant_plot_index", data=PLANT_PLOT_INDEX.astype(np.float32))),
    "plant_plot_index_out_of_range": (make_valid_depth, _dataset(
        f"{DEPTH}/truth/plant_plot_index", data=np.array([0, 1, 1, 7], np.int32))),
    "plant_x_wrong_length": (make_valid_depth, _dataset(f"{DEPTH}/truth/plant_x_m",
                                                        data=np.zeros(M + 2, np.float32))),
    "missing_plant_height": (make_valid_depth, _delete(f"{DEPTH}/truth/plant_height_m")),
    # data outside the file
    "external_link": (make_valid_side, mut_external_link),
    "virtual_outside": (make_valid_depth, mut_virtual_outside),
    "external_storage": (make_valid_depth, mut_external_storage),
}

EXTERNAL_CASES = ("external_link", "virtual_outside", "external_storage")


def mutated(name: str) -> Callable:
    """The maker of case ``name``: its base file, then its mutation."""
    base, mutate = MUTATIONS[name]

    def make(path) -> None:
        base(path)
        with h5py.File(path, "a") as f:
            mutate(f)

    make.__name__ = f"make_{name}"
    return make


def make_not_hdf5(path) -> None:
    """A CSV file named like a season file."""
    Path(path).write_text("plot_id,height\np1,0.5\n")


def make_empty(path) -> None:
    """A zero-byte file."""
    Path(path).write_bytes(b"")


def make_truncated(path) -> None:
    """A valid file cut to half its size (an interrupted copy)."""
    make_valid_both(path)
    data = Path(path).read_bytes()
    Path(path).write_bytes(data[: len(data) // 2])


_EXPECT = {
    "wrong_format": ("/", "attribute 'format': expected the string 'cropheight-season', "
                          "got 'cropheight-seasons'"),
    "format_not_string": ("/", "attribute 'format': expected the string 'cropheight-season', "
                               "got int64 5"),
    "missing_format": ("/", "missing attribute 'format'"),
    "wrong_format_version": ("/", "attribute 'format_version': expected the integer 1, got 2"),
    "format_version_float": ("/", "attribute 'format_version': expected the integer 1, "
                                  "got float64 1.0"),
    "missing_plot_id": ("/plots/plot_id", "missing dataset: expected UTF-8 strings (P,)"),
    "duplicate_plot_ids": ("/plots/plot_id", "expected unique values, got 1 duplicated: 'p1' (x2)"),
    "non_utf8_plot_id": ("/plots/plot_id", "not UTF-8, first at index 1"),
    "plot_id_not_strings": ("/plots/plot_id", "expected UTF-8 strings, got int64"),
    "plot_id_2d": ("/plots/plot_id", "expected shape (P,) (rank 1), got (1, 3)"),
    "genotype_length": ("/plots/genotype", "expected shape (P,) = (3,), got (2,)"),
    "plots_extra_length": ("/plots/row", "expected shape (P, ...) = (3, ...), got (4,)"),
    "missing_sessions": ("/sessions", "missing group"),
    "unknown_modality": (SIDE, "attribute 'modality': expected one of 'side_rgb', 'depth', "
                               "got 'lidar'"),
    "missing_modality": (SIDE, "missing attribute 'modality'"),
    "missing_date": (SIDE, "missing attribute 'date'"),
    "bad_date": (SIDE, "attribute 'date': expected an ISO date string YYYY-MM-DD (a real "
                       "calendar date), got '2024-02-30'"),
    "date_not_iso": (SIDE, "attribute 'date': expected an ISO date"),
    "missing_ground_row_px": (SIDE, "missing attribute 'ground_row_px': expected a finite number"),
    "mm_per_px_zero": (SIDE, "attribute 'mm_per_px': expected a finite number > 0, got 0.0"),
    "mm_per_px_nan": (SIDE, "attribute 'mm_per_px': expected a finite number > 0, got nan"),
    "mm_per_px_negative": (SIDE, "attribute 'mm_per_px': expected a finite number > 0, got -0.8"),
    "mm_per_px_inf": (SIDE, "attribute 'mm_per_px': expected a finite number > 0, got inf"),
    "mm_per_px_string": (SIDE, "attribute 'mm_per_px': expected a finite number > 0, "
                               "got the string '0.8'"),
    "ground_row_px_nan": (SIDE, "attribute 'ground_row_px': expected a finite number, got nan"),
    "depth_scale_zero": (DEPTH, "attribute 'depth_scale_m': expected a finite number > 0, got 0.0"),
    "depth_scale_negative": (DEPTH, "attribute 'depth_scale_m': expected a finite number > 0"),
    "fx_zero": (DEPTH, "attribute 'fx': expected a finite number > 0, got 0.0"),
    "fy_negative": (DEPTH, "attribute 'fy': expected a finite number > 0, got -380.0"),
    "cx_nan": (DEPTH, "attribute 'cx': expected a finite number, got nan"),
    "cy_inf": (DEPTH, "attribute 'cy': expected a finite number, got -inf"),
    "pitch_minus_90": (DEPTH, "attribute 'camera_pitch_deg': expected a finite number in "
                              "(-90, 90], got -90.0"),
    "pitch_above_90": (DEPTH, "attribute 'camera_pitch_deg': expected a finite number in "
                              "(-90, 90], got 90.5"),
    "mast_height_zero": (DEPTH, "attribute 'mast_height_m': expected a finite number > 0"),
    "missing_fx": (DEPTH, "missing attribute 'fx'"),
    "row_distance_string": (DEPTH, "attribute 'row_distance_m': expected a finite number > 0, "
                                   "got the string '1.2'"),
    "row_distance_negative": (DEPTH, "attribute 'row_distance_m': expected a finite number > 0, "
                                     "got -1.2"),
    "row_distance_zero": (DEPTH, "attribute 'row_distance_m': expected a finite number > 0, "
                                 "got 0.0"),
    "row_distance_nan": (DEPTH, "attribute 'row_distance_m': expected a finite number > 0, "
                                "got nan"),
    "row_distance_inf": (DEPTH, "attribute 'row_distance_m': expected a finite number > 0, "
                                "got inf"),
    "plant_spacing_string": (DEPTH, "attribute 'plant_spacing_m': expected a finite number > 0, "
                                    "got the string '0.06'"),
    "plant_spacing_negative": (DEPTH, "attribute 'plant_spacing_m': expected a finite number "
                                      "> 0, got -0.06"),
    "plant_spacing_zero": (DEPTH, "attribute 'plant_spacing_m': expected a finite number > 0, "
                                  "got 0.0"),
    "plant_spacing_nan": (DEPTH, "attribute 'plant_spacing_m': expected a finite number > 0, "
                                 "got nan"),
    "camera_roll_nan": (DEPTH, "attribute 'camera_roll_deg': expected a finite number in "
                               "[-45, 45], got nan"),
    "camera_roll_above_45": (DEPTH, "attribute 'camera_roll_deg': expected a finite number in "
                                    "[-45, 45], got 60.0"),
    "edge_fattening_float": (DEPTH, "attribute 'edge_fattening_px': expected a finite "
                                  "integer in [0, 16], got float64 2.0"),
    "edge_fattening_string": (DEPTH, "attribute 'edge_fattening_px': expected a finite "
                                   "integer in [0, 16], got the string '2'"),
    "edge_fattening_negative": (DEPTH, "attribute 'edge_fattening_px': expected a finite "
                                     "integer in [0, 16], got -1"),
    "edge_fattening_above_16": (DEPTH, "attribute 'edge_fattening_px': expected a finite "
                                     "integer in [0, 16], got 17"),
    "edge_fattening_nan": (DEPTH, "attribute 'edge_fattening_px': expected a finite "
                                "integer in [0, 16], got float64 nan"),
    "edge_fattening_bool": (DEPTH, "attribute 'edge_fattening_px': expected a finite "
                                 "integer in [0, 16], got bool True"),
    "edge_fattening_array": (DEPTH, "attribute 'edge_fattening_px': expected a finite "
                                  "integer in [0, 16], got int64 array of shape (1,)"),
    "missing_rgb": (f"{SIDE}/rgb", "missing dataset: expected uint8 (N, H, W, 3)"),
    "rgb_wrong_dtype": (f"{SIDE}/rgb", "expected dtype uint8, got uint16"),
    "rgb_wrong_rank": (f"{SIDE}/rgb", "expected shape (N, H, W, 3) (rank 4), got (5, 32, 40)"),
    "rgb_four_channels": (f"{SIDE}/rgb", "expected shape (N, H, W, 3), got (5, 32, 40, 4)"),
    "missing_depth": (f"{DEPTH}/depth", "missing dataset: expected uint16 (N, H, W)"),
    "depth_wrong_dtype": (f"{DEPTH}/depth", "expected dtype uint16, got float32"),
    "depth_wrong_rank": (f"{DEPTH}/depth", "expected shape (N, H, W) (rank 3), got (6, 32, 40, 1)"),
    "frames_too_small": (f"{SIDE}/rgb", "expected frames of at least 32 x 32 pixels (H x W), "
                                        "got 8 x 8: H or W too small"),
    "missing_plot_index": (f"{SIDE}/plot_index", "missing dataset: expected integers (N,)"),
    "plot_index_out_of_range": (f"{SIDE}/plot_index", "expected values in [-1, P-1] = [-1, 2], "
                                                      "got values outside it (min -1, max 3)"),
    "plot_index_below_minus_one": (f"{SIDE}/plot_index", "got values outside it (min -2, max 2)"),
    "plot_index_wrong_length": (f"{SIDE}/plot_index", "expected shape (N,) = (5,), got (4,)"),
    "plot_index_float": (f"{SIDE}/plot_index", "expected an integer dtype (int32), got float64"),
    "timestamp_wrong_length": (f"{SIDE}/timestamp_s", "expected shape (N,) = (5,), got (6,)"),
    "truth_height_wrong_length": (f"{SIDE}/truth/height_m", "expected shape (N,) = (5,), got (4,)"),
    "truth_top_row_int": (f"{SIDE}/truth/top_row_px", "expected a floating-point dtype, got int32"),
    "plant_plot_index_float": (f"{DEPTH}/truth/plant_plot_index",
                               "expected an integer dtype (int32), got float32"),
    "plant_plot_index_out_of_range": (f"{DEPTH}/truth/plant_plot_index",
                                      "(min 0, max 7)"),
    "plant_x_wrong_length": (f"{DEPTH}/truth/plant_x_m", "expected shape (M,) = (4,), got (6,)"),
    "missing_plant_height": (f"{DEPTH}/truth/plant_height_m",
                             "missing dataset: expected floats (M,)"),
    "external_link": (f"{SIDE}/plot_index",
                      "expected data stored in this file, got external link to"),
    "virtual_outside": (f"{DEPTH}/depth", "expected data stored in this file, "
                                          "got virtual dataset with a source in"),
    "external_storage": (f"{DEPTH}/depth", "expected data stored in this file, "
                                           "got dataset with external raw storage"),
}

CASES: dict[str, tuple[Callable, str, str]] = {
    "not_hdf5": (make_not_hdf5, "/", "not an HDF5 file"),
    "empty_file": (make_empty, "/", "not an HDF5 file"),
    "truncated": (make_truncated, "/", "cannot open as HDF5: Unable to synchronously open file "
                                       "(truncated file"),
    **{name: (mutated(name),) + _EXPECT[name] for name in MUTATIONS},
}
"""name -> (maker(path), expected h5path, expected message substring)."""

for _name, (_maker, *_rest) in CASES.items():  # importable as make_<case> too
    globals().setdefault(f"make_{_name}", _maker)
