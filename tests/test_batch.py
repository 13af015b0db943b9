"""The typed batch: built in one place (make_batch) by the dataset's collate and the planner's scenes, without
copies; moved between devices; refusing what a model cannot read with a clear error."""

import pickle

import numpy as np
import pytest
import torch

from pip_native.data import PiPDataset
from pip_native.data.batch import Batch, Neighbours, make_batch
from pip_native.models import build_model
from pip_native.planning import scene_from_dataset, scene_from_state
from pip_native.spec import SPEC

H, F = SPEC.history_steps, SPEC.future_steps


def small(rng, nt=3, k=5, with_labels=True):
    """Two samples (egos at rows 100 and 200), ``nt`` targets, ``k`` PiP neighbours, the ego among those of
    target 0 (cell 7) and target 2 (cell 9)."""
    nbr = Neighbours(
        rng.standard_normal((k, H, 2)).astype(np.float32),
        np.array([0, 0, 1, 2, 2]),
        np.array([100, 5, 6, 200, 8]),
        np.array([7, 3, 4, 9, 11]),
    )
    labels = (
        dict(
            fut=rng.standard_normal((nt, F, 2)),
            fut_mask=np.ones((nt, F), bool),
            lat=np.zeros(nt, np.int64),
            lon=np.ones(nt, np.int64),
        )
        if with_labels
        else {}
    )
    return make_batch(
        target_hist=rng.standard_normal((nt, H, 2)),
        target_sample=np.array([0, 0, 1]),
        target_cell=np.array([1, 2, 3]),
        target_row=np.array([10, 11, 12]),
        sample_row=np.array([100, 200]),
        pip=nbr,
        **labels,
    )


@pytest.fixture(scope="module")
def ds(ds_path):
    return PiPDataset(ds_path, "all", plan="fitted")


def test_make_batch_types_shapes_and_the_egos_cell(rng):
    b = small(rng)
    assert isinstance(b, Batch) and b.n_targets == 3 and b.n_samples == 2
    assert b.target_hist.dtype == torch.float32 and b.fut.dtype == torch.float32 and b.fut_mask.dtype == torch.bool
    assert b.target_cell.dtype == b.nbr_target.dtype == b.ego_cell.dtype == torch.int64
    # target 0's neighbours hold ego row 100 at cell 7; target 1 (sample 0) does not hold it; target 2 (sample 1)
    # holds ego row 200 at cell 9
    assert b.ego_cell.tolist() == [7, -1, 9]
    assert b.has_pip and not b.has_lane and b.has_labels and b.plan is None
    assert set(b.tensors()) == {
        "target_hist",
        "target_sample",
        "target_cell",
        "target_row",
        "sample_row",
        "fut",
        "fut_mask",
        "lat",
        "lon",
        "ego_cell",
        "nbr_hist",
        "nbr_target",
        "nbr_cell",
    }


def test_make_batch_shares_arrays_of_the_right_dtype(rng):
    hist = rng.standard_normal((4, H, 2)).astype(np.float32)
    cell = np.arange(4, dtype=np.int64)
    b = make_batch(
        target_hist=hist,
        target_sample=np.zeros(4, np.int64),
        target_cell=cell,
        target_row=np.arange(4),
        sample_row=np.array([9]),
    )
    assert b.target_hist.data_ptr() == hist.ctypes.data and b.target_cell.data_ptr() == cell.ctypes.data
    # other dtypes are converted once
    b = make_batch(
        target_hist=hist.astype(np.float64),
        target_sample=np.zeros(4, np.int32),
        target_cell=cell,
        target_row=np.arange(4),
        sample_row=np.array([9]),
    )
    assert b.target_hist.dtype == torch.float32 and b.target_sample.dtype == torch.int64


