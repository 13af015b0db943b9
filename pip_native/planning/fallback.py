"""The safe fallback: a braking candidate in the ego's lane, always among the candidates.

:func:`with_fallback` appends to a lattice, per start state, one candidate that brakes to a stop at the lattice's
hardest allowed deceleration (``LatticeOptions.lon_accel_min``, reached at the jerk limit ``lon_jerk_max``) and
re-centres in the current lane: a lateral quintic from the ego's lateral state (x, vx, ax) to the lane centre at
rest (:func:`recentre_profile`), the quickest one within the lattice's lateral limits (``lat_accel_max``,
``lat_jerk_max``), so that a sideways-moving or off-centre ego neither jumps sideways nor stops straddling a lane
marking. Where the re-centring would move the ego sideways faster than its braking speed allows (its direction of
motion more than ``max_heading_deg`` from the road's at some step: slow, or stopped, half across a marking), the
fallback instead brings its lateral motion to rest as near the lane centre as it can within that limit
(:func:`toward_lane_profile`: a slow ego moving away from its lane stops moving sideways as hard as the lateral
limits allow and comes back as far as its speed lets it turn), and where no lateral move keeps within it, where it
is going (:func:`settle_profile`): a car does not move sideways at a standstill (weave seed 9235: re-centring at
0 m/s turned the ego's box across the road into a stopped car). Whatever the lattice's target speeds and
durations keep, the planner can always brake. It is marked by ``lateral_duration`` 0 (its re-centring time is not
one of the lattice's lateral durations; :func:`is_fallback`), and :func:`~pip_native.planning.restrict_lattice`
never drops it.
"""

from __future__ import annotations

import numpy as np

from .._validate import as_scalar
from ..kernels.lattice import PER_CANDIDATE, Lattice, LatticeOptions
from ..kernels.polynomial import quintic_bvp

__all__ = [
    "brake_profile",
    "recentre_profile",
    "settle_profile",
    "toward_lane_profile",
    "with_fallback",
    "is_fallback",
]

#: [deg] the largest angle between a candidate's direction of motion and the road's that the Planner keeps
#: (:func:`limit_heading`): a car moves sideways only while it moves forward (at 25 m/s a 3 s lane change peaks
#: near 4 deg; at 5 m/s near 21 deg)
MAX_HEADING_DEG = 25.0

_FINE = 1e-3  # [s] step of the profile's integration (acceleration piecewise linear: velocity exact, position ~1e-6 m)
_DURATIONS = 0.05 * np.arange(1, 401)  # [s] the re-centring durations tried, 0.05 .. 20 s


def brake_profile(v0: float, a0: float, times, decel: float, jerk: float):
    """(y - y0, v, a, jerk) at ``times`` (T,) of a stop from speed ``v0`` and acceleration ``a0``: the
    acceleration moves to -``decel`` at rate ``jerk``, holds until the speed is 0, then everything is 0; and the
    time of the stop (inf when it is after the last time)."""
    times = np.asarray(times, dtype=np.float64)
    end = float(times.max()) if times.size else 0.0
    fine = np.arange(0.0, end + 2 * _FINE, _FINE)
    a = np.maximum(a0 - jerk * fine, -decel) if a0 >= -decel else np.minimum(a0 + jerk * fine, -decel)
    j = np.where(a == -decel, 0.0, -jerk if a0 >= -decel else jerk)
    v = v0 + np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * _FINE)])
    stopped = v <= 0.0
    stop = float(fine[stopped.argmax()]) if stopped.any() else np.inf
    v, a, j = np.where(stopped, 0.0, v), np.where(stopped, 0.0, a), np.where(stopped, 0.0, j)
    y = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * _FINE)])
    pick = np.minimum(np.rint(times / _FINE).astype(np.int64), fine.shape[0] - 1)
    return y[pick], v[pick], a[pick], j[pick], stop


