"""The plan-conditioned predictor interface: encode once, predict for N plans; the plain forward is the same
function; the planner's batched prediction goes through it and gives the numbers of the model's own stages."""

import numpy as np
import pytest
import torch

from pip_native import pretrained
from pip_native.data import PiPDataset
from pip_native.models import MODELS, FixedPredictor, Observation, PiP, Predictor, build_model
from pip_native.planning import plan_lattice, predict_candidates, scene_from_dataset, uses_plan
from pip_native.spec import SPEC

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CONDITIONED = {"pip", "pip-nofusion"}


@pytest.fixture(scope="module")
def ds(ds_path):
    return PiPDataset(ds_path, "all", plan="fitted")


@pytest.fixture(scope="module")
def batch(ds):
    return ds.collate([ds[i] for i in range(0, 200, 9)])


@pytest.fixture(scope="module")
def scene(ds):
    counts = np.diff(ds.arrays["target_offsets"])[ds.indices]
    return scene_from_dataset(ds, int(np.flatnonzero(counts >= 4)[0]))


def model(name):
    torch.manual_seed(0)
    m = build_model(name).eval()
    for mod in m.modules():  # BatchNorm away from the identity
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.5, 0.5)
            mod.running_var.uniform_(0.5, 2.0)
    return m


@pytest.mark.parametrize("name", sorted(MODELS))
def test_every_model_is_a_predictor(name):
    m = build_model(name)
    assert isinstance(m, Predictor) and m.plan_conditioned == (name in CONDITIONED) == uses_plan(m)
    assert isinstance(m, FixedPredictor) == (not m.plan_conditioned and not isinstance(m, PiP))
    assert m.n_modes == (1 if name in ("slstm", "cv") else 6)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_forward_is_encode_then_predict_under_the_batchs_plan(name, batch):
    m = model(name)
    with torch.no_grad():
        for modes, min_prob in (("all", 0.0), ("all", 0.1), ("truth", 0.0)):
            a = m(batch, modes=modes, min_prob=min_prob)
            obs = m.encode(batch)
            assert isinstance(obs, Observation) and obs.batch is batch
            b = m.predict(obs, batch.plan[None] if m.plan_conditioned else None, modes=modes, min_prob=min_prob)
            assert b.traj.shape == (1,) + a.traj.shape and b.mode_prob.shape == (1,) + a.mode_prob.shape
            assert torch.equal(a.traj, b.candidate(0).traj) and torch.equal(a.mode_prob, b.candidate(0).mode_prob)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_predict_for_n_plans_is_forward_under_each(name, batch):
    m = model(name)
    g = torch.Generator().manual_seed(1)
    plans = batch.plan[None] + torch.randn(4, 1, SPEC.future_steps, 2, generator=g).cumsum(2)
    with torch.no_grad():
        obs = m.encode(batch)
        pred = m.predict(obs, plans, min_prob=0.05)
        assert pred.traj.shape[:2] == (4, batch.n_targets) and pred.mode_prob.shape == (4, batch.n_targets, m.n_modes)
        for i in range(4):
            one = m(batch.replace(plan=plans[i]), min_prob=0.05)
            torch.testing.assert_close(pred.candidate(i).traj, one.traj, rtol=1e-5, atol=2e-5)
            torch.testing.assert_close(pred.candidate(i).mode_prob, one.mode_prob, rtol=1e-5, atol=1e-6)
    if m.plan_conditioned:
        assert (pred.traj[0] - pred.traj[-1]).abs().max() > 1e-4
    else:
        # one prediction shared by the candidates: an expanded view, not N copies
        assert pred.traj.stride(0) == 0 and pred.mode_prob.stride(0) == 0


def test_pip_refuses_plans_of_another_shape(batch):
    m = model("pip")
    obs = m.encode(batch)
    with pytest.raises(ValueError, match=r"`plans` must be \(N, \d+, F, 2\)"):
        m.predict(obs, batch.plan)
    with pytest.raises(ValueError, match="got None"):
        m.predict(obs, None)


def test_the_planner_takes_predictors_only(scene):
    with pytest.raises(TypeError, match="pip_native predictor"):
        predict_candidates(torch.nn.Linear(2, 2), scene, np.zeros((2, SPEC.future_steps, 2)))


def _stages(m: PiP, scene, plans: np.ndarray, min_prob: float):
    """PiP's stages called one by one, as the planner called them before the interface existed."""
    batch = scene.batch
    n, k = plans.shape[0], scene.n_targets
    with torch.inference_mode():
        enc = m.encode(batch).features
        pos = torch.as_tensor(scene.target_position, dtype=torch.float32)
        rel = (torch.as_tensor(plans, dtype=torch.float32)[:, None] - pos[None, :, None, :]).reshape(
            n * k, SPEC.future_steps, 2
        )

        def rep(x):
            return x.unsqueeze(0).expand(n, *x.shape).reshape(n * k, *x.shape[1:])

        t = m.target_encoding({key: rep(v) for key, v in enc.items()}, rel, rep(batch.ego_cell))
        t = m.fuse(t, torch.arange(n).repeat_interleave(k), batch.target_cell.repeat(n), n)
        pred = m.decoder(t, modes="all", min_prob=min_prob)
    return pred.traj.reshape(n, k, -1, SPEC.future_steps, 5).numpy(), pred.mode_prob.reshape(n, k, -1).numpy()


@pytest.mark.parametrize("name", ["pip", "pip-nofusion"])
def test_shipped_weights_predict_what_their_stages_give(name, scene):
    """The planner's prediction through the interface is bit for bit the composition of the model's stages."""
    m = pretrained.load(name).eval()
    lat = plan_lattice(scene.ego_state, scene.lanes, scene.current_lane, scene.road_bounds)
    plans = lat.position[:: max(1, lat.position.shape[0] // 16)]
    for min_prob in (0.0, 0.01):
        got = predict_candidates(m, scene, plans, min_prob=min_prob)
        traj, prob = _stages(m, scene, plans, min_prob)
        assert np.array_equal(got.traj, traj) and np.array_equal(got.mode_prob, prob)


@pytest.mark.parametrize("name", ["pip-noplan", "cslstm", "cv"])
def test_shipped_fixed_predictors_share_their_forward(name, scene):
    m = pretrained.load(name).eval()
    plans = np.zeros((3, SPEC.future_steps, 2)) + scene.ego_future
    got = predict_candidates(m, scene, plans)
    with torch.no_grad():
        ref = m(scene.batch)
    assert not got.conditional and np.array_equal(got.traj[2], ref.traj.numpy())
    assert np.array_equal(got.mode_prob[0], ref.mode_prob.numpy())
