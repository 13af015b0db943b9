"""Closed loop: the planner drives an ego vehicle through SUMO's merge scenario, replanning every 0.1 s.

The ego enters on the on-ramp (SUMO drives it for a short hand-over, which fills its history), then SUMO's own
control of it is switched off and every step the planner's chosen plan is applied for 0.1 s by placing the ego
exactly where the plan puts it (``vehicle.moveToXY``, keepRoute=2, lateral offset kept). Every other vehicle stays
SUMO-driven and reacts to the ego as to any vehicle on the lane its centre is on (car following, cut-ins). SUMO runs
without its sublane model, as when the training data were simulated: the ego belongs to the lane of its centre, and
SUMO's collision check also sees the part of it that reaches into the neighbouring lane. Collisions are SUMO's
(bumper gaps, ``--collision.mingap-factor 0``) and the vehicles' boxes overlapping (exact geometry), either ends the
episode.

Road frame (:mod:`pip_native.sim.ngsim`, :mod:`pip_native.io.ngsim`): x lateral from the carriageway's left edge
toward higher lane ids (SUMO -y), y longitudinal (SUMO x); positions are vehicle centres (SUMO reports the front
bumper). Lane k (1 = leftmost) spans ``(k-1) w <= x < k w``; in the merge scenario lane 5 is the ramp's
acceleration lane, from y = 800 m to its end at 1100 m.

Each step (t = 0.1 s): every vehicle's centre goes into a 10 Hz buffer; the scene takes every second sample back
from t (5 Hz, t - 3 s ... t) of the vehicles within ``window`` metres of the ego (:func:`scene_from_state`); the
planner plans; the ego is moved to the plan's position at t + 0.1 s (quadratic through t, t + 0.2 s, t + 0.4 s).
The road's end of the acceleration lane (and the barrier between the ramp and lane 4 before the acceleration
lane) are not in the planner's lane model: :class:`MergePlanner` removes the candidates that enter those areas.

    episodes = run_episodes(build_model("cv"), n_episodes=10, seed=1)
    summary = aggregate(episodes)          # collision rate, merge success rate, progress, comfort, latency

SUMO comes from ``libsumo`` (in-process, the ``sim`` extra), or TraCI with the ``sumo`` binary as a fallback.
"""

from __future__ import annotations

import contextlib
import io
import math
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..spec import SPEC
from .scenarios import Scenario, get_scenario
from .sumo_tools import INSTALL_HINT, SumoNotFoundError, find_binary, run_tool

__all__ = ["EpisodeConfig", "QUICK", "CLOSED_LOOP_LATTICE", "QUICK_LATTICE", "MergeGeometry", "MergePlanner",
           "NoCandidate", "make_planner", "restrict_lattice", "sumo_backend", "prepare_network", "run_episode",
           "run_episodes", "aggregate", "config_dict", "OUTCOMES", "STEP"]

#: simulation step and replanning period [s]
STEP = 0.1
#: how an episode ends: the ego reached the finish line, hit a vehicle, reached the end of the acceleration lane
#: still in it, or ran out of time
OUTCOMES = ("completed", "collision", "lane_end", "timeout")
_HIST = SPEC.history_steps                 # 5 Hz history points, t - 3 s ... t
_EVERY = int(round(SPEC.dt / STEP))       # simulation steps per history step (2)
_BUFFER = _EVERY * (_HIST - 1) + 1


@dataclass(frozen=True)
class EpisodeConfig:
    """One episode of the merge scenario. Lengths in m (road frame), times in s."""

    scenario: str = "merge"
    warmup: "float | None" = None
    """SUMO-only traffic before the ego enters; None: the scenario's warm-up (120 s for merge)."""
    ego_depart_y: float = 705.0
    """where the ego's front is put on the ramp (its straight part starts at 700 m)."""
    ego_depart_speed: float = 20.0
    handover: float = 1.0
    """SUMO drives the ego this long after its insertion (its first history points), then the planner does."""
    max_time: float = 40.0
    """of planner control; an episode that has not ended by then is a timeout."""
    finish_after: float = 150.0
    """the episode is completed when the ego's centre is this far beyond the end of the acceleration lane."""
    demand_scale: float = 1.0
    """multiplies the scenario's traffic demand (0: the ego alone, with the obstacle if there is one)."""
    window: float = 120.0
    """vehicles whose centre is within this longitudinal distance of the ego's enter the scene."""
    obstacle: "tuple | None" = None
    """(lane id, y of the front[, vType]) of a vehicle standing still from the ego's insertion on (vType: one of
    the fleet's, default "car"); None: none."""
    speed_limit: "float | None" = None
    """the planner's top speed (LatticeOptions.speed_max when make_planner builds the lattice); None: the
    scenario's speed limit."""

    def resolved_warmup(self, sc: Scenario) -> float:
        return float(sc.warmup if self.warmup is None else self.warmup)

    def sim_minutes(self, sc: Scenario) -> float:
        """Minutes of demand to write: warm-up, a minute for the ego's insertion, the control time, a margin."""
        return (self.resolved_warmup(sc) + 60.0 + self.handover + self.max_time + 30.0) / 60.0


