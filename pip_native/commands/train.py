"""``pip-native train``: train a predictor on a preprocessed dataset (one process, or several under torchrun)."""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

from ..amp import AMP_CHOICES
from ..spec import SPEC
from . import validators as V

TRAINABLE = ("pip", "pip-noplan", "pip-nofusion", "cslstm", "slstm")

EPILOG = """\
The schedule is the PiP protocol's: EPOCHS_MSE epochs of masked MSE, then EPOCHS_NLL epochs of the masked NLL
under the true maneuver plus the maneuver cross-entropy; Adam, gradient-norm clipping, teacher forcing on the true
maneuver. Each epoch ends with a validation on the 1 Hz quintic plan (the test protocol). --schedule protocol
(the default, and what the shipped weights were trained with) keeps Adam's --lr constant; --schedule
warmup-cosine raises it linearly over --warmup-steps steps to --lr, then lowers it along a cosine to --lr-min at
the run's last step (log.csv's lr column shows the rate of every row). The run directory gets
last.pt (written atomically after every epoch and every --checkpoint-every steps: an interrupted run resumes
from the latest), best.pt (the lowest mean validation NLL of the NLL epochs; the lowest RMSE if there are none),
config.json, log.csv and tensorboard/ (TensorBoard event files). A dataset without validation samples is
trained on with a warning: best.pt is then the last epoch's weights (config.json notes it).

Fine-tuning: --init NAME|FILE starts from shipped weights (pip, cslstm ...: pip_native.pretrained.available()),
an exported weights file (pip-native export) or a run's checkpoint instead of random weights; the model (and its
arguments) come from the file, the optimiser and the epochs start afresh. The initial weights are validated
first (a log.csv row at step 0, phase init) and config.json records the file and its SHA-256.

Resuming: `pip-native train --out RUN --resume` continues RUN from last.pt exactly where it stopped (the same
batches, weights and optimiser state as an uninterrupted run). Options left out are taken from the run; options
given must equal the run's, except --data (the same dataset at another path; its manifest hash is checked),
--device, --workers, --threads, --checkpoint-every and --no-progress. A run that stopped before its first
checkpoint (config.json, log.csv, no last.pt) starts again from scratch, with a note, when the same command or
--resume is run again.

Several processes: torchrun --standalone --nproc_per_node N -m pip_native train --data DIR --out RUN ...
(DistributedDataParallel, gloo on CPU, NCCL on CUDA, one GPU per process; rank 0 writes the run; every process
takes every N-th batch of the epoch, so an epoch has N times fewer steps and --batch-size is per process).

examples:
  pip-native train --data data/us101 --out runs/pip --model pip
  pip-native train --data data/us101 --out runs/cs --model cslstm --epochs-mse 5 --epochs-nll 10 --amp bf16
  pip-native train --data data/us101 --out runs/quick --max-batches 50 --val-batches 10 --epochs-nll 1
  pip-native train --data data/mine --out runs/ft --init pip --epochs-mse 0 --epochs-nll 3 --lr 3e-4
  pip-native train --data data/us101 --out runs/wc --schedule warmup-cosine --warmup-steps 500 --lr 2e-3
  pip-native train --out runs/pip --resume
"""


