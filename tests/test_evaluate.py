"""Evaluation: metrics on hand-built cases (a model equal to the truth, CV on constant-speed tracks, a two-mode
mixture), pooled against per-agent averaging, the NLL per ft^2, the table layout, JSON, the command line."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal
from test_preprocess import lane_centre, lin, make_tracks
from torch import nn

from pip_native import cli
from pip_native.checkpoint import FORMAT, file_sha256, save_atomic
from pip_native.commands.evaluate import unique_names
from pip_native.data import PiPDataset, preprocess
from pip_native.data.synthetic import highway_tracks
from pip_native.evaluation import (
    SECONDS,
    STEPS,
    TABLES,
    evaluate,
    evaluate_model,
    format_table,
    metrics_from_arrays,
    write_json,
)
from pip_native.models import FT2_OFFSET, Prediction, build_model

LOG_2PI = math.log(2 * math.pi)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


class Oracle(nn.Module):
    """Predicts the truth (mode ``right``) with probability ``p``; the other mode is 3 m off to the side."""

    name = "Oracle"

    def __init__(self, p: float = 1.0):
        super().__init__()
        self.p = p

    def forward(self, batch, modes="all", min_prob=0.0):
        fut = batch.fut
        n = fut.shape[0]
        sig = torch.ones_like(fut)
        good = torch.cat([fut, sig, torch.zeros_like(fut[..., :1])], dim=-1)
        if self.p == 1.0:
            return Prediction(good[:, None], torch.ones(n, 1))
        bad = good.clone()
        bad[..., 0] += 3.0
        prob = torch.tensor([1 - self.p, self.p]).expand(n, 2)
        return Prediction(torch.stack([bad, good], dim=1), prob)


@pytest.fixture(scope="module")
def constant_speed_ds(tmp_path_factory):
    """Eight vehicles, each at its own constant speed in one of three lanes, for 14 s."""
    speeds = [20, 22, 18, 25, 21, 19, 23, 24]
    scene = [
        dict(id=i + 1, lat=lane_centre(1 + i % 3), lane=1 + i % 3, lon=lin(100 + 7 * i, v), t1=14.0)
        for i, v in enumerate(speeds)
    ]
    out = tmp_path_factory.mktemp("cv") / "ds"
    preprocess(make_tracks(scene), out, progress=False)
    return out


# ------------------------------------------------------------------------------------------------ hand-built cases


def test_a_model_equal_to_the_truth_has_zero_rmse(ds_path):
    ds = PiPDataset(ds_path, "val", plan="fitted")
    r = evaluate_model(Oracle(), ds, batch_size=32)
    assert r["targets"] > 0 and r["agents"] > 0
    assert r["rmse"] == [0.0] * 5 and r["agent_rmse"] == [0.0] * 5
    # a unit Gaussian centred on the truth: -log N(0; 0, I) = log(2 pi) at every point
    np.testing.assert_allclose(r["nll"], LOG_2PI, rtol=1e-6)
    np.testing.assert_allclose(r["agent_nll"], LOG_2PI, rtol=1e-6)
    np.testing.assert_allclose(r["nll_ft2"], LOG_2PI + FT2_OFFSET, rtol=1e-6)
    assert len(r["rmse_all_steps"]) == len(r["nll_all_steps"]) == len(r["points"]) == 25


def test_the_most_probable_mode_and_the_mixture(ds_path):
    ds = PiPDataset(ds_path, "val", plan="fitted")
    # the truth is the more probable mode: RMSE 0, NLL of the two-component mixture
    r = evaluate_model(Oracle(p=0.7), ds, batch_size=32)
    assert r["rmse"] == [0.0] * 5
    want = -math.log(0.7 * math.exp(-LOG_2PI) + 0.3 * math.exp(-LOG_2PI - 9.0 / 2))
    np.testing.assert_allclose(r["nll"], want, rtol=1e-6)
    # the wrong mode is the more probable one: RMSE 3 m everywhere
    r = evaluate_model(Oracle(p=0.3), ds, batch_size=32)
    np.testing.assert_allclose(r["rmse"], 3.0, rtol=1e-6)
    np.testing.assert_allclose(r["agent_rmse"], 3.0, rtol=1e-6)


def test_constant_velocity_on_constant_speed_tracks(constant_speed_ds):
    res = evaluate({}, constant_speed_ds, split="all", batch_size=16, progress=False)
    assert list(res) == ["CV"]
    assert res["CV"]["targets"] > 50
    assert max(res["CV"]["rmse"]) < 1e-3 and max(res["CV"]["agent_rmse"]) < 1e-3
    # calibrated on training data whose error is ~0: sigma is floored at 1 mm, and the NLL is finite
    assert all(np.isfinite(res["CV"]["nll"]))


def test_pooled_and_per_agent_averages():
    # agent 7: three targets of squared error 1 and NLL 2; agent 9: one target of squared error 9 and NLL 6,
    # whose last point is missing
    se = np.array([[1.0] * 25] * 3 + [[9.0] * 25])
    nll = np.array([[2.0] * 25] * 3 + [[6.0] * 25])
    mask = np.ones((4, 25), dtype=bool)
    mask[3, 24] = False
    r = metrics_from_arrays(se, nll, mask, np.array([7, 7, 7, 9]))
    assert r["targets"] == 4 and r["agents"] == 2
    np.testing.assert_allclose(r["rmse"][:4], math.sqrt((3 * 1 + 9) / 4))  # pooled over the points
    np.testing.assert_allclose(r["agent_rmse"][:4], math.sqrt((1 + 9) / 2))  # per vehicle, then over them
    np.testing.assert_allclose(r["nll"][:4], (3 * 2 + 6) / 4)
    np.testing.assert_allclose(r["agent_nll"][:4], (2 + 6) / 2)
    # at 5 s agent 9 has no point: both averages are agent 7's
    assert r["rmse"][4] == r["agent_rmse"][4] == 1.0 and r["nll"][4] == r["agent_nll"][4] == 2.0
    assert r["points"][24] == 3 and r["points"][0] == 4
    # masked points weigh nothing whatever their values
    se2 = se.copy()
    se2[3, 24] = 1e9
    assert metrics_from_arrays(se2, nll, mask, np.array([7, 7, 7, 9]))["rmse"] == r["rmse"]


def test_agents_are_vehicles(ds_path):
    ds = PiPDataset(ds_path, "val", plan="fitted")
    r = evaluate_model(Oracle(), ds, batch_size=32)
    rows = np.concatenate(
        [ds.collate([ds[i] for i in range(s, min(s + 32, len(ds)))]).target_row.numpy() for s in range(0, len(ds), 32)]
    )
    a = ds.arrays
    vehicles = set(zip(a["row_road"][rows].tolist(), a["row_vehicle"][rows].tolist()))
    assert r["agents"] == len(vehicles) < r["targets"]


def test_nll_per_square_foot():
    # 2 ln(1 / 0.3048) = 2.3762 (the "2.3766" sometimes quoted is a slip: 2 ln(3.28084) is 2.3762 too)
    assert FT2_OFFSET == pytest.approx(2 * math.log(3.28084), abs=1e-5) and FT2_OFFSET == pytest.approx(
        2.3762, abs=1e-4
    )
    # the density of the same Gaussian with positions in feet, against the per-m^2 value plus the offset
    mu, cov, y = np.array([0.3, -1.0]), np.array([[0.5, 0.2], [0.2, 2.0]]), np.array([0.1, 0.4])
    ft = 1 / 0.3048
    nll_m = -multivariate_normal(mu, cov).logpdf(y)
    nll_ft = -multivariate_normal(mu * ft, cov * ft**2).logpdf(y * ft)
    assert nll_ft == pytest.approx(nll_m + FT2_OFFSET, rel=1e-12)
    r = metrics_from_arrays(np.zeros((2, 25)), np.full((2, 25), nll_m), np.ones((2, 25), bool), np.array([1, 2]))
    np.testing.assert_allclose(r["nll_ft2"], nll_ft, rtol=1e-12)
    np.testing.assert_allclose(r["agent_nll_ft2"], nll_ft, rtol=1e-12)


# ------------------------------------------------------------------------------------------------ table, JSON


def test_table_layout():
    results = {
        "CV": {"rmse": [0.73, 1.78, 3.13, 4.78, 6.68]},
        "PiP": {"rmse": [0.55, 1.18, 1.94, 2.88, 4.04]},
        "A much longer model name": {"rmse": [1, 2, 3, 4, 123456.0]},
    }
    lines = format_table(results, "rmse").splitlines()
    assert lines[0] == "RMSE (m)"
    head = [c.strip() for c in lines[1].split("|")]
    assert head == ["model"] + [f"{s} s" for s in SECONDS]
    assert set(lines[2]) <= {"-", "|"}
    assert [ln.split("|")[0].strip() for ln in lines[3:]] == list(results)
    assert [float(c) for c in lines[3].split("|")[1:]] == results["CV"]["rmse"]
    assert lines[4].split("|")[1].strip() == "0.55"
    assert len({len(ln) for ln in lines[1:]}) == 1  # aligned, even with a wide value
    assert [ln.index("|") for ln in lines[1:]] == [lines[1].index("|")] * (len(lines) - 1)
    assert format_table(results, "rmse", title="x", digits=3).splitlines()[3].endswith("6.680")
    assert STEPS == (4, 9, 14, 19, 24)


def test_write_json(tmp_path):
    res = {"CV": {"rmse": [1.0] * 5}}
    write_json(res, tmp_path / "sub" / "r.json", extra={"split": "test"})
    d = json.loads((tmp_path / "sub" / "r.json").read_text())
    assert d == {"metrics": res, "split": "test"}
    assert not list((tmp_path / "sub").glob(".*"))


def test_unique_names():
    assert unique_names(["PiP", "CS-LSTM"], ["a/best.pt", "b/best.pt"]) == ["PiP", "CS-LSTM"]
    assert unique_names(["PiP", "PiP", "CS-LSTM"], ["/r/a/best.pt", "/r/b/best.pt", "/r/c/best.pt"]) == [
        "PiP (a/best.pt)",
        "PiP (b/best.pt)",
        "CS-LSTM",
    ]
    assert unique_names(["PiP", "PiP"], ["/r/a.pt", "/r/b.pt"]) == ["PiP (a.pt)", "PiP (b.pt)"]
    assert unique_names(["PiP", "PiP"], ["/r/a.pt", "/r/a.pt"]) == ["PiP (a.pt)", "PiP (a.pt #2)"]


# ------------------------------------------------------------------------------------------------ command line


def fake_checkpoint(path, name, ds_path, seed=0):
    torch.manual_seed(seed)
    model = build_model(name)
    save_atomic(
        {
            "format": FORMAT,
            "version": 1,
            "model": name,
            "model_kwargs": {},
            "state_dict": model.state_dict(),
            "manifest_sha256": file_sha256(ds_path / "manifest.json"),
            "dataset": str(ds_path),
            "state": {"epoch": 3, "global_step": 30},
        },
        path,
    )
    return model


def test_cli_end_to_end(ds_path, tmp_path, capsys):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    pip_model = fake_checkpoint(tmp_path / "a" / "best.pt", "pip", ds_path)
    fake_checkpoint(tmp_path / "b" / "best.pt", "pip", ds_path, seed=1)
    fake_checkpoint(tmp_path / "cs.pt", "cslstm", ds_path)
    out = tmp_path / "res.json"
    rc = cli.main(
        [
            "evaluate",
            "--data",
            str(ds_path),
            "--checkpoint",
            str(tmp_path / "a" / "best.pt"),
            str(tmp_path / "b" / "best.pt"),
            str(tmp_path / "cs.pt"),
            "--split",
            "val",
            "--batch-size",
            "32",
            "--max-batches",
            "2",
            "--json",
            str(out),
            "--no-progress",
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0, text
    names = ["CV", "PiP (a/best.pt)", "PiP (b/best.pt)", "CS-LSTM"]
    for title in (
        "RMSE (m)",
        "RMSE per agent (m)",
        "NLL (nats, per m^2)",
        "NLL (nats, per ft^2)",
        "NLL per agent (nats, per m^2)",
        "NLL per agent (nats, per ft^2)",
    ):
        assert title in text
    rows = [
        ln.split("|")[0].strip()
        for ln in text.splitlines()
        if "|" in ln and not ln.startswith("model") and not set(ln) <= {"-", "|"}
    ]
    assert rows == names * len(TABLES)
    d = json.loads(out.read_text())
    assert list(d["metrics"]) == names
    assert d["dataset"] == {
        "path": str(ds_path),
        "manifest_sha256": file_sha256(ds_path / "manifest.json"),
        "split": "val",
        "samples": len(PiPDataset(ds_path, "val")),
    }
    assert d["checkpoints"]["CS-LSTM"]["model"] == "cslstm" and d["checkpoints"]["CS-LSTM"]["same_dataset"]
    assert d["checkpoints"]["PiP (a/best.pt)"]["sha256"] == file_sha256(tmp_path / "a" / "best.pt")
    assert d["cv"] and d["max_batches"] == 2 and d["batch_size"] == 32
    for r in d["metrics"].values():
        assert set(TABLES) <= set(r) and all(len(r[k]) == 5 for k in TABLES)
    # the JSON holds what evaluate_model gives for that checkpoint
    ds = PiPDataset(ds_path, "val", plan="fitted")
    direct = evaluate_model(pip_model, ds, batch_size=32, max_batches=2)
    np.testing.assert_allclose(d["metrics"]["PiP (a/best.pt)"]["rmse"], direct["rmse"], rtol=1e-12)
    # --no-cv, --min-prob
    assert (
        cli.main(
            [
                "evaluate",
                "--data",
                str(ds_path),
                "--checkpoint",
                str(tmp_path / "cs.pt"),
                "--no-cv",
                "--split",
                "val",
                "--max-batches",
                "1",
                "--min-prob",
                "0.05",
                "--no-progress",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "CS-LSTM" in text and "\nCV " not in text


def test_cli_user_errors(ds_path, tmp_path, capsys):
    def err(*args):
        assert cli.main(["evaluate", *map(str, args), "--no-progress"]) == 2
        return capsys.readouterr().err

    assert "no manifest.json" in err("--data", tmp_path)
    assert "nothing to evaluate" in err("--data", ds_path, "--no-cv")
    assert "does not exist" in err("--data", ds_path, "--checkpoint", tmp_path / "none.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert "junk.pt" in err("--data", ds_path, "--checkpoint", tmp_path / "junk.pt")
    assert "no samples in the test split" in err("--data", _empty_test_split(tmp_path))
    with pytest.raises(SystemExit, match="2"):  # a bad number is an argparse error (one line, exit 2)
        cli.main(["evaluate", "--data", str(ds_path), "--min-prob", "1.5"])
    assert "argument --min-prob" in capsys.readouterr().err
    # a dataset without the lane grid that CS-LSTM reads
    lane_less = tmp_path / "pip-only"
    preprocess(highway_tracks(12_000, seed=3), lane_less, grid="pip", progress=False)
    fake_checkpoint(tmp_path / "cs.pt", "cslstm", lane_less)
    assert "--grid lane" in err("--data", lane_less, "--checkpoint", tmp_path / "cs.pt", "--split", "train")


def _empty_test_split(tmp_path):
    out = tmp_path / "small"
    if not out.exists():
        preprocess(highway_tracks(8_000, seed=3), out, progress=False)
    return out


def test_checkpoint_from_another_dataset_is_noted(ds_path, tmp_path, capsys):
    other = tmp_path / "other"
    shutil.copytree(ds_path, other)
    m = json.loads((other / "manifest.json").read_text())
    m["note"] = "changed"
    (other / "manifest.json").write_text(json.dumps(m))
    fake_checkpoint(tmp_path / "s.pt", "slstm", other)
    assert (
        cli.main(
            [
                "evaluate",
                "--data",
                str(ds_path),
                "--checkpoint",
                str(tmp_path / "s.pt"),
                "--no-cv",
                "--split",
                "val",
                "--max-batches",
                "1",
                "--no-progress",
                "--json",
                str(tmp_path / "r.json"),
            ]
        )
        == 0
    )
    assert "trained on another dataset" in capsys.readouterr().out
    assert not json.loads((tmp_path / "r.json").read_text())["checkpoints"]["S-LSTM"]["same_dataset"]


def test_cv_calibrated_from_another_datasets_training_split(ds_path, tmp_path):
    test_only = tmp_path / "test-only"
    preprocess(highway_tracks(25_000, seed=3), test_only, split=(0, 0, 100), progress=False)
    with pytest.warns(UserWarning, match="uncalibrated"):  # no training split: said loudly
        raw = evaluate({}, test_only, split="test", max_batches=3, progress=False)["CV"]
    cal = evaluate({}, test_only, split="test", max_batches=3, progress=False, calibrate_data=ds_path)["CV"]
    assert raw["rmse"] == cal["rmse"]  # the means do not depend on sigma
    assert cal["nll"][-1] < raw["nll"][-1]  # a calibrated sigma fits better
    assert (
        cli.main(
            [
                "evaluate",
                "--data",
                str(test_only),
                "--calibrate-data",
                str(tmp_path),
                "--max-batches",
                "1",
                "--no-progress",
            ]
        )
        == 2
    )


# ------------------------------------------------------------------------------------------------ confidence intervals


def _vehicles(per_vehicle_se, targets_per_vehicle=2):
    """se, nll, mask, agent arrays: vehicle v's targets all have squared error per_vehicle_se[v] at every step."""
    se = np.repeat(np.asarray(per_vehicle_se, float), targets_per_vehicle)[:, None] * np.ones((1, 25))
    agent = np.repeat(np.arange(len(per_vehicle_se)), targets_per_vehicle)
    return se, se / 2, np.ones_like(se, dtype=bool), agent


