"""Grid placement: the vehicles around each centre vehicle, with their cells (C++ kernel)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .. import _core
from .._validate import as_float, as_int, as_scalar
from ..spec import SPEC

__all__ = ["GridPlacement", "GRID_KINDS", "place_on_grid"]

#: Default grid of each kind: (n_lon, n_lat, cell_lon [m], cell_lat [m]), the protocol's (``spec.SPEC``).
#: "pip": 25 x 5 cells of 8 ft x 7 ft by position (PiP); "lane": 13 x 3 cells of 15 ft, one column per lane
#: (CS-LSTM; cell_lat is unused).
GRID_KINDS: "dict[str, tuple[int, int, float, float]]" = {
    kind: (g.n_lon, g.n_lat, g.cell_lon, g.cell_lat) for kind, g in (("pip", SPEC.pip_grid), ("lane", SPEC.lane_grid))
}


class GridPlacement(NamedTuple):
    query: np.ndarray  #: (K,) int64 position in ``centres`` of the grid's centre
    other: np.ndarray  #: (K,) int64 row placed in that grid
    cell: np.ndarray  #: (K,) int64 its cell, column * n_lon + row


def _flag(name: str, v: object) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise TypeError(f"`{name}` must be True or False; got {type(v).__name__}")
    return bool(v)


def prepare(frame, x, y, centres, lane, kind, n_lon, n_lat, cell_lon, cell_lat, exclude_centre_cell, unique):
    """The kernel's arguments (frame, x, y, lane, centres, spec), converted: arrays C-contiguous float64 / int64 of
    the documented dimensions, the grid a C++ GridSpec. Values are checked in C++ (pip::check_grid)."""
    if kind not in GRID_KINDS:
        raise ValueError(f"`kind` must be one of {sorted(GRID_KINDS)}; got {kind!r}")
    d_lon, d_lat, d_cell_lon, d_cell_lat = GRID_KINDS[kind]
    lane_mode = kind == "lane"
    spec = _core.GridSpec(
        n_lon=as_scalar("n_lon", d_lon if n_lon is None else n_lon, integer=True),
        n_lat=as_scalar("n_lat", d_lat if n_lat is None else n_lat, integer=True),
        cell_lon=as_scalar("cell_lon", d_cell_lon if cell_lon is None else cell_lon, finite=False),
        cell_lat=as_scalar("cell_lat", d_cell_lat if cell_lat is None else cell_lat, finite=False),
        mode=_core.GridMode.Lane if lane_mode else _core.GridMode.Position,
        exclude_centre_cell=_flag("exclude_centre_cell", exclude_centre_cell),
        unique=_flag("unique", unique),
    )
    frame = as_int("frame", frame, ndim=1)
    x = as_float("x", x, ndim=1, finite=False)
    y = as_float("y", y, ndim=1, finite=False)
    if lane is None:
        lane = _NO_LANE
    else:
        lane = as_int("lane", lane, ndim=1)
    centres = as_int("centres", centres, ndim=1)
    return frame, x, y, lane, centres, spec


_NO_LANE = np.zeros(0, dtype=np.int64)


def place_on_grid(
    frame: ArrayLike,
    x: ArrayLike,
    y: ArrayLike,
    centres: ArrayLike,
    lane: "ArrayLike | None" = None,
    kind: str = "pip",
    n_lon: "int | None" = None,
    n_lat: "int | None" = None,
    cell_lon: "float | None" = None,
    cell_lat: "float | None" = None,
    exclude_centre_cell: bool = True,
    unique: bool = True,
    out: "GridPlacement | None" = None,
) -> GridPlacement:
    """For each centre row, every other row at the same frame inside the centre's grid, with its cell.

    ``frame`` (N,) int grid step, ``x`` (N,) lateral and ``y`` (N,) longitudinal position in metres, ``lane``
    (N,) int lane id (required for ``kind="lane"``): the rows of one road, in any order. ``centres`` (Q,) int:
    the rows whose grids are wanted.

    With dy = y[other] - y[centre] and half_lon = 0.5 * n_lon * cell_lon, the grid row is
    floor((dy + half_lon) / cell_lon) (0 = rearmost). The column is floor((dx + half_lat) / cell_lat) with
    dx = x[other] - x[centre] for ``kind="pip"`` (25 x 5 cells of 8 ft x 7 ft), or
    lane[other] - lane[centre] + n_lat // 2 for ``kind="lane"`` (13 x 3 cells of 15 ft, one column per lane).
    A row is placed when 0 <= row < n_lon and 0 <= column < n_lat, in cell = column * n_lon + row. The centre
    row itself is never placed; with ``exclude_centre_cell`` nothing is placed in the centre cell; with
    ``unique`` each cell keeps only the row nearest to the centre (least dx**2 + dy**2, then the lower row).

    Returns :class:`GridPlacement` (query, other, cell), ordered by query (position in ``centres``), then cell,
    then distance, then row. O(N log N) single-threaded; the GIL is released.

    ``out``: arrays to write the result into, reusing their memory (a fresh result's pages are faulted in and
    zeroed by the operating system: 2-12 % of a large call's time in the benchmark): a GridPlacement of three int64,
    one-dimensional, C-contiguous, writeable arrays of one length, e.g. the result of an earlier call (which is
    then overwritten) or ``GridPlacement(*(np.empty(n, np.int64) for _ in range(3)))``. The result is a view of
    their first K entries when K is at most their length, otherwise arrays of its own (and ``out`` holds an
    unspecified prefix). They must not overlap one another or the inputs.
    """
    args = prepare(frame, x, y, centres, lane, kind, n_lon, n_lat, cell_lon, cell_lat, exclude_centre_cell, unique)
    if out is None:
        r = _core.place_on_grid(*args)
        return GridPlacement(r.query, r.other, r.cell)
    buffers = _buffers(out)
    k, grown = _core.place_on_grid_into(*args, *buffers)
    if grown is not None:
        return GridPlacement(grown.query, grown.other, grown.cell)
    return GridPlacement(*(b[:k] for b in buffers))


def _buffers(out) -> "tuple[np.ndarray, np.ndarray, np.ndarray]":
    """``out``'s three arrays, checked: int64, 1-D, C-contiguous, writeable, one length."""
    if not isinstance(out, tuple) or len(out) != 3:
        raise TypeError(f"`out` must be a GridPlacement (query, other, cell); got {type(out).__name__}")
    names = GridPlacement._fields
    for name, a in zip(names, out):
        if not isinstance(a, np.ndarray):
            raise TypeError(f"`out.{name}` must be a NumPy array; got {type(a).__name__}")
        if a.dtype != np.int64 or a.ndim != 1:
            raise TypeError(f"`out.{name}` must be a 1-D int64 array; got {a.ndim}-D {a.dtype}")
        if not a.flags.c_contiguous or not a.flags.writeable:
            raise ValueError(f"`out.{name}` must be C-contiguous and writeable")
    if not out[0].shape == out[1].shape == out[2].shape:
        raise ValueError(f"`out`'s arrays must have one length; got {[a.shape[0] for a in out]}")
    return out[0], out[1], out[2]  # apart from one another and the inputs: checked in C++