#: short episodes for smoke tests and ``--quick``: 40 s warm-up (traffic has reached the ramp), 12 s of control
QUICK = EpisodeConfig(warmup=40.0, max_time=12.0, finish_after=50.0)


#: the closed loop's default candidate lattice: 3 lanes x 2 lateral durations x 6 speeds x 2 longitudinal
#: durations (72 combinations before the limits), a quarter of the planner's default, for 10 Hz on a CPU
CLOSED_LOOP_LATTICE = dict(lane_offsets=(-1, 0, 1), lateral_durations=(3.0, 4.5),
                           speed_offsets=(-8.0, -4.0, -2.0, 0.0, 2.0, 4.0), longitudinal_durations=(2.0, 4.0))
#: ``--quick``: 3 lanes x 1 x 4 x 1 (12 combinations)
QUICK_LATTICE = dict(lane_offsets=(-1, 0, 1), lateral_durations=(3.0,), speed_offsets=(-6.0, -3.0, 0.0, 3.0),
                     longitudinal_durations=(3.0,))


# ---- road geometry --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MergeGeometry:
    """The merge scenario's lanes in the road frame."""

    lane_width: float
    main_lanes: int          #: lanes 1 .. main_lanes run through
    acc_lane: int            #: the acceleration lane's id (main_lanes + 1)
    acc_start: float         #: [m] y where the acceleration lane opens beside lane main_lanes
    acc_end: float           #: [m] y where it ends
    x0: float                #: SUMO x of y = 0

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
        dx, dy = np.sin(a), np.cos(a)              # unit direction in SUMO's x, y
        cx = front[:, 0] - 0.5 * length * dx
        cy = front[:, 1] - 0.5 * length * dy
        centre = np.stack((-cy, cx - self.x0), axis=-1)
        heading = np.arctan2(dx, -dy)              # road-frame direction (-dy_sumo, dx_sumo)
        return centre, heading

    def sumo_from_centre(self, centre, heading, length):
        """SUMO (front x, front y, angle in degrees) of a road-frame centre and heading."""
        ux, uy = math.cos(heading), math.sin(heading)   # road frame (lateral, longitudinal)
        sx, sy = uy, -ux                                 # in SUMO's x, y
        fx = centre[1] + self.x0 + 0.5 * length * sx
        fy = -centre[0] + 0.5 * length * sy
        return fx, fy, math.degrees(math.atan2(sx, sy)) % 360.0


# ---- the planner in the loop ---------------------------------------------------------------------------------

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


def restrict_lattice(lattice, geometry: MergeGeometry, length: float, width: float):
    """The lattice without the candidates that leave the merge's road (see :class:`MergePlanner`)."""
    pos = lattice.position
    future = pos[:, 1:] if lattice.times.shape[0] and lattice.times[0] == 0 else pos
    n = future.shape[0]
    if n == 0:
        return lattice
    bad = geometry.forbidden(future, length, width)                   # (N, T)
    first_bad = np.where(bad.any(axis=1), bad.argmax(axis=1), bad.shape[1])
    keep = first_bad == bad.shape[1]
    if not keep.any():
        keep = first_bad == first_bad.max()
    if keep.all():
        return lattice
    per_candidate = ("position", "velocity", "acceleration", "jerk", "heading", "state", "lane_offset",
                     "target_lane", "target_lateral", "lateral_duration", "target_speed", "longitudinal_duration")
    rejected = lattice.rejected_per_state.copy()
    from ..kernels.lattice import LATTICE_REASONS
    np.add.at(rejected[:, LATTICE_REASONS.index("off_road")], lattice.state[~keep], 1)
    return lattice._replace(rejected_per_state=rejected,
                            **{name: getattr(lattice, name)[keep] for name in per_candidate})


