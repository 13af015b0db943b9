"""NumPy twin of :func:`pip_native.kernels.plan_lattice`: one state, one profile at a time, the same closed-form
coefficients, Horner evaluations and critical-point checks in the same order of operations as the C++ kernel, so
both agree bit for bit (atan2, sqrt and the arithmetic are IEEE / libm on both sides)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from .. import _core
from ..kernels.lattice import PER_CANDIDATE, default_road_bounds, lattice_from_result, prepare

_TOL = 1e-9  # "no move" for the duplicate rule; speed below -_TOL is negative
_STILL2 = 1e-12  # |v|^2 below this: heading along the road
_HALF_PI = 1.5707963267948966
_OK = 7
NO_LANE, DUPLICATE, OFF_ROAD, NEGATIVE_SPEED, LON_ACCEL, LAT_ACCEL, JERK = range(7)


def _quintic(p0, v0, a0, p1, v1, a1, t):
    """The closed form of pip::quintic_bvp (its order of operations; IEEE arithmetic as in C++: a duration whose
    powers underflow gives non-finite coefficients, refused by :func:`_require_finite`, not a ZeroDivisionError)."""
    with np.errstate(all="ignore"):
        t = np.float64(t)
        t2 = t * t
        t3 = t2 * t
        t4 = t3 * t
        t5 = t4 * t
        h0 = p1 - (p0 + v0 * t + 0.5 * a0 * t2)
        h1 = v1 - (v0 + a0 * t)
        h2 = a1 - a0
        return [
            p0,
            v0,
            0.5 * a0,
            float((10.0 * h0 - 4.0 * h1 * t + 0.5 * h2 * t2) / t3),
            float((-15.0 * h0 + 7.0 * h1 * t - h2 * t2) / t4),
            float((6.0 * h0 - 3.0 * h1 * t + 0.5 * h2 * t2) / t5),
        ]


def _quartic(p0, v0, a0, v1, a1, t):
    """The closed form of pip::quartic_bvp (IEEE arithmetic, as :func:`_quintic`)."""
    with np.errstate(all="ignore"):
        t = np.float64(t)
        t2 = t * t
        t3 = t2 * t
        h1 = v1 - (v0 + a0 * t)
        h2 = a1 - a0
        return [p0, v0, 0.5 * a0, float((3.0 * h1 - h2 * t) / (3.0 * t2)), float((-2.0 * h1 + h2 * t) / (4.0 * t3))]


def _factor(j, k):
    f = 1.0
    for i in range(k):
        f *= float(j - i)
    return f


def _horner(c, t, k):
    """k-th derivative of sum c_j t^j at t (scalar or array), poly_eval's order of operations."""
    acc = 0.0 * t if isinstance(t, np.ndarray) else 0.0
    for j in range(len(c) - 1, k - 1, -1):
        acc = acc * t + _factor(j, k) * c[j]
    return acc


def _sample(c, times, duration, k):
    """poly_eval with the hold past ``duration``; k = 3 (jerk) is 0 once held."""
    out = np.empty(times.shape[0])
    for i, t in enumerate(times):
        if t > duration:
            if k == 0:
                out[i] = _horner(c, duration, 0) + _horner(c, duration, 1) * (t - duration)
            elif k == 1:
                out[i] = _horner(c, duration, 1)
            else:
                out[i] = 0.0
        else:
            out[i] = _horner(c, t, k)
    return out


def _roots_inside(a, b, c, hi):
    if a == 0.0:
        if b == 0.0:
            return []
        t = -c / b
        return [t] if 0.0 < t < hi else []
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return []
    sq = math.sqrt(disc)
    q = -0.5 * (b + sq if b >= 0.0 else b - sq)
    out = []
    t1 = q / a
    if 0.0 < t1 < hi:
        out.append(t1)
    if q != 0.0:
        t2 = c / q
        if 0.0 < t2 < hi:
            out.append(t2)
    return out


def _range(c, k, hi):
    """(min, max) of the k-th derivative over [0, hi]: the ends and the roots of the (k+1)-th derivative."""
    q = [0.0, 0.0, 0.0]
    for j in range(k + 1, len(c)):
        q[j - k - 1] = _factor(j, k + 1) * c[j]
    values = [_horner(c, t, k) for t in [0.0, hi] + _roots_inside(q[2], q[1], q[0], hi)]
    return min(values), max(values)


def _max_abs(c, k, hi):
    lo, up = _range(c, k, hi)
    return max(-lo, up)


def _require_finite(axis, c, b):
    """The C++ kernel's check of a kept profile's coefficients."""
    if not all(math.isfinite(v) for v in c):
        raise ValueError(
            f"the {axis} profile of `states` row {b} overflows (a polynomial coefficient is not "
            "finite); states, lane centres and durations must be of physical magnitude"
        )


