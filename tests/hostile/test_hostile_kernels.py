"""Issue #12, class 3: no argument crashes the interpreter.

Every kernel of :mod:`pip_native.kernels` (and its NumPy twin), and every raw function of :mod:`pip_native._core`,
is called with extreme integers (0, +-1, 2**31, 2**63 - 1, -2**63, ...), extreme floats (subnormals, +-1e300, inf,
nan) and degenerate arrays (empty, one element, wrong dimensions, non-contiguous, wrong dtype, huge declared
dimensions, extreme entries). The property: a result of the documented shape, or one of ValueError, TypeError,
OverflowError, MemoryError. Every example runs in this process: a segfault or a sanitizer report kills pytest and so
fails the test (tools/sanitize.sh runs this file under ASan + UBSan).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pip_native import _core, kernels, reference
from pip_native.kernels import LatticeOptions

ALLOWED = (ValueError, TypeError, OverflowError, MemoryError)
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)

# 6 * WRAP_DIMS = 2 (mod 2**64): a `dims` whose product with 6 knots (or 6 eval times) wraps to a small number.
WRAP_DIMS = (2**64 + 2) // 6
INTS = [
    0,
    1,
    -1,
    2,
    3,
    7,
    2**31 - 1,
    2**31,
    -(2**31),
    2**32,
    2**62,
    2**63 - 1,
    -(2**63),
    -(2**63) + 1,
    WRAP_DIMS,
    -WRAP_DIMS,
    2**64,
    -(2**64),
]
FLOATS = [
    0.0,
    -0.0,
    5e-324,
    -5e-324,
    2.2250738585072014e-308,
    1e-300,
    1e300,
    -1e300,
    1.7976931348623157e308,
    -1.7976931348623157e308,
    float("inf"),
    float("-inf"),
    float("nan"),
    0.5,
    -0.5,
    1e16,
]
ODD = [None, True, "3", b"3", 1 + 2j, [1, 2], object()]

ints = st.sampled_from(INTS)
floats = st.sampled_from(FLOATS)
scalars = st.one_of(ints, floats, st.sampled_from(ODD))


# ------------------------------------------------------------------------------------------------ hostile arrays
def _huge(base: np.ndarray) -> np.ndarray:
    """A read-only view with a huge declared first dimension and no memory behind it (stride 0)."""
    row = base.reshape(-1)[:1] if base.size else np.zeros(1, dtype=base.dtype)
    shape = (2**40,) + tuple(base.shape[1:]) if base.ndim else (2**40,)
    return np.broadcast_to(row.reshape((1,) * len(shape)), shape)


def hostile_arrays(base: np.ndarray):
    """Variants of a valid array: degenerate shapes, layouts, dtypes and entries."""
    base = np.asarray(base)
    kinds = [
        st.just(base[:0]),
        st.just(base.reshape(-1)[:1]),
        st.just(base.reshape(-1)),
        st.just(base[..., None]),
        st.just(np.asarray(base.reshape(-1)[0] if base.size else 0)),
        st.just(np.repeat(base, 2, axis=0)[::2]),  # non-contiguous, same shape
        st.just(np.asfortranarray(base)),
        st.just(base.astype(np.float32)),
        st.just(base.astype(np.float64)),
        st.just(base.astype(np.int32)),
        st.just(base.astype(bool)),
        st.just(base.astype(np.complex128)),
        st.just(base.astype(object)),
        st.just(base.astype(str)),
        st.just(_huge(base)),
        st.just(np.zeros((0,) * max(base.ndim, 1), dtype=base.dtype)),
        st.just(np.zeros((2**40, 0), dtype=base.dtype)),
        st.just(np.zeros((0, 2**40), dtype=base.dtype)),
    ]
    if base.size:
        vals = FLOATS if base.dtype.kind == "f" else [v for v in INTS if -(2**63) <= v < 2**63]

        def poke(args):
            value, where = args
            a = base.copy()
            a.reshape(-1)[where % a.size] = value
            return a

        kinds.append(st.tuples(st.sampled_from(vals), st.integers(0, 10**6)).map(poke))
        kinds.append(st.sampled_from(vals).map(lambda v: np.full_like(base, v)))
    return st.one_of(kinds)


def mutated(valid: dict, scalar_names=(), array_names=()):
    """Strategy of argument dicts: the valid ones with one to three arguments replaced by hostile values."""
    options = []
    for name in scalar_names:
        options.append(st.tuples(st.just(name), scalars))
    for name in array_names:
        options.append(st.tuples(st.just(name), st.one_of(hostile_arrays(valid[name]), scalars)))

    def apply(changes):
        args = dict(valid)
        args.update(dict(changes))
        return args

    return st.lists(st.one_of(options), min_size=1, max_size=3).map(apply)


def call(f, args):
    """The call's result, or None when it raised one of the allowed kinds (any other exception fails)."""
    try:
        return f(**args)
    except ALLOWED:
        return None


