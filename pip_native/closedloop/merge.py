"""The merge scenario's road in the planner's frame (:class:`MergeGeometry`) and the planner that knows it
(:class:`MergePlanner`, built by :func:`make_planner` with the closed loop's lattice).

Road frame (:mod:`pip_native.sim.ngsim`, :mod:`pip_native.io.ngsim`): x lateral from the carriageway's left edge
toward higher lane ids (SUMO -y), y longitudinal (SUMO x); positions are vehicle centres (SUMO reports the front
bumper). Lane k (1 = leftmost) spans ``(k-1) w <= x < k w``; in the merge scenario lane 5 is the ramp's
acceleration lane, from y = 800 m to its end at 1100 m. The road's end of the acceleration lane (and the barrier
between the ramp and lane 4 before the acceleration lane) are not in the planner's lane model: :class:`MergePlanner`
removes the candidates that enter those areas (:func:`pip_native.planning.restrict_lattice`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..sim.scenarios import Scenario, get_scenario

__all__ = ["CLOSED_LOOP_LATTICE", "QUICK_LATTICE", "MergeGeometry", "MergePlanner", "NoCandidate", "make_planner"]

#: the closed loop's default candidate lattice: 3 lanes x 2 lateral durations x 6 speeds x 2 longitudinal
#: durations (72 combinations before the limits), a quarter of the planner's default, for 10 Hz on a CPU
CLOSED_LOOP_LATTICE = dict(
    lane_offsets=(-1, 0, 1),
    lateral_durations=(3.0, 4.5),
    speed_offsets=(-8.0, -4.0, -2.0, 0.0, 2.0, 4.0),
    longitudinal_durations=(2.0, 4.0),
)
#: ``--quick``: 3 lanes x 1 x 4 x 1 (12 combinations)
QUICK_LATTICE = dict(
    lane_offsets=(-1, 0, 1),
    lateral_durations=(3.0,),
    speed_offsets=(-6.0, -3.0, 0.0, 3.0),
    longitudinal_durations=(3.0,),
)


@dataclass(frozen=True)
class MergeGeometry:
    """The merge scenario's lanes in the road frame."""

    lane_width: float
    main_lanes: int  #: lanes 1 .. main_lanes run through
    acc_lane: int  #: the acceleration lane's id (main_lanes + 1)
    acc_start: float  #: [m] y where the acceleration lane opens beside lane main_lanes
    acc_end: float  #: [m] y where it ends
    x0: float  #: SUMO x of y = 0

    @classmethod
    def of(cls, sc: Scenario) -> "MergeGeometry":
        if sc.ramp is None:
            raise ValueError(f"scenario {sc.name!r} has no on-ramp: the closed loop needs a merge")
        acc = sc.sections[sc.ramp_join]
        x0 = sc.sections[0].x0
        return cls(sc.lane_width, sc.main_lanes, acc.lanes, acc.x0 - x0, acc.x1 - x0, x0)

    @property
    def merge_line(self) -> float:
        """[m] x of the marking between lane main_lanes and the acceleration lane."""
        return self.main_lanes * self.lane_width

    def lane_of(self, x) -> np.ndarray:
        """Lane ids (1 = leftmost) of lateral positions, clipped to the road's lanes."""
        return np.clip(np.floor(np.asarray(x) / self.lane_width).astype(np.int64) + 1, 1, self.acc_lane)

    def lanes_at(self, y: float) -> np.ndarray:
        """Lane centres at longitudinal position y: with the acceleration lane (or the ramp beside lane 4) up
        to its end, without it beyond."""
        n = self.acc_lane if y < self.acc_end else self.main_lanes
        return (np.arange(n) + 0.5) * self.lane_width

    def forbidden(self, position: np.ndarray, length: float, width: float) -> np.ndarray:
        """Whether an ego of (``length``, ``width``) with its centre at ``position`` (..., 2) is off the road:
        any part of it in the acceleration lane once its front is past the lane's end, or any part of it on lane
        main_lanes' side of the barrier between it and the ramp before the acceleration lane opens (an ego on the
        main road: beyond the lane's end or alongside the ramp, any part of it in the acceleration lane)."""
        x, y = position[..., 0], position[..., 1]
        front = y + 0.5 * length
        right, left = x + 0.5 * width, x - 0.5 * width
        on_ramp_side = x > self.merge_line
        beyond = (right > self.merge_line) & (front > self.acc_end)
        barrier = np.where(on_ramp_side, left < self.merge_line, right > self.merge_line) & (front < self.acc_start)
        return beyond | barrier

    # SUMO <-> road frame (SUMO gives and takes the front bumper and an angle in degrees clockwise from north)
    def centre_from_sumo(self, front, angle_deg, length):
        """Road-frame centres (V, 2) and headings (V,) [rad from +x toward +y] from SUMO fronts and angles."""
        front = np.asarray(front, dtype=np.float64).reshape(-1, 2)
        a = np.radians(np.asarray(angle_deg, dtype=np.float64))
        dx, dy = np.sin(a), np.cos(a)  # unit direction in SUMO's x, y
        cx = front[:, 0] - 0.5 * length * dx
        cy = front[:, 1] - 0.5 * length * dy
        centre = np.stack((-cy, cx - self.x0), axis=-1)
        heading = np.arctan2(dx, -dy)  # road-frame direction (-dy_sumo, dx_sumo)
        return centre, heading

    def sumo_from_centre(self, centre, heading, length):
        """SUMO (front x, front y, angle in degrees) of a road-frame centre and heading."""
        ux, uy = math.cos(heading), math.sin(heading)  # road frame (lateral, longitudinal)
        sx, sy = uy, -ux  # in SUMO's x, y
        fx = centre[1] + self.x0 + 0.5 * length * sx
        fy = -centre[0] + 0.5 * length * sy
        return fx, fy, math.degrees(math.atan2(sx, sy)) % 360.0


