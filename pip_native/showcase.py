"""The main job, end to end: simulate the embedded SUMO scenarios with a test seed, preprocess them, evaluate the
shipped pretrained models against the constant-velocity baseline, plan on a few telling scenes, and write a
report (``report.md`` with its figures and the JSON behind every number)."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from . import _atomic
from .spec import SPEC

__all__ = [
    "run_demo",
    "DEMO_SEED",
    "SCENE_PLAN",
    "DEFAULT_STRIDE",
    "FULL_STRIDE",
    "format_stages",
    "SCENE_AIMS",
    "shows_kind",
    "choose_scene",
    "timed_cycles",
]

DEMO_SEED = 101  #: SUMO seed of the demo's test traffic (the shipped models trained on seeds 1, 2)
#: 5 Hz frames between an ego's samples: the default run takes a sample every 20 s per ego (about 1,100 target
#: vehicles still, each vehicle seen in several samples; samples 2 s apart mostly repeat each other, and the
#: confidence intervals resample vehicles); ``full``: every 2 s, ten times the samples
DEFAULT_STRIDE = 100
FULL_STRIDE = 10
QUICK_STRIDE = 5
#: 5 Hz frames between an ego's samples in the dataset the planning scenes are looked for in (every second)
SCENE_STRIDE = QUICK_STRIDE
#: (scene kind, scenario) pairs planned on, in order; the first also gets a GIF
SCENE_PLAN = (("merge", "merge"), ("slow-leader", "lanedrop"), ("lane-change", "merge"))
#: what the chosen plan of each kind of scene is to show (:func:`shows_kind`)
SCENE_AIMS = {
    "merge": "a merge out of the ego's ending (acceleration) lane",
    "lane-change": "a lane change between lanes that do not end",
    "slow-leader": "braking or a lane change behind the slower leader",
    "busy": "any plan",
}
#: scenes of a kind planned on (spread over the kind's samples) to find one whose chosen plan shows its aim
SCENE_TRIES, QUICK_SCENE_TRIES = 8, 3
#: planning cycles timed on each shown scene after its warm-up call (the median is reported)
TIMED_CYCLES, QUICK_TIMED_CYCLES = 5, 3
#: [m/s] a target speed this far below the ego's counts as braking (slow-leader scenes)
_BRAKING = 0.5
_MODEL_ORDER = ("pip", "pip-noplan", "pip-nofusion", "cslstm", "slstm", "cv")


def _table(results: dict, key: str) -> str:
    """A markdown table of ``key`` at 1-5 s, each cell ``value ± half the 95 % interval's width``."""
    from .evaluation import format_cell

    head = "| model | 1 s | 2 s | 3 s | 4 s | 5 s |\n|---|---|---|---|---|---|\n"
    return head + "".join(
        f"| {name} | "
        + " | ".join(format_cell(v, ci) for v, ci in zip(r[key], r.get(f"{key}_ci") or [None] * len(r[key])))
        + " |\n"
        for name, r in results.items()
    )


def format_stages(stages: dict) -> str:
    """One line: the total and every stage's seconds, in the order they ran."""
    parts = [f"{k[:-2].replace('_', ' ')} {v:.1f} s" for k, v in stages.items() if k != "total_s"]
    return f"{stages['total_s']:.0f} s in all: " + ", ".join(parts)


def _rmse_figure(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4), constrained_layout=True)
    t = SPEC.future_times()
    for name, r in results.items():
        ax.plot(t, r["rmse_all_steps"], marker="o", ms=3, label=name, ls="--" if name == "CV" else "-")
    ax.set_xlabel("prediction horizon [s]")
    ax.set_ylabel("RMSE [m]")
    ax.set_title("RMSE over the horizon (test seed, fitted 1 Hz plan)")
    ax.grid(alpha=0.3)
    ax.legend()
    with _atomic.atomic_path(path) as part:
        fig.savefig(part, dpi=110)
    plt.close(fig)


def _lane_ends_here(scene, lane: int) -> bool:
    return scene.lane_ends is not None and bool(np.isfinite(scene.lane_ends[lane]))


