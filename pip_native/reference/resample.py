"""NumPy twin of :func:`pip_native.kernels.resample_tracks`."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .._validate import check_allocation
from ..kernels.resample import EPS, Resampled, prepare
from ..spec import SPEC


def resample_tracks(
    vehicle: ArrayLike,
    time: ArrayLike,
    values: ArrayLike,
    discrete: "ArrayLike | None" = None,
    dt: float = SPEC.dt,
    max_gap: float = 0.5,
) -> Resampled:
    vehicle, time, values, discrete, dt, max_gap = prepare(vehicle, time, values, discrete, dt, max_gap)
    n = vehicle.shape[0]
    for i in range(1, n):
        if vehicle[i] < vehicle[i - 1]:
            raise ValueError(
                f"rows are not sorted by vehicle id: row {i} (vehicle {vehicle[i]}) follows vehicle "
                f"{vehicle[i - 1]}; sort by (vehicle, time)"
            )
        if vehicle[i] == vehicle[i - 1] and time[i] == time[i - 1]:
            raise ValueError(f"vehicle {vehicle[i]} has a duplicate time {time[i]} at rows {i - 1} and {i}")
        if vehicle[i] == vehicle[i - 1] and time[i] < time[i - 1]:
            raise ValueError(f"vehicle {vehicle[i]} has unsorted times: row {i} (t={time[i]}) follows t={time[i - 1]}")
    # Segments: split at a new vehicle or at a gap longer than max_gap.
    starts = [0] + [i for i in range(1, n) if vehicle[i] != vehicle[i - 1] or time[i] - time[i - 1] > max_gap]
    ends = starts[1:] + [n]
    grids = [
        (s, e, math.ceil((time[s] - EPS) / dt), math.floor((time[e - 1] + EPS) / dt))
        for s, e in zip(starts, ends)
        if s < e
    ]
    # The output's size before any of it is built (the C++ kernel's rule).
    check_allocation(
        "resampled rows",
        sum(max(k1 - k0 + 1, 0) for *_, k0, k1 in grids),
        (3 + values.shape[1] + discrete.shape[1]) * 8,
    )
    out_track, out_vehicle, out_frame, out_values, out_discrete = [], [], [], [], []
    track_id = 0
    for s, e, k0, k1 in grids:
        t = time[s:e]
        if k1 < k0:
            continue
        for k in range(k0, k1 + 1):
            g = k * dt
            if e - s == 1:
                out_values.append(values[s].copy())
                out_discrete.append(discrete[s].copy())
            else:
                # left end of the interval holding g, at most the second-to-last sample
                i = int(np.searchsorted(t, g, side="right")) - 1
                i = min(max(i, 0), len(t) - 2)
                w = (g - t[i]) / (t[i + 1] - t[i])
                w = min(max(w, 0.0), 1.0)
                a, b = values[s + i], values[s + i + 1]
                out_values.append(a + w * (b - a))
                out_discrete.append(discrete[s + i] if w <= 0.5 else discrete[s + i + 1])
            out_track.append(track_id)
            out_vehicle.append(vehicle[s])
            out_frame.append(k)
        track_id += 1
    m, c, d = len(out_track), values.shape[1], discrete.shape[1]
    return Resampled(
        np.array(out_track, dtype=np.int64),
        np.array(out_vehicle, dtype=np.int64),
        np.array(out_frame, dtype=np.int64),
        np.array(out_values, dtype=np.float64).reshape(m, c),
        np.array(out_discrete, dtype=np.int64).reshape(m, d),
    )
