"""Checkpoints: written atomically, holding the model's name and constructor arguments, its weights, the
optimiser, the full training configuration and state, and the hash of the dataset manifest it was trained on.

Exported weights (:func:`pip_native.pretrained.export_weights`, ``pip-native export``) are the small, plain
twin of a checkpoint: the same model name, constructor arguments and state dict (often in float16), the training
configuration and dataset hash, no optimiser or RNG state. :func:`model_from_checkpoint` builds a model from
either."""

from __future__ import annotations

import hashlib
import io
import os
import pickle
from pathlib import Path

import torch
from torch import nn

from .models import build_model

FORMAT = "pip_native-checkpoint"
VERSION = 1
#: marker and version of exported weights files (see :mod:`pip_native.pretrained`)
WEIGHTS_FORMAT = "pip_native-weights"
WEIGHTS_VERSION = 1
#: what each marker is called in messages, and the newest version this pip_native reads
_KINDS = {FORMAT: ("checkpoint", VERSION), WEIGHTS_FORMAT: ("weights file", WEIGHTS_VERSION)}


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_atomic(obj: dict, path) -> None:
    """torch.save into a temporary file beside ``path``, then rename: a reader never sees half a file."""
    from ._atomic import ensure_dir, write_bytes
    path = Path(path)
    ensure_dir(path.parent, f"the directory of {path.name}")
    buf = io.BytesIO()
    torch.save(obj, buf)
    write_bytes(path, buf.getbuffer(), what=path.name)


def _first_sentence(exc: Exception) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text.split(". ")[0].rstrip(".")


def _read(path, map_location, formats: tuple) -> dict:
    """The dict stored in ``path``, checked to carry one of ``formats``' markers at a version this pip_native reads.

    Weights files hold tensors and plain values only and are read with ``weights_only=True``; a training
    checkpoint also holds RNG states (NumPy arrays, Python tuples) and is read in full: at once where only a
    checkpoint will do, after the restricted reading refused the file where either will."""
    path = Path(path)
    what = "pip_native " + " or ".join(_KINDS[f][0] for f in formats)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path} does not exist")

    def unreadable(exc):
        return ValueError(f"{path} is not a readable {what} (truncated, or not written by pip_native): "
                          f"{_first_sentence(exc)}")

    refused = None
    if WEIGHTS_FORMAT in formats:
        try:
            obj = torch.load(path, map_location=map_location, weights_only=True)
        except pickle.UnpicklingError as exc:   # not a torch file, or objects beyond tensors and plain values
            refused = exc
        except Exception as exc:                # truncated or foreign
            raise unreadable(exc) from None
        if refused is not None and FORMAT not in formats:
            raise ValueError(f"{path} is not a readable {what}: it is not a torch file, or it holds objects beyond "
                             f"tensors and plain values (a training checkpoint? `pip-native export` makes a weights "
                             f"file of it): {_first_sentence(refused)}")
    if FORMAT in formats and (refused is not None or WEIGHTS_FORMAT not in formats):
        try:
            obj = torch.load(path, map_location=map_location, weights_only=False)
        except Exception as exc:
            raise unreadable(exc) from None
    fmt = obj.get("format") if isinstance(obj, dict) else None
    if fmt not in formats:
        if fmt in _KINDS:
            raise ValueError(f"{path} is a pip_native {_KINDS[fmt][0]}, not a {what}"
                             + (" (written by `pip-native export`: no optimiser state)"
                                if fmt == WEIGHTS_FORMAT else " (`pip-native export` makes a weights file of it)"))
        markers = " or ".join(f"'{f}'" for f in formats)
        raise ValueError(f"{path} is not a {what} (no {markers} marker)")
    kind, newest = _KINDS[fmt]
    if obj.get("version", 0) > newest:
        raise ValueError(f"{path} has {kind} version {obj['version']}; this pip_native reads up to {newest}")
    missing = [k for k in ("model", "state_dict") if k not in obj]
    if missing:
        raise ValueError(f"{path} is an incomplete pip_native {kind}: it has no {' or '.join(missing)}")
    return obj


def load_checkpoint(path, map_location="cpu") -> dict:
    """A training checkpoint (``last.pt`` / ``best.pt`` of ``pip-native train``), optimiser and RNG states
    included. Raises FileNotFoundError, or ValueError for a truncated, foreign or exported file."""
    return _read(path, map_location, (FORMAT,))


def load_weights(path, map_location="cpu") -> dict:
    """An exported weights file (``pip-native export``), read with ``weights_only=True``."""
    return _read(path, map_location, (WEIGHTS_FORMAT,))


def load_model_file(path, map_location="cpu") -> dict:
    """Either a training checkpoint or an exported weights file: what :func:`model_from_checkpoint` needs
    (``model``, ``model_kwargs``, ``state_dict``) and the training metadata both carry (``config``,
    ``manifest_sha256``, ``dataset``, ``state``); ``format`` tells which it is."""
    return _read(path, map_location, (FORMAT, WEIGHTS_FORMAT))


def model_from_checkpoint(ckpt: "dict | str | os.PathLike", map_location="cpu",
                          dtype: torch.dtype = torch.float32) -> nn.Module:
    """The model of a checkpoint or an exported weights file (a path or a loaded dict), in eval mode, its
    floating-point parameters and buffers in ``dtype`` (float32 by default, whatever the file stores)."""
    if not isinstance(ckpt, dict):
        ckpt = load_model_file(ckpt, map_location)
    elif ckpt.get("format") not in _KINDS or "state_dict" not in ckpt or "model" not in ckpt:
        raise ValueError("not a pip_native checkpoint or weights dict (no marker, model or state_dict)")
    if not dtype.is_floating_point:
        raise ValueError(f"dtype must be a floating-point dtype; got {dtype}")
    model = build_model(ckpt["model"], **ckpt.get("model_kwargs", {})).to(dtype)
    state = {k: v.to(dtype) if v.is_floating_point() else v for k, v in ckpt["state_dict"].items()}
    model.load_state_dict(state)
    return model.eval()
