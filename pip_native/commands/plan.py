"""``pip-native plan``: one planning cycle on recorded scenes, with what-if figures, a GIF and every candidate's
costs as JSON."""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

from .. import _atomic
from ..amp import AMP_CHOICES
from ..planning.cost import MIN_MODE_PROB
from . import validators as V

EPILOG = """\
A planning cycle: the lattice of candidate plans (lateral quintics to the lane centres x longitudinal quartics to
target speeds, infeasible ones removed), every target's predicted future under each candidate (PiP: one batched
pass, the observation side encoded once), the collision risk of each candidate against those predictions (the
probability that the ego's box meets a target's box whose centre is the predicted Gaussian, per maneuver and step;
a maneuver counts its largest step times exp(-t / 4 s), weighted by its probability and by where the target is:
leader, side or follower; for PiP the larger of the risks under the candidate's own prediction and under the
prediction for the ego's default continuation), the cost (risk, progress, comfort, lane) and the choice: the
cheapest within 0.01 (CostWeights.risk_slack) of the least risky candidate, never one with a predicted collision
with a leader while another has none; a braking plan in lane is always among the candidates. First of all, the
safe gap (pip_native.planning.safety): only candidates over whose first second the ego could still stop behind
every vehicle in its path, should it brake at 6 m/s² now, are predicted and chosen from (when none can, those with
about the largest margin); the JSON lists those and the fallback.
Between the prediction and the risk, targets in a lane that ends (an on-ramp's acceleration lane, a lane drop)
are moved into the lane they merge into before its end when their predicted modes keep them in it past the end
(pip_native.planning.topology; --no-expect-merges: used as predicted); the ego driving past the end of its own
lane counts in its risk like a collision (the "lane end" part of the risk in the figures).
Models that ignore the plan (pip-noplan, cslstm, cv) give one prediction for every candidate. With --device cuda
the predictor runs on the GPU (the scene and the candidates copied there once per cycle, the predictions back
once); the lattice, risk and cost kernels run on the CPU.

--model takes a checkpoint path (runs/pip/best.pt), a file written by `pip-native export`, or the name of a
shipped pretrained model (pip, pip-noplan, pip-nofusion, cslstm; see `python -c "import pip_native.pretrained as
p; print(p.available())"`), or cv.

Outputs in --out, per scene: plan_<split>_<index>.json (the scene, the timings, the choice and every candidate's
lattice parameters and cost terms), what_if_<split>_<index>.png (panels: the chosen plan and other telling
candidates; the ego red, histories grey, the candidate orange, predictions coloured by time, predicted
collisions: star = ego, cross = target, a lane's end: a black bar) and with --gif plan_<split>_<index>.gif (the
chosen plan against the predicted traffic). The cycle time printed is the median of 3 cycles on the scene after
an untimed warm-up call.

examples:
  pip-native plan --data data/merge-test --sample 120 --out plans
  pip-native plan --data data/merge-test --find merge --count 3 --gif --out plans
  pip-native plan --data data/us101 --find slow-leader --model runs/pip/best.pt --amp bf16 --out plans
"""


#: what --find looks for (find_scenes), for the message when a split has none
FIND_RULES = {
    "merge": "a merge: the ego leaves its road's highest-numbered lane, an on-ramp's acceleration lane "
    "on a freeway; an arterial may have none",
    "slow-leader": "a slow leader: a target ahead in the ego's lane at least 3 m/s slower",
    "lane-change": "a lane change on the main road: the ego in another lane 5 s later, neither lane ending",
    "busy": "the most targets",
}

#: cycles timed per scene after its warm-up call (the median is printed)
TIMED_CYCLES = 3

#: the most scenes one --find picks and the most panels of a figure
COUNT_MAX = 1000
PANELS_MAX = 16


