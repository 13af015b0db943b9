"""Closed-loop evaluation of the planner: it drives an ego vehicle through SUMO's merge scenario, replanning every
0.1 s, while the other vehicles stay SUMO-driven and react to it.

- :mod:`.config`: :class:`EpisodeConfig` (and :data:`QUICK`), the step, the outcomes;
- :mod:`.merge`: the merge's road in the planner's frame (:class:`MergeGeometry`) and the planner that knows it
  (:class:`MergePlanner`, :func:`make_planner`, the closed loop's lattices);
- :mod:`.traffic`: SUMO's backend, network and demand, every vehicle's state and history (:class:`Traffic`);
- :mod:`.motion`: the ego moved along the chosen plan (:func:`advance`), comfort from its motion;
- :mod:`.episode`: :class:`Episode`, one episode made of those parts, with collision, outcome and margin checks;
- :mod:`.runner`: :func:`run_episode`, :func:`run_episodes`, :func:`aggregate`.

    episodes = run_episodes(build_model("cv"), n_episodes=10, seed=1)
    summary = aggregate(episodes)          # collision rate, merge success rate, progress, comfort, latency

The traffic comes from :mod:`pip_native.sim` (the scenarios that also generate the training data). Needs the
``sim`` extra (``pip install 'pip_native[sim]'``): SUMO's ``libsumo`` in-process, or TraCI with the ``sumo``
binary as a fallback.
"""

from .config import OUTCOMES, QUICK, STEP, EpisodeConfig, config_dict
from .episode import Episode
from .merge import CLOSED_LOOP_LATTICE, QUICK_LATTICE, MergeGeometry, MergePlanner, NoCandidate, make_planner
from .motion import advance
from .runner import aggregate, run_episode, run_episodes
from .traffic import prepare_network, sumo_backend

__all__ = [
    "EpisodeConfig",
    "QUICK",
    "CLOSED_LOOP_LATTICE",
    "QUICK_LATTICE",
    "MergeGeometry",
    "MergePlanner",
    "NoCandidate",
    "make_planner",
    "sumo_backend",
    "prepare_network",
    "Episode",
    "advance",
    "run_episode",
    "run_episodes",
    "aggregate",
    "config_dict",
    "OUTCOMES",
    "STEP",
]
