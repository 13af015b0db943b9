"""Plausibility of track values, in the units of :class:`~pip_native.io.Tracks` (metres, seconds, m/s).

One set of rules, two callers: the readers (their messages name the file, the line, the column as the file calls it
and the vehicle) and :func:`pip_native.data.preprocess` (any Tracks table, from a reader or not; its messages name
the road and the row).

Errors: values that would make the dataset wrong or cannot be stored in the dtype the dataset keeps them in (a
value that does not fit is never wrapped or rounded to infinity):

* a negative vehicle id: the split rule places a vehicle by its id within the recording's range 0 ... max id;
* a lane id outside int32 or a class code outside int8 (``row_lane``, ``row_cls``);
* a position further than :data:`MAX_POSITION` from the origin: no recording spans 1000 km; such a value is a unit
  or parsing mistake, and every history, future and grid cell would be built from it;
* a length or width that is not positive or over :data:`MAX_LENGTH` / :data:`MAX_WIDTH`: no road vehicle is that
  large, and the size moves the centre (NGSIM gives the front bumper);
* a time further than :data:`MAX_TIME` from 0: beyond it 5 Hz frame numbers lose their precision;
* a speed that is not finite in float32 (``row_speed``).

Warnings (:class:`DataWarning`, with the number of rows and the first of them): values that are implausible but
leave the samples, targets and labels right, which real recordings hold now and then (a tracking glitch):

* a speed over :data:`MAX_SPEED`: the speed column is stored as given; histories, futures and maneuver labels
  come from the positions;
* a jump between two consecutive samples of one vehicle faster than :data:`MAX_SPEED`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import DataWarning, FormatError

__all__ = ["MAX_POSITION", "MAX_SPEED", "MAX_LENGTH", "MAX_WIDTH", "MAX_TIME", "Finding", "findings", "report_to_file"]

MAX_POSITION = 1e6  #: [m] largest |lat|, |lon| accepted
MAX_SPEED = 100.0  #: [m/s] speeds and jumps beyond this are reported (360 km/h)
MAX_LENGTH = 100.0  #: [m] largest vehicle length accepted (4 x the longest truck)
MAX_WIDTH = 20.0  #: [m] largest vehicle width accepted
MAX_TIME = 1e9  #: [s] largest |time| accepted (about 32 years)
_I32, _I8 = np.iinfo(np.int32), np.iinfo(np.int8)
_F32_MAX = float(np.finfo(np.float32).max)


@dataclass(frozen=True)
class Finding:
    """Rows of one column that break one rule."""

    field: str  #: the Tracks column ("position" for the jump check: lat and lon)
    rows: np.ndarray  #: indices of the offending rows (at least one)
    problem: str  #: what is wrong with the first of them, e.g. "speed 150 m/s is over 100 m/s"
    fatal: bool  #: an error (True) or a warning (False)


def _first(mask: np.ndarray):
    rows = np.flatnonzero(mask)
    return rows if rows.size else None


def findings(cols: dict, *, warn: bool = True) -> list:
    """Every rule broken by ``cols`` (Tracks column name -> array; the columns present are checked), errors first.

    The jump check needs ``vehicle``, ``time``, ``lat``, ``lon`` with the rows of a vehicle consecutive and in time
    order (and ``road`` when several roads are in the table); it runs only with ``warn``.
    """
    out = []

    def rule(field, mask, problem, fatal=True):
        rows = _first(mask)
        if rows is not None:
            out.append(Finding(field, rows, problem(int(rows[0])), fatal))

    v = cols.get("vehicle")
    if v is not None:
        rule(
            "vehicle",
            v < 0,
            lambda i: (
                f"vehicle id {v[i]} is negative (the split places a vehicle by its id "
                f"within 0 ... the recording's largest id)"
            ),
        )
    lane = cols.get("lane")
    if lane is not None:
        rule(
            "lane",
            (lane < _I32.min) | (lane > _I32.max),
            lambda i: f"lane id {lane[i]} is outside the 32-bit range the dataset stores lane ids in",
        )
    cls = cols.get("cls")
    if cls is not None:
        rule(
            "cls",
            (cls < _I8.min) | (cls > _I8.max),
            lambda i: f"class code {cls[i]} is outside the 8-bit range the dataset stores class codes in",
        )
    for name in ("lat", "lon"):
        a = cols.get(name)
        if a is not None:
            rule(
                name,
                ~(np.abs(a) <= MAX_POSITION),
                lambda i, a=a, name=name: (
                    f"{name} {a[i]:.6g} m is not a position within {MAX_POSITION:g} m of the origin (wrong units?)"
                ),
            )
    for name, limit in (("length", MAX_LENGTH), ("width", MAX_WIDTH)):
        a = cols.get(name)
        if a is not None:
            rule(
                name,
                ~((a > 0) & (a <= limit)),
                lambda i, a=a, name=name, limit=limit: (
                    f"vehicle {name} {a[i]:.6g} m is not a size in (0, {limit:g}] m (wrong units?)"
                ),
            )
    t = cols.get("time")
    if t is not None:
        rule("time", ~(np.abs(t) <= MAX_TIME), lambda i: f"time {t[i]:.6g} s is further than {MAX_TIME:g} s from 0")
    speed = cols.get("speed")
    if speed is not None:
        rule(
            "speed",
            ~(np.abs(speed) <= _F32_MAX),
            lambda i: f"speed {speed[i]:.6g} m/s does not fit the float32 the dataset stores speeds in",
        )
    if not warn:
        return out
    if speed is not None:
        rule(
            "speed",
            np.abs(speed) > MAX_SPEED,
            lambda i: f"speed {speed[i]:.6g} m/s is over {MAX_SPEED:g} m/s",
            fatal=False,
        )
    lat, lon = cols.get("lat"), cols.get("lon")
    if v is not None and t is not None and lat is not None and lon is not None and v.shape[0] > 1:
        same = v[1:] == v[:-1]
        road = cols.get("road")
        if road is not None:
            same &= road[1:] == road[:-1]
        dt = np.diff(t)
        step = np.hypot(np.diff(lat), np.diff(lon))
        with np.errstate(invalid="ignore", divide="ignore"):
            fast = same & (dt > 0) & (step > MAX_SPEED * dt)
        rule(
            "position",
            np.r_[False, fast],
            lambda i: (
                f"the vehicle moves {step[i - 1]:.6g} m in {dt[i - 1]:.6g} s since its previous sample "
                f"({step[i - 1] / dt[i - 1]:.6g} m/s, over {MAX_SPEED:g} m/s)"
            ),
            fatal=False,
        )
    out.sort(key=lambda f: not f.fatal)
    return out


def report_to_file(path, found: list, line: np.ndarray, vehicle: np.ndarray, names: dict, stacklevel: int = 4) -> None:
    """FormatError for the first error (file, line, column as the file names it, vehicle); one DataWarning per
    warning rule, with its count and first row. ``names``: Tracks column -> the file's column name."""
    for f in found:
        if f.fatal:
            i = int(f.rows[0])
            raise FormatError(
                path, f.problem, line=int(line[i]), column=names.get(f.field, f.field), vehicle=int(vehicle[i])
            )
    for f in found:
        i = int(f.rows[0])
        n = f.rows.shape[0]
        warnings.warn(
            DataWarning(
                f"{path}, column {names.get(f.field, f.field)!r}: {n} row{'s' if n > 1 else ''} with implausible "
                f"values, used as given; the first on line {int(line[i])}, vehicle {int(vehicle[i])}: {f.problem}"
            ),
            stacklevel=stacklevel,
        )