def make_planner(model, sc: "Scenario | str" = "merge", lattice=None, weights=None, speed_limit=None,
                 min_prob: "float | None" = None, risk_options=None):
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
    return MergePlanner(Planner(model, lattice_options=lattice, weights=weights, risk_options=risk_options,
                                min_prob=min_prob), MergeGeometry.of(sc))


# ---- SUMO ------------------------------------------------------------------------------------------------------

def sumo_backend(name: str = "auto"):
    """(module, sumo binary or None): libsumo in-process, else TraCI with the sumo binary."""
    if name not in ("auto", "libsumo", "traci"):
        raise ValueError(f"backend must be 'auto', 'libsumo' or 'traci'; got {name!r}")
    if name in ("auto", "libsumo"):
        try:
            # libsumo prints a note about pyarrow's version on import (it bundles its own arrow, unused here)
            with contextlib.redirect_stdout(io.StringIO()):
                import libsumo
            return libsumo, None
        except ImportError:
            if name == "libsumo":
                raise SumoNotFoundError(f"the closed loop needs SUMO's libsumo Python module; {INSTALL_HINT}") \
                    from None
    try:
        import traci
    except ImportError:
        raise SumoNotFoundError(f"the closed loop needs SUMO's libsumo (or traci) Python module; {INSTALL_HINT}") \
            from None
    return traci, find_binary("sumo")


def prepare_network(directory, sc: "Scenario | str" = "merge", minutes: float = 5.0,
                    demand_scale: float = 1.0) -> "tuple[Path, Path]":
    """Write the scenario's network (netconvert) and its demand scaled by ``demand_scale`` into ``directory``;
    returns (net, routes)."""
    sc = get_scenario(sc) if isinstance(sc, str) else sc
    if not demand_scale >= 0:
        raise ValueError(f"demand_scale must be >= 0; got {demand_scale}")
    directory = Path(directory).resolve()
    directory.mkdir(parents=True, exist_ok=True)
    netconvert = find_binary("netconvert")
    paths = sc.write_plain_xml(directory, minutes)
    net = directory / f"{sc.name}.net.xml"
    run_tool(netconvert, ["--node-files", paths["nodes"].name, "--edge-files", paths["edges"].name,
                          "--connection-files", paths["connections"].name, "--output-file", net.name,
                          "--offset.disable-normalization", "true", "--no-turnarounds", "true",
                          "--xml-validation", "never"], directory / "netconvert.log", cwd=directory)
    routes = paths["routes"]
    if demand_scale != 1.0:
        tree = ET.parse(routes)
        root = tree.getroot()
        for flow in list(root.iter("flow")):
            rate = float(flow.get("period")[len("exp("):-1]) * demand_scale
            if rate > 0:
                flow.set("period", f"exp({rate:.6g})")
            else:
                root.remove(flow)
        tree.write(routes, encoding="UTF-8", xml_declaration=True)
    return net, routes


def _sumo_args(net: Path, routes: Path, sc: Scenario, seed: int) -> list:
    return ["-n", str(net), "-r", str(routes), "--step-length", f"{STEP:g}", "--seed", str(int(seed)),
            "--lanechange.duration", f"{sc.lanechange_duration:g}", "--time-to-teleport", "-1",
            "--collision.action", "warn", "--collision.check-junctions", "true",
            "--collision.mingap-factor", "0", "--no-step-log", "true", "--no-warnings", "true",
            "--xml-validation", "never", "--xml-validation.net", "never", "--xml-validation.routes", "never"]


