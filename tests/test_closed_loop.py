"""Closed loop in SUMO's merge: determinism, the ego following the plan, collisions (SUMO's and the boxes'),
merge success, finite metrics, the command line and its error without SUMO.

Short episodes (QUICK warm-up, a few seconds of control) with the constant-velocity planner or simple planners
written here (real objects with ``plan(scene)``, whose results carry only a ``plan``). Needs the ``sim`` extra
(libsumo, eclipse-sumo); without it every test that runs SUMO is skipped with the reason.
"""

import json
import math
import sys
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from pip_native import cli
from pip_native import closedloop as cl
from pip_native.closedloop.runner import index_done
from pip_native.kernels.lattice import LatticeOptions, plan_lattice
from pip_native.models import build_model
from pip_native.planning import GapOptions, Planner, restrict_lattice, scene_from_state
from pip_native.sim.scenarios import get_scenario
from pip_native.sim.sumo_tools import SumoNotFoundError, find_binary


def _sumo_missing():
    try:
        cl.sumo_backend()
        find_binary("netconvert")
    except SumoNotFoundError as exc:
        return str(exc)
    return None


MISSING = _sumo_missing()
needs_sumo = pytest.mark.skipif(MISSING is not None, reason=f"SUMO is not installed: {MISSING}")

SC = get_scenario("merge")
GEOM = cl.MergeGeometry.of(SC)
QUICK = replace(cl.QUICK, max_time=6.0)
ALONE = replace(cl.QUICK, demand_scale=0.0, warmup=1.0, max_time=30.0)
TIMING = ("wall_s", "plan_s", "sumo_s", "latency_ms_median", "latency_ms_p95")


class KeepLane:
    """Drives on at the current speed, steering linearly (at most ``lateral_speed``) to the lateral position
    ``x`` (None: stays where it is)."""

    def __init__(self, x=None, lateral_speed=1.0):
        self.x, self.lateral_speed = x, lateral_speed

    def plan(self, scene):
        x0, y0, v = scene.ego_state[0], scene.ego_state[3], scene.ego_state[4]
        t = 0.2 * np.arange(1, 26)
        goal = x0 if self.x is None else self.x
        x = x0 + np.clip(goal - x0, -self.lateral_speed * t, self.lateral_speed * t)
        return SimpleNamespace(plan=np.stack((x, y0 + v * t), axis=-1))


@pytest.fixture(scope="module")
def cv_planner():
    torch.set_num_threads(1)
    return cl.make_planner(build_model("cv"), SC, lattice=cl.QUICK_LATTICE)


@pytest.fixture(scope="module")
def traffic_net(tmp_path_factory):
    if MISSING:
        pytest.skip(f"SUMO is not installed: {MISSING}")
    return cl.prepare_network(tmp_path_factory.mktemp("traffic"), SC, QUICK.sim_minutes(SC), 1.0)


@pytest.fixture(scope="module")
def empty_net(tmp_path_factory):
    if MISSING:
        pytest.skip(f"SUMO is not installed: {MISSING}")
    return cl.prepare_network(tmp_path_factory.mktemp("empty"), SC, ALONE.sim_minutes(SC), 0.0)


@pytest.fixture(scope="module")
def traffic_episode(cv_planner, traffic_net):
    return cl.run_episode(cv_planner, 5, QUICK, *traffic_net, trace=True)


# ---- without SUMO ----------------------------------------------------------------------------------------------


def test_road_frame_round_trip():
    """SUMO front + angle -> road-frame centre + heading -> SUMO again; straight ahead is pi/2, 90 degrees."""
    centre, heading = GEOM.centre_from_sumo([[805.0, -16.47]], [90.0], 4.5)
    np.testing.assert_allclose(centre, [[16.47, 802.75]])
    np.testing.assert_allclose(heading, [math.pi / 2])
    for h in (math.pi / 2, 1.5, 1.7):
        fx, fy, angle = GEOM.sumo_from_centre(np.array([14.0, 900.0]), h, 5.0)
        c, back = GEOM.centre_from_sumo([[fx, fy]], [angle], 5.0)
        np.testing.assert_allclose(c, [[14.0, 900.0]], atol=1e-9)
        np.testing.assert_allclose(back, [h], atol=1e-12)
    assert GEOM.lane_of([1.0, 12.0, 14.7, 16.47, 40.0]).tolist() == [1, 4, 5, 5, 5]
    assert len(GEOM.lanes_at(1000.0)) == 5 and len(GEOM.lanes_at(1100.0)) == 4


