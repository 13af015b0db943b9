"""``pip-native demo``: the main job, from nothing to a results report."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import validators as V

EPILOG = """\
Steps: (1) simulate the embedded SUMO scenarios (merge and lanedrop, 4 minutes each) with seed 101, which the
shipped models were not trained on; (2) preprocess them into a test-only dataset, a sample every 20 s per ego
(about 1,100 target vehicles; --full: every 2 s, ten times the samples); (3) evaluate the shipped pretrained
models (PiP, PiP-noPlan, PiP-noFusion, CS-LSTM) and the constant-velocity baseline on it (RMSE and NLL at 1-5 s,
each with a 95 % confidence interval from a bootstrap over the target vehicles); (4) run planning cycles with PiP
on a merge out of the on-ramp, a slow leader and a lane change on the main road, each scene the first of up to 8
(--quick: 3) of its kind (a sample every second per ego) whose planned choice shows what it is named for, with
what-if figures (the risk split into its collision and lane-end parts, lane ends marked) and a GIF; each scene's
cycle time is the median of 5 (--quick: 3) cycles after an untimed warm-up call. The stage times are printed at the end and kept in
summary.json.

Time of the default run on a 2-core machine:
  DEFAULT_TIME.
--full evaluates ten times the samples (it was the default before, at 637 s); --quick (1 minute of the merge
scenario, a few batches, one scene) takes well under a minute.

Writes into DIR: report.md (tables and figures), results.json (every metric and its interval), summary.json
(settings, stage timings, planning outcomes), rmse_horizon.png, plans/ (what-if PNGs, plan JSONs, a GIF), raw/
(the simulated NGSIM-format trajectories), data/ (the preprocessed dataset) and data-scenes/ (the same traffic
with a sample every second per ego, where the planning scenes are looked for; not with --quick).

Needs the simulation extra: pip install 'pip_native[sim]'.

examples:
  pip-native demo --out demo
  pip-native demo --out /tmp/demo-quick --quick
  pip-native demo --out demo-full --full
"""

#: the default run's measured wall time, shown in --help (and the README)
DEFAULT_TIME = "168 s on an idle 2-core AMD EPYC VM; 166-185 s while other work shared it (1 torch thread, 2026-12-18)"
EPILOG = EPILOG.replace("DEFAULT_TIME", DEFAULT_TIME)


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "demo",
        help="the main job: simulate, preprocess, evaluate the shipped models, plan, write a report",
        description="Simulate test traffic with SUMO, evaluate the shipped pretrained predictors against constant "
        "velocity, plan on telling scenes and write a report with figures and the JSON behind it.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="report directory (created)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="a small, fast run (tests, a first look)")
    size.add_argument(
        "--full",
        action="store_true",
        help="evaluate on a sample every 2 s per ego instead of every 20 s (ten times the samples)",
    )
    p.add_argument(
        "--minutes",
        type=V.float_range(V.MINUTES_MIN, V.MINUTES_MAX),
        default=None,
        metavar="M",
        help=f"simulated minutes per scenario, {V.MINUTES_MIN:g} to {V.MINUTES_MAX:g} (default: 4, quick: 1)",
    )
    p.add_argument(
        "--seed",
        type=V.int_range(0, V.SUMO_SEED_MAX, "a seed"),
        default=None,
        metavar="SEED",
        help="SUMO seed of the test traffic, 0 to 2**31-1 (default: 101)",
    )
    p.add_argument(
        "--threads",
        type=V.threads,
        default=None,
        metavar="N",
        help=f"torch threads, 1 to {V.THREADS_MAX} (default: 1, which was 4-5x faster than 2 on a "
        f"2-core machine shared with other work)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    import torch

    from ..showcase import DEMO_SEED, format_stages, run_demo

    torch.set_num_threads(args.threads or 1)
    V.check_out_dir(args.out)
    summary = run_demo(
        args.out,
        quick=args.quick,
        full=args.full,
        minutes=args.minutes,
        seed=DEMO_SEED if args.seed is None else args.seed,
        progress=not args.no_progress,
    )
    st = summary["stages"]
    print(
        f"\ndone in {st['total_s']:.0f} s: {summary['samples']} test samples, models "
        f"{', '.join(['CV'] + [m for m in summary['models'] if m != 'CV'])}; "
        f"{len(summary['plans'])} planning scene(s)"
    )
    print(f"stages: {format_stages(st)}; CPU time {summary['cpu_s']:.0f} s")
    for note in summary["notes"]:
        print(f"note: {note}")
    print(f"report: {args.out / 'report.md'}")
    return 0
