"""Collision risk and cost of candidate plans: collisions against shapely on hand-built boxes, the time discount and
mode handling, hand-built traffic scenes in which the choice must be safe, progress preferred when nothing is in
the way, and the argument contract."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import shapely

from pip_native import planning as P
from pip_native.kernels import LatticeOptions, plan_lattice

LANES = np.array([1.85, 5.55, 9.25])  # three 3.7 m lanes, x to the right
ROAD = (0.0, 11.1)
EGO = np.array([4.8, 1.9])
CAR = np.array([4.8, 1.9])
#: the grown-box risk model, which most of these tests check exactly (tests/test_risk_model.py: the probability one)
BOXES = P.RiskOptions(model="boxes")
T = 0.2 * np.arange(1, 26)


def _box(x, y, heading, length, width):
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = 0.5 * length, 0.5 * width
    return shapely.Polygon(
        [
            (x + c * hl - s * hw, y + s * hl + c * hw),
            (x - c * hl - s * hw, y - s * hl + c * hw),
            (x - c * hl + s * hw, y - s * hl - c * hw),
            (x + c * hl + s * hw, y + s * hl - c * hw),
        ]
    )


def _cv_target(x, y, vx=0.0, vy=0.0, sx=0.3, sy=0.6):
    """(1, 25, 5) relative constant-velocity mode of a target at (x, y)."""
    mode = np.zeros((1, 25, 5))
    mode[0, :, 0], mode[0, :, 1] = vx * T, vy * T
    mode[0, :, 2], mode[0, :, 3] = sx, sy
    return mode


# -------------------------------------------------------------------------------------------- collision


def test_collision_against_shapely(rng):
    """First colliding steps of hand-built ego plans and grown target boxes against shapely polygons."""
    n, m, k = 4, 3, 2
    # Ego plans: straight in lane 1, a left lane change (heading off pi/2), braking, a fast one.
    x = np.stack([np.full(25, 5.55), 5.55 - 3.7 * np.clip(T / 3.0, 0, 1), np.full(25, 5.55), np.full(25, 5.55)])
    y = np.stack([25 * T, 25 * T, 25 * T - 2.0 * T**2, 32 * T])
    vx = np.gradient(x, 0.2, axis=1)
    vy = np.gradient(y, 0.2, axis=1)
    ego = np.stack([x, y, np.arctan2(vy, vx)], axis=-1)
    pos = np.array([[5.55, 30.0], [1.85, 5.0], [9.25, -20.0]])
    traj = np.zeros((n, m, k, 25, 5))
    traj[:, 0, 0] = _cv_target(0, 0, vy=15.0)[0]  # slow leader
    traj[:, 0, 1] = _cv_target(0, 0, vx=0.9, vy=14.0, sx=0.5, sy=1.0)[0]  # leader drifting right
    traj[:, 1, 0] = _cv_target(0, 0, vy=25.0)[0]  # alongside on the left
    traj[:, 1, 1] = _cv_target(0, 0, vx=0.8, vy=24.0)[0]  # ... cutting in
    traj[:, 2, 0] = _cv_target(0, 0, vy=30.0)[0]  # coming from behind on the right
    traj[:, 2, 1] = _cv_target(0, 0, vx=-1.2, vy=31.0, sx=0.8, sy=0.2)[0]
    traj[..., 2:4] *= rng.uniform(0.5, 1.5, (n, m, k, 1, 2))
    traj[..., 4] = rng.uniform(-0.6, 0.6, (n, m, k, 1))
    prob = rng.dirichlet([1, 1], (n, m))
    prob[3, 2] = [1.0, 0.0]  # a zero-probability mode is never checked
    size = np.array([[4.8, 1.9], [5.2, 2.0], [12.0, 2.5]])
    for sigma in ("axis", "min", "max", "lateral"):
        opts = P.RiskOptions(model="boxes", sigma_scale=1.0, sigma=sigma, time_constant=3.0)
        got = P.collision_risk(ego, EGO, traj, prob, pos, size, opts)
        want = np.full((n, m, k), -1)
        for i in range(n):
            for j in range(m):
                mean = pos[j] + traj[i, j, :, :, :2]  # (K, 25, 2)
                prev = np.concatenate([np.broadcast_to(pos[j], (k, 1, 2)), mean[:, :-1]], axis=1)
                head = np.arctan2(*(mean - prev).transpose(2, 0, 1)[::-1])
                sx, sy, rho = traj[i, j, ..., 2], traj[i, j, ..., 3], traj[i, j, ..., 4]
                sig = {"min": np.minimum, "max": np.maximum}.get(sigma, lambda a, b: a)(sx, sy)
                grow_l = grow_w = sig
                if sigma == "axis":  # the covariance's standard deviation along and across each box's heading
                    cov = np.stack([np.stack([sx * sx, rho * sx * sy], -1), np.stack([rho * sx * sy, sy * sy], -1)], -1)
                    u = np.stack([np.cos(head), np.sin(head)], -1)
                    v = np.stack([-np.sin(head), np.cos(head)], -1)
                    grow_l = np.sqrt(np.einsum("...a,...ab,...b->...", u, cov, u))
                    grow_w = np.sqrt(np.einsum("...a,...ab,...b->...", v, cov, v))
                for q in range(k):
                    if prob[i, j, q] < opts.min_mode_prob:
                        continue
                    for s in range(25):
                        a = _box(*ego[i, s], *EGO)
                        b = _box(*mean[q, s], head[q, s], size[j, 0] + 2 * grow_l[q, s], size[j, 1] + 2 * grow_w[q, s])
                        if a.intersects(b):
                            want[i, j, q] = s
                            break
        np.testing.assert_array_equal(got.first_step, want)
        assert (want >= 0).any() and (want < 0).any()
        expect = np.where(want >= 0, prob * np.exp(-0.2 * (want + 1) / 3.0), 0.0).sum(axis=(1, 2))
        np.testing.assert_allclose(got.risk, expect, rtol=1e-12)
        assert not got.checked[3, 2, 1] and got.first_step[3, 2, 1] == -1


def test_risk_is_probability_times_discount():
    ego = np.stack([np.full(25, 5.55), 25 * T, np.full(25, math.pi / 2)], axis=-1)[None]
    # a stopped car 20.4 m ahead: boxes touch when the ego has covered 20.4 - 4.8 = 15.6 m, at 0.624 s: step 3
    traj = np.concatenate([_cv_target(0, 0), _cv_target(0, 0)], axis=0)[None, None]
    traj[..., 2:4] = 0.0
    traj[0, 0, 1, :, 0] = 3.7  # the second mode is in the next lane
    for p_hit in (0.25, 0.8):
        prob = np.array([[[p_hit, 1 - p_hit]]])
        r = P.collision_risk(
            ego, EGO, traj, prob, [[5.55, 20.4]], [CAR], P.RiskOptions(time_constant=2.0, model="boxes")
        )
        assert r.first_step.tolist() == [[[3, -1]]]
        np.testing.assert_allclose(r.risk, [p_hit * math.exp(-0.8 / 2.0)], rtol=1e-14)
    # negligible modes are skipped: no risk even though it collides
    r = P.collision_risk(ego, EGO, traj, np.array([[[1e-4, 1 - 1e-4]]]), [[5.55, 20.4]], [CAR], BOXES)
    assert r.risk[0] == 0 and r.first_step[0, 0, 0] == -1
    # sigma grows the box: a car 2.4 m to the side (1.9 m between the sides at sigma 0) is hit with k sigma = 1 m
    side = np.zeros((1, 1, 1, 25, 5))
    side[..., 1] = 25 * T
    r0 = P.collision_risk(ego, EGO, side, [[[1.0]]], [[7.95, 0.0]], [CAR], BOXES)
    side[..., 2:4] = 1.0
    r1 = P.collision_risk(ego, EGO, side, [[[1.0]]], [[7.95, 0.0]], [CAR], BOXES)
    assert r0.first_step[0, 0, 0] == -1 and r1.first_step[0, 0, 0] == 0
    assert r1.risk[0] == pytest.approx(math.exp(-0.2 / 4.0))


def test_stopped_target_points_along_the_road():
    traj = np.zeros((1, 1, 1, 25, 5))
    poses = P.target_poses(traj[0], np.array([[3.0, 7.0]]))
    np.testing.assert_array_equal(poses[..., 2], math.pi / 2)
    np.testing.assert_array_equal(poses[..., :2], np.broadcast_to([3.0, 7.0], (1, 1, 25, 2)))


# ------------------------------------------------------------------------------------------- the choice


def _scene(targets, state=(5.55, 0, 0, 0, 25.0, 0), lane=1, options=None):
    """Lattice from ``state`` and a shared constant-velocity prediction of ``targets`` [(x, y, vx, vy)]."""
    lat = plan_lattice(np.array(state, dtype=float), LANES, lane, ROAD, options)
    n = lat.position.shape[0]
    pos = np.array([[t[0], t[1]] for t in targets]).reshape(-1, 2)
    traj = np.stack([_cv_target(*t) for t in targets]) if targets else np.zeros((0, 1, 25, 5))
    prob = np.ones((len(targets), 1))
    traj_n, prob_n = P.shared_prediction(traj, prob, n)
    sizes = np.broadcast_to(CAR, (len(targets), 2))
    return lat, P.score_plans(lat, EGO, traj_n, prob_n, pos, sizes, risk_options=BOXES)


def _straight_keep_speed(lat):
    rows = np.flatnonzero((lat.lane_offset == 0) & (lat.target_speed == 25.0))
    assert rows.size == 1  # the other durations are duplicates of it
    return int(rows[0])


def test_slower_leader_the_chosen_plan_is_safe():
    lat, s = _scene([(5.55, 30.0, 0.0, 15.0)])  # 30 m ahead in our lane, 10 m/s slower
    keep = _straight_keep_speed(lat)
    assert s.terms["risk"][keep] > 0.3 and (s.first_step[keep] >= 0).all()
    c = s.choice
    assert s.terms["risk"][c] == 0 and (s.first_step[c] < 0).all()
    assert lat.lane_offset[c] != 0 or lat.target_speed[c] < 25.0
    assert s.cost[c] == s.cost.min() and s.cost[c] < s.cost[keep]


def test_boxed_in_the_chosen_plan_brakes():
    # slower leader, and a car beside us in each neighbouring lane: only braking in the lane is safe.
    lat, s = _scene([(5.55, 30.0, 0.0, 15.0), (1.85, 0.0, 0.0, 25.0), (9.25, 0.0, 0.0, 25.0)])
    c = s.choice
    assert s.terms["risk"][c] == 0
    assert lat.lane_offset[c] == 0 and lat.target_speed[c] < 25.0
    # changing lane without braking runs into a neighbour (braking first, then slipping in behind it, can be safe)
    changes = (lat.lane_offset != 0) & (lat.target_speed >= 25.0)
    assert changes.sum() > 10 and (s.terms["risk"][changes] > 0).all()


def test_nothing_in_the_way_progress_wins():
    for targets in ([], [(9.25, -60.0, 0.0, 20.0)]):  # no one, or someone far behind in another lane
        lat, s = _scene(targets)
        c = s.choice
        assert np.all(s.terms["risk"] == 0)
        assert lat.lane_offset[c] == 0 and lat.target_speed[c] == lat.target_speed.max() == 30.0
        assert s.terms["progress"][c] == pytest.approx(s.terms["progress"].max(), abs=1.0)
        assert s.reference_progress == pytest.approx(s.terms["progress"].max())


def test_cost_terms_add_up_and_records():
    lat, s = _scene([(5.55, 30.0, 0.0, 15.0)])
    w = s.weights
    total = (
        w.risk * s.terms["risk"]
        - w.progress * s.terms["progress"] / s.reference_progress
        + w.jerk * s.terms["jerk"]
        + w.lat_accel * s.terms["lat_accel"]
        + w.lane * s.terms["lane"]
    )
    np.testing.assert_allclose(s.cost, total, rtol=1e-12)
    np.testing.assert_allclose(sum(s.weighted.values()), s.cost, rtol=1e-12)
    rec = s.records()
    assert rec.dtype.names == (
        "cost",
        "risk",
        "risk_leader",
        "risk_follower",
        "risk_side",
        "leader_collision",
        "lane_end",
        "progress",
        "jerk",
        "lat_accel",
        "lane",
    )
    assert int(np.argmin(rec["cost"])) == s.choice
    # hand checks of two terms: the progress of a candidate, the lane term of the straight plan
    keep = _straight_keep_speed(lat)
    assert s.terms["progress"][keep] == pytest.approx(125.0)
    assert s.terms["lane"][keep] == 0 and s.terms["jerk"][keep] == 0 and s.terms["lat_accel"][keep] == 0
    # a lane change costs lane and comfort terms
    change = np.flatnonzero((lat.lane_offset == -1) & (lat.lateral_duration == 4.0) & (lat.target_speed == 25))[0]
    assert s.terms["lane"][change] > 0.5 and s.terms["lat_accel"][change] > 0 and s.terms["jerk"][change] > 0
    # an explicit preferred lateral position (the left lane) makes the left-lane plans cheaper
    traj_n, prob_n = P.shared_prediction(np.zeros((0, 1, 25, 5)), np.zeros((0, 1)), lat.position.shape[0])
    s_left = P.score_plans(lat, EGO, traj_n, prob_n, np.zeros((0, 2)), np.zeros((0, 2)), preferred_lateral=1.85)
    assert s_left.terms["lane"][change] < s_left.terms["lane"][keep]


def test_lattice_with_t0_scores_the_same():
    targets = [(5.55, 30.0, 0.0, 15.0)]
    lat, s = _scene(targets)
    lat0, s0 = _scene(targets, options=LatticeOptions(include_t0=True))
    assert s0.choice == s.choice
    np.testing.assert_allclose(s0.cost, s.cost, rtol=1e-12)
    np.testing.assert_array_equal(s0.first_step, s.first_step)


def test_per_candidate_predictions_are_used():
    """A target whose predicted reaction depends on the plan: it brakes for the plans that keep the lane (PiP's
    point), so their risk vanishes, and keeps its speed otherwise."""
    lat = plan_lattice(np.array([5.55, 0, 0, 0, 25.0, 0]), LANES, 1, ROAD)
    n = lat.position.shape[0]
    traj = np.broadcast_to(_cv_target(0, 0, vy=25.0)[None], (n, 1, 1, 25, 5)).copy()  # same lane, just ahead
    yielding = lat.lane_offset == 0
    traj[yielding, 0, 0, :, 1] = 40.0 * T  # the target pulls away from those plans
    pos = np.array([[5.55, 6.0]])
    traj[~yielding, 0, 0, :, 1] = 15.0 * T
    s = P.score_plans(lat, EGO, traj, np.ones((n, 1, 1)), pos, [CAR], risk_options=BOXES)
    assert np.all(s.terms["risk"][yielding] == 0)
    assert np.all(s.terms["risk"][~yielding] > 0)


def test_shared_prediction_is_a_view():
    traj = np.random.default_rng(0).normal(size=(3, 6, 25, 5))
    prob = np.full((3, 6), 1 / 6)
    t, p = P.shared_prediction(traj, prob, 7)
    assert t.shape == (7, 3, 6, 25, 5) and p.shape == (7, 3, 6)
    assert np.shares_memory(t, traj) and not t.flags.writeable
    np.testing.assert_array_equal(t[4], traj)


def test_constant_velocity_model_as_the_fixed_prediction():
    """The models' Prediction (torch) goes straight in: the constant-velocity baseline planner."""
    torch = pytest.importorskip("torch")
    from pip_native.models.cv import ConstantVelocity

    hist = torch.zeros(1, 16, 2)
    hist[0, :, 1] = 15.0 * 0.2 * torch.arange(-15, 1, dtype=torch.float32)  # 15 m/s, relative to the last point
    # the model reads only the batch's target histories (a Batch's field; here the one field alone)
    pred = ConstantVelocity(sigma0=0.1, sigma_rate=0.1)(SimpleNamespace(target_hist=hist))
    lat = plan_lattice(np.array([5.55, 0, 0, 0, 25.0, 0]), LANES, 1, ROAD)
    traj, prob = P.shared_prediction(pred.traj[0:1], pred.mode_prob[0:1], lat.position.shape[0])
    s = P.score_plans(lat, EGO, traj, prob, [[5.55, 30.0]], [CAR], risk_options=BOXES)
    keep = _straight_keep_speed(lat)
    assert s.terms["risk"][keep] > 0 and s.terms["risk"][s.choice] == 0


