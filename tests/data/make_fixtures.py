"""Regenerate the tiny raw-data fixtures of tests/test_io.py from the formats' column specifications.

    python tests/data/make_fixtures.py

Writes, next to this script:

- ``ngsim_us101_tiny.txt``: an NGSIM US-101-style trajectory file (18 whitespace-separated columns, no header,
  10 Hz, feet): six vehicles (motorcycle, cars, a truck), left and right lane changes, one vehicle from the on-ramp
  (lane 7) through the auxiliary lane (6) into lane 5, one from lane 5 onto the off-ramp (lane 8);
- ``highd/01_*.csv``: a highD recording (25 Hz, metres): three lanes on the upper carriageway (toward -x), two on
  the lower (toward +x), Cars and Trucks, a lane change in each direction;
- ``highd/02_*.csv``: a second, smaller highD recording (two lanes each way), for recording selection.

Everything is computed from a few vehicle motions (no randomness), so the files are reproducible byte for byte.
"""

from __future__ import annotations

import math
from pathlib import Path

HERE = Path(__file__).resolve().parent

# ----------------------------------------------------------------------------------------------------- NGSIM

LANE_FT = 12.0


def _lane_centre_ft(lane: float) -> float:
    return (lane - 0.5) * LANE_FT


def _smooth(t: float, t0: float, duration: float) -> float:
    """0 before t0, 1 after t0 + duration, a cosine ramp between."""
    if t <= t0:
        return 0.0
    if t >= t0 + duration:
        return 1.0
    return 0.5 - 0.5 * math.cos(math.pi * (t - t0) / duration)


#: vehicle id, class, length ft, width ft, first frame, frames, Local_Y at start (front), speed ft/s,
#: acceleration ft/s^2, lateral plan [(lane, from frame offset, duration frames), ...], lane id override
NGSIM_VEHICLES = [
    # car, lane 1 -> 2 (a change to the right)
    dict(
        id=11,
        cls=2,
        length=15.5,
        width=6.2,
        start=100,
        frames=40,
        y0=60.0,
        v=44.0,
        a=0.0,
        lanes=[(1, 0, 0), (2, 8, 20)],
    ),
    # car, lane 3 throughout
    dict(id=12, cls=2, length=14.0, width=6.0, start=104, frames=36, y0=95.0, v=40.0, a=0.0, lanes=[(3, 0, 0)]),
    # truck, lane 2, slowing down
    dict(id=13, cls=3, length=42.0, width=8.5, start=100, frames=40, y0=150.0, v=36.0, a=-2.0, lanes=[(2, 0, 0)]),
    # car from the on-ramp (7) into the auxiliary lane (6) and on into lane 5
    dict(
        id=14,
        cls=2,
        length=16.0,
        width=6.5,
        start=102,
        frames=38,
        y0=20.0,
        v=38.0,
        a=1.0,
        lanes=[(6, 0, 0), (5, 18, 15)],
        ramp=(7, 10),
    ),
    # motorcycle from lane 5 onto the off-ramp (8)
    dict(
        id=15,
        cls=1,
        length=7.0,
        width=2.5,
        start=106,
        frames=34,
        y0=120.0,
        v=50.0,
        a=0.0,
        lanes=[(5, 0, 0), (6, 8, 12)],
        ramp=(8, 22),
    ),
    # car, lane 4 -> 3 (a change to the left)
    dict(
        id=16,
        cls=2,
        length=15.0,
        width=6.1,
        start=100,
        frames=40,
        y0=40.0,
        v=48.0,
        a=0.0,
        lanes=[(4, 0, 0), (3, 10, 25)],
    ),
]
GLOBAL_TIME_0 = 1118846979700  # ms at frame 0 (2005-06-15, the first US-101 period)
ROTATION = math.radians(23.0)  # Global frame of the fixture: Local rotated and shifted
GLOBAL_ORIGIN = (6451000.0, 1872000.0)