class _Traffic:
    """Positions of every vehicle each step, 10 Hz buffers of their centres, their sizes."""

    def __init__(self, sumo, geometry: MergeGeometry):
        self.sumo, self.g = sumo, geometry
        self.buffers: dict = {}
        self.size: dict = {}
        self.number: dict = {}
        self.ids: list = []

    def update(self):
        v = self.sumo.vehicle
        ids = list(v.getIDList())
        for vid in ids:
            if vid not in self.size:
                self.size[vid] = (v.getLength(vid), v.getWidth(vid))
                self.number[vid] = len(self.number)
        length = np.array([self.size[i][0] for i in ids])
        front = np.array([v.getPosition(i) for i in ids]).reshape(-1, 2)
        angle = np.array([v.getAngle(i) for i in ids])
        speed = np.array([v.getSpeed(i) for i in ids])
        self.centre, self.heading = self.g.centre_from_sumo(front, angle, length)
        self.speed = speed
        self.index = {vid: k for k, vid in enumerate(ids)}
        present = set(ids)
        for gone in [i for i in self.buffers if i not in present]:
            del self.buffers[gone]
        for k, vid in enumerate(ids):
            self.buffers.setdefault(vid, deque(maxlen=_BUFFER)).append(self.centre[k].copy())
        self.ids = ids

    def near(self, ego: str, window: float) -> np.ndarray:
        """Indices (into ids) of the vehicles within ``window`` of the ego, the ego first."""
        e = self.index[ego]
        close = np.flatnonzero(np.abs(self.centre[:, 1] - self.centre[e, 1]) <= window)
        return np.r_[e, close[close != e]]

    def scene(self, ego: str, window: float, time_s: float):
        from ..planning import scene_from_state

        sel = self.near(ego, window)
        hist = np.full((sel.size, _HIST, 2), np.nan)
        n_hist = np.zeros(sel.size, dtype=np.int64)
        for r, k in enumerate(sel):
            buf = self.buffers[self.ids[k]]
            pts = [buf[j] for j in range(len(buf) - 1, -1, -_EVERY)][:_HIST]   # t, t - 0.2 s, ...
            hist[r, _HIST - len(pts):] = pts[::-1]
            n_hist[r] = len(pts) - 1
        ids = [self.ids[k] for k in sel]
        size = np.array([self.size[i] for i in ids])
        y = float(self.centre[sel[0], 1])
        lanes = self.g.lanes_at(y)
        return scene_from_state(hist, n_hist, size, 0, lanes, lane=self.g.lane_of(hist[:, -1, 0]),
                                ids=np.array([self.number[i] for i in ids]), road_bounds=(0.0, lanes[-1] +
                                                                                          0.5 * self.g.lane_width),
                                time=time_s)


_H = SPEC.dt                      # [s] spacing of a plan's samples
_HERMITE = np.linalg.inv(np.array([[_H ** 3, _H ** 4, _H ** 5], [3 * _H ** 2, 4 * _H ** 3, 5 * _H ** 4],
                                   [6 * _H, 12 * _H ** 2, 20 * _H ** 3]]))
_BRAKE = 4.0                      # [m/s^2] the fallback's deceleration when no candidate is left


def _quintic(p0, v0, a0, p1, v1, a1, t: float = STEP):
    """Position, velocity, acceleration at ``t`` of the quintic with (p, v, a) = (p0, v0, a0) at 0 and (p1, v1,
    a1) at 0.2 s (per axis): exact for the lattice's quintic / quartic candidates."""
    c3, c4, c5 = _HERMITE @ np.stack((p1 - p0 - v0 * _H - 0.5 * a0 * _H ** 2, v1 - v0 - a0 * _H, a1 - a0))
    p = p0 + v0 * t + 0.5 * a0 * t ** 2 + c3 * t ** 3 + c4 * t ** 4 + c5 * t ** 5
    v = v0 + a0 * t + 3 * c3 * t ** 2 + 4 * c4 * t ** 3 + 5 * c5 * t ** 4
    a = a0 + 6 * c3 * t + 12 * c4 * t ** 2 + 20 * c5 * t ** 3
    return p, v, a


def _advance(result, state: np.ndarray) -> "tuple[np.ndarray, np.ndarray, np.ndarray, bool]":
    """The ego's (x, y) position, velocity and acceleration 0.1 s after ``state`` (x, vx, ax, y, v, a) under the
    planning ``result``, and whether it is the in-lane braking fallback (no candidate).

    A :class:`~pip_native.planning.PlanResult`: the chosen candidate itself (quintic through the state and the
    candidate's position, velocity and acceleration at 0.2 s). Any other result: the quadratic through the
    state's position and the plan's first two samples. No candidate: brake at 4 m/s^2 in lane."""
    pos, vel, acc = state[[0, 3]], state[[1, 4]], state[[2, 5]]
    if getattr(result, "choice", 0) < 0:
        v = max(float(vel[1]), 0.0)
        dt = min(STEP, v / _BRAKE)
        p = np.array([pos[0], pos[1] + v * dt - 0.5 * _BRAKE * dt * dt])
        v_new = v - _BRAKE * dt
        return p, np.array([0.0, v_new]), np.array([0.0, -_BRAKE if v_new > 0 else 0.0]), True
    plan = np.asarray(result.plan, dtype=np.float64)
    lattice = getattr(result, "lattice", None)
    if lattice is not None and hasattr(result, "future"):
        c = result.choice
        v1 = result.future(lattice.velocity)[c][0]
        a1 = result.future(lattice.acceleration)[c][0]
        p, v, a = _quintic(pos, vel, acc, plan[0], v1, a1)
        return p, v, a, False
    c = (plan[1] - 2 * plan[0] + pos) / (2 * _H ** 2)
    b = (4 * plan[0] - 3 * pos - plan[1]) / (2 * _H)
    return pos + b * STEP + c * STEP ** 2, b + 2 * c * STEP, 2 * c, False