def test_empty_lattice_has_no_choice():
    lat = plan_lattice(np.array([5.55, 0, 0, 0, 20.0, -8.0]), LANES, 1, ROAD)
    assert lat.position.shape[0] == 0
    traj, prob = P.shared_prediction(_cv_target(5.55, 30.0)[None], np.ones((1, 1)), 0)
    s = P.score_plans(lat, EGO, traj, prob, [[5.55, 30.0]], [CAR], risk_options=BOXES)
    assert s.choice == -1 and s.cost.shape == (0,)


# ------------------------------------------------------------------------------------------------ contract


def _risk_args(**over):
    n, m, k = 2, 1, 2
    ego = np.stack([np.full(25, 5.55), 25 * T, np.full(25, math.pi / 2)], axis=-1)[None].repeat(n, 0)
    args = dict(
        ego_poses=ego,
        ego_size=EGO,
        traj=np.zeros((n, m, k, 25, 5)),
        mode_prob=np.full((n, m, k), 0.5),
        target_position=np.array([[5.55, 30.0]]),
        target_size=np.array([CAR]),
    )
    args.update(over)
    return args


@pytest.mark.parametrize(
    "over, match",
    [
        ({"traj": np.zeros((3, 1, 2, 25, 5))}, "`traj` has 3 candidates; the plans have 2"),
        ({"traj": np.zeros((2, 1, 2, 24, 5))}, "`traj` has 24 steps; the plans have 25"),
        ({"traj": np.zeros((2, 1, 2, 25, 4))}, r"`traj` must have shape \(N, M, K, T, 5\)"),
        ({"traj": np.full((2, 1, 2, 25, 5), np.nan)}, "`traj` has a non-finite value"),
        ({"traj": np.full((2, 1, 2, 25, 5), -1.0)}, "`traj` has a negative sigma"),
        ({"mode_prob": np.full((2, 1, 3), 0.3)}, r"`mode_prob` must have shape \(2, 1, 2\)"),
        ({"mode_prob": np.full((2, 1, 2), 1.5)}, "`mode_prob` must be probabilities"),
        ({"target_position": np.zeros((2, 2))}, r"`target_position` must have shape \(1, 2\)"),
        ({"target_size": np.array([[4.8, 0.0]])}, "`target_size` must be > 0"),
        ({"ego_size": np.array([4.8, -1.0])}, "`ego_size` must be > 0"),
        ({"ego_poses": np.zeros((2, 25, 2))}, r"`ego_poses` must have shape \(N, T, 3\)"),
    ],
)
def test_risk_bad_input(over, match):
    with pytest.raises(ValueError, match=match):
        P.collision_risk(**_risk_args(**over))


