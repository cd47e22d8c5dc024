"""Ingest: turns what field sensors record into sessions of a season file.

Sources (one per session):

* a side-view video (any container OpenCV's :class:`cv2.VideoCapture` reads;
  frames converted BGR -> RGB, per-frame timestamps from
  ``CAP_PROP_POS_MSEC``), or a directory of PNG/JPEG side-view images;
  both with the calibration ``mm_per_px`` / ``ground_row_px``;
* a directory of 16-bit depth PNGs with the RealSense SDK's
  ``intrinsics.json`` (``width, height, fx, fy, ppx, ppy, model, coeffs,
  depth_scale`` in metres per unit), or a RealSense ``.bag`` recording
  (through the optional ``pyrealsense2``); both with the camera pitch and
  mast height, and optionally the rig's nominal horizontal distance to the
  measured row (``row_distance_m``, a prior, not a per-frame constraint) and the
  trial's seeding distance between plants (``plant_spacing_m``).

Files in a directory are taken in natural order (``img2`` before ``img10``);
``every`` keeps every N-th frame, and all frame numbers (plot ranges) count
the frames kept. Frames are streamed in small chunks into a resizable,
chunked (one frame per chunk), compressed dataset, so a long video never sits
in memory.

Plots: a constant plot for the whole session, or a CSV with ``plot_id``,
optional ``genotype`` and either ``frame_start, frame_end`` (inclusive) or
``t_start_s, t_end_s`` (``t_start_s <= t < t_end_s``, against the per-frame
timestamps). Plot ids already in ``/plots`` are reused, new ones appended;
frames outside every range get plot ``-1``.

Atomicity: the season file is never written in place. An existing file is
copied to a temporary file beside it, the session appended to the copy, the
copy validated (:func:`cropheight_jax.io.schema.validate`) and only then
renamed over the original (:func:`os.replace`, :mod:`cropheight_jax.io.atomic`); a new file is written to a
temporary name and hard-linked into place (so it never clobbers a file that
appeared meanwhile). Any failure removes the temporary file and leaves the
original byte for byte as it was. Concurrent ingests into the same file
queue on an ``flock`` of a sidecar lock file, so none loses another's session.
Modules: :mod:`.video`, :mod:`.images`, :mod:`.depth_png` and :mod:`.bag` (the
sources), :mod:`.calibration` (their session attributes), :mod:`.plots` (plot
assignment), :mod:`.common` (shared checks and the :class:`FrameSource` interface)
and :mod:`.writer` (:func:`ingest_session`). The command line is
:mod:`cropheight_jax.cli.ingest`.
"""
from __future__ import annotations

from cropheight_jax.errors import ConfigError, CropHeightError, SeasonFormatError
from cropheight_jax.io.atomic import fsync_path
from cropheight_jax.io.ingest.bag import REALSENSE_EXTRA, RealSenseBagSource, _import_realsense
from cropheight_jax.io.ingest.calibration import (INTRINSICS_KEYS, check_edge_fattening,
                                                  check_plant_spacing,
                                                  check_roll, check_row_distance,
                                                  depth_calibration,
                                                  read_calibration_json, read_intrinsics_json,
                                                  side_calibration)
from cropheight_jax.io.ingest.common import (FrameSource, _check_every, _DirSource, _finite,
                                             _need_dir, _need_file, _read_csv, _read_json,
                                             check_date, check_session_name, natural_key,
                                             read_timestamps_csv)
from cropheight_jax.io.ingest.depth_png import DepthPngSource
from cropheight_jax.io.ingest.images import SIDE_IMAGE_EXTENSIONS, SideImagesSource
from cropheight_jax.io.ingest.plots import PlotAssignment, PlotRange, read_plots_csv
from cropheight_jax.io.ingest.video import SideVideoSource
from cropheight_jax.io.ingest.writer import (CHUNK_BYTES, CHUNK_FRAMES, IngestResult, _IngestLock,
                                             _shape_str, _update_plots, _validate_result,
                                             _write_session, ingest_lock, ingest_session)

# the private names above (and _fsync) are re-exported for the modules that used them
# from here (io.geo, io.plot_assign, cli.ingest) before the split
_fsync = fsync_path

__all__ = ["CHUNK_BYTES", "CHUNK_FRAMES", "INTRINSICS_KEYS", "REALSENSE_EXTRA",
           "SIDE_IMAGE_EXTENSIONS", "ConfigError", "CropHeightError", "DepthPngSource",
           "FrameSource", "IngestResult", "PlotAssignment", "PlotRange", "RealSenseBagSource",
           "SeasonFormatError", "SideImagesSource", "SideVideoSource", "check_date",
           "check_edge_fattening", "check_plant_spacing", "check_roll", "check_row_distance",
           "check_session_name",
           "depth_calibration", "ingest_session", "natural_key", "read_calibration_json",
           "read_intrinsics_json", "read_plots_csv", "read_timestamps_csv", "side_calibration", "ingest_lock"]

#: the command line moved to :mod:`cropheight_jax.cli.ingest`; these names still resolve here
_CLI_NAMES = ("add_gis_arguments", "build_ingest_parser", "geo_options_from_args",
              "ingest_main", "plots_from_args", "source_from_args")


def __getattr__(name: str):
    if name in _CLI_NAMES:
        from cropheight_jax.cli import ingest as cli_ingest
        return getattr(cli_ingest, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
