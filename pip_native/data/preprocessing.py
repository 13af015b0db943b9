"""Tracks -> a training-ready dataset directory (see :mod:`pip_native.data.format` for the layout).

Per road (roads run in parallel on a thread pool; the C++ kernels release the GIL):

1. resample every vehicle to 5 Hz (``resample_tracks``: lat, lon, length, width, speed interpolated; lane and
   class from the nearest sample; a gap over 0.5 s splits a vehicle into two tracks);
2. samples: every row with >= 15 steps of history and >= 25 of future (``sample_index``), every ``stride``-th frame;
3. targets of a sample: the rows at t in the ego-centric PiP grid (25 x 5 cells, ego excluded, centre cell empty,
   one vehicle per cell: the nearest) with >= 15 steps of history; a sample without target is dropped;
4. maneuver labels of every target row (``maneuver_labels``: lane id 4 s back and ahead, speed ratio 0.8);
5. neighbours of every target row: the rows at t in its own PiP grid (the ego among them) and, for CS-LSTM, in
   its 13 x 3 lane grid (stored once per row: they do not depend on the ego);
6. split by the ego's vehicle id per recording: id <= 0.7 max -> train, <= 0.8 max -> val, else test, max over the
   recording's vehicle ids. A recording is the road name without a trailing direction part (``/dir1``, ``/dir2``
   of highD, ``/eb`` ``/nb`` ``/wb`` ``/sb`` of the NGSIM arterials), so the directions of one recording, which
   share its vehicle numbering, share one split rule.

The roads' results are merged in road order (deterministic whatever the scheduling) into one row table with
global track ids, written into a temporary sibling directory and renamed into place at the end.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .. import _atomic
from .._hash import file_sha256
from ..io.checks import findings
from ..io.tables import refuse_duplicates
from ..io.tracks import Tracks
from ..spec import SPEC
from . import format as fmt

__all__ = ["preprocess", "recording_of", "split_of", "check_split", "PARAMETERS", "SPLIT"]

DT = SPEC.dt  #: resampled step [s] (5 Hz)
MAX_GAP = 0.5  #: a gap longer than this splits a vehicle's track [s]
HISTORY = SPEC.history_back  #: steps of history a sample's ego and every target need (3 s)
FUTURE = SPEC.future_steps  #: steps of future a sample's ego needs (5 s)
LATERAL_WINDOW = SPEC.lateral_window_steps  #: steps before and after t whose lane ids give the lateral maneuver
BRAKE_RATIO = SPEC.brake_ratio  #: brake when mean future speed < this x mean past speed
SPLIT = (70, 10, 20)  #: percent of each recording's id range: train, val, test (the protocol's 70/10/20)
VALUES = ("lat", "lon", "length", "width", "speed")
DISCRETE = ("lane", "cls")

#: the parameters that decide the content of a dataset, as written to the manifest
PARAMETERS = {
    "dt": DT,
    "max_gap": MAX_GAP,
    "history": HISTORY,
    "future": FUTURE,
    "min_target_history": HISTORY,
    "lateral_window": LATERAL_WINDOW,
    "brake_ratio": BRAKE_RATIO,
    "split_rule": "id <= train% of max -> train, <= (train + val)% -> val, else test; max per recording "
    "(road name without /dir1, /dir2, /eb, /nb, /wb, /sb)",
    "interpolated": list(VALUES),
    "nearest": list(DISCRETE),
    "targets": "ego-centric PiP grid, ego excluded, centre cell empty, one per cell (nearest)",
    "neighbours": "target-centric grids, ego included, centre cell empty, one per cell (nearest)",
}

_DIRECTION = re.compile(r"/(dir\d+|eb|nb|wb|sb)$")


def recording_of(road_name: str) -> str:
    """The recording a road belongs to: its name without a trailing direction part."""
    return _DIRECTION.sub("", road_name)


def check_split(split) -> tuple:
    """(train, val, test) whole percentages summing to 100."""
    try:
        parts = tuple(int(p) for p in split)
    except (TypeError, ValueError):
        raise ValueError(f"`split` must be three whole percentages (train, val, test); got {split!r}") from None
    if len(parts) != 3 or min(parts) < 0 or sum(parts) != 100 or any(float(a) != b for a, b in zip(split, parts)):
        raise ValueError(f"`split` must be three whole percentages >= 0 summing to 100; got {split!r}")
    return parts


def _ids(values, what: str) -> np.ndarray:
    """Whole numbers as int64, refused (never wrapped or truncated) when they are not integers or do not fit."""
    a = np.asarray(values)
    if a.size == 0:
        return a.astype(np.int64)
    if a.dtype.kind == "b" or a.dtype.kind not in "iuO":
        raise ValueError(f"{what} must be whole numbers (an integer array); got dtype {a.dtype}")
    if a.dtype.kind == "O":  # Python ints beyond int64 (or anything else)
        try:
            a = np.array(
                [
                    int(x) if isinstance(x, (int, np.integer)) and not isinstance(x, bool) else None
                    for x in a.reshape(-1)
                ],
                dtype=object,
            ).reshape(a.shape)
        except (TypeError, ValueError):
            raise ValueError(f"{what} must be whole numbers") from None
        flat = a.reshape(-1)
        if any(x is None for x in flat):
            raise ValueError(f"{what} must be whole numbers")
        big = [x for x in flat if not (np.iinfo(np.int64).min <= x <= np.iinfo(np.int64).max)]
        if big:
            raise ValueError(f"{what}: {big[0]} is outside the range of 64-bit integers")
        return a.astype(np.int64)
    if a.dtype.kind == "u" and int(a.max()) > np.iinfo(np.int64).max:
        raise ValueError(f"{what}: {int(a.max())} is outside the range of 64-bit integers")
    return a.astype(np.int64)


def _percent_of(max_id: np.ndarray, pct: int) -> np.ndarray:
    """floor(pct x max_id / 100) exactly, in int64 without overflow for any max_id >= 0 and 0 <= pct <= 100:
    (100 q + r) pct // 100 = q pct + r pct // 100 with q pct <= max_id and r pct < 10000."""
    q, r = np.divmod(max_id, 100)
    return q * pct + (r * pct) // 100