@pytest.mark.parametrize(
    "options, match",
    [
        (P.RiskOptions(sigma="median"), "`options.sigma` must be one of"),
        (P.RiskOptions(sigma_scale=-1.0), "`options.sigma_scale` must be >= 0"),
        (P.RiskOptions(min_mode_prob=2.0), r"`options.min_mode_prob` must be in \[0, 1\]"),
        (P.RiskOptions(time_constant=0.0), "`options.time_constant` must be > 0"),
        (P.RiskOptions(threads=0), "`options.threads` must be >= 1"),
        (P.RiskOptions(threads=1000), "`options.threads` must be at most 256"),
    ],
)
def test_risk_bad_options(options, match):
    with pytest.raises(ValueError, match=match):
        P.collision_risk(**_risk_args(), options=options)


def test_risk_threads_default_to_torchs_and_change_nothing(monkeypatch):
    import torch

    from pip_native.planning import cost

    seen = []
    kernel = cost.collision_probability
    monkeypatch.setattr(cost, "collision_probability", lambda *a, threads: seen.append(threads) or kernel(*a))
    base = P.collision_risk(**_risk_args())
    assert seen == [torch.get_num_threads()]
    for threads in (1, 3):
        r = P.collision_risk(**_risk_args(), options=P.RiskOptions(threads=threads))
        assert seen[-1] == threads
        np.testing.assert_array_equal(r.risk, base.risk)
    with pytest.raises(TypeError, match="`options.threads` must be a number"):
        P.collision_risk(**_risk_args(), options=P.RiskOptions(threads="2"))


