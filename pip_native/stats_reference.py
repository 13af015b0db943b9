"""Published traffic figures of the real datasets, each with the source it was read in.

:data:`REFERENCE` is ``{dataset: {metric: (value, source key)}}`` and :data:`SOURCES` ``{source key: citation}``.
Only figures that were read in the cited text are recorded (its abstract or the page named in the citation);
where a figure was looked for and not found, the metric is listed in :data:`NOT_FOUND` instead of being guessed.
A value derived from two published figures (a ratio) says so in its metric's entry of :data:`DERIVED`.

The metric names are those of :func:`pip_native.stats.traffic_stats`'s summary (``vehicles``, ``vehicle_km``,
``hours``, ``lane_changes``, ``lane_changes_per_vehicle_km``, ``lane_change_duration_s``...), so that a report can
put ours next to the published value.
"""

from __future__ import annotations

__all__ = ["REFERENCE", "SOURCES", "DERIVED", "NOT_FOUND", "DATASETS", "reference_value"]

SOURCES = {
    "krajewski2018": "R. Krajewski, J. Bock, L. Kloeker, L. Eckstein, 'The highD Dataset: A Drone Dataset of "
    "Naturalistic Vehicle Trajectories on German Highways for Validation of Highly Automated Driving Systems', "
    "IEEE ITSC 2018, pp. 2118-2125, doi:10.1109/ITSC.2018.8569552 (abstract, read at "
    "https://fdocuments.net/document/the-highd-dataset-a-drone-dataset-of-naturalistic-vehicle-.html)",
    "tactics2d-highd": "Tactics2D documentation, 'highD (LevelX)', "
    "https://tactics2d.readthedocs.io/en/latest/dataset_support/highd/ (summarising the highD release: 110,500 "
    "vehicles, 60 recordings of 17 min on average, about 420 m of road, median visibility 13.6 s)",
    "toledo2007": "T. Toledo, D. Zohar, 'Modeling Duration of Lane Changes', Transportation Research Record, "
    "2007 (journal and year as usually cited; volume and pages not checked) (abstract, read at https://de.scribd.com/document/385570821/MLCD: "
    "'research indicates that lane-changing durations are on average in the range of 5 to 6 s')",
}

#: dataset keys, in the order a report shows them
DATASETS = ("highd", "ngsim-us101", "ngsim-i80", "literature")

REFERENCE = {
    "highd": {
        "hours": (16.5, "krajewski2018"),
        "vehicles": (110000, "krajewski2018"),
        "vehicle_km": (45000.0, "krajewski2018"),
        "lane_changes": (5600, "krajewski2018"),
        "lane_changes_per_vehicle_km": (5600 / 45000.0, "krajewski2018"),
        "locations": (6, "krajewski2018"),
        "segment_length_m": (420.0, "tactics2d-highd"),
        "median_visible_s": (13.6, "tactics2d-highd"),
    },
    "ngsim-us101": {},
    "ngsim-i80": {},
    # not one dataset: figures about freeway driving in general, shown beside every report
    "literature": {
        "lane_change_duration_s": ((5.0, 6.0), "toledo2007"),
    },
}

#: metrics whose published value is computed here from published figures
DERIVED = {
    ("highd", "lane_changes_per_vehicle_km"): "5,600 complete lane changes / 45,000 km driven (both from the "
    "abstract); the paper's 'complete' lane changes are those seen from start to end, so the rate of all lane changes is probably higher",
}

#: metrics looked for in the literature (search of the stored pages and documentation, 2026) and not found there
NOT_FOUND = {
    "highd": [
        "speed distribution",
        "time headway distribution",
        "acceleration distribution",
        "truck share (searched again for the highD-like scenario, 2026: the abstract and Tactics2D's summary say "
        "'cars and trucks' without shares; the scenario's 22 % is the project's unsourced working figure of 'about 20-25 %')",
        "lane-change duration",
    ],
    "ngsim-us101": [
        "vehicle count",
        "study-area length",
        "time periods",
        "speed distribution",
        "time headways",
        "accelerations",
        "lane changes per vehicle-km",
        "truck share (fact sheet FHWA-HRT-07-030 not found in the searched corpus)",
    ],
    "ngsim-i80": [
        "vehicle count",
        "study-area length",
        "time periods",
        "speed distribution",
        "time headways",
        "accelerations",
        "lane changes per vehicle-km",
        "truck share (fact sheet FHWA-HRT-06-137 not found in the searched corpus)",
    ],
    "literature": [
        "Thiemann, Treiber & Kesting 2008 (arXiv:0804.0108): its abstract was read, its figures "
        "(time-gap and acceleration distributions, lane-change duration) were not",
        "Coifman & Li 2017 on NGSIM errors: not found",
    ],
}


def reference_value(dataset: str, metric: str):
    """(value, citation) of a published figure, or None where none was found."""
    entry = REFERENCE.get(dataset, {}).get(metric)
    if entry is None:
        return None
    value, key = entry
    return value, SOURCES[key]
