"""PiP (Song et al., ECCV 2020) with its ablations PiP-noPlan and PiP-noFusion; sizes from the reference code."""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import torch
from torch import nn

from .common import (
    PIP_GRID,
    ManeuverDecoder,
    Prediction,
    TrajectoryEncoder,
    after_first,
    conv_from_cells,
    fast_paths_enabled,
    gather_from_grid,
    grid_conv,
    scatter_to_grid,
)
from .predictor import Observation, Predictor, _mark

if TYPE_CHECKING:
    from ..data.batch import Batch

GRID = PIP_GRID  # longitudinal rows x lateral columns of the PiP grid (25 x 5)


class _Branch(nn.Sequential):
    """Conv2d(64 -> 64, 3) + LReLU -> MaxPool(3, stride 2) -> Conv2d(64 -> 16, (3, 1)) + LReLU: 25 x 5 -> 9 x 1."""

    def __init__(self, channels: int = 64):
        super().__init__(
            nn.Conv2d(channels, 64, 3),
            nn.LeakyReLU(0.1),
            nn.MaxPool2d(3, stride=2),
            nn.Conv2d(64, 16, (3, 1)),
            nn.LeakyReLU(0.1),
        )

    def one_cell(self, enc: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
        """``self(scatter_to_grid(enc, arange(K), cell, K, 25, 5))`` (K, 16, 9, 1) for grids that hold one vector
        each (the planning tensor: the plan's encoding at the ego's cell; cell -1: an empty grid), without the
        grid. The first convolution's 23 x 3 output is its bias except where the vector's 3 x 3 taps land, and
        the max pooling spans all three columns, so each output row's maximum over the columns is the bias or the
        largest tap there (the taps alone when they cover all three columns); LeakyReLU is increasing, so it
        commutes with the maxima. Then the row pooling and the (3, 1) convolution on 11 rows."""
        conv1, act, pool, conv2, act2 = self
        (kh, kw), (n_lon, n_lat) = conv1.kernel_size, GRID
        ho, wo = n_lon - kh + 1, n_lat - kw + 1
        if wo != pool.kernel_size or conv1.padding != (0, 0) or pool.stride != 2:
            raise ValueError("one_cell expects an unpadded first convolution and a pooling over every column")
        k, cout = enc.shape[0], conv1.out_channels
        bias = conv1.bias
        taps = (enc @ conv1.weight.permute(1, 2, 3, 0).reshape(enc.shape[1], kh * kw * cout)).view(k, kh, kw, cout)
        taps = taps + bias
        row, col = cell % n_lon, cell // n_lon
        di = torch.arange(kh, device=enc.device)
        dj = torch.arange(kw, device=enc.device)
        out_col = col[:, None] - dj[None, :]  # (K, kw)
        col_ok = (out_col >= 0) & (out_col < wo) & (cell[:, None] >= 0)
        neg = torch.finfo(taps.dtype).min
        best = taps.masked_fill(~col_ok[:, None, :, None], neg).amax(dim=2)  # (K, kh, C) per tap row
        full = col_ok.sum(1) == wo  # every column covered
        best = torch.where(full[:, None, None], best, torch.maximum(best, bias))
        rows = bias.expand(k, ho, cout).clone()
        out_row = row[:, None] - di[None, :]  # (K, kh)
        ok = (out_row >= 0) & (out_row < ho) & col_ok.any(1, keepdim=True)
        kk, rr = ok.nonzero(as_tuple=True)
        rows[kk, out_row[kk, rr]] = best[kk, rr]
        pooled = nn.functional.max_pool1d(act(rows).transpose(1, 2), pool.kernel_size, pool.stride)  # (K, C, 11)
        out = nn.functional.conv1d(pooled, conv2.weight[..., 0], conv2.bias)
        return act2(out).unsqueeze(3)


def transposed_conv_at(
    conv: nn.ConvTranspose2d, x: torch.Tensor, owner: torch.Tensor, row: torch.Tensor, col: torch.Tensor
) -> torch.Tensor:
    """``conv(x)[owner, :, row, col]`` (K, C_out) without the rest of the output map: output (r, c) of a
    transposed convolution gets ``W[:, :, kr, kc]^T x[:, i, j]`` from every input (i, j) and tap (kr, kc) with
    i * stride - padding + kr = r (and the same for columns), plus the bias. Sums in float32 (or float64)."""
    if conv.groups != 1 or conv.dilation != (1, 1) or conv.output_padding != (0, 0):
        raise ValueError(
            "transposed_conv_at handles ungrouped, undilated transposed convolutions without output padding"
        )
    acc = torch.promote_types(x.dtype, torch.float32)
    xs = x.permute(0, 2, 3, 1)  # (n, h, w, C_in) view
    ok, i, j = _taps(conv, row, col, x.shape[2], x.shape[3])
    kw = conv.kernel_size[1]
    k, kr, kc = ok.nonzero(as_tuple=True)
    v = xs[owner[k], i[k, kr, kc], j[k, kr, kc]]  # (pairs, C_in), one gather for every tap
    out = torch.zeros(owner.shape[0], conv.out_channels, device=x.device, dtype=acc)
    if k.numel():
        weight = conv.weight.permute(2, 3, 0, 1).contiguous()  # (kh, kw, C_in, C_out): each tap's block contiguous
        out.index_add_(0, *_per_tap_products(v, k, kr * kw + kc, lambda t: weight[t // kw, t % kw], acc))
    if conv.bias is not None:
        out = out + conv.bias.to(acc)
    return out


def _per_tap_products(v: torch.Tensor, dest: torch.Tensor, tap: torch.Tensor, weight_of, acc: torch.dtype):
    """The rows v (P, C_in) times their tap's weight ``weight_of(t)`` (C_in, C_out), one matmul per tap: the rows
    grouped by tap (a stable sort, so that each destination still adds its taps in order), and their
    destinations; as the arguments (index, source) of ``index_add_(0, ...)``."""
    order = torch.argsort(tap, stable=True)
    counts = torch.bincount(tap).tolist()
    parts = [vt @ weight_of(t) for t, vt in enumerate(v.index_select(0, order).split(counts)) if vt.shape[0]]
    return dest.index_select(0, order), torch.cat(parts).to(acc)


def _taps(conv: nn.ConvTranspose2d, row: torch.Tensor, col: torch.Tensor, h: int, w: int):
    """For every output (row, col) (K,) of a transposed convolution over an (h, w) input and every kernel tap
    (kr, kc): whether the tap reaches it (``ok`` (K, kh, kw)) and from which input position (i, j) (K, kh, kw):
    i * stride - padding + kr = row, likewise for col."""
    (kh, kw), (sh, sw), (ph, pw) = conv.kernel_size, conv.stride, conv.padding
    num_r = row[:, None] + ph - torch.arange(kh, device=row.device)  # (K, kh)
    num_c = col[:, None] + pw - torch.arange(kw, device=row.device)  # (K, kw)
    ok_r = (num_r >= 0) & (num_r % sh == 0) & (num_r // sh < h)
    ok_c = (num_c >= 0) & (num_c % sw == 0) & (num_c // sw < w)
    ok = ok_r[:, :, None] & ok_c[:, None, :]
    return ok, (num_r // sh)[:, :, None].expand(ok.shape), (num_c // sw)[:, None, :].expand(ok.shape)


def _transposed_inputs(
    conv: nn.ConvTranspose2d, owner: torch.Tensor, row: torch.Tensor, col: torch.Tensor, h: int, w: int, n: int
) -> torch.Tensor:
    """The distinct input positions (P, 3) = (owner, i, j) of an (h, w) map that ``conv``'s outputs at
    (owner, row, col) read (see :func:`transposed_conv_at`), in (owner, i, j) order."""
    need = torch.zeros(n, h, w, dtype=torch.bool, device=owner.device)
    ok, i, j = _taps(conv, row, col, h, w)
    need[owner[:, None, None].expand(ok.shape)[ok], i[ok], j[ok]] = True
    return need.nonzero()


def _pool_size(pool: nn.MaxPool2d) -> "tuple[tuple[int, int], tuple[int, int]]":
    """A max pooling's kernel size and stride as pairs."""
    ks, st = pool.kernel_size, pool.stride
    return (ks, ks) if isinstance(ks, int) else tuple(ks), (st, st) if isinstance(st, int) else tuple(st)


def _batch_norm_eval(bn: nn.BatchNorm2d, x: torch.Tensor) -> torch.Tensor:
    """``bn`` in eval mode (its running statistics) over the channels of x (..., C) or (n, C, h, w)."""
    channels_first = x.dim() == 4
    y = x if channels_first else x.reshape(-1, x.shape[-1])
    y = nn.functional.batch_norm(y, bn.running_mean, bn.running_var, bn.weight, bn.bias, False, 0.0, bn.eps)
    return y if channels_first else y.view(x.shape)


class TargetFusion(nn.Module):
    """The symmetric FCN over the ego-centric 25 x 5 grid of target encodings (112 channels), with the skip sum."""

    def __init__(self, channels: int = 112):
        super().__init__()
        c1, c2 = 2 * channels, 4 * channels
        self.down1 = nn.Sequential(
            nn.Conv2d(channels, c1, 3, padding=1), nn.ReLU(), nn.BatchNorm2d(c1), nn.MaxPool2d(2, ceil_mode=True)
        )  # 13 x 3
        self.down2 = nn.Sequential(
            nn.Conv2d(c1, c2, 3, padding=1), nn.ReLU(), nn.BatchNorm2d(c2), nn.MaxPool2d(2, ceil_mode=True)
        )  # 7 x 2
        self.up1 = nn.ConvTranspose2d(c2, c1, 3, stride=2, padding=1)  # 13 x 3
        self.bn1 = nn.BatchNorm2d(c1)
        self.up2 = nn.Sequential(
            nn.ConvTranspose2d(c1, channels, 3, stride=2, padding=1), nn.ReLU(), nn.BatchNorm2d(channels)
        )  # 25 x 5

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        return self._after_down1(self.down1(grid))

    def forward_cells(self, enc: torch.Tensor, owner: torch.Tensor, cell: torch.Tensor, n: int) -> torch.Tensor:
        """``forward(scatter_to_grid(enc, owner, cell, n, 25, 5))`` computed without most of the zeros and
        constants of a sparse grid (the same function; see :func:`~pip_native.models.common.conv_from_cells`):

        - the first convolution from the occupied cells only;
        - the second on the pooled 13 x 3 map z as ``conv(c) + conv(z - c)``: away from the targets, z holds one
          vector c everywhere (the first block's response to an empty neighbourhood, bias through ReLU,
          BatchNorm and pooling, whatever the weights), so ``z - c`` is zero there and its convolution is taken
          from the other cells only, while ``conv(c)`` is one 13 x 3 image for the whole batch. Because every
          such cell equals c for any value of the weights, the gradients are those of the dense convolution too.
        """
        if not fast_paths_enabled(enc):
            return self.forward(scatter_to_grid(enc, owner, cell, n, *GRID))
        return self._after_down1(*self._down1_cells(enc, owner, cell, n))

    def _down1_cells(self, enc: torch.Tensor, owner: torch.Tensor, cell: torch.Tensor, n: int):
        """The first block from the occupied cells only, (n, C1, 13, 3), and the pooled cells that an occupied
        cell's 3 x 3 footprint reaches, (n, 13, 3) bool."""
        first = conv_from_cells(self.down1[0], enc, owner, cell, n, *GRID, channels_last=True)
        skip = after_first(self.down1, first).contiguous()
        occupied = torch.zeros(n, 1, *GRID, device=enc.device)
        occupied[owner, 0, cell % GRID[0], cell // GRID[0]] = 1.0
        touched = nn.functional.max_pool2d(occupied, 3, stride=1, padding=1)
        return skip, nn.functional.max_pool2d(touched, 2, ceil_mode=True)[:, 0] > 0

    def forward_cells_at(self, enc: torch.Tensor, owner: torch.Tensor, cell: torch.Tensor, n: int) -> torch.Tensor:
        """``gather_from_grid(self.forward_cells(enc, owner, cell, n), owner, cell)``: the fused vector (K, C) at
        each vehicle's own cell. In eval mode on the fast path, the last (transposed) convolution is computed at
        those cells only: each output cell of a stride-2, 3 x 3 transposed convolution takes one to four input
        positions, one kernel tap each. (In training mode BatchNorm needs the whole map's batch statistics, so
        the map is computed in full.)"""
        if self.training or not fast_paths_enabled(enc):
            return gather_from_grid(self.forward_cells(enc, owner, cell, n), owner, cell)
        skip, active, background = self._down1_at_windows(enc, owner, cell, n)
        row, col = cell % GRID[0], cell // GRID[0]
        # the 13 x 3 positions that the last layer reads at the targets' cells: up1, its skip sum and BatchNorm
        # there only (each output of a stride-2 transposed convolution takes one to four input positions); the
        # 7 x 2 positions that up1 reads there, and the second convolution's outputs in their pooling windows
        h, w = skip.shape[2], skip.shape[3]
        at, ar, ac = _transposed_inputs(self.up2[0], owner, row, col, h, w, n).unbind(1)
        down = self._down2_eval(skip, active, background, self._pooled_windows(at, ar, ac, n, h, w))
        mid = transposed_conv_at(self.up1, down, at, ar, ac)
        mid = _batch_norm_eval(self.bn1, torch.relu(mid) + skip[at, :, ar, ac])
        x = mid.new_zeros(n, skip.shape[2], skip.shape[3], mid.shape[1])
        x[at, ar, ac] = mid
        up, relu, bn = self.up2
        return _batch_norm_eval(bn, relu(transposed_conv_at(up, x.permute(0, 3, 1, 2), owner, row, col)))

    def _pooled_windows(self, at, ar, ac, n: int, h: int, w: int) -> torch.Tensor:
        """(n, h, w) bool: the second block's convolution outputs that its pooling takes to the (7 x 2) positions
        that ``up1`` reads at the 13 x 3 positions (at, ar, ac)."""
        ks, st = _pool_size(self.down2[3])
        ph_, pw_ = -(-h // st[0]), -(-w // st[1])
        down_at = _transposed_inputs(self.up1, at, ar, ac, ph_, pw_, n)
        need = torch.zeros(n, h, w, dtype=torch.bool, device=at.device)
        for a in range(ks[0]):
            for b in range(ks[1]):
                r, c = down_at[:, 1] * st[0] + a, down_at[:, 2] * st[1] + b
                ok = (r < h) & (c < w)
                need[down_at[ok, 0], r[ok], c[ok]] = True
        return need

    def _down1_at_windows(self, enc: torch.Tensor, owner: torch.Tensor, cell: torch.Tensor, n: int):
        """The first block in eval mode, (n, C1, 13, 3) in the channels-last layout, computed at the pooled cells
        that an occupied cell's footprint reaches only: everywhere else it is the background vector c (C1,) =
        BatchNorm(act(bias)), the block's response to an empty neighbourhood. The first convolution is summed
        at the 2 x 2 pooling windows of those cells from the occupied cells' taps (as :func:`conv_from_cells`),
        then activation, BatchNorm and the maximum over each window. Returns the map, the touched pooled cells
        (P,) as flat (owner, row, column) indices of the 13 x 3 maps, and c."""
        conv, act, bn, pool = self.down1
        (kh, kw), (ph, pw), (n_lon, n_lat) = conv.kernel_size, conv.padding, GRID
        ho, wo = n_lon + 2 * ph - kh + 1, n_lat + 2 * pw - kw + 1
        ks, st = _pool_size(pool)
        if conv.stride != (1, 1) or conv.dilation != (1, 1) or conv.groups != 1 or ks != st or not pool.ceil_mode:
            raise ValueError("the first block must be a stride-1 convolution and a non-overlapping ceil-mode pooling")
        h, w = -(-ho // ks[0]), -(-wo // ks[1])
        acc = torch.promote_types(enc.dtype, torch.float32)
        dev, cout = enc.device, conv.out_channels
        bias = conv.bias.to(acc)
        background = _batch_norm_eval(bn, act(bias[None]))[0]
        taps = (enc @ conv.weight.permute(1, 2, 3, 0).reshape(conv.in_channels, kh * kw * cout)).to(acc)
        row, col = cell % n_lon, cell // n_lon
        orow = row[:, None, None] + ph - torch.arange(kh, device=dev)[None, :, None]
        ocol = col[:, None, None] + pw - torch.arange(kw, device=dev)[None, None, :]
        valid = (orow >= 0) & (orow < ho) & (ocol >= 0) & (ocol < wo) & (cell >= 0)[:, None, None]
        orow, ocol = orow.expand(valid.shape)[valid], ocol.expand(valid.shape)[valid]
        tap_owner = owner[:, None, None].expand(valid.shape)[valid]
        touched = torch.unique((tap_owner * h + orow // ks[0]) * w + ocol // ks[1])  # (P,) sorted
        t_owner, t_rem = touched // (h * w), touched % (h * w)
        wr = (t_rem // w)[:, None, None] * ks[0] + torch.arange(ks[0], device=dev)[None, :, None]
        wc = (t_rem % w)[:, None, None] * ks[1] + torch.arange(ks[1], device=dev)[None, None, :]
        in_map = (wr < ho) & (wc < wo)  # ceil mode: the last windows reach past the map
        position = ((t_owner[:, None, None] * ho + wr) * wo + wc)[in_map]  # each at most once: windows are disjoint
        lookup = torch.full((n * ho * wo,), -1, dtype=torch.long, device=dev)
        lookup[position] = torch.arange(position.shape[0], device=dev)
        first = torch.zeros(position.shape[0], cout, device=dev, dtype=acc)
        first.index_add_(0, lookup[(tap_owner * ho + orow) * wo + ocol], taps.view(-1, kh, kw, cout)[valid])
        windows = first.new_full((touched.shape[0], ks[0], ks[1], cout), float("-inf"))
        slots = in_map.reshape(-1).nonzero()[:, 0]  # (index_copy_: a boolean index_put is several times slower)
        windows.view(-1, cout).index_copy_(0, slots, _batch_norm_eval(bn, act(first + bias)))
        skip = background.expand(n * h * w, cout).clone()
        skip[touched] = windows.amax(dim=(1, 2))
        return skip.view(n, h, w, cout).permute(0, 3, 1, 2), touched, background

    def _down2_eval(
        self, skip: torch.Tensor, touched: torch.Tensor, background: torch.Tensor, need: torch.Tensor
    ) -> torch.Tensor:
        """The second block in eval mode on the map of :meth:`_down1_at_windows`, (n, C2, 7, 2), exact at the
        pooled positions whose windows ``need`` (n, 13, 3) covers (the rest are not read): the convolution as
        ``conv(c) + conv(z - c)`` (see :meth:`forward_cells`), ``conv(c)`` from the kernel's taps of c, and
        ``conv(z - c)`` from the touched cells' taps that land on a needed output only (one product per tap: the
        map's edges and the outputs that no target reads take a third to two thirds of the taps)."""
        n, ch, h, w = skip.shape
        conv = self.down2[0]
        (kh, kw), (ph, pw) = conv.kernel_size, conv.padding
        same_size = (h + 2 * ph - kh + 1, w + 2 * pw - kw + 1) == (h, w)
        if conv.stride != (1, 1) or conv.dilation != (1, 1) or conv.groups != 1 or not same_size:
            raise ValueError("the second block's convolution must be stride 1 and keep the map's size")
        dev = skip.device
        owner, rem = touched // (h * w), touched % (h * w)
        row, col = rem // w, rem % w
        # every touched cell's taps that land on the map at an output some target reads
        orow = row[:, None] + ph - torch.arange(kh, device=dev)  # (P, kh)
        ocol = col[:, None] + pw - torch.arange(kw, device=dev)  # (P, kw)
        ok = ((orow >= 0) & (orow < h))[:, :, None] & ((ocol >= 0) & (ocol < w))[:, None, :]
        out_at = ((owner[:, None, None] * h + orow[:, :, None]) * w + ocol[:, None, :]).clamp(0, n * h * w - 1)
        ok &= need.reshape(-1)[out_at]
        # crowded (a full 13 x 3 map lands 74 % of its taps, all needed): the dense convolution is cheaper
        if int(ok.sum()) > 0.6 * n * h * w * kh * kw:
            return after_first(self.down2, conv(skip))
        cell_at, tr, tc = ok.nonzero(as_tuple=True)
        # (kh, kw, C2): the taps of c, from the weight as it is laid out (a transposed copy costs more)
        tap_c = (background @ conv.weight.to(background.dtype).flatten(2)).t().reshape(kh, kw, -1)
        rows_in = torch.arange(h, device=dev)[:, None] + torch.arange(kh, device=dev)[None, :] - ph
        cols_in = torch.arange(w, device=dev)[:, None] + torch.arange(kw, device=dev)[None, :] - pw
        r_ok = ((rows_in >= 0) & (rows_in < h)).to(tap_c.dtype)
        c_ok = ((cols_in >= 0) & (cols_in < w)).to(tap_c.dtype)
        base = torch.einsum("rk,cl,klo->rco", r_ok, c_ok, tap_c) + conv.bias.to(tap_c.dtype)  # conv(c): (h, w, C2)
        diff = skip.permute(0, 2, 3, 1).reshape(-1, ch)[touched] - background  # z - c at the touched cells
        weight = conv.weight.permute(2, 3, 1, 0).to(diff.dtype).contiguous()  # (kh, kw, C1, C2), once per call
        out = base.expand(n, h, w, -1).reshape(n * h * w, -1)  # a copy (or base itself: n = 1), written below
        if cell_at.numel():
            dest = out_at[cell_at, tr, tc]
            out.index_add_(
                0, *_per_tap_products(diff[cell_at], dest, tr * kw + tc, lambda t: weight[t // kw, t % kw], out.dtype)
            )
        return after_first(self.down2, out.view(n, h, w, -1).permute(0, 3, 1, 2))

    def _before_up2(self, skip: torch.Tensor, active: "torch.Tensor | None" = None) -> torch.Tensor:
        return self.bn1(torch.relu(self.up1(self._down2(skip, active))) + skip)

    def _after_down1(self, skip: torch.Tensor, active: "torch.Tensor | None" = None) -> torch.Tensor:
        return self.up2(self._before_up2(skip, active))

    def _down2(self, skip: torch.Tensor, active: "torch.Tensor | None") -> torch.Tensor:
        if active is None:
            return self.down2(skip)
        n, ch, h, w = skip.shape
        flat = active.reshape(-1)
        n_active = int(flat.sum())
        if n_active > flat.numel() // 2:  # crowded: the dense convolution is cheaper
            return self.down2(skip)
        conv = self.down2[0]
        cells = skip.permute(0, 2, 3, 1).reshape(-1, ch)  # (n * 13 * 3, C1)
        c = cells[int((~flat).nonzero()[0, 0])]  # the background vector
        base = conv(c.view(1, ch, 1, 1).expand(1, ch, h, w).contiguous())  # (1, C2, 13, 3), biased
        idx = flat.nonzero()[:, 0]
        owner, rem = idx // (h * w), idx % (h * w)
        out = conv_from_cells(conv, cells[idx] - c, owner, (rem % w) * h + rem // w, n, h, w, bias=False)
        return after_first(self.down2, base + out)


class PiP(Predictor):
    """Planning-informed prediction.

    Per target: its history encoding (dynamics, 32) and the planning-coupled module over its target-centric grid
    (80): the observation tensor (neighbours' history encodings at their cells) and the planning tensor (the
    reversed ego plan's encoding at the ego's cell), each through a conv branch, merged by max pooling. The
    112-d target encodings are placed in the ego-centric grid and fused by an FCN; each target reads the fused
    vector at its own cell (224 with its encoding) and the maneuver decoder predicts 6 maneuver modes.

    ``use_plan=False`` is PiP-noPlan (observation branch only: not plan-conditioned, its prediction is shared by
    every candidate plan); ``use_fusion=False`` is PiP-noFusion.
    """

    def __init__(self, use_plan: bool = True, use_fusion: bool = True, temporal_conv: bool = True):
        super().__init__()
        self.use_plan, self.use_fusion = use_plan, use_fusion
        self.hist_encoder = TrajectoryEncoder(temporal_conv=temporal_conv)
        self.dyn = nn.Sequential(nn.Linear(64, 32), nn.LeakyReLU(0.1))
        self.obs_branch = _Branch()
        if use_plan:
            self.plan_encoder = TrajectoryEncoder(temporal_conv=temporal_conv)
            self.plan_branch = _Branch()
            self.merge = nn.MaxPool2d((2, 2), padding=(1, 0))
        else:
            self.merge = nn.MaxPool2d((2, 1), padding=(1, 0))
        if use_fusion:
            self.fusion = TargetFusion(112)
        self.decoder = ManeuverDecoder(224 if use_fusion else 112)

    @property
    def plan_conditioned(self) -> bool:
        return self.use_plan

    @property
    def name(self) -> str:
        return (
            "PiP"
            if self.use_plan and self.use_fusion
            else ("PiP-noPlan" if self.use_fusion else "PiP-noFusion" if self.use_plan else "PiP-noPlan-noFusion")
        )

    def encode(self, batch: "Batch") -> Observation:
        """The observation side, which does not depend on the plan: every history through one LSTM call."""
        batch.need("pip", self.name)
        nt = batch.n_targets
        hist = torch.cat([batch.target_hist, batch.nbr_hist], dim=0)
        enc = self.hist_encoder(hist)
        target_enc, nbr_enc = enc[:nt], enc[nt:]
        obs = grid_conv(self.obs_branch[0], nbr_enc, batch.nbr_target, batch.nbr_cell, nt, *GRID)
        return Observation(batch, {"dyn": self.dyn(target_enc), "obs": after_first(self.obs_branch, obs)})

    def plan_features(self, plan: torch.Tensor, ego_cell: torch.Tensor) -> torch.Tensor:
        """(Nt, 25, 2) plans relative to each target -> the planning branch output (Nt, 16, 9, 1). The plan is
        encoded in reversed order (t + 5 s first)."""
        enc = self.plan_encoder(torch.flip(plan, dims=[1]))
        nt = plan.shape[0]
        if fast_paths_enabled(enc) and not torch.is_grad_enabled():  # inference: without the 23 x 3 maps
            return self.plan_branch.one_cell(enc, ego_cell)
        grid = grid_conv(self.plan_branch[0], enc, torch.arange(nt, device=plan.device), ego_cell, nt, *GRID)
        return after_first(self.plan_branch, grid)

    def target_encoding(self, features: dict, plan: "torch.Tensor | None", ego_cell: "torch.Tensor | None"):
        """The 112-d target encodings (K, 112) from the observation's ``features`` (per target) and, with the
        planning branch, the plans (K, F, 2) relative to each target and the ego's cells (K,) in their grids."""
        obs = features["obs"]
        x = torch.cat([obs, self.plan_features(plan, ego_cell)], dim=3) if self.use_plan else obs
        return torch.cat([self.merge(x).flatten(1), features["dyn"]], dim=1)  # (K, 80 + 32)

    def fuse(
        self, target_enc: torch.Tensor, target_sample: torch.Tensor, target_cell: torch.Tensor, n_samples: int
    ) -> torch.Tensor:
        if not self.use_fusion:
            return target_enc
        fused = self.fusion.forward_cells_at(target_enc, target_sample, target_cell, n_samples)
        return torch.cat([fused.to(target_enc.dtype), target_enc], dim=1)

    def predict(
        self,
        observation: Observation,
        plans: "torch.Tensor | None",
        *,
        modes: str = "all",
        min_prob: float = 0.0,
        stage: "Callable[[str], None] | None" = None,
    ) -> Prediction:
        """The prediction under each of N plans (N, Nt, F, 2), all in one batch: the observation's encodings
        repeated N times, the plan branch over N x Nt plans, the fusion over N x B ego grids (candidate j of
        sample b is grid j * B + b), the decoder over N x Nt targets. Without the planning branch (PiP-noPlan)
        the plans are ignored and the prediction is computed once, shared by the N candidates."""
        batch = observation.batch
        nt, b = batch.n_targets, batch.n_samples
        if not self.use_plan:
            n, shared = 1, 1 if plans is None else int(plans.shape[0])
        else:
            if plans is None or plans.dim() != 4 or plans.shape[1] != nt:
                got = None if plans is None else tuple(plans.shape)
                raise ValueError(
                    f"{self.name}.predict: `plans` must be (N, {nt}, F, 2), each candidate relative to "
                    f"each of the {nt} targets; got {got}"
                )
            n, shared = int(plans.shape[0]), None

        def rep(x):
            return x.unsqueeze(0).expand(n, *x.shape).reshape(n * nt, *x.shape[1:])

        features = {key: rep(v) for key, v in observation.features.items()}
        plan = plans.reshape(n * nt, *plans.shape[2:]) if self.use_plan else None
        enc = self.target_encoding(features, plan, rep(batch.ego_cell) if self.use_plan else None)
        _mark(stage, "plan")
        sample = (torch.arange(n, device=enc.device)[:, None] * b + batch.target_sample[None, :]).reshape(-1)
        enc = self.fuse(enc, sample, batch.target_cell.repeat(n), n * b)
        _mark(stage, "fusion")
        lat = lon = None
        if modes == "truth":
            batch.need("labels", self.name)
            lat, lon = batch.lat.repeat(n), batch.lon.repeat(n)
        pred = self.decoder(enc, lat, lon, modes=modes, min_prob=min_prob)
        _mark(stage, "decode")
        pred = pred._map(lambda v: v.reshape(n, nt, *v.shape[1:]))
        return pred if shared is None else pred.candidate(0).expand(shared)
