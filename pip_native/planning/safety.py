"""The safe-gap rule: a plan is kept only if, along its first moments, the ego could still stop behind every
vehicle in its path even if that vehicle braked as hard as it can from now.

The probabilistic risk (:mod:`.cost`) scores what the predictor expects; a leader that brakes harder than predicted
is outside it. This rule is deterministic and uses only what is seen now (each target's position, speed from its
last two history samples, lateral speed, size), like the safe distance of SUMO's Krauss driver or of RSS
(Shalev-Shwartz et al., 2017, "On a formal model of safe and scalable self-driving cars"):

* a target is *in the path* of a plan when it is ahead of the ego now (centre ahead of the ego's centre) and the
  two boxes overlap across at some step of the plan, with the target where it is now or where its lateral speed
  takes it (extrapolated for at most ``GapOptions.lateral_lookahead``): a vehicle cutting in counts before it is
  in the lane, one leaving the lane until it has left (it may stop halfway), and a lane change counts the leader
  of the lane it goes to;
* at every plan step t up to ``GapOptions.horizon``, with the target braking at ``leader_decel`` from now
  (position y_L(t), speed v_L(t)) and the ego at the plan's (y_E(t), v_E(t)) reacting after ``reaction`` and then
  braking at ``ego_decel`` (the lattice's hardest braking), the gap between the boxes must be at least
  ``min_gap`` + v_E ``reaction`` + v_E^2 / (2 ego_decel) - v_L^2 / (2 leader_decel);
* a target that the plan reaches across only later (a vehicle in the lane a lane change goes to, first met at
  t_e > ``horizon``) is checked the same way from when the plan enters its lane: at the overlapping steps up to
  the entering step, the target holding its speed until t_e - ``horizon`` and braking from then. Until then the
  ego is still in its own lane and the next cycles can keep it there if that vehicle brakes (for a target in the
  ego's lane, t_e = 0: braking from now, as above);
* a vehicle behind the ego in a lane the plan changes into (first met across at a later step t_e), at its speed
  held, must have room to settle in behind the ego: at the overlapping steps from t_e for ``horizon``, at least
  ``min_gap`` + dv ``follower_reaction`` + dv^2 / (2 ``follower_decel``) between the boxes, dv >= 0 how much faster
  it is than the ego (a lane change must not ask it for more than comfortable braking after a human reaction);
  while the ego's lane ends (``mandatory_change``) the change is mandatory and the vehicles behind make room, as
  SUMO's drivers do for a strategic change (in dense traffic the comfortable check left no gap to merge into): by
  default they are not checked (``mandatory_follower_decel`` None; a braking limit there asks them for at most
  that after ``mandatory_follower_reaction``), except a vehicle that is itself moving sideways toward the ego (at
  ``cut_in_speed`` or more: changing into the lane the ego merges into from the other side, it is not yielding to
  the ego; weave seed 9082, both cars met there), checked as above; where ``alongside_gap`` is set (None by
  default), so is one beside the ego (its box less than that behind the ego's now: it cannot make room by
  braking; lane drop seed 9417, but it left the ego standing at the end of its lane more often). (Asking the
  others for SUMO's cars' normal braking, 4.5 m/s^2 after 0.5 s, or only ``min_gap`` behind the ego, avoided weave
  seed 9293, where the ego merged 2 m in front of a car 1.6 m/s faster and was run into, but left the lane drop's
  ego standing at the end of its lane in 51 of 100 fresh episodes: it merges in dense traffic only into gaps whose
  followers must brake.)
* the plan's margin is the smallest (gap - required) over its in-path targets and checked steps (+inf with none).

Replanning every cycle makes the first steps the ones that matter: a plan whose first steps keep the margin can be
followed by the braking fallback (:mod:`.fallback`) whatever the leader then does.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .._validate import as_float, as_scalar
from ..kernels.lattice import Lattice

__all__ = ["GapOptions", "gap_margin", "target_velocity"]


@dataclass(frozen=True)
class GapOptions:
    """The safe-gap rule's parameters (see the module's docstring); ``enabled`` False: no rule."""

    enabled: bool = True
    reaction: float = 0.3
    """[s] before the ego brakes: the planning cycle (0.1 s) and the plan's first step, with a margin."""
    min_gap: float = 2.0
    """[m] between the boxes when both have stopped (SUMO's minGap of cars)."""
    leader_decel: float = 6.0
    """[m/s^2] the hardest braking assumed of a leader (SUMO's cars brake at up to 4.5 normally, 9 in emergencies)."""
    horizon: float = 1.0
    """[s] plan steps checked (at least the first)."""
    lateral_lookahead: float = 1.0
    """[s] a target's lateral position is extrapolated with its lateral speed for at most this long."""
    follower_reaction: float = 1.0
    """[s] a vehicle behind in the lane a plan changes into: how long it takes to react to the ego's arrival."""
    follower_decel: "float | None" = 3.0
    """[m/s^2] the braking that vehicle is asked for at most (comfortable, below SUMO's cars' 4.5); None: vehicles
    behind are not checked."""
    cut_in_speed: float = 0.3
    """[m/s] while the ego's lane ends (``mandatory_change``), a vehicle behind moving sideways toward the ego at
    this lateral speed or more is checked as any follower is (it is changing lanes itself, not making room)."""
    alongside_gap: "float | None" = None
    """[m] while the ego's lane ends, a vehicle behind whose box is less than this behind the ego's box now (or
    beside it, the boxes overlapping along the road) is checked as any follower is: it cannot make room by braking
    (lane drop seed 9417: the ego changed into a truck whose centre was 1 m behind its own). None (the default):
    not checked; at 2 m the lane drop's seeds 9501-9600 gave 1 collision and 95 successes against none and 99
    without the check (the ego standing at the end of its lane, a queue passing beside it)."""
    mandatory_follower_reaction: float = 0.5
    """[s] while the ego's lane ends: how long a vehicle behind in the lane the ego merges into takes to react
    (it sees the merge coming), where ``mandatory_follower_decel`` is set."""
    mandatory_follower_decel: "float | None" = None
    """[m/s^2] while the ego's lane ends: the braking that vehicle is asked for at most (e.g. 4.5, SUMO's cars'
    normal deceleration); None (the default): such vehicles are not checked (see the module's docstring)."""
    prune: bool = True
    """:class:`~pip_native.planning.Planner` predicts and scores only the candidates the choice could take (those
    that keep the margin, or, when none does, those within GAP_TIE of the largest) and the safe fallback: the
    others are left out of its result, which saves their prediction."""

    def check(self) -> "GapOptions":
        for name in ("enabled", "prune"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"`gap_options.{name}` must be a bool; got {type(getattr(self, name)).__name__}")
        for name, value in asdict(self).items():
            optional = ("follower_decel", "mandatory_follower_decel", "alongside_gap")
            if name not in ("enabled", "prune") and not (name in optional and value is None):
                positive = name in ("leader_decel", "follower_decel", "mandatory_follower_decel")
                as_scalar(f"gap_options.{name}", value, minimum=0.0, positive=positive)
        return self


