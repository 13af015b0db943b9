"""tools/learning_curve.py: the recipe scaled to a budget, the JSON against `pip-native evaluate --json` on the
same checkpoints, skipping finished runs on a rerun, the figure, and clear refusals of bad arguments."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

from pip_native import cli
from pip_native.evaluation import SECONDS, TABLES

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _tool():
    spec = importlib.util.spec_from_file_location("learning_curve", ROOT / "tools" / "learning_curve.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


lc = _tool()

#: tiny runs: batches of 8, one validation batch, the test split's first two batches of 32
FAST = ["--batch-size", "8", "--val-batches", "1", "--eval-batch-size", "32", "--eval-max-batches", "2"]
FAST += ["--threads", "1"]


def args_for(ds_path, tmp_path, budgets=("16", "40"), models=("cslstm",), extra=()):
    return [
        "--train-data",
        str(ds_path),
        "--test",
        f"a={ds_path}",
        f"b={ds_path}",
        "--models",
        *models,
        "--budgets",
        *budgets,
        "--runs",
        str(tmp_path / "runs"),
        "--json",
        str(tmp_path / "curve.json"),
        *FAST,
        *extra,
    ]


@pytest.fixture(scope="module")
def curve(ds_path, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("curve")
    assert lc.main(args_for(ds_path, tmp, extra=["--figure", str(tmp / "curve.png")])) == 0
    return tmp


def test_scaled_recipe_keeps_the_split_and_the_budget():
    # 448 000 samples of 64 on a large training split: the shipped weights' 2 + 5 epochs of 1000 batches
    assert lc.scaled_recipe(448_000, 10**7, 64, 2, 5) == {"epochs_mse": 2, "epochs_nll": 5, "max_batches": 1000}
    for budget in (1, 64, 1000, 16_000, 64_000, 256_000):
        for n_train in (50, 6400, 10**6):
            r = lc.scaled_recipe(budget, n_train, 64, 2, 5)
            steps = (r["epochs_mse"] + r["epochs_nll"]) * r["max_batches"]
            assert steps >= math.ceil(budget / 64)
            assert r["max_batches"] <= math.ceil(n_train / 64)
            assert r["epochs_mse"] >= 1 and r["epochs_nll"] >= 1
            if r["max_batches"] < math.ceil(n_train / 64):  # epochs shorter than the split: within one epoch
                assert steps < math.ceil(budget / 64) + 7
    # a training split of 10 batches and 700 steps: 70 whole passes, 20 of them MSE
    assert lc.scaled_recipe(700 * 64, 640, 64, 2, 5) == {"epochs_mse": 20, "epochs_nll": 50, "max_batches": 10}
    assert lc.scaled_recipe(64, 640, 64, 0, 1) == {"epochs_mse": 0, "epochs_nll": 1, "max_batches": 1}


def test_the_json_holds_what_evaluate_reports(curve, ds_path, tmp_path):
    results = json.loads((curve / "curve.json").read_text())
    assert set(results["test_data"]) == {"a", "b"}
    assert [(r["model"], r["budget"]) for r in results["runs"]] == [("cslstm", 16), ("cslstm", 40)]
    for r in results["runs"]:
        assert r["name"] == "CS-LSTM" and r["checkpoint"] == "best.pt"
        assert r["steps"] == (r["epochs_mse"] + r["epochs_nll"]) * r["max_batches"] >= math.ceil(r["budget"] / 8)
        assert r["samples_seen"] == r["steps"] * 8
        assert (
            r["train_wall_s"] > 0
            and r["samples_per_s"] > 0
            and r["train_samples_per_s"] > r["samples_per_s"]
            and len(r["load_before"]) == 3
        )
        assert [h["phase"] for h in r["val_history"]] == ["mse"] * r["epochs_mse"] + ["nll"] * r["epochs_nll"]
        # the metrics are those `pip-native evaluate --json` writes for that checkpoint on that test split
        out = tmp_path / f"eval-{r['budget']}.json"
        ckpt = str(Path(r["run"]) / "best.pt")
        argv = ["evaluate", "--data", str(ds_path), "--checkpoint", ckpt, "--no-cv", "--json", str(out)]
        assert cli.main(argv + ["--batch-size", "32", "--max-batches", "2", "--no-progress", "--threads", "1"]) == 0
        want = json.loads(out.read_text())["metrics"]["CS-LSTM"]
        for sc in ("a", "b"):
            got = r["metrics"][sc]
            for key in TABLES:
                assert got[key] == want[key] and got[f"{key}_ci"] == want[f"{key}_ci"]
                assert len(got[key]) == len(SECONDS)
            assert (got["targets"], got["agents"]) == (want["targets"], want["agents"])
    # the CV reference: evaluate's CV row, calibrated on the training data
    out = tmp_path / "cv.json"
    argv = ["evaluate", "--data", str(ds_path), "--calibrate-data", str(ds_path), "--json", str(out)]
    assert cli.main(argv + ["--batch-size", "32", "--max-batches", "2", "--no-progress"]) == 0
    want = json.loads(out.read_text())["metrics"]["CV"]
    assert results["cv"][ds_path.name]["a"]["rmse"] == want["rmse"]
    assert results["cv"][ds_path.name]["a"]["nll_ci"] == want["nll_ci"]
    assert (curve / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_rerun_skips_finished_runs_and_adds_new_ones(curve, ds_path, capsys, monkeypatch):
    before = json.loads((curve / "curve.json").read_text())
    trained = []
    real = lc.train
    monkeypatch.setattr(lc, "train", lambda cfg, resume=False: trained.append(cfg.out) or real(cfg, resume))
    assert lc.main(args_for(ds_path, curve, budgets=("16", "40", "24"))) == 0
    after = json.loads((curve / "curve.json").read_text())
    assert trained == [str(curve / "runs" / ds_path.name / "cslstm-24")]
    assert after["runs"][:2] == before["runs"]  # kept as they were, wall times included
    assert after["runs"][2]["budget"] == 24 and set(after["runs"][2]["metrics"]) == {"a", "b"}
    assert capsys.readouterr().err.count("done, skipped") == 2


def test_a_rerun_with_another_recipe_is_refused(curve, ds_path, capsys):
    with pytest.raises(SystemExit):
        lc.main(args_for(ds_path, curve, extra=["--schedule", "warmup-cosine"]))
    assert "with other options (schedule)" in capsys.readouterr().err


def test_a_new_scenario_is_only_evaluated(curve, ds_path, monkeypatch):
    monkeypatch.setattr(lc, "train", lambda *a, **k: pytest.fail("a finished run was trained again"))
    argv = args_for(ds_path, curve, budgets=("16",))
    argv[argv.index("--test") + 2 : argv.index("--test") + 3] = [f"b={ds_path}", f"c={ds_path}"]
    assert lc.main(argv) == 0
    run = json.loads((curve / "curve.json").read_text())["runs"][0]
    assert set(run["metrics"]) == {"a", "b", "c"} and run["metrics"]["c"]["rmse"] == run["metrics"]["a"]["rmse"]


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a[: a.index("--models") + 1] + a[a.index("--budgets") :], "--models: expected at least one"),
        (lambda a: a[: a.index("--budgets") + 1] + ["0"] + a[a.index("--runs") :], "must be a positive number"),
        (lambda a: a[: a.index("--budgets") + 1] + ["-64"] + a[a.index("--runs") :], "must be a positive number"),
        (lambda a: [x if x != "a=" + a[1] else "a=/nonexistent/test" for x in a], "no manifest.json"),
        (lambda a: a[:1] + ["/nonexistent/train"] + a[2:], "--train-data /nonexistent/train is not a dataset"),
        (lambda a: [x if x != "cslstm" else "nosuchmodel" for x in a], "--models nosuchmodel"),
        (lambda a: [x if x != "b=" + a[1] else "a=" + a[1] for x in a], "'a' is given twice"),
    ],
)
def test_bad_arguments_are_refused_clearly(ds_path, tmp_path, capsys, change, message):
    argv = change(args_for(ds_path, tmp_path))
    with pytest.raises(SystemExit) as exc:
        lc.main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "curve.json").exists() and not (tmp_path / "runs").exists()


def test_a_json_of_something_else_is_refused(ds_path, tmp_path, capsys):
    (tmp_path / "curve.json").write_text('{"metrics": {}}')
    with pytest.raises(SystemExit):
        lc.main(args_for(ds_path, tmp_path))
    assert "is not a learning-curve JSON" in capsys.readouterr().err


def test_a_rerun_with_another_evaluation_is_refused(curve, ds_path, capsys):
    argv = args_for(ds_path, curve)
    argv[argv.index("--eval-max-batches") + 1] = "1"
    with pytest.raises(SystemExit):
        lc.main(argv)
    assert "evaluated with other options (eval_max_batches)" in capsys.readouterr().err
