"""The models' fast paths (convolutions from the occupied cells only, the decoder's input projection computed once)
compute the same functions, values and gradients, as their plain dense definitions."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from pip_native.data import PiPDataset, preprocess
from pip_native.data.synthetic import highway_tracks
from pip_native.models import build_model
from pip_native.models.common import (
    constant_input_lstm,
    conv_from_cells,
    dense_reference,
    fast_paths_enabled,
    scatter_to_grid,
)
from pip_native.training import training_loss

TRAINABLE = ("pip", "pip-noplan", "pip-nofusion", "cslstm", "slstm")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    out = tmp_path_factory.mktemp("fast") / "ds"
    preprocess(highway_tracks(15_000, seed=5), out, progress=False)
    ds = PiPDataset(out, "train", plan="truth")
    return ds.collate([ds[i] for i in range(0, 240, 15)])


@pytest.mark.parametrize("padding", [0, 1])
@pytest.mark.parametrize("kernel", [(3, 3), (3, 1)])
def test_conv_from_cells_equals_the_dense_convolution(padding, kernel):
    g = torch.Generator().manual_seed(0)
    conv = nn.Conv2d(6, 5, kernel, padding=padding)
    n_owners, n_lon, n_lat = 4, 25, 5
    owner = torch.tensor([0, 0, 0, 1, 1, 3, 3, 3, 3])
    # corners, edges, the middle; one entry off the grid (-1); owner 2 empty
    cell = torch.tensor([0, 24, 124, 12, -1, 100, 4, 60, 120])
    enc = torch.randn(owner.shape[0], 6, generator=g, requires_grad=True)
    dense = conv(scatter_to_grid(enc, owner, cell, n_owners, n_lon, n_lat))
    fast = conv_from_cells(conv, enc, owner, cell, n_owners, n_lon, n_lat)
    assert fast.shape == dense.shape and fast.is_contiguous()
    torch.testing.assert_close(fast, dense, rtol=1e-5, atol=1e-6)
    w = torch.randn(dense.shape, generator=g)
    ge_d, gw_d, gb_d = torch.autograd.grad((dense * w).sum(), [enc, conv.weight, conv.bias])
    ge_f, gw_f, gb_f = torch.autograd.grad((fast * w).sum(), [enc, conv.weight, conv.bias])
    for a, b in ((ge_f, ge_d), (gw_f, gw_d), (gb_f, gb_d)):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    # nothing on the grid: the bias everywhere
    empty = conv_from_cells(conv, enc[:0], owner[:0], cell[:0], 2, n_lon, n_lat)
    torch.testing.assert_close(empty, conv(torch.zeros(2, 6, n_lon, n_lat)))


def test_conv_from_cells_refuses_strided_convolutions():
    with pytest.raises(ValueError):
        conv_from_cells(
            nn.Conv2d(2, 2, 3, stride=2),
            torch.zeros(1, 2),
            torch.zeros(1, dtype=torch.long),
            torch.zeros(1, dtype=torch.long),
            1,
            25,
            5,
        )


def test_constant_input_lstm_equals_nn_lstm():
    torch.manual_seed(0)
    lstm = nn.LSTM(7, 9, batch_first=True)
    x = torch.randn(5, 7, requires_grad=True)
    ref, _ = lstm(x[:, None].expand(-1, 25, -1))
    gx = x @ lstm.weight_ih_l0.t() + lstm.bias_ih_l0 + lstm.bias_hh_l0
    got = constant_input_lstm(lstm, gx, 25)
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-6)
    params = [x] + list(lstm.parameters())
    for a, b in zip(torch.autograd.grad(got.sum(), params), torch.autograd.grad(ref.sum(), params)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_constant_input_lstm_with_a_head_equals_the_head_of_the_hidden_states():
    # the per-step output layer (the decoder's Linear(H -> 5) at each step): values and gradients, float64
    torch.manual_seed(1)
    lstm, head = nn.LSTM(7, 9, batch_first=True).double(), nn.Linear(9, 5).double()
    x = torch.randn(6, 7, dtype=torch.float64, requires_grad=True)
    ref = head(lstm(x[:, None].expand(-1, 11, -1))[0])
    gx = x @ lstm.weight_ih_l0.t() + lstm.bias_ih_l0 + lstm.bias_hh_l0
    got = constant_input_lstm(lstm, gx, 11, head)
    assert got.shape == (6, 11, 5)
    torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-12)
    w = torch.randn(ref.shape, dtype=torch.float64)
    params = [x, *lstm.parameters(), *head.parameters()]
    for a, b in zip(torch.autograd.grad((got * w).sum(), params), torch.autograd.grad((ref * w).sum(), params)):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("with_head", [False, True])
@pytest.mark.parametrize("mode", ["inference", "no_grad"])
def test_constant_input_lstm_without_autograd_writes_into_buffers_and_equals_nn_lstm(with_head, mode):
    # without autograd (inference) the loop writes into a few reused buffers: the same values, float64
    torch.manual_seed(2)
    lstm, head = nn.LSTM(7, 9, batch_first=True).double(), nn.Linear(9, 5).double()
    x = torch.randn(6, 7, dtype=torch.float64)
    gx = x @ lstm.weight_ih_l0.t() + lstm.bias_ih_l0 + lstm.bias_hh_l0
    context = torch.inference_mode() if mode == "inference" else torch.no_grad()
    with context:
        ref = lstm(x[:, None].expand(-1, 13, -1))[0]
        ref = head(ref) if with_head else ref
        got = constant_input_lstm(lstm, gx, 13, head if with_head else None)
        with torch.enable_grad():  # the autograd path, for comparison (no graph is recorded in inference mode)
            listed = constant_input_lstm(lstm, gx, 13, head if with_head else None)
    assert got.shape == ref.shape and got.is_contiguous()
    torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(got, listed, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("rows", [None, 7])
@pytest.mark.parametrize("temporal_conv", [True, False])
def test_trajectory_encoder_in_blocks_equals_the_whole_batch(monkeypatch, rows, temporal_conv):
    # the fast path runs the LSTM over blocks of LSTM_ROWS trajectories: the same values and gradients, float64
    # (the default block size with a last partial block, and a small one: many blocks)
    from pip_native.models import common

    if rows is not None:
        monkeypatch.setattr(common, "LSTM_ROWS", rows)
    torch.manual_seed(2)
    enc = common.TrajectoryEncoder(temporal_conv=temporal_conv).double()
    k = common.LSTM_ROWS * 2 + 3
    traj = torch.randn(k, common.HIST_LEN, 2, dtype=torch.float64, requires_grad=True)
    w = torch.randn(k, enc.lstm.hidden_size, dtype=torch.float64)
    params = [traj, *enc.parameters()]
    fast = enc(traj)
    g_fast = torch.autograd.grad((fast * w).sum(), params)
    with dense_reference():
        dense = enc(traj)
        g_dense = torch.autograd.grad((dense * w).sum(), params)
    torch.testing.assert_close(fast, dense, rtol=1e-12, atol=1e-12)
    for a, b in zip(g_fast, g_dense):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def as_double(batch):
    return batch.apply(lambda v: v.double() if v.is_floating_point() else v)


@pytest.mark.parametrize("name", TRAINABLE)
def test_models_fast_equals_dense(name, batch, monkeypatch):
    # in float64 the two paths agree to ~1e-12: the same function (in float32 the untrained models' gradients
    # differ by rounding amplified through the network, ~1e-4 relative); the encoders' LSTMs in blocks of 16
    # trajectories here, so that this small batch takes several (the plans two)
    from pip_native.models import common

    monkeypatch.setattr(common, "LSTM_ROWS", 16)
    assert batch.n_targets + batch.nbr_hist.shape[0] > 2 * common.LSTM_ROWS
    torch.manual_seed(0)
    model = build_model(name).double()
    b = as_double(batch)
    params = list(model.parameters())
    assert fast_paths_enabled()
    # training mode (batch statistics in the fusion's BatchNorm): values and every parameter's gradient
    model.train()
    for phase in ("mse", "nll"):
        fast = training_loss(model(b, modes="truth"), b, phase)
        g_fast = torch.autograd.grad(fast, params, allow_unused=True)
        with dense_reference():
            assert not fast_paths_enabled()
            dense = training_loss(model(b, modes="truth"), b, phase)
            g_dense = torch.autograd.grad(dense, params, allow_unused=True)
        assert fast_paths_enabled()
        torch.testing.assert_close(fast, dense, rtol=1e-12, atol=1e-12)
        for (pname, _), x, y in zip(model.named_parameters(), g_fast, g_dense):
            assert (x is None) == (y is None), pname
            if x is not None:
                torch.testing.assert_close(
                    x, y, rtol=1e-9, atol=1e-9 * float(y.abs().max()) + 1e-12, msg=lambda m: f"{pname}: {m}"
                )
    # evaluation: all six modes, and the pruned decoding
    model.eval()
    with torch.no_grad():
        for min_prob in (0.0, 0.1):
            fast = model(b, modes="all", min_prob=min_prob)
            with dense_reference():
                dense = model(b, modes="all", min_prob=min_prob)
            torch.testing.assert_close(fast.traj, dense.traj, rtol=1e-10, atol=1e-10)
            torch.testing.assert_close(fast.mode_prob, dense.mode_prob, rtol=1e-12, atol=1e-12)
    # and in float32, to rounding
    model.float()
    with torch.no_grad():
        fast = model(batch)
        with dense_reference():
            dense = model(batch)
    torch.testing.assert_close(fast.traj, dense.traj, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("name", ["pip", "cslstm"])
def test_models_fast_equals_dense_under_bf16_autocast(name, batch):
    torch.manual_seed(0)
    model = build_model(name).eval()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        fast = model(batch).traj.float()
        with dense_reference():
            dense = model(batch).traj.float()
    ref = model(batch).traj
    # both within bf16 rounding of the float32 prediction
    scale = ref.abs().amax() + 1.0
    assert (fast - ref).abs().amax() / scale < 0.05
    assert (dense - ref).abs().amax() / scale < 0.05


@pytest.mark.parametrize("crowded", [False, True])
def test_fusion_from_cells_equals_the_dense_fusion(crowded):
    # a sparse batch (the second convolution is decomposed) and a crowded one (it falls back to the dense one)
    from pip_native.models.pip import TargetFusion

    torch.manual_seed(0)
    fusion = TargetFusion(112).double().train()
    g = torch.Generator().manual_seed(1)
    n = 6
    owner, cell = [], []
    for s in range(n):
        k = 60 if crowded else 1 + s % 3
        owner += [s] * k
        cell += torch.randperm(125, generator=g)[:k].tolist()
    owner, cell = torch.tensor(owner), torch.tensor(cell)
    enc = torch.randn(owner.shape[0], 112, generator=g, dtype=torch.float64, requires_grad=True)
    dense_calls = []
    hook = fusion.down2.register_forward_hook(lambda *a: dense_calls.append(1))
    fast = fusion.forward_cells(enc, owner, cell, n)
    assert bool(dense_calls) == crowded
    hook.remove()
    with dense_reference():
        dense = fusion.forward_cells(enc, owner, cell, n)
    torch.testing.assert_close(fast, dense, rtol=1e-12, atol=1e-12)
    w = torch.randn(dense.shape, generator=g, dtype=torch.float64)
    params = [enc] + list(fusion.parameters())
    for a, b in zip(torch.autograd.grad((fast * w).sum(), params), torch.autograd.grad((dense * w).sum(), params)):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)


def test_fast_paths_are_for_the_cpu():
    meta = torch.empty(1, device="meta")
    assert fast_paths_enabled(torch.zeros(1)) and not fast_paths_enabled(meta)


@pytest.mark.parametrize("crowded", [False, True])
def test_fusion_at_the_targets_cells_equals_the_gathered_dense_fusion(crowded):
    from pip_native.models.common import gather_from_grid
    from pip_native.models.pip import TargetFusion, transposed_conv_at

    torch.manual_seed(0)
    fusion = TargetFusion(112).double().eval()
    for mod in fusion.modules():  # running statistics away from (0, 1)
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.5, 0.5)
            mod.running_var.uniform_(0.5, 2.0)
    g = torch.Generator().manual_seed(2)
    n = 5
    owner, cell = [], []
    for s in range(n):
        k = 70 if crowded else 1 + s
        owner += [s] * k
        cell += torch.randperm(125, generator=g)[:k].tolist()
    owner, cell = torch.tensor(owner), torch.tensor(cell)
    enc = torch.randn(owner.shape[0], 112, generator=g, dtype=torch.float64)
    with torch.no_grad():
        at = fusion.forward_cells_at(enc, owner, cell, n)
        with dense_reference():
            dense = gather_from_grid(fusion(scatter_to_grid(enc, owner, cell, n, 25, 5)), owner, cell)
    torch.testing.assert_close(at, dense, rtol=1e-12, atol=1e-12)
    # the transposed convolution at every cell of the map equals the whole map
    x = torch.randn(2, 224, 13, 3, generator=g, dtype=torch.float64)
    o, c = torch.meshgrid(torch.arange(2), torch.arange(125), indexing="ij")
    o, c = o.reshape(-1), c.reshape(-1)
    full = fusion.up2[0](x)
    torch.testing.assert_close(transposed_conv_at(fusion.up2[0], x, o, c % 25, c // 25), full[o, :, c % 25, c // 25])


@pytest.mark.parametrize("layout", ["edges", "eight", "one_and_many"])
def test_fusion_in_eval_from_the_touched_cells_equals_the_dense_fusion(layout):
    """The eval path's first block at the touched pooled windows and its second convolution from the taps that
    land on an output some target reads: lone targets at the grid's corners and edges (the ceil-mode windows
    past the map), eight per grid (the benchmark's and the planner's occupancy: decomposed, not dense), and a
    lone target beside a crowded grid; float64 against the dense fusion read at the targets' cells, and the
    float32 path to rounding."""
    from pip_native.models.common import gather_from_grid
    from pip_native.models.pip import TargetFusion

    torch.manual_seed(0)
    fusion = TargetFusion(112).double().eval()
    for mod in fusion.modules():  # running statistics away from (0, 1), some negative scales
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.5, 0.5)
            mod.running_var.uniform_(0.5, 2.0)
            mod.weight.data = torch.empty_like(mod.weight).uniform_(-1.5, 1.5)
    g = torch.Generator().manual_seed(4)
    if layout == "edges":
        cells = [0, 24, 100, 124, 12, 112, 1, 23, 50, 74, 62]  # corners, edge rows and columns, the centre
        owner, cell = list(range(len(cells))), cells
    elif layout == "eight":
        owner = [s for s in range(8) for _ in range(8)]
        cell = [c for _ in range(8) for c in torch.randperm(125, generator=g)[:8].tolist()]
    else:
        owner = [0] + [1] * 90
        cell = [124] + torch.randperm(125, generator=g)[:90].tolist()
    owner, cell = torch.tensor(owner), torch.tensor(cell)
    n = int(owner.max()) + 1
    enc = torch.randn(owner.shape[0], 112, generator=g, dtype=torch.float64)
    dense_calls = []
    hook = fusion.down2.register_forward_hook(lambda *a: dense_calls.append(1))
    with torch.no_grad():
        at = fusion.forward_cells_at(enc, owner, cell, n)
        hook.remove()
        with dense_reference():
            dense = gather_from_grid(fusion(scatter_to_grid(enc, owner, cell, n, 25, 5)), owner, cell)
        torch.testing.assert_close(at, dense, rtol=1e-12, atol=1e-12)
        assert not dense_calls  # every layout here takes the decomposed second convolution
        fusion.float()
        torch.testing.assert_close(
            fusion.forward_cells_at(enc.float(), owner, cell, n), dense.float(), rtol=1e-4, atol=1e-4
        )


def test_plan_branch_at_one_cell_equals_the_dense_branch():
    """The planning tensor's branch from its single occupied cell, at every cell of the grid and off it (-1),
    in float64 and float32."""
    from pip_native.models.pip import _Branch

    torch.manual_seed(0)
    branch = _Branch().double()
    g = torch.Generator().manual_seed(3)
    cell = torch.cat([torch.arange(125), torch.tensor([-1, -1])])
    k = cell.shape[0]
    enc = torch.randn(k, 64, generator=g, dtype=torch.float64)
    enc[::7] *= 0.01  # taps near the bias: the maxima mix taps and bias
    with torch.no_grad():
        fast = branch.one_cell(enc, cell)
        dense = branch(scatter_to_grid(enc, torch.arange(k), cell, k, 25, 5))
        assert fast.shape == dense.shape == (k, 16, 9, 1)
        torch.testing.assert_close(fast, dense, rtol=1e-12, atol=1e-12)
        branch.float()
        torch.testing.assert_close(
            branch.one_cell(enc.float(), cell),
            branch(scatter_to_grid(enc.float(), torch.arange(k), cell, k, 25, 5)),
            rtol=1e-5,
            atol=1e-5,
        )
