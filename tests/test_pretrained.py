"""Pretrained weights: export of a real (tiny) training run, float16 / float32 round trips, the shipped-weights
directory (monkeypatched), metadata, refusals of truncated and foreign files, the `export` command, evaluation of
an exported file, and `import pip_native` staying free of torch."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

import pip_native
from pip_native import cli, pretrained
from pip_native.checkpoint import (
    FORMAT,
    WEIGHTS_FORMAT,
    file_sha256,
    load_checkpoint,
    load_model_file,
    load_weights,
    model_from_checkpoint,
    save_atomic,
    tensors_sha256,
)
from pip_native.data import PiPDataset
from pip_native.models import build_model
from pip_native.training import TrainConfig, train

TINY = dict(
    epochs_mse=1,
    epochs_nll=1,
    batch_size=8,
    max_batches=2,
    val_batches=1,
    val_batch_size=16,
    log_every=1,
    progress=False,
    threads=1,
)


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def run(ds_path, tmp_path_factory):
    """A real PiP run of 2 epochs x 2 steps: (its TrainConfig, its best.pt)."""
    cfg = TrainConfig(str(ds_path), str(tmp_path_factory.mktemp("pretrained") / "run"), model="pip", **TINY)
    train(cfg)
    return cfg, Path(cfg.out) / "best.pt"


@pytest.fixture(scope="module")
def batch(ds_path):
    ds = PiPDataset(ds_path, "train", plan="truth")
    return ds.collate([ds[i] for i in range(0, 160, 10)])


@pytest.fixture
def shipped(tmp_path, monkeypatch, run):
    """A weights directory holding pip.safetensors (the run, float16), cslstm.safetensors (untrained) and files
    that are not weights; pretrained.WEIGHTS_DIR points at it."""
    d = tmp_path / "weights"
    d.mkdir()
    pretrained.export_weights(run[1], d / "pip.safetensors", extra={"note": "tiny"})
    torch.manual_seed(0)
    cs = build_model("cslstm")
    save_atomic(
        {
            "format": FORMAT,
            "version": 1,
            "model": "cslstm",
            "model_kwargs": {},
            "state_dict": cs.state_dict(),
            "state": {"epoch": 0, "global_step": 0, "best_val": math.inf},
        },
        tmp_path / "cs-run.pt",
    )
    pretrained.export_weights(tmp_path / "cs-run.pt", d / "cslstm.safetensors")
    (d / "README.md").write_text("not weights")
    (d / "old.pt").write_bytes(b"")  # not the suffix of shipped weights
    (d / "sub.safetensors").mkdir()  # a directory, not a file
    monkeypatch.setattr(pretrained, "WEIGHTS_DIR", d)
    return d


def predict(model, batch):
    with torch.no_grad():
        return model(batch)


def test_float16_export_round_trip(run, batch, tmp_path):
    cfg, best = run
    out = tmp_path / "w16.pt"
    meta = pretrained.export_weights(best, out)
    assert meta["dtype"] == "float16" and meta["path"] == str(out) and meta["size_bytes"] == out.stat().st_size
    ref = model_from_checkpoint(best)
    stored = load_weights(out)["state_dict"]
    original = load_checkpoint(best)["state_dict"]
    assert set(stored) == set(original)
    for k, v in stored.items():
        if original[k].is_floating_point():
            assert v.dtype == torch.float16, k
            torch.testing.assert_close(v.float(), original[k], rtol=1e-3, atol=1e-4)
        else:  # BatchNorm's num_batches_tracked
            assert v.dtype == original[k].dtype and torch.equal(v, original[k]), k
    assert any(k.endswith("running_var") for k in stored) and any(k.endswith("num_batches_tracked") for k in stored)
    model = pretrained.load_file(out)
    assert not model.training
    assert all(p.dtype == torch.float32 for p in model.state_dict().values() if p.is_floating_point())
    a, b = predict(model, batch), predict(ref, batch)
    assert not torch.equal(a.traj, b.traj)  # the weights did change, slightly
    torch.testing.assert_close(a.traj, b.traj, rtol=5e-3, atol=5e-3)
    torch.testing.assert_close(a.mode_prob, b.mode_prob, rtol=0, atol=1e-3)
    assert not list(tmp_path.glob(".*tmp*"))


def test_float32_export_is_exact_and_float16_is_half_the_size(run, batch, tmp_path):
    _, best = run
    pretrained.export_weights(best, tmp_path / "w32.pt", dtype="float32")
    pretrained.export_weights(best, tmp_path / "w16.pt", dtype=torch.float16)
    original = load_checkpoint(best)["state_dict"]
    stored = load_weights(tmp_path / "w32.pt")["state_dict"]
    assert all(v.dtype == original[k].dtype and torch.equal(v, original[k]) for k, v in stored.items())
    a, b = predict(pretrained.load_file(tmp_path / "w32.pt"), batch), predict(model_from_checkpoint(best), batch)
    assert torch.equal(a.traj, b.traj) and torch.equal(a.mode_prob, b.mode_prob)
    ratio = (tmp_path / "w16.pt").stat().st_size / (tmp_path / "w32.pt").stat().st_size
    assert 0.45 < ratio < 0.6, ratio
    # no optimiser: smaller than the checkpoint's weights and Adam's two moments together by far
    assert (tmp_path / "w32.pt").stat().st_size < 0.5 * best.stat().st_size
    # a model in float64, from either file
    m64 = pretrained.load_file(tmp_path / "w32.pt", dtype="float64")
    assert all(v.dtype == torch.float64 for v in m64.state_dict().values() if v.is_floating_point())


def test_available_info_and_load(shipped, run, batch, ds_path):
    cfg, best = run
    assert pretrained.available() == ["cslstm", "pip"]
    meta = pretrained.info("pip")
    assert "state_dict" not in meta and "optimizer" not in meta and "rng" not in meta
    assert meta["name"] == "pip" and meta["path"] == str(shipped / "pip.safetensors")
    assert meta["format"] == WEIGHTS_FORMAT and meta["version"] == 2 and meta["dtype"] == "float16"
    assert meta["model"] == "pip" and meta["model_kwargs"] == {}
    # no machine paths: the dataset and run directories by their names only
    assert meta["config"] == {**asdict(cfg), "data": ds_path.name, "out": "run"}
    assert meta["manifest_sha256"] == file_sha256(ds_path / "manifest.json") and meta["dataset"] == ds_path.name
    assert str(ds_path) not in (shipped / "pip.safetensors").read_bytes()[:200_000].decode("latin-1")
    assert meta["tensors_sha256"] == tensors_sha256(load_weights(shipped / "pip.safetensors")["state_dict"])
    assert meta["state"]["epoch"] == 2 and meta["state"]["global_step"] == 4
    assert [h["phase"] for h in meta["state"]["history"]] == ["mse", "nll"]
    assert len(meta["state"]["history"][-1]["val_rmse"]) == 25
    assert meta["source"] == {"file": "best.pt", "sha256": file_sha256(best)}
    assert meta["extra"] == {"note": "tiny"} and meta["pip_native_version"] == pip_native.__version__
    assert meta["parameters"] == sum(
        v.numel() for v in build_model("pip").state_dict().values() if v.is_floating_point()
    )
    json.dumps(meta)  # plain values throughout
    assert pretrained.info("cslstm")["model"] == "cslstm" and pretrained.info("cslstm")["state"]["best_val"] is None
    model = pip_native.load_pretrained("pip")
    assert pip_native.load_pretrained is pretrained.load and not model.training
    assert torch.equal(
        predict(model, batch).traj, predict(pretrained.load_file(shipped / "pip.safetensors"), batch).traj
    )
    assert type(pretrained.load("cslstm")).__name__ == "CSLSTM"


def test_unknown_name_lists_what_is_shipped(shipped, tmp_path, monkeypatch):
    for call in (pretrained.load, pretrained.info):
        with pytest.raises(ValueError) as exc:
            call("pip-noplan")
        msg = str(exc.value)
        assert "'pip-noplan'" in msg and "available: cslstm, pip" in msg
        assert "pip-native train" in msg and "pip-native export" in msg
    with pytest.raises(ValueError, match="use pip_native.pretrained.load_file"):
        pretrained.load(str(shipped / "pip.safetensors"))
    with pytest.raises(ValueError, match="available: none"):
        monkeypatch.setattr(pretrained, "WEIGHTS_DIR", tmp_path / "absent")
        pretrained.load()
    assert pretrained.available() == []


def test_truncated_and_foreign_files_are_refused(run, shipped, tmp_path):
    _, best = run
    whole = (shipped / "pip.safetensors").read_bytes()
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(whole[: len(whole) // 2])
    for read in (pretrained.load_file, load_weights, load_model_file, load_checkpoint):
        with pytest.raises(ValueError, match="not a readable pip_native .*truncated"):
            read(cut)
    ckpt = best.read_bytes()
    (tmp_path / "cut.pt").write_bytes(ckpt[: len(ckpt) // 2])
    for read in (pretrained.load_file, load_model_file, load_checkpoint):
        with pytest.raises(ValueError, match="not a readable pip_native .*truncated"):
            read(tmp_path / "cut.pt")
    (shipped / "pip.safetensors").write_bytes(whole[:100])
    with pytest.raises(ValueError, match="not a readable"):
        pretrained.info("pip")
    # torch files of someone else: no marker
    torch.save({"state_dict": build_model("slstm").state_dict()}, tmp_path / "foreign.pt")
    torch.save(torch.zeros(3), tmp_path / "tensor.pt")
    for path in (tmp_path / "foreign.pt", tmp_path / "tensor.pt"):
        with pytest.raises(ValueError, match="'pip_native-checkpoint' or 'pip_native-weights' marker"):
            pretrained.load_file(path)
        with pytest.raises(ValueError, match="'pip_native-weights' marker"):
            load_weights(path)
    (tmp_path / "text.pt").write_text("not a checkpoint")
    with pytest.raises(ValueError, match="text.pt is not a readable"):
        pretrained.load_file(tmp_path / "text.pt")
    # a marker without a state dict
    torch.save({"format": WEIGHTS_FORMAT, "version": 1, "model": "pip"}, tmp_path / "empty.pt")
    with pytest.raises(ValueError, match="incomplete pip_native weights file: it has no state_dict"):
        pretrained.load_file(tmp_path / "empty.pt")
    # a newer format
    w = load_weights(shipped / "cslstm.safetensors")
    torch.save({**w, "version": 99}, tmp_path / "future.pt")
    with pytest.raises(ValueError, match="weights file version 99; this pip_native reads up to 2"):
        pretrained.load_file(tmp_path / "future.pt")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        pretrained.load_file(tmp_path / "none.pt")
    # one format where the other is needed
    with pytest.raises(ValueError, match="is a pip_native weights file, not a pip_native checkpoint"):
        load_checkpoint(shipped / "cslstm.safetensors")
    with pytest.raises(ValueError, match="is a pip_native checkpoint, not a pip_native weights file"):
        load_weights(tmp_path / "cs-run.pt")
    with pytest.raises(ValueError, match="is a pip_native checkpoint, not a pip_native weights file"):
        load_weights(best)  # RNG states and all: tensors and plain values only
    with pytest.raises(ValueError, match="no marker"):
        model_from_checkpoint({"model": "pip"})


def test_full_checkpoints_load_too(run, batch):
    _, best = run
    assert load_model_file(best)["format"] == FORMAT
    a, b = predict(pretrained.load_file(best), batch), predict(model_from_checkpoint(best), batch)
    assert torch.equal(a.traj, b.traj)


def test_export_refuses_what_it_cannot_store(run, tmp_path):
    _, best = run
    with pytest.raises(ValueError, match="dtype must be one of"):
        pretrained.export_weights(best, tmp_path / "w.pt", dtype="int8")
    with pytest.raises(ValueError, match=r"extra\['bad'\]: a weights file holds plain values only"):
        pretrained.export_weights(best, tmp_path / "w.pt", extra={"bad": object()})
    assert not (tmp_path / "w.pt").exists()
    pretrained.export_weights(best, tmp_path / "w.pt")
    with pytest.raises(ValueError, match="is a pip_native weights file, not a pip_native checkpoint"):
        pretrained.export_weights(tmp_path / "w.pt", tmp_path / "w2.pt")

    meta = pretrained.export_weights(
        best, tmp_path / "np.pt", extra={"rmse": np.arange(3.0), "n": np.int64(2), "pair": (1, 2)}
    )
    assert meta["extra"] == {"rmse": [0.0, 1.0, 2.0], "n": 2, "pair": [1, 2]}
    assert load_weights(tmp_path / "np.pt")["extra"] == meta["extra"]


def test_cli_export(run, tmp_path, capsys, ds_path):
    _, best = run
    metrics = tmp_path / "eval.json"
    metrics.write_text(json.dumps({"metrics": {"PiP": {"rmse": [1.0, 2.0]}}}))
    out = tmp_path / "pip.safetensors"
    assert (
        cli.main(
            [
                "export",
                "--checkpoint",
                str(best),
                "--out",
                str(out),
                "--description",
                "tiny run",
                "--metrics",
                str(metrics),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert text.startswith(f"wrote {out}: pip,") and "float16" in text and "2 epoch(s) / 4 steps" in text
    w = load_weights(out)
    assert w["extra"] == {"description": "tiny run", "metrics": {"metrics": {"PiP": {"rmse": [1.0, 2.0]}}}}
    assert cli.main(["export", "--checkpoint", str(best), "--out", str(tmp_path / "p32.pt"), "--dtype", "float32"]) == 0
    assert load_weights(tmp_path / "p32.pt")["dtype"] == "float32"
    capsys.readouterr()
    # evaluate reads exported files
    assert (
        cli.main(
            [
                "evaluate",
                "--data",
                str(ds_path),
                "--checkpoint",
                str(out),
                "--no-cv",
                "--split",
                "val",
                "--max-batches",
                "1",
                "--batch-size",
                "16",
                "--no-progress",
            ]
        )
        == 0
    )
    assert "PiP" in capsys.readouterr().out

    def err(*args):
        assert cli.main(["export", *map(str, args)]) == 2
        return capsys.readouterr().err

    assert "does not exist" in err("--checkpoint", tmp_path / "none.pt", "--out", tmp_path / "x.pt")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    assert "--checkpoint" in err("--checkpoint", tmp_path / "junk.pt", "--out", tmp_path / "x.pt")
    assert "not a pip_native checkpoint" in err("--checkpoint", out, "--out", tmp_path / "x.pt")
    assert "the checkpoint itself" in err("--checkpoint", best, "--out", best)
    (tmp_path / "bad.json").write_text("{")
    assert "cannot read it as JSON" in err(
        "--checkpoint", best, "--out", tmp_path / "x.pt", "--metrics", tmp_path / "bad.json"
    )
    assert not (tmp_path / "x.pt").exists()
    with pytest.raises(SystemExit):
        cli.main(["export", "--checkpoint", str(best), "--out", str(tmp_path / "x.pt"), "--dtype", "int8"])


def test_the_package_weights_directory():
    assert pretrained.WEIGHTS_DIR == Path(pip_native.__file__).resolve().parent / "weights"
    assert (pretrained.WEIGHTS_DIR / "README.md").is_file()


def test_every_shipped_file_loads(batch):
    names = pretrained.available()
    if not names:
        pytest.skip("no weights shipped yet in pip_native/weights")
    for name in names:
        meta = pretrained.info(name)
        assert meta["model"] == name and meta["format"] == WEIGHTS_FORMAT, name
        pred = predict(pretrained.load(name), batch)
        assert torch.isfinite(pred.traj).all(), name


def test_import_stays_free_of_torch(tmp_path):
    code = (
        "import sys, pip_native; assert 'torch' not in sys.modules, 'torch imported'; "
        "f = pip_native.load_pretrained; assert 'torch' in sys.modules; "
        "import pip_native.pretrained as p; assert f is p.load"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
