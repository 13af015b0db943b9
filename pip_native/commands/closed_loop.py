"""``pip-native closed-loop``: the planner drives an ego through one of SUMO's scenarios, once per predictor, over
many episodes, beside two anchors on the same seeds (SUMO's own driver, IDM + MOBIL); collision rate and merge
success rate with 95 % Wilson intervals, the collisions' kinds and faults, progress, comfort and latency per row."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from .. import _atomic
from ..planning.cost import RISK_MODELS
from ..sim.scenarios import SCENARIOS
from . import validators as V

EPILOG = """\
Each episode: SUMO traffic warms up, the ego enters in the lane it must leave (merge, weave: on the on-ramp;
lanedrop: 500 m upstream of the end of the dropped lane 4), and from then on the planner (lattice -> predictions
of the others under each candidate -> risk and cost -> choice) replans every 0.1 s and the ego is moved along the
chosen plan; the other vehicles stay SUMO-driven and react to it. Episode i uses SUMO seed SEED + i, the same for
every model. An episode ends when the ego is 150 m past the end of its starting lane (completed), hits a vehicle
(collision), reaches the end of the lane it is in (lane_end), or after 40 s (timeout). Merge success: the ego
entered a lane that does not end before its own lane ended, and neither collided nor reached a lane's end.
Anchors (rows of the same table, the same seeds): "sumo", the ego driven by SUMO's own car-following and
lane-change models all the way (no planning latency); "idm", IDM for the speed and MOBIL for lane changes on the
planners' scene, the end of a lane a standing obstacle. Rates: k of n with the 95 % Wilson interval [lo-hi].
Collisions: ego into a leader / rear-ended / side-swipe (where the other was a step before), and whose fault
(ego / other / both): who moved laterally into the other over the last second (a cut-in), else the follower
for a rear-end collision and the one reaching across the lane marking for a side-swipe.
Comfort: RMS of the ego's longitudinal / lateral acceleration and jerk (10 Hz finite differences).
Min TTC: median over episodes of the smallest time to collision with a vehicle overlapping the ego laterally.
Latency: median wall time of one planning cycle (scene, lattice, prediction, cost) per episode, then the median
over episodes. With --device cuda the predictors run on the GPU (each cycle's scene copied there once, the
predictions back once); SUMO, the lattice and the risk kernels on the CPU.

Models: every NAME given a checkpoint or exported weights file with --checkpoint NAME=PATH; otherwise the
shipped pretrained weights of that name (pip, pip-noplan, pip-nofusion, cslstm, cv); "sumo" and "idm" are the anchors; "cv" without
shipped
weights is constant velocity with its placeholder sigma, or calibrated with --calibrate-cv as `pip-native
evaluate` does; --untrained plans with randomly initialised weights instead (smoke tests, timings only).

--workers N runs the episodes in N processes, each with its own SUMO and one torch thread (the same results
as one process: each episode depends on its seed only).

OUT/closed_loop.json is written (atomically) once the network is built and again after every episode, with
"complete": false and "episodes_done" per model until the last episode, then "complete": true; the table is
printed at the end. Every episode's record is in it, under its model. --resume with the same --out and the same
arguments (--workers may differ) runs only the episodes it does not hold yet: the JSON then equals that of a run
that was never cut (apart from wall times and latencies). Arguments other than the recorded ones are refused,
naming the first that differs.

examples:
  pip-native closed-loop --episodes 10 --models pip,pip-noplan,cv --checkpoint pip=runs/pip/best.pt \\
      --checkpoint pip-noplan=runs/pip-noplan/best.pt --calibrate-cv data/train --out results/loop
  pip-native closed-loop --scenario lanedrop --episodes 100 --seed 1001 --models pip,pip-noplan,cv,sumo,idm \\
      --workers 2 --out results/loop-lanedrop
  pip-native closed-loop --scenario lanedrop --episodes 100 --seed 1001 --models pip,pip-noplan,cv,sumo,idm \
      --workers 2 --out results/loop-lanedrop --resume           # after a kill: only the episodes not yet run
  pip-native closed-loop --episodes 2 --models cv --quick --out /tmp/loop      # a short smoke run
