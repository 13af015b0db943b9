"""Benchmark of the track kernels: resampling 10 Hz tracks to 5 Hz, the sample index and maneuver labels.

Input: NGSIM-like traffic, about 2 M rows at 10 Hz (vehicles of 40-90 s, lanes changing now and then). The C++
kernels against the fastest vectorised NumPy formulations (segment arithmetic, one searchsorted over a shifted
time axis, index arithmetic for the windows), on the same input.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402
from _timing import best_time, entry, machine_info  # noqa: E402

from pip_native import kernels  # noqa: E402

DT, MAX_GAP, EPS = 0.2, 0.5, 1e-6


def make_tracks(n_rows: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    lengths = []
    while sum(lengths) < n_rows:
        lengths.append(int(rng.integers(400, 900)))
    lengths[-1] -= sum(lengths) - n_rows
    vehicle = np.repeat(np.arange(len(lengths)), lengths)
    start = np.repeat(rng.uniform(0, 2700, size=len(lengths)), lengths)
    idx = np.arange(n_rows) - np.repeat(np.cumsum([0] + lengths[:-1]), lengths)
    time = np.round(start * 10) / 10 + idx * 0.1
    speed = np.repeat(rng.uniform(8, 30, size=len(lengths)), lengths) + np.sin(idx / 50.0) * 3
    lon = np.cumsum(speed * 0.1)
    lat = np.cumsum(rng.normal(0, 0.01, size=n_rows))
    lane = np.clip(3 + np.cumsum(rng.random(n_rows) < 0.002) % 3 - 1, 1, 5).astype(np.int64)
    return vehicle.astype(np.int64), time, np.stack([lat, lon, speed], axis=1), lane[:, None]


def resample_numpy(vehicle, time, values, discrete):
    n = vehicle.shape[0]
    brk = np.ones(n, dtype=bool)
    brk[1:] = (vehicle[1:] != vehicle[:-1]) | (np.diff(time) > MAX_GAP)
    first = np.flatnonzero(brk)
    last = np.append(first[1:] - 1, n - 1)
    k0 = np.ceil((time[first] - EPS) / DT).astype(np.int64)
    k1 = np.floor((time[last] + EPS) / DT).astype(np.int64)
    count = np.maximum(k1 - k0 + 1, 0)
    keep = count > 0
    first, last, k0, count = first[keep], last[keep], k0[keep], count[keep]
    seg = np.repeat(np.arange(first.size), count)
    offs = np.cumsum(count) - count
    k = np.repeat(k0, count) + (np.arange(count.sum()) - np.repeat(offs, count))
    g = k * DT
    # one monotonic axis: each segment shifted by a power of two beyond every span
    seg_of_row = np.cumsum(brk) - 1
    span = float(np.max(time[last] - time[first])) if first.size else 0.0
    shift = 2.0 ** np.ceil(np.log2(span + 4.0))
    rank = np.full(seg_of_row.max() + 1 if n else 0, -1)
    rank[np.flatnonzero(keep)] = np.arange(first.size)
    # rows of dropped segments sit in their own shifted range and are never found
    axis = (
        time - time[np.repeat(np.flatnonzero(brk), np.diff(np.append(np.flatnonzero(brk), n)))]
    ) + seg_of_row * shift
    gaxis = (g - time[first][seg]) + np.flatnonzero(keep)[seg] * shift
    i = np.searchsorted(axis, gaxis, side="right") - 1
    i = np.clip(i, first[seg], np.maximum(last[seg] - 1, first[seg]))
    single = first[seg] == last[seg]
    j = np.where(single, i, i + 1)
    dtm = time[j] - time[i]
    w = np.where(single, 0.0, np.clip((g - time[i]) / np.where(single, 1.0, dtm), 0.0, 1.0))
    vals = values[i] + w[:, None] * (values[j] - values[i])
    disc = np.where((w <= 0.5)[:, None], discrete[i], discrete[j])
    return seg, vehicle[first][seg], k, vals, disc


def extent_numpy(track):
    n = track.shape[0]
    brk = np.ones(n, dtype=bool)
    brk[1:] = track[1:] != track[:-1]
    starts = np.flatnonzero(brk)
    lengths = np.diff(np.append(starts, n))
    start_of = np.repeat(starts, lengths)
    before = np.arange(n) - start_of
    after = np.repeat(starts + lengths - 1, lengths) - np.arange(n)
    return before, after


def sample_index_numpy(track, frame):
    before, after = extent_numpy(track)
    return np.flatnonzero((before >= 15) & (after >= 25))


def labels_numpy(track, lane, lon, rows):
    before, after = extent_numpy(track)
    lb = rows - np.minimum(20, before[rows])
    ub = rows + np.minimum(20, after[rows])
    right = (lane[ub] > lane[rows]) | (lane[rows] > lane[lb])
    left = (lane[ub] < lane[rows]) | (lane[rows] < lane[lb])
    lat = np.where(right, 2, np.where(left, 1, 0))
    hb = np.minimum(15, before[rows])
    fa = np.minimum(25, after[rows])
    ok = (hb > 0) & (fa > 0)
    v_hist = (lon[rows] - lon[rows - hb]) / np.maximum(hb, 1)
    v_fut = (lon[rows + fa] - lon[rows]) / np.maximum(fa, 1)
    brake = ok & (v_hist > 0) & (v_fut < 0.8 * v_hist)
    return lat, brake.astype(np.int64)


def bench(quick: bool = False) -> dict:
    n = 40_000 if quick else 2_000_000
    vehicle, time, values, discrete = make_tracks(n)
    res = kernels.resample_tracks(vehicle, time, values, discrete, dt=DT, max_gap=MAX_GAP)
    fast = resample_numpy(vehicle, time, values, discrete)
    for a, b in zip(res, fast):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    out = {
        "resample_tracks": entry(
            n,
            best_time(lambda: kernels.resample_tracks(vehicle, time, values, discrete, dt=DT, max_gap=MAX_GAP)),
            best_time(lambda: resample_numpy(vehicle, time, values, discrete)),
            rows_out=int(res.track.size),
        )
    }

    track, frame = res.track, res.frame
    lane, lon = res.discrete[:, 0], res.values[:, 1]
    rows = kernels.sample_index(track, frame)
    np.testing.assert_array_equal(rows, sample_index_numpy(track, frame))
    out["sample_index"] = entry(
        track.size,
        best_time(lambda: kernels.sample_index(track, frame)),
        best_time(lambda: sample_index_numpy(track, frame)),
        samples=int(rows.size),
    )
    lab = kernels.maneuver_labels(track, frame, lane, lon, rows)
    for a, b in zip(lab, labels_numpy(track, lane, lon, rows)):
        np.testing.assert_array_equal(a, b)
    out["maneuver_labels"] = entry(
        rows.size,
        best_time(lambda: kernels.maneuver_labels(track, frame, lane, lon, rows)),
        best_time(lambda: labels_numpy(track, lane, lon, rows)),
        lateral_counts=np.bincount(lab.lateral, minlength=3).tolist(),
        longitudinal_counts=np.bincount(lab.longitudinal, minlength=2).tolist(),
    )
    return out


if __name__ == "__main__":
    print(json.dumps({"machine": machine_info(), "kernels": bench("--quick" in sys.argv)}, indent=2))
