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

Opening a directory (:func:`read_manifest`, :func:`open_arrays`, ``PiPDataset``) validates it, so that a damaged or
hand-edited dataset gives a :class:`DatasetError` (a ValueError) naming the file and the field at open time
instead of an IndexError or a silent wrong batch later: the manifest's fields and their types, the arrays it lists
(exactly those of its grid), every ``.npy`` header (dtype, one dimension, the length the manifest says, the file
size the header implies: a truncated file is caught before it is mapped), the lengths of the arrays against each
other, and their contents: CSR offsets start at 0, never decrease and end at the length of their entries; every
row index lies in the row table, every cell in its grid, every split and maneuver code is one of its values; the
rows a sample and a target read (15 steps back, 25 ahead) lie within their track and the table; positions are
finite; the per-split counts of the manifest match the arrays. All of it is vectorised NumPy over the maps, O(size
of the dataset), in blocks of bounded memory. The manifest's ``spec`` field is the protocol spec the dataset was
made with (:mod:`pip_native.spec`, :func:`manifest_spec`): a dataset made with another spec than this pip_native's
is refused when opened; one without the field (made before specs were recorded) has the default spec.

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

from ..errors import DatasetError
from ..spec import SPEC, Spec, spec_from_dict

__all__ = [
    "DatasetError",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "ROW_COLUMNS",
    "ARRAYS",
    "SPLITS",
    "GRIDS",
    "PIP_ARRAYS",
    "LANE_ARRAYS",
    "MANIFEST",
    "array_names",
    "read_manifest",
    "manifest_spec",
    "open_arrays",
    "validate_arrays",
]

FORMAT_NAME = "pip_native-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
SPLITS = ("train", "val", "test")
GRIDS = ("pip", "lane", "both")

#: steps of history and future every sample's ego row has, and of history every target row has (15, 25, 15)
SAMPLE_HISTORY, SAMPLE_FUTURE, TARGET_HISTORY = SPEC.history_back, SPEC.future_steps, SPEC.history_back
#: largest manifest accepted [bytes]: a manifest lists parameters, sources and roads, a few kB to a few MB
MAX_MANIFEST_BYTES = 64 << 20
_BLOCK = 1 << 22  #: entries per block of the content checks (bounds their temporary memory)


#: row table columns: name -> dtype
ROW_COLUMNS = {
    "road": np.int32,
    "track": np.int64,
    "vehicle": np.int64,
    "frame": np.int64,
    "lat": np.float64,
    "lon": np.float64,
    "lane": np.int32,
    "length": np.float32,
    "width": np.float32,
    "cls": np.int8,
    "speed": np.float32,
    "before": np.int32,
    "after": np.int32,
}

#: every array: name -> dtype
ARRAYS = {f"row_{k}": np.dtype(v) for k, v in ROW_COLUMNS.items()}
ARRAYS.update(
    {
        "sample_row": np.dtype(np.int64),
        "sample_split": np.dtype(np.int8),
        "target_offsets": np.dtype(np.int64),
        "target_row": np.dtype(np.int64),
        "target_cell": np.dtype(np.int16),
        "target_lat": np.dtype(np.int8),
        "target_lon": np.dtype(np.int8),
    }
)
PIP_ARRAYS = {"nbr_offsets": np.dtype(np.int64), "nbr_row": np.dtype(np.int64), "nbr_cell": np.dtype(np.int16)}
LANE_ARRAYS = {
    "lane_nbr_offsets": np.dtype(np.int64),
    "lane_nbr_row": np.dtype(np.int64),
    "lane_nbr_cell": np.dtype(np.int16),
}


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
    """The manifest of the dataset directory ``path``, its fields checked (see the module documentation);
    FileNotFoundError, or :class:`DatasetError` (a ValueError) naming the file and the field that is wrong."""
    path = Path(os.fspath(path))
    if not path.is_dir():
        raise FileNotFoundError(2, "no such dataset directory", str(path))
    mpath = path / MANIFEST
    if not mpath.is_file():
        raise DatasetError(f"{path} is not a pip_native dataset: it has no {MANIFEST}")
    try:
        size = mpath.stat().st_size
        if size > MAX_MANIFEST_BYTES:
            raise DatasetError(f"{mpath} is {size} bytes; a dataset manifest is at most {MAX_MANIFEST_BYTES}")
        manifest = json.loads(mpath.read_bytes())
    except (OSError, ValueError, RecursionError) as exc:
        if isinstance(exc, DatasetError):
            raise
        raise DatasetError(f"{mpath} cannot be read as JSON: {exc}") from None
    _check_manifest(mpath, manifest)
    try:
        SPEC.check_same(manifest_spec(manifest, mpath), f"the dataset {path}")
    except DatasetError:
        raise
    except ValueError as exc:
        raise DatasetError(
            f"{exc}; this pip_native implements {_spec_summary(SPEC)}: preprocess the data again"
        ) from None
    return manifest