def test_make_batch_refuses_fields_of_another_length(rng):
    with pytest.raises(ValueError, match="`target_cell` has 2 rows but `target_hist` has 3"):
        make_batch(
            target_hist=np.zeros((3, H, 2)),
            target_sample=np.zeros(3, np.int64),
            target_cell=np.zeros(2, np.int64),
            target_row=np.zeros(3, np.int64),
            sample_row=np.zeros(1),
        )
    bad = Neighbours(
        np.zeros((2, H, 2), np.float32), np.zeros(2, np.int64), np.zeros(2, np.int64), np.zeros(3, np.int64)
    )
    with pytest.raises(ValueError, match=r"`lane_nbr_cell` must have shape \(2,\) as `lane_nbr_hist`; got \(3,\)"):
        make_batch(
            target_hist=np.zeros((1, H, 2)),
            target_sample=np.zeros(1, np.int64),
            target_cell=np.zeros(1, np.int64),
            target_row=np.zeros(1, np.int64),
            sample_row=np.zeros(1),
            lane=bad,
        )
    far = Neighbours(np.zeros((1, H, 2), np.float32), np.array([4]), np.zeros(1, np.int64), np.zeros(1, np.int64))
    with pytest.raises(ValueError, match="`nbr_target` must index the 1 targets; got 4 ... 4"):
        make_batch(
            target_hist=np.zeros((1, H, 2)),
            target_sample=np.zeros(1, np.int64),
            target_cell=np.zeros(1, np.int64),
            target_row=np.zeros(1, np.int64),
            sample_row=np.zeros(1),
            pip=far,
        )


def test_to_moves_every_tensor_and_is_free_where_they_are(rng):
    b = small(rng)
    assert b.to("cpu") is b and b.to(torch.device("cpu"), non_blocking=True) is b
    m = b.to("meta")
    assert all(v.device.type == "meta" for v in m.tensors().values())
    assert m.plan is None and m.lane_nbr_hist is None and set(m.tensors()) == set(b.tensors())
    # apply and replace keep the other tensors (no copies)
    d = b.apply(lambda v: v.double() if v.is_floating_point() else v)
    assert d.target_hist.dtype == torch.float64 and d.target_cell is b.target_cell
    r = b.replace(plan=torch.zeros(3, F, 2))
    assert r.plan is not None and b.plan is None and r.nbr_hist is b.nbr_hist


def test_batches_pickle_for_loader_workers(rng):
    b = small(rng)
    c = pickle.loads(pickle.dumps(b))
    for k, v in b.tensors().items():
        assert torch.equal(getattr(c, k), v), k


def test_models_name_what_a_batch_lacks(rng):
    b = small(rng, with_labels=False)
    with pytest.raises(ValueError, match="CS-LSTM needs the lane grid's neighbours"):
        build_model("cslstm")(b)
    with pytest.raises(ValueError, match="PiP needs the ego's plan"):
        build_model("pip").eval()(b)
    with pytest.raises(ValueError, match="needs the recorded futures"):
        build_model("pip-noplan")(b, modes="truth")
    lane_only = b.replace(nbr_hist=None, nbr_target=None, nbr_cell=None, ego_cell=None)
    with pytest.raises(ValueError, match="PiP-noPlan needs the PiP grid's neighbours"):
        build_model("pip-noplan")(lane_only)
    with pytest.raises(ValueError, match="`what` must be one of"):
        b.need("grid", "x")


def test_collate_and_scenes_build_the_same_type(ds):
    i = int(np.flatnonzero(np.diff(ds.arrays["target_offsets"])[ds.indices] >= 2)[0])
    b = ds.collate([ds[i]])
    assert isinstance(b, Batch) and b.has_labels and b.plan is not None and b.has_pip and b.has_lane
    sc = scene_from_dataset(ds, i)
    assert isinstance(sc.batch, Batch) and sc.batch.plan is None
    # the scene's batch is the collated one without its plan (the same tensors)
    assert sc.batch.target_hist.shape == b.target_hist.shape and torch.equal(sc.batch.nbr_cell, b.nbr_cell)
    # a live scene: no labels, no plan
    t = np.arange(-(H - 1), 1) * SPEC.dt
    hist = np.stack([np.stack((np.full(H, x), y + 20.0 * t), -1) for x, y in ((1.85, 0.0), (1.85, 15.0))])
    live = scene_from_state(hist, [H - 1] * 2, [[4.5, 1.8]] * 2, 0, np.array([1.85, 5.55]), lane=[1, 1])
    assert isinstance(live.batch, Batch) and not live.batch.has_labels and live.batch.plan is None
    assert live.batch.n_targets == 1 and live.batch.ego_cell.tolist() == [live.batch.nbr_cell[0].item()]
    assert live.to("cpu").batch is live.batch
