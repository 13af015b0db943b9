"""Running closed-loop episodes (in one process or ``workers`` processes, each with its own SUMO) and summing them
up with 95 % Wilson intervals.

    episodes = run_episodes(build_model("cv"), n_episodes=10, seed=1)
    summary = aggregate(episodes)          # collision rate, merge success rate, progress, comfort, latency
    anchors = run_episodes("sumo", 10, seed=1), run_episodes("idm", 10, seed=1)   # the same seeds

SUMO comes from ``libsumo`` (in-process, the ``sim`` extra), or TraCI with the ``sumo`` binary as a fallback.
"""

from __future__ import annotations

import math
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ..sim.scenarios import get_scenario
from .config import OUTCOMES, EpisodeConfig
from .episode import COLLISION_KINDS, FAULTS, Episode
from .idm import IDMPlanner
from .merge import MergePlanner, make_planner
from .road import RoadGeometry
from .traffic import prepare_network, sumo_args, sumo_backend

__all__ = ["run_episode", "run_episodes", "index_done", "aggregate", "wilson", "make_idm_planner", "ANCHORS"]

#: the anchors ``run_episodes`` takes by name: SUMO's own driver models, and IDM + MOBIL (:class:`IDMPlanner`)
ANCHORS = ("sumo", "idm")
#: the normal quantile of a two-sided 95 % interval
Z95 = 1.959963984540054


def run_episode(
    planner,
    seed: int,
    config: EpisodeConfig = EpisodeConfig(),  # noqa: B008 (a frozen dataclass)
    net=None,
    routes=None,
    backend: str = "auto",
    trace: bool = False,
    workdir=None,
) -> dict:
    """One closed-loop episode with SUMO's random seed ``seed``; returns its metrics (a JSON-ready dict; with
    ``trace`` also "trace": per step the recorded and commanded ego centres and the planning latency).

    ``planner``: anything with ``plan(scene) -> result`` whose ``result.plan`` is (25, 2) road-frame positions
    at t + 0.2 ... t + 5 s (a :class:`MergePlanner`, a :class:`~pip_native.planning.Planner`, an
    :class:`IDMPlanner`); a result with ``choice < 0`` (no candidate) makes the ego brake in its lane. None:
    SUMO's own models drive the ego all the way (the "sumo" anchor). ``net``/``routes``: from
    :func:`prepare_network` (built in ``workdir`` or a temporary directory when not given).
    """
    sc = get_scenario(config.scenario)
    g = RoadGeometry.of(sc)
    if net is None or routes is None:
        with tempfile.TemporaryDirectory(prefix="pip-loop-", dir=workdir) as tmp:
            net, routes = prepare_network(tmp, sc, config.sim_minutes(sc), config.demand_scale)
            return run_episode(planner, seed, config, net, routes, backend, trace)
    sumo, binary = sumo_backend(backend)
    args = sumo_args(Path(net), Path(routes), sc, seed)
    t_wall = time.perf_counter()
    if binary is None:
        sumo.start(["sumo", *args])
    else:
        sumo.start([str(binary), *args])
    try:
        return Episode(sumo, planner, seed, config, sc, g).run(trace, t_wall)
    finally:
        sumo.close()


def _as_planner(model_or_planner, sc, config: EpisodeConfig):
    """The planner of ``run_episode`` (None: SUMO drives) for a model, checkpoint path, anchor name or planner."""
    import torch

    if isinstance(model_or_planner, str) and model_or_planner in ANCHORS:
        return None if model_or_planner == "sumo" else make_idm_planner(sc, config)
    if isinstance(model_or_planner, (str, Path)):
        from ..checkpoint import model_from_checkpoint

        model_or_planner = model_from_checkpoint(model_or_planner)
    if isinstance(model_or_planner, torch.nn.Module):
        return make_planner(model_or_planner, sc, speed_limit=config.speed_limit)
    from ..planning import Planner

    if isinstance(model_or_planner, Planner):
        return MergePlanner(model_or_planner, RoadGeometry.of(sc))
    if not callable(getattr(model_or_planner, "plan", None)):
        raise TypeError(
            "expected a model, a checkpoint path, a Planner or an object with plan(scene); got "
            f"{type(model_or_planner).__name__}"
        )
    return model_or_planner


def make_idm_planner(sc, config: EpisodeConfig = EpisodeConfig(), options=None) -> IDMPlanner:  # noqa: B008
    """The IDM + MOBIL anchor on scenario ``sc``'s road, its desired speed the planners' top speed (the
    configuration's ``speed_limit`` or the scenario's)."""
    from dataclasses import replace

    from .idm import IDMOptions

    sc = get_scenario(sc) if isinstance(sc, str) else sc
    vmax = float(sc.speed_limit if config.speed_limit is None else config.speed_limit)
    return IDMPlanner(RoadGeometry.of(sc), replace(IDMOptions() if options is None else options, desired_speed=vmax))


