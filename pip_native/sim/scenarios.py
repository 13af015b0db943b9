"""Highway scenarios for SUMO: road geometry, fleet and demand, written as SUMO plain XML.

Road frame (SUMO network coordinates, metres): traffic drives toward +x; the left edge of the main carriageway is the
line y = 0 and the lanes lie below it (y < 0), so the lateral distance from the left edge is -y. Every main-road edge
is straight and left-aligned (SUMO's default ``spreadType="right"`` puts the lanes to the right of the edge's
geometry line), so lane *k* counted from the left (lane id *k*, 1 = leftmost) occupies ``(k-1)·w <= -y < k·w`` on
every edge, whatever the number of lanes there; an auxiliary lane on the right (the acceleration lane of an on-ramp)
simply gets the next id. Recording covers ``0 <= x <= length`` of the main road; an unrecorded run-in edge upstream
lets inserted vehicles settle first, and the ramp is recorded from where it joins the carriageway. An off-ramp leaves
from the rightmost lane of a section (an auxiliary lane that carries on only into the off-ramp, so through traffic
must leave it before the section ends); the off-ramp itself is not recorded: an exiting vehicle's track ends where
it leaves the carriageway.

Driver heterogeneity (a scenario's ``heterogeneity`` > 0): instead of one vType per fleet class, each class is
written as that many vTypes whose car-following and lane-change parameters are drawn from
:data:`DRIVER_RANGES` by a numpy Generator seeded with the simulation's seed (:func:`sample_fleet`), so the same
seed gives the same drivers, byte for byte. A sampled vType is named ``<class id>.<k>`` (:func:`base_type_id` maps it
back); the classes' own vTypes stay defined beside them (the closed loop copies "car" for its ego).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..spec import FT

__all__ = [
    "SCENARIOS",
    "Scenario",
    "Section",
    "Ramp",
    "OffRamp",
    "VehicleType",
    "FLEET",
    "DRIVER_RANGES",
    "sample_fleet",
    "base_type_id",
    "get_scenario",
]


@dataclass(frozen=True)
class VehicleType:
    """One SUMO vType of the fleet; ``ngsim_class`` is the v_Class it is written with (2 car, 3 truck)."""

    id: str
    ngsim_class: int
    probability: float  #: share of the fleet
    length: float  #: in [m]
    width: float  #: in [m]
    max_speed: float  #: in [m/s]
    accel: float  #: in [m/s²]
    decel: float  #: in [m/s²]
    speed_factor: str  #: SUMO distribution of the driver's desired speed / speed limit, e.g. "normc(1,0.1,0.7,1.3)"
    sumo: dict = field(default_factory=dict)  #: further vType attributes (car following, lane changing)

    def element(self) -> ET.Element:
        attrs = {
            "id": self.id,
            "probability": f"{self.probability:g}",
            "length": f"{self.length:g}",
            "width": f"{self.width:g}",
            "maxSpeed": f"{self.max_speed:g}",
            "accel": f"{self.accel:g}",
            "decel": f"{self.decel:g}",
            "speedFactor": self.speed_factor,
        }
        attrs.update({k: str(v) for k, v in self.sumo.items()})
        return ET.Element("vType", attrs)


_CAR_CF = {
    "vClass": "passenger",
    "carFollowModel": "Krauss",
    "sigma": "0.5",
    "sigmaStep": "1",
    "tau": "1.0",
    "minGap": "2.0",
    "emergencyDecel": "9",
    "lcStrategic": "1",
    "lcCooperative": "1",
    "lcAssertive": "1",
    "lcLookaheadLeft": "2.0",
    "lcSpeedGainRight": "0.5",
}
_TRUCK_CF = {
    "carFollowModel": "Krauss",
    "sigma": "0.3",
    "sigmaStep": "1",
    "minGap": "2.5",
    "emergencyDecel": "7",
    "lcStrategic": "1",
    "lcCooperative": "1",
    "lcAssertive": "1",
    "lcSpeedGainRight": "0.1",
}

#: mixed traffic: three car types and two truck types, each with its own size, dynamics and lane-change habits
FLEET: tuple = (
    VehicleType(
        "car",
        2,
        0.50,
        4.5,
        1.8,
        45.0,
        2.6,
        4.5,
        "normc(1.05,0.12,0.75,1.35)",
        {**_CAR_CF, "lcSpeedGain": "2.0", "lcKeepRight": "1.5"},
    ),
    VehicleType(
        "compact",
        2,
        0.12,
        3.9,
        1.7,
        42.0,
        2.2,
        4.5,
        "normc(1.0,0.1,0.75,1.3)",
        {**_CAR_CF, "lcSpeedGain": "1.5", "lcKeepRight": "2.0"},
    ),
    VehicleType(
        "suv",
        2,
        0.22,
        5.1,
        2.0,
        42.0,
        2.3,
        4.5,
        "normc(1.02,0.11,0.75,1.3)",
        {**_CAR_CF, "tau": "1.1", "lcSpeedGain": "1.8", "lcKeepRight": "1.5"},
    ),
    VehicleType(
        "truck",
        3,
        0.10,
        9.5,
        2.4,
        29.0,
        1.2,
        4.0,
        "normc(0.92,0.05,0.8,1.0)",
        {**_TRUCK_CF, "vClass": "truck", "tau": "1.4", "lcSpeedGain": "0.4", "lcKeepRight": "2.5"},
    ),
    VehicleType(
        "semi",
        3,
        0.06,
        16.5,
        2.55,
        27.0,
        0.8,
        3.5,
        "normc(0.88,0.04,0.8,0.95)",
        {**_TRUCK_CF, "vClass": "trailer", "tau": "1.6", "lcSpeedGain": "0.2", "lcKeepRight": "3.0"},
    ),
)


#: the separator of a sampled vType's id: ``<class id>.<k>``
SAMPLED_SEP = "."

#: how a heterogeneous fleet's vTypes are drawn, per parameter: ("scale", lo, hi) multiplies the class's own value by
#: a uniform draw from [lo, hi], ("set", lo, hi) draws the value itself. Chosen (not calibrated) to span plausible
#: drivers around the classes' values, which are SUMO's defaults for Krauss cars (tau 1 s, sigma 0.5, accel 2.6,
#: decel 4.5 m/s²) and slower, longer-gapped trucks: desired time gaps (tau) of 0.7-1.4 s for cars and 1-2.2 s for
#: trucks, sigma (driver imperfection, SUMO's range 0-1) 0.25-0.7 for cars, desired speeds shifted by up to ±5 % on
#: top of each vehicle's own speedFactor draw; lcAssertive (SUMO: > 1 accepts smaller gaps) 0.7-1.8, lcCooperative
#: (SUMO's range 0-1) 0.6-1, and the class's lcSpeedGain and lcKeepRight halved to 1.6-fold. laneChangeDuration
#: [s] is the lateral motion of one lane change (3.5-7 s, around the 5-6 s average the literature gives, Toledo &
#: Zohar 2007), written as the vType's maxSpeedLat = lane width / duration, which SUMO's continuous lane change
#: (--lanechange.duration) uses in place of the global duration.
DRIVER_RANGES = {
    "tau": ("scale", 0.7, 1.4),
    "accel": ("scale", 0.75, 1.25),
    "decel": ("scale", 0.85, 1.15),
    "sigma": ("scale", 0.5, 1.4),
    "speedFactor": ("scale", 0.95, 1.05),
    "lcAssertive": ("set", 0.7, 1.8),
    "lcSpeedGain": ("scale", 0.5, 1.6),
    "lcCooperative": ("set", 0.6, 1.0),
    "lcKeepRight": ("scale", 0.5, 1.6),
    "laneChangeDuration": ("set", 3.5, 7.0),
}

_NORMC = re.compile(r"normc\(([^,()]+),(.*)\)")


def _scaled_speed_factor(speed_factor: str, scale: float) -> str:
    """A SUMO ``normc(mean,dev,lo,hi)`` speed-factor distribution with its mean times ``scale``."""
    m = _NORMC.fullmatch(speed_factor)
    if m is None:
        raise ValueError(f"cannot scale the speed factor {speed_factor!r}: expected normc(mean,dev,lo,hi)")
    return f"normc({float(m.group(1)) * scale:.4g},{m.group(2)})"


def _sampled(vt: VehicleType, k: int, per_class: int, lane_width: float, rng: np.random.Generator) -> VehicleType:
    """Driver ``k`` of ``per_class`` of the class ``vt``, its parameters drawn from :data:`DRIVER_RANGES`."""
    draw = {name: float(rng.uniform(lo, hi)) for name, (_, lo, hi) in DRIVER_RANGES.items()}

    def value(name: str, base: float) -> str:
        how = DRIVER_RANGES[name][0]
        return f"{(base * draw[name] if how == 'scale' else draw[name]):.4g}"

    sumo = dict(vt.sumo)
    for name in ("tau", "sigma", "lcAssertive", "lcSpeedGain", "lcCooperative", "lcKeepRight"):
        sumo[name] = value(name, float(sumo.get(name, 1.0)))
    sumo["maxSpeedLat"] = f"{lane_width / draw['laneChangeDuration']:.4g}"
    return replace(
        vt,
        id=f"{vt.id}{SAMPLED_SEP}{k}",
        probability=vt.probability / per_class,
        accel=float(value("accel", vt.accel)),
        decel=float(value("decel", vt.decel)),
        speed_factor=_scaled_speed_factor(vt.speed_factor, draw["speedFactor"]),
        sumo=sumo,
    )


def sample_fleet(fleet: tuple, per_class: int, seed: int, lane_width: float) -> tuple:
    """``per_class`` drivers of every class of ``fleet`` (class by class, in order) for lanes ``lane_width`` [m]
    wide, drawn by a numpy Generator seeded with ``seed``: the same arguments give the same vTypes."""
    if isinstance(per_class, bool) or int(per_class) != per_class or per_class < 1:
        raise ValueError(f"per_class must be a positive integer; got {per_class!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer; got {seed!r}")
    if not lane_width > 0:
        raise ValueError(f"lane_width must be positive; got {lane_width!r}")
    rng = np.random.default_rng(int(seed))
    return tuple(_sampled(vt, k, int(per_class), float(lane_width), rng) for vt in fleet for k in range(int(per_class)))


def base_type_id(type_id: str) -> str:
    """The fleet class of a vType id: itself for a class's own vType, ``<class id>`` for a sampled ``<class id>.<k>``."""
    return type_id.split(SAMPLED_SEP, 1)[0]


