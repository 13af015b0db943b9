"""``--device`` of evaluate, plan and closed-loop (issue 16): the form of the option, its resolution (train's), the
device passed down to where the models run, every tensor of the evaluation and planning paths made on the model's
device, and ``--device cpu`` computing exactly what the default did before the option existed.

Without a GPU the CUDA path is exercised structurally: tensors that the code under test makes without a device
land on the meta device (:func:`factories_default_to_meta`), where they can neither mix with the model's tensors
nor be read back, just as CPU tensors next to CUDA ones."""

from __future__ import annotations

import argparse
import contextlib
import copy
import functools
import json

import numpy as np
import pytest
import torch

from pip_native import cli
from pip_native.commands import hardware
from pip_native.commands import validators as V
from pip_native.data import PiPDataset
from pip_native.errors import UserError
from pip_native.evaluation import evaluate, evaluate_model, metrics_from_arrays
from pip_native.models import build_model, mixture_nll, squared_error
from pip_native.planning import Planner, plan_lattice, predict_candidates, predict_candidates_loop, scene_from_dataset
from pip_native.planning.predict import _tf32_switches, batch_to_device, ieee_float32, model_device, plan_positions

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CUDA = torch.cuda.is_available()
COMMANDS = ("evaluate", "plan", "closed-loop")


@pytest.fixture(scope="module")
def all_ds(ds_path):
    return PiPDataset(ds_path, "all", plan="fitted")


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    return {name: build_model(name).eval() for name in ("pip", "pip-noplan", "cslstm", "cv")}


class _Stop(Exception):
    pass


def _busy_scene(ds, at_least=4):
    counts = np.diff(ds.arrays["target_offsets"])[ds.indices]
    return scene_from_dataset(ds, int(np.flatnonzero(counts >= at_least)[0]))


# -------------------------------------------------------------------------------------- the option, resolved


@pytest.mark.parametrize("text", ["auto", "cpu", "cuda", "cuda:0", "cuda:12", " cpu "])
def test_device_option_takes_train_s_forms(text):
    assert V.device(text) == text.strip()


@pytest.mark.parametrize("text", ["gpu", "", " ", "cuda:", "cuda:-1", "cuda:x", "cuda:0:1", "CPU", "mps", "meta"])
def test_device_option_refuses_other_forms(text):
    with pytest.raises(argparse.ArgumentTypeError, match=r"auto \(CUDA when available\), cpu, cuda or cuda:N"):
        V.device(text)


@pytest.mark.parametrize("cmd", COMMANDS)
def test_every_device_option_has_train_s_help(cmd):
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[cmd]
    action = next(a for a in sub._actions if "--device" in a.option_strings)
    assert action.type is V.device and action.default == "auto" and V.DEVICE_HELP in action.help


def test_resolution_is_train_s():
    assert hardware.resolve_device("auto") == torch.device("cuda" if CUDA else "cpu")
    assert hardware.resolve_device("cpu") == torch.device("cpu")
    if not CUDA:
        for name in ("cuda", "cuda:0"):
            with pytest.raises(UserError, match=rf"^--device {name}: .*CUDA is not available"):
                hardware.resolve_device(name)
    else:
        n = torch.cuda.device_count()
        assert hardware.resolve_device("cuda:0") == torch.device("cuda", 0)
        with pytest.raises(UserError, match=rf"^--device cuda:{n}: .*only {n} CUDA device"):
            hardware.resolve_device(f"cuda:{n}")


@pytest.mark.skipif(CUDA, reason="the message of a machine without CUDA")
@pytest.mark.parametrize("cmd", COMMANDS)
def test_cuda_without_cuda_is_one_line_before_any_work(cmd, ds_path, tmp_path, capsys):
    out = tmp_path / "out"
    argv = {
        "evaluate": ["evaluate", "--data", ds_path, "--json", out / "r.json", "--no-progress"],
        "plan": ["plan", "--data", ds_path, "--model", "cv", "--out", out],
        "closed-loop": ["closed-loop", "--models", "cv", "--episodes", "1", "--out", out, "--no-progress"],
    }[cmd]
    assert cli.main([str(a) for a in argv] + ["--device", "cuda"]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"pip-native {cmd}: error: --device cuda: "), lines
    assert "CUDA is not available" in lines[0]
    assert not out.exists()


# ------------------------------------------------------------------------- the transfers and the device chosen


