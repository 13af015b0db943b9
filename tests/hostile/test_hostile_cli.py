"""Hostile input to the command line (issue 12, classes 4, 7 and part of 8): every numeric option of every
subcommand refuses non-finite, out-of-range and non-numeric values at parse time (one line, exit 2, the option
named); output paths that cannot be written and other OSErrors end in one line naming the file; real data that
does not fit the planner's freeway assumptions (the NGSIM Peachtree arterial, odd and repeated lane ids) plans
or gets a clear message; results weaker than the user thinks are warned about (an uncalibrated CV baseline,
bf16 autocast without bfloat16 units)."""

from __future__ import annotations

import argparse
import dataclasses
import errno
import hashlib
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from pip_native import cli
from pip_native.commands import hardware
from pip_native.commands import validators as V

DATA = Path(__file__).resolve().parents[1] / "data"
PEACHTREE = DATA / "ngsim_peachtree_sample.csv"
PEACHTREE_SHA256 = "84e0e92c57d1c36214026eaf8b0af5ddb74a3d83bebd4d2a940b021ffe6d1d0b"

# ------------------------------------------------------------------------------------ numeric options: the table

NAN_INF = ["nan", "inf", "-inf", "abc", ""]
HUGE_INT = str(10**30)
BAD = {  # kind of option -> values it must refuse
    "pos_int": NAN_INF + ["-1", "0", "1.5", "1e-9", "1e3", HUGE_INT],
    "nonneg_int": NAN_INF + ["-1", "1.5", "1e-9", HUGE_INT],
    "seed": NAN_INF + ["-1", "1.5", str(2**32), HUGE_INT],
    "sumo_seed": NAN_INF + ["-1", "1.5", str(2**31), HUGE_INT],
    "threads": NAN_INF + ["-1", "0", "1.5", str(V.THREADS_MAX + 1), HUGE_INT],
    "minutes": NAN_INF + ["-1", "0", "1e-9", "1e400", str(V.MINUTES_MAX + 1), "1e30"],
    "pos_float": NAN_INF + ["-1", "0", "1e30", "1e400"],
    "nonneg_float": NAN_INF + ["-1", "-1e-9", "1e30", "1e400"],
    "probability": NAN_INF + ["-1", "-1e-9", "1", "2", "1e400"],
    "index": NAN_INF + ["1.5", "1e3", HUGE_INT, "-" + HUGE_INT],
    "device": ["gpu", "", " ", "cuda:", "cuda:-1", "cuda:x", "cuda:0:1", "cuda:" + HUGE_INT, "CPU", "mps", "meta"],
}

#: every numeric option of every subcommand (and --device) and its kind (test_every_numeric_option_is_in_the_table keeps this
#: complete: a new numeric option without an entry here fails it)
OPTIONS = {
    "demo": {"--minutes": "minutes", "--seed": "sumo_seed", "--threads": "threads"},
    "simulate": {"--minutes": "minutes", "--seed": "sumo_seed"},
    "preprocess": {"--workers": "threads", "--stride": "pos_int"},
    "train": {
        "--epochs-mse": "nonneg_int",
        "--epochs-nll": "nonneg_int",
        "--batch-size": "pos_int",
        "--lr": "pos_float",
        "--warmup-steps": "nonneg_int",
        "--lr-min": "nonneg_float",
        "--clip": "pos_float",
        "--seed": "seed",
        "--workers": "nonneg_int",
        "--threads": "threads",
        "--max-batches": "pos_int",
        "--val-batches": "pos_int",
        "--val-batch-size": "pos_int",
        "--checkpoint-every": "pos_int",
        "--log-every": "pos_int",
        "--device": "device",
    },
    "evaluate": {
        "--batch-size": "pos_int",
        "--max-batches": "pos_int",
        "--min-prob": "probability",
        "--threads": "threads",
        "--device": "device",
    },
    "export": {},
    "stats": {},
    "plan": {
        "--sample": "index",
        "--count": "pos_int",
        "--panels": "pos_int",
        "--min-prob": "probability",
        "--threads": "threads",
        "--device": "device",
    },
    "closed-loop": {
        "--episodes": "pos_int",
        "--seed": "sumo_seed",
        "--max-time": "pos_float",
        "--demand-scale": "nonneg_float",
        "--sigma-scale": "nonneg_float",
        "--threads": "threads",
        "--workers": "pos_int",
        "--device": "device",
    },
}

