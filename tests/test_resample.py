import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pip_native import kernels, reference


def random_tracks(rng, n_vehicles=20, rate=10.0, gap_prob=0.02):
    vehicle, time, values, lane = [], [], [], []
    for v in range(n_vehicles):
        n = int(rng.integers(1, 120))
        t0 = rng.uniform(0, 20)
        steps = np.full(n, 1.0 / rate) * rng.uniform(0.95, 1.05, size=n)
        steps[rng.random(n) < gap_prob] = rng.uniform(0.6, 3.0)
        t = t0 + np.cumsum(steps)
        vehicle.append(np.full(n, v * 3 + 1))
        time.append(t)
        values.append(rng.normal(size=(n, 3)).cumsum(axis=0))
        lane.append(rng.integers(1, 6, size=n))
    return (np.concatenate(vehicle), np.concatenate(time), np.concatenate(values), np.concatenate(lane)[:, None])


@pytest.mark.parametrize("rate", [10.0, 25.0, 5.0, 3.0])
def test_parity_random(rng, rate):
    args = random_tracks(rng, rate=rate)
    a = kernels.resample_tracks(*args, dt=0.2, max_gap=0.5)
    b = reference.resample_tracks(*args, dt=0.2, max_gap=0.5)
    for x, y in zip(a, b):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)
    assert a.track.size > 0


def test_ngsim_frames_land_on_grid():
    # NGSIM: 10 Hz frames; time = frame * 0.1 is inexact in binary, every second frame must still be kept.
    frames = np.arange(1000, 1100)
    t = frames * 0.1
    r = kernels.resample_tracks(np.zeros(100, dtype=np.int64), t, t * 2.0, dt=0.2)
    np.testing.assert_array_equal(r.frame, np.arange(500, 550))
    np.testing.assert_allclose(r.values[:, 0], r.frame * 0.2 * 2.0, rtol=1e-12)


def test_linear_data_is_reproduced_exactly(rng):
    t = np.sort(rng.uniform(0, 10, size=80))
    t = np.unique(t)
    x = 3.0 * t - 1.0
    r = kernels.resample_tracks(np.ones(t.size, dtype=np.int64), t, x, max_gap=5.0)
    np.testing.assert_allclose(r.values[:, 0], 3.0 * r.frame * 0.2 - 1.0, rtol=1e-9, atol=1e-9)
    assert r.frame[0] * 0.2 >= t[0] - 1e-6 and r.frame[-1] * 0.2 <= t[-1] + 1e-6


def test_gap_splits_track():
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 2.0, 2.1, 2.2, 2.3, 2.4])
    r = kernels.resample_tracks(np.full(10, 7), t, t, max_gap=0.5)
    np.testing.assert_array_equal(r.track, [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(r.vehicle, [7] * 6)
    np.testing.assert_array_equal(r.frame, [0, 1, 2, 10, 11, 12])
    # nothing interpolated across the gap
    assert not np.any((r.frame > 2) & (r.frame < 10))


def test_nearest_discrete_column():
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    lane = np.array([1, 1, 2, 2, 3])
    r = kernels.resample_tracks(np.zeros(5, dtype=np.int64), t, t, lane)
    np.testing.assert_array_equal(r.discrete[:, 0], [1, 2, 3])


def test_edge_cases(impl):
    empty = impl.resample_tracks(np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 2)))
    assert empty.values.shape == (0, 2) and empty.track.shape == (0,)
    one = impl.resample_tracks([4], [0.4], [[1.0, 2.0]])
    np.testing.assert_array_equal(one.frame, [2])
    np.testing.assert_array_equal(one.values, [[1.0, 2.0]])
    # a sample between grid points gives no row
    none = impl.resample_tracks([4, 4], [0.05, 0.15], [[1.0], [2.0]])
    assert none.track.size == 0


@pytest.mark.parametrize(
    "times, message",
    [
        ([0.0, 0.1, 0.1], "vehicle 3 has a duplicate time"),
        ([0.0, 0.2, 0.1], "vehicle 3 has unsorted times"),
    ],
)
def test_bad_times_name_the_vehicle(impl, times, message):
    with pytest.raises(ValueError, match=message):
        impl.resample_tracks([3, 3, 3], times, [1.0, 2.0, 3.0])


def test_unsorted_vehicles(impl):
    with pytest.raises(ValueError, match="not sorted by vehicle"):
        impl.resample_tracks([2, 1], [0.0, 0.0], [1.0, 2.0])


@pytest.mark.parametrize(
    "kwargs, exc, message",
    [
        (dict(vehicle=[0.0, 1.0]), TypeError, "`vehicle` must hold integers"),
        (dict(time=[0.0, np.nan]), ValueError, "`time` has a non-finite value"),
        (dict(time=[0.0]), ValueError, r"`time` must have shape \(2,\)"),
        (dict(values=[[1.0], [np.inf]]), ValueError, "`values` has a non-finite"),
        (dict(values=np.zeros((3, 1))), ValueError, "`values` must have shape"),
        (dict(values=np.array(["a", "b"])), TypeError, "`values` must hold real numbers"),
        (dict(discrete=[0.5, 1.5]), TypeError, "`discrete` must hold integers"),
        (dict(dt=0.0), ValueError, "`dt` must be > 0"),
        (dict(max_gap=-1.0), ValueError, "`max_gap` must be > 0"),
        (dict(dt="0.2"), TypeError, "`dt` must be a number"),
    ],
)
def test_contracts(impl, kwargs, exc, message):
    args = dict(vehicle=[1, 1], time=[0.0, 0.2], values=[[1.0], [2.0]], discrete=None, dt=0.2, max_gap=0.5)
    args.update(kwargs)
    with pytest.raises(exc, match=message):
        impl.resample_tracks(**args)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.01, 0.6), min_size=2, max_size=60), st.floats(0.0, 50.0))
def test_property_grid_inside_track(steps, t0):
    t = t0 + np.cumsum(steps)
    r = kernels.resample_tracks(np.zeros(t.size, dtype=np.int64), t, t, max_gap=0.5)
    g = r.frame * 0.2
    # identity data is reproduced, up to the 1e-6 s tolerance by which a grid time may precede the first sample
    np.testing.assert_allclose(r.values[:, 0], g, atol=1.01e-6, rtol=0)
    assert np.all(np.diff(r.frame)[np.diff(r.track) == 0] == 1)