def shows_kind(result, kind: str) -> bool:
    """Whether the chosen plan of ``result`` (a :class:`~pip_native.planning.PlanResult`) shows what a scene of
    ``kind`` is named for (:data:`SCENE_AIMS`): a merge out of the ego's lane when that lane ends; a lane change
    between two lanes that do not end; braking or a lane change behind a slow leader; anything on a busy road."""
    if kind not in SCENE_AIMS:
        raise ValueError(f"`kind` must be one of {tuple(SCENE_AIMS)}; got {kind!r}")
    c = result.choice
    if c < 0:
        return False
    sc, lat = result.scene, result.lattice
    off = int(lat.lane_offset[c])
    if kind == "merge":
        return off != 0 and _lane_ends_here(sc, sc.current_lane)
    if kind == "lane-change":
        return off != 0 and not _lane_ends_here(sc, sc.current_lane) and not _lane_ends_here(sc, lat.target_lane[c])
    if kind == "slow-leader":
        return off != 0 or float(lat.target_speed[c]) < float(lat.states[lat.state[c], 4]) - _BRAKING
    return True


def choose_scene(ds, planner, kind: str, scenario: "str | None", tries: int = SCENE_TRIES) -> dict:
    """A scene of ``kind`` (:func:`~pip_native.planning.find_scenes`) on a road of ``scenario`` (None: any) whose
    planned choice shows the kind's aim (:func:`shows_kind`): up to ``tries`` samples spread over the kind's
    samples are planned on, from the middle outwards; the first that shows it, else the middle one (``shows``
    False). With no sample of ``kind`` at all, the busiest sample (``shows`` False); a ValueError naming the kind
    when the dataset has no sample with a target. Returns {"index", "scene", "shows", "tried"}; every tried scene has been planned on once (the warm-up
    of :func:`timed_cycles`)."""
    from .planning import find_scenes, scene_from_dataset

    a = ds.arrays

    def on_road(i):
        return scenario is None or scenario in ds.road_names[int(a["row_road"][a["sample_row"][ds[i]]])]

    pool = [i for i in find_scenes(ds, kind, 60) if on_road(i)]
    if not pool:
        pool = find_scenes(ds, kind, 1) or find_scenes(ds, "busy", 1) or find_scenes(ds, "busy", 1, min_targets=1)
    if not pool:
        raise ValueError(
            f"no scene to plan on for {kind!r}: the dataset ({len(ds)} samples) has no {kind!r} sample and no "
            "sample with a target (simulate more minutes or more traffic)"
        )
    tries = max(int(tries), 1)
    middle = len(pool) // 2
    order = sorted(range(len(pool)), key=lambda j: (abs(j - middle), j))
    step = max(1, len(pool) // max(tries, 1))
    picked = [pool[j] for j in order if (j - middle) % step == 0][:tries]
    first = None
    for n, idx in enumerate(picked, 1):
        scene = scene_from_dataset(ds, idx)
        result = planner.plan(scene)
        if first is None:
            first = (idx, scene)
        if shows_kind(result, kind):
            return {"index": idx, "scene": scene, "shows": True, "tried": n}
    return {"index": first[0], "scene": first[1], "shows": False, "tried": len(picked)}


def timed_cycles(planner, scene, repeats: int = TIMED_CYCLES) -> tuple:
    """(the last result, {"median_ms", "min_ms", "max_ms", "cycles", "threads", "warm_up"}): ``repeats`` planning
    cycles on ``scene``, timed by the planner (:attr:`PlanResult.timings` "total", wall clock), after one untimed
    warm-up call (the first call's start-up, allocator and caches, out of the figures)."""
    import torch

    planner.plan(scene)  # warm-up, not timed
    totals, result = [], None
    for _ in range(max(int(repeats), 1)):
        result = planner.plan(scene)
        totals.append(1e3 * result.timings["total"])
    return result, {
        "median_ms": float(np.median(totals)),
        "min_ms": float(np.min(totals)),
        "max_ms": float(np.max(totals)),
        "cycles": len(totals),
        "threads": torch.get_num_threads(),
        "warm_up": True,
    }


def _shipped_models() -> "tuple[dict, list]":
    from . import pretrained

    names = pretrained.available()
    models, notes = {}, []
    for name in sorted(names, key=lambda n: _MODEL_ORDER.index(n) if n in _MODEL_ORDER else len(_MODEL_ORDER)):
        model = pretrained.load(name)
        models[getattr(model, "name", name)] = (name, model)
    if not models:
        notes.append(
            "no pretrained weights are shipped in this installation: only the constant-velocity baseline "
            "(uncalibrated) is evaluated and the planner uses it"
        )
    return models, notes


def run_demo(
    out,
    quick: bool = False,
    minutes: "float | None" = None,
    seed: int = DEMO_SEED,
    progress: bool = True,
    log=print,
    full: bool = False,
) -> dict:
    """Runs the demo into ``out`` and returns its summary (also written as ``out/summary.json``). The default
    evaluates on a sample every 20 s per ego (:data:`DEFAULT_STRIDE`), ``full`` on one every 2 s (ten times the
    samples, the same vehicles), ``quick`` on a few batches of one scenario. ``summary["stages"]`` holds the seconds
    of every stage (simulate, preprocess, evaluate per model, figures, plan per scene, GIF, total)."""
    import torch

    from . import __version__
    from .data import PiPDataset, preprocess
    from .evaluation import evaluate
    from .io import read_ngsim
    from .models import ConstantVelocity
    from .planning import Planner
    from .planning.figures import animate_plan, describe_candidate, risk_label, what_if_figure
    from .sim import simulate

    if quick and full:
        raise ValueError("--quick and --full contradict each other: give one")
    out = Path(out)
    _atomic.ensure_dir(out, "the report directory")
    t_start, cpu_start = time.perf_counter(), time.process_time()
    stages: dict = {}
    scenarios = ("merge",) if quick else ("merge", "lanedrop")
    minutes = (1.0 if quick else 4.0) if minutes is None else float(minutes)

    # 1. traffic with a seed the shipped models never saw
    t0 = time.perf_counter()
    raw = []
    for sc in scenarios:
        log(f"[1/4] simulating {minutes:g} min of the SUMO {sc} scenario (seed {seed}) ...")
        raw.append(Path(simulate(sc, minutes, seed, out / "raw" / sc, progress=progress)))
    stages["simulate_s"] = time.perf_counter() - t0

    # 2. preprocess into a test-only dataset
    t0 = time.perf_counter()
    log("[2/4] preprocessing ...")
    tracks = read_ngsim(raw)
    data_dir = out / "data"
    stride = QUICK_STRIDE if quick else FULL_STRIDE if full else DEFAULT_STRIDE
    manifest = preprocess(tracks, data_dir, split=(0, 0, 100), stride=stride, overwrite=True, progress=progress)
    ds = PiPDataset(data_dir, "test", plan="fitted")
    # the planning scenes come from a sample every second per ego of the same traffic (a merge from the ramp
    # lasts a few seconds: a sample every 20 s per ego rarely catches one)
    scene_ds = ds
    if stride != SCENE_STRIDE:
        preprocess(tracks, out / "data-scenes", split=(0, 0, 100), stride=SCENE_STRIDE, overwrite=True, progress=False)
        scene_ds = PiPDataset(out / "data-scenes", "test", plan="fitted")
    stages["preprocess_s"] = time.perf_counter() - t0

    # 3. evaluation: the shipped models and constant velocity, one at a time (each timed)
    shipped, notes = _shipped_models()
    names = (["CV"] if "CV" not in shipped else []) + list(shipped)
    names = ["CV"] + [n for n in names if n != "CV"]
    log(f"[3/4] evaluating {', '.join(names)} on {len(ds)} test samples ...")
    max_batches = 4 if quick else None
    batch_size = 64 if quick else 256
    results = {}
    for name in names:
        t0 = time.perf_counter()
        if name in shipped:
            results[name] = evaluate(
                {name: shipped[name][1]},
                data_dir,
                split="test",
                batch_size=batch_size,
                max_batches=max_batches,
                cv=False,
                progress=progress,
            )[name]
        else:  # no shipped CV: the uncalibrated baseline (a test-only dataset has no training split)
            results[name] = evaluate(
                {}, data_dir, split="test", batch_size=batch_size, max_batches=max_batches, cv=True, progress=progress
            )["CV"]
        stages[f"evaluate_{name}_s"] = time.perf_counter() - t0
        log(f"      {name}: {stages[f'evaluate_{name}_s']:.1f} s")
    first = next(iter(results.values()))
    _atomic.write_text(
        out / "results.json",
        json.dumps(
            {
                "metrics": results,
                "models": {n: {"shipped_as": shipped[n][0]} if n in shipped else {"shipped_as": None} for n in results},
                "dataset": str(data_dir),
                "test_samples": len(ds),
                "targets": first["targets"],
                "vehicles": first["agents"],
                "max_batches": max_batches,
            },
            indent=1,
        )
        + "\n",
    )
    t0 = time.perf_counter()
    _rmse_figure(results, out / "rmse_horizon.png")
    stages["figures_s"] = time.perf_counter() - t0

    # 4. planning cycles on telling scenes
    planner_model = shipped.get("PiP", (None, None))[1]
    if planner_model is None:
        planner_model = shipped["CV"][1] if "CV" in shipped else ConstantVelocity().eval()
    planner = Planner(planner_model)  # min_prob: RiskOptions.min_mode_prob's default, 0.01
    plans_dir = out / "plans"
    _atomic.ensure_dir(plans_dir, "the report's plans directory")
    plans = []
    wanted = SCENE_PLAN[:1] if quick else SCENE_PLAN
    for kind, scenario in wanted:
        t0 = time.perf_counter()
        pick = choose_scene(scene_ds, planner, kind, scenario, tries=QUICK_SCENE_TRIES if quick else SCENE_TRIES)
        idx, scene = pick["index"], pick["scene"]
        log(
            f"[4/4] planning on a {kind} scene (test sample {idx}, {scene.n_targets} targets; "
            f"{pick['tried']} scene(s) tried) ..."
        )
        result, cycle = timed_cycles(planner, scene, QUICK_TIMED_CYCLES if quick else TIMED_CYCLES)
        result.model_name = getattr(planner_model, "name", "predictor")
        stem = kind.replace("-", "_")
        record = {"kind": kind, "model": result.model_name, "cycle": cycle, **result.to_dict()}
        _atomic.write_text(plans_dir / f"plan_{stem}.json", json.dumps(record, indent=1) + "\n")
        stages[f"plan_{stem}_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        what_if_figure(result, plans_dir / f"what_if_{stem}.png", n_panels=3 if quick else 4)
        stages["figures_s"] += time.perf_counter() - t0
        files = [f"plans/plan_{stem}.json", f"plans/what_if_{stem}.png"]
        if not plans:
            t0 = time.perf_counter()
            animate_plan(result, plans_dir / f"plan_{stem}.gif")
            stages["gif_s"] = time.perf_counter() - t0
            files.append(f"plans/plan_{stem}.gif")
        c = result.candidate(result.choice) if result.choice >= 0 else None
        plans.append(
            {
                "kind": kind,
                "sample": idx,
                "road": scene.meta["road"],
                "time": scene.time,
                "targets": scene.n_targets,
                "candidates": result.n_candidates,
                "generated": result.lattice.counts["generated"],
                "choice": result.choice,
                "chosen": describe_candidate(result, result.choice) if c else None,
                "cost": c["cost"] if c else None,
                "risk": c["terms"]["risk"] if c else None,
                "risk_label": risk_label(result, result.choice) if c else None,
                "colliding_candidates": int(
                    sum((result.scores.first_step[i] >= 0).any() for i in range(result.n_candidates))
                ),
                "shows": pick["shows"],
                "tried": pick["tried"],
                "cycle_ms": cycle["median_ms"],
                "cycle": cycle,
                "files": files,
            }
        )
    stages["total_s"] = time.perf_counter() - t_start
    cpu_s = time.process_time() - cpu_start  # this process's CPU time, all threads (SUMO runs in a child)

    summary = {
        "pip_native": __version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "machine": platform.processor() or platform.machine(),
        "threads": torch.get_num_threads(),
        "quick": quick,
        "full": full,
        "seed": seed,
        "minutes": minutes,
        "scenarios": list(scenarios),
        "samples": len(ds),
        "targets": manifest["counts"]["targets"]["test"],
        "stride": stride,
        "evaluated": {
            "samples": min(len(ds), batch_size * max_batches) if max_batches else len(ds),
            "targets": first["targets"],
            "vehicles": first["agents"],
        },
        "models": {n: s for n, (s, _) in shipped.items()},
        "notes": notes,
        "plans": plans,
        "stages": stages,
        "cpu_s": cpu_s,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "files": ["report.md", "summary.json", "results.json", "rmse_horizon.png"]
        + [f for p in plans for f in p["files"]],
    }
    _atomic.write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    _atomic.write_text(out / "report.md", _report(summary, results))
    return summary


def _ordinal(n: int) -> str:
    return {1: "first", 2: "second", 3: "third"}.get(n, f"{n}th")


def _report(s: dict, results: dict) -> str:
    from .planning.figures import CAPTION

    lines = [
        "# pip_native demo report",
        "",
        f"pip_native {s['pip_native']}, torch {s['torch']}, Python {s['python']}, {s['threads']} torch threads"
        f"{', quick run' if s['quick'] else ', full test set' if s['full'] else ''}; "
        f"{format_stages(s['stages'])}; {s['cpu_s']:.0f} s of CPU time in this process"
        + (f"; load average at the end {s['load_average'][0]:.1f}" if s.get("load_average") else "")
        + ".",
        "",
        "## Test traffic",
        "",
        f"{s['minutes']:g} simulated minutes of each SUMO scenario ({', '.join(s['scenarios'])}) with seed "
        f"{s['seed']}, which the shipped models were not trained on; {s['samples']} test samples (one every "
        f"{SPEC.dt * s['stride']:.1f} s per ego), {s['targets']} targets; evaluated: {s['evaluated']['samples']} "
        f"samples, {s['evaluated']['targets']} targets of {s['evaluated']['vehicles']} vehicles.",
        "",
        "## Prediction: RMSE and NLL at 1-5 s (the paper's Table 1 layout)",
        "",
        "Plans at test time: the quintic fitted to the ego's future at 1 Hz. RMSE of the most probable maneuver's "
        "mean, pooled over all target points. Each value ± half the width of its 95 % confidence interval (a "
        "bootstrap over the target vehicles: 1000 resamples, seed 0; the ends are in results.json).",
        "",
        "RMSE (m)",
        "",
        _table(results, "rmse"),
        "NLL (nats, per m^2)",
        "",
        _table(results, "nll"),
        "![RMSE over the horizon](rmse_horizon.png)",
        "",
    ]
    for note in s["notes"]:
        lines += [f"Note: {note}.", ""]
    lines += [
        "## Planning: what-if predictions for candidate plans",
        "",
        f"Each figure, one panel per candidate plan: {CAPTION}. Cycle times: the planner's wall clock per cycle "
        "(lattice, prediction of every candidate, risk and cost), the median of repeated cycles on the same "
        "scene after one untimed warm-up call, in this process with the torch threads given above, on whatever "
        "else the machine was running (the load average above); `benchmarks/bench_plan.py` measures the planner "
        "alone.",
        "",
    ]
    for p in s["plans"]:
        lines += [
            f"### {p['kind']} (test sample {p['sample']}, {p['road']}, t = {p['time']:.1f} s)",
            "",
            f"Aim: {SCENE_AIMS[p['kind']]}"
            + (
                f" (shown by the {_ordinal(p['tried'])} scene tried)."
                if p["shows"]
                else f"; none of the {p['tried']} scenes tried shows it: the first of them is shown."
            ),
            "",
            f"{p['targets']} targets, {p['candidates']} candidates kept of {p['generated']}, "
            f"{p['colliding_candidates']} with a predicted collision; chosen #{p['choice']}: {p['chosen']} "
            f"(cost {p['cost']:.2f}, {p['risk_label']}); cycle {p['cycle']['median_ms']:.0f} ms (median of "
            f"{p['cycle']['cycles']} cycles after a warm-up call, {p['cycle']['min_ms']:.0f}-"
            f"{p['cycle']['max_ms']:.0f} ms, {p['cycle']['threads']} torch thread(s)).",
            "",
        ]
        lines += [f"![{p['kind']}]({f})" for f in p["files"] if f.endswith((".png", ".gif"))] + [""]
    lines += ["## Files", "", "Every number above comes from these JSON files:", ""]
    lines += [f"- `{f}`" for f in s["files"] if f.endswith(".json")] + [""]
    return "\n".join(lines)