def test_bootstrap_interval_of_a_known_spread():
    # per-vehicle mean squared errors with a known spread: the per-agent mean over V vehicles has a standard
    # error of sd / sqrt(V); the 95 % percentile interval is about +-1.96 of it around the mean
    rng = np.random.default_rng(5)
    v = rng.normal(10.0, 2.0, 400)
    r = metrics_from_arrays(*_vehicles(v))
    lo, hi = np.array(r["agent_nll_ci"]).T
    mean, se_mean = (v / 2).mean(), (v / 2).std() / math.sqrt(v.size)
    np.testing.assert_allclose((hi - lo) / 2, 1.96 * se_mean, rtol=0.15)
    assert np.all(lo < r["agent_nll"]) and np.all(np.array(r["agent_nll"]) < hi)
    assert np.allclose(r["agent_nll"], mean)
    # every metric has an interval around its value, the NLL per ft^2 shifted with it
    for key in TABLES:
        ci = np.array(r[f"{key}_ci"])
        assert ci.shape == (5, 2) and np.all(ci[:, 0] <= np.array(r[key]) + 1e-12)
        assert np.all(np.array(r[key]) <= ci[:, 1] + 1e-12)
    np.testing.assert_allclose(np.array(r["nll_ft2_ci"]), np.array(r["nll_ci"]) + FT2_OFFSET)
    assert r["ci"] == {"level": 0.95, "resamples": 1000, "seed": 0, "over": "target vehicles"}


