"""Collision risk and cost of candidate ego plans under per-candidate predictions of the other vehicles.

Road frame: x lateral (to the right), y longitudinal (direction of travel); metres, seconds. Predictions follow
:class:`pip_native.models.common.Prediction`: per target and mode, 25 steps of (mu_x, mu_y, sigma_x, sigma_y, rho)
relative to the target's position at t, steps at dt, 2 dt, ... (0.2 .. 5 s). For PiP the prediction depends on
the ego plan, hence one prediction per candidate: traj (N, M, K, T, 5), mode_prob (N, M, K). A planner that
predicts once for every candidate (constant velocity, or PiP fed a fixed plan) uses :func:`shared_prediction`.

Collision, model "probability" (the default, RiskOptions.model): every target's box sits at its predicted
mean's centre, its centre the predicted bivariate Gaussian, pointing along the mean's displacement (below);
:func:`pip_native.kernels.collision_probability` gives the probability that the ego's and the target's boxes
overlap at each step, p_t. Steps along one predicted trajectory are strongly correlated (one mode's error is a
drift that persists), so the probability of a collision within the horizon is taken as max_t p_t (exact for
fully correlated steps, a lower bound of the union; independent steps would give 1 - prod(1 - p_t), which
counts one persistent near miss 25 times), discounted: max_t p_t exp(-t / tau). A mode's "first step" is the
first with p_t >= RiskOptions.collision_threshold.

Collision, model "boxes" (the previous default): every target's box sits at its predicted mean, pointing along the mean's displacement since the last
step (along the road, pi/2, when it moved less than 1 mm), its length grown by ``sigma_scale`` times the predicted
standard deviation along that heading and its width by the one across it (see SIGMA_MODES); the ego's box follows
the plan with its heading. :func:`pip_native.kernels.first_collision` (per-plan others, or shared ones for a
shared prediction) gives the first overlapping step per (candidate, target, mode).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np

from .._validate import as_float, as_scalar
from ..kernels.collision import first_collision
from ..kernels.lattice import Lattice
from ..kernels.risk import MAX_THREADS, check_threads, collision_probability
from ..spec import SPEC

__all__ = [
    "MIN_MODE_PROB",
    "GAP_TIE",
    "gap_eligible",
    "RiskOptions",
    "CostWeights",
    "Risk",
    "Scores",
    "collision_risk",
    "score_plans",
    "shared_prediction",
    "target_poses",
    "SIGMA_MODES",
    "REACTIONS",
    "RISK_MODELS",
    "RELATIONS",
    "relations",
]

_HALF_PI = 0.5 * np.pi
_STILL = 1e-3  # [m] a target mean that moved less than this in a step points along the road
_FAR = 1e7  # [m] where the boxes of skipped modes are put: the kernel rejects them at its cheapest test
#: [m] when no candidate keeps the safe gap (:mod:`.safety`), those within this of the largest margin are chosen from
GAP_TIE = 0.5

#: How a target's box grows with its predicted (sigma_x, sigma_y, rho). "axis" (the default): the covariance
#: projected on the box's own axes, its length grown by the standard deviation along its heading and its width by
#: the one across (on a highway: the longitudinal sigma, metres at 5 s, ahead and behind; the lateral sigma, a
#: few decimetres, to the sides). The others grow the box by one margin on every side: "min" is about the lateral
#: sigma on a highway (a leader's longitudinal uncertainty is then ignored), "max" about the longitudinal one
#: (every box then reaches into the neighbouring lanes too).
SIGMA_MODES = ("axis", "min", "max", "mean", "lateral", "longitudinal")

#: The planner's one mode-probability knob (RiskOptions.min_mode_prob's default): maneuver modes less probable
#: than this are neither decoded (:class:`~pip_native.planning.Planner`) nor checked for collisions.
MIN_MODE_PROB = 0.01

#: How a plan-conditioned prediction enters the risk, see RiskOptions.reactions.
REACTIONS = ("robust", "trust")

#: How predictions become a per-mode risk, see RiskOptions.model.
RISK_MODELS = ("probability", "boxes")

#: Where a target is relative to the ego at the step that sets its risk (ego frame: along and across the ego's
#: heading): "leader" ahead with the two boxes overlapping across (|across| < (ego width + target width) / 2,
#: the side-by-side contact distance), the ego runs into it; "follower" behind with that overlap, it runs into
#: the ego; "side" otherwise. See :func:`relations`.
RELATIONS = ("leader", "follower", "side")


@dataclass(frozen=True)
class RiskOptions:
    """How predictions become a collision risk."""

    model: str = "probability"
    """"probability": the per-step collision probability of the Gaussian predictions
    (:func:`~pip_native.kernels.collision_probability`), max over the steps, discounted; "boxes": the first
    overlap of boxes grown by ``sigma_scale`` sigma (:func:`~pip_native.kernels.first_collision`), discounted
    (``sigma_scale`` and ``sigma`` apply to "boxes" only). See RISK_MODELS and the module's docstring."""
    collision_threshold: float = 0.1
    """a step whose collision probability (model "probability"; model "boxes": 1 at an overlap, else 0) is at
    least this counts as a predicted collision (Risk.first_step, the figures' and JSON's "collides", and the
    no-leader-collision rule in :func:`score_plans`, for both models).
    0.1 with CostWeights.risk_slack 0.01: on tuning seeds 1-10 of the closed-loop merge, 0.25 with 0.05 let PiP
    run into a vehicle cutting in once (README, "Closed loop")."""

    sigma_scale: float = 2.0
    """k: a target's box grows by k * sigma [m] at each step, ahead and behind / to both sides (0: boxes at the
    means only). 2 covers about 95 % of each axis's predicted spread; in the closed-loop merge it cut PiP's
    collisions from 25 % (k = 1) to 5 % of 20 episodes (README, "Closed loop")."""
    sigma: str = "axis"
    """which sigma, see SIGMA_MODES."""
    min_mode_prob: float = MIN_MODE_PROB
    """modes less probable than this are not checked (they add nothing to the risk); the
    :class:`~pip_native.planning.Planner` does not decode them either (the one knob: ``Planner(min_prob=...)``
    and ``pip-native plan --min-prob`` set it)."""
    time_constant: float = 4.0
    """[s] tau: a collision first found at time t counts exp(-t / tau) (at 0.2 s: 0.95, at 5 s: 0.29)."""
    lane_end_speed: "float | None" = 10.0
    """[m/s] v_end: a candidate that ends its horizon T still in a lane that ends, the ego's front d [m] before the
    end now, counts exp(-max(T, d / v_end) / tau) into its lane-end risk (``lane_ends`` of :func:`score_plans`): it
    must still leave the lane later, as if it reached the end at v_end from now, but not before the horizon; the
    tail of the lane-end rule beyond the horizon, so that the nearer the end, the more a merge's risk is worth
    taking (50 m before the end or less: 0.29; 100 m: 0.08; 200 m: 0.007). The same for every candidate that stays
    in the lane, whatever its speed: a tail from where the candidate ends its horizon made slowing down look safer
    (fresh seed 5066 braked from 18 to 5 m/s 130 m before the end, only the slowest plans within the risk slack,
    and then found no gap in 17 m/s traffic). None: no tail, only a candidate passing the end counts."""
    dt: float = SPEC.dt
    """[s] step of the predictions: step s (0-based) is at (s + 1) dt."""
    reactions: str = "robust"
    """for a predictor conditioned on the plan (PiP): "trust" scores each candidate against the others' predicted
    reaction to it alone; "robust" also against their prediction under the ego's default continuation (its
    lane and speed held; :class:`~pip_native.planning.Planner` predicts it in the same batch) and takes the larger
    risk: the others cannot see the ego's plan, only its motion, and may not yield as predicted."""
    threads: "int | None" = None
    """threads of the collision-probability kernel (model "probability"); None: as many as torch uses
    (``torch.get_num_threads()``, which the planner's prediction runs on). The risk is the same for any."""


