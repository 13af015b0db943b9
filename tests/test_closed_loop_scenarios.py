"""The closed loop beyond the merge: every scenario's road from its sections, the anchors ("sumo": SUMO's own driver;
"idm": IDM + MOBIL), Wilson intervals, the collisions' kinds and faults, episodes in worker processes, and the
command line's --scenario / --models / --workers errors.

Short episodes (an empty road, or QUICK's warm-up with a few seconds of control). Needs the ``sim`` extra for the
tests that run SUMO; without it they are skipped with the reason.
"""

import math
import os
from collections import deque
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from test_closed_loop import MISSING, needs_sumo

from pip_native import cli
from pip_native import closedloop as cl
from pip_native.models import build_model
from pip_native.planning import scene_from_state
from pip_native.sim.scenarios import SCENARIOS, Ramp, Scenario, Section, get_scenario

MERGE, DROP = cl.RoadGeometry.of(get_scenario("merge")), cl.RoadGeometry.of(get_scenario("lanedrop"))
W = get_scenario("merge").lane_width
ALONE = replace(cl.QUICK, demand_scale=0.0, warmup=1.0, max_time=30.0)
QUICK = replace(cl.QUICK, max_time=3.0)
TIMING = ("wall_s", "plan_s", "sumo_s", "latency_ms_median", "latency_ms_p95", "episode")

#: a weaving section as the weave scenario describes it: the on-ramp's lane 5 runs through the section "weave" and
#: ends where it does (an off-ramp goes on from there)
WEAVE = Scenario(
    name="weave-test",
    description="test geometry",
    sections=(
        Section("upstream", 0.0, 600.0, 4),
        Section("weave", 600.0, 1200.0, 5),
        Section("down", 1200.0, 2000.0, 4),
    ),
    ramp=Ramp(joins="weave", start=(300.0, -62.0), bend_x=500.0, speed=25.0),
    demand=((0.0, 600.0, 4000.0, 800.0),),
    demand_period=600.0,
    warmup=60.0,
)


# ---- the road from the sections ------------------------------------------------------------------------------


def test_road_of_every_scenario():
    """Lane k exists over the sections that have it; the ego starts in the lane that ends (the ramp's when there
    is one) and must reach the nearest lane that does not end."""
    assert MERGE.lane_end == (math.inf,) * 4 + (1100.0,) and MERGE.lane_start[4] == 800.0
    assert MERGE.lane_start[:4] == (-math.inf,) * 4
    assert (MERGE.ramp_lane, MERGE.ego_lane, MERGE.target_lane, MERGE.depart_y) == (5, 5, 4, 705.0)
    assert MERGE.merge_line == pytest.approx(4 * W) and (MERGE.acc_start, MERGE.acc_end) == (800.0, 1100.0)
    assert DROP.lane_end == (math.inf,) * 3 + (1400.0,) and DROP.lane_start == (-math.inf,) * 4
    assert (DROP.ramp_lane, DROP.ego_lane, DROP.target_lane, DROP.depart_y) == (None, 4, 3, 900.0)
    assert DROP.merge_line == pytest.approx(3 * W)
    weave = cl.RoadGeometry.of(WEAVE)
    assert (weave.lane_start[4], weave.lane_end[4], weave.ego_lane, weave.target_lane) == (600.0, 1200.0, 5, 4)
    assert weave.depart_y == 505.0
    real = cl.RoadGeometry.of(get_scenario("weave"))  # the auxiliary lane 5 ends where the section does
    assert (real.lane_start[4], real.lane_end[4], real.ramp_lane, real.ego_lane, real.target_lane) == (
        800.0,
        1300.0,
        5,
        5,
        4,
    )
    for sc in SCENARIOS.values():
        g = cl.RoadGeometry.of(sc)
        assert g.ends(g.ego_lane) and not g.ends(g.target_lane)
        assert g.depart_y < g.acc_end


