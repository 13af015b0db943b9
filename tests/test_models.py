import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from pip_native.data.batch import Batch
from pip_native.models import (
    FT2_OFFSET,
    MODELS,
    ConstantVelocity,
    ManeuverNLL,
    MaskedMSE,
    PiP,
    Prediction,
    bivariate_log_density,
    build_model,
    count_parameters,
    mixture_nll,
)
from pip_native.models.common import gather_from_grid, scatter_to_grid


def random_batch(seed=0, n_samples=4, nt=10, nn_=40, ln=30):
    g = torch.Generator().manual_seed(seed)

    # unique cells per owner, as the grid kernel guarantees
    def cells(owner, n_cells):
        out = torch.empty(owner.shape[0], dtype=torch.int64)
        for o in owner.unique():
            idx = (owner == o).nonzero()[:, 0]
            out[idx] = torch.randperm(n_cells, generator=g)[: idx.numel()]
        return out

    target_sample = torch.sort(torch.randint(0, n_samples, (nt,), generator=g)).values
    nbr_target = torch.sort(torch.randint(0, nt, (nn_,), generator=g)).values
    lane_nbr_target = torch.sort(torch.randint(0, nt, (ln,), generator=g)).values
    return Batch(
        target_hist=torch.randn(nt, 16, 2, generator=g),
        nbr_hist=torch.randn(nn_, 16, 2, generator=g),
        nbr_target=nbr_target,
        nbr_cell=cells(nbr_target, 125),
        ego_cell=torch.randint(0, 125, (nt,), generator=g),
        plan=torch.randn(nt, 25, 2, generator=g) * 10,
        target_sample=target_sample,
        target_cell=cells(target_sample, 125),
        sample_row=torch.arange(n_samples),
        target_row=torch.arange(nt),
        fut=torch.randn(nt, 25, 2, generator=g),
        fut_mask=torch.rand(nt, 25, generator=g) > 0.2,
        lat=torch.randint(0, 3, (nt,), generator=g),
        lon=torch.randint(0, 2, (nt,), generator=g),
        lane_nbr_hist=torch.randn(ln, 16, 2, generator=g),
        lane_nbr_target=lane_nbr_target,
        lane_nbr_cell=cells(lane_nbr_target, 39),
    )


@pytest.mark.parametrize("name", sorted(MODELS))
def test_shapes_and_output_ranges(name):
    torch.manual_seed(0)
    model = build_model(name).eval()
    batch = random_batch()
    with torch.no_grad():
        pred = model(batch)
    m = pred.traj.shape[1]
    assert pred.traj.shape == (10, m, 25, 5) and m in (1, 6)
    assert pred.mode_prob.shape == (10, m)
    torch.testing.assert_close(pred.mode_prob.sum(1), torch.ones(10))
    assert (pred.traj[..., 2:4] > 0).all()
    assert (pred.traj[..., 4].abs() < 1).all()
    assert pred.most_probable().shape == (10, 25, 2)
    if pred.lat_prob is not None:
        torch.testing.assert_close(pred.lat_prob.sum(1), torch.ones(10))
        torch.testing.assert_close(pred.lon_prob.sum(1), torch.ones(10))
        tf = model(batch, modes="truth")
        assert tf.traj.shape == (10, 1, 25, 5)
        # teacher forcing decodes exactly the true maneuver's mode of the full decode
        idx = batch.lon * 3 + batch.lat
        torch.testing.assert_close(tf.traj[:, 0], pred.traj[torch.arange(10), idx], rtol=1e-5, atol=1e-5)


def test_parameter_counts_match_protocol():
    # docs/protocol.md: PiP about 2.6 M parameters, 2.3 M of them in the fusion FCN; CS-LSTM about 0.2 M
    pip = PiP()
    assert abs(count_parameters(pip) - 2.6e6) < 0.1e6
    assert abs(count_parameters(pip.fusion) - 2.3e6) < 0.1e6
    assert abs(count_parameters(build_model("cslstm")) - 0.2e6) < 0.02e6


