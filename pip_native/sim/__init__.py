"""Highway traffic simulated with Eclipse SUMO (the embedded default dataset), written in a real raw format.

``simulate("merge", minutes=15, seed=1, out_dir="data/sim")`` builds the scenario's road from generated plain XML
with ``netconvert``, runs ``sumo`` headless at 0.1 s steps (no teleports, smooth lane changes) and writes the
trajectories in the NGSIM ``.txt`` layout plus a ``scenario.json``. Needs the ``sim`` extra
(``pip install 'pip_native[sim]'``).
"""

from .run import simulate
from .scenarios import SCENARIOS, Scenario, get_scenario
from .sumo_tools import SumoNotFoundError, find_binary, sumo_version

__all__ = ["simulate", "SCENARIOS", "Scenario", "get_scenario", "SumoNotFoundError", "find_binary", "sumo_version"]