def manifest_spec(manifest: dict, where="the dataset manifest") -> Spec:
    """The protocol spec a dataset was made with: its manifest's ``spec`` field, every value checked (a
    :class:`DatasetError` naming ``where``); a manifest without one (written before specs were recorded) is taken
    as made with the default :data:`~pip_native.spec.SPEC`."""
    if "spec" not in manifest:
        return SPEC
    try:
        return spec_from_dict(manifest["spec"], f"{where}: field 'spec'")
    except ValueError as exc:
        raise DatasetError(str(exc)) from None


def _spec_summary(spec: Spec) -> str:
    p, q = spec.pip_grid, spec.lane_grid
    return (
        f"dt {spec.dt:g} s, {spec.history_steps} history and {spec.future_steps} future steps, a "
        f"{p.n_lon} x {p.n_lat} PiP grid and a {q.n_lon} x {q.n_lat} lane grid"
    )


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _get(mpath, obj: dict, key: str, kind, where: str):
    """obj[key], of type ``kind``; DatasetError naming the field (``where``) when it is missing or of another type."""
    if key not in obj:
        raise DatasetError(f"{mpath}: field {where!r} is missing")
    v = obj[key]
    ok = _is_int(v) if kind is int else isinstance(v, kind)
    if not ok:
        want = {int: "an integer", str: "a string", dict: "an object", list: "a list"}[kind]
        raise DatasetError(f"{mpath}: field {where!r} must be {want}; it is {type(v).__name__} {_short(v)}")
    return v