def test_lanes_and_lane_ends_at_a_position():
    assert DROP.lane_ids_at(1000.0).tolist() == [1, 2, 3, 4] and DROP.lane_ids_at(1400.0).tolist() == [1, 2, 3]
    np.testing.assert_array_equal(DROP.lane_ends_at(1000.0), [math.inf] * 3 + [1400.0])
    np.testing.assert_allclose(DROP.lanes_at(1000.0), (np.arange(4) + 0.5) * W)
    assert DROP.lane_ends_at(1500.0).tolist() == [math.inf] * 3
    # the merge's ramp lane counts before it opens (the ramp runs there), not after its end
    assert MERGE.lane_ids_at(750.0).tolist() == [1, 2, 3, 4, 5] and MERGE.lane_ids_at(1100.0).size == 4
    assert MERGE.route_lateral(16.5) == pytest.approx(3.5 * W) and MERGE.route_lateral(12.0) is None
    assert DROP.route_lateral(13.0) == pytest.approx(2.5 * W) and DROP.route_lateral(9.0) is None


def test_forbidden_in_the_lane_drop():
    """Any part of the box in lane 4 once the front passes 1400 m; no barrier anywhere (lane 4 exists from the
    road's start)."""
    f = lambda x, y: bool(DROP.forbidden(np.array([x, y]), 4.5, 1.8))  # noqa: E731
    assert not f(3.5 * W, 1397.0) and f(3.5 * W, 1398.0)
    assert f(3 * W - 0.8, 1398.0) and not f(3 * W - 1.0, 1398.0)
    assert not f(3 * W, 100.0)  # straddling lanes 3 and 4 upstream: allowed
    out = DROP.forbidden(np.array([[[3.5 * W, 1300.0], [3.5 * W, 1420.0]]]), 4.5, 1.8)
    assert out.shape == (1, 2) and out.tolist() == [[False, True]]


def test_geometry_errors():
    gap = replace(
        WEAVE, sections=(Section("a", 0.0, 100.0, 5), Section("b", 100.0, 200.0, 4), Section("c", 200.0, 300.0, 5))
    )
    with pytest.raises(ValueError, match="lane 5 is missing from a section"):
        cl.RoadGeometry.of(gap)
    plain = replace(WEAVE, ramp=None, sections=(Section("a", 0.0, 100.0, 4),))
    with pytest.raises(ValueError, match="no on-ramp and no lane that ends"):
        cl.RoadGeometry.of(plain)


# ---- rates and collisions ------------------------------------------------------------------------------------


def test_wilson_interval():
    lo, hi = cl.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    np.testing.assert_allclose(cl.wilson(5, 10), [0.2366, 0.7634], atol=1e-4)
    np.testing.assert_allclose(cl.wilson(2, 40), [0.01383, 0.16501], atol=1e-4)
    assert cl.wilson(10, 10)[1] == 1.0 and cl.wilson(10, 10)[0] == pytest.approx(1 - 0.2775, abs=1e-4)
    for k, n in ((-1, 5), (6, 5), (0, 0)):
        with pytest.raises(ValueError):
            cl.wilson(k, n)


def _traffic(ego_x, other_x, ego_dx=0.0, other_dx=0.0, other_dy=0.0):
    """A stand-in Traffic with 1 s of 10 Hz centres: each vehicle moved laterally by its dx over that second."""
    buffers = {}
    for vid, x, dx, y in (("ego", ego_x, ego_dx, 0.0), ("o", other_x, other_dx, other_dy)):
        buffers[vid] = deque([np.array([x - dx * (1 - s / 10), y]) for s in range(11)])
    return SimpleNamespace(buffers=buffers, size={"ego": (4.5, 1.8), "o": (4.5, 1.8)}, g=MERGE)


def test_collision_kinds_and_faults():
    c = 1.5 * W  # the centre of lane 2
    assert cl.collision_kind(_traffic(c, c), "ego", "o", "ahead") == ("ego_into_leader", "ego")
    # the leader cut in from lane 3 over the last second
    assert cl.collision_kind(_traffic(c, c + 0.5, other_dx=-2.0), "ego", "o", "ahead") == ("ego_into_leader", "other")
    assert cl.collision_kind(_traffic(c, c), "ego", "o", "behind") == ("rear_ended", "other")
    assert cl.collision_kind(_traffic(c + 0.5, c, ego_dx=-2.0), "ego", "o", "behind") == ("rear_ended", "ego")
    # side by side: who moved toward the other; both by about as much; neither: who reaches across the marking
    assert cl.collision_kind(_traffic(c, c + 2.0, ego_dx=1.0), "ego", "o", "side") == ("side_swipe", "ego")
    assert cl.collision_kind(_traffic(c, c + 2.0, other_dx=-1.0), "ego", "o", "side") == ("side_swipe", "other")
    assert cl.collision_kind(_traffic(c, c + 2.0, 1.0, -1.1), "ego", "o", "side") == ("side_swipe", "both")
    assert cl.collision_kind(_traffic(2 * W - 0.3, 2.5 * W), "ego", "o", "side") == ("side_swipe", "ego")
    assert cl.collision_kind(_traffic(c, 2 * W + 0.3), "ego", "o", "side") == ("side_swipe", "other")


