"""One closed-loop episode as an object made of small parts: :class:`Episode` steps SUMO (:class:`Traffic`), lets
the planner plan and moves the ego along the plan (:func:`~pip_native.closedloop.motion.advance`), detects
collisions (:class:`Collisions`) and the outcome (:func:`outcome_of`), and keeps the safety margins
(:class:`Margins`) and the per-cycle records its metrics come from (:meth:`Episode.metrics`).

The ego enters in its starting lane (:class:`~pip_native.closedloop.road.RoadGeometry`: on the on-ramp, or in the
lane that ends upstream of its end; SUMO drives it for a short hand-over, which fills its history), then SUMO's own
control of it is switched off (not for the "sumo" anchor: SUMO's models drive it all the way) and every step the planner's chosen plan is applied for 0.1 s by placing the ego
exactly where the plan puts it (``vehicle.moveToXY``, keepRoute=2, lateral offset kept). Every other vehicle stays
SUMO-driven and reacts to the ego as to any vehicle on the lane its centre is on (car following, cut-ins).
Collisions are SUMO's (bumper gaps, ``--collision.mingap-factor 0``) and the vehicles' boxes overlapping (exact
geometry), either ends the episode.

Each step (t = 0.1 s): every vehicle's centre goes into a 10 Hz buffer; the scene takes every second sample back
from t (5 Hz, t - 3 s ... t) of the vehicles within ``window`` metres of the ego (:meth:`Traffic.scene`); the
planner plans; the ego is moved to the plan's position at t + 0.1 s.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..kernels.collision import first_collision
from ..sim.scenarios import Scenario
from .config import STEP, EpisodeConfig
from .motion import advance, comfort_metrics
from .road import RoadGeometry
from .traffic import Traffic

__all__ = [
    "Episode",
    "Collisions",
    "Margins",
    "outcome_of",
    "merged_now",
    "collision_kind",
    "EGO",
    "NEAR",
    "FOLLOWER_RANGE",
    "COLLISION_KINDS",
    "FAULTS",
]

#: the ego's SUMO vehicle id (and vType)
EGO = "ego"
#: [m] longitudinal distance within which the others are checked for collisions and margins
NEAR = 30.0
#: [m] how far behind the ego SUMO looks for its follower (whose braking is measured)
FOLLOWER_RANGE = 60.0
#: [s] longest wait for the ego's spot on the ramp to be free
MAX_ENTRY_WAIT = 60.0
#: what the ego's collisions are, by where the other vehicle was a step before (ahead, behind, beside)
COLLISION_KINDS = {"ahead": "ego_into_leader", "behind": "rear_ended", "side": "side_swipe"}
#: whose fault a collision is
FAULTS = ("ego", "other", "both")
#: [s] how far back the lateral motion that decides the fault is measured
FAULT_WINDOW = 1.0
#: [m] lateral motion toward the other vehicle over FAULT_WINDOW that counts as moving into it (a cut-in)
CUT_IN = 0.3


def _toward(buf, other_now: np.ndarray) -> float:
    """[m] how far a vehicle (10 Hz buffer of centres) moved laterally toward ``other_now`` over FAULT_WINDOW."""
    back = min(len(buf) - 1, int(round(FAULT_WINDOW / STEP)))
    moved = float(buf[-1][0] - buf[-1 - back][0])
    return moved * float(np.sign(other_now[0] - buf[-1][0]))


def collision_kind(traffic: Traffic, ego: str, other: str, where: str) -> "tuple[str, str]":
    """(kind, fault) of a collision between ``ego`` and ``other`` whose relative position a step before was
    ``where`` ("ahead", "behind", "side"). Kind: :data:`COLLISION_KINDS`. Fault, from the last
    :data:`FAULT_WINDOW` of both vehicles' lateral motion (``m_ego``, ``m_other``: how far each moved laterally
    toward the other):

    * ego into a leader: the ego's, unless the leader cut in (``m_other >= CUT_IN`` and ``m_other > m_ego``);
    * rear-ended: the follower closed the gap: the other's, unless the ego cut in in front of it (``m_ego >=
      CUT_IN`` and ``m_ego > m_other``);
    * side-swipe: the one that moved into the other (the larger of ``m_ego``, ``m_other`` when it is at least
      CUT_IN; "both" when both are and they differ by less than CUT_IN); when neither moved, the one whose box
      reaches across the lane marking into the other's lane (both or neither: "both")."""
    t = traffic
    be, bo = t.buffers[ego], t.buffers[other]
    m_ego, m_other = _toward(be, bo[-1]), _toward(bo, be[-1])
    kind = COLLISION_KINDS[where]
    if where == "ahead":
        return kind, "other" if m_other >= CUT_IN and m_other > m_ego else "ego"
    if where == "behind":
        return kind, "ego" if m_ego >= CUT_IN and m_ego > m_other else "other"
    if max(m_ego, m_other) >= CUT_IN:
        if min(m_ego, m_other) >= CUT_IN and abs(m_ego - m_other) < CUT_IN:
            return kind, "both"
        return kind, "ego" if m_ego > m_other else "other"
    w = t.g.lane_width

    def intrudes(me, buf_me, buf_other) -> bool:
        lane_other = int(t.g.lane_of(buf_other[-1][0]))
        half = 0.5 * t.size[me][1]
        return bool(buf_me[-1][0] + half > (lane_other - 1) * w and buf_me[-1][0] - half < lane_other * w)

    ego_in = intrudes(ego, be, bo) and int(t.g.lane_of(be[-1][0])) != int(t.g.lane_of(bo[-1][0]))
    other_in = intrudes(other, bo, be) and int(t.g.lane_of(be[-1][0])) != int(t.g.lane_of(bo[-1][0]))
    if ego_in != other_in:
        return kind, "ego" if ego_in else "other"
    return kind, "both"


