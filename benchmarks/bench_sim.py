"""Times the SUMO scenarios end to end: plain XML, netconvert, sumo (parquet FCD), conversion, NGSIM text.

    python benchmarks/bench_sim.py --json results/sim.json [--minutes 15] [--seed 1] [--scenarios merge,lanedrop]

Writes {"machine": ..., "sumo_version": ..., "scenarios": {NAME: {"minutes", "wall_s", "sim_minutes_per_s",
"rows", "rows_per_s", "bytes", "vehicles", "lane_changes", "stages_s": {...}}}}. The simulated time includes the
scenario's unrecorded warm-up only in "simulated_s"; "sim_minutes_per_s" counts recorded minutes. SUMO is single
threaded; so is the conversion.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import emit_report, machine_info  # noqa: E402


def bench_one(scenario: str, minutes: float, seed: int, work: Path) -> dict:
    from pip_native.sim import SCENARIOS, simulate

    out = work / scenario
    t0 = time.perf_counter()
    txt = simulate(scenario, minutes, seed, out, progress=False)
    wall = time.perf_counter() - t0
    meta = json.loads((out / "scenario.json").read_text())
    stages = json.loads((out / "sumo" / "timings.json").read_text())
    lc = meta["lane_changes"]
    return {
        "minutes": minutes,
        "seed": seed,
        "simulated_s": SCENARIOS[scenario].warmup + 60 * minutes,
        "wall_s": round(wall, 3),
        "sim_minutes_per_s": round(minutes / wall, 3),
        "rows": meta["rows"],
        "rows_per_s": round(meta["rows"] / wall),
        "bytes": txt.stat().st_size,
        "vehicles": meta["vehicles"],
        "cars": meta["cars"],
        "trucks": meta["trucks"],
        "lane_changes": lc["left"] + lc["right"],
        "lane_changes_left": lc["left"],
        "lane_changes_right": lc["right"],
        "sumo_statistics": meta["sumo_statistics"],
        "stages_s": stages,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, help="write the report here (it is printed either way)")
    ap.add_argument("--minutes", type=float, default=15.0, help="recorded minutes per scenario (default 15)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scenarios", default="merge,lanedrop", help="comma-separated scenario names")
    args = ap.parse_args(argv)

    from pip_native.sim import SCENARIOS, sumo_version

    names = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    unknown = sorted(set(names) - set(SCENARIOS))
    if unknown:
        ap.error(f"unknown scenario(s) {unknown}; choose from {sorted(SCENARIOS)}")
    report = {"machine": machine_info(), "sumo_version": sumo_version(), "scenarios": {}}
    with tempfile.TemporaryDirectory(prefix="bench-sim-") as tmp:
        for name in names:
            rec = bench_one(name, args.minutes, args.seed, Path(tmp))
            report["scenarios"][name] = rec
            print(
                f"[bench] {name}: {rec['wall_s']:.1f} s for {args.minutes:g} min "
                f"({rec['rows']} rows, {rec['vehicles']} vehicles)",
                file=sys.stderr,
            )
    emit_report(report, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