def add_parser(subparsers) -> argparse.ArgumentParser:
    from ..planning.scene import SCENE_KINDS

    p = subparsers.add_parser(
        "plan",
        help="one planning cycle on recorded scenes: what-if figures, GIF, every candidate's cost",
        description="Run the PiP planner (candidate lattice -> batched conditional prediction -> collision risk "
        "and cost -> choice) on recorded scenes of a dataset directory and write a what-if figure "
        "and a JSON of all candidates per scene.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--data", type=Path, required=True, metavar="DIR", help="dataset directory (pip-native preprocess)")
    p.add_argument(
        "--split",
        choices=("train", "val", "test", "all"),
        default="test",
        help="split the sample indices refer to (default: test)",
    )
    which = p.add_mutually_exclusive_group()
    which.add_argument(
        "--sample",
        type=V.int_range(-(10**12), 10**12, "a sample index"),
        nargs="+",
        metavar="IDX",
        help="sample indices within the split (negative: from its end)",
    )
    which.add_argument(
        "--find",
        choices=SCENE_KINDS,
        default=None,
        help="pick scenes of a kind: merge (the ego leaves the on-ramp lane), slow-leader, "
        "lane-change, busy (most targets)",
    )
    p.add_argument(
        "--count",
        type=V.positive_count(COUNT_MAX),
        default=1,
        metavar="N",
        help=f"scenes to pick with --find, 1 to {COUNT_MAX} (default: 1)",
    )
    p.add_argument(
        "--model",
        default="pip",
        metavar="MODEL",
        help="checkpoint / exported weights path, a shipped model's name, or cv (default: pip)",
    )
    p.add_argument("--out", type=Path, default=Path("plans"), metavar="DIR", help="output directory (default: plans)")
    p.add_argument(
        "--panels",
        type=V.positive_count(PANELS_MAX),
        default=4,
        metavar="N",
        help=f"candidates drawn per figure, 1 to {PANELS_MAX} (default: 4)",
    )
    p.add_argument("--gif", action="store_true", help="also write an animation of the chosen plan")
    p.add_argument(
        "--min-prob",
        type=V.probability,
        default=MIN_MODE_PROB,
        metavar="P",
        help="maneuver modes below this probability are neither decoded nor checked, in [0, 1) "
        f"(default: {MIN_MODE_PROB:g}; RiskOptions.min_mode_prob)",
    )
    p.add_argument(
        "--no-expect-merges",
        action="store_true",
        help="use the predictions as they are for targets in a lane that ends (default: they are expected to "
        "merge before its end)",
    )
    p.add_argument("--amp", choices=AMP_CHOICES, default="off", help="bfloat16 autocast for the prediction")
    p.add_argument("--device", type=V.device, default="auto", help=f"where the predictor runs: {V.DEVICE_HELP}")
    p.add_argument(
        "--threads",
        type=V.threads,
        default=None,
        metavar="N",
        help=f"torch threads, 1 to {V.THREADS_MAX} (default: torch's choice)",
    )
    p.set_defaults(func=run)
    return p


def load_model(spec: str, data_spec=None):
    """A model from a checkpoint / exported file path, a shipped model's name, or "cv"; a file trained with another
    protocol spec than ``data_spec`` (the dataset's, :func:`pip_native.data.format.manifest_spec`) is refused."""
    from ..errors import UserError

    path = Path(spec)
    if path.suffix in (".pt", ".safetensors") or path.exists():
        if not path.is_file():
            raise UserError(f"{path} does not exist (a checkpoint: RUN/best.pt of `pip-native train`)")
        from ..checkpoint import model_from_checkpoint

        try:
            return model_from_checkpoint(path, data_spec=data_spec)
        except ValueError as exc:
            raise UserError(str(exc)) from None
    if spec == "cv":
        from ..models import ConstantVelocity

        return ConstantVelocity().eval()
    from .. import pretrained

    try:
        return pretrained.load(spec)
    except (KeyError, ValueError, FileNotFoundError) as exc:
        raise UserError(str(exc).strip("'\"")) from None