def test_aggregate_has_intervals_kinds_and_faults():
    base = dict(
        collision=False,
        merge_success=True,
        merged=True,
        outcome="completed",
        collision_where=None,
        collision_kind=None,
        collision_fault=None,
        merge={"y_m": 900.0},
        latency_ms_median=None,
        latency_ms_p95=None,
        wall_s=1.0,
        **{k: 1.0 for k in ("progress_m", "mean_speed_mps", "duration_s", "rms_lon_accel", "rms_lat_accel")},
        **{k: 1.0 for k in ("rms_lon_jerk", "rms_lat_jerk", "max_abs_lon_accel", "max_abs_lat_accel")},
        fallback_cycles=0,
        mean_candidates=None,
        min_gap_m=1.0,
        min_ttc_s=None,
        min_follower_accel_mps2=-1.0,
    )
    hit = {
        **base,
        "collision": True,
        "merge_success": False,
        "outcome": "collision",
        "collision_where": "side",
        "collision_kind": "side_swipe",
        "collision_fault": "other",
    }
    agg = cl.aggregate([base, base, base, hit])
    assert agg["collisions"] == 1 and agg["collision_rate"] == 0.25
    assert agg["collision_rate_ci95"] == cl.wilson(1, 4) and agg["merge_success_rate_ci95"] == cl.wilson(3, 4)
    assert agg["collision_kinds"] == {"ego_into_leader": 0, "rear_ended": 0, "side_swipe": 1}
    assert agg["collision_faults"] == {"ego": 0, "other": 1, "both": 0}
    assert agg["latency_ms_median"] is None and agg["latency_ms_p95"] is None  # the "sumo" anchor plans nothing


# ---- IDM + MOBIL ---------------------------------------------------------------------------------------------


def _scene(g, ego_xy, v, others=()):
    """A live scene as Traffic.scene builds it: the ego (at speed v along the road) first, then ``others`` as
    (x, y, speed) standing on their lane centre, with 3 s of history each."""
    t = 0.2 * np.arange(-15, 1)
    rows = [(ego_xy[0], ego_xy[1], v), *others]
    hist = np.stack([np.stack((np.full(16, x), y + s * t), -1) for x, y, s in rows])
    size = np.array([[4.5, 1.8]] * len(rows))
    y = ego_xy[1]
    scene = scene_from_state(
        hist,
        np.full(len(rows), 15),
        size,
        0,
        g.lanes_at(y),
        lane=g.lane_of(hist[:, -1, 0]),
        lane_ends=g.lane_ends_at(y),
    )
    scene.ego_state = np.array([ego_xy[0], 0.0, 0.0, ego_xy[1], v, 0.0])
    scene.meta["vehicles"] = {
        "id": list(range(len(rows))),
        "position": hist[:, -1].copy(),
        "velocity": np.array([[0.0, s] for _, _, s in rows]),
        "size": size,
    }
    return scene


def test_idm_acceleration():
    o = cl.IDMOptions()
    assert cl.idm_acceleration(20.0, 0.0, math.inf, o) == pytest.approx(o.accel * (1 - (20 / 30) ** 4))
    assert cl.idm_acceleration(30.0, 30.0, math.inf, o) == pytest.approx(0.0)
    assert cl.idm_acceleration(20.0, 0.0, 5.0, o) == -o.max_brake  # a standing obstacle close ahead
    # at the equilibrium gap behind a leader at the same speed, nearly no acceleration from the interaction
    s = o.min_gap + 20.0 * o.time_headway
    assert cl.idm_acceleration(20.0, 20.0, s, o) == pytest.approx(o.accel * (1 - (20 / 30) ** 4 - 1), abs=1e-9)
    with pytest.raises(ValueError, match="time_headway"):
        cl.IDMOptions(time_headway=0.0)
    with pytest.raises(ValueError, match="politeness"):
        cl.IDMOptions(politeness=-0.1)


