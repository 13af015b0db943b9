"""What the user sees of a planning cycle: scene kinds that show what they are named for, candidate labels that
tell plans apart, the risk's parts named, lane ends drawn, cycle times taken after a warm-up."""

import numpy as np
import pytest

from pip_native.data import PiPDataset
from pip_native.models import ConstantVelocity
from pip_native.planning import Planner, find_scenes, is_fallback, scene_from_state
from pip_native.planning.figures import (
    animate_plan,
    describe_candidate,
    lane_end_time,
    pick_candidates,
    risk_label,
    what_if_figure,
)
from pip_native.showcase import choose_scene, shows_kind, timed_cycles
from pip_native.spec import SPEC

pytestmark = pytest.mark.usefixtures("one_torch_thread")

LANES = np.array([1.85, 5.55])
T = SPEC.dt * np.arange(-SPEC.history_back, 1)


def _ego_only(x=LANES[1], speed=20.0, lane_ends=None, accel=0.0):
    y = 50.0 + speed * T + 0.5 * accel * T**2
    hist = np.stack((np.full(T.shape[0], x), y), -1)[None]
    return scene_from_state(hist, [SPEC.history_back], [[4.5, 1.8]], 0, LANES, lane=[2], lane_ends=lane_ends)


def _cv():
    return ConstantVelocity(sigma0=0.1, sigma_rate=0.1).eval()


def test_a_merge_out_of_an_ending_lane_shows_the_merge_kind_and_names_the_lane_end_term():
    result = Planner(_cv()).plan(_ego_only(lane_ends=[np.inf, 90.0]))
    assert shows_kind(result, "merge") and not shows_kind(result, "lane-change")
    lat = result.lattice
    stay = np.flatnonzero((lat.lane_offset == 0) & (lat.target_speed >= 15.0))
    for i in stay[:3]:
        label = risk_label(result, int(i))
        assert "lane end" in label and "collision" in label, label
        at = lane_end_time(result, int(i))
        # the front (2.25 m ahead of the centre at 50 m) passes 90 m at 20 m/s after about 1.9 s
        assert at is not None and 1.0 < at < 2.5
    assert risk_label(result, result.choice).startswith("collision risk")
    assert lane_end_time(result, result.choice) is None


def test_a_lane_change_on_an_open_road_is_not_a_merge():
    sc = _ego_only()
    result = Planner(_cv()).plan(sc)
    change = np.flatnonzero(result.lattice.lane_offset != 0)
    assert change.size
    result.scores.choice = int(change[0])  # as if the planner had chosen to change lane
    assert shows_kind(result, "lane-change") and not shows_kind(result, "merge")
    keep = np.flatnonzero(
        (result.lattice.lane_offset == 0) & (result.lattice.target_speed >= result.lattice.states[0, 4])
    )
    result.scores.choice = int(keep[0])
    assert not shows_kind(result, "lane-change") and not shows_kind(result, "slow-leader")
    assert shows_kind(result, "busy")
    with pytest.raises(ValueError, match="kind"):
        shows_kind(result, "roundabout")


def test_candidate_labels_tell_different_plans_apart():
    # off the lane centre and accelerating: the re-centring and the speed hold take their durations
    for sc in (_ego_only(), _ego_only(x=LANES[1] - 0.6, accel=1.0)):
        result = Planner(_cv()).plan(sc)
        lat = result.lattice
        labels = [describe_candidate(result, i) for i in range(result.n_candidates)]
        plans = {}
        for i, label in enumerate(labels):
            plans.setdefault(label, []).append(lat.position[i])
        for label, same in plans.items():  # one label: one plan (candidates that coincide may share it)
            np.testing.assert_allclose(np.array(same) - same[0], 0.0, atol=1e-6, err_msg=label)
        picked = pick_candidates(result, 6)
        assert len({describe_candidate(result, i) for i in picked}) == len(picked) == 6
        assert picked[0] == result.choice


def test_figures_mark_the_lane_end(tmp_path):
    result = Planner(_cv()).plan(_ego_only(lane_ends=[np.inf, 90.0]))
    fig = what_if_figure(result, n_panels=2)
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert sum("lane ends (90 m)" in t for t in texts) == 2
    titles = [ax.get_title() for ax in fig.axes[:2]]
    assert all("risk" in t for t in titles)
    path = animate_plan(result, tmp_path / "plan.gif")
    assert path.read_bytes()[:3] == b"GIF"


def test_cycles_are_timed_after_a_warm_up():
    planner = Planner(_cv())
    calls = []
    plan = planner.plan
    planner.plan = lambda scene: calls.append(1) or plan(scene)
    result, cycle = timed_cycles(planner, _ego_only(), 3)
    assert len(calls) == 4 and cycle["cycles"] == 3 and cycle["warm_up"] and cycle["threads"] == 1
    assert cycle["min_ms"] <= cycle["median_ms"] <= cycle["max_ms"]
    assert result.choice >= 0


def test_lane_change_scenes_leave_out_lanes_that_end(ds_path):
    ds = PiPDataset(ds_path, "all", plan="fitted")
    found = find_scenes(ds, "lane-change", 10_000, min_targets=0)
    assert found
    a = ds.arrays
    ego = a["sample_row"][ds.indices[found]]
    lane = int(np.bincount(a["row_lane"][ego].astype(np.int64)).argmax())  # the lane most of them leave
    road = int(a["row_road"][ego[0]])
    ids, centres, ends = (x.copy() for x in ds._lane_cache[road])
    ends[ids == lane] = float(a["row_lon"].max())  # as if that lane ended (an acceleration lane)
    ds._lane_cache[road] = (ids, centres, ends)
    again = find_scenes(ds, "lane-change", 10_000, min_targets=0)
    egos = a["sample_row"][ds.indices[again]]
    assert len(again) < len(found) and set(again) <= set(found)
    assert not np.any(a["row_lane"][egos] == lane) and not np.any(a["row_lane"][egos + SPEC.future_steps] == lane)


def test_the_braking_fallback_is_labelled_as_such():
    result = Planner(_cv()).plan(_ego_only())
    fallback = is_fallback(result.lattice)
    assert fallback.any()
    labels = [describe_candidate(result, i) for i in range(result.n_candidates)]
    assert {labels[i] for i in np.flatnonzero(fallback)} == {"brake to a stop (fallback)"}
    assert not any("fallback" in labels[i] or " 0 s" in labels[i] for i in np.flatnonzero(~fallback))


def test_choose_scene_without_a_scene_of_the_kind(ds_path, monkeypatch):
    import pip_native.planning as planning

    ds = PiPDataset(ds_path, "all", plan="fitted")
    real = planning.find_scenes
    busiest = real(ds, "busy", 1, min_targets=1)
    assert busiest

    def only_one_target(ds_, kind, n=1, min_targets=2):  # a split with no sample of two targets
        return real(ds_, kind, n, min_targets) if min_targets <= 1 and kind == "busy" else []

    monkeypatch.setattr(planning, "find_scenes", only_one_target)
    pick = choose_scene(ds, Planner(_cv()), "merge", None)
    assert pick["index"] == busiest[0] and pick["shows"] is False and pick["tried"] == 1
    monkeypatch.setattr(planning, "find_scenes", lambda *a, **k: [])
    with pytest.raises(ValueError, match="no scene to plan on for 'merge'"):
        choose_scene(ds, Planner(_cv()), "merge", None)
