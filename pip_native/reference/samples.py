"""NumPy twins of the sample-index and label kernels."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..kernels.samples import Labels, TrackExtent, prepare_index, prepare_labels, prepare_table
from ..spec import SPEC


def track_extent(track: ArrayLike, frame: ArrayLike) -> TrackExtent:
    track, frame = prepare_table(track, frame)
    n = track.shape[0]
    before = np.zeros(n, dtype=np.int64)
    after = np.zeros(n, dtype=np.int64)
    for i in range(1, n):
        if track[i] == track[i - 1]:
            if int(frame[i]) != int(frame[i - 1]) + 1:  # Python ints: no wrap at int64's end
                raise ValueError(
                    f"track {track[i]}: frame {frame[i]} at row {i} does not follow frame "
                    f"{frame[i - 1]}; expected one row per grid step (the output of resample_tracks)"
                )
        elif track[i] < track[i - 1]:
            raise ValueError(f"rows are not sorted by track: row {i} (track {track[i]}) follows track {track[i - 1]}")
    for i in range(n):
        j = i
        while j > 0 and track[j - 1] == track[i]:
            j -= 1
        before[i] = i - j
        j = i
        while j + 1 < n and track[j + 1] == track[i]:
            j += 1
        after[i] = j - i
    return TrackExtent(before, after)


def sample_index(
    track: ArrayLike,
    frame: ArrayLike,
    history: int = SPEC.history_back,
    future: int = SPEC.future_steps,
    stride: int = 1,
) -> np.ndarray:
    track, frame, history, future, stride = prepare_index(track, frame, history, future, stride)
    before, after = track_extent(track, frame)
    rows = [i for i in range(track.shape[0]) if before[i] >= history and after[i] >= future and frame[i] % stride == 0]
    return np.array(rows, dtype=np.int64)


def maneuver_labels(
    track: ArrayLike,
    frame: ArrayLike,
    lane: ArrayLike,
    lon: ArrayLike,
    rows: ArrayLike,
    lateral_window: int = SPEC.lateral_window_steps,
    history: int = SPEC.history_back,
    future: int = SPEC.future_steps,
    brake_ratio: float = SPEC.brake_ratio,
) -> Labels:
    track, frame, lane, lon, rows, lateral_window, history, future, brake_ratio = prepare_labels(
        track, frame, lane, lon, rows, lateral_window, history, future, brake_ratio
    )
    before, after = track_extent(track, frame)
    lat = np.zeros(rows.shape[0], dtype=np.int64)
    lon_label = np.zeros(rows.shape[0], dtype=np.int64)
    for q, i in enumerate(rows):
        lb = i - min(lateral_window, before[i])
        ub = i + min(lateral_window, after[i])
        if lane[ub] > lane[i] or lane[i] > lane[lb]:
            lat[q] = 2
        elif lane[ub] < lane[i] or lane[i] < lane[lb]:
            lat[q] = 1
        hb = min(history, before[i])
        fa = min(future, after[i])
        if hb > 0 and fa > 0:
            v_hist = (lon[i] - lon[i - hb]) / hb
            v_fut = (lon[i + fa] - lon[i]) / fa
            if v_hist > 0 and v_fut < brake_ratio * v_hist:
                lon_label[q] = 1
    return Labels(lat, lon_label)
