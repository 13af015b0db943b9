"""Training: one step lowers the loss, the MSE -> NLL schedule, complete checkpoints, exact resumption, refusals,
DDP with two CPU processes, the command line; and the models' fast paths against their dense definitions."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from dataclasses import asdict

import numpy as np
import pytest
import torch

from pip_native import cli
from pip_native.checkpoint import FORMAT, file_sha256, load_checkpoint, model_from_checkpoint, save_atomic
from pip_native.data import PiPDataset, preprocess
from pip_native.data.synthetic import highway_tracks
from pip_native.models import build_model
from pip_native.training import RunError, TrainConfig, epoch_batches, parameter_digest, train, train_step, training_loss

TRAINABLE = ("pip", "pip-noplan", "pip-nofusion", "cslstm", "slstm")
#: a tiny run: 2 epochs (1 MSE + 1 NLL) of 3 batches of 8 samples, 1 validation batch
TINY = dict(
    epochs_mse=1,
    epochs_nll=1,
    batch_size=8,
    max_batches=3,
    val_batches=1,
    val_batch_size=16,
    log_every=1,
    progress=False,
    threads=1,
)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def other_ds(tmp_path_factory):
    out = tmp_path_factory.mktemp("train-other") / "ds"
    preprocess(highway_tracks(25_000, seed=4), out, progress=False)
    return out


@pytest.fixture(scope="module")
def fixed_batch(ds_path):
    ds = PiPDataset(ds_path, "train", plan="truth")
    return ds.collate([ds[i] for i in range(0, 160, 10)])


def read_log(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def tensors_equal(a, b, where="") -> None:
    """Recursive torch.equal over nested dicts / lists of tensors and plain values."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert set(a) == set(b), where
        for k in a:
            tensors_equal(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            tensors_equal(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert np.array_equal(a, b), where
    else:
        assert a == b, where


# ------------------------------------------------------------------------------------------------ steps, schedule


@pytest.mark.parametrize("phase", ["mse", "nll"])
@pytest.mark.parametrize("name", TRAINABLE)
def test_one_step_lowers_the_loss(name, phase, fixed_batch):
    torch.manual_seed(0)
    model = build_model(name).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = train_step(model, model, opt, fixed_batch, phase, clip=10.0)
    with torch.no_grad():
        after = training_loss(model(fixed_batch, modes="truth"), fixed_batch, phase).item()
    assert np.isfinite(before) and after < before
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in model.parameters())


def test_schedule_switches_from_mse_to_nll(ds_path, tmp_path):
    cfg = TrainConfig(str(ds_path), str(tmp_path / "run"), model="cslstm", **TINY)
    result = train(cfg)
    assert not result["stopped"] and result["epoch"] == 2 and result["global_step"] == 6
    assert [h["phase"] for h in result["history"]] == ["mse", "nll"]
    rows = read_log(tmp_path / "run" / "log.csv")
    train_rows = [r for r in rows if r["kind"] == "train"]
    assert [(r["epoch"], r["phase"]) for r in train_rows] == [("1", "mse")] * 3 + [("2", "nll")] * 3
    assert [r["kind"] for r in rows].count("val") == 2
    # the first logged loss is the MSE of the initial weights on the first batch of epoch 1 ...
    ds = PiPDataset(ds_path, "train", plan="truth")
    torch.manual_seed(cfg.seed)
    model = build_model("cslstm").train()
    first = ds.collate(epoch_batches(len(ds), 8, cfg.seed, 0)[0].tolist())
    with torch.no_grad():
        mse = training_loss(model(first, modes="truth"), first, "mse").item()
    assert float(train_rows[0]["loss"]) == pytest.approx(mse, rel=1e-6)
    # ... and the first loss of epoch 2 is the NLL + cross-entropy of the weights after epoch 1
    part = TrainConfig(str(ds_path), str(tmp_path / "part"), model="cslstm", **TINY)
    train(part, stop_after_steps=3)
    model = model_from_checkpoint(tmp_path / "part" / "last.pt").train()
    second = ds.collate(epoch_batches(len(ds), 8, cfg.seed, 1)[0].tolist())
    with torch.no_grad():
        pred = model(second, modes="truth")
        nll = training_loss(pred, second, "nll").item()
        just_mse = training_loss(model(second, modes="truth"), second, "mse").item()
    assert float(train_rows[3]["loss"]) == pytest.approx(nll, rel=1e-5)
    assert abs(nll - just_mse) > 1e-3


def test_best_only_counts_the_final_phase(ds_path, tmp_path):
    cfg = TrainConfig(str(ds_path), str(tmp_path / "run"), model="slstm", **{**TINY, "epochs_nll": 2})
    result = train(cfg)
    hist = result["history"]
    assert not hist[0].get("best")  # an MSE epoch never makes best.pt while NLL epochs follow
    assert hist[1].get("best")
    best = load_checkpoint(tmp_path / "run" / "best.pt")
    assert best["state"]["epoch"] == 1 + max(i for i, h in enumerate(hist) if h.get("best"))
    assert result["best_val"] == min(h["score"] for h in hist[1:])


def test_bf16_autocast_training(ds_path, tmp_path):
    cfg = TrainConfig(str(ds_path), str(tmp_path / "run"), model="pip", amp="bf16", **{**TINY, "max_batches": 2})
    result = train(cfg)
    rows = [r for r in read_log(tmp_path / "run" / "log.csv") if r["kind"] == "train"]
    assert result["global_step"] == 4 and all(np.isfinite(float(r["loss"])) for r in rows)
    ck = load_checkpoint(tmp_path / "run" / "last.pt")
    assert all(v.dtype == torch.float32 for v in ck["state_dict"].values() if v.is_floating_point())
    assert np.isfinite(result["history"][-1]["val_rmse"]).all()


# ------------------------------------------------------------------------------------------------ checkpoints


def test_checkpoints_are_complete_and_restore_the_model(ds_path, tmp_path, fixed_batch):
    cfg = TrainConfig(str(ds_path), str(tmp_path / "run"), model="pip", **TINY)
    train(cfg)
    manifest_hash = file_sha256(ds_path / "manifest.json")
    for name in ("best.pt", "last.pt"):
        ck = load_checkpoint(tmp_path / "run" / name)
        assert ck["format"] == FORMAT and ck["model"] == "pip" and ck["model_kwargs"] == {}
        assert ck["config"] == asdict(cfg) and ck["manifest_sha256"] == manifest_hash
        assert {"state_dict", "optimizer", "state", "rng", "dataset"} <= set(ck)
        assert ck["optimizer"]["state"] and ck["state"]["global_step"] == 6
        model = model_from_checkpoint(ck)
        assert not model.training
        ref = build_model("pip")
        ref.load_state_dict(ck["state_dict"])
        with torch.no_grad():
            a, b = model(fixed_batch), ref.eval()(fixed_batch)
        assert torch.equal(a.traj, b.traj) and torch.equal(a.mode_prob, b.mode_prob)
    assert json.loads((tmp_path / "run" / "config.json").read_text()) == json.loads(json.dumps(asdict(cfg)))
    # a model in memory, saved and restored, predicts exactly what it did
    torch.manual_seed(1)
    live = build_model("pip-nofusion", temporal_conv=False).eval()
    save_atomic(
        {
            "format": FORMAT,
            "version": 1,
            "model": "pip-nofusion",
            "model_kwargs": {"temporal_conv": False},
            "state_dict": live.state_dict(),
        },
        tmp_path / "m.pt",
    )
    back = model_from_checkpoint(tmp_path / "m.pt")
    with torch.no_grad():
        assert torch.equal(live(fixed_batch).traj, back(fixed_batch).traj)
    assert not list(tmp_path.glob("run/.*tmp*"))  # no temporary file left behind


# ------------------------------------------------------------------------------------------------ resume


#: a warmup-cosine run whose warm-up ends in its first epoch, cut during the warm-up, at the epoch's end and in
#: the decay; and a fine-tuning run (--init) under it
WARMUP_COSINE = dict(schedule="warmup-cosine", warmup_steps=2, lr_min=1e-4)


@pytest.mark.filterwarnings("ignore:initialised from pip")
@pytest.mark.parametrize(
    "k, extra",
    [(2, {}), (3, {}), (4, {}), (1, WARMUP_COSINE), (3, WARMUP_COSINE), (5, {**WARMUP_COSINE, "init": "pip"})],
    ids=["protocol-2", "protocol-3", "protocol-4", "warmup-cosine-1", "warmup-cosine-3", "warmup-cosine-init-5"],
)  # protocol: mid-epoch 1, at its end (before validation), mid-epoch 2
def test_resume_is_bit_for_bit(ds_path, tmp_path, k, extra):
    a = TrainConfig(str(ds_path), str(tmp_path / "a"), model="pip", **TINY, **extra)
    b = TrainConfig(str(ds_path), str(tmp_path / "b"), model="pip", **TINY, **extra)
    ra = train(a)
    rb = train(b, stop_after_steps=k)
    assert rb["stopped"] and rb["global_step"] == k
    mid = load_checkpoint(tmp_path / "b" / "last.pt")
    assert mid["state"]["global_step"] == k
    rb = train(b, resume=True)
    assert not rb["stopped"] and rb["global_step"] == ra["global_step"] == 6
    for name in ("last.pt", "best.pt"):
        ca, cb = load_checkpoint(tmp_path / "a" / name), load_checkpoint(tmp_path / "b" / name)
        tensors_equal(ca["state_dict"], cb["state_dict"], f"{name} weights")
        tensors_equal(ca["optimizer"], cb["optimizer"], f"{name} optimiser")
        tensors_equal(ca["state"], cb["state"], f"{name} state")
        tensors_equal(ca["rng"]["torch"], cb["rng"]["torch"], f"{name} rng")
        assert ca["scheduler"] == cb["scheduler"] and ca["initialised_from"] == cb["initialised_from"]
    drop = ("time", "samples_per_s")
    la = [{c: v for c, v in r.items() if c not in drop} for r in read_log(tmp_path / "a" / "log.csv")]
    lb = [{c: v for c, v in r.items() if c not in drop} for r in read_log(tmp_path / "b" / "log.csv")]
    assert la == lb and len(la) == 6 + 2 + ("init" in extra)
    # warmup-cosine: 6 steps, 5 rates (the last warm-up step and the first of the decay are both at the peak)
    assert len({r["lr"] for r in la if r["kind"] == "train"}) == (1 if not extra else 5)


def test_resume_and_new_runs_are_refused_when_they_should_be(ds_path, other_ds, tmp_path):
    cfg = TrainConfig(str(ds_path), str(tmp_path / "run"), model="cslstm", **TINY)
    with pytest.raises(RunError, match="nothing to resume"):
        train(cfg, resume=True)
    train(cfg, stop_after_steps=1)
    with pytest.raises(RunError, match="already holds a run"):
        train(cfg)
    with pytest.raises(RunError, match="another dataset"):
        train(TrainConfig(str(other_ds), cfg.out, model="cslstm", **TINY), resume=True)
    with pytest.raises(RunError, match="lr"):
        train(TrainConfig(str(ds_path), cfg.out, model="cslstm", **{**TINY, "lr": 2e-3}), resume=True)
    with pytest.raises(RunError, match="max_batches"):
        train(TrainConfig(str(ds_path), cfg.out, model="cslstm", **{**TINY, "max_batches": 4}), resume=True)
    with pytest.raises(RunError, match="model"):
        train(TrainConfig(str(ds_path), cfg.out, model="slstm", **TINY), resume=True)
    with pytest.raises(RunError, match="no manifest"):
        train(TrainConfig(str(tmp_path / "nothing"), str(tmp_path / "r2"), **TINY))
    assert not (tmp_path / "r2").exists()
    # what may change: the dataset's path (same manifest), the device, workers, threads, progress
    moved = tmp_path / "moved"
    os.symlink(ds_path, moved)
    r = train(TrainConfig(str(moved), cfg.out, model="cslstm", **{**TINY, "threads": 2, "device": "cpu"}), resume=True)
    assert r["global_step"] == 6


def test_dataset_without_the_models_grid_is_refused(tmp_path):
    preprocess(highway_tracks(12_000, seed=3), tmp_path / "lane", grid="lane", progress=False)
    with pytest.raises(RunError, match="--grid pip"):
        train(TrainConfig(str(tmp_path / "lane"), str(tmp_path / "run"), model="pip", **TINY))
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------------------------------------ DDP


def test_ddp_two_cpu_processes(ds_path, tmp_path):
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "pip_native",
        "train",
        "--data",
        str(ds_path),
        "--out",
        str(run),
        "--model",
        "pip",
        "--epochs-mse",
        "1",
        "--epochs-nll",
        "1",
        "--batch-size",
        "4",
        "--max-batches",
        "2",
        "--val-batches",
        "1",
        "--val-batch-size",
        "8",
        "--device",
        "cpu",
        "--no-progress",
    ]
    # cwd away from the source tree: `python -m` puts the working directory first on sys.path, where the
    # source package (without its compiled core) would shadow the installed one
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert sorted(x.name for x in run.iterdir()) == sorted(
        ["best.pt", "last.pt", "config.json", "log.csv"] + (["tensorboard"] if (run / "tensorboard").exists() else [])
    )
    assert p.stdout.count("pip trained 2 epoch(s)") == 1  # only rank 0 reports
    ck = load_checkpoint(run / "last.pt")
    digests = ck["state"]["replica_sha256"]
    assert len(digests) == 2 and digests[0] == digests[1]
    assert parameter_digest(model_from_checkpoint(ck)) == digests[0]
    # each process took every second batch: 2 steps per epoch per process
    assert ck["state"]["global_step"] == 4
    torch.manual_seed(0)
    assert parameter_digest(build_model("pip")) != digests[0]  # and it did train