@dataclass(frozen=True)
class CostWeights:
    """cost = risk * R + progress * (-P / P_ref) + jerk * J + lat_accel * A + lane * D, lower is better, with

    * R: the collision risk, sum over targets and modes of P(mode) * w * the mode's risk (RiskOptions.model:
      max_t p_t exp(-t / tau), or exp(-t_first / tau) for "boxes"; 0 when nothing hits), w = ``risk_leader``,
      ``risk_follower`` or ``risk_side`` by where the target is at the step that sets it (RELATIONS): in
      [0, number of targets], plus exp(-t / tau) when the ego passes the end of its lane at t (``lane_ends``
      of :func:`score_plans`). A likely collision outweighs everything else with the defaults.
    * P: progress, the longitudinal distance covered over the horizon [m]; P_ref = ``reference_progress`` or, if
      None, the largest P among the candidates (at least 1 m), so -P / P_ref is in [-1, 0].
    * J: integral of lateral jerk^2 + longitudinal jerk^2 over the horizon [m^2/s^5] (rectangle rule on the
      samples). A lane change over 4 s: about 10; a speed change of 10 m/s over 3 s: about 44.
    * A: integral of lateral acceleration^2 [m^2/s^3]. A lane change over 4 s: about 3.7.
    * D: mean over the samples of |x - preferred lateral| / ``lane_width`` (in lanes): a lane change over 3 s
      scores about 0.7.
    """

    risk: float = 10.0
    risk_leader: float = 1.0
    """w of a target ahead, the boxes overlapping across, at the colliding step: the ego runs into it."""
    risk_follower: float = 0.5
    """w of a target behind, the boxes overlapping across: a follower that does not brake as predicted runs into the ego (it
    can still brake; the ego braking hard for a leader must not be ruled out by it)."""
    risk_side: float = 1.0
    """w of a target beside (the boxes apart across): cut-ins, merges, the ego's own lane changes."""
    progress: float = 1.0
    jerk: float = 0.002
    lat_accel: float = 0.01
    lane: float = 0.1
    lane_width: float = 3.7
    """[m] lateral distance that counts as one lane in D."""
    gap: float = 0.0
    """G, with a safe-gap margin (:func:`score_plans`'s ``gap_margin``): cost + G * clip(1 - margin /
    ``gap_buffer``, 0, 1), so that a plan nearing the rule's boundary costs more before the rule forces a hard
    stop (term "gap"; 0: the rule alone)."""
    gap_buffer: float = 10.0
    """[m] the margin below which G starts to count."""
    reference_progress: "float | None" = None
    """[m] P_ref; None: the best candidate's progress."""
    risk_slack: "float | None" = 0.01
    """safety first: only the candidates whose risk R is at most the smallest R among them plus this are chosen
    from (by cost), so that progress and comfort never buy risk beyond it; when every candidate is likely to
    collide, the choice is then the one that collides least or latest (typically the hardest braking). None:
    the plain lowest cost. Before it, two rules: the safe-gap rule (:mod:`.safety`, when
    :func:`score_plans` is given ``gap_margin``: only candidates that keep the safe gap to every vehicle in their
    path, or, when none does, those with about the largest margin), then the safe fallback's rule: a candidate
    with a predicted collision with a leader (term "leader_collision", the sum over leaders of P(mode) * the
    mode's collision probability within the horizon, at least RiskOptions.collision_threshold) is chosen only
    when every candidate left has one."""


