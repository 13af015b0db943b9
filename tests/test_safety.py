"""The safe-gap rule (pip_native.planning.safety): its margin against a simulated emergency stop, which targets are
in a plan's path, its place in the choice, and the argument contract."""

from __future__ import annotations

import numpy as np
import pytest

from pip_native import planning as P
from pip_native.kernels import LatticeOptions, plan_lattice
from pip_native.kernels.lattice import PER_CANDIDATE
from pip_native.models import build_model
from pip_native.planning.cost import GAP_TIE
from pip_native.planning.safety import GapOptions, gap_margin, target_velocity

LANES = np.array([1.85, 5.55, 9.25])  # three 3.7 m lanes, x to the right
ROAD = (0.0, 11.1)
EGO = np.array([4.8, 1.9])
CAR = np.array([4.8, 1.9])
T = 0.2 * np.arange(1, 26)
DECEL = 6.0


def _lattice(v=25.0, lane=1, options=None):
    return plan_lattice(np.array([LANES[lane], 0, 0, 0, v, 0], dtype=float), LANES, lane, ROAD, options)


def _hold(lat, v):
    """Index of the in-lane candidate that holds speed ``v``."""
    rows = np.flatnonzero((lat.lane_offset == 0) & np.isclose(lat.target_speed, v))
    return int(rows[0])


def _margin(lat, targets, options=None, **kw):
    pos = np.array([[t[0], t[1]] for t in targets], dtype=float).reshape(-1, 2)
    vel = np.array([[t[2], t[3]] for t in targets], dtype=float).reshape(-1, 2)
    return gap_margin(lat, EGO, pos, vel, np.broadcast_to(CAR, (len(targets), 2)), DECEL, options, **kw)


def _stops_clear(gap, v_ego, v_lead, options, dt=1e-4):
    """Whether an ego ``gap`` [m] behind a leader, both at the given speeds, keeps ``min_gap`` when the leader
    brakes at ``leader_decel`` now and the ego at DECEL after ``reaction`` (simulated in small steps)."""
    t = np.arange(0.0, 40.0, dt)
    v_l = np.maximum(v_lead - options.leader_decel * t, 0.0)
    v_e = np.where(t < options.reaction, v_ego, np.maximum(v_ego - DECEL * (t - options.reaction), 0.0))
    closing = np.cumsum(v_e - v_l) * dt
    return bool(gap - closing.max() >= options.min_gap)


@pytest.mark.parametrize("v_ego, v_lead", [(25.0, 25.0), (25.0, 15.0), (30.0, 0.0), (12.0, 20.0), (20.0, 19.0)])
def test_margin_is_the_slack_of_an_emergency_stop(v_ego, v_lead):
    options = GapOptions(horizon=0.0)  # the first step only
    lat = _lattice(v_ego)
    i = _hold(lat, v_ego)
    y_ego = float(lat.position[i, 1, 1] if lat.times[0] == 0 else lat.position[i, 0, 1])  # the ego at the first step
    for gap in (1.0, 5.0, 10.0, 20.0, 40.0, 80.0):
        y_lead = gap + CAR[0]  # centre of a leader whose back is ``gap`` ahead of the ego's front now
        m = _margin(lat, [(LANES[1], y_lead, 0.0, v_lead)], options)[i]
        # the leader at the first step, braking from now
        t1 = T[0]
        s = min(t1, v_lead / options.leader_decel)
        lead_1 = y_lead + v_lead * s - 0.5 * options.leader_decel * s * s
        v_lead_1 = max(v_lead - options.leader_decel * t1, 0.0)
        gap_1 = lead_1 - y_ego - CAR[0]
        if abs(m) > 0.05:  # away from the boundary the sign says whether the stop is clear
            assert (m >= 0) == _stops_clear(gap_1, v_ego, v_lead_1, options), (gap, m)


def test_holding_speed_behind_a_close_leader_breaks_the_rule_braking_keeps_it():
    lat = _lattice(25.0)
    m = _margin(lat, [(LANES[1], 14.0, 0.0, 25.0)])  # 9.2 m between the boxes at the same speed
    hold = _hold(lat, 25.0)
    assert m[hold] < 0
    slow = (lat.lane_offset == 0) & (lat.target_speed <= 15.0)
    assert slow.any() and (m[slow] > m[hold]).all()
    # far enough, the same plan keeps it
    assert _margin(lat, [(LANES[1], 40.0, 0.0, 25.0)])[hold] > 0


