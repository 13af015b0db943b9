"""Collision probability of oriented boxes whose other centre is a bivariate Gaussian, per step (C++ kernel)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .. import _core
from .._validate import as_float, as_scalar, check_allocation
from .collision import prepare

__all__ = ["collision_probability"]


#: [m] the longest box side :func:`collision_probability` takes (its quadrature in the Gaussian's whitened frame,
#: whose sigmas may be as small as 1e-6 m, would overflow or lose all precision for sides of astronomical length)
MAX_BOX_SIZE = 1e4

#: the most threads :func:`collision_probability` takes
MAX_THREADS = 256


class _Prepared(NamedTuple):
    """The C++ kernel's arguments: every array C-contiguous float64, poses and covariances flattened step-major."""

    a_poses: np.ndarray  #: (P, T*3)
    a_size: np.ndarray  #: (P, 2) or (1, 2)
    b_poses: np.ndarray  #: (M, T*3), or (P*M, T*3) when per_plan
    b_size: np.ndarray  #: (M, 2)
    b_cov: np.ndarray  #: like b_poses: (sigma_x, sigma_y, rho) per step
    steps: int  #: T
    per_plan: bool  #: b_poses was (P, M, T, 3)


def prepare_probability(a_poses, a_size, b_poses, b_size, b_cov) -> _Prepared:
    """The arguments of :func:`collision_probability`, checked and converted; shared with its NumPy twin."""
    base = prepare(a_poses, a_size, b_poses, b_size, None)
    shape = np.shape(b_poses)
    cov = as_float("b_cov", b_cov)
    if cov.shape != tuple(shape):
        raise ValueError(
            f"`b_cov` must have shape {tuple(shape)} ((sigma_x, sigma_y, rho) per step), matching `b_poses`; "
            f"got {cov.shape}"
        )
    if cov.size and not np.all(cov[..., :2] >= 0):
        bad = tuple(int(i) for i in np.argwhere(~(cov[..., :2] >= 0))[0])
        raise ValueError(f"`b_cov` has a negative sigma {cov[bad]} at index {bad}")
    if cov.size and not np.all(np.abs(cov[..., 2]) <= 1):
        bad = tuple(int(i) for i in np.argwhere(~(np.abs(cov[..., 2]) <= 1))[0])
        raise ValueError(f"`b_cov` has rho = {cov[bad + (2,)]} outside [-1, 1] at index {bad}")
    for name, size in (("a_size", base.a_size), ("b_size", base.b_size)):
        if size.size and not np.all(size <= MAX_BOX_SIZE):
            bad = tuple(int(i) for i in np.argwhere(~(size <= MAX_BOX_SIZE))[0])
            raise ValueError(
                f"`{name}` has {size[bad]} m at index {bad}; box sizes above {MAX_BOX_SIZE:g} m are not supported"
            )
    p, m = base.a_poses.shape[0], base.b_size.shape[0]
    check_allocation("collision_probability output (P x M x T)", p * m * base.steps, 8)
    return _Prepared(*base[:4], cov.reshape(base.b_poses.shape), base.steps, base.per_plan)


def check_threads(threads, name: str = "threads") -> int:
    """``threads`` as an int in [1, MAX_THREADS], else TypeError / ValueError naming it ``name``."""
    v = as_scalar(name, threads, integer=True, minimum=1)
    if v > MAX_THREADS:
        raise ValueError(f"`{name}` must be at most {MAX_THREADS}; got {v}")
    return v


def collision_probability(
    a_poses: ArrayLike, a_size: ArrayLike, b_poses: ArrayLike, b_size: ArrayLike, b_cov: ArrayLike, threads: int = 1
) -> np.ndarray:
    """Per step, the probability that each plan's box overlaps each other vehicle's box; (P, M, T) float64.

    ``a_poses`` (P, T, 3), ``a_size`` (2,) or (P, 2), ``b_poses`` (M, T, 3) shared or (P, M, T, 3) per plan and
    ``b_size`` (M, 2) as in :func:`~pip_native.kernels.first_collision`, where b's (x, y) is the mean of its
    centre; ``b_cov`` like ``b_poses``: (sigma_x, sigma_y, rho) of its centre per step (sigma >= 0 [m], rho in
    [-1, 1]; sigmas below 1e-6 m count as 1e-6 m, above 1e12 m as 1e12 m, |rho| above 1 - 1e-6 as 1 - 1e-6; box
    sides up to MAX_BOX_SIZE, 10 km).

    The probability is the Gaussian mass of b's centre over the Minkowski sum of the two boxes (the octagon where
    the closed separating-axis test finds no separating axis). It is computed deterministically: in the
    Gaussian's whitened frame, the signed sum over the octagon's 8 edges of the triangle masses (mean, edge), each
    by 8-point Gauss-Legendre quadrature in a variable chosen by the mean's distance from the edge (error below
    2e-7 per triangle against the exact Owen's T form, about 1e-6 per step at worst; tests/test_risk.py measures
    it against Monte Carlo too), e^x - 1 and cos from series of the kernel's own; with AVX2 the 8 abscissas in
    two vectors (the same bits as the scalar path). Steps whose mean lies 6 sigma beyond one of the four box axes
    give exactly 0, 6 sigma inside all four exactly 1 (error below 1e-8); the bounding circles reject far ones
    first.
    ``threads`` (1 .. MAX_THREADS): how many threads share the plans (the result is the same for any; small
    problems use fewer). GIL released.
    """
    threads = check_threads(threads)
    args = prepare_probability(a_poses, a_size, b_poses, b_size, b_cov)
    out = _core.collision_probability(*args, threads=threads)
    return out.reshape(args.a_poses.shape[0], args.b_size.shape[0], args.steps)