class MergePlanner:
    """A :class:`pip_native.planning.Planner` that knows the merge's road.

    * The lattice: the candidates that :meth:`MergeGeometry.forbidden` rejects at any future sample are dropped
      (counted as ``off_road``); when none is left, those that enter the forbidden area last are kept (the ego
      then brakes or merges as late as it can).
    * The route: while the ego's centre is in the acceleration lane, the cost's lane term pulls toward the centre
      of the lane it must merge into (``preferred_lateral`` of :func:`~pip_native.planning.score_plans`), not
      toward the lane it is in; elsewhere toward its current lane, as :meth:`Planner.plan` does.

    Otherwise one cycle is :meth:`Planner.plan`'s (the same prediction, risk and weights). When the lattice keeps
    no candidate at all (e.g. nearly stopped while braking: every speed profile breaks a limit), the result is a
    :class:`NoCandidate` (``choice`` -1) without a prediction."""

    def __init__(self, planner, geometry: MergeGeometry):
        self.planner = planner
        self.geometry = geometry

    def preferred_lateral(self, scene) -> "float | None":
        g = self.geometry
        return (g.main_lanes - 0.5) * g.lane_width if scene.ego_state[0] > g.merge_line else None

    def plan(self, scene):
        from ..planning import restrict_lattice  # (pip_native.planning imports torch: on first use)

        p = self.planner
        timings: dict = {}
        t0 = time.perf_counter()
        lattice = p.candidates(scene)
        if lattice.position.shape[0] == 0:
            return NoCandidate(lattice)
        lattice = restrict_lattice(lattice, self.geometry, *map(float, scene.ego_size))
        timings["lattice"] = time.perf_counter() - t0
        return p.score(scene, lattice, timings, t0, preferred_lateral=self.preferred_lateral(scene))


@dataclass
class NoCandidate:
    """A planning cycle without any candidate plan (the loop brakes in lane instead)."""

    lattice: object
    choice: int = -1
    n_candidates: int = 0


def make_planner(
    model,
    sc: "Scenario | str" = "merge",
    lattice=None,
    weights=None,
    speed_limit=None,
    min_prob: "float | None" = None,
    risk_options=None,
):
    """A :class:`MergePlanner` around ``Planner(model)`` with the closed loop's lattice (``lattice``: a
    LatticeOptions, or a dict of its fields; default :data:`CLOSED_LOOP_LATTICE`) capped at the speed limit.
    ``risk_options``: a RiskOptions, default RiskOptions(); ``min_prob``, when given, sets its min_mode_prob (the
    planner's one mode-probability knob, see :class:`~pip_native.planning.Planner`)."""
    from ..kernels.lattice import LatticeOptions
    from ..planning import Planner

    sc = get_scenario(sc) if isinstance(sc, str) else sc
    vmax = float(sc.speed_limit if speed_limit is None else speed_limit)
    if lattice is None:
        lattice = CLOSED_LOOP_LATTICE
    if isinstance(lattice, dict):
        lattice = LatticeOptions(**{"speed_max": vmax, **lattice})
    return MergePlanner(
        Planner(model, lattice_options=lattice, weights=weights, risk_options=risk_options, min_prob=min_prob),
        MergeGeometry.of(sc),
    )