class Risk(NamedTuple):
    risk: np.ndarray  #: (N,) sum over targets and modes of P(mode) * the mode's discounted risk
    first_step: np.ndarray  #: (N, M, K) int64, first colliding step (0-based), -1 for none or a skipped mode
    checked: np.ndarray  #: (N, M, K) bool, mode_prob >= min_mode_prob
    #: (N, M, K) the mode's discounted risk: "probability" max_t p_t exp(-t / tau), "boxes" exp(-t_first / tau)
    mode_risk: "np.ndarray | None" = None
    #: (N, M, K) int64, the step that sets it (argmax; "boxes": the first hit), -1 where the risk is 0
    risk_step: "np.ndarray | None" = None
    #: (N, M, K) undiscounted collision probability within the horizon ("boxes": 1 where they overlap)
    probability: "np.ndarray | None" = None
    #: (N, M, K, 2) the target's predicted mean relative to the ego at risk_step, along and across the ego's
    #: heading [m] (NaN where risk_step is -1)
    offset: "np.ndarray | None" = None


@dataclass
class Scores:
    """Result of :func:`score_plans` for N candidates."""

    choice: int  #: the lowest-cost candidate within the risk slack (first on ties); -1 if N == 0
    cost: np.ndarray  #: (N,)
    terms: dict  #: raw terms, each (N,): risk, progress [m], jerk, lat_accel, lane (see CostWeights)
    weighted: dict  #: their contributions to the cost, each (N,) (progress as -w P / P_ref)
    first_step: np.ndarray  #: (N, M, K) first colliding step per target and mode, -1 for none
    reference_progress: float  #: P_ref used
    weights: CostWeights = field(default_factory=CostWeights)

    def records(self) -> np.ndarray:
        """(N,) structured array: cost and every raw term."""
        names = ["cost", *self.terms]
        out = np.empty(self.cost.shape[0], dtype=[(n, np.float64) for n in names])
        out["cost"] = self.cost
        for name, values in self.terms.items():
            out[name] = values
        return out


def _numpy(x):
    """Arrays, and torch tensors without importing torch."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        x = x.detach().cpu().numpy()
    return x


def _risk_threads(options: RiskOptions) -> int:
    """RiskOptions.threads, or torch's thread count where None (1 without torch)."""
    if options.threads is not None:
        return int(options.threads)
    try:
        import torch
    except ImportError:
        return 1
    return max(1, min(int(torch.get_num_threads()), MAX_THREADS))


def _check_options(options: RiskOptions):
    if not isinstance(options, RiskOptions):
        raise TypeError(f"`options` must be a RiskOptions; got {type(options).__name__}")
    if options.model not in RISK_MODELS:
        raise ValueError(f"`options.model` must be one of {RISK_MODELS}; got {options.model!r}")
    c = as_scalar("options.collision_threshold", options.collision_threshold, positive=True)
    if c > 1:
        raise ValueError(f"`options.collision_threshold` must be in (0, 1]; got {c}")
    as_scalar("options.sigma_scale", options.sigma_scale, minimum=0.0)
    if options.sigma not in SIGMA_MODES:
        raise ValueError(f"`options.sigma` must be one of {SIGMA_MODES}; got {options.sigma!r}")
    p = as_scalar("options.min_mode_prob", options.min_mode_prob, minimum=0.0)
    if p > 1:
        raise ValueError(f"`options.min_mode_prob` must be in [0, 1]; got {p}")
    if options.reactions not in REACTIONS:
        raise ValueError(f"`options.reactions` must be one of {REACTIONS}; got {options.reactions!r}")
    as_scalar("options.time_constant", options.time_constant, positive=True)
    if options.lane_end_speed is not None:
        as_scalar("options.lane_end_speed", options.lane_end_speed, positive=True)
    as_scalar("options.dt", options.dt, positive=True)
    if options.threads is not None:
        check_threads(options.threads, "options.threads")


