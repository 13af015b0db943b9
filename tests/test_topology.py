"""Lane topology in the prediction (pip_native.planning.topology): a target in a lane that ends is predicted to
merge into the lane that goes on before the end; nothing else changes."""

from dataclasses import replace

import numpy as np
import pytest

from pip_native import pretrained
from pip_native.models import ConstantVelocity
from pip_native.planning import Planner, plan_lattice, predict_candidates, scene_from_state
from pip_native.planning.cost import _poses_and_axes
from pip_native.planning.scene import RoadLanes
from pip_native.planning.topology import MergeOptions, expect_merges, merge_lanes, smoothstep
from pip_native.spec import SPEC

pytestmark = pytest.mark.usefixtures("one_torch_thread")

LANES = np.array([1.85, 5.55, 9.25])  # the rightmost (index 2) is the acceleration lane
T = SPEC.dt * np.arange(-SPEC.history_back, 1)
SIZE = np.array([4.5, 1.8])


def _scene(ramp_gap=60.0, speed=25.0, lane_ends=(np.inf, np.inf, 160.0), ego_y=80.0):
    """The ego in the middle lane at ``ego_y``; a ramp car (target 0 by position) at y = 100, ``ramp_gap`` before
    the end of its lane; a car in the left lane at y = 110, which does not end; all at ``speed``."""

    def track(x, y0):
        return np.stack((np.full(T.shape[0], x), y0 + speed * T), -1)

    end = 100.0 + ramp_gap
    ends = np.array([e if np.isinf(e) else end for e in lane_ends]) if lane_ends is not None else None
    hist = np.stack((track(LANES[1], ego_y), track(LANES[2], 100.0), track(LANES[0], 110.0)))
    return scene_from_state(
        hist, [SPEC.history_back] * 3, [SIZE] * 3, 0, LANES, lane=[2, 3, 1], lane_ends=ends, ids=[7, 8, 9]
    )


def _cv():
    return ConstantVelocity(sigma0=0.1, sigma_rate=0.5).eval()


def _lattice(sc):
    return plan_lattice(sc.ego_state, sc.lanes, sc.current_lane, sc.road_bounds)


def _targets(sc):
    ramp = int(np.flatnonzero(sc.target_id == 8)[0])
    left = int(np.flatnonzero(sc.target_id == 9)[0])
    return ramp, left


def test_a_ramp_car_60_m_before_the_end_is_predicted_in_the_main_lane_before_it():
    sc = _scene()
    ramp, left = _targets(sc)
    pred = predict_candidates(_cv(), sc, _lattice(sc))
    moved = expect_merges(sc, pred)
    x = moved.traj[0, ramp, :, :, 0] + sc.target_position[ramp, 0]  # (K, T)
    front = moved.traj[0, ramp, :, :, 1] + sc.target_position[ramp, 1] + 0.5 * SIZE[0]
    end = sc.lane_ends[2]
    for k in range(x.shape[0]):
        # CV keeps the lane at 25 m/s: its front reaches the end (60 m) at about 2.2 s
        assert np.abs(pred.traj[0, ramp, k, :, 0]).max() < 1e-6
        in_main = np.abs(x[k, :, None] - LANES).argmin(axis=1) == 1
        assert in_main.any() and front[k, np.argmax(in_main)] < end  # in the main lane before the end
        past = front[k] >= end - MergeOptions().margin
        np.testing.assert_allclose(x[k, past], LANES[1], atol=1e-5)  # and on its centre from the deadline on
        assert np.all(np.diff(x[k]) <= 1e-6)  # a smooth move to the left, never back
        assert x[k, 0] < LANES[2] and x[k, 0] > LANES[1]
    # the car in the lane that does not end, the sigmas, rho, probabilities, shapes and dtypes: as predicted
    np.testing.assert_array_equal(moved.traj[:, left], pred.traj[:, left])
    np.testing.assert_array_equal(moved.traj[..., 1:], pred.traj[..., 1:])
    np.testing.assert_array_equal(moved.mode_prob, pred.mode_prob)
    assert moved.traj.shape == pred.traj.shape and moved.traj.dtype == pred.traj.dtype == np.float32
    # a prediction shared by every candidate stays one (a broadcast, not N copies), and the input is untouched
    assert not moved.conditional and moved.traj.strides[0] == 0
    assert np.abs(pred.traj[0, ramp, :, :, 0]).max() < 1e-6


