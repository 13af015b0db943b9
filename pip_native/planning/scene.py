"""One planning scene: the model's batch for a single ego at time t (everything but the plan), the targets'
positions and sizes, the ego's state, and the lane layout.

Road frame: x lateral (to the right, toward higher lane ids), y longitudinal (direction of travel); metres,
seconds, 5 Hz histories (t - 3 s ... t, 16 points).

* :func:`scene_from_dataset`: a recorded sample of a preprocessed dataset (its batch is what
  :meth:`pip_native.data.PiPDataset.collate` builds, so a model sees exactly its test-time input);
* :func:`scene_from_state`: live histories of every vehicle around the ego (a simulator, a tracker), placed on
  the grids with the same C++ kernel and rules as preprocessing (targets: vehicles in the ego's 25 x 5 grid with a
  full 3 s history, one per cell, the nearest; neighbours: every vehicle in a target's grid, short histories
  padded with their earliest point).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validate import as_float, as_int, as_scalar, check_finite
from ..data.batch import Batch, Neighbours, make_batch
from ..spec import SPEC

__all__ = [
    "RoadLanes",
    "Scene",
    "scene_from_dataset",
    "scene_from_state",
    "lane_centres",
    "ego_state_from_history",
    "find_scenes",
    "SCENE_KINDS",
    "HIST_STEPS",
    "FUT_STEPS",
    "DT",
]

HIST_STEPS = SPEC.history_steps
FUT_STEPS = SPEC.future_steps
DT = SPEC.dt


@dataclass(frozen=True)
class RoadLanes:
    """Every lane of a road (R lanes, left to right), wherever it exists: a target's lanes are those at its own
    position (:meth:`at`), not the ego's."""

    centre: np.ndarray  #: (R,) lane centres [m], increasing
    start: np.ndarray  #: (R,) y where each lane opens [m] (-inf: from the road's start)
    end: np.ndarray  #: (R,) y where each lane ends [m] (inf: it does not)
    exit: np.ndarray  #: (R,) bool: the lane goes on as an exit at its end (a vehicle in it need not leave it)

    def __post_init__(self):
        centre = as_float("road_lanes.centre", self.centre, ndim=1)
        check_finite("road_lanes.centre", centre)
        if centre.size == 0 or np.any(np.diff(centre) <= 0):
            raise ValueError("`road_lanes.centre` must hold at least one lane centre, strictly increasing")
        r = centre.shape[0]
        start = as_float("road_lanes.start", self.start, shape=(r,), finite=False)
        end = as_float("road_lanes.end", self.end, shape=(r,), finite=False)
        if np.any(np.isnan(start)) or np.any(np.isnan(end)):
            raise ValueError("`road_lanes.start` / `road_lanes.end` has a NaN (use -inf / inf for an open end)")
        if np.any(start >= end):
            raise ValueError("`road_lanes`: every lane must start before it ends")
        exit_ = np.asarray(self.exit)
        if exit_.shape != (r,) or exit_.dtype != np.bool_:
            raise ValueError(f"`road_lanes.exit` must be a bool array of shape ({r},); got {exit_.dtype} {exit_.shape}")
        for name, value in (("centre", centre), ("start", start), ("end", end), ("exit", exit_)):
            object.__setattr__(self, name, value)

    def present(self, y) -> np.ndarray:
        """(..., R) bool: whether each lane exists at longitudinal positions ``y`` (...)."""
        y = np.asarray(y, dtype=np.float64)[..., None]
        return (y >= self.start) & (y < self.end)


@dataclass
class Scene:
    """What a planning cycle needs about the world at time t (M targets)."""

    batch: Batch  #: model input for one sample (B = 1), without a plan (``batch.plan`` None)
    target_position: np.ndarray  #: (M, 2) targets' (x, y) at t [m]
    target_size: np.ndarray  #: (M, 2) (length, width) [m]
    target_id: np.ndarray  #: (M,) vehicle ids
    target_history: np.ndarray  #: (M, 16, 2) absolute positions t - 3 s ... t
    ego_history: np.ndarray  #: (16, 2) absolute positions t - 3 s ... t
    ego_size: np.ndarray  #: (2,) (length, width) [m]
    ego_state: np.ndarray  #: (6,) (x, vx, ax, y, v, a): the lattice's start state
    lanes: np.ndarray  #: (L,) lane centres [m], increasing
    current_lane: int  #: index into ``lanes``
    road_bounds: tuple  #: (left, right) [m]
    time: float = 0.0  #: [s]
    ego_id: int = -1
    ego_future: "np.ndarray | None" = None  #: (25, 2) recorded future (dataset scenes)
    target_future: "np.ndarray | None" = None  #: (M, 25, 2) recorded futures, NaN where the track ends
    lane_ends: "np.ndarray | None" = None  #: (L,) where each lane ends [m] (inf: it does not); None: unknown
    lane_exits: "np.ndarray | None" = None  #: (L,) bool: the lane goes on as an exit at its end; None: none does
    road_lanes: "RoadLanes | None" = None  #: every lane of the road (to look targets' lanes up where they are)
    others_position: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  #: (V, 2) non-targets at t
    others_size: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    meta: dict = field(default_factory=dict)

    @property
    def n_targets(self) -> int:
        return int(self.target_position.shape[0])

    def to(self, device) -> "Scene":
        """The scene with its batch on ``device``."""
        return Scene(**{**self.__dict__, "batch": self.batch.to(device)})


