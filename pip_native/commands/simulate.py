"""``pip-native simulate``: highway traffic from Eclipse SUMO, written in a raw dataset layout."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import validators as V


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..sim.run import FORMATS
    from ..sim.scenarios import SCENARIOS

    p = subparsers.add_parser(
        "simulate",
        help="simulate highway traffic with SUMO (the embedded default dataset)",
        description="Simulate a highway scenario with Eclipse SUMO (headless, 0.1 s steps, smooth lane changes, "
        "no teleports) and write the trajectories in the NGSIM .txt layout plus scenario.json. "
        "Needs the simulation extra: pip install 'pip_native[sim]'.",
        epilog="scenarios: " + "; ".join(f"{k}: {v.description}" for k, v in SCENARIOS.items()),
    )
    p.add_argument("--scenario", choices=sorted(SCENARIOS), default="merge", help="road and demand (default: merge)")
    p.add_argument(
        "--minutes",
        type=V.float_range(V.MINUTES_MIN, V.MINUTES_MAX),
        default=15.0,
        help=f"simulated minutes of recording, after the scenario's warm-up, {V.MINUTES_MIN:g} to "
        f"{V.MINUTES_MAX:g} (default: 15)",
    )
    p.add_argument(
        "--seed",
        type=V.int_range(0, V.SUMO_SEED_MAX, "a seed"),
        default=1,
        help="SUMO's random seed, 0 to 2**31-1, and the seed the drivers of a scenario with heterogeneous drivers ("
        + ", ".join(k for k, v in SCENARIOS.items() if v.heterogeneity)
        + ") are drawn from; the same seed gives the same file (default: 1)",
    )
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--format", choices=FORMATS, default="ngsim", help="raw layout of the output (default: ngsim)")
    p.add_argument("--keep-fcd", action="store_true", help="also keep SUMO's floating-car data (parquet) in OUT/sumo")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ..errors import UserError
    from ..sim import simulate

    if not args.minutes > 0:
        raise UserError(f"--minutes must be positive; got {args.minutes:g}")
    if not 0 <= args.seed < 2**31:
        raise UserError(f"--seed must be in [0, 2**31); got {args.seed}")
    V.check_out_dir(args.out)
    try:
        txt = simulate(
            args.scenario,
            args.minutes,
            args.seed,
            args.out,
            progress=not args.no_progress,
            fmt=args.format,
            keep_fcd=args.keep_fcd,
        )
    except (FileExistsError, PermissionError) as exc:
        raise UserError(str(exc)) from None
    meta = json.loads((txt.parent / "scenario.json").read_text())
    print(
        f"{txt}: {meta['vehicles']} vehicles ({meta['cars']} cars, {meta['trucks']} trucks), {meta['rows']} rows, "
        f"{meta['lane_changes']['left'] + meta['lane_changes']['right']} lane changes, "
        f"{meta['minutes']:g} simulated minutes of {meta['scenario']} (SUMO {meta['sumo_version']}, "
        f"seed {meta['seed']})"
    )
    return 0