def split_of(vehicle, max_id, split=SPLIT) -> np.ndarray:
    """0 train, 1 val, 2 test: id <= train% of max -> train, <= (train + val)% -> val, else test. The default
    70/10/20 is the protocol's rule.

    Exact for every int64 id: for whole numbers, 100 id <= p max is id <= floor(p max / 100), and the floor is
    computed as (max // 100) p + (max % 100) p // 100, which cannot overflow (multiplying the ids by 100 would
    wrap above 9.2e16 and put everything into train). ``max_id`` is a whole number or an array broadcasting
    against ``vehicle``. A share of 0 % takes no id at all (not even id 0, although 0 <= 0 % of max), so that
    (0, 0, 100) makes test data only.

    Negative ids (and a negative ``max_id``) are refused with a ValueError rather than shifted by the minimum:
    the rule places an id within the recording's range 0 ... max (NGSIM and highD number vehicles from 1), where
    a negative id has no place (every one of them would go to train, and with a negative max the shares invert);
    shifting would silently change the split of every recording whose ids do not start at 0.
    """
    train, val, _ = check_split(split)
    vehicle = _ids(vehicle, "vehicle ids")
    max_id = _ids(max_id, "max_id")
    if vehicle.size and int(vehicle.min()) < 0:
        raise ValueError(
            f"vehicle id {int(vehicle.min())} is negative; the split rule (id <= {train}% of the "
            f"recording's largest id -> train ...) needs ids >= 0"
        )
    if max_id.size and int(max_id.min()) < 0:
        raise ValueError(f"max_id {int(max_id.min())} is negative; the split rule needs ids >= 0")
    try:
        shape = np.broadcast_shapes(vehicle.shape, max_id.shape)
    except ValueError:
        raise ValueError(
            f"`max_id` of shape {max_id.shape} does not broadcast against the {vehicle.shape} vehicle ids"
        ) from None
    out = np.full(shape, 2, dtype=np.int8)
    if val:  # a share of 0 % takes no id, not even id 0 (a 0/0/100 dataset is test data only)
        out[vehicle <= _percent_of(max_id, train + val)] = 1
    if train:
        out[vehicle <= _percent_of(max_id, train)] = 0
    return out