def _quintic(c: np.ndarray, t: np.ndarray, derivative: int) -> np.ndarray:
    """The ``derivative`` of quintics ``c`` (..., 6) (ascending powers) at ``t`` (broadcast against c[..., 0])."""
    out = np.zeros(np.broadcast_shapes(c.shape[:-1], np.shape(t)))
    for p in range(5, derivative - 1, -1):  # Horner
        factor = float(np.prod(np.arange(p - derivative + 1, p + 1)))
        out = out * t + factor * c[..., p]
    return out


def _peaks(c: np.ndarray, duration: np.ndarray):
    """(B,) the exact peak |acceleration| and |jerk| over [0, ``duration``] of quintics ``c`` (B, 6): at the ends,
    the jerk's extremum and the acceleration's extrema (the jerk's roots) where they fall inside."""
    c3, c4, c5 = c[:, 3], c[:, 4], c[:, 5]
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.sqrt(576.0 * c4 * c4 - 1440.0 * c3 * c5)  # NaN where the jerk has no real root
        inner_a = np.stack([(-24.0 * c4 - root) / (120.0 * c5), (-24.0 * c4 + root) / (120.0 * c5)], axis=-1)
        inner_j = -c4 / (5.0 * c5)
    ends = np.stack([np.zeros_like(duration), duration], axis=-1)
    # a point outside [0, duration] (or NaN, inf where c5 = 0) is moved onto an end: the ends count anyway
    at_a = np.clip(np.nan_to_num(np.concatenate([ends, inner_a], axis=-1)), 0.0, duration[:, None])
    at_j = np.clip(np.nan_to_num(np.concatenate([ends, inner_j[:, None]], axis=-1)), 0.0, duration[:, None])
    return np.abs(_quintic(c[:, None, :], at_a, 2)).max(axis=1), np.abs(_quintic(c[:, None, :], at_j, 3)).max(axis=1)


def recentre_profile(x0: float, vx0: float, ax0: float, x_target: float, times, accel_max: float, jerk_max: float):
    """(x, vx, ax, jerk) at ``times`` (T,) of a quintic from (``x0``, ``vx0``, ``ax0``) to (``x_target``, 0, 0),
    held there after its end; and its duration: the shortest of 0.05, 0.1, .., 20 s whose peak |acceleration|
    and |jerk| are at most ``accel_max`` and ``jerk_max``. Where none is (|``ax0``| > ``accel_max``), the
    acceleration's excess over its limit is the smallest there is, then the jerk's."""
    return _to_rest(x0, vx0, ax0, np.full(_DURATIONS.shape[0], float(x_target)), times, accel_max, jerk_max)


def settle_profile(x0: float, vx0: float, ax0: float, times, accel_max: float, jerk_max: float):
    """As :func:`recentre_profile`, but to rest wherever the lateral motion takes it: for a duration D the quintic
    from (``x0``, ``vx0``, ``ax0``) to (``x0`` + ``vx0`` D / 2, 0, 0), the shortest D within the limits. At rest
    (``vx0`` = ``ax0`` = 0) the ego holds ``x0``."""
    return _to_rest(x0, vx0, ax0, x0 + 0.5 * vx0 * _DURATIONS, times, accel_max, jerk_max)