# ------------------------------------------------------------------------------------------------ command line


def run_cli(*args):
    return cli.main([str(a) for a in args])


def test_cli_train_and_resume(ds_path, tmp_path, capsys):
    out = tmp_path / "run"
    common = [
        "--max-batches",
        2,
        "--val-batches",
        1,
        "--batch-size",
        8,
        "--epochs-mse",
        1,
        "--epochs-nll",
        1,
        "--threads",
        1,
        "--no-progress",
    ]
    assert run_cli("train", "--data", ds_path, "--out", out, "--model", "slstm", "--workers", 1, *common) == 0
    assert "slstm trained 2 epoch(s), 4 steps" in capsys.readouterr().out
    cfg = load_checkpoint(out / "last.pt")["config"]
    assert cfg["model"] == "slstm" and cfg["max_batches"] == 2 and cfg["epochs_nll"] == 1 and cfg["lr"] == 1e-3
    # an existing run without --resume
    assert run_cli("train", "--data", ds_path, "--out", out, "--model", "slstm", *common) == 2
    assert "already holds a run" in capsys.readouterr().err
    # resume takes the run's options; an option given differently is refused
    assert run_cli("train", "--out", out, "--resume", "--no-progress") == 0
    assert run_cli("train", "--out", out, "--resume", "--lr", "0.01") == 2
    err = capsys.readouterr().err
    assert "--lr 0.01 (the run has 0.001)" in err
    assert run_cli("train", "--out", out, "--resume", "--model", "pip") == 2
    assert run_cli("train", "--out", tmp_path / "nothing", "--resume") == 2
    assert "nothing to resume" in capsys.readouterr().err


