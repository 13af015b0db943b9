"""One simulation run: plain XML -> netconvert -> sumo (parquet FCD) -> NGSIM ``.txt`` + ``scenario.json``."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .. import _atomic
from .ngsim import FCD_ATTRIBUTES, fcd_to_ngsim, lane_changes, write_ngsim
from .scenarios import DRIVER_RANGES, FT, get_scenario
from .sumo_tools import find_binary, run_sumo, run_tool, sumo_version

__all__ = ["simulate", "build_network", "output_name", "STEP"]

#: simulation step and NGSIM frame [s]
STEP = 0.1
FORMATS = ("ngsim",)


#: the target name of the temporary directories a run makes in its output directory (``.sim.tmp-<pid>-<hex>``)
_TEMP = "sim"


def _errno_of(exc: OSError) -> OSError:
    """``exc`` with an errno: pyarrow's IO errors carry the C library's message but no errno."""
    if exc.errno is not None:
        return exc
    text = str(exc)
    for code, words in (
        (errno.ENOSPC, "No space left"),
        (errno.EFBIG, "File too large"),
        (errno.EROFS, "Read-only file system"),
        (errno.EACCES, "Permission denied"),
    ):
        if words in text:
            return OSError(code, text)
    return exc


def _no_space(directory: Path, failure: RuntimeError) -> "int | None":
    """Why SUMO's run failed, when it is for want of space: EFBIG when it died of SIGXFSZ (a file size limit),
    ENOSPC when the file system of ``directory`` has (almost) no block left; else None."""
    if f"exit status {-signal.SIGXFSZ})" in str(failure):
        return errno.EFBIG
    try:
        st = os.statvfs(directory)
        if st.f_bavail * st.f_frsize < 1 << 20:
            return errno.ENOSPC
    except OSError:
        pass
    return None


def build_network(
    sc, directory: Path, minutes: float, netconvert: "Path | None" = None, seed: int = 0
) -> "tuple[dict, Path]":
    """The scenario's plain XML (nodes, edges, connections, routes for ``minutes``, drivers drawn from ``seed`` where
    the scenario is heterogeneous) and its network, built by netconvert, in ``directory``; returns (the plain XML
    paths, the network file). The one network build of the simulation and of the closed loop."""
    netconvert = netconvert or find_binary("netconvert")
    paths = sc.write_plain_xml(directory, minutes, seed)
    net = directory / f"{sc.name}.net.xml"
    run_tool(
        netconvert,
        [
            "--node-files",
            paths["nodes"].name,
            "--edge-files",
            paths["edges"].name,
            "--connection-files",
            paths["connections"].name,
            "--output-file",
            net.name,
            "--offset.disable-normalization",
            "true",
            "--no-turnarounds",
            "true",
            "--xml-validation",
            "never",
        ],
        directory / "netconvert.log",
        cwd=directory,
    )
    return paths, net


def output_name(scenario: str, seed: int) -> str:
    return f"sumo-{scenario}-seed{seed}.txt"


def _sumo_config(sc, paths: dict, net: Path, fcd: Path, stats: Path, seed: int, end: float) -> ET.Element:
    cfg = ET.Element("configuration")
    groups = {
        "input": {"net-file": net.name, "route-files": paths["routes"].name},
        "output": {
            "fcd-output": fcd.name,
            "fcd-output.attributes": ",".join(FCD_ATTRIBUTES),
            "output.compression": "snappy",
            "statistic-output": stats.name,
        },
        "time": {"begin": "0", "end": f"{end:g}", "step-length": f"{STEP:g}"},
        "processing": {
            "time-to-teleport": "-1",
            "lanechange.duration": f"{sc.lanechange_duration:g}",
            "collision.action": "warn",
            "collision.check-junctions": "true",
        },
        "fcd_device": {"device.fcd.begin": f"{sc.warmup:g}"},
        "random_number": {"seed": str(seed)},
        "report": {
            "step-log.period": "100",
            "duration-log.disable": "true",
            "xml-validation": "never",
            "xml-validation.net": "never",
            "xml-validation.routes": "never",
        },
    }
    for group, options in groups.items():
        g = ET.SubElement(cfg, group)
        for k, v in options.items():
            ET.SubElement(g, k, {"value": v})
    ET.indent(cfg)
    return cfg


def _sumo_statistics(path: Path) -> dict:
    root = ET.parse(path).getroot()
    out = {}
    for tag, keys in (
        ("vehicles", ("loaded", "inserted", "running", "waiting")),
        ("teleports", ("total",)),
        ("safety", ("collisions", "emergencyStops", "emergencyBraking")),
    ):
        el = root.find(tag)
        if el is not None:
            for k in keys:
                if k in el.attrib:
                    out[f"{tag}_{k}" if tag != "safety" else k] = int(float(el.attrib[k]))
    return out


def _metadata(
    sc, cols: dict, n_vehicles: int, name: str, size: int, seed: int, minutes: float, version: str, sumo_stats: dict
) -> dict:
    """The contents of scenario.json (deterministic: no wall times, no paths)."""
    if len(cols["Vehicle_ID"]):
        starts = np.r_[True, cols["Vehicle_ID"][1:] != cols["Vehicle_ID"][:-1]]
        classes = cols["v_Class"][starts]
        cars, trucks = int((classes == 2).sum()), int((classes == 3).sum())
        frames = int(cols["Frame_ID"].max() - cols["Frame_ID"].min() + 1)
    else:
        cars = trucks = frames = 0
    left, right = lane_changes(cols)
    origin = sc.sections[0].x0
    on_ramp = None
    if sc.ramp is not None:
        acc = sc.sections[sc.ramp_join]
        on_ramp = {
            "lane_id": acc.lanes,
            "acceleration_lane_local_y_ft": [round((acc.x0 - origin) / FT, 3), round((acc.x1 - origin) / FT, 3)],
        }
    off_ramp = None
    if sc.off_ramp is not None:
        leave = sc.sections[sc.off_ramp_leave]
        off_ramp = {
            "lane_id": leave.lanes,
            "leaves_at_local_y_ft": round((leave.x1 - origin) / FT, 3),
            "exit_share": {"main": sc.exit_share[0], "ramp": sc.exit_share[1] if sc.ramp is not None else 0.0},
        }
    return {
        "file": name,
        "format": "ngsim",
        "units": "ft, ft/s, ft/s^2; Frame_ID every 0.1 s from the start of recording; Local_Y = front bumper; "
        "Local_X = lateral distance of the front centre from the carriageway's left edge",
        "scenario": sc.name,
        "description": sc.description,
        "seed": seed,
        "minutes": float(minutes),
        "warmup_s": sc.warmup,
        "step_s": STEP,
        "sumo_version": version,
        "sumo_options": {"lanechange.duration": sc.lanechange_duration, "time-to-teleport": -1},
        "vehicles": n_vehicles,
        "cars": cars,
        "trucks": trucks,
        "rows": int(len(cols["Vehicle_ID"])),
        "bytes": size,
        "frames": frames,
        "lane_changes": {"left": left, "right": right},
        "road": {
            "length_ft": round(sc.length / FT, 3),
            "lane_width_ft": round(sc.lane_width / FT, 3),
            "speed_limit_ft_s": round(sc.speed_limit / FT, 3),
            "lanes": sc.lane_layout(),
            "on_ramp": on_ramp,
            "off_ramp": off_ramp,
        },
        "fleet": [
            {
                "type": vt.id,
                "v_Class": vt.ngsim_class,
                "share": vt.probability,
                "length_ft": round(vt.length / FT, 3),
                "width_ft": round(vt.width / FT, 3),
            }
            for vt in sc.fleet()
        ],
        "drivers": {
            "per_class": sc.heterogeneity,
            "drawn_from_seed": seed if sc.heterogeneity else None,
            "ranges": {k: list(v) for k, v in DRIVER_RANGES.items()} if sc.heterogeneity else None,
        },
        "demand_veh_per_h": [{"from_s": b, "to_s": e, "main": m, "ramp": r} for b, e, m, r in sc.demand],
        "demand_period_s": sc.demand_period,
        "sumo_statistics": sumo_stats,
    }


def simulate(
    scenario: str, minutes: float, seed: int, out_dir, progress: bool = True, fmt: str = "ngsim", keep_fcd: bool = False
) -> Path:
    """Simulate ``minutes`` of recorded traffic (after the scenario's warm-up) on ``scenario`` (a key of
    :data:`~pip_native.sim.scenarios.SCENARIOS`) with SUMO's random seed ``seed`` and write ``out_dir/sumo-<scenario>-seed<seed>.txt`` (NGSIM
    layout) with ``out_dir/scenario.json``; returns the path of the ``.txt``. The same arguments give a
    byte-identical file. The SUMO inputs (plain XML, network, configuration, log) are kept in ``out_dir/sumo/``.
    A directory holds one simulation: rerunning the same scenario and seed overwrites it, another raises
    FileExistsError."""
    sc = get_scenario(scenario)
    if fmt not in FORMATS:
        raise ValueError(f"unknown output format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if not minutes > 0:
        raise ValueError(f"minutes must be positive; got {minutes}")
    if isinstance(seed, bool) or int(seed) != seed or not 0 <= seed < 2**31:
        raise ValueError(f"seed must be an integer in [0, 2**31); got {seed!r}")
    seed = int(seed)
    sumo, netconvert = find_binary("sumo"), find_binary("netconvert")
    version = sumo_version(sumo)

    out_dir = Path(out_dir).resolve()  # SUMO runs in out_dir/sumo: every path it gets must be absolute
    _atomic.ensure_dir(out_dir, "the output directory")
    _atomic.clean_stale(out_dir, _TEMP)  # what a killed run left
    meta_path = out_dir / "scenario.json"
    if meta_path.exists():
        try:
            previous = json.loads(meta_path.read_text()).get("file")
        except (ValueError, AttributeError):
            previous = None
        if previous != output_name(sc.name, seed):
            raise FileExistsError(
                f"{out_dir} already holds another simulation ({previous or 'unreadable'} "
                f"in {meta_path}); choose another output directory"
            )
    sumo_dir = out_dir / "sumo"
    sumo_dir.mkdir(exist_ok=True)
    timings = {}
    t0 = time.perf_counter()
    paths, net = build_network(sc, sumo_dir, minutes, netconvert, seed)
    timings["netconvert_s"] = time.perf_counter() - t0

    end = sc.warmup + 60.0 * minutes
    tmp = _atomic.make_temp_dir(out_dir, _TEMP, "the simulation")
    try:
        fcd, stats = tmp / "fcd.parquet", tmp / "statistics.xml"
        cfg = sumo_dir / f"{sc.name}.sumocfg"
        ET.ElementTree(_sumo_config(sc, paths, net, fcd, stats, seed, end)).write(
            cfg, encoding="UTF-8", xml_declaration=True
        )
        args = ["-c", cfg.name, "--fcd-output", fcd, "--statistic-output", stats]
        t0 = time.perf_counter()
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=round(end), unit="sim s", desc=f"SUMO {sc.name}", leave=False, dynamic_ncols=True)
        try:

            def on_time(t):
                if bar is not None:
                    bar.update(round(t) - bar.n)

            try:
                run_sumo(sumo, args, sumo_dir / "sumo.log", cwd=sumo_dir, on_time=on_time)
            except RuntimeError as exc:
                full = _no_space(out_dir, exc)
                if full is not None:  # SUMO's own write failed for want of space: say so, in one line
                    raise _atomic.write_error(
                        OSError(full, ""), f"SUMO's output (see {sumo_dir / 'sumo.log'})", out_dir
                    ) from None
                raise
            if bar is not None:
                bar.update(bar.total - bar.n)
        finally:
            if bar is not None:
                bar.close()
        timings["sumo_s"] = time.perf_counter() - t0
        sumo_stats = _sumo_statistics(stats)
        if sumo_stats.get("teleports_total", 0):
            raise RuntimeError(
                f"SUMO teleported {sumo_stats['teleports_total']} vehicles despite "
                f"--time-to-teleport -1; see {sumo_dir / 'sumo.log'}"
            )

        t0 = time.perf_counter()
        conv = fcd_to_ngsim(fcd, sc, record_begin=sc.warmup, step=STEP)
        timings["convert_s"] = time.perf_counter() - t0
        txt = out_dir / output_name(sc.name, seed)
        try:
            if keep_fcd:
                with _atomic.atomic_path(sumo_dir / "fcd.parquet") as part:
                    shutil.copyfile(fcd, part)

            t0 = time.perf_counter()
            part = tmp / txt.name
            size = write_ngsim(conv.columns, part)
            timings["write_s"] = time.perf_counter() - t0

            meta = _metadata(sc, conv.columns, len(conv.sumo_ids), txt.name, size, seed, minutes, version, sumo_stats)
            meta_part = tmp / meta_path.name
            meta_part.write_text(json.dumps(meta, indent=2) + "\n")
            for p in (part, meta_part):
                with open(p, "rb+") as f:
                    os.fsync(f.fileno())
            # the trajectories, then their description, each replaced whole (never half-written)
            os.replace(part, txt)
            os.replace(meta_part, meta_path)
            _atomic.fsync_dir(out_dir)
        except OSError as exc:
            raise _atomic.write_error(_errno_of(exc), "the simulation output", txt) from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    # wall times (for profiling) beside the SUMO inputs, so that the .txt and scenario.json stay deterministic
    _atomic.write_text(sumo_dir / "timings.json", json.dumps({k: round(v, 3) for k, v in timings.items()}) + "\n")
    return txt
