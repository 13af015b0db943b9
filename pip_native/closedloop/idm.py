"""The closed loop's rule-based anchor: IDM for the speed and MOBIL for lane changes (:class:`IDMPlanner`).

It plans on the same scene as the predictive planners (:meth:`~pip_native.closedloop.traffic.Traffic.scene`): the
ego's state, the lanes at its position and where each ends (``scene.lane_ends``), and the position, velocity and
size of every vehicle within the scene's window (``scene.meta["vehicles"]``, the ego first). No prediction: the
others are taken as they are now.

* Speed (IDM, Treiber et al. 2000): the acceleration toward the desired speed behind the leader in every lane the
  ego's box overlaps (and the lane it changes to), the smallest of them; the end of a lane that ends is a standing
  virtual obstacle, so the ego stops before it rather than driving off its lane.
* Lane changes (MOBIL, Kesting et al. 2007): to a neighbouring lane when the ego's gain plus ``politeness`` times
  the gain of the two followers concerned exceeds ``threshold``, and the new follower need not brake harder than
  ``safe_decel``; never into a lane that ends unless its own does, never across the ramp's barrier
  (:meth:`~pip_native.closedloop.road.RoadGeometry.forbidden` along the first 3 s of the manoeuvre). In a lane
  that ends, a change toward the lane the ego must reach is mandatory: taken whenever it is safe, the accepted
  braking of the new follower rising from ``safe_decel`` to ``urgent_decel`` over the last ``urgency_distance``
  before the end.
* The plan (what the loop executes, :func:`~pip_native.closedloop.motion.advance`): constant acceleration along
  the road and a critically damped approach (rate ``lateral_rate``, at most ``max_lat_accel``) to the target lane's
  centre, sampled at t + 0.2 ... t + 5 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..spec import SPEC
from .road import RoadGeometry

__all__ = ["IDMOptions", "IDMPlanner", "IDMPlan", "idm_acceleration"]

_T = SPEC.dt * np.arange(1, SPEC.future_steps + 1)  # the plan's sample times, t + 0.2 ... t + 5 s
#: [m] how far a box must reach into a lane to count as in it
IN_LANE = 0.3
#: [m], [m/s]: a lane change is over when the ego is this close to the target lane's centre and moves laterally
#: slower than this
DONE_OFFSET = DONE_SPEED = 0.25
#: [s] of a lane change's plan checked against the road's forbidden areas before it starts
CHECK_AHEAD = 3.0


@dataclass(frozen=True)
class IDMOptions:
    """IDM and MOBIL parameters (speeds in m/s, accelerations in m/s^2, times in s, lengths in m)."""

    desired_speed: float = 30.0
    time_headway: float = 1.5
    min_gap: float = 2.0
    accel: float = 1.5
    comfort_decel: float = 2.0
    delta: float = 4.0
    max_brake: float = 8.0  #: the IDM deceleration is capped here
    politeness: float = 0.3
    threshold: float = 0.1
    safe_decel: float = 3.0
    urgent_decel: float = 4.5
    urgency_distance: float = 150.0
    lateral_rate: float = 1.2  #: [1/s] of the critically damped lateral approach
    max_lat_accel: float = 1.5

    def __post_init__(self):
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"IDMOptions.{name} must be a finite number; got {value!r}")
            if value < 0 or (value == 0 and name != "politeness"):
                raise ValueError(f"IDMOptions.{name} must be {'>= 0' if name == 'politeness' else '> 0'}; got {value}")


def idm_acceleration(v, v_lead, gap, o: IDMOptions) -> float:
    """IDM's acceleration at speed ``v`` behind a leader at ``v_lead`` with bumper gap ``gap`` (inf: free road),
    capped to [-max_brake, accel]."""
    free = 1.0 - (max(v, 0.0) / o.desired_speed) ** o.delta
    if math.isinf(gap):
        inter = 0.0
    else:
        s_star = o.min_gap + max(
            0.0, v * o.time_headway + v * (v - v_lead) / (2.0 * math.sqrt(o.accel * o.comfort_decel))
        )
        inter = (s_star / max(gap, 0.1)) ** 2
    return float(min(max(o.accel * (free - inter), -o.max_brake), o.accel))


@dataclass
class IDMPlan:
    """One cycle's plan: (25, 2) positions at t + 0.2 ... t + 5 s, the commanded acceleration, the target lane."""

    plan: np.ndarray
    accel: float
    target_lane: int
    lane_change: bool
    choice: int = 0
    n_candidates: int = 1


