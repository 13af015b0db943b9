"""Lane topology in the prediction: targets in a lane that ends are expected to leave it before its end.

A predictor learns from histories; a ramp vehicle in an acceleration lane that has not yet started to merge is
predicted to keep its lane, straight through the lane's end (and, in the closed loop, it then merges at the last
moment into the ego). The planner knows where each lane ends (:attr:`Scene.lane_ends`), so between the prediction
and the risk (:meth:`pip_native.planning.Planner.score`) :func:`expect_merges` corrects it, for every predictor:

* a target's lane is the lane whose centre is nearest its position at t, among the lanes there (the road's
  lanes that exist at the target's own position, :attr:`Scene.road_lanes`; without them the scene's lanes, those
  at the ego's position); the lanes that end are those with a finite end; a lane that goes on as an exit
  (:attr:`Scene.lane_exits`, ``RoadLanes.exit``) is not left: its targets may take the exit;
* the lane it merges into is the adjacent lane that runs on further (the one that does not end, else the one that
  ends later; between two such, the one that ends later, then the left one);
* a predicted mode (of any candidate) "runs past the end" when the target's front comes within ``margin`` metres
  of the lane's end at some step while its mean is still nearest the ending lane's centre. Its deadline is the
  first such step, t_d = (s_d + 1) dt;
* such a mode's lateral mean x(t) is blended into the merge lane's centre c with the quintic smoothstep
  q(u) = 10 u^3 - 15 u^4 + 6 u^5 (zero lateral speed and acceleration change at both ends):
  x'(t) = x(t) + (c - x(t)) q(u), u = clip((t - t_s) / d, 0, 1), d = max(min(``duration``, t_d), 1.875 |c - x0| /
  ``max_lateral_speed``), t_s = max(t_d - d, 0): the move takes ``duration`` seconds and is complete at the
  deadline (it starts at once when the deadline is nearer than that, and when even that would be faster than
  ``max_lateral_speed`` it ends after the deadline);
* the moved x' is then followed step by step no faster sideways than ``max_lateral_speed`` and than
  tan(``max_heading_deg``) times the step's longitudinal displacement: the risk takes each box's heading from the
  displacement, so no box turns across the road, and a car standing at its lane's end stays in it;
* everything else is kept: the longitudinal means, the sigmas and rho, the mode probabilities, the modes that
  leave the lane or stop before its end, the targets in lanes that do not end, shapes and dtypes.

A target already past its lane's end (a recording where the lane id lags behind the merge) is left as predicted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import as_float, as_scalar
from ..spec import SPEC
from .predict import CandidatePrediction
from .scene import Scene

__all__ = ["MergeOptions", "merge_lanes", "expect_merges", "smoothstep"]

_PEAK = 1.875  # the quintic smoothstep's peak slope (at u = 1/2)


@dataclass(frozen=True)
class MergeOptions:
    """How :func:`expect_merges` moves targets out of lanes that end."""

    enabled: bool = True
    """False: the predictions are used as the predictor gives them."""
    margin: float = 5.0
    """[m] the target's front is to be out of the ending lane this far before the lane's end."""
    duration: float = 3.0
    """[s] the lateral move's duration (shorter when the deadline is nearer than this)."""
    max_lateral_speed: float = 3.5
    """[m/s] the move's lateral speed at most: a move that would be faster takes longer, finishing after the
    deadline (a car queued at the end of its lane does not jump a lane in one step)."""
    max_heading_deg: float = 20.0
    """[deg] at most this far off the road's direction (lateral step at most tan(angle) times the step's
    longitudinal one): the risk takes each box's heading from its step's displacement, so a slow or standing car
    moves sideways only as fast as it moves on, and never lies across the lane it merges into."""


