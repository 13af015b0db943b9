"""SUMO's side of the closed loop: the backend (libsumo in-process, or TraCI), the scenario's network and demand
(:func:`prepare_network`), and :class:`Traffic`, every vehicle's road-frame state each step with the 10 Hz buffers
that the planner's scenes are taken from.

SUMO runs without its sublane model, as when the training data were simulated: the ego belongs to the lane of its
centre, and SUMO's collision check also sees the part of it that reaches into the neighbouring lane.
"""

from __future__ import annotations

import contextlib
import io
import xml.etree.ElementTree as ET
from collections import deque
from pathlib import Path

import numpy as np

from ..sim.run import build_network
from ..sim.scenarios import Scenario, get_scenario
from ..sim.sumo_tools import INSTALL_HINT, SumoNotFoundError, find_binary
from .config import BUFFER, EVERY, HISTORY_POINTS, STEP
from .road import RoadGeometry

__all__ = ["sumo_backend", "prepare_network", "sumo_args", "Traffic"]


def sumo_backend(name: str = "auto"):
    """(module, sumo binary or None): libsumo in-process, else TraCI with the sumo binary."""
    if name not in ("auto", "libsumo", "traci"):
        raise ValueError(f"backend must be 'auto', 'libsumo' or 'traci'; got {name!r}")
    if name in ("auto", "libsumo"):
        try:
            # libsumo prints a note about pyarrow's version on import (it bundles its own arrow, unused here)
            with contextlib.redirect_stdout(io.StringIO()):
                import libsumo
            return libsumo, None
        except ImportError:
            if name == "libsumo":
                raise SumoNotFoundError(f"the closed loop needs SUMO's libsumo Python module; {INSTALL_HINT}") from None
    try:
        import traci
    except ImportError:
        raise SumoNotFoundError(
            f"the closed loop needs SUMO's libsumo (or traci) Python module; {INSTALL_HINT}"
        ) from None
    return traci, find_binary("sumo")


def prepare_network(
    directory, sc: "Scenario | str" = "merge", minutes: float = 5.0, demand_scale: float = 1.0
) -> "tuple[Path, Path]":
    """Write the scenario's network (netconvert) and its demand scaled by ``demand_scale`` into ``directory``;
    returns (net, routes)."""
    sc = get_scenario(sc) if isinstance(sc, str) else sc
    if not demand_scale >= 0:
        raise ValueError(f"demand_scale must be >= 0; got {demand_scale}")
    directory = Path(directory).resolve()
    directory.mkdir(parents=True, exist_ok=True)
    paths, net = build_network(sc, directory, minutes)
    routes = paths["routes"]
    if demand_scale != 1.0:
        tree = ET.parse(routes)
        root = tree.getroot()
        for flow in list(root.iter("flow")):
            rate = float(flow.get("period")[len("exp(") : -1]) * demand_scale
            if rate > 0:
                flow.set("period", f"exp({rate:.6g})")
            else:
                root.remove(flow)
        tree.write(routes, encoding="UTF-8", xml_declaration=True)
    return net, routes


def sumo_args(net: Path, routes: Path, sc: Scenario, seed: int) -> list:
    """The arguments of one episode's SUMO run (after the binary's name): 0.1 s steps, no teleports, collisions
    warned about (the loop judges them), SUMO's random seed ``seed``."""
    return [
        "-n",
        str(net),
        "-r",
        str(routes),
        "--step-length",
        f"{STEP:g}",
        "--seed",
        str(int(seed)),
        "--lanechange.duration",
        f"{sc.lanechange_duration:g}",
        "--time-to-teleport",
        "-1",
        "--collision.action",
        "warn",
        "--collision.check-junctions",
        "true",
        "--collision.mingap-factor",
        "0",
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--xml-validation",
        "never",
        "--xml-validation.net",
        "never",
        "--xml-validation.routes",
        "never",
    ]


