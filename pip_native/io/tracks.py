"""The one columnar table every reader produces and every later stage consumes."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

__all__ = ["Tracks", "VEHICLE_CLASSES"]

#: class codes, as NGSIM's v_Class
VEHICLE_CLASSES = {1: "motorcycle", 2: "car", 3: "truck"}

_INT = ("road", "vehicle", "lane", "cls")
_FLOAT = ("time", "lat", "lon", "length", "width", "speed")


@dataclass(frozen=True, eq=False)
class Tracks:
    """Vehicle tracks of one or more roads, in metres and seconds, vehicle centres, all traffic toward +lon.

    One row per (road, vehicle, time sample), sorted by (road, vehicle, time) (see :meth:`sorted`).
    """

    road: np.ndarray  #: int64 index into road_names; a road is one file/recording (and highD direction)
    vehicle: np.ndarray  #: int64 vehicle id, unique within a road
    time: np.ndarray  #: float64 [s]
    lat: np.ndarray  #: float64 [m] lateral position of the centre, increasing toward higher lane ids
    lon: np.ndarray  #: float64 [m] longitudinal position of the centre, increasing in the direction of travel
    lane: np.ndarray  #: int64 lane id, 1 = the driver's leftmost lane
    length: np.ndarray  #: float64 [m]
    width: np.ndarray  #: float64 [m]
    cls: np.ndarray  #: int64 class code (VEHICLE_CLASSES)
    speed: np.ndarray  #: float64 [m/s]
    road_names: tuple = ()  #: names of the roads, e.g. "ngsim/us-101/trajectories-0750am-0805am" or "highd/01/dir1"
    sources: tuple = ()  #: source files the table was read from

    def __post_init__(self):
        n = None
        for f in fields(self):
            if f.name in ("road_names", "sources"):
                object.__setattr__(self, f.name, tuple(getattr(self, f.name)))
                continue
            a = np.asarray(getattr(self, f.name))
            want = np.int64 if f.name in _INT else np.float64
            if a.dtype.kind not in ("iu" if want is np.int64 else "fiu"):
                raise TypeError(
                    f"Tracks.{f.name} must be {'integer' if want is np.int64 else 'numeric'}; got dtype {a.dtype}"
                )
            a = np.ascontiguousarray(a, dtype=want)
            if a.ndim != 1:
                raise ValueError(f"Tracks.{f.name} must be one-dimensional; got shape {a.shape}")
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise ValueError(f"Tracks.{f.name} has {a.shape[0]} rows; Tracks.road has {n}")
            object.__setattr__(self, f.name, a)
        if n and (self.road.min() < 0 or self.road.max() >= len(self.road_names)):
            raise ValueError(f"Tracks.road holds ids outside [0, {len(self.road_names)}) of road_names")
        for name in _FLOAT:
            a = getattr(self, name)
            if a.size and not np.isfinite(a).all():
                i = int(np.argmax(~np.isfinite(a)))
                raise ValueError(
                    f"Tracks.{name} has a non-finite value at row {i} (road {self.road[i]}, vehicle {self.vehicle[i]})"
                )

    def __len__(self) -> int:
        return int(self.road.shape[0])

    @property
    def columns(self) -> dict:
        return {name: getattr(self, name) for name in _INT + _FLOAT}

    def take(self, index) -> "Tracks":
        """Rows selected by an index array or boolean mask, road names kept."""
        return Tracks(
            **{k: v[index] for k, v in self.columns.items()}, road_names=self.road_names, sources=self.sources
        )

    def sorted(self) -> "Tracks":
        """Sorted by (road, vehicle, time); stable, so already-sorted input is returned unchanged in order."""
        order = np.lexsort((self.time, self.vehicle, self.road))
        if np.array_equal(order, np.arange(len(self))):
            return self
        return self.take(order)

    def road_slice(self, road: int) -> "Tracks":
        """The rows of one road (the table must be sorted)."""
        lo, hi = np.searchsorted(self.road, [road, road + 1])
        return self.take(slice(int(lo), int(hi)))

    @staticmethod
    def concat(parts: Sequence["Tracks"]) -> "Tracks":
        """One table of several, road ids renumbered so every road keeps its own id."""
        names, cols, sources, offset = [], {k: [] for k in _INT + _FLOAT}, [], 0
        for p in parts:
            for k, v in p.columns.items():
                cols[k].append(v + offset if k == "road" else v)
            names.extend(p.road_names)
            sources.extend(p.sources)
            offset += len(p.road_names)
        return Tracks(
            **{k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()},
            road_names=tuple(names),
            sources=tuple(sources),
        )

    def to_pandas(self):
        import pandas as pd

        df = pd.DataFrame(self.columns)
        df["road"] = (
            pd.Categorical.from_codes(self.road, categories=list(self.road_names))
            if len(set(self.road_names)) == len(self.road_names)
            else self.road
        )
        return df