def smoothstep(u) -> np.ndarray:
    """The quintic 10 u^3 - 15 u^4 + 6 u^5 of ``u`` clipped to [0, 1]: 0 to 1 with zero slope and curvature at
    both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def merge_lanes(lanes, lane_ends) -> np.ndarray:
    """(L,) int64: for each lane that ends, the index of the adjacent lane a vehicle in it merges into (the one
    that runs on further; on a tie the left one, the lower index); -1 for a lane that does not end, or one whose
    neighbours end no later than it does."""
    lanes = as_float("lanes", lanes, ndim=1)
    ends = as_float("lane_ends", lane_ends, shape=lanes.shape, finite=False)
    if np.any(np.isnan(ends)):
        raise ValueError("`lane_ends` has a NaN (use inf for a lane that does not end)")
    out = np.full(lanes.shape[0], -1, dtype=np.int64)
    for i in np.flatnonzero(np.isfinite(ends)):
        best = -1
        for j in (i - 1, i + 1):
            if 0 <= j < lanes.shape[0] and ends[j] > ends[i] and (best < 0 or ends[j] > ends[best]):
                best = j
        out[i] = best
    return out


def _check(options: MergeOptions) -> MergeOptions:
    if not isinstance(options, MergeOptions):
        raise TypeError(f"`options` must be a MergeOptions; got {type(options).__name__}")
    as_scalar("options.margin", options.margin, minimum=0.0)
    as_scalar("options.duration", options.duration, positive=True)
    as_scalar("options.max_lateral_speed", options.max_lateral_speed, positive=True)
    as_scalar("options.max_heading_deg", options.max_heading_deg, positive=True)
    if not options.max_heading_deg < 90.0:
        raise ValueError(f"`options.max_heading_deg` must be < 90; got {options.max_heading_deg}")
    return options


def _target_lanes(scene: Scene, into_road) -> "tuple":
    """Per target: the road's lanes (centres (R,)), the index of the target's lane among them, where that lane
    ends and the lane it merges into (-1: none). A target's lane is looked up where the target is (among the road's
    lanes that exist there, :attr:`Scene.road_lanes`), else among the scene's lanes (those at the ego's position)."""
    pos = scene.target_position
    road = scene.road_lanes
    if road is None:
        centre = np.asarray(scene.lanes, dtype=np.float64)
        ends = np.asarray(scene.lane_ends, dtype=np.float64)
        exits = np.zeros(centre.shape, bool) if scene.lane_exits is None else np.asarray(scene.lane_exits, bool)
        present = np.ones((pos.shape[0], centre.shape[0]), dtype=bool)
    else:
        centre, ends, exits = road.centre, road.end, road.exit
        present = road.present(pos[:, 1])
        present[~present.any(axis=1)] = True  # off every lane: the nearest of all
    gap = np.where(present, np.abs(pos[:, 0, None] - centre[None, :]), np.inf)
    lane = gap.argmin(axis=1)  # (M,)
    into = np.full(lane.shape, -1, dtype=np.int64)
    for m, k in enumerate(lane):
        if exits[k]:
            continue  # it may leave by the exit: it need not merge
        masked = np.where(present[m], ends, -np.inf)  # a neighbour not there yet (or no more) is no merge lane
        into[m] = into_road(centre, masked)[k]
    return centre, lane, ends[lane], into


def _capped(x, x0, y_step, cap, tan_heading):
    """The lateral means ``x`` (..., T) followed step by step at most ``cap`` [m per step] sideways and at most
    ``tan_heading`` times the step's longitudinal displacement ``y_step`` (..., T): no box turns across the road."""
    limit = np.minimum(cap, tan_heading * np.abs(y_step))
    if np.all(np.abs(np.diff(x, axis=-1, prepend=np.broadcast_to(x0[..., None], x.shape[:-1] + (1,)))) <= limit):
        return x  # no step is over the caps
    out = np.empty_like(x)
    prev = np.broadcast_to(x0, x.shape[:-1]).astype(np.float64)
    for s in range(x.shape[-1]):
        prev = prev + np.clip(x[..., s] - prev, -limit[..., s], limit[..., s])
        out[..., s] = prev
    return out


