"""Hostile and broken files (issue 12, classes 1 and 2): a crafted pickle fed to every entry point that reads a
checkpoint or weights file runs no code (its marker file is never created) and is a clear error naming the file;
weights files carry checksums, so a flipped byte, a truncated file, a malformed header, NaN / inf weights and
tensors that do not fit the model are refused; malformed checkpoints are a ValueError naming the field; and the
shipped weights load with the new reader, bit for bit what was recorded when they were converted."""

from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import random
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pip_native import cli, pretrained
from pip_native.checkpoint import (
    FORMAT,
    WEIGHTS_FORMAT,
    load_checkpoint,
    load_model_file,
    load_weights,
    model_from_checkpoint,
    save_atomic,
    save_weights,
    tensors_sha256,
)
from pip_native.models import build_model
from pip_native.training import RunError, TrainConfig, _rng_state, _set_rng_state, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: tensors_sha256 of the shipped weights, computed from the torch files (version 1) they were converted from
SHIPPED = {
    "cslstm": "661ca43a26586d8dbf990887f4053985e227715ed7e069cf8a09022abb430545",
    "cv": "8daedfb966b8a4ccf96cf542c8afbb230a72d376552dcfc13ad339b6b4f0acb3",
    "pip": "3705379ea60a01dea38f523042746dcf3f73afc9d9bb94b37d5f3c3723c211b1",
    "pip-nofusion": "c5352409218986ddbe30e75e780536218084ba6076cfcb61a4a51611b021c3a2",
    "pip-noplan": "ce9874ff669657ce429903d9745a353013eea270f17671e15c45361566f486c0",
}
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


class OpensAFile:
    """Unpickled, it creates (opens for writing) the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


class RunsAShell:
    """Unpickled, it runs ``touch marker`` in a shell."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch '{self.marker}'",))


class Custom:
    """A class of this module: the full unpickler would import and build it."""

    def __init__(self):
        self.value = 1


def _checkpoint_around(payload) -> dict:
    """A checkpoint dict that looks complete, with ``payload`` inside it."""
    model = build_model("cslstm")
    return {
        "format": FORMAT,
        "version": 2,
        "model": "cslstm",
        "model_kwargs": {},
        "state_dict": model.state_dict(),
        "config": {"model": "cslstm"},
        "manifest_sha256": "0" * 64,
        "state": {"epoch": 0},
        "rng": payload,
    }


@pytest.fixture
def hostile(tmp_path):
    """{kind: (path, marker)}: a torch.save'd checkpoint whose RNG state opens a file, one that runs a shell
    command, a plain pickle doing the same, and a torch file with a class of this module. The markers must never
    appear; the first is checked to be a real attack (the full unpickler does create its marker)."""
    d = tmp_path / "hostile"
    d.mkdir()
    files = {}
    m = d / "opened.marker"
    torch.save(_checkpoint_around(OpensAFile(m)), d / "open.pt")
    files["torch-open"] = (d / "open.pt", m)
    m = d / "shell.marker"
    torch.save(_checkpoint_around(RunsAShell(m)), d / "shell.pt")
    files["torch-shell"] = (d / "shell.pt", m)
    m = d / "pickle.marker"
    with open(d / "plain.pkl", "wb") as f:
        pickle.dump(_checkpoint_around(OpensAFile(m)), f)
    files["plain-pickle"] = (d / "plain.pkl", m)
    torch.save(_checkpoint_around(Custom()), d / "custom.pt")
    files["custom-class"] = (d / "custom.pt", d / "no.marker")
    return files


def test_the_hostile_files_are_real_attacks(tmp_path):
    """The full unpickler (what the old fallback did) runs the payload: the tests below can fail."""
    m = tmp_path / "proof.marker"
    torch.save(_checkpoint_around(OpensAFile(m)), tmp_path / "open.pt")
    torch.load(tmp_path / "open.pt", weights_only=False)
    assert m.exists()
    m2 = tmp_path / "proof2.marker"
    with open(tmp_path / "p.pkl", "wb") as f:
        pickle.dump(RunsAShell(m2), f)
    with open(tmp_path / "p.pkl", "rb") as f:
        pickle.load(f)
    assert m2.exists()