def test_only_targets_in_the_path_count():
    lat = _lattice(25.0)
    hold = _hold(lat, 25.0)
    left = np.flatnonzero(lat.lane_offset == -1)
    assert left.size
    beside = _margin(lat, [(LANES[0], 12.0, 0.0, 25.0)])  # a close car in the left lane
    assert beside[hold] == np.inf  # not in the path of the plan that keeps the lane
    assert np.isfinite(beside[left]).all() and (beside[left] < 0).any()  # in the path of a change into its lane
    behind = _margin(lat, [(LANES[1], -12.0, 0.0, 25.0)])  # a follower is never a leader
    assert np.all(behind == np.inf)
    # a car in the left lane moving right at 2 m/s is in the path of the plan that keeps the lane
    cutting_in = _margin(lat, [(LANES[0] + 0.5, 12.0, 2.0, 25.0)])
    assert cutting_in[hold] < 0
    assert _margin(lat, [(LANES[0] + 0.5, 12.0, 2.0, 25.0)], GapOptions(lateral_lookahead=0.0))[hold] == np.inf


def test_no_targets_and_no_candidates():
    lat = _lattice(25.0)
    assert np.all(_margin(lat, []) == np.inf)
    empty = lat._replace(**{k: getattr(lat, k)[:0] for k in PER_CANDIDATE})
    assert _margin(empty, [(LANES[1], 14.0, 0.0, 25.0)]).shape == (0,)


def test_target_velocity_from_the_last_two_samples():
    hist = np.zeros((2, 16, 2))
    hist[0, :, 1] = 5.0 * np.arange(16)  # 5 m per 0.2 s
    hist[1, :, 0] = 0.1 * np.arange(16)
    np.testing.assert_allclose(target_velocity(hist, 0.2), [[0.0, 25.0], [0.5, 0.0]])
    with pytest.raises(ValueError, match="target_history"):
        target_velocity(np.zeros((2, 1, 2)), 0.2)
    with pytest.raises(ValueError, match="dt"):
        target_velocity(hist, 0.0)


def _scores(lat, targets, margin):
    n = lat.position.shape[0]
    pos = np.array([[t[0], t[1]] for t in targets], dtype=float).reshape(-1, 2)
    traj = np.zeros((len(targets), 1, 25, 5))
    for j, t in enumerate(targets):  # the prediction: constant velocity, tight
        traj[j, 0, :, 0], traj[j, 0, :, 1] = t[2] * T, t[3] * T
        traj[j, 0, :, 2:4] = (0.3, 0.6)
    traj_n, prob_n = P.shared_prediction(traj, np.ones((len(targets), 1)), n)
    return P.score_plans(lat, EGO, traj_n, prob_n, pos, np.broadcast_to(CAR, (len(targets), 2)), gap_margin=margin)


def test_the_choice_keeps_the_gap_the_prediction_would_give_up():
    # a leader 29 m ahead at our speed, predicted to hold it: the risk lets the ego speed up, the rule does not
    lat = _lattice(25.0)
    targets = [(LANES[1], 34.0, 0.0, 25.0), (LANES[0], 0.0, 0.0, 25.0), (LANES[2], 0.0, 0.0, 25.0)]
    free = _scores(lat, targets, None)
    margin = _margin(lat, targets)
    assert margin[free.choice] < 0  # without the rule the chosen plan could not stop if the leader braked
    kept = _scores(lat, targets, margin)
    assert margin[kept.choice] >= 0
    np.testing.assert_array_equal(kept.terms["gap_margin"], margin)


def test_with_no_plan_keeping_the_gap_the_largest_margin_wins():
    options = LatticeOptions()
    lat = P.with_fallback(_lattice(25.0, options=options), options)
    targets = [(LANES[1], 6.0, 0.0, 20.0), (LANES[0], 0.0, 0.0, 25.0), (LANES[2], 0.0, 0.0, 25.0)]
    margin = _margin(lat, targets)
    assert (margin < 0).all()
    s = _scores(lat, targets, margin)
    assert margin[s.choice] >= margin.max() - GAP_TIE


