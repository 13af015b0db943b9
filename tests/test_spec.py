"""The protocol spec as the single source of truth (issue #13): it round-trips through JSON, the manifest and the
checkpoint formats; a dataset or a model made with another spec is refused where it is opened; the planner's one
mode-probability knob and the one ``amp`` definition; and no protocol literal outside ``pip_native/spec.py``."""

from __future__ import annotations

import io
import json
import re
import shutil
import tokenize
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from pip_native import cli
from pip_native.checkpoint import (
    FORMAT,
    VERSION,
    file_sha256,
    load_checkpoint,
    load_model_file,
    load_weights,
    model_from_checkpoint,
    save_atomic,
    spec_of,
)
from pip_native.data import PiPDataset, read_manifest
from pip_native.data.format import DatasetError, manifest_spec
from pip_native.models import build_model
from pip_native.spec import FT, SPEC, GridSpec, spec_from_dict

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ROOT = Path(__file__).resolve().parents[1]
OTHER = replace(SPEC, future_steps=30)  # a protocol this pip_native does not implement


# ---- the spec itself ------------------------------------------------------------------------------------------


def test_spec_round_trips_through_json():
    d = json.loads(json.dumps(SPEC.to_dict()))
    assert spec_from_dict(d) == SPEC
    assert spec_from_dict(json.loads(json.dumps(OTHER.to_dict()))) == OTHER
    SPEC.check_same(d, "x")
    SPEC.check_same(None, "an old file")  # no spec recorded: the default


def test_spec_values_are_the_protocol():
    assert (SPEC.dt, SPEC.history_steps, SPEC.history_back, SPEC.future_steps) == (0.2, 16, 15, 25)
    assert SPEC.pip_grid == GridSpec(25, 5, 2.4384, 2.1336) and SPEC.lane_grid.shape == (13, 3)
    assert SPEC.lane_grid.cell_lon == 4.572 and FT == 0.3048
    assert SPEC.metric_steps().tolist() == [4, 9, 14, 19, 24] and SPEC.plan_knots().tolist() == [4, 9, 14, 19, 24]
    assert np.allclose(SPEC.future_times(), 0.2 * np.arange(1, 26))
    assert SPEC.pip_grid.centre == 62 and SPEC.lane_grid.centre == 19


@pytest.mark.parametrize(
    "change, field",
    [
        ({"dt": 0.1}, "dt"),
        ({"history_steps": 11}, "history_steps"),
        ({"pip_grid": {"n_lon": 21, "n_lat": 5, "cell_lon": 2.4384, "cell_lat": 2.1336}}, "pip_grid"),
    ],
)
def test_check_same_names_the_fields_that_differ(change, field):
    with pytest.raises(ValueError, match=rf"the thing was made with another protocol spec: {field}"):
        SPEC.check_same({**SPEC.to_dict(), **change}, "the thing")


@pytest.mark.parametrize(
    "bad, match",
    [
        ([], "must have the fields"),
        ({"dt": 0.2}, "must have the fields"),
        ({**SPEC.to_dict(), "dt": "0.2"}, "'dt' must be a number"),
        ({**SPEC.to_dict(), "future_steps": True}, "'future_steps' must be a whole number"),
        ({**SPEC.to_dict(), "history_steps": 10**9}, "'history_steps' must be a whole number"),
        ({**SPEC.to_dict(), "pip_grid": {"n_lon": 24, "n_lat": 5, "cell_lon": 1.0, "cell_lat": 1.0}}, "odd"),
        ({**SPEC.to_dict(), "lane_grid": [13, 3]}, "must be a grid"),
    ],
)
def test_a_malformed_spec_is_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        spec_from_dict(bad, "f.json")


# ---- datasets --------------------------------------------------------------------------------------------------


def _rewrite_manifest(src: Path, dst: Path, edit) -> Path:
    shutil.copytree(src, dst)
    m = json.loads((dst / "manifest.json").read_text())
    edit(m)
    (dst / "manifest.json").write_text(json.dumps(m))
    return dst


