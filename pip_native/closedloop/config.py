"""What one closed-loop episode is: its timing, its parameters (:class:`EpisodeConfig`) and how it can end."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ..sim.scenarios import Scenario
from ..spec import SPEC

__all__ = ["STEP", "OUTCOMES", "HISTORY_POINTS", "EVERY", "BUFFER", "EpisodeConfig", "QUICK", "config_dict"]

#: simulation step and replanning period [s]
STEP = 0.1
#: how an episode ends: the ego reached the finish line, hit a vehicle, reached the end of a lane (its starting
#: lane: the acceleration lane, the dropped lane) still in it, or ran out of time
OUTCOMES = ("completed", "collision", "lane_end", "timeout")
#: 5 Hz history points of a scene, t - 3 s ... t
HISTORY_POINTS = SPEC.history_steps
#: simulation steps per history step (2)
EVERY = int(round(SPEC.dt / STEP))
#: 10 Hz centres each vehicle's buffer keeps: enough for a scene's history
BUFFER = EVERY * (HISTORY_POINTS - 1) + 1


@dataclass(frozen=True)
class EpisodeConfig:
    """One episode of a scenario (:data:`pip_native.sim.scenarios.SCENARIOS`). Lengths in m (road frame), times
    in s."""

    scenario: str = "merge"
    warmup: "float | None" = None
    """SUMO-only traffic before the ego enters; None: the scenario's warm-up (120 s for merge)."""
    ego_depart_y: "float | None" = None
    """where the ego's front is put in its starting lane; None: the road's (:class:`~.road.RoadGeometry`
    ``depart_y``: 5 m past the ramp's bend, 705 m in the merge, or 500 m upstream of the end of the lane that
    ends)."""
    ego_depart_speed: float = 20.0
    handover: float = 1.0
    """SUMO drives the ego this long after its insertion (its first history points), then the planner does."""
    max_time: float = 40.0
    """of planner control; an episode that has not ended by then is a timeout."""
    finish_after: float = 150.0
    """the episode is completed when the ego's centre is this far beyond the end of the acceleration lane."""
    demand_scale: float = 1.0
    """multiplies the scenario's traffic demand (0: the ego alone, with the obstacle if there is one)."""
    window: float = 120.0
    """vehicles whose centre is within this longitudinal distance of the ego's enter the scene."""
    obstacle: "tuple | None" = None
    """(lane id, y of the front[, vType]) of a vehicle standing still from the ego's insertion on (vType: one of
    the fleet's, default "car"); None: none."""
    speed_limit: "float | None" = None
    """the planner's top speed (LatticeOptions.speed_max when make_planner builds the lattice); None: the
    scenario's speed limit."""

    def resolved_warmup(self, sc: Scenario) -> float:
        return float(sc.warmup if self.warmup is None else self.warmup)

    def sim_minutes(self, sc: Scenario) -> float:
        """Minutes of demand to write: warm-up, a minute for the ego's insertion, the control time, a margin."""
        return (self.resolved_warmup(sc) + 60.0 + self.handover + self.max_time + 30.0) / 60.0


#: short episodes for smoke tests and ``--quick``: 40 s warm-up (traffic has reached the ramp), 12 s of control
QUICK = EpisodeConfig(warmup=40.0, max_time=12.0, finish_after=50.0)


def config_dict(config: EpisodeConfig) -> dict:
    """The configuration as a JSON-ready dict (tuples as lists)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()}