def _refused(exc, path):
    msg = str(exc)
    assert str(path) in msg, msg
    assert "\n" not in msg, msg
    return msg


@pytest.mark.parametrize(
    "reader",
    [
        load_checkpoint,
        load_model_file,
        load_weights,
        model_from_checkpoint,
        pretrained.load_file,
        lambda p: load_checkpoint(p, resumable=True),
    ],
    ids=[
        "load_checkpoint",
        "load_model_file",
        "load_weights",
        "model_from_checkpoint",
        "pretrained.load_file",
        "load_checkpoint-resumable",
    ],
)
def test_api_readers_run_no_code(hostile, reader):
    for kind, (path, marker) in hostile.items():
        with pytest.raises(ValueError) as exc:
            reader(path)
        msg = _refused(exc.value, path)
        if kind == "plain-pickle":
            assert "neither a safetensors file nor a torch zip file" in msg
        else:
            assert "holds objects other than tensors and plain values" in msg and "could run code" in msg, msg
        assert not marker.exists(), kind
    # the message names what was refused
    for kind, word in (("torch-open", "open"), ("torch-shell", "system"), ("custom-class", "Custom")):
        with pytest.raises(ValueError, match=word):
            reader(hostile[kind][0])


def _cli_refuses(capsys, argv, path):
    assert cli.main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err, err
    return err


def test_cli_entry_points_run_no_code(hostile, ds_path, tmp_path, capsys):
    for kind, (path, marker) in hostile.items():
        _cli_refuses(capsys, ["evaluate", "--data", ds_path, "--checkpoint", path, "--no-progress"], path)
        _cli_refuses(capsys, ["plan", "--data", ds_path, "--model", path, "--out", tmp_path / "plans"], path)
        _cli_refuses(capsys, ["export", "--checkpoint", path, "--out", tmp_path / "w.safetensors"], path)
        run = tmp_path / f"run-{kind}"
        run.mkdir()
        shutil.copy(path, run / "last.pt")
        _cli_refuses(capsys, ["train", "--out", run, "--resume", "--no-progress"], run / "last.pt")
        _cli_refuses(capsys, ["train", "--data", ds_path, "--out", tmp_path / "ft", "--init", path], path)
        assert not marker.exists(), kind
    assert not (tmp_path / "w.safetensors").exists() and not (tmp_path / "plans").exists()
    assert not (tmp_path / "ft").exists()


def test_closed_loop_runs_no_code(hostile, tmp_path, capsys):
    pytest.importorskip("libsumo", reason="closed-loop needs the [sim] extra (libsumo)")
    for kind, (path, marker) in hostile.items():
        err = _cli_refuses(
            capsys,
            [
                "closed-loop",
                "--models",
                "pip",
                "--checkpoint",
                f"pip={path}",
                "--episodes",
                1,
                "--quick",
                "--no-progress",
                "--out",
                tmp_path / "loop",
            ],
            path,
        )
        assert "--checkpoint pip=" in err
        assert not marker.exists(), kind
    assert not (tmp_path / "loop").exists()  # refused before any simulation


def test_train_resume_api_runs_no_code(hostile, ds_path, tmp_path):
    path, marker = hostile["torch-open"]
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(path, run / "last.pt")
    with pytest.raises(RunError, match="holds objects other than tensors"):
        train(TrainConfig(str(ds_path), str(run), model="cslstm", **TINY), resume=True)
    assert not marker.exists()
    with pytest.raises(RunError, match="holds objects other than tensors"):  # nor does fine-tuning from it
        train(TrainConfig(str(ds_path), str(tmp_path / "ft"), model="cslstm", init=str(path), **TINY))
    assert not marker.exists() and not (tmp_path / "ft").exists()


