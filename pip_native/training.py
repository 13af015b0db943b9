"""Training on the PiP protocol: masked MSE epochs, then masked NLL under the true maneuver plus the maneuver
cross-entropy; Adam, batch 64, gradient-norm clip 10, teacher forcing. Validation each epoch on the 1 Hz fitted
plan. Checkpoints (last and best) are written atomically and ``resume`` continues bit for bit. One process, or
many with ``torchrun`` (DistributedDataParallel: gloo on CPU, NCCL on GPU).

Besides the protocol's constant learning rate, ``schedule="warmup-cosine"`` (a CPU recipe): a linear warm-up over
``warmup_steps`` steps, then a cosine decay to ``lr_min`` at the run's last step (:func:`learning_rate`). ``init``
starts a new run from the weights of a shipped model, an exported weights file or a checkpoint (fine-tuning: the
weights only, a fresh optimiser, epoch 0; :func:`read_init`).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import random
import time
import warnings
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from . import _atomic
from .amp import autocast, check_amp
from .checkpoint import FORMAT, VERSION, check_spec, check_state_dict, file_sha256, load_checkpoint, save_atomic
from .data import PiPDataset
from .data.dataset import check_dataset
from .errors import RunError, RunWarning
from .models import ManeuverNLL, MaskedMSE, Prediction, build_model, mixture_nll, squared_error
from .spec import SPEC

__all__ = [
    "TrainConfig",
    "RunError",
    "RunWarning",
    "train",
    "not_started",
    "saved_run_config",
    "train_step",
    "training_loss",
    "validate",
    "resolve_device",
    "batch_to",
    "check_resume",
    "check_dataset",
    "parameter_digest",
    "learning_rate",
    "steps_per_epoch",
    "read_init",
    "RESUME_FREE",
    "RUN_FILES",
    "SCHEDULES",
]

#: options that may change between a run and its resumption (they do not change what is computed)
RESUME_FREE = ("data", "out", "progress", "workers", "device", "threads", "checkpoint_every")
#: learning-rate schedules: the protocol's constant Adam rate, or linear warm-up then cosine decay
SCHEDULES = ("protocol", "warmup-cosine")
#: warmup-cosine decays to lr / LR_MIN_DIVISOR unless ``lr_min`` is given
LR_MIN_DIVISOR = 20


@dataclass
class TrainConfig:
    data: str  #: dataset directory (pip-native preprocess)
    out: str  #: run directory: checkpoints, log.csv, tensorboard/
    model: str = "pip"  #: pip, pip-noplan, pip-nofusion, cslstm, slstm
    model_kwargs: dict = field(default_factory=dict)
    #: start from these weights (a shipped name, an exported .safetensors file or a checkpoint .pt), not at random
    init: "str | None" = None
    epochs_mse: int = 5  #: epochs of masked MSE
    epochs_nll: int = 10  #: then epochs of masked NLL + maneuver cross-entropy
    batch_size: int = 64
    lr: float = 1e-3
    clip: float = 10.0
    schedule: str = "protocol"  #: protocol (constant lr) or warmup-cosine
    warmup_steps: int = 500  #: warmup-cosine: steps of linear warm-up to ``lr``
    lr_min: "float | None" = None  #: warmup-cosine: the lr at the run's last step (None: lr / LR_MIN_DIVISOR)
    seed: int = 0
    device: str = "auto"  #: auto (CUDA when available), cpu, cuda, cuda:1 ...
    amp: str = "off"  #: off or bf16 (autocast)
    workers: int = 0  #: DataLoader worker processes
    max_batches: "int | None" = None  #: cap on training batches per epoch (quick runs)
    val_batches: "int | None" = None  #: cap on validation batches
    val_batch_size: int = 256
    checkpoint_every: int = 200  #: also write `last.pt` every this many steps (for resume)
    log_every: int = 20
    threads: "int | None" = None  #: torch intra-op threads (default: torch's choice)
    progress: bool = True

    def __post_init__(self):
        if self.model.lower() == "cv":
            raise ValueError("the constant-velocity baseline has nothing to train; evaluate it with --cv")
        build_model(self.model, **self.model_kwargs)  # validates the name and arguments
        for name in ("epochs_mse", "epochs_nll"):
            if getattr(self, name) < 0:
                raise ValueError(f"`{name}` must be >= 0; got {getattr(self, name)}")
        if self.epochs_mse + self.epochs_nll < 1:
            raise ValueError("train for at least one epoch (epochs_mse + epochs_nll >= 1)")
        for name in ("batch_size", "val_batch_size", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1; got {getattr(self, name)}")
        if not self.lr > 0 or not self.clip > 0:
            raise ValueError(f"`lr` and `clip` must be > 0; got {self.lr}, {self.clip}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"`schedule` must be one of {', '.join(SCHEDULES)}; got {self.schedule!r}")
        if not isinstance(self.warmup_steps, int) or isinstance(self.warmup_steps, bool) or self.warmup_steps < 0:
            raise ValueError(f"`warmup_steps` must be an integer >= 0; got {self.warmup_steps!r}")
        if self.lr_min is not None and not 0 <= self.lr_min <= self.lr:
            raise ValueError(f"`lr_min` must be in [0, lr] = [0, {self.lr:g}]; got {self.lr_min}")
        if self.init is not None and (not isinstance(self.init, str) or not self.init.strip()):
            raise ValueError(f"`init` must be the name of shipped weights or a file; got {self.init!r}")
        check_amp(self.amp)

    @property
    def epochs(self) -> int:
        return self.epochs_mse + self.epochs_nll

    @property
    def lr_end(self) -> float:
        """The learning rate of the last step under warmup-cosine: ``lr_min``, by default lr / LR_MIN_DIVISOR."""
        return self.lr / LR_MIN_DIVISOR if self.lr_min is None else self.lr_min


def learning_rate(cfg: TrainConfig, step: int, total_steps: int) -> float:
    """The learning rate of optimiser step ``step`` (0-based) of a run of ``total_steps`` steps. "protocol": ``lr``
    throughout. "warmup-cosine": ``lr * (step + 1) / warmup_steps`` for the first ``warmup_steps`` steps (the
    last of them at ``lr``), then ``lr_end + (lr - lr_end) * (1 + cos(pi * t)) / 2`` with ``t`` going from 0 at
    the first step after the warm-up to 1 at the run's last step (``lr_end`` there)."""
    if cfg.schedule == "protocol":
        return cfg.lr
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    t = min(1.0, (step - cfg.warmup_steps) / max(1, total_steps - 1 - cfg.warmup_steps))
    return cfg.lr_end + (cfg.lr - cfg.lr_end) * 0.5 * (1.0 + math.cos(math.pi * t))


