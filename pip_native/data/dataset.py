"""A torch Dataset over a preprocessed dataset directory, and the collate that builds PiP / CS-LSTM batches.

``PiPDataset(path, split)[i]`` is just the number of a sample; :meth:`PiPDataset.collate` gathers a whole batch
of them by index arithmetic over the memory-mapped arrays (no Python loop over samples or rows) and turns NumPy
into torch only at its end::

    ds = PiPDataset("data/us101", split="train", plan="truth")
    loader = DataLoader(ds, batch_size=64, shuffle=True, collate_fn=ds.collate)

A batch is a :class:`~pip_native.data.batch.Batch` (its fields, shapes and dtypes are documented there), built
by :func:`~pip_native.data.batch.make_batch` like the planner's scenes. The PiP fields (``ego_cell``, ``nbr_*``)
are set when the dataset was written with grid "pip" or "both", the ``lane_nbr_*`` fields with "lane" or "both".
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from torch.utils.data import Dataset

from ..errors import RunError
from ..spec import SPEC
from . import format as fmt
from .batch import Batch, Neighbours, make_batch

__all__ = ["PiPDataset", "HIST_STEPS", "FUT_STEPS", "PLAN_KNOTS", "flat_ranges", "required_grid", "check_dataset"]

HIST_STEPS = SPEC.history_steps  #: t-3 s ... t at 5 Hz
FUT_STEPS = SPEC.future_steps  #: t+0.2 ... t+5 s
#: steps of the fitted plan's 1 Hz waypoints (t, t+1 ... t+5 s)
PLAN_KNOTS = (0,) + tuple(int(k) + 1 for k in SPEC.plan_knots())
_HIST = np.arange(-SPEC.history_back, 1, dtype=np.int64)
_FUT = np.arange(1, FUT_STEPS + 1, dtype=np.int64)
_KNOT_TIMES = np.array(PLAN_KNOTS, dtype=np.float64) * SPEC.dt
_EVAL_TIMES = _FUT * SPEC.dt


def flat_ranges(lo: np.ndarray, hi: np.ndarray):
    """Flat indices of the ranges [lo[i], hi[i]) and the range each belongs to."""
    n = hi - lo
    owner = np.repeat(np.arange(n.shape[0], dtype=np.int64), n)
    start = np.cumsum(n) - n
    return np.arange(owner.shape[0], dtype=np.int64) - start[owner] + lo[owner], owner


class PiPDataset(Dataset):
    """The samples of one split of a dataset directory written by :func:`pip_native.data.preprocess`.

    ``split``: "train", "val", "test" or "all". ``plan``: "truth" (the ego's ground-truth future: training) or
    "fitted" (a quintic through the ego's positions at t, t+1 ... t+5 s, the first pinned, evaluated at the 25
    steps: the validation/test protocol). Arrays are memory-mapped (``mmap=False`` reads them into memory).

    The directory is validated when opened (:mod:`pip_native.data.format`): a malformed manifest or a damaged
    array raises :class:`~pip_native.data.format.DatasetError` (a ValueError) naming the file and the field.
    """

    def __init__(self, path, split: str = "train", plan: str = "truth", mmap: bool = True):
        if split not in fmt.SPLITS + ("all",):
            raise ValueError(f"`split` must be one of {fmt.SPLITS + ('all',)}; got {split!r}")
        if plan not in ("truth", "fitted"):
            raise ValueError(f"`plan` must be 'truth' or 'fitted'; got {plan!r}")
        self.path = Path(os.fspath(path))
        self.split = split
        self.plan = plan
        self.mmap = mmap
        self._open(validate=True)

    def _open(self, validate: bool):
        self.manifest = fmt.read_manifest(self.path)
        arrays = fmt.open_arrays(self.path, self.manifest, mmap=self.mmap, validate=validate)
        # plain ndarray views of the maps: fancy indexing then returns plain arrays
        self.arrays = {k: v.view(np.ndarray) for k, v in arrays.items()}
        a = self.arrays
        self.has_pip = "nbr_row" in a
        self.has_lane = "lane_nbr_row" in a
        split = a["sample_split"]
        self.indices = (
            np.arange(split.shape[0], dtype=np.int64)
            if self.split == "all"
            else np.flatnonzero(split == fmt.SPLITS.index(self.split)).astype(np.int64)
        )

    def __getstate__(self):
        # worker processes reopen the maps instead of pickling the data
        return {k: v for k, v in self.__dict__.items() if k not in ("arrays", "indices", "manifest")}

    def __setstate__(self, state):
        # a worker's copy: the contents were validated when the dataset was opened (the headers still are)
        self.__dict__.update(state)
        self._open(validate=False)

    @property
    def road_names(self) -> list:
        return [r["name"] for r in self.manifest["roads"]]

    def __len__(self) -> int:
        return int(self.indices.shape[0])

    def __getitem__(self, i) -> int:
        n = self.indices.shape[0]
        i = int(i)
        if i < -n or i >= n:
            raise IndexError(f"sample {i} out of range for a split of {n} samples")
        return int(self.indices[i])

    # ------------------------------------------------------------------------------------------------ collate

    def _xy(self, idx: np.ndarray) -> np.ndarray:
        a = self.arrays
        return np.stack((a["row_lat"][idx], a["row_lon"][idx]), axis=-1)

    def _neighbours(self, prefix: str, trow: np.ndarray, txy: np.ndarray) -> Neighbours:
        a = self.arrays
        off = a[f"{prefix}_offsets"]
        flat, owner = flat_ranges(off[trow], off[trow + 1])
        nrow = a[f"{prefix}_row"][flat]
        before = a["row_before"][nrow].astype(np.int64)
        idx = nrow[:, None] + np.maximum(_HIST[None, :], -before[:, None])
        hist = (self._xy(idx) - txy[owner][:, None, :]).astype(np.float32)
        return Neighbours(hist, owner, nrow, a[f"{prefix}_cell"][flat].astype(np.int64))

    def collate(self, indices) -> Batch:
        """The :class:`~pip_native.data.batch.Batch` of the samples ``indices`` (what ``__getitem__``
        returned)."""
        a = self.arrays
        s = np.asarray(indices).reshape(-1)
        if s.size and (s.dtype.kind not in "iu" or int(s.min()) < 0 or int(s.max()) >= a["sample_row"].shape[0]):
            raise IndexError(
                f"collate: sample numbers must be whole numbers in [0, {a['sample_row'].shape[0]}) "
                f"(what __getitem__ returns); got {s.min()} ... {s.max()} ({s.dtype})"
            )
        s = s.astype(np.int64)
        off = a["target_offsets"]
        tflat, tsample = flat_ranges(off[s], off[s + 1])
        trow = a["target_row"][tflat]
        txy = self._xy(trow)  # (Nt, 2)
        hist = self._xy(trow[:, None] + _HIST[None, :]) - txy[:, None, :]
        after = a["row_after"][trow].astype(np.int64)
        fut_mask = _FUT[None, :] <= after[:, None]
        fut = self._xy(trow[:, None] + np.minimum(_FUT[None, :], after[:, None])) - txy[:, None, :]
        fut[~fut_mask] = 0.0

        ego = a["sample_row"][s]
        if self.plan == "truth":
            plan_abs = self._xy(ego[:, None] + _FUT[None, :])  # (B, 25, 2)
        else:
            from ..kernels import quintic_fit

            way = self._xy(ego[:, None] + np.asarray(PLAN_KNOTS, dtype=np.int64)[None, :])
            plan_abs = quintic_fit(_KNOT_TIMES, way, _EVAL_TIMES)
        plan = plan_abs[tsample] - txy[:, None, :]
        return make_batch(
            target_hist=hist,
            target_sample=tsample,
            target_cell=a["target_cell"][tflat],
            target_row=trow,
            sample_row=ego,
            fut=fut,
            fut_mask=fut_mask,
            lat=a["target_lat"][tflat],
            lon=a["target_lon"][tflat],
            plan=plan,
            pip=self._neighbours("nbr", trow, txy) if self.has_pip else None,
            lane=self._neighbours("lane_nbr", trow, txy) if self.has_lane else None,
        )


def required_grid(model_name: str) -> "str | None":
    """The neighbour grid a model reads: "pip" (25 x 5), "lane" (13 x 3) or None (constant velocity)."""
    key = model_name.lower().replace("_", "-")
    return "pip" if key.startswith("pip") else None if key == "cv" else "lane"


def check_dataset(ds: PiPDataset, model_name: str) -> None:
    """RunError unless ``ds`` holds the neighbour grid that the model reads (a training or evaluation run of
    that model cannot start on it)."""
    need = required_grid(model_name)
    have = {"pip": ds.has_pip, "lane": ds.has_lane}
    if need is not None and not have[need]:
        raise RunError(
            f"{ds.path} was preprocessed without the {'25 x 5 PiP' if need == 'pip' else '13 x 3 lane'} "
            f"grid that {model_name} reads; preprocess it again with --grid {need} or both"
        )