def test_idm_changes_out_of_an_ending_lane_and_brakes_for_its_end():
    g = DROP
    idm = cl.IDMPlanner(g)
    lane4, lane3 = 3.5 * W, 2.5 * W
    free = idm.plan(_scene(g, (lane4, 1300.0), 20.0))
    assert free.target_lane == 3 and free.lane_change and free.plan.shape == (25, 2)
    assert free.plan[-1, 0] < lane4 - 0.5 * W  # heads for lane 3
    # a car beside it in lane 3: no change (the new follower would have to brake hard), braking for the end
    idm.reset()
    blocked = idm.plan(_scene(g, (lane4, 1370.0), 15.0, [(lane3, 1368.0, 15.0)]))
    assert blocked.target_lane == 4 and not blocked.lane_change and blocked.accel < -2.0
    assert not g.forbidden(blocked.plan, 4.5, 1.8).any()  # it stops before the end
    # a plan the loop executes: the quadratic through its first two samples
    pos, vel, acc, fallback = cl.advance(blocked, np.array([lane4, 0.0, 0.0, 1370.0, 15.0, 0.0]))
    assert not fallback and acc[1] == pytest.approx(blocked.accel) and pos[0] == pytest.approx(lane4)


def test_idm_respects_the_ramp_barrier():
    idm = cl.IDMPlanner(MERGE)
    ramp = 4.5 * W
    before = idm.plan(_scene(MERGE, (ramp, 720.0), 20.0))
    assert before.target_lane == 5  # the barrier between the ramp and lane 4 until 800 m
    idm.reset()
    beside = idm.plan(_scene(MERGE, (ramp, 850.0), 20.0))
    assert beside.target_lane == 4
    with pytest.raises(ValueError, match="meta"):
        scene = _scene(MERGE, (ramp, 850.0), 20.0)
        scene.meta.clear()
        idm.plan(scene)


def test_idm_barrier_check_uses_the_egos_lateral_speed():
    """775 m: a lane change from rest across reaches the barrier's end (800 m) in time; one already moving
    toward lane 4 at 1 m/s touches the barrier first, so MOBIL keeps the ramp."""
    ramp = 4.5 * W
    lanes = []
    for vx in (0.0, -1.0):
        scene = _scene(MERGE, (ramp, 775.0), 20.0)
        scene.ego_state[1] = vx
        lanes.append(cl.IDMPlanner(MERGE).plan(scene).target_lane)
    assert lanes == [4, 5]


# ---- with SUMO -----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def drop_empty(tmp_path_factory):
    if MISSING:
        pytest.skip(f"SUMO is not installed: {MISSING}")
    sc = get_scenario("lanedrop")
    return cl.prepare_network(tmp_path_factory.mktemp("drop"), sc, ALONE.sim_minutes(sc), 0.0)


class Recorder:
    """The CV planner, keeping every scene it was given."""

    def __init__(self, sc):
        self.inner = cl.make_planner(build_model("cv"), sc, lattice=cl.QUICK_LATTICE)
        self.scenes = []

    def plan(self, scene):
        self.scenes.append(scene)
        return self.inner.plan(scene)


@needs_sumo
def test_lane_drop_planner_and_idm_leave_the_ending_lane(drop_empty):
    """On the empty lane drop the ego starts in lane 4, 500 m before its end, and both the planner and IDM +
    MOBIL reach lane 3 before the end; the scene carries the lanes' ends and the vehicles."""
    config = replace(ALONE, scenario="lanedrop")
    rec = Recorder(get_scenario("lanedrop"))
    ep = cl.run_episode(rec, 1, config, *drop_empty)
    assert ep["merge_success"] and ep["outcome"] == "completed"
    assert ep["start_y_m"] == pytest.approx(900.0 - 2.25, abs=25.0) and ep["merge"]["y_m"] < 1400.0
    first = rec.scenes[0]
    np.testing.assert_array_equal(first.lane_ends, DROP.lane_ends_at(float(first.ego_state[3])))
    assert first.lane_ends[-1] == 1400.0 and first.meta["vehicles"]["position"].shape == (1, 2)
    assert not first.lane_exits.any() and first.road_lanes.end.tolist() == [math.inf] * 3 + [1400.0]
    idm = cl.run_episodes("idm", 1, seed=1, config=config, net=drop_empty[0], routes=drop_empty[1])[0]
    assert idm["merge_success"] and idm["outcome"] == "completed" and idm["latency_ms_median"] > 0


