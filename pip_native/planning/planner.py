"""One planning cycle: candidate plans (C++ lattice) -> the others' predicted reaction to each (one batched pass)
-> collision risk (C++ kernel) and cost -> the choice.

    planner = Planner(model)                      # PiP: predictions conditioned on every candidate
    result = planner.plan(scene)                  # a Scene from scene_from_dataset / scene_from_state
    result.plan                                   # (25, 2) the chosen candidate's (x, y) at t + 0.2 ... t + 5 s
    result.scores.terms["risk"]                   # every candidate's cost terms

A model that ignores the plan (PiP-noPlan, CS-LSTM, constant velocity) gives the classic planner that scores
every candidate against one fixed prediction.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from .._validate import as_float, as_scalar
from ..amp import check_amp
from ..kernels.lattice import PER_CANDIDATE, Lattice, LatticeOptions, plan_lattice
from ..spec import SPEC
from .cost import CostWeights, RiskOptions, Scores, gap_eligible, score_plans
from .fallback import is_fallback, with_fallback
from .predict import CandidatePrediction, plan_positions, predict_candidates, uses_plan
from .restrict import MAX_HEADING_DEG, check_max_heading, limit_heading
from .safety import GapOptions, gap_margin, target_velocity
from .scene import FUT_STEPS, Scene
from .topology import MergeOptions, expect_merges

__all__ = ["Planner", "PlanResult", "default_plan", "merge_speed", "in_merge_zone", "MERGE_SPEED_RANGE", "MERGE_ZONE"]


def default_plan(scene: Scene, dt: float = SPEC.dt) -> np.ndarray:
    """(25, 2) the ego's default continuation at t + dt ... t + 25 dt: its lateral position and its speed along
    the road held (what the others can expect from its motion alone)."""
    x, _, _, y, v, _ = (float(a) for a in scene.ego_state)
    t = dt * np.arange(1, FUT_STEPS + 1)
    return np.stack([np.full(FUT_STEPS, x), y + v * t], axis=-1)


@dataclass
class PlanResult:
    """The outcome of :meth:`Planner.plan` for N candidates."""

    scene: Scene
    lattice: Lattice
    prediction: CandidatePrediction
    scores: Scores
    timings: dict = field(default_factory=dict)  #: seconds per stage: lattice, encode/plan/fusion/decode, cost

    @property
    def choice(self) -> int:
        """Index of the chosen candidate; -1 when the lattice kept none."""
        return self.scores.choice

    @property
    def n_candidates(self) -> int:
        return int(self.lattice.position.shape[0])

    @property
    def plan(self) -> np.ndarray:
        """(25, 2) the chosen plan's future positions."""
        if self.choice < 0:
            raise ValueError("no candidate plan survived the lattice's limits (see lattice.counts)")
        return self.future(self.lattice.position)[self.choice]

    def future(self, per_step: np.ndarray) -> np.ndarray:
        """A per-step lattice array without its t = 0 sample (if the lattice has one)."""
        return per_step[:, 1:] if self.lattice.times.shape[0] and self.lattice.times[0] == 0 else per_step

    def candidate(self, i: int) -> dict:
        """Everything about candidate ``i``: its lattice parameters, cost and terms."""
        lat, s = self.lattice, self.scores
        return {
            "index": int(i),
            "chosen": bool(i == self.choice),
            "lane_offset": int(lat.lane_offset[i]),
            "lateral_duration": float(lat.lateral_duration[i]),
            "target_speed": float(lat.target_speed[i]),
            "longitudinal_duration": float(lat.longitudinal_duration[i]),
            "cost": float(s.cost[i]),
            "terms": {k: float(v[i]) for k, v in s.terms.items()},
            "weighted": {k: float(v[i]) for k, v in s.weighted.items()},
            "collides": bool((s.first_step[i] >= 0).any()),
            "first_collision_s": (
                float((s.first_step[i][s.first_step[i] >= 0].min() + 1) * SPEC.dt)
                if (s.first_step[i] >= 0).any()
                else None
            ),
        }

    def to_dict(self) -> dict:
        """JSON-ready: the scene's identity, lattice counts, timings, the choice and every candidate."""
        sc = self.scene
        return {
            "scene": {
                "time": sc.time,
                "ego_id": sc.ego_id,
                "ego_state": sc.ego_state.tolist(),
                "targets": sc.target_id.tolist(),
                "lanes": sc.lanes.tolist(),
                **sc.meta,
            },
            "conditional": bool(self.prediction.conditional),
            "lattice": self.lattice.counts,
            "choice": self.choice,
            "timings_ms": {k: 1e3 * v for k, v in self.timings.items()},
            "weights": {k: v for k, v in self.scores.weights.__dict__.items()},
            "candidates": [self.candidate(i) for i in range(self.n_candidates)],
        }


