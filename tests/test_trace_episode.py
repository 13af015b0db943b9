"""tools/trace_episode.py: a closed-loop episode traced cycle by cycle (what the planner kept and chose)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from test_closed_loop import needs_sumo

from pip_native import planning as P
from pip_native.closedloop.merge import NoCandidate
from pip_native.models import build_model

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import trace_episode as te  # noqa: E402

LANES = np.array([1.85, 5.55])


def _scene():
    hist = np.stack((np.full(16, 5.55), 100.0 + 20.0 * np.arange(-15, 1) * 0.2), -1)[None]
    return P.scene_from_state(hist, [15], [[4.5, 1.8]], 0, LANES, lane=[2], time=12.5)


def test_a_cycle_record_names_the_choice_and_the_lowest_risk_lane_change():
    sc = _scene()
    r = P.Planner(build_model("cv")).plan(sc)
    row = te.cycle_record(sc, r)
    assert (row["t"], row["x"], row["y"], row["lane"]) == (12.5, 5.55, 100.0, 1)
    assert row["v"] == pytest.approx(20.0)
    assert row["candidates"] == r.n_candidates
    assert row["changes"] == int((r.lattice.lane_offset != 0).sum()) > 0
    assert row["choice"]["lane_offset"] == int(r.lattice.lane_offset[r.choice])
    assert row["choice"]["cost"] == pytest.approx(float(r.scores.cost[r.choice]), abs=1e-4)
    change = r.lattice.lane_offset != 0
    assert row["best_change"]["risk"] == pytest.approx(float(r.scores.terms["risk"][change].min()), abs=1e-4)
    json.dumps(row)  # JSON-ready
    line = te.format_record(row)
    assert line.startswith("t=    12.5") and "choice off=" in line and "best change" in line
    # a cycle without a candidate: the loop brakes in lane
    none = te.cycle_record(sc, NoCandidate(r.lattice))
    assert none["choice"] is None and te.format_record(none).endswith("no candidate: brake in lane")


@needs_sumo
def test_the_tool_traces_a_short_episode_and_writes_the_cycles(tmp_path, capsys):
    out = tmp_path / "trace.jsonl"
    argv = ["--scenario", "merge", "--seed", "3", "--model", "cv", "--quick", "--max-time", "2", "--every", "5"]
    assert te.main([*argv, "--jsonl", str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    outcome = json.loads(lines[-1])
    assert set(outcome) == set(te.OUTCOME) and outcome["seed"] == 3
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(rows) >= 19  # 2 s of 10 Hz cycles
    assert len(lines) - 1 == len(range(0, len(rows), 5))  # every 5th printed
    assert all(b["t"] > a["t"] for a, b in zip(rows, rows[1:]))
    # --from / --to cut what is printed and written
    t0, t1 = rows[5]["t"], rows[10]["t"]
    assert te.main([*argv, "--every", "1", "--from", str(t0), "--to", str(t1), "--jsonl", str(out)]) == 0
    cut = [json.loads(x) for x in out.read_text().splitlines()]
    assert [r["t"] for r in cut] == [r["t"] for r in rows[5:11]]


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--from", "5", "--to", "2"], "--to"),
        (["--model", "nope"], "not a shipped model"),
    ],
)
def test_bad_arguments_are_refused(argv, match):
    with pytest.raises(SystemExit, match=match):
        te.main(argv)


@pytest.mark.parametrize("argv", [["--seed", "-1"], ["--every", "0"], ["--max-time", "0"], ["--scenario", "x"]])
def test_out_of_range_options_are_refused_when_parsed(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        te.build_parser().parse_args(argv)
    assert exc.value.code == 2 and argv[0] in capsys.readouterr().err
