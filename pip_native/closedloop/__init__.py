"""Closed-loop evaluation of the planner: it drives an ego vehicle through any of SUMO's scenarios (the merge, the
lane drop, ...), replanning every 0.1 s, while the other vehicles stay SUMO-driven and react to it; two anchors on
the same seeds: SUMO's own driver models ("sumo") and IDM + MOBIL ("idm").

- :mod:`.config`: :class:`EpisodeConfig` (and :data:`QUICK`), the step, the outcomes;
- :mod:`.road`: any scenario's road in the planner's frame (:class:`RoadGeometry`, also ``MergeGeometry``): where
  each lane starts and ends, the ego's start and target lanes;
- :mod:`.merge`: the planner that knows the road (:class:`MergePlanner`, :func:`make_planner`, the lattices);
- :mod:`.idm`: the rule-based anchor, IDM + MOBIL (:class:`IDMPlanner`);
- :mod:`.traffic`: SUMO's backend, network and demand, every vehicle's state and history (:class:`Traffic`);
- :mod:`.motion`: the ego moved along the chosen plan (:func:`advance`), comfort from its motion;
- :mod:`.episode`: :class:`Episode`, one episode made of those parts, with collision, outcome and margin checks;
- :mod:`.runner`: :func:`run_episode`, :func:`run_episodes` (``workers`` processes), :func:`aggregate` (Wilson
  intervals), :func:`wilson`.

    episodes = run_episodes(build_model("cv"), n_episodes=10, seed=1)
    summary = aggregate(episodes)          # collision rate, merge success rate, progress, comfort, latency

The traffic comes from :mod:`pip_native.sim` (the scenarios that also generate the training data). Needs the
``sim`` extra (``pip install 'pip_native[sim]'``): SUMO's ``libsumo`` in-process, or TraCI with the ``sumo``
binary as a fallback.
"""

from .config import OUTCOMES, QUICK, STEP, EpisodeConfig, config_dict
from .episode import COLLISION_KINDS, FAULTS, Episode, collision_kind
from .idm import IDMOptions, IDMPlan, IDMPlanner, idm_acceleration
from .merge import CLOSED_LOOP_LATTICE, QUICK_LATTICE, MergeGeometry, MergePlanner, NoCandidate, make_planner
from .motion import advance
from .road import RoadGeometry
from .runner import ANCHORS, aggregate, make_idm_planner, run_episode, run_episodes, wilson
from .traffic import prepare_network, sumo_backend

__all__ = [
    "EpisodeConfig",
    "QUICK",
    "CLOSED_LOOP_LATTICE",
    "QUICK_LATTICE",
    "MergeGeometry",
    "RoadGeometry",
    "IDMOptions",
    "IDMPlan",
    "IDMPlanner",
    "idm_acceleration",
    "make_idm_planner",
    "ANCHORS",
    "wilson",
    "collision_kind",
    "COLLISION_KINDS",
    "FAULTS",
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
