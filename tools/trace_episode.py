"""One closed-loop episode traced cycle by cycle: what the planner saw, kept and chose.

    python tools/trace_episode.py --scenario lanedrop --seed 7009
    python tools/trace_episode.py --scenario weave --seed 7059 --from 180 --to 192 --jsonl trace.jsonl
    python tools/trace_episode.py --scenario lanedrop --seed 7009 --no-merge-speed   # the planner without the rule

Runs the episode of ``pip-native closed-loop`` for one seed (the same scenario, configuration and planner, the
shipped weights of --model) with a wrapper around the planner that records every cycle: the time, the ego's
state (lateral x, longitudinal y, speed, acceleration) and lane, the candidates the planner scored (after the
safe-gap rule's pruning) and how many of them change lanes, the choice (lane offset, target speed, risk, its
lane-end part, cost) and the lowest-risk lane change (risk, safe-gap margin, target speed). Prints one line per
cycle (every --every-th, within --from/--to seconds of simulation time), and the episode's outcome at the end;
--jsonl also writes every recorded cycle as one JSON object per line. Needs the simulation extra.

This is how the failures in docs/closed_loop.md were traced.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from pip_native import _atomic
from pip_native.commands import validators as V

#: the outcome keys printed at the end
OUTCOME = ("seed", "outcome", "merge_success", "progress_m", "collided_with", "collision_kind", "collision_fault")


def cycle_record(scene, result) -> dict:
    """What one planning cycle saw and chose (JSON-ready); ``result`` a PlanResult, or a result without a
    choice (``choice`` < 0: the loop brakes in lane)."""
    x, _, _, y, v, a = (float(s) for s in scene.ego_state)
    row = {
        "t": round(float(scene.time), 3),
        "x": round(x, 3),
        "y": round(y, 3),
        "v": round(v, 3),
        "a": round(a, 3),
        "lane": int(scene.current_lane),
        "candidates": int(getattr(result, "n_candidates", 0)),
        "choice": None,
        "best_change": None,
    }
    if getattr(result, "choice", -1) < 0:
        return row
    lat, s, c = result.lattice, result.scores, result.choice
    change = lat.lane_offset != 0
    margin = s.terms.get("gap_margin")
    row["changes"] = int(change.sum())
    row["changes_in_gap"] = int((change & (margin >= 0)).sum()) if margin is not None else row["changes"]

    def describe(i: int) -> dict:
        d = {
            "lane_offset": int(lat.lane_offset[i]),
            "target_speed": round(float(lat.target_speed[i]), 2),
            "risk": round(float(s.terms["risk"][i]), 4),
            "lane_end": round(float(s.terms["lane_end"][i]), 4),
            "cost": round(float(s.cost[i]), 4),
        }
        if margin is not None:
            d["gap_margin"] = round(float(margin[i]), 2) if math.isfinite(margin[i]) else None
        return d

    row["choice"] = describe(c)
    if change.any():
        row["best_change"] = describe(int(np.flatnonzero(change)[np.argmin(s.terms["risk"][change])]))
    return row


def format_record(r: dict) -> str:
    """One printed line of a :func:`cycle_record`."""
    line = (
        f"t={r['t']:8.1f} x={r['x']:6.2f} y={r['y']:8.1f} v={r['v']:5.2f} a={r['a']:5.2f} lane={r['lane']}"
        f" N={r['candidates']}"
    )
    c = r["choice"]
    if c is None:
        return line + " no candidate: brake in lane"
    line += f" changes={r['changes']} (gap ok {r['changes_in_gap']})"
    line += f" | choice off={c['lane_offset']:+d} vT={c['target_speed']:.1f} risk={c['risk']:.3f}"
    line += f" lane_end={c['lane_end']:.3f} cost={c['cost']:.2f}"
    b = r["best_change"]
    if b is not None:
        gm = "-" if b.get("gap_margin") is None else f"{b['gap_margin']:.1f}"
        line += f" | best change off={b['lane_offset']:+d} risk={b['risk']:.3f} gap={gm} vT={b['target_speed']:.1f}"
    return line


class Tracer:
    """A planner wrapper: plans with ``planner`` and hands :func:`cycle_record` of every cycle to ``record``."""

    def __init__(self, planner, record):
        self.planner, self.record = planner, record

    def plan(self, scene):
        result = self.planner.plan(scene)
        self.record(cycle_record(scene, result))
        return result


def build_parser() -> argparse.ArgumentParser:
    from pip_native.sim.scenarios import SCENARIOS

    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", default="merge", choices=sorted(SCENARIOS), help="default: merge")
    p.add_argument("--seed", type=V.int_range(0, V.SUMO_SEED_MAX, "a SUMO seed"), default=1)
    p.add_argument("--model", default="pip", help="shipped weights (pip, pip-noplan, cv ...; default: pip)")
    p.add_argument("--from", dest="t0", type=V.float_range(0.0, 1e6), default=0.0, help="first time printed [s]")
    p.add_argument("--to", dest="t1", type=V.float_range(0.0, 1e6), default=1e6, help="last time printed [s]")
    p.add_argument("--every", type=V.int_range(1, 10**6), default=1, help="print every N-th cycle (default: 1)")
    p.add_argument(
        "--max-time",
        type=V.float_range(0.0, 3600.0, lo_open=True),
        default=None,
        help="seconds of planner control (default: the closed loop's 40)",
    )
    p.add_argument("--quick", action="store_true", help="the closed loop's --quick episode and lattice")
    p.add_argument("--no-merge-speed", action="store_true", help="the planner without the merge-speed rule")
    p.add_argument("--jsonl", type=Path, default=None, help="also write every recorded cycle here (JSON lines)")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.t1 < args.t0:
        raise SystemExit(f"--to ({args.t1}) must not be before --from ({args.t0})")
    if args.jsonl is not None:
        V.check_out_file(args.jsonl, "--jsonl")
    from dataclasses import replace

    from pip_native import closedloop as cl
    from pip_native import pretrained
    from pip_native.closedloop.merge import QUICK_LATTICE, make_planner
    from pip_native.closedloop.runner import run_episode
    from pip_native.sim.scenarios import get_scenario

    if args.model not in pretrained.available():
        raise SystemExit(f"--model {args.model!r} is not a shipped model; choose one of {pretrained.available()}")
    config = replace(cl.QUICK if args.quick else cl.EpisodeConfig(), scenario=args.scenario)
    if args.max_time is not None:
        config = replace(config, max_time=args.max_time)
    sc = get_scenario(args.scenario)
    planner = make_planner(
        pretrained.load(args.model), sc, lattice=QUICK_LATTICE if args.quick else None, speed_limit=config.speed_limit
    )
    planner.planner.merge_speed_cap = not args.no_merge_speed
    rows, seen = [], [0]

    def record(row):
        if args.t0 <= row["t"] <= args.t1:
            if seen[0] % args.every == 0:
                print(format_record(row), flush=True)
            seen[0] += 1
            rows.append(row)

    out = run_episode(Tracer(planner, record), args.seed, config)
    print(json.dumps({k: out.get(k) for k in OUTCOME}))
    if args.jsonl is not None:
        text = "".join(json.dumps(r) + "\n" for r in rows)
        _atomic.write_text(args.jsonl, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
