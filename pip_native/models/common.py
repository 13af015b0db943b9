"""Pieces shared by the models: the prediction container, maneuver bookkeeping, output activations and the
placement of per-vehicle encodings on a grid."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, fields

import torch
from torch import nn

from ..spec import SPEC

N_LAT, N_LON = 3, 2
N_MANEUVERS = N_LAT * N_LON
HIST_LEN, FUT_LEN = SPEC.history_steps, SPEC.future_steps
#: the models' grids, (n_lon, n_lat): PiP's 25 x 5 and the CS-LSTM lane grid's 13 x 3
PIP_GRID, LANE_GRID = SPEC.grid("pip").shape, SPEC.grid("lane").shape

#: the models compute the same functions two ways: the fast paths (default) skip the zeros of the mostly empty
#: grids and the decoder's constant input; the dense paths are the plain definitions, kept to test the fast ones
_FAST = [True]


def fast_paths_enabled(x: "torch.Tensor | None" = None) -> bool:
    """Whether the fast paths are on (and, given a tensor, apply to it: they are for the CPU; on CUDA the dense
    convolutions and cuDNN's fused LSTM are fast already, and gathers would add synchronisations)."""
    return _FAST[0] and (x is None or x.device.type == "cpu")


def _loop_decoder(x: torch.Tensor) -> bool:
    """The decoder's input projection is computed once on the CPU, except when training under autocast, where
    the 25-step loop of small bfloat16 operations costs more than the fused LSTM's redundant projections."""
    return fast_paths_enabled(x) and not (torch.is_grad_enabled() and torch.is_autocast_enabled(x.device.type))


@contextlib.contextmanager
def dense_reference():
    """Within this context the models take their plain dense paths (for tests against the fast ones)."""
    old, _FAST[0] = _FAST[0], False
    try:
        yield
    finally:
        _FAST[0] = old


def maneuver_index(lat: torch.Tensor, lon: torch.Tensor) -> torch.Tensor:
    """Index of the joint maneuver (lon * 3 + lat): 0..5 = keep/left/right x normal, then x brake."""
    return lon * N_LAT + lat


def maneuver_onehots(n: int, device=None, dtype=torch.float32):
    """(6, 3) and (6, 2) one-hots of every joint maneuver, in maneuver_index order."""
    m = torch.arange(N_MANEUVERS, device=device)
    return (nn.functional.one_hot(m % N_LAT, N_LAT).to(dtype), nn.functional.one_hot(m // N_LAT, N_LON).to(dtype))


@dataclass
class Prediction:
    """What every predictor returns, for Nt targets, M maneuver modes and 25 future steps.

    ``traj[..., 0:2]`` are the means (lateral, longitudinal) in metres relative to the target's position at t,
    ``traj[..., 2:4]`` the standard deviations (> 0) and ``traj[..., 4]`` the correlation (|rho| < 1).
    ``mode_prob`` (Nt, M) sums to one over M; with teacher forcing or a uni-modal model, M == 1.
    :meth:`~pip_native.models.predictor.Predictor.predict` returns one for N candidate plans, every field with a
    leading candidate axis (N, Nt, ...): :meth:`candidate` takes one of them.
    """

    traj: torch.Tensor  #: (Nt, M, 25, 5)
    mode_prob: torch.Tensor  #: (Nt, M)
    lat_prob: "torch.Tensor | None" = None  #: (Nt, 3) P(keep, left, right), maneuver models only
    lon_prob: "torch.Tensor | None" = None  #: (Nt, 2) P(normal, brake)
    lat_logits: "torch.Tensor | None" = None
    lon_logits: "torch.Tensor | None" = None

    @property
    def mean(self) -> torch.Tensor:
        """(Nt, M, 25, 2) mean positions."""
        return self.traj[..., :2]

    def _map(self, fn) -> "Prediction":
        return Prediction(
            **{f.name: None if getattr(self, f.name) is None else fn(getattr(self, f.name)) for f in fields(self)}
        )

    def expand(self, n: int) -> "Prediction":
        """This prediction shared by ``n`` candidates: a leading axis of length n (an expanded view, no copy)."""
        return self._map(lambda v: v.unsqueeze(0).expand(n, *v.shape))

    def candidate(self, i: int) -> "Prediction":
        """The prediction under candidate ``i`` of a prediction with a leading candidate axis."""
        return self._map(lambda v: v[i])

    def most_probable(self) -> torch.Tensor:
        """(Nt, 25, 2) the mean trajectory of each target's most probable mode (RMSE protocol)."""
        best = self.mode_prob.argmax(dim=1)
        return self.traj[torch.arange(self.traj.shape[0], device=self.traj.device), best, :, :2]


def output_activation(raw: torch.Tensor) -> torch.Tensor:
    """Raw decoder output (..., 25, 5) -> (mu_x, mu_y, sigma_x, sigma_y, rho): mu the cumulative sum of the
    predicted displacements from the current position, sigma through exp (it means sigma, not 1/sigma), rho
    through tanh."""
    mu = torch.cumsum(raw[..., :2], dim=-2)
    sigma = torch.exp(raw[..., 2:4])
    rho = torch.tanh(raw[..., 4:5])
    return torch.cat([mu, sigma, rho], dim=-1)


def scatter_to_grid(
    enc: torch.Tensor, owner: torch.Tensor, cell: torch.Tensor, n_owners: int, n_lon: int, n_lat: int
) -> torch.Tensor:
    """Place encodings (K, C) of vehicles at ``cell`` (K,) of their owner's grid (``owner`` (K,) in
    [0, n_owners)) into a (n_owners, C, n_lon, n_lat) tensor; cell = column * n_lon + row. Empty cells are 0.
    Entries with cell < 0 are ignored."""
    c = enc.shape[1]
    grid = enc.new_zeros(n_owners * n_lon * n_lat, c)
    keep = cell >= 0
    if keep.any():
        cell, owner, enc = cell[keep], owner[keep], enc[keep]
        row, col = cell % n_lon, cell // n_lon
        grid.index_copy_(0, owner * (n_lon * n_lat) + row * n_lat + col, enc)
    return grid.view(n_owners, n_lon, n_lat, c).permute(0, 3, 1, 2)


def gather_from_grid(grid: torch.Tensor, owner: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
    """The vectors (K, C) at ``cell`` of ``grid[owner]`` (grid: (n_owners, C, n_lon, n_lat)): each vehicle reads
    its own cell (not the k-th occupied cell in memory order, which is what the reference's masked_scatter does)."""
    n_lon = grid.shape[2]
    return grid[owner, :, cell % n_lon, cell // n_lon]


def conv_from_cells(
    conv: nn.Conv2d,
    enc: torch.Tensor,
    owner: torch.Tensor,
    cell: torch.Tensor,
    n_owners: int,
    n_lon: int,
    n_lat: int,
    bias: bool = True,
    channels_last: bool = False,
) -> torch.Tensor:
    """``conv(scatter_to_grid(enc, owner, cell, n_owners, n_lon, n_lat))`` without the grid: a grid holds a few
    vectors among its cells and zeros elsewhere, so each vector adds ``W[:, :, di, dj] @ v`` to the output
    positions its kernel reaches, and every position gets the bias. The same function as the dense convolution
    (up to the order of float sums), at a fraction of its cost; cells must be unique per owner (as the grids
    guarantee). ``conv``: stride 1, no dilation, one group. Returns (n_owners, C_out, H_out, W_out), summed
    in float32 (or float64) also under autocast; without the bias where ``bias`` is False; in the channels-last
    memory layout where ``channels_last`` (elementwise layers and BatchNorm are faster on it)."""
    kh, kw = conv.kernel_size
    ph, pw = conv.padding
    if conv.stride != (1, 1) or conv.dilation != (1, 1) or conv.groups != 1:
        raise ValueError("conv_from_cells handles stride-1, undilated, ungrouped convolutions")
    ho, wo = n_lon + 2 * ph - kh + 1, n_lat + 2 * pw - kw + 1
    cout = conv.out_channels
    keep = cell >= 0
    if not bool(keep.all()):
        enc, owner, cell = enc[keep], owner[keep], cell[keep]
    acc = torch.promote_types(enc.dtype, torch.float32)  # float32 sums under autocast; float64 stays
    out = torch.zeros(n_owners * ho * wo, cout, device=enc.device, dtype=acc)
    if enc.shape[0]:
        k = enc.shape[0]
        w = conv.weight.permute(1, 2, 3, 0).reshape(conv.in_channels, kh * kw * cout)
        taps = (enc @ w).view(k, kh, kw, cout)  # taps[k, di, dj] = W[:, :, di, dj] @ v_k
        row, col = cell % n_lon, cell // n_lon
        orow = row[:, None, None] + ph - torch.arange(kh, device=enc.device)[None, :, None]
        ocol = col[:, None, None] + pw - torch.arange(kw, device=enc.device)[None, None, :]
        valid = (orow >= 0) & (orow < ho) & (ocol >= 0) & (ocol < wo)  # (k, kh, kw)
        flat = (owner[:, None, None] * ho + orow) * wo + ocol
        out = out.index_add(0, flat[valid], taps[valid].to(acc))
    if bias and conv.bias is not None:
        out = out + conv.bias.to(acc)
    out = out.view(n_owners, ho, wo, cout).permute(0, 3, 1, 2)
    return out if channels_last else out.contiguous()


def grid_conv(
    conv: nn.Conv2d, enc: torch.Tensor, owner: torch.Tensor, cell: torch.Tensor, n_owners: int, n_lon: int, n_lat: int
) -> torch.Tensor:
    """The first convolution over a grid of encodings: :func:`conv_from_cells` on the fast path, the grid built
    and convolved on the dense one."""
    if fast_paths_enabled(enc):
        return conv_from_cells(conv, enc, owner, cell, n_owners, n_lon, n_lat)
    return conv(scatter_to_grid(enc, owner, cell, n_owners, n_lon, n_lat))


def after_first(seq: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``seq`` without its first module, applied to ``x`` (the first being a :func:`grid_conv`)."""
    for module in list(seq)[1:]:
        x = module(x)
    return x


def constant_input_lstm(
    lstm: nn.LSTM, gates_x: torch.Tensor, steps: int, head: "nn.Linear | None" = None
) -> torch.Tensor:
    """A one-layer ``nn.LSTM`` (batch first, zero initial state) run for ``steps`` steps on the same input at
    every step, given that input's projection ``gates_x`` = W_ih x + b_ih + b_hh (K, 4H), computed once instead
    of at every step. Returns the hidden states (K, steps, H); the gates are kept in float32 under autocast.
    With ``head``, ``head`` of the hidden states (K, steps, out_features), applied at each step: the (K, steps,
    H) stack of hidden states is never written (on the CPU its copy cost more than the small per-step matmuls).

    The gate columns are reordered once from torch's (i, f, g, o) to (i, f, o, g) and the cell gate's columns
    doubled, so that each step is one matmul-add and one sigmoid over all four gates, with tanh(a) =
    2 sigmoid(2a) - 1 (the same function; torch's CPU tanh is several times slower than its sigmoid on
    AVX2-only machines), also for the cell state's tanh: the loop keeps C = 2 c, so that
    C' = f C + 2 i (2 s_g - 1) = f C - 2 i + 4 i s_g and h = o (2 sigmoid(C) - 1) = 2 o sigmoid(C) - o."""
    hid = lstm.hidden_size
    dev = gates_x.device
    perm = torch.cat(
        [
            torch.arange(0, 2 * hid, device=dev),
            torch.arange(3 * hid, 4 * hid, device=dev),
            torch.arange(2 * hid, 3 * hid, device=dev),
        ]
    )
    acc = torch.promote_types(gates_x.dtype, torch.float32)
    scale = torch.ones(4 * hid, device=gates_x.device, dtype=acc)
    scale[3 * hid :] = 2.0
    gx = gates_x.to(acc).index_select(1, perm) * scale
    w_hh = lstm.weight_hh_l0.t().index_select(1, perm)
    autocast = torch.is_autocast_enabled(gx.device.type)
    w_hh = (w_hh * scale.to(w_hh.dtype)) if autocast else (w_hh.to(acc) * scale)
    if not autocast and not torch.is_grad_enabled():
        return _constant_input_lstm_buffers(gx, w_hh, hid, steps, head)
    out = []
    h = cell2 = None
    for t in range(steps):
        if t == 0:
            s = torch.sigmoid(gx)
        elif autocast:  # the matmul in the autocast type, the sum in float32
            s = torch.sigmoid(gx + (h @ w_hh).to(acc))
        else:
            s = torch.sigmoid_(torch.addmm(gx, h, w_hh))
        i, f, o, sg = s[:, :hid], s[:, hid : 2 * hid], s[:, 2 * hid : 3 * hid], s[:, 3 * hid :]
        base = i * -2.0 if t == 0 else torch.mul(f, cell2).sub_(i, alpha=2.0)  # f C - 2 i
        cell2 = torch.addcmul(base, i, sg, value=4.0)  # 2 c
        h = torch.addcmul(-o, o, torch.sigmoid(cell2), value=2.0)  # o tanh(c)
        out.append(h if head is None else head(h))
    return torch.stack(out, dim=1)


def _constant_input_lstm_buffers(
    gx: torch.Tensor, w_hh: torch.Tensor, hid: int, steps: int, head: "nn.Linear | None"
) -> torch.Tensor:
    """The loop of :func:`constant_input_lstm` without autograd or autocast (inference), on gates ``gx`` and
    ``w_hh`` already reordered and scaled: each step writes into the same few buffers (``out=`` and in-place
    operations) instead of allocating eight tensors, and each step's output goes into its own contiguous row of one
    (steps, K, out) tensor; the same operations otherwise."""
    k = gx.shape[0]
    s = torch.empty_like(gx)
    cell2, sig = gx.new_empty(k, hid), gx.new_empty(k, hid)
    h = gx.new_empty(k, hid)
    out = gx.new_empty(steps, k, hid if head is None else head.out_features)
    head_w = None if head is None else head.weight.t()
    for t in range(steps):
        if t == 0:
            torch.sigmoid(gx, out=s)
        else:
            torch.addmm(gx, h, w_hh, out=s).sigmoid_()
        i, f, o, sg = s[:, :hid], s[:, hid : 2 * hid], s[:, 2 * hid : 3 * hid], s[:, 3 * hid :]
        if t == 0:
            torch.mul(i, -2.0, out=cell2)
        else:
            cell2.mul_(f).sub_(i, alpha=2.0)  # f C - 2 i
        cell2.addcmul_(i, sg, value=4.0)  # 2 c
        torch.sigmoid(cell2, out=sig)
        h = out[t] if head is None else h
        torch.mul(o, sig, out=h).mul_(2.0).sub_(o)  # o tanh(c) = 2 o sigmoid(2 c) - o
        if head is not None:
            torch.addmm(head.bias, h, head_w, out=out[t])
    return out.transpose(0, 1).contiguous()


#: trajectories per call of an encoder's LSTM on the CPU fast path: a block's gates and states (512 x 4 x 64
#: floats, 0.5 MiB) stay in cache over the steps, where the whole batch's (5,632 trajectories in the benchmark's
#: batch) go out to memory at every step; forward and backward about 15% and 30% faster on AVX2 (EPYC)
LSTM_ROWS = 512


class TrajectoryEncoder(nn.Module):
    """Temporal conv (2 -> 32, k=3, pad 1) + LeakyReLU(0.1) over every point, then an LSTM (32 -> 64); returns
    the last hidden state. One call encodes any number of trajectories of equal length."""

    def __init__(self, conv: int = 32, hidden: int = 64, temporal_conv: bool = True):
        super().__init__()
        self.temporal_conv = temporal_conv
        self.embed = nn.Conv1d(2, conv, 3, padding=1) if temporal_conv else nn.Linear(2, conv)
        self.lstm = nn.LSTM(conv, hidden, batch_first=True)
        self.act = nn.LeakyReLU(0.1)

    def forward(self, traj: torch.Tensor) -> torch.Tensor:
        """traj (K, L, 2) -> (K, hidden). On the fast path the LSTM runs over blocks of :data:`LSTM_ROWS`
        trajectories (the same numbers: rows are independent)."""
        if traj.shape[0] == 0:
            return traj.new_zeros(0, self.lstm.hidden_size)
        x = self.embed(traj.transpose(1, 2)).transpose(1, 2) if self.temporal_conv else self.embed(traj)
        x = self.act(x)
        if fast_paths_enabled(x) and x.shape[0] > LSTM_ROWS:
            return torch.cat([self.lstm(block)[1][0][0] for block in x.split(LSTM_ROWS)])
        _, (h, _) = self.lstm(x)
        return h[0]


class ManeuverDecoder(nn.Module):
    """Maneuver heads (enc -> 3, enc -> 2) and an LSTM decoder (enc + 3 + 2 -> 128) fed the same vector at
    each of the 25 steps, Linear(128 -> 5) per step. Training decodes the true maneuver (teacher forcing);
    otherwise all six maneuvers, weighted by P(lat) P(lon)."""

    def __init__(self, enc: int, hidden: int = 128, steps: int = FUT_LEN, maneuvers: bool = True):
        super().__init__()
        self.maneuvers = maneuvers
        self.steps = steps
        extra = N_LAT + N_LON if maneuvers else 0
        if maneuvers:
            self.lat_head = nn.Linear(enc, N_LAT)
            self.lon_head = nn.Linear(enc, N_LON)
        self.lstm = nn.LSTM(enc + extra, hidden, batch_first=True)
        self.out = nn.Linear(hidden, 5)

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        """(K, D) -> (K, 25, 5): the constant input repeated over the steps."""
        if _loop_decoder(x):
            lstm = self.lstm
            return self.decode_gates(torch.addmm(lstm.bias_ih_l0 + lstm.bias_hh_l0, x, lstm.weight_ih_l0.t()))
        h, _ = self.lstm(x.unsqueeze(1).expand(-1, self.steps, -1))
        return output_activation(self.out(h))

    def decode_gates(self, gates_x: torch.Tensor) -> torch.Tensor:
        """(K, 4H) the decoder LSTM's input projection (with both biases) -> (K, 25, 5)."""
        return output_activation(constant_input_lstm(self.lstm, gates_x, self.steps, self.out))

    def forward(
        self,
        enc: torch.Tensor,
        lat: "torch.Tensor | None" = None,
        lon: "torch.Tensor | None" = None,
        modes: str = "all",
        min_prob: float = 0.0,
    ) -> Prediction:
        n = enc.shape[0]
        if not self.maneuvers:
            traj = self.decode(enc).unsqueeze(1)
            return Prediction(traj, enc.new_ones(n, 1))
        lat_logits, lon_logits = self.lat_head(enc), self.lon_head(enc)
        lat_p, lon_p = lat_logits.softmax(-1), lon_logits.softmax(-1)
        if modes == "truth":
            if lat is None or lon is None:
                raise ValueError("modes='truth' (teacher forcing) needs the true `lat` and `lon` maneuvers")
            x = torch.cat(
                [enc, nn.functional.one_hot(lat, N_LAT).to(enc.dtype), nn.functional.one_hot(lon, N_LON).to(enc.dtype)],
                dim=1,
            )
            return Prediction(self.decode(x).unsqueeze(1), enc.new_ones(n, 1), lat_p, lon_p, lat_logits, lon_logits)
        if modes != "all":
            raise ValueError(f"`modes` must be 'all' or 'truth'; got {modes!r}")
        oh_lat, oh_lon = maneuver_onehots(n, enc.device, enc.dtype)
        prob = (lat_p[:, None, :] * oh_lat).sum(-1) * (lon_p[:, None, :] * oh_lon).sum(-1)  # (n, 6)
        if _loop_decoder(enc):
            # the six modes share the encoding's projection; each adds its one-hot's columns of W_ih
            lstm, e = self.lstm, enc.shape[1]
            w = lstm.weight_ih_l0
            gx = torch.addmm(lstm.bias_ih_l0 + lstm.bias_hh_l0, enc, w[:, :e].t())  # (n, 4H)
            mode_cols = oh_lat @ w[:, e : e + N_LAT].t() + oh_lon @ w[:, e + N_LAT :].t()  # (6, 4H)
            gx = gx[:, None, :] + mode_cols[None]  # (n, 6, 4H)
            decode = self.decode_gates
        else:
            gx = torch.cat(
                [enc[:, None, :].expand(-1, N_MANEUVERS, -1), oh_lat.expand(n, -1, -1), oh_lon.expand(n, -1, -1)], dim=2
            )  # (n, 6, D)
            decode = self.decode
        if min_prob > 0.0:
            # decode only the modes that matter; the others keep zero probability and a copy of the best mode
            keep = prob >= min_prob
            keep[torch.arange(n, device=prob.device), prob.argmax(1)] = True
            traj = enc.new_zeros(n, N_MANEUVERS, self.steps, 5)
            traj[keep] = decode(gx[keep]).to(traj.dtype)
            best = traj[torch.arange(n, device=prob.device), prob.argmax(1)]
            traj = torch.where(keep[:, :, None, None], traj, best[:, None])
            prob = torch.where(keep, prob, torch.zeros_like(prob))
            prob = prob / prob.sum(1, keepdim=True)
        else:
            traj = decode(gx.reshape(n * N_MANEUVERS, -1)).view(n, N_MANEUVERS, self.steps, 5)
        return Prediction(traj, prob, lat_p, lon_p, lat_logits, lon_logits)
