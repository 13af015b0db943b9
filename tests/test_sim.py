"""SUMO highway scenarios written in the NGSIM layout: realism, layout, determinism and the missing-SUMO error.

One short run per scenario is shared by the tests (module-scoped fixtures); the determinism tests add two more.
Needs the ``sim`` extra (eclipse-sumo).
"""

import json
import shutil
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pip_native import cli
from pip_native.io.ngsim_format import TXT_COLUMNS
from pip_native.sim import SCENARIOS, SumoNotFoundError, simulate
from pip_native.sim.scenarios import DRIVER_RANGES, FLEET, FT, base_type_id, sample_fleet

MINUTES = 2.5
SEED = 7
STEP = 0.1
#: the plain XML (15 minutes of demand) that merge and lanedrop had before the weave scenario was added
PLAIN_XML = Path(__file__).parent / "data" / "sim_plain_xml"


def _read(path):
    df = pd.read_csv(path, sep=" ", header=None, names=list(TXT_COLUMNS), engine="pyarrow")
    return df


class Run:
    def __init__(self, txt):
        self.txt = txt
        self.meta = json.loads((txt.parent / "scenario.json").read_text())
        self.df = _read(txt)
        self.scenario = SCENARIOS[self.meta["scenario"]]
        v = self.df["Vehicle_ID"].to_numpy()
        self.same = v[1:] == v[:-1]  # consecutive rows of one vehicle


@pytest.fixture(scope="module")
def merge(tmp_path_factory):
    out = tmp_path_factory.mktemp("merge")
    return Run(simulate("merge", MINUTES, SEED, out, progress=False))