def test_bootstrap_is_deterministic_and_resamples_vehicles_not_targets():
    v = np.random.default_rng(1).gamma(2.0, 1.0, 50)
    a, b = metrics_from_arrays(*_vehicles(v)), metrics_from_arrays(*_vehicles(v))
    assert a["rmse_ci"] == b["rmse_ci"] and a["agent_nll_ci"] == b["agent_nll_ci"]
    other = metrics_from_arrays(*_vehicles(v), seed=7)
    assert other["rmse_ci"] != a["rmse_ci"]
    # more targets per vehicle, the same vehicles: the per-agent interval does not narrow (vehicles are the unit)
    many = metrics_from_arrays(*_vehicles(v, targets_per_vehicle=20))
    np.testing.assert_allclose(many["agent_rmse_ci"], a["agent_rmse_ci"], rtol=1e-12)
    # vehicles that all agree: no spread, a zero-width interval
    flat = metrics_from_arrays(*_vehicles(np.full(30, 4.0)))
    np.testing.assert_allclose(np.array(flat["rmse_ci"]), 2.0)
    # a block of resamples is the same whichever block size draws it
    from pip_native.evaluation import bootstrap_weights

    w = bootstrap_weights(9, 20, seed=3)
    np.testing.assert_array_equal(w[5:12], bootstrap_weights(9, 20, seed=3, start=5, stop=12))
    assert np.all(w.sum(1) == 9)