#: the largest --lr and --clip the command line takes
LR_MAX = 10.0
CLIP_MAX = 1e6


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..training import LR_MIN_DIVISOR, SCHEDULES, TrainConfig

    d = TrainConfig.__dataclass_fields__
    S = argparse.SUPPRESS  # an option left out is not in the namespace: on --resume it comes from the run
    p = subparsers.add_parser(
        "train",
        help="train PiP, its ablations, CS-LSTM or S-LSTM on a preprocessed dataset",
        description="Train a trajectory predictor on a dataset directory written by `pip-native preprocess`, "
        "following the PiP protocol, and write checkpoints and logs to a run directory.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--data",
        type=Path,
        default=S,
        metavar="DIR",
        help="dataset directory (pip-native preprocess); with --resume, default: the run's",
    )
    p.add_argument("--out", type=Path, required=True, metavar="RUN", help="run directory to write (or to resume)")
    p.add_argument(
        "--model",
        choices=TRAINABLE,
        default=S,
        help=f"predictor to train (default: {d['model'].default}; with --init, the weights' model)",
    )
    p.add_argument(
        "--init",
        default=S,
        metavar="NAME|FILE",
        help="start from these weights, not random ones: a shipped name (pip, cslstm ...), an exported "
        ".safetensors file or a checkpoint .pt (a fresh optimiser, epoch 0)",
    )
    epochs = V.int_range(0, V.EPOCHS_MAX)
    p.add_argument(
        "--epochs-mse",
        type=epochs,
        default=S,
        metavar="N",
        help=f"epochs of masked MSE, 0 to {V.EPOCHS_MAX} (default: {d['epochs_mse'].default})",
    )
    p.add_argument(
        "--epochs-nll",
        type=epochs,
        default=S,
        metavar="N",
        help=f"then epochs of masked NLL + maneuver cross-entropy, 0 to {V.EPOCHS_MAX} (default: "
        f"{d['epochs_nll'].default})",
    )
    p.add_argument(
        "--batch-size",
        type=V.positive_count(V.BATCH_MAX),
        default=S,
        metavar="N",
        help=f"samples (egos) per batch and process, 1 to {V.BATCH_MAX} (default: {d['batch_size'].default})",
    )
    p.add_argument(
        "--lr",
        type=V.float_range(0.0, LR_MAX, lo_open=True),
        default=S,
        help=f"Adam's learning rate, in (0, {LR_MAX:g}] (default: {d['lr'].default:g})",
    )
    p.add_argument(
        "--schedule",
        choices=SCHEDULES,
        default=S,
        help="learning rate: protocol (constant --lr, the default) or warmup-cosine (linear warm-up, then cosine "
        "decay to --lr-min)",
    )
    p.add_argument(
        "--warmup-steps",
        type=V.int_range(0, V.COUNT_MAX),
        default=S,
        metavar="N",
        help=f"warmup-cosine: steps of linear warm-up, 0 to {V.COUNT_MAX} (default: {d['warmup_steps'].default})",
    )
    p.add_argument(
        "--lr-min",
        type=V.float_range(0.0, LR_MAX),
        default=S,
        help=f"warmup-cosine: the lr at the run's last step, in [0, --lr] (default: --lr / {LR_MIN_DIVISOR})",
    )
    p.add_argument(
        "--clip",
        type=V.float_range(0.0, CLIP_MAX, lo_open=True),
        default=S,
        metavar="NORM",
        help=f"gradient-norm clipping, in (0, {CLIP_MAX:g}] (default: {d['clip'].default:g})",
    )
    p.add_argument(
        "--seed",
        type=V.seed,
        default=S,
        help=f"seed of the initial weights and of the batch order, 0 to 2**32-1 (default: {d['seed'].default})",
    )
    p.add_argument("--device", type=V.device, default=S, help=V.DEVICE_HELP)
    p.add_argument(
        "--amp",
        choices=AMP_CHOICES,
        default=S,
        help="bf16 autocast (fast on CPUs with AMX / AVX-512-BF16 and on recent GPUs; default: off)",
    )
    p.add_argument(
        "--workers",
        type=V.int_range(0, V.THREADS_MAX),
        default=S,
        metavar="N",
        help=f"DataLoader worker processes, 0 to {V.THREADS_MAX} (default: 0, batches built in the training process)",
    )
    p.add_argument(
        "--threads",
        type=V.threads,
        default=S,
        metavar="N",
        help=f"torch intra-op threads, 1 to {V.THREADS_MAX} (default: torch's choice, one per core)",
    )
    p.add_argument(
        "--max-batches",
        type=V.positive_count(),
        default=S,
        metavar="N",
        help="train on at most N batches per epoch, N >= 1 (quick runs; default: all)",
    )
    p.add_argument(
        "--val-batches",
        type=V.positive_count(),
        default=S,
        metavar="N",
        help="validate on at most N batches, N >= 1 (default: the whole validation split)",
    )
    p.add_argument(
        "--val-batch-size",
        type=V.positive_count(V.BATCH_MAX),
        default=S,
        metavar="N",
        help=f"samples per validation batch, 1 to {V.BATCH_MAX} (default: {d['val_batch_size'].default})",
    )
    p.add_argument(
        "--checkpoint-every",
        type=V.positive_count(),
        default=S,
        metavar="STEPS",
        help=f"also write last.pt every this many steps of an epoch, >= 1 (default: {d['checkpoint_every'].default})",
    )
    p.add_argument(
        "--log-every",
        type=V.positive_count(),
        default=S,
        metavar="STEPS",
        help=f"a log.csv / TensorBoard row every this many steps, >= 1 (default: {d['log_every'].default})",
    )
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


#: options of the command line that are fields of TrainConfig under the same name
_FIELDS = (
    "data",
    "model",
    "init",
    "epochs_mse",
    "epochs_nll",
    "batch_size",
    "lr",
    "schedule",
    "warmup_steps",
    "lr_min",
    "clip",
    "seed",
    "device",
    "amp",
    "workers",
    "threads",
    "max_batches",
    "val_batches",
    "val_batch_size",
    "checkpoint_every",
    "log_every",
)


