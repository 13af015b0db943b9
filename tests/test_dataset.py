"""PiPDataset and its collate: shapes, values of hand-made motions, padding, masks, plans, DataLoader use, and the
vectorised gather against a per-sample loop."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from test_preprocess import GRID_SCENE, LANE_W, lane_centre, lin, load, make_tracks, pip_cell, sample_of
from torch.utils.data import DataLoader

from pip_native.data import PiPDataset, preprocess, read_manifest
from pip_native.data.synthetic import highway_tracks

DT = 0.2


@pytest.fixture(scope="module")
def motion_ds(tmp_path_factory):
    """Ego 1 at 20 m/s; 2 behind at 15 m/s; 3 ahead, its track ending at 8 s; 4 a lane right at 25 m/s."""
    scene = [
        dict(id=1, lat=lane_centre(2), lane=2, lon=lin(100, 20)),
        dict(id=2, lat=lane_centre(2), lane=2, lon=lin(110, 15)),
        dict(id=3, lat=lane_centre(2), lane=2, lon=lin(130, 20), t1=8.0),
        dict(id=4, lat=lane_centre(3), lane=3, lon=lin(105, 25), t0=0.0),
    ]
    out = tmp_path_factory.mktemp("motion") / "ds"
    preprocess(make_tracks(scene), out, progress=False)
    return out


def batch_of(path, vehicle, frame, plan="truth"):
    ds = PiPDataset(path, split="all", plan=plan)
    s = sample_of(load(path), vehicle, frame)
    return ds, ds.collate([s])


def target_index(path, batch, vehicle):
    v = load(path)["row_vehicle"][batch.target_row.numpy()]
    (k,) = np.flatnonzero(v == vehicle)
    return int(k)


def test_constant_speed_history_future_plan(motion_ds):
    _, b = batch_of(motion_ds, 1, 30)  # t = 6 s
    k = target_index(motion_ds, b, 2)  # 15 m/s, 20 m behind the ego at t
    steps = np.arange(-15, 1)
    np.testing.assert_allclose(b.target_hist[k, :, 0].numpy(), 0.0, atol=1e-5)
    np.testing.assert_allclose(b.target_hist[k, :, 1].numpy(), 15 * DT * steps, atol=1e-4)
    np.testing.assert_allclose(b.fut[k, :, 1].numpy(), 15 * DT * np.arange(1, 26), atol=1e-4)
    assert b.fut_mask[k].all()
    # the ego's plan relative to this target: 20 m ahead at t, then 20 m/s
    np.testing.assert_allclose(b.plan[k, :, 0].numpy(), 0.0, atol=1e-5)
    np.testing.assert_allclose(b.plan[k, :, 1].numpy(), 20 + 20 * DT * np.arange(1, 26), atol=1e-4)
    assert b.target_sample.tolist() == [0] * b.target_row.shape[0]
    assert b.target_cell[k] == pip_cell(0, -20)
    assert b.ego_cell[k] == pip_cell(0, 20)
    assert b.lat[k] == 0 and b.lon[k] == 0
    # the fitted plan equals the truth for a constant-speed ego
    _, f = batch_of(motion_ds, 1, 30, plan="fitted")
    np.testing.assert_allclose(f.plan.numpy(), b.plan.numpy(), atol=1e-4)
    for key, v in b.tensors().items():
        if key != "plan":
            assert torch.equal(getattr(f, key), v), key


def test_future_mask_at_track_end(motion_ds):
    _, b = batch_of(motion_ds, 1, 30)
    k = target_index(motion_ds, b, 3)  # its track ends at 8 s = t + 2 s: 10 future steps
    assert b.fut_mask[k].tolist() == [True] * 10 + [False] * 15
    np.testing.assert_allclose(b.fut[k, :10, 1].numpy(), 20 * DT * np.arange(1, 11), atol=1e-4)
    assert (b.fut[k, 10:] == 0).all()
    assert not b.fut_mask[k, 10:].any()


def test_neighbour_histories_relative_to_target_and_padded(tmp_path):
    preprocess(make_tracks(GRID_SCENE), tmp_path / "ds", progress=False)
    a = load(tmp_path / "ds")
    ds = PiPDataset(tmp_path / "ds", split="all")
    b = ds.collate([sample_of(a, 1, 30)])
    ka = target_index(tmp_path / "ds", b, 2)
    mine = (b.nbr_target == ka).numpy()
    nveh = a["row_vehicle"][
        np.asarray(
            [a["nbr_row"][i] for i in range(a["nbr_offsets"][b.target_row[ka]], a["nbr_offsets"][b.target_row[ka] + 1])]
        )
    ]
    hist = b.nbr_hist[mine].numpy()
    cells = b.nbr_cell[mine].numpy()
    by_vehicle = dict(zip(nveh.tolist(), range(len(nveh))))
    assert set(by_vehicle) == {1, 3, 4, 6}
    # F (6) appeared at 5 s (frame 25): 5 steps of history; the 10 missing points repeat the earliest one
    f = hist[by_vehicle[6]]
    expect_y = -22 + 20 * DT * np.maximum(np.arange(-15, 1), -5)
    np.testing.assert_allclose(f[:, 1], expect_y, atol=1e-4)
    np.testing.assert_allclose(f[:, 0], LANE_W, atol=1e-5)
    assert (f[:10] == f[0]).all()
    # the ego, 10 m behind target A, with a full history at 20 m/s
    e = hist[by_vehicle[1]]
    np.testing.assert_allclose(e[:, 1], -10 + 20 * DT * np.arange(-15, 1), atol=1e-4)
    assert cells[by_vehicle[1]] == b.ego_cell[ka] == pip_cell(0, -10)
    assert b.ego_cell[target_index(tmp_path / "ds", b, 3)] == pip_cell(LANE_W, 5)
    assert b.ego_cell[target_index(tmp_path / "ds", b, 4)] == pip_cell(-LANE_W, 0)
    # lane-grid neighbours: the same vehicles here, relative to the target too
    lm = (b.lane_nbr_target == ka).numpy()
    assert lm.sum() == 4
    np.testing.assert_allclose(np.sort(b.lane_nbr_hist[lm][:, -1, 1].numpy()), [-22, -15, -10, -10], atol=1e-4)


# --------------------------------------------------------------------------------------------- a real-ish dataset


@pytest.fixture(scope="module")
def highway_ds(tmp_path_factory):
    out = tmp_path_factory.mktemp("highway") / "ds"
    preprocess(highway_tracks(15_000, seed=3), out, progress=False)
    return out


def slow_collate(a, samples, plan):
    """One sample, one target, one neighbour at a time: what collate must equal."""
    from pip_native.kernels import quintic_fit

    xy = np.stack([a["row_lat"], a["row_lon"]], axis=1)
    out = {
        k: []
        for k in (
            "target_hist",
            "fut",
            "fut_mask",
            "plan",
            "target_sample",
            "nbr_hist",
            "nbr_target",
            "lane_nbr_hist",
            "lane_nbr_target",
            "nbr_cell",
            "lane_nbr_cell",
            "ego_cell",
        )
    }
    n_t = 0
    for bi, s in enumerate(samples):
        e = a["sample_row"][s]
        if plan == "truth":
            p_abs = xy[e + 1 : e + 26]
        else:
            p_abs = quintic_fit(np.arange(6.0), xy[e : e + 26 : 5][None], DT * np.arange(1, 26))[0]
        for t in range(a["target_offsets"][s], a["target_offsets"][s + 1]):
            r = a["target_row"][t]
            c = xy[r]
            out["target_hist"].append(xy[r - 15 : r + 1] - c)
            f = np.zeros((25, 2))
            m = np.zeros(25, bool)
            for k in range(1, 26):
                if k <= a["row_after"][r]:
                    f[k - 1] = xy[r + k] - c
                    m[k - 1] = True
            out["fut"].append(f)
            out["fut_mask"].append(m)
            out["plan"].append(p_abs - c)
            out["target_sample"].append(bi)
            ego_cell = -1
            for j in range(a["nbr_offsets"][r], a["nbr_offsets"][r + 1]):
                if a["nbr_row"][j] == e:
                    ego_cell = a["nbr_cell"][j]
            out["ego_cell"].append(ego_cell)
            for prefix in ("nbr", "lane_nbr"):
                for j in range(a[f"{prefix}_offsets"][r], a[f"{prefix}_offsets"][r + 1]):
                    q = a[f"{prefix}_row"][j]
                    h = np.array([xy[max(q + k, q - a["row_before"][q])] for k in range(-15, 1)])
                    out[f"{prefix}_hist"].append(h - c)
                    out[f"{prefix}_target"].append(n_t)
                    out[f"{prefix}_cell"].append(a[f"{prefix}_cell"][j])
            n_t += 1
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.mark.parametrize("plan", ["truth", "fitted"])
def test_collate_equals_per_sample_loop(highway_ds, plan):
    a = load(highway_ds)
    ds = PiPDataset(highway_ds, split="train", plan=plan)
    rng = np.random.default_rng(0)
    samples = [ds[i] for i in rng.choice(len(ds), 24, replace=False)]
    b = ds.collate(samples)
    want = slow_collate(a, samples, plan)
    for k, v in want.items():
        got = getattr(b, k).numpy()
        assert got.shape == v.shape, k
        if got.dtype == np.float32:
            np.testing.assert_allclose(got, v, atol=2e-4, err_msg=k)
        else:
            np.testing.assert_array_equal(got, v, err_msg=k)
    assert b.sample_row.tolist() == a["sample_row"][samples].tolist()


def test_batch_keys_dtypes_and_dataloader(highway_ds):
    ds = PiPDataset(highway_ds, split="train", plan="truth")
    m = read_manifest(highway_ds)
    assert len(ds) == m["counts"]["samples"]["train"] > 64
    loader = DataLoader(
        ds, batch_size=64, shuffle=True, collate_fn=ds.collate, generator=torch.Generator().manual_seed(0)
    )
    n_samples = n_targets = 0
    for b in loader:
        bsz = b.sample_row.shape[0]
        nt = b.target_row.shape[0]
        nn = b.nbr_target.shape[0]
        nl = b.lane_nbr_target.shape[0]
        spec = {
            "target_hist": (torch.float32, (nt, 16, 2)),
            "target_sample": (torch.int64, (nt,)),
            "target_cell": (torch.int64, (nt,)),
            "fut": (torch.float32, (nt, 25, 2)),
            "fut_mask": (torch.bool, (nt, 25)),
            "lat": (torch.int64, (nt,)),
            "lon": (torch.int64, (nt,)),
            "plan": (torch.float32, (nt, 25, 2)),
            "ego_cell": (torch.int64, (nt,)),
            "nbr_hist": (torch.float32, (nn, 16, 2)),
            "nbr_target": (torch.int64, (nn,)),
            "nbr_cell": (torch.int64, (nn,)),
            "lane_nbr_hist": (torch.float32, (nl, 16, 2)),
            "lane_nbr_target": (torch.int64, (nl,)),
            "lane_nbr_cell": (torch.int64, (nl,)),
            "sample_row": (torch.int64, (bsz,)),
            "target_row": (torch.int64, (nt,)),
        }
        assert set(b.tensors()) == set(spec)
        for k, (dtype, shape) in spec.items():
            assert getattr(b, k).dtype == dtype and tuple(getattr(b, k).shape) == shape, k
        assert (b.target_hist[:, -1] == 0).all()
        assert torch.equal(torch.unique(b.target_sample), torch.arange(bsz))
        assert b.nbr_target.max() < nt and b.target_cell.max() < 125 and b.nbr_cell.max() < 125
        assert b.lane_nbr_cell.max() < 39 and b.ego_cell.min() >= -1
        assert set(b.lat.unique().tolist()) <= {0, 1, 2} and set(b.lon.unique().tolist()) <= {0, 1}
        # every neighbour list of a target holds the ego where ego_cell says so
        has_ego = b.ego_cell >= 0
        assert has_ego.float().mean() > 0.9
        n_samples += bsz
        n_targets += nt
    assert n_samples == len(ds) and n_targets == m["counts"]["targets"]["train"]


def test_splits_and_arguments(highway_ds, tmp_path):
    m = read_manifest(highway_ds)
    sizes = {s: len(PiPDataset(highway_ds, split=s)) for s in ("train", "val", "test", "all")}
    assert sizes["all"] == sum(sizes[s] for s in ("train", "val", "test")) == m["counts"]["samples"]["all"]
    assert all(sizes[s] == m["counts"]["samples"][s] for s in ("train", "val", "test"))
    split = load(highway_ds)["sample_split"]
    ds = PiPDataset(highway_ds, split="val")
    assert all(split[ds[i]] == 1 for i in range(len(ds)))
    assert ds[-1] == ds[len(ds) - 1]
    with pytest.raises(IndexError):
        ds[len(ds)]
    with pytest.raises(ValueError, match="split"):
        PiPDataset(highway_ds, split="dev")
    with pytest.raises(ValueError, match="plan"):
        PiPDataset(highway_ds, plan="lattice")
    with pytest.raises(FileNotFoundError):
        PiPDataset(tmp_path / "none")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="not a pip_native dataset"):
        PiPDataset(tmp_path / "empty")
    # pickles small (DataLoader workers reopen the maps) and works after
    clone = pickle.loads(pickle.dumps(ds))
    assert len(pickle.dumps(ds)) < 10_000
    assert torch.equal(clone.collate([ds[0]]).fut, ds.collate([ds[0]]).fut)
    # an empty batch
    e = ds.collate([])
    assert e.target_hist.shape == (0, 16, 2) and e.plan.shape == (0, 25, 2) and e.nbr_hist.shape[0] == 0


def test_pip_only_dataset_has_no_lane_keys(tmp_path):
    preprocess(make_tracks(GRID_SCENE), tmp_path / "ds", grid="pip", progress=False)
    b = PiPDataset(tmp_path / "ds", split="all").collate([0, 1])
    assert b.has_pip and b.ego_cell is not None and not any(k.startswith("lane_") for k in b.tensors())
    preprocess(make_tracks(GRID_SCENE), tmp_path / "ln", grid="lane", progress=False)
    b = PiPDataset(tmp_path / "ln", split="all").collate([0, 1])
    assert b.has_lane and b.nbr_hist is None and b.ego_cell is None
