"""Training and inference throughput of every trainable model, in ego samples per second.

For each model (pip, pip-noplan, pip-nofusion, cslstm, slstm):

- training: forward (teacher forcing) + masked MSE + backward + gradient clipping + Adam step, batch 64 samples,
  the plan being the ego's true future, with the loader included (batches collated inside the timed loop, in a
  training epoch's random order) and on batches collated beforehand (the model alone);
- inference: the six-maneuver forward of evaluation (no grad, eval mode), on the 1 Hz fitted plan, loader
  included and model alone;
- fp32 and bf16 autocast, reported separately; on CUDA too when a GPU is present (--cuda auto).

The loader alone (collate of the same batches, truth and fitted plans) is timed as well, and the targets and
neighbours per batch are reported, because samples/s depends on them (a sample's cost is its targets').
torch runs with the threads the machine gives (torch.get_num_threads(), reported) unless --threads is given.
The load average is recorded before and after each measurement: this is a shared machine.

    python benchmarks/bench_train.py --json bench_train.json
    python benchmarks/bench_train.py --data /tmp/x/ds --models pip cslstm --batches 10 --repeat 2
    python benchmarks/bench_train.py --dense ...     # the models' plain dense paths, for comparison

Without --data the dataset is made first: a 4-minute SUMO merge scenario (seed 1) when SUMO is installed, else
the synthetic highway of pip_native.data.synthetic.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from pip_native.amp import AMP_CHOICES, autocast
from pip_native.data import PiPDataset, preprocess
from pip_native.models import build_model, count_parameters
from pip_native.training import epoch_batches, train_step

MODELS = ("pip", "pip-noplan", "pip-nofusion", "cslstm", "slstm")


def load_average() -> list:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_flags() -> list:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    have = set(line.split(":", 1)[1].split())
                    return sorted(have & {"avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "avx512_fp16"})
    except OSError:
        pass
    return []


def make_dataset(where: Path) -> tuple:
    """A 4-minute SUMO merge run (seed 1), preprocessed; the synthetic highway when SUMO is missing."""
    ds = where / "ds"
    try:
        sim = where / "sim"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip_native",
                "simulate",
                "--scenario",
                "merge",
                "--minutes",
                "4",
                "--seed",
                "1",
                "--out",
                str(sim),
                "--no-progress",
            ],
            check=True,
            capture_output=True,
            cwd=where,
        )
        txt = sorted(sim.glob("*.txt"))
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip_native",
                "preprocess",
                "--source",
                "ngsim",
                *map(str, txt),
                "--out",
                str(ds),
                "--no-progress",
            ],
            check=True,
            capture_output=True,
            cwd=where,
        )
        return ds, "SUMO merge scenario, 4 simulated minutes, seed 1"
    except (subprocess.CalledProcessError, FileNotFoundError):
        from pip_native.data.synthetic import highway_tracks

        preprocess(highway_tracks(300_000, seed=1), ds, progress=False)
        return ds, "synthetic highway (pip_native.data.synthetic), 300,000 rows, seed 1"


class Batches:
    """The batches of a training epoch's order (fixed), collated on demand or beforehand."""

    def __init__(self, ds: PiPDataset, batch_size: int, count: int, device: torch.device):
        self.ds, self.device = ds, device
        self.index = [b.tolist() for b in epoch_batches(len(ds), batch_size, seed=0, epoch=0)[:count]]
        self.ready = [self._to(ds.collate(i)) for i in self.index]

    def _to(self, batch):
        return batch.to(self.device, non_blocking=True)

    def loaded(self):
        for i in self.index:
            yield self._to(self.ds.collate(i))

    def stats(self) -> dict:
        n = len(self.ready)
        mean = lambda key: sum(int(getattr(b, key).shape[0]) for b in self.ready) / n  # noqa: E731
        out = {"batches": n, "samples_per_batch": mean("sample_row"), "targets_per_batch": mean("target_row")}
        if self.ready[0].has_pip:
            out["pip_neighbours_per_batch"] = mean("nbr_target")
        if self.ready[0].has_lane:
            out["lane_neighbours_per_batch"] = mean("lane_nbr_target")
        return out


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(run, samples: int, repeat: int, device) -> dict:
    """Best and median wall-clock rate of ``repeat`` runs, and the rate per second of this process's CPU time
    (with one thread, the rate the machine would give without other load on its cores)."""
    rates, cpu_rates, loads = [], [], [load_average()]
    for _ in range(repeat):
        sync(device)
        t0, c0 = time.perf_counter(), time.process_time()
        run()
        sync(device)
        rates.append(samples / (time.perf_counter() - t0))
        cpu_rates.append(samples / max(time.process_time() - c0, 1e-9))
    loads.append(load_average())
    return {
        "samples_per_s": max(rates),
        "median_samples_per_s": statistics.median(rates),
        "samples_per_cpu_s": max(cpu_rates),
        "runs": [round(r, 1) for r in rates],
        "load_before_after": loads,
    }