def test_score_bad_input():
    lat = plan_lattice(np.array([5.55, 0, 0, 0, 25.0, 0]), LANES, 1, ROAD)
    n = lat.position.shape[0]
    traj, prob = P.shared_prediction(_cv_target(0, 0)[None], np.ones((1, 1)), n)
    with pytest.raises(TypeError, match="`plans` must be a Lattice"):
        P.score_plans(lat.position, EGO, traj, prob, [[5.55, 30.0]], [CAR])
    with pytest.raises(ValueError, match="`weights.risk` must be >= 0"):
        P.score_plans(lat, EGO, traj, prob, [[5.55, 30.0]], [CAR], weights=P.CostWeights(risk=-1.0))
    with pytest.raises(ValueError, match="`weights.lane_width` must be > 0"):
        P.score_plans(lat, EGO, traj, prob, [[5.55, 30.0]], [CAR], weights=P.CostWeights(lane_width=0.0))
    with pytest.raises(ValueError, match="`preferred_lateral` must be a float or have shape"):
        P.score_plans(lat, EGO, traj, prob, [[5.55, 30.0]], [CAR], preferred_lateral=np.zeros(3))
    with pytest.raises(ValueError, match="use shared_prediction"):
        P.score_plans(lat, EGO, traj[:3], prob[:3], [[5.55, 30.0]], [CAR])


