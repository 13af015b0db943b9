"""Grid placement: C++ kernel vs NumPy twin, documented cells at borders, properties, contract."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pip_native import _core
from pip_native import kernels as K
from pip_native import reference as R
from pip_native.kernels.grid import GRID_KINDS

PIP_LON, PIP_LAT, PIP_CELL_LON, PIP_CELL_LAT = GRID_KINDS["pip"]
#: The evaluation paths of the kernel, best first (a limit above what the CPU has runs the best it has).
PATHS = ("avx512", "avx2", "sse2", "portable")


@pytest.fixture(params=PATHS)
def path(request):
    """Runs a test on the AVX-512, AVX2 and SSE2 paths (where the CPU and build have them) and on the portable path."""
    in_use = _core._grid_path(request.param)
    if in_use != request.param:
        _core._grid_path("avx512")
        pytest.skip(f"no {request.param} path on this CPU or build (best: {in_use})")
    yield request.param
    _core._grid_path("avx512")


def assert_same(a, b):
    for name, u, v in zip(("query", "other", "cell"), a, b):
        np.testing.assert_array_equal(u, v, err_msg=f"`{name}` differs")
        assert u.dtype == np.int64, name


def random_road(rng, n, frames=5, lanes=4, length=150.0, snap=True):
    frame = rng.integers(0, frames, n)
    lane = rng.integers(1, lanes + 1, n)
    x = (lane - 0.5) * 3.7 + rng.normal(0.0, 0.6, n)
    y = rng.uniform(0.0, length, n)
    if snap and n:
        # Some rows exactly on cell borders relative to others: multiples of the cell sizes.
        k = rng.integers(0, n, max(1, n // 4))
        y[k] = np.round(y[k] / PIP_CELL_LON) * PIP_CELL_LON
        k = rng.integers(0, n, max(1, n // 4))
        x[k] = np.round(x[k] / PIP_CELL_LAT) * PIP_CELL_LAT
        k = rng.integers(0, n, max(1, n // 8))
        j = rng.integers(0, n, k.shape[0])  # duplicates: same frame, same position
        frame[k], x[k], y[k] = frame[j], x[j], y[j]
    return frame, x, y, lane


def both(*args, **kw):
    return K.place_on_grid(*args, **kw), R.place_on_grid(*args, **kw)


# --- parity -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["pip", "lane"])
@pytest.mark.parametrize("unique", [True, False])
@pytest.mark.parametrize("exclude", [True, False])
def test_parity_random_roads(path, kind, unique, exclude):
    rng = np.random.default_rng([len(kind), unique, exclude])
    for _ in range(12):
        n = int(rng.integers(1, 400))
        frame, x, y, lane = random_road(
            rng, n, frames=int(rng.integers(1, 6)), length=float(rng.choice([40, 150, 600]))
        )
        centres = rng.integers(0, n, int(rng.integers(0, 80)))
        a, b = both(frame, x, y, centres, lane=lane, kind=kind, unique=unique, exclude_centre_cell=exclude)
        assert_same(a, b)


@pytest.mark.parametrize("kind", ["pip", "lane"])
def test_parity_dense_traffic_spans_several_blocks(path, kind):
    # 300 vehicles within 40 m: a query's window holds far more rows than one block of slots.
    rng = np.random.default_rng(7)
    frame, x, y, lane = random_road(rng, 300, frames=2, lanes=3, length=40.0)
    centres = np.arange(300)
    for unique in (True, False):
        assert_same(*both(frame, x, y, centres, lane=lane, kind=kind, unique=unique))


@pytest.mark.parametrize("per_100m", [3, 12, 25, 45, 90])
def test_parity_traffic_densities(path, per_100m):
    # From a handful of neighbours per grid to more than fit in one register of candidates, with rows sharing
    # cells (the distance rule) at the higher densities.
    rng = np.random.default_rng(per_100m)
    n = per_100m * 4
    frame, x, y, lane = random_road(rng, n, frames=1, lanes=3, length=100.0, snap=False)
    centres = np.arange(n)
    for kind in ("pip", "lane"):
        for unique in (True, False):
            assert_same(*both(frame, x, y, centres, lane=lane, kind=kind, unique=unique))


def test_parity_large_grid_and_custom_sizes(path):
    # More than 256 cells (the sorting path) and non-default sizes.
    rng = np.random.default_rng(8)
    frame, x, y, lane = random_road(rng, 300, frames=3, lanes=5, length=120.0)
    centres = rng.integers(0, 300, 120)
    for n_lon, n_lat, cl, ct in [(41, 9, 1.5, 1.1), (3, 1, 10.0, 30.0), (1, 3, 5.0, 2.0), (101, 5, 0.7, 2.5)]:
        for unique in (True, False):
            assert_same(
                *both(
                    frame, x, y, centres, lane=lane, n_lon=n_lon, n_lat=n_lat, cell_lon=cl, cell_lat=ct, unique=unique
                )
            )
            assert_same(
                *both(
                    frame, x, y, centres, lane=lane, kind="lane", n_lon=n_lon, n_lat=n_lat, cell_lon=cl, unique=unique
                )
            )


def test_parity_sparse_frames_and_any_row_order(path):
    rng = np.random.default_rng(9)
    frame, x, y, lane = random_road(rng, 250, frames=4)
    frame = np.array([-(2**62), 0, 17, 2**62])[frame]  # far apart: frames are ranked, not offset
    perm = rng.permutation(250)
    frame, x, y, lane = frame[perm], x[perm], y[perm], lane[perm]
    centres = rng.integers(0, 250, 100)
    for kind in ("pip", "lane"):
        assert_same(*both(frame, x, y, centres, lane=lane, kind=kind))


def track_table(rng, n_veh, frames=60, gap_every=0, repeat_every=0):
    """A table in (vehicle, frame) order as resample_tracks returns it: vehicles entering along the road at
    lane-dependent speeds (overtaking), optionally tracks with a missing frame (a new head) and rows repeated at
    the same frame (a row whose predecessor is not at the frame before)."""
    rows = []
    for v in range(n_veh):
        k0 = int(rng.integers(0, frames))
        n = int(rng.integers(1, frames))
        ks = np.arange(k0, k0 + n)
        if gap_every and v % gap_every == 0 and n > 2:
            ks = np.delete(ks, n // 2)
        if repeat_every and v % repeat_every == 0:
            ks = np.sort(np.concatenate([ks, ks[:2]]))
        lane = int(rng.integers(1, 5))
        speed = 20.0 + 3.0 * lane + rng.normal(0.0, 2.0)
        y0 = rng.uniform(-50.0, 150.0)
        y = y0 + speed * 0.2 * (ks - k0) + rng.normal(0.0, 0.3, len(ks))
        x = (lane - 0.5) * 3.7 + rng.normal(0.0, 0.4, len(ks))
        rows.append((ks, x, y, np.full(len(ks), lane)))
    frame, x, y, lane = (np.concatenate([r[i] for r in rows]) for i in range(4))
    # Some rows on cell borders relative to others, and exact duplicates of a position at the same frame.
    k = rng.integers(0, len(y), len(y) // 10)
    y[k] = np.round(y[k] / PIP_CELL_LON) * PIP_CELL_LON
    return frame.astype(np.int64), x, y, lane.astype(np.int64)


@pytest.mark.parametrize("gap_every, repeat_every", [(0, 0), (3, 0), (0, 4), (2, 2)])
def test_parity_tables_in_track_order(path, gap_every, repeat_every):
    # A table in (vehicle, frame) order is indexed frame by frame from the previous frame's order (few track
    # heads); broken tracks, repeated frames and a shuffled table (many heads: the general index) agree with
    # the twin.
    rng = np.random.default_rng([gap_every, repeat_every])
    frame, x, y, lane = track_table(rng, 120, gap_every=gap_every, repeat_every=repeat_every)
    n = len(frame)
    partly = np.arange(n)
    partly[: n // 20] = rng.permutation(n // 20)  # a few heads more, still few
    for order in (np.arange(n), partly, rng.permutation(n)):
        f, u, v, ln = frame[order], x[order], y[order], lane[order]
        centres = rng.integers(0, len(f), 400)
        for kind in ("pip", "lane"):
            for unique in (True, False):
                assert_same(*both(f, u, v, centres, lane=ln, kind=kind, unique=unique))


@pytest.mark.parametrize("kind", ["pip", "lane"])
@pytest.mark.parametrize("unique", [True, False])
def test_parity_register_paths_counts_and_shared_cells(path, kind, unique):
    # Queries with 0 to 20 candidates, several rows in one cell for many of them: the counts the SIMD loops
    # order in one register (up to 8), in two (9 to 16) or on the general path, each with and without shared
    # cells (the distance rule settled in place), against the twin.
    rng = np.random.default_rng([len(kind), unique])
    parts = []
    for k, per_frame in enumerate((4, 10, 18, 30, 45, 60)):
        n = per_frame
        lane = rng.integers(1, 4, n)
        x = (lane - 0.5) * 3.7 + rng.normal(0.0, 0.5, n)
        y = rng.uniform(0.0, 70.0, n)
        twins = rng.integers(0, n, n // 4)  # a second row next to some: the same cell, another distance
        x[twins[1:]] = x[twins[:-1]] + 0.3
        y[twins[1:]] = y[twins[:-1]] + 0.4
        parts.append((np.full(n, k), x, y, lane))
    frame, x, y, lane = (np.concatenate([p[i] for p in parts]) for i in range(4))
    centres = np.arange(frame.shape[0])
    got = K.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, unique=unique)
    assert_same(got, R.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, unique=unique))
    counts = np.bincount(got.query, minlength=centres.shape[0])
    assert counts.min() <= 8 and (counts > 8).any()


@pytest.mark.parametrize("offset", [0, -(2**40), 2**31 - 3, 2**62])
def test_parity_lane_ids_of_any_span(path, offset):
    # Lane ids spanning less than 2^31 are stored narrow, wider spans as int64: the same columns either way.
    rng = np.random.default_rng(12)
    frame, x, y, lane = random_road(rng, 300, frames=3, lanes=4, length=120.0)
    lane = lane + offset
    lane[::17] = lane[::17] - offset  # a few ids far from the others
    centres = rng.integers(0, 300, 150)
    for unique in (True, False):
        assert_same(*both(frame, x, y, centres, lane=lane, kind="lane", unique=unique))


def test_parity_extreme_positions_and_lanes(path):
    # Huge coordinates and lane ids: no crash, overflow behaves as in NumPy (wrapping int64, inf offsets).
    big = np.finfo(np.float64).max
    y = np.array([0.0, 1.0, -big, big, big / 2, -big / 2, 1e300, 1e300 + 1e285, 3.0])
    x = np.array([0.0, 0.5, big, -big, 0.0, 1e308, 1.0, 1.0, -1.0])
    frame = np.zeros(9, dtype=np.int64)
    lane = np.array([0, 1, 2**63 - 1, -(2**63), 1, -1, 5, 6, 0], dtype=np.int64)
    centres = np.arange(9)
    for kind in ("pip", "lane"):
        for unique in (True, False):
            assert_same(*both(frame, x, y, centres, lane=lane, kind=kind, unique=unique))


# --- edge cases with documented cells ----------------------------------------------------------------------


def test_empty_inputs(path):
    e = np.zeros(0)
    for kind in ("pip", "lane"):
        for out in both(np.zeros(0, np.int64), e, e, np.zeros(0, np.int64), lane=np.zeros(0, np.int64), kind=kind):
            assert [a.shape for a in out] == [(0,)] * 3
            assert all(a.dtype == np.int64 for a in out)
    # rows but no centres
    a = K.place_on_grid([0, 0], [0.0, 1.0], [0.0, 1.0], np.zeros(0, np.int64))
    assert [v.shape for v in a] == [(0,)] * 3
    assert isinstance(a, K.GridPlacement)


def test_one_vehicle_is_never_its_own_neighbour(path):
    for kind in ("pip", "lane"):
        a, b = both([3], [1.0], [5.0], [0, 0], lane=[2], kind=kind, exclude_centre_cell=False)
        assert_same(a, b)
        assert a.query.size == 0


def grid(n_lon, n_lat, cell_lon, cell_lat):
    return dict(n_lon=n_lon, n_lat=n_lat, cell_lon=cell_lon, cell_lat=cell_lat)


def placed_cell(dx, dy, spec, **kw):
    """Cell of a vehicle at offset (dx, dy) from the centre (row 0), or None."""
    p = K.place_on_grid([0, 0], [10.0, 10.0 + dx], [100.0, 100.0 + dy], [0], **spec, **kw)
    assert_same(p, R.place_on_grid([0, 0], [10.0, 10.0 + dx], [100.0, 100.0 + dy], [0], **spec, **kw))
    return int(p.cell[0]) if p.cell.size else None


def test_exact_cell_borders(path):
    # Power-of-two cells make every offset below exact: borders are unambiguous.
    spec = grid(5, 3, 2.0, 4.0)  # half_lon = 5, half_lat = 6
    # rows: [-5, -3) -> 0, [-3, -1) -> 1, [-1, 1) -> 2 (centre row), [1, 3) -> 3, [3, 5) -> 4; 5 is outside
    for dy, row in [(-5.0, 0), (-3.0, 1), (-1.0, 2), (1.0, 3), (3.0, 4), (4.75, 4), (-4.75, 0)]:
        assert placed_cell(0.0 if row != 2 else 4.0, dy, spec) == (1 if row != 2 else 2) * 5 + row, dy
    assert placed_cell(0.0, 5.0, spec) is None  # front border is exclusive
    assert placed_cell(0.0, -5.25, spec) is None
    # columns: [-6, -2) -> 0, [-2, 2) -> 1, [2, 6) -> 2
    for dx, col in [(-6.0, 0), (-2.0, 1), (2.0, 2), (5.5, 2), (-5.5, 0)]:
        assert placed_cell(dx, 3.0, spec) == col * 5 + 4, dx
    assert placed_cell(6.0, 3.0, spec) is None
    assert placed_cell(-6.25, 3.0, spec) is None
    # the centre cell: dy in [-1, 1), dx in [-2, 2) stays empty unless asked for
    assert placed_cell(0.0, 0.0, spec) is None
    assert placed_cell(1.5, -1.0, spec) is None
    assert placed_cell(1.5, -1.0, spec, exclude_centre_cell=False) == 1 * 5 + 2


def test_default_grid_borders_follow_the_formula(path):
    # PiP's 8 ft x 7 ft cells are not exact in binary: the documented formula, evaluated in float64, decides.
    half_lon, half_lat = 0.5 * PIP_LON * PIP_CELL_LON, 0.5 * PIP_LAT * PIP_CELL_LAT
    yc, xc = 100.0, 10.0
    for k in range(-13, 14):
        for eps in (-1e-9, 0.0, 1e-9):
            y_o = yc + k * PIP_CELL_LON + eps
            dy = y_o - yc
            row = math.floor((dy + half_lon) / PIP_CELL_LON)
            p = K.place_on_grid([0, 0], [xc, xc + 3.0], [yc, y_o], [0])
            want = 3 * PIP_LON + row if 0 <= row < PIP_LON else None
            assert (int(p.cell[0]) if p.cell.size else None) == want, (k, eps)
    for dx in (-half_lat, -half_lat + PIP_CELL_LAT, half_lat - 1e-12, half_lat, 2 * PIP_CELL_LAT, -2 * PIP_CELL_LAT):
        col = math.floor(((xc + dx - xc) + half_lat) / PIP_CELL_LAT)
        p = K.place_on_grid([0, 0], [xc, xc + dx], [yc, yc + 10.0], [0])
        row = math.floor((10.0 + half_lon) / PIP_CELL_LON)
        assert (int(p.cell[0]) if p.cell.size else None) == (col * PIP_LON + row if 0 <= col < PIP_LAT else None)
    # exactly at -half_lon: row 0 (rear border inclusive)
    p = K.place_on_grid([0, 0], [0.0, 3.0], [0.0, -half_lon], [0])
    assert p.cell.tolist() == [3 * PIP_LON + 0]


def test_same_position_ties_go_to_the_lower_row(path):
    # Rows 1, 2, 3 at one position, row 4 nearer in the same cell is preferred, the centre's duplicate is placed.
    frame = [0] * 6
    x = [0.0, 3.0, 3.0, 3.0, 2.5, 0.0]
    y = [0.0, 6.0, 6.0, 6.0, 5.8, 0.0]
    for kind in ("pip", "lane"):
        lane = [2, 3, 3, 3, 3, 2]
        u, v = both(frame, x, y, [0, 5], lane=lane, kind=kind, exclude_centre_cell=False)
        assert_same(u, v)
        # Per query: the centre's twin (row 5 or 0) in the centre cell, and row 4 for the cell of rows 1-4.
        assert u.query.tolist() == [0, 0, 1, 1]
        assert u.other.tolist()[1::2] == [4, 4]
        assert u.other.tolist()[0::2] == [5, 0]
        a, b = both(frame, x, y, [0], lane=lane, kind=kind, unique=False)
        assert_same(a, b)
        assert a.other.tolist() == [4, 1, 2, 3]  # one cell: by distance, then row
        assert len(set(a.cell.tolist())) == 1


def test_output_order_and_uniqueness(path):
    rng = np.random.default_rng(11)
    frame, x, y, lane = random_road(rng, 500, frames=3, length=200.0)
    centres = rng.integers(0, 500, 200)
    p = K.place_on_grid(frame, x, y, centres, lane=lane)
    key = p.query * 1000 + p.cell
    assert np.all(np.diff(key) > 0)  # sorted by query then cell, one row per cell
    assert np.all(frame[p.other] == frame[centres[p.query]])
    assert np.all(p.other != centres[p.query])
    assert not np.any(p.cell == 2 * PIP_LON + PIP_LON // 2)
    assert p.cell.min() >= 0 and p.cell.max() < PIP_LON * PIP_LAT


def test_lane_mode_columns_by_lane_id(path):
    # Centre in lane 3: lane 2 (left) -> column 0, lane 3 -> 1, lane 4 (right) -> 2, lanes 1 and 5 are outside.
    frame = [0] * 6
    lane = [3, 2, 3, 4, 1, 5]
    x = [5.55, 1.85, 5.0, 9.25, -2.0, 13.0]  # lateral positions do not matter in Lane mode
    y = [50.0, 52.0, 60.0, 45.0, 50.0, 50.0]
    p = K.place_on_grid(frame, x, y, [0], lane=lane, kind="lane")
    assert_same(p, R.place_on_grid(frame, x, y, [0], lane=lane, kind="lane"))
    rows = {o: math.floor(((y[o] - y[0]) + 0.5 * 13 * 4.572) / 4.572) for o in (1, 2, 3)}
    assert dict(zip(p.other.tolist(), p.cell.tolist())) == {
        1: 0 * 13 + rows[1],
        2: 1 * 13 + rows[2],
        3: 2 * 13 + rows[3],
    }


# --- properties ----------------------------------------------------------------------------------------------


offsets = st.floats(min_value=-40.0, max_value=40.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    dx=offsets,
    dy=offsets,
    xc=st.floats(-50, 50),
    yc=st.floats(-1000, 1000),
    n_lon=st.sampled_from([25, 13, 5, 1]),
    n_lat=st.sampled_from([5, 3, 1]),
    cell_lon=st.sampled_from([2.4384, 4.572, 1.0, 3.3]),
    cell_lat=st.sampled_from([2.1336, 3.7, 0.5]),
    limit=st.sampled_from(PATHS),
)
def test_property_offset_lands_in_formula_cell(dx, dy, xc, yc, n_lon, n_lat, cell_lon, cell_lat, limit):
    _core._grid_path(limit)
    try:
        x = np.array([xc, xc + dx])
        y = np.array([yc, yc + dy])
        p = K.place_on_grid(
            [1, 1], x, y, [0], n_lon=n_lon, n_lat=n_lat, cell_lon=cell_lon, cell_lat=cell_lat, exclude_centre_cell=False
        )
    finally:
        _core._grid_path("avx512")
    # Independently, in Python floats: the offsets as the kernel sees them, then the documented formula.
    rdy, rdx = float(y[1]) - float(y[0]), float(x[1]) - float(x[0])
    row = math.floor((rdy + 0.5 * n_lon * cell_lon) / cell_lon)
    col = math.floor((rdx + 0.5 * n_lat * cell_lat) / cell_lat)
    if 0 <= row < n_lon and 0 <= col < n_lat:
        assert p.query.tolist() == [0] and p.other.tolist() == [1]
        assert p.cell.tolist() == [col * n_lon + row]
    else:
        assert p.cell.size == 0


@settings(max_examples=100, deadline=None)
@given(dlane=st.integers(-3, 3), dy=offsets, lane_c=st.integers(-5, 5), limit=st.sampled_from(PATHS))
def test_property_lane_mode_left_lane_is_column_zero(dlane, dy, lane_c, limit):
    _core._grid_path(limit)
    try:
        p = K.place_on_grid(
            [0, 0],
            [0.0, 100.0],
            [10.0, 10.0 + dy],
            [0],
            lane=[lane_c, lane_c + dlane],
            kind="lane",
            exclude_centre_cell=False,
        )
    finally:
        _core._grid_path("avx512")
    row = math.floor(((10.0 + dy - 10.0) + 0.5 * 13 * 4.572) / 4.572)
    col = dlane + 1
    if 0 <= row < 13 and 0 <= col < 3:
        assert p.cell.tolist() == [col * 13 + row]
    else:
        assert p.cell.size == 0


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["pip", "lane"]), unique=st.booleans(), exclude=st.booleans()
)
def test_property_parity(seed, kind, unique, exclude):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 120))
    frame, x, y, lane = random_road(rng, n, frames=3, length=80.0)
    centres = rng.integers(0, n, 30)
    for limit in PATHS:
        _core._grid_path(limit)
        try:
            a = K.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, unique=unique, exclude_centre_cell=exclude)
        finally:
            _core._grid_path("avx512")
        assert_same(
            a, R.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, unique=unique, exclude_centre_cell=exclude)
        )


# --- contract ------------------------------------------------------------------------------------------------

GOOD = dict(
    frame=np.array([0, 0, 1]),
    x=np.array([0.0, 1.0, 2.0]),
    y=np.array([0.0, 5.0, 9.0]),
    centres=np.array([0, 2]),
    lane=np.array([1, 2, 1]),
)


def call(fn, **changes):
    kw = {**GOOD, **changes}
    return fn(kw.pop("frame"), kw.pop("x"), kw.pop("y"), kw.pop("centres"), **kw)


@pytest.mark.parametrize("fn", [K.place_on_grid, R.place_on_grid], ids=["kernel", "twin"])
@pytest.mark.parametrize(
    "changes, exc, words",
    [
        (dict(frame=np.array([0.0, 0.0, 1.0])), TypeError, "`frame`"),
        (dict(centres=np.array([0.0, 2.0])), TypeError, "`centres`"),
        (dict(lane=np.array([1.0, 2.0, 1.0])), TypeError, "`lane`"),
        (dict(x=np.array(["a", "b", "c"])), TypeError, "`x`"),
        (dict(x=np.array([0.0, 1.0])), ValueError, "`x`"),
        (dict(y=np.zeros((3, 1))), ValueError, "`y`"),
        (dict(frame=np.zeros((3, 1), dtype=np.int64)), ValueError, "`frame`"),
        (dict(lane=np.array([1, 2])), ValueError, "`lane`"),
        (dict(y=np.array([0.0, np.nan, 1.0])), ValueError, "`y`"),
        (dict(x=np.array([0.0, np.inf, 1.0])), ValueError, "`x`"),
        (dict(centres=np.array([0, 3])), ValueError, "`centres`"),
        (dict(centres=np.array([-1])), ValueError, "`centres`"),
        (dict(lane=None, kind="lane"), ValueError, "`lane`"),
        (dict(kind="cs-lstm"), ValueError, "`kind`"),
        (dict(n_lon=24), ValueError, "`n_lon`"),
        (dict(n_lat=4), ValueError, "`n_lat`"),
        (dict(n_lon=0), ValueError, "`n_lon`"),
        (dict(n_lat=-3), ValueError, "`n_lat`"),
        (dict(n_lon=2.5), TypeError, "`n_lon`"),
        (dict(cell_lon=0.0), ValueError, "`cell_lon`"),
        (dict(cell_lat=-1.0), ValueError, "`cell_lat`"),
        (dict(cell_lon=np.nan), ValueError, "`cell_lon`"),
        (dict(n_lon=99999, n_lat=99999), ValueError, "n_lon"),
        (dict(cell_lon=1e308), ValueError, "cell_lon"),
        (dict(unique=1), TypeError, "`unique`"),
        (dict(exclude_centre_cell="yes"), TypeError, "`exclude_centre_cell`"),
    ],
)
def test_contract_errors_name_the_argument(fn, changes, exc, words):
    with pytest.raises(exc, match=words.replace("(", r"\(")):
        call(fn, **changes)


def test_core_validates_on_its_own():
    # The C++ entry points check (std::invalid_argument -> ValueError), once, for the wrapper, the NumPy twin
    # (check_grid) and callers that skip both.
    f, x, y, lane, c = GOOD["frame"], GOOD["x"], GOOD["y"], GOOD["lane"], GOOD["centres"]
    args = dict(
        n_lon=25,
        n_lat=5,
        cell_lon=2.4384,
        cell_lat=2.1336,
        mode=_core.GridMode.Position,
        exclude_centre_cell=True,
        unique=True,
    )
    cases = [
        ((f, x[:2], y, lane, c), {}, "`x` has 2 entries; expected 3"),
        ((f, x, y[:1], lane, c), {}, "`y` has 1 entries; expected 3"),
        ((f, x, np.array([0.0, np.nan, 1.0]), lane, c), {}, "`y` has a non-finite value"),
        ((f, x, y, lane, np.array([5])), {}, "`centres` holds 5"),
        ((f, x, y, np.zeros(0, np.int64), c), dict(mode=_core.GridMode.Lane), "`lane` has 0 entries; expected 3"),
        ((f, x, y, lane, c), dict(n_lon=4), "`n_lon` must be a positive odd"),
        ((f, x, y, lane, c), dict(n_lat=0), "`n_lat` must be a positive odd"),
        ((f, x, y, lane, c), dict(cell_lat=0.0), "`cell_lat` must be a positive"),
    ]
    for pos, over, msg in cases:
        for fn in (_core.place_on_grid, _core.check_grid):
            with pytest.raises(ValueError, match=msg):
                fn(*pos, spec=_core.GridSpec(**{**args, **over}))
    r = _core.place_on_grid(f, x, y, lane, c, spec=_core.GridSpec(**args))
    assert isinstance(r, _core.GridPlacement) and r.query.dtype == np.int64 and "entries=" in repr(r)
    assert "GridSpec(n_lon=25, n_lat=5" in repr(_core.GridSpec(**args))
    with pytest.raises(TypeError):  # every field is required: the grid is the caller's (the spec's)
        _core.GridSpec(n_lon=25)


def test_grid_kinds_come_from_the_spec():
    from pip_native.spec import SPEC

    for kind in ("pip", "lane"):
        g = SPEC.grid(kind)
        assert K.GRID_KINDS[kind] == (g.n_lon, g.n_lat, g.cell_lon, g.cell_lat)


def test_lane_is_optional_and_ignored_in_position_mode():
    a = call(K.place_on_grid, lane=None)
    b = call(K.place_on_grid, lane=np.array([7, -3, 100]))
    assert_same(a, b)


def test_accepts_lists_and_other_integer_widths():
    a = K.place_on_grid([0, 0, 0], [0, 1, 2], [0.0, 3.0, -3.0], [0, 1])
    b = K.place_on_grid(
        np.array([0, 0, 0], np.int32), np.array([0, 1, 2], np.float32), [0.0, 3.0, -3.0], np.array([0, 1], np.uint8)
    )
    assert_same(a, b)
    assert a.query.size > 0


# --- evaluation paths ----------------------------------------------------------------------------------------


def test_grid_path_hook_reports_and_refuses():
    best = _core._grid_path("avx512")
    assert best in PATHS
    assert _core._grid_path("portable") == "portable"
    assert _core._grid_simd(True) == (best != "portable")
    assert _core._grid_path() == best
    assert _core._grid_simd(False) is False and _core._grid_path() == "portable"
    _core._grid_path("avx512")
    with pytest.raises(ValueError, match="`limit` must be"):
        _core._grid_path("sse9")
    assert _core._grid_path() == best


@pytest.mark.parametrize("kind", ["pip", "lane"])
@pytest.mark.parametrize("unique", [True, False])
def test_paths_agree_on_crowds_and_sparse_frames(path, kind, unique):
    # Frames from 1 to a few hundred rows: windows of one slot up to many blocks, 0 to dozens of candidates per
    # query (beyond the 8 the SIMD paths order in a register), shared cells, rows on cell borders.
    rng = np.random.default_rng(7)
    parts = [
        random_road(rng, n, frames=1, length=length) for n, length in ((1, 10.0), (3, 5.0), (40, 60.0), (400, 90.0))
    ]
    frame = np.concatenate([p[0] + k for k, p in enumerate(parts)])
    x, y, lane = (np.concatenate([p[i] for p in parts]) for i in (1, 2, 3))
    centres = rng.integers(0, frame.shape[0], 300)
    got = K.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, unique=unique)
    assert_same(got, R.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, unique=unique))
    assert np.bincount(got.query).max() > 8


# --- writing into the caller's arrays (out=) ----------------------------------------------------------------


def _buffers(n, fill=-7):
    return K.GridPlacement(*(np.full(n, fill, np.int64) for _ in range(3)))


@pytest.mark.parametrize("kind", ["pip", "lane"])
@pytest.mark.parametrize("unique", [True, False])
def test_out_reuses_the_callers_arrays_while_the_result_fits(path, kind, unique):
    # Crowded frames (more than 8 candidates a query, shared cells: every writer of the kernel) and sparse ones.
    rng = np.random.default_rng([3, len(kind), unique])
    parts = [random_road(rng, n, frames=1, length=length) for n, length in ((2, 10.0), (60, 60.0), (400, 90.0))]
    frame = np.concatenate([p[0] + k for k, p in enumerate(parts)])
    x, y, lane = (np.concatenate([p[i] for p in parts]) for i in (1, 2, 3))
    centres = rng.integers(0, frame.shape[0], 500)
    want = R.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, unique=unique)
    k = want.query.size
    assert k > 100
    for capacity in (0, 1, 17, k // 2, k - 1, k, k + 1, k + 16, 3 * k):
        out = _buffers(capacity)
        got = K.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, unique=unique, out=out)
        assert_same(got, want)
        fits = capacity >= k
        for name, a, b in zip(got._fields, got, out):
            assert np.shares_memory(a, b) == fits, (capacity, name)
        if fits:
            # the result is the first K entries; the entries past it are the kernel's working space or untouched
            assert all(a.base is b or a.base is b.base for a, b in zip(got, out))
    # the result of an earlier call reused: the same arrays, overwritten with the same result
    first = K.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, unique=unique)
    again = K.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, unique=unique, out=first)
    assert_same(again, want)
    assert np.shares_memory(again.query, first.query)
    # no centres: an empty view
    none = K.place_on_grid(frame, x, y, np.zeros(0, np.int64), lane=lane, kind=kind, out=_buffers(4))
    assert none.query.size == 0 and none.query.dtype == np.int64


@pytest.mark.parametrize("kind", ["pip", "lane"])
def test_out_holds_a_small_result_that_fits_even_where_a_query_reserves_more(path, kind):
    # The SIMD paths reserve room for 16 (AVX2, AVX-512) or 8 more entries before each query: with a capacity
    # below that the first query already goes to arrays of the kernel's own, and a result that fits after all is
    # copied back into the caller's arrays (it was returned in arrays of its own before).
    rng = np.random.default_rng(12)
    frame, x, y, lane = random_road(rng, 6, frames=1, length=12.0)
    centres = np.array([0, 3])
    want = R.place_on_grid(frame, x, y, centres, lane=lane, kind=kind)
    k = want.query.size
    assert 0 < k < 16
    for capacity in range(k, k + 17):
        out = _buffers(capacity)
        got = K.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, out=out)
        assert_same(got, want)
        assert all(np.shares_memory(a, b) for a, b in zip(got, out)), capacity
    assert not np.shares_memory(
        K.place_on_grid(frame, x, y, centres, lane=lane, kind=kind, out=_buffers(k - 1)).query, out.query
    )


def test_out_is_checked_before_anything_is_written():
    frame, x, y = np.array([0, 0]), np.array([0.0, 1.0]), np.array([0.0, 3.0])
    centres = np.array([0, 1], np.int64)
    good = _buffers(8)
    bad = [
        ([1, 2, 3], TypeError, "`out` must be a GridPlacement"),
        ((good.query, good.other), TypeError, "`out` must be a GridPlacement"),
        (good._replace(cell=[0] * 8), TypeError, "`out.cell` must be a NumPy array"),
        (good._replace(other=np.zeros(8, np.int32)), TypeError, "`out.other` must be a 1-D int64 array; got 1-D int32"),
        (good._replace(query=np.zeros((2, 4), np.int64)), TypeError, "`out.query` must be a 1-D int64"),
        (good._replace(cell=np.zeros(16, np.int64)[::2]), ValueError, "`out.cell` must be C-contiguous"),
        (good._replace(cell=np.zeros(8, np.int64)), None, None),
        (good._replace(other=np.zeros(5, np.int64)), ValueError, r"one length; got \[8, 5, 8\]"),
        (K.GridPlacement(good.query, good.query, good.cell), ValueError, "arrays `query` and `other` overlap"),
        (K.GridPlacement(*np.zeros((3, 8), np.int64)[[0, 1, 1]]), None, None),  # copies: apart
        (
            K.GridPlacement(np.zeros(2, np.int64), np.zeros(2, np.int64), centres),
            ValueError,
            "array `cell` shares memory with the input `centres`",
        ),
        (_buffers(2)._replace(other=frame.astype(np.int64)), None, None),  # a copy of frame, not frame itself
    ]
    read_only = np.zeros(8, np.int64)
    read_only.flags.writeable = False
    bad.append((good._replace(other=read_only), ValueError, "`out.other` must be C-contiguous and writeable"))
    halves = np.zeros(16, np.int64)
    bad.append((K.GridPlacement(halves[:8], halves[4:12], good.cell), ValueError, "arrays `query` and `other` overlap"))
    for out, exc, words in bad:
        before = [np.array(a, copy=True) for a in out] if isinstance(out, tuple) else None
        if exc is None:
            got = K.place_on_grid(frame, x, y, centres, out=out)
            assert_same(got, R.place_on_grid(frame, x, y, centres))
            continue
        with pytest.raises(exc, match=words):
            K.place_on_grid(frame, x, y, centres, out=out)
        if before is not None:
            for a, b in zip(out, before):
                if isinstance(a, np.ndarray):
                    np.testing.assert_array_equal(a, b)
    frame64 = np.array([0, 0], np.int64)
    with pytest.raises(ValueError, match="array `other` shares memory with the input `frame`"):
        K.place_on_grid(frame64, x, y, centres, out=_buffers(2)._replace(other=frame64))


def test_core_refuses_output_arrays_of_different_lengths():
    spec = _core.GridSpec(
        n_lon=PIP_LON,
        n_lat=PIP_LAT,
        cell_lon=PIP_CELL_LON,
        cell_lat=PIP_CELL_LAT,
        mode=_core.GridMode.Position,
        exclude_centre_cell=True,
        unique=True,
    )
    args = (np.array([0, 0]), np.array([0.0, 1.0]), np.array([0.0, 3.0]), np.zeros(0, np.int64), np.array([0, 1]))
    with pytest.raises(ValueError, match="the output arrays must have the same length; got 4, 3, 4"):
        _core.place_on_grid_into(*args, spec, np.zeros(4, np.int64), np.zeros(3, np.int64), np.zeros(4, np.int64))
    same = np.zeros(4, np.int64)
    with pytest.raises(ValueError, match="the output arrays `query` and `cell` overlap"):
        _core.place_on_grid_into(*args, spec, same, np.zeros(4, np.int64), same)
    with pytest.raises(ValueError, match="the output array `other` shares memory with the input `centres`"):
        _core.place_on_grid_into(*args, spec, np.zeros(2, np.int64), args[4], np.zeros(2, np.int64))
    k, grown = _core.place_on_grid_into(*args, spec, *(np.zeros(0, np.int64) for _ in range(3)))
    assert k == 2 and grown.query.tolist() == [0, 1] and grown.other.tolist() == [1, 0]