"""


#: bounds of the numeric options: episodes per model, seconds of control per episode, demand and sigma factors,
#: worker processes
EPISODES_MAX = 10_000
MAX_TIME_MAX = 3600.0
DEMAND_MAX = 10.0
SIGMA_MAX = 10.0
#: most --workers processes
WORKERS_MAX = 64


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "closed-loop",
        help="drive an ego with the planner through a SUMO scenario and compare predictors and anchors",
        description="Closed-loop evaluation of the planner in a SUMO scenario (libsumo, 10 Hz replanning): "
        "per predictor and per anchor (SUMO's own driver, IDM + MOBIL), collision rate and merge success rate "
        "(95 % Wilson intervals), the collisions' kinds and faults, mean progress, comfort and planning "
        "latency over the same episodes. Writes OUT/closed_loop.json (after every episode, so that --resume "
        "can continue a run that was cut short) and prints a table. Needs the simulation extra: pip install "
        "'pip_native[sim]'.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--episodes",
        type=V.positive_count(EPISODES_MAX),
        default=10,
        metavar="N",
        help=f"episodes per model, 1 to {EPISODES_MAX} (default: 10)",
    )
    p.add_argument(
        "--seed",
        type=V.int_range(0, V.SUMO_SEED_MAX, "a seed"),
        default=1,
        metavar="S",
        help="SUMO seed of the first episode; SEED + episodes must stay below 2**31 (default: 1)",
    )
    p.add_argument(
        "--scenario",
        default="merge",
        metavar="NAME",
        help=f"the SUMO scenario: {', '.join(SCENARIOS)} (default: merge)",
    )
    p.add_argument(
        "--models",
        default="pip,pip-noplan,cv",
        metavar="LIST",
        help="comma-separated models to compare, the anchors 'sumo' (SUMO's own driver) and 'idm' (IDM + MOBIL) "
        "among them if wanted (default: pip,pip-noplan,cv)",
    )
    p.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="the checkpoint of model NAME (best.pt of `pip-native train`); repeat per model",
    )
    p.add_argument(
        "--untrained",
        action="store_true",
        help="models without a checkpoint get random weights (smoke tests and timings only)",
    )
    p.add_argument(
        "--calibrate-cv",
        type=Path,
        default=None,
        metavar="DIR",
        help="set the CV baseline's sigma(t) from the training split of this dataset directory "
        "(default: its built-in placeholder, 0.1 m + 1 m/s x t)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--quick", action="store_true", help="short episodes (40 s warm-up, 12 s of control) and a 12-candidate lattice"
    )
    p.add_argument(
        "--max-time",
        type=V.float_range(0.0, MAX_TIME_MAX, lo_open=True),
        default=None,
        metavar="S",
        help=f"seconds of planner control per episode, in (0, {MAX_TIME_MAX:g}] (default: 40, 12 with --quick)",
    )
    p.add_argument(
        "--demand-scale",
        type=V.float_range(0.0, DEMAND_MAX),
        default=1.0,
        metavar="F",
        help=f"multiply the scenario's traffic demand, 0 to {DEMAND_MAX:g} (default: 1)",
    )
    p.add_argument(
        "--reactions",
        choices=("robust", "trust"),
        default="robust",
        help="PiP's risk: 'robust' (default) also scores each candidate against the prediction under "
        "the ego's default continuation and takes the larger risk; 'trust' relies on the "
        "predicted reaction to each candidate alone (RiskOptions.reactions)",
    )
    p.add_argument(
        "--risk-model",
        choices=RISK_MODELS,
        default=RISK_MODELS[0],
        help="how predictions become a risk: 'probability' (default), the probability that the ego's box meets a "
        "target's box whose centre is the predicted Gaussian; 'boxes', the ego's box against the target's box "
        "grown by --sigma-scale sigma (RiskOptions.model)",
    )
    p.add_argument(
        "--safe-gap",
        choices=("on", "off"),
        default="on",
        help="the safe-gap rule (default: on): a plan is taken only if the ego could still stop behind every "
        "vehicle in its path should that vehicle brake hard now (pip_native.planning.safety, GapOptions)",
    )
    p.add_argument(
        "--sigma-scale",
        type=V.float_range(0.0, SIGMA_MAX),
        default=None,
        metavar="K",
        help=f"with --risk-model boxes: grow the predicted boxes by K sigma along and across, 0 to {SIGMA_MAX:g} "
        "(default: 2, RiskOptions.sigma_scale)",
    )
    p.add_argument(
        "--threads", type=V.threads, default=1, metavar="N", help=f"torch threads, 1 to {V.THREADS_MAX} (default: 1)"
    )
    p.add_argument(
        "--workers",
        type=V.int_range(1, WORKERS_MAX, "a worker count"),
        default=1,
        metavar="N",
        help=f"run the episodes in N processes (1 to {WORKERS_MAX}), each with its own SUMO and one torch thread "
        "(default: 1, in this process); the predictors then run on the CPU",
    )
    p.add_argument("--device", type=V.device, default="auto", help=f"where the predictors run: {V.DEVICE_HELP}")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run whose OUT/closed_loop.json is in --out (the same arguments): episodes it holds "
        "are not run again",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def _checkpoints(items: list) -> dict:
    from ..errors import UserError

    out = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise UserError(f"--checkpoint expects NAME=PATH; got {item!r}")
        if name in out:
            raise UserError(f"--checkpoint {name} given twice")
        out[name] = Path(path)
    return out


def _load_models(names: list, checkpoints: dict, untrained: bool, calibrate_cv) -> "tuple[dict, dict]":
    """{name: model} and {name: where it came from}."""
    import torch

    from .. import pretrained
    from ..checkpoint import file_sha256, load_model_file, model_from_checkpoint
    from ..closedloop.runner import ANCHORS
    from ..errors import UserError
    from ..models import MODELS, build_model

    shipped = pretrained.available()
    models, info = {}, {}
    for name in names:
        if name in checkpoints:
            path = checkpoints[name]
            try:
                ckpt = load_model_file(path)
                models[name] = model_from_checkpoint(ckpt)
            except (FileNotFoundError, ValueError, KeyError, RuntimeError) as exc:
                raise UserError(f"--checkpoint {name}={path}: {exc}") from None
            state = ckpt.get("state", {})
            info[name] = {
                "source": "checkpoint",
                "path": str(path),
                "sha256": file_sha256(path),
                "model": ckpt["model"],
                "epochs": state.get("epoch"),
                "steps": state.get("global_step"),
            }
        elif name in shipped and not (name.lower() == "cv" and calibrate_cv):
            models[name] = pretrained.load(name)
            meta = pretrained.info(name)
            info[name] = {
                "source": "shipped weights",
                "path": meta["path"],
                "model": meta["model"],
                "epochs": meta.get("state", {}).get("epoch"),
                "steps": meta.get("state", {}).get("global_step"),
            }
        elif name.lower() == "cv":
            models[name] = _cv(calibrate_cv)
            info[name] = {
                "source": "constant velocity",
                "model": "cv",
                "calibrated_on": str(calibrate_cv) if calibrate_cv else None,
                "sigma_5s_m": models[name].sigma[-1].tolist(),
            }
        elif untrained:
            key = name.lower().replace("_", "-")
            if key not in MODELS:
                raise UserError(
                    f"unknown model {name!r}: choose from {', '.join(sorted(MODELS))} or give --checkpoint {name}=PATH"
                )
            torch.manual_seed(0)
            models[name] = build_model(key).eval()
            info[name] = {"source": "untrained (random weights, torch seed 0)", "model": key}
        else:
            raise UserError(
                f"no checkpoint for model {name!r} and no shipped weights of that name (shipped: "
                f"{', '.join(shipped) or 'none'}; anchors: {', '.join(ANCHORS)}): give --checkpoint {name}=PATH "
                f"(or --untrained for random weights)"
            )
    unused = sorted(set(checkpoints) - set(names))
    if unused:
        raise UserError(f"--checkpoint for {', '.join(unused)}, which --models does not list")
    return models, info


def _cv(data):
    from ..errors import UserError
    from ..models import ConstantVelocity

    model = ConstantVelocity()
    if data is None:
        return model.eval()
    from ..data import PiPDataset

    try:
        ds = PiPDataset(data, "train", plan="fitted")
    except (OSError, ValueError, KeyError) as exc:
        raise UserError(f"--calibrate-cv {data}: {exc}") from None
    if len(ds) == 0:
        raise UserError(f"--calibrate-cv {data}: no samples in the train split")
    batch = 256
    model.calibrate(
        ds.collate([ds[i] for i in range(s, min(s + batch, len(ds)))]) for s in list(range(0, len(ds), batch))[:50]
    )
    return model.eval()


#: what the anchors' rows say about where they came from
ANCHOR_INFO = {
    "sumo": {"source": "anchor", "model": "SUMO's own car-following and lane-change models (never taken over)"},
    "idm": {"source": "anchor", "model": "IDM + MOBIL on the planners' scene (closedloop.idm.IDMPlanner)"},
}


def _rate(agg: dict, key: str) -> str:
    """A rate with its 95 % Wilson interval, in percent: "5% [2-11]"."""
    lo, hi = agg[f"{key}_ci95"]
    return f"{agg[key]:.0%} [{100 * lo:.0f}-{100 * hi:.0f}]"


def _counts(d: dict) -> str:
    return "/".join(str(v) for v in d.values())


#: the table's columns: (header, aggregate key or a function of the aggregate, format)
COLUMNS = (
    ("collision [95% CI]", lambda a: _rate(a, "collision_rate"), None),
    ("lead/rear/side", lambda a: _counts(a["collision_kinds"]), None),
    ("fault ego/oth/both", lambda a: _counts(a["collision_faults"]), None),
    ("merge ok [95% CI]", lambda a: _rate(a, "merge_success_rate"), None),
    ("progress m", "mean_progress_m", "{:.0f}"),
    ("speed m/s", "mean_mean_speed_mps", "{:.1f}"),
    ("lon acc", "mean_rms_lon_accel", "{:.2f}"),
    ("lon jerk", "mean_rms_lon_jerk", "{:.2f}"),
    ("lat acc", "mean_rms_lat_accel", "{:.2f}"),
    ("lat jerk", "mean_rms_lat_jerk", "{:.2f}"),
    ("min TTC s", "median_min_ttc_s", "{:.2f}"),
    ("ms/cycle", "latency_ms_median", "{:.1f}"),
)


def _cell(agg: dict, key, fmt) -> str:
    if callable(key):
        return key(agg)
    return "-" if agg[key] is None else fmt.format(agg[key])


def format_table(results: dict) -> str:
    """One row per model or anchor: rates with their 95 % Wilson intervals, the collisions' kinds (ego into a
    leader / rear-ended / side-swipe) and faults, means and the per-cycle latency (comfort: RMS, m/s^2 and
    m/s^3; "-": none, e.g. the latency of the "sumo" anchor)."""
    head = ["model", "episodes", *[c[0] for c in COLUMNS]]
    rows = []
    for name, res in results.items():
        agg = res["aggregate"]
        rows.append([name, str(agg["episodes"]), *[_cell(agg, k, f) for _, k, f in COLUMNS]])
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]

    def line(r):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))

    return "\n".join([line(head), line(["-" * w for w in widths]), *map(line, rows)])


def run(args) -> int:
    from dataclasses import asdict

    import torch

    from .. import __version__
    from ..closedloop import (
        CLOSED_LOOP_LATTICE,
        QUICK,
        QUICK_LATTICE,
        EpisodeConfig,
        config_dict,
        make_idm_planner,
        make_planner,
        prepare_network,
        run_episodes,
        sumo_backend,
    )
    from ..closedloop.runner import ANCHORS
    from ..errors import UserError
    from ..planning import GapOptions, RiskOptions
    from ..sim.scenarios import get_scenario
    from .hardware import resolve_device

    if args.episodes < 1:
        raise UserError(f"--episodes must be at least 1; got {args.episodes}")
    if not 0 <= args.seed < 2**31 - args.episodes:
        raise UserError(f"--seed must be in [0, 2**31 - episodes); got {args.seed}")
    if args.max_time is not None and not args.max_time > 0:
        raise UserError(f"--max-time must be positive; got {args.max_time:g}")
    if not args.demand_scale >= 0:
        raise UserError(f"--demand-scale must be >= 0; got {args.demand_scale:g}")
    if args.threads < 1:
        raise UserError(f"--threads must be at least 1; got {args.threads}")
    if args.sigma_scale is not None and not args.sigma_scale >= 0:
        raise UserError(f"--sigma-scale must be >= 0; got {args.sigma_scale:g}")
    if args.sigma_scale is not None and args.risk_model != "boxes":
        raise UserError(f"--sigma-scale applies to --risk-model boxes only (got --risk-model {args.risk_model})")
    if args.scenario not in SCENARIOS:
        raise UserError(f"--scenario: unknown scenario {args.scenario!r}; choose one of {', '.join(SCENARIOS)}")
    names = [n.strip() for n in args.models.split(",") if n.strip()]
    if not names:
        raise UserError("--models is empty")
    if len(set(names)) != len(names):
        raise UserError(f"--models lists a model twice: {args.models}")
    device = resolve_device(args.device)
    if args.workers > 1 and device.type != "cpu":
        raise UserError(f"--workers {args.workers} runs the predictors on the CPU: give --device cpu (got {device})")
    V.check_out_dir(args.out)
    sumo, _ = sumo_backend()  # SumoNotFoundError (a UserError) with the install hint when SUMO is missing
    torch.set_num_threads(args.threads)
    checkpoints = _checkpoints(args.checkpoint)
    anchors = [n for n in names if n in ANCHORS]
    for name in anchors:
        if name in checkpoints:
            raise UserError(f"--checkpoint {name}: {name!r} is an anchor ({', '.join(ANCHORS)}), not a model")
    predictors = [n for n in names if n not in ANCHORS]
    models, info = _load_models(predictors, checkpoints, args.untrained, args.calibrate_cv)
    models = {name: model.to(device) for name, model in models.items()}  # CV calibrated on the CPU first
    info.update({name: dict(ANCHOR_INFO[name]) for name in anchors})

    config = QUICK if args.quick else EpisodeConfig()
    config = EpisodeConfig(
        **{
            **config_dict(config),
            "scenario": args.scenario,
            "demand_scale": args.demand_scale,
            **({"max_time": args.max_time} if args.max_time is not None else {}),
        }
    )
    lattice = QUICK_LATTICE if args.quick else CLOSED_LOOP_LATTICE
    risk = RiskOptions(
        model=args.risk_model,
        reactions=args.reactions,
        **({} if args.sigma_scale is None else {"sigma_scale": args.sigma_scale}),
    )
    gap = GapOptions(enabled=args.safe_gap == "on")
    sc = get_scenario(config.scenario)
    header = {
        "scenario": sc.name,
        "episodes": args.episodes,
        "seed": args.seed,
        "seeds": [args.seed + i for i in range(args.episodes)],
        "config": config_dict(config),
        "lattice": {k: list(v) for k, v in lattice.items()},
        "risk_options": asdict(risk),
        "gap_options": asdict(gap),
        "quick": args.quick,
        "threads": args.threads,
        "workers": args.workers,
        "device": str(device),
        "backend": sumo.__name__,
        "sumo_version": getattr(sumo, "__version__", None),
        "pip_native_version": __version__,
    }
    header = json.loads(json.dumps(header))  # as the JSON records it (tuples as lists), for --resume to compare
    path = args.out / "closed_loop.json"
    runs, wall0 = _resumed(path, header, names, info) if args.resume else ({name: {} for name in names}, 0.0)
    resumed = sum(map(len, runs.values()))
    _atomic.ensure_dir(args.out, "--out")
    bar = None
    if not args.no_progress:
        from tqdm.auto import tqdm

        total = len(names) * args.episodes
        bar = tqdm(total=total, initial=resumed, unit="episode", desc="closed loop", dynamic_ncols=True)
    t0 = time.perf_counter()

    def save(complete: bool = False) -> dict:
        doc = _document(header, names, info, runs, wall0 + time.perf_counter() - t0, complete)
        _atomic.write_text(path, json.dumps(doc, indent=2) + "\n", what=path.name)
        return doc

    try:
        net, routes = prepare_network(args.out / "sumo", sc, config.sim_minutes(sc), config.demand_scale)
        save()
        for name in names:
            if len(runs[name]) == args.episodes:
                continue
            if name in ANCHORS:
                planner = None if name == "sumo" else make_idm_planner(sc, config)
            else:
                planner = make_planner(
                    models[name],
                    sc,
                    lattice=lattice,
                    speed_limit=config.speed_limit,
                    risk_options=risk,
                    gap_options=gap,
                )
            if bar is not None:
                bar.set_postfix_str(name)

            def tick(i, ep, row=runs[name]):
                row[i] = ep
                save()
                if bar is not None:
                    bar.update(1)

            run_episodes(
                planner if planner is not None else "sumo",
                args.episodes,
                seed=args.seed,
                config=config,
                on_episode=tick,
                workers=args.workers,
                net=net,
                routes=routes,
                done=list(runs[name].values()),
            )
    finally:
        if bar is not None:
            bar.close()
    doc = save(complete=True)
    print(
        f"{sc.name}: {args.episodes} episodes per row, seeds {args.seed}..{args.seed + args.episodes - 1}, "
        f"{'quick, ' if args.quick else ''}{config.max_time:g} s of control, demand x{config.demand_scale:g}; "
        f"{time.perf_counter() - t0:.0f} s"
        + (f" (resumed: {resumed} of {len(names) * args.episodes} episodes from {path.name})" if args.resume else "")
    )
    print(format_table(doc["models"]))
    print(f"\nwrote {path}")
    return 0


def _document(header: dict, names: list, info: dict, runs: dict, wall: float, complete: bool) -> dict:
    """The JSON of a run: ``header`` (what it was run with), whether it is complete, the episodes done per model,
    and per model with at least one episode where it came from, the aggregate and every episode's record."""
    from ..closedloop import aggregate

    models = {}
    for name in names:
        episodes = [runs[name][i] for i in sorted(runs[name])]
        if episodes:
            models[name] = {**info[name], "aggregate": aggregate(episodes), "episodes": episodes}
    done = {name: len(runs[name]) for name in names}
    return {**header, "complete": complete, "episodes_done": done, "wall_s": wall, "models": models}