def bench_model(name: str, train_b: Batches, infer_b: Batches, amp: str, device, warmup: int, repeat: int) -> dict:
    torch.manual_seed(0)
    model = build_model(name).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    n_train = sum(len(i) for i in train_b.index)
    n_infer = sum(len(i) for i in infer_b.index)

    def train_on(batches):
        model.train()
        for b in batches:
            train_step(model, model, opt, b, "mse", 10.0, amp, device)

    @torch.no_grad()
    def infer_on(batches):
        model.eval()
        for b in batches:
            with autocast(device, amp):
                pred = model(b, modes="all")
            pred.traj.float().sum().item()

    # untimed passes first: oneDNN builds its kernels for each new shape (every batch has its own number of
    # targets), which a long run amortises
    for _ in range(warmup):
        train_on(train_b.ready)
        infer_on(infer_b.ready)
    return {
        "parameters": count_parameters(model),
        "train_with_loader": timed(lambda: train_on(train_b.loaded()), n_train, repeat, device),
        "train_model_only": timed(lambda: train_on(train_b.ready), n_train, repeat, device),
        "infer_with_loader": timed(lambda: infer_on(infer_b.loaded()), n_infer, repeat, device),
        "infer_model_only": timed(lambda: infer_on(infer_b.ready), n_infer, repeat, device),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, help="dataset directory (default: made in a temporary folder)")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    ap.add_argument("--batch-size", type=int, default=64, help="training batch, samples (default: 64)")
    ap.add_argument("--infer-batch-size", type=int, default=64, help="inference batch, samples (default: 64)")
    ap.add_argument("--batches", type=int, default=12, help="timed batches per measurement (default: 12)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed passes over the batches first (default: 1)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions; the best and the median are reported")
    ap.add_argument("--threads", type=int, help="torch threads (default: what the machine gives)")
    ap.add_argument("--amp", nargs="+", default=list(AMP_CHOICES), choices=AMP_CHOICES)
    ap.add_argument(
        "--dense",
        action="store_true",
        help="time the models' plain dense paths (pip_native.models.common.dense_reference), i.e. "
        "without the fast paths: the figures before them",
    )
    ap.add_argument(
        "--cuda",
        choices=("auto", "off", "only"),
        default="auto",
        help="auto: also on CUDA when available; only: CUDA alone; off: CPU alone",
    )
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.dense:
        from pip_native.models.common import dense_reference

        with dense_reference():
            return _main(args)
    return _main(args)


def _main(args) -> int:

    tmp = None
    if args.data is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench_train-")
        t0 = time.perf_counter()
        data, source = make_dataset(Path(tmp.name))
        print(f"dataset: {source} ({time.perf_counter() - t0:.1f} s)", flush=True)
    else:
        data, source = args.data, str(args.data)
    train_ds = PiPDataset(data, "train", plan="truth")
    infer_ds = PiPDataset(data, "train", plan="fitted")

    devices = []
    if args.cuda != "only":
        devices.append(torch.device("cpu"))
    if args.cuda != "off" and torch.cuda.is_available():
        devices.append(torch.device("cuda"))
    result = {
        "machine": {
            "cpu": cpu_name(),
            "cores": os.cpu_count(),
            "cpu_flags": cpu_flags(),
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "python": platform.python_version(),
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        },
        "dataset": {"source": source, "train_samples": len(train_ds)},
        "settings": {k: v for k, v in vars(args).items() if k not in ("json", "data")},
        "load_average_start": load_average(),
        "loader": {},
        "models": {},
    }
    count = args.batches
    for device in devices:
        tb = Batches(train_ds, args.batch_size, count, device)
        ib = Batches(infer_ds, args.infer_batch_size, count, device)
        result["dataset"][f"train_batches_{device.type}"] = tb.stats()
        result["dataset"][f"infer_batches_{device.type}"] = ib.stats()
        if device.type == "cpu":
            for label, b in (("truth_plan", tb), ("fitted_plan", ib)):
                n = sum(len(i) for i in b.index)
                result["loader"][label] = timed(lambda: [None for _ in b.loaded()], n, args.repeat, device)
                print(f"loader ({label}): {result['loader'][label]['samples_per_s']:.0f} samples/s", flush=True)
        for name in args.models:
            for amp in args.amp:
                key = f"{name}/{device.type}/{'fp32' if amp == 'off' else 'bf16'}"
                try:
                    r = bench_model(name, tb, ib, amp, device, args.warmup, args.repeat)
                except RuntimeError as exc:  # e.g. bf16 unsupported on this device
                    r = {"error": str(exc).splitlines()[0]}
                result["models"][key] = r
                if "error" in r:
                    print(f"{key}: {r['error']}", flush=True)
                    continue
                print(
                    f"{key:24s} train {r['train_with_loader']['samples_per_s']:7.0f} "
                    f"(model only {r['train_model_only']['samples_per_s']:7.0f})  infer "
                    f"{r['infer_with_loader']['samples_per_s']:7.0f} "
                    f"(model only {r['infer_model_only']['samples_per_s']:7.0f}) samples/s   load "
                    f"{r['train_with_loader']['load_before_after'][0]}",
                    flush=True,
                )
    result["load_average_end"] = load_average()
    s = result["dataset"].get("train_batches_cpu") or result["dataset"].get("train_batches_cuda")
    print(
        f"per training batch: {s['samples_per_batch']:.0f} samples, {s['targets_per_batch']:.1f} targets, "
        f"{s.get('pip_neighbours_per_batch', 0):.1f} PiP neighbours, "
        f"{s.get('lane_neighbours_per_batch', 0):.1f} lane neighbours; torch threads "
        f"{result['machine']['torch_threads']}; load average {result['load_average_start']} -> "
        f"{result['load_average_end']}"
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