def test_a_subprocess_refuses_in_one_line(hostile, ds_path, tmp_path):
    path, marker = hostile["torch-shell"]
    p = subprocess.run(
        [
            sys.executable,
            "-P",
            "-m",
            "pip_native",
            "evaluate",
            "--data",
            str(ds_path),
            "--checkpoint",
            str(path),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert p.returncode == 2, p.stderr[-2000:]
    assert len(p.stderr.strip().splitlines()) == 1 and str(path) in p.stderr and "could run code" in p.stderr
    assert not marker.exists()


# ------------------------------------------------------------------------------------------------ integrity


@pytest.fixture
def weights(tmp_path):
    """Copies of two shipped weights files: cv (one float32 tensor) and cslstm (float16)."""
    out = {}
    for name in ("cv", "cslstm"):
        out[name] = tmp_path / f"{name}.safetensors"
        shutil.copy(pretrained.WEIGHTS_DIR / f"{name}.safetensors", out[name])
    return out


def _header_len(data: bytes) -> int:
    return struct.unpack("<Q", data[:8])[0]


def _raw(header: dict, data: bytes = b"") -> bytes:
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + data


def test_every_flipped_bit_is_refused(weights, tmp_path):
    """Every byte of the cv file, one at a time, with its lowest bit flipped: a clear ValueError each time."""
    data = weights["cv"].read_bytes()
    bad = tmp_path / "flip.safetensors"
    messages = set()
    for i in range(len(data)):
        bad.write_bytes(data[:i] + bytes([data[i] ^ 1]) + data[i + 1 :])
        with pytest.raises(ValueError) as exc:
            load_weights(bad)
        messages.add(_refused(exc.value, bad).replace(str(bad), "")[:40])
    assert len(messages) > 3, messages  # different corruptions, different reasons


def test_flipped_bytes_in_the_tensors_and_the_metadata(weights, tmp_path):
    data = weights["cslstm"].read_bytes()
    n = _header_len(data)
    bad = tmp_path / "bad.safetensors"
    rng = np.random.default_rng(0)
    for i in rng.integers(8 + n, len(data), 20):  # tensor data
        bad.write_bytes(data[:i] + bytes([data[i] ^ (1 << int(rng.integers(8)))]) + data[i + 1 :])
        with pytest.raises(ValueError, match="checksum of its tensors does not match"):
            pretrained.load_file(bad)
    # a digit of the metadata (the epoch count in the history), inside the JSON string of the header
    at = data.index(b'\\"global_step\\": ') + len(b'\\"global_step\\": ')
    digit = data[at : at + 1]
    assert digit.isdigit()
    bad.write_bytes(data[:at] + (b"1" if digit != b"1" else b"2") + data[at + 1 :])
    with pytest.raises(ValueError, match="checksum of its metadata does not match"):
        load_weights(bad)


def test_truncated_files_are_refused(weights, tmp_path):
    data = weights["cslstm"].read_bytes()
    n = _header_len(data)
    cut = tmp_path / "cut.safetensors"
    for size in (1, 7, 8, 9, 8 + n // 2, 8 + n, 8 + n + 1, (8 + n + len(data)) // 2, len(data) - 1):
        cut.write_bytes(data[:size])
        for read in (load_weights, load_model_file, pretrained.load_file):
            with pytest.raises(ValueError) as exc:
                read(cut)
            _refused(exc.value, cut)
    cut.write_bytes(b"")
    with pytest.raises(ValueError, match="the file is empty"):
        pretrained.load_file(cut)


def test_a_huge_declared_header_is_refused_before_reading(weights, tmp_path):
    data = weights["cv"].read_bytes()
    bad = tmp_path / "huge.safetensors"
    for n in (2**63 - 1, 2**40, len(data) - 7, 100_000_008):
        bad.write_bytes(struct.pack("<Q", n) + data[8:])
        with pytest.raises(ValueError, match=f"its header declares {n:,} bytes"):
            load_weights(bad)


def _rewrite(src: Path, dst: Path, edit) -> None:
    """``src``'s weights written to ``dst`` after ``edit(meta, state_dict)`` (checksums recomputed)."""
    w = load_weights(src)
    sd = w.pop("state_dict")
    w.pop("tensors_sha256")
    edit(w, sd)
    save_weights(w, sd, dst)


def test_nan_and_inf_weights_are_refused(weights, tmp_path, ds_path, capsys):
    for value, word in ((math.nan, "NaN"), (math.inf, "inf"), (-math.inf, "inf")):
        bad = tmp_path / f"{word}.safetensors"
        _rewrite(weights["cslstm"], bad, lambda m, sd: sd["encoder.embed.weight"].view(-1).__setitem__(3, value))
        for read in (load_weights, pretrained.load_file, model_from_checkpoint):
            with pytest.raises(
                ValueError,
                match=rf"weight 'encoder.embed.weight' holds 1 non-finite value\(s\) "
                rf"\({word}\)",
            ):
                read(bad)
    # evaluate refuses it (it printed a table of nan and exited 0)
    _cli_refuses(capsys, ["evaluate", "--data", ds_path, "--checkpoint", bad, "--no-cv", "--no-progress"], bad)
    # the same in a training checkpoint
    model = build_model("cslstm")
    sd = model.state_dict()
    sd["encoder.embed.weight"].view(-1)[0] = math.nan
    save_atomic({"format": FORMAT, "version": 2, "model": "cslstm", "state_dict": sd}, tmp_path / "nan.pt")
    for read in (load_checkpoint, model_from_checkpoint, pretrained.load_file):
        with pytest.raises(ValueError, match="non-finite value"):
            read(tmp_path / "nan.pt")


def test_tensors_that_do_not_fit_the_model_are_refused(weights, tmp_path):
    bad = tmp_path / "bad.safetensors"
    key = "encoder.embed.weight"
    _rewrite(weights["cslstm"], bad, lambda m, sd: sd.__setitem__(key, torch.zeros(33, 2, dtype=torch.float16)))
    load_weights(bad)  # a sound file ...
    with pytest.raises(
        ValueError,
        match=r"tensor 'encoder.embed.weight' has shape \[33, 2\]; the model expects "
        r"\[32, 2\]",
    ):
        pretrained.load_file(bad)  # ... for another model
    _rewrite(weights["cslstm"], bad, lambda m, sd: sd.pop(key))
    with pytest.raises(ValueError, match=r"do not fit the model it names: missing 'encoder.embed.weight'"):
        pretrained.load_file(bad)
    _rewrite(weights["cslstm"], bad, lambda m, sd: sd.__setitem__("extra.weight", torch.zeros(2)))
    with pytest.raises(ValueError, match=r"unexpected 'extra.weight'"):
        pretrained.load_file(bad)
    _rewrite(weights["cslstm"], bad, lambda m, sd: m.__setitem__("model", "pip"))
    with pytest.raises(ValueError, match="do not fit the model it names"):
        pretrained.load_file(bad)
    # other constructor arguments: another set of tensors (no maneuver heads)
    _rewrite(weights["cslstm"], bad, lambda m, sd: m.__setitem__("model_kwargs", {"maneuvers": False}))
    with pytest.raises(ValueError, match="do not fit the model it names: unexpected"):
        pretrained.load_file(bad)
    _rewrite(weights["cslstm"], bad, lambda m, sd: m.__setitem__("model_kwargs", {"no_such_argument": 1}))
    with pytest.raises(ValueError, match="cannot build its model 'cslstm'"):
        pretrained.load_file(bad)
    # and in a checkpoint
    sd = build_model("cslstm").state_dict()
    sd[key] = torch.zeros(3)
    save_atomic({"format": FORMAT, "version": 2, "model": "cslstm", "state_dict": sd}, tmp_path / "shape.pt")
    with pytest.raises(ValueError, match=r"tensor 'encoder.embed.weight' has shape \[3\]"):
        model_from_checkpoint(tmp_path / "shape.pt")


CORRUPT = r"not a readable pip_native weights file \(truncated or corrupt\)"


def test_malformed_headers_are_refused(weights, tmp_path):
    good = load_weights(weights["cv"])
    sigma = good["state_dict"]["sigma"]
    blob = sigma.numpy().tobytes()
    entry = {"sigma": {"dtype": "F32", "shape": [25, 2], "data_offsets": [0, len(blob)]}}
    bad = tmp_path / "bad.safetensors"

    def meta_of(text, digest=None):
        return {
            "format": WEIGHTS_FORMAT,
            "metadata": text,
            "metadata_sha256": digest or hashlib.sha256(text.encode()).hexdigest(),
        }

    base = {k: v for k, v in good.items() if k != "state_dict"}
    sigma_entry = entry["sigma"]
    cases = [
        ({"__metadata__": meta_of("{not json"), **entry}, "its metadata is not valid JSON"),
        ({"__metadata__": meta_of("[1, 2]"), **entry}, "its metadata is not a JSON object"),
        ({"__metadata__": meta_of(json.dumps({**base, "model": None})), **entry}, "field 'model' must be str"),
        (
            {"__metadata__": meta_of(json.dumps({k: v for k, v in base.items() if k != "model"})), **entry},
            "incomplete pip_native weights file: its metadata has no model",
        ),
        (
            {"__metadata__": meta_of(json.dumps({**base, "model_kwargs": []})), **entry},
            "field 'model_kwargs' must be dict",
        ),
        ({"__metadata__": meta_of(json.dumps({**base, "version": "2"})), **entry}, "field 'version' must be int"),
        ({"__metadata__": meta_of(json.dumps({**base, "version": True})), **entry}, "field 'version' must be int"),
        ({"__metadata__": meta_of(json.dumps({**base, "state": 3})), **entry}, "field 'state' must be dict"),
        (
            {"__metadata__": meta_of(json.dumps({**base, "tensors_sha256": 5})), **entry},
            "field 'tensors_sha256' must be str",
        ),
        (
            {"__metadata__": meta_of(json.dumps({**base, "version": 3})), **entry},
            "weights file version 3; this pip_native reads up to 2",
        ),
        (
            {"__metadata__": meta_of(json.dumps({**base, "format": "other"})), **entry},
            "its metadata's format is 'other'",
        ),
        ({"__metadata__": meta_of("{}", "0" * 64), **entry}, "checksum of its metadata does not match"),
        ({"__metadata__": {"format": WEIGHTS_FORMAT}, **entry}, "no 'metadata' or 'metadata_sha256' string"),
        ({"__metadata__": {"format": WEIGHTS_FORMAT, "metadata": 5, "metadata_sha256": 6}, **entry}, CORRUPT),
        ({"__metadata__": ["x"], **entry}, CORRUPT),
        (entry, "not a pip_native weights file"),
        ({"__metadata__": meta_of(json.dumps(base)), "sigma": {**sigma_entry, "dtype": "F64"}}, CORRUPT),
        ({"__metadata__": meta_of(json.dumps(base)), "sigma": {**sigma_entry, "shape": [2**62, 2**62]}}, CORRUPT),
        ({"__metadata__": meta_of(json.dumps(base)), "sigma": {**sigma_entry, "data_offsets": [0, 2**60]}}, CORRUPT),
        ({"__metadata__": meta_of(json.dumps(base)), "sigma": "x"}, CORRUPT),
        ([1, 2, 3], "neither a safetensors file nor a torch zip file"),
        ("text", "neither a safetensors file nor a torch zip file"),
    ]
    for header, match in cases:
        bad.write_bytes(_raw(header, blob))
        for read in (load_weights, pretrained.load_file):
            with pytest.raises(ValueError, match=match) as exc:
                read(bad)
            _refused(exc.value, bad)
    # deeply nested JSON in the metadata string: an error, not a RecursionError
    bad.write_bytes(_raw({"__metadata__": meta_of("[" * 100_000 + "]" * 100_000), **entry}, blob))
    with pytest.raises(ValueError, match="not valid JSON"):
        load_weights(bad)
    # the good file, rebuilt by hand, loads: the cases above differ from it in one thing each
    bad.write_bytes(_raw({"__metadata__": meta_of(json.dumps(base)), **entry}, blob))
    assert torch.equal(load_weights(bad)["state_dict"]["sigma"], sigma)


@pytest.mark.parametrize(
    "obj, match",
    [
        ([1, 2], "no 'pip_native-checkpoint'.* marker"),
        ({"format": FORMAT, "version": "2", "model": "cslstm", "state_dict": {}}, "field 'version' must be int"),
        ({"format": FORMAT, "version": 2, "state_dict": {}}, "incomplete pip_native checkpoint: it has no model"),
        ({"format": FORMAT, "version": 2, "model": "cslstm"}, "it has no state_dict"),
        ({"format": FORMAT, "version": 2, "model": 5, "state_dict": {}}, "field 'model' must be str"),
        ({"format": FORMAT, "version": 2, "model": "cslstm", "state_dict": [1]}, "field 'state_dict' must map names"),
        ({"format": FORMAT, "version": 2, "model": "cslstm", "state_dict": {"a": 1}}, "field 'state_dict' must map"),
        (
            {"format": FORMAT, "version": 2, "model": "cslstm", "state_dict": {}, "model_kwargs": "x"},
            "field 'model_kwargs' must be dict",
        ),
        (
            {"format": FORMAT, "version": 2, "model": "cslstm", "state_dict": {}, "config": [1]},
            "field 'config' must be dict or null",
        ),
        ({"format": FORMAT, "version": 2, "model": "cslstm", "state_dict": {}, "state": None}, "field 'state' must be"),
        ({"format": FORMAT, "version": 9, "model": "cslstm", "state_dict": {}}, "checkpoint version 9"),
    ],
)
def test_malformed_checkpoints_are_a_value_error_naming_the_field(tmp_path, obj, match):
    path = tmp_path / "bad.pt"
    torch.save(obj, path)
    for read in (load_checkpoint, load_model_file, model_from_checkpoint, pretrained.load_file):
        with pytest.raises(ValueError, match=match) as exc:
            read(path)
        _refused(exc.value, path)
    if isinstance(obj, dict) and "format" in obj:
        with pytest.raises(ValueError, match="not a pip_native checkpoint|must|incomplete|version"):
            model_from_checkpoint(obj)


@pytest.fixture(scope="module")
def stopped_run(ds_path, tmp_path_factory):
    """A cslstm run stopped after one step: (its config, its last.pt read back)."""
    cfg = TrainConfig(str(ds_path), str(tmp_path_factory.mktemp("hostile-run") / "run"), model="cslstm", **TINY)
    train(cfg, stop_after_steps=1)
    return cfg, load_checkpoint(Path(cfg.out) / "last.pt", resumable=True)


def _edit(d: dict, dotted: str, value):
    d = {**d}
    keys = dotted.split(".")
    node = d
    for k in keys[:-1]:
        node[k] = dict(node[k]) if isinstance(node[k], dict) else node[k]
        node = node[k]
    if value is KeyError:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return d


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("rng", KeyError, "cannot be resumed: field 'rng' must be dict; got nothing"),
        ("optimizer", [1], "field 'optimizer' must be dict; got list"),
        ("config", KeyError, "field 'config' must be dict"),
        ("manifest_sha256", None, "field 'manifest_sha256' must be str"),
        ("rng.torch", [1, 2], "field 'rng.torch' must be a 1-d uint8 tensor"),
        ("rng.numpy.keys", torch.zeros(10, dtype=torch.int64), "field 'rng.numpy.keys' must be an int64 tensor of 624"),
        ("rng.numpy.pos", "x", "field 'rng.numpy' must have integer 'pos'"),
        ("rng.python.state", [1] * 10, "field 'rng.python' must be a dict of random.getstate"),
        ("rng.python", KeyError, "field 'rng' must hold 'torch', 'numpy' and 'python'"),
        ("state.epoch", "one", "field 'state.epoch' must be an integer >= 0"),
        ("state.global_step", -1, "field 'state.global_step' must be an integer >= 0"),
        ("state.history", {"a": 1}, "field 'state.history' must be a list of dicts"),
        ("optimizer.param_groups", [], "field 'optimizer' is not the Adam state of this model"),
        (
            "optimizer.state",
            {0: {"exp_avg": torch.zeros(3, 3)}},
            r"field 'optimizer.state\[0\].exp_avg' must be a tensor",
        ),
        ("optimizer.state", {10**6: {}}, "field 'optimizer.state' has an entry 1000000 for no parameter"),
    ],
)
def test_a_malformed_resume_checkpoint_names_the_field(stopped_run, tmp_path, capsys, field, value, match):
    cfg, ckpt = stopped_run
    run = tmp_path / "run"
    run.mkdir()
    save_atomic(_edit(ckpt, field, value), run / "last.pt")
    with pytest.raises(RunError, match=match) as exc:
        train(TrainConfig(cfg.data, str(run), model="cslstm", **TINY), resume=True)
    assert str(run / "last.pt") in str(exc.value)
    assert sorted(p.name for p in run.iterdir()) == ["last.pt"]  # refused before anything was written
    if field in ("rng", "optimizer", "config", "manifest_sha256"):
        _cli_refuses(capsys, ["train", "--out", run, "--resume", "--no-progress"], run / "last.pt")


def test_a_wrong_shape_in_a_resume_checkpoint_is_refused(stopped_run, tmp_path):
    cfg, ckpt = stopped_run
    run = tmp_path / "run"
    run.mkdir()
    sd = dict(ckpt["state_dict"])
    sd["encoder.embed.weight"] = torch.zeros(4, 4)
    save_atomic({**ckpt, "state_dict": sd}, run / "last.pt")
    with pytest.raises(RunError, match=r"tensor 'encoder.embed.weight' has shape \[4, 4\]; the model expects"):
        train(TrainConfig(cfg.data, str(run), model="cslstm", **TINY), resume=True)


def test_the_rng_states_survive_a_weights_only_round_trip(tmp_path):
    torch.manual_seed(3)
    np.random.seed(3)
    random.seed(3)
    np.random.randn(3)  # leaves a cached Gaussian
    random.gauss(0, 1)  # and gauss_next
    state = _rng_state()
    torch.save(state, tmp_path / "rng.pt")
    ahead = (torch.rand(5), np.random.randn(5), [random.gauss(0, 1) for _ in range(3)], random.random())
    _set_rng_state(torch.load(tmp_path / "rng.pt", weights_only=True))
    again = (torch.rand(5), np.random.randn(5), [random.gauss(0, 1) for _ in range(3)], random.random())
    assert torch.equal(ahead[0], again[0]) and np.array_equal(ahead[1], again[1])
    assert ahead[2] == again[2] and ahead[3] == again[3]


# ------------------------------------------------------------------------------------------------ shipped


def test_the_shipped_weights_are_what_was_converted():
    assert pretrained.available() == sorted(SHIPPED)
    assert not list(pretrained.WEIGHTS_DIR.glob("*.pt"))
    for name, digest in SHIPPED.items():
        w = load_weights(pretrained.WEIGHTS_DIR / f"{name}.safetensors")  # verifies the recorded checksum
        assert w["tensors_sha256"] == digest == tensors_sha256(w["state_dict"]), name
        assert w["dtype"] == ("float32" if name == "cv" else "float16"), name
        floats = [v.dtype for v in w["state_dict"].values() if v.is_floating_point()]
        assert set(floats) == {torch.float32 if name == "cv" else torch.float16}, name
        text = json.dumps({k: v for k, v in w.items() if k != "state_dict"})
        assert "/work/" not in text and "/home/" not in text, name  # no machine paths
        model = pretrained.load(name)
        assert not model.training
    assert pretrained.info("cv")["config"]["calibrated_on"] == "train"
    assert (
        pretrained.load("cv").sigma[-1].tolist()
        == load_weights(pretrained.WEIGHTS_DIR / "cv.safetensors")["state_dict"]["sigma"][-1].tolist()
    )


def test_evaluate_on_the_shipped_weights_gives_finite_numbers(ds_path, tmp_path, capsys):
    out = tmp_path / "eval.json"
    assert (
        cli.main(
            [
                "evaluate",
                "--data",
                str(ds_path),
                "--checkpoint",
                str(pretrained.WEIGHTS_DIR / "pip.safetensors"),
                str(pretrained.WEIGHTS_DIR / "cv.safetensors"),
                "--no-cv",
                "--split",
                "val",
                "--max-batches",
                "1",
                "--batch-size",
                "32",
                "--no-progress",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    capsys.readouterr()
    d = json.loads(out.read_text())
    assert len(d["metrics"]) == 2
    for name, m in d["metrics"].items():
        assert np.isfinite(m["rmse"]).all() and np.isfinite(m["nll"]).all(), name