# ------------------------------------------------------------------------------------------- valid arguments
def _table():
    track = np.array([0, 0, 0, 0, 1, 1, 1], dtype=np.int64)
    frame = np.array([3, 4, 5, 6, 10, 11, 12], dtype=np.int64)
    lane = np.array([1, 1, 2, 2, 3, 3, 3], dtype=np.int64)
    lon = np.array([0.0, 1.0, 2.0, 3.0, 5.0, 5.5, 6.0])
    return track, frame, lane, lon


TRACK, FRAME, LANE, LON = _table()
N = TRACK.size

RESAMPLE = dict(
    vehicle=np.array([1, 1, 1, 2, 2], dtype=np.int64),
    time=np.array([0.0, 0.2, 0.4, 0.1, 0.3]),
    values=np.arange(10.0).reshape(5, 2),
    discrete=np.arange(5, dtype=np.int64).reshape(5, 1),
    dt=0.2,
    max_gap=0.5,
)
EXTENT = dict(track=TRACK, frame=FRAME)
INDEX = dict(track=TRACK, frame=FRAME, history=1, future=1, stride=1)
LABELS = dict(
    track=TRACK,
    frame=FRAME,
    lane=LANE,
    lon=LON,
    rows=np.array([0, 2, 5], dtype=np.int64),
    lateral_window=2,
    history=1,
    future=1,
    brake_ratio=0.8,
)
KNOTS = np.arange(6.0)
EVAL = np.linspace(0.2, 5.0, 4)
MATRIX = dict(knot_times=KNOTS, eval_times=EVAL, derivative=0)
FIT = dict(knot_times=KNOTS, waypoints=np.arange(24.0).reshape(2, 6, 2), eval_times=EVAL, derivative=1)
BVP5 = dict(
    start=np.array([[0.0, 1.0, 0.5], [1.0, 0.0, 0.0]]),
    end=np.array([[3.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    duration=np.array([2.0, 3.0]),
)
BVP4 = dict(start=BVP5["start"], end=np.array([[3.0, 0.0], [0.0, 1.0]]), duration=np.array([2.0, 3.0]))
EVALP = dict(coeffs=np.arange(10.0).reshape(2, 5), times=EVAL, derivative=0, duration=np.array([1.0, 2.0]))
POSES_A = np.stack([np.stack([np.linspace(0, 10, 3), np.zeros(3), np.zeros(3)], axis=-1)] * 2)  # (2, 3, 3)
POSES_B = POSES_A[:1] + np.array([5.0, 0.5, 0.3])  # (1, 3, 3)
COLLIDE = dict(
    a_poses=POSES_A,
    a_size=np.array([4.0, 2.0]),
    b_poses=POSES_B,
    b_size=np.array([[4.0, 2.0]]),
    b_inflate=np.full((1, 3), 0.2),
)
RISK = dict(
    a_poses=POSES_A,
    a_size=np.array([4.0, 2.0]),
    b_poses=POSES_B,
    b_size=np.array([[4.0, 2.0]]),
    b_cov=np.tile([0.5, 1.5, 0.1], (1, 3, 1)),
)
GRID = dict(
    frame=FRAME,
    x=np.array([0.0, 1.0, -3.0, 2.0, 0.0, 0.5, 9.0]),
    y=LON * 3,
    centres=np.array([0, 3, 6]),
    lane=LANE,
    kind="pip",
    n_lon=None,
    n_lat=None,
    cell_lon=None,
    cell_lat=None,
    exclude_centre_cell=True,
    unique=True,
)
LATTICE = dict(
    state=np.array([[0.0, 0.0, 0.0, 0.0, 20.0, 0.0], [3.7, 0.1, 0.0, 5.0, 10.0, 0.5]]),
    lanes=np.array([0.0, 3.7, 7.4]),
    current_lane=None,
    road_bounds=(-1.85, 9.25),
    options=None,
)
LATTICE_SMALL = LatticeOptions(
    lane_offsets=(-1, 0, 1),
    lateral_durations=(3.0, 5.0),
    speed_offsets=(-2.0, 0.0, 2.0),
    longitudinal_durations=(3.0,),
    steps=5,
)


# --------------------------------------------------------------------------- documented shapes of the results
def check_resampled(r, args):
    m = r.track.shape[0]
    assert r.vehicle.shape == r.frame.shape == (m,)
    assert r.values.shape[0] == r.discrete.shape[0] == m


def check_extent(r, args):
    n = np.asarray(args["track"]).shape[0]
    assert r.before.shape == r.after.shape == (n,)


def check_index(r, args):
    n = np.asarray(args["track"]).shape[0]
    assert r.ndim == 1 and r.dtype == np.int64 and np.all((r >= 0) & (r < n))


def check_labels(r, args):
    s = np.asarray(args["rows"]).shape[0]
    assert r.lateral.shape == r.longitudinal.shape == (s,)
    assert set(np.unique(r.lateral)) <= {0, 1, 2} and set(np.unique(r.longitudinal)) <= {0, 1}


def check_matrix(r, args):
    assert r.shape == (np.asarray(args["eval_times"]).shape[0], np.asarray(args["knot_times"]).shape[0])


def check_fit(r, args):
    w = np.asarray(args["waypoints"])
    t = np.asarray(args["eval_times"]).shape[0]
    assert r.shape == ((w.shape[0], t) if w.ndim == 2 else (w.shape[0], t, w.shape[2]))


def check_bvp(cols):
    def check(r, args):
        assert r.shape == (np.asarray(args["start"]).shape[0], cols)

    return check


def check_poly(r, args):
    assert r.shape == (np.asarray(args["coeffs"]).shape[0], np.asarray(args["times"]).shape[0])


def check_collision(r, args):
    b = np.asarray(args["b_poses"])
    m = b.shape[1] if b.ndim == 4 else b.shape[0]
    assert r.shape == (np.asarray(args["a_poses"]).shape[0], m) and r.dtype == np.int64


def check_probability(r, args):
    b = np.asarray(args["b_poses"])
    m = b.shape[1] if b.ndim == 4 else b.shape[0]
    a = np.asarray(args["a_poses"])
    assert r.shape == (a.shape[0], m, a.shape[1]) and r.dtype == np.float64
    assert np.all((r >= 0) & (r <= 1))


def check_grid(r, args):
    q = np.asarray(args["centres"]).shape[0]
    assert r.query.shape == r.other.shape == r.cell.shape
    assert np.all((r.query >= 0) & (r.query < max(q, 1)))


def check_lattice(r, args):
    n, t = r.heading.shape
    assert r.position.shape == r.velocity.shape == r.acceleration.shape == r.jerk.shape == (n, t, 2)
    assert r.times.shape == (t,) and r.state.shape == (n,)


# name, valid args, scalar names, array names, shape check
KERNELS = [
    ("resample_tracks", RESAMPLE, ("dt", "max_gap"), ("vehicle", "time", "values", "discrete"), check_resampled),
    ("track_extent", EXTENT, (), ("track", "frame"), check_extent),
    ("sample_index", INDEX, ("history", "future", "stride"), ("track", "frame"), check_index),
    (
        "maneuver_labels",
        LABELS,
        ("lateral_window", "history", "future", "brake_ratio"),
        ("track", "frame", "lane", "lon", "rows"),
        check_labels,
    ),
    ("quintic_fit_matrix", MATRIX, ("derivative",), ("knot_times", "eval_times"), check_matrix),
    ("quintic_fit", FIT, ("derivative",), ("knot_times", "waypoints", "eval_times"), check_fit),
    ("quintic_bvp", BVP5, (), ("start", "end", "duration"), check_bvp(6)),
    ("quartic_bvp", BVP4, (), ("start", "end", "duration"), check_bvp(5)),
    ("poly_eval", EVALP, ("derivative",), ("coeffs", "times", "duration"), check_poly),
    ("first_collision", COLLIDE, (), ("a_poses", "a_size", "b_poses", "b_size", "b_inflate"), check_collision),
    ("collision_probability", RISK, (), ("a_poses", "a_size", "b_poses", "b_size", "b_cov"), check_probability),
    (
        "place_on_grid",
        GRID,
        ("n_lon", "n_lat", "cell_lon", "cell_lat", "exclude_centre_cell", "unique", "kind"),
        ("frame", "x", "y", "centres", "lane"),
        check_grid,
    ),
    ("plan_lattice", LATTICE, ("current_lane",), ("state", "lanes", "road_bounds"), check_lattice),
]


def test_every_kernel_is_fuzzed():
    assert {k[0] for k in KERNELS} == set(kernels.__all__) - {
        "Resampled",
        "TrackExtent",
        "Labels",
        "LATERAL",
        "LONGITUDINAL",
        "GRID_KINDS",
        "GridPlacement",
        "LATTICE_REASONS",
        "Lattice",
        "LatticeOptions",
    }


# ------------------------------------------------------------------------------------ regressions (segfaults)
def test_sample_index_history_near_int64_max_does_not_wrap(impl):
    """history = 2**63 - 1 wrapped `start + history` and read far outside the table (a segfault)."""
    for history, future in ((2**63 - 1, 0), (0, 2**63 - 1), (2**63 - 1, 2**63 - 1), (2**62, 2**62)):
        assert impl.sample_index(TRACK, FRAME, history=history, future=future).shape == (0,)
    np.testing.assert_array_equal(impl.sample_index(TRACK, FRAME, history=3, future=0), [3])


def test_sample_index_history_beyond_int64_is_refused():
    with pytest.raises(ValueError, match="`history` must be within int64"):
        kernels.sample_index(TRACK, FRAME, history=2**63)


def test_raw_sample_index_history_near_int64_max():
    assert _core.sample_index(TRACK, FRAME, 2**63 - 1, 25, 1).shape == (0,)
    assert _core.sample_index(TRACK, FRAME, 1, 2**63 - 1, 2**63 - 1).shape == (0,)


def test_quintic_fit_into_wrapping_dims_is_refused():
    """6 knots x dims wrapped to 2 columns: the kernel then wrote 6 x dims values into a (B, 2) buffer."""
    assert (6 * WRAP_DIMS) % 2**64 == 2
    waypoints = np.ones((3, 2))
    out = np.empty((3, 2))
    with pytest.raises(OverflowError, match="dims"):
        _core.quintic_fit_into(KNOTS, waypoints, WRAP_DIMS, np.arange(6.0), 0, out)


def test_quintic_fit_into_refuses_aliasing_out():
    buf = np.zeros((2, 12))
    with pytest.raises(ValueError, match="shares memory"):
        _core.quintic_fit_into(KNOTS, buf, 2, np.arange(6.0), 0, buf)


def test_frame_at_int64_max_does_not_wrap(impl):
    frame = np.array([2**63 - 2, 2**63 - 1, -(2**63)], dtype=np.int64)
    track = np.zeros(3, dtype=np.int64)
    with pytest.raises(ValueError, match="does not follow"):
        impl.track_extent(track, frame)


def test_resample_time_far_from_the_grid_is_refused(impl):
    with pytest.raises(ValueError, match="2\\^53"):
        impl.resample_tracks([1, 1], [0.0, 1e300], [[0.0], [1.0]], max_gap=1e301)
    with pytest.raises(ValueError, match="2\\^53"):
        impl.resample_tracks([1, 1], [0.0, 0.2], [[0.0], [1.0]], dt=5e-324)
    with pytest.raises(ValueError, match="2\\^53"):
        _core.resample_tracks(np.array([1]), np.array([1e300]), np.zeros((1, 1)), np.zeros((1, 0), np.int64), 0.2, 0.5)


def test_resample_output_larger_than_memory_is_refused(impl):
    with pytest.raises(MemoryError, match="resampled rows"):
        impl.resample_tracks([1, 1], [0.0, 1e15], [[0.0], [1.0]], max_gap=1e16)


def test_lattice_steps_and_products(impl):
    for steps in (2**62, 2**63 - 1):
        with pytest.raises((MemoryError, OverflowError, ValueError)):
            impl.plan_lattice(
                LATTICE["state"], LATTICE["lanes"], options=dataclasses.replace(LATTICE_SMALL, steps=steps)
            )
    with pytest.raises(ValueError, match="overflows"):
        impl.plan_lattice(
            LATTICE["state"], LATTICE["lanes"], options=dataclasses.replace(LATTICE_SMALL, dt=1e300, steps=10**10)
        )
    # lane offsets at the ends of int64: no wrapped sum reaches a lane
    r = impl.plan_lattice(
        LATTICE["state"],
        LATTICE["lanes"],
        current_lane=2,
        options=dataclasses.replace(LATTICE_SMALL, lane_offsets=(2**63 - 1, -(2**63), 0)),
    )
    assert set(r.lane_offset.tolist()) <= {0}
    with pytest.raises(ValueError, match="profile of `states` row 0 overflows"):
        impl.plan_lattice(
            np.array([0.0, 1.7e308, 1.7e308, 0.0, 20.0, 0.0]),
            [0.0, 3.7],
            current_lane=0,
            road_bounds=(-1e308, 1e308),
            options=LATTICE_SMALL,
        )


def test_grid_extreme_cells_and_positions(impl):
    with pytest.raises(ValueError, match="too small"):
        impl.place_on_grid(FRAME, GRID["x"], GRID["y"], [0], cell_lon=5e-324)
    # positions spanning more than a double: the bucket sort must not convert NaN to an integer
    y = np.array([-1.7e308, 1.7e308, 0.0, 5.0])
    r = impl.place_on_grid(np.zeros(4, np.int64), np.zeros(4), y, [2, 3])
    np.testing.assert_array_equal(r.other, [3, 2])


def test_collision_huge_declared_plans(impl):
    with pytest.raises(MemoryError, match="P x M"):
        impl.first_collision(np.zeros((2**40, 0, 3)), [4.0, 2.0], np.zeros((1000, 0, 3)), np.ones((1000, 2)))


# ---------------------------------------------------------------------------------- the fuzz over the wrappers
@pytest.mark.parametrize("name,valid,scalar_names,array_names,check", KERNELS, ids=[k[0] for k in KERNELS])
def test_fuzz_kernel(impl, name, valid, scalar_names, array_names, check):
    f = getattr(impl, name)
    assert check(f(**valid), valid) is None  # the baseline is valid

    @FUZZ
    @given(args=mutated(valid, scalar_names, array_names))
    def run(args):
        r = call(f, args)
        if r is not None:
            check(r, args)

    run()


def _outcome(f, args):
    try:
        f(**args)
    except ALLOWED as exc:
        return type(exc)
    return None


@pytest.mark.parametrize("name,valid,scalar_names,array_names,check", KERNELS, ids=[k[0] for k in KERNELS])
def test_fuzz_twins_agree(name, valid, scalar_names, array_names, check):
    """The C++ kernel and its NumPy twin accept the same input, and refuse the same input with the same kind of
    error."""

    @settings(FUZZ, max_examples=40)
    @given(args=mutated(valid, scalar_names, array_names))
    def run(args):
        assert _outcome(getattr(kernels, name), args) == _outcome(getattr(reference, name), args), args

    run()


LATTICE_FIELDS = [f.name for f in dataclasses.fields(LatticeOptions)]


@pytest.mark.parametrize("twins", [False, True], ids=["each", "twins-agree"])
def test_fuzz_lattice_options(impl, twins):
    def value(field):
        default = getattr(LATTICE_SMALL, field)
        if isinstance(default, tuple):
            return st.one_of(
                scalars,
                st.lists(st.one_of(ints, floats), max_size=3).map(tuple),
                st.just(()),
                st.just(np.array(default)),
            )
        return scalars

    options = st.lists(
        st.sampled_from(LATTICE_FIELDS).flatmap(lambda f: st.tuples(st.just(f), value(f))), min_size=1, max_size=3
    ).map(lambda ch: dataclasses.replace(LATTICE_SMALL, **dict(ch)))

    @FUZZ
    @given(o=options)
    def run(o):
        args = dict(LATTICE, options=o)
        if twins:
            assert _outcome(kernels.plan_lattice, args) == _outcome(reference.plan_lattice, args), o
        else:
            r = call(impl.plan_lattice, args)
            if r is not None:
                check_lattice(r, args)

    run()


# ------------------------------------------------------------------------------- the fuzz over raw _core calls
def _raw_valid():
    fit_w = FIT["waypoints"].reshape(2, 12)
    a = COLLIDE["a_poses"].reshape(2, 9)
    b = COLLIDE["b_poses"].reshape(1, 9)
    opts = LATTICE_SMALL
    return {
        "resample_tracks": (
            dict(
                vehicle=RESAMPLE["vehicle"],
                time=RESAMPLE["time"],
                values=RESAMPLE["values"],
                discrete=RESAMPLE["discrete"],
                dt=0.2,
                max_gap=0.5,
            ),
            ("dt", "max_gap"),
        ),
        "track_extent": (dict(track=TRACK, frame=FRAME), ()),
        "sample_index": (
            dict(track=TRACK, frame=FRAME, history=1, future=1, stride=1),
            ("history", "future", "stride"),
        ),
        "maneuver_labels": (dict(LABELS), ("lateral_window", "history", "future", "brake_ratio")),
        "quintic_fit_matrix": (dict(MATRIX), ("derivative",)),
        "quintic_fit_into": (
            dict(knot_times=KNOTS, waypoints=fit_w, dims=2, eval_times=EVAL, derivative=0, out=np.empty((2, 8))),
            ("dims", "derivative"),
        ),
        "quintic_bvp": (dict(BVP5), ()),
        "quartic_bvp": (dict(BVP4), ()),
        "poly_eval": (dict(EVALP), ("derivative",)),
        "first_collision": (
            dict(
                a_poses=a,
                a_size=np.array([[4.0, 2.0]]),
                b_poses=b,
                b_size=np.array([[4.0, 2.0]]),
                b_inflate=np.full((1, 3), 0.2),
                steps=3,
                per_plan=False,
            ),
            ("steps", "per_plan"),
        ),
        "collision_probability": (
            dict(
                a_poses=a,
                a_size=np.array([[4.0, 2.0]]),
                b_poses=b,
                b_size=np.array([[4.0, 2.0]]),
                b_cov=np.tile([0.5, 1.5, 0.1], (1, 3)),
                steps=3,
                per_plan=False,
            ),
            ("steps", "per_plan"),
        ),
        "place_on_grid": (
            dict(frame=FRAME, x=GRID["x"], y=GRID["y"], lane=LANE, centres=np.array([0, 3, 6]), **GRID_SPEC),
            tuple(GRID_SPEC),
        ),
        "check_grid": (
            dict(frame=FRAME, x=GRID["x"], y=GRID["y"], lane=LANE, centres=np.array([0, 3, 6]), **GRID_SPEC),
            tuple(GRID_SPEC),
        ),
        "place_on_grid_into": (
            dict(
                frame=FRAME,
                x=GRID["x"],
                y=GRID["y"],
                lane=LANE,
                centres=np.array([0, 3, 6]),
                query=np.zeros(40, np.int64),
                other=np.zeros(40, np.int64),
                cell=np.zeros(40, np.int64),
                **GRID_SPEC,
            ),
            tuple(GRID_SPEC),
        ),
        "plan_lattice": (
            dict(
                state=LATTICE["state"],
                current_lane=np.array([0, 1]),
                lanes=LATTICE["lanes"],
                road_left=-1.85,
                road_right=9.25,
                **_lattice_options(opts),
            ),
            ("road_left", "road_right") + tuple(_lattice_options(opts)),
        ),
        "check_lattice": (
            dict(
                state=LATTICE["state"],
                current_lane=np.array([0, 1]),
                lanes=LATTICE["lanes"],
                road_left=-1.85,
                road_right=9.25,
                **_lattice_options(opts),
            ),
            ("road_left", "road_right") + tuple(_lattice_options(opts)),
        ),
    }


#: The grid's fields, valid: the raw fuzz builds a _core.GridSpec from them (hostile ones included) and calls.
GRID_SPEC = dict(n_lon=25, n_lat=5, cell_lon=2.4, cell_lat=2.1, mode="Position", exclude_centre_cell=True, unique=True)


def _lattice_options(o: LatticeOptions) -> dict:
    """The fields of _core.LatticeOptions (lists as Python lists), valid."""
    return {
        f.name: list(getattr(o, f.name)) if isinstance(getattr(o, f.name), tuple) else getattr(o, f.name)
        for f in dataclasses.fields(o)
    }


def _with_struct(f, struct, fields):
    """f called with the struct built from its fields (a constructor that refuses a field is a TypeError too)."""

    def call_it(**args):
        built = {k: args.pop(k) for k in fields}
        if isinstance(built.get("mode"), str) and built["mode"] in ("Position", "Lane"):
            built["mode"] = getattr(_core.GridMode, built["mode"])
        args["spec" if struct is _core.GridSpec else "options"] = struct(**built)
        return f(**args)

    return call_it


#: _core's classes: the structs are built by the raw fuzz (every field hostile in turn), the results returned.
CORE_CLASSES = {"GridMode", "GridSpec", "GridPlacement", "LatticeOptions", "LatticeResult"}


def _raw_callable(name):
    f = getattr(_core, name)
    if name in ("place_on_grid", "check_grid", "place_on_grid_into"):
        return _with_struct(f, _core.GridSpec, GRID_SPEC)
    if name in ("plan_lattice", "check_lattice"):
        return _with_struct(f, _core.LatticeOptions, _lattice_options(LATTICE_SMALL))
    return f


RAW = _raw_valid()


def test_every_core_function_is_fuzzed():
    public = {n for n in dir(_core) if not n.startswith("_")}
    assert public == set(RAW) | CORE_CLASSES
    assert {n for n in public if isinstance(getattr(_core, n), type)} == CORE_CLASSES


@pytest.mark.parametrize(
    "cls, valid", [(_core.GridSpec, GRID_SPEC), (_core.LatticeOptions, None)], ids=["GridSpec", "LatticeOptions"]
)
def test_core_struct_fields_take_hostile_values(cls, valid):
    """Every field of the bound structs, assigned every hostile value: stored, or a TypeError (never a crash);
    the values are checked when a kernel gets the struct."""
    valid = dict(valid or _lattice_options(LATTICE_SMALL))
    valid["mode"] = _core.GridMode.Position if "mode" in valid else None
    valid = {k: v for k, v in valid.items() if v is not None}
    s = cls(**valid)
    assert repr(s).startswith(cls.__name__ + "(")
    for field in valid:
        for value in INTS + FLOATS + ODD + [[], [1, 2.5], [[1]], [2**63], ["a"]]:
            try:
                setattr(s, field, value)
            except TypeError:
                continue
            assert getattr(s, field) is not None


@pytest.mark.parametrize("name", sorted(RAW))
def test_fuzz_core(name):
    valid, scalar_names = RAW[name]
    f = _raw_callable(name)
    f(**valid)  # the baseline is valid
    array_names = [k for k, v in valid.items() if isinstance(v, np.ndarray)]

    @settings(FUZZ, max_examples=80)
    @given(args=mutated(valid, scalar_names, array_names))
    def run(args):
        call(f, args)

    run()


@pytest.mark.parametrize(
    "dims,t", [(1, 4), (2, 4), (3, 4), (4, 4), (5, 4), (WRAP_DIMS, 6), (2**62, 4), (2**63 - 1, 1), (0, 4), (-1, 4)]
)
def test_quintic_fit_into_dims_and_out_buffers(dims, t):
    """The out buffer of quintic_fit_into: shape, dtype, layout, writeability and aliasing are all checked."""
    knots, eval_times = KNOTS, np.linspace(0.0, 5.0, t)
    d = dims if 0 < dims < 8 else 2
    w = np.ones((3, 6 * d))
    good = np.empty((3, t * d))
    outs = [
        good,
        good.astype(np.float32),
        good[:, ::2],
        np.asfortranarray(good),
        good[:2],
        good.astype(np.int64),
        np.empty((3, t * d + 1)),
        np.empty((3, 2)),
        np.empty((0, 0)),
        np.empty(3 * t * d),
    ]
    ro = good.copy()
    ro.flags.writeable = False
    outs.append(ro)
    for out in outs:
        try:
            _core.quintic_fit_into(knots, w, dims, eval_times, 0, out)
        except ALLOWED:
            continue
        assert out.shape == (3, t * dims) and out.flags.c_contiguous and out.flags.writeable


@pytest.mark.parametrize("field", ["lateral_durations", "longitudinal_durations"])
def test_subnormal_duration_is_refused_by_both(impl, field):
    """A duration whose powers underflow to 0 (5e-324 s) gives non-finite coefficients: a ValueError from the C++
    kernel and from its twin alike (the twin divided Python floats by zero: ZeroDivisionError; a fuzz find)."""
    args = dict(LATTICE, options=dataclasses.replace(LATTICE_SMALL, **{field: (5e-324,)}))
    with pytest.raises(ValueError, match="overflows"):
        impl.plan_lattice(**args)