# ------------------------------------------------------------------------------- safety first, robust reactions


def test_risk_slack_keeps_progress_from_buying_risk():
    """A leader 30 m ahead, 10 m/s slower, only in its most probable mode with p = 0.3 (else it pulls away): with
    a large risk slack (the plain lowest cost: progress outweighs a small risk), the choice may keep some risk;
    with the default slack it is within that slack of the least risky candidate."""
    lat = plan_lattice(
        np.array([5.55, 0, 0, 0, 25.0, 0]), LANES, 1, ROAD, LatticeOptions(lane_offsets=(0,), lateral_durations=(3.0,))
    )
    n = lat.position.shape[0]
    traj = np.concatenate([_cv_target(0, 0, vy=15.0), _cv_target(0, 0, vy=40.0)])[None]
    prob = np.array([[0.3, 0.7]])
    traj_n, prob_n = P.shared_prediction(traj, prob, n)
    args = (lat, EGO, traj_n, prob_n, [[5.55, 30.0]], [CAR])
    loose = P.RiskOptions(model="boxes", collision_threshold=1.0)  # p = 0.3: no predicted leader collision
    plain = P.score_plans(*args, weights=P.CostWeights(risk=1.0, risk_slack=None), risk_options=loose)
    safe = P.score_plans(*args, weights=P.CostWeights(risk=1.0), risk_options=loose)
    assert plain.choice == int(np.argmin(plain.cost))
    risk = safe.terms["risk"]
    slack = P.CostWeights().risk_slack
    assert risk[plain.choice] > risk.min() + slack  # the plain choice buys progress with risk
    assert risk[safe.choice] <= risk.min() + slack
    eligible = np.flatnonzero(risk <= risk.min() + slack)
    assert safe.cost[safe.choice] == safe.cost[eligible].min()
    np.testing.assert_array_equal(safe.cost, plain.cost)  # the slack changes the choice, not the costs