def _check_values(tracks: Tracks) -> None:
    """ValueError naming the road, its recording, the vehicle and the row for the first value that is impossible or
    does not fit the dtype the dataset stores it in (:func:`pip_native.io.checks.findings`: negative vehicle ids,
    lane ids beyond int32, positions beyond 1e6 m, sizes not in (0, 100] m...). Runs on every table, whether a
    reader made it or not; the readers check the same rules first, naming the file and line, and warn about the
    implausible values that are used as given."""
    for f in findings(tracks.columns, warn=False):
        i = int(f.rows[0])
        name = tracks.road_names[int(tracks.road[i])]
        raise ValueError(
            f"tracks table, road {name!r} (recording {recording_of(name)!r}), vehicle "
            f"{int(tracks.vehicle[i])}, row {i} ({f.rows.shape[0]} such row"
            f"{'s' if f.rows.shape[0] > 1 else ''}): {f.problem}"
        )


def _kernels(backend: str):
    if backend == "cpp":
        from .. import kernels

        return kernels
    if backend == "numpy":
        from .. import reference

        return reference
    raise ValueError(f"`backend` must be 'cpp' or 'numpy'; got {backend!r}")


def _grid_spec(kind: str) -> dict:
    g = SPEC.grid(kind)
    spec = {"n_lon": g.n_lon, "n_lat": g.n_lat, "cell_lon": g.cell_lon}
    if kind == "pip":
        spec["cell_lat"] = g.cell_lat
    else:
        spec["column"] = "lane difference + 1"
    return spec


# ----------------------------------------------------------------------------------------------------- one road


def _offsets_over_rows(n_rows: int, centres: np.ndarray, query: np.ndarray) -> np.ndarray:
    """CSR offsets (n_rows + 1,) over the rows from a placement whose entries are ordered by query."""
    per_row = np.zeros(n_rows, dtype=np.int64)
    per_row[centres] = np.bincount(query, minlength=centres.shape[0])
    off = np.empty(n_rows + 1, dtype=np.int64)
    off[0] = 0
    np.cumsum(per_row, out=off[1:])
    return off


def _is_sorted(t: Tracks) -> bool:
    """Sorted by (road, vehicle, time)? (One pass; :meth:`Tracks.sorted` would sort to find out.)"""
    if len(t) < 2:
        return True
    dr, dv, dt = np.diff(t.road), np.diff(t.vehicle), np.diff(t.time)
    return bool(np.all((dr > 0) | ((dr == 0) & ((dv > 0) | ((dv == 0) & (dt >= 0))))))


