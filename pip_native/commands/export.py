"""``pip-native export``: the small weights file of a training checkpoint (see :mod:`pip_native.pretrained`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

EPILOG = """\
The file is a safetensors file: its state dict (floating-point tensors in --dtype; integer buffers as they are)
and, as JSON in its header, the model's name and constructor arguments, the training configuration, the dataset
manifest's hash, the epoch / step / validation history, --description and --metrics when given, and a SHA-256
of the tensors that every load verifies; no optimiser or RNG state (it cannot resume a run), no machine paths.
Load it with pip_native.pretrained.load_file(FILE) or evaluate it with `pip-native evaluate --checkpoint FILE`;
saved as pip_native/weights/NAME.safetensors it ships with the package: pip_native.load_pretrained("NAME").

examples:
  pip-native export --checkpoint runs/pip/best.pt --out pip.safetensors
  pip-native export --checkpoint runs/cs/best.pt --out pip_native/weights/cslstm.safetensors \\
      --metrics results.json --description "CS-LSTM, 15 epochs on NGSIM US-101 (all three periods)"
  pip-native export --checkpoint runs/pip/best.pt --out pip-fp32.safetensors --dtype float32
"""


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "export",
        help="write the small, float16 weights file of a training checkpoint (pretrained weights)",
        description="Export the weights of a checkpoint of `pip-native train` (best.pt or last.pt) to a small "
        "file that pip_native.pretrained loads: float16 by default, about half the size of the "
        "weights in float32, with the training configuration and dataset hash, without the "
        "optimiser.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--checkpoint",
        type=Path,
        required=True,
        metavar="CKPT",
        help="training checkpoint to export (RUN/best.pt or RUN/last.pt of `pip-native train`)",
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="FILE",
        help="weights file to write (replaced, atomically, if it exists)",
    )
    p.add_argument(
        "--dtype",
        choices=("float16", "float32"),
        default="float16",
        help="dtype of the stored floating-point tensors (default: float16; loading casts them back to float32)",
    )
    p.add_argument(
        "--description",
        default=None,
        metavar="TEXT",
        help="free text stored with the weights (what the model was trained on, how)",
    )
    p.add_argument(
        "--metrics",
        type=Path,
        default=None,
        metavar="JSON",
        help="a JSON file to store with the weights, e.g. what `pip-native evaluate --json` wrote",
    )
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ..errors import UserError
    from ..pretrained import export_weights
    from .validators import check_out_file

    extra = {}
    if args.description is not None:
        extra["description"] = args.description
    if args.metrics is not None:
        try:
            extra["metrics"] = json.loads(args.metrics.read_text())
        except (OSError, ValueError) as exc:
            raise UserError(f"--metrics {args.metrics}: cannot read it as JSON: {exc}") from None
    if args.out.resolve() == args.checkpoint.resolve():
        raise UserError("--out is the checkpoint itself; write the weights to another file")
    check_out_file(args.out)
    try:
        meta = export_weights(args.checkpoint, args.out, dtype=args.dtype, extra=extra)
    except (ValueError, KeyError, RuntimeError) as exc:
        raise UserError(f"--checkpoint {args.checkpoint}: {exc}") from None
    except OSError as exc:
        raise UserError(f"--out {args.out}: cannot write it: {exc.strerror or exc}") from None
    state = meta["state"]
    trained = (
        f", trained {state['epoch']} epoch(s) / {state['global_step']} steps"
        if "epoch" in state and "global_step" in state
        else ""
    )
    on = f" on {meta['dataset']}" if meta.get("dataset") else ""
    print(
        f"wrote {args.out}: {meta['model']}, {meta['parameters']:,} values in {meta['dtype']}, "
        f"{meta['size_bytes'] / 1e6:.2f} MB{trained}{on}"
    )
    return 0
