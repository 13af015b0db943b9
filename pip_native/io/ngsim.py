"""NGSIM vehicle trajectories: the original ``.txt`` files and the data portal's CSV export.

Two layouts are read, told apart by the first line of the file, not by its name:

* the original files (US-101, I-80: ``trajectories-0750am-0805am.txt``...): 18 columns separated by whitespace (or
  commas), no header;
* the portal export (``Next_Generation_Simulation__NGSIM__Vehicle_Trajectories_and_Supporting_Data.csv``): a
  header and 25 columns, the 18 above with O_Zone, D_Zone, Int_ID, Section_ID, Direction, Movement inserted before
  Preceding and Location last; several locations and recording periods in one file, rows in no particular order.

Conversions (the format: :mod:`pip_native.io.ngsim_format`; the protocol: docs/protocol.md): feet to metres
(x 0.3048) for positions, sizes and speeds; Local_Y is the front bumper, so the centre is Local_Y - v_Length/2 along
the direction of travel; Local_X is the lateral position of the centre, increasing to the driver's right (toward
higher lane ids); time = Frame_ID x 0.1 s.

Roads. A ``.txt`` file is one road, named ``ngsim/<location>/<file stem>`` (``ngsim/<file stem>`` when the location
is neither given nor recognisable from the path). In the portal export each location is read separately, and
within it each recording period: vehicle ids and frame numbers restart in every period (Peachtree and Lankershim
hold two, US-101 three, I-80 three), so a period is recognised by its clock, Global_Time - 100 x Frame_ID (the time
of frame 0, constant within a period). The road is ``ngsim/<location>/<file stem>``, with ``/p1``, ``/p2``... in
time order when the location holds several periods.

Arterials (Peachtree, Lankershim) carry traffic both ways in one coordinate frame: there each Direction code of a
period is its own road (suffix ``/eb``, ``/nb``, ``/wb``, ``/sb`` for 1-4) and a road whose vehicles travel toward
decreasing Local_Y on the whole (Peachtree southbound) is mirrored, lon = -(Local_Y) - length/2 and lat = -Local_X,
so that every track moves toward +lon with lanes increasing to the driver's right, as in highD. Freeway data must
already travel toward +Local_Y; a road that does not is reported, not mirrored. Cross-street and turning traffic of
the arterials keeps Local_Y as its longitudinal axis: those tracks are not along a lane.

Lanes are NGSIM's Lane_ID (1 = leftmost). For US-101 the references clamp lanes >= 6 (6 auxiliary, 7 on-ramp,
8 off-ramp) to 6, and so does this reader (``clamp_us101_lanes``). A file is US-101 when its Location column says so,
when ``location="us-101"`` is passed, or (``.txt``, no ``location``) when its name is one of the US-101 periods
(``...0750am-0805am``, ``...0805am-0820am``, ``...0820am-0835am``) or it or one of its three nearest folders
names US-101 (``us-101``, ``US101``...). I-80 is recognised the same way (``0400-0415``, ``i-80``...).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import FormatError
from .checks import findings, report_to_file
from .ngsim_format import CSV_COLUMNS, FEET, FRAME_RATE, INTEGER_COLUMNS, TXT_COLUMNS
from .tables import Layout, existing_file, first_line, looks_numeric, read_table, refuse_duplicates, split_fields, stem
from .tracks import Tracks

__all__ = ["read_ngsim", "TXT_COLUMNS", "CSV_COLUMNS", "FEET", "FRAME_RATE", "LOCATIONS"]

#: location names as the portal writes them, keyed by their letters and digits (so "US101" finds "us-101")
LOCATIONS = {"us101": "us-101", "i80": "i-80", "peachtree": "peachtree", "lankershim": "lankershim"}
FREEWAYS = ("us-101", "i-80")
DIRECTIONS = {1: "eb", 2: "nb", 3: "wb", 4: "sb"}
#: two clocks (Global_Time of frame 0) further apart than this are two recording periods [ms]
PERIOD_GAP_MS = 1000
#: more periods than this in one location means the clock is not what it should be
MAX_PERIODS = 8
US101_LANE_CLAMP = 6

_USED = ("Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "Lane_ID")
#: Tracks column -> the column of the file it comes from, for the messages of the plausibility checks
_CHECKED_AS = {
    "vehicle": "Vehicle_ID",
    "time": "Frame_ID",
    "lat": "Local_X",
    "lon": "Local_Y",
    "lane": "Lane_ID",
    "length": "v_Length",
    "width": "v_Width",
    "cls": "v_Class",
    "speed": "v_Vel",
    "position": "Local_X, Local_Y",
}
#: the recording periods as the original files and folders name them
_WINDOWS = {
    "us-101": ("0750am-0805am", "0805am-0820am", "0820am-0835am"),
    "i-80": ("0400pm-0415pm", "0500pm-0515pm", "0515pm-0530pm", "0400-0415", "0500-0515", "0515-0530"),
}


def _txt_layout(header: bool, sep) -> Layout:
    return Layout(
        columns=TXT_COLUMNS,
        header=header,
        sep=sep,
        required=TXT_COLUMNS,
        integer=INTEGER_COLUMNS,
        what="an NGSIM trajectory file (.txt layout)",
    )


def _csv_layout(header: bool, sep) -> Layout:
    return Layout(
        columns=CSV_COLUMNS,
        header=header,
        sep=sep,
        text=("Location",),
        required=_USED + ("Global_Time", "Location"),
        integer=INTEGER_COLUMNS + ("Direction",),
        what="the NGSIM portal CSV export",
    )


def _location_key(name) -> str:
    return re.sub(r"[^a-z0-9]", "", str(name).lower())


def _canonical_location(name) -> str:
    return LOCATIONS.get(_location_key(name), str(name).strip().lower())


def _sniff(path: Path) -> Layout:
    line = first_line(path)
    sep = "," if "," in line else None
    tokens = [t.strip().strip('"').strip() for t in split_fields(line.strip() if sep is None else line, sep)]
    if looks_numeric(tokens[0]):
        if len(tokens) == len(TXT_COLUMNS):
            return _txt_layout(False, sep)
        if len(tokens) == len(CSV_COLUMNS):
            return _csv_layout(False, sep)
        raise FormatError(
            path,
            f"has {len(tokens)} fields; an NGSIM trajectory file has {len(TXT_COLUMNS)} "
            f"(the .txt layout, no header) or {len(CSV_COLUMNS)} (the portal CSV export, "
            f"with a header)",
            line=1,
        )
    names = {t.lower() for t in tokens}
    if "location" in names or len(names & {c.lower() for c in CSV_COLUMNS[14:20]}) >= 3:
        return _csv_layout(True, sep)
    return _txt_layout(True, sep)


def _path_location(path: Path) -> "str | None":
    """The location a file's name or its nearest folders name (the originals' layout is
    ``US-101-LosAngeles-CA/.../0750am-0805am/trajectories-0750am-0805am.txt``), else None."""
    for loc, windows in _WINDOWS.items():
        if any(w in path.name.lower() for w in windows):
            return loc
    text = "/".join(path.parts[-4:]).lower()
    if re.search(r"(?<![a-z0-9])us[-_ ]?101(?![0-9])", text):
        return "us-101"
    if re.search(r"(?<![a-z0-9])i[-_ ]?80(?![0-9])", text):
        return "i-80"
    for loc in ("peachtree", "lankershim"):
        if loc in text:
            return loc
    return None


def _as_paths(paths) -> list:
    if isinstance(paths, (str, bytes, os.PathLike)):
        return [paths]
    out = list(paths)
    if not out:
        raise ValueError("read_ngsim: no input files given")
    return out


def read_ngsim(paths, location: "str | None" = None, *, clamp_us101_lanes: bool = True) -> Tracks:
    """Read NGSIM trajectory files into one :class:`Tracks` table (metres, seconds, vehicle centres).

    Parameters
    ----------
    paths
        One path or several: original ``.txt`` files and/or portal CSV exports, in any mix; ``.gz``, ``.bz2``,
        ``.xz`` and single-file ``.zip`` are read as well. The layout is told from the first line.
    location
        For a portal CSV export: the location to read (``"us-101"``, ``"i-80"``, ``"peachtree"``,
        ``"lankershim"``; case and punctuation are ignored). Needed when the file holds several; an unknown one is
        an error listing those the file holds. For a ``.txt`` file: the location it holds, which names its road and
        switches the US-101 lane clamp (default: recognised from the path, else none).
    clamp_us101_lanes
        Clamp US-101 lanes >= 6 (auxiliary lane and ramps) to 6, as the reference implementations do.

    Returns
    -------
    Tracks sorted by (road, vehicle, time), one road per file (``.txt``) or per location, recording period and,
    on arterials, direction (CSV); see the module documentation.

    Raises
    ------
    FileNotFoundError
        A path does not exist.
    FormatError (a ValueError)
        The file is not a well-formed NGSIM table, is given twice (the same path, or two files with the same
        content), or holds an impossible value (see :mod:`pip_native.io.checks`): the message names the file and
        the line, column or vehicle. Implausible values that leave the results right (a speed over 100 m/s) are used
        and reported with a :class:`~pip_native.io.DataWarning`.
    """
    paths = [existing_file(p) for p in _as_paths(paths)]
    refuse_duplicates(paths)
    parts = []
    for path in paths:
        layout = _sniff(path)
        if layout.columns == TXT_COLUMNS:
            parts.append(_read_txt(path, layout, location, clamp_us101_lanes))
        else:
            parts.append(_read_csv(path, layout, location, clamp_us101_lanes))
    return Tracks.concat(parts)


# --------------------------------------------------------------------------------------------------- readers


def _read_txt(path: Path, layout: Layout, location, clamp: bool) -> Tracks:
    keep = _USED + ("_line",)
    chunks = [c[list(keep)] for c in read_table(path, layout)]
    df = pd.concat(chunks, ignore_index=True) if chunks else pd.DataFrame(columns=keep)
    if not len(df):
        raise FormatError(path, "holds no data rows")
    loc = _canonical_location(location) if location is not None else _path_location(path)
    name = f"ngsim/{loc}/{stem(path)}" if loc else f"ngsim/{stem(path)}"
    road = _road(path, df, clamp=clamp and loc == "us-101", arterial=False, what=name)
    return _tracks([road], [name], path)


def _read_csv(path: Path, layout: Layout, location, clamp: bool) -> Tracks:
    want = None if location is None else _location_key(location)
    keep = _USED + ("Global_Time", "Direction", "Location", "_line")
    present = {}  # location key -> name as written in the file
    chunks = []
    for c in read_table(path, layout):
        codes, uniques = pd.factorize(c["Location"])
        keys = [_location_key(u) for u in uniques]
        for k, u in zip(keys, uniques):
            present.setdefault(k, str(u).strip())
        c = c[list(keep)].copy()
        c["_loc"] = np.asarray(keys, dtype=object)[codes] if len(keys) else np.zeros(0, dtype=object)
        if want is not None:
            c = c[c["_loc"].to_numpy() == want]
        elif len(present) > 1:
            chunks = None  # no location chosen and several present: an error once every location is listed
        if chunks is not None:
            chunks.append(c)
    if not present:
        raise FormatError(path, "holds no data rows")
    available = ", ".join(sorted(present.values()))
    if want is None:
        if len(present) > 1:
            raise FormatError(path, f"holds several locations ({available}); choose one with location=")
        want = next(iter(present))
    elif want not in present:
        raise FormatError(path, f"holds no rows of location {location!r}; it holds {available}")
    df = pd.concat(chunks, ignore_index=True)
    loc = _canonical_location(present[want])
    base = f"ngsim/{loc}/{stem(path)}"

    g0 = df["Global_Time"].to_numpy(np.int64) - 100 * df["Frame_ID"].to_numpy(np.int64)
    clocks = np.unique(g0)
    starts = clocks[np.r_[True, np.diff(clocks) > PERIOD_GAP_MS]]
    if len(starts) > MAX_PERIODS:
        raise FormatError(
            path,
            f"the rows of {loc} fall into {len(starts)} recording periods by their clock "
            f"(Global_Time - 100 x Frame_ID, the time of frame 0, differs by more than "
            f"{PERIOD_GAP_MS} ms between them); NGSIM locations have at most 3: is Global_Time "
            f"in milliseconds and Frame_ID in 0.1 s frames?",
        )
    period = np.searchsorted(starts, g0, side="right") - 1
    arterial = loc not in FREEWAYS and df["Direction"].notna().any()
    if arterial and df["Direction"].isna().any():
        i = int(np.argmax(df["Direction"].isna().to_numpy()))
        raise FormatError(
            path,
            "missing Direction (other rows of this location have one)",
            line=int(df["_line"].iat[i]),
            column="Direction",
        )

    roads, names = [], []
    for k in range(len(starts)):
        sel = period == k
        pname = base + (f"/p{k + 1}" if len(starts) > 1 else "")
        pdf = df[sel]
        _check_duplicates(path, pdf.sort_values(["Vehicle_ID", "Frame_ID"], kind="stable"))
        if not arterial:
            roads.append(_road(path, pdf, clamp=clamp and loc == "us-101", arterial=False, what=pname))
            names.append(pname)
            continue
        direction = pdf["Direction"].to_numpy(np.int64)
        for code in np.unique(direction):
            dname = f"{pname}/{DIRECTIONS.get(int(code), f'dir{int(code)}')}"
            roads.append(
                _road(path, pdf[direction == code], clamp=False, arterial=True, what=dname, direction=int(code))
            )
            names.append(dname)
    return _tracks(roads, names, path)


# --------------------------------------------------------------------------------------------------- one road


def _road(path: Path, df: pd.DataFrame, *, clamp: bool, arterial: bool, what: str, direction: int = 0) -> dict:
    df = df.sort_values(["Vehicle_ID", "Frame_ID"], kind="stable")
    line = df["_line"].to_numpy(np.int64)
    vehicle = df["Vehicle_ID"].to_numpy(np.int64)
    frame = df["Frame_ID"].to_numpy(np.int64)
    cls = df["v_Class"].to_numpy(np.int64)
    lane = df["Lane_ID"].to_numpy(np.int64)
    x = df["Local_X"].to_numpy(np.float64)
    y = df["Local_Y"].to_numpy(np.float64)
    length = df["v_Length"].to_numpy(np.float64)
    width = df["v_Width"].to_numpy(np.float64)
    speed = df["v_Vel"].to_numpy(np.float64)

    def fail(mask, problem, column=None):
        i = int(np.argmax(mask))
        raise FormatError(path, problem(i), line=int(line[i]), column=column, vehicle=int(vehicle[i]))

    bad = ~np.isin(cls, (1, 2, 3))
    if bad.any():
        fail(bad, lambda i: f"v_Class {cls[i]} is not 1 (motorcycle), 2 (car) or 3 (truck)", "v_Class")
    for name, v in (("v_Length", length), ("v_Width", width)):
        bad = ~(v > 0)
        if bad.any():
            fail(bad, lambda i, v=v, name=name: f"{name} {v[i]} is not a positive size", name)
    bad = lane < 0
    if bad.any():
        fail(bad, lambda i: f"Lane_ID {lane[i]} is negative", "Lane_ID")
    _check_duplicates(path, df)

    # net travel along Local_Y, summed over the vehicles: which way this road's traffic goes
    last = np.r_[vehicle[1:] != vehicle[:-1], True]
    firsts = np.r_[True, vehicle[1:] != vehicle[:-1]]
    net = float(np.sum(y[last]) - np.sum(y[firsts]))
    if arterial:
        mirror = net < 0 or (net == 0 and direction == 4)
    else:
        mirror = False
        if net < 0:
            raise FormatError(
                path,
                f"the vehicles of {what} travel toward decreasing Local_Y "
                f"({net:.1f} ft net); NGSIM freeway data travel toward increasing Local_Y",
            )
    length_m = length * FEET
    front = (-y if mirror else y) * FEET
    out = dict(
        vehicle=vehicle,
        time=frame / FRAME_RATE,
        lat=(-x if mirror else x) * FEET,
        lon=front - length_m / 2,
        lane=lane,
        length=length_m,
        width=width * FEET,
        cls=cls,
        speed=speed * FEET,
    )
    report_to_file(path, findings(out), line, vehicle, _CHECKED_AS)  # before the clamp: Lane_ID as in the file
    if clamp:
        out["lane"] = np.minimum(lane, US101_LANE_CLAMP)
    return out


def _check_duplicates(path: Path, df: pd.DataFrame) -> None:
    """FormatError at the second of two rows of one vehicle and frame (``df`` sorted by vehicle, frame)."""
    vehicle = df["Vehicle_ID"].to_numpy(np.int64)
    frame = df["Frame_ID"].to_numpy(np.int64)
    dup = (vehicle[1:] == vehicle[:-1]) & (frame[1:] == frame[:-1])
    if dup.any():
        i = int(np.argmax(dup))
        line = df["_line"].to_numpy(np.int64)
        first, second = sorted((int(line[i]), int(line[i + 1])))
        raise FormatError(
            path,
            f"a second row for frame {frame[i]} (the first is on line {first})",
            line=second,
            vehicle=int(vehicle[i]),
        )


def _tracks(roads: list, names: list, path: Path) -> Tracks:
    cols = {k: np.concatenate([r[k] for r in roads]) for k in roads[0]}
    road = np.concatenate([np.full(len(r["vehicle"]), i, dtype=np.int64) for i, r in enumerate(roads)])
    # each road is already sorted by (vehicle, frame): the table is sorted by (road, vehicle, time)
    return Tracks(road=road, **cols, road_names=tuple(names), sources=(str(path),)).sorted()
