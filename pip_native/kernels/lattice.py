"""The planner's candidate-plan lattice (C++ kernel): lateral quintics to lane centres x longitudinal quartics to
target speeds, sampled at the prediction steps, infeasible candidates removed with the reason counted.

Road frame throughout: x lateral (to the right, toward higher lane ids), y longitudinal (direction of travel);
metres, seconds. The NumPy twin is :func:`pip_native.reference.plan_lattice`.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .. import _core
from .._validate import as_float, as_int, as_scalar
from ..spec import SPEC

__all__ = ["LatticeOptions", "Lattice", "LATTICE_REASONS", "PER_CANDIDATE", "plan_lattice"]

#: Why a combination of the lattice was not kept, in the order in which they are tested: a combination is counted
#: under the first that applies, so ``generated == kept + sum(rejected)``. ``no_lane`` (the target lane does not
#: exist) and ``duplicate`` (the same motion as an earlier candidate: a clipped target speed repeated, or no move at
#: all on an axis, where every duration gives the same profile and only the first is kept) are never built;
#: ``off_road``: the centre leaves [road_left + road_margin, road_right - road_margin] at a sample;
#: ``negative_speed``: the longitudinal speed drops below 0; ``lon_accel``: longitudinal acceleration outside
#: [lon_accel_min, lon_accel_max]; ``lat_accel``: |lateral acceleration| > lat_accel_max; ``jerk``: |lateral jerk|
#: > lat_jerk_max or |longitudinal jerk| > lon_jerk_max.
LATTICE_REASONS = ("no_lane", "duplicate", "off_road", "negative_speed", "lon_accel", "lat_accel", "jerk")


@dataclass(frozen=True)
class LatticeOptions:
    """The lattice's axes and limits. Units: m, s, m/s, m/s^2, m/s^3.

    Candidates are every (lane offset, lateral duration, target speed, longitudinal duration), in that nesting
    order: ``3 x 4 x 6 x 4 = 288`` combinations per state with the defaults, before filtering.
    """

    lane_offsets: tuple = (-1, 0, 1)
    """Target lanes relative to the current one: -1 the lane to the left (lower x), 0 the current lane's centre,
    +1 to the right. Unique integers."""
    lateral_durations: tuple = (2.0, 3.0, 4.0, 5.0)
    """[s] of the lateral move (quintic to the lane centre with zero lateral velocity and acceleration); strictly
    increasing."""
    speed_offsets: tuple = (-10.0, -5.0, -2.5, 0.0, 2.5, 5.0)
    """[m/s] target speed = clip(v0 + offset, 0, speed_max); unique."""
    longitudinal_durations: tuple = (2.0, 3.0, 4.0, 5.0)
    """[s] to reach the target speed (quartic, zero acceleration at the end); strictly increasing."""
    speed_max: float = 40.0
    """[m/s] upper clip of the target speeds."""
    lon_accel_min: float = -6.0
    """[m/s^2] strongest braking allowed."""
    lon_accel_max: float = 3.0
    """[m/s^2] strongest acceleration allowed."""
    lat_accel_max: float = 3.0
    """[m/s^2] limit on |x''|: on the straight road frame the lateral acceleration without a curvature term."""
    lon_jerk_max: float = 10.0
    """[m/s^3] limit on |y'''|."""
    lat_jerk_max: float = 10.0
    """[m/s^3] limit on |x'''|."""
    road_margin: float = 0.9
    """[m] the centre stays this far inside the road bounds (about half the ego's width)."""
    dt: float = SPEC.dt
    """[s] between samples (the protocol's timebase)."""
    steps: int = SPEC.future_steps
    """samples at dt, 2 dt, ..., steps dt (the PiP horizon: 0.2 .. 5 s)."""
    include_t0: bool = False
    """also sample t = 0 (then every per-step array has steps + 1 entries, the first at t = 0)."""


_DEFAULT = LatticeOptions()


class Lattice(NamedTuple):
    """Kept candidates, N of them, in the order (state, lane offset, lateral duration, target speed, longitudinal
    duration), each option list in its given order. Axis 2 of the per-step arrays is (lateral x, longitudinal y).

    Limits are checked exactly (at the polynomials' critical points) over [0, min(duration, steps dt)], the road
    bounds at the future samples. Past its duration each axis holds: constant velocity (0 laterally, the target
    speed longitudinally), zero acceleration and jerk.
    """

    times: np.ndarray  #: (T,) sample times [s] since the state
    position: np.ndarray  #: (N, T, 2) [m]
    velocity: np.ndarray  #: (N, T, 2) [m/s]
    acceleration: np.ndarray  #: (N, T, 2) [m/s^2]
    jerk: np.ndarray  #: (N, T, 2) [m/s^3]
    heading: np.ndarray  #: (N, T) [rad] atan2(vy, vx) from +x toward +y; pi/2 when |v| < 1e-6 m/s
    state: np.ndarray  #: (N,) int64, the row of ``states`` the candidate starts from
    lane_offset: np.ndarray  #: (N,) int64, target lane - current lane
    target_lane: np.ndarray  #: (N,) int64, index into ``lanes``
    target_lateral: np.ndarray  #: (N,) [m] the target lane's centre
    lateral_duration: np.ndarray  #: (N,) [s]
    target_speed: np.ndarray  #: (N,) [m/s]
    longitudinal_duration: np.ndarray  #: (N,) [s]
    rejected_per_state: np.ndarray  #: (B, 7) int64, combinations not kept per state, in LATTICE_REASONS order
    states: np.ndarray  #: (B, 6) the input states (x, vx, ax, y, v, a)
    current_lane: np.ndarray  #: (B,) int64
    lanes: np.ndarray  #: (L,) lane centres [m]

    @property
    def rejected(self) -> dict:
        """Combinations not kept, summed over states: {reason: count} for every reason of LATTICE_REASONS."""
        totals = self.rejected_per_state.sum(axis=0)
        return {name: int(totals[i]) for i, name in enumerate(LATTICE_REASONS)}

    @property
    def counts(self) -> dict:
        """{"generated", "kept", and every reason}: generated == kept + the sum over reasons."""
        rej = self.rejected
        kept = int(self.position.shape[0])
        return {"generated": kept + sum(rej.values()), "kept": kept, **rej}

    def poses(self) -> np.ndarray:
        """(N, T, 3) (x, y, heading), the layout of :func:`pip_native.kernels.first_collision`."""
        return np.concatenate([self.position, self.heading[..., None]], axis=-1)


#: the Lattice fields with one entry per candidate (what a selection of candidates keeps)
PER_CANDIDATE = (
    "position",
    "velocity",
    "acceleration",
    "jerk",
    "heading",
    "state",
    "lane_offset",
    "target_lane",
    "target_lateral",
    "lateral_duration",
    "target_speed",
    "longitudinal_duration",
)


class _Args(NamedTuple):
    """The C++ kernel's arguments, converted (arrays C-contiguous float64 / int64, the options a C++ struct); the
    C++ core checks them (pip::check_lattice), for the kernel and its NumPy twin alike."""

    state: np.ndarray  #: (B, 6)
    current_lane: np.ndarray  #: (B,)
    lanes: np.ndarray  #: (L,)
    road_left: float
    road_right: float
    options: _core.LatticeOptions


def _option_list(name: str, values, integer: bool = False) -> list:
    name = f"options.{name}"
    a = as_int(name, values, ndim=1) if integer else as_float(name, values, ndim=1, finite=False)
    return a.tolist()


def _core_options(o: LatticeOptions) -> _core.LatticeOptions:
    """The C++ struct of ``o``, types converted (TypeError naming the field); its values are checked in C++."""
    if not isinstance(o.include_t0, (bool, np.bool_)):
        raise TypeError(f"`options.include_t0` must be a bool; got {type(o.include_t0).__name__}")
    number = {f: as_scalar(f"options.{f}", getattr(o, f), finite=False) for f in _NUMBERS}
    return _core.LatticeOptions(
        lane_offsets=_option_list("lane_offsets", o.lane_offsets, integer=True),
        lateral_durations=_option_list("lateral_durations", o.lateral_durations),
        speed_offsets=_option_list("speed_offsets", o.speed_offsets),
        longitudinal_durations=_option_list("longitudinal_durations", o.longitudinal_durations),
        steps=as_scalar("options.steps", o.steps, integer=True),
        include_t0=bool(o.include_t0),
        **number,
    )


_NUMBERS = (
    "speed_max",
    "lon_accel_min",
    "lon_accel_max",
    "lat_accel_max",
    "lon_jerk_max",
    "lat_jerk_max",
    "road_margin",
    "dt",
)
_CONVERTED: "dict[int, tuple[weakref.ref, _core.LatticeOptions]]" = {}


def _options(o: "LatticeOptions | None") -> _core.LatticeOptions:
    """The C++ struct of ``o``, converted once per options object (a planner passes the same one every cycle).
    Only options whose lists are tuples are remembered (nothing in them can change afterwards)."""
    if o is None:
        o = _DEFAULT
    elif not isinstance(o, LatticeOptions):
        raise TypeError(f"`options` must be a LatticeOptions; got {type(o).__name__}")
    hit = _CONVERTED.get(id(o))
    if hit is not None and hit[0]() is o:
        return hit[1]
    converted = _core_options(o)
    if all(isinstance(getattr(o, f), tuple) for f in _LISTS):
        if len(_CONVERTED) >= 64:
            _CONVERTED.clear()
        _CONVERTED[id(o)] = (weakref.ref(o), converted)
    return converted


_LISTS = ("lane_offsets", "lateral_durations", "speed_offsets", "longitudinal_durations")


def prepare(state, lanes, current_lane, road_bounds, options) -> "tuple[_Args, bool]":
    """The kernel's arguments, converted, and whether a single state (6,) was given. Shapes are normalised here
    ((6,) to (1, 6), an int current lane to one per state, the nearest lane by default); values are checked in C++."""
    opts = _options(options)
    states = as_float("state", state, ndim=(1, 2), finite=False)
    single = states.ndim == 1
    states = states.reshape(1, -1) if single else states
    if states.shape[1] != 6:
        raise ValueError(f"`state` must have shape (6,) or (B, 6) (x, vx, ax, y, v, a); got {np.shape(state)}")
    lanes = as_float("lanes", lanes, ndim=1, finite=False)
    b = states.shape[0]
    if current_lane is None:  # the nearest lane centre (no lanes: C++ names the empty `lanes`)
        current = (
            np.abs(states[:, 0:1] - lanes[None, :]).argmin(axis=1).astype(np.int64)
            if lanes.size
            else np.zeros(b, dtype=np.int64)
        )
    else:
        if isinstance(current_lane, (int, np.integer)) and not isinstance(current_lane, (bool, np.bool_)):
            current_lane = np.full(b, int(current_lane), dtype=np.int64)
        current = as_int("current_lane", current_lane, ndim=1)
        if current.shape[0] != b:
            raise ValueError(f"`current_lane` must be an int or have shape ({b},), one per state; got {current.shape}")
    bounds = as_float("road_bounds", road_bounds, shape=(2,), finite=False)
    return _Args(states, current, lanes, float(bounds[0]), float(bounds[1]), opts), single


def lattice_from_result(args: _Args, raw) -> Lattice:
    """Lattice from the kernel's result (a LatticeResult, or the twin's object with the same fields)."""
    n, t = raw.heading.shape
    return Lattice(
        raw.times,
        *(
            raw.position.reshape(n, t, 2),
            raw.velocity.reshape(n, t, 2),
            raw.acceleration.reshape(n, t, 2),
            raw.jerk.reshape(n, t, 2),
        ),
        raw.heading,
        raw.state,
        raw.lane_offset,
        raw.target_lane,
        raw.target_lateral,
        raw.lateral_duration,
        raw.target_speed,
        raw.longitudinal_duration,
        raw.rejected,
        args.state,
        args.current_lane,
        args.lanes,
    )


def plan_lattice(
    state: ArrayLike,
    lanes: ArrayLike,
    current_lane: "int | ArrayLike | None" = None,
    road_bounds: "tuple[float, float] | ArrayLike | None" = None,
    options: "LatticeOptions | None" = None,
) -> Lattice:
    """Candidate 5 s ego plans from ``state`` (6,) or (B, 6) = (x, vx, ax, y, v, a): lateral position [m], velocity
    [m/s], acceleration [m/s^2]; longitudinal position [m], speed [m/s] (>= 0), acceleration [m/s^2].

    ``lanes`` (L,): lane-centre lateral positions [m], strictly increasing (left to right). ``current_lane``: an
    int or (B,) ints, index into ``lanes``; None takes the lane centre nearest to x. ``road_bounds`` (left, right)
    [m], left < right; None takes the outer lane centres -/+ half the smallest lane spacing (3.7 m for one lane).

    Each candidate: a lateral quintic from (x, vx, ax) to (lane centre, 0, 0) over a lateral duration, a
    longitudinal quartic from (y, v, a) to (target speed, 0) over a longitudinal duration, both held afterwards,
    sampled at ``options.dt`` .. ``options.steps * dt``. See :class:`LatticeOptions` for the axes and limits,
    :data:`LATTICE_REASONS` for why candidates are dropped. Single thread, GIL released.
    """
    if road_bounds is None:
        road_bounds = default_road_bounds(lanes)
    args, _ = prepare(state, lanes, current_lane, road_bounds, options)
    return lattice_from_result(args, _core.plan_lattice(*args))


def default_road_bounds(lanes: ArrayLike) -> "tuple[float, float]":
    """The road's (left, right) edges [m] when none are given: the outer lane centres -/+ half the smallest lane
    spacing (3.7 m for a single lane). Used by :func:`plan_lattice`, its twin and the planner's scenes."""
    lanes = as_float("lanes", lanes, ndim=1)
    if lanes.size == 0:
        raise ValueError("`lanes` must hold at least one lane centre")
    half = 0.5 * (float(np.min(np.diff(lanes))) if lanes.size > 1 else 3.7)
    return (float(lanes[0]) - half, float(lanes[-1]) + half)