def test_robust_reactions_take_the_larger_risk():
    """The target yields to the plans that keep the lane (their own prediction says safe), but under the ego's
    default continuation it keeps its slow speed: with the default prediction their risk is that one's."""
    lat = plan_lattice(np.array([5.55, 0, 0, 0, 25.0, 0]), LANES, 1, ROAD)
    n = lat.position.shape[0]
    traj = np.broadcast_to(_cv_target(0, 0, vy=15.0)[None], (n, 1, 1, 25, 5)).copy()
    yielding = lat.lane_offset == 0
    traj[yielding, 0, 0, :, 1] = 40.0 * T
    args = (lat, EGO, traj, np.ones((n, 1, 1)), [[5.55, 20.0]], [CAR])
    trust = P.score_plans(*args)
    robust = P.score_plans(*args, default_prediction=(_cv_target(0, 0, vy=15.0)[None], np.ones((1, 1))))
    assert np.all(trust.terms["risk"][yielding] == 0) and "risk_default" not in trust.terms
    np.testing.assert_array_equal(robust.terms["risk_plan"], trust.terms["risk"])
    np.testing.assert_array_equal(
        robust.terms["risk"], np.maximum(robust.terms["risk_plan"], robust.terms["risk_default"])
    )
    assert np.all(robust.terms["risk"][yielding & (lat.target_speed >= 20)] > 0)
    assert robust.terms["risk"][robust.choice] <= robust.terms["risk"].min() + 0.05