def _check_prediction(traj, mode_prob, target_position, target_size, n=None):
    traj = as_float("traj", _numpy(traj), ndim=5)
    n_, m, k, t, five = traj.shape
    if five != 5:
        raise ValueError(
            f"`traj` must have shape (N, M, K, T, 5) (mu_x, mu_y, sigma_x, sigma_y, rho); got {traj.shape}"
        )
    if n is not None and n_ != n:
        raise ValueError(
            f"`traj` has {n_} candidates; the plans have {n} (one prediction per candidate: "
            f"use shared_prediction for a single one)"
        )
    mode_prob = as_float("mode_prob", _numpy(mode_prob), shape=(n_, m, k))
    if np.any(mode_prob < 0) or np.any(mode_prob > 1 + 1e-6):
        raise ValueError("`mode_prob` must be probabilities in [0, 1]")
    if np.any(traj[..., 2:4] < 0):
        raise ValueError("`traj` has a negative sigma (columns 2, 3)")
    target_position = as_float("target_position", _numpy(target_position), shape=(m, 2))
    target_size = as_float("target_size", _numpy(target_size), shape=(m, 2))
    if np.any(target_size <= 0):
        raise ValueError("`target_size` must be > 0 (length, width) [m]")
    return traj, mode_prob, target_position, target_size


def target_poses(traj, target_position) -> np.ndarray:
    """(..., M, K, T, 3) absolute (x, y, heading) of the predicted means: ``traj`` (..., M, K, T, >=2) relative
    to ``target_position`` (M, 2); the heading points along each step's displacement (from the current position
    for the first step), pi/2 (along the road) when it is below 1 mm."""
    return _poses_and_axes(traj, target_position, axes=False)[0]


def _poses_and_axes(traj, target_position, axes: bool = True):
    """:func:`target_poses` and the cosine and sine of each heading (from the displacement, without trig; None
    without ``axes``)."""
    rel_x, rel_y = traj[..., 0], traj[..., 1]
    out = np.empty(traj.shape[:-1] + (3,))
    np.add(rel_x, target_position[:, 0, None, None], out=out[..., 0])
    np.add(rel_y, target_position[:, 1, None, None], out=out[..., 1])
    # each step's displacement: from the current position (relative 0) for the first step
    dx, dy = np.empty_like(rel_x), np.empty_like(rel_y)
    dx[..., 0], dy[..., 0] = rel_x[..., 0], rel_y[..., 0]
    np.subtract(rel_x[..., 1:], rel_x[..., :-1], out=dx[..., 1:])
    np.subtract(rel_y[..., 1:], rel_y[..., :-1], out=dy[..., 1:])
    norm = np.hypot(dx, dy)
    still = norm < _STILL
    heading = np.arctan2(dy, dx)
    heading[still] = _HALF_PI
    out[..., 2] = heading
    if not axes:
        return out, None, None
    norm[still] = 1.0
    cos, sin = dx / norm, dy / norm
    cos[still], sin[still] = 0.0, 1.0
    return out, cos, sin


def _sigma(traj, mode: str, cos=None, sin=None) -> np.ndarray:
    """(...) one margin per step, or for "axis" (..., 2): the standard deviations along and across the heading
    whose cosine and sine are given."""
    sx, sy = traj[..., 2], traj[..., 3]
    if mode == "axis":
        cov = 2.0 * cos * sin * traj[..., 4] * sx * sy
        cx, sy_, sx_, cy = cos * sx, sin * sy, sin * sx, cos * sy
        out = np.empty(sx.shape + (2,))
        out[..., 0] = cx * cx + sy_ * sy_ + cov
        out[..., 1] = sx_ * sx_ + cy * cy - cov
        return np.sqrt(np.maximum(out, 0.0, out=out), out=out)
    if mode == "min":
        return np.minimum(sx, sy)
    if mode == "max":
        return np.maximum(sx, sy)
    if mode == "mean":
        return 0.5 * (sx + sy)
    return sx if mode == "lateral" else sy