class Planner:
    """Chooses an ego plan per scene. ``model``: any pip_native predictor in eval mode (PiP conditions its
    predictions on each candidate). One knob, ``risk_options.min_mode_prob`` (default
    :data:`~pip_native.planning.cost.MIN_MODE_PROB`): maneuver modes below this probability are neither decoded
    (see :func:`predict_candidates`) nor checked; ``min_prob``, when given, sets it (``risk_options``'s other
    fields kept). ``amp``: "bf16" autocast for the prediction (:mod:`pip_native.amp`). ``merge_options``: how
    targets in a lane that ends are expected to leave it (:mod:`.topology`; ``MergeOptions(enabled=False)``:
    not at all). ``gap_options``: the safe-gap rule (:mod:`.safety`; ``GapOptions(enabled=False)``: none).
    ``max_heading_deg``: candidates whose motion turns further than this from the road's direction are dropped
    (:func:`~pip_native.planning.restrict.limit_heading`: no lateral moves at a standstill; None: kept).
    ``merge_speed_cap``: while the ego is near the end of a lane that ends (:func:`in_merge_zone`), progress beyond
    holding the speed of the traffic in the lane it must merge into (:func:`merge_speed`) earns nothing, so that
    it matches that lane's speed and waits for a gap there instead of racing past the traffic it must merge into
    (False: progress uncapped)."""

    def __init__(
        self,
        model,
        lattice_options: "LatticeOptions | None" = None,
        weights: "CostWeights | None" = None,
        risk_options: "RiskOptions | None" = None,
        min_prob: "float | None" = None,
        amp: str = "off",
        merge_options: "MergeOptions | None" = None,
        gap_options: "GapOptions | None" = None,
        max_heading_deg: "float | None" = MAX_HEADING_DEG,
        merge_speed_cap: bool = True,
    ):
        self.model = model.eval()
        self.lattice_options = LatticeOptions() if lattice_options is None else lattice_options
        self.weights = CostWeights() if weights is None else weights
        risk_options = RiskOptions() if risk_options is None else risk_options
        if not isinstance(risk_options, RiskOptions):
            raise TypeError(f"`risk_options` must be a RiskOptions; got {type(risk_options).__name__}")
        if min_prob is not None:
            min_prob = as_scalar("min_prob", min_prob, minimum=0.0)
            if min_prob >= 1.0:
                raise ValueError(f"`min_prob` must be below 1; got {min_prob}")
            risk_options = replace(risk_options, min_mode_prob=min_prob)
        self.risk_options = risk_options
        self.amp = check_amp(amp)
        self.merge_options = MergeOptions() if merge_options is None else merge_options  # see .topology
        gap_options = GapOptions() if gap_options is None else gap_options
        if not isinstance(gap_options, GapOptions):
            raise TypeError(f"`gap_options` must be a GapOptions; got {type(gap_options).__name__}")
        self.gap_options = gap_options.check()
        self.max_heading_deg = None if max_heading_deg is None else check_max_heading(max_heading_deg)
        if not isinstance(merge_speed_cap, bool):
            raise TypeError(f"`merge_speed_cap` must be a bool; got {type(merge_speed_cap).__name__}")
        self.merge_speed_cap = merge_speed_cap

    @property
    def min_prob(self) -> float:
        """The mode-probability threshold of decoding and of the risk: ``risk_options.min_mode_prob``."""
        return float(self.risk_options.min_mode_prob)

    def candidates(self, scene: Scene) -> Lattice:
        """The lattice's candidates and, last, the safe fallback (:func:`~pip_native.planning.with_fallback`: brake
        to a stop in lane, its lateral motion settling where re-centring would turn further than
        ``max_heading_deg``), without those that turn further than ``max_heading_deg`` from the road."""
        lattice = plan_lattice(
            scene.ego_state, scene.lanes, scene.current_lane, scene.road_bounds, self.lattice_options
        )
        lattice = with_fallback(lattice, self.lattice_options, self.max_heading_deg)
        return lattice if self.max_heading_deg is None else limit_heading(lattice, self.max_heading_deg)

    def plan(self, scene: Scene, lattice: "Lattice | None" = None, preferred_lateral=None) -> PlanResult:
        """One cycle on ``scene`` (a given ``lattice`` replaces the generated candidates; ``preferred_lateral``:
        where the lane term pulls, see :func:`score_plans`; default each candidate's current lane centre)."""
        if not isinstance(scene, Scene):
            raise TypeError(f"`scene` must be a Scene; got {type(scene).__name__}")
        timings: dict = {}
        t0 = time.perf_counter()
        if lattice is None:
            lattice = self.candidates(scene)
        timings["lattice"] = time.perf_counter() - t0
        return self.score(scene, lattice, timings, t0, preferred_lateral=preferred_lateral, lane_ends=scene.lane_ends)

    def score(self, scene: Scene, lattice: Lattice, timings: dict, t0: float, **score_kw) -> PlanResult:
        """Prediction, risk and cost of the given candidates (the rest of :meth:`plan`): for a plan-conditioned
        model with RiskOptions.reactions "robust", the ego's :func:`default_plan` is predicted in the same batch
        as the candidates and scored against too."""
        margin = None
        if self.merge_speed_cap and lattice.position.shape[0] and in_merge_zone(scene):
            speed = merge_speed(scene)
            if speed is not None:
                score_kw = {
                    **score_kw,
                    "progress_cap": max(speed, 0.0) * float(self.lattice_options.steps * self.lattice_options.dt),
                }
        if self.gap_options.enabled:
            tg = time.perf_counter()
            margin = gap_margin(
                lattice,
                scene.ego_size,
                *gap_vehicles(scene),
                -float(self.lattice_options.lon_accel_min),
                self.gap_options,
                mandatory_change=in_ending_lane(scene),
            )
            if self.gap_options.prune:
                lattice, margin, score_kw = _prune(lattice, margin, score_kw)
            timings["gap"] = time.perf_counter() - tg
        robust = self.risk_options.reactions == "robust" and uses_plan(self.model) and lattice.position.shape[0] > 0
        plans = lattice
        if robust:
            plans = np.concatenate([plan_positions(lattice), default_plan(scene)[None]], axis=0)
        pred = predict_candidates(self.model, scene, plans, min_prob=self.min_prob, amp=self.amp, profile=timings)
        pred = expect_merges(scene, pred, self.merge_options)  # targets leave lanes that end (.topology)
        default = None
        if robust:
            default = (pred.traj[-1], pred.mode_prob[-1])
            pred = CandidatePrediction(pred.traj[:-1], pred.mode_prob[:-1], pred.conditional)
        t1 = time.perf_counter()
        scores = score_plans(
            lattice,
            scene.ego_size,
            pred.traj,
            pred.mode_prob,
            scene.target_position,
            scene.target_size,
            self.weights,
            self.risk_options,
            default_prediction=default,
            gap_margin=margin,
            **score_kw,
        )
        timings["cost"] = time.perf_counter() - t1
        timings["total"] = time.perf_counter() - t0
        return PlanResult(scene, lattice, pred, scores, timings)


