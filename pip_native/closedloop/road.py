"""Any scenario's road in the planner's frame (:class:`RoadGeometry`), derived from its sections and its ramp.

Road frame (:mod:`pip_native.sim.ngsim`, :mod:`pip_native.io.ngsim`): x lateral from the carriageway's left edge
toward higher lane ids (SUMO -y), y longitudinal (SUMO x, from the first section's start); positions are vehicle
centres (SUMO reports the front bumper). Lane k (1 = leftmost) spans ``(k-1) w <= x < k w`` wherever it exists.

A lane exists over the sections that have it (``Section.lanes >= k``): it starts where the first of them starts
(-inf for a lane of the first section: it comes from the run-in) and ends where the last of them ends (inf for a
lane of the last section: it does not end). So the merge's lane 5 (the acceleration lane) spans 800 - 1100 m, the
lane drop's lane 4 ends at 1400 m, and a weaving section's auxiliary lane ends where the section does (what goes on
from there is an off-ramp, not the ego's road: ``lane_exit``, so the planner does not expect the traffic in it to
leave it, though the ego must). An on-ramp runs beside the lane it feeds before that lane starts,
with a barrier between them. The ego starts in the lane that ends first (the on-ramp's lane when there is one) and
must leave it for the nearest lane that does not end (its *target lane*) before its end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..sim.scenarios import Scenario

__all__ = ["RoadGeometry", "EGO_LEAD"]

#: [m] without an on-ramp, the ego starts this far upstream of the end of its lane
EGO_LEAD = 500.0
#: [m] with an on-ramp, the ego's front starts this far beyond the ramp's bend (where it runs straight)
RAMP_LEAD = 5.0


@dataclass(frozen=True)
class RoadGeometry:
    """A scenario's lanes in the road frame: where each lane id starts and ends, the on-ramp, the ego's lanes."""

    lane_width: float
    lane_start: tuple  #: [m] per lane id 1 .. n: y where the lane opens (-inf: from the road's start)
    lane_end: tuple  #: [m] per lane id 1 .. n: y where it ends (inf: it does not end)
    lane_exit: tuple  #: per lane id 1 .. n: True where the lane goes on as the off-ramp at its end
    ramp_lane: "int | None"  #: the lane id an on-ramp feeds (the ramp runs beside it before it starts), or None
    ego_lane: int  #: the lane id the ego starts in: the ramp's, or the lane that ends first
    target_lane: int  #: the nearest lane id to ``ego_lane`` that does not end (the left one on a tie)
    depart_y: float  #: [m] the ego's default front position at insertion
    x0: float  #: SUMO x of y = 0

    @classmethod
    def of(cls, sc: Scenario) -> "RoadGeometry":
        x0 = sc.sections[0].x0
        n = max(s.lanes for s in sc.sections)
        start, end = [], []
        for k in range(1, n + 1):
            have = [i for i, s in enumerate(sc.sections) if s.lanes >= k]
            if have != list(range(have[0], have[-1] + 1)):
                raise ValueError(f"scenario {sc.name!r}: lane {k} is missing from a section between two that have it")
            start.append(-math.inf if have[0] == 0 else sc.sections[have[0]].x0 - x0)
            end.append(math.inf if have[-1] == len(sc.sections) - 1 else sc.sections[have[-1]].x1 - x0)
        ramp_lane = None if sc.ramp is None else sc.sections[sc.ramp_join].lanes
        exit_ = [False] * n
        if sc.off_ramp is not None:
            leave = sc.sections[sc.off_ramp_leave]
            if end[leave.lanes - 1] == leave.x1 - x0:  # the off-ramp goes on from where that lane ends
                exit_[leave.lanes - 1] = True
        ending = [k for k in range(1, n + 1) if math.isfinite(end[k - 1])]
        if ramp_lane is not None:
            ego_lane = ramp_lane
        elif ending:
            ego_lane = min(ending, key=lambda k: (end[k - 1], -k))
        else:
            raise ValueError(f"scenario {sc.name!r} has no on-ramp and no lane that ends: nothing to merge from")
        continuing = [k for k in range(1, n + 1) if math.isinf(end[k - 1])]
        if not continuing:
            raise ValueError(f"scenario {sc.name!r}: every lane ends")
        target = min(continuing, key=lambda k: (abs(k - ego_lane), k))
        if ramp_lane is not None:
            depart = sc.ramp.bend_x - x0 + RAMP_LEAD
        else:
            depart = end[ego_lane - 1] - EGO_LEAD
        return cls(
            float(sc.lane_width), tuple(start), tuple(end), tuple(exit_), ramp_lane, ego_lane, target, float(depart), x0
        )

    # ---- lanes ---------------------------------------------------------------------------------------------------

    @property
    def n_lanes(self) -> int:
        """The highest lane id anywhere on the road."""
        return len(self.lane_end)

    @property
    def acc_lane(self) -> int:
        """The ego's starting lane (the merge's acceleration lane)."""
        return self.ego_lane

    @property
    def acc_start(self) -> float:
        """[m] y where the ego's starting lane opens beside the target lane (-inf: from the road's start)."""
        return self.lane_start[self.ego_lane - 1]

    @property
    def acc_end(self) -> float:
        """[m] y where the ego's starting lane ends."""
        return self.lane_end[self.ego_lane - 1]

    @property
    def merge_line(self) -> float:
        """[m] x of the marking between the ego's starting lane and its target lane."""
        return max(self.ego_lane, self.target_lane) * self.lane_width - self.lane_width

    def lane_of(self, x) -> np.ndarray:
        """Lane ids (1 = leftmost) of lateral positions, clipped to the road's lanes."""
        return np.clip(np.floor(np.asarray(x) / self.lane_width).astype(np.int64) + 1, 1, self.n_lanes)

    def lane_ids_at(self, y: float) -> np.ndarray:
        """Lane ids drivable at longitudinal position y: those that have not ended there and have started (the
        ramp's lane also before it starts: the ramp runs there)."""
        ids = [
            k
            for k in range(1, self.n_lanes + 1)
            if y < self.lane_end[k - 1] and (y >= self.lane_start[k - 1] or k == self.ramp_lane)
        ]
        return np.array(ids, dtype=np.int64)

    def lanes_at(self, y: float) -> np.ndarray:
        """Lane centres at longitudinal position y (of :meth:`lane_ids_at`)."""
        return (self.lane_ids_at(y) - 0.5) * self.lane_width

    def lane_ends_at(self, y: float) -> np.ndarray:
        """Where each of :meth:`lanes_at`'s lanes ends [m] (inf: it does not), the scene's ``lane_ends``."""
        return np.array([self.lane_end[k - 1] for k in self.lane_ids_at(y)], dtype=np.float64)

    def lane_exits_at(self, y: float) -> np.ndarray:
        """Whether each of :meth:`lanes_at`'s lanes goes on as the off-ramp (bool), the scene's ``lane_exits``."""
        return np.array([self.lane_exit[k - 1] for k in self.lane_ids_at(y)], dtype=bool)

    def road_lanes(self):
        """Every lane id's centre, extent and exit flag (:class:`pip_native.planning.scene.RoadLanes`), the scene's
        ``road_lanes``: the ramp's lane counts from the road's start (the ramp runs beside the main road there)."""
        from ..planning.scene import RoadLanes

        ids = np.arange(1, self.n_lanes + 1)
        start = np.array(self.lane_start, dtype=np.float64)
        if self.ramp_lane is not None:
            start[self.ramp_lane - 1] = -math.inf
        return RoadLanes((ids - 0.5) * self.lane_width, start, np.array(self.lane_end), np.array(self.lane_exit))

    def ends(self, lane: int) -> bool:
        return math.isfinite(self.lane_end[lane - 1])

    def route_lateral(self, x: float) -> "float | None":
        """Where an ego at lateral position ``x`` should head: the target lane's centre while it is in a lane that
        ends, else None (its own lane)."""
        lane = int(self.lane_of(x))
        if not self.ends(lane):
            return None
        continuing = [k for k in range(1, self.n_lanes + 1) if not self.ends(k)]
        best = min(continuing, key=lambda k: (abs(k - lane), k))
        return (best - 0.5) * self.lane_width

    def forbidden(self, position: np.ndarray, length: float, width: float) -> np.ndarray:
        """Whether an ego of (``length``, ``width``) with its centre at ``position`` (..., 2) is off the road: any
        part of it in a lane whose end its front has passed, or in a lane its front has not reached the start of
        (the ramp's lane before it opens: allowed for a box entirely on the ramp, i.e. the barrier between the ramp
        and the main road may not be crossed from either side)."""
        position = np.asarray(position, dtype=np.float64)
        x, y = position[..., 0], position[..., 1]
        front = y + 0.5 * length
        left, right = x - 0.5 * width, x + 0.5 * width
        w = self.lane_width
        bad = np.zeros(x.shape, dtype=bool)
        for k in range(1, self.n_lanes + 1):
            touches = (left < k * w) & (right > (k - 1) * w)
            before = front < self.lane_start[k - 1]
            if k == self.ramp_lane:
                before &= left < (k - 1) * w
            bad |= touches & ((front > self.lane_end[k - 1]) | before)
        return bad

    # ---- SUMO <-> road frame (SUMO gives and takes the front bumper and an angle in degrees clockwise from north)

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
