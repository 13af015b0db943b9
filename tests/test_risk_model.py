"""The collision-probability risk model of planning.cost: its per-mode risk from the kernel's per-step
probabilities, the first predicted step, the leader / follower / side split and its weights, the safe fallback
(a braking candidate always there, never dropped by restrict_lattice) and the no-leader-collision rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pip_native import planning as P
from pip_native.kernels import LatticeOptions, collision_probability, plan_lattice, quintic_bvp

LANES = np.array([1.85, 5.55, 9.25])
ROAD = (0.0, 11.1)
EGO = np.array([4.8, 1.9])
CAR = np.array([4.8, 1.9])
T = 0.2 * np.arange(1, 26)


def _straight(x=5.55, y0=0.0, v=25.0):
    ego = np.zeros((1, 25, 3))
    ego[0, :, 0], ego[0, :, 1], ego[0, :, 2] = x, y0 + v * T, 0.5 * math.pi
    return ego


def _target(vx=0.0, vy=0.0, sx=0.3, sy=0.6, rho=0.0):
    traj = np.zeros((1, 1, 1, 25, 5))
    traj[..., 0], traj[..., 1], traj[..., 2], traj[..., 3], traj[..., 4] = vx * T, vy * T, sx, sy, rho
    return traj


def test_mode_risk_is_the_discounted_max_of_the_kernel():
    ego, traj = _straight(), _target(vy=18.0, sx=0.4, sy=1.5)
    opts = P.RiskOptions(time_constant=3.0)
    r = P.collision_risk(ego, EGO, traj, [[[0.7]]], [[5.55, 25.0]], [CAR], opts)
    # the kernel on the same boxes: the target's means, heading along the road (it moves straight ahead)
    poses = np.stack([np.full(25, 5.55), 25.0 + 18.0 * T, np.full(25, 0.5 * math.pi)], -1)[None]
    p = collision_probability(ego, EGO, poses, [CAR], np.tile([0.4, 1.5, 0.0], (1, 25, 1)))[0, 0]
    weighted = p * np.exp(-T / 3.0)
    assert r.mode_risk[0, 0, 0] == pytest.approx(weighted.max(), rel=1e-12)
    assert r.risk[0] == pytest.approx(0.7 * weighted.max(), rel=1e-12)
    assert r.risk_step[0, 0, 0] == weighted.argmax()
    assert r.probability[0, 0, 0] == pytest.approx(p.max(), rel=1e-12)
    assert r.first_step[0, 0, 0] == np.flatnonzero(p >= opts.collision_threshold)[0]
    assert P.relations(r.offset, 1.9, 1.9)[0, 0, 0] == P.RELATIONS.index("leader")


def test_probability_grows_with_uncertainty_where_the_boxes_miss():
    """A target one lane over: its means never touch the ego, a wide lateral sigma gives it a probability."""
    ego = _straight(v=20.0)
    near = P.collision_risk(ego, EGO, _target(vy=20.0, sx=0.2), [[[1.0]]], [[9.25, 0.0]], [CAR])
    wide = P.collision_risk(ego, EGO, _target(vy=20.0, sx=2.0), [[[1.0]]], [[9.25, 0.0]], [CAR])
    assert near.risk[0] < 1e-6 < wide.risk[0] < 0.5
    assert P.relations(wide.offset, 1.9, 1.9)[0, 0, 0] == P.RELATIONS.index("side")


def test_skipped_modes_add_nothing():
    r = P.collision_risk(
        _straight(), EGO, np.concatenate([_target()] * 2, axis=2), [[[1e-4, 0.3]]], [[5.55, 20.0]], [CAR]
    )
    assert r.mode_risk[0, 0, 0] == 0 and r.risk_step[0, 0, 0] == -1 and r.first_step[0, 0, 0] == -1
    assert r.risk[0] == pytest.approx(0.3 * r.mode_risk[0, 0, 1])


def test_relations():
    offsets = np.array([[10.0, 0.5], [-8.0, -1.0], [0.5, 3.0], [-20.0, 2.0], [np.nan, np.nan]])
    assert P.relations(offsets, 1.9, 1.9).tolist() == [0, 1, 2, 2, 2]


def test_relations_on_lateral_box_overlap():
    """Leader / follower while the boxes overlap across: |across| < (ego width + target width) / 2, both sides
    of that boundary, both signs, per target width (half a lane, 1.85 m, would call 1.89 m "side")."""
    across = np.array([1.89, 1.91, -1.89, -1.91, 1.9])
    ahead, behind = np.stack([np.full(5, 6.0), across], -1), np.stack([np.full(5, -6.0), across], -1)
    assert P.relations(ahead, 1.9, 1.9).tolist() == [0, 2, 0, 2, 2]
    assert P.relations(behind, 1.9, 1.9).tolist() == [1, 2, 1, 2, 2]
    # per target: a 2.5 m wide truck overlaps up to 2.2 m, a 1.5 m car up to 1.7 m
    pair = np.array([[[6.0, 2.1], [6.0, 2.1]], [[6.0, 1.69], [6.0, 1.71]]])
    assert P.relations(pair, 1.9, np.array([2.5, 1.5])).tolist() == [[0, 2], [0, 2]]


def test_a_cut_in_touching_the_ego_is_a_leader_in_the_scores():
    """score_plans' split uses the boxes' widths: a target 1.88 m across, closing from ahead, is a leader (and
    counts in the no-leader-collision rule), 1.92 m across it is beside."""
    one = LatticeOptions(
        lane_offsets=(0,), lateral_durations=(2.0,), speed_offsets=(0.0,), longitudinal_durations=(2.0,)
    )
    lat = plan_lattice(np.array([5.55, 0, 0, 0, 25.0, 0]), LANES, 1, ROAD, one)
    pred = P.shared_prediction(_target(vy=10.0, sx=0.2)[0], [[1.0]], 1)
    near = P.score_plans(lat, EGO, *pred, [[5.55 + 1.88, 30.0]], [CAR])
    far = P.score_plans(lat, EGO, *pred, [[5.55 + 1.92, 30.0]], [CAR])
    assert near.terms["risk_leader"][0] > 0.05 and near.terms["risk_side"][0] == 0
    assert near.terms["leader_collision"][0] > 0
    assert far.terms["risk_side"][0] > 0 and far.terms["risk_leader"][0] == 0 and far.terms["leader_collision"][0] == 0


def _lattice(v=25.0):
    return plan_lattice(np.array([5.55, 0, 0, 0, v, 0]), LANES, 1, ROAD)


def test_follower_weighs_less_than_a_leader():
    """A mirrored scene: one plan at constant speed, a target 30 m ahead closing at 15 m/s (the ego runs into it)
    or 30 m behind closing at 15 m/s (it runs into the ego); same reactions. The follower's risk is
    risk_follower / risk_leader (0.5 by default) times the leader's."""
    one = LatticeOptions(
        lane_offsets=(0,), lateral_durations=(2.0,), speed_offsets=(0.0,), longitudinal_durations=(2.0,)
    )
    lat = plan_lattice(np.array([5.55, 0, 0, 0, 25.0, 0]), LANES, 1, ROAD, one)
    assert lat.position.shape[0] == 1
    w = P.CostWeights()
    scores = {}
    for name, vy, y0 in (("risk_leader", 10.0, 30.0), ("risk_follower", 40.0, -30.0)):
        pred = P.shared_prediction(_target(vy=vy)[0], [[1.0]], 1)
        scores[name] = P.score_plans(lat, EGO, *pred, [[5.55, y0]], [CAR], weights=w)
    lead, follow = scores["risk_leader"], scores["risk_follower"]
    assert lead.terms["risk_leader"][0] > 0.3 and lead.terms["risk_follower"][0] == 0
    assert follow.terms["risk_follower"][0] == pytest.approx(lead.terms["risk_leader"][0], rel=1e-9)
    assert follow.terms["risk_leader"][0] == 0 and lead.terms["risk_side"][0] == follow.terms["risk_side"][0] == 0
    ratio = w.risk_follower / w.risk_leader
    assert ratio == 0.5
    assert follow.terms["risk"][0] == pytest.approx(ratio * lead.terms["risk"][0], rel=1e-9)