class _RecordingBatch:
    """What batch_to_device does to a batch: pin_memory() and to(device, non_blocking)."""

    def __init__(self, log):
        self.log = log

    def pin_memory(self):
        self.log.append("pin")
        return self

    def to(self, device, non_blocking=False):
        self.log.append(("to", torch.device(device), non_blocking))
        return self


def test_batches_are_pinned_and_copied_without_blocking_on_cuda_only():
    log = []
    batch_to_device(_RecordingBatch(log), torch.device("cuda", 1))
    assert log == ["pin", ("to", torch.device("cuda", 1), True)]
    log.clear()
    batch_to_device(_RecordingBatch(log), torch.device("cpu"))
    assert log == [("to", torch.device("cpu"), False)]


def test_model_device_is_where_the_weights_are(models):
    assert model_device(models["pip"]) == torch.device("cpu")
    assert model_device(models["cv"]) == torch.device("cpu")  # buffers only
    assert model_device(torch.nn.Identity()) == torch.device("cpu")  # neither
    assert model_device(build_model("cslstm").to("meta")) == torch.device("meta")


def test_full_float32_on_cuda_only_and_torch_s_settings_restored():
    """TF32 (cuDNN's default for convolutions and LSTMs on recent GPUs) is off while a CUDA model runs, whatever
    torch's settings; they are set back afterwards, after an error too. On the CPU nothing is touched."""
    switches = _tf32_switches()
    before = [getattr(obj, name) for obj, name, _ in switches]
    with ieee_float32("cpu"):
        assert [getattr(obj, name) for obj, name, _ in switches] == before
    with pytest.raises(_Stop), ieee_float32(torch.device("cuda", 0)):
        assert [getattr(obj, name) for obj, name, _ in switches] == [value for _, _, value in switches]
        raise _Stop
    assert [getattr(obj, name) for obj, name, _ in switches] == before


def test_evaluation_and_prediction_run_in_full_float32_on_the_model_s_device(all_ds, models, monkeypatch):
    import pip_native.evaluation as E
    import pip_native.planning.predict as PP

    seen = []

    def spy(device):
        seen.append(torch.device(device))
        return ieee_float32(device)

    monkeypatch.setattr(E, "ieee_float32", spy)
    monkeypatch.setattr(PP, "ieee_float32", spy)
    evaluate_model(models["cslstm"], all_ds, 16, 2, device="cpu")
    scene = _busy_scene(all_ds)
    plans = np.repeat(scene.target_position[:1, None], 25, axis=1)[[0, 0]]  # (2, 25, 2): two candidates
    predict_candidates(models["pip"], scene, plans)
    predict_candidates_loop(models["pip"], scene, plans)
    assert seen == [torch.device("cpu")] * 4


def test_the_resolved_device_reaches_every_model(ds_path, monkeypatch, tmp_path):
    """evaluate(): every evaluate_model call, the CV baseline's too, gets the device; the commands pass the
    resolved device (here meta, which only a resolution can give) to evaluate() and to the planner's model."""
    import pip_native.evaluation as E
    import pip_native.planning as P

    seen = []
    real = E.evaluate_model
    monkeypatch.setattr(E, "evaluate_model", lambda *a, **k: seen.append(k.get("device")) or real(*a, **k))
    evaluate({"CS-LSTM": build_model("cslstm").eval()}, ds_path, "val", 16, 1, progress=False, device="cpu")
    assert seen == ["cpu", "cpu"]

    monkeypatch.setattr(hardware, "resolve_device", lambda name, option="--device": torch.device("meta"))
    got = {}

    def spy_evaluate(models, data, **kw):
        got["evaluate"] = kw["device"]
        raise _Stop

    def spy_planner(model, **kw):
        got["plan"] = model_device(model)
        raise _Stop

    monkeypatch.setattr(E, "evaluate", spy_evaluate)
    monkeypatch.setattr(P, "Planner", spy_planner)
    with pytest.raises(_Stop):
        cli.main(["evaluate", "--data", str(ds_path), "--checkpoint", "cslstm", "--no-progress"])
    with pytest.raises(_Stop):
        cli.main(["plan", "--data", str(ds_path), "--split", "all", "--model", "cslstm", "--out", str(tmp_path)])
    assert got == {"evaluate": torch.device("meta"), "plan": torch.device("meta")}