def toward_lane_profile(
    x0: float,
    vx0: float,
    ax0: float,
    x_lane: float,
    times,
    vy,
    accel_max: float,
    jerk_max: float,
    max_heading_deg: float,
    steps: int = 20,
):
    """(x, vx, ax, jerk) at ``times`` (T,) of the lateral move to rest that ends nearest the lane centre
    ``x_lane`` among those that keep the direction of motion within ``max_heading_deg`` of the road's beside the
    longitudinal speeds ``vy`` (T,) and the lateral limits; and its duration; None where none does. For a
    duration D the ends tried are the settling point s = ``x0`` + ``vx0`` D / 2 (:func:`settle_profile`) and
    ``steps`` points from there to ``x_lane`` (s + (x_lane - s) k / steps); the end nearest ``x_lane`` wins, then
    the shortest D. A slow ego half across a marking, moving away from its lane, thus stops its lateral motion
    as hard as the limits allow and comes back as far as its speed lets it turn, instead of settling across the
    marking (lane drop seed 9302: it settled 1.6 m into the next lane in front of a faster car there)."""
    times = np.asarray(times, dtype=np.float64)
    vy = np.asarray(vy, dtype=np.float64)
    # durations up to the stop (no lateral motion at a standstill) or, without one, up to the last time
    stopped = (vy <= 0.0) & (times > 0.0)
    last = times[stopped.argmax()] if stopped.any() else (times[-1] if times.shape[0] else 0.0)
    durations = _DURATIONS[_DURATIONS <= last + 1e-9]
    if durations.shape[0] == 0:
        return None
    n, k = durations.shape[0], steps + 1
    settle = x0 + 0.5 * vx0 * durations
    frac = np.arange(k, dtype=np.float64)[::-1] / steps  # nearest the lane first
    ends = (settle[None, :] + (x_lane - settle)[None, :] * frac[:, None]).ravel()  # (k * n,) row-major in k
    d = np.tile(durations, k)
    c = quintic_bvp(np.tile([x0, vx0, ax0], (k * n, 1)), np.stack([ends, np.zeros(k * n), np.zeros(k * n)], -1), d)
    peak_a, peak_j = _peaks(c, d)
    ok = (peak_a <= accel_max * (1.0 + 1e-9)) & (peak_j <= jerk_max * (1.0 + 1e-9))
    if not ok.any():
        return None
    moving = times[None, :] < d[ok, None]
    vx_ok = np.where(moving, _quintic(c[ok][:, None, :], np.minimum(times[None, :], d[ok, None]), 1), 0.0)
    within = _heading_within(vx_ok, vy, max_heading_deg)
    if not within.any():
        return None
    i = int(np.flatnonzero(ok)[within.argmax()])  # the first: the end nearest the lane, then the shortest D
    return _held(c[i], float(d[i]), float(ends[i]), times)


def _to_rest(x0, vx0, ax0, targets, times, accel_max, jerk_max):
    """The shortest of the quintics from (x0, vx0, ax0) to (targets[i], 0, 0) over _DURATIONS[i] within the limits
    (see :func:`recentre_profile`), sampled at ``times`` and held after its end; and its duration."""
    times = np.asarray(times, dtype=np.float64)
    n = _DURATIONS.shape[0]
    c = quintic_bvp(np.tile([x0, vx0, ax0], (n, 1)), np.stack([targets, np.zeros(n), np.zeros(n)], -1), _DURATIONS)
    peak_a, peak_j = _peaks(c, _DURATIONS)
    over_a, over_j = np.maximum(peak_a / accel_max, 1.0), np.maximum(peak_j / jerk_max, 1.0)
    best_a = over_a <= over_a.min() * (1.0 + 1e-12)
    i = int(np.argmin(np.where(best_a, over_j, np.inf)))  # the first (shortest) of the ties
    return _held(c[i], float(_DURATIONS[i]), float(targets[i]), times)


def _held(coeffs, duration, end, times):
    """(x, vx, ax, jerk) at ``times`` of the quintic ``coeffs`` over [0, ``duration``], held at rest at ``end``
    after it; and the duration."""
    moving = times < duration
    t = np.minimum(times, duration)
    x = np.where(moving, _quintic(coeffs, t, 0), end)
    vx, ax, jx = (np.where(moving, _quintic(coeffs, t, d), 0.0) for d in (1, 2, 3))
    return x, vx, ax, jx, duration


def check_max_heading(max_heading_deg) -> float:
    """``max_heading_deg`` as a float in (0, 90) [deg]; ValueError naming it otherwise."""
    limit = as_scalar("max_heading_deg", max_heading_deg, positive=True)
    if not limit < 90.0:
        raise ValueError(f"`max_heading_deg` must be in (0, 90); got {max_heading_deg}")
    return limit