def test_targets_in_lanes_that_do_not_end_are_left_as_predicted():
    pred_of = lambda sc: predict_candidates(_cv(), sc, _lattice(sc))  # noqa: E731
    for sc in (_scene(lane_ends=None), _scene(lane_ends=(np.inf,) * 3), _scene(ramp_gap=400.0)):
        pred = pred_of(sc)
        assert expect_merges(sc, pred) is pred  # nothing to move: the same prediction
    sc = _scene()
    pred = pred_of(sc)
    assert expect_merges(sc, pred, MergeOptions(enabled=False)) is pred


def test_a_car_that_is_predicted_to_stop_before_the_end_is_not_moved():
    sc = _scene(speed=4.0, ramp_gap=40.0)  # 20 m in 5 s: it never reaches the end
    pred = predict_candidates(_cv(), sc, _lattice(sc))
    assert expect_merges(sc, pred) is pred


@pytest.mark.parametrize("name", ["pip", "pip-noplan"])
def test_shipped_predictions_are_moved_per_candidate_and_mode(name):
    model = pretrained.load(name).eval()
    sc = _scene()
    ramp, left = _targets(sc)
    lat = _lattice(sc)
    pred = predict_candidates(model, sc, lat)
    assert pred.conditional == (name == "pip")
    moved = expect_merges(sc, pred)
    assert (
        moved.conditional == pred.conditional and moved.traj.shape == pred.traj.shape and moved.traj.dtype == np.float32
    )
    x = pred.traj[:, ramp, :, :, 0] + sc.target_position[ramp, 0]
    front = pred.traj[:, ramp, :, :, 1] + sc.target_position[ramp, 1] + 0.5 * SIZE[0]
    late = (front >= sc.lane_ends[2] - MergeOptions().margin) & (np.abs(x[..., None] - LANES).argmin(-1) == 2)
    runs = late.any(axis=-1)  # (N, K) the modes that run past the end in the ramp
    changed = (moved.traj[:, ramp, :, :, 0] != pred.traj[:, ramp, :, :, 0]).any(axis=-1)
    assert runs.any()
    np.testing.assert_array_equal(changed, runs)
    new_x = moved.traj[:, ramp, :, :, 0] + sc.target_position[ramp, 0]
    np.testing.assert_allclose(new_x[late], LANES[1], atol=1e-4)
    np.testing.assert_array_equal(moved.traj[:, left], pred.traj[:, left])
    np.testing.assert_array_equal(moved.traj[..., 1:], pred.traj[..., 1:])


def test_the_planner_scores_the_merging_car_and_has_an_option_to_ignore_it():
    sc = _scene(ramp_gap=50.0, ego_y=90.0)
    cv = ConstantVelocity(sigma0=0.1, sigma_rate=0.1).eval()
    on, off = Planner(cv), Planner(cv, merge_options=MergeOptions(enabled=False))
    r_on, r_off = on.plan(sc), off.plan(sc)
    ramp, _ = _targets(sc)
    assert np.abs(r_off.prediction.traj[:, ramp, :, :, 0]).max() < 1e-6
    assert np.abs(r_on.prediction.traj[:, ramp, :, -1, 0] + sc.target_position[ramp, 0] - LANES[1]).max() < 1e-5
    # the ego 10 m behind it in the main lane: the merge puts the car in front of the ego where it speeds up
    lat = r_on.lattice
    keep = np.flatnonzero((lat.lane_offset == 0) & (lat.target_speed > sc.ego_state[4] + 1.0))
    assert keep.size
    assert np.all(r_on.scores.terms["risk"][keep] >= r_off.scores.terms["risk"][keep])
    assert np.any(r_on.scores.terms["risk"][keep] > r_off.scores.terms["risk"][keep])


