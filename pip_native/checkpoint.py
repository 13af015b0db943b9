"""Checkpoints: written atomically, holding the model's name and constructor arguments, its weights, the
optimiser, the full training configuration and state (RNG states as tensors and lists), the protocol spec
(:mod:`pip_native.spec`) and the hash of the dataset manifest it was trained on.

Exported weights (:func:`pip_native.pretrained.export_weights`, ``pip-native export``) are the small, plain
twin of a checkpoint: a ``safetensors`` file holding the state dict (often in float16), with the model name,
constructor arguments, training configuration, dataset hash and history as JSON in its header, and a SHA-256 of
the tensors; no optimiser or RNG state. :func:`model_from_checkpoint` builds a model from either.

Nothing a file holds can run code: a weights file is read by ``safetensors`` (tensors and a JSON header), a
checkpoint by ``torch.load(weights_only=True)`` (tensors and plain values), and which one a file is, is decided by
its first bytes. A file either reader refuses is a ValueError naming the file and saying why; there is no
fallback to a full unpickling."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import pickle
import re
import struct
from pathlib import Path

import torch
from torch import nn

from ._hash import file_sha256  # noqa: F401  (pip_native.checkpoint.file_sha256, as before)
from .models import build_model
from .spec import SPEC, Spec, spec_from_dict

FORMAT = "pip_native-checkpoint"
#: 2: RNG states as tensors and lists (readable with weights_only=True); 1 held NumPy / Python objects
VERSION = 2
#: marker and version of exported weights files (see :mod:`pip_native.pretrained`)
WEIGHTS_FORMAT = "pip_native-weights"
#: 2: a safetensors file with the metadata as JSON in its header; 1 (still read): a torch file of plain values
WEIGHTS_VERSION = 2
#: what each marker is called in messages, and the newest version this pip_native reads
_KINDS = {FORMAT: ("checkpoint", VERSION), WEIGHTS_FORMAT: ("weights file", WEIGHTS_VERSION)}
#: the longest safetensors header this reader accepts (the safetensors library's own limit is 100 MB)
MAX_HEADER_BYTES = 100_000_000
_ZIP_MAGIC = b"PK\x03\x04"
#: the fields of a weights file's metadata, and the types each may have (None: may be null)
_WEIGHTS_FIELDS = {
    "format": (str,),
    "version": (int,),
    "model": (str,),
    "model_kwargs": (dict,),
    "dtype": (str,),
    "tensors_sha256": (str,),
    "config": (dict, type(None)),
    "manifest_sha256": (str, type(None)),
    "dataset": (str, type(None)),
    "state": (dict,),
    "source": (dict, type(None)),
    "pip_native_version": (str, type(None)),
    "extra": (dict,),
    "spec": (dict,),
}
_WEIGHTS_REQUIRED = ("format", "version", "model", "model_kwargs", "dtype", "tensors_sha256")
#: the optional fields of a checkpoint and their types; "model" and "state_dict" are required
_CHECKPOINT_FIELDS = {
    "model_kwargs": (dict,),
    "config": (dict, type(None)),
    "manifest_sha256": (str, type(None)),
    "dataset": (str, type(None)),
    "state": (dict,),
    "optimizer": (dict,),
    "rng": (dict,),
    "dtype": (str,),
    "spec": (dict,),
    "scheduler": (dict,),
    "initialised_from": (dict, type(None)),
}
#: what ``--resume`` needs besides the model
RESUME_FIELDS = {"config": dict, "manifest_sha256": str, "optimizer": dict, "state": dict, "rng": dict}


def tensors_sha256(tensors: dict) -> str:
    """SHA-256 of a state dict in a canonical order: for each name (sorted), ``name:dtype:shape;`` and the
    tensor's bytes (little-endian, C order). What a weights file records and its reader verifies."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}:{str(t.dtype).removeprefix('torch.')}:{list(t.shape)};".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _write_atomic(data: bytes, path) -> None:
    """``data`` into a temporary file beside ``path``, fsynced, then renamed (:mod:`pip_native._atomic`): a reader
    never sees half a file, a failure (a full disk) is a clear OSError and leaves no temporary behind."""
    from ._atomic import ensure_dir, write_bytes

    path = Path(path)
    ensure_dir(path.parent, f"the directory of {path.name}")
    write_bytes(path, data, what=path.name)


