import numpy as np
import pytest

from pip_native import kernels, reference


def table(lengths, start_frames=None):
    track = np.concatenate([np.full(n, i) for i, n in enumerate(lengths)]).astype(np.int64)
    starts = start_frames if start_frames is not None else [0] * len(lengths)
    frame = np.concatenate([np.arange(s, s + n) for s, n in zip(starts, lengths)]).astype(np.int64)
    return track, frame


def random_table(rng, n_tracks=30):
    lengths = rng.integers(1, 90, size=n_tracks)
    track, frame = table(lengths, rng.integers(-5, 50, size=n_tracks))
    lane = np.concatenate(
        [np.clip(np.cumsum(rng.choice([-1, 0, 0, 0, 0, 0, 0, 0, 1], size=n)) + 3, 1, 6) for n in lengths]
    ).astype(np.int64)
    lon = np.concatenate([np.cumsum(rng.uniform(-0.5, 6.0, size=n)) for n in lengths])
    return track, frame, lane, lon


def test_parity_random(rng):
    track, frame, lane, lon = random_table(rng)
    for a, b in zip(kernels.track_extent(track, frame), reference.track_extent(track, frame)):
        np.testing.assert_array_equal(a, b)
    for stride in (1, 2, 5):
        np.testing.assert_array_equal(
            kernels.sample_index(track, frame, stride=stride), reference.sample_index(track, frame, stride=stride)
        )
    rows = np.arange(track.size)
    for a, b in zip(
        kernels.maneuver_labels(track, frame, lane, lon, rows), reference.maneuver_labels(track, frame, lane, lon, rows)
    ):
        np.testing.assert_array_equal(a, b)


def test_sample_index_needs_history_and_full_future():
    track, frame = table([41, 40, 60])
    rows = kernels.sample_index(track, frame, history=15, future=25)
    # track 0: exactly one row (index 15); track 1: too short; track 2: rows 15..34 of it
    np.testing.assert_array_equal(rows, np.concatenate([[15], 81 + np.arange(15, 35)]))