def test_forbidden_areas():
    L, W = 4.5, 1.8
    f = lambda x, y: bool(GEOM.forbidden(np.array([x, y]), L, W))  # noqa: E731
    assert not f(16.47, 1000.0) and f(16.47, 1098.0)  # the acceleration lane ends at 1100 m
    assert f(15.0, 1098.0) and not f(13.5, 1098.0)  # any part of the box still in lane 5
    assert f(15.2, 790.0) and not f(15.7, 790.0)  # the ramp's barrier before 800 m
    assert not f(15.2, 799.0)  # ... up to where the acceleration lane opens
    assert f(13.9, 700.0) and not f(12.81, 700.0)  # a main-road ego may not cross it either


def test_restrict_lattice_drops_candidates_leaving_the_road():
    """Near the end of the acceleration lane at speed only the merges into lane 4 are left; every kept candidate
    stays on the road, and the counts still add up."""
    state = np.array([16.47, 0.0, 0.0, 1000.0, 25.0, 0.0])
    lanes = GEOM.lanes_at(1000.0)
    lat = plan_lattice(state, lanes, 4, (0.0, 18.3), LatticeOptions(**cl.CLOSED_LOOP_LATTICE, speed_max=30.0))
    out = restrict_lattice(lat, GEOM, 4.5, 1.8)
    assert 0 < out.position.shape[0] < lat.position.shape[0]
    assert not GEOM.forbidden(out.position, 4.5, 1.8).any()
    assert set(out.lane_offset.tolist()) == {-1}
    counts = out.counts
    assert counts["generated"] == lat.counts["generated"]
    assert counts["generated"] == counts["kept"] + sum(v for k, v in counts.items() if k not in ("generated", "kept"))
    # too late for any: the candidates that leave the road last are kept (here: every one at its first sample)
    late = plan_lattice(
        np.array([16.47, 0.0, 0.0, 1097.0, 25.0, 0.0]),
        lanes,
        4,
        (0.0, 18.3),
        LatticeOptions(**cl.CLOSED_LOOP_LATTICE, speed_max=30.0),
    )
    assert restrict_lattice(late, GEOM, 4.5, 1.8).position.shape[0] > 0


def test_step_follows_the_chosen_candidate_exactly():
    """The ego's next 0.1 s is the chosen candidate itself: the same as a lattice sampled every 0.1 s."""
    t = 0.2 * np.arange(-15, 1)
    hist = np.stack(
        [np.stack((np.full(16, 16.47), 800.0 + 22.0 * t), -1), np.stack((np.full(16, 12.81), 830.0 + 25.0 * t), -1)]
    )
    scene = scene_from_state(
        hist, np.array([15, 15]), np.array([[4.5, 1.8], [4.5, 1.8]]), 0, GEOM.lanes_at(800.0), lane=np.array([5, 4])
    )
    scene.ego_state = np.array([16.47, -0.3, 0.2, 800.0, 22.0, 0.5])
    options = LatticeOptions(**cl.CLOSED_LOOP_LATTICE)
    # every candidate kept (no safe-gap pruning) so that the dense lattice lines up with them
    result = Planner(build_model("cv"), lattice_options=options, gap_options=GapOptions(prune=False)).plan(scene)
    dense = plan_lattice(
        scene.ego_state, scene.lanes, scene.current_lane, scene.road_bounds, replace(options, dt=0.1, steps=50)
    )
    assert dense.position.shape[0] == result.n_candidates - 1  # and, last, the braking fallback
    pos, vel, acc, fallback = cl.advance(result, scene.ego_state)
    assert not fallback
    c = result.choice
    np.testing.assert_allclose(pos, dense.position[c, 0], atol=1e-9)
    np.testing.assert_allclose(vel, dense.velocity[c, 0], atol=1e-9)
    np.testing.assert_allclose(acc, dense.acceleration[c, 0], atol=1e-9)
    # no candidate: brake in lane
    pos, vel, acc, fallback = cl.advance(cl.NoCandidate(None), scene.ego_state)
    assert fallback and pos[0] == 16.47 and vel[1] == pytest.approx(22.0 - 0.4) and acc[1] == -4.0