def save_atomic(obj: dict, path) -> None:
    """torch.save into a temporary file beside ``path``, then rename: a reader never sees half a file."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    _write_atomic(buf.getvalue(), path)


def save_weights(meta: dict, state_dict: dict, path) -> None:
    """Write a weights file (atomically): ``state_dict``'s tensors as safetensors, ``meta`` (plain, JSON-able
    values, with ``format`` and ``version``) as JSON in the header with the tensors' SHA-256."""
    from safetensors.torch import save

    tensors = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}
    text = json.dumps({**meta, "tensors_sha256": tensors_sha256(tensors)}, allow_nan=False, sort_keys=True)
    header = {"format": WEIGHTS_FORMAT, "metadata": text, "metadata_sha256": hashlib.sha256(text.encode()).hexdigest()}
    _write_atomic(save(tensors, metadata=header), path)


def _first_sentence(exc: Exception) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text.split(". ")[0].rstrip(".")


def _kind_of(path: Path) -> str:
    """ "safetensors", "torch" (a zip file, as torch.save writes) or "empty"/"other", from the first bytes."""
    with open(path, "rb") as f:
        head = f.read(9)
    if not head:
        return "empty"
    if head[:4] == _ZIP_MAGIC:
        return "torch"
    if len(head) == 9 and head[8:9] == b"{":
        return "safetensors"
    return "other"


def _what(formats: tuple) -> str:
    return "pip_native " + " or ".join(_KINDS[f][0] for f in formats)


def _read_torch(path: Path, map_location, what: str):
    """``torch.load(weights_only=True)``: tensors and plain values only; a refusal names what was refused."""
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"(?:Unsupported global: |unsupported )GLOBAL (\S+)", str(exc))
        refused = f" ({found.group(1)})" if found else ""
        raise ValueError(
            f"{path} is not a {what}: it holds objects other than tensors and plain values{refused} "
            f"(refused: loading it could run code)"
        ) from None
    except Exception as exc:  # truncated or foreign zip
        raise ValueError(
            f"{path} is not a readable {what} (truncated, or not written by pip_native): {_first_sentence(exc)}"
        ) from None


def _header(path: Path, data: bytes, what: str) -> dict:
    """The JSON header of a safetensors file, its declared length checked against the file's size first."""
    (n,) = struct.unpack("<Q", data[:8])
    if n > len(data) - 8 or n > MAX_HEADER_BYTES:
        raise ValueError(
            f"{path} is not a readable {what} (truncated or corrupt): its header declares {n:,} bytes, "
            f"but the file holds {len(data) - 8:,} after the length (at most {MAX_HEADER_BYTES:,})"
        )
    try:
        header = json.loads(data[8 : 8 + n])
    except (ValueError, RecursionError) as exc:
        raise ValueError(
            f"{path} is not a readable {what} (corrupt): its safetensors header is not valid JSON: "
            f"{_first_sentence(exc)}"
        ) from None
    if not isinstance(header, dict):
        raise ValueError(f"{path} is not a readable {what} (corrupt): its safetensors header is not a JSON object")
    return header


def _check_fields(obj: dict, fields: dict, where: str) -> None:
    for key, types in fields.items():
        if key in obj and (not isinstance(obj[key], types) or (int in types and isinstance(obj[key], bool))):
            names = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            raise ValueError(f"{where}: field '{key}' must be {names}; got {type(obj[key]).__name__}")