class Collisions:
    """Collisions of the ego each step: SUMO's own (bumper gaps on the lanes a vehicle occupies) and the vehicles'
    boxes overlapping; also counts the collisions between other vehicles (``other``)."""

    def __init__(self, sumo, traffic: Traffic, ego: str = EGO):
        self.sumo, self.traffic, self.ego = sumo, traffic, ego
        self.other = 0

    def check(self, p: np.ndarray, ego_before: np.ndarray, vel: np.ndarray, near: np.ndarray) -> "tuple | None":
        """The ego's collision after a step, or None: (other id, source "sumo" / "box" / "box+sumo", where the
        other was ("ahead", "behind", "side"), the state at impact, the kind and the fault of
        :func:`collision_kind`). ``p``: the ego's centre now, ``ego_before``:
        a step before, ``vel``: its velocity, ``near``: indices of the vehicles near it (the ego excluded)."""
        hits = self._hits(p, near)
        if not hits:
            return None
        t, ego = self.traffic, self.ego
        other = sorted(hits, key=lambda i: (-len(hits[i]), i))[0]
        k = t.index[other]
        dy = float(t.centre[k, 1] - p[1])
        # from where the other was a step before: overlapping the ego laterally (ahead or behind), or not (side)
        buf = t.buffers[other]
        before = buf[-2] if len(buf) > 1 else buf[-1]
        apart = np.abs(before - ego_before)
        if apart[0] < 0.5 * (t.size[ego][1] + t.size[other][1]):
            where = "ahead" if before[1] > ego_before[1] else "behind"
        else:
            where = "side"
        kind, fault = collision_kind(t, ego, other, where)
        return (
            other,
            "+".join(sorted(hits[other])),
            where,
            {
                "ego_speed_mps": float(np.hypot(*vel)),
                "other_speed_mps": float(t.speed[k]),
                "ego_lateral_m": float(p[0]),
                "other_lateral_m": float(t.centre[k, 0]),
                "dy_m": dy,
            },
            kind,
            fault,
        )

    def _hits(self, p: np.ndarray, near: np.ndarray) -> dict:
        """other vehicle id -> the sources ({"sumo", "box"}) that see it hit the ego this step."""
        t, ego = self.traffic, self.ego
        hits: dict = {}
        for c in self.sumo.simulation.getCollisions():
            if ego in (c.collider, c.victim):
                hits.setdefault(c.victim if c.collider == ego else c.collider, set()).add("sumo")
            else:
                self.other += 1
        if near.size:
            e = t.index[ego]
            others = np.concatenate([t.centre[near], t.heading[near, None]], axis=-1)[:, None]
            sizes = np.array([t.size[t.ids[k]] for k in near])
            first = first_collision(np.array([[[p[0], p[1], t.heading[e]]]]), np.array(t.size[ego]), others, sizes)[0]
            for k in near[first >= 0]:
                hits.setdefault(t.ids[k], set()).add("box")
        return hits