def steps_per_epoch(n: int, cfg: TrainConfig, world: int = 1) -> int:
    """Optimiser steps in each epoch of a run on ``n`` training samples with ``world`` processes (the same in
    every epoch: :func:`epoch_batches`)."""
    return len(epoch_batches(n, cfg.batch_size, cfg.seed, 0, 0, world, cfg.max_batches))


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise RunError(f"unknown device {name!r}; use auto, cpu, cuda or cuda:N") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RunError(f"device {name!r} asked for, but CUDA is not available here")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise RunError(f"device {name!r} asked for, but only {torch.cuda.device_count()} CUDA device(s) exist")
    return dev


def batch_to(batch, device: torch.device):
    """The batch on ``device`` (:meth:`pip_native.data.batch.Batch.to`)."""
    return batch.to(device, non_blocking=True)


class _Dist:
    """torch.distributed when launched by torchrun (WORLD_SIZE > 1), else a single process."""

    def __init__(self, device: torch.device):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.enabled = self.world > 1
        if self.enabled and not torch.distributed.is_initialized():
            backend = "nccl" if device.type == "cuda" else "gloo"
            torch.distributed.init_process_group(backend)

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self):
        if self.enabled:
            torch.distributed.barrier()

    def close(self):
        if self.enabled and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


class _FieldsOut(nn.Module):
    """The model with its Prediction returned as a dict: DistributedDataParallel looks for the output tensors (to
    find the parameters a step did not use, e.g. the maneuver heads in the MSE epochs) in tuples, lists and dicts
    only, not in a dataclass."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, batch: dict, modes: str = "all") -> dict:
        pred = self.model(batch, modes=modes)
        return {f.name: getattr(pred, f.name) for f in fields(pred)}


class _DDPPrediction(nn.Module):
    """DDP over :class:`_FieldsOut`, turning its dict back into a Prediction."""

    def __init__(self, ddp: nn.Module):
        super().__init__()
        self.ddp = ddp

    def forward(self, batch: dict, modes: str = "all") -> Prediction:
        return Prediction(**self.ddp(batch, modes=modes))


def epoch_batches(
    n: int, batch_size: int, seed: int, epoch: int, rank: int = 0, world: int = 1, max_batches: "int | None" = None
) -> list:
    """The batches (lists of positions in the split) of one epoch: a permutation fixed by (seed, epoch), so a
    resumed run sees the same batches; with several processes each takes every world-th batch."""
    g = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    perm = torch.randperm(n, generator=g).numpy()
    batches = [perm[i : i + batch_size] for i in range(0, n, batch_size)]
    if world > 1:
        usable = len(batches) - len(batches) % world  # every process the same number of steps
        batches = batches[rank:usable:world]
    return batches[:max_batches] if max_batches is not None else batches


@torch.no_grad()
def validate(
    model: nn.Module,
    ds: PiPDataset,
    device: torch.device,
    batch_size: int,
    max_batches: "int | None" = None,
    amp: str = "off",
) -> dict:
    """Pooled RMSE (m) and mixture NLL (nats per m^2) at every step on a split, with the fitted plan."""
    was_training = model.training
    model.eval()
    se = torch.zeros(SPEC.future_steps, dtype=torch.float64)
    nll = torch.zeros(SPEC.future_steps, dtype=torch.float64)
    cnt = torch.zeros(SPEC.future_steps, dtype=torch.float64)
    for b, start in enumerate(range(0, len(ds), batch_size)):
        if max_batches is not None and b >= max_batches:
            break
        batch = batch_to(ds.collate([ds[i] for i in range(start, min(start + batch_size, len(ds)))]), device)
        with autocast(device, amp):
            pred = model(batch, modes="all")
        pred.traj = pred.traj.float()
        pred.mode_prob = pred.mode_prob.float()
        m = batch.fut_mask.to(torch.float64).cpu()
        se += (squared_error(pred, batch.fut).double().cpu() * m).sum(0)
        nll += (mixture_nll(pred, batch.fut).double().cpu() * m).sum(0)
        cnt += m.sum(0)
    model.train(was_training)
    c = cnt.clamp(min=1)
    return {"rmse": torch.sqrt(se / c).tolist(), "nll": (nll / c).tolist(), "points": cnt.tolist()}


def _rng_state() -> dict:
    """The torch, NumPy and Python RNG states as tensors and plain values (a checkpoint is read with
    ``weights_only=True``): :func:`_set_rng_state` restores them exactly."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "bit_generator": str(name),
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": {"version": int(version), "state": [int(x) for x in internal], "gauss_next": gauss_next},
    }