class _Probe(torch.nn.Module):
    """Records the devices of its weight and of every tensor of the batch it is given, then stops."""

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.seen = []

    def forward(self, batch, modes="all"):
        self.seen.append({self.w.device, *(t.device for t in batch.tensors().values())})
        raise _Stop


def test_evaluate_model_runs_the_model_and_its_batches_on_the_device(all_ds):
    probe = _Probe()
    with pytest.raises(_Stop):
        evaluate_model(probe, all_ds, 8, 1, device="meta")
    assert probe.seen == [{torch.device("meta")}]
    with pytest.raises(_Stop):
        evaluate_model(probe, all_ds, 8, 1)  # default: where the weights are (now meta)
    assert probe.seen[-1] == {torch.device("meta")}


# --------------------------------------------------------------- every tensor on the model's device (structural)


@contextlib.contextmanager
def factories_default_to_meta(*models):
    """While active, a tensor that the code under test makes without naming a device (``torch.zeros(n)``,
    ``torch.as_tensor(array)``) lands on the meta device, which holds no data: it then fails to mix with the
    model's (CPU) tensors and to be read back, as a CPU tensor would next to CUDA ones. The models' own methods
    run with the CPU as the default (their internals are the models' tests' business)."""

    def on_cpu(f):
        @functools.wraps(f)
        def run(*a, **k):
            with torch.device("cpu"):
                return f(*a, **k)

        return run

    names = ("forward", "encode", "predict")
    for m in models:
        for name in names:
            setattr(m, name, on_cpu(getattr(m, name)))
    try:
        with torch.device("meta"):
            yield
    finally:
        for m in models:
            for name in names:
                delattr(m, name)


def test_the_meta_default_catches_a_tensor_made_without_the_device(models):
    """The check can fail: a tensor made on the default device next to the model's is refused."""
    w = next(models["pip"].parameters())
    with factories_default_to_meta(models["pip"]), pytest.raises((RuntimeError, NotImplementedError)):
        (torch.as_tensor(np.zeros(w.shape, np.float32)) + w).cpu()
    with factories_default_to_meta(models["pip"]):
        (torch.as_tensor(np.zeros(w.shape, np.float32), device=w.device) + w).cpu()  # named: fine


def test_evaluation_makes_every_tensor_on_the_model_s_device(ds_path, all_ds, models):
    small = {"PiP": models["pip"], "CS-LSTM": models["cslstm"], "CV": models["cv"]}
    kw = dict(split="val", batch_size=16, max_batches=2, progress=False, cv=False)  # the CV baseline is in small:
    want = evaluate(small, ds_path, **kw)  # evaluate() builds its own on the CPU, outside the check
    with factories_default_to_meta(*small.values()):
        got = evaluate(small, ds_path, device="cpu", **kw)
        again = evaluate_model(models["pip"], all_ds, 16, 1, min_prob=0.1)
    assert got == want
    assert again == evaluate_model(models["pip"], all_ds, 16, 1, min_prob=0.1)


@pytest.mark.parametrize("name", ["pip", "pip-noplan", "cv"])
def test_planning_makes_every_tensor_on_the_model_s_device(all_ds, models, name):
    model = models[name]
    scene = _busy_scene(all_ds)
    lattice = plan_lattice(scene.ego_state, scene.lanes, scene.current_lane, scene.road_bounds)
    plans = plan_positions(lattice)[::24]  # a few candidates: the path, not the numbers, is under test
    want = predict_candidates(model, scene, plans, min_prob=0.05)
    want_loop = predict_candidates_loop(model, scene, plans[:2])
    want_plan = Planner(model).plan(scene, lattice=lattice) if name == "cv" else None
    with factories_default_to_meta(model):
        got = predict_candidates(model, scene, plans, min_prob=0.05)
        got_loop = predict_candidates_loop(model, scene, plans[:2])
        got_plan = Planner(model).plan(scene, lattice=lattice) if name == "cv" else None
    for a, b in ((got, want), (got_loop, want_loop)):
        np.testing.assert_array_equal(a.traj, b.traj)
        np.testing.assert_array_equal(a.mode_prob, b.mode_prob)
    if name == "cv":
        assert got_plan.choice == want_plan.choice
        np.testing.assert_array_equal(got_plan.scores.cost, want_plan.scores.cost)


# -------------------------------------------------------------------------- --device cpu: the numbers of before