def _process_road(
    K, cols: dict, stride: int, grid: str, inner: "ThreadPoolExecutor | None", tick: Callable[[], None]
) -> dict:
    """Everything of one road, rows local to the road; see the module documentation."""
    values = np.column_stack([cols[k] for k in VALUES]) if cols["vehicle"].size else np.zeros((0, len(VALUES)))
    discrete = (
        np.column_stack([cols[k] for k in DISCRETE])
        if cols["vehicle"].size
        else np.zeros((0, len(DISCRETE)), dtype=np.int64)
    )
    res = K.resample_tracks(cols["vehicle"], cols["time"], values, discrete, dt=DT, max_gap=MAX_GAP)
    del values, discrete
    track, frame = res.track, res.frame
    lat = np.ascontiguousarray(res.values[:, 0])
    lon = np.ascontiguousarray(res.values[:, 1])
    lane = np.ascontiguousarray(res.discrete[:, 0])
    n = track.shape[0]
    out = {
        "n_rows": n,
        "n_tracks": int(track[-1]) + 1 if n else 0,
        "vehicle": res.vehicle,
        "track": track,
        "frame": frame,
        "lat": lat,
        "lon": lon,
        "lane": lane,
        "cls": res.discrete[:, 1],
        "length": res.values[:, 2],
        "width": res.values[:, 3],
        "speed": res.values[:, 4],
    }
    tick()

    before, after = K.track_extent(track, frame)
    out["before"], out["after"] = before, after
    egos = K.sample_index(track, frame, HISTORY, FUTURE, stride)
    pl = K.place_on_grid(frame, lat, lon, egos, kind="pip")
    keep = before[pl.other] >= HISTORY
    query, trow, tcell = pl.query[keep], pl.other[keep], pl.cell[keep]
    del pl, keep
    counts = np.bincount(query, minlength=egos.shape[0])
    has = counts > 0
    samples = egos[has]
    t_off = np.zeros(samples.shape[0] + 1, dtype=np.int64)
    np.cumsum(counts[has], out=t_off[1:])
    del counts, has, query
    out.update(sample_row=samples, target_offsets=t_off, target_row=trow, target_cell=tcell)
    tick()

    is_target = np.zeros(n, dtype=bool)
    is_target[trow] = True
    centres = np.flatnonzero(is_target)
    del is_target
    pos = np.full(n, -1, dtype=np.int64)
    pos[centres] = np.arange(centres.shape[0])

    def labels():
        lab = K.maneuver_labels(track, frame, lane, lon, centres, LATERAL_WINDOW, HISTORY, FUTURE, BRAKE_RATIO)
        return lab.lateral[pos[trow]], lab.longitudinal[pos[trow]]

    def pip_grid():
        nb = K.place_on_grid(frame, lat, lon, centres, kind="pip")
        return _offsets_over_rows(n, centres, nb.query), nb.other, nb.cell

    def lane_grid():
        nb = K.place_on_grid(frame, lat, lon, centres, lane=lane, kind="lane")
        return _offsets_over_rows(n, centres, nb.query), nb.other, nb.cell

    jobs = {"labels": labels}
    if grid in ("pip", "both"):
        jobs["pip"] = pip_grid
    if grid in ("lane", "both"):
        jobs["lane"] = lane_grid
    if inner is not None and len(jobs) > 1:
        futures = {k: inner.submit(f) for k, f in jobs.items()}
        done = {k: f.result() for k, f in futures.items()}
    else:
        done = {k: f() for k, f in jobs.items()}
    out["target_lat"], out["target_lon"] = done["labels"]
    if "pip" in done:
        out["nbr_offsets"], out["nbr_row"], out["nbr_cell"] = done["pip"]
    if "lane" in done:
        out["lane_nbr_offsets"], out["lane_nbr_row"], out["lane_nbr_cell"] = done["lane"]
    tick()
    return out


# ------------------------------------------------------------------------------------------------------ writing


def _source(path: str) -> dict:
    """A source file as the manifest records it: path, name, size, sha256."""
    p = Path(path)
    return {"path": str(p.resolve()), "name": p.name, "size": p.stat().st_size, "sha256": file_sha256(p)}


