"""``pip-native preprocess``: raw NGSIM or highD files -> a training-ready dataset directory."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from . import validators as V

#: the largest --stride: one sample every 200 s
STRIDE_MAX = 1000


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "preprocess",
        help="turn raw NGSIM / highD tracks into a training-ready dataset directory",
        description="Read NGSIM (.txt or the portal CSV export) or highD recordings, resample them to 5 Hz, find "
        "every sample (ego with 3 s of history and 5 s of future), its targets (vehicles in the ego's "
        "25 x 5 grid with 3 s of history), their neighbours (PiP 25 x 5 and CS-LSTM 13 x 3 grids) "
        "and maneuver labels, split by vehicle id per recording (70/10/20), and write memory-mappable "
        ".npy arrays and manifest.json to OUT. The output appears only once complete.",
    )
    p.add_argument("--source", choices=("ngsim", "highd"), required=True, help="raw format of PATH")
    p.add_argument(
        "paths",
        nargs="+",
        type=Path,
        metavar="PATH",
        help="ngsim: trajectory files; highd: folders holding NN_tracks.csv, NN_tracksMeta.csv, "
        "NN_recordingMeta.csv (or those files)",
    )
    p.add_argument("--out", type=Path, required=True, help="dataset directory to write")
    p.add_argument(
        "--location",
        help="ngsim: the location to read (us-101, i-80, peachtree, lankershim); needed "
        "for a portal export holding several",
    )
    p.add_argument(
        "--recordings", type=V.recordings, help="highd: comma-separated recording numbers to read (default: all found)"
    )
    p.add_argument(
        "--grid",
        choices=("pip", "lane", "both"),
        default="both",
        help="neighbour grids to write: pip (25 x 5, PiP), lane (13 x 3, CS-LSTM) or both (default)",
    )
    p.add_argument(
        "--workers", type=V.threads, default=None, help=f"threads, 1 to {V.THREADS_MAX} (default: one per core)"
    )
    p.add_argument(
        "--stride",
        type=V.int_range(1, STRIDE_MAX),
        default=1,
        metavar="K",
        help=f"keep samples every K-th 5 Hz frame, 1 to {STRIDE_MAX} (default 1: every 0.2 s)",
    )
    p.add_argument(
        "--split",
        default="70/10/20",
        metavar="TRAIN/VAL/TEST",
        help="percentages of each recording's vehicle-id range for train, validation and test "
        "(default 70/10/20, the protocol's; 0/0/100 makes a test-only dataset)",
    )
    p.add_argument(
        "--backend",
        choices=("cpp", "numpy"),
        default="cpp",
        help="cpp (default) or the slow NumPy twins of the kernels (for checking)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it is an existing dataset")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ..data import preprocess
    from ..data.preprocessing import check_split
    from ..errors import UserError
    from ..io import FormatError, read_highd, read_ngsim

    split = tuple(args.split.replace(",", "/").split("/"))
    try:
        check_split(split)  # before reading: a typo costs nothing
    except ValueError as exc:
        raise UserError(f"--split: {exc}") from None
    if args.source == "highd" and args.location is not None:
        raise UserError("--location applies to --source ngsim only")
    if args.source == "ngsim" and args.recordings is not None:
        raise UserError("--recordings applies to --source highd only")
    for path in args.paths:
        if not path.exists():
            raise UserError(f"{path}: no such file or folder")
    out = args.out
    V.check_out_dir(out)
    if (out.exists() or out.is_symlink()) and not args.overwrite:
        raise UserError(f"{out} exists; pass --overwrite to replace it")

    t0 = time.perf_counter()
    try:
        if args.source == "ngsim":
            for path in args.paths:
                if path.is_dir():
                    raise UserError(
                        f"{path} is a folder; --source ngsim reads trajectory files (.txt or .csv). "
                        f"Is it a highD folder (--source highd)?"
                    )
            tracks = read_ngsim(args.paths, location=args.location)
        else:
            tracks = read_highd(args.paths, recordings=args.recordings)
    except (FormatError, ValueError, FileNotFoundError) as exc:
        raise UserError(f"cannot read the {args.source} input: {exc}") from None
    t_read = time.perf_counter() - t0
    try:
        manifest = preprocess(
            tracks,
            out,
            grid=args.grid,
            workers=args.workers,
            stride=args.stride,
            split=split,
            backend=args.backend,
            overwrite=args.overwrite,
            progress=False if args.no_progress else None,
        )
    except FileExistsError as exc:
        raise UserError(f"{exc.filename}: {exc.strerror}") from None
    except ValueError as exc:
        raise UserError(str(exc)) from None
    c = manifest["counts"]
    print(
        f"{out}: {c['samples']['all']} samples ({c['samples']['train']} train, {c['samples']['val']} val, "
        f"{c['samples']['test']} test), {c['targets']['all']} targets, {c['rows']} rows at 5 Hz from "
        f"{c['rows_in']} input rows of {len(manifest['roads'])} road(s) "
        f"(read {t_read:.1f} s, total {time.perf_counter() - t0:.1f} s)"
    )
    # maneuver classes of the targets, per split: what the models will learn from
    for split in ("train", "val", "test"):
        lat, lon = c["lateral"][split], c["longitudinal"][split]
        print(
            f"  {split:5s} targets: lateral "
            + ", ".join(f"{k} {v}" for k, v in lat.items())
            + "; longitudinal "
            + ", ".join(f"{k} {v}" for k, v in lon.items())
        )
    return 0
