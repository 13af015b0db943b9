"""Candidates that leave the drivable area, taken out of a lattice.

The lattice kernel (:func:`~pip_native.planning.plan_lattice`) knows the lanes and the road's two edges, not a
road that changes along its length (a lane that ends, a barrier beside a ramp). :func:`restrict_lattice` drops the
candidates that an ``area`` (anything with ``forbidden(position, length, width)``, e.g. the closed loop's
:class:`~pip_native.closedloop.MergeGeometry`) rejects at any future sample.
"""

from __future__ import annotations

import numpy as np

from ..kernels.lattice import LATTICE_REASONS, PER_CANDIDATE, Lattice
from .fallback import MAX_HEADING_DEG, check_max_heading, is_fallback

__all__ = ["restrict_lattice", "limit_heading", "check_max_heading", "PER_CANDIDATE", "MAX_HEADING_DEG"]


def restrict_lattice(lattice: Lattice, area, length: float, width: float) -> Lattice:
    """The lattice without the candidates whose ego box (``length`` x ``width`` [m], centred on the candidate's
    position) ``area.forbidden(position (N, T, 2), length, width) -> (N, T) bool`` rejects at any future sample;
    they are counted as ``off_road`` in ``rejected_per_state``. When every candidate is rejected, those that enter
    the forbidden area last are kept (the ego then brakes or merges as late as it can). The safe fallback
    (:func:`~pip_native.planning.fallback.is_fallback`, the braking candidate) is never dropped."""
    pos = lattice.position
    future = pos[:, 1:] if lattice.times.shape[0] and lattice.times[0] == 0 else pos
    n = future.shape[0]
    if n == 0:
        return lattice
    bad = area.forbidden(future, length, width)  # (N, T)
    first_bad = np.where(bad.any(axis=1), bad.argmax(axis=1), bad.shape[1])
    keep = first_bad == bad.shape[1]
    if not keep.any():
        keep = first_bad == first_bad.max()
    keep |= is_fallback(lattice)
    if keep.all():
        return lattice
    rejected = lattice.rejected_per_state.copy()
    np.add.at(rejected[:, LATTICE_REASONS.index("off_road")], lattice.state[~keep], 1)
    return lattice._replace(
        rejected_per_state=rejected, **{name: getattr(lattice, name)[keep] for name in PER_CANDIDATE}
    )


def limit_heading(lattice: Lattice, max_heading_deg: float = MAX_HEADING_DEG) -> Lattice:
    """The lattice without the candidates whose direction of motion leaves the road's (+y) by more than
    ``max_heading_deg`` at any future sample: lateral moves at a crawl or a standstill, which a car cannot make
    (the lattice kernel times its lateral quintics without regard to the speed). The safe fallback is never
    dropped; the dropped ones are not counted in ``rejected_per_state`` (its reasons are the kernel's)."""
    limit = check_max_heading(max_heading_deg)
    heading = lattice.heading[:, 1:] if lattice.times.shape[0] and lattice.times[0] == 0 else lattice.heading
    if heading.shape[0] == 0:
        return lattice
    keep = (np.abs(heading - 0.5 * np.pi) <= np.radians(limit)).all(axis=1) | is_fallback(lattice)
    if keep.all():
        return lattice
    return lattice._replace(**{name: getattr(lattice, name)[keep] for name in PER_CANDIDATE})