def _write_concat(tmp: Path, name: str, dtype, pieces: Sequence[Callable[[], np.ndarray]], total: int) -> list:
    """Writes ``name``.npy of ``total`` entries from the pieces (each a callable giving one road's part), without
    holding the concatenation in memory. Ordinary buffered writes, then fsync (no memory map: a full disk under a
    mapped sparse file is a SIGBUS; here it is an OSError)."""
    path = tmp / f"{name}.npy"
    dtype = np.dtype(dtype)
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(
            f, {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": (int(total),)}
        )
        at = 0
        if total:
            for piece in pieces:
                a = np.ascontiguousarray(piece(), dtype=dtype)
                f.write(memoryview(a).cast("B"))
                at += a.shape[0]
        if at != total:
            raise AssertionError(f"{name}: wrote {at} entries, expected {total}")
        f.flush()
        os.fsync(f.fileno())
    return [total]


def _is_dataset_dir(p: Path) -> bool:
    try:
        m = json.loads((p / fmt.MANIFEST).read_text()) if (p / fmt.MANIFEST).is_file() else None
        return isinstance(m, dict) and m.get("format") == fmt.FORMAT_NAME
    except (OSError, ValueError):
        return False


def _dataset_files(p: Path) -> "set | None":
    """The names of the files the dataset in ``p`` wrote (its manifest and the arrays it lists), or None when
    ``p`` holds no readable pip_native manifest."""
    try:
        manifest = json.loads((p / fmt.MANIFEST).read_text())
        if not isinstance(manifest, dict) or manifest.get("format") != fmt.FORMAT_NAME:
            return None
        names = {f"{k}.npy" for k in manifest.get("arrays", {}) if isinstance(k, str) and "/" not in k}
    except (OSError, ValueError, AttributeError, TypeError):
        return None
    return names | {fmt.MANIFEST}


def _foreign_files(out: Path) -> list:
    """The entries of the directory ``out`` that its dataset did not write (all of them without a manifest)."""
    ours = _dataset_files(out) or set()
    return sorted(p.name for p in out.iterdir() if p.name not in ours or not p.is_file() or p.is_symlink())


def _check_target(out: Path, overwrite: bool) -> None:
    if out.exists() or out.is_symlink():
        if not overwrite:
            raise FileExistsError(17, "the output exists (pass overwrite=True / --overwrite to replace it)", str(out))
        if not out.is_dir() or out.is_symlink():
            raise FileExistsError(17, "the output exists and is not a dataset directory; not replacing it", str(out))
        foreign = _foreign_files(out)
        if foreign and not _is_dataset_dir(out):
            raise FileExistsError(
                17, "the output is a non-empty directory that is not a pip_native dataset; not replacing it", str(out)
            )
        if foreign:
            shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
            raise FileExistsError(
                17,
                f"the output dataset directory also holds files it did not write ({shown}); "
                f"not replacing it (move them away first)",
                str(out),
            )
    else:
        _atomic.check_writable_dir(out, "the output")


def _remove_dataset(old: Path) -> None:
    """Deletes what a dataset wrote (the files its manifest lists and the manifest), then the directory if that
    left it empty; anything else stays (and so does the directory)."""
    for name in sorted((_dataset_files(old) or set()) - {fmt.MANIFEST}) + [fmt.MANIFEST]:
        try:
            (old / name).unlink()
        except FileNotFoundError:
            pass
    try:
        old.rmdir()
    except OSError:
        pass


# -------------------------------------------------------------------------------------------------------- driver


def preprocess(
    tracks: Tracks,
    out_dir,
    *,
    grid: str = "both",
    workers: "int | None" = None,
    stride: int = 1,
    backend: str = "cpp",
    sources: "Sequence | None" = None,
    overwrite: bool = False,
    progress: "bool | None" = None,
    split=SPLIT,
) -> dict:
    """Preprocess ``tracks`` into the dataset directory ``out_dir`` and return its manifest.

    Parameters
    ----------
    tracks
        The table a reader returned (any number of roads); it is sorted here if it is not.
    out_dir
        The dataset directory to write. It must not exist, unless ``overwrite`` (then it must be an empty
        directory or a pip_native dataset holding only the files its manifest lists; it is replaced only once
        the new one is complete, and only those files are deleted). What a killed run left beside it (a
        temporary directory of a dead process) is removed first.
    grid
        Neighbour grids to write: "pip" (25 x 5 by position, for PiP), "lane" (13 x 3 by lane, for CS-LSTM) or
        "both".
    workers
        Threads (default: one per core, at most one per road plus the inner grid jobs). The result does not
        depend on it.
    stride
        Keep only samples whose 5 Hz frame is a multiple of ``stride`` (1 = every 0.2 s).
    split
        Percentages (train, val, test) of each recording's vehicle-id range, 70/10/20 by default; e.g.
        (0, 0, 100) for a dataset that is only test data (a held-out simulation seed).
    backend
        "cpp" (the kernels) or "numpy" (their NumPy twins: slow; for parity tests and benchmarks).
    sources
        Files to record (size and sha256) in the manifest; default ``tracks.sources``.
    progress
        Show a tqdm bar (default: when stderr is a terminal).

    Raises
    ------
    ValueError
        Bad parameters, no sample at all (the tracks are too short or no vehicle has a neighbour), an impossible
        value in ``tracks`` (a negative vehicle id, a lane id beyond int32, a position beyond 1e6 m, a size not in
        (0, 100] m: see :func:`_check_values`), or a source file given twice (the same path or the same content:
        :class:`~pip_native.io.FormatError`).
    FileExistsError
        ``out_dir`` exists and ``overwrite`` is false (or it is not a dataset directory, or holds other files).
    OSError
        The output cannot be written: a part of its path is a regular file, a read-only file system, no space
        left (ENOSPC / EFBIG); the message names the path, no temporary is left, a previous dataset is intact.
    """
    if not isinstance(tracks, Tracks):
        raise TypeError(f"`tracks` must be a pip_native.io.Tracks table; got {type(tracks).__name__}")
    if grid not in fmt.GRIDS:
        raise ValueError(f"`grid` must be one of {fmt.GRIDS}; got {grid!r}")
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise ValueError(f"`stride` must be a positive integer; got {stride!r}")
    stride = int(stride)
    split_pct = check_split(split)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1):
        raise ValueError(f"`workers` must be a positive integer or None; got {workers!r}")
    K = _kernels(backend)
    if len(tracks) == 0:
        raise ValueError("no samples: the tracks table is empty")
    out = Path(os.fspath(out_dir))
    _atomic.clean_stale(out.parent, out.name, remove_old=_remove_dataset)  # what a killed run left
    _check_target(out, overwrite)
    if not _is_sorted(tracks):
        tracks = tracks.sorted()
    src = list(tracks.sources if sources is None else sources)
    for s in src:
        if not Path(os.fspath(s)).is_file():
            raise FileNotFoundError(2, "no such source file", str(s))
    refuse_duplicates(src)
    _check_values(tracks)

    n_roads = len(tracks.road_names)
    bounds = np.searchsorted(tracks.road, np.arange(n_roads + 1))
    roads = [r for r in range(n_roads) if bounds[r + 1] > bounds[r]]
    workers = int(workers) if workers is not None else max(1, min(os.cpu_count() or 1, 8))
    show = sys.stderr.isatty() if progress is None else bool(progress)
    from tqdm.auto import tqdm

    bar = tqdm(total=3 * len(roads) + 1, desc="preprocess", unit="step", disable=not show, leave=False)
    lock = threading.Lock()

    def tick():
        with lock:
            bar.update(1)

    def road_cols(r):
        lo, hi = int(bounds[r]), int(bounds[r + 1])
        return {k: getattr(tracks, k)[lo:hi] for k in ("vehicle", "time", "lane", "cls") + VALUES}

    outer = ThreadPoolExecutor(max_workers=min(workers, max(1, len(roads)) + 1), thread_name_prefix="pip-preprocess")
    inner = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="pip-grid") if workers > 1 else None
    try:
        hashes = outer.submit(lambda: [_source(os.fspath(s)) for s in src])
        futures = [outer.submit(_process_road, K, road_cols(r), stride, grid, inner, tick) for r in roads]
        results = [f.result() for f in futures]
        source_info = hashes.result()
    finally:
        outer.shutdown(wait=True, cancel_futures=True)
        if inner is not None:
            inner.shutdown(wait=True, cancel_futures=True)

    # split by the ego's vehicle id, per recording
    recs = {}
    for r in roads:
        lo, hi = int(bounds[r]), int(bounds[r + 1])
        rec = recording_of(tracks.road_names[r])
        recs[rec] = max(recs.get(rec, np.iinfo(np.int64).min), int(tracks.vehicle[lo:hi].max()))
    for r, res in zip(roads, results):
        max_id = recs[recording_of(tracks.road_names[r])]
        res["sample_split"] = split_of(res["vehicle"][res["sample_row"]], max_id, split_pct)
        res["target_split"] = np.repeat(res["sample_split"], np.diff(res["target_offsets"]))

    n_samples = sum(res["sample_row"].shape[0] for res in results)
    if n_samples == 0:
        bar.close()
        raise ValueError(
            "no samples: no vehicle has 3 s of history and 5 s of future with another vehicle "
            "(with 3 s of history) inside its 25 x 5 grid; are the tracks at least 8 s long and "
            "is there traffic around them?"
        )

    try:
        _atomic.ensure_dir(out.parent, "the output's parent directory")
        _atomic.clean_stale(out.parent, out.name, remove_old=_remove_dataset)
        tmp = _atomic.make_temp_dir(out.parent, out.name, "the dataset")
    except OSError:
        bar.close()
        raise
    try:
        try:
            manifest = _write(
                tmp, tracks, roads, bounds, results, grid, stride, backend, workers, source_info, split_pct
            )
        except OSError as exc:
            raise _atomic.write_error(exc, "the dataset", out) from None
        tick()
        _check_target(out, overwrite)
        if out.exists():
            old = _atomic.old_name(out.parent, out.name)
            os.rename(out, old)
            try:
                os.rename(tmp, out)
            except BaseException:
                os.rename(old, out)
                raise
            _atomic.fsync_dir(out.parent)
            _remove_dataset(old)
        else:
            os.rename(tmp, out)
            _atomic.fsync_dir(out.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        bar.close()
    return manifest


def _write(
    tmp: Path, tracks: Tracks, roads, bounds, results, grid, stride, backend, workers, source_info, split_pct
) -> dict:
    names = fmt.array_names(grid)
    row_base = np.cumsum([0] + [r["n_rows"] for r in results])
    track_base = np.cumsum([0] + [r["n_tracks"] for r in results])
    shapes = {}
    jobs = []

    def write(name, pieces, total):
        shapes[name] = [int(total)]
        jobs.append((name, pieces, total))

    n_rows = int(row_base[-1])
    # the row table
    for col in fmt.ROW_COLUMNS:
        if col == "road":
            pieces = [lambda r=r, res=res: np.full(res["n_rows"], r, dtype=np.int32) for r, res in zip(roads, results)]
        elif col == "track":
            pieces = [lambda i=i, res=res: res["track"] + track_base[i] for i, res in enumerate(results)]
        else:
            pieces = [lambda res=res, col=col: res[col] for res in results]
        write(f"row_{col}", pieces, n_rows)

    def shifted(key, base):
        return [lambda i=i, res=res: res[key] + base[i] for i, res in enumerate(results)]

    def plain(key):
        return [lambda res=res: res[key] for res in results]

    def csr(key, entry_base, n_last):
        """(n + 1,) offsets from the roads' local offsets."""
        ps = [lambda i=i, res=res: res[key][:-1] + entry_base[i] for i, res in enumerate(results)]
        ps.append(lambda: np.array([n_last], dtype=np.int64))
        return ps

    sample_base = np.cumsum([0] + [r["sample_row"].shape[0] for r in results])
    target_base = np.cumsum([0] + [r["target_row"].shape[0] for r in results])
    n_s, n_t = int(sample_base[-1]), int(target_base[-1])
    write("sample_row", shifted("sample_row", row_base), n_s)
    write("sample_split", plain("sample_split"), n_s)
    write("target_offsets", csr("target_offsets", target_base, n_t), n_s + 1)
    write("target_row", shifted("target_row", row_base), n_t)
    for k in ("target_cell", "target_lat", "target_lon"):
        write(k, plain(k), n_t)
    counts_nbr = {}
    for prefix in ("nbr", "lane_nbr"):
        if f"{prefix}_row" not in names:
            continue
        base = np.cumsum([0] + [r[f"{prefix}_row"].shape[0] for r in results])
        counts_nbr[prefix] = int(base[-1])
        write(f"{prefix}_offsets", csr(f"{prefix}_offsets", base, int(base[-1])), n_rows + 1)
        write(f"{prefix}_row", shifted(f"{prefix}_row", row_base), int(base[-1]))
        write(f"{prefix}_cell", plain(f"{prefix}_cell"), int(base[-1]))

    # the files are independent: written by several threads (NumPy copies and casts without the GIL)
    with ThreadPoolExecutor(max_workers=max(1, min(workers, 4)), thread_name_prefix="pip-write") as ex:
        futures = [ex.submit(_write_concat, tmp, name, names[name], pieces, total) for name, pieces, total in jobs]
        try:
            for f in futures:
                f.result()
        except BaseException:
            for f in futures:
                f.cancel()
            raise

    # counts
    split_s = np.concatenate([r["sample_split"] for r in results])
    split_t = np.concatenate([r["target_split"] for r in results])
    lat_t = np.concatenate([r["target_lat"] for r in results])
    lon_t = np.concatenate([r["target_lon"] for r in results])
    from ..kernels.samples import LATERAL, LONGITUDINAL

    counts = {
        "rows_in": int(len(tracks)),
        "rows": n_rows,
        "tracks": int(track_base[-1]),
        "samples": {},
        "targets": {},
        "lateral": {},
        "longitudinal": {},
    }
    for code, split in enumerate(fmt.SPLITS):
        st = split_t == code
        counts["samples"][split] = int(np.count_nonzero(split_s == code))
        counts["targets"][split] = int(np.count_nonzero(st))
        counts["lateral"][split] = {n: int(c) for n, c in zip(LATERAL, np.bincount(lat_t[st], minlength=3))}
        counts["longitudinal"][split] = {n: int(c) for n, c in zip(LONGITUDINAL, np.bincount(lon_t[st], minlength=2))}
    counts["samples"]["all"], counts["targets"]["all"] = n_s, n_t
    for prefix, c in counts_nbr.items():
        counts[f"{prefix}s"] = c

    road_info = []
    by_road = {r: i for i, r in enumerate(roads)}
    for r, name in enumerate(tracks.road_names):
        lo, hi = int(bounds[r]), int(bounds[r + 1])
        info = {"index": r, "name": name, "recording": recording_of(name), "rows_in": hi - lo}
        if r in by_road:
            res = results[by_road[r]]
            info.update(
                max_vehicle_id=int(tracks.vehicle[lo:hi].max()),
                rows=res["n_rows"],
                tracks=res["n_tracks"],
                samples=int(res["sample_row"].shape[0]),
                targets=int(res["target_row"].shape[0]),
            )
        else:
            info.update(max_vehicle_id=None, rows=0, tracks=0, samples=0, targets=0)
        road_info.append(info)

    from .. import __version__

    manifest = {
        "format": fmt.FORMAT_NAME,
        "format_version": fmt.FORMAT_VERSION,
        "pip_native_version": __version__,
        "sources": source_info,
        "spec": SPEC.to_dict(),
        "parameters": {
            **PARAMETERS,
            "split": dict(zip(fmt.SPLITS, split_pct)),
            "grid": grid,
            "stride": stride,
            "pip_grid": _grid_spec("pip"),
            "lane_grid": _grid_spec("lane"),
        },
        "run": {"backend": backend, "workers": workers},
        "roads": road_info,
        "counts": counts,
        "arrays": {k: {"dtype": str(np.dtype(names[k])), "shape": shapes[k]} for k in names},
    }
    with open(tmp / fmt.MANIFEST, "w") as f:
        f.write(json.dumps(manifest, indent=2) + "\n")
        f.flush()
        os.fsync(f.fileno())
    return manifest
