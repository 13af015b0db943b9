"""The safe fallback: a braking candidate in the ego's lane, always among the candidates.

:func:`with_fallback` appends to a lattice, per start state, one candidate that keeps its lateral position and
brakes to a stop at the lattice's hardest allowed deceleration (``LatticeOptions.lon_accel_min``, reached at the
jerk limit ``lon_jerk_max``): whatever the lattice's target speeds and durations keep, the planner can always
brake. It is marked by ``lateral_duration`` 0 (no lateral manoeuvre; :func:`is_fallback`), and
:func:`~pip_native.planning.restrict_lattice` never drops it.
"""

from __future__ import annotations

import numpy as np

from ..kernels.lattice import PER_CANDIDATE, Lattice, LatticeOptions

__all__ = ["brake_profile", "with_fallback", "is_fallback"]

_FINE = 1e-3  # [s] step of the profile's integration (acceleration piecewise linear: velocity exact, position ~1e-6 m)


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


def is_fallback(lattice: Lattice) -> np.ndarray:
    """(N,) bool: the candidates :func:`with_fallback` appended (``lateral_duration`` 0)."""
    return lattice.lateral_duration == 0.0


def with_fallback(lattice: Lattice, options: "LatticeOptions | None" = None) -> Lattice:
    """``lattice`` with one braking candidate per start state appended (see the module's docstring); ``options``
    the lattice's (its ``lon_accel_min`` and ``lon_jerk_max``), default LatticeOptions()."""
    options = LatticeOptions() if options is None else options
    decel, jerk = -float(options.lon_accel_min), float(options.lon_jerk_max)
    times = lattice.times
    t = times.shape[0]
    rows = {name: [] for name in PER_CANDIDATE}
    for b, (x, _, _, y, v, a) in enumerate(lattice.states.astype(np.float64)):
        dy, vy, ay, jy, stop = brake_profile(max(v, 0.0), a, times, decel, jerk)
        zero = np.zeros(t)
        rows["position"].append(np.stack([np.full(t, x), y + dy], axis=-1))
        rows["velocity"].append(np.stack([zero, vy], axis=-1))
        rows["acceleration"].append(np.stack([zero, ay], axis=-1))
        rows["jerk"].append(np.stack([zero, jy], axis=-1))
        rows["heading"].append(np.full(t, 0.5 * np.pi))
        lane = int(lattice.current_lane[b])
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
