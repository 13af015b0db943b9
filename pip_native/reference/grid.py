"""NumPy twin of the grid placement kernel: per query, a mask over the rows of the same frame."""

from __future__ import annotations

import numpy as np

from .. import _core
from ..kernels.grid import GridPlacement, prepare


def place_on_grid(
    frame,
    x,
    y,
    centres,
    lane=None,
    kind: str = "pip",
    n_lon=None,
    n_lat=None,
    cell_lon=None,
    cell_lat=None,
    exclude_centre_cell: bool = True,
    unique: bool = True,
) -> GridPlacement:
    args = prepare(frame, x, y, centres, lane, kind, n_lon, n_lat, cell_lon, cell_lat, exclude_centre_cell, unique)
    _core.check_grid(*args)  # the kernel's own checks, written once (C++)
    frame, x, y, lane, centres, spec = args
    n_lon, n_lat, cell_lon, cell_lat = spec.n_lon, spec.n_lat, spec.cell_lon, spec.cell_lat
    lane_mode, exclude_centre_cell, unique = spec.mode == _core.GridMode.Lane, spec.exclude_centre_cell, spec.unique
    half_lon = 0.5 * n_lon * cell_lon
    half_lat = 0.5 * n_lat * cell_lat
    centre_cell = (n_lat // 2) * n_lon + n_lon // 2
    queries, others, cells = [], [], []
    with np.errstate(over="ignore", invalid="ignore"):
        for q, c in enumerate(centres):
            rows = np.flatnonzero((frame == frame[c]) & (np.arange(frame.shape[0]) != c))
            dy = y[rows] - y[c]
            dx = x[rows] - x[c]
            row = np.floor((dy + half_lon) / cell_lon)
            if lane_mode:
                col = (lane[rows] - lane[c]) + n_lat // 2
            else:
                col = np.floor((dx + half_lat) / cell_lat)
            inside = (row >= 0) & (row < n_lon) & (col >= 0) & (col < n_lat)
            rows, row, col, dx, dy = rows[inside], row[inside], col[inside], dx[inside], dy[inside]
            cell = col.astype(np.int64) * n_lon + row.astype(np.int64)
            if exclude_centre_cell:
                keep = cell != centre_cell
                rows, cell, dx, dy = rows[keep], cell[keep], dx[keep], dy[keep]
            d2 = dx * dx + dy * dy
            order = np.lexsort((rows, d2, cell))
            rows, cell = rows[order], cell[order]
            if unique and cell.size:
                first = np.concatenate(([True], cell[1:] != cell[:-1]))
                rows, cell = rows[first], cell[first]
            queries.append(np.full(rows.shape[0], q, dtype=np.int64))
            others.append(rows)
            cells.append(cell)
    if not queries:
        return GridPlacement(*(np.zeros(0, dtype=np.int64) for _ in range(3)))
    return GridPlacement(np.concatenate(queries), np.concatenate(others).astype(np.int64), np.concatenate(cells))
