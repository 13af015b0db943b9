"""The models' input: one typed batch of samples, built in one place (:func:`make_batch`) by the dataset's
``collate`` and by the planner's scenes alike.

Positions are in metres relative to each **target's** position at t, x lateral (toward higher lane ids), y
longitudinal (direction of travel). Nt targets, Nn PiP-grid neighbours, Nl lane-grid neighbours, B samples (egos);
H = ``SPEC.history_steps`` (16), F = ``SPEC.future_steps`` (25)::

    batch = ds.collate([ds[i] for i in range(64)])     # a Batch
    batch = batch.to("cuda", non_blocking=True)
    pred = model(batch)
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import NamedTuple

import numpy as np
import torch

__all__ = ["Batch", "Neighbours", "make_batch"]


@dataclass
class Batch:
    """A batch of samples: per target its history, cells and labels, per neighbour its history and cell.

    The labels (``fut`` ... ``lon``) are None where they are unknown (a live scene); ``plan`` is None where the
    batch carries no plan (a planner's scene: the candidates are given to the predictor); the PiP-grid fields
    (``ego_cell``, ``nbr_*``) are None when the dataset was written with grid "lane", the lane-grid fields
    (``lane_nbr_*``) when it was written with grid "pip". The tensors are the batch's own (no copies are made
    when it is built from NumPy arrays of the right dtype)."""

    target_hist: torch.Tensor  #: float32 (Nt, H, 2) t - 3 s ... t (the last is (0, 0))
    target_sample: torch.Tensor  #: int64 (Nt,) index of the target's sample in the batch
    target_cell: torch.Tensor  #: int64 (Nt,) its cell in the ego's 25 x 5 grid (col * 25 + row)
    target_row: torch.Tensor  #: int64 (Nt,) the target's row in the row table at t
    sample_row: torch.Tensor  #: int64 (B,) the ego's row in the row table at t
    fut: "torch.Tensor | None" = None  #: float32 (Nt, F, 2) t + 0.2 ... t + 5 s (0 where masked)
    fut_mask: "torch.Tensor | None" = None  #: bool (Nt, F) the future point exists (the track goes on)
    lat: "torch.Tensor | None" = None  #: int64 (Nt,) 0 keep, 1 left, 2 right
    lon: "torch.Tensor | None" = None  #: int64 (Nt,) 0 normal, 1 brake
    plan: "torch.Tensor | None" = None  #: float32 (Nt, F, 2) the ego's future t + 0.2 ... t + 5 s
    ego_cell: "torch.Tensor | None" = None  #: int64 (Nt,) the ego's cell in the target's grid, -1 if absent
    nbr_hist: "torch.Tensor | None" = None  #: float32 (Nn, H, 2); a short history repeats its first point
    nbr_target: "torch.Tensor | None" = None  #: int64 (Nn,) index of the neighbour's target in the batch
    nbr_cell: "torch.Tensor | None" = None  #: int64 (Nn,) its cell in the target's 25 x 5 grid
    lane_nbr_hist: "torch.Tensor | None" = None  #: float32 (Nl, H, 2) as ``nbr_hist``, for the 13 x 3 lane grid
    lane_nbr_target: "torch.Tensor | None" = None  #: int64 (Nl,)
    lane_nbr_cell: "torch.Tensor | None" = None  #: int64 (Nl,) its cell in the 13 x 3 lane grid (col * 13 + row)

    @property
    def n_targets(self) -> int:
        return int(self.target_hist.shape[0])

    @property
    def n_samples(self) -> int:
        return int(self.sample_row.shape[0])

    @property
    def has_pip(self) -> bool:
        """Whether the batch holds the PiP grid's neighbours (PiP's input)."""
        return self.nbr_hist is not None

    @property
    def has_lane(self) -> bool:
        """Whether the batch holds the lane grid's neighbours (CS-LSTM's and S-LSTM's input)."""
        return self.lane_nbr_hist is not None

    @property
    def has_labels(self) -> bool:
        """Whether the batch holds the recorded futures and maneuvers (what training and evaluation need)."""
        return self.fut is not None

    def tensors(self) -> dict:
        """The fields that are set, by name (a view: the same tensors)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    def apply(self, fn) -> "Batch":
        """A batch with ``fn`` applied to every tensor that is set (None stays None)."""
        return Batch(**{k: fn(v) for k, v in self.tensors().items()})

    def to(self, device, non_blocking: bool = False) -> "Batch":
        """The batch on ``device`` (itself when every tensor already is there: no copy)."""
        device = torch.device(device)
        if all(v.device == device for v in self.tensors().values()):
            return self
        return self.apply(lambda v: v.to(device, non_blocking=non_blocking))

    def pin_memory(self) -> "Batch":
        """The batch in page-locked memory (what ``DataLoader(pin_memory=True)`` calls)."""
        return self.apply(lambda v: v.pin_memory())

    def replace(self, **changes) -> "Batch":
        """A batch with the given fields replaced (the others are the same tensors)."""
        return replace(self, **changes)

    def need(self, what: str, model: str) -> None:
        """ValueError unless the batch holds ``what`` ("pip", "lane", "plan" or "labels"), naming ``model``."""
        have = {"pip": self.has_pip, "lane": self.has_lane, "plan": self.plan is not None, "labels": self.has_labels}
        if what not in have:
            raise ValueError(f"`what` must be one of {sorted(have)}; got {what!r}")
        if not have[what]:
            detail = {
                "pip": "the PiP grid's neighbours (a dataset written with grid 'pip' or 'both')",
                "lane": "the lane grid's neighbours (a dataset written with grid 'lane' or 'both')",
                "plan": "the ego's plan (batch.plan)",
                "labels": "the recorded futures and maneuvers (batch.fut, fut_mask, lat, lon)",
            }[what]
            raise ValueError(f"{model} needs {detail}; the batch has none")


class Neighbours(NamedTuple):
    """The vehicles on the targets' grids (one grid kind), as NumPy arrays, K of them."""

    hist: np.ndarray  #: (K, H, 2) positions relative to their target at t
    target: np.ndarray  #: (K,) index of their target in the batch
    row: np.ndarray  #: (K,) their row in the row table (finds the ego among them)
    cell: np.ndarray  #: (K,) their cell in the target's grid