def _rms(a) -> float:
    a = np.asarray(a, dtype=np.float64)
    return float(np.sqrt(np.mean(a * a))) if a.size else 0.0


def _motion_metrics(positions: np.ndarray) -> dict:
    """Comfort from the ego's 10 Hz centres (K, 2): finite differences, RMS and max of |.| per axis."""
    out = {}
    p = np.asarray(positions)
    for order, name in ((2, "accel"), (3, "jerk")):
        d = np.diff(p, n=order, axis=0) / STEP ** order if p.shape[0] > order else np.zeros((0, 2))
        for axis, ax in ((1, "lon"), (0, "lat")):
            out[f"rms_{ax}_{name}"] = _rms(d[:, axis])
            out[f"max_abs_{ax}_{name}"] = float(np.abs(d[:, axis]).max()) if d.size else 0.0
    return out


def run_episode(planner, seed: int, config: EpisodeConfig = EpisodeConfig(), net=None, routes=None,
                backend: str = "auto", trace: bool = False, workdir=None) -> dict:
    """One closed-loop episode with SUMO's random seed ``seed``; returns its metrics (a JSON-ready dict; with
    ``trace`` also "trace": per step the recorded and commanded ego centres and the planning latency).

    ``planner``: anything with ``plan(scene) -> result`` whose ``result.plan`` is (25, 2) road-frame positions
    at t + 0.2 ... t + 5 s (a :class:`MergePlanner`, a :class:`~pip_native.planning.Planner`); a result with
    ``choice < 0`` (no candidate) makes the ego brake in its lane. ``net``/``routes``: from
    :func:`prepare_network` (built in ``workdir`` or a temporary directory when not given).
    """
    sc = get_scenario(config.scenario)
    g = MergeGeometry.of(sc)
    if net is None or routes is None:
        with tempfile.TemporaryDirectory(prefix="pip-loop-", dir=workdir) as tmp:
            net, routes = prepare_network(tmp, sc, config.sim_minutes(sc), config.demand_scale)
            return run_episode(planner, seed, config, net, routes, backend, trace)
    sumo, binary = sumo_backend(backend)
    args = _sumo_args(Path(net), Path(routes), sc, seed)
    t_wall = time.perf_counter()
    if binary is None:
        sumo.start(["sumo", *args])
    else:
        sumo.start([str(binary), *args])
    try:
        return _episode(sumo, planner, seed, config, sc, g, trace, t_wall)
    finally:
        sumo.close()


