"""NumPy twins of the C++ kernels: the same names, arguments, validation and results, written as plain loops
for clarity. Used by the parity tests and as the baseline of the benchmarks; not for production use."""

from .collision import first_collision
from .grid import place_on_grid
from .lattice import plan_lattice
from .polynomial import poly_eval, quartic_bvp, quintic_bvp, quintic_fit, quintic_fit_matrix
from .resample import resample_tracks
from .risk import collision_probability
from .samples import maneuver_labels, sample_index, track_extent

__all__ = [
    "resample_tracks",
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
    "place_on_grid",
    "plan_lattice",
]