def _per_batch_metrics(model, ds, batch_size, max_batches):
    """The reduction as evaluate_model did it before --device: each batch's errors to float64 at once."""
    rows = ds.arrays["row_road"], ds.arrays["row_vehicle"]
    se, nll, mask, agent = [], [], [], []
    with torch.no_grad():
        for start in list(range(0, len(ds), batch_size))[:max_batches]:
            batch = ds.collate([ds[i] for i in range(start, min(start + batch_size, len(ds)))])
            pred = model(batch, modes="all")
            se.append(squared_error(pred, batch.fut).double().numpy())
            nll.append(mixture_nll(pred, batch.fut).double().numpy())
            mask.append(batch.fut_mask.numpy())
            tr = batch.target_row.numpy()
            agent.append(rows[0][tr].astype(np.int64) * (1 << 40) + rows[1][tr].astype(np.int64))
    return metrics_from_arrays(*(np.concatenate(a) for a in (se, nll, mask, agent)))


def test_gathering_once_gives_the_per_batch_numbers(all_ds, models):
    for name in ("pip", "cslstm"):
        want = _per_batch_metrics(models[name], all_ds, 32, 3)
        assert evaluate_model(models[name], all_ds, 32, 3, device="cpu") == want
        assert evaluate_model(models[name], all_ds, 32, 3) == want


def test_evaluate_command_device_cpu_equals_the_default(ds_path, tmp_path, capsys):
    runs = {}
    for device in (None, "cpu"):
        out = tmp_path / f"{device}.json"
        argv = ["evaluate", "--data", str(ds_path), "--checkpoint", "cslstm", "--split", "val", "--batch-size", "32"]
        argv += ["--max-batches", "2", "--json", str(out), "--no-progress"] + (["--device", device] if device else [])
        assert cli.main(argv) == 0
        runs[device] = json.loads(out.read_text())
        assert f"plan: 1 Hz quintic fit, on {runs[device]['device']}" in capsys.readouterr().out
    assert runs["cpu"]["device"] == "cpu" and runs[None]["device"] == ("cuda" if CUDA else "cpu")
    if not CUDA:  # auto is the CPU here: the same numbers, exactly
        assert runs[None]["metrics"] == runs["cpu"]["metrics"]
    else:  # the same up to float32 rounding
        for name, m in runs["cpu"]["metrics"].items():
            np.testing.assert_allclose(runs[None]["metrics"][name]["rmse"], m["rmse"], rtol=1e-4)


def test_plan_command_device_cpu_equals_the_default(ds_path, tmp_path):
    docs = {}
    for extra in ([], ["--device", "cpu"]):
        out = tmp_path / f"p{len(extra)}"
        argv = ["plan", "--data", str(ds_path), "--split", "all", "--find", "busy", "--model", "cv"]
        assert cli.main(argv + ["--out", str(out), *extra]) == 0
        (doc,) = [json.loads(p.read_text()) for p in out.glob("plan_*.json")]
        doc.pop("timings_ms")
        doc.pop("cycle")  # wall times of the timed cycles
        docs[len(extra)] = doc
    assert docs[2].pop("device") == "cpu" and docs[0].pop("device") == ("cuda" if CUDA else "cpu")
    assert docs[0] == docs[2]


@pytest.mark.skipif(not CUDA, reason="the GPU's numbers need a GPU; the path's structure is checked on the CPU above")
def test_cuda_computes_the_cpu_s_numbers(all_ds):
    """The same metrics and candidate predictions on CUDA as on the CPU, up to float32 rounding."""
    torch.manual_seed(0)
    scene = _busy_scene(all_ds)
    lattice = plan_lattice(scene.ego_state, scene.lanes, scene.current_lane, scene.road_bounds)
    plans = plan_positions(lattice)[::8]
    for name in ("pip", "cslstm"):
        on_cpu = build_model(name).eval()
        on_gpu = copy.deepcopy(on_cpu).to("cuda")
        a = evaluate_model(on_cpu, all_ds, 32, 3, device="cpu")
        b = evaluate_model(on_gpu, all_ds, 32, 3, device="cuda")
        for key in ("rmse", "nll", "agent_rmse", "agent_nll", "rmse_all_steps"):
            np.testing.assert_allclose(b[key], a[key], rtol=1e-4, atol=1e-4, err_msg=f"{name} {key}")
        p, q = predict_candidates(on_cpu, scene, plans), predict_candidates(on_gpu, scene, plans)
        np.testing.assert_allclose(q.traj, p.traj, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(q.mode_prob, p.mode_prob, rtol=1e-4, atol=1e-5)