def test_bad_input():
    lat = _lattice(25.0)
    n = lat.position.shape[0]
    with pytest.raises(ValueError, match="gap_margin"):
        _scores(lat, [], np.full(n, np.nan))
    with pytest.raises(ValueError, match="gap_margin"):
        _scores(lat, [], np.zeros(n + 1))
    with pytest.raises(ValueError, match="target_velocity"):
        gap_margin(lat, EGO, np.zeros((2, 2)), np.zeros((3, 2)), np.ones((2, 2)), DECEL)
    with pytest.raises(ValueError, match="target_position"):
        gap_margin(lat, EGO, np.zeros((2, 3)), np.zeros((2, 2)), np.ones((2, 2)), DECEL)
    with pytest.raises(ValueError, match="ego_decel"):
        gap_margin(lat, EGO, np.zeros((2, 2)), np.zeros((2, 2)), np.ones((2, 2)), 0.0)
    with pytest.raises(ValueError, match="target_velocity"):
        gap_margin(lat, EGO, np.zeros((1, 2)), [[np.nan, 1.0]], np.ones((1, 2)), DECEL)
    with pytest.raises(TypeError, match="Lattice"):
        gap_margin(object(), EGO, np.zeros((1, 2)), np.zeros((1, 2)), np.ones((1, 2)), DECEL)
    for bad in (
        {"reaction": -0.1},
        {"leader_decel": 0.0},
        {"min_gap": float("nan")},
        {"enabled": 1},
        {"mandatory_follower_decel": 0.0},
        {"mandatory_follower_reaction": -1.0},
        {"cut_in_speed": float("inf")},
    ):
        with pytest.raises((ValueError, TypeError), match="gap_options"):
            GapOptions(**bad).check()
    with pytest.raises(TypeError, match="gap_options"):
        P.Planner(__import__("pip_native.models", fromlist=["build_model"]).build_model("cv"), gap_options={})


def test_the_gap_term_counts_below_the_buffer_only():
    lat = _lattice(25.0)
    targets = [(LANES[1], 50.0, 0.0, 25.0)]
    margin = _margin(lat, targets)
    n = lat.position.shape[0]
    pos = np.array([[LANES[1], 50.0]])
    traj = np.zeros((1, 1, 25, 5))
    traj[0, 0, :, 1], traj[0, 0, :, 2:4] = 25.0 * T, (0.3, 0.6)
    traj_n, prob_n = P.shared_prediction(traj, np.ones((1, 1)), n)
    w = P.CostWeights(gap=2.0, gap_buffer=8.0)
    s = P.score_plans(lat, EGO, traj_n, prob_n, pos, CAR[None], weights=w, gap_margin=margin)
    expected = np.clip(1.0 - margin / 8.0, 0.0, 1.0)
    np.testing.assert_allclose(s.terms["gap"], expected)
    np.testing.assert_allclose(s.weighted["gap"], 2.0 * expected)
    assert ((expected > 0) & (expected < 1)).any() and (expected == 0).any()
    assert s.cost == pytest.approx(sum(s.weighted.values()))
    # without a margin there is no gap term
    assert "gap" not in P.score_plans(lat, EGO, traj_n, prob_n, pos, CAR[None], weights=w).terms
    with pytest.raises(ValueError, match="gap_buffer"):
        P.score_plans(lat, EGO, traj_n, prob_n, pos, CAR[None], weights=P.CostWeights(gap_buffer=0.0))


def test_a_target_leaving_the_path_counts_until_it_has_left():
    # a car half in our lane, 12 m ahead, moving left out of it at 2 m/s: it may stop halfway
    lat = _lattice(25.0)
    hold = _hold(lat, 25.0)
    leaving = _margin(lat, [(LANES[1] - 1.5, 12.0, -2.0, 25.0)])
    assert leaving[hold] < 0
    gone = _margin(lat, [(LANES[0], 12.0, -2.0, 25.0)])  # already in the left lane and moving away
    assert gone[hold] == np.inf


