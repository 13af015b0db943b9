"""Export trained runs as the package's shipped weights (pip_native/weights/<name>.pt).

    python tools/ship_weights.py --runs /work/exp/runs --train-data /work/exp/data/train \
        --results /work/exp/results.json --description "SUMO merge + lanedrop, seeds 1 and 2, 15 min each"

For each model name, RUNS/<name>/best.pt is exported in float16 (see pip_native.pretrained.export_weights) with
its test metrics (from the evaluate JSON, matched by model name) and the description. The constant-velocity
baseline is calibrated on the training split of --train-data and shipped as cv.pt (float32: two 25-step sigmas).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from pip_native.checkpoint import FORMAT, VERSION, file_sha256, save_atomic
from pip_native.data import PiPDataset
from pip_native.models import ConstantVelocity
from pip_native.pretrained import WEIGHTS_DIR, export_weights

NAMES = {"pip": "PiP", "pip-noplan": "PiP-noPlan", "pip-nofusion": "PiP-noFusion", "cslstm": "CS-LSTM"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--models", nargs="+", default=list(NAMES))
    ap.add_argument("--train-data", type=Path, required=True, help="dataset whose training split calibrates CV")
    ap.add_argument("--results", type=Path, default=None, help="evaluate --json output with the test metrics")
    ap.add_argument("--description", default="")
    ap.add_argument("--out", type=Path, default=WEIGHTS_DIR)
    args = ap.parse_args(argv)
    metrics = json.loads(args.results.read_text())["metrics"] if args.results else {}
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.models:
        ckpt = args.runs / name / "best.pt"
        m = metrics.get(NAMES.get(name, name), {})
        extra = {"description": args.description,
                 "test_metrics": {k: m[k] for k in ("rmse", "nll", "nll_ft2", "agent_rmse") if k in m}}
        info = export_weights(ckpt, args.out / f"{name}.pt", "float16", extra=extra)
        print(f"{name}: {info['size_bytes'] / 1e6:.1f} MB, {info['parameters']} values, "
              f"epoch {info['state'].get('epoch')}, step {info['state'].get('global_step')}", file=sys.stderr)
    # the constant-velocity baseline, calibrated on the training data
    train = PiPDataset(args.train_data, "train", plan="fitted")
    cv = ConstantVelocity()
    bs = 256
    cv.calibrate(train.collate([train[i] for i in range(s, min(s + bs, len(train)))])
                 for s in range(0, min(len(train), 50 * bs), bs))
    tmp = args.out / ".cv-checkpoint.pt"
    save_atomic({"format": FORMAT, "version": VERSION, "model": "cv", "model_kwargs": {},
                 "state_dict": cv.state_dict(), "config": {"calibrated_on": str(args.train_data), "batches": 50},
                 "dataset": str(args.train_data),
                 "manifest_sha256": file_sha256(args.train_data / "manifest.json"), "state": {}}, tmp)
    try:
        m = metrics.get("CV", {})
        export_weights(tmp, args.out / "cv.pt", "float32", extra={
            "description": f"constant velocity, sigma(t) = RMS error on the training split; {args.description}",
            "test_metrics": {k: m[k] for k in ("rmse", "nll", "nll_ft2", "agent_rmse") if k in m}})
    finally:
        tmp.unlink(missing_ok=True)
    print(f"cv: sigma at 5 s {cv.sigma[-1].tolist()}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    torch.set_num_threads(1)
    sys.exit(main())
