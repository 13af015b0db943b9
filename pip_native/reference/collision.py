"""NumPy twin of :func:`pip_native.kernels.first_collision`: every pair, every step, the separating-axis test."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ..kernels.collision import prepare


def _overlap(pa, half_a, pb, half_b) -> bool:
    """Closed separating-axis test of two boxes given as (x, y, heading) and (half length, half width).

    The axes are u = (cos, sin) along each box's heading and v = (-sin, cos) across it. Projected on an axis n the
    centre offset d must be within the sum of the boxes' projected half extents: |d.n| <= r_a(n) + r_b(n). With
    K = |u_a.u_b| = |v_a.v_b| and J = |u_a.v_b| = |v_a.u_b| the half extents project as below (same expressions,
    same order as the C++ kernel, so both agree bit for bit; cos/sin from libm through :mod:`math`).
    """
    ca, sa = math.cos(pa[2]), math.sin(pa[2])
    cb, sb = math.cos(pb[2]), math.sin(pb[2])
    hla, hwa = half_a
    hlb, hwb = half_b
    dx, dy = pb[0] - pa[0], pb[1] - pa[1]
    k = abs(ca * cb + sa * sb)
    j = abs(ca * sb - sa * cb)
    offset = np.abs(
        np.array(
            [
                dx * ca + dy * sa,  # on u_a
                dy * ca - dx * sa,  # on v_a
                dx * cb + dy * sb,  # on u_b
                dy * cb - dx * sb,
            ]
        )
    )  # on v_b
    reach = np.array(
        [hla + (hlb * k + hwb * j), hwa + (hlb * j + hwb * k), hlb + (hla * k + hwa * j), hwb + (hla * j + hwa * k)]
    )
    return bool(np.all(offset <= reach))


def first_collision(
    a_poses: ArrayLike, a_size: ArrayLike, b_poses: ArrayLike, b_size: ArrayLike, b_inflate: "ArrayLike | None" = None
) -> np.ndarray:
    args = prepare(a_poses, a_size, b_poses, b_size, b_inflate)
    t_steps = args.steps
    p_plans, m_others = args.a_poses.shape[0], args.b_size.shape[0]
    a = args.a_poses.reshape(p_plans, t_steps, 3)
    b = args.b_poses.reshape(args.b_poses.shape[0], t_steps, 3)
    if args.b_inflate.size:  # (rows, T, 2): (length, width) margins; one margin per step serves both
        inflate = args.b_inflate.reshape(b.shape[0], t_steps, -1)
        inflate = np.repeat(inflate, 2, axis=2) if inflate.shape[2] == 1 else inflate
    else:
        inflate = np.zeros((b.shape[0], t_steps, 2))
    out = np.full((p_plans, m_others), -1, dtype=np.int64)
    for p in range(p_plans):
        length_a, width_a = args.a_size[0 if args.a_size.shape[0] == 1 else p]
        half_a = (0.5 * length_a, 0.5 * width_a)
        for m in range(m_others):
            row = p * m_others + m if args.per_plan else m
            for t in range(t_steps):
                half_b = (0.5 * args.b_size[m, 0] + inflate[row, t, 0], 0.5 * args.b_size[m, 1] + inflate[row, t, 1])
                if _overlap(a[p, t], half_a, b[row, t], half_b):
                    out[p, m] = t
                    break
    return out