def test_no_lateral_moves_at_a_crawl():
    from pip_native.planning.restrict import limit_heading

    options = LatticeOptions()
    fast = P.with_fallback(_lattice(25.0, options=options), options)
    assert limit_heading(fast, 25.0).position.shape[0] == fast.position.shape[0]  # highway lane changes stay
    slow = P.with_fallback(_lattice(0.5, options=options), options)
    kept = limit_heading(slow, 25.0)
    dev = np.abs((slow.heading[:, 1:] if slow.times[0] == 0 else slow.heading) - 0.5 * np.pi).max(axis=1)
    turning = (dev > np.radians(25.0)) & ~P.is_fallback(slow)
    assert turning.any() and (slow.lane_offset[turning] != 0).all()  # lane changes at a crawl, dropped
    assert kept.position.shape[0] == slow.position.shape[0] - turning.sum()
    assert P.is_fallback(kept).sum() == 1 and P.is_fallback(kept)[-1]
    deviation = np.abs(kept.heading[~P.is_fallback(kept)] - 0.5 * np.pi)
    assert deviation.max() <= np.radians(25.0)
    for bad in (0.0, 90.0, float("nan")):
        with pytest.raises(ValueError, match="max_heading_deg"):
            limit_heading(slow, bad)
    # the Planner applies it to its candidates
    from pip_native.models import build_model

    with pytest.raises(ValueError, match="max_heading_deg"):
        P.Planner(build_model("cv"), max_heading_deg=95.0)


def _enter_check(lat, i, car, options):
    """For candidate ``i`` and a car (x, y, v) ahead that it reaches across: the steps the rule checks and, at each,
    whether the ego could stop clear (simulated) should the car brake at ``leader_decel`` from a second before
    the plan enters its lane (from now when that is within the first second) while the ego follows its plan to
    that step and then brakes after its reaction."""
    x, y, v = car
    future = slice(1, None) if lat.times[0] == 0 else slice(None)
    times, pos, vel = lat.times[future], lat.position[i, future], lat.velocity[i, future, 1]
    overlap = np.abs(pos[:, 0] - x) < 0.5 * (EGO[1] + CAR[1])
    enter = times[int(np.argmax(overlap))] - times[0]
    brake = max(enter - options.horizon, 0.0)
    clear = []
    for s in np.flatnonzero(
        overlap & (times > brake) & (times <= max(brake + options.horizon, enter + times[0]) + 1e-9)
    ):
        tb = times[s] - brake  # braking for this long at this step
        stop = min(tb, v / options.leader_decel)
        y_lead = y + v * brake + v * stop - 0.5 * options.leader_decel * stop * stop
        v_lead = max(v - options.leader_decel * tb, 0.0)
        gap = y_lead - pos[s, 1] - 0.5 * (EGO[0] + CAR[0])
        clear.append(_stops_clear(gap, max(vel[s], 0.0), v_lead, options))
    return clear


@pytest.mark.parametrize("v_car, y_car", [(30.0, 12.0), (30.0, 25.0), (25.0, 25.0), (25.0, 40.0), (20.0, 40.0)])
def test_a_lane_change_counts_a_car_in_the_new_lane_from_when_it_enters_that_lane(v_car, y_car):
    options = GapOptions()
    lat = _lattice(25.0)
    left = np.flatnonzero(lat.lane_offset == -1)
    m = _margin(lat, [(LANES[0], y_car, 0.0, v_car)], options)
    for i in left:
        clear = _enter_check(lat, i, (LANES[0], y_car, v_car), options)
        assert clear, i  # a change into the car's lane meets it across at some step
        if abs(m[i]) > 0.05:
            assert (m[i] >= 0) == all(clear), (i, m[i], clear)


def test_a_car_pulling_away_in_the_next_lane_leaves_room_for_a_change_a_slower_one_does_not():
    lat = _lattice(25.0)
    left = lat.lane_offset == -1
    away = _margin(lat, [(LANES[0], 12.0, 0.0, 30.0)])  # 7 m between the boxes, 5 m/s faster than the ego
    slower = _margin(lat, [(LANES[0], 12.0, 0.0, 20.0)])
    assert (away[left] >= 0).any() and (slower[left] < 0).all()
    # the same car in the ego's own lane is checked braking from now: holding speed 7 m behind it breaks the rule
    same_lane = _margin(lat, [(LANES[1], 12.0, 0.0, 30.0)])
    assert same_lane[_hold(lat, 25.0)] < 0