@needs_sumo
def test_sumo_anchor_drives_the_ego_itself(drop_empty):
    """The "sumo" anchor: SUMO's models merge out of the dropped lane; measured like a planner, without latency."""
    config = replace(ALONE, scenario="lanedrop")
    ep = cl.run_episodes("sumo", 1, seed=1, config=config, net=drop_empty[0], routes=drop_empty[1])[0]
    assert ep["merge_success"] and ep["outcome"] == "completed" and not ep["collision"]
    assert ep["cycles"] == 0 and ep["latency_ms_median"] is None and ep["mean_candidates"] is None
    assert ep["progress_m"] > 500 and math.isfinite(ep["rms_lon_accel"])


@needs_sumo
def test_weave_anchors_leave_the_auxiliary_lane(tmp_path):
    """On the empty weave, IDM + MOBIL and SUMO's own driver leave the auxiliary lane for lane 4 before it turns
    into the off-ramp, and the episode completes on the main road."""
    config = replace(ALONE, scenario="weave")
    for anchor in ("idm", "sumo"):
        ep = cl.run_episodes(anchor, 1, seed=1, config=config, workdir=tmp_path)[0]
        assert ep["merge_success"] and ep["outcome"] == "completed", anchor
        assert 800.0 <= ep["merge"]["y_m"] < 1300.0


@needs_sumo
def test_workers_give_the_same_episodes(tmp_path):
    """Two worker processes (each its own SUMO) give exactly the one-process episodes, in seed order."""
    config = replace(QUICK, max_time=2.0)
    one = cl.run_episodes("idm", 2, seed=3, config=config, workdir=tmp_path)
    seen = []
    two = cl.run_episodes(
        "idm", 2, seed=3, config=config, workdir=tmp_path, workers=2, on_episode=lambda i, e: seen.append(i)
    )
    assert seen == [0, 1] and [e["seed"] for e in two] == [3, 4]
    strip = lambda e: {k: v for k, v in e.items() if k not in TIMING}  # noqa: E731
    assert [strip(e) for e in one] == [strip(e) for e in two]
    # a predictor's planner (its torch model pickled into each worker) too
    planner = cl.make_planner(build_model("cv"), get_scenario("merge"), lattice=cl.QUICK_LATTICE)
    one = cl.run_episodes(planner, 2, seed=3, config=config, workdir=tmp_path)
    two = cl.run_episodes(planner, 2, seed=3, config=config, workdir=tmp_path, workers=2)
    assert [strip(e) for e in one] == [strip(e) for e in two] and all(e["cycles"] == 20 for e in two)
    with pytest.raises(ValueError, match="workers"):
        cl.run_episodes("idm", 1, workers=0)


def test_cli_rejects_bad_scenario_and_workers(tmp_path, capsys):
    rc = cli.main(["closed-loop", "--scenario", "nope", "--models", "cv", "--out", str(tmp_path), "--no-progress"])
    assert rc == 2 and "unknown scenario 'nope'" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="2"):
        cli.main(["closed-loop", "--workers", "0", "--out", str(tmp_path), "--no-progress"])
    assert "argument --workers" in capsys.readouterr().err


