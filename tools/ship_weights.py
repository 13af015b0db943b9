"""Export trained runs as the package's shipped weights (pip_native/weights/<name>.safetensors).

    python tools/ship_weights.py --runs /work/exp/runs --train-data /work/exp/data/train \
        --results /work/exp/results.json --description "SUMO merge + lanedrop, seeds 1 and 2, 15 min each"

For each model name, RUNS/<name>/best.pt is exported in float16 (see pip_native.pretrained.export_weights) with
its test metrics (from the evaluate JSON, matched by model name) and the description. The constant-velocity
baseline is calibrated on the training split of --train-data and shipped as cv.safetensors (float32: two 25-step
sigmas).

    python tools/ship_weights.py --convert pip_native/weights/*.pt

converts weights files of version 1 (torch files, read with weights_only=True) to safetensors beside them, with
the same tensors bit for bit (verified after writing) and the same metadata, absolute paths cut to their last
component; the old file is left for the caller to remove.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from pip_native.checkpoint import (
    FORMAT,
    VERSION,
    WEIGHTS_VERSION,
    file_sha256,
    finite_or_none,
    load_weights,
    save_atomic,
    save_weights,
)
from pip_native.data import PiPDataset
from pip_native.models import ConstantVelocity
from pip_native.pretrained import SUFFIX, WEIGHTS_DIR, _no_paths, export_weights

NAMES = {"pip": "PiP", "pip-noplan": "PiP-noPlan", "pip-nofusion": "PiP-noFusion", "cslstm": "CS-LSTM"}


def convert(old: Path, new: Path) -> dict:
    """Rewrite the version-1 weights file ``old`` as the safetensors file ``new``; raises unless every tensor
    reads back equal bit for bit (same dtype, shape and bytes). Returns the new file's metadata."""
    w = load_weights(old)
    if w.get("version") != 1:
        raise ValueError(f"{old} is a weights file of version {w.get('version')}, not 1: nothing to convert")
    sd = w.pop("state_dict")
    meta = {
        **w,
        "version": WEIGHTS_VERSION,
        "config": _no_paths(w.get("config")),
        "dataset": Path(w["dataset"]).name if w.get("dataset") else None,
    }
    save_weights(finite_or_none(meta), sd, new)
    back = load_weights(new)
    assert set(back["state_dict"]) == set(sd), f"{new}: other tensor names"
    for k, v in sd.items():
        b = back["state_dict"][k]
        if (
            b.dtype != v.dtype
            or b.shape != v.shape
            or b.reshape(-1).view(torch.uint8).numpy().tobytes() != v.reshape(-1).view(torch.uint8).numpy().tobytes()
        ):
            raise AssertionError(f"{new}: tensor {k!r} differs from {old}")
    return back


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--convert",
        nargs="+",
        type=Path,
        default=None,
        metavar="OLD.pt",
        help="convert version-1 weights files to safetensors beside them (nothing else is done)",
    )
    ap.add_argument("--runs", type=Path)
    ap.add_argument("--models", nargs="+", default=list(NAMES))
    ap.add_argument("--train-data", type=Path, help="dataset whose training split calibrates CV")
    ap.add_argument("--results", type=Path, default=None, help="evaluate --json output with the test metrics")
    ap.add_argument("--description", default="")
    ap.add_argument("--out", type=Path, default=WEIGHTS_DIR)
    args = ap.parse_args(argv)
    if args.convert:
        for old in args.convert:
            new = old.with_suffix(SUFFIX)
            meta = convert(old, new)
            print(
                f"{old} -> {new}: {len(meta['state_dict'])} tensors equal bit for bit, "
                f"tensors_sha256 {meta['tensors_sha256'][:16]}...",
                file=sys.stderr,
            )
        return 0
    if args.runs is None or args.train_data is None:
        ap.error("--runs and --train-data are required (unless --convert)")
    metrics = json.loads(args.results.read_text())["metrics"] if args.results else {}
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.models:
        ckpt = args.runs / name / "best.pt"
        m = metrics.get(NAMES.get(name, name), {})
        extra = {
            "description": args.description,
            "test_metrics": {k: m[k] for k in ("rmse", "nll", "nll_ft2", "agent_rmse") if k in m},
        }
        info = export_weights(ckpt, args.out / f"{name}{SUFFIX}", "float16", extra=extra)
        print(
            f"{name}: {info['size_bytes'] / 1e6:.1f} MB, {info['parameters']} values, "
            f"epoch {info['state'].get('epoch')}, step {info['state'].get('global_step')}",
            file=sys.stderr,
        )
    # the constant-velocity baseline, calibrated on the training data
    train = PiPDataset(args.train_data, "train", plan="fitted")
    cv = ConstantVelocity()
    bs = 256
    cv.calibrate(
        train.collate([train[i] for i in range(s, min(s + bs, len(train)))])
        for s in range(0, min(len(train), 50 * bs), bs)
    )
    tmp = args.out / ".cv-checkpoint.pt"
    save_atomic(
        {
            "format": FORMAT,
            "version": VERSION,
            "model": "cv",
            "model_kwargs": {},
            "state_dict": cv.state_dict(),
            "config": {"calibrated_on": args.train_data.name, "batches": 50},
            "dataset": str(args.train_data),
            "manifest_sha256": file_sha256(args.train_data / "manifest.json"),
            "state": {},
        },
        tmp,
    )
    try:
        m = metrics.get("CV", {})
        export_weights(
            tmp,
            args.out / f"cv{SUFFIX}",
            "float32",
            extra={
                "description": f"constant velocity, sigma(t) = RMS error on the training split; {args.description}",
                "test_metrics": {k: m[k] for k in ("rmse", "nll", "nll_ft2", "agent_rmse") if k in m},
            },
        )
    finally:
        tmp.unlink(missing_ok=True)
    print(f"cv: sigma at 5 s {cv.sigma[-1].tolist()}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    torch.set_num_threads(1)
    sys.exit(main())
