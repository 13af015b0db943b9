"""The NGSIM trajectory format, written down once: the reader (:mod:`pip_native.io.ngsim`), the SUMO converter
(:mod:`pip_native.sim.ngsim`) and the synthetic traffic (:mod:`pip_native.data.synthetic`) use it.

An original NGSIM file (US-101, I-80 ``.txt``) has the 18 :data:`TXT_COLUMNS`, no header, separated by
whitespace; the data portal's CSV export has the 25 :data:`CSV_COLUMNS` with a header. Units: feet
(:data:`FEET` metres each) for positions, sizes, speeds (ft/s) and accelerations (ft/s^2); frames 0.1 s apart
(:data:`FRAME_RATE`), Global_Time in ms. Local_Y is the front bumper along the direction of travel, Local_X the
lateral position of the centre, increasing to the driver's right (toward higher Lane_ID, 1 = leftmost).
Preceding / Following are the vehicle ids ahead and behind in the same lane (0: none), Space_Headway the
front-to-front distance to the preceding vehicle [ft] and Time_Headway that distance over the speed [s],
:data:`STOPPED_HEADWAY` for a stopped vehicle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..spec import FT

__all__ = ["FEET", "FRAME_RATE", "TXT_COLUMNS", "CSV_COLUMNS", "INTEGER_COLUMNS", "STOPPED_HEADWAY", "write_txt"]

FEET = FT  #: metres per foot
FRAME_RATE = 10  #: NGSIM frames per second (frames are 0.1 s apart)

#: the 18 columns of an original NGSIM trajectory file, in order
TXT_COLUMNS = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
)
#: the 25 columns of the portal's CSV export: the 18 with six zone and movement columns before Preceding, and
#: Location last
CSV_COLUMNS = (
    TXT_COLUMNS[:14]
    + ("O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement")
    + TXT_COLUMNS[14:]
    + ("Location",)
)
#: the columns that hold whole numbers (ids, counts, codes); Global_Time [ms] is written as one too
INTEGER_COLUMNS = ("Vehicle_ID", "Frame_ID", "Total_Frames", "v_Class", "Lane_ID", "Preceding", "Following")
#: NGSIM's Time_Headway of a stopped vehicle [s]
STOPPED_HEADWAY = 9999.99

_WRITTEN_AS_INTEGER = frozenset(INTEGER_COLUMNS + ("Global_Time",))


def write_txt(columns: dict, path) -> int:
    """Write ``columns`` (NGSIM column name -> array, one entry per row, every :data:`TXT_COLUMNS` present) as an
    original NGSIM ``.txt``: space-separated, no header, the integer columns as integers, the others rounded to
    3 decimals (no negative zeros). Writes ``path`` in place; returns its size in bytes."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    arrays = []
    for name in TXT_COLUMNS:
        a = np.asarray(columns[name])
        arrays.append(pa.array(a.astype(np.int64) if name in _WRITTEN_AS_INTEGER else np.round(a, 3) + 0.0))
    table = pa.Table.from_arrays(arrays, names=list(TXT_COLUMNS))
    pacsv.write_csv(
        table, str(path), write_options=pacsv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")
    )
    return Path(path).stat().st_size