def test_a_lane_change_leaves_room_for_the_vehicle_behind_in_the_new_lane():
    options = GapOptions()
    lat = _lattice(20.0)
    left = lat.lane_offset == -1
    hold = _hold(lat, 20.0)
    fast_close = _margin(lat, [(LANES[0], -10.0, 0.0, 27.0)], options)  # 7 m/s faster, 5 m between the boxes now
    assert (fast_close[left] < 0).all() and fast_close[hold] == np.inf  # no change in front of it; the lane is kept
    far = _margin(lat, [(LANES[0], -120.0, 0.0, 27.0)], options)
    assert (far[left] >= 0).any()
    # the margin at a change's entering step is the gap minus min_gap + dv reaction + dv^2 / (2 decel)
    i = int(np.flatnonzero(left)[0])
    future = slice(1, None) if lat.times[0] == 0 else slice(None)
    times, pos, v = lat.times[future], lat.position[i, future], lat.velocity[i, future, 1]
    overlap = np.abs(pos[:, 0] - LANES[0]) < 0.5 * (EGO[1] + CAR[1])
    steps = np.flatnonzero(overlap & (times <= times[int(np.argmax(overlap))] + options.horizon + 1e-9))
    gap = pos[steps, 1] - (-120.0 + 27.0 * times[steps]) - 0.5 * (EGO[0] + CAR[0])
    dv = np.maximum(27.0 - v[steps], 0.0)
    need = options.min_gap + dv * options.follower_reaction + dv**2 / (2 * options.follower_decel)
    assert far[i] == pytest.approx((gap - need).min())
    # a slower vehicle just behind, already clear of the ego by more than min_gap, leaves room to changes that do
    # not brake in front of it
    slow = _margin(lat, [(LANES[0], -9.0, 0.0, 15.0)], options)
    assert (slow[left & (lat.target_speed >= 20.0)] >= 0).all()
    # a vehicle behind in the ego's own lane is its follower, not checked; follower_decel None: none is
    assert np.all(_margin(lat, [(LANES[1], -8.0, 0.0, 27.0)], options) == np.inf)
    assert np.all(_margin(lat, [(LANES[0], -10.0, 0.0, 27.0)], GapOptions(follower_decel=None)) == np.inf)
    with pytest.raises(ValueError, match="follower_decel"):
        _margin(lat, [(LANES[0], -10.0, 0.0, 27.0)], GapOptions(follower_decel=0.0))


RELAXED = GapOptions(follower_reaction=0.5, follower_decel=4.5)  # as GapOptions(mandatory_follower_decel=4.5)
ASK = GapOptions(mandatory_follower_decel=4.5)


def test_leaving_a_lane_that_ends_the_vehicles_behind_are_not_checked_or_asked_for_more():
    from pip_native.planning.planner import in_ending_lane

    lanes = np.array([1.85, 5.55])
    hist = np.stack((np.full(16, 5.55), 50.0 + 20.0 * np.arange(-15, 1) * 0.2), -1)[None]
    ending = P.scene_from_state(hist, [15], [[4.5, 1.8]], 0, lanes, lane=[2], lane_ends=[np.inf, 200.0])
    going_on = P.scene_from_state(hist, [15], [[4.5, 1.8]], 0, lanes, lane=[2], lane_ends=[200.0, np.inf])
    unknown = P.scene_from_state(hist, [15], [[4.5, 1.8]], 0, lanes, lane=[2])
    assert in_ending_lane(ending) and not in_ending_lane(going_on) and not in_ending_lane(unknown)
    # a mandatory change: the vehicle behind in the lane it goes to is not checked (it makes room); leaders are
    lat = _lattice()
    left = lat.target_lateral == LANES[0]
    behind = [(LANES[0], -10.0, 0.0, 27.0)]
    checked = _margin(lat, behind, GapOptions())
    assert np.isfinite(checked[left]).all()
    unchecked = _margin(lat, behind, GapOptions(), mandatory_change=True)
    assert np.all(unchecked == np.inf)
    np.testing.assert_array_equal(unchecked, _margin(lat, behind, GapOptions(follower_decel=None)))
    # asked for at most mandatory_follower_decel after mandatory_follower_reaction instead: less than a
    # discretionary change asks, and enough to refuse weave seed 9293's merge (1.7 m between the boxes, 1.6 m/s)
    asked = _margin(lat, behind, ASK, mandatory_change=True)
    np.testing.assert_array_equal(asked, _margin(lat, behind, RELAXED))
    assert (asked[left] >= checked[left]).all() and (asked[left] > checked[left]).any()
    close = [(LANES[0], -6.5, 0.0, 26.6)]  # 1.7 m behind the ego's box
    assert (_margin(lat, close, ASK, mandatory_change=True)[left & (lat.target_speed <= 25.0)] < 0).all()
    assert np.all(_margin(lat, close, GapOptions(), mandatory_change=True) == np.inf)
    # closer than alongside_gap (set: 2 m): checked as any follower; with a smaller alongside_gap, not checked
    wide = GapOptions(alongside_gap=2.0)
    np.testing.assert_array_equal(_margin(lat, close, wide, mandatory_change=True), _margin(lat, close))
    assert np.all(_margin(lat, close, GapOptions(alongside_gap=1.5), mandatory_change=True) == np.inf)
    ahead = [(LANES[0], 15.0, 0.0, 10.0)]
    np.testing.assert_array_equal(
        _margin(lat, ahead, GapOptions(), mandatory_change=True), _margin(lat, ahead, GapOptions())
    )
    with pytest.raises(TypeError, match="mandatory_change"):
        _margin(lat, behind, GapOptions(), mandatory_change="yes")