#: what --resume compares: the JSON's field and the argument that sets it, in the order they are checked (the
#: configuration's other fields and the lattice are --quick's)
RESUME_FIELDS = (
    ("scenario", "--scenario"),
    ("quick", "--quick"),
    ("seed", "--seed"),
    ("episodes", "--episodes"),
    ("config.max_time", "--max-time"),
    ("config.demand_scale", "--demand-scale"),
    ("risk_options.model", "--risk-model"),
    ("risk_options.reactions", "--reactions"),
    ("risk_options.sigma_scale", "--sigma-scale"),
    ("config", "--quick"),
    ("lattice", "--quick"),
    ("risk_options", "the risk options"),
    ("gap_options.enabled", "--safe-gap"),
    ("gap_options", "the safe-gap options"),
    ("threads", "--threads"),
    ("device", "--device"),
    ("backend", "SUMO's backend"),
    ("sumo_version", "SUMO's version"),
    ("pip_native_version", "pip_native's version"),
)
_MISSING = object()


def _field(doc: dict, key: str):
    for part in key.split("."):
        doc = doc.get(part, _MISSING) if isinstance(doc, dict) else _MISSING
    return doc


def _difference(doc: dict, header: dict, names: list, info: dict) -> "tuple[str, object, object] | None":
    """(argument, recorded value, this run's) of the first argument of this run that differs from the run that
    wrote ``doc``, or None: the models (their names and order, then where each came from) and
    :data:`RESUME_FIELDS`."""
    recorded = list(doc["episodes_done"])
    if recorded != names:
        return "--models", ",".join(map(str, recorded)), ",".join(names)
    for name, row in doc["models"].items():
        if name not in info:
            return "--models", ",".join(doc["models"]), ",".join(names)
        for key in sorted(set(row) - {"aggregate", "episodes"} | set(info[name])):
            if row.get(key, _MISSING) != info[name].get(key, _MISSING):
                return f"model {name}'s {key}", row.get(key), info[name].get(key)
    for key, arg in RESUME_FIELDS:
        old = _field(doc, key)
        if old != _field(header, key):
            return arg, None if old is _MISSING else old, _field(header, key)
    return None


