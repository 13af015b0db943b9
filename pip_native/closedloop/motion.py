"""The ego's motion along the planner's choice, one 0.1 s step at a time (:func:`advance`), and the comfort
measured from the motion it made (:func:`comfort_metrics`).

The ego is moved exactly where the plan puts it at t + 0.1 s: with a :class:`~pip_native.planning.PlanResult`
along the chosen candidate itself (the quintic through the ego's state and the candidate's state at t + 0.2 s),
with any other plan along the quadratic through the ego's position and the plan's first two samples; without a
candidate it brakes in its lane.
"""

from __future__ import annotations

import numpy as np

from ..spec import SPEC
from .config import STEP

__all__ = ["advance", "quintic", "comfort_metrics", "BRAKE"]

_H = SPEC.dt  # [s] spacing of a plan's samples
_HERMITE = np.linalg.inv(
    np.array([[_H**3, _H**4, _H**5], [3 * _H**2, 4 * _H**3, 5 * _H**4], [6 * _H, 12 * _H**2, 20 * _H**3]])
)
BRAKE = 4.0  #: [m/s^2] the fallback's deceleration when no candidate is left


def quintic(p0, v0, a0, p1, v1, a1, t: float = STEP):
    """Position, velocity, acceleration at ``t`` of the quintic with (p, v, a) = (p0, v0, a0) at 0 and (p1, v1,
    a1) at 0.2 s (per axis): exact for the lattice's quintic / quartic candidates."""
    c3, c4, c5 = _HERMITE @ np.stack((p1 - p0 - v0 * _H - 0.5 * a0 * _H**2, v1 - v0 - a0 * _H, a1 - a0))
    p = p0 + v0 * t + 0.5 * a0 * t**2 + c3 * t**3 + c4 * t**4 + c5 * t**5
    v = v0 + a0 * t + 3 * c3 * t**2 + 4 * c4 * t**3 + 5 * c5 * t**4
    a = a0 + 6 * c3 * t + 12 * c4 * t**2 + 20 * c5 * t**3
    return p, v, a


def advance(result, state: np.ndarray) -> "tuple[np.ndarray, np.ndarray, np.ndarray, bool]":
    """The ego's (x, y) position, velocity and acceleration 0.1 s after ``state`` (x, vx, ax, y, v, a) under the
    planning ``result``, and whether it is the in-lane braking fallback (no candidate).

    A :class:`~pip_native.planning.PlanResult`: the chosen candidate itself (quintic through the state and the
    candidate's position, velocity and acceleration at 0.2 s; a speed below zero, where the candidate stops, is
    zero: the lattice drives forward). Any other result: the quadratic through the
    state's position and the plan's first two samples. No candidate: brake at 4 m/s^2 in lane."""
    pos, vel, acc = state[[0, 3]], state[[1, 4]], state[[2, 5]]
    if getattr(result, "choice", 0) < 0:
        v = max(float(vel[1]), 0.0)
        dt = min(STEP, v / BRAKE)
        p = np.array([pos[0], pos[1] + v * dt - 0.5 * BRAKE * dt * dt])
        v_new = v - BRAKE * dt
        return p, np.array([0.0, v_new]), np.array([0.0, -BRAKE if v_new > 0 else 0.0]), True
    plan = np.asarray(result.plan, dtype=np.float64)
    lattice = getattr(result, "lattice", None)
    if lattice is not None and hasattr(result, "future"):
        c = result.choice
        v1 = result.future(lattice.velocity)[c][0]
        a1 = result.future(lattice.acceleration)[c][0]
        p, v, a = quintic(pos, vel, acc, plan[0], v1, a1)
        if v[1] < 0.0:  # a stop within the step: the quintic undershoots zero, the ego does not reverse
            v, a = np.array([v[0], 0.0]), np.array([a[0], 0.0])
        return p, v, a, False
    c = (plan[1] - 2 * plan[0] + pos) / (2 * _H**2)
    b = (4 * plan[0] - 3 * pos - plan[1]) / (2 * _H)
    return pos + b * STEP + c * STEP**2, b + 2 * c * STEP, 2 * c, False


def _rms(a) -> float:
    a = np.asarray(a, dtype=np.float64)
    return float(np.sqrt(np.mean(a * a))) if a.size else 0.0


def comfort_metrics(positions: np.ndarray) -> dict:
    """Comfort from the ego's 10 Hz centres (K, 2): finite differences, RMS and max of |.| per axis."""
    out = {}
    p = np.asarray(positions)
    for order, name in ((2, "accel"), (3, "jerk")):
        d = np.diff(p, n=order, axis=0) / STEP**order if p.shape[0] > order else np.zeros((0, 2))
        for axis, ax in ((1, "lon"), (0, "lat")):
            out[f"rms_{ax}_{name}"] = _rms(d[:, axis])
            out[f"max_abs_{ax}_{name}"] = float(np.abs(d[:, axis]).max()) if d.size else 0.0
    return out