def _tensor(x, dtype) -> torch.Tensor:
    """``x`` as a tensor of ``dtype``, sharing its memory when it already has that dtype."""
    return torch.from_numpy(np.ascontiguousarray(x, dtype=dtype))


def make_batch(
    *,
    target_hist,
    target_sample,
    target_cell,
    target_row,
    sample_row,
    fut=None,
    fut_mask=None,
    lat=None,
    lon=None,
    plan=None,
    pip: "Neighbours | None" = None,
    lane: "Neighbours | None" = None,
) -> Batch:
    """The :class:`Batch` of NumPy arrays (shapes as its fields; no per-sample work): the one place batches are
    built. ``pip`` / ``lane``: the neighbours on the targets' PiP and lane grids, or None for a batch without
    that grid. The ego's cell in each target's PiP grid is where the ego's row is among that target's neighbours
    (-1 where it is not in the grid). Raises a ValueError naming the field whose length disagrees."""
    nt = np.shape(target_hist)[0]
    b = Batch(
        target_hist=_tensor(target_hist, np.float32),
        target_sample=_tensor(target_sample, np.int64),
        target_cell=_tensor(target_cell, np.int64),
        target_row=_tensor(target_row, np.int64),
        sample_row=_tensor(sample_row, np.int64),
    )
    if fut is not None:
        b.fut, b.fut_mask = _tensor(fut, np.float32), _tensor(fut_mask, np.bool_)
        b.lat, b.lon = _tensor(lat, np.int64), _tensor(lon, np.int64)
    if plan is not None:
        b.plan = _tensor(plan, np.float32)
    if pip is not None:
        _check_neighbours(pip, "nbr", nt)
        target = np.asarray(pip.target, dtype=np.int64)
        cell = np.asarray(pip.cell, dtype=np.int64)
        ego_cell = np.full(nt, -1, dtype=np.int64)
        is_ego = np.asarray(pip.row) == np.asarray(sample_row)[np.asarray(target_sample)[target]]
        ego_cell[target[is_ego]] = cell[is_ego]
        b.ego_cell = torch.from_numpy(ego_cell)
        b.nbr_hist, b.nbr_target, b.nbr_cell = (
            _tensor(pip.hist, np.float32),
            torch.from_numpy(target),
            torch.from_numpy(cell),
        )
    if lane is not None:
        _check_neighbours(lane, "lane_nbr", nt)
        b.lane_nbr_hist, b.lane_nbr_target, b.lane_nbr_cell = (
            _tensor(lane.hist, np.float32),
            _tensor(lane.target, np.int64),
            _tensor(lane.cell, np.int64),
        )
    _check_lengths(b)
    return b


#: fields that share a leading length: the targets', the PiP neighbours', the lane neighbours'
_GROUPS = {
    "target_hist": ("target_sample", "target_cell", "target_row", "fut", "fut_mask", "lat", "lon", "plan", "ego_cell"),
    "nbr_hist": ("nbr_target", "nbr_cell"),
    "lane_nbr_hist": ("lane_nbr_target", "lane_nbr_cell"),
}


def _check_neighbours(nb: Neighbours, prefix: str, nt: int) -> None:
    """The neighbours' arrays agree in length and name targets of the batch (before they index anything)."""
    k = np.shape(nb.hist)[0]
    for name, v in zip(("target", "row", "cell"), nb[1:]):
        if np.shape(v) != (k,):
            raise ValueError(
                f"make_batch: `{prefix}_{name}` must have shape ({k},) as `{prefix}_hist`; got {np.shape(v)}"
            )
    if k and (int(np.min(nb.target)) < 0 or int(np.max(nb.target)) >= nt):
        raise ValueError(
            f"make_batch: `{prefix}_target` must index the {nt} targets; got {int(np.min(nb.target))} "
            f"... {int(np.max(nb.target))}"
        )


def _check_lengths(b: Batch) -> None:
    for lead, rest in _GROUPS.items():
        ref = getattr(b, lead)
        if ref is None:
            continue
        for name in rest:
            v = getattr(b, name)
            if v is not None and v.shape[0] != ref.shape[0]:
                raise ValueError(f"make_batch: `{name}` has {v.shape[0]} rows but `{lead}` has {ref.shape[0]}")