class Margins:
    """The episode's smallest safety margins: gap and time to collision to the vehicles overlapping the ego
    laterally, ahead and behind, and the follower's hardest braking."""

    def __init__(self):
        self.min_gap = self.min_ttc = self.min_follower_acc = math.inf

    def update(
        self, traffic: Traffic, ego: str, p: np.ndarray, ego_before: np.ndarray, near: np.ndarray, vehicle
    ) -> None:
        """After a step: ``p`` the ego's centre, ``ego_before`` a step before, ``near`` the indices of the
        vehicles near it, ``vehicle`` SUMO's vehicle API (for the follower)."""
        if near.size:
            we, le = traffic.size[ego][1], traffic.size[ego][0]
            sizes = np.array([traffic.size[traffic.ids[k]] for k in near])
            dx = traffic.centre[near, 0] - p[0]
            dy = traffic.centre[near, 1] - p[1]
            overlap = np.abs(dx) < 0.5 * (we + sizes[:, 1])
            if overlap.any():
                gap = np.abs(dy[overlap]) - 0.5 * (le + sizes[overlap, 0])
                v_ego = (p[1] - ego_before[1]) / STEP
                v_other = traffic.speed[near][overlap] * np.sin(traffic.heading[near][overlap])
                closing = np.where(dy[overlap] > 0, v_ego - v_other, v_other - v_ego)
                self.min_gap = min(self.min_gap, float(gap.min()))
                ttc = np.where(closing > 0, np.maximum(gap, 0.0) / np.where(closing > 0, closing, 1.0), np.inf)
                self.min_ttc = min(self.min_ttc, float(ttc.min()))
        follower = vehicle.getFollower(ego, FOLLOWER_RANGE)
        if follower and follower[0]:
            self.min_follower_acc = min(self.min_follower_acc, float(vehicle.getAcceleration(follower[0])))

    def as_dict(self) -> dict:
        def finite(x):
            return None if math.isinf(x) else x

        return {
            "min_gap_m": finite(self.min_gap),
            "min_ttc_s": finite(self.min_ttc),
            "min_follower_accel_mps2": finite(self.min_follower_acc),
        }


def merged_now(g: RoadGeometry, p: np.ndarray, length: float) -> bool:
    """Whether an ego centred at ``p`` is in a lane that does not end, beside its starting lane (its front past
    where that lane opens and not past its end)."""
    front = p[1] + 0.5 * length
    return bool(not g.ends(int(g.lane_of(p[0]))) and g.acc_start <= front <= g.acc_end)


def outcome_of(g: RoadGeometry, config: EpisodeConfig, p: np.ndarray, length: float) -> "str | None":
    """How the episode ends with the ego (not colliding) centred at ``p``: "lane_end" (its front past the end of
    the lane its centre is in), "completed" (``finish_after`` beyond the end of its starting lane), or None (it
    goes on)."""
    front = p[1] + 0.5 * length
    if front > g.lane_end[int(g.lane_of(p[0])) - 1]:
        return "lane_end"
    if p[1] >= g.acc_end + config.finish_after:
        return "completed"
    return None