def test_merge_lanes_picks_the_neighbour_that_goes_on():
    inf = np.inf
    assert merge_lanes(LANES, [inf, inf, 160.0]).tolist() == [-1, -1, 1]  # an on-ramp on the right
    assert merge_lanes(LANES, [90.0, inf, inf]).tolist() == [1, -1, -1]  # a lane drop on the left
    assert merge_lanes(LANES, [inf, 200.0, 100.0]).tolist() == [-1, 0, 1]  # two lanes end one after the other
    assert merge_lanes(LANES, [inf, 100.0, inf]).tolist() == [-1, 0, -1]  # a tie: the left one
    assert merge_lanes(LANES[:1], [50.0]).tolist() == [-1]  # nowhere to go
    with pytest.raises(ValueError, match="NaN"):
        merge_lanes(LANES, [inf, np.nan, inf])
    with pytest.raises(ValueError, match="shape"):
        merge_lanes(LANES, [inf, inf])


def test_smoothstep_is_a_smooth_zero_to_one():
    u = np.linspace(-0.5, 1.5, 201)
    q = smoothstep(u)
    assert q[0] == 0.0 and q[-1] == 1.0 and np.all(np.diff(q) >= 0)
    assert smoothstep(0.5) == pytest.approx(0.5)
    h = 1e-4
    assert (smoothstep(h) - smoothstep(0.0)) / h < 1e-6 and (smoothstep(1.0) - smoothstep(1.0 - h)) / h < 1e-6


def test_bad_merge_arguments_give_clear_errors():
    sc = _scene()
    pred = predict_candidates(_cv(), sc, _lattice(sc))
    with pytest.raises(ValueError, match="margin"):
        expect_merges(sc, pred, MergeOptions(margin=-1.0))
    with pytest.raises(ValueError, match="duration"):
        expect_merges(sc, pred, MergeOptions(duration=0.0))
    with pytest.raises(TypeError, match="MergeOptions"):
        expect_merges(sc, pred, {"margin": 1.0})
    with pytest.raises(TypeError, match="Scene"):
        expect_merges("scene", pred)
    with pytest.raises(TypeError, match="CandidatePrediction"):
        expect_merges(sc, (pred.traj, pred.mode_prob))
    with pytest.raises(ValueError, match="targets"):
        expect_merges(sc, type(pred)(pred.traj[:, :1], pred.mode_prob[:, :1], False))


def _one_target(x, y, speed, lanes=LANES, lane_ends=(np.inf, np.inf, 160.0), ego=(5.55, 140.0), **kw):
    """The ego (in the middle lane, at 25 m/s) and one target at (x, y) driving straight at ``speed``."""
    hist = np.stack(
        (
            np.stack((np.full(T.shape[0], ego[0]), ego[1] + 25.0 * T), -1),
            np.stack((np.full(T.shape[0], x), y + speed * T), -1),
        )
    )
    lane = np.abs(np.array([ego[0], x])[:, None] - LANES).argmin(axis=1) + 1
    return scene_from_state(
        hist, [SPEC.history_back] * 2, [SIZE] * 2, 0, lanes, lane=lane, lane_ends=np.array(lane_ends), **kw
    )


