"""Scenes, batched conditional prediction and the planning cycle."""

import json

import numpy as np
import pytest
import torch

from pip_native.data import PiPDataset
from pip_native.models import build_model
from pip_native.planning import (
    GapOptions,
    Planner,
    Scene,
    default_plan,
    lane_centres,
    plan_lattice,
    predict_candidates,
    predict_candidates_loop,
    scene_from_dataset,
    scene_from_state,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def test_ds(ds_path):
    return PiPDataset(ds_path, "all", plan="fitted")


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    out = {name: build_model(name).eval() for name in ("pip", "pip-noplan", "pip-nofusion", "cslstm", "cv")}
    # BatchNorm running statistics away from (0, 1), so that eval-mode fusion is not the identity
    for mod in out["pip"].modules():
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.5, 0.5)
            mod.running_var.uniform_(0.5, 2.0)
    return out


def _busy_sample(ds, at_least=4):
    counts = np.diff(ds.arrays["target_offsets"])[ds.indices]
    return int(np.flatnonzero(counts >= at_least)[0])


def _state_of_frame(ds, sample_index):
    """Every vehicle on the ego's road at its frame, as scene_from_state's inputs."""
    a = ds.arrays
    s = ds[sample_index]
    ego_row = int(a["sample_row"][s])
    road, frame = a["row_road"][ego_row], a["row_frame"][ego_row]
    rows = np.flatnonzero((a["row_road"] == road) & (a["row_frame"] == frame))
    before = np.minimum(a["row_before"][rows].astype(np.int64), 15)
    idx = rows[:, None] + np.maximum(np.arange(-15, 1)[None, :], -before[:, None])
    hist = np.stack((a["row_lat"][idx], a["row_lon"][idx]), axis=-1)
    hist[np.arange(-15, 1)[None, :] < -before[:, None]] = np.nan  # unknown before the track starts
    size = np.stack((a["row_length"][rows], a["row_width"][rows]), -1)
    return rows, hist, before, size, int(np.flatnonzero(rows == ego_row)[0])


def test_scene_from_state_builds_the_batch_the_loader_builds(test_ds):
    i = _busy_sample(test_ds)
    ref = scene_from_dataset(test_ds, i)
    rows, hist, before, size, ego = _state_of_frame(test_ds, i)
    a = test_ds.arrays
    live = scene_from_state(hist, before, size, ego, ref.lanes, lane=a["row_lane"][rows], ids=a["row_vehicle"][rows])
    assert live.n_targets == ref.n_targets >= 4
    np.testing.assert_array_equal(live.target_id, ref.target_id)
    for key in (
        "target_hist",
        "target_cell",
        "ego_cell",
        "nbr_hist",
        "nbr_target",
        "nbr_cell",
        "lane_nbr_hist",
        "lane_nbr_target",
        "lane_nbr_cell",
    ):
        np.testing.assert_allclose(
            getattr(live.batch, key).numpy(), getattr(ref.batch, key).numpy(), atol=1e-5, err_msg=key
        )
    np.testing.assert_allclose(live.target_position, ref.target_position)
    np.testing.assert_allclose(live.ego_state, ref.ego_state, atol=1e-9)
    assert live.current_lane == ref.current_lane


def test_scene_from_dataset_holds_positions_and_futures(test_ds):
    i = _busy_sample(test_ds)
    sc = scene_from_dataset(test_ds, i)
    np.testing.assert_allclose(sc.target_history[:, -1], sc.target_position)
    np.testing.assert_allclose(sc.ego_history[-1], sc.ego_state[[0, 3]])
    # the batch's relative histories are the absolute ones minus the position at t
    np.testing.assert_allclose(sc.batch.target_hist.numpy(), sc.target_history - sc.target_position[:, None], atol=1e-4)
    assert sc.ego_future.shape == (25, 2) and sc.target_future.shape == (sc.n_targets, 25, 2)
    assert sc.batch.plan is None
    ids, centres = lane_centres(test_ds.arrays["row_lat"], test_ds.arrays["row_lane"])
    assert np.all(np.diff(centres) > 0) and len(ids) == len(sc.lanes)