@pytest.mark.parametrize("v_lat, checked", [(0.8, True), (0.3, True), (0.2, False), (0.0, False), (-0.8, False)])
def test_leaving_a_lane_that_ends_a_car_cutting_into_the_same_lane_from_the_far_side_is_checked(v_lat, checked):
    # The ego in lane 2, which ends, changes into lane 1; a car a length behind it is changing from lane 0
    # into lane 1 too (moving sideways toward the ego): it is not making room, so it is checked as any follower
    # (weave seed 9082: both met in lane 1). Drifting slower than cut_in_speed, or away from the ego, it is taken to
    # make room, as the others behind are.
    lat = _lattice(20.0, lane=2)
    change = lat.target_lateral == LANES[1]
    car = [(0.5 * (LANES[0] + LANES[1]), -8.0, v_lat, 22.0)]  # 3.2 m behind the ego's box, 2 m/s faster
    mandatory = _margin(lat, car, GapOptions(), mandatory_change=True)
    free = _margin(lat, car, GapOptions())
    # checked (not mandatory): every change meets it across; those that do not speed away leave it no room
    assert np.isfinite(free[change]).all() and (free[change & (lat.target_speed <= 20.0)] < 0).all()
    # checked as any follower is; otherwise as a vehicle that makes room: not at all, or as ASK says
    if checked:
        np.testing.assert_array_equal(mandatory, free)
        np.testing.assert_array_equal(_margin(lat, car, ASK, mandatory_change=True), free)
    else:
        assert np.all(mandatory == np.inf)
        np.testing.assert_array_equal(_margin(lat, car, ASK, mandatory_change=True), _margin(lat, car, RELAXED))
    # the threshold is an option; it takes no negative value
    assert np.all(_margin(lat, car, GapOptions(cut_in_speed=10.0), mandatory_change=True) == np.inf)
    with pytest.raises(ValueError, match="cut_in_speed"):
        _margin(lat, car, GapOptions(cut_in_speed=-1.0), mandatory_change=True)


@pytest.mark.parametrize("dy, length, checked", [(-1.0, 16.5, True), (-6.0, 4.8, True), (-7.0, 4.8, False)])
def test_leaving_a_lane_that_ends_a_vehicle_beside_the_ego_is_checked(dy, length, checked):
    # The ego in lane 2, which ends, changes into lane 1, where a vehicle is beside it or just behind: with
    # alongside_gap 2 m, a truck 16.5 m long whose centre is 1 m behind the ego's (lane drop seed 9417: the ego
    # changed into it) and a car whose box is 1.2 m behind the ego's are checked as any follower; a car 2.2 m behind
    # is taken to make room, as the others behind are. By default (None) none of them is checked.
    lat = _lattice(20.0, lane=2)
    change = lat.target_lateral == LANES[1]
    pos, vel = np.array([[LANES[1], dy]]), np.array([[0.0, 22.0]])
    size = np.array([[length, 2.5]])

    def margin(options=None, **kw):
        return gap_margin(lat, EGO, pos, vel, size, DECEL, options, **kw)

    free = margin()
    assert np.isfinite(free[change]).all() and (free[change & (lat.target_speed <= 20.0)] < 0).all()
    assert np.all(margin(mandatory_change=True) == np.inf)
    mandatory = margin(GapOptions(alongside_gap=2.0), mandatory_change=True)
    if checked:
        np.testing.assert_array_equal(mandatory, free)
    else:
        assert np.all(mandatory == np.inf)
    # the distance is an option (no negative value); at 0 only vehicles whose boxes overlap the ego's along the road
    np.testing.assert_array_equal(
        margin(GapOptions(alongside_gap=0.0), mandatory_change=True), free if length > 5 else np.inf
    )
    with pytest.raises(ValueError, match="alongside_gap"):
        margin(GapOptions(alongside_gap=-1.0), mandatory_change=True)


