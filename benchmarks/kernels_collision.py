"""Benchmark of :func:`pip_native.kernels.first_collision` against the fastest NumPy formulation and shapely 2.

Scene: a five-lane highway at 5 Hz over 5 s (25 steps). The plans are ego candidates from the origin (keep the
lane or change one lane left or right, over 2 to 5 s, accelerating or braking); the others drive in their lanes,
some changing lane, some slower ones close ahead, so most (plan, vehicle) pairs never collide and some collide
early. The others' boxes grow with the prediction horizon (``b_inflate``). Items are box-pair-steps, P x M x T.

    python benchmarks/kernels_collision.py [--quick]    # prints JSON
"""

from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
from _timing import best_time, entry, machine_info  # noqa: E402  (sets single-thread env first)

from pip_native.kernels import first_collision  # noqa: E402

LANE = 3.7  # [m]
DT = 0.2  # [s]


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _poses(x, y):
    """(…, T) positions sampled at DT from t = DT -> (…, T, 3) poses, heading along the velocity."""
    t = x.shape[-1]
    vx = np.gradient(x, DT, axis=-1) if t > 1 else np.ones_like(x)
    vy = np.gradient(y, DT, axis=-1) if t > 1 else np.zeros_like(y)
    return np.stack([x, y, np.arctan2(vy, vx)], axis=-1)