def test_risk_options_reactions_is_checked():
    with pytest.raises(ValueError, match="`options.reactions` must be one of"):
        P.collision_risk(**_risk_args(), options=P.RiskOptions(reactions="hope"))


def test_a_shared_prediction_scores_like_its_copy():
    """A shared_prediction view is checked once, on the kernel's shared path: the same risk, first steps and
    checked modes as the materialised (N, M, K, T, 5) copy, for every sigma mode."""
    lat = plan_lattice(np.array([5.55, 0, 0, 0, 25.0, 0]), LANES, 1, ROAD)
    n = lat.position.shape[0]
    traj = np.stack(
        [
            np.concatenate([_cv_target(0, 0, vy=v), _cv_target(0, 0, vx=0.7, vy=v, sx=0.5, sy=1.5)])
            for v in (15.0, 25.0, 30.0)
        ]
    )
    traj[..., 4] = 0.3
    prob = np.array([[0.9, 0.1], [0.5, 0.5], [1.0, 0.0]])
    pos = np.array([[5.55, 30.0], [1.85, 2.0], [9.25, -15.0]])
    view = P.shared_prediction(traj, prob, n)
    assert view[0].strides[0] == 0
    for sigma in P.SIGMA_MODES:
        opts = P.RiskOptions(sigma=sigma)
        a = P.collision_risk(lat.poses(), EGO, *view, pos, np.tile(CAR, (3, 1)), opts)
        b = P.collision_risk(lat.poses(), EGO, np.array(view[0]), np.array(view[1]), pos, np.tile(CAR, (3, 1)), opts)
        np.testing.assert_array_equal(a.first_step, b.first_step)
        np.testing.assert_array_equal(a.risk, b.risk)
        np.testing.assert_array_equal(a.checked, b.checked)
        assert (a.first_step >= 0).any() and (a.first_step < 0).any()