def _short(v) -> str:
    text = json.dumps(v) if isinstance(v, (dict, list, str, int, float, bool, type(None))) else repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_manifest(mpath: Path, m) -> None:
    if not isinstance(m, dict):
        raise DatasetError(
            f"{mpath} is not a pip_native dataset manifest: it holds a JSON {type(m).__name__}, not an object"
        )
    if m.get("format") != FORMAT_NAME:
        raise DatasetError(f"{mpath} is not a pip_native dataset manifest (format {_short(m.get('format'))})")
    version = m.get("format_version")
    if not _is_int(version) or version != FORMAT_VERSION:
        raise DatasetError(
            f"{mpath.parent} has dataset format version {_short(version)}; this pip_native reads "
            f"version {FORMAT_VERSION}: preprocess the data again"
        )
    params = _get(mpath, m, "parameters", dict, "parameters")
    grid = _get(mpath, params, "grid", str, "parameters.grid")
    if grid not in GRIDS:
        raise DatasetError(f"{mpath}: field 'parameters.grid' must be one of {GRIDS}; it is {_short(grid)}")
    roads = _get(mpath, m, "roads", list, "roads")
    for i, r in enumerate(roads):
        if not isinstance(r, dict):
            raise DatasetError(f"{mpath}: field 'roads[{i}]' must be an object; it is {type(r).__name__}")
        _get(mpath, r, "name", str, f"roads[{i}].name")
    counts = _get(mpath, m, "counts", dict, "counts")
    for kind in ("samples", "targets"):
        c = _get(mpath, counts, kind, dict, f"counts.{kind}")
        for split in SPLITS + ("all",):
            if _get(mpath, c, split, int, f"counts.{kind}.{split}") < 0:
                raise DatasetError(f"{mpath}: field 'counts.{kind}.{split}' is negative")
        if sum(c[s] for s in SPLITS) != c["all"]:
            raise DatasetError(
                f"{mpath}: field 'counts.{kind}': train + val + test "
                f"({sum(c[s] for s in SPLITS)}) differs from all ({c['all']})"
            )
    arrays = _get(mpath, m, "arrays", dict, "arrays")
    want = array_names(grid)
    missing = [k for k in want if k not in arrays]
    extra = [k for k in arrays if k not in want]
    if missing or extra:
        raise DatasetError(
            f"{mpath}: field 'arrays' "
            + "; ".join(
                ([f"lacks {', '.join(missing)}"] if missing else [])
                + ([f"lists {', '.join(map(_short, extra))}, not arrays of a grid {grid!r} dataset"] if extra else [])
            )
        )
    for name, dtype in want.items():
        spec = _get(mpath, arrays, name, dict, f"arrays.{name}")
        d = _get(mpath, spec, "dtype", str, f"arrays.{name}.dtype")
        if d != str(dtype):
            raise DatasetError(f"{mpath}: field 'arrays.{name}.dtype' is {d!r}; the format stores {name} as {dtype}")
        shape = _get(mpath, spec, "shape", list, f"arrays.{name}.shape")
        if len(shape) != 1 or not _is_int(shape[0]) or shape[0] < 0:
            raise DatasetError(
                f"{mpath}: field 'arrays.{name}.shape' must be [length] with a whole length >= 0; it is {_short(shape)}"
            )
    n = {k: arrays[k]["shape"][0] for k in want}
    R, S, T = n["row_road"], n["sample_row"], n["target_row"]
    same = {f"row_{c}": R for c in ROW_COLUMNS}
    same.update(sample_split=S, target_offsets=S + 1, target_cell=T, target_lat=T, target_lon=T)
    for prefix in ("nbr", "lane_nbr"):
        if f"{prefix}_row" in want:
            same.update({f"{prefix}_offsets": R + 1, f"{prefix}_cell": n[f"{prefix}_row"]})
    for k, length in same.items():
        if n[k] != length:
            raise DatasetError(
                f"{mpath}: field 'arrays.{k}.shape' is [{n[k]}]; with {R} rows, {S} samples and {T} "
                f"targets it must be [{length}]"
            )
    for kind, total in (("samples", S), ("targets", T)):
        if counts[kind]["all"] != total:
            raise DatasetError(f"{mpath}: field 'counts.{kind}.all' is {counts[kind]['all']}; the arrays hold {total}")