def target_velocity(history: np.ndarray, dt: float) -> np.ndarray:
    """(M, 2) each target's (lateral, longitudinal) velocity [m/s] from the last two samples of ``history``
    (M, H, 2), ``dt`` apart."""
    history = as_float("target_history", history, ndim=3)
    if history.shape[1] < 2 or history.shape[2] != 2:
        raise ValueError(f"`target_history` must have shape (M, H >= 2, 2); got {history.shape}")
    return (history[:, -1] - history[:, -2]) / as_scalar("dt", dt, positive=True)


def _braking(y0, v0, decel, t):
    """Position and speed at ``t`` of a vehicle at (``y0``, ``v0``) braking at ``decel`` to a stop and staying."""
    stop = v0 / decel
    tt = np.minimum(t, stop)
    return y0 + v0 * tt - 0.5 * decel * tt * tt, np.maximum(v0 - decel * t, 0.0)


def gap_margin(
    plans: Lattice,
    ego_size,
    target_position,
    target_velocity,
    target_size,
    ego_decel: float,
    options: "GapOptions | None" = None,
    mandatory_change: bool = False,
) -> np.ndarray:
    """(N,) each plan's safe-gap margin [m] (see the module's docstring): the smallest gap minus the required gap
    over its in-path targets and its steps up to ``options.horizon``; +inf where no target is in its path.

    ``plans``: the lattice (N candidates; its t = 0 sample, if any, left out); ``ego_size`` (2,) and
    ``target_size`` (M, 2) (length, width) [m]; ``target_position`` and ``target_velocity`` (M, 2) (lateral,
    longitudinal) now; ``ego_decel`` [m/s^2] > 0 the ego's hardest braking; ``mandatory_change`` True while the
    ego's lane ends: the vehicles behind in the lane a plan changes into are not checked (or as the
    ``mandatory_follower_*`` options say), but for those moving sideways toward the ego (``options.cut_in_speed``)
    or, where ``options.alongside_gap`` is set, beside it, checked as any follower."""
    options = (GapOptions() if options is None else options).check()
    if not isinstance(mandatory_change, (bool, np.bool_)):
        raise TypeError(f"`mandatory_change` must be a bool; got {type(mandatory_change).__name__}")
    if not isinstance(plans, Lattice):
        raise TypeError(f"`plans` must be a Lattice; got {type(plans).__name__}")
    ego_size = as_float("ego_size", ego_size, shape=(2,))
    target_position = as_float("target_position", target_position, ndim=2)
    m = target_position.shape[0]
    if target_position.shape[1] != 2:
        raise ValueError(f"`target_position` must have shape (M, 2); got {target_position.shape}")
    target_velocity = as_float("target_velocity", target_velocity, shape=(m, 2))
    target_size = as_float("target_size", target_size, shape=(m, 2))
    ego_decel = as_scalar("ego_decel", ego_decel, positive=True)
    future = slice(1, None) if plans.times.shape[0] and plans.times[0] == 0 else slice(None)
    times = plans.times[future]
    n = plans.position.shape[0]
    out = np.full(n, np.inf)
    if n == 0 or m == 0 or times.shape[0] == 0:
        return out
    pos = plans.position[:, future]  # (N, T, 2)
    speed = np.maximum(plans.velocity[:, future, 1], 0.0)
    y0 = plans.states[plans.state, 3]  # (N,) the ego's longitudinal position now
    # in the path: ahead now, and the boxes overlapping across at some step of the plan
    lateral = target_position[:, 0, None] + target_velocity[:, 0, None] * np.minimum(times, options.lateral_lookahead)
    half_width = 0.5 * (ego_size[1] + target_size[:, 1])  # (M,)
    # where it is going (its lateral speed held) or where it is (it may stop moving sideways, e.g. abort a change)
    overlap = (np.abs(pos[:, None, :, 0] - lateral[None]) < half_width[None, :, None]) | (
        np.abs(pos[:, None, :, 0] - target_position[None, :, 0, None]) < half_width[None, :, None]
    )  # (N, M, T)
    ahead = target_position[None, :, 1] > y0[:, None]  # (N, M)
    in_path = overlap.any(axis=2) & ahead
    first = times[overlap.argmax(axis=2)]  # (N, M) when the plan enters the target's lane (its first overlap)
    half_length = 0.5 * (ego_size[0] + target_size[:, 0])  # (M,)
    behind = ~ahead  # (N, M) the targets the follower check may see
    checks = []  # (targets, reaction, decel) of each follower check
    if mandatory_change:  # the cutting-in ones as any follower, the others as mandatory_follower_* say
        x0 = plans.states[plans.state, 0]  # (N,) the ego's lateral position now
        v_lat = target_velocity[None, :, 0]
        cut_in = (v_lat * (x0[:, None] - target_position[None, :, 0]) > 0) & (np.abs(v_lat) >= options.cut_in_speed)
        strict = cut_in
        if options.alongside_gap is not None:
            # the gap between the boxes along the road now (negative where they overlap) below alongside_gap
            strict = strict | (
                (y0[:, None] - target_position[None, :, 1]) - half_length[None, :] < options.alongside_gap
            )
        checks.append((behind & strict, options.follower_reaction, options.follower_decel))
        checks.append((behind & ~strict, options.mandatory_follower_reaction, options.mandatory_follower_decel))
    else:
        checks.append((behind, options.follower_reaction, options.follower_decel))
    for targets, reaction, decel in checks:
        if decel is not None and targets.any():
            follower = _follower_margin(
                pos,
                speed,
                times,
                overlap,
                targets,
                first,
                half_length,
                target_position,
                target_velocity,
                reaction,
                decel,
                options,
            )
            out = np.minimum(out, follower)
    if not in_path.any():
        return out
    enter = first - times[0]  # now (0) for a target in the ego's lane
    brake = np.maximum(enter - options.horizon, 0.0)  # the target brakes from here on (now for a leader in the lane)
    last = np.maximum(brake + max(options.horizon, float(times[0])), enter + times[0])
    checked = overlap & (times[None, None] > brake[..., None]) & (times[None, None] <= last[..., None] + 1e-9)
    v_lead0 = np.maximum(target_velocity[:, 1], 0.0)[None, :, None]  # (1, M, 1)
    cruise = np.minimum(times[None, None], brake[..., None])  # (N, M, T) the target at its speed until it brakes
    y_lead, v_lead = _braking(
        target_position[None, :, 1, None] + v_lead0 * cruise, v_lead0, options.leader_decel, times - cruise
    )
    y_ego, v_ego = pos[:, None, :, 1], speed[:, None, :]  # (N, 1, T)
    gap = y_lead - y_ego - half_length[None, :, None]  # (N, M, T)
    required = (
        options.min_gap
        + v_ego * options.reaction
        + v_ego * v_ego / (2.0 * ego_decel)
        - (v_lead * v_lead / (2.0 * options.leader_decel))
    )
    margin = np.where(checked, gap - required, np.inf).min(axis=2)  # (N, M)
    return np.minimum(out, np.where(in_path, margin, np.inf).min(axis=1))


