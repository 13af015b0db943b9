"""Collision checking of oriented boxes over time: the first step at which plans meet other vehicles (C++ kernel)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .. import _core
from .._validate import as_float, check_allocation

__all__ = ["first_collision"]


class _Prepared(NamedTuple):
    """The C++ kernel's arguments: every array C-contiguous float64, poses flattened step-major."""

    a_poses: np.ndarray  #: (P, T*3)
    a_size: np.ndarray  #: (P, 2) or (1, 2)
    b_poses: np.ndarray  #: (M, T*3), or (P*M, T*3) when per_plan
    b_size: np.ndarray  #: (M, 2)
    b_inflate: np.ndarray  #: (M, T) or (P*M, T) matching b_poses, (M, 2T) / (P*M, 2T) per axis, or (0, 0)
    steps: int  #: T
    per_plan: bool  #: b_poses was (P, M, T, 3)


def _require_positive(name: str, a: np.ndarray) -> None:
    if a.size and not np.all(a > 0):
        bad = tuple(int(i) for i in np.argwhere(~(a > 0))[0])
        raise ValueError(f"`{name}` must be > 0 (length, width); got {a[bad]} at index {bad if a.ndim > 1 else bad[0]}")


def prepare(a_poses, a_size, b_poses, b_size, b_inflate) -> _Prepared:
    """The arguments of :func:`first_collision`, checked and converted (C-contiguous float64 of the documented
    shapes); shared with its NumPy twin, :func:`pip_native.reference.first_collision`."""
    a_poses = as_float("a_poses", a_poses, shape=("P", "T", 3))
    p, t = a_poses.shape[:2]
    a_size = as_float("a_size", a_size, ndim=(1, 2))
    if a_size.shape not in ((2,), (p, 2)):
        raise ValueError(f"`a_size` must have shape (2,) (shared) or ({p}, 2) (one per plan); got {a_size.shape}")
    _require_positive("a_size", a_size)
    b_poses = as_float("b_poses", b_poses, ndim=(3, 4))
    per_plan = b_poses.ndim == 4
    if per_plan:
        if b_poses.shape[0] != p or b_poses.shape[2:] != (t, 3):
            raise ValueError(
                f"`b_poses` must have shape (M, {t}, 3) (shared) or ({p}, M, {t}, 3) (one future per "
                f"plan) like `a_poses` {a_poses.shape}; got {b_poses.shape}"
            )
        m = b_poses.shape[1]
    else:
        if b_poses.shape[1:] != (t, 3):
            raise ValueError(
                f"`b_poses` must have shape (M, {t}, 3) (shared) or ({p}, M, {t}, 3) (one future per "
                f"plan) like `a_poses` {a_poses.shape}; got {b_poses.shape}"
            )
        m = b_poses.shape[0]
    b_size = as_float("b_size", b_size, shape=(m, 2))
    _require_positive("b_size", b_size)
    if b_inflate is None:
        inflate = np.zeros((0, 0))
    else:
        inflate = as_float("b_inflate", b_inflate)
        if inflate.shape not in (b_poses.shape[:-1], b_poses.shape[:-1] + (2,)):
            raise ValueError(
                f"`b_inflate` must have shape {b_poses.shape[:-1]} (one margin per step) or "
                f"{b_poses.shape[:-1] + (2,)} (length and width margins per step), matching "
                f"`b_poses` {b_poses.shape}; got {inflate.shape}"
            )
        if inflate.size and not np.all(inflate >= 0):
            bad = tuple(int(i) for i in np.argwhere(~(inflate >= 0))[0])
            raise ValueError(f"`b_inflate` must be >= 0; got {inflate[bad]} at index {bad}")
    rows = p * m if per_plan else m
    check_allocation("first_collision output (P x M)", p * m, 8)
    if b_inflate is not None:  # (rows, T), or (rows, 2T) with a length and a width margin per step
        inflate = inflate.reshape(rows, 2 * t if inflate.ndim == b_poses.ndim else t)
    return _Prepared(
        a_poses.reshape(p, 3 * t), a_size.reshape(-1, 2), b_poses.reshape(rows, 3 * t), b_size, inflate, t, per_plan
    )


def first_collision(
    a_poses: ArrayLike, a_size: ArrayLike, b_poses: ArrayLike, b_size: ArrayLike, b_inflate: "ArrayLike | None" = None
) -> np.ndarray:
    """First step at which each plan's box overlaps each other vehicle's box, or -1; (P, M) int64.

    ``a_poses`` (P, T, 3): P plans (e.g. ego candidates), per step (x, y, heading), heading in rad from +x toward
    +y; a box's length lies along its heading, its width across. ``a_size`` (2,) shared or (P, 2) per plan:
    (length, width) in m, > 0. ``b_poses`` (M, T, 3) shared by every plan, or (P, M, T, 3) per plan (a different
    predicted future of the others for each plan); ``b_size`` (M, 2), > 0. ``b_inflate`` (M, T) or (P, M, T),
    matching ``b_poses``, >= 0: grows b's box by that margin on every side at that step (length + 2 margin,
    width + 2 margin), e.g. for predicted uncertainty; or (M, T, 2) / (P, M, T, 2), a margin per axis (length +
    2 margin[..., 0], width + 2 margin[..., 1]), e.g. a longitudinal and a lateral sigma.

    Boxes are closed: touching counts as colliding (as shapely's ``intersects``); the test is the separating-axis
    test on the four box axes. Single thread, GIL released.
    """
    return _core.first_collision(*prepare(a_poses, a_size, b_poses, b_size, b_inflate))