def test_preprocessing_writes_the_spec(ds_path):
    m = json.loads((ds_path / "manifest.json").read_text())
    assert m["spec"] == SPEC.to_dict() and manifest_spec(m) == SPEC
    p = m["parameters"]  # the descriptive parameters are the spec's values
    assert (p["dt"], p["history"], p["future"], p["lateral_window"], p["brake_ratio"]) == (
        SPEC.dt,
        SPEC.history_back,
        SPEC.future_steps,
        SPEC.lateral_window_steps,
        SPEC.brake_ratio,
    )
    assert (p["pip_grid"]["n_lon"], p["pip_grid"]["cell_lon"], p["lane_grid"]["cell_lon"]) == (
        SPEC.pip_grid.n_lon,
        SPEC.pip_grid.cell_lon,
        SPEC.lane_grid.cell_lon,
    )


def test_a_dataset_made_with_another_spec_is_refused_at_open(ds_path, tmp_path):
    other = _rewrite_manifest(ds_path, tmp_path / "other", lambda m: m.update(spec=OTHER.to_dict()))
    with pytest.raises(
        DatasetError,
        match=r"made with another protocol spec: future_steps 30 \(here 25\).*"
        r"preprocess the data again",
    ):
        read_manifest(other)
    with pytest.raises(DatasetError, match="another protocol spec"):
        PiPDataset(other, "train")
    assert cli.main(["evaluate", "--data", str(other), "--no-progress"]) == 2


def test_a_dataset_with_a_malformed_spec_is_refused(ds_path, tmp_path):
    bad = _rewrite_manifest(ds_path, tmp_path / "bad", lambda m: m["spec"].update(dt=-1))
    with pytest.raises(DatasetError, match=r"manifest.json: field 'spec'.*'dt' must be a number"):
        read_manifest(bad)


def test_a_dataset_made_before_specs_is_the_default_spec(ds_path, tmp_path):
    old = _rewrite_manifest(ds_path, tmp_path / "old", lambda m: m.pop("spec"))
    assert manifest_spec(read_manifest(old)) == SPEC
    assert len(PiPDataset(old, "train")) == len(PiPDataset(ds_path, "train"))


# ---- checkpoints and weights ----------------------------------------------------------------------------------


def _checkpoint(path, ds_path, spec="default", name="slstm"):
    torch.manual_seed(0)
    model = build_model(name)
    ckpt = {
        "format": FORMAT,
        "version": VERSION,
        "model": name,
        "model_kwargs": {},
        "state_dict": model.state_dict(),
        "manifest_sha256": file_sha256(ds_path / "manifest.json"),
        "dataset": str(ds_path),
        "state": {"epoch": 1, "global_step": 1},
    }
    if spec is not None:
        ckpt["spec"] = (SPEC if spec == "default" else spec).to_dict()
    save_atomic(ckpt, path)
    return path


def test_spec_round_trips_through_the_checkpoint_format(ds_path, tmp_path):
    ck = load_checkpoint(_checkpoint(tmp_path / "a.pt", ds_path))
    assert ck["spec"] == SPEC.to_dict() and spec_of(ck) == SPEC
    assert spec_of(load_checkpoint(_checkpoint(tmp_path / "o.pt", ds_path, OTHER))) == OTHER
    assert spec_of(load_checkpoint(_checkpoint(tmp_path / "n.pt", ds_path, None))) == SPEC  # before specs
    model_from_checkpoint(tmp_path / "n.pt")


def test_training_and_export_carry_the_spec(ds_path, tmp_path):
    from pip_native.pretrained import export_weights
    from pip_native.training import TrainConfig, train

    cfg = TrainConfig(
        data=str(ds_path),
        out=str(tmp_path / "run"),
        model="slstm",
        epochs_mse=1,
        epochs_nll=0,
        max_batches=1,
        val_batches=1,
        progress=False,
    )
    train(cfg)
    ck = load_checkpoint(tmp_path / "run" / "last.pt")
    assert spec_of(ck) == SPEC and ck["spec"] == SPEC.to_dict()
    export_weights(tmp_path / "run" / "best.pt", tmp_path / "w.safetensors")
    w = load_weights(tmp_path / "w.safetensors")
    assert w["spec"] == SPEC.to_dict() and spec_of(w) == SPEC