def _merge_modes(traj, scene, dt, options) -> "np.ndarray | None":
    """``traj`` (N, M, K, T, 5) with the modes that run past their lane's end moved (a copy), or None if none
    does."""
    target_position, target_size = scene.target_position, scene.target_size
    lanes, lane, end, into = _target_lanes(scene, merge_lanes)
    front0 = target_position[:, 1] + 0.5 * target_size[:, 0]
    movers = np.flatnonzero((into >= 0) & (front0 < end))  # in an ending lane, not yet past its end
    if movers.size == 0:
        return None
    sub = traj[:, movers]  # (N, m', K, T, 5)
    x0 = target_position[movers, 0][None, :, None, None]
    x = sub[..., 0].astype(np.float64) + x0
    front = sub[..., 1].astype(np.float64) + front0[movers][None, :, None, None]
    in_lane = np.abs(x[..., None] - lanes).argmin(axis=-1) == lane[movers][None, :, None, None]
    late = (front >= (end[movers] - options.margin)[None, :, None, None]) & in_lane  # (N, m', K, T)
    runs = late.any(axis=-1)
    if not runs.any():
        return None
    t = dt * np.arange(1, traj.shape[3] + 1)
    t_d = dt * (late.argmax(axis=-1) + 1.0)  # (N, m', K) the deadline
    centre = lanes[into[movers]][None, :, None, None]
    # the quintic's peak lateral speed is 1.875 distance / d: no faster than max_lateral_speed (past the deadline)
    d_min = _PEAK * np.abs(centre - x0)[..., 0] / options.max_lateral_speed
    d = np.maximum(np.minimum(options.duration, t_d), d_min)
    start = np.maximum(t_d - d, 0.0)
    q = smoothstep((t - start[..., None]) / d[..., None])  # (N, m', K, T)
    rel_y = sub[..., 1].astype(np.float64)
    y_step = np.diff(rel_y, axis=-1, prepend=0.0)
    tan_heading = np.tan(np.radians(options.max_heading_deg))
    moved_x = _capped(x + (centre - x) * q, x0[..., 0], y_step, options.max_lateral_speed * dt, tan_heading) - x0
    out = np.array(traj, copy=True)
    block = out[:, movers]
    block[..., 0] = np.where(runs[..., None], moved_x, block[..., 0]).astype(traj.dtype)
    out[:, movers] = block
    return out


def expect_merges(
    scene: Scene, prediction: CandidatePrediction, options: "MergeOptions | None" = None, dt: float = SPEC.dt
) -> CandidatePrediction:
    """``prediction`` (of :func:`~pip_native.planning.predict_candidates` on ``scene``) with the targets in lanes
    that end moved into the lane they merge into before the end (the rule in this module's docstring). The same
    object when nothing changes (no lane ends known, none ends, no target in an ending lane runs past its end,
    ``options.enabled`` False); otherwise a new one, the prediction's arrays not modified. A prediction shared by
    every candidate (``conditional`` False, a read-only broadcast) stays one."""
    options = _check(MergeOptions() if options is None else options)
    if not isinstance(scene, Scene):
        raise TypeError(f"`scene` must be a Scene; got {type(scene).__name__}")
    if not isinstance(prediction, CandidatePrediction):
        raise TypeError(f"`prediction` must be a CandidatePrediction; got {type(prediction).__name__}")
    if not options.enabled or scene.lane_ends is None or scene.n_targets == 0:
        return prediction
    traj = prediction.traj
    if traj.ndim != 5 or traj.shape[1] != scene.n_targets or traj.shape[4] != 5:
        raise ValueError(
            f"`prediction.traj` must have shape (N, {scene.n_targets}, K, T, 5) for the scene's "
            f"{scene.n_targets} targets; got {traj.shape}"
        )
    road = scene.road_lanes
    into = merge_lanes(*((road.centre, road.end) if road is not None else (scene.lanes, scene.lane_ends)))
    if traj.shape[0] == 0 or not (into >= 0).any():
        return prediction
    shared = not prediction.conditional
    base = traj[:1] if shared else traj  # a shared prediction: move its one copy
    moved = _merge_modes(base, scene, float(dt), options)
    if moved is None:
        return prediction
    if shared:
        moved = np.broadcast_to(moved[0], traj.shape)
    return CandidatePrediction(moved, prediction.mode_prob, prediction.conditional)