CASES = [(cmd, opt, value) for cmd, opts in OPTIONS.items() for opt, kind in opts.items() for value in BAD[kind]]


def _subparsers() -> dict:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _one_error_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_every_numeric_option_is_in_the_table():
    """Every subcommand is listed, and every option that parses a number (a type other than a path or a string)
    is in OPTIONS; none uses a bare int or float (which let nan, inf and negatives through)."""
    parsers = _subparsers()
    assert set(parsers) == set(cli.COMMANDS) == set(OPTIONS)
    for cmd, p in parsers.items():
        numeric = set()
        for action in p._actions:
            assert action.type not in (int, float), f"{cmd} {action.option_strings}: bare {action.type.__name__}"
            if action.type is not None and action.type is not Path and action.option_strings:
                if action.type is not V.recordings:
                    numeric.add(max(action.option_strings, key=len))
        assert numeric == set(OPTIONS[cmd]), cmd


@pytest.mark.parametrize("cmd,opt,value", CASES, ids=[f"{c} {o}={v}" for c, o, v in CASES])
def test_bad_number_is_one_line_exit_2(cmd, opt, value, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([cmd, f"{opt}={value}"])
    assert exc.value.code == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"pip-native {cmd}: error: argument {opt}")
    assert "; got " in line  # the value given ...
    assert "[" in line or "(" in line  # ... and the range it must be in


@pytest.mark.parametrize("cmd,opt", [("simulate", "--minutes"), ("plan", "--count"), ("train", "--seed")])
def test_negative_value_without_equals_sign(cmd, opt, capsys):
    """`--minutes -inf` (a value that looks like an option) is refused just as well, in one line."""
    with pytest.raises(SystemExit, match="2"):
        cli.main([cmd, opt, "-inf"])
    assert opt in _one_error_line(capsys.readouterr().err)


def test_the_bounds_themselves_are_accepted():
    parsers = _subparsers()
    ok = {
        "simulate": ["--out", "x", "--minutes", str(V.MINUTES_MIN), "--seed", str(V.SUMO_SEED_MAX)],
        "train": [
            "--out",
            "x",
            "--epochs-mse",
            "0",
            "--epochs-nll",
            str(V.EPOCHS_MAX),
            "--batch-size",
            str(V.BATCH_MAX),
            "--lr",
            "1e-9",
            "--warmup-steps",
            "0",
            "--lr-min",
            "0",
            "--seed",
            str(V.SEED_MAX),
            "--workers",
            "0",
            "--threads",
            str(V.THREADS_MAX),
        ],
        "plan": ["--data", "d", "--sample", "0", "-3", "--min-prob", "0.999", "--panels", "16", "--device", "cpu"],
        "closed-loop": ["--out", "x", "--demand-scale", "0", "--sigma-scale", "0", "--max-time", "1e-3"]
        + ["--device", "cuda"],
        "evaluate": ["--data", "d", "--min-prob", "0", "--batch-size", "1", "--device", "cuda:7"],
    }
    for cmd, argv in ok.items():
        args = parsers[cmd].parse_args(argv)
        assert args.func is not None
    args = parsers["plan"].parse_args(ok["plan"])
    assert args.sample == [0, -3] and args.min_prob == 0.999 and args.device == "cpu"
    assert parsers["evaluate"].parse_args(ok["evaluate"]).device == "cuda:7"  # whether it is here: at run time
    assert parsers["simulate"].parse_args(["--out", "x", "--minutes", "1e1"]).minutes == 10.0


def test_help_texts_state_the_bounds(capsys):
    for cmd, needle in (
        ("simulate", f"{V.MINUTES_MAX:g}"),
        ("train", f"{V.BATCH_MAX}"),
        ("plan", "[0, 1)"),
        ("closed-loop", "3600"),
    ):
        with pytest.raises(SystemExit, match="0"):
            cli.main([cmd, "--help"])
        assert needle in " ".join(capsys.readouterr().out.split()), cmd


def test_recordings_list_is_parsed_at_argument_time(capsys):
    for value in (",", " , ", "1,x", "-1", "1.5"):
        with pytest.raises(SystemExit, match="2"):
            cli.main(["preprocess", "--source", "highd", str(DATA / "highd"), "--out", "o", f"--recordings={value}"])
        assert "argument --recordings" in _one_error_line(capsys.readouterr().err)
    p = _subparsers()["preprocess"]
    assert p.parse_args(["--source", "highd", "x", "--out", "o", "--recordings", " 1, 02 ,"]).recordings == ["1", "02"]