def _npy_header(f: Path):
    """(shape, dtype, data offset) of a .npy file, read without loading it; DatasetError if it is not one."""
    try:
        with open(f, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
            else:
                raise ValueError(f"unsupported .npy format version {version}")
            return shape, dtype, fh.tell()
    except (OSError, ValueError, SyntaxError, EOFError) as exc:
        raise DatasetError(f"{f} is not a readable .npy array: {exc}") from None


def open_arrays(path, manifest: "dict | None" = None, mmap: bool = True, validate: bool = True) -> dict:
    """name -> array (memory-mapped read-only by default) of every array the manifest lists, each file's header
    checked against the manifest before it is mapped or read, and with ``validate`` their contents
    (:func:`validate_arrays`); :class:`DatasetError` naming the file and what is wrong."""
    path = Path(os.fspath(path))
    if manifest is None:
        manifest = read_manifest(path)
    else:
        _check_manifest(path / MANIFEST, manifest)
    out = {}
    for name, spec in manifest["arrays"].items():
        f = path / f"{name}.npy"
        if not f.is_file():
            raise DatasetError(f"{path} is incomplete: {f.name} is missing")
        shape, dtype, offset = _npy_header(f)
        want = (spec["shape"][0],)
        if dtype != np.dtype(spec["dtype"]) or tuple(shape) != want:
            raise DatasetError(f"{f} holds {dtype} {tuple(shape)}; the manifest says {spec['dtype']} {want}")
        size = f.stat().st_size
        need = offset + want[0] * dtype.itemsize
        if size != need:
            raise DatasetError(
                f"{f} is {size} bytes; its header ({dtype} {want}) needs {need}: "
                f"{'truncated' if size < need else 'trailing bytes'}"
            )
        try:  # the header is read already: map (or read) the data behind it
            if mmap and want[0]:
                a = np.memmap(f, dtype=dtype, mode="r", offset=offset, shape=want)
            else:
                a = np.fromfile(f, dtype=dtype, count=want[0], offset=offset)
        except (OSError, ValueError, EOFError) as exc:
            raise DatasetError(f"{f} cannot be read: {exc}") from None
        if a.shape != want:
            raise DatasetError(f"{f} holds {a.shape[0]} entries; its header and the manifest say {want[0]}")
        out[name] = a
    if validate:
        validate_arrays(path, manifest, out)
    return out


def _blocks(n: int):
    for lo in range(0, n, _BLOCK):
        yield lo, min(n, lo + _BLOCK)


def _where(a: np.ndarray, bad_of_block) -> "int | None":
    """The first index where ``bad_of_block(lo, hi)`` (a boolean array over a[lo:hi]) is True, else None."""
    for lo, hi in _blocks(a.shape[0]):
        bad = bad_of_block(lo, hi)
        if bad.any():
            return lo + int(np.argmax(bad))
    return None


def validate_arrays(path, manifest: dict, arrays: dict) -> None:
    """The contents of a dataset's arrays (see the module documentation); :class:`DatasetError` naming the file,
    the first offending entry and its value."""
    path = Path(os.fspath(path))
    a = arrays
    R, S, T = a["row_road"].shape[0], a["sample_row"].shape[0], a["target_row"].shape[0]

    def fail(name, i, problem):
        raise DatasetError(f"{path / (name + '.npy')}: entry {i} {problem}")

    def in_range(name, lo, hi, what):
        """every entry of a[name] in [lo, hi) (min and max: one pass each)"""
        v = a[name]
        if v.shape[0] and (int(v.min()) < lo or int(v.max()) >= hi):
            i = _where(v, lambda b0, b1: (v[b0:b1] < lo) | (v[b0:b1] >= hi))
            fail(name, i, f"is {v[i]}; {what} lie in [{lo}, {hi})")

    def offsets(name, n_entries, over):
        off = a[name]
        if int(off[0]) != 0 or int(off[-1]) != n_entries:
            i = 0 if int(off[0]) != 0 else off.shape[0] - 1
            fail(name, i, f"is {off[i]}; the offsets over the {over} run from 0 to the {n_entries} entries")
        i = _where(off[:-1], lambda b0, b1: off[b0 + 1 : b1 + 1] < off[b0:b1])
        if i is not None:
            fail(name, i + 1, f"is {off[i + 1]}, less than the entry before it ({off[i]}): offsets never decrease")

    n_roads = len(manifest["roads"])
    in_range("row_road", 0, n_roads, f"road indices of the manifest's {n_roads} roads")
    for name in ("row_before", "row_after"):
        in_range(name, 0, R, "steps within a track of the table")
    track, before, after = a["row_track"], a["row_before"], a["row_after"]
    i = _where(track[:-1], lambda b0, b1: track[b0 + 1 : b1 + 1] < track[b0:b1])
    if i is not None:
        fail(
            "row_track",
            i + 1,
            f"is {track[i + 1]}, less than the row before it ({track[i]}): track ids increase with the row",
        )
    i = _where(before, lambda b0, b1: before[b0:b1] > np.arange(b0, b1))
    if i is not None:
        fail("row_before", i, f"is {before[i]}: the track would start before the first row of the table")
    i = _where(after, lambda b0, b1: after[b0:b1] > (R - 1) - np.arange(b0, b1))
    if i is not None:
        fail("row_after", i, f"is {after[i]}: the track would end after the last row ({R - 1}) of the table")
    for name in ("row_lat", "row_lon"):
        v = a[name]
        i = _where(v, lambda b0, b1, v=v: ~np.isfinite(v[b0:b1]))
        if i is not None:
            fail(name, i, f"is {v[i]}; positions are finite")

    in_range("sample_row", 0, R, f"rows of the {R}-row table")
    in_range("sample_split", 0, len(SPLITS), "split codes (0 train, 1 val, 2 test)")
    srow = a["sample_row"]
    i = _where(srow, lambda b0, b1: (before[srow[b0:b1]] < SAMPLE_HISTORY) | (after[srow[b0:b1]] < SAMPLE_FUTURE))
    if i is not None:
        fail(
            "sample_row",
            i,
            f"is row {srow[i]}, which has {before[srow[i]]} steps of history and "
            f"{after[srow[i]]} of future; a sample's ego has >= {SAMPLE_HISTORY} and "
            f">= {SAMPLE_FUTURE}",
        )
    offsets("target_offsets", T, f"{S} samples")
    in_range("target_row", 0, R, f"rows of the {R}-row table")
    trow = a["target_row"]
    i = _where(trow, lambda b0, b1: before[trow[b0:b1]] < TARGET_HISTORY)
    if i is not None:
        fail(
            "target_row",
            i,
            f"is row {trow[i]}, which has {before[trow[i]]} steps of history; a target has >= {TARGET_HISTORY}",
        )
    pg, lg = SPEC.pip_grid, SPEC.lane_grid
    pip_cells, lane_cells = pg.n_cells, lg.n_cells
    pip_name, lane_name = f"{pg.n_lon} x {pg.n_lat} PiP", f"{lg.n_lon} x {lg.n_lat} lane"
    in_range("target_cell", 0, pip_cells, f"cells of the {pip_name} grid")
    in_range("target_lat", 0, 3, "lateral maneuver codes (0 keep, 1 left, 2 right)")
    in_range("target_lon", 0, 2, "longitudinal maneuver codes (0 normal, 1 brake)")
    for prefix, cells, grid in (("nbr", pip_cells, pip_name), ("lane_nbr", lane_cells, lane_name)):
        if f"{prefix}_row" not in a:
            continue
        offsets(f"{prefix}_offsets", a[f"{prefix}_row"].shape[0], f"{R} rows")
        in_range(f"{prefix}_row", 0, R, f"rows of the {R}-row table")
        in_range(f"{prefix}_cell", 0, cells, f"cells of the {grid} grid")

    counts = manifest["counts"]
    per_sample = np.diff(a["target_offsets"])
    split = a["sample_split"]
    samples = np.bincount(split, minlength=len(SPLITS)) if S else np.zeros(len(SPLITS), np.int64)
    targets = np.bincount(split, weights=per_sample, minlength=len(SPLITS)) if S else samples
    for k, code in zip(SPLITS, range(len(SPLITS))):
        for kind, got in (("samples", int(samples[code])), ("targets", int(targets[code]))):
            if counts[kind][k] != got:
                raise DatasetError(
                    f"{path / MANIFEST}: field 'counts.{kind}.{k}' is {counts[kind][k]}; "
                    f"sample_split.npy and target_offsets.npy give {got}"
                )
