"""Readers of raw trajectory data: every one returns a :class:`Tracks` table.

- :func:`read_ngsim`: NGSIM US-101 / I-80 ``.txt`` files and the data portal's CSV export (any location);
  the format itself (columns, units), shared with the SUMO and synthetic writers: :mod:`pip_native.io.ngsim_format`;
- :func:`read_highd`: highD recordings (``NN_tracks.csv``, ``NN_tracksMeta.csv``, ``NN_recordingMeta.csv``).

Bad input raises :class:`FormatError` (a ValueError) naming the file and, where it applies, the line, column or
vehicle; a missing path raises FileNotFoundError. Implausible values that leave the results right are used and
reported with a :class:`DataWarning` (a UserWarning) naming the file, the column, the count and the first row.
"""

from ..errors import DataWarning, FormatError
from .highd import read_highd
from .ngsim import read_ngsim
from .tracks import VEHICLE_CLASSES, Tracks

__all__ = ["Tracks", "VEHICLE_CLASSES", "FormatError", "DataWarning", "read_ngsim", "read_highd"]