def test_brake_profile_within_limits_and_stops():
    times = 0.2 * np.arange(1, 26)
    y, v, a, j, stop = P.fallback.brake_profile(12.0, 1.0, times, 6.0, 10.0)
    assert np.all(np.diff(y) >= -1e-12) and np.all(v >= 0) and np.all(a >= -6.0 - 1e-12) and np.all(np.abs(j) <= 10.0)
    # the ramp from +1 to -6 m/s^2 takes 0.7 s; then -6 m/s^2: v(0.7) = 12 + 0.7 - 0.5 * 10 * 0.49 = 10.25
    assert stop == pytest.approx(0.7 + 10.25 / 6.0, abs=2e-3)
    assert v[-1] == 0 and y[-1] == pytest.approx(y[times > stop + 0.2][0])


def test_fallback_is_always_a_candidate_and_never_restricted():
    opts = LatticeOptions()
    lat = P.with_fallback(_lattice(), opts)
    fb = P.is_fallback(lat)
    assert fb.sum() == 1 and fb[-1]
    i = lat.position.shape[0] - 1
    assert lat.lane_offset[i] == 0 and lat.target_speed[i] == 0
    np.testing.assert_array_equal(lat.position[i, :, 0], 5.55)
    assert np.all(lat.acceleration[i, :, 1] >= opts.lon_accel_min - 1e-12)

    class Everything:  # an area that forbids every position
        def forbidden(self, position, length, width):
            return np.ones(position.shape[:2], bool)

    kept = P.restrict_lattice(lat, Everything(), *EGO)
    assert P.is_fallback(kept).any()