def test_bootstrap_interval_shrinks_with_more_vehicles():
    rng = np.random.default_rng(2)
    widths = []
    for n in (25, 100, 400):
        ci = np.array(metrics_from_arrays(*_vehicles(rng.gamma(2.0, 1.0, n)))["rmse_ci"])
        widths.append((ci[:, 1] - ci[:, 0]).mean())
    assert widths[0] > 1.5 * widths[1] > 1.5 * 1.5 * widths[2]  # about 1 / sqrt(vehicles): 2x per 4x


def test_tables_show_the_interval():
    r = metrics_from_arrays(*_vehicles(np.random.default_rng(3).gamma(2.0, 1.0, 60)))
    lines = format_table({"PiP": r}, "rmse").splitlines()
    cells = [c.strip() for c in lines[3].split("|")[1:]]
    for cell, value, (lo, hi) in zip(cells, r["rmse"], r["rmse_ci"]):
        assert cell == f"{value:.2f} ± {(hi - lo) / 2:.2f}"
    assert len({len(ln) for ln in lines[1:]}) == 1


def test_cli_takes_a_shipped_models_name(ds_path, tmp_path, capsys):
    from pip_native import pretrained

    out = tmp_path / "r.json"
    assert (
        cli.main(
            [
                "evaluate",
                "--data",
                str(ds_path),
                "--checkpoint",
                "pip",
                "--no-cv",
                "--split",
                "val",
                "--max-batches",
                "1",
                "--no-progress",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "\nPiP " in text and " ± " in text
    d = json.loads(out.read_text())
    assert d["checkpoints"]["PiP"]["path"] == str(pretrained.resolve("pip"))
    assert d["checkpoints"]["PiP"]["sha256"] == file_sha256(pretrained.resolve("pip"))
    assert all(len(d["metrics"]["PiP"][f"{k}_ci"]) == 5 for k in TABLES)
    assert cli.main(["evaluate", "--data", str(ds_path), "--checkpoint", "no-such-model", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "neither a file nor the name of shipped weights" in err and "pip-noplan" in err