def _read_safetensors(path: Path, map_location, what: str) -> dict:
    """A weights file: its tensors and metadata, the metadata's and the tensors' checksums verified."""
    from safetensors import SafetensorError
    from safetensors.torch import load

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    header = _header(path, data, what)
    try:
        tensors = load(data)
    except (SafetensorError, ValueError, RuntimeError, OverflowError) as exc:
        raise ValueError(f"{path} is not a readable {what} (truncated or corrupt): {_first_sentence(exc)}") from None
    head = header.get("__metadata__")
    if not isinstance(head, dict) or head.get("format") != WEIGHTS_FORMAT:
        raise ValueError(
            f"{path} is a safetensors file but not a pip_native weights file (no '{WEIGHTS_FORMAT}' "
            f"marker in its header's __metadata__)"
        )
    text, digest = head.get("metadata"), head.get("metadata_sha256")
    if not isinstance(text, str) or not isinstance(digest, str):
        raise ValueError(
            f"{path} is an incomplete pip_native weights file: its header has no 'metadata' or 'metadata_sha256' string"
        )
    if hashlib.sha256(text.encode()).hexdigest() != digest:
        raise ValueError(
            f"{path} is corrupt: the checksum of its metadata does not match (the file was changed "
            f"after it was written)"
        )
    try:
        meta = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"{path}: its metadata is not valid JSON: {_first_sentence(exc)}") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: its metadata is not a JSON object")
    missing = [k for k in _WEIGHTS_REQUIRED if k not in meta]
    if missing:
        raise ValueError(f"{path} is an incomplete pip_native weights file: its metadata has no {', '.join(missing)}")
    _check_fields(meta, _WEIGHTS_FIELDS, str(path))
    if meta["format"] != WEIGHTS_FORMAT:
        raise ValueError(
            f"{path} is a safetensors file but not a pip_native weights file (its metadata's format is "
            f"{meta['format']!r}, not '{WEIGHTS_FORMAT}')"
        )
    if meta["tensors_sha256"] != tensors_sha256(tensors):
        raise ValueError(
            f"{path} is corrupt: the checksum of its tensors does not match the one recorded in it "
            f"(a changed byte, or tensors added, removed or renamed)"
        )
    meta.setdefault("state", {})
    meta.setdefault("extra", {})
    if map_location not in (None, "cpu"):
        tensors = {k: v.to(map_location) for k, v in tensors.items()}
    return {**meta, "state_dict": tensors}


def _check_state_dict(sd, where: str) -> None:
    if not isinstance(sd, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in sd.items()):
        raise ValueError(f"{where}: field 'state_dict' must map names to tensors")
    for name, t in sd.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            kinds = "NaN" if bool(torch.isnan(t).any()) else "inf"
            raise ValueError(
                f"{where}: weight '{name}' holds {bad} non-finite value(s) ({kinds}) of {t.numel()}; "
                f"refused (a diverged training run, or a corrupt file)"
            )


def _check(obj, path, formats: tuple, what: str) -> dict:
    """``obj`` checked to be a dict with one of ``formats``' markers at a version this pip_native reads, a model
    name and a state dict of finite tensors, its other fields of the right types."""
    fmt = obj.get("format") if isinstance(obj, dict) else None
    if not isinstance(fmt, str) or fmt not in formats:
        if isinstance(fmt, str) and fmt in _KINDS:
            raise ValueError(
                f"{path} is a pip_native {_KINDS[fmt][0]}, not a {what}"
                + (
                    " (written by `pip-native export`: no optimiser state)"
                    if fmt == WEIGHTS_FORMAT
                    else " (`pip-native export` makes a weights file of it)"
                )
            )
        markers = " or ".join(f"'{f}'" for f in formats)
        raise ValueError(f"{path} is not a {what} (no {markers} marker)")
    kind, newest = _KINDS[fmt]
    version = obj.get("version", 0)
    if not isinstance(version, int) or isinstance(version, bool):
        raise ValueError(f"{path}: field 'version' must be int; got {type(version).__name__}")
    if version > newest:
        raise ValueError(f"{path} has {kind} version {version}; this pip_native reads up to {newest}")
    missing = [k for k in ("model", "state_dict") if k not in obj]
    if missing:
        raise ValueError(f"{path} is an incomplete pip_native {kind}: it has no {' or '.join(missing)}")
    if not isinstance(obj["model"], str):
        raise ValueError(f"{path}: field 'model' must be str; got {type(obj['model']).__name__}")
    _check_fields(obj, _CHECKPOINT_FIELDS, str(path))
    if not all(isinstance(k, str) for k in obj.get("model_kwargs", {})):
        raise ValueError(f"{path}: field 'model_kwargs' must have string keys")
    _check_state_dict(obj["state_dict"], str(path))
    if "spec" in obj:
        spec_from_dict(obj["spec"], f"{path}: field 'spec'")
    return obj