def scene(n_plans: int, n_others: int, steps: int = 25, seed: int = 0):
    """(a_poses, a_size, b_poses, b_size, b_inflate) of a highway scene."""
    rng = np.random.default_rng(seed)
    t = DT * np.arange(1, steps + 1)
    # Ego candidates: 25 m/s in lane 0, target lane -1, 0 or +1, lane change over 2..5 s, acceleration -4..+2 m/s^2.
    v0 = 25.0
    acc = rng.uniform(-4.0, 2.0, (n_plans, 1))
    speed = np.maximum(v0 + acc * t, 0.0)
    x = np.cumsum(speed * DT, axis=1)
    target = LANE * rng.integers(-1, 2, (n_plans, 1))
    dur = rng.uniform(2.0, 5.0, (n_plans, 1))
    y = target * _smoothstep(t / dur)
    a_poses = _poses(x, y)
    a_size = np.array([4.8, 1.9])
    # Others: five lanes, -120..160 m, 15..32 m/s, 20% change lane; ego lane kept clear within 10 m of the ego.
    lane = rng.integers(-2, 3, n_others).astype(float)
    x0 = rng.uniform(-120.0, 160.0, n_others)
    clash = (lane == 0) & (np.abs(x0) < 10.0)
    x0[clash] += np.sign(x0[clash] + 1e-9) * 10.0
    v = rng.uniform(15.0, 32.0, (n_others, 1))
    bx = x0[:, None] + v * t
    shift = LANE * rng.choice([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (n_others, 1))
    start = rng.uniform(0.0, 3.0, (n_others, 1))
    by = LANE * lane[:, None] + shift * _smoothstep((t - start) / 3.0)
    b_poses = _poses(bx, by)
    truck = rng.random(n_others) < 0.1
    b_size = np.stack(
        [
            np.where(truck, rng.uniform(10.0, 16.0, n_others), rng.uniform(3.8, 5.4, n_others)),
            np.where(truck, 2.5, rng.uniform(1.7, 2.1, n_others)),
        ],
        axis=1,
    )
    b_inflate = rng.uniform(0.05, 0.2, (n_others, 1)) * (1.0 + t / t[-1] * 3.0)  # grows with the horizon
    return a_poses, a_size, b_poses, b_size, b_inflate


def _chunk_boxes(x, y, r, steps_per_chunk):
    """Bounding boxes (x_lo, x_hi, y_lo, y_hi), each (..., chunks), of the step circles over chunks of steps,
    padded like the kernel's so that they never drop a pair the test would accept."""
    t = x.shape[-1]
    n = -(-t // steps_per_chunk)
    r = np.broadcast_to(r, x.shape)

    def chunked(v):  # repeat the last step to fill the last chunk
        v = np.concatenate([v, np.repeat(v[..., -1:], n * steps_per_chunk - t, axis=-1)], axis=-1)
        return v.reshape(v.shape[:-1] + (n, steps_per_chunk))

    x, y, r = chunked(x), chunked(y), chunked(r)
    out = []
    for lo, hi in (((x - r).min(-1), (x + r).max(-1)), ((y - r).min(-1), (y + r).max(-1))):
        w = 1e-9 * np.maximum(np.abs(lo), np.abs(hi)) + 1e-150
        out += [lo - w, hi + w]
    return out


def numpy_first_collision(a_poses, a_size, b_poses, b_size, b_inflate, block: int = 128, steps_per_chunk: int = 4):
    """Fastest vectorised NumPy formulation we have, the kernel's algorithm in array form: geometry once per
    box-step; per block of plans, a broadcast (plans, others, chunks) overlap test of the chunks' bounding boxes,
    then on the steps of overlapping chunks only the bounding-circle filter, then on the surviving box-pair-steps
    only the float64 separating-axis test; first step from the C-ordered hits. Shared ``b_poses`` (M, T, 3),
    ``a_size`` (2,)."""
    p_plans, t_steps = a_poses.shape[:2]
    m_others = b_poses.shape[0]
    out = np.full((p_plans, m_others), -1, dtype=np.int64)
    if p_plans == 0 or m_others == 0 or t_steps == 0:
        return out
    ax, ay = a_poses[..., 0], a_poses[..., 1]
    ac, as_ = np.cos(a_poses[..., 2]), np.sin(a_poses[..., 2])
    ahl, ahw = 0.5 * a_size[0], 0.5 * a_size[1]
    bx, by = b_poses[..., 0], b_poses[..., 1]
    bc, bs = np.cos(b_poses[..., 2]), np.sin(b_poses[..., 2])
    bhl = 0.5 * b_size[:, 0:1] + b_inflate
    bhw = 0.5 * b_size[:, 1:2] + b_inflate
    ar = np.hypot(ahl, ahw) * (1.0 + 1e-9)  # padded like the kernel's reject
    br = np.hypot(bhl, bhw) * (1.0 + 1e-9)
    axl, axh, ayl, ayh = _chunk_boxes(ax, ay, ar, steps_per_chunk)
    bxl, bxh, byl, byh = _chunk_boxes(bx, by, br, steps_per_chunk)
    step_in_chunk = np.arange(steps_per_chunk)
    for p0 in range(0, p_plans, block):
        sl = slice(p0, min(p_plans, p0 + block))
        overlap = (
            (axh[sl, None] >= bxl[None])
            & (bxh[None] >= axl[sl, None])
            & (ayh[sl, None] >= byl[None])
            & (byh[None] >= ayl[sl, None])
        )
        ip, im, ic = np.nonzero(overlap)
        if ip.size == 0:
            continue
        it = (ic[:, None] * steps_per_chunk + step_in_chunk).ravel()
        ip, im = np.repeat(ip + p0, steps_per_chunk), np.repeat(im, steps_per_chunk)
        inside = it < t_steps
        ip, im, it = ip[inside], im[inside], it[inside]
        dx, dy = bx[im, it] - ax[ip, it], by[im, it] - ay[ip, it]
        rr = ar + br[im, it]
        near = dx * dx + dy * dy <= rr * rr
        ip, im, it, dx, dy = ip[near], im[near], it[near], dx[near], dy[near]
        ca, sa = ac[ip, it], as_[ip, it]
        cb, sb = bc[im, it], bs[im, it]
        hlb, hwb = bhl[im, it], bhw[im, it]
        k = np.abs(ca * cb + sa * sb)
        j = np.abs(ca * sb - sa * cb)
        hit = (
            (np.abs(dx * ca + dy * sa) <= ahl + (hlb * k + hwb * j))
            & (np.abs(dy * ca - dx * sa) <= ahw + (hlb * j + hwb * k))
            & (np.abs(dx * cb + dy * sb) <= hlb + (ahl * k + ahw * j))
            & (np.abs(dy * cb - dx * sb) <= hwb + (ahl * j + ahw * k))
        )
        ip, im, it = ip[hit], im[hit], it[hit]
        # (plan, other, chunk) from np.nonzero is in C order, steps ascend within a chunk: the first entry of each
        # (plan, other) run is its first colliding step.
        first = np.ones(ip.size, dtype=bool)
        first[1:] = (ip[1:] != ip[:-1]) | (im[1:] != im[:-1])
        out[ip[first], im[first]] = it[first]
    return out


def numpy_first_collision_dense(a_poses, a_size, b_poses, b_size, b_inflate, chunk: int = 16):
    """The plain broadcast formulation: the separating-axis test on every box-pair-step, no filter."""
    p_plans, t_steps = a_poses.shape[:2]
    m_others = b_poses.shape[0]
    out = np.full((p_plans, m_others), -1, dtype=np.int64)
    if p_plans == 0 or m_others == 0 or t_steps == 0:
        return out
    ax, ay = a_poses[:, None, :, 0], a_poses[:, None, :, 1]
    ac, as_ = np.cos(a_poses[:, None, :, 2]), np.sin(a_poses[:, None, :, 2])
    ahl, ahw = 0.5 * a_size[0], 0.5 * a_size[1]
    bx, by = b_poses[None, ..., 0], b_poses[None, ..., 1]
    bc, bs = np.cos(b_poses[None, ..., 2]), np.sin(b_poses[None, ..., 2])
    bhl = (0.5 * b_size[:, 0:1] + b_inflate)[None]
    bhw = (0.5 * b_size[:, 1:2] + b_inflate)[None]
    for p0 in range(0, p_plans, chunk):
        sl = slice(p0, min(p_plans, p0 + chunk))
        dx, dy = bx - ax[sl], by - ay[sl]
        ca, sa = ac[sl], as_[sl]
        k = np.abs(ca * bc + sa * bs)
        j = np.abs(ca * bs - sa * bc)
        hit = (
            (np.abs(dx * ca + dy * sa) <= ahl + (bhl * k + bhw * j))
            & (np.abs(dy * ca - dx * sa) <= ahw + (bhl * j + bhw * k))
            & (np.abs(dx * bc + dy * bs) <= bhl + (ahl * k + ahw * j))
            & (np.abs(dy * bc - dx * bs) <= bhw + (ahl * j + ahw * k))
        )
        out[sl] = np.where(hit.any(axis=2), hit.argmax(axis=2), -1)
    return out


def _corners(poses, length, width):
    """(…, 5, 2) closed rings of the boxes' corners; length, width broadcast against poses[..., 0]."""
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    hl, hw = 0.5 * np.asarray(length), 0.5 * np.asarray(width)
    ux, uy, vx, vy = hl * c, hl * s, -hw * s, hw * c
    x, y = poses[..., 0], poses[..., 1]
    xs = np.stack([x + ux + vx, x - ux + vx, x - ux - vx, x + ux - vx, x + ux + vx], axis=-1)
    ys = np.stack([y + uy + vy, y - uy + vy, y - uy - vy, y + uy - vy, y + uy + vy], axis=-1)
    return np.stack([xs, ys], axis=-1)


def shapely_first_collision(a_poses, a_size, b_poses, b_size, b_inflate):
    """Peer: shapely 2 polygons for every box-step (vectorised), ``intersects`` on every box-pair-step."""
    import shapely

    p_plans, t_steps = a_poses.shape[:2]
    m_others = b_poses.shape[0]
    pa = shapely.polygons(_corners(a_poses, a_size[0], a_size[1]))  # (P, T)
    pb = shapely.polygons(_corners(b_poses, b_size[:, 0:1] + 2 * b_inflate, b_size[:, 1:2] + 2 * b_inflate))
    hit = shapely.intersects(pa[:, None, :], pb[None, :, :])  # (P, M, T)
    return np.where(hit.any(axis=2), hit.argmax(axis=2), -1) if t_steps else np.full((p_plans, m_others), -1)


def bench(quick: bool = False) -> dict:
    n_plans, n_others, steps = (4096, 100, 25) if not quick else (82, 100, 25)
    args = scene(n_plans, n_others, steps)
    items = n_plans * n_others * steps
    repeat = 5 if not quick else 2

    cpp = first_collision(*args)
    fast = numpy_first_collision(*args)
    assert np.array_equal(fast, cpp), "fast NumPy and C++ disagree"
    cpp_s = best_time(lambda: first_collision(*args), repeat)
    numpy_s = best_time(lambda: numpy_first_collision(*args), repeat)
    # The plain dense broadcast, on a subset of plans.
    sub = max(1, n_plans // 16)
    sub_args = (args[0][:sub],) + args[1:]
    assert np.array_equal(numpy_first_collision_dense(*sub_args), cpp[:sub]), "dense NumPy and C++ disagree"
    dense_s = best_time(lambda: numpy_first_collision_dense(*sub_args), repeat) * n_plans / sub
    # shapely on a subset of plans, scaled to the full item count.
    shp = max(1, n_plans // 64)
    shp_args = (args[0][:shp],) + args[1:]
    assert np.array_equal(shapely_first_collision(*shp_args), cpp[:shp]), "shapely and C++ disagree"
    shapely_s = best_time(lambda: shapely_first_collision(*shp_args), repeat) * n_plans / shp
    # Per-plan others (P, M, T, 3): the same futures repeated for every plan, so the result must match.
    pp = max(1, n_plans // 4)
    pp_args = (
        args[0][:pp],
        args[1],
        np.ascontiguousarray(np.broadcast_to(args[2], (pp,) + args[2].shape)),
        args[3],
        np.ascontiguousarray(np.broadcast_to(args[4], (pp,) + args[4].shape)),
    )
    assert np.array_equal(first_collision(*pp_args), cpp[:pp]), "per-plan and shared others disagree"
    per_plan_s = best_time(lambda: first_collision(*pp_args), repeat) * n_plans / pp

    colliding = cpp >= 0
    return {
        "collision": entry(
            items,
            cpp_s,
            numpy_s,
            peers={"shapely": shapely_s, "numpy_dense": dense_s},
            shape={"plans": n_plans, "others": n_others, "steps": steps},
            colliding_pairs=float(colliding.mean()),
            mean_first_step=float(cpp[colliding].mean()) if colliding.any() else None,
            per_plan_cpp_s=per_plan_s,
            per_plan_cpp_items_per_s=items / per_plan_s,
            peers_items_per_s={"shapely": items / shapely_s, "numpy_dense": items / dense_s},
            peers_note="peers timed on a subset of plans (shapely 1/64, dense NumPy 1/16, per-plan C++ 1/4) and "
            "scaled to the full item count",
        )
    }


if __name__ == "__main__":
    print(json.dumps({"machine": machine_info(), **bench(quick="--quick" in sys.argv[1:])}, indent=2))