def test_cli_without_sumo(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "libsumo", None)
    monkeypatch.setitem(sys.modules, "traci", None)
    with pytest.raises(SumoNotFoundError, match=r"pip install 'pip_native\[sim\]'"):
        cl.sumo_backend()
    rc = cli.main(["closed-loop", "--episodes", "1", "--models", "cv", "--out", str(tmp_path / "o"), "--no-progress"])
    assert rc == 2
    assert "pip install 'pip_native[sim]'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# ---- with SUMO -------------------------------------------------------------------------------------------------


@needs_sumo
def test_episode_is_deterministic(cv_planner, traffic_net, traffic_episode):
    again = cl.run_episode(cv_planner, 5, QUICK, *traffic_net, trace=True)
    a = {k: v for k, v in traffic_episode.items() if k not in TIMING + ("trace",)}
    b = {k: v for k, v in again.items() if k not in TIMING + ("trace",)}
    assert a == b
    np.testing.assert_array_equal(traffic_episode["trace"]["recorded"], again["trace"]["recorded"])
    other = cl.run_episode(cv_planner, 6, QUICK, *traffic_net)
    assert other["ego_start_time_s"] != a["ego_start_time_s"] or other["progress_m"] != a["progress_m"]


@needs_sumo
def test_ego_is_where_the_loop_puts_it(traffic_episode):
    """SUMO places the ego exactly at every commanded position (lateral offset included) and the recorded
    motion is smooth (no jumps between cycles)."""
    tr = traffic_episode["trace"]
    rec, cmd = tr["recorded"], tr["commanded"]
    assert cmd.shape[0] == traffic_episode["cycles"] == rec.shape[0] - 1 > 10
    np.testing.assert_allclose(rec[1:], cmd, atol=1e-6)
    speed = np.linalg.norm(np.diff(rec, axis=0), axis=1) / cl.STEP
    assert speed.min() > 5.0 and speed.max() < 35.0
    assert traffic_episode["max_abs_lon_accel"] < 7.0


@needs_sumo
def test_metrics_are_finite(traffic_episode):
    ep = traffic_episode
    assert ep["outcome"] in cl.OUTCOMES
    for k, v in ep.items():
        if isinstance(v, float):
            assert math.isfinite(v), k
    assert ep["progress_m"] > 50 and ep["mean_speed_mps"] > 5
    assert ep["latency_ms_median"] > 0 and ep["cycles"] > 0
    agg = cl.aggregate([ep, ep])
    assert agg["episodes"] == 2 and agg["collision_rate"] == float(ep["collision"])
    assert agg["mean_progress_m"] == pytest.approx(ep["progress_m"])
    assert sum(agg["outcomes"].values()) == 2
    assert sum(agg["collisions_where"].values()) == 2 * ep["collision"]
    json.dumps(agg)
    json.dumps({k: v for k, v in ep.items() if k != "trace"})


@needs_sumo
def test_collision_with_a_stopped_vehicle(empty_net):
    """Driving on at constant speed into a car standing in the acceleration lane ends in a collision with it,
    when the ego's front reaches the car's rear."""
    config = replace(ALONE, obstacle=(5, 900.0))
    ep = cl.run_episode(KeepLane(), 1, config, *empty_net)
    assert ep["outcome"] == "collision" and ep["collision"]
    assert ep["collided_with"] == "obstacle" and ep["collision_source"] == "box+sumo"
    assert ep["collision_where"] == "ahead" and ep["collision_state"]["other_speed_mps"] == 0.0
    assert not ep["merge_success"]
    front = ep["end_y_m"] + 0.5 * 4.5
    rear = 900.0 - 4.5
    assert rear - 0.5 <= front <= rear + 2.5  # within one step (about 2 m) of first contact
    assert ep["min_gap_m"] < 2.5


@needs_sumo
def test_collision_across_lanes_found_by_the_boxes(empty_net):
    """An ego whose centre stays in lane 5 but whose side scrapes a semi-trailer standing in lane 4 collides with
    it: SUMO sees it (the ego partly occupies lane 4) and so do the boxes."""
    config = replace(ALONE, obstacle=(4, 900.0, "semi"))
    ep = cl.run_episode(KeepLane(x=14.75), 1, config, *empty_net)
    assert ep["outcome"] == "collision"
    assert ep["collided_with"] == "obstacle" and "box" in ep["collision_source"].split("+")
    # the same drive 0.5 m further right passes it
    ep = cl.run_episode(KeepLane(x=15.25), 1, config, *empty_net)
    assert ep["outcome"] == "lane_end" and not ep["collision"]


