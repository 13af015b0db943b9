"""C++-backed kernels of pip_native. Each has a NumPy twin of the same name in :mod:`pip_native.reference`."""

from .collision import first_collision
from .grid import GRID_KINDS, GridPlacement, place_on_grid
from .lattice import LATTICE_REASONS, Lattice, LatticeOptions, plan_lattice
from .polynomial import poly_eval, quartic_bvp, quintic_bvp, quintic_fit, quintic_fit_matrix
from .resample import Resampled, resample_tracks
from .risk import collision_probability
from .samples import LATERAL, LONGITUDINAL, Labels, TrackExtent, maneuver_labels, sample_index, track_extent

__all__ = [
    "Resampled",
    "resample_tracks",
    "TrackExtent",
    "Labels",
    "LATERAL",
    "LONGITUDINAL",
    "track_extent",
    "sample_index",
    "maneuver_labels",
    "quintic_fit_matrix",
    "quintic_fit",
    "quintic_bvp",
    "quartic_bvp",
    "poly_eval",
    "first_collision",
    "collision_probability",
    "GRID_KINDS",
    "GridPlacement",
    "place_on_grid",
    "LATTICE_REASONS",
    "Lattice",
    "LatticeOptions",
    "plan_lattice",
]
