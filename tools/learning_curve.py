"""Learning curve: test RMSE and NLL at 1-5 s against training samples seen, per model and test scenario.

    python tools/learning_curve.py --train-data /work/curve/data/train \
        --test merge=/work/curve/data/test_merge lanedrop=/work/curve/data/test_lanedrop ... \
        --models pip cslstm --budgets 16000 64000 256000 --runs /work/curve/runs \
        --json docs/learning_curve.json --figure docs/learning_curve.png --threads 1

For every (model, budget) one independent run is trained on --train-data (pip_native.training.train, seed
--seed) with the shipped weights' recipe scaled to the budget: the budget in samples is rounded up to whole
batches of --batch-size, and those steps are cut into --epochs-mse epochs of masked MSE followed by --epochs-nll
epochs of NLL (default 2 + 5, the split of the shipped weights: 2 MSE + 5 NLL epochs of 1000 batches of 64, so
that a budget of 448 000 samples is exactly their recipe), each epoch of ceil(steps / (2 + 5)) batches; where the
training split has fewer batches than that, the epochs are whole passes over it and there are more of them, in
the same MSE : NLL proportion. The learning rate is the protocol's constant Adam rate unless --schedule says
otherwise (passed through to train, like --lr and --warmup-steps). Each epoch ends with a validation on (the
first --val-batches batches of) the validation split, which picks best.pt (the lowest validation NLL of the NLL
epochs); --checkpoint best (default) evaluates best.pt, --checkpoint last the final weights.

Each run's checkpoint is then evaluated (pip_native.evaluation.evaluate: the 1 Hz fitted plan, bootstrap CIs
over the target vehicles) on the test split of every --test dataset (e.g. test-only datasets of unseen seeds,
``pip-native preprocess --split 0/0/100``), and so is the constant-velocity baseline calibrated on the training
split of --train-data (the horizontal reference of the figure). --json gets, per run, the metrics at 1-5 s with
their CIs per scenario (the keys ``pip-native evaluate --json`` writes, less the per-step arrays), the
recipe, the training wall time (validations included), samples/s over it (samples_per_s) and of the training
steps alone (train_samples_per_s, the median of log.csv's rows, a row every 20 steps or every epoch if shorter)
and the machine's load average (before and after); it is rewritten atomically after every run. --figure draws RMSE and NLL at 5 s against samples seen (log x): one column of
panels per scenario, one line per model (and training set), CV dashed; RMSE on a log scale too.

Resumable: a (training set, model, budget) already in --json with every scenario is skipped (its results are
kept); one missing scenarios is only evaluated on those; an interrupted training resumes from its last.pt under
--runs. Several training sets (e.g. a data-diversity point) go into one JSON by running the script again with
another --train-data: runs are keyed by --label (default: the training directory's name).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

from pip_native import __version__, _atomic
from pip_native.checkpoint import file_sha256, load_model_file, model_from_checkpoint
from pip_native.commands import validators as V
from pip_native.commands.train import LR_MAX
from pip_native.data import PiPDataset
from pip_native.data.format import manifest_spec
from pip_native.evaluation import SECONDS, TABLES, evaluate
from pip_native.models import build_model
from pip_native.training import SCHEDULES, TrainConfig, steps_per_epoch, train

#: a log.csv row every this many steps (or every epoch, where shorter)
LOG_EVERY = 20
#: JSON layout version
VERSION = 1
#: the metric keys kept per scenario: those of ``pip-native evaluate --json`` at 1-5 s (and their CIs)
KEYS = ("targets", "agents") + TABLES + tuple(f"{k}_ci" for k in TABLES)
#: recipe options that must be the same when a JSON is resumed (a finished run is kept only under them)
RECIPE = ("batch_size", "epochs_mse", "epochs_nll", "lr", "schedule", "warmup_steps", "seed", "val_batches")
#: evaluation options that must be the same when a JSON is resumed (they change the metrics, CV's too)
EVAL = ("eval_batch_size", "eval_max_batches")


def parse_tests(items: list) -> dict:
    """``NAME=DIR`` (or ``DIR``, named after its last component) -> {name: Path}; ValueError naming the problem."""
    tests = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep:
            name, path = Path(item).name, item
        if not name or not path:
            raise ValueError(f"--test {item!r}: give NAME=DIR or DIR")
        if name in tests:
            raise ValueError(f"--test: the scenario name {name!r} is given twice")
        if not (Path(path) / "manifest.json").is_file():
            raise ValueError(f"--test {item}: {path} is not a dataset directory (no manifest.json)")
        tests[name] = Path(path)
    return tests


def scaled_recipe(budget: int, n_train: int, batch_size: int, epochs_mse: int, epochs_nll: int) -> dict:
    """The recipe of a run of ``budget`` samples on ``n_train`` training samples: {"epochs_mse", "epochs_nll",
    "max_batches"} (``max_batches`` batches per epoch), ``epochs_mse : epochs_nll`` kept as far as whole epochs
    allow (at least one NLL epoch where ``epochs_nll`` > 0, one MSE epoch where ``epochs_mse`` > 0)."""
    steps = math.ceil(budget / batch_size)
    epochs = epochs_mse + epochs_nll
    per_epoch = min(math.ceil(steps / epochs), math.ceil(n_train / batch_size))
    n = max(epochs, math.ceil(steps / per_epoch))
    mse = round(n * epochs_mse / epochs)
    mse = min(max(mse, 1 if epochs_mse else 0), n - (1 if epochs_nll else 0))
    return {"epochs_mse": mse, "epochs_nll": n - mse, "max_batches": per_epoch}


def load_results(path: Path) -> dict:
    if not path.exists():
        return {"version": VERSION, "runs": [], "cv": {}, "test_data": {}, "train_data": {}}
    try:
        results = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"--json {path}: cannot read it ({exc}); give another --json or remove it") from None
    if not isinstance(results, dict) or results.get("version") != VERSION or "runs" not in results:
        raise ValueError(f"--json {path} is not a learning-curve JSON of version {VERSION}")
    return results


def save_results(results: dict, path: Path) -> None:
    _atomic.ensure_dir(path.parent, f"the directory of {path.name}")
    _atomic.write_text(path, json.dumps(results, indent=1) + "\n", what=path.name)


def keep(metrics: dict) -> dict:
    return {k: metrics[k] for k in KEYS if k in metrics}


def load() -> list:
    return [round(v, 2) for v in os.getloadavg()]


def logged_rate(run: Path) -> "float | None":
    """The median samples/s of the run's log.csv training rows: the training steps alone, without validation."""
    with open(run / "log.csv", newline="") as f:
        rates = [float(r["samples_per_s"]) for r in csv.DictReader(f) if r["kind"] == "train" and r["samples_per_s"]]
    return round(statistics.median(rates), 1) if rates else None


