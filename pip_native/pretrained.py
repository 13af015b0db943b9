"""Pretrained weights: small files exported from training checkpoints, some shipped inside the package.

A weights file (``pip-native export``, :func:`export_weights`) is a ``safetensors`` file: the model's state dict
(float16 by default: about half a float32 checkpoint's weights; integer buffers such as BatchNorm's
``num_batches_tracked`` as they were) and, as JSON in its header, the model's name and constructor arguments, the
training configuration, the hash of the dataset manifest it was trained on (and the dataset directory's name: no
machine paths), the training's epoch / step / validation history, whatever ``extra`` the exporter added
(evaluation metrics, a description of the data), the protocol spec (:mod:`pip_native.spec`; a file without one,
like the shipped weights, has the default spec), and the SHA-256 of the tensors, verified on every load (with one
of the metadata itself). Reading it runs no code; no optimiser or RNG state, so it cannot resume a run.

Shipped files live in :data:`WEIGHTS_DIR` (``pip_native/weights/<name>.safetensors``)::

    import pip_native
    model = pip_native.load_pretrained("pip")           # nn.Module in eval mode, float32, on the CPU
    pip_native.pretrained.available()                   # ["cslstm", "pip", ...]
    pip_native.pretrained.info("pip")["extra"]          # what the exporter recorded
    model = pip_native.pretrained.load_file("my.safetensors")  # an exported file (or a checkpoint) anywhere
"""

from __future__ import annotations

import os
import re
from pathlib import Path, PureWindowsPath

import numpy as np
import torch
from torch import nn

from .checkpoint import (
    WEIGHTS_FORMAT,
    WEIGHTS_VERSION,
    file_sha256,
    finite_or_none,
    load_checkpoint,
    load_weights,
    model_from_checkpoint,
    save_weights,
    spec_of,
)