def is_fallback(lattice: Lattice) -> np.ndarray:
    """(N,) bool: the candidates :func:`with_fallback` appended (``lateral_duration`` 0)."""
    return lattice.lateral_duration == 0.0


def _heading_within(vx: np.ndarray, vy: np.ndarray, limit_deg: float) -> np.ndarray:
    """(...,) whether lateral speeds ``vx`` (..., T) beside longitudinal speeds ``vy`` (T,) (>= 0) keep the
    direction of motion within ``limit_deg`` of the road's at every sample."""
    return np.all(np.abs(vx) <= np.tan(np.radians(limit_deg)) * vy + 1e-6, axis=-1)


def _within_heading(vx: np.ndarray, vy: np.ndarray, limit_deg: "float | None") -> bool:
    """Whether lateral speeds ``vx`` beside longitudinal speeds ``vy`` (>= 0) keep the direction of motion within
    ``limit_deg`` of the road's at every sample (None: no limit)."""
    return limit_deg is None or bool(_heading_within(vx, vy, limit_deg))


def with_fallback(
    lattice: Lattice, options: "LatticeOptions | None" = None, max_heading_deg: "float | None" = MAX_HEADING_DEG
) -> Lattice:
    """``lattice`` with one braking candidate per start state appended (see the module's docstring); ``options``
    the lattice's (its ``lon_accel_min`` and ``lon_jerk_max``), default LatticeOptions(); ``max_heading_deg``:
    where re-centring would turn the motion further than this from the road's, the lateral motion settles instead
    (None: always re-centre)."""
    options = LatticeOptions() if options is None else options
    if max_heading_deg is not None:
        max_heading_deg = check_max_heading(max_heading_deg)
    decel, jerk = -float(options.lon_accel_min), float(options.lon_jerk_max)
    lat_limits = float(options.lat_accel_max), float(options.lat_jerk_max)
    times = lattice.times
    t = times.shape[0]
    rows = {name: [] for name in PER_CANDIDATE}
    for b, (x, vx, ax, y, v, a) in enumerate(lattice.states.astype(np.float64)):
        dy, vy, ay, jy, stop = brake_profile(max(v, 0.0), a, times, decel, jerk)
        lane = int(lattice.current_lane[b])
        xs, vxs, axs, jxs, _ = recentre_profile(x, vx, ax, float(lattice.lanes[lane]), times, *lat_limits)
        if not _within_heading(vxs, vy, max_heading_deg):
            toward = toward_lane_profile(x, vx, ax, float(lattice.lanes[lane]), times, vy, *lat_limits, max_heading_deg)
            xs, vxs, axs, jxs, _ = settle_profile(x, vx, ax, times, *lat_limits) if toward is None else toward
        rows["position"].append(np.stack([xs, y + dy], axis=-1))
        rows["velocity"].append(np.stack([vxs, vy], axis=-1))
        rows["acceleration"].append(np.stack([axs, ay], axis=-1))
        rows["jerk"].append(np.stack([jxs, jy], axis=-1))
        # as the lattice: atan2 of the velocity, along the road (pi/2) when it is below 1e-6 m/s
        still = np.hypot(vxs, vy) < 1e-6
        rows["heading"].append(np.where(still, 0.5 * np.pi, np.arctan2(vy, np.where(still, 1.0, vxs))))
        for name, value in (
            ("state", b),
            ("lane_offset", 0),
            ("target_lane", lane),
            ("target_lateral", lattice.lanes[lane]),
            ("lateral_duration", 0.0),
            ("target_speed", 0.0),
            ("longitudinal_duration", stop if np.isfinite(stop) else float(times[-1]) if t else 0.0),
        ):
            rows[name].append(value)
    extra = {}
    for name in PER_CANDIDATE:
        have = getattr(lattice, name)
        add = np.asarray(rows[name], dtype=have.dtype).reshape((len(rows[name]),) + have.shape[1:])
        extra[name] = np.concatenate([have, add], axis=0)
    return lattice._replace(**extra)
