"""highD drone recordings: ``NN_tracks.csv``, ``NN_tracksMeta.csv`` and ``NN_recordingMeta.csv`` per recording.

Conventions (docs/protocol.md: data, sampling and raw formats). highD's x runs along the road, y across it and
downward in the image; x, y are the top-left corner of the vehicle's box, "width" is the box's extent along x (the
vehicle's length) and "height" its extent along y (the vehicle's width). Centre = (x + width/2, y + height/2).

* drivingDirection 2 (lower carriageway, toward +x): lon = x centre, lat = y centre, unchanged;
* drivingDirection 1 (upper carriageway, toward -x): mirrored, lon = -(x centre), lat = -(y centre), so that the
  track moves toward +lon and lat still increases to the driver's right.

Lanes. highD numbers the lane areas of the whole image from the top: with u upper and l lower markings, the upper
carriageway's lanes are laneId 2 ... u, the median u + 1, the lower carriageway's lanes u + 2 ... u + l. They are
renumbered per direction so that lane 1 is the driver's leftmost (the lane next to the median):
direction 1 lane = u + 1 - laneId, direction 2 lane = laneId - (u + 1). A laneId outside its direction's lanes is
reported.

Each (recording, direction) is its own road, ``highd/NN/dir1`` and ``highd/NN/dir2``; time = frame / frameRate;
class Car -> 2, Truck -> 3; speed = |(xVelocity, yVelocity)|.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import FormatError
from .checks import findings, report_to_file
from .tables import Layout, existing_file, first_line, read_table, refuse_duplicates
from .tracks import Tracks

__all__ = ["read_highd", "TRACKS_COLUMNS", "TRACKS_META_COLUMNS", "RECORDING_META_COLUMNS", "CLASSES"]

TRACKS_COLUMNS = (
    "frame",
    "id",
    "x",
    "y",
    "width",
    "height",
    "xVelocity",
    "yVelocity",
    "xAcceleration",
    "yAcceleration",
    "frontSightDistance",
    "backSightDistance",
    "dhw",
    "thw",
    "ttc",
    "precedingXVelocity",
    "precedingId",
    "followingId",
    "leftPrecedingId",
    "leftAlongsideId",
    "leftFollowingId",
    "rightPrecedingId",
    "rightAlongsideId",
    "rightFollowingId",
    "laneId",
)
TRACKS_META_COLUMNS = (
    "id",
    "width",
    "height",
    "initialFrame",
    "finalFrame",
    "numFrames",
    "class",
    "drivingDirection",
    "traveledDistance",
    "minXVelocity",
    "maxXVelocity",
    "meanXVelocity",
    "minDHW",
    "minTHW",
    "minTTC",
    "numLaneChanges",
)
RECORDING_META_COLUMNS = (
    "id",
    "frameRate",
    "locationId",
    "speedLimit",
    "month",
    "weekDay",
    "startTime",
    "duration",
    "totalDrivenDistance",
    "totalDrivenTime",
    "numVehicles",
    "numCars",
    "numTrucks",
    "upperLaneMarkings",
    "lowerLaneMarkings",
)
#: highD class names (compared ignoring case) -> class codes of :data:`VEHICLE_CLASSES`
CLASSES = {"car": 2, "truck": 3}
KINDS = ("tracks", "tracksMeta", "recordingMeta")

_FILE = re.compile(r"^(\d+)_(tracks|tracksMeta|recordingMeta)\.csv$", re.IGNORECASE)
_TRACK_IDS = (
    "precedingId",
    "followingId",
    "leftPrecedingId",
    "leftAlongsideId",
    "leftFollowingId",
    "rightPrecedingId",
    "rightAlongsideId",
    "rightFollowingId",
)
#: Tracks column -> the tracks file's column it comes from, for the messages of the plausibility checks
_CHECKED_AS = {
    "vehicle": "id",
    "time": "frame",
    "lat": "y",
    "lon": "x",
    "lane": "laneId",
    "length": "width",
    "width": "height",
    "speed": "xVelocity, yVelocity",
    "position": "x, y",
    "road": "drivingDirection",
}

_LAYOUTS = {
    "tracks": Layout(
        columns=TRACKS_COLUMNS,
        header=True,
        sep=",",
        required=("frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity", "laneId"),
        integer=("frame", "id", "laneId") + _TRACK_IDS,
        what="a highD tracks file",
    ),
    "tracksMeta": Layout(
        columns=TRACKS_META_COLUMNS,
        header=True,
        sep=",",
        text=("class",),
        required=("id", "initialFrame", "finalFrame", "numFrames", "class", "drivingDirection"),
        integer=("id", "initialFrame", "finalFrame", "numFrames", "drivingDirection", "numLaneChanges"),
        what="a highD tracksMeta file",
    ),
    "recordingMeta": Layout(
        columns=RECORDING_META_COLUMNS,
        header=True,
        sep=",",
        text=("month", "weekDay", "startTime", "upperLaneMarkings", "lowerLaneMarkings"),
        required=("id", "frameRate", "upperLaneMarkings", "lowerLaneMarkings"),
        integer=("id", "locationId", "numVehicles", "numCars", "numTrucks"),
        what="a highD recordingMeta file",
    ),
}


def _kind(name: str) -> str:
    return {k.lower(): k for k in KINDS}[name.lower()]


def _find_files(folder_or_files) -> dict:
    """{recording number: {kind: path}} from folders (their highD files) and files."""
    items = [folder_or_files] if isinstance(folder_or_files, (str, bytes, os.PathLike)) else list(folder_or_files)
    if not items:
        raise ValueError("read_highd: no folder or files given")
    found: dict = {}
    for item in items:
        p = Path(os.fspath(item))
        if not p.exists():
            raise FileNotFoundError(2, "no such file or folder", str(p))
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if _FILE.match(f.name) and f.is_file())
            if not files:
                raise FormatError(p, "holds no highD files (NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv)")
        else:
            if not _FILE.match(p.name):
                raise FormatError(
                    p, "is not named like a highD file (NN_tracks.csv, NN_tracksMeta.csv or NN_recordingMeta.csv)"
                )
            files = [p]
        for f in files:
            m = _FILE.match(f.name)
            rec, kind = int(m.group(1)), _kind(m.group(2))
            other = found.setdefault(rec, {}).get(kind)
            if other is not None:
                if other.resolve() == f.resolve():
                    raise FormatError(
                        f,
                        f"is given twice (also as {other}{' in ' + str(p) if p.is_dir() else ''})"
                        f"; each folder or file may be given once",
                    )
                raise FormatError(f, f"recording {rec:02d} is given twice: also {other}")
            found[rec][kind] = f
    return found


def _as_recordings(recordings) -> list:
    if isinstance(recordings, (int, np.integer, str)):
        recordings = [recordings]
    out = []
    for r in recordings:
        try:
            out.append(int(r))
        except (TypeError, ValueError):
            raise ValueError(f"read_highd: recording {r!r} is not a recording number") from None
    return out


def read_highd(folder_or_files, recordings=None) -> Tracks:
    """Read highD recordings into one :class:`Tracks` table (metres, seconds, vehicle centres, all toward +lon).

    Parameters
    ----------
    folder_or_files
        A folder holding ``NN_tracks.csv``, ``NN_tracksMeta.csv`` and ``NN_recordingMeta.csv`` files (highD's
        ``data/`` folder, or any subset of its recordings), or several folders, or the files themselves.
    recordings
        Recording numbers to read (ints, or strings such as ``"01"``); default every recording found. Each
        selected recording needs all three of its files; an unknown number is an error listing those found.

    Returns
    -------
    Tracks sorted by (road, vehicle, time); roads ``highd/NN/dir1``, ``highd/NN/dir2`` per recording, in
    recording order; see the module documentation for the frame conventions.

    Raises
    ------
    FileNotFoundError
        A path does not exist.
    FormatError (a ValueError)
        A file is malformed or the three files of a recording disagree, a file is given twice (the same path, or
        two files with the same content), or a value is impossible (see :mod:`pip_native.io.checks`): the message
        names the file and the line, column or vehicle. Implausible values that leave the results right (a speed
        over 100 m/s) are used and reported with a :class:`~pip_native.io.DataWarning`.
    """
    found = _find_files(folder_or_files)
    if recordings is None:
        chosen = sorted(found)
    else:
        chosen = _as_recordings(recordings)
        unknown = [r for r in chosen if r not in found]
        if unknown:
            raise ValueError(
                f"read_highd: no files of recording{'s' if len(unknown) > 1 else ''} "
                f"{', '.join(f'{r:02d}' for r in unknown)}; found "
                f"{', '.join(f'{r:02d}' for r in sorted(found)) or 'none'}"
            )
        chosen = sorted(set(chosen))
    parts = []
    for rec in chosen:
        files = found[rec]
        missing = [k for k in KINDS if k not in files]
        if missing:
            have = sorted(files.values())
            raise FormatError(
                have[0].parent / f"{rec:02d}_{missing[0]}.csv",
                f"does not exist: recording {rec:02d} lacks "
                f"{', '.join(f'{rec:02d}_{k}.csv' for k in missing)} (it has "
                f"{', '.join(f.name for f in have)}; a recording needs NN_tracks.csv, "
                f"NN_tracksMeta.csv and NN_recordingMeta.csv)",
            )
        parts.append(files)
    refuse_duplicates([f for files in parts for f in files.values()])  # a file copied under another name
    parts = [_read_recording(rec, files) for rec, files in zip(chosen, parts)]
    return Tracks.concat(parts)


def _read(path: Path, kind: str) -> pd.DataFrame:
    path = existing_file(path)
    first_line(path)  # empty file, blank first line
    chunks = list(read_table(path, _LAYOUTS[kind]))
    df = pd.concat(chunks, ignore_index=True) if chunks else pd.DataFrame(columns=_LAYOUTS[kind].columns)
    if not len(df):
        raise FormatError(path, "has a header but no data rows")
    return df


def _markings(path: Path, meta: pd.DataFrame, column: str) -> np.ndarray:
    text = str(meta[column].iat[0]).strip()
    try:
        values = np.array([float(t) for t in text.split(";") if t.strip()], dtype=np.float64)
    except ValueError:
        raise FormatError(path, f"{text!r} is not a ';'-separated list of y positions", line=2, column=column) from None
    if len(values) < 2 or not np.isfinite(values).all() or not (np.diff(values) > 0).all():
        raise FormatError(
            path, f"{text!r} must list at least two finite, increasing y positions", line=2, column=column
        )
    return values


def _read_recording(rec: int, files: dict) -> Tracks:
    rpath, mpath, tpath = files["recordingMeta"], files["tracksMeta"], files["tracks"]
    rmeta = _read(rpath, "recordingMeta")
    if len(rmeta) != 1:
        raise FormatError(
            rpath, f"has {len(rmeta)} data rows; a recordingMeta file has one", line=int(rmeta["_line"].iat[1])
        )
    if int(rmeta["id"].iat[0]) != rec:
        raise FormatError(rpath, f"says recording {int(rmeta['id'].iat[0])}; its name says {rec}", line=2, column="id")
    rate = float(rmeta["frameRate"].iat[0])
    if not rate > 0:
        raise FormatError(rpath, f"frameRate {rate} is not positive", line=2, column="frameRate")
    upper = _markings(rpath, rmeta, "upperLaneMarkings")
    lower = _markings(rpath, rmeta, "lowerLaneMarkings")
    if not upper[-1] < lower[0]:
        raise FormatError(
            rpath,
            "the upper lane markings must all lie above (at smaller y than) the lower ones",
            line=2,
            column="lowerLaneMarkings",
        )
    n_up, n_low = len(upper), len(lower)

    meta = _read(mpath, "tracksMeta")
    mline = meta["_line"].to_numpy(np.int64)
    mid = meta["id"].to_numpy(np.int64)
    dup = pd.Series(mid).duplicated().to_numpy()
    if dup.any():
        i = int(np.argmax(dup))
        raise FormatError(
            mpath,
            f"a second row for vehicle {mid[i]} (the first is on line {int(mline[np.argmax(mid == mid[i])])})",
            line=int(mline[i]),
            vehicle=int(mid[i]),
        )
    direction = meta["drivingDirection"].to_numpy(np.int64)
    bad = ~np.isin(direction, (1, 2))
    if bad.any():
        i = int(np.argmax(bad))
        raise FormatError(
            mpath,
            f"drivingDirection {direction[i]} is not 1 or 2",
            line=int(mline[i]),
            column="drivingDirection",
            vehicle=int(mid[i]),
        )
    cls_names = meta["class"].astype(str).str.strip().str.lower().to_numpy()
    cls = np.array([CLASSES.get(c, 0) for c in cls_names], dtype=np.int64)
    if (cls == 0).any():
        i = int(np.argmax(cls == 0))
        raise FormatError(
            mpath,
            f"class {meta['class'].iat[i]!r} is not Car or Truck",
            line=int(mline[i]),
            column="class",
            vehicle=int(mid[i]),
        )

    tracks = _read(tpath, "tracks")
    tracks = tracks.sort_values(["id", "frame"], kind="stable")
    line = tracks["_line"].to_numpy(np.int64)
    vid = tracks["id"].to_numpy(np.int64)
    frame = tracks["frame"].to_numpy(np.int64)
    dup = (vid[1:] == vid[:-1]) & (frame[1:] == frame[:-1])
    if dup.any():
        i = int(np.argmax(dup))
        first, second = sorted((int(line[i]), int(line[i + 1])))
        raise FormatError(
            tpath, f"a second row for frame {frame[i]} (the first is on line {first})", line=second, vehicle=int(vid[i])
        )

    order = np.argsort(mid, kind="stable")
    pos = np.searchsorted(mid[order], vid)
    pos = np.minimum(pos, len(mid) - 1)
    known = mid[order][pos] == vid
    if not known.all():
        i = int(np.argmax(~known))
        raise FormatError(tpath, f"vehicle {vid[i]} is not in {mpath.name}", line=int(line[i]), vehicle=int(vid[i]))
    row = order[pos]  # tracksMeta row of every track row
    starts = np.r_[True, vid[1:] != vid[:-1]]
    seen = np.zeros(len(mid), dtype=bool)
    seen[row[starts]] = True
    if not seen.all():
        i = int(np.argmax(~seen))
        raise FormatError(
            mpath, f"vehicle {mid[i]} has no rows in {tpath.name}", line=int(mline[i]), vehicle=int(mid[i])
        )
    ends = np.r_[vid[1:] != vid[:-1], True]
    counts = np.diff(np.r_[np.flatnonzero(starts), len(vid)])
    first_frame, last_frame = frame[starts], frame[ends]
    mrow = row[starts]
    for col, got, what in (
        ("numFrames", counts, "rows"),
        ("initialFrame", first_frame, "as its first frame"),
        ("finalFrame", last_frame, "as its last frame"),
    ):
        want = meta[col].to_numpy(np.int64)[mrow]
        bad = got != want
        if bad.any():
            j = int(np.argmax(bad))
            raise FormatError(
                tpath,
                f"has {got[j]} {what} for this vehicle; {mpath.name} says {col} {want[j]} "
                f"(rows missing or the files of two recordings mixed?)",
                vehicle=int(vid[starts][j]),
            )

    x = tracks["x"].to_numpy(np.float64)
    y = tracks["y"].to_numpy(np.float64)
    box_w = tracks["width"].to_numpy(np.float64)
    box_h = tracks["height"].to_numpy(np.float64)
    vx = tracks["xVelocity"].to_numpy(np.float64)
    vy = tracks["yVelocity"].to_numpy(np.float64)
    lane_id = tracks["laneId"].to_numpy(np.int64)
    for name, v in (("width", box_w), ("height", box_h)):
        bad = ~(v > 0)
        if bad.any():
            i = int(np.argmax(bad))
            raise FormatError(
                tpath, f"{name} {v[i]} is not a positive size", line=int(line[i]), column=name, vehicle=int(vid[i])
            )
    d = direction[row]
    # a vehicle's mean xVelocity must point its way: toward -x in direction 1, +x in direction 2
    sum_vx = np.add.reduceat(vx, np.flatnonzero(starts))
    wrong = np.where(direction[mrow] == 1, sum_vx > 0, sum_vx < 0)
    if wrong.any():
        j = int(np.argmax(wrong))
        raise FormatError(
            tpath,
            f"moves toward {'+' if sum_vx[j] > 0 else '-'}x on average, but {mpath.name} "
            f"gives it drivingDirection {direction[mrow][j]} (1 = toward -x, 2 = toward +x)",
            vehicle=int(vid[starts][j]),
        )
    lane = np.where(d == 1, n_up + 1 - lane_id, lane_id - (n_up + 1))
    n_lanes = np.where(d == 1, n_up - 1, n_low - 1)
    bad = (lane < 1) | (lane > n_lanes)
    if bad.any():
        i = int(np.argmax(bad))
        span = f"2 to {n_up}" if d[i] == 1 else f"{n_up + 2} to {n_up + n_low}"
        raise FormatError(
            tpath,
            f"laneId {lane_id[i]} is not a lane of drivingDirection {d[i]} (laneIds {span}, "
            f"from the lane markings of {rpath.name})",
            line=int(line[i]),
            column="laneId",
            vehicle=int(vid[i]),
        )

    sign = np.where(d == 1, -1.0, 1.0)
    columns = dict(
        road=(d - 1).astype(np.int64),
        vehicle=vid,
        time=frame / rate,
        lat=sign * (y + box_h / 2),
        lon=sign * (x + box_w / 2),
        lane=lane.astype(np.int64),
        length=box_w,
        width=box_h,
        cls=cls[row],
        speed=np.hypot(vx, vy),
    )
    report_to_file(tpath, findings(columns), line, vid, _CHECKED_AS)
    names = (f"highd/{rec:02d}/dir1", f"highd/{rec:02d}/dir2")
    return Tracks(**columns, road_names=names, sources=(str(tpath), str(mpath), str(rpath))).sorted()