def _episode(sumo, planner, seed, config, sc, g, trace, t_wall) -> dict:
    v = sumo.vehicle
    ego = "ego"
    warmup = config.resolved_warmup(sc)
    for _ in range(int(round(warmup / STEP))):
        sumo.simulationStep()
    sumo.vehicletype.copy("car", "ego")
    sumo.vehicletype.setColor("ego", (255, 0, 0, 255))
    lane_y = -(g.acc_lane - 0.5) * g.lane_width
    _, pos, _ = sumo.simulation.convertRoad(config.ego_depart_y + g.x0, lane_y, False)
    v.add(ego, "ramp", typeID="ego", departPos=f"{pos:.3f}",
          departSpeed=f"{config.ego_depart_speed:g}", departLane="0")
    obstacle = None
    if config.obstacle is not None:
        lane, y_front, vtype = (*config.obstacle, "car")[:3]
        o_edge, o_pos, o_lane = sumo.simulation.convertRoad(y_front + g.x0, -(lane - 0.5) * g.lane_width, False)
        sumo.route.add("obstacle_route", [o_edge])
        obstacle = "obstacle"
        v.add(obstacle, "obstacle_route", typeID=vtype, departPos=f"{o_pos:.3f}", departSpeed="0",
              departLane=str(o_lane))
        v.setSpeedMode(obstacle, 0)
        v.setLaneChangeMode(obstacle, 0)
        v.setSpeed(obstacle, 0.0)
    # the ego enters when its spot is free; SUMO drives it for the hand-over
    traffic = _Traffic(sumo, g)
    waited = 0
    while ego not in v.getIDList():
        sumo.simulationStep()
        waited += 1
        if waited * STEP > 60.0:
            raise RuntimeError(f"the ego could not enter the ramp within 60 s (seed {seed})")
    traffic.update()
    for _ in range(int(round(config.handover / STEP))):
        sumo.simulationStep()
        traffic.update()
    v.setSpeedMode(ego, 0)
    v.setLaneChangeMode(ego, 0)
    t_start = sumo.simulation.getTime()
    length = traffic.size[ego][0]
    e = traffic.index[ego]
    state = np.array([traffic.centre[e, 0], 0.0, 0.0, traffic.centre[e, 1], v.getSpeed(ego), v.getAcceleration(ego)])

    recorded = [traffic.centre[traffic.index[ego]].copy()]
    commanded, latency, candidates = [], [], []
    min_gap, min_ttc, min_follower_acc = math.inf, math.inf, math.inf
    outcome, collided_with, collision_source, collision_where, collision_info = "timeout", None, None, None, None
    merged_at, fallbacks, other_collisions = None, 0, 0
    n_steps = int(round(config.max_time / STEP))
    sim_s = plan_s = 0.0
    for step in range(n_steps):
        now = t_start + step * STEP
        t0 = time.perf_counter()
        scene = traffic.scene(ego, config.window, now)
        # the ego knows its own velocity and acceleration: those of the motion it executes (SUMO's at hand-over)
        scene.ego_state = state.copy()
        scene.current_lane = int(np.abs(scene.lanes - state[0]).argmin())
        result = planner.plan(scene)
        target, vel, acc, fallback = _advance(result, state)
        fallbacks += fallback
        latency.append(time.perf_counter() - t0)
        plan_s += latency[-1]
        candidates.append(int(getattr(result, "n_candidates", 1)))
        heading = math.atan2(vel[1], vel[0]) if float(vel @ vel) > 1e-6 else 0.5 * math.pi
        fx, fy, angle = g.sumo_from_centre(target, heading, length)
        v.moveToXY(ego, "", -1, fx, fy, angle, 2)
        commanded.append(target)
        t1 = time.perf_counter()
        sumo.simulationStep()
        sim_s += time.perf_counter() - t1
        if ego not in v.getIDList():
            raise RuntimeError(f"SUMO removed the ego at t = {now + STEP:.1f} s (seed {seed})")
        traffic.update()
        e = traffic.index[ego]
        p = traffic.centre[e].copy()
        recorded.append(p)
        state = np.array([p[0], vel[0], acc[0], p[1], vel[1], acc[1]])

        # collisions: SUMO's (bumper gaps on the lanes a vehicle occupies) and the boxes' overlap
        hits: dict = {}
        for c in sumo.simulation.getCollisions():
            if ego in (c.collider, c.victim):
                hits.setdefault(c.victim if c.collider == ego else c.collider, set()).add("sumo")
            else:
                other_collisions += 1
        near = traffic.near(ego, 30.0)[1:]
        if near.size:
            from ..kernels.collision import first_collision

            others = np.concatenate([traffic.centre[near], traffic.heading[near, None]], axis=-1)[:, None]
            sizes = np.array([traffic.size[traffic.ids[k]] for k in near])
            first = first_collision(np.array([[[p[0], p[1], traffic.heading[e]]]]), np.array(traffic.size[ego]),
                                    others, sizes)[0]
            for k in near[first >= 0]:
                hits.setdefault(traffic.ids[k], set()).add("box")
        hit = None
        if hits:
            other = sorted(hits, key=lambda i: (-len(hits[i]), i))[0]
            k = traffic.index[other]
            dy = float(traffic.centre[k, 1] - p[1])
            # from where the other was a step before: overlapping the ego laterally (ahead or behind), or not (side)
            buf = traffic.buffers[other]
            before = buf[-2] if len(buf) > 1 else buf[-1]
            apart = np.abs(before - recorded[-2])
            if apart[0] < 0.5 * (traffic.size[ego][1] + traffic.size[other][1]):
                where = "ahead" if before[1] > recorded[-2][1] else "behind"
            else:
                where = "side"
            hit = (other, "+".join(sorted(hits[other])), where,
                   {"ego_speed_mps": float(np.hypot(*vel)), "other_speed_mps": float(traffic.speed[k]),
                    "ego_lateral_m": float(p[0]), "other_lateral_m": float(traffic.centre[k, 0]), "dy_m": dy})
        # gaps and time to collision to the vehicles overlapping the ego laterally, ahead and behind
        if near.size:
            we, le = traffic.size[ego][1], length
            sizes = np.array([traffic.size[traffic.ids[k]] for k in near])
            dx = traffic.centre[near, 0] - p[0]
            dy = traffic.centre[near, 1] - p[1]
            overlap = np.abs(dx) < 0.5 * (we + sizes[:, 1])
            if overlap.any():
                gap = np.abs(dy[overlap]) - 0.5 * (le + sizes[overlap, 0])
                v_ego = (p[1] - recorded[-2][1]) / STEP
                v_other = traffic.speed[near][overlap] * np.sin(traffic.heading[near][overlap])
                closing = np.where(dy[overlap] > 0, v_ego - v_other, v_other - v_ego)
                min_gap = min(min_gap, float(gap.min()))
                ttc = np.where(closing > 0, np.maximum(gap, 0.0) / np.where(closing > 0, closing, 1.0), np.inf)
                min_ttc = min(min_ttc, float(ttc.min()))
        follower = v.getFollower(ego, 60.0)
        if follower and follower[0]:
            min_follower_acc = min(min_follower_acc, float(v.getAcceleration(follower[0])))

        front = p[1] + 0.5 * length
        if merged_at is None and p[0] < g.merge_line and g.acc_start <= front <= g.acc_end:
            merged_at = {"time_s": round(now + STEP - t_start, 3), "y_m": round(float(p[1]), 3)}
        if hit is not None:
            outcome, (collided_with, collision_source, collision_where, collision_info) = "collision", hit
            break
        if p[0] > g.merge_line and front > g.acc_end:
            outcome = "lane_end"
            break
        if p[1] >= g.acc_end + config.finish_after:
            outcome = "completed"
            break

    rec = np.array(recorded)
    duration = (rec.shape[0] - 1) * STEP
    progress = float(rec[-1, 1] - rec[0, 1])
    lat = np.array(latency) * 1e3
    out = {
        "seed": int(seed),
        "outcome": outcome,
        "collision": outcome == "collision",
        "collided_with": collided_with,
        "collision_source": collision_source,
        "collision_where": collision_where,
        "collision_state": collision_info,
        "merged": merged_at is not None,
        "merge_success": merged_at is not None and outcome in ("completed", "timeout"),
        "merge": merged_at,
        "duration_s": round(duration, 3),
        "progress_m": progress,
        "path_length_m": float(np.linalg.norm(np.diff(rec, axis=0), axis=1).sum()),
        "mean_speed_mps": progress / duration if duration > 0 else 0.0,
        "start_y_m": float(rec[0, 1]),
        "end_y_m": float(rec[-1, 1]),
        **_motion_metrics(rec),
        "min_gap_m": None if math.isinf(min_gap) else min_gap,
        "min_ttc_s": None if math.isinf(min_ttc) else min_ttc,
        "min_follower_accel_mps2": None if math.isinf(min_follower_acc) else min_follower_acc,
        "other_collisions": other_collisions,
        "fallback_cycles": fallbacks,
        "cycles": len(latency),
        "mean_candidates": float(np.mean(candidates)) if candidates else 0.0,
        "latency_ms_median": float(np.median(lat)) if lat.size else 0.0,
        "latency_ms_p95": float(np.percentile(lat, 95)) if lat.size else 0.0,
        "ego_start_time_s": float(t_start),
        "wall_s": time.perf_counter() - t_wall,
        "plan_s": plan_s,
        "sumo_s": sim_s,
    }
    if trace:
        out["trace"] = {"recorded": rec, "commanded": np.array(commanded).reshape(-1, 2),
                        "latency_s": np.array(latency)}
    return out


