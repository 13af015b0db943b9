"""Planning-cycle latency: generate candidates + predict every target under each + collision risk + cost.

For N = 1, 16, 64, 256 candidates and a scene of 8 targets (a 4-lane highway at 25-30 m/s, each target with its
own neighbours), on the CPU:

- the batched cycle (:class:`pip_native.planning.Planner`: the observation side encoded once, all candidates'
  plan branch, fusion and decoder in one batch), median and p95 over repeats, with the time per stage (lattice,
  encode, plan, fusion, decode, cost);
- the same prediction one candidate at a time through the model's forward (the baseline);
- fp32, and bf16 autocast where the CPU has bf16 units (AMX / AVX-512-BF16);
- decoding only the maneuver modes with probability >= min_prob (default 0.01) and all six, with what skipping
  changes (largest difference of the most probable mode's mean, share of modes decoded).

N candidates: the default lattice of the scene's ego (about 100-150 kept) cut or repeated to N, so that every N
runs the real lattice, prediction and cost, every one of the N predicted (the safe-gap rule is computed but
does not prune: ``GapOptions(prune=False)``). Weights: a checkpoint or shipped model (--model), else the shipped
"pip" when there is one, else random weights (mode probabilities then are near uniform, so min_prob skips little).

    python benchmarks/bench_plan.py --json bench_plan.json
    python benchmarks/bench_plan.py --model runs/pip/best.pt --sizes 64 --repeat 50
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import emit_report, machine_info  # noqa: E402

from pip_native.amp import AMP_CHOICES  # noqa: E402
from pip_native.kernels.lattice import PER_CANDIDATE, Lattice  # noqa: E402
from pip_native.models import build_model  # noqa: E402
from pip_native.planning import Planner, predict_candidates, predict_candidates_loop, scene_from_state  # noqa: E402
from pip_native.planning.safety import GapOptions  # noqa: E402

#: every one of the N candidates is predicted: the safe-gap rule is computed (its time is in the cycle) but does
#: not prune (in the closed loop it sends fewer candidates to the predictor; here N is what is timed)
NO_PRUNE = GapOptions(prune=False)

LANES = np.array([1.83, 5.49, 9.15, 12.81])


def bench_scene(n_targets: int = 8, seed: int = 0):
    """The ego in lane 2 at 27 m/s; ``n_targets`` vehicles in its 25 x 5 grid (lanes 1-3, within 28 m) and more
    vehicles around them, all with 3 s of constant-speed history with some lateral drift."""
    rng = np.random.default_rng(seed)
    t = np.arange(-15, 1) * 0.2
    rows = [(LANES[1], 0.0, 27.0)]
    slots = [(lane, dy) for lane in (0, 1, 2) for dy in (-26.0, -17.0, -8.0, 9.0, 18.0, 27.0)]
    for k in rng.permutation(len(slots))[:n_targets]:
        lane, dy = slots[k]
        rows.append((LANES[lane], dy + rng.uniform(-1.5, 1.5), rng.uniform(22.0, 31.0)))
    for lane in (0, 1, 2, 3):  # neighbours of the targets, outside the ego grid
        for dy in (-55.0, -42.0, 40.0, 52.0):
            rows.append((LANES[lane], dy + rng.uniform(-2, 2), rng.uniform(22.0, 31.0)))
    for dy in (-20.0, 0.0, 20.0):  # lane 4: outside the ego's grid, beside targets
        rows.append((LANES[3], dy + rng.uniform(-2, 2), rng.uniform(22.0, 31.0)))
    hist = np.stack(
        [np.stack((np.full(16, x) + 0.05 * rng.standard_normal() * t, 500.0 + y + v * t), -1) for x, y, v in rows]
    )
    lane_id = np.array([int(np.abs(LANES - x).argmin()) + 1 for x, _, _ in rows])
    size = np.tile([4.6, 1.9], (len(rows), 1))
    scene = scene_from_state(hist, np.full(len(rows), 15), size, 0, LANES, lane=lane_id)
    if scene.n_targets != n_targets:
        raise RuntimeError(f"the benchmark scene has {scene.n_targets} targets, not {n_targets}")
    return scene


def take(lat: Lattice, n: int) -> Lattice:
    """The first n candidates of a lattice, repeated when it has fewer."""
    idx = np.arange(n) % lat.position.shape[0]
    per = {name: getattr(lat, name) for name in Lattice._fields}
    for name in PER_CANDIDATE:
        per[name] = per[name][idx]
    return Lattice(**per)


def load_model(spec):
    if spec is None:
        try:
            from pip_native import pretrained

            if "pip" in pretrained.available():
                return pretrained.load("pip"), "shipped pip"
        except ImportError:
            pass
        torch.manual_seed(0)
        return build_model("pip").eval(), "random weights"
    path = Path(spec)
    if path.exists():
        from pip_native.checkpoint import model_from_checkpoint

        return model_from_checkpoint(path), str(path)
    from pip_native import pretrained

    return pretrained.load(spec), f"shipped {spec}"


def has_bf16() -> bool:
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def timed(fn, repeat: int, warmup: int = 2):
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def summary(times) -> dict:
    ms = sorted(1e3 * t for t in times)
    return {
        "median_ms": statistics.median(ms),
        "p95_ms": ms[min(len(ms) - 1, int(round(0.95 * (len(ms) - 1))))],
        "min_ms": ms[0],
        "runs": len(ms),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=None, help="checkpoint path or shipped model name (default: shipped pip)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 64, 256])
    ap.add_argument("--targets", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--loop-repeat", type=int, default=3)
    ap.add_argument("--min-prob", type=float, default=0.01)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument(
        "--amp", nargs="+", default=None, choices=AMP_CHOICES, help="precisions (default: off, and bf16 when supported)"
    )
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    model, source = load_model(args.model)
    scene = bench_scene(args.targets)
    amps = args.amp or (list(AMP_CHOICES) if has_bf16() else ["off"])
    base = Planner(model, min_prob=args.min_prob).candidates(scene)
    report = {
        "benchmark": "plan",
        "machine": {**machine_info(), "threads": torch.get_num_threads()},
        "torch": torch.__version__,
        "model": getattr(model, "name", "?"),
        "weights": source,
        "targets": scene.n_targets,
        "lattice_kept": int(base.position.shape[0]),
        "lattice_counts": base.counts,
        "min_prob": args.min_prob,
        "load_before": list(os.getloadavg()),
        "results": [],
    }
    for amp in amps:
        planner = Planner(model, min_prob=args.min_prob, amp=amp, gap_options=NO_PRUNE)
        for n in args.sizes:
            lat = take(base, n)
            stages: dict = {}

            def cycle():
                t0 = time.perf_counter()
                planner.candidates(scene)  # the lattice is generated every cycle ...
                t_lat = time.perf_counter() - t0
                r = planner.plan(scene, lattice=lat)  # ... and cut to N for the rest of the cycle
                if r.lattice.position.shape[0] != n:
                    raise RuntimeError(f"the cycle scored {r.lattice.position.shape[0]} candidates, not {n}")
                r.timings["lattice"] = t_lat
                for k, v in r.timings.items():
                    stages.setdefault(k, []).append(v)

            times = timed(cycle, args.repeat)
            stage_ms = {k: 1e3 * statistics.median(v[-args.repeat :]) for k, v in stages.items() if k != "total"}
            loop = timed(
                lambda: predict_candidates_loop(model, scene, lat, min_prob=args.min_prob, amp=amp),
                args.loop_repeat,
                warmup=1,
            )
            batched_pred = [
                stages[k][-args.repeat :] for k in ("encode", "plan", "fusion", "decode", "output") if k in stages
            ]
            pred_ms = 1e3 * statistics.median(np.sum(batched_pred, axis=0)) if batched_pred else float("nan")
            full = predict_candidates(model, scene, lat, min_prob=0.0, amp=amp)
            skip = predict_candidates(model, scene, lat, min_prob=args.min_prob, amp=amp)
            best = full.mode_prob.argmax(-1)
            diff = np.abs(
                np.take_along_axis(full.traj[..., :2], best[..., None, None, None], 2)
                - np.take_along_axis(skip.traj[..., :2], best[..., None, None, None], 2)
            ).max()
            decoded = float((full.mode_prob >= args.min_prob).mean())
            rec = {
                "amp": amp,
                "candidates": n,
                "cycle": summary(times),
                "stages_median_ms": stage_ms,
                "predict_batched_median_ms": pred_ms,
                "predict_loop": summary(loop),
                "loop_speedup": statistics.median(loop) * 1e3 / pred_ms,
                "modes_decoded_share": decoded,
                "skip_max_abs_diff_m": float(diff),
            }
            report["results"].append(rec)
            print(
                f"[{amp}] N={n}: cycle median {rec['cycle']['median_ms']:.1f} ms p95 {rec['cycle']['p95_ms']:.1f}; "
                f"predict batched {pred_ms:.1f} ms vs loop {rec['predict_loop']['median_ms']:.1f} ms "
                f"({rec['loop_speedup']:.1f}x); stages { ({k: round(v, 1) for k, v in stage_ms.items()}) }",
                file=sys.stderr,
            )
    report["load_after"] = list(os.getloadavg())
    emit_report(report, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
