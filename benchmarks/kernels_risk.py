"""Benchmark of :func:`pip_native.kernels.collision_probability` against its NumPy twin.

Scene: the highway of kernels_collision.py (25 steps at 5 Hz), each other's centre Gaussian with sigmas that grow
with the horizon (0.1 .. 0.8 m laterally, 0.3 .. 3 m along), rho up to 0.3; shared others, and the planner's
load, per-plan others for 64 candidates x 48 (target, mode) rows. Items are box-pair-steps, P x M x T.
The twin (plain Python loops, the same rejects and quadrature) is timed on a subset of plans and scaled.

    python benchmarks/kernels_risk.py [--quick]    # prints JSON
"""

from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
from _timing import best_time, entry, machine_info  # noqa: E402  (sets single-thread env first)
from kernels_collision import scene  # noqa: E402

from pip_native import reference  # noqa: E402
from pip_native.kernels import collision_probability  # noqa: E402


def covariances(rng, shape):
    """(*shape, 3) (sigma_x, sigma_y, rho), the sigmas growing over the last axis (the steps)."""
    grow = np.linspace(0.0, 1.0, shape[-1])
    out = np.empty(shape + (3,))
    out[..., 0] = rng.uniform(0.1, 0.2, shape[:-1] + (1,)) + 0.6 * grow
    out[..., 1] = rng.uniform(0.3, 0.5, shape[:-1] + (1,)) + 2.5 * grow
    out[..., 2] = rng.uniform(-0.3, 0.3, shape[:-1] + (1,))
    return out


def bench(quick: bool = False) -> dict:
    rng = np.random.default_rng(0)
    n_plans, n_others, steps = (1024, 100, 25) if not quick else (32, 100, 25)
    repeat = 5 if not quick else 2
    a, a_size, b, b_size, _ = scene(n_plans, n_others, steps)
    cov = covariances(rng, b.shape[:-1])
    items = n_plans * n_others * steps
    cpp = collision_probability(a, a_size, b, b_size, cov)
    cpp_s = best_time(lambda: collision_probability(a, a_size, b, b_size, cov), repeat)
    sub = max(1, n_plans // 64)
    twin = reference.collision_probability(a[:sub], a_size, b, b_size, cov)
    assert np.allclose(twin, cpp[:sub], rtol=0, atol=1e-13), "twin and C++ disagree"
    twin_s = best_time(lambda: reference.collision_probability(a[:sub], a_size, b, b_size, cov), 1) * n_plans / sub
    # The planner's load: 64 candidates x 48 (target, mode) rows, one prediction per candidate.
    pa, _, pb, pbs, _ = scene(64, 48, steps, seed=1)
    pp_b = np.ascontiguousarray(np.broadcast_to(pb, (64,) + pb.shape))
    pp_cov = np.ascontiguousarray(np.broadcast_to(covariances(rng, pb.shape[:-1]), (64,) + pb.shape))
    planner_s = best_time(lambda: collision_probability(pa, a_size, pp_b, pbs, pp_cov), repeat)
    return {
        "collision_probability": entry(
            items,
            cpp_s,
            twin_s,
            shape={"plans": n_plans, "others": n_others, "steps": steps},
            nonzero_steps=float((cpp > 0).mean()),
            quadrature_steps=float(((cpp > 0) & (cpp < 1)).mean()),
            planner_cycle_s=planner_s,
            planner_cycle_shape={"candidates": 64, "rows": 48, "steps": steps, "per_plan": True},
            numpy_note="numpy_s: the NumPy twin (plain loops) on 1/64 of the plans, scaled",
        )
    }


if __name__ == "__main__":
    print(json.dumps({"machine": machine_info(), **bench(quick="--quick" in sys.argv[1:])}, indent=2))