def spec_of(ckpt: dict, where: str = "checkpoint") -> Spec:
    """The protocol spec a checkpoint or weights file (a loaded dict) was trained with: its ``spec`` field, checked;
    a file without one (written before specs were recorded, like the shipped weights) has the default
    :data:`~pip_native.spec.SPEC`."""
    return SPEC if ckpt.get("spec") is None else spec_from_dict(ckpt["spec"], f"{where}: field 'spec'")


def check_spec(ckpt: dict, data_spec: "Spec | None", where: str = "checkpoint", data: str = "the dataset") -> None:
    """ValueError unless the model of ``ckpt`` was trained with the spec this pip_native implements and, given
    ``data_spec`` (:func:`pip_native.data.format.manifest_spec`), the one ``data`` was made with."""
    spec = spec_of(ckpt, where)
    SPEC.check_same(spec, f"the model {where}")
    if data_spec is not None:
        try:
            spec.check_same(data_spec, data)
        except ValueError as exc:
            raise ValueError(f"{exc}, not the protocol the model {where} was trained with") from None


def _read(path, map_location, formats: tuple) -> dict:
    """The dict stored in ``path``, read by the reader its first bytes call for (safetensors or a torch zip
    file under ``weights_only=True``) and checked by :func:`_check`."""
    path = Path(path)
    what = _what(formats)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path} does not exist")
    try:
        kind = _kind_of(path)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    if kind == "empty":
        raise ValueError(f"{path} is not a readable {what}: the file is empty")
    if kind == "other":
        raise ValueError(
            f"{path} is not a readable {what}: it is neither a safetensors file nor a torch zip file "
            f"(a plain pickle or a foreign file is never unpickled)"
        )
    if kind == "safetensors":  # tensors and JSON only: safe to read whichever kind is wanted
        obj = _read_safetensors(path, map_location, "pip_native weights file")
    else:
        obj = _read_torch(path, map_location, what)
    return _check(obj, path, formats, what)


def load_checkpoint(path, map_location="cpu", resumable: bool = False) -> dict:
    """A training checkpoint (``last.pt`` / ``best.pt`` of ``pip-native train``), optimiser and RNG states
    included, read with ``weights_only=True``. With ``resumable``, also checks that it holds what ``--resume``
    needs (configuration, dataset hash, optimiser, training state, RNG states). Raises FileNotFoundError, or
    ValueError for a truncated, foreign, exported or unsafe file."""
    ckpt = _read(path, map_location, (FORMAT,))
    if resumable:
        for key, typ in RESUME_FIELDS.items():
            if not isinstance(ckpt.get(key), typ):
                raise ValueError(
                    f"{path} cannot be resumed: field '{key}' must be {typ.__name__}; got "
                    f"{'nothing' if key not in ckpt else type(ckpt[key]).__name__}"
                )
    return ckpt


def load_weights(path, map_location="cpu") -> dict:
    """An exported weights file (``pip-native export``): a safetensors file, checksums verified (or a torch file
    of version 1, read with ``weights_only=True``)."""
    return _read(path, map_location, (WEIGHTS_FORMAT,))