def gap_vehicles(scene: Scene):
    """(position (V, 2), velocity (V, 2), size (V, 2)) of the vehicles the safe-gap rule checks: every vehicle the
    scene knows around the ego (``scene.meta["vehicles"]``, the ego first, as the closed loop's scenes carry them:
    within 120 m, beyond the predictor's 25 x 5 grid of about +-30 m, which at 30 m/s behind a car 15 m/s slower
    is too short to stop in), else the predictor's targets (velocity from their last two history samples)."""
    vehicles = scene.meta.get("vehicles") if isinstance(scene.meta, dict) else None
    if vehicles is None:
        return scene.target_position, target_velocity(scene.target_history, SPEC.dt), scene.target_size
    keys = ("position", "velocity", "size")
    if not isinstance(vehicles, dict) or any(k not in vehicles for k in keys):
        got = sorted(map(str, vehicles)) if isinstance(vehicles, dict) else type(vehicles).__name__
        raise ValueError(f"scene.meta['vehicles'] must be a dict of {', '.join(keys)}; got {got}")
    pos, vel, size = (as_float(f"scene.meta['vehicles']['{k}']", vehicles[k]) for k in keys)
    n = pos.shape[0] if pos.ndim else 0
    if n == 0 or pos.shape != (n, 2) or vel.shape != (n, 2) or size.shape != (n, 2):
        raise ValueError(
            "scene.meta['vehicles'] must hold position, velocity and size of shape (V, 2), the ego first; got "
            f"{pos.shape}, {vel.shape}, {size.shape}"
        )
    return pos[1:], vel[1:], size[1:]