def run(args) -> int:
    import torch
    from tqdm import tqdm

    from ..data import PiPDataset
    from ..data.format import manifest_spec
    from ..errors import UserError
    from ..planning import Planner, find_scenes, scene_from_dataset
    from ..planning.figures import animate_plan, describe_candidate, risk_label, what_if_figure
    from ..planning.topology import MergeOptions
    from ..showcase import timed_cycles
    from .hardware import bf16_warning, resolve_device

    device = resolve_device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    V.check_out_dir(args.out)
    if not (args.data / "manifest.json").is_file():
        raise UserError(f"{args.data} is not a dataset directory (no manifest.json): run `pip-native preprocess`")
    ds = PiPDataset(args.data, args.split, plan="fitted")
    if len(ds) == 0:
        raise UserError(f"the {args.split} split of {args.data} has no samples (see --split)")
    if args.find:
        samples = find_scenes(ds, args.find, args.count)
        if not samples:
            raise UserError(
                f"no {args.find} scene in the {args.split} split of {args.data} ({FIND_RULES[args.find]}; "
                f"scenes with fewer than 2 targets are left out); try another --split or --find, or "
                f"--sample IDX"
            )
    else:
        samples = args.sample if args.sample else [0]
    bad = [s for s in samples if not -len(ds) <= s < len(ds)]
    if bad:
        raise UserError(f"sample {bad[0]} is out of range: the {args.split} split has {len(ds)} samples")
    model = load_model(args.model, manifest_spec(ds.manifest, str(args.data / "manifest.json"))).to(device)
    if args.amp == "bf16":
        slow = bf16_warning(str(device))
        if slow:
            warnings.warn(slow, UserWarning, stacklevel=1)
    merges = MergeOptions(enabled=not args.no_expect_merges)
    planner = Planner(model, min_prob=args.min_prob, amp=args.amp, merge_options=merges)
    name = getattr(model, "name", type(model).__name__)
    _atomic.ensure_dir(args.out, "--out")
    written = []
    for s in tqdm(samples, desc="planning", unit="scene", disable=len(samples) < 2):
        scene = scene_from_dataset(ds, s)
        result, cycle = timed_cycles(planner, scene, TIMED_CYCLES)  # after a warm-up: lazy initialisation
        result.model_name = name
        stem = f"{args.split}_{s}"
        record = {
            "model": name,
            "model_spec": args.model,
            "dataset": str(args.data),
            "split": args.split,
            "amp": args.amp,
            "min_prob": args.min_prob,
            "device": str(device),
            "expect_merges": merges.enabled,
            "cycle": cycle,
            **result.to_dict(),
        }
        _atomic.write_text(args.out / f"plan_{stem}.json", json.dumps(record, indent=1))
        what_if_figure(result, args.out / f"what_if_{stem}.png", n_panels=args.panels)
        files = [f"plan_{stem}.json", f"what_if_{stem}.png"]
        if args.gif:
            animate_plan(result, args.out / f"plan_{stem}.gif")
            files.append(f"plan_{stem}.gif")
        c = result.candidate(result.choice) if result.choice >= 0 else None
        chosen = (
            f"#{result.choice} {describe_candidate(result, result.choice)}, cost {c['cost']:.2f}, "
            f"{risk_label(result, result.choice)}"
            if c
            else "none (no feasible candidate)"
        )
        print(
            f"{args.split}[{s}] {scene.meta.get('road', '')} t={scene.time:.1f} s: {scene.n_targets} targets, "
            f"{result.n_candidates} candidates ({result.lattice.counts['generated']} generated), "
            f"{cycle['median_ms']:.0f} ms (median of {cycle['cycles']} cycles after a warm-up, "
            f"{cycle['threads']} torch thread(s)); chosen {chosen}"
        )
        written += files
    print(f"wrote {len(written)} files to {args.out}")
    return 0