def _rng_from_plain(state, where: str) -> tuple:
    """The (torch, NumPy, Python) RNG states of a checkpoint's ``rng`` field, checked: ValueError naming the
    field otherwise."""

    def bad(field, why):
        return ValueError(f"{where}: field 'rng{'.' + field if field else ''}' {why}")

    if not isinstance(state, dict) or not all(k in state for k in ("torch", "numpy", "python")):
        raise bad("", "must hold 'torch', 'numpy' and 'python' states")
    t = state["torch"]
    if not isinstance(t, torch.Tensor) or t.dtype != torch.uint8 or t.dim() != 1:
        raise bad("torch", "must be a 1-d uint8 tensor (torch.get_rng_state())")
    n = state["numpy"]
    if not isinstance(n, dict) or n.get("bit_generator") != "MT19937":
        raise bad("numpy", "must be a dict of NumPy's MT19937 state")
    keys = n.get("keys")
    if (
        not isinstance(keys, torch.Tensor)
        or keys.dtype != torch.int64
        or tuple(keys.shape) != (624,)
        or bool((keys < 0).any())
        or bool((keys >= 2**32).any())
    ):
        raise bad("numpy.keys", "must be an int64 tensor of 624 values in [0, 2**32)")
    ints = {k: n.get(k) for k in ("pos", "has_gauss")}
    if (
        not all(isinstance(v, int) and not isinstance(v, bool) for v in ints.values())
        or not 0 <= ints["pos"] <= 624
        or ints["has_gauss"] not in (0, 1)
        or not isinstance(n.get("cached_gaussian"), float)
    ):
        raise bad("numpy", "must have integer 'pos' (0..624) and 'has_gauss' (0 or 1), float 'cached_gaussian'")
    numpy_state = ("MT19937", keys.numpy().astype(np.uint32), ints["pos"], ints["has_gauss"], n["cached_gaussian"])
    p = state["python"]
    if (
        not isinstance(p, dict)
        or not isinstance(p.get("version"), int)
        or not isinstance(p.get("state"), list)
        or len(p["state"]) != 625
        or not all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x <= 2**32 for x in p["state"])
        or not (p.get("gauss_next") is None or isinstance(p.get("gauss_next"), float))
    ):
        raise bad("python", "must be a dict of random.getstate(): version, 625 integers, gauss_next")
    return t, numpy_state, (p["version"], tuple(p["state"]), p["gauss_next"])


def _set_rng_state(state: dict, where: str = "checkpoint") -> None:
    t, n, p = _rng_from_plain(state, where)
    try:
        torch.set_rng_state(t)
        np.random.set_state(n)
        random.setstate(p)
    except (ValueError, TypeError, RuntimeError) as exc:
        raise ValueError(f"{where}: field 'rng' is not a valid RNG state: {exc}") from None