def _as_planner(model_or_planner, sc, config: EpisodeConfig):
    import torch

    if isinstance(model_or_planner, (str, Path)):
        from ..checkpoint import model_from_checkpoint
        model_or_planner = model_from_checkpoint(model_or_planner)
    if isinstance(model_or_planner, torch.nn.Module):
        return make_planner(model_or_planner, sc, speed_limit=config.speed_limit)
    from ..planning import Planner
    if isinstance(model_or_planner, Planner):
        return MergePlanner(model_or_planner, MergeGeometry.of(sc))
    if not callable(getattr(model_or_planner, "plan", None)):
        raise TypeError("expected a model, a checkpoint path, a Planner or an object with plan(scene); got "
                        f"{type(model_or_planner).__name__}")
    return model_or_planner


def run_episodes(model_or_planner, n_episodes: int, seed: int = 1, config: EpisodeConfig = EpisodeConfig(),
                 backend: str = "auto", workdir=None, on_episode=None) -> list:
    """``n_episodes`` episodes with SUMO seeds ``seed``, ``seed + 1``, ... (the traffic and, through it, the
    ego's insertion differ per seed; the same seed gives the same episode). ``model_or_planner``: a pip_native
    model (planned with :func:`make_planner`), a checkpoint path, a Planner (wrapped in :class:`MergePlanner`)
    or any object with ``plan(scene)``. ``on_episode(index, metrics)`` is called after each. Returns the
    episodes' metric dicts (:func:`run_episode`)."""
    if isinstance(n_episodes, bool) or int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer; got {n_episodes!r}")
    sc = get_scenario(config.scenario)
    planner = _as_planner(model_or_planner, sc, config)
    sumo_backend(backend)   # fail before building anything when SUMO is missing
    out = []
    with tempfile.TemporaryDirectory(prefix="pip-loop-", dir=workdir) as tmp:
        net, routes = prepare_network(tmp, sc, config.sim_minutes(sc), config.demand_scale)
        for i in range(int(n_episodes)):
            ep = run_episode(planner, seed + i, config, net, routes, backend)
            ep["episode"] = i
            out.append(ep)
            if on_episode is not None:
                on_episode(i, ep)
    return out