def _resumed(path: Path, header: dict, names: list, info: dict) -> "tuple[dict, float]":
    """({model: {episode index: record}}, wall time so far) of the run in ``path`` that --resume continues; a
    UserError when there is none, it is not a closed-loop run's JSON, or it was written with other arguments
    (naming the first that differs)."""
    from ..closedloop.runner import index_done
    from ..errors import UserError

    if not path.is_file():
        raise UserError(f"nothing to resume: {path} does not exist")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise UserError(f"--resume: {path} cannot be read as JSON: {exc}") from None
    if not (
        isinstance(doc, dict) and isinstance(doc.get("models"), dict) and isinstance(doc.get("episodes_done"), dict)
    ):
        raise UserError(f"--resume: {path} is not the JSON of a closed-loop run (no models and episodes_done)")
    for name, row in doc["models"].items():
        if not isinstance(row, dict):
            raise UserError(f"--resume: {path}: model {name}: its row must be an object; got {type(row).__name__}")
    diff = _difference(doc, header, names, json.loads(json.dumps(info)))  # info as the JSON records it
    if diff is not None:
        arg, old, new = diff
        raise UserError(
            f"--resume: {path} was written with {arg} = {json.dumps(old)} (this run: {json.dumps(new)}): give the "
            "arguments of that run, or leave out --resume to start over"
        )
    runs = {}
    for name in names:
        episodes = doc["models"].get(name, {}).get("episodes", [])
        try:
            if not isinstance(episodes, list):
                raise ValueError(f"episodes must be a list; got {type(episodes).__name__}")
            runs[name] = index_done(episodes, header["seeds"])
        except ValueError as exc:
            raise UserError(f"--resume: {path}: model {name}: {exc}") from None
    wall = doc.get("wall_s")
    return runs, float(wall) if isinstance(wall, (int, float)) and wall >= 0 else 0.0
