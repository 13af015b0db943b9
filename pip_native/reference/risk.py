"""NumPy twin of :func:`pip_native.kernels.collision_probability`: every plan, other and step in plain loops; the
same rejects, quadrature and expressions as the C++ kernel (agreement to rounding, ~1e-15)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ..kernels.risk import prepare_probability

MIN_SIGMA = 1e-6  #: [m] smaller standard deviations count as this
MAX_SIGMA = 1e12  #: [m] larger standard deviations count as this (the probability is then below 1e-8 anyway)
MAX_RHO = 1.0 - 1e-6  #: larger |rho| counts as this
FAR = 6.0  #: [sigma] rejects, and edges whose triangle is its angle / 2 pi
ANGLE = 4.0  #: a mean this far (whitened) from an edge's line: the triangle integral in the angle
INNER = 2.0  #: |s| up to this: Gauss-Legendre in s, beyond in 1 / s
NODES, WEIGHTS = np.polynomial.legendre.leggauss(8)


def _gauss_legendre(f, lo, hi) -> float:
    if not hi > lo:
        return 0.0
    half, mid = 0.5 * (hi - lo), 0.5 * (hi + lo)
    return half * sum(float(w) * f(half * float(x) + mid) for x, w in zip(NODES, WEIGHTS))


def triangle(d: float, a: float, b: float) -> float:
    """Standard normal mass of the triangle (origin, edge from a to b along a line at distance d >= 0):
    (1 / 2 pi) * integral over s in [a, b] of d (1 - exp(-(d^2 + s^2) / 2)) / (d^2 + s^2)."""
    pa, pb = math.atan2(a, d), math.atan2(b, d)
    if d >= FAR:
        return (pb - pa) / (2 * math.pi)
    d2 = d * d
    if d >= ANGLE:

        def angular(p):
            c = math.cos(p)
            return -math.expm1(-0.5 * d2 / (c * c))

        if pa < 0 < pb:
            return (_gauss_legendre(angular, pa, 0.0) + _gauss_legendre(angular, 0.0, pb)) / (2 * math.pi)
        return _gauss_legendre(angular, pa, pb) / (2 * math.pi)

    def inner(s):
        x = d2 + s * s
        return -math.expm1(-0.5 * x) / x if x > 0 else 0.5

    def outer(w):
        return -math.expm1(-0.5 * (d2 + 1.0 / (w * w))) / (d2 * w * w + 1.0)

    total = _gauss_legendre(inner, max(a, -INNER), min(b, INNER))
    if b > INNER:
        total += _gauss_legendre(outer, 1.0 / b, 1.0 / max(a, INNER))
    if a < -INNER:
        total += _gauss_legendre(outer, -1.0 / a, -1.0 / min(b, -INNER))
    return d * total / (2 * math.pi)


def octagon_edges(box_a, box_b):
    """The 8 directed edges (start, end), counter-clockwise, of the Minkowski sum of two boxes about the origin,
    each box (cos, sin, half length, half width): box X's face with outward normal n, plus the other box's corner
    farthest along n (parallel faces: a's edges take b's corner at the edge's start, b's edges a's at its end)."""
    out = []
    for x, y, tie in ((box_a, box_b, -1.0), (box_b, box_a, 1.0)):
        c, s, hl, hw = x
        for wx, wy, h, h2 in ((c, s, hl, hw), (-s, c, hw, hl)):
            for sign in (-1.0, 1.0):
                nx, ny = sign * wx, sign * wy
                tx, ty = -ny, nx
                yc, ys, yhl, yhw = y
                du, dv = nx * yc + ny * ys, ny * yc - nx * ys
                su = 1.0 if du > 0 else -1.0 if du < 0 else tie * (1.0 if tx * yc + ty * ys > 0 else -1.0)
                sv = 1.0 if dv > 0 else -1.0 if dv < 0 else tie * (1.0 if ty * yc - tx * ys > 0 else -1.0)
                cx, cy = su * yhl * yc - sv * yhw * ys, su * yhl * ys + sv * yhw * yc
                fx, fy = h * nx + cx, h * ny + cy
                out.append(((fx - h2 * tx, fy - h2 * ty), (fx + h2 * tx, fy + h2 * ty)))
    return out


def pair_probability(box_a, box_b, mx, my, sx, sy, rho) -> float:
    """P(boxes overlap) for b's centre ~ N((mx, my), (sx, sy, rho)) relative to a's centre."""
    sx, sy = min(max(sx, MIN_SIGMA), MAX_SIGMA), min(max(sy, MIN_SIGMA), MAX_SIGMA)
    rho = min(max(rho, -MAX_RHO), MAX_RHO)
    q = math.sqrt(1.0 - rho * rho)
    ac, as_, ahl, ahw = box_a
    bc, bs, bhl, bhw = box_b
    k, j = abs(ac * bc + as_ * bs), abs(ac * bs - as_ * bc)
    axes = (
        (ac, as_, ahl + (bhl * k + bhw * j)),
        (-as_, ac, ahw + (bhl * j + bhw * k)),
        (bc, bs, bhl + (ahl * k + ahw * j)),
        (-bs, bc, bhw + (ahl * j + ahw * k)),
    )
    deep = True
    for nx, ny, reach in axes:
        off = abs(mx * nx + my * ny) - reach
        v = nx * sx * (nx * sx) + ny * sy * (ny * sy) + 2.0 * rho * (nx * sx) * (ny * sy)
        sd = FAR * math.sqrt(max(v, 0.0))
        if off > sd:
            return 0.0
        deep = deep and off < -sd
    if deep:
        return 1.0

    def whiten(px, py):
        zx = px / sx
        return zx, (py - rho * sy * zx) / (sy * q)

    total = 0.0
    for (p0x, p0y), (q0x, q0y) in octagon_edges(box_a, box_b):
        px, py = whiten(p0x - mx, p0y - my)
        qx, qy = whiten(q0x - mx, q0y - my)
        ex, ey = qx - px, qy - py
        length = math.sqrt(ex * ex + ey * ey)
        if not length > 0:
            continue
        cross = px * qy - py * qx
        m = triangle(abs(cross) / length, (px * ex + py * ey) / length, (qx * ex + qy * ey) / length)
        total += m if cross > 0 else -m if cross < 0 else 0.0
    return min(max(total, 0.0), 1.0)


def collision_probability(
    a_poses: ArrayLike, a_size: ArrayLike, b_poses: ArrayLike, b_size: ArrayLike, b_cov: ArrayLike
) -> np.ndarray:
    args = prepare_probability(a_poses, a_size, b_poses, b_size, b_cov)
    t_steps, p_plans, m_others = args.steps, args.a_poses.shape[0], args.b_size.shape[0]
    a = args.a_poses.reshape(p_plans, t_steps, 3)
    b = args.b_poses.reshape(-1, t_steps, 3)
    cov = args.b_cov.reshape(-1, t_steps, 3)
    out = np.zeros((p_plans, m_others, t_steps))
    for p in range(p_plans):
        la, wa = args.a_size[0 if args.a_size.shape[0] == 1 else p]
        hla, hwa = 0.5 * la, 0.5 * wa
        for m in range(m_others):
            row = p * m_others + m if args.per_plan else m
            hlb, hwb = 0.5 * args.b_size[m, 0], 0.5 * args.b_size[m, 1]
            reach = math.sqrt(hla * hla + hwa * hwa) + math.sqrt(hlb * hlb + hwb * hwb)
            for t in range(t_steps):
                mx, my = b[row, t, 0] - a[p, t, 0], b[row, t, 1] - a[p, t, 1]
                sx = min(max(cov[row, t, 0], MIN_SIGMA), MAX_SIGMA)
                sy = min(max(cov[row, t, 1], MIN_SIGMA), MAX_SIGMA)
                gap = math.sqrt(mx * mx + my * my) - reach
                if gap > 0 and gap * gap > FAR * FAR * (sx * sx + sy * sy):
                    continue
                box_a = (math.cos(a[p, t, 2]), math.sin(a[p, t, 2]), hla, hwa)
                box_b = (math.cos(b[row, t, 2]), math.sin(b[row, t, 2]), hlb, hwb)
                out[p, m, t] = pair_probability(box_a, box_b, mx, my, *cov[row, t])
    return out
