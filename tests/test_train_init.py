"""Fine-tuning (``train --init``) and the warmup-cosine learning-rate schedule: a run from shipped, exported or
checkpoint weights really starts from them (its first validation is theirs, not a fresh model's), records where they
came from, refuses weights that do not fit the run or the dataset before writing anything; the schedule's values,
its log column, and exact resumption under it (with test_train's bit-for-bit resume test)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from test_train import TINY, read_log, run_cli, tensors_equal

from pip_native import pretrained
from pip_native.checkpoint import FORMAT, VERSION, file_sha256, load_checkpoint, save_atomic
from pip_native.data import PiPDataset, preprocess
from pip_native.data.synthetic import highway_tracks
from pip_native.models import build_model
from pip_native.pretrained import export_weights
from pip_native.spec import SPEC
from pip_native.training import (
    LR_MIN_DIVISOR,
    RunError,
    TrainConfig,
    epoch_batches,
    learning_rate,
    train,
    training_loss,
    validate,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")

S5 = int(SPEC.metric_steps()[-1])  #: the 5 s step


def _val(model, ds_path, cfg):
    """The validation of ``model`` as the run does it (the run's split, batch size and cap)."""
    return validate(model, PiPDataset(ds_path, "val", plan="fitted"), torch.device("cpu"), cfg.val_batch_size, 1)


def _fresh(cfg):
    torch.manual_seed(cfg.seed)
    return build_model(cfg.model, **cfg.model_kwargs)


def _first_rows(out):
    rows = read_log(out / "log.csv")
    return rows[0], next(r for r in rows if r["kind"] == "train")


def _check_started_from(model, cfg, ds_path):
    """The run ``cfg`` started from ``model``'s weights: its step-0 validation and its first training loss are
    ``model``'s, and neither is what a fresh initialisation gives."""
    init_row, first_train = _first_rows(Path(cfg.out))
    assert (init_row["kind"], init_row["phase"], init_row["step"], init_row["epoch"]) == ("val", "init", "0", "0")
    want, fresh = _val(model, ds_path, cfg), _val(_fresh(cfg), ds_path, cfg)
    assert float(init_row["val_nll_5s"]) == want["nll"][S5]
    assert float(init_row["val_rmse_5s"]) == want["rmse"][S5]
    assert abs(want["rmse"][S5] - fresh["rmse"][S5]) > 1e-3 * fresh["rmse"][S5]
    ds = PiPDataset(ds_path, "train", plan="truth")
    batch = ds.collate(epoch_batches(len(ds), cfg.batch_size, cfg.seed, 0)[0].tolist())
    with torch.no_grad():
        loss = training_loss(model.train()(batch, modes="truth"), batch, "mse").item()
        fresh_loss = training_loss(_fresh(cfg).train()(batch, modes="truth"), batch, "mse").item()
    assert float(first_train["loss"]) == pytest.approx(loss, rel=1e-6)
    assert abs(loss - fresh_loss) > 1e-3 * abs(fresh_loss)
    return json.loads((Path(cfg.out) / "config.json").read_text())


# ------------------------------------------------------------------------------------------------ --init


def test_init_from_a_shipped_name(ds_path, tmp_path):
    cfg = TrainConfig(str(ds_path), str(tmp_path / "run"), model="pip", init="pip", **TINY)
    with pytest.warns(UserWarning, match="initialised from pip"):
        result = train(cfg)
    assert result["global_step"] == 6 and result["epoch"] == 2  # only the weights: epoch 0, a fresh optimiser
    config = _check_started_from(pretrained.load("pip"), cfg, ds_path)
    shipped = pretrained.WEIGHTS_DIR / "pip.safetensors"
    rec = config["initialised_from"]
    assert config["init"] == "pip" and rec["init"] == "pip" and rec["path"] == str(shipped)
    assert rec["sha256"] == file_sha256(shipped) and rec["dtype"] == "float16"
    ck = load_checkpoint(tmp_path / "run" / "last.pt")
    assert ck["initialised_from"] == rec
    assert all(v.dtype == torch.float32 for v in ck["state_dict"].values() if v.is_floating_point())
    assert result["init_val"]["val_rmse"][S5] == float(read_log(tmp_path / "run" / "log.csv")[0]["val_rmse_5s"])


def test_init_from_an_exported_file_and_from_a_checkpoint(ds_path, tmp_path, capsys):
    src = TrainConfig(str(ds_path), str(tmp_path / "src"), model="cslstm", **TINY)
    train(src)
    exported = tmp_path / "cs.safetensors"
    export_weights(tmp_path / "src" / "last.pt", exported)  # float16
    for path in (exported, tmp_path / "src" / "last.pt"):
        out = tmp_path / f"ft-{path.suffix[1:]}"
        # the command line takes the model from the file: no --model
        argv = ["train", "--data", ds_path, "--out", out, "--init", path, "--no-progress", "--threads", 1]
        argv += ["--epochs-mse", 1, "--epochs-nll", 1, "--batch-size", 8, "--max-batches", 3]
        assert run_cli(*argv, "--val-batches", 1, "--val-batch-size", 16, "--log-every", 1) == 0
        assert "cslstm trained 2 epoch(s), 6 steps" in capsys.readouterr().out
        cfg = TrainConfig(str(ds_path), str(out), model="cslstm", init=str(path), **TINY)
        config = _check_started_from(pretrained.load_file(path), cfg, ds_path)
        assert config["initialised_from"]["sha256"] == file_sha256(path)
        assert config["initialised_from"]["format"] == ("pip_native-weights" if path == exported else FORMAT)


def test_init_that_does_not_fit_is_refused_before_anything_is_written(ds_path, tmp_path, capsys):
    out = tmp_path / "run"
    base = ["train", "--data", ds_path, "--out", out, "--no-progress"]
    refusals = [
        (["--init", "cslstm", "--model", "pip"], "--model pip disagrees with --init cslstm"),
        (["--init", "cv"], "nothing to train"),
        (["--init", "no-such-weights"], "neither a file nor the name of shipped weights"),
        (["--init", tmp_path / "missing.safetensors"], "does not exist"),
    ]
    for extra, match in refusals:
        assert run_cli(*base, *extra) == 2, extra
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and match in err, err
    assert run_cli("train", "--out", out, "--resume", "--init", "pip") == 2
    assert "--init and --resume exclude each other" in capsys.readouterr().err
    with pytest.raises(RunError, match="holds a cslstm model, but the run trains pip"):
        train(TrainConfig(str(ds_path), str(out), model="pip", init="cslstm", **TINY))
    # the architecture's arguments are part of it
    torch.manual_seed(0)
    odd = build_model("pip-nofusion", temporal_conv=False)
    ck = {"format": FORMAT, "version": VERSION, "model": "pip-nofusion", "model_kwargs": {"temporal_conv": False}}
    save_atomic({**ck, "state_dict": odd.state_dict()}, tmp_path / "odd.pt")
    with pytest.raises(RunError, match=r"with model_kwargs \{'temporal_conv': False\} model"):
        train(TrainConfig(str(ds_path), str(out), model="pip-nofusion", init=str(tmp_path / "odd.pt"), **TINY))
    # a tensor of another shape, weights of another protocol spec
    sd = dict(build_model("cslstm").state_dict())
    sd["encoder.embed.weight"] = torch.zeros(4, 4)
    save_atomic({**ck, "model": "cslstm", "model_kwargs": {}, "state_dict": sd}, tmp_path / "shape.pt")
    with pytest.raises(RunError, match=r"tensor 'encoder.embed.weight' has shape \[4, 4\]"):
        train(TrainConfig(str(ds_path), str(out), model="cslstm", init=str(tmp_path / "shape.pt"), **TINY))
    other = {**SPEC.to_dict(), "future_steps": 30}
    state = build_model("cslstm").state_dict()
    save_atomic({**ck, "model": "cslstm", "model_kwargs": {}, "state_dict": state, "spec": other}, tmp_path / "o.pt")
    with pytest.raises(RunError, match="another protocol spec: future_steps 30"):
        train(TrainConfig(str(ds_path), str(out), model="cslstm", init=str(tmp_path / "o.pt"), **TINY))
    assert not out.exists()


def test_init_on_a_dataset_without_the_weights_grid_is_refused(tmp_path, capsys):
    preprocess(highway_tracks(12_000, seed=3), tmp_path / "lane", grid="lane", progress=False)
    out = tmp_path / "run"
    assert run_cli("train", "--data", tmp_path / "lane", "--out", out, "--init", "pip", "--no-progress") == 2
    assert "--grid pip" in capsys.readouterr().err
    assert not out.exists()


# ------------------------------------------------------------------------------------------------ --schedule


def test_warmup_cosine_values():
    cfg = TrainConfig("d", "o", lr=1e-3, schedule="warmup-cosine", warmup_steps=4)
    total = 24
    lrs = [learning_rate(cfg, s, total) for s in range(total)]
    assert lrs[:4] == [1e-3 * k / 4 for k in (1, 2, 3, 4)]  # linear warm-up, its last step at the peak
    assert lrs[4] == 1e-3 and max(lrs) == 1e-3  # the cosine starts at the peak ...
    assert lrs[-1] == pytest.approx(1e-3 / LR_MIN_DIVISOR, rel=1e-12)  # ... and ends at lr / 20 on the last step
    assert all(a > b for a, b in zip(lrs[4:], lrs[5:]))
    # halfway through the decay (steps 4 ... 24 of 25): halfway between the peak and lr_min
    half = TrainConfig("d", "o", lr=1e-3, schedule="warmup-cosine", warmup_steps=4, lr_min=0.0)
    assert learning_rate(half, 4, 25) == 1e-3 and learning_rate(half, 24, 25) == 0.0
    assert learning_rate(half, 14, 25) == pytest.approx(0.5e-3, rel=1e-12)
    # no warm-up: the first step at lr; the protocol: lr throughout
    assert learning_rate(TrainConfig("d", "o", schedule="warmup-cosine", warmup_steps=0), 0, 10) == 1e-3
    proto = TrainConfig("d", "o", lr=2e-3)
    assert {learning_rate(proto, s, 10) for s in range(10)} == {2e-3}
    assert math.isclose(TrainConfig("d", "o", lr=4e-3).lr_end, 2e-4)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"schedule": "cosine"}, "`schedule` must be one of protocol, warmup-cosine"),
        ({"warmup_steps": -1}, "`warmup_steps` must be an integer >= 0"),
        ({"lr_min": 2e-3}, r"`lr_min` must be in \[0, lr\]"),
        ({"lr_min": -1.0}, r"`lr_min` must be in \[0, lr\]"),
        ({"init": ""}, "`init` must be"),
    ],
)
def test_schedule_options_are_checked(kw, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig("d", "o", **kw)


def test_warmup_cosine_run_logs_the_lr_of_every_step(ds_path, tmp_path, capsys):
    cfg = TrainConfig(
        str(ds_path), str(tmp_path / "run"), model="cslstm", schedule="warmup-cosine", warmup_steps=2, **TINY
    )
    train(cfg)
    rows = [r for r in read_log(tmp_path / "run" / "log.csv") if r["kind"] == "train"]
    want = [learning_rate(cfg, s, 6) for s in range(6)]
    assert [float(r["lr"]) for r in rows] == want
    assert want[1] == cfg.lr and want[-1] == pytest.approx(cfg.lr / LR_MIN_DIVISOR)
    ck = load_checkpoint(tmp_path / "run" / "last.pt")
    assert ck["scheduler"] == {"schedule": "warmup-cosine", "total_steps": 6, "step": 6, "lr": want[-1]}
    assert ck["optimizer"]["param_groups"][0]["lr"] == want[-1]
    # the protocol keeps Adam's rate and logs it
    proto = TrainConfig(str(ds_path), str(tmp_path / "proto"), model="cslstm", **{**TINY, "max_batches": 1})
    train(proto)
    assert {r["lr"] for r in read_log(tmp_path / "proto" / "log.csv") if r["kind"] == "train"} == {"0.001"}
    # the command line: warm-up options without the schedule they belong to, a floor above the peak
    base = ["train", "--data", ds_path, "--out", tmp_path / "cli", "--no-progress"]
    assert run_cli(*base, "--warmup-steps", 10) == 2
    assert "--warmup-steps only apply to --schedule warmup-cosine" in capsys.readouterr().err
    assert run_cli(*base, "--schedule", "warmup-cosine", "--lr", "1e-3", "--lr-min", "0.01") == 2
    assert "`lr_min` must be in [0, lr]" in capsys.readouterr().err
    assert not (tmp_path / "cli").exists()


def test_a_run_from_before_the_schedule_options_still_resumes(ds_path, tmp_path):
    """A checkpoint whose config has no schedule / init fields (and no scheduler field) resumes as a protocol
    run, to the same weights as an uncut one."""
    a = TrainConfig(str(ds_path), str(tmp_path / "a"), model="cslstm", **TINY)
    b = TrainConfig(str(ds_path), str(tmp_path / "b"), model="cslstm", **TINY)
    train(a)
    train(b, stop_after_steps=2)
    ck = load_checkpoint(tmp_path / "b" / "last.pt")
    old = {k: v for k, v in ck.items() if k not in ("scheduler", "initialised_from")}
    old["config"] = {k: v for k, v in ck["config"].items() if k not in ("schedule", "warmup_steps", "lr_min", "init")}
    save_atomic(old, tmp_path / "b" / "last.pt")
    train(b, resume=True)
    tensors_equal(
        load_checkpoint(tmp_path / "a" / "last.pt")["state_dict"],
        load_checkpoint(tmp_path / "b" / "last.pt")["state_dict"],
        "weights",
    )


def test_warmup_cosine_refuses_a_resume_over_another_number_of_steps(ds_path, tmp_path):
    cfg = TrainConfig(
        str(ds_path), str(tmp_path / "run"), model="cslstm", schedule="warmup-cosine", warmup_steps=2, **TINY
    )
    train(cfg, stop_after_steps=2)
    ck = load_checkpoint(tmp_path / "run" / "last.pt")
    save_atomic({**ck, "scheduler": {**ck["scheduler"], "total_steps": 12}}, tmp_path / "run" / "last.pt")
    with pytest.raises(RunError, match="schedule spans 12 steps, this run 6"):
        train(cfg, resume=True)
    save_atomic({**ck, "scheduler": {"total_steps": "x"}}, tmp_path / "run" / "last.pt")
    with pytest.raises(RunError, match="field 'scheduler.total_steps' must be an integer"):
        train(cfg, resume=True)