def _saved_config(out: Path) -> dict:
    """The configuration of the run in ``out``: its last.pt's, or, for a run that stopped before its first
    checkpoint, its config.json's (train() then starts it again from scratch, with a note)."""
    from ..checkpoint import load_checkpoint
    from ..errors import UserError
    from ..training import not_started, saved_run_config

    last = out / "last.pt"
    if not last.is_file():
        saved = saved_run_config(out) if not_started(out) else None
        if saved is None:
            raise UserError(f"nothing to resume: {last} does not exist")
        return saved
    try:
        return load_checkpoint(last, resumable=True)["config"]
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _model_from_init(given: dict) -> None:
    """``given``'s model and model_kwargs from the weights its --init names (read without running code); a
    --model that disagrees is a UserError, before anything is written."""
    from ..errors import RunError, UserError
    from ..training import read_init

    try:
        path, payload = read_init(given["init"])
    except RunError as exc:
        raise UserError(str(exc)) from None
    model = payload["model"]
    if "model" in given and given["model"] != model:
        raise UserError(
            f"--model {given['model']} disagrees with --init {given['init']}: {path} holds a {model} model "
            f"(leave --model out: it comes from the weights)"
        )
    given["model"] = model
    given["model_kwargs"] = payload.get("model_kwargs", {})


def build_config(args):
    """The TrainConfig of a parsed command line (for --resume: the run's, with the options given checked)."""
    from ..errors import UserError
    from ..training import RESUME_FREE, TrainConfig, check_resume

    given = {k: getattr(args, k) for k in _FIELDS if hasattr(args, k)}
    if "data" in given:
        given["data"] = str(given["data"])
    given["out"] = str(args.out)
    given["progress"] = not args.no_progress
    for name in ("workers", "threads", "max_batches", "val_batches"):
        if given.get(name) is not None and given[name] < (0 if name == "workers" else 1):
            raise UserError(
                f"--{name.replace('_', '-')} must be at least {0 if name == 'workers' else 1}; got {given[name]}"
            )
    if args.resume and "init" in given:
        raise UserError(
            "--init and --resume exclude each other: --resume continues the run in --out from its last.pt, "
            "--init starts a new run from other weights"
        )
    if "init" in given:
        _model_from_init(given)
    saved = _saved_config(args.out) if args.resume else {}
    stray = [f"--{k.replace('_', '-')}" for k in ("warmup_steps", "lr_min") if k in given]
    if stray and given.get("schedule", saved.get("schedule", "protocol")) == "protocol":
        raise UserError(f"{' and '.join(stray)} only apply to --schedule warmup-cosine (the protocol's lr is constant)")
    if args.resume:
        given_cfg = {**saved, **given}
        try:
            cfg = TrainConfig(**given_cfg)
        except (TypeError, ValueError) as exc:
            raise UserError(str(exc)) from None
        diff = [k for k in check_resume(saved, cfg) if k not in RESUME_FREE]
        if diff:
            detail = ", ".join(f"--{k.replace('_', '-')} {given.get(k)!r} (the run has {saved.get(k)!r})" for k in diff)
            raise UserError(
                f"{args.out} was trained with other options; resume with the run's options or leave them out: {detail}"
            )
        return cfg
    if "data" not in given:
        raise UserError("--data is required (except with --resume)")
    try:
        return TrainConfig(**given)
    except (TypeError, ValueError) as exc:  # TypeError: model_kwargs of an --init file the model does not take
        raise UserError(str(exc)) from None


def run(args) -> int:
    from ..errors import UserError
    from ..training import RunError, RunWarning, train
    from .hardware import bf16_warning

    V.check_out_dir(args.out)
    cfg = build_config(args)
    if not Path(cfg.data).is_dir():
        raise UserError(f"--data {cfg.data}: no such dataset directory")
    if cfg.amp == "bf16" and int(os.environ.get("RANK", "0")) == 0:
        slow = bf16_warning(cfg.device)
        if slow:
            warnings.warn(slow, UserWarning, stacklevel=1)

    shown = warnings.showwarning

    def show(message, category, *rest, **kw):  # a run's notes as one line each, not as a Python warning
        if not issubclass(category, RunWarning):
            return shown(message, category, *rest, **kw)
        print(f"pip-native train: {'warning' if 'validation' in str(message) else 'note'}: {message}", file=sys.stderr)

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", RunWarning)
            warnings.showwarning = show
            result = train(cfg, resume=args.resume)
    except RunError as exc:
        raise UserError(str(exc)) from None
    if int(os.environ.get("RANK", "0")) == 0:
        hist = result["history"]
        last = hist[-1] if hist else {}
        line = f"{cfg.out}: {cfg.model} trained {result['epoch']} epoch(s), {result['global_step']} steps"
        if "val_rmse" in last:
            r, (s1, s3, s5) = last["val_rmse"], SPEC.metric_steps()[[0, 2, -1]]  # 1, 3 and 5 s
            line += (
                f"; validation RMSE {r[s1]:.2f} / {r[s3]:.2f} / {r[s5]:.2f} m at 1 / 3 / 5 s, "
                f"NLL {last['val_nll'][s5]:.2f} nats/m^2 at 5 s"
            )
        print(line)
        best = "best" if "best" not in result else "= last: no validation split"
        print(
            f"checkpoints: {Path(cfg.out) / 'best.pt'} ({best}), {Path(cfg.out) / 'last.pt'} (last); "
            f"log: {Path(cfg.out) / 'log.csv'}"
        )
    return 0