def _check_resume_state(ckpt: dict, cfg: "TrainConfig", where: str) -> None:
    """ValueError naming the field unless a checkpoint's weights, optimiser, scheduler, training and RNG states fit
    the run (checked before anything is written or loaded)."""
    with torch.device("meta"):
        model = build_model(cfg.model, **cfg.model_kwargs)
    check_state_dict(model, ckpt["state_dict"], where)
    sched = ckpt.get("scheduler")
    total = sched.get("total_steps") if isinstance(sched, dict) else None
    if sched is not None and (not isinstance(total, int) or isinstance(total, bool) or total < 0):
        raise ValueError(f"{where}: field 'scheduler.total_steps' must be an integer >= 0; got {total!r}")
    st = ckpt["state"]
    for k in ("epoch", "step_in_epoch", "global_step", "log_n"):
        if not isinstance(st.get(k), int) or isinstance(st.get(k), bool) or st[k] < 0:
            raise ValueError(f"{where}: field 'state.{k}' must be an integer >= 0; got {st.get(k)!r}")
    rows = st.get("log_rows")
    if rows is not None and (not isinstance(rows, int) or isinstance(rows, bool) or rows < 0):
        raise ValueError(f"{where}: field 'state.log_rows' must be an integer >= 0; got {rows!r}")
    for k in ("best_val", "log_sum"):
        if not isinstance(st.get(k), (int, float)) or isinstance(st.get(k), bool):
            raise ValueError(f"{where}: field 'state.{k}' must be a number; got {st.get(k)!r}")
    if not isinstance(st.get("history"), list) or not all(isinstance(h, dict) for h in st["history"]):
        raise ValueError(f"{where}: field 'state.history' must be a list of dicts")
    opt = ckpt["optimizer"]
    params = list(model.parameters())
    groups = opt.get("param_groups")
    if (
        not isinstance(opt.get("state"), dict)
        or not isinstance(groups, list)
        or len(groups) != 1
        or not isinstance(groups[0], dict)
        or groups[0].get("params") != list(range(len(params)))
    ):
        raise ValueError(f"{where}: field 'optimizer' is not the Adam state of this model's {len(params)} parameters")
    for i, entry in opt["state"].items():
        if not isinstance(i, int) or not 0 <= i < len(params) or not isinstance(entry, dict):
            raise ValueError(f"{where}: field 'optimizer.state' has an entry {i!r} for no parameter")
        for k, v in entry.items():
            if not isinstance(v, torch.Tensor) or (v.dim() > 0 and tuple(v.shape) != tuple(params[i].shape)):
                raise ValueError(
                    f"{where}: field 'optimizer.state[{i}].{k}' must be a tensor of shape "
                    f"{list(params[i].shape)}; got {list(getattr(v, 'shape', [])) or type(v).__name__}"
                )
    _rng_from_plain(ckpt["rng"], where)


class _Logger:
    """CSV (log.csv) and TensorBoard (tensorboard/), written by the main process only."""

    FIELDS = [
        "time",
        "epoch",
        "step",
        "phase",
        "kind",
        "loss",
        "samples_per_s",
        "lr",
        "val_rmse_1s",
        "val_rmse_3s",
        "val_rmse_5s",
        "val_nll_1s",
        "val_nll_3s",
        "val_nll_5s",
    ]

    def __init__(self, out: Path, enabled: bool, keep_rows: "int | None" = None, keep_step: "int | None" = None):
        """``keep_rows`` (resuming from a checkpoint that counted its rows) or ``keep_step`` (an older checkpoint:
        the rows up to its step): log.csv is rewritten, atomically, to its header and the rows the checkpoint had
        written; both None: a new log.csv with its header only (a new run, or a restart of one that died before
        its first checkpoint)."""
        self.enabled = enabled
        self.tb = None
        self.rows = 0
        if not enabled:
            return
        self.path = out / "log.csv"
        header = ",".join(self.FIELDS) + "\n"
        lines = []
        if (keep_rows is not None or keep_step is not None) and self.path.is_file():
            text = self.path.read_text(encoding="utf-8", errors="replace")
            complete = text.splitlines(keepends=True)
            if complete and not complete[-1].endswith("\n"):
                complete.pop()  # a row cut by a kill: not a row
            if complete:
                header, lines = complete[0], complete[1:]
            if keep_rows is not None:
                lines = lines[:keep_rows]
            else:
                col = header.rstrip("\n").split(",").index("step") if "step" in header else None
                lines = [ln for ln in lines if col is None or _row_step(ln, col) <= keep_step]
        self.rows = len(lines)
        _atomic.write_text(self.path, header + "".join(lines), what="log.csv")
        # appends: one write(2) of a whole line on an O_APPEND descriptor, so a kill never leaves half a row
        self.fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out / "tensorboard"))
        except ImportError:  # tensorboard is a dependency; a broken install only loses the TB log
            self.tb = None

    def write(self, row: dict, step: int) -> None:
        if not self.enabled:
            return
        buf = io.StringIO()
        csv.DictWriter(buf, fieldnames=self.FIELDS, lineterminator="\n").writerow(
            {k: row.get(k, "") for k in self.FIELDS}
        )
        data = buf.getvalue().encode("utf-8")
        try:
            while data:
                data = data[os.write(self.fd, data) :]
        except OSError as exc:
            raise _atomic.write_error(exc, "log.csv", self.path) from None
        self.rows += 1
        if self.tb is not None:
            for k, v in row.items():
                if isinstance(v, (int, float)) and k not in ("epoch", "step", "time"):
                    self.tb.add_scalar(f"{row.get('kind', 'train')}/{k}", v, step)

    def close(self):
        if self.enabled:
            os.close(self.fd)
            if self.tb is not None:
                self.tb.close()


def _row_step(line: str, col: int) -> float:
    try:
        return float(next(csv.reader([line]))[col])
    except (ValueError, IndexError, StopIteration):
        return math.inf


def _val_row(val: dict, epoch: int, step: int, phase: str) -> dict:
    """The log row of a validation: RMSE and NLL at 1, 3 and 5 s."""
    return {
        "time": time.time(),
        "epoch": epoch,
        "step": step,
        "phase": phase,
        "kind": "val",
        "val_rmse_1s": val["rmse"][4],
        "val_rmse_3s": val["rmse"][14],
        "val_rmse_5s": val["rmse"][24],
        "val_nll_1s": val["nll"][4],
        "val_nll_3s": val["nll"][14],
        "val_nll_5s": val["nll"][24],
    }


