"""Running closed-loop episodes and summing them up.

    episodes = run_episodes(build_model("cv"), n_episodes=10, seed=1)
    summary = aggregate(episodes)          # collision rate, merge success rate, progress, comfort, latency

SUMO comes from ``libsumo`` (in-process, the ``sim`` extra), or TraCI with the ``sumo`` binary as a fallback.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from ..sim.scenarios import get_scenario
from .config import OUTCOMES, EpisodeConfig
from .episode import Episode
from .merge import MergeGeometry, MergePlanner, make_planner
from .traffic import prepare_network, sumo_args, sumo_backend

__all__ = ["run_episode", "run_episodes", "aggregate"]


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
    at t + 0.2 ... t + 5 s (a :class:`MergePlanner`, a :class:`~pip_native.planning.Planner`); a result with
    ``choice < 0`` (no candidate) makes the ego brake in its lane. ``net``/``routes``: from
    :func:`prepare_network` (built in ``workdir`` or a temporary directory when not given).
    """
    sc = get_scenario(config.scenario)
    g = MergeGeometry.of(sc)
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
    import torch

    if isinstance(model_or_planner, (str, Path)):
        from ..checkpoint import model_from_checkpoint

        model_or_planner = model_from_checkpoint(model_or_planner)
    if isinstance(model_or_planner, torch.nn.Module):
        return make_planner(model_or_planner, sc, speed_limit=config.speed_limit)
    from ..planning import Planner

    if isinstance(model_or_planner, Planner):
        return MergePlanner(model_or_planner, MergeGeometry.of(sc))
    if not callable(getattr(model_or_planner, "plan", None)):
        raise TypeError(
            "expected a model, a checkpoint path, a Planner or an object with plan(scene); got "
            f"{type(model_or_planner).__name__}"
        )
    return model_or_planner


def run_episodes(
    model_or_planner,
    n_episodes: int,
    seed: int = 1,
    config: EpisodeConfig = EpisodeConfig(),  # noqa: B008 (a frozen dataclass)
    backend: str = "auto",
    workdir=None,
    on_episode=None,
) -> list:
    """``n_episodes`` episodes with SUMO seeds ``seed``, ``seed + 1``, ... (the traffic and, through it, the
    ego's insertion differ per seed; the same seed gives the same episode). ``model_or_planner``: a pip_native
    model (planned with :func:`make_planner`), a checkpoint path, a Planner (wrapped in :class:`MergePlanner`)
    or any object with ``plan(scene)``. ``on_episode(index, metrics)`` is called after each. Returns the
    episodes' metric dicts (:func:`run_episode`)."""
    if isinstance(n_episodes, bool) or int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer; got {n_episodes!r}")
    sc = get_scenario(config.scenario)
    planner = _as_planner(model_or_planner, sc, config)
    sumo_backend(backend)  # fail before building anything when SUMO is missing
    out = []
    with tempfile.TemporaryDirectory(prefix="pip-loop-", dir=workdir) as tmp:
        net, routes = prepare_network(tmp, sc, config.sim_minutes(sc), config.demand_scale)
        for i in range(int(n_episodes)):
            ep = run_episode(planner, seed + i, config, net, routes, backend)
            ep["episode"] = i
            out.append(ep)
            if on_episode is not None:
                on_episode(i, ep)
    return out


def _mean(values) -> "float | None":
    vals = [float(x) for x in values if x is not None]
    return float(np.mean(vals)) if vals else None


def aggregate(episodes: list) -> dict:
    """Rates and means over episodes: collision rate, merge success rate, outcome counts, mean progress and
    speed, comfort (mean of the per-episode RMS accelerations and jerks), safety margins (mean, median and worst
    of the per-episode minima), where the collisions were (the other vehicle ahead of the ego, behind it, or side
    by side: judged from their positions a step before), planning latency (median of the per-episode medians)."""
    n = len(episodes)
    if n == 0:
        raise ValueError("no episodes to aggregate")
    out = {
        "episodes": n,
        "collision_rate": sum(e["collision"] for e in episodes) / n,
        "merge_success_rate": sum(e["merge_success"] for e in episodes) / n,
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
    merges = [e["merge"]["y_m"] for e in episodes if e["merge"]]
    out["mean_merge_y_m"] = _mean(merges)
    out["latency_ms_median"] = float(np.median([e["latency_ms_median"] for e in episodes]))
    out["latency_ms_p95"] = float(np.max([e["latency_ms_p95"] for e in episodes]))
    out["wall_s"] = float(sum(e["wall_s"] for e in episodes))
    return out
