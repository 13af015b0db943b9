"""The protocol's numbers, defined once: timebase, history and future steps, the two neighbour grids with their
cell sizes, the maneuver-label windows and the units.

Every module reads them from here (or, for data and models made earlier, from the spec a dataset's manifest or a
checkpoint carries), never from a literal of its own. :data:`SPEC` is the protocol of PiP (Song et al., ECCV 2020)
as this project implements it (``docs/protocol.md``)::

    from pip_native.spec import SPEC
    SPEC.dt                 # 0.2 s between steps (5 Hz)
    SPEC.history_steps      # 16 points of history, t - 3 s ... t (15 steps back)
    SPEC.future_steps       # 25 points of future, t + 0.2 ... t + 5 s
    SPEC.future_times()     # array([0.2, 0.4, ..., 5.0])
    SPEC.grid("pip")        # GridSpec(n_lon=25, n_lat=5, cell_lon=2.4384, cell_lat=2.1336)

A dataset's manifest and a checkpoint store :meth:`Spec.to_dict`; :meth:`Spec.check_same` refuses data or a model
made with another spec (a clear ValueError, not a silently wrong result)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import numpy as np

__all__ = ["FT", "GridSpec", "Spec", "SPEC", "spec_from_dict"]

#: one foot [m]: NGSIM's unit and the paper's grid cells, converted at the edge
FT = 0.3048


@dataclass(frozen=True)
class GridSpec:
    """A grid of ``n_lon`` longitudinal x ``n_lat`` lateral cells centred on a vehicle (the centre cell holds it).

    A cell's index is ``col * n_lon + row`` (col lateral, row longitudinal), as the datasets store it."""

    n_lon: int  #: cells along the road (odd: the centre row holds the vehicle)
    n_lat: int  #: cells across the road (odd)
    cell_lon: float  #: [m] cell length along the road
    cell_lat: float  #: [m] cell width across the road (the lane grid: one column per lane)

    @property
    def n_cells(self) -> int:
        return self.n_lon * self.n_lat

    @property
    def centre(self) -> int:
        """Index of the centre cell (the grid's own vehicle)."""
        return (self.n_lat // 2) * self.n_lon + self.n_lon // 2

    @property
    def shape(self) -> "tuple[int, int]":
        """(n_lon, n_lat): the models' grid tensors are (..., n_lon, n_lat)."""
        return (self.n_lon, self.n_lat)


@dataclass(frozen=True)
class Spec:
    """The sampling and geometry protocol a dataset was made with and a model was trained on."""

    dt: float = 0.2  #: [s] step of the resampled tracks (5 Hz)
    history_steps: int = 16  #: history points, current point included (3 s)
    future_steps: int = 25  #: future points after the current one (5 s)
    #: the PiP grid: 25 x 5 cells of 8 ft x 7 ft around the centre vehicle, by position only
    pip_grid: GridSpec = field(default_factory=lambda: GridSpec(25, 5, 8 * FT, 7 * FT))
    #: the CS-LSTM lane grid: 13 cells of 15 ft along the road x the left, own and right lanes
    lane_grid: GridSpec = field(default_factory=lambda: GridSpec(13, 3, 15 * FT, 7 * FT))
    lateral_window_steps: int = 20  #: lane ids this many steps before and after t give the lateral maneuver (4 s)
    brake_ratio: float = 0.8  #: brake: mean future speed < this x mean past speed
    plan_knot_every: int = 5  #: test-time plans: a quintic through every this-many steps (1 Hz)
    units: str = "m, s, rad"  #: inside the package; feet only at the NGSIM edge (FT)

    # -- derived -------------------------------------------------------------------------------------------------
    @property
    def history_back(self) -> int:
        """Steps of history behind the current point (15): what a sample's ego and every target need."""
        return self.history_steps - 1

    @property
    def horizon(self) -> float:
        """[s] the prediction horizon (5 s)."""
        return self.future_steps * self.dt

    def future_times(self) -> np.ndarray:
        """(future_steps,) t + dt ... t + horizon, relative to t [s]."""
        return self.dt * np.arange(1, self.future_steps + 1)

    def history_times(self) -> np.ndarray:
        """(history_steps,) t - 3 s ... t, relative to t [s]."""
        return self.dt * np.arange(-self.history_back, 1)

    def metric_steps(self) -> np.ndarray:
        """Future indices read for the per-second metrics (4, 9, 14, 19, 24: 1 ... 5 s)."""
        per_s = int(round(1.0 / self.dt))
        return np.arange(per_s - 1, self.future_steps, per_s)

    def plan_knots(self) -> np.ndarray:
        """Future indices of the test-time plan's waypoints after the pinned current point (1 ... 5 s)."""
        return np.arange(self.plan_knot_every - 1, self.future_steps, self.plan_knot_every)

    def steps(self, seconds: float) -> int:
        """Whole steps in ``seconds``."""
        return int(round(seconds / self.dt))

    def grid(self, kind: str) -> GridSpec:
        """The grid of ``kind``: "pip" (25 x 5) or "lane" (13 x 3)."""
        if kind == "pip":
            return self.pip_grid
        if kind == "lane":
            return self.lane_grid
        raise ValueError(f"grid kind must be 'pip' or 'lane'; got {kind!r}")

    # -- storage -------------------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain values (JSON, ``torch.load(weights_only=True)``)."""
        return asdict(self)

    def check_same(self, other: "Spec | dict | None", what: str) -> None:
        """ValueError naming ``what`` (a dataset, a checkpoint) and the fields that differ, unless ``other`` is this
        spec. ``None`` (data or a model made before specs were recorded) is taken as the default spec."""
        other = SPEC if other is None else spec_from_dict(other, what) if isinstance(other, dict) else other
        diff = [f.name for f in fields(self) if getattr(self, f.name) != getattr(other, f.name)]
        if diff:
            detail = ", ".join(f"{k} {getattr(other, k)} (here {getattr(self, k)})" for k in diff)
            raise ValueError(f"{what} was made with another protocol spec: {detail}")


def _grid_from(d, what: str, name: str) -> GridSpec:
    if not isinstance(d, dict) or set(d) != {f.name for f in fields(GridSpec)}:
        raise ValueError(f"{what}: spec field {name!r} must be a grid {{n_lon, n_lat, cell_lon, cell_lat}}; got {d!r}")
    for k in ("n_lon", "n_lat"):
        if not isinstance(d[k], int) or isinstance(d[k], bool) or not 1 <= d[k] <= 1001 or d[k] % 2 == 0:
            raise ValueError(f"{what}: spec field {name}.{k} must be an odd whole number in [1, 1001]; got {d[k]!r}")
    for k in ("cell_lon", "cell_lat"):
        if not isinstance(d[k], (int, float)) or isinstance(d[k], bool) or not 0 < d[k] < 1e3:
            raise ValueError(f"{what}: spec field {name}.{k} must be a length in (0, 1000) m; got {d[k]!r}")
    return GridSpec(d["n_lon"], d["n_lat"], float(d["cell_lon"]), float(d["cell_lat"]))


def spec_from_dict(d, what: str = "the spec") -> Spec:
    """A :class:`Spec` from :meth:`Spec.to_dict`'s plain values, every field checked (a ValueError naming
    ``what`` and the field: these come from files users load)."""
    names = {f.name for f in fields(Spec)}
    if not isinstance(d, dict) or set(d) != names:
        got = sorted(d) if isinstance(d, dict) else type(d).__name__
        raise ValueError(f"{what}: the spec must have the fields {sorted(names)}; got {got}")
    ints = {
        "history_steps": (2, 1000),
        "future_steps": (1, 1000),
        "lateral_window_steps": (1, 10000),
        "plan_knot_every": (1, 1000),
    }
    for k, (lo, hi) in ints.items():
        if not isinstance(d[k], int) or isinstance(d[k], bool) or not lo <= d[k] <= hi:
            raise ValueError(f"{what}: spec field {k!r} must be a whole number in [{lo}, {hi}]; got {d[k]!r}")
    for k, (lo, hi) in {"dt": (1e-3, 10.0), "brake_ratio": (0.0, 10.0)}.items():
        if not isinstance(d[k], (int, float)) or isinstance(d[k], bool) or not lo < d[k] <= hi:
            raise ValueError(f"{what}: spec field {k!r} must be a number in ({lo}, {hi}]; got {d[k]!r}")
    if not isinstance(d["units"], str):
        raise ValueError(f"{what}: spec field 'units' must be a string; got {d['units']!r}")
    return Spec(
        dt=float(d["dt"]),
        history_steps=d["history_steps"],
        future_steps=d["future_steps"],
        pip_grid=_grid_from(d["pip_grid"], what, "pip_grid"),
        lane_grid=_grid_from(d["lane_grid"], what, "lane_grid"),
        lateral_window_steps=d["lateral_window_steps"],
        brake_ratio=float(d["brake_ratio"]),
        plan_knot_every=d["plan_knot_every"],
        units=d["units"],
    )


#: the protocol this package implements
SPEC = Spec()