@needs_sumo
def test_merge_success_and_failure(cv_planner, empty_net):
    ep = cl.run_episode(cv_planner, 1, ALONE, *empty_net)
    assert ep["merged"] and ep["merge_success"] and ep["outcome"] == "completed"
    assert GEOM.acc_start <= ep["merge"]["y_m"] <= GEOM.acc_end
    assert ep["end_y_m"] >= GEOM.acc_end + ALONE.finish_after
    stay = cl.run_episode(KeepLane(), 1, ALONE, *empty_net)
    assert stay["outcome"] == "lane_end" and not stay["merged"] and not stay["merge_success"]
    assert stay["end_y_m"] + 0.5 * 4.5 > GEOM.acc_end


@needs_sumo
def test_traci_gives_the_same_episode(cv_planner, traffic_net, traffic_episode):
    pytest.importorskip("traci", reason="the traci module is not installed")
    ep = cl.run_episode(cv_planner, 5, QUICK, *traffic_net, backend="traci")
    assert {k: v for k, v in ep.items() if k not in TIMING} == {
        k: v for k, v in traffic_episode.items() if k not in TIMING + ("trace",)
    }


@needs_sumo
def test_cli_writes_json(tmp_path, capsys):
    out = tmp_path / "loop"
    rc = cli.main(
        [
            "closed-loop",
            "--episodes",
            "2",
            "--models",
            "cv",
            "--quick",
            "--max-time",
            "3",
            "--seed",
            "4",
            "--out",
            str(out),
            "--no-progress",
            "--reactions",
            "trust",
            "--risk-model",
            "boxes",
            "--sigma-scale",
            "1.5",
            "--device",
            "cpu",
        ]
    )
    assert rc == 0
    doc = json.loads((out / "closed_loop.json").read_text())
    assert doc["device"] == "cpu"
    assert doc["seeds"] == [4, 5] and doc["quick"] and doc["config"]["max_time"] == 3.0
    assert doc["risk_options"]["reactions"] == "trust" and doc["risk_options"]["sigma_scale"] == 1.5
    assert doc["risk_options"]["model"] == "boxes"
    res = doc["models"]["cv"]
    assert res["aggregate"]["episodes"] == 2 and len(res["episodes"]) == 2
    assert [e["seed"] for e in res["episodes"]] == [4, 5]
    assert 0.0 <= res["aggregate"]["collision_rate"] <= 1.0
    printed = capsys.readouterr().out
    assert "collision" in printed and "merge ok" in printed and "\ncv " in printed


@needs_sumo
def test_cli_needs_a_checkpoint_or_shipped_weights(tmp_path, capsys):
    # S-LSTM is not shipped: without a checkpoint it is refused
    rc = cli.main(["closed-loop", "--models", "slstm,cv", "--out", str(tmp_path), "--no-progress"])
    assert rc == 2 and "--checkpoint slstm=PATH" in capsys.readouterr().err
    # a shipped model needs none
    from pip_native.commands.closed_loop import _load_models

    models, info = _load_models(["pip", "cv"], {}, False, None)
    assert info["pip"]["source"] == "shipped weights" and not models["pip"].training
    rc = cli.main(
        ["closed-loop", "--models", "cv", "--checkpoint", "pip=x.pt", "--out", str(tmp_path), "--no-progress"]
    )
    assert rc == 2 and "--models does not list" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="2"):  # a bad number is an argparse error (one line, exit 2)
        cli.main(["closed-loop", "--models", "cv", "--sigma-scale", "-1", "--out", str(tmp_path), "--no-progress"])
    assert "argument --sigma-scale" in capsys.readouterr().err
    # a box margin means nothing to the probability risk: refused instead of ignored
    rc = cli.main(["closed-loop", "--models", "cv", "--sigma-scale", "1", "--out", str(tmp_path), "--no-progress"])
    assert rc == 2 and "--sigma-scale applies to --risk-model boxes only" in capsys.readouterr().err


