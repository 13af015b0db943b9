"""Planning with PiP: a lattice of candidate ego plans, the others' predicted reaction to each, collision risk and
cost, the choice.

* :func:`plan_lattice` (C++ kernel, :mod:`pip_native.kernels.lattice`): candidate plans from the ego state and the
  lane layout, infeasible ones removed with the reason counted.
* :func:`collision_risk`, :func:`score_plans` (:mod:`.cost`): risk from per-candidate predictions with
  :func:`pip_native.kernels.collision_probability` (or grown boxes, :func:`pip_native.kernels.first_collision`),
  split by leader / follower / side, cost terms and the chosen candidate; :func:`shared_prediction` for
  predictors that ignore the plan (the constant-velocity / fixed-prediction baseline).
* :func:`with_fallback` (:mod:`.fallback`): the braking candidate that :meth:`Planner.candidates` always appends.
* :func:`gap_margin`, :class:`GapOptions` (:mod:`.safety`): the safe-gap rule, a plan kept only if the ego could
  still stop behind every vehicle in its path should that vehicle brake hard now.
"""

from ..kernels.lattice import LATTICE_REASONS, Lattice, LatticeOptions, plan_lattice
from .cost import (
    REACTIONS,
    RELATIONS,
    RISK_MODELS,
    SIGMA_MODES,
    CostWeights,
    Risk,
    RiskOptions,
    Scores,
    collision_risk,
    relations,
    score_plans,
    shared_prediction,
    target_poses,
)
from .fallback import is_fallback, with_fallback
from .planner import Planner, PlanResult, default_plan
from .predict import CandidatePrediction, predict_candidates, predict_candidates_loop, uses_plan
from .restrict import restrict_lattice
from .safety import GapOptions, gap_margin, target_velocity
from .scene import (
    SCENE_KINDS,
    Scene,
    ego_state_from_history,
    find_scenes,
    lane_centres,
    scene_from_dataset,
    scene_from_state,
)

__all__ = [
    "LATTICE_REASONS",
    "Lattice",
    "LatticeOptions",
    "plan_lattice",
    "REACTIONS",
    "RELATIONS",
    "RISK_MODELS",
    "with_fallback",
    "is_fallback",
    "SIGMA_MODES",
    "CostWeights",
    "Risk",
    "RiskOptions",
    "Scores",
    "collision_risk",
    "relations",
    "score_plans",
    "shared_prediction",
    "target_poses",
    "Planner",
    "PlanResult",
    "default_plan",
    "CandidatePrediction",
    "predict_candidates",
    "predict_candidates_loop",
    "uses_plan",
    "restrict_lattice",
    "GapOptions",
    "gap_margin",
    "target_velocity",
    "Scene",
    "SCENE_KINDS",
    "ego_state_from_history",
    "find_scenes",
    "lane_centres",
    "scene_from_dataset",
    "scene_from_state",
]
