"""Benchmark of grid placement: C++ kernel vs the fastest vectorised NumPy formulation vs scipy's cKDTree.

The road: a 6-lane highway (lanes 3.7 m wide) 700 m long, sampled at 5 Hz, ~150 vehicles per frame arriving
with highway headways (~30 m apart in a lane) at lane-dependent speeds, some changing lanes; 2 M rows in table
order (vehicle, then frame, as resample_tracks returns them). Queries: every other row (each vehicle every 0.4 s),
1 M of them. ``quick=True`` builds 1/50 of that.

Run alone: ``python benchmarks/kernels_grid.py [--quick]`` prints the JSON record.
"""

from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
from _timing import best_cpu_time, best_time, entry, machine_info  # noqa: E402  (sets single-thread env first)

from pip_native import _core  # noqa: E402
from pip_native.kernels import GridPlacement, place_on_grid  # noqa: E402
from pip_native.kernels.grid import prepare  # noqa: E402

LANES = 6
LANE_WIDTH = 3.7  # [m]
ROAD = 700.0  # [m]
DT = 0.2  # [s] (5 Hz)


def make_road(n_rows: int = 2_000_000, seed: int = 0):
    """(frame, x, y, lane) of a synthetic highway in table order (vehicle, frame); lane 1 is the leftmost."""
    rng = np.random.default_rng(seed)
    speed_mean = np.linspace(33.0, 22.0, LANES)  # [m/s], faster lanes on the left
    mean_rows = ROAD / speed_mean.mean() / DT
    n_veh = int(n_rows / mean_rows * 1.1) + 16
    lane0 = rng.integers(0, LANES, n_veh)
    # Arrivals: each lane a renewal process of >= 0.6 s headways (mean ~1.05 s, ~30 m at these speeds).
    headway = 0.6 + rng.exponential(0.45, n_veh)
    t0 = np.zeros(n_veh)
    for lane_id in range(LANES):
        m = lane0 == lane_id
        t0[m] = np.cumsum(headway[m])
    order = np.argsort(t0, kind="stable")
    lane0, t0 = lane0[order], t0[order]
    speed = speed_mean[lane0] + rng.normal(0.0, 1.5, n_veh)
    k0 = np.ceil(t0 / DT).astype(np.int64)
    length = np.ceil(ROAD / speed / DT).astype(np.int64)
    total = np.cumsum(length)
    n_veh = int(np.searchsorted(total, n_rows)) + 1
    lane0, speed, k0, length = lane0[:n_veh], speed[:n_veh], k0[:n_veh], length[:n_veh]
    vid = np.repeat(np.arange(n_veh), length)[:n_rows]
    step = np.arange(vid.shape[0]) - np.repeat(np.cumsum(length) - length, length)[:n_rows]
    frame = k0[vid] + step
    t = step * DT
    y = (k0[vid] * DT - t0[vid]) * speed[vid] + speed[vid] * t + 0.3 * np.sin(0.2 * t + vid)
    # 15 % change lanes once: a 4 s cosine blend to a neighbouring lane somewhere along the road.
    changer = rng.random(n_veh) < 0.15
    target = np.clip(lane0 + np.where(rng.random(n_veh) < 0.5, -1, 1), 0, LANES - 1)
    t_change = rng.uniform(0.0, ROAD / speed - 4.0)
    blend = np.clip((t - t_change[vid]) / 4.0, 0.0, 1.0)
    blend = np.where(changer[vid], 0.5 - 0.5 * np.cos(np.pi * blend), 0.0)
    x = (lane0[vid] + 0.5 + blend * (target[vid] - lane0[vid])) * LANE_WIDTH + rng.normal(0.0, 0.15, vid.shape[0])
    x = np.clip(x, 0.05, LANES * LANE_WIDTH - 0.05)
    lane = (x // LANE_WIDTH).astype(np.int64) + 1
    return frame.astype(np.int64), x, y, lane


def _place_pairs(q, other, dx, dy, lane_col, candidate, g):
    """The placement rules on candidate pairs (query q, row other, offsets dx, dy from the centre, in Lane mode the
    lane column, ``candidate`` False for the centre itself): inside the grid, not the centre cell, ordered by
    (query, cell, distance, row), one per cell if unique. Vectorised; floor(v) is in [0, n) exactly when v is, so
    the tests run on the quotients and only the rows inside are floored (truncated); the survivors are gathered
    by index (much cheaper than a boolean mask per array). The sort is by (query, cell) alone; the rare ties
    (several rows in one cell) are settled by a lexsort of just those."""
    n_lon, n_lat, cell_lon, cell_lat, lane_mode, exclude, unique = g
    r = (dy + 0.5 * n_lon * cell_lon) / cell_lon
    col = lane_col if lane_mode else (dx + 0.5 * n_lat * cell_lat) / cell_lat
    inside = (r >= 0) & (r < n_lon) & (col >= 0) & (col < n_lat) & candidate
    idx = np.flatnonzero(inside)
    cell = col[idx].astype(np.int64) * n_lon + r[idx].astype(np.int64)
    if exclude:
        idx = idx[cell != (n_lat // 2) * n_lon + n_lon // 2]
        cell = col[idx].astype(np.int64) * n_lon + r[idx].astype(np.int64)
    q = q[idx]
    qc = q * (n_lon * n_lat) + cell
    s = np.argsort(qc)
    qcs = qc[s]
    dup = qcs[1:] == qcs[:-1]
    if dup.any():
        tied = np.zeros(qcs.shape[0], dtype=bool)
        tied[1:] |= dup
        tied[:-1] |= dup
        t = np.flatnonzero(tied)
        sub = s[t]
        dxs, dys = dx[idx[sub]], dy[idx[sub]]
        s[t] = sub[np.lexsort((other[idx[sub]], dxs * dxs + dys * dys, qc[sub]))]
        if unique:
            s = s[np.concatenate(([True], ~dup))]
    return q[s], other[idx[s]], cell[s]


def _concat(parts):
    if not parts:
        return tuple(np.zeros(0, dtype=np.int64) for _ in range(3))
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))


def _prepared(*args):
    """The kernel's arguments (:func:`pip_native.kernels.grid.prepare`) with its GridSpec as plain values."""
    frame, x, y, lane, centres, spec = prepare(*args)
    return (
        frame,
        x,
        y,
        lane,
        centres,
        spec.n_lon,
        spec.n_lat,
        spec.cell_lon,
        spec.cell_lat,
        spec.mode == _core.GridMode.Lane,
        spec.exclude_centre_cell,
        spec.unique,
    )


def numpy_place_on_grid(
    frame,
    x,
    y,
    centres,
    lane=None,
    kind="pip",
    n_lon=None,
    n_lat=None,
    cell_lon=None,
    cell_lat=None,
    exclude_centre_cell=True,
    unique=True,
    chunk=1 << 15,
):
    """The fastest vectorised NumPy formulation found: one argsort of all rows by (frame, y) through a single float
    key, searchsorted windows, then, per chunk of queries (temporaries stay small and cached), a flat expansion
    of the windows, vectorised cells and one argsort by (query, cell)."""
    (frame, x, y, lane, centres, n_lon, n_lat, cell_lon, cell_lat, lane_mode, exclude_centre_cell, unique) = _prepared(
        frame, x, y, centres, lane, kind, n_lon, n_lat, cell_lon, cell_lat, exclude_centre_cell, unique
    )
    if centres.size == 0:
        return _concat([])
    g = (n_lon, n_lat, cell_lon, cell_lat, lane_mode, exclude_centre_cell, unique)
    half_lon = 0.5 * n_lon * cell_lon
    # Frames dense as in a resampled table: key = frame offset * stride + y offset, frames stride apart. The
    # windows are widened by a margin; the exact row test decides.
    y0 = y.min()
    stride = (y.max() - y0) + 4.0 * half_lon + 1.0
    key = (frame - frame.min()).astype(np.float64) * stride + (y - y0)
    order = np.argsort(key)
    skey = key[order]
    kc = key[centres]
    margin = 1e-6 * (np.abs(kc) + half_lon) + 1e-6
    by_key = np.argsort(kc)  # sorted needles: searchsorted walks the array once instead of jumping about
    lo = np.empty_like(centres)
    hi = np.empty_like(centres)
    lo[by_key] = np.searchsorted(skey, (kc - half_lon - margin)[by_key], side="left")
    hi[by_key] = np.searchsorted(skey, (kc + half_lon + margin)[by_key], side="right")
    # Sorted copies and the slot of each centre: the windows read nearly contiguous memory.
    sy, sx = y[order], x[order]
    sl = lane[order] if lane_mode else None
    rank = np.empty_like(order)
    rank[order] = np.arange(order.shape[0])
    parts = []
    for a in range(0, centres.shape[0], chunk):
        b = min(a + chunk, centres.shape[0])
        c = centres[a:b]
        counts = hi[a:b] - lo[a:b]
        q = np.repeat(np.arange(a, b), counts)
        slot = np.arange(q.shape[0]) + np.repeat(lo[a:b] - (np.cumsum(counts) - counts), counts)
        dy = sy[slot] - np.repeat(y[c], counts)
        dx = sx[slot] - np.repeat(x[c], counts)
        lane_col = (sl[slot] - np.repeat(lane[c], counts)) + n_lat // 2 if lane_mode else None
        parts.append(_place_pairs(q, order[slot], dx, dy, lane_col, slot != np.repeat(rank[c], counts), g))
    return _concat(parts)


def ckdtree_place_on_grid(
    frame,
    x,
    y,
    centres,
    lane=None,
    kind="pip",
    n_lon=None,
    n_lat=None,
    cell_lon=None,
    cell_lat=None,
    exclude_centre_cell=True,
    unique=True,
):
    """Peer: scipy.spatial.cKDTree, a Chebyshev ball query (sparse_distance_matrix between the centres and all
    rows) on (frame, y, scaled lateral) coordinates, then the same cell rules. Frames are spaced far beyond the
    radius; the lateral axis is scaled so the ball's half width spans the grid's lateral half width (positions)
    or n_lat // 2 lanes."""
    from scipy.spatial import cKDTree

    (frame, x, y, lane, centres, n_lon, n_lat, cell_lon, cell_lat, lane_mode, exclude_centre_cell, unique) = _prepared(
        frame, x, y, centres, lane, kind, n_lon, n_lat, cell_lon, cell_lat, exclude_centre_cell, unique
    )
    if centres.size == 0:
        return _concat([])
    g = (n_lon, n_lat, cell_lon, cell_lat, lane_mode, exclude_centre_cell, unique)
    half_lon = 0.5 * n_lon * cell_lon
    half_lat = 0.5 * n_lat * cell_lat
    radius = half_lon * (1.0 + 1e-6) + 1e-6
    lateral = lane.astype(np.float64) * (half_lon / (n_lat // 2 + 0.5)) if lane_mode else x * (half_lon / half_lat)
    pts = np.column_stack([(frame - frame.min()).astype(np.float64) * (4.0 * radius), y, lateral])
    pairs = cKDTree(pts[centres]).sparse_distance_matrix(cKDTree(pts), radius, p=np.inf, output_type="ndarray")
    q = pairs["i"].astype(np.int64)
    other = pairs["j"].astype(np.int64)
    c = centres[q]
    lane_col = (lane[other] - lane[c]) + n_lat // 2 if lane_mode else None
    return _place_pairs(q, other, x[other] - x[c], y[other] - y[c], lane_col, other != c, g)


def _check(name, got, want):
    for field, a, b in zip(("query", "other", "cell"), got, want):
        if not np.array_equal(a, b):
            raise AssertionError(f"{name}: `{field}` differs from the C++ kernel")


def _sse2_figures(slower: dict, q: int, numpy_s: float) -> dict:
    """The SSE2 path's time, rate and speedup where it was timed apart from the best path."""
    if "sse2" not in slower:
        return {}
    s = slower["sse2"]
    return {"cpp_sse2_s": s, "cpp_sse2_items_per_s": q / s, "cpp_sse2_speedup": numpy_s / s}


def bench(quick: bool = False) -> dict:
    n_rows = 40_000 if quick else 2_000_000
    frame, x, y, lane = make_road(n_rows)
    centres = np.arange(0, n_rows, 2, dtype=np.int64)
    repeat = 3 if quick else 5
    out = {}
    for kind in ("pip", "lane"):
        args = (frame, x, y, centres)
        kw = dict(lane=lane, kind=kind)
        ref = place_on_grid(*args, **kw)
        _check(f"numpy ({kind})", numpy_place_on_grid(*args, **kw), ref)
        _check(f"ckdtree ({kind})", ckdtree_place_on_grid(*args, **kw), ref)
        path = _core._grid_path("avx512")  # the best path this CPU and build have
        cpp_s = best_time(lambda: place_on_grid(*args, **kw), repeat)
        # Into reused output arrays (out=): the same result without fresh output pages to fault in and zero.
        buffers = GridPlacement(*(np.empty(ref.query.shape[0], np.int64) for _ in range(3)))
        into_s = best_time(lambda: place_on_grid(*args, **kw, out=buffers), repeat)
        _check(f"out= ({kind})", place_on_grid(*args, **kw, out=buffers), ref)
        # The slower paths: SSE2 (every x86-64 CPU, the portable build's best) and plain C++ (other CPUs).
        slower = {}
        for limit in ("sse2", "portable"):
            if limit != path and _core._grid_path(limit) == limit:
                try:
                    slower[limit] = best_time(lambda: place_on_grid(*args, **kw), max(1, repeat - 2))
                finally:
                    _core._grid_path("avx512")
        portable_s = slower.get("portable", cpp_s)
        numpy_s = best_time(lambda: numpy_place_on_grid(*args, **kw), max(1, repeat - 2))
        kd_s = best_time(lambda: ckdtree_place_on_grid(*args, **kw), 1)
        cpp_cpu_s = best_cpu_time(lambda: place_on_grid(*args, **kw), repeat)
        numpy_cpu_s = best_cpu_time(lambda: numpy_place_on_grid(*args, **kw), max(1, repeat - 2))
        q = centres.shape[0]
        out[f"grid_{kind}"] = entry(
            q,
            cpp_s,
            numpy_s,
            peers={"scipy.cKDTree": kd_s},
            rows=int(n_rows),
            frames=int(np.unique(frame).shape[0]),
            placed=int(ref.query.shape[0]),
            peer_items_per_s={"scipy.cKDTree": q / kd_s},
            cpp_path=path,
            cpp_into_s=into_s,
            cpp_into_items_per_s=q / into_s,
            cpp_into_speedup=numpy_s / into_s,
            cpp_cpu_s=cpp_cpu_s,
            numpy_cpu_s=numpy_cpu_s,
            speedup_cpu=numpy_cpu_s / cpp_cpu_s,
            cpp_cpu_items_per_s=q / cpp_cpu_s,
            cpp_portable_s=portable_s,
            cpp_portable_items_per_s=q / portable_s,
            cpp_portable_speedup=numpy_s / portable_s,
            **_sse2_figures(slower, q, numpy_s),
        )
    return out


if __name__ == "__main__":
    quick = "--quick" in sys.argv[1:]
    print(json.dumps({"machine": machine_info(), "results": bench(quick)}, indent=2))
