"""NumPy twins of the polynomial kernels: one least-squares solve per plan, direct power sums."""

from __future__ import annotations

from math import factorial

import numpy as np
from numpy.typing import ArrayLike

from ..kernels.polynomial import out_dtype, prepare_bvp, prepare_eval, prepare_fit, prepare_matrix


def _basis(t, t0, span, derivative):
    """Rows [d^k/dt^k s^j for j = 1..5], s = (t - t0) / span."""
    s = (np.asarray(t, dtype=np.float64) - t0) / span
    cols = []
    for j in range(1, 6):
        if derivative > j:
            cols.append(np.zeros_like(s))
        else:
            cols.append(factorial(j) / factorial(j - derivative) * s ** (j - derivative) / span**derivative)
    return np.stack(cols, axis=-1)


def quintic_fit_matrix(knot_times: ArrayLike, eval_times: ArrayLike, derivative: int = 0) -> np.ndarray:
    knot_times, eval_times, derivative = prepare_matrix(knot_times, eval_times, derivative)
    k = knot_times.shape[0]
    # Column k of the map is the fit of the k-th unit waypoint vector.
    return np.stack([_fit_one(knot_times, np.eye(k)[i], eval_times, derivative) for i in range(k)], axis=1)


def _fit_one(knot_times, w, eval_times, derivative):
    t0, span = knot_times[0], knot_times[-1] - knot_times[0]
    a = _basis(knot_times[1:], t0, span, 0)
    c, *_ = np.linalg.lstsq(a, w[1:] - w[0], rcond=None)
    base = w[0] if derivative == 0 else 0.0
    return base + _basis(eval_times, t0, span, derivative) @ c


def quintic_fit(knot_times, waypoints, eval_times, derivative: int = 0, dtype=np.float64, out=None) -> np.ndarray:
    knot_times, w3, eval_times, derivative, squeeze = prepare_fit(knot_times, waypoints, eval_times, derivative)
    dtype = out_dtype(dtype)
    b, _, d = w3.shape
    res = np.empty((b, eval_times.shape[0], d))
    for i in range(b):
        for j in range(d):
            res[i, :, j] = _fit_one(knot_times, w3[i, :, j], eval_times, derivative)
    res = (res[:, :, 0] if squeeze else res).astype(dtype, copy=False)
    if out is None:
        return res
    if (
        not isinstance(out, np.ndarray)
        or out.dtype != dtype
        or out.shape != res.shape
        or not out.flags.c_contiguous
        or not out.flags.writeable
    ):
        got = f"{out.dtype} {out.shape}" if isinstance(out, np.ndarray) else type(out).__name__
        raise ValueError(f"`out` must be a writeable C-contiguous {dtype} array of shape {res.shape}; got {got}")
    out[...] = res
    return out


def _solve(m: np.ndarray, rhs: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The coefficients of one boundary-value problem. A singular system (a duration so small that its powers
    underflow to 0) has no finite end coefficients: NaN, as the C++ closed form's divisions give non-finite ones
    (the kernel does not refuse them either)."""
    with np.errstate(all="ignore"):
        try:
            return np.linalg.solve(m, rhs)
        except np.linalg.LinAlgError:
            c = np.full(m.shape[0], np.nan)
            c[:3] = start[0], start[1], 0.5 * start[2]
            return c


def quintic_bvp(start: ArrayLike, end: ArrayLike, duration: ArrayLike) -> np.ndarray:
    start, end, duration = prepare_bvp(start, end, duration, 3)
    out = np.empty((start.shape[0], 6))
    for b in range(start.shape[0]):
        t = duration[b]
        # rows: p(0), v(0), a(0), p(T), v(T), a(T) of sum c_j t^j
        m = np.array(
            [
                [1, 0, 0, 0, 0, 0],
                [0, 1, 0, 0, 0, 0],
                [0, 0, 2, 0, 0, 0],
                [1, t, t**2, t**3, t**4, t**5],
                [0, 1, 2 * t, 3 * t**2, 4 * t**3, 5 * t**4],
                [0, 0, 2, 6 * t, 12 * t**2, 20 * t**3],
            ],
            dtype=np.float64,
        )
        out[b] = _solve(m, np.concatenate([start[b], end[b]]), start[b])
    return out


def quartic_bvp(start: ArrayLike, end: ArrayLike, duration: ArrayLike) -> np.ndarray:
    start, end, duration = prepare_bvp(start, end, duration, 2)
    out = np.empty((start.shape[0], 5))
    for b in range(start.shape[0]):
        t = duration[b]
        m = np.array(
            [
                [1, 0, 0, 0, 0],
                [0, 1, 0, 0, 0],
                [0, 0, 2, 0, 0],
                [0, 1, 2 * t, 3 * t**2, 4 * t**3],
                [0, 0, 2, 6 * t, 12 * t**2],
            ],
            dtype=np.float64,
        )
        out[b] = _solve(m, np.concatenate([start[b], end[b]]), start[b])
    return out


def _value(c, t, derivative):
    return sum(
        factorial(j) / factorial(j - derivative) * c[j] * t ** (j - derivative) for j in range(derivative, len(c))
    )


def poly_eval(
    coeffs: ArrayLike, times: ArrayLike, derivative: int = 0, duration: "ArrayLike | None" = None
) -> np.ndarray:
    coeffs, times, derivative, duration = prepare_eval(coeffs, times, derivative, duration)
    hold = duration.shape[0] > 0
    out = np.empty((coeffs.shape[0], times.shape[0]))
    for b in range(coeffs.shape[0]):
        for i, t in enumerate(times):
            if hold and t > duration[b]:
                d = duration[b]
                out[b, i] = (
                    (_value(coeffs[b], d, 0) + _value(coeffs[b], d, 1) * (t - d))
                    if derivative == 0
                    else _value(coeffs[b], d, 1)
                    if derivative == 1
                    else 0.0
                )
            else:
                out[b, i] = _value(coeffs[b], t, derivative)
    return out