#: [m] how far ahead of and behind the ego the vehicles that set :func:`merge_speed` are looked for
MERGE_SPEED_RANGE = 60.0
#: (seconds at the ego's speed, metres at least): how near the end of its lane the ego is in the merge zone
#: (:func:`in_merge_zone`), where the planner matches the speed of the lane it must merge into
MERGE_ZONE = (6.0, 100.0)


def in_merge_zone(scene: Scene, zone=MERGE_ZONE) -> bool:
    """Whether the ego is in a lane that ends (:func:`in_ending_lane`) and its front is within ``zone`` = (s, m)
    of that end: max(m, s x its speed) metres. Farther upstream it drives as in any lane (an empty lane that ends
    is driven to near its end, as people do, and merged from there)."""
    if not in_ending_lane(scene):
        return False
    seconds, metres = zone
    x, _, _, y, v, _ = (float(a) for a in scene.ego_state)
    left = float(scene.lane_ends[scene.current_lane]) - (y + 0.5 * float(scene.ego_size[0]))
    return left <= max(metres, seconds * max(v, 0.0))


def merge_speed(scene: Scene, reach: float = MERGE_SPEED_RANGE) -> "float | None":
    """[m/s] the median longitudinal speed of the vehicles (:func:`gap_vehicles`) within ``reach`` metres ahead of
    or behind the ego in the lane it must merge into: the nearest lane to its own that does not end
    (``scene.lane_ends``); None where no lane ends, or none of them is there."""
    if not in_ending_lane(scene) or np.isfinite(scene.lane_ends).all():
        return None
    lanes = np.asarray(scene.lanes, dtype=np.float64)  # two or more: the ego's, which ends, and one that does not
    open_lanes = np.flatnonzero(~np.isfinite(scene.lane_ends))
    target = open_lanes[np.abs(open_lanes - scene.current_lane).argmin()]
    half = 0.5 * float(np.diff(lanes).min())
    pos, vel, _ = gap_vehicles(scene)
    near = (np.abs(pos[:, 0] - lanes[target]) < half) & (np.abs(pos[:, 1] - float(scene.ego_state[3])) <= reach)
    return float(np.median(vel[near, 1])) if near.any() else None


def in_ending_lane(scene: Scene) -> bool:
    """Whether the ego is in a lane that ends ahead (``scene.lane_ends`` finite at its lane; False where the scene
    has no lane ends): its lane change is then mandatory (the safe-gap rule's ``mandatory_change``)."""
    ends = scene.lane_ends
    return ends is not None and bool(np.isfinite(ends[scene.current_lane]))


def _prune(lattice: Lattice, margin: np.ndarray, score_kw: dict):
    """The candidates the choice could take under the safe-gap rule (:func:`~.cost.gap_eligible`) and the safe
    fallback; per-candidate ``score_kw`` (``preferred_lateral``) cut alike."""
    if margin.shape[0] == 0:
        return lattice, margin, score_kw
    keep = gap_eligible(margin) | is_fallback(lattice)
    if keep.all():
        return lattice, margin, score_kw
    pref = score_kw.get("preferred_lateral")
    if pref is not None and np.ndim(pref) == 1:
        score_kw = {**score_kw, "preferred_lateral": np.asarray(pref)[keep]}
    return lattice._replace(**{name: getattr(lattice, name)[keep] for name in PER_CANDIDATE}), margin[keep], score_kw