def test_a_checkpoint_with_another_spec_is_refused(ds_path, tmp_path, capsys):
    path = _checkpoint(tmp_path / "o.pt", ds_path, OTHER)
    with pytest.raises(ValueError, match=r"o.pt was made with another protocol spec: future_steps 30 \(here 25\)"):
        model_from_checkpoint(path)
    with pytest.raises(ValueError, match="another protocol spec"):
        model_from_checkpoint(load_model_file(path))
    assert (
        cli.main(
            [
                "evaluate",
                "--data",
                str(ds_path),
                "--checkpoint",
                str(path),
                "--no-cv",
                "--split",
                "val",
                "--max-batches",
                "1",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "another protocol spec: future_steps 30" in capsys.readouterr().err


def test_a_model_and_a_dataset_of_different_specs_are_refused(ds_path, tmp_path):
    path = _checkpoint(tmp_path / "a.pt", ds_path)
    model_from_checkpoint(path, data_spec=SPEC)
    with pytest.raises(
        ValueError,
        match=r"the dataset D was made with another protocol spec: dt 0.1 \(here 0.2\), "
        r"not the protocol the model",
    ):
        from pip_native.checkpoint import check_spec

        check_spec(load_model_file(path), replace(SPEC, dt=0.1), str(path), "the dataset D")


def test_a_weights_file_with_a_malformed_spec_is_refused(ds_path, tmp_path):
    from pip_native.checkpoint import save_weights

    torch.manual_seed(0)
    sd = build_model("slstm").state_dict()
    meta = {
        "format": "pip_native-weights",
        "version": 2,
        "model": "slstm",
        "model_kwargs": {},
        "dtype": "float32",
        "spec": {**SPEC.to_dict(), "future_steps": 0},
    }
    save_weights(meta, sd, tmp_path / "w.safetensors")
    with pytest.raises(ValueError, match=r"w.safetensors: field 'spec'.*'future_steps' must be a whole number"):
        load_weights(tmp_path / "w.safetensors")


def test_shipped_weights_have_the_default_spec():
    from pip_native import pretrained

    for name in pretrained.available():
        assert spec_of(pretrained.info(name)) == SPEC  # no spec recorded: made before specs, the default


def test_resume_refuses_a_checkpoint_of_another_spec(ds_path, tmp_path):
    from pip_native.training import RunError, TrainConfig, train

    cfg = TrainConfig(
        data=str(ds_path),
        out=str(tmp_path / "run"),
        model="slstm",
        epochs_mse=2,
        epochs_nll=0,
        max_batches=1,
        val_batches=1,
        progress=False,
    )
    train(cfg, stop_after_steps=1)
    last = tmp_path / "run" / "last.pt"
    ck = torch.load(last, weights_only=True)
    ck["spec"] = OTHER.to_dict()
    save_atomic(ck, last)
    with pytest.raises(RunError, match="another protocol spec: future_steps 30"):
        train(cfg, resume=True)


# ---- one min_prob knob, one amp definition --------------------------------------------------------------------


def test_one_mode_probability_knob():
    from pip_native.planning import Planner, RiskOptions
    from pip_native.planning.cost import MIN_MODE_PROB

    cv = build_model("cv")
    assert Planner(cv).min_prob == RiskOptions().min_mode_prob == MIN_MODE_PROB
    # risk options passed directly: their min_mode_prob is the planner's threshold, decoding included
    p = Planner(cv, risk_options=RiskOptions(min_mode_prob=0.05, reactions="trust"))
    assert p.min_prob == p.risk_options.min_mode_prob == 0.05 and p.risk_options.reactions == "trust"
    # min_prob sets the one knob (no max() merge with the options' value)
    p = Planner(cv, risk_options=RiskOptions(min_mode_prob=0.05), min_prob=0.002)
    assert p.min_prob == p.risk_options.min_mode_prob == 0.002
    with pytest.raises(ValueError, match="min_prob"):
        Planner(cv, min_prob=1.0)
    with pytest.raises(TypeError, match="RiskOptions"):
        Planner(cv, risk_options={"min_mode_prob": 0.1})


def test_one_amp_definition(capsys):
    from pip_native.amp import AMP_CHOICES, autocast, check_amp
    from pip_native.planning import Planner
    from pip_native.training import TrainConfig

    assert AMP_CHOICES == ("off", "bf16") and check_amp("bf16") == "bf16"
    for bad in ("fp16", None, 1):
        with pytest.raises(ValueError, match=r"`amp` must be 'off' or 'bf16'"):
            check_amp(bad)
    with autocast("cpu", "bf16"):
        assert torch.is_autocast_enabled("cpu")
    with autocast(torch.device("cpu"), "off"):
        assert not torch.is_autocast_enabled("cpu")
    with pytest.raises(ValueError, match="`amp` must be"):
        Planner(build_model("cv"), amp="fp16")
    with pytest.raises(ValueError, match="`amp` must be"):
        TrainConfig(data="d", out="o", amp="fp16")
    # the CLI's choices are the definition's
    for command in ("train", "plan"):
        with pytest.raises(SystemExit):
            cli.build_parser().parse_args([command, "--data", "d", "--amp", "fp16"])
        assert "choose from 'off', 'bf16'" in capsys.readouterr().err


# ---- no protocol literal outside spec.py ----------------------------------------------------------------------

#: Protocol numbers: the 0.2 s timebase, the grids' cell sizes (8 / 7 / 15 ft), the foot, and the step counts
#: (16 history points, 15 steps back, 25 future steps, 13 lane-grid rows; 25 is also the PiP grid's rows).
PROTOCOL_FLOATS = (0.2, 2.4384, 2.1336, 4.572, 0.3048)
PROTOCOL_INTS = (16, 15, 25, 13)
#: the per-second metric steps as a literal sequence
METRIC_STEPS = ("4", "9", "14", "19", "24")

#: Numbers equal to a protocol value that are not the protocol: (file, number, text on its line), each justified.
ALLOWED = {
    # a 16-bit read size when sniffing a CSV file's encoding, not a step count
    ("pip_native/io/tables.py", "16", "rest = f.read(1 << 16)"),
    # the most figure panels one `plan` command draws, not a step count
    ("pip_native/commands/plan.py", "16", "PANELS_MAX = 16"),
    # convolution channel counts of the models' social pooling (the paper's 64 -> 16 channels), not steps
    ("pip_native/models/cslstm.py", "16", "nn.Conv2d(64, 16, (3, 1))"),
    ("pip_native/models/pip.py", "16", "nn.Conv2d(64, 16, (3, 1))"),
    # bytes per step of the lattice's outputs in an allocation check, not a step count
    ("pip_native/kernels/lattice.py", "16", 'check_allocation("options.steps", steps + 1, 16)'),
    # how many queries ahead the grid kernel prefetches, not a step count
    ("cpp/src/grid.cpp", "16", "kAhead = 16"),
}

#: C++: the floats anywhere; step counts where they enter as a default (``= 25;``, ``= 15,``): the SIMD code's
#: many 16s (lanes of a 512-bit register) are not the protocol. A C++ twin of the spec would be exempt like spec.py.
CPP_FLOAT = re.compile(r"(?<![\w.])(?:0\.2|2\.4384|2\.1336|4\.572|0\.3048)(?![\w.])")
CPP_DEFAULT_INT = re.compile(r"(?<![<>=!])=\s*(16|15|25|13)\s*[;,)]")
EXEMPT = {"pip_native/spec.py", "cpp/include/pip/spec.hpp"}


def _allowed(rel: str, number: str, line: str) -> bool:
    return any((f, v) == (rel, number) and text in line for f, v, text in ALLOWED)


def _python_literals(path: Path, rel: str) -> list:
    out = []
    toks = list(tokenize.generate_tokens(io.StringIO(path.read_text()).readline))
    for i, t in enumerate(toks):
        if t.type != tokenize.NUMBER:
            continue
        text = t.string.replace("_", "")
        try:
            value = int(text, 0) if re.fullmatch(r"0[xob][0-9a-f]+|\d+", text, re.I) else float(text)
        except ValueError:
            continue  # complex literals
        hit = (isinstance(value, int) and value in PROTOCOL_INTS) or (
            isinstance(value, float) and any(value == f for f in PROTOCOL_FLOATS)
        )
        if t.string == METRIC_STEPS[0]:
            seq = [u.string for u in toks[i : i + 9] if u.type == tokenize.NUMBER]
            hit = hit or tuple(seq[:5]) == METRIC_STEPS
        if hit and not _allowed(rel, t.string, t.line):
            out.append(f"{rel}:{t.start[0]}: {t.string}: {t.line.strip()}")
    return out


def _strip_cpp_comments(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", lambda m: "\n" * m.group(0).count("\n"), text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def _cpp_literals(path: Path, rel: str) -> list:
    out = []
    for n, line in enumerate(_strip_cpp_comments(path.read_text()).splitlines(), 1):
        line = re.sub(r'"(?:\\.|[^"\\])*"', '""', line)
        hits = [m.group(0) for m in CPP_FLOAT.finditer(line)] + [m.group(1) for m in CPP_DEFAULT_INT.finditer(line)]
        out += [f"{rel}:{n}: {h}: {line.strip()}" for h in hits if not _allowed(rel, h, line)]
    return out


def protocol_literals(root: Path = ROOT) -> list:
    found = []
    for path in sorted((root / "pip_native").rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel not in EXEMPT:
            found += _python_literals(path, rel)
    for sub in ("cpp/include", "cpp/src"):
        for path in sorted((root / sub).rglob("*")):
            rel = path.relative_to(root).as_posix()
            if path.suffix in (".hpp", ".h", ".cpp", ".cc") and rel not in EXEMPT:
                found += _cpp_literals(path, rel)
    return found


def test_the_literal_scan_finds_literals(tmp_path):
    """The scan itself: code tokens count, docstrings, comments and strings do not; the allowlist is exact."""
    (tmp_path / "pip_native").mkdir()
    (tmp_path / "pip_native" / "m.py").write_text(
        '"""0.2 s, 25 steps (docstring)."""\n'
        "X = 25  # comment 0.2\n"
        'Y = "16 and 0.3048"\n'
        "dt = 0.20\n"
        "steps = (4, 9, 14, 19, 24)\n"
        "ok = 16.5 + 2 + 250\n"
    )
    (tmp_path / "cpp" / "include").mkdir(parents=True)
    (tmp_path / "cpp" / "include" / "a.hpp").write_text(
        "// 0.2 s\n/* 2.4384\n */ double dt = 0.2;\nint lanes[16];\nIndex steps = 25;  // default\n"
        'for (int k = 2; k <= 16; k *= 2) f("0.2");\n'
    )
    got = protocol_literals(tmp_path)
    assert [g.split(": ")[0] + ": " + g.split(": ")[1] for g in got] == [
        "pip_native/m.py:2: 25",
        "pip_native/m.py:4: 0.20",
        "pip_native/m.py:5: 4",
        "cpp/include/a.hpp:3: 0.2",
        "cpp/include/a.hpp:5: 25",
    ]


def test_no_protocol_literal_outside_the_spec():
    found = protocol_literals()
    assert not found, (
        "protocol literals outside pip_native/spec.py (read them from pip_native.spec.SPEC):\n" + "\n".join(found)
    )