def test_cli_train_user_errors(ds_path, tmp_path, capsys):
    assert run_cli("train", "--data", tmp_path / "missing", "--out", tmp_path / "r") == 2
    assert "no such dataset" in capsys.readouterr().err
    assert run_cli("train", "--out", tmp_path / "r") == 2
    assert "--data is required" in capsys.readouterr().err
    assert run_cli("train", "--data", ds_path, "--out", tmp_path / "r", "--epochs-mse", 0, "--epochs-nll", 0) == 2
    assert "at least one epoch" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:  # refused by the option's validator when parsed
        run_cli("train", "--data", ds_path, "--out", tmp_path / "r", "--device", "tpu9")
    assert exit_info.value.code == 2
    assert "--device" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    if not torch.cuda.is_available():
        assert run_cli("train", "--data", ds_path, "--out", tmp_path / "r", "--device", "cuda") == 2
        assert "CUDA is not available" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    with pytest.raises(SystemExit):
        run_cli("train", "--data", ds_path, "--out", tmp_path / "r", "--model", "cv")
    with pytest.raises(SystemExit):
        run_cli("train", "--help")
    text = capsys.readouterr().out
    for opt in (
        "--data",
        "--out",
        "--model",
        "--epochs-mse",
        "--epochs-nll",
        "--batch-size",
        "--lr",
        "--clip",
        "--seed",
        "--device",
        "--amp",
        "--workers",
        "--max-batches",
        "--val-batches",
        "--resume",
        "torchrun",
    ):
        assert opt in text, opt