@needs_sumo
def test_run_episodes_takes_a_model(tmp_path):
    """run_episodes plans with a model directly (wrapped in the merge planner), one SUMO seed per episode."""
    seen = []
    eps = cl.run_episodes(
        build_model("cv"),
        2,
        seed=3,
        config=replace(QUICK, max_time=2.0),
        workdir=tmp_path,
        on_episode=lambda i, ep: seen.append((i, ep["seed"])),
    )
    assert seen == [(0, 3), (1, 4)]
    assert [e["episode"] for e in eps] == [0, 1] and all(e["cycles"] == 20 for e in eps)
    assert not list(tmp_path.iterdir())  # the network's temporary directory is gone
    with pytest.raises(TypeError, match="plan"):
        cl.run_episodes(object(), 1)


def test_make_planner_takes_risk_options():
    from pip_native.planning import RiskOptions

    mp = cl.make_planner(build_model("cv"), risk_options=RiskOptions(reactions="trust", sigma_scale=1.0), min_prob=0.02)
    r = mp.planner.risk_options
    assert r.reactions == "trust" and r.sigma_scale == 1.0 and r.min_mode_prob == 0.02
    # one knob (issue #13): min_prob sets RiskOptions.min_mode_prob, also below the options' value (no max()
    # merge), and the options' own value is the planner's decoding threshold when min_prob is not given
    low = cl.make_planner(build_model("cv"), risk_options=RiskOptions(min_mode_prob=0.05), min_prob=0.002).planner
    assert low.risk_options.min_mode_prob == low.min_prob == 0.002
    own = cl.make_planner(build_model("cv"), risk_options=RiskOptions(min_mode_prob=0.05)).planner
    assert own.min_prob == own.risk_options.min_mode_prob == 0.05
    assert cl.make_planner(build_model("cv")).planner.risk_options.sigma_scale == RiskOptions().sigma_scale


def test_index_done_places_episodes_by_seed():
    seeds = [4, 5, 6]
    out = index_done([{"seed": 6, "x": 1}, {"seed": 4, "episode": 9}], seeds)
    assert out == {2: {"seed": 6, "x": 1, "episode": 2}, 0: {"seed": 4, "episode": 0}}
    assert index_done(None, seeds) == {} == index_done([], seeds)
    for done, match in (
        ([{"seed": 7}], "seed must be one of 4..6; got 7"),
        ([{"x": 1}], "got None"),
        ([{"seed": True}], "got True"),
        ([{"seed": 4.0}], "got 4.0"),
        ([{"seed": 5}, {"seed": 5}], "two done episodes have seed 5"),
        ([[5]], "must be a dict of metrics; got list"),
    ):
        with pytest.raises(ValueError, match=match):
            index_done(done, seeds)


#: a short run of two rows (a predictor and an anchor) x 3 episodes, cut and resumed below
CUT_ARGS = ["closed-loop", "--models", "cv,idm", "--episodes", "3", "--quick", "--max-time", "2", "--seed", "4"]
CUT_ARGS += ["--no-progress", "--device", "cpu"]
#: what differs between a run and the same run cut and resumed: wall times and latencies
RUN_TIMING = ("wall_s", "workers")
ROW_TIMING = ("wall_s", "latency_ms_median", "latency_ms_p95")


def _cut_after(monkeypatch, n: int) -> "tuple[list, list]":
    """Makes the closed-loop command stop (KeyboardInterrupt, as a kill would, right after the JSON is written)
    once ``n`` episodes have been run; returns the seeds run and, per call of run_episodes, how many episodes it
    was given as done."""
    real, ran, calls = cl.run_episodes, [], []

    def cut(*args, on_episode, done, **kwargs):
        calls.append(len(done))

        def tick(i, ep):
            on_episode(i, ep)
            ran.append(ep["seed"])
            if len(ran) == n:
                raise KeyboardInterrupt

        return real(*args, on_episode=tick, done=done, **kwargs)

    monkeypatch.setattr(cl, "run_episodes", cut)
    return ran, calls


def _strip(doc: dict) -> dict:
    out = {k: v for k, v in doc.items() if k not in RUN_TIMING}
    out["models"] = {
        name: {
            **{k: v for k, v in row.items() if k not in ("aggregate", "episodes")},
            "aggregate": {k: v for k, v in row["aggregate"].items() if k not in ROW_TIMING},
            "episodes": [{k: v for k, v in e.items() if k not in TIMING} for e in row["episodes"]],
        }
        for name, row in doc["models"].items()
    }
    return out