#: where :func:`load` and :func:`available` look for shipped weights: ``<name>.safetensors`` in the package
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
SUFFIX = ".safetensors"
#: dtypes a weights file may store its floating-point tensors in
DTYPES = {"float16": torch.float16, "float32": torch.float32}
#: the training state kept in a weights file (the rest, log sums and the position in an epoch, is for resuming)
_STATE_KEYS = ("epoch", "global_step", "best_val", "history")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def _plain(value, where: str):
    """``value`` with NumPy arrays, tensors and scalars as lists and numbers, tuples as lists, paths as strings;
    refuses anything that JSON cannot hold (objects, functions, sets ...)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().tolist()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, dict):
        if not all(isinstance(k, (str, int)) for k in value):
            raise ValueError(f"{where}: keys must be strings or integers; got {sorted(map(repr, value))}")
        if len({str(k) for k in value}) < len(value):
            raise ValueError(f"{where}: keys must stay distinct as strings (JSON); got {sorted(map(repr, value))}")
        return {str(k): _plain(v, f"{where}[{k!r}]") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise ValueError(
        f"{where}: a weights file holds plain values only (numbers, strings, lists, dicts, tensors); "
        f"got {type(value).__name__}"
    )


def _no_paths(config):
    """``config`` with every absolute path (the dataset's, the run directory's) cut to its last component: a
    weights file records no machine paths."""
    if not isinstance(config, dict):
        return config
    return {
        k: Path(v).name if isinstance(v, str) and (os.path.isabs(v) or PureWindowsPath(v).is_absolute()) else v
        for k, v in config.items()
    }


def _dtype(dtype) -> torch.dtype:
    if isinstance(dtype, torch.dtype):
        if dtype not in DTYPES.values():
            raise ValueError(f"dtype must be one of {sorted(DTYPES)}; got {dtype}")
        return dtype
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}; got {dtype!r}")
    return DTYPES[dtype]


def export_weights(checkpoint_path, out_path, dtype="float16", extra: "dict | None" = None) -> dict:
    """Write the weights of a training checkpoint (``best.pt`` / ``last.pt`` of ``pip-native train``) to
    ``out_path`` (a safetensors file, written atomically), floating-point tensors in ``dtype`` ("float16" or
    "float32", or the torch dtype), with the metadata described in this module and ``extra`` (plain values:
    numbers, strings, lists, dicts). Returns what :func:`info` would say of the file."""
    dt = _dtype(dtype)
    ckpt = load_checkpoint(checkpoint_path)
    model_from_checkpoint(ckpt)  # the state dict fits the model it names, or this raises
    state = ckpt.get("state", {})
    tensors = {
        k: (v.detach().to(dt) if v.is_floating_point() else v.detach()).contiguous().clone()
        for k, v in ckpt["state_dict"].items()
    }
    for k, v in tensors.items():
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise ValueError(
                f"{checkpoint_path}: weight '{k}' does not fit in {str(dt).removeprefix('torch.')} "
                f"(values beyond its range); export with dtype float32"
            )
    meta = {
        "format": WEIGHTS_FORMAT,
        "version": WEIGHTS_VERSION,
        "model": ckpt["model"],
        "model_kwargs": _plain(ckpt.get("model_kwargs", {}), "model_kwargs"),
        "dtype": str(dt).removeprefix("torch."),
        "config": _no_paths(_plain(ckpt.get("config"), "config")),
        "manifest_sha256": ckpt.get("manifest_sha256"),
        "dataset": Path(ckpt["dataset"]).name if ckpt.get("dataset") else None,
        "state": _plain({k: state[k] for k in _STATE_KEYS if k in state}, "state"),
        "source": {"file": Path(checkpoint_path).name, "sha256": file_sha256(checkpoint_path)},
        "pip_native_version": _version(),
        "extra": _plain(dict(extra or {}), "extra"),
        "spec": spec_of(ckpt, str(checkpoint_path)).to_dict(),
    }
    meta = finite_or_none(meta)  # JSON has no inf / NaN: best_val is inf when no validation happened
    save_weights(meta, tensors, out_path)
    return _describe(load_weights(out_path), Path(out_path))  # what was written reads back, checksums and all


def _describe(payload: dict, path: Path) -> dict:
    sd = payload["state_dict"]
    return {
        **{k: v for k, v in payload.items() if k != "state_dict"},
        "path": str(path),
        "size_bytes": path.stat().st_size,
        "parameters": sum(v.numel() for v in sd.values() if v.is_floating_point()),
    }


def available() -> list:
    """Names of the weights shipped in :data:`WEIGHTS_DIR`, sorted."""
    if not WEIGHTS_DIR.is_dir():
        return []
    return sorted(p.stem for p in WEIGHTS_DIR.glob(f"*{SUFFIX}") if p.is_file() and not p.name.startswith("."))


def _path(name: str) -> Path:
    names = available()
    if not isinstance(name, str) or name not in names:
        have = ", ".join(names) if names else "none"
        hint = (
            " (a file? use pip_native.pretrained.load_file)"
            if isinstance(name, str) and (not _NAME.match(name) or name.endswith(SUFFIX))
            else ""
        )
        raise ValueError(
            f"no shipped weights named {name!r}{hint}; available: {have} (in {WEIGHTS_DIR}). "
            f"`pip-native train` and then `pip-native export --checkpoint RUN/best.pt --out FILE` "
            f"make a weights file: load it with pip_native.pretrained.load_file(FILE), or ship it "
            f"as {WEIGHTS_DIR / ('NAME' + SUFFIX)}"
        )
    return WEIGHTS_DIR / f"{name}{SUFFIX}"


def resolve(spec) -> Path:
    """The file of a model given as a path (a training checkpoint or an exported weights file) or as the name of
    shipped weights ("pip", "cslstm" ...; see :func:`available`): what every command's model argument takes.
    A path that exists, or that ends in .pt or .safetensors, is taken as a path; ValueError for a string that is
    neither a file nor a shipped name."""
    path = Path(spec)
    if path.suffix in (".pt", SUFFIX) or path.exists():
        return path
    if str(spec) in available():
        return _path(str(spec))
    raise ValueError(
        f"{spec} is neither a file nor the name of shipped weights (shipped: {', '.join(available()) or 'none'})"
    )


def info(name: str) -> dict:
    """Everything a shipped weights file holds but its state dict, plus ``name``, ``path``, ``size_bytes`` and
    ``parameters`` (the number of floating-point values in the state dict)."""
    path = _path(name)
    return {"name": name, **_describe(load_weights(path), path)}


def load_file(path, device="cpu", dtype: "torch.dtype | str" = torch.float32) -> nn.Module:
    """The model of an exported weights file, or of a training checkpoint, anywhere: in eval mode, on
    ``device``, its floating-point parameters and buffers in ``dtype`` (a torch dtype or its name). Raises
    FileNotFoundError, or ValueError for a truncated or foreign file."""
    if isinstance(dtype, str):
        dtype = getattr(torch, dtype, None) if not dtype.startswith("_") else None
    if not isinstance(dtype, torch.dtype):
        raise ValueError("dtype must be a floating-point torch dtype (torch.float32, torch.float64 ...) or its name")
    return model_from_checkpoint(path, dtype=dtype).to(device)


def load(name: str = "pip", device="cpu", dtype: "torch.dtype | str" = torch.float32) -> nn.Module:
    """The shipped pretrained model ``name`` (see :func:`available`), in eval mode, on ``device``, in ``dtype``
    (float32 by default, whatever the file stores). Raises ValueError, listing what is shipped, for an unknown
    name."""
    return load_file(_path(name), device=device, dtype=dtype)


def _version() -> str:
    from . import __version__

    return __version__


__all__ = ["WEIGHTS_DIR", "DTYPES", "export_weights", "available", "info", "load", "load_file", "resolve"]
