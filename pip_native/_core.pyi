"""
pip_native C++ core: resampling, sample index, labels, grids, quintic plans, collision checking, plan lattice, collision probability
"""
from __future__ import annotations
import collections.abc
import numpy
import numpy.typing
import typing
__all__: list[str] = ['GridMode', 'GridPlacement', 'GridSpec', 'LatticeOptions', 'LatticeResult', 'check_grid', 'check_lattice', 'collision_probability', 'first_collision', 'maneuver_labels', 'place_on_grid', 'place_on_grid_into', 'plan_lattice', 'poly_eval', 'quartic_bvp', 'quintic_bvp', 'quintic_fit_into', 'quintic_fit_matrix', 'resample_tracks', 'sample_index', 'track_extent']
class GridMode:
    """
    How a row's lateral column is found.
    
    Members:
    
      Position : from the lateral offset (PiP)
    
      Lane : from the lane-id difference (CS-LSTM)
    """
    Lane: typing.ClassVar[GridMode]
    Position: typing.ClassVar[GridMode]
    __members__: typing.ClassVar[dict[str, GridMode]]
    @typing.overload
    def __eq__(self, other: GridMode) -> bool:
        ...
    @typing.overload
    def __eq__(self, other: typing.Any) -> bool:
        ...
    def __getstate__(self) -> int:
        ...
    def __hash__(self) -> int:
        ...
    def __index__(self) -> int:
        ...
    def __init__(self, value: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __int__(self) -> int:
        ...
    @typing.overload
    def __ne__(self, other: GridMode) -> bool:
        ...
    @typing.overload
    def __ne__(self, other: typing.Any) -> bool:
        ...
    def __repr__(self) -> str:
        ...
    def __setstate__(self, state: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __str__(self) -> str:
        ...
    @property
    def name(self) -> str:
        ...
    @property
    def value(self) -> int:
        ...
class GridSpec:
    """
    A grid around each centre row (pip::GridSpec); every field required. Checked by place_on_grid and check_grid, not on assignment.
    """
    mode: GridMode
    def __init__(self, *, n_lon: typing.SupportsInt | typing.SupportsIndex, n_lat: typing.SupportsInt | typing.SupportsIndex, cell_lon: typing.SupportsFloat | typing.SupportsIndex, cell_lat: typing.SupportsFloat | typing.SupportsIndex, mode: GridMode, exclude_centre_cell: bool, unique: bool) -> None:
        ...
    def __repr__(self) -> str:
        ...
    @property
    def cell_lat(self) -> float:
        """
        [m] > 0; unused in Lane mode
        """
    @cell_lat.setter
    def cell_lat(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def cell_lon(self) -> float:
        """
        [m] > 0
        """
    @cell_lon.setter
    def cell_lon(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def exclude_centre_cell(self) -> bool:
        """
        the centre's own cell stays empty
        """
    @exclude_centre_cell.setter
    def exclude_centre_cell(self, arg0: bool) -> None:
        ...
    @property
    def n_lat(self) -> int:
        """
        cells across the road; odd, >= 1
        """
    @n_lat.setter
    def n_lat(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def n_lon(self) -> int:
        """
        cells along the road; odd, >= 1
        """
    @n_lon.setter
    def n_lon(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def unique(self) -> bool:
        """
        at most one row per cell: the nearest
        """
    @unique.setter
    def unique(self, arg0: bool) -> None:
        ...
class GridPlacement:
    """
    Entry k: row other[k] lies in cell[k] of the grid of centres[query[k]] (int64, (K,)).
    """
    def __repr__(self) -> str:
        ...
    @property
    def cell(self) -> typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"]:
        ...
    @property
    def other(self) -> typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"]:
        ...
    @property
    def query(self) -> typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"]:
        ...
class LatticeOptions:
    """
    The lattice's axes, limits and sampling (pip::LatticeOptions); every field required. Checked by plan_lattice and check_lattice, not on assignment.
    """
    def __init__(self, *, lane_offsets: collections.abc.Sequence[typing.SupportsInt | typing.SupportsIndex], lateral_durations: collections.abc.Sequence[typing.SupportsFloat | typing.SupportsIndex], speed_offsets: collections.abc.Sequence[typing.SupportsFloat | typing.SupportsIndex], longitudinal_durations: collections.abc.Sequence[typing.SupportsFloat | typing.SupportsIndex], speed_max: typing.SupportsFloat | typing.SupportsIndex, lon_accel_min: typing.SupportsFloat | typing.SupportsIndex, lon_accel_max: typing.SupportsFloat | typing.SupportsIndex, lat_accel_max: typing.SupportsFloat | typing.SupportsIndex, lon_jerk_max: typing.SupportsFloat | typing.SupportsIndex, lat_jerk_max: typing.SupportsFloat | typing.SupportsIndex, road_margin: typing.SupportsFloat | typing.SupportsIndex, dt: typing.SupportsFloat | typing.SupportsIndex, steps: typing.SupportsInt | typing.SupportsIndex, include_t0: bool) -> None:
        ...
    def __repr__(self) -> str:
        ...
    @property
    def dt(self) -> float:
        """
        [s] > 0 between samples
        """
    @dt.setter
    def dt(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def include_t0(self) -> bool:
        """
        also sample t = 0
        """
    @include_t0.setter
    def include_t0(self, arg0: bool) -> None:
        ...
    @property
    def lane_offsets(self) -> list[int]:
        """
        target lanes relative to the current (-1 left)
        """
    @lane_offsets.setter
    def lane_offsets(self, arg0: collections.abc.Sequence[typing.SupportsInt | typing.SupportsIndex]) -> None:
        ...
    @property
    def lat_accel_max(self) -> float:
        """
        [m/s^2] > 0
        """
    @lat_accel_max.setter
    def lat_accel_max(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def lat_jerk_max(self) -> float:
        """
        [m/s^3] > 0
        """
    @lat_jerk_max.setter
    def lat_jerk_max(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def lateral_durations(self) -> list[float]:
        """
        [s], strictly increasing
        """
    @lateral_durations.setter
    def lateral_durations(self, arg0: collections.abc.Sequence[typing.SupportsFloat | typing.SupportsIndex]) -> None:
        ...
    @property
    def lon_accel_max(self) -> float:
        """
        [m/s^2]
        """
    @lon_accel_max.setter
    def lon_accel_max(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def lon_accel_min(self) -> float:
        """
        [m/s^2] < lon_accel_max
        """
    @lon_accel_min.setter
    def lon_accel_min(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def lon_jerk_max(self) -> float:
        """
        [m/s^3] > 0
        """
    @lon_jerk_max.setter
    def lon_jerk_max(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def longitudinal_durations(self) -> list[float]:
        """
        [s], strictly increasing
        """
    @longitudinal_durations.setter
    def longitudinal_durations(self, arg0: collections.abc.Sequence[typing.SupportsFloat | typing.SupportsIndex]) -> None:
        ...
    @property
    def road_margin(self) -> float:
        """
        [m] >= 0
        """
    @road_margin.setter
    def road_margin(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def speed_max(self) -> float:
        """
        [m/s] > 0
        """
    @speed_max.setter
    def speed_max(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def speed_offsets(self) -> list[float]:
        """
        [m/s] target = clip(v0 + offset)
        """
    @speed_offsets.setter
    def speed_offsets(self, arg0: collections.abc.Sequence[typing.SupportsFloat | typing.SupportsIndex]) -> None:
        ...
    @property
    def steps(self) -> int:
        """
        >= 1 samples at dt .. steps dt
        """
    @steps.setter
    def steps(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
class LatticeResult:
    """
    Candidates of plan_lattice (pip::Lattice): N rows, T = steps (+1 with include_t0); per-step arrays (N, T*2) step-major (x, y per step).
    """
    def __repr__(self) -> str:
        ...
    @property
    def acceleration(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.writeable", "flags.c_contiguous"]:
        """
        (N, T*2) [m/s^2]
        """
    @property
    def heading(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.writeable", "flags.c_contiguous"]:
        """
        (N, T) [rad]
        """
    @property
    def jerk(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.writeable", "flags.c_contiguous"]:
        """
        (N, T*2) [m/s^3]
        """
    @property
    def lane_offset(self) -> typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]", "flags.writeable"]:
        """
        (N,)
        """
    @property
    def lateral_duration(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]", "flags.writeable"]:
        """
        (N,) [s]
        """
    @property
    def longitudinal_duration(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]", "flags.writeable"]:
        """
        (N,) [s]
        """
    @property
    def position(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.writeable", "flags.c_contiguous"]:
        """
        (N, T*2) [m]
        """
    @property
    def rejected(self) -> typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, n]"]:
        """
        (B, 7) combinations not kept per state and reason
        """
    @property
    def state(self) -> typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]", "flags.writeable"]:
        """
        (N,) row of `state`
        """
    @property
    def target_lane(self) -> typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]", "flags.writeable"]:
        """
        (N,) index into `lanes`
        """
    @property
    def target_lateral(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]", "flags.writeable"]:
        """
        (N,) [m]
        """
    @property
    def target_speed(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]", "flags.writeable"]:
        """
        (N,) [m/s]
        """
    @property
    def times(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"]:
        """
        (T,) [s]
        """
    @property
    def velocity(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.writeable", "flags.c_contiguous"]:
        """
        (N, T*2) [m/s]
        """
def _grid_path(limit: str = '') -> str:
    """
    Test hook: the path place_on_grid uses ("avx512", "avx2", "sse2" or "portable"); a limit caps it first.
    """
def _grid_simd(enabled: bool) -> bool:
    """
    Test hook: allow or forbid the SIMD paths (AVX-512, AVX2, SSE2) of place_on_grid; returns whether one is in use.
    """
def _risk_path(limit: str = '') -> str:
    """
    Test hook: the quadrature collision_probability uses ("avx2" or "portable", the same results); a limit caps it first.
    """
def check_grid(frame: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], x: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], y: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], lane: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], centres: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], spec: GridSpec) -> None:
    """
    The checks place_on_grid runs first: ValueError naming the argument or grid field and its limit.
    """
def check_lattice(state: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], current_lane: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], lanes: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], road_left: typing.SupportsFloat | typing.SupportsIndex, road_right: typing.SupportsFloat | typing.SupportsIndex, options: LatticeOptions) -> None:
    """
    The checks plan_lattice runs first: ValueError naming the argument or option field and its limit.
    """
def collision_probability(a_poses: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], a_size: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], b_poses: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], b_size: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], b_cov: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], steps: typing.SupportsInt | typing.SupportsIndex, per_plan: bool, threads: typing.SupportsInt | typing.SupportsIndex = 1) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]"]:
    """
    P x (M*T) per-step probability that box a meets box b whose centre is a bivariate Gaussian.
    """
def first_collision(a_poses: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], a_size: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], b_poses: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], b_size: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], b_inflate: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], steps: typing.SupportsInt | typing.SupportsIndex, per_plan: bool) -> typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, n]"]:
    """
    P x M first step at which oriented box tracks overlap (separating axes, touching counts), or -1.
    """