def test_the_rule_sees_every_vehicle_the_scene_knows_beyond_the_predictors_grid():
    from pip_native.planning.planner import gap_vehicles

    lanes = np.array([1.85, 5.55])
    hist = np.stack((np.full(16, 5.55), 50.0 + 30.0 * np.arange(-15, 1) * 0.2), -1)[None]
    sc = P.scene_from_state(hist, [15], [[4.5, 1.8]], 0, lanes, lane=[2])
    assert gap_vehicles(sc)[0].shape == (0, 2)  # no targets in the grid
    # a car 45 m ahead at 15 m/s, outside the 25 x 5 grid: the scene's vehicles carry it
    sc.meta["vehicles"] = {
        "position": np.array([[5.55, 50.0], [5.55, 95.0]]),
        "velocity": np.array([[0.0, 30.0], [0.0, 15.0]]),
        "size": np.array([[4.5, 1.8], [4.5, 1.8]]),
    }
    pos, vel, size = gap_vehicles(sc)
    np.testing.assert_array_equal(pos, [[5.55, 95.0]])
    np.testing.assert_array_equal(vel, [[0.0, 15.0]])
    planner = P.Planner(build_model("cv"))
    lat = planner.candidates(sc)
    hold = int(np.flatnonzero((lat.lane_offset == 0) & np.isclose(lat.target_speed, 30.0))[0])
    m = gap_margin(lat, sc.ego_size, pos, vel, size, 6.0)
    assert m[hold] < 0  # 40 m is not enough at 30 m/s behind 15 m/s (about 64 m are)
    r = planner.plan(sc)
    assert r.scores.terms["gap_margin"][r.choice] >= 0 or not (r.scores.terms["gap_margin"] >= 0).any()
    sc.meta["vehicles"]["velocity"] = np.zeros((3, 2))
    with pytest.raises(ValueError, match="meta"):
        gap_vehicles(sc)


@pytest.mark.parametrize(
    "vehicles, error, match",
    [
        ([[5.55, 50.0]], ValueError, "must be a dict of position, velocity, size; got list"),
        ({"position": np.zeros((2, 2)), "size": np.ones((2, 2))}, ValueError, r"got \['position', 'size'\]"),
        ({"position": np.zeros((2, 2)), "velocity": "fast", "size": np.ones((2, 2))}, TypeError, "velocity"),
        (
            {"position": np.zeros((2, 2)), "velocity": [[0, 1], [0, np.nan]], "size": np.ones((2, 2))},
            ValueError,
            r"\['velocity'\].*non-finite",
        ),
        ({"position": np.zeros((2, 2)), "velocity": np.zeros((2, 2)), "size": [[1, 2], [3]]}, TypeError, "size"),
        ({"position": 0.0, "velocity": np.zeros((2, 2)), "size": np.ones((2, 2))}, ValueError, "shape"),
        (
            {"position": np.zeros((2, 2), bool), "velocity": np.zeros((2, 2)), "size": np.ones((2, 2))},
            TypeError,
            "position",
        ),
    ],
)
def test_malformed_scene_vehicles_are_refused_by_name(vehicles, error, match):
    from pip_native.planning.planner import gap_vehicles

    lanes = np.array([1.85, 5.55])
    hist = np.stack((np.full(16, 5.55), 50.0 + 30.0 * np.arange(-15, 1) * 0.2), -1)[None]
    sc = P.scene_from_state(hist, [15], [[4.5, 1.8]], 0, lanes, lane=[2])
    sc.meta["vehicles"] = vehicles
    with pytest.raises(error, match=match):
        gap_vehicles(sc)