def test_split_typo_is_refused_before_reading(tmp_path, capsys):
    rc = cli.main(
        [
            "preprocess",
            "--source",
            "ngsim",
            str(tmp_path / "missing.txt"),
            "--out",
            str(tmp_path / "o"),
            "--split",
            "nan/0/100",
            "--no-progress",
        ]
    )
    assert rc == 2 and "--split" in _one_error_line(capsys.readouterr().err)


def test_the_real_command_line_in_a_subprocess(tmp_path):
    """The installed entry point (python -m pip_native): exit status 2, one stderr line, nothing written."""
    env = {**os.environ, "PYTHONPATH": str(Path(cli.__file__).resolve().parents[1])}
    proc = subprocess.run(
        [sys.executable, "-P", "-m", "pip_native", "simulate", "--minutes", "inf", "--out", str(tmp_path / "sim")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "argument --minutes" in _one_error_line(proc.stderr)
    assert not (tmp_path / "sim").exists()


# ----------------------------------------------------------------------------------- OSError and error mapping


@pytest.fixture
def a_file(tmp_path) -> Path:
    f = tmp_path / "a-file"
    f.write_text("not a directory\n")
    return f


@pytest.fixture(scope="module")
def peachtree_ds(tmp_path_factory) -> Path:
    """The real Peachtree sample preprocessed with the protocol's split (283 train, 46 test samples)."""
    out = tmp_path_factory.mktemp("peachtree") / "pt"
    assert (
        cli.main(
            [
                "preprocess",
                "--source",
                "ngsim",
                str(PEACHTREE),
                "--location",
                "peachtree",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    return out


@pytest.fixture(scope="module")
def peachtree_test_only(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("peachtree-test") / "pt"
    assert (
        cli.main(
            [
                "preprocess",
                "--source",
                "ngsim",
                str(PEACHTREE),
                "--out",
                str(out),
                "--split",
                "0/0/100",
                "--no-progress",
            ]
        )
        == 0
    )
    return out


def _outputs_under_a_file(f: Path, ds: Path, ckpt: Path) -> dict:
    x = f / "sub"
    return {
        "simulate": ["simulate", "--minutes", "1", "--out", x, "--no-progress"],
        "demo": ["demo", "--quick", "--out", x, "--no-progress"],
        "closed-loop": ["closed-loop", "--models", "cv", "--episodes", "1", "--out", x, "--no-progress"],
        "preprocess": ["preprocess", "--source", "ngsim", PEACHTREE, "--out", x, "--no-progress"],
        "train": ["train", "--data", ds, "--out", x, "--max-batches", "1", "--no-progress"],
        "evaluate": ["evaluate", "--data", ds, "--max-batches", "1", "--json", x / "r.json", "--no-progress"],
        "export": ["export", "--checkpoint", ckpt, "--out", x / "w.pt"],
        "plan": ["plan", "--data", ds, "--model", "cv", "--out", x],
        "stats": ["stats", PEACHTREE, "--json", x / "s.json", "--no-progress"],
    }


@pytest.mark.parametrize("cmd", cli.COMMANDS)
def test_output_under_a_regular_file_is_one_line(cmd, a_file, peachtree_ds, tmp_path, capsys):
    """ENOTDIR: every subcommand refuses, before any work, an output below a regular file, naming both."""
    argv = _outputs_under_a_file(a_file, peachtree_ds, tmp_path / "none.pt")[cmd]
    assert cli.main([str(a) for a in argv]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"pip-native {cmd}: error:") and str(a_file) in line and "not a directory" in line
    assert a_file.read_text() == "not a directory\n"


@pytest.mark.parametrize("cmd", ["simulate", "preprocess", "plan", "closed-loop"])
def test_output_directory_that_is_a_file_is_one_line(cmd, a_file, peachtree_ds, tmp_path, capsys):
    argv = [str(a) for a in _outputs_under_a_file(a_file, peachtree_ds, tmp_path / "none.pt")[cmd]]
    argv[argv.index("--out") + 1] = str(a_file)
    assert cli.main(argv) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(a_file) in line and "not a directory" in line
    assert a_file.read_text() == "not a directory\n"


#: closed-loop --resume on a closed_loop.json that is not what a run wrote: (how it is broken, the message)
RESUME_FILES = [
    ("truncated", lambda doc: b"{", "cannot be read as JSON"),
    ("not UTF-8", lambda doc: b"\xff\xfe{}", "cannot be read as JSON"),
    ("a list", lambda doc: [], "is not the JSON of a closed-loop run"),
    ("no episodes_done", lambda doc: {**doc, "episodes_done": None}, "is not the JSON of a closed-loop run"),
    ("a row not an object", lambda doc: {**doc, "models": {"sumo": 1}}, "model sumo: its row must be an object"),
    ("other arguments", lambda doc: {**doc, "seed": 4}, "was written with --seed = 4 (this run: 3)"),
    (
        "another model",
        lambda doc: _row(doc, source="x"),
        'was written with model sumo\'s source = "x" (this run: "anchor")',
    ),
    ("an unknown seed", lambda doc: _episodes(doc, [{"seed": 99}]), "model sumo: a done episode's seed must be"),
    ("a repeated seed", lambda doc: _episodes(doc, [{"seed": 3}] * 2), "model sumo: two done episodes have seed 3"),
    ("episodes not a list", lambda doc: _episodes(doc, {}), "model sumo: episodes must be a list; got dict"),
]


def _row(doc: dict, **fields) -> dict:
    return {**doc, "models": {"sumo": {**doc["models"]["sumo"], **fields}}}


def _episodes(doc: dict, episodes) -> dict:
    return _row(doc, episodes=episodes)


@pytest.fixture(scope="module")
def closed_loop_json(tmp_path_factory) -> dict:
    """The closed_loop.json of one short episode of the "sumo" anchor (seed 3)."""
    pytest.importorskip("libsumo", reason="closed-loop needs the [sim] extra (libsumo)")
    out = tmp_path_factory.mktemp("loop")
    assert cli.main(["closed-loop", *CLOSED_LOOP_ARGS, "--out", str(out)]) == 0
    return json.loads((out / "closed_loop.json").read_text())


CLOSED_LOOP_ARGS = ["--models", "sumo", "--episodes", "1", "--quick", "--max-time", "0.5", "--seed", "3"]
CLOSED_LOOP_ARGS += ["--no-progress"]


@pytest.mark.parametrize("broken,message", [(b, m) for b, _, m in RESUME_FILES], ids=[b for b, _, _ in RESUME_FILES])
def test_closed_loop_resume_of_a_broken_json_is_one_line(broken, message, closed_loop_json, tmp_path, capsys):
    """closed-loop --resume refuses a closed_loop.json it did not write as it is (one line naming the file and
    what is wrong with it) and leaves the file as it was."""
    make = {b: f for b, f, _ in RESUME_FILES}[broken]
    content = make(closed_loop_json)
    data = content if isinstance(content, bytes) else json.dumps(content).encode()
    (tmp_path / "closed_loop.json").write_bytes(data)
    capsys.readouterr()
    assert cli.main(["closed-loop", *CLOSED_LOOP_ARGS, "--out", str(tmp_path), "--resume"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert message in line and str(tmp_path / "closed_loop.json") in line, line
    assert (tmp_path / "closed_loop.json").read_bytes() == data


def test_closed_loop_resume_without_a_json_is_one_line(tmp_path, capsys):
    pytest.importorskip("libsumo", reason="closed-loop needs the [sim] extra (libsumo)")
    assert cli.main(["closed-loop", *CLOSED_LOOP_ARGS, "--out", str(tmp_path / "none"), "--resume"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert f"nothing to resume: {tmp_path / 'none' / 'closed_loop.json'} does not exist" in line
    assert not (tmp_path / "none").exists()


@pytest.mark.skipif(not Path("/sys/kernel").is_dir(), reason="needs a Linux /sys (a file system root cannot write)")
def test_unwritable_file_system_is_one_line(capsys):
    """sysfs refuses new entries even to root (EPERM / EROFS / EACCES): one line naming the path."""
    assert (
        cli.main(
            ["preprocess", "--source", "ngsim", str(PEACHTREE), "--out", "/sys/pip-native-hostile", "--no-progress"]
        )
        == 2
    )
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("pip-native preprocess: error: /sys/") and "Traceback" not in line
    assert not Path("/sys/pip-native-hostile").exists()


def test_disk_full_while_writing_plans_is_one_line(peachtree_ds, tmp_path, monkeypatch, capsys):
    """ENOSPC from a write deep inside a command: one line with the file and the system's reason."""

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    assert cli.main(["plan", "--data", str(peachtree_ds), "--model", "cv", "--out", str(tmp_path / "p")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"pip-native plan: error: {tmp_path / 'p'}") and "no space left on device" in line
    assert not [p for p in (tmp_path / "p").iterdir() if ".tmp-" in p.name]  # no temporary left behind


def test_user_message_maps_what_users_cause_and_nothing_else():
    m = cli.user_message
    assert m(FileNotFoundError(errno.ENOENT, "No such file or directory", "/x/y")) == "/x/y: No such file or directory"
    assert (
        m(OSError(errno.EXDEV, "Invalid cross-device link", "/a", None, "/b")) == "/a -> /b: Invalid cross-device link"
    )
    assert m(OSError(errno.EROFS, "Read-only file system", "/ro")) == "/ro: Read-only file system"
    assert m(FileExistsError("/d already holds another simulation")) == "/d already holds another simulation"
    assert m(ValueError("`lanes` must be\n  strictly increasing")) == "`lanes` must be strictly increasing"
    assert m(cli.UserError("two\nlines")) == "two lines"
    assert "pip install 'pip_native[sim]'" in m(ModuleNotFoundError("No module named 'libsumo'", name="libsumo"))
    for bug in (
        ValueError(),
        ModuleNotFoundError("No module named 'pip_native.x'", name="pip_native.x"),
        AttributeError("'list' object has no attribute 'get'"),
        KeyError("model"),
        TypeError("x"),
        IndexError("index 9 is out of bounds"),
    ):
        assert m(bug) is None


@pytest.mark.parametrize(
    "exc,one_line",
    [
        (OSError(errno.EACCES, "Permission denied", "/root/x"), True),
        (ValueError("bad cell in row 3"), True),
        (ModuleNotFoundError("No module named 'sumolib'", name="sumolib"), True),
        (AttributeError("'list' object has no attribute 'get'"), False),  # a bug: keeps its traceback
        (KeyError("state"), False),
        (ZeroDivisionError("division by zero"), False),
    ],
)
def test_main_maps_user_errors_and_keeps_tracebacks_of_bugs(exc, one_line, tmp_path, monkeypatch, capsys):
    import pip_native.commands.export as export_cmd

    def boom(args):
        raise exc

    monkeypatch.setattr(export_cmd, "run", boom)
    argv = ["export", "--checkpoint", str(tmp_path / "c.pt"), "--out", str(tmp_path / "w.pt")]
    if one_line:
        assert cli.main(argv) == 2
        assert _one_error_line(capsys.readouterr().err).startswith("pip-native export: error: ")
        monkeypatch.setenv("PIP_NATIVE_TRACEBACK", "1")  # asked for: the traceback of a mapped one too
    with pytest.raises(type(exc)):
        cli.main(argv)


# ------------------------------------------------------------------------------- real data the planner must take


def test_the_fixture_is_the_real_sample():
    assert hashlib.sha256(PEACHTREE.read_bytes()).hexdigest() == PEACHTREE_SHA256
    assert PEACHTREE_SHA256 in (DATA / "README.md").read_text()


def test_plan_on_the_real_peachtree_sample(peachtree_ds, tmp_path, capsys):
    """`lanes` used to be "not strictly increasing" here: lane 11, a left-turn bay, lies left of lane 1."""
    out = tmp_path / "plans"
    assert (
        cli.main(["plan", "--data", str(peachtree_ds), "--sample", "0", "-1", "--model", "cv", "--out", str(out)]) == 0
    )
    assert "chosen" in capsys.readouterr().out
    rec = json.loads((out / "plan_test_0.json").read_text())
    assert rec["model"] and (out / "what_if_test_0.png").stat().st_size > 0
    assert cli.main(["plan", "--data", str(peachtree_ds), "--sample", "3", "--out", str(out)]) == 0  # shipped PiP
    assert (out / "plan_test_3.json").is_file()


@pytest.mark.parametrize("kind", ["merge", "slow-leader", "lane-change", "busy"])
def test_find_on_the_real_peachtree_sample_is_a_clear_message(kind, peachtree_ds, tmp_path, capsys):
    """ "zero-size array to reduction operation maximum" used to end --find merge (a road without rows)."""
    rc = cli.main(
        [
            "plan",
            "--data",
            str(peachtree_ds),
            "--find",
            kind,
            "--count",
            "2",
            "--model",
            "cv",
            "--out",
            str(tmp_path / "p"),
        ]
    )
    err = capsys.readouterr().err
    if rc == 0:
        assert err == "" or "warning" in err
    else:
        line = _one_error_line(err)
        assert rc == 2 and f"no {kind} scene in the test split" in line and "--sample" in line


def test_every_peachtree_scene_plans(peachtree_ds):
    from pip_native.data import PiPDataset
    from pip_native.models import ConstantVelocity
    from pip_native.planning import Planner, find_scenes, scene_from_dataset
    from pip_native.planning.scene import _road_lanes

    ds = PiPDataset(peachtree_ds, "all", plan="fitted")
    assert len(ds) > 300
    nb = ds.road_names.index(next(n for n in ds.road_names if n.endswith("p1/nb")))
    ids, centres, ends = _road_lanes(ds, nb)
    assert ids.tolist() == [11, 1, 2] and np.all(np.diff(centres) > 0)  # the turn bay is leftmost
    planner = Planner(ConstantVelocity().eval())
    for i in range(0, len(ds), 7):
        scene = scene_from_dataset(ds, i)
        assert np.all(np.diff(scene.lanes) > 0)
        assert 0 <= scene.current_lane < scene.lanes.size
        planner.plan(scene)
    for kind in ("merge", "slow-leader", "lane-change", "busy"):
        assert all(0 <= j < len(ds) for j in find_scenes(ds, kind, 3))
    assert len(find_scenes(ds, "busy", 3)) == 3


@pytest.fixture(scope="module")
def odd_lanes_ds(tmp_path_factory) -> Path:
    """Synthetic highway traffic with NGSIM-like lane numbering: the leftmost lane is numbered 11 and lane 2 is
    numbered 2 or 20 by vehicle (the same lane under two ids, as where a lane is renumbered along the road)."""
    from pip_native.data import preprocess
    from pip_native.data.synthetic import highway_tracks

    t = highway_tracks(25_000, seed=5)
    lane = t.lane.copy()
    lane[t.lane == 1] = 11
    lane[(t.lane == 2) & (t.vehicle % 2 == 0)] = 20
    out = tmp_path_factory.mktemp("odd") / "ds"
    preprocess(dataclasses.replace(t, lane=lane), out, progress=False)
    return out


def test_odd_and_repeated_lane_ids_plan(odd_lanes_ds, tmp_path, capsys):
    from pip_native.data import PiPDataset
    from pip_native.models import ConstantVelocity
    from pip_native.planning import Planner, find_scenes, scene_from_dataset
    from pip_native.planning.scene import MIN_LANE_SPACING, _road_lanes, lane_centres

    ds = PiPDataset(odd_lanes_ds, "all", plan="fitted")
    a = ds.arrays
    raw_ids, raw_centres = lane_centres(a["row_lat"], a["row_lane"])
    assert {11, 2, 20} <= set(raw_ids.tolist())
    ids, centres, _ = _road_lanes(ds, 0)
    assert ids[0] == 11 and (2 in ids) != (20 in ids)  # 2 and 20 are one lane
    assert ids.size == raw_ids.size - 1 and np.all(np.diff(centres) >= MIN_LANE_SPACING)
    planner = Planner(ConstantVelocity().eval())
    for i in np.linspace(0, len(ds) - 1, 12).astype(int):
        scene = scene_from_dataset(ds, int(i))
        assert scene.lanes.tolist() == centres.tolist()
        assert planner.plan(scene).lattice.counts["generated"] > 0  # (hard braking may leave none feasible)
    for kind in ("merge", "lane-change"):
        assert all(0 <= j < len(ds) for j in find_scenes(ds, kind, 2))
    assert cli.main(
        ["plan", "--data", str(odd_lanes_ds), "--find", "lane-change", "--model", "cv", "--out", str(tmp_path / "p")]
    ) in (0, 2)
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.splitlines()) <= 1


# ------------------------------------------------------------------------------------------------- the warnings


def _warnings(err: str, cmd: str) -> list:
    return [ln for ln in err.splitlines() if ln.startswith(f"pip-native {cmd}: warning: ")]


def test_uncalibrated_cv_on_a_test_only_dataset_is_warned(peachtree_test_only, peachtree_ds, capsys):
    assert cli.main(["evaluate", "--data", str(peachtree_test_only), "--max-batches", "1", "--no-progress"]) == 0
    (line,) = _warnings(capsys.readouterr().err, "evaluate")
    assert "uncalibrated" in line and str(peachtree_test_only) in line and "--calibrate-data" in line
    assert (
        cli.main(
            [
                "evaluate",
                "--data",
                str(peachtree_test_only),
                "--calibrate-data",
                str(peachtree_ds),
                "--max-batches",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    assert _warnings(capsys.readouterr().err, "evaluate") == []
    # a calibration dataset that is itself test-only
    assert (
        cli.main(
            [
                "evaluate",
                "--data",
                str(peachtree_ds),
                "--calibrate-data",
                str(peachtree_test_only),
                "--max-batches",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    (line,) = _warnings(capsys.readouterr().err, "evaluate")
    assert "calibration dataset" in line and str(peachtree_test_only) in line


def test_uncalibrated_cv_warns_in_the_library_too(peachtree_test_only, peachtree_ds):
    from pip_native.evaluation import evaluate

    with pytest.warns(UserWarning, match="uncalibrated"):
        evaluate({}, peachtree_test_only, max_batches=1, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        evaluate({}, peachtree_ds, max_batches=1, progress=False)
        evaluate({}, peachtree_ds, max_batches=1, progress=False, cv=True, calibrate_data=peachtree_ds)


@pytest.mark.parametrize("has_bf16", [False, True])
def test_bf16_on_a_cpu_without_bf16_units_is_warned(has_bf16, peachtree_ds, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(hardware, "cpu_has_bf16", lambda *a, **k: has_bf16)
    assert (
        cli.main(["plan", "--data", str(peachtree_ds), "--model", "cv", "--amp", "bf16", "--out", str(tmp_path / "p")])
        == 0
    )
    found = _warnings(capsys.readouterr().err, "plan")
    if has_bf16:
        assert found == []
    else:
        (line,) = found
        assert "--amp bf16" in line and "bfloat16 units" in line and "100x" in line
    assert (
        cli.main(
            [
                "train",
                "--data",
                str(peachtree_ds),
                "--out",
                str(tmp_path / "run"),
                "--model",
                "slstm",
                "--device",
                "cpu",
                "--amp",
                "bf16",
                "--epochs-mse",
                "1",
                "--epochs-nll",
                "0",
                "--max-batches",
                "1",
                "--val-batches",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    found = [ln for ln in _warnings(capsys.readouterr().err, "train") if "bf16" in ln]
    assert len(found) == (0 if has_bf16 else 1)


def test_no_bf16_warning_without_amp(peachtree_ds, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(hardware, "cpu_has_bf16", lambda *a, **k: False)
    assert cli.main(["plan", "--data", str(peachtree_ds), "--model", "cv", "--out", str(tmp_path / "p")]) == 0
    assert _warnings(capsys.readouterr().err, "plan") == []


def test_cpu_bf16_flags(tmp_path):
    x86 = "processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f {}\n\nprocessor\t: 1\nflags\t\t: fpu avx2 {}\n"
    arm = "processor\t: 0\nFeatures\t: fp asimd {}\nCPU implementer\t: 0x41\n"
    for text, want in (
        (x86.format("", ""), False),
        (x86.format("avx512_bf16", "avx512_bf16"), True),
        (x86.format("amx_bf16 amx_tile", ""), True),
        (arm.format(""), False),
        (arm.format("bf16 i8mm"), True),
    ):
        f = tmp_path / "cpuinfo"
        f.write_text(text)
        assert hardware.cpu_has_bf16(f) is want, text
    assert hardware.cpu_has_bf16(tmp_path / "none") in (True, False, None)  # torch's probe, or unknown


def test_bf16_warning_on_cuda_without_bf16(monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *a: "Tesla V100")
    monkeypatch.setattr(hardware, "_cuda_bf16", lambda device: False)
    assert "Tesla V100" in hardware.bf16_warning("cuda:0")
    assert "Tesla V100" in hardware.bf16_warning("auto")
    monkeypatch.setattr(hardware, "_cuda_bf16", lambda device: True)
    assert hardware.bf16_warning("cuda") is None
    assert hardware.bf16_warning("tpu9") is None  # an unknown device is reported where it is used