def _follower_margin(
    pos, speed, times, overlap, behind, first, half_length, target_position, target_velocity, reaction, decel, options
):
    """(N,) the margin [m] that each plan leaves the vehicles behind it in a lane it changes into (+inf with none):
    a target behind the ego now (``behind`` (N, M): those to check) that the plan first meets across at a later
    step t_e = ``first`` (not at its first step: a vehicle behind in the ego's own lane is not checked), at its
    speed held, must be at least ``min_gap`` + dv ``reaction`` + dv^2 / (2 ``decel``) behind the ego's box
    (``half_length`` the two boxes' half lengths) at the overlapping steps from t_e for ``horizon`` (dv = how much
    faster it is than the ego then, >= 0): it can still settle in behind the ego braking at ``decel`` at most after
    reacting."""
    joins = overlap.any(axis=2) & ~overlap[:, :, 0] & behind  # (N, M)
    if not joins.any():
        return np.full(pos.shape[0], np.inf)
    checked = overlap & (times[None, None] <= first[..., None] + options.horizon + 1e-9)
    v_f = np.maximum(target_velocity[:, 1], 0.0)
    y_f = target_position[:, 1, None] + v_f[:, None] * times[None]  # (M, T) at its speed
    gap = pos[:, None, :, 1] - y_f[None] - half_length[None, :, None]  # (N, M, T)
    dv = np.maximum(v_f[None, :, None] - speed[:, None, :], 0.0)
    required = options.min_gap + dv * reaction + dv * dv / (2.0 * decel)
    margin = np.where(checked, gap - required, np.inf).min(axis=2)
    return np.where(joins, margin, np.inf).min(axis=1)