def check_same(recorded: dict, now: dict, what: str) -> None:
    """ValueError where a dataset recorded in the JSON under a name is another one now."""
    if recorded["manifest_sha256"] != now["manifest_sha256"]:
        raise ValueError(
            f"{what} {now['path']} is not the dataset the JSON recorded under that name ({recorded['path']}, "
            f"another manifest): give another --json or --label"
        )


def dataset_record(path: Path, split: str) -> dict:
    return {
        "path": str(path),
        "manifest_sha256": file_sha256(path / "manifest.json"),
        "split": split,
        "samples": len(PiPDataset(path, split, plan="fitted")),
    }


def evaluate_checkpoint(path: Path, test: Path, batch_size: int, max_batches) -> dict:
    """The test metrics of one checkpoint on one dataset, as `pip-native evaluate` computes them (no CV)."""
    ds = PiPDataset(test, "test", plan="fitted")
    ckpt = load_model_file(path)
    model = model_from_checkpoint(ckpt, data_spec=manifest_spec(ds.manifest, str(test / "manifest.json")))
    name = getattr(model, "name", ckpt["model"])
    res = evaluate({name: model}, test, batch_size=batch_size, max_batches=max_batches, cv=False, progress=False)
    return keep(res[name])


def run_one(args, label: str, model: str, budget: int, n_train: int, tests: dict, record: "dict | None") -> dict:
    """Trains (or resumes) one run and evaluates it on the scenarios ``record`` lacks; returns its record."""
    recipe = scaled_recipe(budget, n_train, args.batch_size, args.epochs_mse, args.epochs_nll)
    out = args.runs / label / f"{model}-{budget}"
    cfg = TrainConfig(
        data=str(args.train_data),
        out=str(out),
        model=model,
        batch_size=args.batch_size,
        lr=args.lr,
        schedule=args.schedule,
        warmup_steps=args.warmup_steps,
        seed=args.seed,
        val_batches=args.val_batches,
        threads=args.threads,
        progress=False,
        log_every=min(LOG_EVERY, recipe["max_batches"]),
        device="cpu",
        **recipe,
    )
    if record is None:
        steps = cfg.epochs * steps_per_epoch(n_train, cfg)
        record = {
            "label": label,
            "model": model,
            "name": build_model(model).name,
            "budget": budget,
            **recipe,
            "steps": steps,
            **{k: getattr(args, k) for k in RECIPE},
            "checkpoint": f"{args.checkpoint}.pt",
            "run": str(out),
            "metrics": {},
        }
        print(f"{label}/{model}/{budget}: {steps} steps ({recipe}) in {out}", file=sys.stderr)
        resume = (out / "last.pt").exists()
        before, t0 = load(), time.perf_counter()
        state = train(cfg, resume=resume)
        wall = time.perf_counter() - t0
        record.update(
            samples_seen=state["global_step"] * args.batch_size,
            resumed=resume,
            train_wall_s=round(wall, 1),
            # a resumed run's wall time covers only this call: no rate then
            samples_per_s=None if resume else round(state["global_step"] * args.batch_size / wall, 1),
            train_samples_per_s=logged_rate(out),
            load_before=before,
            load_after=load(),
            best_epoch=next((h["epoch"] for h in reversed(state["history"]) if h.get("best")), None),
            val_history=[{k: h[k] for k in ("epoch", "phase", "steps", "score") if k in h} for h in state["history"]],
        )
    ckpt = Path(record["run"]) / record["checkpoint"]
    for name, test in tests.items():
        if name in record["metrics"]:
            continue
        before, t0 = load(), time.perf_counter()
        metrics = evaluate_checkpoint(ckpt, test, args.eval_batch_size, args.eval_max_batches)
        record["metrics"][name] = {
            **metrics,
            "eval_wall_s": round(time.perf_counter() - t0, 1),
            "load_before": before,
            "load_after": load(),
        }
    return record