_MSE, _NLL = MaskedMSE(), ManeuverNLL()


def training_loss(pred, batch: dict, phase: str) -> torch.Tensor:
    """The loss of a teacher-forced prediction: masked MSE in the "mse" phase; in the "nll" phase the masked
    NLL under the true maneuver plus the cross-entropy of both maneuver heads (computed in float32)."""
    pred.traj = pred.traj.float()
    if phase == "mse":
        return _MSE(pred, batch.fut, batch.fut_mask)
    if phase != "nll":
        raise ValueError(f"`phase` must be 'mse' or 'nll'; got {phase!r}")
    if pred.lat_logits is not None:
        pred.lat_logits, pred.lon_logits = pred.lat_logits.float(), pred.lon_logits.float()
    return _NLL(pred, batch.fut, batch.fut_mask, batch.lat, batch.lon)


def train_step(
    net: nn.Module,
    model: nn.Module,
    opt: torch.optim.Optimizer,
    batch: dict,
    phase: str,
    clip: float,
    amp: str = "off",
    device: "torch.device | None" = None,
) -> float:
    """One optimiser step on a batch (teacher forcing): forward (``net``: the model or its DDP wrapper), the
    phase's loss, backward, gradient-norm clipping of ``model``'s parameters, Adam. Returns the loss before it."""
    dev = device.type if device is not None else "cpu"
    with autocast(dev, amp):
        pred = net(batch, modes="truth")
    loss = training_loss(pred, batch, phase)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(model.parameters(), clip)
    opt.step()
    return loss.item()


#: the files of a run directory; any of them present means the directory already holds a run
RUN_FILES = ("last.pt", "best.pt", "log.csv", "config.json")


def check_resume(saved: dict, cfg: TrainConfig) -> list:
    """The options (sorted names) whose values differ between a run's saved configuration and ``cfg``, leaving
    out those that may change on resumption (:data:`RESUME_FREE`)."""
    now = asdict(cfg)
    default = {f.name: f.default for f in fields(TrainConfig) if f.default is not MISSING}
    return sorted(
        k
        for k in set(saved) | set(now)
        if k not in RESUME_FREE and saved.get(k, default.get(k)) != now.get(k, default.get(k))
    )


def parameter_digest(model: nn.Module) -> str:
    """SHA-256 of a model's parameters (names, dtypes, shapes and bytes): equal on every replica of a DDP run."""
    h = hashlib.sha256()
    for name, p in model.named_parameters():
        t = p.detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _note(text: str) -> None:
    warnings.warn(text, RunWarning, stacklevel=3)