def run_episodes(
    model_or_planner,
    n_episodes: int,
    seed: int = 1,
    config: EpisodeConfig = EpisodeConfig(),  # noqa: B008 (a frozen dataclass)
    backend: str = "auto",
    workdir=None,
    on_episode=None,
    workers: int = 1,
    net=None,
    routes=None,
    done=None,
) -> list:
    """``n_episodes`` episodes with SUMO seeds ``seed``, ``seed + 1``, ... (the traffic and, through it, the
    ego's insertion differ per seed; the same seed gives the same episode). ``model_or_planner``: a pip_native
    model (planned with :func:`make_planner`), a checkpoint path, a Planner (wrapped in :class:`MergePlanner`),
    any object with ``plan(scene)``, or an anchor's name (:data:`ANCHORS`: "sumo", SUMO's own driver; "idm",
    :func:`make_idm_planner`). ``on_episode(index, metrics)`` is called after each (in seed order).
    ``workers`` > 1: the episodes run in that many processes (spawned; each with its own SUMO and one torch
    thread), with the same results as in one process (a script that calls this needs the ``if __name__ ==
    "__main__":`` guard: the workers are spawned). ``net``/``routes``: a network from
    :func:`prepare_network` (default: one built in a temporary directory). ``done``: episodes already run (the
    metric dicts of an earlier call with the same arguments, e.g. read back from the JSON of a run that was cut
    short, each with its "seed"): their seeds are not run again (nor passed to ``on_episode``) and the dicts are
    returned in their places (:func:`index_done`). Returns the episodes' metric dicts (:func:`run_episode`) in
    seed order."""
    if isinstance(n_episodes, bool) or int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer; got {n_episodes!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer; got {workers!r}")
    sc = get_scenario(config.scenario)
    planner = _as_planner(model_or_planner, sc, config)
    sumo_backend(backend)  # fail before building anything when SUMO is missing
    seeds = [seed + i for i in range(int(n_episodes))]
    out = index_done(done, seeds)
    if len(out) == len(seeds):
        return [out[i] for i in range(len(seeds))]
    if net is None or routes is None:
        with tempfile.TemporaryDirectory(prefix="pip-loop-", dir=workdir) as tmp:
            net, routes = prepare_network(tmp, sc, config.sim_minutes(sc), config.demand_scale)
            return _run_all(planner, seeds, out, config, net, routes, backend, on_episode, workers)
    return _run_all(planner, seeds, out, config, net, routes, backend, on_episode, workers)


def index_done(done, seeds: list) -> dict:
    """{index in ``seeds``: episode} of the episodes ``done`` (None: none), each a metric dict with the "seed" it
    was run with (its "episode" set to that index). ValueError when one is not a dict, has no "seed" of
    ``seeds``, or repeats another's."""
    index = {s: i for i, s in enumerate(seeds)}
    out = {}
    for ep in done or ():
        if not isinstance(ep, dict):
            raise ValueError(f"a done episode must be a dict of metrics; got {type(ep).__name__}")
        s = ep.get("seed")
        if isinstance(s, bool) or not isinstance(s, int) or s not in index:
            raise ValueError(f"a done episode's seed must be one of {seeds[0]}..{seeds[-1]}; got {s!r}")
        if index[s] in out:
            raise ValueError(f"two done episodes have seed {s}")
        out[index[s]] = {**ep, "episode": index[s]}
    return out


def _run_all(planner, seeds, out, config, net, routes, backend, on_episode, workers) -> list:
    """Runs the episodes of ``seeds`` whose index is not in ``out`` ({index: episode}, added to); all in seed
    order."""
    todo = [i for i in range(len(seeds)) if i not in out]

    def finish(i, ep):
        ep["episode"] = i
        out[i] = ep
        if on_episode is not None:
            on_episode(i, ep)

    if workers == 1 or len(todo) == 1:
        for i in todo:
            finish(i, run_episode(planner, seeds[i], config, net, routes, backend))
        return [out[i] for i in range(len(seeds))]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")
    n = min(workers, len(todo))
    initargs = (planner, os.getpid())
    with ProcessPoolExecutor(n, mp_context=ctx, initializer=_init_worker, initargs=initargs) as pool:
        futures = [(i, pool.submit(_worker_episode, seeds[i], config, str(net), str(routes), backend)) for i in todo]
        for i, f in futures:
            finish(i, f.result())
    return [out[i] for i in range(len(seeds))]


_WORKER: dict = {}


#: [s] how often a worker checks that the process that started it is still there
PARENT_CHECK = 1.0


def exit_with_parent(parent: int, period: float = PARENT_CHECK, exit=os._exit) -> threading.Thread:
    """Ends this process (``exit(1)``) once its parent is no longer process ``parent``: a worker whose parent was
    killed (a signal, an out-of-memory kill) would otherwise go on running episodes nobody collects. A daemon
    thread that checks every ``period`` seconds; returns it."""

    def watch():
        while os.getppid() == parent:
            time.sleep(period)
        exit(1)

    thread = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    thread.start()
    return thread


def _init_worker(planner, parent: int) -> None:
    """A worker process: one torch thread, the planner it plans every episode with, gone with its parent."""
    import torch

    exit_with_parent(parent)
    torch.set_num_threads(1)
    _WORKER["planner"] = planner


def _worker_episode(seed, config, net, routes, backend) -> dict:
    return run_episode(_WORKER["planner"], seed, config, net, routes, backend)


def wilson(k: int, n: int, z: float = Z95) -> "list[float]":
    """The Wilson score interval [lo, hi] of a rate of ``k`` in ``n`` (95 % by default)."""
    if n <= 0:
        raise ValueError(f"n must be positive; got {n}")
    if not 0 <= k <= n:
        raise ValueError(f"k must be in [0, n]; got k={k}, n={n}")
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return [0.0 if k == 0 else max(0.0, centre - half), 1.0 if k == n else min(1.0, centre + half)]


def _mean(values) -> "float | None":
    vals = [float(x) for x in values if x is not None]
    return float(np.mean(vals)) if vals else None


def aggregate(episodes: list) -> dict:
    """Rates and means over episodes: collision rate and merge success rate with their 95 % Wilson intervals
    (``*_ci95``: [lo, hi]), outcome counts, mean progress and speed, comfort (mean of the per-episode RMS
    accelerations and jerks), safety margins (mean, median and worst of the per-episode minima), where the
    collisions were (the other vehicle ahead of the ego, behind it, or side by side: judged from their positions a
    step before), their kinds (ego into a leader, rear-ended, side-swipe) and whose fault they were
    (:func:`~pip_native.closedloop.episode.collision_kind`), planning latency (median of the per-episode medians,
    the largest per-episode p95; None for the "sumo" anchor, which does not plan)."""
    n = len(episodes)
    if n == 0:
        raise ValueError("no episodes to aggregate")
    collisions = sum(bool(e["collision"]) for e in episodes)
    merges = sum(bool(e["merge_success"]) for e in episodes)
    out = {
        "episodes": n,
        "collisions": collisions,
        "collision_rate": collisions / n,
        "collision_rate_ci95": wilson(collisions, n),
        "merge_successes": merges,
        "merge_success_rate": merges / n,
        "merge_success_rate_ci95": wilson(merges, n),
        "merged_rate": sum(e["merged"] for e in episodes) / n,
        "outcomes": {o: sum(e["outcome"] == o for e in episodes) for o in OUTCOMES},
    }
    for key in (
        "progress_m",
        "mean_speed_mps",
        "duration_s",
        "rms_lon_accel",
        "rms_lat_accel",
        "rms_lon_jerk",
        "rms_lat_jerk",
        "max_abs_lon_accel",
        "max_abs_lat_accel",
        "fallback_cycles",
        "mean_candidates",
    ):
        out[f"mean_{key}"] = _mean(e[key] for e in episodes)
    for key in ("min_gap_m", "min_ttc_s", "min_follower_accel_mps2"):
        vals = [e[key] for e in episodes if e[key] is not None]
        out[f"mean_{key}"] = _mean(vals)
        out[f"worst_{key}"] = float(min(vals)) if vals else None
        out[f"median_{key}"] = float(np.median(vals)) if vals else None
    out["collisions_where"] = {w: sum(e["collision_where"] == w for e in episodes) for w in ("ahead", "behind", "side")}
    out["collision_kinds"] = {k: sum(e.get("collision_kind") == k for e in episodes) for k in COLLISION_KINDS.values()}
    out["collision_faults"] = {f: sum(e.get("collision_fault") == f for e in episodes) for f in FAULTS}
    out["mean_merge_y_m"] = _mean(e["merge"]["y_m"] for e in episodes if e["merge"])
    medians = [e["latency_ms_median"] for e in episodes if e["latency_ms_median"] is not None]
    p95 = [e["latency_ms_p95"] for e in episodes if e["latency_ms_p95"] is not None]
    out["latency_ms_median"] = float(np.median(medians)) if medians else None
    out["latency_ms_p95"] = float(np.max(p95)) if p95 else None
    out["wall_s"] = float(sum(e["wall_s"] for e in episodes))
    return out
