"""The planner's candidate-plan lattice (C++ kernel): lateral quintics to lane centres x longitudinal quartics to
target speeds, sampled at the prediction steps, infeasible candidates removed with the reason counted.

Road frame throughout: x lateral (to the right, toward higher lane ids), y longitudinal (direction of travel);
metres, seconds. The NumPy twin is :func:`pip_native.reference.plan_lattice`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .. import _core
from .._validate import as_float, as_int, as_scalar, check_allocation

__all__ = ["LatticeOptions", "Lattice", "LATTICE_REASONS", "plan_lattice"]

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
    dt: float = 0.2
    """[s] between samples."""
    steps: int = 25
    """samples at dt, 2 dt, ..., steps dt (the PiP horizon: 0.2 .. 5 s)."""
    include_t0: bool = False
    """also sample t = 0 (then every per-step array has steps + 1 entries, the first at t = 0)."""


class Lattice(NamedTuple):
    """Kept candidates, N of them, in the order (state, lane offset, lateral duration, target speed, longitudinal
    duration), each option list in its given order. Axis 2 of the per-step arrays is (lateral x, longitudinal y).

    Limits are checked exactly (at the polynomials' critical points) over [0, min(duration, steps dt)], the road
    bounds at the future samples. Past its duration each axis holds: constant velocity (0 laterally, the target
    speed longitudinally), zero acceleration and jerk.
    """

    times: np.ndarray                  #: (T,) sample times [s] since the state
    position: np.ndarray               #: (N, T, 2) [m]
    velocity: np.ndarray               #: (N, T, 2) [m/s]
    acceleration: np.ndarray           #: (N, T, 2) [m/s^2]
    jerk: np.ndarray                   #: (N, T, 2) [m/s^3]
    heading: np.ndarray                #: (N, T) [rad] atan2(vy, vx) from +x toward +y; pi/2 when |v| < 1e-6 m/s
    state: np.ndarray                  #: (N,) int64, the row of ``states`` the candidate starts from
    lane_offset: np.ndarray            #: (N,) int64, target lane - current lane
    target_lane: np.ndarray            #: (N,) int64, index into ``lanes``
    target_lateral: np.ndarray         #: (N,) [m] the target lane's centre
    lateral_duration: np.ndarray       #: (N,) [s]
    target_speed: np.ndarray           #: (N,) [m/s]
    longitudinal_duration: np.ndarray  #: (N,) [s]
    rejected_per_state: np.ndarray     #: (B, 7) int64, combinations not kept per state, in LATTICE_REASONS order
    states: np.ndarray                 #: (B, 6) the input states (x, vx, ax, y, v, a)
    current_lane: np.ndarray           #: (B,) int64
    lanes: np.ndarray                  #: (L,) lane centres [m]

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


class _Prepared(NamedTuple):
    """The C++ kernel's arguments, validated: arrays C-contiguous float64 / int64."""

    states: np.ndarray                  #: (B, 6)
    current_lane: np.ndarray            #: (B,)
    lanes: np.ndarray                   #: (L,)
    road_left: float
    road_right: float
    lane_offsets: np.ndarray            #: int64
    lateral_durations: np.ndarray
    speed_offsets: np.ndarray
    longitudinal_durations: np.ndarray
    speed_max: float
    lon_accel_min: float
    lon_accel_max: float
    lat_accel_max: float
    lon_jerk_max: float
    lat_jerk_max: float
    road_margin: float
    dt: float
    steps: int
    include_t0: bool


def _option_list(name: str, values, integer: bool = False, durations: bool = False) -> np.ndarray:
    name = f"options.{name}"
    a = as_int(name, values, ndim=1) if integer else as_float(name, values, ndim=1)
    if a.size == 0:
        raise ValueError(f"`{name}` must not be empty")
    if durations:
        if np.any(a <= 0):
            i = int(np.argmax(a <= 0))
            raise ValueError(f"`{name}` must hold positive durations [s]; got {a[i]} at index {i}")
        if np.any(np.diff(a) <= 0):
            i = int(np.argmax(np.diff(a) <= 0)) + 1
            raise ValueError(f"`{name}` must be strictly increasing; entry {i} ({a[i]}) follows {a[i - 1]}")
    elif np.unique(a).size != a.size:
        raise ValueError(f"`{name}` must not repeat a value; got {a.tolist()}")
    return a


def _prepare(state, lanes, current_lane, road_bounds, options) -> "tuple[_Prepared, bool]":
    """Validated kernel arguments and whether a single state (6,) was given."""
    if options is None:
        options = LatticeOptions()
    elif not isinstance(options, LatticeOptions):
        raise TypeError(f"`options` must be a LatticeOptions; got {type(options).__name__}")
    states = as_float("state", state, ndim=(1, 2))
    single = states.ndim == 1
    states = states.reshape(1, -1) if single else states
    if states.shape[1] != 6:
        raise ValueError(f"`state` must have shape (6,) or (B, 6) (x, vx, ax, y, v, a); got {np.shape(state)}")
    if np.any(states[:, 4] < 0):
        i = int(np.argmax(states[:, 4] < 0))
        raise ValueError(f"`state` has a negative speed (v = {states[i, 4]}) at row {i}; the lattice drives forward")
    lanes = as_float("lanes", lanes, ndim=1)
    if lanes.size == 0:
        raise ValueError("`lanes` must hold at least one lane centre")
    if np.any(np.diff(lanes) <= 0):
        i = int(np.argmax(np.diff(lanes) <= 0)) + 1
        raise ValueError(f"`lanes` must be strictly increasing (left to right); entry {i} ({lanes[i]}) follows "
                         f"{lanes[i - 1]}")
    b = states.shape[0]
    if current_lane is None:  # the nearest lane centre
        current = np.abs(states[:, 0:1] - lanes[None, :]).argmin(axis=1).astype(np.int64)
    else:
        if isinstance(current_lane, (int, np.integer)) and not isinstance(current_lane, (bool, np.bool_)):
            current_lane = np.full(b, int(current_lane), dtype=np.int64)
        current = as_int("current_lane", current_lane, ndim=1)
        if current.shape[0] != b:
            raise ValueError(f"`current_lane` must be an int or have shape ({b},), one per state; got "
                             f"{current.shape}")
        bad = (current < 0) | (current >= lanes.size)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ValueError(f"`current_lane` {current[i]} (index {i}) is out of range [0, {lanes.size})")
    bounds = as_float("road_bounds", road_bounds, shape=(2,))
    if not bounds[0] < bounds[1]:
        raise ValueError(f"`road_bounds` must be (left, right) with left < right; got {tuple(bounds)}")
    opts = _prepare_options_cached(options)
    lane_offsets, lateral_durations, speed_offsets, longitudinal_durations = opts[:4]
    check_allocation("lateral profiles (states x lane_offsets x lateral_durations)",
                     b * lane_offsets.size * lateral_durations.size, 64)
    check_allocation("longitudinal profiles (states x speed_offsets x longitudinal_durations)",
                     b * speed_offsets.size * longitudinal_durations.size, 64)
    return _Prepared(states, current, lanes, float(bounds[0]), float(bounds[1]), *opts), single


def _prepare_options(o: LatticeOptions) -> tuple:
    """The kernel's option arguments, validated (read-only arrays: the cache hands the same ones out again)."""
    lon_min = as_scalar("options.lon_accel_min", o.lon_accel_min)
    lon_max = as_scalar("options.lon_accel_max", o.lon_accel_max)
    if not lon_min < lon_max:
        raise ValueError(f"`options.lon_accel_min` ({lon_min}) must be below `options.lon_accel_max` ({lon_max})")
    if not isinstance(o.include_t0, (bool, np.bool_)):
        raise TypeError(f"`options.include_t0` must be a bool; got {type(o.include_t0).__name__}")
    lists = (
        _option_list("lane_offsets", o.lane_offsets, integer=True),
        _option_list("lateral_durations", o.lateral_durations, durations=True),
        _option_list("speed_offsets", o.speed_offsets),
        _option_list("longitudinal_durations", o.longitudinal_durations, durations=True),
    ) + (
        as_scalar("options.speed_max", o.speed_max, positive=True),
        lon_min, lon_max,
        as_scalar("options.lat_accel_max", o.lat_accel_max, positive=True),
        as_scalar("options.lon_jerk_max", o.lon_jerk_max, positive=True),
        as_scalar("options.lat_jerk_max", o.lat_jerk_max, positive=True),
        as_scalar("options.road_margin", o.road_margin, minimum=0.0),
        as_scalar("options.dt", o.dt, positive=True),
        as_scalar("options.steps", o.steps, integer=True, minimum=1),
        bool(o.include_t0),
    )
    dt, steps = lists[-3], lists[-2]
    if not np.isfinite(dt * float(steps)):
        raise ValueError(f"the horizon `options.dt` x `options.steps` ({dt} x {steps}) overflows")
    check_allocation("options.steps", steps + 1, 16)  # every per-step output holds steps (+1) samples
    for a in lists[:4]:
        a.flags.writeable = False
    return lists


def _typed(v):
    """A cache key that tells 1 from 1.0 and True (equal, same hash, not the same option)."""
    if isinstance(v, (tuple, list)):
        return tuple(_typed(e) for e in v)
    return (type(v), v)


_OPTIONS_CACHE: dict = {}


def _prepare_options_cached(o: LatticeOptions) -> tuple:
    """_prepare_options, remembered for the last few option sets (a planner calls with the same options every
    cycle; validating them costs more than the kernel on one state)."""
    try:
        key = tuple(_typed(getattr(o, f.name)) for f in dataclasses.fields(o))
        hash(key)
    except TypeError:  # e.g. an array inside the options: validate every time
        return _prepare_options(o)
    hit = _OPTIONS_CACHE.get(key)
    if hit is None:
        hit = _prepare_options(o)
        if len(_OPTIONS_CACHE) >= 64:
            _OPTIONS_CACHE.clear()
        _OPTIONS_CACHE[key] = hit
    return hit


def _result(prepared: _Prepared, raw) -> Lattice:
    """Lattice from the kernel's tuple (times, position, velocity, acceleration, jerk, heading, state, lane_offset,
    target_lane, target_lateral, lateral_duration, target_speed, longitudinal_duration, rejected)."""
    times, pos, vel, acc, jerk, heading, *rest, rejected = raw
    n, t = heading.shape
    per_step = [np.asarray(a).reshape(n, t, 2) for a in (pos, vel, acc, jerk)]
    return Lattice(np.asarray(times), *per_step, np.asarray(heading), *(np.asarray(a) for a in rest),
                   np.asarray(rejected), prepared.states, prepared.current_lane, prepared.lanes)


def plan_lattice(state, lanes, current_lane=None, road_bounds=None, options: "LatticeOptions | None" = None) -> Lattice:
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
        road_bounds = _default_bounds(lanes)
    prepared, _ = _prepare(state, lanes, current_lane, road_bounds, options)
    return _result(prepared, _core.plan_lattice(*prepared))


def _default_bounds(lanes):
    lanes = as_float("lanes", lanes, ndim=1)
    if lanes.size == 0:
        raise ValueError("`lanes` must hold at least one lane centre")
    half = 0.5 * (float(np.min(np.diff(lanes))) if lanes.size > 1 else 3.7)
    return (float(lanes[0]) - half, float(lanes[-1]) + half)
