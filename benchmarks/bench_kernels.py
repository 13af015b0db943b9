"""Times every C++ kernel against the fastest NumPy formulation and the well-known library for the job.

    python benchmarks/bench_kernels.py --json results/kernels.json [--quick] [--only grid,collision]

Writes {"machine": ..., "kernels": {NAME: {"items", "cpp_s", "numpy_s", "speedup", "peers": {PEER: s}, ...}}}.
Single thread throughout (see _timing.py). --quick shrinks every input about 50x, for smoke tests.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import emit_report, machine_info  # noqa: E402

AREAS = ["tracks", "grid", "polynomial", "collision", "risk", "lattice"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, help="write the report here (it is printed either way)")
    ap.add_argument("--quick", action="store_true", help="small inputs (smoke test), not for the README")
    ap.add_argument("--only", default=",".join(AREAS), help=f"comma-separated areas of {AREAS}")
    args = ap.parse_args(argv)
    areas = [a.strip() for a in args.only.split(",") if a.strip()]
    unknown = sorted(set(areas) - set(AREAS))
    if unknown:
        ap.error(f"unknown area(s) {unknown}; choose from {AREAS}")
    report = {"machine": machine_info(), "quick": args.quick, "kernels": {}}
    for area in areas:
        t0 = time.perf_counter()
        module = importlib.import_module(f"kernels_{area}")
        report["kernels"].update(module.bench(quick=args.quick))
        print(f"[bench] {area}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    emit_report(report, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