def test_a_target_in_a_lane_that_goes_on_as_an_exit_is_not_moved():
    sc = _scene()
    ramp, _ = _targets(sc)
    pred = predict_candidates(_cv(), sc, _lattice(sc))
    assert expect_merges(sc, pred) is not pred  # a lane that ends: moved (the test above)
    exit_ = replace(sc, lane_exits=np.array([False, False, True]))
    assert expect_merges(exit_, pred) is pred  # it may leave by the exit
    road = RoadLanes(LANES, np.full(3, -np.inf), sc.lane_ends, np.array([False, False, True]))
    assert expect_merges(replace(sc, road_lanes=road), pred) is pred
    with pytest.raises(ValueError, match="lane_exits"):
        _one_target(9.25, 100.0, 25.0, lane_exits=np.array([0, 0, 1]))


@pytest.mark.parametrize("speed", [0.0, 3.0, 25.0])
def test_a_target_at_its_lanes_end_does_not_jump_a_lane_and_keeps_its_heading(speed):
    """A target whose front is already within the margin of its lane's end (deadline: the first step) moves at most
    max_lateral_speed sideways and at most max_heading_deg off the road's direction, as the risk sees it; standing,
    it stays in its lane (queued)."""
    o = MergeOptions()
    sc = _one_target(9.25, 160.0 - 0.5 * SIZE[0] - 1.0, speed)
    pred = predict_candidates(_cv(), sc, _lattice(sc))
    moved = expect_merges(sc, pred, o)
    x = moved.traj[0, 0, :, :, 0].astype(np.float64)  # (K, T) relative lateral means
    step = np.abs(np.diff(x, axis=-1, prepend=0.0))
    assert step.max() <= o.max_lateral_speed * SPEC.dt + 1e-5
    _, cos, sin = _poses_and_axes(moved.traj[:1].astype(np.float64), sc.target_position)
    off_road = np.degrees(np.abs(np.arctan2(np.abs(cos), sin)))  # 0: along the road (+y)
    assert off_road.max() <= o.max_heading_deg + 1e-3
    if speed == 0.0:
        np.testing.assert_allclose(x, 0.0, atol=1e-6)  # queued: it cannot move sideways without moving on
    if speed == 25.0:
        assert x[:, 0].min() < 0.0 and x[:, -1].max() == pytest.approx(LANES[1] - LANES[2], abs=1e-5)  # merges


def test_a_target_is_looked_up_in_the_lanes_at_its_own_position():
    """The ego is past the end of the acceleration lane (its scene's lanes are the two main lanes); a ramp car
    behind it, still in the acceleration lane, is expected to merge before that lane's end."""
    road = RoadLanes(LANES, np.full(3, -np.inf), np.array([np.inf, np.inf, 140.0]), np.zeros(3, bool))
    kw = dict(lanes=LANES[:2], lane_ends=(np.inf, np.inf), ego=(5.55, 150.0))
    sc = _one_target(9.25, 125.0, 25.0, road_lanes=road, **kw)
    pred = predict_candidates(_cv(), sc, _lattice(sc))
    moved = expect_merges(sc, pred)
    x = moved.traj[0, 0, :, -1, 0] + sc.target_position[0, 0]
    np.testing.assert_allclose(x, LANES[1], atol=1e-5)  # in the main lane at the horizon's end
    assert expect_merges(_one_target(9.25, 125.0, 25.0, **kw), pred) is pred  # without the road: not known
    # a car past the end of its lane (the lane is not there where it is) is left as predicted
    late = _one_target(9.25, 142.0, 25.0, road_lanes=road, **kw)
    late_pred = predict_candidates(_cv(), late, _lattice(late))
    assert late.n_targets == 1 and expect_merges(late, late_pred) is late_pred
    with pytest.raises(ValueError, match="start before it ends"):
        RoadLanes(LANES, np.full(3, np.inf), np.full(3, np.inf), np.zeros(3, bool))
    with pytest.raises(ValueError, match="exit"):
        RoadLanes(LANES, np.full(3, -np.inf), np.full(3, np.inf), np.zeros(3))
    with pytest.raises(TypeError, match="RoadLanes"):
        _one_target(9.25, 100.0, 25.0, road_lanes=(1, 2))