def collision_risk(
    ego_poses, ego_size, traj, mode_prob, target_position, target_size, options: "RiskOptions | None" = None
) -> Risk:
    """Collision risk of N candidate plans against M predicted targets with K modes each.

    ``ego_poses`` (N, T, 3): (x, y, heading) of each plan at the T prediction steps (heading in rad from +x toward
    +y, pi/2 straight along the road). ``ego_size`` (2,) (length, width) [m]. ``traj`` (N, M, K, T, 5) and
    ``mode_prob`` (N, M, K): the prediction made for each candidate; ``target_position`` (M, 2) the targets'
    current (x, y) [m]; ``target_size`` (M, 2) (length, width) [m].

    risk[n] = sum over (m, k) with mode_prob >= min_mode_prob of mode_prob[n, m, k] * the mode's risk: model
    "probability" max over the steps of p_t exp(-t / tau), p_t the probability that the boxes overlap at step t
    (t its time); model "boxes" exp(-t / tau), t the time of the first step at which the ego's box and the
    target's grown box overlap (no term when they never do).
    """
    options = RiskOptions() if options is None else options
    _check_options(options)
    ego_poses = as_float("ego_poses", _numpy(ego_poses), ndim=3)
    n, t = ego_poses.shape[:2]
    if ego_poses.shape[2] != 3:
        raise ValueError(f"`ego_poses` must have shape (N, T, 3) (x, y, heading); got {ego_poses.shape}")
    ego_size = as_float("ego_size", _numpy(ego_size), shape=(2,))
    if np.any(ego_size <= 0):
        raise ValueError(f"`ego_size` must be > 0 (length, width) [m]; got {tuple(ego_size)}")
    # one prediction for every candidate (a shared_prediction view): its boxes once, the kernel's shared path
    raw_traj, raw_prob = _numpy(traj), _numpy(mode_prob)
    shared = all(
        isinstance(a, np.ndarray) and a.ndim >= 1 and a.shape[0] == n and n > 1 and a.strides[0] == 0
        for a in (raw_traj, raw_prob)
    )
    if shared:
        traj, prob1, target_position, target_size = _check_prediction(
            raw_traj[:1], raw_prob[:1], target_position, target_size, 1
        )
        mode_prob = np.broadcast_to(prob1, (n,) + prob1.shape[1:])
    else:
        traj, mode_prob, target_position, target_size = _check_prediction(
            traj, mode_prob, target_position, target_size, n
        )
    m, k = traj.shape[1:3]
    if traj.shape[3] != t:
        raise ValueError(f"`traj` has {traj.shape[3]} steps; the plans have {t} (the same prediction steps)")
    checked = mode_prob >= options.min_mode_prob
    # (N or 1, M, K, T, 3); the boxes' axes for the box model only
    b_poses, cos, sin = _poses_and_axes(traj, target_position, axes=options.model != "probability")
    skip = ~checked[:1] if shared else ~checked
    rows = (m * k,) if shared else (n, m * k)
    times = options.dt * (np.arange(t) + 1.0)
    discount = np.exp(-times / options.time_constant)  # (T,)
    if options.model == "probability":
        cov = np.ascontiguousarray(traj[..., 2:5])
        if skip.any():
            b_poses[skip] = (_FAR, _FAR, 0.0)
            cov[skip] = (0.0, 0.0, 0.0)
        per_step = collision_probability(
            ego_poses,
            ego_size,
            b_poses.reshape(rows + (t, 3)),
            np.repeat(target_size, k, axis=0),
            cov.reshape(rows + (t, 3)),
            threads=_risk_threads(options),
        ).reshape(n, m, k, t)
        per_step[~checked] = 0.0
        weighted = per_step * discount
        risk_step = weighted.argmax(axis=3) if t else np.zeros((n, m, k), np.int64)
        mode_risk = np.take_along_axis(weighted, risk_step[..., None], axis=3)[..., 0] if t else np.zeros((n, m, k))
        probability = per_step.max(axis=3) if t else np.zeros((n, m, k))
        above = per_step >= options.collision_threshold
        first = np.where(above.any(axis=3), above.argmax(axis=3), -1) if t else np.full((n, m, k), -1, np.int64)
    else:
        inflate = options.sigma_scale * _sigma(traj, options.sigma, cos, sin)  # (N or 1, M, K, T[, 2])
        if skip.any():
            b_poses[skip] = (_FAR, _FAR, 0.0)
            inflate[skip] = 0.0
        first = first_collision(
            ego_poses,
            ego_size,
            b_poses.reshape(rows + (t, 3)),
            np.repeat(target_size, k, axis=0),
            inflate.reshape(rows + (t,) + inflate.shape[4:]),
        ).reshape(n, m, k)
        first[~checked] = -1
        hit = first >= 0
        mode_risk = np.where(hit, np.exp(-options.dt * (first + 1.0) / options.time_constant), 0.0)
        risk_step, probability = first, hit.astype(np.float64)
    risk_step = np.where(mode_risk > 0, risk_step, -1)
    risk = (mode_prob * mode_risk).sum(axis=(1, 2))
    return Risk(risk, first, checked, mode_risk, risk_step, probability, _offset(ego_poses, b_poses, risk_step))


def _offset(ego_poses, b_poses, step):
    """(N, M, K, 2) the targets' means at ``step`` (N, M, K) relative to the ego there, in the ego's frame."""
    n, m, k = step.shape
    if ego_poses.shape[1] == 0:
        return np.full((n, m, k, 2), np.nan)
    s = np.maximum(step, 0)
    target = np.take_along_axis(
        np.broadcast_to(b_poses[..., :2], (n, m, k) + b_poses.shape[3:4] + (2,)), s[..., None, None], axis=3
    )[..., 0, :]
    ego = ego_poses[np.arange(n)[:, None, None], s]  # (N, M, K, 3)
    dx, dy = target[..., 0] - ego[..., 0], target[..., 1] - ego[..., 1]
    c, sn = np.cos(ego[..., 2]), np.sin(ego[..., 2])
    out = np.stack([dx * c + dy * sn, dy * c - dx * sn], axis=-1)
    out[step < 0] = np.nan
    return out


