"""The dataset directory: flat, memory-mappable ``.npy`` arrays and a ``manifest.json``.

Everything is an index into **one resampled row table** (5 Hz, all roads, sorted by road, track, frame, one row
per grid step of a track); no window is copied. A track is a resampled segment of one vehicle (a gap over
``max_gap`` splits a vehicle into several tracks), so the rows ``r - k .. r + m`` belong to the track of row ``r``
whenever ``k <= row_before[r]`` and ``m <= row_after[r]``.

Row table (R rows):

======================  =======  ====================================================================
``row_road``            int32    road index into ``manifest["roads"]``
``row_track``           int64    global track id (increasing with the row)
``row_vehicle``         int64    vehicle id as in the source (unique within a road)
``row_frame``           int64    5 Hz step: time = frame * 0.2 s
``row_lat``             float64  lateral position of the centre [m] (x; toward higher lane ids)
``row_lon``             float64  longitudinal position of the centre [m] (y; direction of travel)
``row_lane``            int32    lane id (1 = leftmost), nearest source sample
``row_length``          float32  vehicle length [m]
``row_width``           float32  vehicle width [m]
``row_cls``             int8     class code (1 motorcycle, 2 car, 3 truck)
``row_speed``           float32  speed [m/s]
``row_before``          int32    steps of the same track before the row (history available)
``row_after``           int32    steps of the same track after the row (future available)
======================  =======  ====================================================================

Samples (S), targets (T, CSR over samples), neighbours (CSR over rows):

======================  =======  ============  ==========================================================
``sample_row``          int64    (S,)          the ego's row at t (>= 15 steps of history, >= 25 of future)
``sample_split``        int8     (S,)          0 train, 1 val, 2 test (by ego vehicle id per recording)
``target_offsets``      int64    (S + 1,)      targets of sample s: ``target_*[off[s]:off[s + 1]]``
``target_row``          int64    (T,)          the target's row at t (>= 15 steps of history)
``target_cell``         int16    (T,)          its cell in the ego-centric PiP grid (col * 25 + row)
``target_lat``          int8     (T,)          lateral maneuver: 0 keep, 1 left, 2 right
``target_lon``          int8     (T,)          longitudinal maneuver: 0 normal, 1 brake
``nbr_offsets``         int64    (R + 1,)      PiP neighbours of row r: ``nbr_*[off[r]:off[r + 1]]``
``nbr_row``             int64    (N,)          neighbour's row (same frame), the ego included
``nbr_cell``            int16    (N,)          its cell in the 25 x 5 PiP grid centred on row r
``lane_nbr_offsets``    int64    (R + 1,)      CS-LSTM neighbours of row r, as above
``lane_nbr_row``        int64    (L,)          neighbour's row
``lane_nbr_cell``       int16    (L,)          its cell in the 13 x 3 lane grid (col * 13 + row)
======================  =======  ============  ==========================================================

Neighbour lists are filled for the rows that are a target of some sample and empty for every other row (the
neighbours of a vehicle at t do not depend on which ego it is a target for, so they are stored once per row).
``nbr_*`` exist with ``grid`` "pip" or "both", ``lane_nbr_*`` with "lane" or "both". The ego's cell in a target's
grid is the cell of the ego's row among that target row's neighbours (found by the loader, not stored).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "ROW_COLUMNS", "ARRAYS", "SPLITS", "GRIDS", "PIP_ARRAYS",
           "LANE_ARRAYS", "MANIFEST", "array_names", "read_manifest", "open_arrays"]

FORMAT_NAME = "pip_native-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
SPLITS = ("train", "val", "test")
GRIDS = ("pip", "lane", "both")

#: row table columns: name -> dtype
ROW_COLUMNS = {
    "road": np.int32, "track": np.int64, "vehicle": np.int64, "frame": np.int64,
    "lat": np.float64, "lon": np.float64, "lane": np.int32, "length": np.float32, "width": np.float32,
    "cls": np.int8, "speed": np.float32, "before": np.int32, "after": np.int32,
}

#: every array: name -> dtype
ARRAYS = {f"row_{k}": np.dtype(v) for k, v in ROW_COLUMNS.items()}
ARRAYS.update({
    "sample_row": np.dtype(np.int64), "sample_split": np.dtype(np.int8),
    "target_offsets": np.dtype(np.int64), "target_row": np.dtype(np.int64), "target_cell": np.dtype(np.int16),
    "target_lat": np.dtype(np.int8), "target_lon": np.dtype(np.int8),
})
PIP_ARRAYS = {"nbr_offsets": np.dtype(np.int64),
              "nbr_row": np.dtype(np.int64), "nbr_cell": np.dtype(np.int16)}
LANE_ARRAYS = {"lane_nbr_offsets": np.dtype(np.int64), "lane_nbr_row": np.dtype(np.int64),
               "lane_nbr_cell": np.dtype(np.int16)}


def array_names(grid: str) -> dict:
    """name -> dtype of the arrays a dataset written with ``grid`` holds."""
    if grid not in GRIDS:
        raise ValueError(f"`grid` must be one of {GRIDS}; got {grid!r}")
    out = dict(ARRAYS)
    if grid in ("pip", "both"):
        out.update(PIP_ARRAYS)
    if grid in ("lane", "both"):
        out.update(LANE_ARRAYS)
    return out


def read_manifest(path) -> dict:
    """The manifest of the dataset directory ``path``; FileNotFoundError / ValueError naming what is wrong."""
    path = Path(os.fspath(path))
    if not path.is_dir():
        raise FileNotFoundError(2, "no such dataset directory", str(path))
    mpath = path / MANIFEST
    if not mpath.is_file():
        raise ValueError(f"{path} is not a pip_native dataset: it has no {MANIFEST}")
    try:
        manifest = json.loads(mpath.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{mpath} cannot be read as JSON: {exc}") from None
    if manifest.get("format") != FORMAT_NAME:
        raise ValueError(f"{mpath} is not a pip_native dataset manifest (format {manifest.get('format')!r})")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path} has dataset format version {manifest.get('format_version')}; this pip_native "
                         f"reads version {FORMAT_VERSION}: preprocess the data again")
    return manifest


def open_arrays(path, manifest: "dict | None" = None, mmap: bool = True) -> dict:
    """name -> array (memory-mapped read-only by default) of every array the manifest lists, checked against it."""
    path = Path(os.fspath(path))
    manifest = read_manifest(path) if manifest is None else manifest
    out = {}
    for name, spec in manifest["arrays"].items():
        f = path / f"{name}.npy"
        if not f.is_file():
            raise ValueError(f"{path} is incomplete: {f.name} is missing")
        a = np.load(f, mmap_mode="r" if mmap else None, allow_pickle=False)
        if str(a.dtype) != spec["dtype"] or list(a.shape) != list(spec["shape"]):
            raise ValueError(f"{f} holds {a.dtype} {a.shape}; the manifest says {spec['dtype']} "
                             f"{tuple(spec['shape'])}")
        out[name] = a
    return out