@dataclass(frozen=True)
class Section:
    """A straight, left-aligned main-road edge from x0 to x1 [m] with ``lanes`` lanes (ids 1..lanes)."""

    edge: str
    x0: float
    x1: float
    lanes: int


@dataclass(frozen=True)
class Ramp:
    """An on-ramp joining the right side of ``joins`` (whose rightmost lane is its acceleration lane)."""

    joins: str  #: the section whose extra right lane the ramp feeds
    start: tuple  #: (x, y) of the ramp's first point [m]
    bend_x: float  #: where the ramp turns parallel to the carriageway [m]
    speed: float  #: speed limit on the ramp [m/s]
    edge: str = "ramp"


@dataclass(frozen=True)
class OffRamp:
    """An off-ramp leaving the right side of ``leaves`` at its end: the section's rightmost lane (an auxiliary lane,
    one more than the next section has) carries on into the off-ramp only."""

    leaves: str  #: the section whose extra right lane becomes the off-ramp
    end: tuple  #: (x, y) of the off-ramp's last point [m]
    bend_x: float  #: where the off-ramp turns away from the carriageway [m]
    speed: float  #: speed limit on the off-ramp [m/s]
    edge: str = "offramp"


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    sections: tuple  #: recorded main-road sections, upstream to downstream
    ramp: "Ramp | None"
    #: demand as (begin, end, main veh/h, ramp veh/h) over simulated time from 0 (warm-up included), repeated
    #: with period ``demand_period``; with an off-ramp, the shares in ``exit_share`` of each take it
    demand: tuple
    demand_period: float  #: [s]
    warmup: float  #: simulated seconds before recording starts [s]
    lane_width: float = 3.66  #: [m] (SUMO writes widths with 2 decimals; 3.66 m is 12.0 ft to 0.1 %)
    speed_limit: float = 30.0  #: [m/s] on the main road (108 km/h, 67 mph)
    main_lanes: int = 4
    run_in: float = 250.0  #: length of the unrecorded upstream edge [m]
    lanechange_duration: float = 4.0  #: [s] of lateral motion per lane change (SUMO --lanechange.duration)
    off_ramp: "OffRamp | None" = None
    #: (share of the main-road demand, share of the ramp demand) that leaves by the off-ramp
    exit_share: tuple = (0.0, 0.0)
    #: drivers sampled per fleet class from the simulation's seed (:func:`sample_fleet`); 0: the classes' own vTypes
    heterogeneity: int = 0
    #: share of trucks (v_Class 3) among the vehicles, the fleet's class shares scaled to it; None: the fleet's own
    truck_share: "float | None" = None
    #: top speed of the trucks [m/s] (a speed limiter), where lower than their vType's; None: the vType's
    truck_max_speed: "float | None" = None

    def fleet(self) -> tuple:
        """The fleet classes' vTypes with this scenario's truck share and truck top speed."""
        if self.truck_share is None and self.truck_max_speed is None:
            return FLEET
        trucks = sum(vt.probability for vt in FLEET if vt.ngsim_class == 3)
        cars = sum(vt.probability for vt in FLEET if vt.ngsim_class != 3)
        out = []
        for vt in FLEET:
            truck = vt.ngsim_class == 3
            if self.truck_share is not None:
                share = self.truck_share / trucks if truck else (1.0 - self.truck_share) / cars
                vt = replace(vt, probability=round(vt.probability * share, 6))
            if truck and self.truck_max_speed is not None:
                vt = replace(vt, max_speed=min(vt.max_speed, self.truck_max_speed))
            out.append(vt)
        return tuple(out)

    def vehicle_types(self, seed: int) -> tuple:
        """The vTypes the flows draw from: the fleet, or ``heterogeneity`` drivers per class drawn from ``seed``."""
        if self.heterogeneity == 0:
            return self.fleet()
        return sample_fleet(self.fleet(), self.heterogeneity, seed, self.lane_width)

    @property
    def shortest_lane_change(self) -> float:
        """[s] of lateral motion of the quickest lane change a driver makes: --lanechange.duration, or the shortest
        sampled duration where the drivers are heterogeneous."""
        return DRIVER_RANGES["laneChangeDuration"][1] if self.heterogeneity else self.lanechange_duration

    @property
    def length(self) -> float:
        """Recorded length of the main road [m]."""
        return self.sections[-1].x1 - self.sections[0].x0

    @property
    def ramp_join(self) -> int:
        """Index in ``sections`` of the section whose acceleration lane the ramp feeds."""
        return next(i for i, s in enumerate(self.sections) if s.edge == self.ramp.joins)

    @property
    def off_ramp_leave(self) -> int:
        """Index in ``sections`` of the section whose extra right lane becomes the off-ramp."""
        return next(i for i, s in enumerate(self.sections) if s.edge == self.off_ramp.leaves)

    @property
    def max_lane_id(self) -> int:
        return max(s.lanes for s in self.sections)

    def lane_layout(self) -> list:
        """Every lane id with its kind and longitudinal extent, in feet (the units of the NGSIM file)."""
        out = []
        for lane in range(1, self.max_lane_id + 1):
            spans = [(s.x0, s.x1) for s in self.sections if s.lanes >= lane]
            lo, hi = min(a for a, _ in spans), max(b for _, b in spans)
            kind = "main" if lane <= self.main_lanes else self._extra_lane_kind(lane)
            if kind == "main" and hi < self.sections[-1].x1:
                kind = "main, ends (lane drop)"
            out.append(
                {
                    "lane_id": lane,
                    "kind": kind,
                    "local_x_ft": [round((lane - 1) * self.lane_width / FT, 3), round(lane * self.lane_width / FT, 3)],
                    "local_y_ft": [round(lo / FT, 3), round(hi / FT, 3)],
                }
            )
        return out

    def _extra_lane_kind(self, lane: int) -> str:
        """'acceleration' (fed by the on-ramp, ends), 'auxiliary' (on-ramp to off-ramp: a weaving section) or
        'deceleration' (becomes the off-ramp) for a lane right of the main lanes."""
        fed = self.ramp is not None and self.sections[self.ramp_join].lanes == lane
        leaves = self.off_ramp is not None and self.sections[self.off_ramp_leave].lanes == lane
        return "auxiliary" if fed and leaves else "deceleration" if leaves else "acceleration"

    def flows(self, minutes: float) -> list:
        """(id, route, begin, end, veh/h) of every flow, covering warm-up plus ``minutes`` of recording."""
        end = self.warmup + 60.0 * minutes
        out, t, k = [], 0.0, 0
        while t < end:
            for b, e, main, ramp in self.demand:
                lo, hi = t + b, min(t + e, end)
                if lo >= hi:
                    continue
                if self.off_ramp is None:
                    out.append((f"main{k}", "main", lo, hi, main))
                    if self.ramp is not None and ramp > 0:
                        out.append((f"ramp{k}", "ramp", lo, hi, ramp))
                else:
                    for origin, rate, share in (("main", main, self.exit_share[0]), ("ramp", ramp, self.exit_share[1])):
                        if origin == "ramp" and self.ramp is None:
                            continue
                        for route, r in ((origin, rate * (1.0 - share)), (f"{origin}_off", rate * share)):
                            if r > 0:
                                out.append((f"{route.replace('_', '')}{k}", route, lo, hi, r))
                k += 1
            t += self.demand_period
        return out

    # ---- SUMO plain XML ------------------------------------------------------------------------------------------

    def write_plain_xml(self, directory: Path, minutes: float, seed: int = 0) -> dict:
        """Nodes, edges, connections and routes for netconvert and sumo; returns their paths by kind. ``seed``
        draws the drivers of a heterogeneous scenario (unused where ``heterogeneity`` is 0)."""
        directory = Path(directory)
        w = self.lane_width
        x_start = self.sections[0].x0
        nodes = ET.Element("nodes")
        node_ids = ["n_in"] + [f"n{i}" for i in range(len(self.sections) + 1)]
        xs = [x_start - self.run_in] + [s.x0 for s in self.sections] + [self.sections[-1].x1]
        for nid, x in zip(node_ids, xs):
            ET.SubElement(nodes, "node", {"id": nid, "x": f"{x:g}", "y": "0", "type": "priority"})
        edges = ET.Element("edges")
        common = {"speed": f"{self.speed_limit:g}", "width": f"{w:g}", "spreadType": "right", "priority": "10"}
        ET.SubElement(
            edges,
            "edge",
            {"id": "run_in", "from": "n_in", "to": "n0", "numLanes": str(self.sections[0].lanes), **common},
        )
        for i, s in enumerate(self.sections):
            ET.SubElement(
                edges, "edge", {"id": s.edge, "from": f"n{i}", "to": f"n{i + 1}", "numLanes": str(s.lanes), **common}
            )
        cons = ET.Element("connections")
        chain = [Section("run_in", x_start - self.run_in, x_start, self.sections[0].lanes), *self.sections]
        for a, b in zip(chain, chain[1:]):
            # lanes keep their id from the left; a lane whose id the next section lacks ends (forced merge)
            for lane in range(1, min(a.lanes, b.lanes) + 1):
                ET.SubElement(
                    cons,
                    "connection",
                    {"from": a.edge, "to": b.edge, "fromLane": str(a.lanes - lane), "toLane": str(b.lanes - lane)},
                )
        if self.ramp is not None:
            r = self.ramp
            i = self.ramp_join
            join = self.sections[i]
            lane_y = -(join.lanes - 1) * w  # the ramp's left edge meets the acceleration lane's left edge
            ET.SubElement(
                nodes, "node", {"id": "n_ramp", "x": f"{r.start[0]:g}", "y": f"{r.start[1]:g}", "type": "priority"}
            )
            shape = f"{r.start[0]:g},{r.start[1]:g} {r.bend_x:g},{lane_y:g} {join.x0:g},{lane_y:g}"
            ET.SubElement(
                edges,
                "edge",
                {
                    "id": r.edge,
                    "from": "n_ramp",
                    "to": f"n{i}",
                    "numLanes": "1",
                    "speed": f"{r.speed:g}",
                    "width": f"{w:g}",
                    "spreadType": "right",
                    "priority": "5",
                    "shape": shape,
                },
            )
            ET.SubElement(cons, "connection", {"from": r.edge, "to": join.edge, "fromLane": "0", "toLane": "0"})
        if self.off_ramp is not None:
            o = self.off_ramp
            i = self.off_ramp_leave
            leave = self.sections[i]
            lane_y = -(leave.lanes - 1) * w  # the off-ramp's left edge continues the auxiliary lane's left edge
            ET.SubElement(
                nodes, "node", {"id": "n_off", "x": f"{o.end[0]:g}", "y": f"{o.end[1]:g}", "type": "priority"}
            )
            shape = f"{leave.x1:g},{lane_y:g} {o.bend_x:g},{lane_y:g} {o.end[0]:g},{o.end[1]:g}"
            ET.SubElement(
                edges,
                "edge",
                {
                    "id": o.edge,
                    "from": f"n{i + 1}",
                    "to": "n_off",
                    "numLanes": "1",
                    "speed": f"{o.speed:g}",
                    "width": f"{w:g}",
                    "spreadType": "right",
                    "priority": "5",
                    "shape": shape,
                },
            )
            ET.SubElement(cons, "connection", {"from": leave.edge, "to": o.edge, "fromLane": "0", "toLane": "0"})

        routes = ET.Element("routes")
        if self.heterogeneity:
            for vt in self.fleet():  # the classes' own vTypes, outside the distribution the flows draw from
                routes.append(vt.element())
        dist = ET.SubElement(routes, "vTypeDistribution", {"id": "fleet"})
        for vt in self.vehicle_types(seed):
            dist.append(vt.element())
        main_edges = " ".join(["run_in"] + [s.edge for s in self.sections])
        ET.SubElement(routes, "route", {"id": "main", "edges": main_edges})
        if self.ramp is not None:
            downstream = [s.edge for s in self.sections[self.ramp_join :]]
            ET.SubElement(routes, "route", {"id": "ramp", "edges": " ".join([self.ramp.edge] + downstream)})
        if self.off_ramp is not None:
            leave = self.off_ramp_leave
            to_off = [s.edge for s in self.sections[: leave + 1]] + [self.off_ramp.edge]
            ET.SubElement(routes, "route", {"id": "main_off", "edges": " ".join(["run_in"] + to_off)})
            if self.ramp is not None:
                edges_off = [self.ramp.edge] + to_off[self.ramp_join :]
                ET.SubElement(routes, "route", {"id": "ramp_off", "edges": " ".join(edges_off)})
        for fid, route, begin, end, rate in self.flows(minutes):
            # Poisson arrivals at the given rate; lane and speed at insertion chosen by SUMO
            ET.SubElement(
                routes,
                "flow",
                {
                    "id": fid,
                    "type": "fleet",
                    "route": route,
                    "begin": f"{begin:g}",
                    "end": f"{end:g}",
                    "period": f"exp({rate / 3600.0:.6g})",
                    "departLane": "random" if route.startswith("main") else "0",
                    "departSpeed": "max",
                    "departPos": "base",
                },
            )
        paths = {}
        for kind, root in (("nodes", nodes), ("edges", edges), ("connections", cons), ("routes", routes)):
            ET.indent(root)
            suffix = {"nodes": "nod", "edges": "edg", "connections": "con", "routes": "rou"}[kind]
            paths[kind] = directory / f"{self.name}.{suffix}.xml"
            ET.ElementTree(root).write(paths[kind], encoding="UTF-8", xml_declaration=True)
        return paths

    def recorded(self, lane_id: str) -> bool:
        """Whether a SUMO lane (by id) lies in the recorded area: the main sections and the junctions between them."""
        if lane_id.startswith(":"):
            # internal lane ":<node>_<i>_<j>": junctions n0..n_last are on the recorded road
            return lane_id[1:].rsplit("_", 2)[0] != "n_in"
        return lane_id.rsplit("_", 1)[0] in {s.edge for s in self.sections}