def maneuver_labels(track: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], frame: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], lane: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], lon: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], rows: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], lateral_window: typing.SupportsInt | typing.SupportsIndex, history: typing.SupportsInt | typing.SupportsIndex, future: typing.SupportsInt | typing.SupportsIndex, brake_ratio: typing.SupportsFloat | typing.SupportsIndex) -> tuple[typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"]]:
    """
    Lateral (0 keep, 1 left, 2 right) and longitudinal (0 normal, 1 brake) labels of the given rows.
    """
def place_on_grid(frame: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], x: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], y: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], lane: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], centres: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], spec: GridSpec) -> GridPlacement:
    """
    Rows at each centre's frame inside its grid; returns a GridPlacement.
    """
def place_on_grid_into(frame: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], x: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], y: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], lane: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], centres: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], spec: GridSpec, query: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]", "flags.writeable"], other: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]", "flags.writeable"], cell: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]", "flags.writeable"]) -> typing.Any:
    """
    place_on_grid writing into the given int64 arrays (equal lengths, writeable, not overlapping one another or the inputs): returns (K, None) with the result in their first K entries, or (K, GridPlacement) where K exceeds their length.
    """
def plan_lattice(state: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], current_lane: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], lanes: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], road_left: typing.SupportsFloat | typing.SupportsIndex, road_right: typing.SupportsFloat | typing.SupportsIndex, options: LatticeOptions) -> LatticeResult:
    """
    Candidate-plan lattice of B states (B x 6: x, vx, ax, y, v, a); returns a LatticeResult.
    """