def saved_run_config(out) -> "dict | None":
    """The configuration in ``out/config.json`` (the TrainConfig fields only), or None when it is missing or is
    not a readable run configuration."""
    try:
        saved = json.loads((Path(out) / "config.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(saved, dict):
        return None
    names = {f.name for f in fields(TrainConfig)}
    return {k: v for k, v in saved.items() if k in names}


def not_started(out) -> bool:
    """Whether ``out`` holds a run that stopped before its first checkpoint: run files but no last.pt / best.pt."""
    out = Path(out)
    return (
        out.is_dir()
        and not (out / "last.pt").exists()
        and not (out / "best.pt").exists()
        and any((out / n).exists() for n in RUN_FILES + ("tensorboard",))
    )


def _check_restart(cfg: TrainConfig, out: Path) -> None:
    """RunError unless the run in ``out``, which stopped before its first checkpoint, was started with ``cfg``'s
    options (then it may be restarted from scratch)."""
    saved = saved_run_config(out)
    if saved is None:
        have = [n for n in RUN_FILES + ("tensorboard",) if (out / n).exists()]
        raise RunError(
            f"{out} holds run files ({', '.join(have)}) but no "
            f"checkpoint and no readable config.json; choose another --out or delete it"
        )
    diff = check_resume(saved, cfg)
    if diff:
        detail = ", ".join(f"{k}: {saved.get(k)!r} in the run, {asdict(cfg).get(k)!r} now" for k in diff)
        raise RunError(
            f"{out} holds a run that stopped before its first checkpoint, with other options ({detail}); "
            f"run it with its own options to restart it, or choose another --out"
        )


def read_init(init: str) -> tuple:
    """The file ``init`` names (:func:`pip_native.pretrained.resolve`: the name of shipped weights, or a path to
    an exported weights file or a training checkpoint) and what it holds, read without running code (safetensors,
    or ``torch.load(weights_only=True)``), checksums verified, weights finite: (path, the loaded dict). RunError
    naming the file otherwise."""
    from . import pretrained
    from .checkpoint import load_model_file

    try:
        path = pretrained.resolve(init)
        return path, load_model_file(path)
    except (FileNotFoundError, ValueError) as exc:
        raise RunError(f"--init: {exc}") from None


def _init_weights(cfg: TrainConfig, train_ds: PiPDataset) -> dict:
    """The weights a new run with ``cfg.init`` starts from, checked before anything is written: the file's model
    and constructor arguments are the run's, its protocol spec is the dataset's, its tensors have the model's
    names and shapes. Returns the float32 state dict and the record of where it came from."""
    from .data.format import manifest_spec

    path, payload = read_init(cfg.init)
    model, kwargs = payload["model"], payload.get("model_kwargs", {})
    if model != cfg.model or kwargs != cfg.model_kwargs:
        have = f"{model}" + (f" with model_kwargs {kwargs}" if kwargs else "")
        want = f"{cfg.model}" + (f" with model_kwargs {cfg.model_kwargs}" if cfg.model_kwargs else "")
        raise RunError(
            f"--init {cfg.init}: {path} holds a {have} model, but the run trains {want}; "
            f"leave --model out (it comes from the weights) or give --model {model}"
        )
    try:
        check_spec(payload, manifest_spec(train_ds.manifest), str(path), f"the dataset {cfg.data}")
        with torch.device("meta"):
            check_state_dict(build_model(cfg.model, **cfg.model_kwargs), payload["state_dict"], str(path))
    except ValueError as exc:
        raise RunError(f"--init: {exc}") from None
    state_dict = {k: v.float() if v.is_floating_point() else v for k, v in payload["state_dict"].items()}
    record = {
        "init": cfg.init,
        "path": str(path),
        "sha256": file_sha256(path),
        "format": payload["format"],
        "dtype": payload.get("dtype", "float32"),
    }
    return {"state_dict": state_dict, "record": record}


def _check_run(cfg: TrainConfig, resume: bool):
    """Everything that can refuse a run, before any process writes anything. Returns (manifest hash, the
    checkpoint to resume from or None, the training and validation datasets, whether the run directory holds a
    run that stopped before its first checkpoint and starts again from scratch, the weights of ``cfg.init`` for a
    new run or None)."""
    out = Path(cfg.out)
    manifest = Path(cfg.data) / "manifest.json"
    if not manifest.is_file():
        raise RunError(f"{cfg.data} is not a dataset directory (no manifest.json); run `pip-native preprocess` first")
    manifest_hash = file_sha256(manifest)
    last_path = out / "last.pt"
    ckpt = None
    restart = False
    if out.exists() and not out.is_dir():
        raise RunError(f"{out} exists and is not a directory")
    try:
        _atomic.check_writable_dir(out, "the run directory")
    except OSError as exc:
        raise RunError(f"{exc.filename}: {exc.strerror}") from None
    if resume and not last_path.is_file() and not_started(out):
        _check_restart(cfg, out)
        restart = True
    elif resume:
        if not last_path.is_file():
            raise RunError(f"nothing to resume: {last_path} does not exist")
        try:
            ckpt = load_checkpoint(last_path, map_location="cpu", resumable=True)
        except ValueError as exc:
            raise RunError(str(exc)) from None
        if ckpt["manifest_sha256"] != manifest_hash:
            raise RunError(
                f"{last_path} was trained on another dataset (the hash of {manifest} differs from the "
                f"one it was trained on, {ckpt.get('dataset')})"
            )
        diff = check_resume(ckpt["config"], cfg)
        if diff:
            detail = ", ".join(f"{k}: {ckpt['config'].get(k)!r} in the run, {asdict(cfg).get(k)!r} now" for k in diff)
            raise RunError(f"resume with the options of {last_path}; these differ: {detail}")
        try:
            _check_resume_state(ckpt, cfg, str(last_path))
        except ValueError as exc:
            raise RunError(str(exc)) from None
    elif not_started(out):
        _check_restart(cfg, out)
        restart = True
    else:
        existing = [n for n in RUN_FILES if (out / n).exists()]
        if existing:
            raise RunError(f"{out} already holds a run ({', '.join(existing)}); resume it or choose another --out")
    try:
        train_ds = PiPDataset(cfg.data, "train", plan="truth")
        val_ds = PiPDataset(cfg.data, "val", plan="fitted")
    except (OSError, ValueError, KeyError) as exc:
        raise RunError(f"cannot open the dataset {cfg.data}: {exc}") from None
    if len(train_ds) == 0:
        raise RunError(f"{cfg.data} has no training samples")
    check_dataset(train_ds, cfg.model)
    if ckpt is not None:
        from .data.format import manifest_spec

        try:
            check_spec(ckpt, manifest_spec(train_ds.manifest, str(manifest)), str(last_path), f"the dataset {cfg.data}")
        except ValueError as exc:
            raise RunError(str(exc)) from None
    init = _init_weights(cfg, train_ds) if ckpt is None and cfg.init is not None else None
    return manifest_hash, ckpt, train_ds, val_ds, restart, init


def _clear_unstarted(out: Path) -> None:
    """Removes what a run that died before its first checkpoint wrote (its log, TensorBoard events, config and
    temporary checkpoint files); anything else in ``out`` stays."""
    for name in ("log.csv", "config.json"):
        try:
            (out / name).unlink()
        except FileNotFoundError:
            pass
    tb = out / "tensorboard"
    if tb.is_dir():
        for p in tb.glob("events.out.tfevents.*"):
            p.unlink()
        try:
            tb.rmdir()
        except OSError:
            pass
    for name in RUN_FILES:
        _atomic.clean_stale(out, name)


NO_VALIDATION = "no validation samples: best.pt is the last epoch's weights, not chosen on validation"


def train(cfg: TrainConfig, resume: bool = False, stop_after_steps: "int | None" = None) -> dict:
    """Runs (or resumes) training; returns the final state summary. ``stop_after_steps`` stops after that many
    optimiser steps in this call, after writing `last.pt` (used to test that resuming is exact).

    Raises :class:`RunError` for what the user can fix, before anything is written: no dataset, a dataset without
    the model's grid, an existing run (without ``resume``), a resume with other options or another dataset, CUDA
    asked for but absent, a run directory that cannot be written, ``init`` weights that cannot be read or do not
    fit the run's model or the dataset's spec, a warmup-cosine run resumed with another number of steps (another
    number of processes). A new run from ``init`` starts from those weights (a fresh optimiser, epoch 0), validates
    them first (a "val" log row at step 0, phase "init"; ``state["init_val"]``) and records the file and its
    SHA-256 (config.json's and the checkpoints' "initialised_from"). A run directory whose run stopped before its
    first checkpoint (no last.pt) is started again from scratch, with or without ``resume``, when its
    config.json has the same options (a :class:`RunWarning` says so); a dataset without validation samples is
    trained on with a RunWarning (best.pt is then the last epoch's weights; config.json's "notes" say so).
    A full disk while writing is an OSError naming the file; the previous checkpoint stays intact."""
    out = Path(cfg.out)
    device = resolve_device(cfg.device)
    manifest_hash, ckpt, train_ds, val_ds, restart, init = _check_run(cfg, resume)
    dist = _Dist(device)  # every process has passed the checks; from here on only rank 0 writes
    total_steps = cfg.epochs * steps_per_epoch(len(train_ds), cfg, dist.world)
    saved_total = (ckpt.get("scheduler") or {}).get("total_steps") if ckpt is not None else None
    if cfg.schedule != "protocol" and saved_total is not None and saved_total != total_steps:
        dist.close()
        raise RunError(
            f"{out / 'last.pt'}: its {cfg.schedule} schedule spans {saved_total} steps, this run {total_steps} "
            f"(another number of processes?); resume it as it was started"
        )
    if dist.enabled and device.type == "cuda":
        device = torch.device("cuda", dist.local_rank)
        torch.cuda.set_device(device)
    threads_before = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    last_path, best_path = out / "last.pt", out / "best.pt"

    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    model = build_model(cfg.model, **cfg.model_kwargs)
    if init is not None:  # after the seeded initialisation: the RNG streams are those of a run from scratch
        model.load_state_dict(init["state_dict"])
    model = model.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    initialised_from = init["record"] if init is not None else None
    state = {
        "epoch": 0,
        "step_in_epoch": 0,
        "global_step": 0,
        "best_val": math.inf,
        "history": [],
        "log_sum": 0.0,
        "log_n": 0,
    }
    keep_rows = keep_step = None
    if ckpt is not None:
        model.load_state_dict(ckpt["state_dict"])
        opt.load_state_dict(ckpt["optimizer"])
        state.update(ckpt["state"])
        _set_rng_state(ckpt["rng"], str(last_path))
        initialised_from = ckpt.get("initialised_from")
        # log.csv back to the rows the checkpoint had written (those after it are written again)
        keep_rows = state.get("log_rows")
        keep_step = state["global_step"] if keep_rows is None else None
        del ckpt
    notes = []
    if len(val_ds) == 0:
        notes.append(f"{cfg.data} has {NO_VALIDATION}")
        state["best"] = "last (no validation split)"
    if dist.main:
        if restart:
            _note(
                f"{out} holds a run that stopped before its first checkpoint (no last.pt); "
                f"{'nothing to resume: ' if resume else ''}starting it again from scratch"
            )
            _clear_unstarted(out)
        for text in notes:
            _note(text)
        if init is not None:
            r = init["record"]
            _note(f"initialised from {r['init']} ({r['path']}, SHA-256 {r['sha256']})")
        _atomic.ensure_dir(out, "the run directory")
        extra = {"notes": notes} if notes else {}
        if initialised_from is not None:
            extra["initialised_from"] = initialised_from
        _atomic.write_text(
            out / "config.json", json.dumps({**asdict(cfg), **extra}, indent=2) + "\n", what="config.json"
        )
    dist.barrier()

    net = (
        _DDPPrediction(nn.parallel.DistributedDataParallel(_FieldsOut(model), find_unused_parameters=True))
        if dist.enabled
        else model
    )
    log = _Logger(out, dist.main, keep_rows, keep_step)

    def checkpoint(path):
        if not dist.main:
            return
        state["log_rows"] = log.rows
        save_atomic(
            {
                "format": FORMAT,
                "version": VERSION,
                "model": cfg.model,
                "model_kwargs": cfg.model_kwargs,
                "state_dict": model.state_dict(),
                "optimizer": opt.state_dict(),
                "config": asdict(cfg),
                "manifest_sha256": manifest_hash,
                "dataset": str(cfg.data),
                "state": state,
                "rng": _rng_state(),
                "spec": SPEC.to_dict(),
                "scheduler": {
                    "schedule": cfg.schedule,
                    "total_steps": total_steps,
                    "step": state["global_step"],
                    "lr": opt.param_groups[0]["lr"],
                },
                "initialised_from": initialised_from,
            },
            path,
        )

    steps_this_call = 0
    try:
        from tqdm.auto import tqdm

        if init is not None and dist.main and len(val_ds):  # the starting point of a fine-tuning, on its data
            val = validate(model, val_ds, device, cfg.val_batch_size, cfg.val_batches, cfg.amp)
            state["init_val"] = {"val_rmse": val["rmse"], "val_nll": val["nll"]}
            log.write(_val_row(val, 0, 0, "init"), 0)
        dist.barrier()

        while state["epoch"] < cfg.epochs:
            epoch = state["epoch"]
            phase = "mse" if epoch < cfg.epochs_mse else "nll"
            batches = epoch_batches(
                len(train_ds), cfg.batch_size, cfg.seed, epoch, dist.rank, dist.world, cfg.max_batches
            )
            todo = batches[state["step_in_epoch"] :]
            # its own generator: a loader draws its workers' base seed when iterated, which must not consume
            # the global RNG (a resumed epoch builds a second loader, and the RNG state is part of the checkpoint)
            loader = torch.utils.data.DataLoader(
                train_ds,
                batch_sampler=[b.tolist() for b in todo],
                collate_fn=train_ds.collate,
                num_workers=cfg.workers,
                persistent_workers=False,
                generator=torch.Generator().manual_seed(cfg.seed * 1_000_003 + epoch),
            )
            bar = tqdm(
                total=len(batches),
                initial=state["step_in_epoch"],
                disable=not (cfg.progress and dist.main),
                desc=f"epoch {epoch + 1}/{cfg.epochs} ({phase})",
                unit="batch",
                dynamic_ncols=True,
            )
            net.train()
            t0, seen = time.perf_counter(), 0
            for batch in loader:
                batch = batch_to(batch, device)
                lr = learning_rate(cfg, state["global_step"], total_steps)
                if cfg.schedule != "protocol":  # the protocol's rate stays the one Adam was made with
                    for group in opt.param_groups:
                        group["lr"] = lr
                value = train_step(net, model, opt, batch, phase, cfg.clip, cfg.amp, device)
                state["step_in_epoch"] += 1
                state["global_step"] += 1
                steps_this_call += 1
                seen += batch.n_samples * dist.world
                # the logged loss is the mean over the steps since the last log row; kept in the state so that
                # a resumed run writes the same rows
                state["log_sum"] += value
                state["log_n"] += 1
                rate = seen / max(time.perf_counter() - t0, 1e-9)
                bar.set_postfix(loss=f"{value:.3f}", samples_s=f"{rate:.0f}")
                bar.update(1)
                if state["global_step"] % cfg.log_every == 0:
                    log.write(
                        {
                            "time": time.time(),
                            "epoch": epoch + 1,
                            "step": state["global_step"],
                            "phase": phase,
                            "kind": "train",
                            "loss": state["log_sum"] / state["log_n"],
                            "samples_per_s": rate,
                            "lr": lr,
                        },
                        state["global_step"],
                    )
                    state["log_sum"], state["log_n"] = 0.0, 0
                if state["step_in_epoch"] % cfg.checkpoint_every == 0:
                    checkpoint(last_path)
                if stop_after_steps is not None and steps_this_call >= stop_after_steps:
                    checkpoint(last_path)
                    bar.close()
                    return {"stopped": True, **state}
            bar.close()
            # end of epoch: validation on the fitted plan, then the checkpoints
            val = (
                validate(model, val_ds, device, cfg.val_batch_size, cfg.val_batches, cfg.amp)
                if dist.main and len(val_ds)
                else None
            )
            if dist.enabled:  # the replicas must hold the same weights; a difference is a bug, not noise
                digests = [None] * dist.world
                torch.distributed.all_gather_object(digests, parameter_digest(model))
                state["replica_sha256"] = digests
                if len(set(digests)) != 1:
                    raise RuntimeError(f"the DDP replicas diverged after epoch {epoch + 1}: {digests}")
            dist.barrier()
            record = {"epoch": epoch + 1, "phase": phase, "steps": state["global_step"]}
            if val is not None:
                score = float(np.mean(val["nll"])) if phase == "nll" else float(np.mean(val["rmse"]))
                record.update(val_rmse=val["rmse"], val_nll=val["nll"], score=score)
                log.write(_val_row(val, epoch + 1, state["global_step"], phase), state["global_step"])
                # best: lowest mean validation NLL in the NLL phase (mean RMSE while only MSE epochs exist)
                final_phase = "nll" if cfg.epochs_nll else "mse"
                if phase == final_phase and score < state["best_val"]:
                    state["best_val"] = score
                    record["best"] = True
            state["history"].append(record)
            state["epoch"] += 1
            state["step_in_epoch"] = 0
            checkpoint(last_path)
            if record.get("best"):
                checkpoint(best_path)
        if dist.main and not best_path.exists():
            checkpoint(best_path)  # no validation split: the last weights are the best we know
        return {"stopped": False, **state}
    finally:
        log.close()
        dist.close()
        torch.set_num_threads(threads_before)