def relations(offset, ego_width, target_width) -> np.ndarray:
    """(...) int64 index into RELATIONS of each (..., 2) ``offset`` (along, across the ego's heading): leader
    (0) ahead with the boxes overlapping across, |across| < (``ego_width`` + ``target_width``) / 2 [m] (the
    distance of side-by-side contact; ``target_width`` broadcast against ``offset[..., 0]``), follower (1)
    behind with that overlap, side (2) otherwise (also at exactly that distance, and where NaN). A box overlap,
    not a lane: a cut-in is a leader from the moment it can touch the ego's front, not from half a lane."""
    along, across = offset[..., 0], offset[..., 1]
    in_lane = np.abs(across) < 0.5 * (np.asarray(ego_width, dtype=np.float64) + np.asarray(target_width, np.float64))
    return np.where(in_lane & (along >= 0), 0, np.where(in_lane & (along < 0), 1, 2))


def _box_widths(target_size) -> np.ndarray:
    """(M,) the targets' widths [m] of a checked ``target_size`` (M, 2)."""
    return np.asarray(_numpy(target_size), dtype=np.float64).reshape(-1, 2)[:, 1]


def _split(risk: Risk, mode_prob, ego_width, target_width):
    """Per candidate the risk by RELATIONS ({name: (N,)}, unweighted) and the leaders' collision probability
    (sum over (target, mode) classed leader of P(mode) * the mode's probability within the horizon)."""
    rel = relations(risk.offset, ego_width, target_width[None, :, None])
    prob = np.where(risk.checked, np.asarray(mode_prob, dtype=np.float64), 0.0)
    contrib = prob * risk.mode_risk
    parts = {name: np.where(rel == i, contrib, 0.0).sum(axis=(1, 2)) for i, name in enumerate(RELATIONS)}
    return parts, np.where(rel == 0, prob * risk.probability, 0.0).sum(axis=(1, 2))


def shared_prediction(traj, mode_prob, n_candidates: int):
    """One prediction for every candidate (constant velocity, or any predictor that ignores the ego plan):
    ``traj`` (M, K, T, 5) and ``mode_prob`` (M, K) as read-only (N, M, K, T, 5) and (N, M, K) views, no copy."""
    n = as_scalar("n_candidates", n_candidates, integer=True, minimum=0)
    traj = as_float("traj", _numpy(traj), ndim=4)
    if traj.shape[3] != 5:
        raise ValueError(f"`traj` must have shape (M, K, T, 5); got {traj.shape}")
    mode_prob = as_float("mode_prob", _numpy(mode_prob), shape=traj.shape[:2])
    return np.broadcast_to(traj, (n,) + traj.shape), np.broadcast_to(mode_prob, (n,) + mode_prob.shape)


def first_past_lane_end(position: np.ndarray, lanes: np.ndarray, lane_ends: np.ndarray, length: float) -> np.ndarray:
    """(N,) the first step (0-based) at which each plan's front passes the end of the lane its centre is in, -1
    when it never does: ``position`` (N, T, 2) centres, ``lanes`` (L,) lane centres, ``lane_ends`` (L,) where each
    ends (inf: it does not), ``length`` the ego's [m]. The lane-end rule of :func:`score_plans`."""
    return _lane_end_distance(*_lane_end_args(position, lanes, lane_ends, length))[1]


def _lane_end_args(position, lanes, lane_ends, length):
    """The lane-end rule's arguments checked (ValueError / TypeError naming the one that is wrong): ``position``
    (N, T, 2) finite, ``lanes`` (L,) finite with L >= 1, ``lane_ends`` (L,) without NaN (inf: a lane that does not
    end), ``length`` > 0."""
    position = as_float("position", _numpy(position), shape=(None, None, 2))
    lanes = as_float("lanes", _numpy(lanes), shape=(None,))
    if lanes.shape[0] == 0:
        raise ValueError("`lanes` must hold at least one lane centre; got none")
    ends = as_float("lane_ends", _numpy(lane_ends), shape=(lanes.shape[0],), finite=False)
    if np.any(np.isnan(ends)):
        raise ValueError("`lane_ends` has a NaN (use inf for a lane that does not end)")
    return position, lanes, ends, as_scalar("length", length, positive=True)


def _lane_end_distance(position, lanes, lane_ends, length):
    """((N,) each plan's front's distance [m] before the end of the lane its centre is in at its last step (inf
    where that lane does not end), (N,) :func:`first_past_lane_end`)."""
    lane_of = np.abs(position[..., 0, None] - lanes[None, None, :]).argmin(axis=2)  # (N, T)
    left = lane_ends[lane_of] - (position[..., 1] + 0.5 * length)  # (N, T)
    past = left < 0
    return left[:, -1], np.where(past.any(axis=1), past.argmax(axis=1), -1)