def poly_eval(coeffs: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], times: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], derivative: typing.SupportsInt | typing.SupportsIndex, duration: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"]) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]"]:
    """
    Evaluate polynomials, optionally continued past their duration.
    """
def quartic_bvp(start: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], end: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], duration: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"]) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]"]:
    """
    Quartic coefficients from (p, v, a) at the start and (v, a) at the end.
    """
def quintic_bvp(start: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], end: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], duration: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"]) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]"]:
    """
    Quintic coefficients from (p, v, a) at both ends.
    """
@typing.overload
def quintic_fit_into(knot_times: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], waypoints: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], dims: typing.SupportsInt | typing.SupportsIndex, eval_times: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], derivative: typing.SupportsInt | typing.SupportsIndex, out: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.writeable", "flags.c_contiguous"]) -> None:
    """
    Batch pinned least-squares quintic fit into a float64 (B, T*D) array.
    """
@typing.overload
def quintic_fit_into(knot_times: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], waypoints: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], dims: typing.SupportsInt | typing.SupportsIndex, eval_times: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], derivative: typing.SupportsInt | typing.SupportsIndex, out: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]", "flags.writeable", "flags.c_contiguous"]) -> None:
    """
    Batch pinned least-squares quintic fit into a float32 (B, T*D) array.
    """
def quintic_fit_matrix(knot_times: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], eval_times: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], derivative: typing.SupportsInt | typing.SupportsIndex) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]"]:
    """
    T x K map from waypoints to the pinned least-squares quintic's values.
    """
def resample_tracks(vehicle: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], time: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"], values: typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]", "flags.c_contiguous"], discrete: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, n]", "flags.c_contiguous"], dt: typing.SupportsFloat | typing.SupportsIndex, max_gap: typing.SupportsFloat | typing.SupportsIndex) -> tuple[typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, n]"], typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, n]"]]:
    """
    Resample tracks onto the grid k*dt; returns (track, vehicle, frame, values, discrete).
    """
def sample_index(track: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], frame: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], history: typing.SupportsInt | typing.SupportsIndex, future: typing.SupportsInt | typing.SupportsIndex, stride: typing.SupportsInt | typing.SupportsIndex) -> typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"]:
    """
    Rows with >= history steps before, >= future steps after, frame % stride == 0.
    """
def track_extent(track: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], frame: typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"]) -> tuple[typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"], typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 1]"]]:
    """
    Steps of the same track before and after each row.
    """
__version__: str = '0.1.0'