def test_fusion_gathers_each_targets_own_cell():
    # Distinct vectors per cell; targets listed in an order unlike the cells' memory order.
    grid = torch.arange(2 * 3 * 25 * 5, dtype=torch.float32).view(2, 3, 25, 5)
    owner = torch.tensor([0, 0, 1])
    cell = torch.tensor([3, 100, 7])  # cell = col * 25 + row: cell 100 (row 0) precedes cell 3 (row 3) in memory
    got = gather_from_grid(grid, owner, cell)
    for k in range(3):
        row, col = int(cell[k]) % 25, int(cell[k]) // 25
        torch.testing.assert_close(got[k], grid[owner[k], :, row, col])
    # the reference's masked_scatter order hands target j the j-th occupied cell in memory order
    occupied = torch.zeros(2, 25, 5, dtype=torch.bool)
    occupied[owner, cell % 25, cell // 25] = True
    masked_order = grid.permute(0, 2, 3, 1)[occupied]
    assert not torch.equal(masked_order, got)


def test_pip_is_equivariant_to_the_order_of_targets():
    # With each target reading its own cell, listing the targets in another order only permutes the output;
    # the masked_scatter order of the reference code would hand vectors to the wrong targets.
    torch.manual_seed(1)
    model = PiP().eval()
    batch = random_batch(seed=3)
    perm = torch.randperm(10)
    inv = torch.argsort(perm)
    pb = batch.replace(
        **{
            k: getattr(batch, k)[perm]
            for k in (
                "target_hist",
                "ego_cell",
                "plan",
                "target_sample",
                "target_cell",
                "fut",
                "fut_mask",
                "lat",
                "lon",
            )
        }
    )
    pb = pb.replace(nbr_target=inv[batch.nbr_target], lane_nbr_target=inv[batch.lane_nbr_target])
    with torch.no_grad():
        a, b = model(batch), model(pb)
    torch.testing.assert_close(b.traj, a.traj[perm], rtol=1e-5, atol=1e-5)


def test_plan_changes_pip_but_not_noplan():
    torch.manual_seed(2)
    batch = random_batch()
    other = batch.replace(plan=batch.plan + torch.linspace(0, 20, 25)[None, :, None])
    pip, noplan = PiP().eval(), build_model("pip-noplan").eval()
    with torch.no_grad():
        assert not torch.allclose(pip(batch).traj, pip(other).traj)
        torch.testing.assert_close(noplan(batch).traj, noplan(other).traj)


def test_scatter_ignores_missing_cells():
    enc = torch.ones(3, 4)
    g = scatter_to_grid(enc, torch.tensor([0, 1, 1]), torch.tensor([5, -1, 0]), 2, 25, 5)
    assert g.shape == (2, 4, 25, 5)
    assert g.sum() == 8 and g[0, :, 5, 0].sum() == 4 and g[1, :, 0, 0].sum() == 4


def test_log_density_against_scipy():
    rng = np.random.default_rng(0)
    for _ in range(20):
        mu, sig, rho = rng.normal(size=2), rng.uniform(0.1, 3, size=2), rng.uniform(-0.95, 0.95)
        y = mu + rng.normal(size=2) * 2
        cov = [[sig[0] ** 2, rho * sig[0] * sig[1]], [rho * sig[0] * sig[1], sig[1] ** 2]]
        traj = torch.tensor([*mu, *sig, rho], dtype=torch.float64)
        got = bivariate_log_density(traj, torch.tensor(y)).item()
        assert got == pytest.approx(multivariate_normal(mu, cov).logpdf(y), rel=1e-10, abs=1e-10)


def test_mixture_nll_against_scipy():
    rng = np.random.default_rng(1)
    traj = torch.tensor(
        np.concatenate(
            [
                rng.normal(size=(2, 6, 25, 2)),
                rng.uniform(0.2, 2, size=(2, 6, 25, 2)),
                rng.uniform(-0.9, 0.9, size=(2, 6, 25, 1)),
            ],
            axis=-1,
        )
    )
    prob = torch.tensor(rng.dirichlet(np.ones(6), size=2))
    fut = torch.tensor(rng.normal(size=(2, 25, 2)))
    got = mixture_nll(Prediction(traj, prob), fut)
    t = traj.numpy()
    for i in range(2):
        for s in (0, 24):
            dens = sum(
                prob[i, m].item()
                * multivariate_normal(
                    t[i, m, s, :2],
                    [
                        [t[i, m, s, 2] ** 2, t[i, m, s, 4] * t[i, m, s, 2] * t[i, m, s, 3]],
                        [t[i, m, s, 4] * t[i, m, s, 2] * t[i, m, s, 3], t[i, m, s, 3] ** 2],
                    ],
                ).pdf(fut[i, s].numpy())
                for m in range(6)
            )
            assert got[i, s].item() == pytest.approx(-np.log(dens), rel=1e-9)
    # a density per ft^2 is (1/0.3048)^2 times smaller: +2 ln(3.28084) = 2.3762 nats (not 2.3766)
    assert FT2_OFFSET == pytest.approx(2 * np.log(3.280839895), abs=1e-9)


def test_losses_are_masked():
    torch.manual_seed(0)
    batch = random_batch()
    model = PiP()
    pred = model(batch, modes="truth")
    mse = MaskedMSE()(pred, batch.fut, batch.fut_mask)
    fut2 = batch.fut.clone()
    fut2[~batch.fut_mask] = 1e6  # masked points do not count
    assert MaskedMSE()(pred, fut2, batch.fut_mask).item() == pytest.approx(mse.item())
    nll = ManeuverNLL()(pred, fut2, batch.fut_mask, batch.lat, batch.lon)
    assert torch.isfinite(nll)
    nll.backward()
    assert all(p.grad is not None for p in model.decoder.parameters())


def test_pruned_decoding_keeps_probable_modes():
    torch.manual_seed(4)
    model = PiP().eval()
    batch = random_batch()
    with torch.no_grad():
        full, pruned = model(batch), model(batch, min_prob=0.05)
    keep = full.mode_prob >= 0.05
    torch.testing.assert_close(pruned.traj[keep], full.traj[keep], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(pruned.most_probable(), full.most_probable())
    torch.testing.assert_close(pruned.mode_prob.sum(1), torch.ones(10))


def test_constant_velocity():
    hist = torch.zeros(2, 16, 2)
    hist[:, :, 1] = torch.arange(-15, 1) * 0.2 * 20.0  # 20 m/s longitudinal
    zero = torch.zeros(2, dtype=torch.int64)
    pred = ConstantVelocity()(
        Batch(target_hist=hist, target_sample=zero, target_cell=zero, target_row=zero, sample_row=zero[:1])
    )
    torch.testing.assert_close(pred.mean[0, 0, :, 1], 20.0 * 0.2 * torch.arange(1, 26, dtype=torch.float32))
    torch.testing.assert_close(pred.mean[0, 0, :, 0], torch.zeros(25))
    with pytest.raises(ValueError, match="`window` must be >= 1"):
        ConstantVelocity(window=0)


def test_unknown_model_name():
    with pytest.raises(ValueError, match="unknown model 'pipp'"):
        build_model("pipp")