def plan_lattice(state, lanes, current_lane=None, road_bounds=None, options=None):
    if road_bounds is None:
        road_bounds = default_road_bounds(lanes)
    a, _ = prepare(state, lanes, current_lane, road_bounds, options)
    _core.check_lattice(*a)  # the kernel's own checks, written once (C++)
    o = a.options
    first = 0 if o.include_t0 else 1
    times = o.dt * np.arange(first, o.steps + 1, dtype=np.float64)
    horizon = o.dt * float(o.steps)
    future = slice(1 if o.include_t0 else 0, None)
    lo_x, hi_x = a.road_left + o.road_margin, a.road_right - o.road_margin
    n_lanes = a.lanes.shape[0]
    rows = {k: [] for k in PER_CANDIDATE}
    rejected = np.zeros((a.state.shape[0], 7), dtype=np.int64)
    for b, (x0, vx0, ax0, y0, v0, a0) in enumerate(a.state.tolist()):
        # Lateral profiles: (reason, lane, centre, duration, p, v, a, j).
        lateral = []
        for off in o.lane_offsets:
            lane = int(a.current_lane[b]) + off
            exists = 0 <= lane < n_lanes
            centre = float(a.lanes[lane]) if exists else x0
            still = abs(x0 - centre) <= _TOL and abs(vx0) <= _TOL and abs(ax0) <= _TOL
            for i, dur in enumerate(o.lateral_durations):
                reason = NO_LANE if not exists else DUPLICATE if (i > 0 and still) else _OK
                prof = None
                if reason == _OK:
                    c = _quintic(x0, vx0, ax0, centre, 0.0, 0.0, dur)
                    _require_finite("lateral", c, b)
                    prof = [_sample(c, times, dur, k) for k in range(4)]
                    hi = min(dur, horizon)
                    if np.any((prof[0][future] < lo_x) | (prof[0][future] > hi_x)):
                        reason = OFF_ROAD
                    elif _max_abs(c, 2, hi) > o.lat_accel_max:
                        reason = LAT_ACCEL
                    elif _max_abs(c, 3, hi) > o.lat_jerk_max:
                        reason = JERK
                lateral.append((reason, off, lane, centre, dur, prof))
        # Longitudinal profiles: (reason, target, duration, p, v, a, j).
        longitudinal = []
        targets = []
        for off in o.speed_offsets:
            vt = min(max(v0 + off, 0.0), o.speed_max)
            repeated = vt in targets
            targets.append(vt)
            still = abs(vt - v0) <= _TOL and abs(a0) <= _TOL
            for i, dur in enumerate(o.longitudinal_durations):
                reason = DUPLICATE if repeated or (i > 0 and still) else _OK
                prof = None
                if reason == _OK:
                    c = _quartic(y0, v0, a0, vt, 0.0, dur)
                    _require_finite("longitudinal", c, b)
                    prof = [_sample(c, times, dur, k) for k in range(4)]
                    hi = min(dur, horizon)
                    v_lo, _ = _range(c, 1, hi)
                    acc_lo, acc_up = _range(c, 2, hi)
                    if v_lo < -_TOL:
                        reason = NEGATIVE_SPEED
                    elif acc_lo < o.lon_accel_min or acc_up > o.lon_accel_max:
                        reason = LON_ACCEL
                    elif _max_abs(c, 3, hi) > o.lon_jerk_max:
                        reason = JERK
                longitudinal.append((reason, vt, dur, prof))
        for lat_reason, off, lane, centre, lat_dur, lat in lateral:
            for lon_reason, vt, lon_dur, lon in longitudinal:
                reason = min(lat_reason, lon_reason)
                if reason != _OK:
                    rejected[b, reason] += 1
                    continue
                for key, k in (("position", 0), ("velocity", 1), ("acceleration", 2), ("jerk", 3)):
                    rows[key].append(np.stack([lat[k], lon[k]], axis=-1))
                vx, vy = lat[1], lon[1]
                rows["heading"].append(
                    np.array(
                        [
                            _HALF_PI if x * x + y * y < _STILL2 else math.atan2(y, x)
                            for x, y in zip(vx.tolist(), vy.tolist())
                        ]
                    )
                )
                for key, value in (
                    ("state", b),
                    ("lane_offset", off),
                    ("target_lane", lane),
                    ("target_lateral", centre),
                    ("lateral_duration", lat_dur),
                    ("target_speed", vt),
                    ("longitudinal_duration", lon_dur),
                ):
                    rows[key].append(value)
    t = times.shape[0]
    n = len(rows["state"])

    def stacked(key, shape):
        return np.array(rows[key], dtype=np.float64).reshape(shape) if n else np.zeros(shape)

    raw = SimpleNamespace(
        times=times,
        position=stacked("position", (n, 2 * t)),
        velocity=stacked("velocity", (n, 2 * t)),
        acceleration=stacked("acceleration", (n, 2 * t)),
        jerk=stacked("jerk", (n, 2 * t)),
        heading=stacked("heading", (n, t)),
        state=np.array(rows["state"], dtype=np.int64),
        lane_offset=np.array(rows["lane_offset"], dtype=np.int64),
        target_lane=np.array(rows["target_lane"], dtype=np.int64),
        target_lateral=np.array(rows["target_lateral"], dtype=np.float64),
        lateral_duration=np.array(rows["lateral_duration"], dtype=np.float64),
        target_speed=np.array(rows["target_speed"], dtype=np.float64),
        longitudinal_duration=np.array(rows["longitudinal_duration"], dtype=np.float64),
        rejected=rejected,
    )
    return lattice_from_result(a, raw)