def lane_centres(lat: np.ndarray, lane: np.ndarray) -> "tuple[np.ndarray, np.ndarray]":
    """Lane ids present and their centres: the median lateral position of the rows in each lane."""
    lat = np.asarray(lat, dtype=np.float64)
    lane = np.asarray(lane, dtype=np.int64)
    order = np.lexsort((lat, lane))
    lane_s, lat_s = lane[order], lat[order]
    ids, start, count = np.unique(lane_s, return_index=True, return_counts=True)
    lo = lat_s[start + (count - 1) // 2]
    hi = lat_s[start + count // 2]
    return ids, 0.5 * (lo + hi)


def ego_state_from_history(hist: np.ndarray, dt: float = DT) -> np.ndarray:
    """(x, vx, ax, y, v, a) at the last point of a (>= 3, 2) history: second-order backward differences."""
    p0, p1, p2 = hist[-1], hist[-2], hist[-3]
    vel = (3.0 * p0 - 4.0 * p1 + p2) / (2.0 * dt)
    acc = (p0 - 2.0 * p1 + p2) / (dt * dt)
    return np.array([p0[0], vel[0], acc[0], p0[1], max(vel[1], 0.0), acc[1]])


#: lane ids whose centres are closer than this are one lane for the planner [m] (a lane renumbered along the road)
MIN_LANE_SPACING = 1.0


def _road_lanes(ds, road: int) -> "tuple[np.ndarray, np.ndarray, np.ndarray]":
    """Lane ids, centres and ends of a road, ordered left to right by centre (not by id: on an arterial a turn
    bay numbered 11 lies left of lane 1). A lane ends where its last row is, if that is more than 50 m before the
    road's last row (an acceleration lane, a lane drop); otherwise it runs to the end of the recording. Lane ids
    whose centres lie within MIN_LANE_SPACING of the previous one are merged into it (the id with more rows
    names it; the later end counts), so the centres are strictly increasing. A road without rows has no lanes,
    which :func:`scene_from_dataset` refuses with a clear error."""
    cache = ds.__dict__.setdefault("_lane_cache", {})
    if road not in cache:
        a = ds.arrays
        rows = np.flatnonzero(a["row_road"] == road)
        ids, centres = lane_centres(a["row_lat"][rows], a["row_lane"][rows])
        lon, lane = a["row_lon"][rows], a["row_lane"][rows].astype(np.int64)
        pos = np.searchsorted(ids, lane)
        ends = np.full(ids.shape[0], -np.inf)
        np.maximum.at(ends, pos, lon)
        ends[ends > (lon.max() if lon.size else 0.0) - 50.0] = np.inf
        count = np.bincount(pos, minlength=ids.shape[0])
        order = np.argsort(centres, kind="stable")
        ids, centres, ends, count = ids[order], centres[order], ends[order], count[order]
        keep_ids, keep_c, keep_e, keep_n = [], [], [], []
        for i, c, e, k in zip(ids, centres, ends, count):
            if keep_c and c - keep_c[-1] < MIN_LANE_SPACING:
                keep_e[-1] = max(keep_e[-1], e)
                if k > keep_n[-1]:
                    keep_ids[-1], keep_c[-1], keep_n[-1] = i, c, k
                continue
            keep_ids.append(i), keep_c.append(c), keep_e.append(e), keep_n.append(k)
        cache[road] = (
            np.array(keep_ids, dtype=np.int64),
            np.array(keep_c, dtype=np.float64),
            np.array(keep_e, dtype=np.float64),
        )
    return cache[road]


def scene_from_dataset(ds, index: int, lanes=None, road_bounds=None) -> Scene:
    """The scene of sample ``index`` of a :class:`pip_native.data.PiPDataset` split (``ds[index]``), with the
    recorded futures. ``lanes``: lane centres; None estimates them from the road's rows (median lateral position
    per lane id). ``road_bounds``: None takes the outer lane centres -/+ half the smallest lane spacing."""
    from ..kernels.lattice import default_road_bounds

    sample = ds[index]
    batch = ds.collate([sample])
    a = ds.arrays
    ego = int(a["sample_row"][sample])
    trow = batch.target_row.numpy()
    xy = lambda rows: np.stack((a["row_lat"][rows], a["row_lon"][rows]), axis=-1)  # noqa: E731
    hist_idx = np.arange(-(HIST_STEPS - 1), 1)
    fut_idx = np.arange(1, FUT_STEPS + 1)
    ego_hist = xy(ego + hist_idx)
    target_pos = xy(trow)
    target_hist = xy(trow[:, None] + hist_idx[None, :])
    after = a["row_after"][trow].astype(np.int64)
    target_fut = xy(trow[:, None] + np.minimum(fut_idx[None, :], after[:, None]))
    target_fut[fut_idx[None, :] > after[:, None]] = np.nan
    road = int(a["row_road"][ego])
    lane_ends = None
    if lanes is None:
        _, lanes, lane_ends = _road_lanes(ds, road)
    lanes = as_float("lanes", lanes, ndim=1)
    state = ego_state_from_history(ego_hist)
    bounds = (
        default_road_bounds(lanes) if road_bounds is None else tuple(as_float("road_bounds", road_bounds, shape=(2,)))
    )
    # the other vehicles at t that are not targets (drawn in figures, not predicted)
    frame = int(a["row_frame"][ego])
    road_rows = np.flatnonzero((a["row_road"] == road) & (a["row_frame"] == frame))
    others = np.setdiff1d(road_rows, np.concatenate([trow, [ego]]))
    near = np.abs(a["row_lon"][others] - a["row_lon"][ego]) < 120.0
    others = others[near]
    return Scene(
        batch=batch.replace(plan=None),
        target_position=target_pos,
        target_size=np.stack((a["row_length"][trow], a["row_width"][trow]), -1).astype(np.float64),
        target_id=a["row_vehicle"][trow].astype(np.int64),
        target_history=target_hist,
        ego_history=ego_hist,
        ego_size=np.array([a["row_length"][ego], a["row_width"][ego]], dtype=np.float64),
        ego_state=state,
        lanes=lanes,
        current_lane=int(np.abs(lanes - state[0]).argmin()),
        road_bounds=(float(bounds[0]), float(bounds[1])),
        time=frame * DT,
        ego_id=int(a["row_vehicle"][ego]),
        ego_future=xy(ego + fut_idx),
        target_future=target_fut,
        lane_ends=lane_ends,
        others_position=xy(others),
        others_size=np.stack((a["row_length"][others], a["row_width"][others]), -1).astype(np.float64),
        meta={"road": ds.road_names[road], "sample": int(sample), "index": int(index)},
    )


def _padded(hist: np.ndarray, n_hist: np.ndarray) -> np.ndarray:
    """Histories with the steps before the first valid one set to the first valid point."""
    first = HIST_STEPS - 1 - n_hist  # index of the earliest valid point
    idx = np.maximum(np.arange(HIST_STEPS)[None, :], first[:, None])
    return np.take_along_axis(hist, idx[..., None], axis=1)


def scene_from_state(
    history,
    n_history,
    size,
    ego: int,
    lanes,
    lane=None,
    ids=None,
    road_bounds=None,
    time: float = 0.0,
    grid: str = "both",
    lane_ends=None,
    lane_exits=None,
    road_lanes: "RoadLanes | None" = None,
) -> Scene:
    """A scene from live histories of V vehicles (the ego among them).

    ``history`` (V, 16, 2): absolute (x, y) at t - 3 s ... t (5 Hz); ``n_history`` (V,): how many steps before t
    are valid (0 .. 15; the earlier entries are ignored, padded with the earliest valid point); ``size`` (V, 2)
    (length, width); ``ego``: the ego's index; ``lanes`` (L,) lane centres; ``lane`` (V,) lane ids (1 = leftmost;
    needed for the CS-LSTM lane grid, ``grid`` "lane" or "both"); ``ids`` (V,) vehicle ids (default 0..V-1).
    ``lane_ends`` (L,): where each lane ends [m] (inf: it does not), for the planner's cost; ``lane_exits`` (L,)
    bool: which of them go on as an exit (targets in it need not leave it; None: none does); ``road_lanes``: the
    road's every lane (:class:`RoadLanes`), to look each target's lane up at its own position. Targets need a full
    history (n_history == 15). The ego's state for the lattice comes from its last three
    points, so it needs n_history >= 2.
    """
    from ..kernels.grid import place_on_grid
    from ..kernels.lattice import default_road_bounds

    hist = as_float("history", history, ndim=3, finite=False)
    v = hist.shape[0]
    if hist.shape[1:] != (HIST_STEPS, 2):
        raise ValueError(f"`history` must have shape (V, {HIST_STEPS}, 2); got {hist.shape}")
    if v == 0:
        raise ValueError("`history` is empty: a scene needs at least the ego")
    n_hist = as_int("n_history", n_history, shape=(v,))
    if np.any((n_hist < 0) | (n_hist > HIST_STEPS - 1)):
        raise ValueError(f"`n_history` must be in [0, {HIST_STEPS - 1}]")
    ego = as_scalar("ego", ego, integer=True, minimum=0)
    if ego >= v:
        raise ValueError(f"`ego` ({ego}) is out of range for {v} vehicles")
    if n_hist[ego] < 2:
        raise ValueError("the ego needs at least 2 steps of history (its velocity and acceleration)")
    hist = _padded(hist, n_hist)
    check_finite("history", hist)
    size = as_float("size", size, shape=(v, 2))
    check_finite("size", size)
    if np.any(size <= 0):
        raise ValueError("`size` must be > 0 (length, width) [m]")
    lanes = as_float("lanes", lanes, ndim=1)
    if lanes.size == 0:
        raise ValueError("`lanes` must hold at least one lane centre (no lanes: nothing to plan on)")
    check_finite("lanes", lanes)
    if grid not in ("pip", "lane", "both"):
        raise ValueError(f"`grid` must be 'pip', 'lane' or 'both'; got {grid!r}")
    if grid in ("lane", "both"):
        if lane is None:
            raise ValueError("`lane` (lane ids) is needed for the CS-LSTM lane grid (grid='lane' or 'both')")
        lane = as_int("lane", lane, shape=(v,))
    ids = np.arange(v, dtype=np.int64) if ids is None else as_int("ids", ids, shape=(v,))
    if lane_ends is not None:
        lane_ends = as_float("lane_ends", lane_ends, shape=(lanes.shape[0],), finite=False)
        if np.any(np.isnan(lane_ends)):
            raise ValueError("`lane_ends` has a NaN (use inf for a lane that does not end)")
    if lane_exits is not None:
        lane_exits = np.asarray(lane_exits)
        if lane_exits.shape != lanes.shape or lane_exits.dtype != np.bool_:
            raise ValueError(
                f"`lane_exits` must be a bool array of shape {lanes.shape}; got {lane_exits.dtype} {lane_exits.shape}"
            )
    if road_lanes is not None and not isinstance(road_lanes, RoadLanes):
        raise TypeError(f"`road_lanes` must be a RoadLanes; got {type(road_lanes).__name__}")

    frame = np.zeros(v, dtype=np.int64)
    x = np.ascontiguousarray(hist[:, -1, 0])
    y = np.ascontiguousarray(hist[:, -1, 1])
    pl = place_on_grid(frame, x, y, np.array([ego]), kind="pip")
    keep = n_hist[pl.other] >= HIST_STEPS - 1
    trow, tcell = pl.other[keep], pl.cell[keep]
    pos = hist[:, -1, :]
    txy = pos[trow]
    nt = trow.shape[0]

    def neighbours(kind) -> Neighbours:
        nb = place_on_grid(frame, x, y, trow, lane=lane if kind == "lane" else None, kind=kind)
        h = (hist[nb.other] - txy[nb.query][:, None, :]).astype(np.float32)
        return Neighbours(h, nb.query, nb.other, nb.cell)

    # a live scene has no recorded future and no plan: the labels and the plan stay None
    batch = make_batch(
        target_hist=hist[trow] - txy[:, None, :],
        target_sample=np.zeros(nt, dtype=np.int64),
        target_cell=tcell,
        target_row=trow,
        sample_row=np.array([ego], dtype=np.int64),
        pip=neighbours("pip") if grid in ("pip", "both") else None,
        lane=neighbours("lane") if grid in ("lane", "both") else None,
    )
    state = ego_state_from_history(hist[ego][HIST_STEPS - 1 - min(int(n_hist[ego]), HIST_STEPS - 1) :])
    bounds = (
        default_road_bounds(lanes) if road_bounds is None else tuple(as_float("road_bounds", road_bounds, shape=(2,)))
    )
    others = np.setdiff1d(np.arange(v), np.concatenate([trow, [ego]]))
    return Scene(
        batch=batch,
        target_position=txy.copy(),
        target_size=size[trow].copy(),
        target_id=ids[trow],
        target_history=hist[trow].copy(),
        ego_history=hist[ego].copy(),
        ego_size=size[ego].copy(),
        ego_state=state,
        lanes=lanes,
        current_lane=int(np.abs(lanes - state[0]).argmin()),
        road_bounds=(float(bounds[0]), float(bounds[1])),
        time=float(time),
        ego_id=int(ids[ego]),
        lane_ends=lane_ends,
        lane_exits=lane_exits,
        road_lanes=road_lanes,
        others_position=pos[others].copy(),
        others_size=size[others].copy(),
    )


def _ends(ds, road: np.ndarray, lane: np.ndarray) -> np.ndarray:
    """(S,) bool: whether lane id ``lane[i]`` of road ``road[i]`` ends (:func:`_road_lanes`; a lane id merged
    into a neighbour's by MIN_LANE_SPACING, or not on the road, counts as not ending)."""
    out = np.zeros(lane.shape[0], dtype=bool)
    for r in np.unique(road):
        ids, _, ends = _road_lanes(ds, int(r))
        ending = ids[np.isfinite(ends)]
        sel = road == r
        out[sel] = np.isin(lane[sel], ending)
    return out


#: kinds of scene that :func:`find_scenes` looks for
SCENE_KINDS = ("merge", "slow-leader", "lane-change", "busy")


def find_scenes(ds, kind: str, n: int = 1, min_targets: int = 2) -> list:
    """Indices (into the split ``ds``) of up to ``n`` samples of a kind, spread over the split:

    * "merge": the ego is in the road's highest-numbered lane (an on-ramp's acceleration lane, in the SUMO merge
      scenario; on an arterial such as NGSIM Peachtree, a turn bay: few or no merges) and is in another lane 5 s
      later;
    * "slow-leader": a target in the ego's lane ahead of it, at least 3 m/s slower than the ego;
    * "lane-change": the ego changes lane within the 5 s between two lanes that do not end (on the main road:
      not a merge from an acceleration lane, not out of a lane that drops; see :func:`_road_lanes`);
    * "busy": the most targets.

    Samples with fewer than ``min_targets`` targets are left out. Returns fewer than ``n`` (maybe none) when
    the split has fewer such samples."""
    from ..data.dataset import flat_ranges

    if kind not in SCENE_KINDS:
        raise ValueError(f"`kind` must be one of {SCENE_KINDS}; got {kind!r}")
    a = ds.arrays
    samples = ds.indices
    ego = a["sample_row"][samples]
    off = a["target_offsets"]
    n_targets = off[samples + 1] - off[samples]
    ok = n_targets >= min_targets
    lane_now = a["row_lane"][ego].astype(np.int64)
    lane_later = a["row_lane"][ego + FUT_STEPS].astype(np.int64)
    if kind == "busy":
        order = np.argsort(-n_targets, kind="stable")
        return [int(i) for i in order[ok[order]][:n]]
    if kind in ("merge", "lane-change"):
        mask = ok & (lane_later != lane_now)
        if kind == "lane-change":
            road = a["row_road"][ego].astype(np.int64)
            mask &= ~_ends(ds, road, lane_now) & ~_ends(ds, road, lane_later)
        if kind == "merge":
            road = a["row_road"][ego].astype(np.int64)
            top = np.full(len(ds.road_names), np.iinfo(np.int64).min, dtype=np.int64)  # a road without rows:
            np.maximum.at(top, a["row_road"].astype(np.int64), a["row_lane"].astype(np.int64))  # no merges
            mask &= lane_now == top[road]
    else:
        # a slower target ahead in the ego's lane: same lane id, ahead, within the grid
        flat, tflat = flat_ranges(off[samples], off[samples + 1])
        trow = a["target_row"][flat]
        ahead = (a["row_lon"][trow] > a["row_lon"][ego[tflat]]) & (a["row_lane"][trow] == lane_now[tflat])
        slower = a["row_speed"][trow] < a["row_speed"][ego[tflat]] - 3.0
        mask = np.zeros(samples.shape[0], dtype=bool)
        mask[tflat[ahead & slower]] = True
        mask &= ok
    idx = np.flatnonzero(mask)
    if idx.size <= n:
        return [int(i) for i in idx]
    pick = np.linspace(0, idx.size - 1, n).round().astype(np.int64)  # spread over the split
    return [int(i) for i in idx[pick]]