def _mean(values) -> "float | None":
    vals = [float(x) for x in values if x is not None]
    return float(np.mean(vals)) if vals else None


def aggregate(episodes: list) -> dict:
    """Rates and means over episodes: collision rate, merge success rate, outcome counts, mean progress and
    speed, comfort (mean of the per-episode RMS accelerations and jerks), safety margins (mean, median and worst
    of the per-episode minima), where the collisions were (the other vehicle ahead of the ego, behind it, or side
    by side: judged from their positions a step before), planning latency (median of the per-episode medians)."""
    n = len(episodes)
    if n == 0:
        raise ValueError("no episodes to aggregate")
    out = {"episodes": n,
           "collision_rate": sum(e["collision"] for e in episodes) / n,
           "merge_success_rate": sum(e["merge_success"] for e in episodes) / n,
           "merged_rate": sum(e["merged"] for e in episodes) / n,
           "outcomes": {o: sum(e["outcome"] == o for e in episodes) for o in OUTCOMES}}
    for key in ("progress_m", "mean_speed_mps", "duration_s", "rms_lon_accel", "rms_lat_accel", "rms_lon_jerk",
                "rms_lat_jerk", "max_abs_lon_accel", "max_abs_lat_accel", "fallback_cycles", "mean_candidates"):
        out[f"mean_{key}"] = _mean(e[key] for e in episodes)
    for key in ("min_gap_m", "min_ttc_s", "min_follower_accel_mps2"):
        vals = [e[key] for e in episodes if e[key] is not None]
        out[f"mean_{key}"] = _mean(vals)
        out[f"worst_{key}"] = float(min(vals)) if vals else None
        out[f"median_{key}"] = float(np.median(vals)) if vals else None
    out["collisions_where"] = {w: sum(e["collision_where"] == w for e in episodes) for w in ("ahead", "behind", "side")}
    merges = [e["merge"]["y_m"] for e in episodes if e["merge"]]
    out["mean_merge_y_m"] = _mean(merges)
    out["latency_ms_median"] = float(np.median([e["latency_ms_median"] for e in episodes]))
    out["latency_ms_p95"] = float(np.max([e["latency_ms_p95"] for e in episodes]))
    out["wall_s"] = float(sum(e["wall_s"] for e in episodes))
    return out


def config_dict(config: EpisodeConfig) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()}