def lane_end_term(position, start, lanes, lane_ends, length: float, dt: float, options: "RiskOptions") -> np.ndarray:
    """(N,) the lane-end part of each plan's risk (see :func:`score_plans`): exp(-t / tau) at the first step t
    whose front passes the end of the lane its centre is in; for a plan that ends its horizon T before the end
    of such a lane, exp(-max(T, d / v_end) / tau), d [m] the distance of the ego's front now (``start`` (N,), the
    longitudinal position of its centre) to that lane's end and v_end = ``options.lane_end_speed`` (0 when None);
    0 in a lane that does not end."""
    position, lanes, lane_ends, length = _lane_end_args(position, lanes, lane_ends, length)
    start = as_float("start", _numpy(start), shape=(position.shape[0],))
    dt = as_scalar("dt", dt, positive=True)
    if not isinstance(options, RiskOptions):
        raise TypeError(f"`options` must be a RiskOptions; got {type(options).__name__}")
    left, first_past = _lane_end_distance(position, lanes, lane_ends, length)
    tau = options.time_constant
    term = np.where(first_past >= 0, np.exp(-dt * (first_past + 1.0) / tau), 0.0)
    if options.lane_end_speed is not None and position.shape[1]:
        horizon = dt * position.shape[1]
        now = left + position[:, -1, 1] - start  # from the front now to the end of the lane it stays in
        with np.errstate(over="ignore", invalid="ignore"):
            tail = np.exp(-np.maximum(horizon, now / options.lane_end_speed) / tau)
        term = np.where((first_past < 0) & np.isfinite(left), tail, term)
    return term


def gap_eligible(gap_margin: np.ndarray) -> np.ndarray:
    """(N,) bool, N >= 1: the candidates the safe-gap rule lets the choice take, those whose ``gap_margin``
    (:func:`pip_native.planning.safety.gap_margin`) is >= 0, or, when none is, those within GAP_TIE of the
    largest."""
    kept = gap_margin >= 0.0
    return kept if kept.any() else gap_margin >= gap_margin.max() - GAP_TIE


