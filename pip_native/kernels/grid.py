"""Grid placement: the vehicles around each centre vehicle, with their cells (C++ kernel)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import _core
from .._validate import as_float, as_int, as_scalar

__all__ = ["GridPlacement", "GRID_KINDS", "place_on_grid"]

#: Default grid of each kind: (n_lon, n_lat, cell_lon [m], cell_lat [m]). "pip": 25 x 5 cells of 8 ft x 7 ft by
#: position (PiP); "lane": 13 x 3 cells of 15 ft, one column per lane (CS-LSTM; cell_lat is unused).
GRID_KINDS = {
    "pip": (25, 5, 2.4384, 2.1336),
    "lane": (13, 3, 4.572, 2.1336),
}


class GridPlacement(NamedTuple):
    query: np.ndarray  #: (K,) int64 position in ``centres`` of the grid's centre
    other: np.ndarray  #: (K,) int64 row placed in that grid
    cell: np.ndarray   #: (K,) int64 its cell, column * n_lon + row


def _flag(name, v):
    if not isinstance(v, (bool, np.bool_)):
        raise TypeError(f"`{name}` must be True or False; got {type(v).__name__}")
    return bool(v)


def _cells(name, v):
    n = as_scalar(name, v, integer=True)
    if n < 1 or n % 2 == 0:
        raise ValueError(f"`{name}` must be a positive odd number of cells; got {n}")
    return n


def _prepare(frame, x, y, centres, lane, kind, n_lon, n_lat, cell_lon, cell_lat, exclude_centre_cell, unique):
    if kind not in GRID_KINDS:
        raise ValueError(f"`kind` must be one of {sorted(GRID_KINDS)}; got {kind!r}")
    d_lon, d_lat, d_cell_lon, d_cell_lat = GRID_KINDS[kind]
    n_lon = _cells("n_lon", d_lon if n_lon is None else n_lon)
    n_lat = _cells("n_lat", d_lat if n_lat is None else n_lat)
    if n_lon * n_lat > 2**31 - 1:
        raise ValueError(f"the grid has too many cells: n_lon ({n_lon}) x n_lat ({n_lat}) must be at most 2^31 - 1")
    cell_lon = as_scalar("cell_lon", d_cell_lon if cell_lon is None else cell_lon, positive=True)
    cell_lat = as_scalar("cell_lat", d_cell_lat if cell_lat is None else cell_lat, positive=True)
    for name, c in (("cell_lon", cell_lon), ("cell_lat", cell_lat)):
        with np.errstate(over="ignore"):  # the C++ evaluator multiplies by 1 / cell: it must be finite
            inverse = np.float64(1.0) / np.float64(c)
        if not np.isfinite(inverse):
            raise ValueError(f"`{name}` is too small: 1 / {c} overflows (at least {1.0 / np.finfo(np.float64).max} m)")
    if not np.isfinite(0.5 * n_lon * cell_lon):
        raise ValueError(f"the grid is too long: n_lon ({n_lon}) x cell_lon ({cell_lon}) overflows")
    if not np.isfinite(0.5 * n_lat * cell_lat):
        raise ValueError(f"the grid is too wide: n_lat ({n_lat}) x cell_lat ({cell_lat}) overflows")
    lane_mode = kind == "lane"

    frame = as_int("frame", frame, ndim=1)
    n = frame.shape[0]
    if n > np.iinfo(np.int32).max:
        raise ValueError(f"`frame` has {n} rows; at most {np.iinfo(np.int32).max} are supported")
    x = as_float("x", x, shape=(n,))
    y = as_float("y", y, shape=(n,))
    if lane is None:
        if lane_mode:
            raise ValueError(f"`lane` is required with kind='lane' (one lane id per row, shape ({n},)); got None")
        lane = np.zeros(0, dtype=np.int64)
    else:
        lane = as_int("lane", lane, shape=(n,))
    centres = as_int("centres", centres, ndim=1)
    if centres.size and (centres.min() < 0 or centres.max() >= n):
        q = int(np.argmax((centres < 0) | (centres >= n)))
        raise ValueError(f"`centres` holds {centres[q]} at index {q}; expected row indices in [0, {n})")
    return (frame, x, y, lane, centres, n_lon, n_lat, cell_lon, cell_lat, lane_mode,
            _flag("exclude_centre_cell", exclude_centre_cell), _flag("unique", unique))


def place_on_grid(frame, x, y, centres, lane=None, kind: str = "pip", n_lon=None, n_lat=None, cell_lon=None,
                  cell_lat=None, exclude_centre_cell: bool = True, unique: bool = True) -> GridPlacement:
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
    """
    return GridPlacement(*_core.place_on_grid(*_prepare(frame, x, y, centres, lane, kind, n_lon, n_lat, cell_lon,
                                                        cell_lat, exclude_centre_cell, unique)))