@needs_sumo
def test_cli_resumes_a_cut_run(tmp_path, monkeypatch, capsys):
    """A run cut after its first model, resumed and cut again after one episode of the second, then resumed with
    --workers 2: no episode runs twice, the JSON says how far it got each time, and the final JSON is the uncut
    run's (apart from wall times and latencies)."""
    uncut, out = tmp_path / "uncut", tmp_path / "cut"
    assert cli.main([*CUT_ARGS, "--out", str(uncut)]) == 0
    whole = json.loads((uncut / "closed_loop.json").read_text())
    assert whole["complete"] and whole["episodes_done"] == {"cv": 3, "idm": 3}
    capsys.readouterr()

    ran, calls = _cut_after(monkeypatch, 3)
    assert cli.main([*CUT_ARGS, "--out", str(out)]) == 130
    part = json.loads((out / "closed_loop.json").read_text())
    assert not part["complete"] and part["episodes_done"] == {"cv": 3, "idm": 0} and list(part["models"]) == ["cv"]
    assert _strip(part)["models"]["cv"] == _strip(whole)["models"]["cv"] and (ran, calls) == ([4, 5, 6], [0])
    assert "interrupted" in capsys.readouterr().err

    ran, calls = _cut_after(monkeypatch, 1)
    assert cli.main([*CUT_ARGS, "--out", str(out), "--resume"]) == 130
    part = json.loads((out / "closed_loop.json").read_text())
    assert not part["complete"] and part["episodes_done"] == {"cv": 3, "idm": 1}
    assert part["models"]["idm"]["aggregate"]["episodes"] == 1 and (ran, calls) == ([4], [0])

    ran, calls = _cut_after(monkeypatch, 99)
    assert cli.main([*CUT_ARGS, "--out", str(out), "--resume", "--workers", "2"]) == 0
    final = json.loads((out / "closed_loop.json").read_text())
    assert final["complete"] and final["workers"] == 2 and (ran, calls) == ([5, 6], [1])
    assert _strip(final) == _strip(whole)
    printed = capsys.readouterr().out
    assert "resumed: 4 of 6 episodes" in printed and "\ncv " in printed and "\nidm " in printed


@needs_sumo
def test_cli_resume_refuses_other_arguments(tmp_path, capsys):
    """--resume compares what the JSON records with this run's arguments: a difference is one line naming the
    argument, and the JSON is left as it was."""
    out = tmp_path / "loop"
    args = ["closed-loop", "--models", "sumo", "--episodes", "1", "--quick", "--max-time", "1", "--seed", "3"]
    args += ["--no-progress", "--out", str(out)]
    assert cli.main(args) == 0
    written = (out / "closed_loop.json").read_bytes()
    capsys.readouterr()
    for change, named in (
        (["--scenario", "lanedrop"], '--scenario = "merge" (this run: "lanedrop")'),
        (["--max-time", "2"], "--max-time = 1.0 (this run: 2.0)"),
        (["--seed", "4"], "--seed = 3 (this run: 4)"),
        (["--episodes", "2"], "--episodes = 1 (this run: 2)"),
        (["--models", "sumo,idm"], '--models = "sumo" (this run: "sumo,idm")'),
        (["--risk-model", "boxes"], '--risk-model = "probability" (this run: "boxes")'),
        (["--reactions", "trust"], '--reactions = "robust" (this run: "trust")'),
        (["--demand-scale", "0.5"], "--demand-scale = 1.0 (this run: 0.5)"),
        (["--threads", "2"], "--threads = 1 (this run: 2)"),
    ):
        assert cli.main([*args, *change, "--resume"]) == 2, change
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and named in err[0] and "closed_loop.json was written with" in err[0], err
    quick = [a for a in args if a != "--quick"]
    assert cli.main([*quick, "--resume"]) == 2 and "--quick = true (this run: false)" in capsys.readouterr().err
    assert (out / "closed_loop.json").read_bytes() == written
    # the same arguments (other --workers) resume the complete run: nothing runs, the same episodes
    assert cli.main([*args, "--resume", "--workers", "2"]) == 0
    again = json.loads((out / "closed_loop.json").read_text())
    assert _strip(again) == _strip(json.loads(written)) and "resumed: 1 of 1" in capsys.readouterr().out