class IDMPlanner:
    """IDM + MOBIL on the closed loop's scenes (module docstring); :meth:`reset` at the start of an episode."""

    def __init__(self, geometry: RoadGeometry, options: "IDMOptions | None" = None):
        self.geometry = geometry
        self.options = IDMOptions() if options is None else options
        if not isinstance(self.options, IDMOptions):
            raise TypeError(f"`options` must be IDMOptions; got {type(self.options).__name__}")
        self.reset()

    def reset(self) -> None:
        self.target: "int | None" = None

    # ---- the scene's vehicles per lane ----------------------------------------------------------------------

    def _in_lane(self, x, width, lane: int) -> np.ndarray:
        w = self.geometry.lane_width
        reach = np.minimum(x + 0.5 * width, lane * w) - np.maximum(x - 0.5 * width, (lane - 1) * w)
        return reach > IN_LANE

    def _neighbours(self, veh, lane: int, y: float, length: float):
        """(leader gap, leader speed, follower index or None, follower gap) in ``lane`` for an ego centred at
        ``y``; the lane's end is a standing leader."""
        pos, vel, size = veh["position"][1:], veh["velocity"][1:], veh["size"][1:]
        inside = self._in_lane(pos[:, 0], size[:, 1], lane)
        front, rear = y + 0.5 * length, y - 0.5 * length
        gaps_ahead = pos[:, 1] - 0.5 * size[:, 0] - front
        gaps_behind = rear - (pos[:, 1] + 0.5 * size[:, 0])
        ahead = inside & (pos[:, 1] >= y)
        behind = inside & (pos[:, 1] < y)
        lead_gap, lead_v = math.inf, 0.0
        if ahead.any():
            i = np.flatnonzero(ahead)[np.argmin(gaps_ahead[ahead])]
            lead_gap, lead_v = float(gaps_ahead[i]), float(vel[i, 1])
        end = self.geometry.lane_end[lane - 1]
        if end - front < lead_gap:
            lead_gap, lead_v = end - front, 0.0
        follower, f_gap = None, math.inf
        if behind.any():
            follower = int(np.flatnonzero(behind)[np.argmin(gaps_behind[behind])])
            f_gap = float(gaps_behind[follower])
        return lead_gap, lead_v, follower, f_gap

    # ---- one cycle ------------------------------------------------------------------------------------------

    def plan(self, scene) -> IDMPlan:
        g, o = self.geometry, self.options
        veh = scene.meta.get("vehicles")
        if veh is None:
            raise ValueError("the IDM planner needs scene.meta['vehicles'] (the closed loop's Traffic.scene)")
        x, vx, _, y, v, _ = map(float, scene.ego_state)
        length, width = map(float, scene.ego_size)
        lanes_here = set(g.lane_ids_at(y).tolist())
        current = int(g.lane_of(x))
        if self.target is not None:
            done = abs(x - (self.target - 0.5) * g.lane_width) < DONE_OFFSET and abs(vx) < DONE_SPEED
            if done or self.target not in lanes_here:
                self.target = None
        if self.target is None:
            self.target = self._mobil(veh, current, x, vx, y, v, length, width, lanes_here)
        target = self.target
        occupied = [k for k in range(1, g.n_lanes + 1) if self._in_lane(x, width, k)] or [current]
        acc = min(
            idm_acceleration(v, lead_v, gap, o)
            for gap, lead_v, *_ in (self._neighbours(veh, k, y, length) for k in {*occupied, target})
        )
        plan = self._trajectory(x, vx, y, v, acc, (target - 0.5) * g.lane_width)
        return IDMPlan(plan, acc, target, target != current)

    def _mobil(self, veh, current, x, vx, y, v, length, width, lanes_here) -> int:
        """The lane the ego heads for: ``current`` or a neighbour MOBIL accepts (the best of them); the lane
        change's check against the road's forbidden area starts from the ego's lateral speed ``vx``."""
        g, o = self.geometry, self.options
        lead_gap, lead_v, old_f, old_f_gap = self._neighbours(veh, current, y, length)
        a_cur = idm_acceleration(v, lead_v, lead_gap, o)
        route = g.route_lateral(x)
        to_end = g.lane_end[current - 1] - (y + 0.5 * length)
        urgency = min(max(1.0 - to_end / o.urgency_distance, 0.0), 1.0)
        safe = o.safe_decel + urgency * max(o.urgent_decel - o.safe_decel, 0.0)
        best, best_gain = current, -math.inf
        for lane in (current - 1, current + 1):
            if lane not in lanes_here or (g.ends(lane) and not g.ends(current)):
                continue
            n_gap, n_v, new_f, new_f_gap = self._neighbours(veh, lane, y, length)
            if n_gap <= 0 or new_f_gap <= 0:
                continue
            a_new = idm_acceleration(v, n_v, n_gap, o)
            gain = a_new - a_cur
            if new_f is not None:
                fv = float(veh["velocity"][1 + new_f, 1])
                f_after = idm_acceleration(fv, v, new_f_gap, o)
                if f_after < -safe:
                    continue
                f_gap_before = new_f_gap + length + n_gap if math.isfinite(n_gap) else math.inf
                gain += o.politeness * (f_after - idm_acceleration(fv, n_v, f_gap_before, o))
            if old_f is not None:
                fv = float(veh["velocity"][1 + old_f, 1])
                before = idm_acceleration(fv, v, old_f_gap, o)
                after = idm_acceleration(fv, lead_v, old_f_gap + length + lead_gap, o)
                gain += o.politeness * (after - before)
            if route is not None and (lane - current) * (route - x) > 0:
                gain = math.inf  # mandatory: leave the lane that ends whenever it is safe
            plan = self._trajectory(x, vx, y, v, min(a_new, a_cur), (lane - 0.5) * g.lane_width)
            if g.forbidden(plan[: int(round(CHECK_AHEAD / SPEC.dt))], length, width).any():
                continue
            if gain > o.threshold and gain > best_gain:
                best, best_gain = lane, gain
        return best

    def _trajectory(self, x, vx, y, v, acc, x_target) -> np.ndarray:
        """(25, 2) positions: constant ``acc`` along the road (stopping at 0), the lateral approach to
        ``x_target`` (integrated at 0.1 s)."""
        o = self.options
        stop = v / -acc if acc < 0 else math.inf
        t = np.minimum(_T, stop)
        ys = y + v * t + 0.5 * acc * t * t
        xs = np.empty_like(_T)
        h = 0.5 * SPEC.dt
        k = 0
        for step in range(2 * _T.shape[0]):
            a = o.lateral_rate**2 * (x_target - x) - 2.0 * o.lateral_rate * vx
            a = min(max(a, -o.max_lat_accel), o.max_lat_accel)
            vx += a * h
            x += vx * h
            if step % 2 == 1:
                xs[k] = x
                k += 1
        return np.stack((xs, ys), axis=-1)