def test_edge_cases(impl):
    e = impl.track_extent(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
    assert e.before.shape == (0,)
    assert impl.sample_index([0], [3], history=0, future=0).tolist() == [0]
    lab = impl.maneuver_labels([0], [3], [2], [10.0], [0])
    assert lab.lateral.tolist() == [0] and lab.longitudinal.tolist() == [0]


def lane_change_track(change_step, direction, n=100):
    lane = np.where(np.arange(n) < change_step, 3, 3 + direction).astype(np.int64)
    lon = np.arange(n) * 5.0  # 25 m/s at 5 Hz
    return table([n]) + (lane, lon)


@pytest.mark.parametrize("direction, label", [(-1, 1), (1, 2)])
def test_lane_change_ahead_and_behind(impl, direction, label):
    track, frame, lane, lon = lane_change_track(50, direction)
    # t = 35: the lane changes 3 s (15 steps) ahead -> within the 4 s window
    # t = 60: changed 2 s ago; t = 20: 6 s ahead -> keep
    lab = impl.maneuver_labels(track, frame, lane, lon, [35, 60, 20, 75])
    assert lab.lateral.tolist() == [label, label, 0, 0]


def test_right_is_tested_first(impl):
    # left 2 s ago, right 2 s ahead: the CS-LSTM rule says right
    lane = np.array([3] * 40 + [2] * 10 + [3] * 50, dtype=np.int64)
    track, frame = table([100])
    lab = impl.maneuver_labels(track, frame, lane, np.arange(100) * 5.0, [45])
    assert lab.lateral.tolist() == [2]


def test_hard_stop_is_brake(impl):
    track, frame = table([100])
    speed = np.where(np.arange(100) < 50, 25.0, np.maximum(25.0 - 8.0 * 0.2 * (np.arange(100) - 50), 0.0))
    lon = np.concatenate([[0.0], np.cumsum(speed[:-1] * 0.2)])
    lane = np.full(100, 2, dtype=np.int64)
    lab = impl.maneuver_labels(track, frame, lane, lon, [50, 10, 99, 0])
    # braking from t = 50; at t = 10 the future is cruise; at the ends a window is empty -> normal
    assert lab.longitudinal.tolist() == [1, 0, 0, 0]


def test_constant_speed_is_normal_and_window_clipping(impl):
    track, frame = table([30])
    lon = np.arange(30) * 4.0
    lab = impl.maneuver_labels(track, frame, np.full(30, 1), lon, np.arange(30))
    assert not lab.longitudinal.any() and not lab.lateral.any()


def test_layout_errors(impl):
    with pytest.raises(ValueError, match="does not follow frame"):
        impl.track_extent([0, 0, 0], [1, 2, 4])
    with pytest.raises(ValueError, match="not sorted by track"):
        impl.track_extent([1, 0], [1, 1])


@pytest.mark.parametrize(
    "call, exc, message",
    [
        (lambda k: k.sample_index([0, 0], [0.0, 1.0]), TypeError, "`frame` must hold integers"),
        (lambda k: k.sample_index([0, 0], [0]), ValueError, r"`frame` must have shape \(2,\)"),
        (lambda k: k.sample_index([0], [0], stride=0), ValueError, "`stride` must be >= 1"),
        (lambda k: k.sample_index([0], [0], history=-1), ValueError, "`history` must be >= 0"),
        (lambda k: k.maneuver_labels([0], [0], [1], [np.nan], [0]), ValueError, "`lon` has a non-finite"),
        (lambda k: k.maneuver_labels([0], [0], [1], [1.0], [3]), ValueError, r"`rows` holds 3"),
        (lambda k: k.maneuver_labels([0], [0], [1.5], [1.0], [0]), TypeError, "`lane` must hold integers"),
        (lambda k: k.maneuver_labels([0], [0], [1], [1.0], [0], brake_ratio=0), ValueError, "`brake_ratio`"),
    ],
)
def test_contracts(impl, call, exc, message):
    with pytest.raises(exc, match=message):
        call(impl)


def test_cpp_validates_without_wrapper():
    from pip_native import _core

    with pytest.raises(ValueError, match="`rows` entry 0 is 5"):
        _core.maneuver_labels(
            np.zeros(1, np.int64),
            np.zeros(1, np.int64),
            np.ones(1, np.int64),
            np.zeros(1),
            np.array([5], np.int64),
            20,
            15,
            25,
            0.8,
        )


# The C++ kernels test rows in blocks (32 at a time) and check only the odd blocks row by row: bad rows at and
# around block edges, in long runs, must be found and named as the twins name them.
@pytest.mark.parametrize("pos", [1, 2, 31, 32, 33, 63, 64, 65, 100, 149])
@pytest.mark.parametrize("kind", ["gap", "repeat", "unsorted"])
def test_layout_errors_at_any_row_of_a_long_table(pos, kind):
    track, frame = table([60, 50, 40])
    if kind == "gap":
        frame[pos:] += 1  # the later tracks stay consecutive
    elif kind == "repeat":
        frame[pos] = frame[pos - 1]
        track[pos] = track[pos - 1]
    else:
        track[pos:] -= 5
    messages = []
    for impl in (kernels, reference):
        with pytest.raises(ValueError) as err:
            impl.track_extent(track, frame)
        messages.append(str(err.value))
        for call in (
            lambda: impl.sample_index(track, frame),
            lambda: impl.maneuver_labels(track, frame, np.ones_like(track), np.zeros(track.size), [0]),
        ):
            with pytest.raises(ValueError, match="does not follow|not sorted by track"):
                call()
    assert messages[0] == messages[1]


def test_frames_wrapping_past_int64_max_inside_a_block():
    big = np.iinfo(np.int64).max
    frame = np.concatenate([np.arange(big - 40, big, dtype=np.int64), [big], np.arange(-big - 1, -big + 30)])
    track = np.zeros(frame.size, dtype=np.int64)
    for impl in (kernels, reference):
        with pytest.raises(ValueError, match=f"does not follow frame {big}"):
            impl.track_extent(track, frame)
    # up to INT64_MAX the run is fine
    np.testing.assert_array_equal(kernels.sample_index(track[:41], frame[:41], 0, 0), np.arange(41))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_parity_long_runs_strides_and_unsorted_rows(seed):
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, 300, size=12)
    track, frame = table(lengths, rng.integers(-1000, 1000, size=lengths.size))
    track = track * 3 + 7  # track ids need not be 0..S-1
    lane = rng.integers(1, 6, size=track.size)
    lon = np.cumsum(rng.uniform(-1.0, 6.0, size=track.size))
    for history, future in [(15, 25), (0, 0), (1, 299), (300, 0)]:
        for stride in (1, 3, 7, 1000):
            np.testing.assert_array_equal(
                kernels.sample_index(track, frame, history, future, stride),
                reference.sample_index(track, frame, history, future, stride),
            )
    rows = np.concatenate([rng.permutation(track.size), [0, 0, track.size - 1]])
    for a, b in zip(
        kernels.maneuver_labels(track, frame, lane, lon, rows), reference.maneuver_labels(track, frame, lane, lon, rows)
    ):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("window, history, future", [(20, 15, 25), (1, 1, 1), (30, 5, 40), (3, 60, 2)])
def test_parity_runs_of_consecutive_rows(seed, window, history, future):
    # Rows as sample_index gives them (consecutive stretches of every length, labelled together by the C++ core),
    # stretches that start or end within a window of a track's ends or cross into the next track, duplicates and
    # stretches out of order: the same labels as the row-by-row NumPy twin.
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, 400, size=15)
    track, frame = table(lengths, rng.integers(-50, 50, size=lengths.size))
    n = track.size
    lane = np.clip(3 + np.cumsum(rng.random(n) < 0.03) % 3 - 1, 1, 5).astype(np.int64)
    speed = np.clip(20 + np.cumsum(rng.normal(0, 1.5, size=n)) % 30 - 10, -1.0, None)
    lon = np.cumsum(speed * 0.2)
    pieces = []
    for _ in range(60):
        start = int(rng.integers(0, n))
        pieces.append(np.arange(start, min(n, start + int(rng.integers(1, 120)))))
    rows = np.concatenate([np.arange(n)] + pieces + [[0, 0, n - 1, n - 1]])
    for a, b in zip(
        kernels.maneuver_labels(track, frame, lane, lon, rows, window, history, future),
        reference.maneuver_labels(track, frame, lane, lon, rows, window, history, future),
    ):
        np.testing.assert_array_equal(a, b)


def test_bad_row_after_a_run_of_consecutive_rows_is_named():
    from pip_native import _core

    track, frame = table([200])
    rows = np.concatenate([np.arange(10, 150), [200]])
    lane, lon = np.ones(200, dtype=np.int64), np.arange(200.0)
    with pytest.raises(ValueError, match=r"`rows` holds 200"):
        kernels.maneuver_labels(track, frame, lane, lon, rows)
    with pytest.raises(ValueError, match="entry 140 is 200"):  # the C++ core's own check, without the wrapper
        _core.maneuver_labels(track, frame, lane, lon, rows, 20, 15, 25, 0.8)
