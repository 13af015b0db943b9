"""The kernel benchmark runs (small inputs) and reports every kernel; each benchmark asserts internally that the
C++ kernel, the fast NumPy formulation and the library peers agree, so this also checks them on fresh data."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KERNELS = {
    "resample_tracks",
    "sample_index",
    "maneuver_labels",
    "grid_pip",
    "grid_lane",
    "quintic_fit",
    "collision",
    "collision_probability",
    "lattice",
}


def test_kernel_benchmark_quick(tmp_path):
    out = tmp_path / "kernels.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_kernels.py"), "--quick", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(out.read_text())
    assert report["quick"] is True and report["machine"]["cores"] >= 1
    assert set(report["kernels"]) == KERNELS
    for name, rec in report["kernels"].items():
        assert rec["items"] > 0 and rec["cpp_s"] > 0 and rec["numpy_s"] > 0, name
        assert rec["speedup"] == rec["numpy_s"] / rec["cpp_s"]


def test_benchmark_rejects_unknown_area():
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_kernels.py"), "--only", "gird"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "unknown area" in proc.stderr


def test_model_benchmark_quick(tmp_path):
    # every model, evaluation and training step, the fast and the dense paths, on a tiny batch
    out = tmp_path / "model.json"
    models = ["pip", "pip-noplan", "pip-nofusion", "cslstm"]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_model.py"), "--quick", "--dense", "--models", *models]
        + ["--json", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(out.read_text())
    assert report["quick"] is True and report["device"] == "cpu" and report["machine"]["threads"] == 1
    assert report["batch"]["targets"] > report["batch"]["samples"] > 0 and report["batch"]["neighbours"] > 0
    assert set(report["models"]) == set(models)
    for name, rec in report["models"].items():
        for part in ("eval", "train_step"):
            assert set(rec[part]) == {"pip_native", "pip_native_dense"}, name
            for run in rec[part].values():
                assert 0 < run["ms_min"] <= run["ms_median"] <= run["ms_p95"], name
                assert run["targets_per_s"] > run["samples_per_s"] > 0, name


def test_model_benchmark_needs_an_official_checkout(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_model.py"), "--quick", "--official", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "no model.py" in proc.stderr
