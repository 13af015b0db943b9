"""SUMO floating-car data (parquet) to the NGSIM ``.txt`` trajectory layout.

The FCD table has one row per (time step, vehicle) with the front-bumper centre (x, y), speed, acceleration, lane
and vType. On the scenarios' straight, left-aligned road (:mod:`pip_native.sim.scenarios`) the longitudinal
coordinate is x and the lateral distance from the carriageway's left edge is -y, so a lane change (spread over
``--lanechange.duration`` seconds by SUMO) moves Local_X continuously; the lane id is the lane whose markings hold
that lateral position (1 = leftmost), as a video tracker would assign it. Only the main sections and the junctions
between them are recorded: a vehicle leaving by an off-ramp ends its track at the auxiliary lane's end.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..io.ngsim_format import STOPPED_HEADWAY, write_txt
from ..spec import FT
from .scenarios import Scenario, base_type_id

__all__ = ["FCD_ATTRIBUTES", "fcd_to_ngsim", "write_ngsim", "lane_changes"]

#: the FCD attributes SUMO is asked for
FCD_ATTRIBUTES = ("id", "x", "y", "speed", "acceleration", "lane", "type")


@dataclass
class Converted:
    columns: dict  #: NGSIM column name -> numpy array, rows sorted by (Vehicle_ID, Frame_ID)
    sumo_ids: list  #: SUMO vehicle id of every Vehicle_ID (index Vehicle_ID - 1)


def _codes(column: pa.ChunkedArray) -> "tuple[np.ndarray, list]":
    """Integer codes and the dictionary of a dictionary-encoded (or plain string) column."""
    if not pa.types.is_dictionary(column.type):
        column = column.dictionary_encode()
    column = column.unify_dictionaries()
    dictionary = column.chunk(0).dictionary.to_pylist() if column.num_chunks else []
    codes = (
        np.concatenate([c.indices.to_numpy(zero_copy_only=False).astype(np.int64, copy=False) for c in column.chunks])
        if column.num_chunks
        else np.zeros(0, np.int64)
    )
    return codes, dictionary


def _float(column: pa.ChunkedArray) -> np.ndarray:
    return column.to_numpy().astype(np.float64, copy=False)


def fcd_to_ngsim(fcd: Path, scenario: Scenario, record_begin: float, step: float = 0.1) -> Converted:
    """Rows of the recorded area of ``scenario`` as NGSIM columns (feet, 0.1 s frames counted from
    ``record_begin``, front-bumper Local_Y, Local_X from the left edge)."""
    table = pq.read_table(
        fcd,
        columns=[f"vehicle_{a}" for a in FCD_ATTRIBUTES] + ["timestep_time"],
        read_dictionary=["vehicle_id", "vehicle_lane", "vehicle_type"],
    )
    lane_codes, lane_names = _codes(table["vehicle_lane"])
    x = _float(table["vehicle_x"])
    keep_lane = np.array([scenario.recorded(n) for n in lane_names], dtype=bool)
    keep = keep_lane[lane_codes] & (x >= scenario.sections[0].x0) & (x <= scenario.sections[-1].x1)
    idx = np.flatnonzero(keep)

    veh_codes, veh_names = _codes(table["vehicle_id"])
    type_codes, type_names = _codes(table["vehicle_type"])
    veh = veh_codes[idx]
    frame = np.rint((table["timestep_time"].to_numpy()[idx] - record_begin) / step).astype(np.int64) + 1
    x = x[idx]
    y = _float(table["vehicle_y"])[idx]
    speed = _float(table["vehicle_speed"])[idx]
    accel = _float(table["vehicle_acceleration"])[idx]
    vtype = type_codes[idx]

    # Vehicle_ID 1, 2, ... in order of first appearance in the recorded area (ties: SUMO's order in the output)
    first = np.full(len(veh_names), np.iinfo(np.int64).max)
    np.minimum.at(first, veh, frame * len(veh_names) + veh)
    present = np.flatnonzero(first != np.iinfo(np.int64).max)
    order = present[np.argsort(first[present], kind="stable")]
    new_id = np.zeros(len(veh_names), np.int64)
    new_id[order] = np.arange(1, len(order) + 1)
    vid = new_id[veh]

    # rows by (vehicle, frame), through one integer key
    if len(frame):
        f0 = frame.min()
        rows = np.argsort(vid * (frame.max() - f0 + 1) + (frame - f0), kind="stable")
    else:
        rows = np.zeros(0, np.int64)
    vid, frame, x, y, speed, accel, vtype = (a[rows] for a in (vid, frame, x, y, speed, accel, vtype))
    n = len(vid)
    if n:
        starts = np.flatnonzero(np.r_[True, vid[1:] != vid[:-1]])
        counts = np.diff(np.r_[starts, n])
        # a vehicle's frames must be contiguous: no teleports, no leaving and re-entering the recorded area
        gaps = (np.diff(frame) != 1) & (vid[1:] == vid[:-1])
        if gaps.any():
            i = int(np.argmax(gaps))
            raise RuntimeError(
                f"vehicle {veh_names[order[vid[i] - 1]]} has a gap in its frames "
                f"({frame[i]} -> {frame[i + 1]}): teleported or left the recorded area"
            )
        total = np.repeat(counts, counts)
    else:
        total = np.zeros(0, np.int64)

    # a sampled driver's vType (heterogeneous scenarios) has its class's size and v_Class
    by_type = {vt.id: vt for vt in scenario.fleet()}
    unknown = [t for t in type_names if base_type_id(t) not in by_type]
    if unknown:
        raise RuntimeError(f"SUMO output has vehicle types {unknown} that the fleet does not define")
    classes = [by_type[base_type_id(t)] for t in type_names]
    t_length = np.array([vt.length for vt in classes]) / FT
    t_width = np.array([vt.width for vt in classes]) / FT
    t_class = np.array([vt.ngsim_class for vt in classes], np.int64)

    local_x = -y / FT
    local_y = (x - scenario.sections[0].x0) / FT
    lane_ft = scenario.lane_width / FT
    lane = np.clip(np.floor(local_x / lane_ft).astype(np.int64) + 1, 1, scenario.max_lane_id)
    vel = speed / FT
    length = t_length[vtype]
    preceding, following, headway = _neighbours(frame, lane, local_y, vid)
    with np.errstate(divide="ignore", invalid="ignore"):
        time_headway = np.where(
            preceding == 0, 0.0, np.where(vel > 0, headway / np.where(vel > 0, vel, 1.0), STOPPED_HEADWAY)
        )

    cols = {
        "Vehicle_ID": vid,
        "Frame_ID": frame,
        "Total_Frames": total,
        "Global_Time": frame * int(round(step * 1000)),
        "Local_X": local_x,
        "Local_Y": local_y,
        "Global_X": x / FT,
        "Global_Y": y / FT,
        "v_Length": length,
        "v_Width": t_width[vtype],
        "v_Class": t_class[vtype],
        "v_Vel": vel,
        "v_Acc": accel / FT,
        "Lane_ID": lane,
        "Preceding": preceding,
        "Following": following,
        "Space_Headway": headway,
        "Time_Headway": np.minimum(time_headway, STOPPED_HEADWAY),
    }
    return Converted(columns=cols, sumo_ids=[veh_names[i] for i in order])


def _neighbours(frame, lane, local_y, vid):
    """Preceding and following vehicle in the same lane at the same frame (0 = none) and the front-to-front
    space headway to the preceding one [ft] (0 when there is none), as NGSIM defines them."""
    n = len(frame)
    preceding = np.zeros(n, np.int64)
    following = np.zeros(n, np.int64)
    headway = np.zeros(n)
    if n < 2:
        return preceding, following, headway
    # one integer key (frame, lane, Local_Y in 0.001 ft) sorts faster than a lexsort of the three
    y_milli = np.rint(local_y * 1000.0).astype(np.int64)
    y_milli -= y_milli.min()
    lane_bits = int(lane.max()).bit_length()
    y_bits = max(int(y_milli.max()).bit_length(), 1)
    if int(frame.max()).bit_length() + lane_bits + y_bits > 62:
        o = np.lexsort((vid, local_y, lane, frame))
    else:
        o = np.argsort((frame << (lane_bits + y_bits)) | (lane << y_bits) | y_milli, kind="stable")
    same = (frame[o][1:] == frame[o][:-1]) & (lane[o][1:] == lane[o][:-1])
    ahead, behind = o[1:][same], o[:-1][same]  # `ahead` has the larger Local_Y
    preceding[behind] = vid[ahead]
    following[ahead] = vid[behind]
    headway[behind] = local_y[ahead] - local_y[behind]
    return preceding, following, headway


def lane_changes(columns: dict) -> "tuple[int, int]":
    """(left, right) lane changes: steps of Lane_ID between consecutive frames of a vehicle."""
    same = columns["Vehicle_ID"][1:] == columns["Vehicle_ID"][:-1]
    d = np.diff(columns["Lane_ID"])[same]
    return int((d < 0).sum()), int((d > 0).sum())


def write_ngsim(columns: dict, path: Path) -> int:
    """Write the columns as an NGSIM ``.txt`` (:func:`pip_native.io.ngsim_format.write_txt`); returns bytes."""
    return write_txt(columns, path)