@pytest.mark.parametrize("name", ["pip", "pip-nofusion"])
def test_batched_prediction_equals_one_candidate_at_a_time(test_ds, models, name):
    sc = scene_from_dataset(test_ds, _busy_sample(test_ds))
    lat = plan_lattice(sc.ego_state, sc.lanes, sc.current_lane, sc.road_bounds)
    plans = lat.position[:: max(1, lat.position.shape[0] // 12)]
    batched = predict_candidates(models[name], sc, plans)
    loop = predict_candidates_loop(models[name], sc, plans)
    assert batched.conditional and batched.traj.shape == (plans.shape[0], sc.n_targets, 6, 25, 5)
    np.testing.assert_allclose(batched.traj, loop.traj, rtol=1e-5, atol=2e-5)
    np.testing.assert_allclose(batched.mode_prob, loop.mode_prob, rtol=1e-5, atol=1e-6)
    # the plan matters: different candidates give different predictions
    assert np.abs(batched.traj[0] - batched.traj[-1]).max() > 1e-4
    # and candidate i alone gives what it gives inside the batch
    single = predict_candidates(models[name], sc, plans[3:4])
    np.testing.assert_allclose(single.traj[0], batched.traj[3], rtol=1e-5, atol=2e-5)


def test_batched_prediction_with_skipped_modes_equals_the_loop(test_ds, models):
    sc = scene_from_dataset(test_ds, _busy_sample(test_ds))
    lat = plan_lattice(sc.ego_state, sc.lanes, sc.current_lane, sc.road_bounds)
    plans = lat.position[:10]
    a = predict_candidates(models["pip"], sc, plans, min_prob=0.15)
    b = predict_candidates_loop(models["pip"], sc, plans, min_prob=0.15)
    np.testing.assert_allclose(a.traj, b.traj, rtol=1e-5, atol=2e-5)
    np.testing.assert_allclose(a.mode_prob.sum(-1), 1.0, rtol=1e-5)


@pytest.mark.parametrize("name", ["pip-noplan", "cslstm", "cv"])
def test_plan_free_predictors_share_one_prediction(test_ds, models, name):
    sc = scene_from_dataset(test_ds, _busy_sample(test_ds))
    plans = np.zeros((5, 25, 2)) + sc.ego_future
    p = predict_candidates(models[name], sc, plans)
    assert not p.conditional and p.traj.shape[0] == 5 and not p.traj.flags.writeable
    np.testing.assert_array_equal(p.traj[0], p.traj[4])
    loop = predict_candidates_loop(models[name], sc, plans[:2])
    np.testing.assert_allclose(p.traj[:2], loop.traj, rtol=1e-5, atol=1e-5)


def test_bf16_prediction_is_close_to_fp32(test_ds, models):
    sc = scene_from_dataset(test_ds, _busy_sample(test_ds))
    plans = np.zeros((4, 25, 2)) + sc.ego_future
    a = predict_candidates(models["pip"], sc, plans)
    b = predict_candidates(models["pip"], sc, plans, amp="bf16")
    assert b.traj.dtype == np.float32
    # bfloat16 keeps about 3 significant digits; positions are metres
    assert np.abs(a.traj[..., :2] - b.traj[..., :2]).max() < 0.05 * max(1.0, np.abs(a.traj[..., :2]).max())


def _road_scene(leader_gap=28.0, leader_speed=18.0, ego_speed=25.0, lanes=(1.85, 5.55, 9.25)):
    """The ego in the middle lane at ego_speed; a slower leader ahead in the same lane; 3 s of histories at
    constant speed (5 Hz)."""
    t = np.arange(-15, 1) * 0.2
    ego = np.stack((np.full(16, lanes[1]), 100.0 + ego_speed * t), -1)
    leader = np.stack((np.full(16, lanes[1]), 100.0 + leader_gap + leader_speed * t), -1)
    hist = np.stack((ego, leader))
    return scene_from_state(hist, [15, 15], [[4.5, 1.8], [4.5, 1.8]], 0, np.array(lanes), lane=[2, 2])


def test_planner_avoids_a_slower_leader(models):
    sc = _road_scene()
    assert sc.n_targets == 1
    from pip_native.models import ConstantVelocity

    cv = ConstantVelocity(sigma0=0.1, sigma_rate=0.1).eval()
    result = Planner(cv, gap_options=GapOptions(prune=False)).plan(sc)  # every candidate kept in the result
    lat = result.lattice
    straight = np.flatnonzero((lat.lane_offset == 0) & np.isclose(lat.target_speed, sc.ego_state[4]))
    assert straight.size and np.all(result.scores.terms["risk"][straight] > 0.1)  # keeping speed hits it
    assert np.all(result.scores.terms["gap_margin"][straight] < 0)  # and the safe-gap rule says so too
    pruned = Planner(cv).plan(sc)  # by default those are not even predicted
    assert pruned.n_candidates < result.n_candidates and pruned.choice >= 0
    assert not ((pruned.lattice.lane_offset == 0) & np.isclose(pruned.lattice.target_speed, sc.ego_state[4])).any()
    assert result.choice >= 0 and result.scores.terms["risk"][result.choice] < 0.01  # a collision probability
    c = result.candidate(result.choice)
    assert c["chosen"] and (c["lane_offset"] != 0 or c["target_speed"] <= 18.0)
    assert result.plan.shape == (25, 2)
    assert {"lattice", "encode", "cost", "total"} <= set(result.timings) or "predict" in result.timings
    json.dumps(result.to_dict())


def test_planner_with_pip_runs_on_a_recorded_scene(test_ds, models):
    sc = scene_from_dataset(test_ds, _busy_sample(test_ds))
    result = Planner(models["pip"], min_prob=0.05).plan(sc)
    assert result.prediction.conditional
    assert result.prediction.traj.shape[:2] == (result.n_candidates, sc.n_targets)
    assert np.isfinite(result.scores.cost).all()
    assert {"lattice", "encode", "plan", "fusion", "decode", "cost", "total"} <= set(result.timings)
    d = result.to_dict()
    assert len(d["candidates"]) == result.n_candidates and d["choice"] == result.choice
    json.dumps(d)


def test_a_scene_without_targets_plans_on_an_empty_road(models):
    lanes = np.array([1.85, 5.55])
    hist = np.stack((np.full(16, 1.85), 50.0 + 20.0 * np.arange(-15, 1) * 0.2), -1)[None]
    sc = scene_from_state(hist, [15], [[4.5, 1.8]], 0, lanes, lane=[1])
    assert sc.n_targets == 0
    result = Planner(models["pip"]).plan(sc)
    assert result.choice >= 0 and np.all(result.scores.terms["risk"] == 0)


def test_bad_scene_inputs_give_clear_errors(models):
    lanes = np.array([1.85, 5.55])
    hist = np.stack((np.full(16, 1.85), 50.0 + 20.0 * np.arange(-15, 1) * 0.2), -1)[None]
    with pytest.raises(ValueError, match="empty"):
        scene_from_state(np.zeros((0, 16, 2)), [], np.zeros((0, 2)), 0, lanes, grid="pip")
    bad = hist.copy()
    bad[0, -1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        scene_from_state(bad, [15], [[4.5, 1.8]], 0, lanes, lane=[1])
    with pytest.raises(ValueError, match="no lanes"):
        scene_from_state(hist, [15], [[4.5, 1.8]], 0, np.zeros(0), lane=[1])
    with pytest.raises(ValueError, match="lane ids"):
        scene_from_state(hist, [15], [[4.5, 1.8]], 0, lanes)
    with pytest.raises(ValueError, match="out of range"):
        scene_from_state(hist, [15], [[4.5, 1.8]], 3, lanes, lane=[1])
    with pytest.raises(ValueError, match="at least 2 steps"):
        scene_from_state(hist, [1], [[4.5, 1.8]], 0, lanes, lane=[1])
    with pytest.raises(ValueError, match="shape"):
        scene_from_state(hist[:, :10], [15], [[4.5, 1.8]], 0, lanes, lane=[1])
    sc = scene_from_state(hist, [15], [[4.5, 1.8]], 0, lanes, lane=[1])
    with pytest.raises(ValueError, match="shape"):
        predict_candidates(models["pip"], sc, np.zeros((3, 24, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        predict_candidates(models["pip"], sc, np.full((3, 25, 2), np.nan))
    with pytest.raises(TypeError, match="Scene"):
        predict_candidates(models["pip"], {"batch": {}}, np.zeros((3, 25, 2)))
    m = build_model("pip")
    with pytest.raises(ValueError, match="training mode"):
        predict_candidates(m.train(), sc, np.zeros((3, 25, 2)))
    with pytest.raises(ValueError, match="amp"):
        predict_candidates(models["pip"], sc, np.zeros((3, 25, 2)), amp="fp8")
    with pytest.raises(TypeError, match="Scene"):
        Planner(models["cv"]).plan("scene")
    assert isinstance(sc, Scene)


def test_a_lane_that_ends_counts_as_a_collision(models):
    lanes = np.array([1.85, 5.55])
    hist = np.stack((np.full(16, 5.55), 50.0 + 20.0 * np.arange(-15, 1) * 0.2), -1)[None]
    open_road = scene_from_state(hist, [15], [[4.5, 1.8]], 0, lanes, lane=[2])
    ending = scene_from_state(hist, [15], [[4.5, 1.8]], 0, lanes, lane=[2], lane_ends=[np.inf, 90.0])
    planner = Planner(models["cv"])
    free, forced = planner.plan(open_road), planner.plan(ending)
    assert np.all(free.scores.terms["lane_end"] == 0)
    lat = forced.lattice
    stay = lat.lane_offset == 0
    # staying in the ending lane at 20 m/s passes its end (90 m, 2 s ahead) ...
    assert np.all(forced.scores.terms["lane_end"][stay & (lat.target_speed >= 15)] > 0)
    # ... so the planner moves to the lane that goes on, where the open road prefers to stay
    assert forced.candidate(forced.choice)["lane_offset"] == -1 and free.candidate(free.choice)["lane_offset"] == 0
    np.testing.assert_allclose(forced.scores.terms["risk"], forced.scores.terms["lane_end"])
    with pytest.raises(ValueError, match="lane_ends"):
        scene_from_state(hist, [15], [[4.5, 1.8]], 0, lanes, lane=[2], lane_ends=[np.nan, 90.0])


def test_plan_command_writes_figure_json_and_gif(ds_path, tmp_path):
    from pip_native.checkpoint import save_atomic
    from pip_native.cli import main

    out = tmp_path / "plans"
    assert (
        main(
            [
                "plan",
                "--data",
                str(ds_path),
                "--split",
                "all",
                "--find",
                "busy",
                "--model",
                "cv",
                "--out",
                str(out),
                "--gif",
                "--panels",
                "3",
            ]
        )
        == 0
    )
    files = sorted(p.name for p in out.iterdir())
    assert len(files) == 3 and any(f.endswith(".gif") for f in files) and any(f.endswith(".png") for f in files)
    record = json.loads(next(out.glob("plan_*.json")).read_text())
    assert record["model"] == "CV" and len(record["candidates"]) == record["lattice"]["kept"] > 0
    assert sum(c["chosen"] for c in record["candidates"]) == 1
    png = next(out.glob("*.png")).read_bytes()
    assert png[:4] == b"\x89PNG"
    # a checkpoint path works too, and bad inputs are refused with a message
    torch.manual_seed(0)
    model = build_model("pip")
    ckpt = tmp_path / "pip.pt"
    save_atomic(
        {
            "format": "pip_native-checkpoint",
            "version": 1,
            "model": "pip",
            "model_kwargs": {},
            "state_dict": model.state_dict(),
        },
        ckpt,
    )
    assert (
        main(
            ["plan", "--data", str(ds_path), "--split", "all", "--sample", "3", "--model", str(ckpt), "--out", str(out)]
        )
        == 0
    )
    assert main(["plan", "--data", str(tmp_path), "--model", "cv"]) == 2
    assert (
        main(
            [
                "plan",
                "--data",
                str(ds_path),
                "--split",
                "all",
                "--sample",
                "99999999",
                "--model",
                "cv",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    assert main(["plan", "--data", str(ds_path), "--model", str(tmp_path / "missing.pt"), "--out", str(out)]) == 2


def test_no_feasible_candidate_gives_no_choice(models):
    from pip_native.planning import LatticeOptions
    from pip_native.planning.restrict import PER_CANDIDATE

    sc = _road_scene()
    # limits nothing can meet: every combination is rejected
    opts = LatticeOptions(lane_offsets=(0,), speed_offsets=(-10.0,), longitudinal_durations=(2.0,), lon_accel_min=-0.1)
    result = Planner(models["pip"], lattice_options=opts).plan(sc)
    # only the safe fallback is left (braking within the options' limit): it is the choice
    assert result.n_candidates == 1 and result.choice == 0 and result.lattice.lateral_duration[0] == 0
    assert result.prediction.traj.shape == (1, sc.n_targets, 6, 25, 5)
    assert np.all(result.lattice.acceleration[0, :, 1] >= opts.lon_accel_min)
    empty = Planner(models["pip"], lattice_options=opts).score(
        sc, result.lattice._replace(**{k: getattr(result.lattice, k)[:0] for k in PER_CANDIDATE}), {}, 0.0
    )
    assert empty.n_candidates == 0 and empty.choice == -1
    with pytest.raises(ValueError, match="no candidate"):
        _ = empty.plan


def test_default_plan_holds_lane_and_speed():
    sc = _road_scene(ego_speed=24.0)
    plan = default_plan(sc)
    assert plan.shape == (25, 2)
    np.testing.assert_allclose(plan[:, 0], sc.ego_state[0])
    np.testing.assert_allclose(plan[:, 1], sc.ego_state[3] + sc.ego_state[4] * 0.2 * np.arange(1, 26))


@pytest.mark.parametrize("reactions", ["robust", "trust"])
def test_robust_planner_predicts_the_default_plan_in_the_same_batch(models, reactions):
    """With reactions "robust", PiP's prediction under the default plan comes from the candidates' batch: its
    risk term equals scoring against predict_candidates of the default plan alone; the candidates' own
    predictions are unchanged."""
    from pip_native.planning import RiskOptions, collision_risk, predict_candidates, shared_prediction

    sc = _road_scene()
    from pip_native.planning import CostWeights

    # every relation weighted 1: risk_default is then collision_risk's plain sum
    weights = CostWeights(risk_follower=1.0)
    planner = Planner(models["pip"], weights=weights, risk_options=RiskOptions(reactions=reactions))
    result = planner.plan(sc)
    lat = result.lattice
    own = predict_candidates(models["pip"], sc, lat, min_prob=planner.min_prob)
    np.testing.assert_allclose(result.prediction.traj, own.traj, rtol=1e-5, atol=1e-5)
    if reactions == "trust":
        assert "risk_default" not in result.scores.terms
        return
    alone = predict_candidates(models["pip"], sc, default_plan(sc)[None], min_prob=planner.min_prob)
    n = lat.position.shape[0]
    want = collision_risk(
        lat.poses()[:, 1:] if lat.times[0] == 0 else lat.poses(),
        sc.ego_size,
        *shared_prediction(alone.traj[0], alone.mode_prob[0], n),
        sc.target_position,
        sc.target_size,
        planner.risk_options,
    ).risk
    np.testing.assert_allclose(result.scores.terms["risk_default"], want, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(
        result.scores.terms["risk"][:n],
        np.maximum(result.scores.terms["risk_plan"], result.scores.terms["risk_default"])
        + result.scores.terms["lane_end"],
    )