def _minor_label(value: float, _pos=None) -> str:
    """Labels of a log axis' minor ticks: 2 and 5 times a power of ten only."""
    if value <= 0:
        return ""
    mantissa = value / 10 ** math.floor(math.log10(value))
    return f"{value:g}" if round(mantissa) in (2, 5) and abs(mantissa - round(mantissa)) < 1e-6 else ""


def draw(results: dict, path: Path) -> None:
    """RMSE and NLL at the horizon's last second against samples seen (log x): a column per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    scenarios = list(results["test_data"])
    runs = [r for r in results["runs"] if r.get("samples_seen")]
    lines: dict = {}
    for r in runs:
        lines.setdefault((r["label"], r["name"]), []).append(r)
    labels = list(dict.fromkeys(r["label"] for r in runs))
    last = SECONDS[-1]
    fig, axes = plt.subplots(2, len(scenarios), figsize=(2.6 * len(scenarios), 5.2), squeeze=False, sharex=True)
    for col, sc in enumerate(scenarios):
        for row, (key, unit) in enumerate((("rmse", "RMSE (m)"), ("nll", "NLL (nats/m²)"))):
            ax = axes[row][col]
            for (label, name), rs in lines.items():
                pts = sorted((r["samples_seen"], r["metrics"][sc][key][-1]) for r in rs if sc in r["metrics"])
                if not pts:
                    continue
                tag = name if len(labels) == 1 or label == labels[0] else f"{name}, {label}"
                style = "-o" if label == labels[0] else "s"
                ax.plot([p[0] for p in pts], [p[1] for p in pts], style, ms=4, label=tag)
            cv = results["cv"].get(labels[0], {}).get(sc) if labels else None
            if cv is not None:
                ax.axhline(cv[key][-1], color="0.5", ls="--", lw=1, label="CV")
            ax.set_xscale("log")
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1000:g} k"))
            ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: _minor_label(v / 1000) and f"{v / 1000:g} k"))
            if key == "rmse":  # the short runs' errors are many times the long ones'
                ax.set_yscale("log")
                ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
                ax.yaxis.set_minor_formatter(FuncFormatter(_minor_label))
            ax.grid(True, alpha=0.3)
            if row == 0:
                ax.set_title(sc)
            else:
                ax.set_xlabel("training samples seen")
            if col == 0:
                ax.set_ylabel(f"{unit} at {last} s")
    handles, names = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=max(1, len(names)), frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    _atomic.ensure_dir(path.parent, f"the directory of {path.name}")
    with _atomic.atomic_path(path, path.name) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


#: a budget: training samples seen, >= 1 (the message that tests and users read says what the number is)
BUDGET = V.int_range(1, V.COUNT_MAX, what="a positive number of samples")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n")[0], epilog=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--train-data", type=Path, required=True, metavar="DIR", help="training dataset directory")
    ap.add_argument(
        "--test", nargs="+", required=True, metavar="NAME=DIR", help="test datasets (their test split), by scenario"
    )
    ap.add_argument("--models", nargs="+", default=["pip", "cslstm"], help="models to train (default: pip cslstm)")
    ap.add_argument(
        "--budgets", nargs="+", type=BUDGET, required=True, metavar="N", help="training samples seen per run"
    )
    ap.add_argument("--runs", type=Path, required=True, metavar="DIR", help="where the run directories go")
    ap.add_argument("--json", type=Path, required=True, metavar="OUT", help="results (read first to resume)")
    ap.add_argument("--figure", type=Path, default=None, metavar="PNG", help="the figure (default: none)")
    ap.add_argument("--label", default=None, help="name of the training set in the JSON (default: its directory)")
    ap.add_argument(
        "--epochs-mse",
        type=V.int_range(0, V.EPOCHS_MAX),
        default=2,
        help="MSE share of the epochs (default: 2, of 2 + 5)",
    )
    ap.add_argument(
        "--epochs-nll",
        type=V.int_range(0, V.EPOCHS_MAX),
        default=5,
        help="NLL share of the epochs (default: 5, of 2 + 5)",
    )
    ap.add_argument("--batch-size", type=V.positive_count(V.BATCH_MAX), default=64)
    ap.add_argument("--lr", type=V.float_range(0.0, LR_MAX, lo_open=True), default=1e-3)
    ap.add_argument("--schedule", choices=SCHEDULES, default="protocol", help="passed to train (default: protocol)")
    ap.add_argument(
        "--warmup-steps",
        type=V.int_range(0, V.COUNT_MAX),
        default=500,
        help="warmup-cosine: warm-up steps (default: 500)",
    )
    ap.add_argument("--seed", type=V.seed, default=0, help="training seed of every run (default: 0)")
    ap.add_argument(
        "--val-batches", type=V.positive_count(), default=10, help="validation batches (of 256) per epoch (default: 10)"
    )
    ap.add_argument("--checkpoint", choices=("best", "last"), default="best", help="what is evaluated (default best)")
    ap.add_argument("--eval-batch-size", type=V.positive_count(V.BATCH_MAX), default=256)
    ap.add_argument(
        "--eval-max-batches",
        type=V.positive_count(),
        default=None,
        help="evaluate the first N batches of each test split (its first vehicles; default: all)",
    )
    ap.add_argument("--threads", type=V.threads, default=None, help="torch threads (default: torch's choice)")
    args = ap.parse_args(argv)
    if not args.models:
        ap.error("--models: give at least one model")
    for model in args.models:
        try:
            build_model(model)
        except (ValueError, KeyError) as exc:
            ap.error(f"--models {model}: {exc}")
        if model == "cv":
            ap.error("--models cv: the constant-velocity baseline has nothing to train (it is drawn anyway)")
    if args.epochs_mse + args.epochs_nll < 1:  # each >= 0 by its parser
        ap.error("--epochs-mse and --epochs-nll must be >= 0, with at least one epoch")
    if not (args.train_data / "manifest.json").is_file():
        ap.error(f"--train-data {args.train_data} is not a dataset directory (no manifest.json)")
    try:
        tests = parse_tests(args.test)
        results = load_results(args.json)
    except ValueError as exc:
        ap.error(str(exc))
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    label = args.label or args.train_data.name
    train_rec = dataset_record(args.train_data, "train")
    try:
        if label in results["train_data"]:
            check_same(results["train_data"][label], train_rec, "--train-data")
        for name, test in tests.items():
            now = dataset_record(test, "test")
            if now["samples"] == 0:
                raise ValueError(f"--test {name}={test} has no samples in its test split")
            if name in results["test_data"]:
                check_same(results["test_data"][name], now, f"--test {name}=")
            results["test_data"][name] = now
    except ValueError as exc:
        ap.error(str(exc))
    evaluation = {k: getattr(args, k) for k in EVAL}
    if results.setdefault("evaluation", evaluation) != evaluation:
        other = [k for k in EVAL if results["evaluation"].get(k) != evaluation[k]]
        ap.error(f"{args.json} was evaluated with other options ({', '.join(other)}): give those, or another --json")
    results["train_data"][label] = train_rec
    results.setdefault("machine", {}).update(
        platform=platform.platform(),
        processor=platform.processor() or platform.machine(),
        cpus=os.cpu_count(),
        threads=args.threads,
        pip_native_version=__version__,
    )
    results["recipe"] = (
        f"budget rounded up to batches of {args.batch_size}, {args.epochs_mse} MSE : {args.epochs_nll} NLL "
        f"epochs, schedule {args.schedule}, lr {args.lr:g}, {args.checkpoint}.pt evaluated"
    )
    # the constant-velocity reference, calibrated on this training set
    cv = results["cv"].setdefault(label, {})
    for name, test in tests.items():
        if name not in cv:
            res = evaluate({}, test, batch_size=args.eval_batch_size, max_batches=args.eval_max_batches,
                           progress=False, calibrate_data=args.train_data)  # fmt: skip
            cv[name] = keep(res["CV"])
    save_results(results, args.json)
    n_train = train_rec["samples"]
    if n_train == 0:
        ap.error(f"--train-data {args.train_data} has no samples in its training split")
    for model in args.models:
        for budget in args.budgets:
            index = next(
                (
                    i
                    for i, r in enumerate(results["runs"])
                    if (r["label"], r["model"], r["budget"]) == (label, model, budget)
                ),
                None,
            )
            record = results["runs"][index] if index is not None else None
            if record is not None:
                other = [k for k in RECIPE if record.get(k) != getattr(args, k)]
                if other or record["checkpoint"] != f"{args.checkpoint}.pt":
                    ap.error(
                        f"{label}/{model}/{budget} is in {args.json} with other options "
                        f"({', '.join(other) or 'checkpoint'}): give those, or another --json"
                    )
                if set(tests) <= set(record["metrics"]):
                    print(f"{label}/{model}/{budget}: done, skipped", file=sys.stderr)
                    continue
            record = run_one(args, label, model, budget, n_train, tests, record)
            if index is None:
                results["runs"].append(record)
            else:
                results["runs"][index] = record
            save_results(results, args.json)
            if args.figure is not None:
                draw(results, args.figure)
            m = record["metrics"]
            print(
                f"{label}/{model}/{budget}: {record['samples_seen']} samples, {record['samples_per_s']} samples/s; "
                + ", ".join(f"{s} {m[s]['rmse'][-1]:.2f} m / {m[s]['nll'][-1]:.2f}" for s in tests),
                file=sys.stderr,
            )
    if args.figure is not None:
        draw(results, args.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