def score_plans(
    plans: Lattice,
    ego_size,
    traj,
    mode_prob,
    target_position,
    target_size,
    weights: "CostWeights | None" = None,
    risk_options: "RiskOptions | None" = None,
    preferred_lateral=None,
    lane_ends=None,
    default_prediction=None,
    gap_margin=None,
    progress_cap=None,
) -> Scores:
    """Scores the candidates of a lattice (:func:`pip_native.kernels.plan_lattice`) and chooses the cheapest.

    ``traj`` (N, M, K, T, 5), ``mode_prob`` (N, M, K): the targets' prediction for each candidate (see
    :func:`shared_prediction`), T = the lattice's future steps (a t = 0 sample of the lattice is left out);
    ``target_position`` (M, 2), ``target_size`` (M, 2), ``ego_size`` (2,) as in :func:`collision_risk`.
    ``preferred_lateral``: the lateral position [m] the lane term pulls toward, a float or (N,); None: the centre
    of each candidate's current lane. ``risk_options.dt`` is taken from the lattice's sample spacing.
    ``lane_ends`` (L,): the longitudinal position [m] where each of the lattice's lanes ends (inf: it does not; an
    on-ramp's acceleration lane does): a candidate whose front passes the end of the lane its centre is in counts
    exp(-t / tau) at the first such step into its risk, like a certain collision, and one that ends its horizon
    still in such a lane counts the rule's tail (``RiskOptions.lane_end_speed``, :func:`lane_end_term`; term
    "lane_end", also in "risk"). ``default_prediction`` (traj (M, K, T, 5), mode_prob (M, K)): the targets' prediction under the
    ego's default continuation (RiskOptions.reactions "robust"): each candidate's collision risk is then the larger
    of its risks under its own prediction (term "risk_plan") and under this one ("risk_default"). ``gap_margin``
    (N,): each candidate's safe-gap margin [m] (:func:`pip_native.planning.safety.gap_margin`, term "gap_margin"):
    the choice is made among the candidates with a margin >= 0, or, when none has one, among those within
    GAP_TIE of the largest margin (the hardest braking, typically). ``progress_cap`` [m]: progress beyond it earns
    nothing (term "progress" is min(P, cap); the planner's merge-speed rule, :func:`~.planner.merge_speed`); None:
    no cap.
    """
    if not isinstance(plans, Lattice):
        raise TypeError(f"`plans` must be a Lattice (pip_native.kernels.plan_lattice); got {type(plans).__name__}")
    weights = CostWeights() if weights is None else weights
    if not isinstance(weights, CostWeights):
        raise TypeError(f"`weights` must be a CostWeights; got {type(weights).__name__}")
    for name, value in asdict(weights).items():
        if name in ("reference_progress", "risk_slack"):
            if value is not None:
                as_scalar(f"weights.{name}", value, positive=name == "reference_progress", minimum=0.0)
        else:
            as_scalar(
                f"weights.{name}",
                value,
                positive=name in ("lane_width", "gap_buffer"),
                minimum=None if name in ("lane_width", "gap_buffer") else 0.0,
            )
    risk_options = RiskOptions() if risk_options is None else risk_options
    future = slice(1, None) if plans.times.shape[0] and plans.times[0] == 0 else slice(None)
    times = plans.times[future]
    n, t = plans.position.shape[0], times.shape[0]
    dt = float(times[1] - times[0]) if t > 1 else float(times[0]) if t else risk_options.dt
    risk_options = RiskOptions(**{**asdict(risk_options), "dt": dt})
    ego_poses = plans.poses()[:, future]
    risk = collision_risk(ego_poses, ego_size, traj, mode_prob, target_position, target_size, risk_options)
    pos = plans.position[:, future]
    progress = pos[:, -1, 1] - plans.states[plans.state, 3] if t else np.zeros(n)
    if progress_cap is not None:
        progress = np.minimum(progress, as_scalar("progress_cap", _numpy(progress_cap), minimum=0.0))
    jerk = ((plans.jerk[:, future] ** 2).sum(axis=(1, 2))) * dt
    lat_accel = (plans.acceleration[:, future, 0] ** 2).sum(axis=1) * dt
    if preferred_lateral is None:
        preferred = plans.lanes[plans.current_lane[plans.state]]
    else:
        if np.ndim(preferred_lateral) == 0:
            preferred = np.full(n, as_scalar("preferred_lateral", _numpy(preferred_lateral)))
        else:
            preferred = as_float("preferred_lateral", preferred_lateral, ndim=1)
            if preferred.shape[0] != n:
                raise ValueError(f"`preferred_lateral` must be a float or have shape ({n},); got {preferred.shape}")
    lane = np.abs(pos[..., 0] - preferred[:, None]).mean(axis=1) / weights.lane_width if t else np.zeros(n)
    if weights.reference_progress is not None:
        reference = float(weights.reference_progress)
    else:
        reference = max(float(progress.max()) if n else 0.0, 1.0)
    # collision_risk checked the sizes: (2,) and (M, 2), (length, width)
    widths = float(np.asarray(_numpy(ego_size), dtype=np.float64)[1]), _box_widths(target_size)
    parts, leader = _split(risk, _numpy(mode_prob), *widths)
    total_risk = sum(getattr(weights, f"risk_{name}") * parts[name] for name in RELATIONS) if n else np.zeros(0)
    extra = {}
    if default_prediction is not None:
        d_traj, d_prob = shared_prediction(*default_prediction, n)
        d_risk = collision_risk(ego_poses, ego_size, d_traj, d_prob, target_position, target_size, risk_options)
        d_parts, d_leader = _split(d_risk, d_prob, *widths)
        default_risk = sum(getattr(weights, f"risk_{name}") * d_parts[name] for name in RELATIONS)
        extra = {"risk_plan": total_risk, "risk_default": default_risk}
        use_default = default_risk > total_risk
        parts = {name: np.where(use_default, d_parts[name], parts[name]) for name in RELATIONS}
        leader = np.maximum(leader, d_leader)
        total_risk = np.maximum(total_risk, default_risk)
    extra.update({f"risk_{name}": parts[name] for name in RELATIONS})
    extra["leader_collision"] = leader
    if gap_margin is not None:
        gap_margin = as_float("gap_margin", _numpy(gap_margin), shape=(n,), finite=False)
        if np.any(np.isnan(gap_margin)):
            raise ValueError("`gap_margin` has a NaN (use inf for a candidate with nothing in its path)")
        extra["gap_margin"] = gap_margin
    end_term = np.zeros(n)
    if lane_ends is not None:
        ends = as_float("lane_ends", _numpy(lane_ends), shape=(plans.lanes.shape[0],), finite=False)
        if np.any(np.isnan(ends)):
            raise ValueError("`lane_ends` has a NaN (use inf for a lane that does not end)")
        if t and n:
            length = float(as_float("ego_size", _numpy(ego_size), shape=(2,))[0])
            start = plans.states[plans.state, 3]
            end_term = lane_end_term(pos, start, plans.lanes, ends, length, dt, risk_options)
            total_risk = total_risk + end_term
    terms = {
        "risk": total_risk,
        **extra,
        "lane_end": end_term,
        "progress": progress,
        "jerk": jerk,
        "lat_accel": lat_accel,
        "lane": lane,
    }
    weighted = {
        "risk": weights.risk * total_risk,
        "progress": weights.progress * (-progress / reference),
        "jerk": weights.jerk * jerk,
        "lat_accel": weights.lat_accel * lat_accel,
        "lane": weights.lane * lane,
    }
    if gap_margin is not None:
        near = np.clip(1.0 - gap_margin / weights.gap_buffer, 0.0, 1.0) if n else np.zeros(0)
        terms["gap"] = near
        weighted["gap"] = weights.gap * near
    cost = sum(weighted.values()) if n else np.zeros(0)  # lane_end is inside risk, not weighted twice
    choice = -1
    if n:
        eligible = np.ones(n, bool) if gap_margin is None else gap_eligible(gap_margin)
        safe = eligible & (leader < risk_options.collision_threshold)
        if safe.any():
            eligible = safe
        if weights.risk_slack is not None:
            eligible &= total_risk <= total_risk[eligible].min() + weights.risk_slack
        choice = int(np.flatnonzero(eligible)[np.argmin(np.asarray(cost)[eligible])])
    return Scores(choice, np.asarray(cost, dtype=np.float64), terms, weighted, risk.first_step, reference, weights)