class Episode:
    """One episode on a started SUMO (``sumo``: libsumo or traci): :meth:`enter` (warm-up, the ego's insertion
    and hand-over), :meth:`step` until it ends or ``config.max_time`` runs out, :meth:`metrics`. :meth:`run`
    does all three. ``planner`` None: SUMO's own car-following and lane-change models drive the ego all the way
    (never taken over), measured exactly as a planner's ego (no planning latency)."""

    def __init__(self, sumo, planner, seed: int, config: EpisodeConfig, sc: Scenario, g: RoadGeometry):
        self.sumo, self.planner, self.seed, self.config, self.sc, self.g = sumo, planner, int(seed), config, sc, g
        self.v = sumo.vehicle
        self.ego = EGO
        self.outcome, self.collision, self.merged_at = "timeout", None, None
        self.commanded, self.latency, self.candidates = [], [], []
        self.fallbacks = 0
        self.sim_s = self.plan_s = 0.0

    def run(self, trace: bool = False, t_wall: "float | None" = None) -> dict:
        t_wall = time.perf_counter() if t_wall is None else t_wall
        self.enter()
        for step in range(int(round(self.config.max_time / STEP))):
            if self.step(step):
                break
        return self.metrics(trace, t_wall)

    # ---- before the planner drives ---------------------------------------------------------------------------

    def enter(self) -> None:
        """SUMO-only warm-up, the ego (and the obstacle) inserted, SUMO driving the ego for the hand-over, then
        SUMO's control of the ego switched off."""
        for _ in range(int(round(self.config.resolved_warmup(self.sc) / STEP))):
            self.sumo.simulationStep()
        self._insert_ego()
        self._insert_obstacle()
        self.traffic = Traffic(self.sumo, self.g)
        self._wait_for_ego()
        self.traffic.update()
        for _ in range(int(round(self.config.handover / STEP))):
            self.sumo.simulationStep()
            self.traffic.update()
        self._take_control()

    def _insert_ego(self) -> None:
        """The ego in its starting lane (on the ramp when there is one) with its front at ``ego_depart_y``
        (default: the geometry's), routed along the main road from there."""
        sumo, g, c, sc = self.sumo, self.g, self.config, self.sc
        sumo.vehicletype.copy("car", self.ego)
        sumo.vehicletype.setColor(self.ego, (255, 0, 0, 255))
        lane_y = -(g.ego_lane - 0.5) * g.lane_width
        depart_y = g.depart_y if c.ego_depart_y is None else c.ego_depart_y
        edge, pos, lane = sumo.simulation.convertRoad(depart_y + g.x0, lane_y, False)
        edges = [s.edge for s in sc.sections]
        if sc.ramp is not None and edge == sc.ramp.edge:
            route = [edge, *edges[sc.ramp_join :]]
        elif edge in edges:
            route = edges[edges.index(edge) :]
        else:
            raise ValueError(f"the ego's start y = {depart_y:g} m is not on the ramp or the main road ({edge!r})")
        sumo.route.add("ego_route", route)
        self.v.add(
            self.ego,
            "ego_route",
            typeID=self.ego,
            departPos=f"{pos:.3f}",
            departSpeed=f"{c.ego_depart_speed:g}",
            departLane=str(lane),
        )

    def _insert_obstacle(self) -> None:
        if self.config.obstacle is None:
            return
        sumo, g, v = self.sumo, self.g, self.v
        lane, y_front, vtype = (*self.config.obstacle, "car")[:3]
        o_edge, o_pos, o_lane = sumo.simulation.convertRoad(y_front + g.x0, -(lane - 0.5) * g.lane_width, False)
        sumo.route.add("obstacle_route", [o_edge])
        obstacle = "obstacle"
        v.add(
            obstacle, "obstacle_route", typeID=vtype, departPos=f"{o_pos:.3f}", departSpeed="0", departLane=str(o_lane)
        )
        v.setSpeedMode(obstacle, 0)
        v.setLaneChangeMode(obstacle, 0)
        v.setSpeed(obstacle, 0.0)

    def _wait_for_ego(self) -> None:
        """The ego enters when its spot is free."""
        waited = 0
        while self.ego not in self.v.getIDList():
            self.sumo.simulationStep()
            waited += 1
            if waited * STEP > MAX_ENTRY_WAIT:
                raise RuntimeError(f"the ego could not enter the ramp within {MAX_ENTRY_WAIT:g} s (seed {self.seed})")

    def _take_control(self) -> None:
        v, t, ego = self.v, self.traffic, self.ego
        if self.planner is not None:
            v.setSpeedMode(ego, 0)
            v.setLaneChangeMode(ego, 0)
            reset = getattr(self.planner, "reset", None)  # a planner with a state per episode (IDMPlanner)
            if callable(reset):
                reset()
        self.t_start = self.sumo.simulation.getTime()
        self.length = t.size[ego][0]
        e = t.index[ego]
        # the ego knows its own velocity and acceleration: those of the motion it executes (SUMO's at hand-over)
        self.state = np.array([t.centre[e, 0], 0.0, 0.0, t.centre[e, 1], v.getSpeed(ego), v.getAcceleration(ego)])
        self.recorded = [t.centre[t.index[ego]].copy()]
        self.collisions = Collisions(self.sumo, t, ego)
        self.margins = Margins()

    # ---- one step of planner control -------------------------------------------------------------------------

    def step(self, step: int) -> bool:
        """Plan at t = t_start + step * 0.1 s, move the ego, step SUMO, judge the step; True when it ended the
        episode."""
        now = self.t_start + step * STEP
        if self.planner is None:
            self._simulate(now)
            e = self.traffic.index[self.ego]
            h = float(self.traffic.heading[e])
            vel = float(self.traffic.speed[e]) * np.array([math.cos(h), math.sin(h)])
            p = self._observe(vel, np.array([0.0, self.v.getAcceleration(self.ego)]))
        else:
            vel, acc = self._plan_and_move(now)
            self._simulate(now)
            p = self._observe(vel, acc)
        near = self.traffic.near(self.ego, NEAR)[1:]
        hit = self.collisions.check(p, self.recorded[-2], vel, near)
        self.margins.update(self.traffic, self.ego, p, self.recorded[-2], near, self.v)
        if self.merged_at is None and merged_now(self.g, p, self.length):
            self.merged_at = {"time_s": round(now + STEP - self.t_start, 3), "y_m": round(float(p[1]), 3)}
        if hit is not None:
            self.outcome, self.collision = "collision", hit
            return True
        outcome = outcome_of(self.g, self.config, p, self.length)
        if outcome is not None:
            self.outcome = outcome
            return True
        return False

    def _plan_and_move(self, now: float) -> "tuple[np.ndarray, np.ndarray]":
        """The planner's cycle on the scene at ``now`` and the ego commanded to the plan's position 0.1 s later;
        returns the velocity and acceleration the ego will have there."""
        t0 = time.perf_counter()
        scene = self.traffic.scene(self.ego, self.config.window, now)
        scene.ego_state = self.state.copy()
        scene.current_lane = int(np.abs(scene.lanes - self.state[0]).argmin())
        result = self.planner.plan(scene)
        target, vel, acc, fallback = advance(result, self.state)
        self.fallbacks += fallback
        self.latency.append(time.perf_counter() - t0)
        self.plan_s += self.latency[-1]
        self.candidates.append(int(getattr(result, "n_candidates", 1)))
        heading = math.atan2(vel[1], vel[0]) if float(vel @ vel) > 1e-6 else 0.5 * math.pi
        fx, fy, angle = self.g.sumo_from_centre(target, heading, self.length)
        self.v.moveToXY(self.ego, "", -1, fx, fy, angle, 2)
        self.commanded.append(target)
        return vel, acc

    def _simulate(self, now: float) -> None:
        t1 = time.perf_counter()
        self.sumo.simulationStep()
        self.sim_s += time.perf_counter() - t1
        if self.ego not in self.v.getIDList():
            raise RuntimeError(f"SUMO removed the ego at t = {now + STEP:.1f} s (seed {self.seed})")
        self.traffic.update()

    def _observe(self, vel: np.ndarray, acc: np.ndarray) -> np.ndarray:
        """The ego's centre where SUMO put it, recorded; its state for the next cycle."""
        p = self.traffic.centre[self.traffic.index[self.ego]].copy()
        self.recorded.append(p)
        self.state = np.array([p[0], vel[0], acc[0], p[1], vel[1], acc[1]])
        return p

    # ---- the result --------------------------------------------------------------------------------------------

    def metrics(self, trace: bool, t_wall: float) -> dict:
        """The episode's metrics (a JSON-ready dict; with ``trace`` also "trace": per step the recorded and
        commanded ego centres and the planning latency)."""
        rec = np.array(self.recorded)
        duration = (rec.shape[0] - 1) * STEP
        progress = float(rec[-1, 1] - rec[0, 1])
        lat = np.array(self.latency) * 1e3
        planned = self.planner is not None
        collided_with, collision_source, collision_where, collision_info, kind, fault = self.collision or (None,) * 6
        out = {
            "seed": self.seed,
            "outcome": self.outcome,
            "collision": self.outcome == "collision",
            "collided_with": collided_with,
            "collision_source": collision_source,
            "collision_where": collision_where,
            "collision_state": collision_info,
            "collision_kind": kind,
            "collision_fault": fault,
            "merged": self.merged_at is not None,
            "merge_success": self.merged_at is not None and self.outcome in ("completed", "timeout"),
            "merge": self.merged_at,
            "duration_s": round(duration, 3),
            "progress_m": progress,
            "path_length_m": float(np.linalg.norm(np.diff(rec, axis=0), axis=1).sum()),
            "mean_speed_mps": progress / duration if duration > 0 else 0.0,
            "start_y_m": float(rec[0, 1]),
            "end_y_m": float(rec[-1, 1]),
            **comfort_metrics(rec),
            **self.margins.as_dict(),
            "other_collisions": self.collisions.other,
            "fallback_cycles": self.fallbacks,
            "cycles": len(self.latency),
            "mean_candidates": (float(np.mean(self.candidates)) if self.candidates else 0.0) if planned else None,
            "latency_ms_median": (float(np.median(lat)) if lat.size else 0.0) if planned else None,
            "latency_ms_p95": (float(np.percentile(lat, 95)) if lat.size else 0.0) if planned else None,
            "ego_start_time_s": float(self.t_start),
            "wall_s": time.perf_counter() - t_wall,
            "plan_s": self.plan_s,
            "sumo_s": self.sim_s,
        }
        if trace:
            out["trace"] = {
                "recorded": rec,
                "commanded": np.array(self.commanded).reshape(-1, 2),
                "latency_s": np.array(self.latency),
            }
        return out