def _ngsim_rows():
    rows = []  # per (vehicle, frame): the raw fields before headways
    for veh in NGSIM_VEHICLES:
        for k in range(veh["frames"]):
            t = k / 10.0
            x = _lane_centre_ft(veh["lanes"][0][0])
            for lane, off, dur in veh["lanes"][1:]:
                x += (
                    (_lane_centre_ft(lane) - _lane_centre_ft(veh["lanes"][0][0])) * _smooth(k, off, dur) if dur else 0.0
                )
            # x is the lateral centre; the lane id is the lane the centre is in
            lane_id = min(max(int(x // LANE_FT) + 1, 1), 6)
            ramp = veh.get("ramp")
            if ramp is not None:
                ramp_lane, switch = ramp
                if (ramp_lane == 7 and k < switch) or (ramp_lane == 8 and k >= switch):
                    lane_id = ramp_lane
            v = veh["v"] + veh["a"] * t
            y = veh["y0"] + veh["v"] * t + 0.5 * veh["a"] * t * t
            rows.append(
                dict(
                    vehicle=veh["id"],
                    frame=veh["start"] + k,
                    total=veh["frames"],
                    x=x,
                    y=y,
                    length=veh["length"],
                    width=veh["width"],
                    cls=veh["cls"],
                    v=v,
                    a=veh["a"],
                    lane=lane_id,
                )
            )
    # preceding / following: nearest front bumper ahead / behind in the same lane at the same frame
    by_frame: dict = {}
    for r in rows:
        by_frame.setdefault(r["frame"], []).append(r)
    for r in rows:
        same = [o for o in by_frame[r["frame"]] if o["lane"] == r["lane"] and o is not r]
        ahead = [o for o in same if o["y"] > r["y"]]
        behind = [o for o in same if o["y"] < r["y"]]
        pre = min(ahead, key=lambda o: o["y"]) if ahead else None
        fol = max(behind, key=lambda o: o["y"]) if behind else None
        r["preceding"] = pre["vehicle"] if pre else 0
        r["following"] = fol["vehicle"] if fol else 0
        r["space"] = pre["y"] - r["y"] if pre else 0.0
        r["time_hw"] = (r["space"] / r["v"] if r["v"] > 0 else 9999.99) if pre else 0.0
    rows.sort(key=lambda r: (r["vehicle"], r["frame"]))
    return rows


def write_ngsim(path: Path) -> None:
    c, s = math.cos(ROTATION), math.sin(ROTATION)
    lines = []
    for r in _ngsim_rows():
        gx = GLOBAL_ORIGIN[0] + c * r["x"] - s * r["y"]
        gy = GLOBAL_ORIGIN[1] + s * r["x"] + c * r["y"]
        gt = GLOBAL_TIME_0 + 100 * r["frame"]
        lines.append(
            f"{r['vehicle']:5d} {r['frame']:5d} {r['total']:4d} {gt:13d} {r['x']:8.3f} {r['y']:9.3f} "
            f"{gx:12.3f} {gy:12.3f} {r['length']:5.1f} {r['width']:4.1f} {r['cls']:2d} {r['v']:6.2f} "
            f"{r['a']:6.2f} {r['lane']:2d} {r['preceding']:4d} {r['following']:4d} "
            f"{r['space']:7.2f} {r['time_hw']:7.2f}"
        )
    path.write_text("\n".join(lines) + "\n")


# ----------------------------------------------------------------------------------------------------- highD

HIGHD_TRACK_COLUMNS = (
    "frame",
    "id",
    "x",
    "y",
    "width",
    "height",
    "xVelocity",
    "yVelocity",
    "xAcceleration",
    "yAcceleration",
    "frontSightDistance",
    "backSightDistance",
    "dhw",
    "thw",
    "ttc",
    "precedingXVelocity",
    "precedingId",
    "followingId",
    "leftPrecedingId",
    "leftAlongsideId",
    "leftFollowingId",
    "rightPrecedingId",
    "rightAlongsideId",
    "rightFollowingId",
    "laneId",
)
HIGHD_META_COLUMNS = (
    "id",
    "width",
    "height",
    "initialFrame",
    "finalFrame",
    "numFrames",
    "class",
    "drivingDirection",
    "traveledDistance",
    "minXVelocity",
    "maxXVelocity",
    "meanXVelocity",
    "minDHW",
    "minTHW",
    "minTTC",
    "numLaneChanges",
)
HIGHD_RECORDING_COLUMNS = (
    "id",
    "frameRate",
    "locationId",
    "speedLimit",
    "month",
    "weekDay",
    "startTime",
    "duration",
    "totalDrivenDistance",
    "totalDrivenTime",
    "numVehicles",
    "numCars",
    "numTrucks",
    "upperLaneMarkings",
    "lowerLaneMarkings",
)
ROAD_LENGTH = 420.0
RATE = 25

#: per recording: lane markings (y, metres, downward in the image) and vehicles. A vehicle: id, class, box
#: (width = along x, height = along y), drivingDirection, first frame, frames, x of the box centre at the start,
#: speed m/s (>0, along its direction), lane index *within its carriageway from the top of the image* at the start,
#: optional lane change (to index, start frame offset, duration frames).
RECORDINGS = {
    1: dict(
        upper=(8.50, 12.25, 16.00, 19.75),
        lower=(24.00, 27.75, 31.50),
        location=2,
        month="09.2017",
        weekday="Tue",
        start="08:38",
        vehicles=[
            dict(id=1, cls="Car", w=4.55, h=1.92, dir=1, first=1, frames=50, x0=405.0, v=33.0, lane=2),
            dict(id=2, cls="Truck", w=16.20, h=2.55, dir=1, first=1, frames=50, x0=380.0, v=24.0, lane=0),
            dict(
                id=3, cls="Car", w=4.23, h=1.82, dir=1, first=6, frames=45, x0=408.0, v=30.0, lane=1, change=(2, 10, 25)
            ),
            dict(
                id=4, cls="Car", w=4.75, h=1.97, dir=2, first=1, frames=50, x0=5.0, v=31.0, lane=0, change=(1, 12, 25)
            ),
            dict(id=5, cls="Truck", w=12.40, h=2.50, dir=2, first=1, frames=50, x0=60.0, v=23.0, lane=1),
            dict(id=6, cls="Car", w=4.45, h=1.88, dir=2, first=11, frames=40, x0=3.0, v=35.0, lane=0),
        ],
    ),
    2: dict(
        upper=(9.00, 12.80, 16.60),
        lower=(21.50, 25.30, 29.10),
        location=3,
        month="10.2017",
        weekday="Wed",
        start="10:12",
        vehicles=[
            dict(id=1, cls="Car", w=4.40, h=1.90, dir=1, first=1, frames=30, x0=400.0, v=36.0, lane=1),
            dict(id=2, cls="Truck", w=14.80, h=2.50, dir=2, first=1, frames=30, x0=30.0, v=25.0, lane=1),
        ],
    ),
}


def _lane_ids(upper, lower):
    """highD lane ids of the lanes of each carriageway, top to bottom (ids count the areas between all
    markings from the top, starting at 1 above the first upper marking; the median is one id)."""
    up = list(range(2, len(upper) + 1))
    low = list(range(len(upper) + 2, len(upper) + len(lower) + 1))
    return up, low


def _highd_states(rec: dict):
    up_ids, low_ids = _lane_ids(rec["upper"], rec["lower"])
    states = []
    for veh in rec["vehicles"]:
        marks = rec["upper"] if veh["dir"] == 1 else rec["lower"]
        centres = [(a + b) / 2 for a, b in zip(marks[:-1], marks[1:])]
        ids = up_ids if veh["dir"] == 1 else low_ids
        sign = -1.0 if veh["dir"] == 1 else 1.0
        for k in range(veh["frames"]):
            t = k / RATE
            yc = centres[veh["lane"]]
            vy = 0.0
            change = veh.get("change")
            if change is not None:
                to, off, dur = change
                yc += (centres[to] - centres[veh["lane"]]) * _smooth(k, off, dur)
                if off < k < off + dur:
                    vy = (
                        (centres[to] - centres[veh["lane"]])
                        * math.pi
                        / (2 * dur / RATE)
                        * math.sin(math.pi * (k - off) / dur)
                    )
            lane_index = max(i for i, m in enumerate(marks[:-1]) if yc >= m)
            xc = veh["x0"] + sign * veh["v"] * t
            states.append(
                dict(
                    frame=veh["first"] + k,
                    id=veh["id"],
                    xc=xc,
                    yc=yc,
                    w=veh["w"],
                    h=veh["h"],
                    vx=sign * veh["v"],
                    vy=vy,
                    dir=veh["dir"],
                    laneId=ids[lane_index],
                )
            )
    return states


def _neighbours(states):
    """Fill preceding/following/left/right ids, dhw, thw, ttc as highD defines them (0 = none)."""
    by_frame: dict = {}
    for s in states:
        by_frame.setdefault(s["frame"], []).append(s)
    for s in states:
        sign = 1.0 if s["dir"] == 2 else -1.0
        others = [o for o in by_frame[s["frame"]] if o is not s and o["dir"] == s["dir"]]

        def pick(lane, where):
            cand = [o for o in others if o["laneId"] == lane]
            ahead = [o for o in cand if sign * (o["xc"] - s["xc"]) > (o["w"] + s["w"]) / 2]
            behind = [o for o in cand if sign * (s["xc"] - o["xc"]) > (o["w"] + s["w"]) / 2]
            beside = [o for o in cand if o not in ahead and o not in behind]
            if where == "ahead":
                return min(ahead, key=lambda o: sign * o["xc"]) if ahead else None
            if where == "behind":
                return max(behind, key=lambda o: sign * o["xc"]) if behind else None
            return beside[0] if beside else None

        # the driver's left is toward the median: smaller y in direction 2, larger y in direction 1
        left = s["laneId"] - 1 if s["dir"] == 2 else s["laneId"] + 1
        right = s["laneId"] + 1 if s["dir"] == 2 else s["laneId"] - 1
        pre = pick(s["laneId"], "ahead")
        s["precedingId"] = pre["id"] if pre else 0
        s["followingId"] = (lambda o: o["id"] if o else 0)(pick(s["laneId"], "behind"))
        for side, lane in (("left", left), ("right", right)):
            for where, name in (("ahead", "Preceding"), ("beside", "Alongside"), ("behind", "Following")):
                o = pick(lane, where)
                s[f"{side}{name}Id"] = o["id"] if o else 0
        if pre:
            gap = sign * (pre["xc"] - s["xc"]) - (pre["w"] + s["w"]) / 2
            s["dhw"] = sign * (pre["xc"] - s["xc"])
            s["thw"] = s["dhw"] / abs(s["vx"])
            closing = abs(s["vx"]) - abs(pre["vx"])
            s["ttc"] = gap / closing if closing > 0 else -1.0
            s["precedingXVelocity"] = pre["vx"]
        else:
            s["dhw"] = s["thw"] = s["ttc"] = s["precedingXVelocity"] = 0.0
        s["frontSight"] = ROAD_LENGTH - s["xc"] if s["dir"] == 2 else s["xc"]
        s["backSight"] = s["xc"] if s["dir"] == 2 else ROAD_LENGTH - s["xc"]


def _fmt(v) -> str:
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def write_highd(folder: Path, number: int, rec: dict) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    states = _highd_states(rec)
    _neighbours(states)
    states.sort(key=lambda s: (s["id"], s["frame"]))
    out = [",".join(HIGHD_TRACK_COLUMNS)]
    for s in states:
        vals = [
            s["frame"],
            s["id"],
            s["xc"] - s["w"] / 2,
            s["yc"] - s["h"] / 2,
            s["w"],
            s["h"],
            s["vx"],
            s["vy"],
            0.0,
            0.0,
            s["frontSight"],
            s["backSight"],
            s["dhw"],
            s["thw"],
            s["ttc"],
            s["precedingXVelocity"],
            s["precedingId"],
            s["followingId"],
            s["leftPrecedingId"],
            s["leftAlongsideId"],
            s["leftFollowingId"],
            s["rightPrecedingId"],
            s["rightAlongsideId"],
            s["rightFollowingId"],
            s["laneId"],
        ]
        out.append(",".join(_fmt(v) for v in vals))
    (folder / f"{number:02d}_tracks.csv").write_text("\n".join(out) + "\n")

    meta = [",".join(HIGHD_META_COLUMNS)]
    for veh in rec["vehicles"]:
        mine = [s for s in states if s["id"] == veh["id"]]
        vxs = [s["vx"] for s in mine]
        dhws = [s["dhw"] for s in mine if s["dhw"] > 0]
        thws = [s["thw"] for s in mine if s["thw"] > 0]
        ttcs = [s["ttc"] for s in mine if s["ttc"] > 0]
        changes = sum(a["laneId"] != b["laneId"] for a, b in zip(mine[:-1], mine[1:]))
        vals = [
            veh["id"],
            veh["w"],
            veh["h"],
            mine[0]["frame"],
            mine[-1]["frame"],
            len(mine),
            veh["cls"],
            veh["dir"],
            abs(mine[-1]["xc"] - mine[0]["xc"]),
            min(vxs),
            max(vxs),
            sum(vxs) / len(vxs),
            min(dhws) if dhws else -1.0,
            min(thws) if thws else -1.0,
            min(ttcs) if ttcs else -1.0,
            changes,
        ]
        meta.append(",".join(_fmt(v) for v in vals))
    (folder / f"{number:02d}_tracksMeta.csv").write_text("\n".join(meta) + "\n")

    n_frames = max(s["frame"] for s in states)
    cars = sum(v["cls"] == "Car" for v in rec["vehicles"])
    driven = sum(abs(s["vx"]) / RATE for s in states)
    vals = [
        number,
        RATE,
        rec["location"],
        -1.0,
        rec["month"],
        rec["weekday"],
        rec["start"],
        n_frames / RATE,
        driven,
        len(states) / RATE,
        len(rec["vehicles"]),
        cars,
        len(rec["vehicles"]) - cars,
        ";".join(f"{m:.2f}" for m in rec["upper"]),
        ";".join(f"{m:.2f}" for m in rec["lower"]),
    ]
    (folder / f"{number:02d}_recordingMeta.csv").write_text(
        ",".join(HIGHD_RECORDING_COLUMNS) + "\n" + ",".join(_fmt(v) for v in vals) + "\n"
    )


def main() -> None:
    write_ngsim(HERE / "ngsim_us101_tiny.txt")
    for number, rec in RECORDINGS.items():
        write_highd(HERE / "highd", number, rec)


if __name__ == "__main__":
    main()