@pytest.fixture(scope="module")
def lanedrop(tmp_path_factory):
    """Through the command line, so the CLI is covered end to end."""
    out = tmp_path_factory.mktemp("lanedrop")
    rc = cli.main(
        [
            "simulate",
            "--scenario",
            "lanedrop",
            "--minutes",
            str(MINUTES),
            "--seed",
            str(SEED),
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    return Run(out / f"sumo-lanedrop-seed{SEED}.txt")


@pytest.fixture(scope="module")
def weave(tmp_path_factory):
    out = tmp_path_factory.mktemp("weave")
    return Run(simulate("weave", MINUTES, SEED, out, progress=False))


@pytest.fixture(scope="module")
def i80(tmp_path_factory):
    """A heterogeneous scenario (drivers drawn from the seed) on the realism tests too."""
    out = tmp_path_factory.mktemp("i80")
    return Run(simulate("i80", MINUTES, SEED, out, progress=False))


@pytest.fixture(params=["merge", "lanedrop", "weave", "i80"])
def run(request):
    return request.getfixturevalue(request.param)


# ---- layout ------------------------------------------------------------------------------------------------------


def test_ngsim_layout_and_counts(run):
    lines = run.txt.read_text().splitlines()
    assert len(lines) == run.meta["rows"] == len(run.df)
    assert {len(line.split(" ")) for line in lines[:1000]} == {18}
    df = run.df
    for c in ("Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "v_Class", "Lane_ID", "Preceding", "Following"):
        assert df[c].dtype.kind == "i", c
    assert df["Vehicle_ID"].nunique() == run.meta["vehicles"]
    assert df.groupby("Vehicle_ID").size().to_dict() == df.groupby("Vehicle_ID")["Total_Frames"].first().to_dict()
    assert (df["Global_Time"] == df["Frame_ID"] * 100).all()  # 0.1 s frames, ms
    assert df["Frame_ID"].min() == 1 and df["Frame_ID"].max() == round(MINUTES * 60 / STEP)
    assert set(df["v_Class"].unique()) == {2, 3}  # cars and trucks
    assert run.meta["cars"] + run.meta["trucks"] == run.meta["vehicles"]
    assert run.meta["seed"] == SEED and run.meta["minutes"] == MINUTES
    # every vehicle type keeps its own size
    sizes = df.groupby("Vehicle_ID")[["v_Length", "v_Width"]].nunique()
    assert (sizes == 1).all().all()
    assert df.loc[df["v_Class"] == 3, "v_Length"].min() > df.loc[df["v_Class"] == 2, "v_Length"].max()


def test_generated_plain_xml_kept(run):
    files = {p.name for p in (run.txt.parent / "sumo").iterdir()}
    name = run.meta["scenario"]
    assert {
        f"{name}.nod.xml",
        f"{name}.edg.xml",
        f"{name}.con.xml",
        f"{name}.rou.xml",
        f"{name}.net.xml",
        f"{name}.sumocfg",
    } <= files
    assert not any(f.endswith(".parquet") for f in files)  # the FCD is temporary unless asked for


def test_scenario_json_lane_layout(merge, lanedrop):
    lanes = merge.meta["road"]["lanes"]
    assert [lane["lane_id"] for lane in lanes] == [1, 2, 3, 4, 5]
    assert lanes[4]["kind"] == "acceleration" and all(lane["kind"] == "main" for lane in lanes[:4])
    assert merge.meta["road"]["length_ft"] >= 1500 / FT
    w = merge.meta["road"]["lane_width_ft"]
    assert lanes[2]["local_x_ft"] == pytest.approx([2 * w, 3 * w])
    drop = lanedrop.meta["road"]["lanes"]
    assert [lane["lane_id"] for lane in drop] == [1, 2, 3, 4]
    assert drop[3]["kind"].startswith("main, ends")
    assert drop[3]["local_y_ft"][1] < lanedrop.meta["road"]["length_ft"]


def test_plain_xml_of_merge_and_lanedrop_unchanged(tmp_path):
    """The off-ramp (and its routes and flows) exists only where a scenario has one: merge and lanedrop write
    byte for byte the plain XML they wrote before."""
    for name in ("merge", "lanedrop"):
        assert SCENARIOS[name].off_ramp is None
        paths = SCENARIOS[name].write_plain_xml(tmp_path, 15)
        for kind, path in paths.items():
            assert path.read_bytes() == (PLAIN_XML / path.name).read_bytes(), (name, kind)


def test_weave_plain_xml(tmp_path):
    """The weave's auxiliary lane 5 is fed by the on-ramp and continues only into the off-ramp; four routes, the
    demand split between them by the exit shares."""
    sc = SCENARIOS["weave"]
    w = sc.lane_width
    paths = sc.write_plain_xml(tmp_path, 12)
    edges = {e.get("id"): e.attrib for e in ET.parse(paths["edges"]).getroot()}
    nodes = {n.get("id"): n.attrib for n in ET.parse(paths["nodes"]).getroot()}
    weave = next(s for s in sc.sections if s.edge == sc.off_ramp.leaves)
    assert weave.edge == sc.ramp.joins and weave.lanes == sc.main_lanes + 1
    off = edges[sc.off_ramp.edge]
    assert off["from"] == edges[weave.edge]["to"] and off["numLanes"] == "1"
    assert float(nodes[off["from"]]["x"]) == weave.x1
    first = [float(c) for c in off["shape"].split()[0].split(",")]
    assert first == pytest.approx([weave.x1, -(weave.lanes - 1) * w])  # continues lane 5's left edge
    last = [float(c) for c in off["shape"].split()[-1].split(",")]
    assert last == pytest.approx(list(sc.off_ramp.end)) and last[1] < -weave.lanes * w  # away from the road
    cons = [c.attrib for c in ET.parse(paths["connections"]).getroot()]
    from_weave = sorted((c["fromLane"], c["to"], c["toLane"]) for c in cons if c["from"] == weave.edge)
    # SUMO lane 0 (lane id 5) to the off-ramp only; lanes 1-4 (ids 4..1) keep their id into the 4-lane section
    assert from_weave == [("0", sc.off_ramp.edge, "0")] + [(str(k), "downstream", str(k - 1)) for k in range(1, 5)]
    root = ET.parse(paths["routes"]).getroot()
    routes = {r.get("id"): r.get("edges").split() for r in root.iter("route")}
    assert routes == {
        "main": ["run_in", "upstream", "weave", "downstream"],
        "ramp": ["ramp", "weave", "downstream"],
        "main_off": ["run_in", "upstream", "weave", "offramp"],
        "ramp_off": ["ramp", "weave", "offramp"],
    }
    flows = list(root.iter("flow"))
    assert len({f.get("id") for f in flows}) == len(flows)
    rate = {}
    for f in flows:
        key = (float(f.get("begin")), f.get("route"))
        rate[key] = rate.get(key, 0.0) + float(f.get("period")[len("exp(") : -1]) * 3600.0
        assert f.get("departLane") == ("random" if f.get("route").startswith("main") else "0")
    begins = sorted({b for b, _ in rate})
    assert len(begins) >= 3  # two demand periods' worth of steps
    share_main, share_ramp = sc.exit_share
    for b in begins:
        main, ramp = next((m, r) for lo, _, m, r in sc.demand if (b - lo) % sc.demand_period == 0)
        assert rate[b, "main"] + rate[b, "main_off"] == pytest.approx(main, rel=1e-5)
        assert rate[b, "main_off"] == pytest.approx(share_main * main, rel=1e-5)
        assert rate[b, "ramp"] + rate[b, "ramp_off"] == pytest.approx(ramp, rel=1e-5)
        assert rate[b, "ramp_off"] == pytest.approx(share_ramp * ramp, rel=1e-5)


#: the new scenarios: (main lanes, the extra lane's kind, recorded length [m]) as the datasets' study areas
NEW_SCENARIOS = {
    "i80": (6, "acceleration", 500.0),
    "us101": (5, "auxiliary", 640.0),
    "highd": (3, "acceleration", 420.0),
}


@pytest.mark.parametrize("name", sorted(NEW_SCENARIOS))
def test_new_scenarios_plain_xml(name, tmp_path):
    """Lane counts, the on-ramp's acceleration or auxiliary lane (and US-101's off-ramp) and the recorded length
    of the dataset-like scenarios, in their plain XML and lane layout."""
    sc = SCENARIOS[name]
    main, kind, length = NEW_SCENARIOS[name]
    assert sc.main_lanes == main and sc.length == length and sc.heterogeneity > 0
    paths = sc.write_plain_xml(tmp_path, 3, seed=1)
    edges = {e.get("id"): e.attrib for e in ET.parse(paths["edges"]).getroot()}
    for s in sc.sections:
        assert int(edges[s.edge]["numLanes"]) == s.lanes and float(edges[s.edge]["width"]) == sc.lane_width
    assert [s.lanes for s in sc.sections] == [main, main + 1, main]
    layout = sc.lane_layout()
    assert [lane["kind"] for lane in layout] == ["main"] * main + [kind]
    join = sc.sections[sc.ramp_join]
    assert edges[sc.ramp.edge]["to"] == edges[join.edge]["from"] and join.lanes == main + 1
    routes = {r.get("id") for r in ET.parse(paths["routes"]).getroot().iter("route")}
    if kind == "auxiliary":
        assert sc.off_ramp.leaves == sc.ramp.joins
        assert edges[sc.off_ramp.edge]["from"] == edges[join.edge]["to"]
        assert routes == {"main", "ramp", "main_off", "ramp_off"}
    else:
        assert sc.off_ramp is None and routes == {"main", "ramp"}


def _drivers(path):
    root = ET.parse(path).getroot()
    return [vt.attrib for vt in root.find("vTypeDistribution")], [vt.attrib for vt in root.findall("vType")]


@pytest.mark.parametrize("name", sorted(NEW_SCENARIOS))
def test_heterogeneous_drivers_come_from_the_seed(name, tmp_path):
    """The flows draw from ``heterogeneity`` sampled drivers per fleet class, each parameter within its range of
    DRIVER_RANGES around the class's value; the same seed writes the same routes byte for byte, another seed other
    drivers; the classes' own vTypes stay defined (the closed loop copies "car")."""
    sc = SCENARIOS[name]
    dirs = [tmp_path / k for k in "abc"]
    for d in dirs:
        d.mkdir()
    one, again, other = (sc.write_plain_xml(d, 3, seed=seed) for d, seed in zip(dirs, (1, 1, 2)))
    assert one["routes"].read_bytes() == again["routes"].read_bytes()
    assert one["routes"].read_bytes() != other["routes"].read_bytes()
    for kind in ("nodes", "edges", "connections"):  # the seed draws drivers only
        assert one[kind].read_bytes() == other[kind].read_bytes()
    drivers, classes = _drivers(one["routes"])
    fleet = {vt.id: vt for vt in sc.fleet()}
    assert [c["id"] for c in classes] == list(fleet) == [vt.id for vt in FLEET]
    assert len(drivers) == sc.heterogeneity * len(FLEET)
    assert len({d["id"] for d in drivers}) == len(drivers)
    assert sum(float(d["probability"]) for d in drivers) == pytest.approx(1.0, abs=1e-5)
    values = {}
    for d in drivers:
        base = fleet[base_type_id(d["id"])]
        assert d["length"] == f"{base.length:g}" and d["vClass"] == base.sumo["vClass"]
        for name_, (how, lo, hi) in DRIVER_RANGES.items():
            if name_ == "laneChangeDuration":  # written as the lateral speed that crosses a lane in that time
                got, ref = sc.lane_width / float(d["maxSpeedLat"]), 1.0
            elif name_ == "speedFactor":
                got = float(d[name_][len("normc(") :].split(",")[0])
                ref = float(base.speed_factor[len("normc(") :].split(",")[0])
                assert d[name_].split(",")[1:] == base.speed_factor.split(",")[1:]
            else:
                got = float(d[name_])
                ref = {"accel": base.accel, "decel": base.decel}.get(name_) or float(base.sumo.get(name_, 1.0))
            scale = ref if how == "scale" else 1.0
            assert lo * scale * (1 - 1e-3) <= got <= hi * scale * (1 + 1e-3), (d["id"], name_, got)
            values.setdefault(name_, set()).add(got)
    assert all(len(v) > len(FLEET) for v in values.values())  # drivers differ within a class
    for c in classes:  # the classes' own values, unsampled
        assert c["tau"] == fleet[c["id"]].sumo["tau"]


def test_old_scenarios_have_no_sampled_drivers(tmp_path):
    for name in ("merge", "lanedrop", "weave"):
        sc = SCENARIOS[name]
        assert sc.heterogeneity == 0 and sc.fleet() is FLEET
        drivers, classes = _drivers(sc.write_plain_xml(tmp_path, 3, seed=5)["routes"])
        assert [d["id"] for d in drivers] == [vt.id for vt in FLEET] and classes == []


def test_sample_fleet():
    a, b = sample_fleet(FLEET, 3, 11, 3.66), sample_fleet(FLEET, 3, 11, 3.66)
    assert a == b and a != sample_fleet(FLEET, 3, 12, 3.66)
    assert [base_type_id(vt.id) for vt in a] == [vt.id for vt in FLEET for _ in range(3)]
    assert [vt.id for vt in a[:3]] == ["car.0", "car.1", "car.2"] and base_type_id("car") == "car"
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="per_class"):
            sample_fleet(FLEET, bad, 1, 3.66)
    with pytest.raises(ValueError, match="seed"):
        sample_fleet(FLEET, 2, -1, 3.66)
    for bad in (0.0, -3.0, float("nan")):
        with pytest.raises(ValueError, match="lane_width"):
            sample_fleet(FLEET, 2, 1, bad)


def test_highd_truck_share_and_speed():
    """highD-like: the fleet's class shares scaled to the scenario's truck share, trucks at most its top speed."""
    sc = SCENARIOS["highd"]
    fleet = sc.fleet()
    assert sum(vt.probability for vt in fleet) == pytest.approx(1.0, abs=1e-5)
    assert sum(vt.probability for vt in fleet if vt.ngsim_class == 3) == pytest.approx(sc.truck_share, abs=1e-5)
    assert all(vt.max_speed <= sc.truck_max_speed for vt in fleet if vt.ngsim_class == 3)
    cars = [vt for vt in fleet if vt.ngsim_class == 2]
    ref = [vt for vt in FLEET if vt.ngsim_class == 2]
    ratios = [a.probability / b.probability for a, b in zip(cars, ref)]
    assert max(ratios) == pytest.approx(min(ratios), rel=1e-4)  # car classes keep their proportions
    assert [vt.max_speed for vt in cars] == [vt.max_speed for vt in ref]


def test_i80_congests_with_sampled_drivers(i80):
    """Stop-and-go on the I-80-like road; the drivers in scenario.json; vehicles of sampled vTypes keep their
    class's size (the FCD's vType ids map back to the fleet)."""
    df = i80.df
    v, lane = df["v_Vel"].to_numpy() * FT, df["Lane_ID"].to_numpy()
    assert (v < 5.0).mean() > 0.05  # a real share of crawling traffic
    assert v[lane >= 5].mean() < 0.8 * v[lane <= 2].mean()  # the merge side is slower
    drivers = i80.meta["drivers"]
    assert drivers["per_class"] == SCENARIOS["i80"].heterogeneity and drivers["drawn_from_seed"] == SEED
    assert drivers["ranges"] == {k: list(r) for k, r in DRIVER_RANGES.items()}
    types = {vt.get("id") for vt in ET.parse(i80.txt.parent / "sumo" / "i80.rou.xml").getroot().iter("vType")}
    assert {f"car.{k}" for k in range(drivers["per_class"])} <= types
    lengths = {round(vt.length / FT, 2) for vt in FLEET}
    assert set(df["v_Length"].round(2).unique()) <= lengths
    # lane changes take each driver's own time: runs of lateral motion from well under to well over 4 s
    x = df["Local_X"].to_numpy()
    moving = np.r_[False, (np.abs(np.diff(x)) > 1e-3) & i80.same]
    edges = np.flatnonzero(np.diff(np.r_[0, moving.astype(int), 0]))
    runs = (edges[1::2] - edges[::2]) * STEP
    runs = runs[runs > 1.0]
    lo, hi = DRIVER_RANGES["laneChangeDuration"][1:]
    assert lo <= np.median(runs) <= hi  # (a run cut by the track's start or end, or two back to back, is not)
    assert np.quantile(runs, 0.1) < 4.2 and np.quantile(runs, 0.9) > 5.8


def test_weave_scenario_json(weave, merge):
    lanes = weave.meta["road"]["lanes"]
    assert [lane["lane_id"] for lane in lanes] == [1, 2, 3, 4, 5]
    assert lanes[4]["kind"] == "auxiliary" and all(lane["kind"] == "main" for lane in lanes[:4])
    assert lanes[4]["local_y_ft"] == pytest.approx([800 / FT, 1300 / FT], abs=1e-3)
    off = weave.meta["road"]["off_ramp"]
    assert off["lane_id"] == 5 and off["leaves_at_local_y_ft"] == pytest.approx(1300 / FT, abs=1e-3)
    assert off["exit_share"] == {"main": SCENARIOS["weave"].exit_share[0], "ramp": SCENARIOS["weave"].exit_share[1]}
    assert weave.meta["road"]["on_ramp"]["lane_id"] == 5
    assert merge.meta["road"]["off_ramp"] is None


# ---- realism -----------------------------------------------------------------------------------------------------


def test_no_teleports_frames_contiguous(run):
    assert run.meta["sumo_statistics"]["teleports_total"] == 0
    assert run.meta["sumo_statistics"]["collisions"] == 0
    frames = run.df["Frame_ID"].to_numpy()
    assert (np.diff(frames)[run.same] == 1).all()
    # a vehicle's Local_Y never decreases (no reversing, no jumps back)
    assert (np.diff(run.df["Local_Y"].to_numpy())[run.same] >= -1e-3).all()


def test_lane_changes_both_directions(run):
    d = np.diff(run.df["Lane_ID"].to_numpy())[run.same]
    left, right = int((d < 0).sum()), int((d > 0).sum())
    assert left > 0 and right > 0
    assert {"left": left, "right": right} == run.meta["lane_changes"]
    assert np.abs(d).max() == 1  # one lane at a time


def test_lateral_motion_is_smooth(run):
    """No lateral step between consecutive 0.1 s frames larger than a lane change over
    --lanechange.duration allows: no jumps across a lane, not even at the junctions where lanes start or end."""
    w = run.meta["road"]["lane_width_ft"]
    per_frame = w / (run.scenario.shortest_lane_change / STEP)
    dx = np.abs(np.diff(run.df["Local_X"].to_numpy()))[run.same]
    assert dx.max() <= 1.05 * per_frame + 1e-3
    # lateral position stays on the carriageway and agrees with the lane id
    x, lane = run.df["Local_X"].to_numpy(), run.df["Lane_ID"].to_numpy()
    assert x.min() >= 0 and x.max() <= len(run.meta["road"]["lanes"]) * w
    assert ((x >= (lane - 1) * w - 1e-3) & (x <= lane * w + 1e-3)).all()


def test_lane_changes_take_seconds(merge):
    """A lane change's lateral motion lasts about --lanechange.duration (not an instant jump)."""
    df = merge.df
    x = df["Local_X"].to_numpy()
    moving = np.r_[False, (np.abs(np.diff(x)) > 1e-3) & merge.same]
    # lengths of the runs of consecutive moving frames
    edges = np.flatnonzero(np.diff(np.r_[0, moving.astype(int), 0]))
    runs = (edges[1::2] - edges[::2]) * STEP
    long_runs = runs[runs > 1.0]
    assert len(long_runs) > 0
    assert np.median(long_runs) == pytest.approx(merge.scenario.lanechange_duration, abs=0.3)


def test_no_overlap_in_a_lane(run):
    o = run.df.sort_values(["Frame_ID", "Lane_ID", "Local_Y"], kind="stable")
    f, lane = o["Frame_ID"].to_numpy(), o["Lane_ID"].to_numpy()
    y, length = o["Local_Y"].to_numpy(), o["v_Length"].to_numpy()
    pair = (f[1:] == f[:-1]) & (lane[1:] == lane[:-1])
    # the leader's rear bumper is ahead of the follower's front bumper
    gap = (y[1:] - length[1:]) - y[:-1]
    assert pair.sum() > 1000
    assert gap[pair].min() >= 0


def test_neighbour_columns(run):
    df = run.df
    key = df.set_index(["Vehicle_ID", "Frame_ID"])
    has = df[df["Preceding"] > 0].sample(2000, random_state=0)
    lead = key.loc[list(zip(has["Preceding"], has["Frame_ID"]))]
    assert (lead["Lane_ID"].to_numpy() == has["Lane_ID"].to_numpy()).all()
    np.testing.assert_allclose(
        has["Space_Headway"].to_numpy(), lead["Local_Y"].to_numpy() - has["Local_Y"].to_numpy(), atol=2e-3
    )
    # (from the file's rounded speeds: below 1 ft/s their rounding alone moves the ratio by more than 0.2 %)
    moving = has["v_Vel"] > 1.0
    np.testing.assert_allclose(
        has.loc[moving, "Time_Headway"],
        np.minimum(has.loc[moving, "Space_Headway"] / has.loc[moving, "v_Vel"], 9999.99),
        rtol=2e-3,
        atol=2e-3,
    )
    none = df[df["Preceding"] == 0]
    assert (none["Space_Headway"] == 0).all()
    # following is the inverse relation of preceding
    fol = df[df["Following"] > 0].sample(2000, random_state=1)
    back = key.loc[list(zip(fol["Following"], fol["Frame_ID"]))]
    assert (back["Preceding"].to_numpy() == fol["Vehicle_ID"].to_numpy()).all()


def test_physical_limits(run):
    v = run.df["v_Vel"].to_numpy() * FT
    a = run.df["v_Acc"].to_numpy() * FT
    assert v.min() >= 0 and v.max() <= 45
    assert np.abs(a).max() <= 10
    # speeds agree with the positions (front bumper moves v·dt)
    dy = np.diff(run.df["Local_Y"].to_numpy())[run.same] * FT
    vm = 0.5 * (v[1:] + v[:-1])[run.same]
    assert np.abs(dy - vm * STEP).max() < 0.5
    y = run.df["Local_Y"].to_numpy()
    assert y.min() >= 0 and y.max() <= run.meta["road"]["length_ft"] + 1e-3


def test_ramp_vehicles_merge_before_the_acceleration_lane_ends(merge):
    df = merge.df
    lo_ft, hi_ft = merge.meta["road"]["on_ramp"]["acceleration_lane_local_y_ft"]
    first = df.groupby("Vehicle_ID").first()
    last = df.groupby("Vehicle_ID").last()
    ramp = first.index[first["Lane_ID"] == 5]
    assert len(ramp) >= 20
    assert (first.loc[ramp, "Local_Y"] <= lo_ft + 10).all()  # they enter where the ramp joins
    in_acc = df[df["Lane_ID"] == 5]
    assert in_acc["Local_Y"].max() <= hi_ft  # nobody drives past the lane's end
    gone = last.index[last["Frame_ID"] < df["Frame_ID"].max()]  # vehicles that left the road before the end
    merged = last.loc[last.index.intersection(gone).intersection(ramp)]
    assert len(merged) >= 10 and (merged["Lane_ID"] <= 4).all()
    # main-road vehicles have no business on the acceleration lane
    assert set(in_acc["Vehicle_ID"]) <= set(ramp)


def _ends(run):
    """Per vehicle: its first and last row, and whether it left the recorded road before recording stopped."""
    df = run.df
    first, last = df.groupby("Vehicle_ID").first(), df.groupby("Vehicle_ID").last()
    return first, last, last["Frame_ID"] < df["Frame_ID"].max()


#: how far past the section's end a vehicle bound for the off-ramp is still recorded (the junction) [m]
JUNCTION = 5.0


def test_weave_vehicles_leave_by_the_off_ramp_or_the_road_end(weave):
    """Every vehicle that leaves the recorded road does so at its end or, in lane 5, where the off-ramp leaves:
    its track ends there. All four flows are seen, and through traffic never drives on past lane 5's end."""
    df = weave.df
    off_ft = weave.meta["road"]["off_ramp"]["leaves_at_local_y_ft"]
    end_ft = weave.meta["road"]["length_ft"]
    first, last, gone = _ends(weave)
    at_end = gone & (last["Local_Y"] >= end_ft - 10 / FT)
    exited = gone & (last["Lane_ID"] == 5) & (np.abs(last["Local_Y"] - off_ft) <= JUNCTION / FT)
    assert (at_end | exited)[gone].all()
    assert df.loc[df["Lane_ID"] == 5, "Local_Y"].max() <= off_ft + JUNCTION / FT
    entered = first["Frame_ID"] > 1  # (where those already on the road at the first frame came from is unknown)
    from_ramp = entered & (first["Lane_ID"] == 5)
    from_main = entered & (first["Lane_ID"] <= 4)
    # ramp vehicles enter where the ramp joins, the others at the road's start (within a 0.1 s step at 40 m/s)
    assert (first.loc[from_ramp, "Local_Y"] <= (800 + 4) / FT).all()
    assert (first.loc[from_main, "Local_Y"] <= 4 / FT).all()
    counts = {
        "main->main": int((from_main & at_end).sum()),
        "main->off": int((from_main & exited).sum()),
        "ramp->main": int((from_ramp & at_end).sum()),
        "ramp->off": int((from_ramp & exited).sum()),
    }
    assert counts["main->main"] >= 40 and counts["main->off"] >= 15, counts
    assert counts["ramp->main"] >= 5 and counts["ramp->off"] >= 2, counts
    # the vehicles that reached the road's end left lane 5 in time
    assert (last.loc[at_end, "Lane_ID"] <= 4).all()


def test_weaving_lane_changes_both_ways(weave):
    """In the weaving section main-road vehicles bound for the off-ramp move right into lane 5 and ramp vehicles
    bound for the main road move left out of it."""
    df = weave.df
    lane, y = df["Lane_ID"].to_numpy(), df["Local_Y"].to_numpy()
    in_weave = weave.same & (y[1:] >= 800 / FT) & (y[1:] <= 1300 / FT)
    into5 = in_weave & (lane[:-1] == 4) & (lane[1:] == 5)
    out5 = in_weave & (lane[:-1] == 5) & (lane[1:] == 4)
    assert into5.sum() >= 20 and out5.sum() >= 10
    first, _, _ = _ends(weave)
    vid = df["Vehicle_ID"].to_numpy()[1:]
    # of the vehicles that entered during recording, who moves into lane 5 came from the main road; most who move
    # out of it, from the ramp (the others had moved in)
    entered = first.index[first["Frame_ID"] > 1]
    movers_in = np.intersect1d(np.unique(vid[into5]), entered)
    movers_out = np.intersect1d(np.unique(vid[out5]), entered)
    assert len(movers_in) >= 10 and len(movers_out) >= 10
    assert (first.loc[movers_in, "Lane_ID"] <= 4).all()
    assert (first.loc[movers_out, "Lane_ID"] == 5).mean() > 0.5


def test_weave_congests_the_weaving_section(weave):
    df = weave.df
    y, v = df["Local_Y"].to_numpy() * FT, df["v_Vel"].to_numpy() * FT
    section, down = (y >= 800) & (y < 1300), y >= 1400
    assert v[section].mean() < 0.85 * v[down].mean()
    # the right lanes, where the weaving happens, are slower than the left
    lane = df["Lane_ID"].to_numpy()
    assert v[section & (lane >= 4)].mean() < 0.8 * v[section & (lane == 1)].mean()


def test_weave_stats_and_preprocess(weave, tmp_path, capsys):
    """`pip-native stats` and `pip-native preprocess` read the weave's output like the other scenarios'."""
    out = weave.txt.parent
    assert cli.main(["stats", str(out), "--json", str(tmp_path / "stats.json"), "--no-progress"]) == 0
    assert "lane changes per vehicle-km" in capsys.readouterr().out
    assert json.loads((tmp_path / "stats.json").read_text())
    ds = tmp_path / "ds"
    assert cli.main(["preprocess", "--source", "ngsim", str(weave.txt), "--out", str(ds), "--no-progress"]) == 0
    counts = json.loads((ds / "manifest.json").read_text())["counts"]
    lat = counts["lateral"]["train"]
    assert min(lat["keep"], lat["left"], lat["right"]) > 0, lat


def test_lanedrop_builds_congestion(lanedrop):
    df = lanedrop.df
    drop_ft = lanedrop.meta["road"]["lanes"][3]["local_y_ft"][1]
    assert df.loc[df["Lane_ID"] == 4, "Local_Y"].max() <= drop_ft
    up = df[df["Local_Y"] < drop_ft]
    down = df[df["Local_Y"] > drop_ft + 200]
    assert up["v_Vel"].mean() < 0.8 * down["v_Vel"].mean()
    assert (df["v_Vel"] * FT).min() < 5.0  # the queue crawls somewhere upstream


def _write_fcd(path, rows):
    """A floating-car-data parquet file of SUMO's columns from (time, id, x, y, speed, acceleration, lane, type)
    rows."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = ("timestep_time", "vehicle_id", "vehicle_x", "vehicle_y", "vehicle_speed", "vehicle_acceleration")
    names += ("vehicle_lane", "vehicle_type")
    pq.write_table(pa.table(dict(zip(names, map(list, zip(*rows))))), path)


def test_conversion_of_synthetic_fcd(tmp_path):
    """The FCD -> NGSIM mapping on a hand-made table: units, frame numbering, lane ids from the lateral position,
    recorded area, neighbours and the stopped-vehicle headway."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from pip_native.sim.ngsim import fcd_to_ngsim

    sc = SCENARIOS["merge"]
    w = sc.lane_width
    rows = [  # time, id, x, y, speed, accel, lane, type
        (120.0, "a", 100.0, -0.5 * w, 0.0, 0.0, "upstream_3", "car"),
        (120.0, "b", 90.0, -0.5 * w, 10.0, -1.0, "upstream_3", "semi"),
        (120.0, "r", 50.0, -30.0, 20.0, 0.0, "ramp_0", "car"),  # on the ramp: not recorded
        (120.0, "w", -5.0, -1.5 * w, 30.0, 0.0, "run_in_2", "car"),  # run-in: not recorded
        (120.1, "a", 100.0, -0.5 * w, 0.0, 0.0, "upstream_3", "car"),
        (120.1, "b", 91.0, -1.01 * w, 10.0, 0.0, "upstream_3", "semi"),  # crossing into lane 2
        (120.1, "r", 810.0, -4.5 * w, 20.0, 0.0, ":n1_4_0", "car"),  # joined: acceleration lane
    ][::-1]  # in no particular order
    cols = list(zip(*rows))
    table = pa.table(
        {
            "timestep_time": cols[0],
            "vehicle_id": cols[1],
            "vehicle_x": cols[2],
            "vehicle_y": cols[3],
            "vehicle_speed": pa.array(cols[4], pa.float32()),
            "vehicle_acceleration": pa.array(cols[5], pa.float32()),
            "vehicle_lane": cols[6],
            "vehicle_type": cols[7],
        }
    )
    pq.write_table(table, tmp_path / "fcd.parquet")
    conv = fcd_to_ngsim(tmp_path / "fcd.parquet", sc, record_begin=120.0)
    c = {k: v.tolist() for k, v in conv.columns.items()}
    assert conv.sumo_ids == ["b", "a", "r"]  # ids by first appearance (ties: order in the file)
    # rows by (Vehicle_ID, Frame_ID): b (id 1), a (id 2), r (id 3)
    assert c["Vehicle_ID"] == [1, 1, 2, 2, 3] and c["Frame_ID"] == [1, 2, 1, 2, 2]
    assert c["Total_Frames"] == [2, 2, 2, 2, 1]
    assert c["Lane_ID"] == [1, 2, 1, 1, 5]
    assert c["Local_Y"] == pytest.approx([90 / FT, 91 / FT, 100 / FT, 100 / FT, 810 / FT])
    assert c["Local_X"] == pytest.approx([0.5 * w / FT, 1.01 * w / FT, 0.5 * w / FT, 0.5 * w / FT, 4.5 * w / FT])
    assert c["v_Length"][0] == pytest.approx(16.5 / FT) and c["v_Class"] == [3, 3, 2, 2, 2]
    assert c["v_Vel"][0] == pytest.approx(10 / FT) and c["v_Acc"][0] == pytest.approx(-1 / FT)
    # frame 1: b follows a in lane 1, 10 m behind; a is stopped
    assert c["Preceding"] == [2, 0, 0, 0, 0] and c["Following"] == [0, 0, 1, 0, 0]
    assert c["Space_Headway"][0] == pytest.approx(10 / FT) and c["Time_Headway"][0] == pytest.approx(1.0)
    assert c["Time_Headway"][2] == 0.0  # no preceding vehicle
    # a stopped vehicle with a leader: NGSIM's 9999.99
    rows2 = [
        (120.0, "a", 100.0, -0.5 * w, 0.0, 0.0, "upstream_3", "car"),
        (120.0, "b", 90.0, -0.5 * w, 0.0, 0.0, "upstream_3", "car"),
    ]
    _write_fcd(tmp_path / "stopped.parquet", rows2)
    c = fcd_to_ngsim(tmp_path / "stopped.parquet", sc, record_begin=120.0).columns
    assert c["Time_Headway"].tolist() == [0.0, 9999.99]


def test_conversion_ends_tracks_at_the_off_ramp(tmp_path):
    """A vehicle leaving by the weave's off-ramp is recorded up to the junction at the auxiliary lane's end, in
    lane 5, and not on the off-ramp."""
    from pip_native.sim.ngsim import fcd_to_ngsim

    sc = SCENARIOS["weave"]
    w = sc.lane_width
    rows = [  # time, id, x, y, lane
        (150.0, "o", 1297.0, -4.5 * w, "weave_0"),
        (150.1, "o", 1300.0, -4.5 * w, ":n2_0_0"),
        (150.2, "o", 1303.0, -4.5 * w, "offramp_0"),
        (150.3, "o", 1306.0, -4.5 * w, "offramp_0"),
        (150.0, "t", 1297.0, -3.5 * w, "weave_1"),
        (150.1, "t", 1300.0, -3.5 * w, ":n2_1_0"),
        (150.2, "t", 1303.0, -3.5 * w, "downstream_0"),
    ]
    _write_fcd(tmp_path / "fcd.parquet", [(t, v, x, y, 30.0, 0.0, lane, "car") for t, v, x, y, lane in rows])
    conv = fcd_to_ngsim(tmp_path / "fcd.parquet", sc, record_begin=150.0)
    c = {k: v.tolist() for k, v in conv.columns.items()}
    assert conv.sumo_ids == ["o", "t"]
    assert c["Vehicle_ID"] == [1, 1, 2, 2, 2] and c["Frame_ID"] == [1, 2, 1, 2, 3]
    assert c["Lane_ID"] == [5, 5, 4, 4, 4] and c["Total_Frames"] == [2, 2, 3, 3, 3]


def test_conversion_rejects_gaps(tmp_path):
    """A vehicle that vanishes and reappears (a teleport) is an error, not a silently broken track."""
    from pip_native.sim.ngsim import fcd_to_ngsim

    rows = [(t, "a", x, -1.8, 30.0, 0.0, "upstream_3", "car") for t, x in ((120.0, 10.0), (120.5, 300.0))]
    _write_fcd(tmp_path / "fcd.parquet", rows)
    with pytest.raises(RuntimeError, match="vehicle a has a gap in its frames"):
        fcd_to_ngsim(tmp_path / "fcd.parquet", SCENARIOS["merge"], record_begin=120.0)


# ---- determinism -------------------------------------------------------------------------------------------------


def test_same_seed_same_bytes_other_seed_differs(merge, tmp_path):
    again = simulate("merge", MINUTES, SEED, tmp_path / "again", progress=False)
    assert again.read_bytes() == merge.txt.read_bytes()
    assert (again.parent / "scenario.json").read_bytes() == (merge.txt.parent / "scenario.json").read_bytes()
    other = simulate("merge", MINUTES, SEED + 1, tmp_path / "other", progress=False)
    assert other.read_bytes() != merge.txt.read_bytes()


def test_progress_follows_simulated_time(merge, tmp_path):
    """sumo's step log drives the progress bar: reports in order, up to the end (live where stdbuf exists)."""
    from pip_native.sim.sumo_tools import find_binary, run_sumo

    sumo_dir = merge.txt.parent / "sumo"
    seen = []
    run_sumo(
        find_binary("sumo"),
        [
            "-c",
            "merge.sumocfg",
            "--end",
            "40",
            "--fcd-output",
            tmp_path / "fcd.parquet",
            "--statistic-output",
            tmp_path / "stats.xml",
        ],
        tmp_path / "sumo.log",
        cwd=sumo_dir,
        on_time=seen.append,
    )
    assert len(seen) >= 3 and seen == sorted(seen) and seen[-1] == pytest.approx(40.0)


# ---- errors ------------------------------------------------------------------------------------------------------


@pytest.fixture
def no_sumo(monkeypatch):
    """No eclipse-sumo module, no SUMO_HOME, nothing on PATH."""
    monkeypatch.setitem(sys.modules, "sumo", None)
    monkeypatch.delenv("SUMO_HOME", raising=False)
    monkeypatch.setattr(shutil, "which", lambda *a, **k: None)


def test_missing_sumo_is_a_user_error(no_sumo, tmp_path, capsys):
    with pytest.raises(SumoNotFoundError, match=r"pip install 'pip_native\[sim\]'"):
        simulate("merge", 1, 1, tmp_path, progress=False)
    assert issubclass(SumoNotFoundError, cli.UserError)
    rc = cli.main(["simulate", "--minutes", "1", "--out", str(tmp_path / "cli"), "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "pip-native simulate: error:" in err and "pip install 'pip_native[sim]'" in err
    assert "Traceback" not in err


def test_bad_arguments(tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown scenario 'ramp'"):
        simulate("ramp", 1, 1, tmp_path)
    with pytest.raises(ValueError, match="minutes must be positive"):
        simulate("merge", 0, 1, tmp_path)
    with pytest.raises(ValueError, match="seed must be an integer"):
        simulate("merge", 1, 1.5, tmp_path)
    with pytest.raises(SystemExit, match="2"):  # a bad number is an argparse error (one line, exit 2)
        cli.main(["simulate", "--minutes", "-1", "--out", str(tmp_path)])
    assert "argument --minutes" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    assert cli.main(["simulate", "--out", str(tmp_path / "file")]) == 2
    assert "is not a directory" in capsys.readouterr().err


def test_one_simulation_per_directory(merge, capsys):
    """Another scenario or seed into a directory that holds a simulation is refused before SUMO runs."""
    out = merge.txt.parent
    before = merge.txt.read_bytes()
    with pytest.raises(FileExistsError, match="already holds another simulation"):
        simulate("lanedrop", 1, SEED, out, progress=False)
    assert cli.main(["simulate", "--seed", str(SEED + 1), "--minutes", "1", "--out", str(out)]) == 2
    assert "already holds another simulation" in capsys.readouterr().err
    assert merge.txt.read_bytes() == before and json.loads((out / "scenario.json").read_text()) == merge.meta


# ---- the same reader as real data -----------------------------------------------------------------------------------


def test_output_parses_back_through_the_ngsim_reader(run):
    from pip_native.io import read_ngsim

    tracks = read_ngsim(run.txt)
    assert len(tracks) == run.meta["rows"]
    assert len(np.unique(tracks.vehicle)) == run.meta["vehicles"]
    assert len(tracks.road_names) == 1
    # metres, vehicle centres, traffic toward +lon
    df = run.df
    first = df[df["Vehicle_ID"] == df["Vehicle_ID"].iloc[0]]
    sel = tracks.vehicle == first["Vehicle_ID"].iloc[0]
    np.testing.assert_allclose(tracks.lon[sel], (first["Local_Y"] - first["v_Length"] / 2).to_numpy() * FT, atol=1e-6)
    np.testing.assert_allclose(tracks.lat[sel], first["Local_X"].to_numpy() * FT, atol=1e-6)
    assert np.all(np.diff(tracks.lon[sel]) >= -1e-6)
    assert set(np.unique(tracks.lane).tolist()) <= set(range(1, run.scenario.max_lane_id + 1))


def test_relative_output_directory(tmp_path, monkeypatch):
    # SUMO runs inside out/sumo: a relative --out must still work
    monkeypatch.chdir(tmp_path)
    txt = simulate("merge", 0.2, 3, "rel/out", progress=False)
    assert txt.is_file() and txt.is_absolute() and txt.parent == (tmp_path / "rel" / "out")


def test_simulate_then_preprocess_has_every_maneuver_class(tmp_path, capsys):
    # The embedded default must teach every maneuver: keep/left/right and normal/brake, reported per split.
    sim, ds = tmp_path / "sim", tmp_path / "ds"
    assert (
        cli.main(
            ["simulate", "--scenario", "lanedrop", "--minutes", "4", "--seed", "2", "--out", str(sim), "--no-progress"]
        )
        == 0
    )
    txt = next(sim.glob("*.txt"))
    capsys.readouterr()
    assert cli.main(["preprocess", "--source", "ngsim", str(txt), "--out", str(ds), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "train targets: lateral keep" in printed and "longitudinal normal" in printed
    counts = json.loads((ds / "manifest.json").read_text())["counts"]
    lat, lon = counts["lateral"]["train"], counts["longitudinal"]["train"]
    assert min(lat["keep"], lat["left"], lat["right"]) > 0, lat
    assert min(lon["normal"], lon["brake"]) > 0, lon