@pytest.mark.parametrize(
    "x0, vx0, ax0",
    [(5.55, 1.0, 0.0), (6.4, 1.0, 0.5), (4.0, -1.5, 0.0), (7.2, -0.8, -1.0), (5.0, 0.0, 0.0)],
)
def test_fallback_recentres_from_a_sideways_moving_start_within_the_lateral_limits(x0, vx0, ax0):
    """Off-centre and moving sideways: the fallback starts from the ego's lateral state (no jump in x, vx, ax),
    stays within the lattice's lateral acceleration and jerk limits, and ends at rest on the lane centre it names
    (not straddling a marking); its positions follow its velocities; restrict_lattice keeps it."""
    opts = LatticeOptions(include_t0=True)
    state = np.array([x0, vx0, ax0, 0.0, 25.0, 0.0])
    lat = P.with_fallback(plan_lattice(state, LANES, 1, ROAD, opts), opts)
    i = lat.position.shape[0] - 1
    assert P.is_fallback(lat)[i] and lat.target_lateral[i] == LANES[1]
    x, vx, ax, jx = lat.position[i, :, 0], lat.velocity[i, :, 0], lat.acceleration[i, :, 0], lat.jerk[i, :, 0]
    assert (x[0], vx[0], ax[0]) == (x0, vx0, ax0)
    assert np.abs(ax).max() <= opts.lat_accel_max + 1e-9 and np.abs(jx).max() <= opts.lat_jerk_max + 1e-9
    assert x[-1] == pytest.approx(LANES[1], abs=1e-9) and vx[-1] == 0 and ax[-1] == 0
    dt = np.diff(lat.times)
    np.testing.assert_allclose(np.diff(x), 0.5 * (vx[1:] + vx[:-1]) * dt, atol=1e-2)  # trapezoid, |jerk| <= 10
    np.testing.assert_allclose(np.diff(vx), 0.5 * (ax[1:] + ax[:-1]) * dt, atol=0.05)
    vy = lat.velocity[i, :, 1]
    heading = np.where((vx == 0) & (vy == 0), 0.5 * math.pi, np.arctan2(vy, vx))  # along the road once stopped
    np.testing.assert_allclose(lat.heading[i], heading, atol=1e-12)

    class Everything:
        def forbidden(self, position, length, width):
            return np.ones(position.shape[:2], bool)

    kept = P.restrict_lattice(lat, Everything(), *EGO)
    np.testing.assert_array_equal(kept.position[P.is_fallback(kept)][0], lat.position[i])