def test_the_lane_end_rule_counts_a_plan_that_stays_in_an_ending_lane_by_the_room_left_now():
    from pip_native.planning.cost import first_past_lane_end, lane_end_term

    lanes, ends, length, dt = np.array([1.85, 5.55]), np.array([np.inf, 200.0]), 4.5, 0.2
    tau = P.RiskOptions().time_constant

    def straight(x, y0, v):
        return np.stack([np.full(T.shape, x), y0 + v * T], -1)

    change = straight(5.55, 100.0, 15.0)
    change[:, 0] = 5.55 - 3.7 * np.clip(T / 4.0, 0.0, 1.0)  # into the lane that goes on within 4 s
    pos = np.stack(
        [
            straight(5.55, 120.0, 20.0),  # its front passes the end at 3.89 s: the step at 4.0 s
            straight(5.55, 0.0, 10.0),  # its front 197.75 m before the end now: 19.775 s at 10 m/s
            straight(5.55, 0.0, 30.0),  # as fast as it goes: the same
            straight(5.55, 180.0, 0.0),  # stopped 17.75 m before the end: not before the horizon
            straight(1.85, 180.0, 20.0),  # in the lane that does not end
            change,
        ]
    )
    start = np.array([120.0, 0.0, 0.0, 180.0, 180.0, 100.0])
    term = lane_end_term(pos, start, lanes, ends, length, dt, P.RiskOptions())
    np.testing.assert_allclose(
        term, [math.exp(-4.0 / tau), math.exp(-19.775 / tau), math.exp(-19.775 / tau), math.exp(-5.0 / tau), 0, 0]
    )
    assert term[3] > term[1]  # the nearer the end, the more staying in its lane counts
    assert term[1] == term[2]  # and slowing down in it does not lower that
    off = lane_end_term(pos, start, lanes, ends, length, dt, P.RiskOptions(lane_end_speed=None))
    np.testing.assert_allclose(off, [math.exp(-4.0 / tau), 0.0, 0.0, 0.0, 0.0, 0.0])
    assert first_past_lane_end(pos, lanes, ends, length).tolist() == [19, -1, -1, -1, -1, -1]
    # in score_plans: a lattice in an ending lane gets the tail in its risk
    lat = plan_lattice(np.array([5.55, 0, 0, 150.0, 8.0, 0]), lanes, 1, (0.0, 7.4))
    n = lat.position.shape[0]
    traj, prob = np.zeros((n, 0, 1, 25, 5)), np.zeros((n, 0, 1))
    s = P.score_plans(lat, EGO, traj, prob, np.zeros((0, 2)), np.zeros((0, 2)), lane_ends=[np.inf, 200.0])
    stays = lat.lane_offset == 0
    assert (s.terms["lane_end"][stays] > 0).all() and (s.terms["lane_end"][lat.lane_offset == -1] == 0).all()
    kept = stays & (first_past_lane_end(lat.position[:, 1:], lanes, ends, length) < 0)  # stay and stop before the end
    assert kept.sum() >= 2
    np.testing.assert_allclose(s.terms["lane_end"][kept], math.exp(-5.0 / tau))  # 47.75 m now: the horizon's
    np.testing.assert_allclose(s.terms["risk"], s.terms["lane_end"])
    with pytest.raises(ValueError, match="lane_end_speed"):
        P.score_plans(
            lat, EGO, traj, prob, np.zeros((0, 2)), np.zeros((0, 2)), risk_options=P.RiskOptions(lane_end_speed=0.0)
        )


@pytest.mark.parametrize(
    "change, error, match",
    [
        ({"start": np.zeros(3)}, ValueError, r"`start` must have shape \(2,\)"),
        ({"start": 0.0}, ValueError, "`start` must have shape"),
        ({"start": np.array([0.0, np.nan])}, ValueError, "`start` has a non-finite"),
        ({"position": np.zeros((2, 25))}, ValueError, "`position` must have shape"),
        ({"lanes": np.zeros(0)}, ValueError, "`lanes` must hold at least one"),
        ({"lane_ends": np.array([np.inf])}, ValueError, "`lane_ends` must have shape"),
        ({"lane_ends": np.array([np.inf, np.nan])}, ValueError, "`lane_ends` has a NaN"),
        ({"length": 0.0}, ValueError, "`length` must be > 0"),
        ({"dt": -0.2}, ValueError, "`dt` must be > 0"),
        ({"options": {"time_constant": 1.0}}, TypeError, "`options` must be a RiskOptions"),
    ],
)
def test_the_lane_end_term_refuses_bad_arguments_by_name(change, error, match):
    from pip_native.planning.cost import first_past_lane_end, lane_end_term

    args = {
        "position": np.stack([np.full(25, 5.55), 100.0 + 10.0 * T], -1)[None].repeat(2, 0),
        "start": np.array([100.0, 100.0]),
        "lanes": np.array([1.85, 5.55]),
        "lane_ends": np.array([np.inf, 200.0]),
        "length": 4.5,
        "dt": 0.2,
        "options": P.RiskOptions(),
    }
    assert lane_end_term(**args).shape == (2,)
    with pytest.raises(error, match=match):
        lane_end_term(**{**args, **change})
    if set(change) <= {"position", "lanes", "lane_ends", "length"}:
        bad = {**args, **change}
        with pytest.raises(error, match=match):
            first_past_lane_end(bad["position"], bad["lanes"], bad["lane_ends"], bad["length"])