SCENARIOS = {
    "merge": Scenario(
        name="merge",
        description="4-lane highway, 2 km recorded, with an on-ramp whose 300 m acceleration lane (lane 5) ends: "
        "ramp vehicles must merge into lane 4",
        sections=(
            Section("upstream", 0.0, 800.0, 4),
            Section("acceleration", 800.0, 1100.0, 5),
            Section("downstream", 1100.0, 2000.0, 4),
        ),
        ramp=Ramp(joins="acceleration", start=(380.0, -62.0), bend_x=700.0, speed=25.0),
        demand=((0.0, 300.0, 5600.0, 800.0), (300.0, 600.0, 6200.0, 1000.0)),
        demand_period=600.0,
        warmup=120.0,
    ),
    "lanedrop": Scenario(
        name="lanedrop",
        description="4-lane highway, 2 km recorded, whose right lane (lane 4) ends at 1.4 km; demand near and above "
        "the capacity of the 3 remaining lanes builds a queue with stop-and-go waves",
        sections=(Section("upstream", 0.0, 1400.0, 4), Section("downstream", 1400.0, 2000.0, 3)),
        ramp=None,
        demand=((0.0, 300.0, 7800.0, 0.0), (300.0, 600.0, 4800.0, 0.0)),
        demand_period=600.0,
        warmup=180.0,
    ),
    "weave": Scenario(
        name="weave",
        description="4-lane highway, 2 km recorded, with an on-ramp at 800 m whose auxiliary lane (lane 5) leaves as "
        "an off-ramp at 1.3 km: main-road vehicles bound for the off-ramp move right into lane 5 while ramp vehicles "
        "move left out of it; demand near the weaving section's capacity",
        sections=(
            Section("upstream", 0.0, 800.0, 4),
            Section("weave", 800.0, 1300.0, 5),
            Section("downstream", 1300.0, 2000.0, 4),
        ),
        ramp=Ramp(joins="weave", start=(380.0, -62.0), bend_x=700.0, speed=25.0),
        demand=((0.0, 300.0, 5000.0, 1000.0), (300.0, 600.0, 6400.0, 1400.0)),
        demand_period=600.0,
        warmup=150.0,
        off_ramp=OffRamp(leaves="weave", end=(1720.0, -62.0), bend_x=1400.0, speed=25.0),
        exit_share=(0.22, 0.3),
    ),
    "i80": Scenario(
        name="i80",
        description="I-80-like: 6-lane freeway, 500 m recorded (NGSIM I-80's study area is about 500 m of 6 lanes "
        "with an on-ramp), with an on-ramp at 100 m whose 220 m acceleration lane (lane 7) ends; main and ramp "
        "demand above the merge's capacity: heavy congestion, stop-and-go; heterogeneous drivers",
        sections=(
            Section("upstream", 0.0, 100.0, 6),
            Section("acceleration", 100.0, 320.0, 7),
            Section("downstream", 320.0, 500.0, 6),
        ),
        ramp=Ramp(joins="acceleration", start=(-240.0, -70.0), bend_x=20.0, speed=20.0),
        demand=((0.0, 300.0, 11500.0, 1800.0), (300.0, 600.0, 13000.0, 2200.0)),
        demand_period=600.0,
        warmup=240.0,
        speed_limit=29.0,
        main_lanes=6,
        heterogeneity=8,
    ),
    "us101": Scenario(
        name="us101",
        description="US-101-like: 5-lane freeway, 640 m recorded (NGSIM US-101's study area: 640 m, 5 lanes and an "
        "auxiliary lane between an on-ramp and an off-ramp), with an on-ramp at 120 m whose auxiliary lane (lane 6) "
        "leaves as an off-ramp at 520 m: weaving near capacity; heterogeneous drivers",
        sections=(
            Section("upstream", 0.0, 120.0, 5),
            Section("weave", 120.0, 520.0, 6),
            Section("downstream", 520.0, 640.0, 5),
        ),
        ramp=Ramp(joins="weave", start=(-240.0, -70.0), bend_x=40.0, speed=22.0),
        demand=((0.0, 300.0, 7800.0, 1200.0), (300.0, 600.0, 9000.0, 1500.0)),
        demand_period=600.0,
        warmup=200.0,
        speed_limit=29.0,
        main_lanes=5,
        off_ramp=OffRamp(leaves="weave", end=(900.0, -70.0), bend_x=600.0, speed=22.0),
        exit_share=(0.12, 0.25),
        heterogeneity=8,
    ),
    "highd": Scenario(
        name="highd",
        description="highD-like: free-flowing 3-lane motorway, 420 m recorded (highD's road segments are about "
        "420 m), 3.75 m lanes, 130 km/h, an on-ramp at 150 m whose 180 m acceleration lane (lane 4) ends, many trucks "
        "(22 % of the vehicles, limited to 25 m/s), demand well below capacity; "
        "heterogeneous drivers",
        sections=(
            Section("upstream", 0.0, 150.0, 3),
            Section("acceleration", 150.0, 330.0, 4),
            Section("downstream", 330.0, 420.0, 3),
        ),
        ramp=Ramp(joins="acceleration", start=(-150.0, -60.0), bend_x=80.0, speed=25.0),
        demand=((0.0, 300.0, 3000.0, 150.0), (300.0, 600.0, 3800.0, 250.0)),
        demand_period=600.0,
        warmup=90.0,
        lane_width=3.75,
        speed_limit=36.1,  # 130 km/h, the German motorways' advisory speed
        main_lanes=3,
        heterogeneity=8,
        truck_share=0.22,
        truck_max_speed=25.0,
    ),
}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}") from None