def load_model_file(path, map_location="cpu") -> dict:
    """Either a training checkpoint or an exported weights file: what :func:`model_from_checkpoint` needs
    (``model``, ``model_kwargs``, ``state_dict``) and the training metadata both carry (``config``,
    ``manifest_sha256``, ``dataset``, ``state``); ``format`` tells which it is."""
    return _read(path, map_location, (FORMAT, WEIGHTS_FORMAT))


def check_state_dict(model: nn.Module, state: dict, where: str) -> None:
    """ValueError unless ``state`` has exactly ``model``'s tensors, each of its shape and kind (floating point
    or not): names the first tensor missing, extra or of the wrong shape."""
    want = model.state_dict()
    missing = [k for k in want if k not in state]
    extra = [k for k in state if k not in want]
    if missing or extra:
        parts = (
            [f"missing {', '.join(repr(k) for k in missing[:5])}{' ...' if len(missing) > 5 else ''}"]
            if missing
            else []
        ) + ([f"unexpected {', '.join(repr(k) for k in extra[:5])}{' ...' if len(extra) > 5 else ''}"] if extra else [])
        raise ValueError(f"{where}: its tensors do not fit the model it names: {'; '.join(parts)}")
    for k, t in want.items():
        got = state[k]
        if tuple(got.shape) != tuple(t.shape):
            raise ValueError(f"{where}: tensor '{k}' has shape {list(got.shape)}; the model expects {list(t.shape)}")
        if got.is_floating_point() != t.is_floating_point() or got.is_complex() != t.is_complex():
            raise ValueError(
                f"{where}: tensor '{k}' is {str(got.dtype).removeprefix('torch.')}; the model expects "
                f"{str(t.dtype).removeprefix('torch.')}"
            )


def _build(ckpt: dict, where: str, device=None) -> nn.Module:
    try:
        with torch.device(device) if device is not None else contextlib.nullcontext():
            return build_model(ckpt["model"], **ckpt.get("model_kwargs", {}))
    except (TypeError, ValueError, KeyError, RuntimeError, OverflowError) as exc:
        raise ValueError(
            f"{where}: cannot build its model {ckpt['model']!r} with model_kwargs "
            f"{ckpt.get('model_kwargs', {})!r}: {_first_sentence(exc)}"
        ) from None


def model_from_checkpoint(
    ckpt: "dict | str | os.PathLike",
    map_location="cpu",
    dtype: torch.dtype = torch.float32,
    data_spec: "Spec | None" = None,
) -> nn.Module:
    """The model of a checkpoint or an exported weights file (a path or a loaded dict), in eval mode, its
    floating-point parameters and buffers in ``dtype`` (float32 by default, whatever the file stores). The
    tensors are checked against the model the file names (built first without memory, on the meta device); a model
    trained with another protocol spec (:mod:`pip_native.spec`) than this pip_native's, or than ``data_spec`` (the
    spec of the data it is to run on, :func:`pip_native.data.format.manifest_spec`), is refused."""
    if not isinstance(ckpt, dict):
        where = str(ckpt)
        ckpt = load_model_file(ckpt, map_location)
    else:
        where = "checkpoint dict"
        if ckpt.get("format") not in _KINDS or "state_dict" not in ckpt or "model" not in ckpt:
            raise ValueError("not a pip_native checkpoint or weights dict (no marker, model or state_dict)")
        _check(ckpt, where, tuple(_KINDS), "pip_native checkpoint or weights dict")
    if not dtype.is_floating_point:
        raise ValueError(f"dtype must be a floating-point dtype; got {dtype}")
    check_spec(ckpt, data_spec, where)
    check_state_dict(_build(ckpt, where, "meta"), ckpt["state_dict"], where)
    model = _build(ckpt, where).to(dtype)
    state = {k: v.to(dtype) if v.is_floating_point() else v for k, v in ckpt["state_dict"].items()}
    model.load_state_dict(state)
    return model.eval()


def finite_or_none(value):
    """``value`` with non-finite floats (JSON has no inf / NaN) as None, through dicts and lists."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_or_none(v) for v in value]
    return value
