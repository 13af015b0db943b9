"""Synthetic highway traffic written in the NGSIM ``.txt`` layout, for benchmarks and tests.

:func:`simulate_highway` drives a multi-lane freeway at 10 Hz: vehicles enter at the upstream end of every lane,
follow their leader with the Intelligent Driver Model (so speeds vary and slow-downs travel upstream as waves),
brake now and then, change lanes to either side when the gap in the next lane allows it (lateral motion over a few
seconds, Lane_ID switching when the centre crosses the lane line) and leave at the downstream end. The recording
stops once the requested number of rows is written, cutting the tracks of the vehicles then on the road, as the
NGSIM periods do. :func:`write_ngsim_txt` writes the table as an original NGSIM ``.txt`` (18 space-separated
columns, feet, front bumper, no header) that :func:`pip_native.io.read_ngsim` reads like the real files.

It is a load and plausibility generator, not a traffic model to learn from: the goal is the shape of real data
(row counts, vehicles on the road at once, lane changes, speed variation, track lengths).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..io.ngsim_format import FEET, STOPPED_HEADWAY, write_txt

__all__ = ["simulate_highway", "highway_tracks", "write_ngsim_txt"]


def simulate_highway(
    n_rows: int = 100_000,
    *,
    lanes: int = 6,
    road_length: float = 800.0,
    lane_width: float = 3.66,
    seed: int = 0,
    dt: float = 0.1,
    inflow: float = 1.0,
    lane_change_rate: float = 1 / 40.0,
    brake_rate: float = 1 / 150.0,
) -> dict:
    """Simulate until ``n_rows`` rows (vehicle x frame) are recorded; returns the NGSIM columns (SI units inside
    except where noted) as a dict of arrays sorted by (vehicle, frame).

    ``inflow`` is the entry attempt rate per lane [1/s] (an entry happens when the gap behind the last vehicle of the
    lane allows it), ``lane_change_rate`` and ``brake_rate`` the rates per vehicle [1/s] of lane-change wishes and
    of brief braking episodes. About 130-150 vehicles are on the 800 m, 6-lane road at once with the defaults.
    """
    if n_rows < 1:
        raise ValueError(f"`n_rows` must be positive; got {n_rows}")
    rng = np.random.default_rng(seed)
    lane_speed = np.linspace(22.0, 15.0, lanes)  # left lanes faster [m/s]
    # state of the vehicles on the road
    vid = np.zeros(0, np.int64)
    lon = np.zeros(0)  # centre [m]
    v = np.zeros(0)
    v0 = np.zeros(0)  # desired speed
    length = np.zeros(0)
    width = np.zeros(0)
    cls = np.zeros(0, np.int64)
    lane_from = np.zeros(0, np.int64)  # lane being left (== lane_to when not changing)
    lane_to = np.zeros(0, np.int64)
    lc_t = np.zeros(0)  # time into the current lane change [s]; lc_dur when idle
    lc_dur = np.zeros(0)
    brake_until = np.zeros(0)
    acc = np.zeros(0)
    next_id = 1
    out = {k: [] for k in ("vid", "frame", "lat", "lon", "length", "width", "cls", "v", "a", "lane", "lead", "gap")}
    written = 0
    frame = 0
    # IDM parameters
    a_max, b_comf, s0, headway = 1.2, 2.0, 2.0, 1.3
    while written < n_rows:
        t = frame * dt
        # --- entries: one attempt per lane, Poisson
        attempt = rng.random(lanes) < inflow * dt
        for ln in np.flatnonzero(attempt) + 1:
            in_lane = lane_to == ln
            last_lon = lon[in_lane].min() if in_lane.any() else np.inf
            last_v = v[in_lane][np.argmin(lon[in_lane])] if in_lane.any() else lane_speed[ln - 1]
            truck = rng.random() < (0.12 if ln > lanes // 2 else 0.02)
            le = rng.uniform(11.0, 17.0) if truck else rng.uniform(3.8, 5.4)
            speed0 = min(last_v, lane_speed[ln - 1]) * rng.uniform(0.9, 1.0)
            if last_lon - le < s0 + 0.9 * headway * speed0 + 3.0:
                continue
            vid = np.r_[vid, next_id]
            next_id += 1
            lon = np.r_[lon, le / 2]
            v = np.r_[v, speed0]
            v0 = np.r_[v0, lane_speed[ln - 1] * rng.uniform(0.85, 1.15) * (0.85 if truck else 1.0)]
            length = np.r_[length, le]
            width = np.r_[width, rng.uniform(2.4, 2.6) if truck else rng.uniform(1.7, 2.0)]
            cls = np.r_[cls, 3 if truck else 2]
            lane_from = np.r_[lane_from, ln]
            lane_to = np.r_[lane_to, ln]
            lc_dur = np.r_[lc_dur, rng.uniform(3.0, 5.0)]
            lc_t = np.r_[lc_t, lc_dur[-1]]
            brake_until = np.r_[brake_until, -1.0]
            acc = np.r_[acc, 0.0]
        n = vid.shape[0]
        if n:
            # --- leaders: by target lane (a changing vehicle already follows the lane it moves to)
            order = np.lexsort((lon, lane_to))
            lead = np.full(n, -1, np.int64)
            same = lane_to[order][1:] == lane_to[order][:-1]
            lead[order[:-1][same]] = order[1:][same]
            # a vehicle leaving a lane also keeps its distance to the leader there
            has = lead >= 0
            gap = np.full(n, np.inf)
            gap[has] = lon[lead[has]] - lon[has] - 0.5 * (length[lead[has]] + length[has])
            dv = np.zeros(n)
            dv[has] = v[has] - v[lead[has]]
            # --- lane-change wishes: to a free adjacent lane
            wish = (
                (rng.random(n) < lane_change_rate * dt) & (lc_t >= lc_dur) & (lon > 30.0) & (lon < road_length - 60.0)
            )
            for i in np.flatnonzero(wish):
                side = -1 if (rng.random() < 0.5 and lane_to[i] > 1) or lane_to[i] == lanes else 1
                ln = lane_to[i] + side
                if ln < 1 or ln > lanes:
                    continue
                others = np.flatnonzero(lane_to == ln)
                d = lon[others] - lon[i]
                ahead = d[d >= 0]
                behind = -d[d < 0]
                need = max(8.0, 1.0 * v[i])
                if (ahead.size and ahead.min() - length[i] < need) or (behind.size and behind.min() - length[i] < need):
                    continue
                lane_from[i] = lane_to[i]
                lane_to[i] = ln
                lc_t[i] = 0.0
            # --- braking episodes lower the desired speed for a few seconds
            start_brake = rng.random(n) < brake_rate * dt
            brake_until[start_brake] = t + rng.uniform(2.0, 6.0, start_brake.sum())
            want = np.where(brake_until > t, 0.35 * v0, v0)
            # --- IDM
            s_star = s0 + np.maximum(0.0, v * headway + v * dv / (2 * np.sqrt(a_max * b_comf)))
            free = 1.0 - (v / np.maximum(want, 0.1)) ** 4
            inter = np.where(has, (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
            acc = np.clip(a_max * (free - inter), -8.0, a_max)
            v_new = np.maximum(v + acc * dt, 0.0)
            lon = lon + 0.5 * (v + v_new) * dt
            acc = (v_new - v) / dt
            v = v_new
            lc_t = np.minimum(lc_t + dt, lc_dur)
            # --- record
            w = lc_t / lc_dur
            smooth = w * w * (3 - 2 * w)
            lat = ((lane_from - 0.5) + (lane_to - lane_from) * smooth) * lane_width
            lane_id = np.floor(lat / lane_width).astype(np.int64) + 1
            done_lc = lc_t >= lc_dur
            lane_from[done_lc] = lane_to[done_lc]
            out["vid"].append(vid)
            out["frame"].append(np.full(n, frame, np.int64))
            out["lat"].append(lat)
            out["lon"].append(lon.copy())
            out["length"].append(length)
            out["width"].append(width)
            out["cls"].append(cls)
            out["v"].append(v)
            out["a"].append(acc)
            out["lane"].append(lane_id)
            out["lead"].append(np.where(has, vid[np.maximum(lead, 0)], 0))
            out["gap"].append(np.where(has, gap + 0.5 * (length + length[np.maximum(lead, 0)]), 0.0))
            written += n
            # --- exits
            stay = lon - 0.5 * length < road_length
            if not stay.all():
                (vid, lon, v, v0, length, width, cls, lane_from, lane_to, lc_t, lc_dur, brake_until, acc) = (
                    a[stay]
                    for a in (vid, lon, v, v0, length, width, cls, lane_from, lane_to, lc_t, lc_dur, brake_until, acc)
                )
        frame += 1
    cols = {k: np.concatenate(a) for k, a in out.items()}
    # rows are recorded frame by frame: the first n_rows of them, then sorted by (vehicle, frame)
    for k in cols:
        cols[k] = cols[k][:n_rows]
    order = np.lexsort((cols["frame"], cols["vid"]))
    cols = {k: a[order] for k, a in cols.items()}
    # following vehicle: the one whose leader this vehicle is, at the same frame
    follow = np.zeros(cols["vid"].shape[0], np.int64)
    has_lead = cols["lead"] > 0
    key_lead = cols["lead"][has_lead] * (frame + 1) + cols["frame"][has_lead]
    key_self = cols["vid"] * (frame + 1) + cols["frame"]
    srt = np.argsort(key_self)
    pos = np.searchsorted(key_self[srt], key_lead)
    pos = np.minimum(pos, srt.shape[0] - 1)
    found = key_self[srt][pos] == key_lead
    follow[srt[pos[found]]] = cols["vid"][has_lead][found]
    cols["follow"] = follow
    return cols


def highway_tracks(n_rows: int = 100_000, *, seed: int = 0, name: str = "synthetic/highway", **kwargs):
    """:func:`simulate_highway` as a :class:`~pip_native.io.Tracks` table of one road (what reading the file
    :func:`write_ngsim_txt` writes gives, up to its rounding to 0.001 ft)."""
    from ..io.tracks import Tracks

    c = simulate_highway(n_rows, seed=seed, **kwargs)
    return Tracks(
        road=np.zeros(c["vid"].shape[0], np.int64),
        vehicle=c["vid"],
        time=(c["frame"] + 1) / 10.0,
        lat=c["lat"],
        lon=c["lon"],
        lane=c["lane"],
        length=c["length"],
        width=c["width"],
        cls=c["cls"],
        speed=c["v"],
        road_names=(name,),
    )


def write_ngsim_txt(path, n_rows: int = 100_000, *, seed: int = 0, **kwargs) -> Path:
    """Simulate (see :func:`simulate_highway`) and write an NGSIM ``.txt`` file
    (:func:`pip_native.io.ngsim_format.write_txt`, through a ``.part`` file renamed at the end); returns its path."""
    c = simulate_highway(n_rows, seed=seed, **kwargs)
    n = c["vid"].shape[0]
    starts = np.r_[0, np.flatnonzero(np.diff(c["vid"])) + 1]
    counts = np.diff(np.r_[starts, n])
    total_frames = np.repeat(counts, counts)
    frame_id = c["frame"] + 1
    front_ft = (c["lon"] + 0.5 * c["length"]) / FEET
    lat_ft = c["lat"] / FEET
    thw = np.where((c["lead"] > 0) & (c["v"] > 0.1), c["gap"] / np.maximum(c["v"], 0.1), STOPPED_HEADWAY)
    thw = np.where(c["lead"] > 0, thw, 0.0)
    columns = {
        "Vehicle_ID": c["vid"],
        "Frame_ID": frame_id,
        "Total_Frames": total_frames,
        "Global_Time": 1113433135300 + 100 * frame_id,
        "Local_X": lat_ft,
        "Local_Y": front_ft,
        "Global_X": 6451000.0 + lat_ft,
        "Global_Y": 1873000.0 + front_ft,
        "v_Length": c["length"] / FEET,
        "v_Width": c["width"] / FEET,
        "v_Class": c["cls"],
        "v_Vel": c["v"] / FEET,
        "v_Acc": c["a"] / FEET,
        "Lane_ID": c["lane"],
        "Preceding": c["lead"],
        "Following": c["follow"],
        "Space_Headway": c["gap"] / FEET,
        "Time_Headway": thw,
    }
    path = Path(os.fspath(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    write_txt(columns, tmp)
    os.replace(tmp, path)
    return path