@pytest.mark.parametrize("v, x0, vx0", [(0.0, 6.4, 0.0), (0.0, 6.4, 0.6), (2.0, 7.0, 0.8), (4.0, 4.2, -1.0)])
def test_a_slow_or_stopped_fallback_settles_sideways_instead_of_sliding_to_the_centre(v, x0, vx0):
    """Re-centring at a crawl or a standstill would move the ego sideways faster than it moves forward (weave seed
    9235: at 0 m/s its box turned across the road into a stopped car): the fallback then brings the lateral motion
    to rest where it is going, within the heading limit wherever the ego moves, holding x at a standstill."""
    opts = LatticeOptions(include_t0=True)
    state = np.array([x0, vx0, 0.0, 0.0, v, 0.0])
    lat = P.with_fallback(plan_lattice(state, LANES, 1, ROAD, opts), opts)
    i = lat.position.shape[0] - 1
    x, vx, vy = lat.position[i, :, 0], lat.velocity[i, :, 0], lat.velocity[i, :, 1]
    assert (x[0], vx[0]) == (x0, vx0) and vx[-1] == 0 and x[-1] != pytest.approx(LANES[1], abs=0.05)
    _, _, _, _, d = P.fallback.settle_profile(x0, vx0, 0.0, lat.times, opts.lat_accel_max, opts.lat_jerk_max)
    assert x[-1] == pytest.approx(x0 + 0.5 * vx0 * d)
    if vx0 == 0.0:
        np.testing.assert_array_equal(x, x0)
        np.testing.assert_array_equal(lat.heading[i], 0.5 * math.pi)  # along the road: the box does not turn
    # (re-centring would have broken the heading limit at some step)
    xr, vxr, _, _, _ = P.fallback.recentre_profile(
        x0, vx0, 0.0, LANES[1], lat.times, opts.lat_accel_max, opts.lat_jerk_max
    )
    assert (np.abs(vxr) > math.tan(math.radians(25.0)) * vy + 1e-6).any()
    # the settled motion is done sooner and sideways less than the re-centring
    assert np.abs(vx).sum() < np.abs(vxr).sum()
    # max_heading_deg None: re-centred as before, whatever the speed; a bad limit is refused by name
    old = P.with_fallback(plan_lattice(state, LANES, 1, ROAD, opts), opts, max_heading_deg=None)
    np.testing.assert_allclose(old.position[-1, :, 0], xr, atol=1e-12)
    with pytest.raises(ValueError, match="max_heading_deg"):
        P.with_fallback(plan_lattice(state, LANES, 1, ROAD, opts), opts, max_heading_deg=95.0)


@pytest.mark.parametrize("v, a, x0, vx0", [(9.9, 0.0, 4.4, -1.5), (12.0, -3.0, 3.9, -1.0), (14.0, -4.0, 4.0, -1.5)])
def test_a_slow_fallback_moving_out_of_its_lane_comes_back_as_far_as_the_heading_limit_allows(v, a, x0, vx0):
    """Lane drop seed 9302: a slow ego half across a marking, moving away from its lane, braking: re-centring breaks
    the heading limit, and settling where the lateral motion goes left the box across the marking in front of a
    faster car in the next lane. The fallback instead comes to rest nearer its lane centre than settling, within
    the lateral limits and the heading limit at every sample, from the ego's lateral state."""
    opts = LatticeOptions(include_t0=True)
    state = np.array([x0, vx0, 0.0, 0.0, v, a])
    lat = P.with_fallback(plan_lattice(state, LANES, 1, ROAD, opts), opts)
    i = lat.position.shape[0] - 1
    assert P.is_fallback(lat)[i] and lat.target_lateral[i] == LANES[1]
    x, vx, ax, jx = lat.position[i, :, 0], lat.velocity[i, :, 0], lat.acceleration[i, :, 0], lat.jerk[i, :, 0]
    vy = lat.velocity[i, :, 1]
    assert (x[0], vx[0], ax[0]) == (x0, vx0, 0.0) and vx[-1] == 0.0 and ax[-1] == 0.0
    assert np.abs(ax).max() <= opts.lat_accel_max * (1 + 1e-9) and np.abs(jx).max() <= opts.lat_jerk_max * (1 + 1e-9)
    assert (np.abs(vx) <= math.tan(math.radians(25.0)) * vy + 1e-6).all()
    limits = opts.lat_accel_max, opts.lat_jerk_max
    xr, vxr, _, _, _ = P.fallback.recentre_profile(x0, vx0, 0.0, LANES[1], lat.times, *limits)
    assert (np.abs(vxr) > math.tan(math.radians(25.0)) * vy + 1e-6).any()  # re-centring breaks the limit
    xs, _, _, _, _ = P.fallback.settle_profile(x0, vx0, 0.0, lat.times, *limits)
    assert abs(x[-1] - LANES[1]) < abs(xs[-1] - LANES[1]) - 0.1
    # the same profile from the function itself; None where nothing keeps the heading (a standstill, moving)
    got = P.fallback.toward_lane_profile(x0, vx0, 0.0, LANES[1], lat.times, vy, *limits, 25.0)
    np.testing.assert_array_equal(got[0], x)
    assert P.fallback.toward_lane_profile(x0, vx0, 0.0, LANES[1], lat.times, 0.0 * vy, *limits, 25.0) is None


