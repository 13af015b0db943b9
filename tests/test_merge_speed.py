"""The merge-speed rule (pip_native.planning.planner.merge_speed, Planner(merge_speed_cap=)): in a lane that ends,
progress beyond the speed of the lane the ego must merge into earns nothing; score_plans' progress_cap."""

from __future__ import annotations

import numpy as np
import pytest

from pip_native import planning as P
from pip_native.kernels import plan_lattice
from pip_native.models import build_model
from pip_native.planning.planner import MERGE_SPEED_RANGE, MERGE_ZONE, in_merge_zone, merge_speed

LANES = np.array([1.85, 5.55])
EGO = np.array([4.5, 1.8])


def _scene(v=16.0, lane_ends=(np.inf, 180.0), others=((1.85, 60.0, 15.0), (1.85, 130.0, 17.0))):
    """The ego in lane 2 (x 5.55) at y 100 and ``v`` m/s; ``others`` (x, y, speed) known to the scene only
    (scene.meta["vehicles"], as the closed loop's scenes carry them), not predictor targets."""
    hist = np.stack((np.full(16, 5.55), 100.0 + v * np.arange(-15, 1) * 0.2), -1)[None]
    sc = P.scene_from_state(hist, [15], [EGO], 0, LANES, lane=[2], lane_ends=list(lane_ends))
    rows = [(5.55, 100.0, v), *others]
    sc.meta["vehicles"] = {
        "position": np.array([[x, y] for x, y, _ in rows], dtype=float).reshape(-1, 2),
        "velocity": np.array([[0.0, s] for _, _, s in rows], dtype=float).reshape(-1, 2),
        "size": np.tile(EGO, (len(rows), 1)),
    }
    return sc


def test_the_merge_speed_is_the_median_speed_of_the_lane_to_merge_into_within_reach():
    assert merge_speed(_scene()) == 16.0  # (15 + 17) / 2
    # a car in the ego's own lane and one beyond the reach do not count
    far = (1.85, 100.0 + MERGE_SPEED_RANGE + 1.0, 30.0)
    assert merge_speed(_scene(others=((1.85, 60.0, 15.0), (5.55, 120.0, 5.0), far))) == 15.0
    assert merge_speed(_scene(others=())) is None  # nobody in that lane: no speed to match
    assert merge_speed(_scene(lane_ends=(np.inf, np.inf))) is None  # the ego's lane goes on
    assert merge_speed(_scene(lane_ends=(180.0, np.inf))) is None  # another lane ends, not the ego's


def test_the_merge_zone_is_the_last_seconds_or_metres_before_the_end_of_the_ego_lane():
    seconds, metres = MERGE_ZONE
    front = 100.0 + 0.5 * EGO[0]
    # at 10 m/s the zone is the last `metres`; at 30 m/s the last `seconds` of travel
    assert in_merge_zone(_scene(v=10.0, lane_ends=(np.inf, front + metres)))
    assert not in_merge_zone(_scene(v=10.0, lane_ends=(np.inf, front + metres + 1.0)))
    assert in_merge_zone(_scene(v=30.0, lane_ends=(np.inf, front + seconds * 30.0)))
    assert not in_merge_zone(_scene(v=30.0, lane_ends=(np.inf, front + seconds * 30.0 + 1.0)))
    assert not in_merge_zone(_scene(lane_ends=(np.inf, np.inf)))
    # upstream of the zone the planner is not capped: the same choice as without the rule
    model = build_model("cv")
    far = _scene(lane_ends=(np.inf, 400.0))
    a, b = P.Planner(model).plan(far), P.Planner(model, merge_speed_cap=False).plan(far)
    assert a.choice == b.choice


def test_in_an_ending_lane_the_planner_does_not_race_past_the_lane_it_must_merge_into():
    model = build_model("cv")
    slow = ((1.85, 60.0, 10.0), (1.85, 130.0, 12.0))  # the lane to merge into moves at 11 m/s
    scene = _scene(v=12.0, lane_ends=(np.inf, 200.0), others=slow)  # 97.75 m left: in the zone
    capped = P.Planner(model).plan(scene)
    free = P.Planner(model, merge_speed_cap=False).plan(scene)
    lat_c, lat_f = capped.lattice, free.lattice
    assert lat_f.target_speed[free.choice] > 13.0  # progress pays: it speeds up past the traffic beside
    assert lat_c.target_speed[capped.choice] <= 12.0 + 1e-9  # capped: nothing gained beyond 11 m/s
    assert capped.scores.terms["progress"].max() <= 11.0 * 5.0 + 1e-9
    # a lane that moves backwards (a malformed scene, or a reversing car) caps progress at 0, not an error
    back = P.Planner(model).plan(_scene(v=12.0, lane_ends=(np.inf, 200.0), others=((1.85, 80.0, -1.0),)))
    assert (back.scores.terms["progress"] == 0.0).all()
    # where the ego's lane goes on, the cap is not applied: the same choice as without it
    on = _scene(lane_ends=(np.inf, np.inf))
    a, b = P.Planner(model).plan(on), P.Planner(model, merge_speed_cap=False).plan(on)
    assert a.choice == b.choice
    np.testing.assert_array_equal(a.scores.terms["progress"], b.scores.terms["progress"])
    with pytest.raises(TypeError, match="merge_speed_cap"):
        P.Planner(model, merge_speed_cap=1)


def test_score_plans_caps_progress_and_checks_the_cap():
    lat = plan_lattice(np.array([5.55, 0, 0, 0.0, 20.0, 0]), LANES, 1, (0.0, 7.4))
    n = lat.position.shape[0]
    traj, prob = np.zeros((n, 0, 1, 25, 5)), np.zeros((n, 0, 1))
    args = (lat, EGO, traj, prob, np.zeros((0, 2)), np.zeros((0, 2)))
    raw = P.score_plans(*args).terms["progress"]
    capped = P.score_plans(*args, progress_cap=90.0).terms["progress"]
    np.testing.assert_array_equal(capped, np.minimum(raw, 90.0))
    assert (raw > 90.0).any() and (raw < 90.0).any()
    for bad, error in ((-1.0, ValueError), (np.nan, ValueError), ("far", TypeError)):
        with pytest.raises(error, match="progress_cap"):
            P.score_plans(*args, progress_cap=bad)
