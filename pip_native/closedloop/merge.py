"""The planner that knows the closed loop's road (:class:`MergePlanner`, built by :func:`make_planner` with the
closed loop's lattice); ``MergeGeometry`` is :class:`~pip_native.closedloop.road.RoadGeometry` (every scenario's
road, the merge's among them).

The ends of lanes (the merge's acceleration lane at 1100 m, the lane drop's lane 4 at 1400 m) and the barrier
between an on-ramp and the main road are not in the lattice's lane model: :class:`MergePlanner` removes the
candidates that enter those areas (:func:`pip_native.planning.restrict_lattice`) and passes the scene's
``lane_ends`` to the cost.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from ..sim.scenarios import Scenario, get_scenario
from .road import RoadGeometry

__all__ = ["CLOSED_LOOP_LATTICE", "QUICK_LATTICE", "MergeGeometry", "MergePlanner", "NoCandidate", "make_planner"]

#: the closed loop's default candidate lattice: 3 lanes x 2 lateral durations x 6 speeds x 2 longitudinal
#: durations (72 combinations before the limits), a quarter of the planner's default, for 10 Hz on a CPU
CLOSED_LOOP_LATTICE = dict(
    lane_offsets=(-1, 0, 1),
    lateral_durations=(3.0, 4.5),
    speed_offsets=(-8.0, -4.0, -2.0, 0.0, 2.0, 4.0),
    longitudinal_durations=(2.0, 4.0),
)
#: ``--quick``: 3 lanes x 1 x 4 x 1 (12 combinations)
QUICK_LATTICE = dict(
    lane_offsets=(-1, 0, 1),
    lateral_durations=(3.0,),
    speed_offsets=(-6.0, -3.0, 0.0, 3.0),
    longitudinal_durations=(3.0,),
)


#: the closed loop's road (every scenario's, not only the merge's: :class:`~pip_native.closedloop.road.RoadGeometry`)
MergeGeometry = RoadGeometry


class MergePlanner:
    """A :class:`pip_native.planning.Planner` that knows the scenario's road.

    * The lattice: the candidates that :meth:`MergeGeometry.forbidden` rejects at any future sample are dropped
      (counted as ``off_road``); when none is left, those that enter the forbidden area last are kept (the ego
      then brakes or merges as late as it can).
    * The route: while the ego's centre is in a lane that ends (the acceleration lane, a dropped lane), the
      cost's lane term pulls toward the centre of the nearest lane that does not end (``preferred_lateral`` of :func:`~pip_native.planning.score_plans`), not
      toward the lane it is in; elsewhere toward its current lane, as :meth:`Planner.plan` does.

    Otherwise one cycle is :meth:`Planner.plan`'s (the same prediction, risk and weights). When the lattice keeps
    no candidate at all (e.g. nearly stopped while braking: every speed profile breaks a limit), the result is a
    :class:`NoCandidate` (``choice`` -1) without a prediction."""

    def __init__(self, planner, geometry: MergeGeometry):
        self.planner = planner
        self.geometry = geometry

    def preferred_lateral(self, scene) -> "float | None":
        return self.geometry.route_lateral(float(scene.ego_state[0]))

    def plan(self, scene):
        from ..planning import restrict_lattice  # (pip_native.planning imports torch: on first use)

        p = self.planner
        timings: dict = {}
        t0 = time.perf_counter()
        lattice = p.candidates(scene)
        if lattice.position.shape[0] == 0:
            return NoCandidate(lattice)
        lattice = restrict_lattice(lattice, self.geometry, *map(float, scene.ego_size))
        timings["lattice"] = time.perf_counter() - t0
        return p.score(
            scene, lattice, timings, t0, preferred_lateral=self.preferred_lateral(scene), lane_ends=scene.lane_ends
        )


@dataclass
class NoCandidate:
    """A planning cycle without any candidate plan (the loop brakes in lane instead)."""

    lattice: object
    choice: int = -1
    n_candidates: int = 0


def make_planner(
    model,
    sc: "Scenario | str" = "merge",
    lattice=None,
    weights=None,
    speed_limit=None,
    min_prob: "float | None" = None,
    risk_options=None,
    gap_options=None,
):
    """A :class:`MergePlanner` around ``Planner(model)`` with the closed loop's lattice (``lattice``: a
    LatticeOptions, or a dict of its fields; default :data:`CLOSED_LOOP_LATTICE`) capped at the speed limit.
    ``risk_options``: a RiskOptions, default RiskOptions(); ``min_prob``, when given, sets its min_mode_prob (the
    planner's one mode-probability knob, see :class:`~pip_native.planning.Planner`); ``gap_options``: a
    GapOptions (:mod:`pip_native.planning.safety`), default GapOptions()."""
    from ..kernels.lattice import LatticeOptions
    from ..planning import Planner

    sc = get_scenario(sc) if isinstance(sc, str) else sc
    vmax = float(sc.speed_limit if speed_limit is None else speed_limit)
    if lattice is None:
        lattice = CLOSED_LOOP_LATTICE
    if isinstance(lattice, dict):
        lattice = LatticeOptions(**{"speed_max": vmax, **lattice})
    return MergePlanner(
        Planner(
            model,
            lattice_options=lattice,
            weights=weights,
            risk_options=risk_options,
            min_prob=min_prob,
            gap_options=gap_options,
        ),
        MergeGeometry.of(sc),
    )