def test_a_fast_fallback_still_recentres():
    opts = LatticeOptions(include_t0=True)
    state = np.array([6.6, 0.7, 0.0, 0.0, 12.0, 0.0])  # half a lane off at 12 m/s: re-centring stays within 25 deg
    lat = P.with_fallback(plan_lattice(state, LANES, 1, ROAD, opts), opts)
    assert lat.position[-1, -1, 0] == pytest.approx(LANES[1], abs=1e-9)


def test_recentre_profile_is_the_shortest_within_limits():
    fine = np.linspace(0.0, 6.0, 6001)
    x, vx, ax, jx, d = P.fallback.recentre_profile(6.4, 1.0, 0.0, 5.55, fine, 3.0, 10.0)
    assert np.abs(ax).max() <= 3.0 + 1e-9 and np.abs(jx).max() <= 10.0 + 1e-9 and np.all(x[fine >= d] == 5.55)
    # 0.05 s shorter breaks a limit
    c = quintic_bvp([[6.4, 1.0, 0.0]], [[5.55, 0.0, 0.0]], [d - 0.05])
    t = np.linspace(0.0, d - 0.05, 4001)
    poly = np.polynomial.polynomial
    peak_a, peak_j = (np.abs(poly.polyval(t, poly.polyder(c[0], k))).max() for k in (2, 3))
    assert peak_a > 3.0 or peak_j > 10.0
    # |ax0| above the limit: no duration is within it; the acceleration then only decays and the jerk is in it
    _, _, ax, jx, _ = P.fallback.recentre_profile(5.55, 0.3, 4.0, 5.55, fine, 3.0, 10.0)
    assert np.abs(ax).max() == pytest.approx(4.0) and np.abs(jx).max() <= 10.0 + 1e-9


def test_choice_never_prefers_a_leader_collision():
    """A leader stopped 40 m ahead, certain; progress weighted so high that the plain cost would run into it:
    the choice is a plan without a predicted leader collision (the fallback brakes in time)."""
    lat = P.with_fallback(
        plan_lattice(np.array([5.55, 0, 0, 0, 15.0, 0]), LANES, 1, ROAD, LatticeOptions(lane_offsets=(0,)))
    )
    n = lat.position.shape[0]
    traj, prob = P.shared_prediction(_target(sx=0.1, sy=0.2)[0], [[1.0]], n)
    weights = P.CostWeights(risk=0.01, progress=100.0, risk_slack=None)
    s = P.score_plans(lat, EGO, traj, prob, [[5.55, 40.0]], [CAR], weights=weights)
    leader, threshold = s.terms["leader_collision"], P.RiskOptions().collision_threshold
    assert (leader >= threshold).any() and (leader < threshold).any()
    assert leader[s.choice] < threshold
    assert int(np.argmin(s.cost)) != s.choice  # the plain lowest cost would have hit it


def test_boxes_model_kept_and_options_checked():
    ego, traj = _straight(), _target(vy=15.0)
    boxes = P.collision_risk(ego, EGO, traj, [[[1.0]]], [[5.55, 20.0]], [CAR], P.RiskOptions(model="boxes"))
    assert boxes.first_step[0, 0, 0] >= 0 and boxes.probability[0, 0, 0] == 1.0
    assert boxes.mode_risk[0, 0, 0] == pytest.approx(math.exp(-0.2 * (boxes.first_step[0, 0, 0] + 1) / 4.0))
    for bad, match in (({"model": "maybe"}, "options.model"), ({"collision_threshold": 0.0}, "collision_threshold")):
        with pytest.raises(ValueError, match=match):
            P.collision_risk(ego, EGO, traj, [[[1.0]]], [[5.55, 20.0]], [CAR], P.RiskOptions(**bad))