class Traffic:
    """Positions of every vehicle each step, 10 Hz buffers of their centres, their sizes."""

    def __init__(self, sumo, geometry: RoadGeometry):
        self.sumo, self.g = sumo, geometry
        self._road_lanes = geometry.road_lanes()
        self.buffers: dict = {}
        self.size: dict = {}
        self.number: dict = {}
        self.ids: list = []

    def update(self):
        v = self.sumo.vehicle
        ids = list(v.getIDList())
        for vid in ids:
            if vid not in self.size:
                self.size[vid] = (v.getLength(vid), v.getWidth(vid))
                self.number[vid] = len(self.number)
        length = np.array([self.size[i][0] for i in ids])
        front = np.array([v.getPosition(i) for i in ids]).reshape(-1, 2)
        angle = np.array([v.getAngle(i) for i in ids])
        speed = np.array([v.getSpeed(i) for i in ids])
        self.centre, self.heading = self.g.centre_from_sumo(front, angle, length)
        self.speed = speed
        self.index = {vid: k for k, vid in enumerate(ids)}
        present = set(ids)
        for gone in [i for i in self.buffers if i not in present]:
            del self.buffers[gone]
        for k, vid in enumerate(ids):
            self.buffers.setdefault(vid, deque(maxlen=BUFFER)).append(self.centre[k].copy())
        self.ids = ids

    def near(self, ego: str, window: float) -> np.ndarray:
        """Indices (into ids) of the vehicles within ``window`` of the ego, the ego first."""
        e = self.index[ego]
        close = np.flatnonzero(np.abs(self.centre[:, 1] - self.centre[e, 1]) <= window)
        return np.r_[e, close[close != e]]

    def scene(self, ego: str, window: float, time_s: float):
        """The planner's scene at ``time_s``: the 5 Hz histories (every second buffered centre back from now) of
        the vehicles within ``window`` of the ego, the ego first, the lanes at the ego's position, where each
        ends (``lane_ends``, inf: it does not) and which go on as the off-ramp (``lane_exits``), and the road's every
        lane (``road_lanes``: each target's lane is looked up where the target is). ``scene.meta["vehicles"]``: every one of those vehicles' id,
        centre, velocity (SUMO's speed along its heading) and size now, the ego first (for rule-based planners,
        which need the speeds of the vehicles beyond the prediction's grid too)."""
        from ..planning import scene_from_state

        sel = self.near(ego, window)
        hist = np.full((sel.size, HISTORY_POINTS, 2), np.nan)
        n_hist = np.zeros(sel.size, dtype=np.int64)
        for r, k in enumerate(sel):
            buf = self.buffers[self.ids[k]]
            pts = [buf[j] for j in range(len(buf) - 1, -1, -EVERY)][:HISTORY_POINTS]  # t, t - 0.2 s, ...
            hist[r, HISTORY_POINTS - len(pts) :] = pts[::-1]
            n_hist[r] = len(pts) - 1
        ids = [self.ids[k] for k in sel]
        size = np.array([self.size[i] for i in ids])
        y = float(self.centre[sel[0], 1])
        lanes = self.g.lanes_at(y)
        scene = scene_from_state(
            hist,
            n_hist,
            size,
            0,
            lanes,
            lane=self.g.lane_of(hist[:, -1, 0]),
            ids=np.array([self.number[i] for i in ids]),
            road_bounds=(0.0, lanes[-1] + 0.5 * self.g.lane_width),
            time=time_s,
            lane_ends=self.g.lane_ends_at(y),
            lane_exits=self.g.lane_exits_at(y),
            road_lanes=self._road_lanes,
        )
        heading = self.heading[sel]
        scene.meta["vehicles"] = {
            "id": ids,
            "position": self.centre[sel].copy(),
            "velocity": self.speed[sel, None] * np.stack((np.cos(heading), np.sin(heading)), axis=-1),
            "size": size,
        }
        return scene
