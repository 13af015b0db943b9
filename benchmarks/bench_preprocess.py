"""End-to-end preprocessing benchmark: a synthetic NGSIM .txt of >= 5 M rows, read, preprocessed, loaded.

    python benchmarks/bench_preprocess.py --json results/preprocess.json [--rows 5000000] [--data-dir DIR]

1. writes (or reuses, from --data-dir) an NGSIM-layout .txt at 10 Hz from :mod:`pip_native.data.synthetic`
   (6 lanes, 800 m, ~140 vehicles on the road at once, IDM car following, lane changes, braking episodes), in a
   child process so that its memory does not count;
2. times ``read_ngsim`` and ``preprocess`` (C++ kernels, default workers) separately, and the peak resident memory
   of the process (``getrusage`` maxrss) after them;
3. times the NumPy-twin backend and the C++ backend on the same subset (the first --numpy-rows input rows in time,
   one worker each, no source hashing) and checks that they write identical arrays;
4. times the loader on one core: ``DataLoader(PiPDataset(..., "train", plan), batch_size=64, shuffle=True,
   collate_fn=ds.collate)`` for plan "truth" and "fitted", in PiP samples per second.

Prints the JSON report (and writes it with --json). Goals on the project's 2-core machine: 5 M rows in <= 60 s
with <= 4 GB peak; the loader >= 5,000 samples/s on one core.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import emit_report, machine_info  # noqa: E402  (sets single-thread BLAS for the loader part)

GOALS = {"total_s_5M": 60.0, "peak_rss_gb": 4.0, "loader_samples_per_s": 5000.0}


def _peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux


def generate(path: Path, rows: int, seed: int) -> None:
    from pip_native.data.synthetic import write_ngsim_txt

    write_ngsim_txt(path, rows, seed=seed)


def _loader_rate(path: Path, plan: str, min_seconds: float, max_batches: int) -> dict:
    import torch
    from torch.utils.data import DataLoader

    from pip_native.data import PiPDataset

    torch.set_num_threads(1)
    ds = PiPDataset(path, split="train", plan=plan)
    loader = DataLoader(
        ds, batch_size=64, shuffle=True, collate_fn=ds.collate, generator=torch.Generator().manual_seed(0)
    )
    it = iter(loader)
    for _ in range(5):  # warm the page cache and the code paths
        next(it)
    n_samples = n_targets = n_nbrs = batches = 0
    t0 = time.perf_counter()
    for b in it:
        n_samples += b["sample_row"].shape[0]
        n_targets += b["target_row"].shape[0]
        n_nbrs += b["nbr_target"].shape[0]
        batches += 1
        if batches >= max_batches or (time.perf_counter() - t0 >= min_seconds and batches >= 20):
            break
    dt = time.perf_counter() - t0
    return {
        "batches": batches,
        "samples": n_samples,
        "seconds": dt,
        "samples_per_s": n_samples / dt,
        "targets_per_s": n_targets / dt,
        "targets_per_batch": n_targets / batches,
        "nbrs_per_batch": n_nbrs / batches,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, help="write the report here (it is printed either way)")
    ap.add_argument("--rows", type=int, default=5_000_000, help="input rows at 10 Hz (default 5,000,000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--data-dir", type=Path, help="keep the generated .txt here and reuse it on later runs")
    ap.add_argument("--workers", type=int, default=None, help="preprocess threads (default: one per core)")
    ap.add_argument(
        "--numpy-rows",
        type=int,
        default=50_000,
        help="input rows of the subset (a time window) timed with the NumPy backend (default 50,000)",
    )
    ap.add_argument("--loader-seconds", type=float, default=3.0, help="time each loader run at least this long")
    ap.add_argument("--keep", type=Path, help="move the dataset directory here instead of deleting it")
    ap.add_argument("--generate-only", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.generate_only:
        generate(args.generate_only, args.rows, args.seed)
        return 0

    work = Path(tempfile.mkdtemp(prefix="pip-bench-prep-"))
    try:
        data_dir = args.data_dir or work
        data_dir.mkdir(parents=True, exist_ok=True)
        src = data_dir / f"synthetic_highway_{args.rows}_s{args.seed}.txt"
        gen_s = None
        if not src.exists():
            t0 = time.perf_counter()
            subprocess.run(
                [
                    sys.executable,
                    __file__,
                    "--generate-only",
                    str(src),
                    "--rows",
                    str(args.rows),
                    "--seed",
                    str(args.seed),
                ],
                check=True,
            )
            gen_s = time.perf_counter() - t0
            print(f"[bench] generated {src} in {gen_s:.1f} s", file=sys.stderr)

        import numpy as np

        from pip_native.data import preprocess
        from pip_native.io import read_ngsim

        rss0 = _peak_rss_bytes()
        t0 = time.perf_counter()
        tracks = read_ngsim(src)
        t_read = time.perf_counter() - t0
        rss_read = _peak_rss_bytes()
        out = work / "dataset"
        t1 = time.perf_counter()
        manifest = preprocess(tracks, out, workers=args.workers, progress=False)
        t_prep = time.perf_counter() - t1
        total = time.perf_counter() - t0
        rss_peak = _peak_rss_bytes()
        c = manifest["counts"]
        size = sum(p.stat().st_size for p in out.iterdir())
        print(f"[bench] read {t_read:.1f} s, preprocess {t_prep:.1f} s", file=sys.stderr)
        n_in = len(tracks)
        fr = np.round(tracks.time * 10).astype(np.int64)
        on_road = float(np.bincount(fr - fr.min()).mean())
        lane_changes = int(
            np.count_nonzero((tracks.vehicle[1:] == tracks.vehicle[:-1]) & (tracks.lane[1:] != tracks.lane[:-1]))
        )

        # the NumPy backend against the C++ one on a time window holding about --numpy-rows rows
        order = np.argsort(tracks.time, kind="stable")
        t_cut = tracks.time[order[min(args.numpy_rows, n_in) - 1]]
        sub = tracks.take(tracks.time <= t_cut)
        del tracks
        sub_res = {}
        for backend in ("numpy", "cpp"):
            t2 = time.perf_counter()
            m = preprocess(sub, work / f"sub_{backend}", backend=backend, workers=1, sources=[], progress=False)
            sub_res[backend] = time.perf_counter() - t2
        same = all(
            (work / "sub_numpy" / f"{k}.npy").read_bytes() == (work / "sub_cpp" / f"{k}.npy").read_bytes()
            for k in m["arrays"]
        )

        loader = {plan: _loader_rate(out, plan, args.loader_seconds, 100_000) for plan in ("truth", "fitted")}

        report = {
            "machine": machine_info(),
            "input": {
                "file": src.name,
                "bytes": src.stat().st_size,
                "rows": n_in,
                "vehicles": int(manifest["roads"][0]["max_vehicle_id"]),
                "vehicles_on_road_mean": on_road,
                "lane_id_changes": lane_changes,
                "generate_s": gen_s,
            },
            "read_s": t_read,
            "preprocess_s": t_prep,
            "total_s": total,
            "rows_per_s": n_in / total,
            "preprocess_rows_per_s": n_in / t_prep,
            "workers": manifest["run"]["workers"],
            "rows_5hz": c["rows"],
            "samples": c["samples"],
            "targets": c["targets"],
            "nbrs": c.get("nbrs"),
            "lane_nbrs": c.get("lane_nbrs"),
            "dataset_bytes": size,
            "peak_rss_bytes": rss_peak,
            "peak_rss_gb": rss_peak / 2**30,
            "rss_before_read_gb": rss0 / 2**30,
            "peak_rss_after_read_gb": rss_read / 2**30,
            "numpy_backend": {
                "rows": len(sub),
                "numpy_s": sub_res["numpy"],
                "cpp_s": sub_res["cpp"],
                "numpy_rows_per_s": len(sub) / sub_res["numpy"],
                "cpp_rows_per_s": len(sub) / sub_res["cpp"],
                "speedup": sub_res["numpy"] / sub_res["cpp"],
                "identical_arrays": same,
            },
            "loader": loader,
        }
        scale = 5_000_000 / n_in
        report["goals"] = {
            "total_s_le_60_for_5M": {
                "goal": GOALS["total_s_5M"],
                "measured_scaled_to_5M": total * scale,
                "met": total * scale <= GOALS["total_s_5M"],
            },
            "peak_rss_le_4GB": {
                "goal": GOALS["peak_rss_gb"],
                "measured": rss_peak / 2**30,
                "met": rss_peak / 2**30 <= GOALS["peak_rss_gb"],
            },
            "loader_ge_5000_per_s": {
                "goal": GOALS["loader_samples_per_s"],
                "measured": {p: v["samples_per_s"] for p, v in loader.items()},
                "met": all(v["samples_per_s"] >= GOALS["loader_samples_per_s"] for v in loader.values()),
            },
        }
        if args.keep:
            if args.keep.exists():
                shutil.rmtree(args.keep)
            shutil.move(str(out), str(args.keep))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    emit_report(report, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