@needs_sumo
def test_cli_anchor_names(tmp_path, capsys):
    rc = cli.main(
        ["closed-loop", "--models", "sumo", "--checkpoint", "sumo=x.pt", "--out", str(tmp_path), "--no-progress"]
    )
    assert rc == 2 and "'sumo' is an anchor" in capsys.readouterr().err
    rc = cli.main(["closed-loop", "--models", "idmm", "--out", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "'idmm'" in err and "sumo, idm" in err


@needs_sumo
def test_cli_anchor_rows(tmp_path, capsys):
    """--models cv,sumo,idm on the lane drop: three rows over the same seeds, with intervals in table and JSON."""
    import json

    out = tmp_path / "loop"
    args = ["closed-loop", "--scenario", "lanedrop", "--episodes", "1", "--models", "cv,sumo,idm", "--quick"]
    rc = cli.main([*args, "--max-time", "2", "--seed", "7", "--out", str(out), "--no-progress", "--device", "cpu"])
    assert rc == 0
    doc = json.loads((out / "closed_loop.json").read_text())
    assert doc["scenario"] == "lanedrop" and doc["config"]["scenario"] == "lanedrop" and doc["workers"] == 1
    assert list(doc["models"]) == ["cv", "sumo", "idm"]
    for res in doc["models"].values():
        assert [e["seed"] for e in res["episodes"]] == [7]
        assert len(res["aggregate"]["collision_rate_ci95"]) == 2 and "collision_kinds" in res["aggregate"]
    assert (
        doc["models"]["sumo"]["source"] == "anchor" and doc["models"]["sumo"]["aggregate"]["latency_ms_median"] is None
    )
    printed = capsys.readouterr().out
    assert "collision [95% CI]" in printed and "\nsumo " in printed and "\nidm " in printed


# ---- lanes for the prediction's lane-end rule (planning.topology) ------------------------------------------------


def test_the_weaves_auxiliary_lane_goes_on_as_an_exit():
    weave = cl.RoadGeometry.of(get_scenario("weave"))
    assert weave.lane_exit == (False,) * 4 + (True,) and weave.ends(5)  # the ego must still leave it
    assert MERGE.lane_exit == (False,) * 5 and DROP.lane_exit == (False,) * 4
    assert weave.lane_exits_at(1000.0).tolist() == [False] * 4 + [True] and weave.lane_exits_at(1300.0).size == 4
    road = MERGE.road_lanes()
    np.testing.assert_allclose(road.centre, (np.arange(5) + 0.5) * W)
    assert road.start.tolist() == [-math.inf] * 5  # the ramp runs beside the main road before lane 5 opens
    assert road.end.tolist() == [math.inf] * 4 + [1100.0] and not road.exit.any()
    assert DROP.road_lanes().end.tolist() == [math.inf] * 3 + [1400.0]


def _merge_scene(g, ego_y, target_y, lane):
    """A scene as Traffic.scene builds it on ``g``: the ego at ``ego_y`` in the lane left of the target's, a target
    in ``lane`` at ``target_y``, both at 25 m/s."""
    t = 0.2 * np.arange(-15, 1)
    rows = [((lane - 1.5) * W, ego_y), ((lane - 0.5) * W, target_y)]
    hist = np.stack([np.stack((np.full(16, x), y + 25.0 * t), -1) for x, y in rows])
    return scene_from_state(
        hist,
        np.full(2, 15),
        np.array([[4.5, 1.8]] * 2),
        0,
        g.lanes_at(ego_y),
        lane=g.lane_of(hist[:, -1, 0]),
        lane_ends=g.lane_ends_at(ego_y),
        lane_exits=g.lane_exits_at(ego_y),
        road_lanes=g.road_lanes(),
    )


@pytest.mark.parametrize(
    "name, ego_y, target_y, lane, merges",
    [
        ("merge", 1050.0, 1060.0, 5, True),  # in the acceleration lane beside the ego
        ("merge", 1110.0, 1085.0, 5, True),  # behind an ego already past the lane's end
        ("lanedrop", 1410.0, 1385.0, 4, True),  # behind an ego already past the dropped lane's end
        ("weave", 1250.0, 1260.0, 5, False),  # the auxiliary lane goes on as the off-ramp
    ],
)
def test_targets_are_expected_to_merge_where_their_own_lane_ends(name, ego_y, target_y, lane, merges):
    from pip_native.models import ConstantVelocity
    from pip_native.planning import plan_lattice, predict_candidates
    from pip_native.planning.topology import expect_merges

    g = cl.RoadGeometry.of(get_scenario(name))
    sc = _merge_scene(g, ego_y, target_y, lane)
    assert sc.n_targets == 1
    lat = plan_lattice(sc.ego_state, sc.lanes, sc.current_lane, sc.road_bounds)
    pred = predict_candidates(ConstantVelocity(sigma0=0.1, sigma_rate=0.5).eval(), sc, lat)
    moved = expect_merges(sc, pred)
    x = moved.traj[0, 0, :, -1, 0] + sc.target_position[0, 0]
    if merges:
        np.testing.assert_allclose(x, (lane - 1.5) * W, atol=1e-4)  # in the lane to its left by the horizon
    else:
        assert moved is pred
    # the ego's own lane-end term is unchanged: the auxiliary lane still ends for it
    assert np.isfinite(sc.lane_ends).sum() == np.isfinite(g.lane_ends_at(ego_y)).sum()


def test_a_stop_within_the_step_does_not_reverse_the_ego():
    """The quintic through the ego's state and the chosen candidate's 0.2 s point can undershoot zero speed where
    the candidate stops: the next state's speed is zero (the lattice refuses a negative speed)."""
    lattice = SimpleNamespace(velocity=np.zeros((1, 25, 2)), acceleration=np.zeros((1, 25, 2)))
    result = SimpleNamespace(choice=0, plan=np.array([[0.0, 100.001]]), lattice=lattice, future=lambda a: a)
    pos, vel, acc, fallback = cl.advance(result, np.array([0.0, 0.0, 0.0, 100.0, 0.1, -1.0]))
    assert not fallback and vel[1] == 0.0 and acc[1] == 0.0 and pos[1] == pytest.approx(100.0, abs=0.01)


def test_a_worker_exits_once_its_parent_is_gone():
    """exit_with_parent ends a worker whose parent died (it would otherwise run on with no one collecting)."""
    import threading

    called = threading.Event()
    cl.runner.exit_with_parent(-1, period=0.01, exit=lambda code: called.set())  # -1: never this process's parent
    assert called.wait(2.0)
    stays = threading.Event()
    cl.runner.exit_with_parent(os.getppid(), period=0.01, exit=lambda code: stays.set())
    assert not stays.wait(0.2)


_ORPHAN = """
import multiprocessing, os, sys, time
from pip_native.closedloop.runner import exit_with_parent

def child(parent):
    exit_with_parent(parent, period=0.05)
    time.sleep(60)

if __name__ == "__main__":
    p = multiprocessing.get_context("spawn").Process(target=child, args=(os.getpid(),))
    p.start()
    print(p.pid, flush=True)
    time.sleep(0.5)
    os._exit(0)  # the parent dies without stopping its child
"""


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            state = next(line for line in f if line.startswith("State:"))
    except (FileNotFoundError, ProcessLookupError):
        return False
    return " Z " not in state and "zombie" not in state


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="process states are read from /proc")
def test_a_spawned_worker_dies_with_its_killed_parent(tmp_path):
    import subprocess
    import sys
    import time

    script = tmp_path / "orphan.py"
    script.write_text(_ORPHAN)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    out = subprocess.run([sys.executable, "-P", str(script)], capture_output=True, text=True, env=env, timeout=60)
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 10.0
    while _running(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _running(pid), "the orphaned worker is still running"


@needs_sumo
def test_a_killed_closed_loop_run_resumes(tmp_path):
    """kill -9 of `pip-native closed-loop --workers 2` once its JSON holds an episode: that JSON is whole and says
    "complete": false; --resume (in one process) runs the remaining episodes only (the kept records, wall times
    included, are the killed run's) and completes the run."""
    import json
    import subprocess
    import sys
    import time

    out = tmp_path / "loop"
    args = ["closed-loop", "--models", "idm", "--episodes", "6", "--quick", "--max-time", "2", "--seed", "2"]
    args += ["--no-progress", "--device", "cpu", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    cmd = [sys.executable, "-P", "-m", "pip_native", *args, "--workers", "2"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    path, deadline = out / "closed_loop.json", time.monotonic() + 300.0
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            if path.is_file() and json.loads(path.read_text())["episodes_done"]["idm"] >= 1:
                break
            time.sleep(0.05)
    finally:
        proc.kill()
        _, err = proc.communicate(timeout=60)
    part = json.loads(path.read_text())
    assert not part["complete"] and 1 <= part["episodes_done"]["idm"] < 6, err
    kept = part["models"]["idm"]["episodes"]
    assert [e["seed"] for e in kept] == list(range(2, 2 + len(kept)))
    assert cli.main([*args, "--resume"]) == 0
    final = json.loads(path.read_text())
    assert final["complete"] and final["episodes_done"] == {"idm": 6} and final["workers"] == 1
    assert [e["seed"] for e in final["models"]["idm"]["episodes"]] == list(range(2, 8))
    assert final["models"]["idm"]["episodes"][: len(kept)] == kept
