"""What-if figures of a planning cycle, in the style of the PiP paper's figures 4 and 5: histories grey, the
candidate plan red, the predicted futures coloured by time, predicted collisions marked with a star (the ego)
and a cross (the target); and an animation of a plan against the predicted traffic.

The road runs left to right (longitudinal position on the horizontal axis); the lateral axis points down, so the
leftmost lane is on top, as seen from above when driving to the right.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..spec import SPEC
from .planner import PlanResult

__all__ = ["pick_candidates", "describe_candidate", "what_if_figure", "animate_plan"]

_DT = SPEC.dt


def _mpl():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return matplotlib, plt


def describe_candidate(result: PlanResult, i: int) -> str:
    lat = result.lattice
    off = int(lat.lane_offset[i])
    move = "keep lane" if off == 0 else f"change {'left' if off < 0 else 'right'}"
    if off != 0:
        move += f" in {lat.lateral_duration[i]:.0f} s"
    v0 = float(lat.states[lat.state[i], 4])
    dv = float(lat.target_speed[i]) - v0
    speed = (
        "hold speed"
        if abs(dv) < 0.05
        else (f"{'+' if dv > 0 else ''}{dv:.1f} m/s in {lat.longitudinal_duration[i]:.0f} s")
    )
    return f"{move}, {speed}"


def pick_candidates(result: PlanResult, n: int = 4) -> list:
    """Up to ``n`` telling candidates: the chosen one, keeping lane and speed, the cheapest move to the left and
    to the right, and the cheapest hard brake (in that order of preference, no repeats)."""
    lat, cost = result.lattice, result.scores.cost
    if result.n_candidates == 0:
        return []
    v0 = lat.states[lat.state, 4]
    dv = lat.target_speed - v0
    groups = [
        np.array([result.choice]),
        np.flatnonzero((lat.lane_offset == 0) & (np.abs(dv) < 0.05)),
        np.flatnonzero(lat.lane_offset < 0),
        np.flatnonzero(lat.lane_offset > 0),
        np.flatnonzero((lat.lane_offset == 0) & (dv <= -5.0)),
    ]
    out: list = []
    for g in groups:
        g = [int(i) for i in g if int(i) not in out]
        if g:
            out.append(min(g, key=lambda i: cost[i]))
        if len(out) == n:
            break
    for i in np.argsort(cost):  # fill with the next cheapest
        if len(out) >= n:
            break
        if int(i) not in out:
            out.append(int(i))
    return out


def _road(ax, scene, x_range):
    lanes = scene.lanes
    left, right = scene.road_bounds
    bounds = 0.5 * (lanes[1:] + lanes[:-1])
    ax.axhspan(left, right, color="#f2f2f2", zorder=0)
    for b in bounds:
        ax.axhline(b, color="0.6", lw=0.8, ls=(0, (6, 6)), zorder=1)
    for b in (left, right):
        ax.axhline(b, color="0.3", lw=1.2, zorder=1)
    ax.set_xlim(*x_range)
    ax.set_ylim(right + 1.0, left - 1.0)


def _box(ax, x, y, length, width, heading=np.pi / 2, **kw):
    import matplotlib.patches as mpatches

    # road frame: x lateral, y longitudinal; plot: horizontal = y, vertical = x
    c, s = np.cos(heading), np.sin(heading)
    corners = np.array(
        [
            [0.5 * length, 0.5 * width],
            [0.5 * length, -0.5 * width],
            [-0.5 * length, -0.5 * width],
            [-0.5 * length, 0.5 * width],
        ]
    )
    # heading is measured from +x toward +y; the long axis is (c, s) in (x, y)
    px = x + corners[:, 0] * c - corners[:, 1] * s
    py = y + corners[:, 0] * s + corners[:, 1] * c
    ax.add_patch(mpatches.Polygon(np.stack((py, px), -1), closed=True, **kw))


def _panel(ax, result: PlanResult, i: int, cmap, norm, min_prob: float):
    sc = result.scene
    plan = result.future(result.lattice.position)[i]
    traj = result.prediction.traj[i]  # (M, K, 25, 5)
    prob = result.prediction.mode_prob[i]  # (M, K)
    first = result.scores.first_step[i]  # (M, K)
    y0 = sc.ego_state[3]
    far = max(
        60.0,
        float(plan[-1, 1] - y0) + 15.0,
        float(np.max(traj[..., 1] + sc.target_position[:, None, None, 1] - y0, initial=0.0)) + 10.0,
    )
    _road(ax, sc, (y0 - 40.0, y0 + far))
    for h in sc.target_history:
        ax.plot(h[:, 1], h[:, 0], color="0.55", lw=1.5, zorder=2)
    ax.plot(sc.ego_history[:, 1], sc.ego_history[:, 0], color="0.35", lw=2.0, zorder=2)
    for p, s in zip(sc.others_position, sc.others_size):
        _box(ax, p[0], p[1], s[0], s[1], fc="white", ec="0.7", lw=0.8, zorder=3)
    for p, s in zip(sc.target_position, sc.target_size):
        _box(ax, p[0], p[1], s[0], s[1], fc="0.8", ec="0.3", lw=1.0, zorder=3)
    _box(ax, sc.ego_state[0], y0, sc.ego_size[0], sc.ego_size[1], fc="#d62728", ec="k", lw=1.0, zorder=4)
    if sc.ego_future is not None:
        ax.plot(
            sc.ego_future[:, 1],
            sc.ego_future[:, 0],
            color="#1f77b4",
            lw=1.0,
            ls="--",
            zorder=3,
            label="recorded ego future",
        )
    ax.plot(plan[:, 1], plan[:, 0], color="#d62728", lw=2.0, marker="o", ms=2.5, zorder=5, label="candidate plan")
    t = _DT * np.arange(1, traj.shape[2] + 1)
    for m in range(traj.shape[0]):
        for k in range(traj.shape[1]):
            if prob[m, k] < min_prob:
                continue
            xs = traj[m, k, :, 0] + sc.target_position[m, 0]
            ys = traj[m, k, :, 1] + sc.target_position[m, 1]
            alpha = float(np.clip(0.25 + 0.75 * prob[m, k], 0.25, 1.0))
            ax.scatter(ys, xs, c=t, cmap=cmap, norm=norm, s=9, alpha=alpha, zorder=6, linewidths=0)
            if first[m, k] >= 0:
                s_ = int(first[m, k])
                ax.scatter([plan[s_, 1]], [plan[s_, 0]], marker="*", s=160, c="gold", edgecolors="k", zorder=8)
                ax.scatter([ys[s_]], [xs[s_]], marker="X", s=90, c="k", zorder=8)
    c = result.candidate(i)
    chosen = "  [chosen]" if c["chosen"] else ""
    hit = f", first collision {c['first_collision_s']:.1f} s" if c["collides"] else ", no collision"
    ax.set_title(
        f"#{i}: {describe_candidate(result, i)}{chosen}\ncost {c['cost']:.2f}  risk "
        f"{c['terms']['risk']:.2f}  progress {c['terms']['progress']:.0f} m{hit}",
        fontsize=9,
    )
    ax.set_ylabel("lateral [m]")


def what_if_figure(result: PlanResult, path=None, candidates=None, n_panels: int = 4, min_prob: float = 0.05):
    """A column of panels, one per candidate (default :func:`pick_candidates`): each shows what the predictor
    expects the targets to do if the ego drives that plan. Returns the matplotlib figure; saved to ``path``
    (PNG) when given."""
    matplotlib, plt = _mpl()
    if candidates is None:
        candidates = pick_candidates(result, n_panels)
    if not candidates:
        raise ValueError("no candidate plans to draw (the lattice kept none)")
    cmap = plt.get_cmap("viridis")
    norm = matplotlib.colors.Normalize(0.0, SPEC.horizon)
    fig, axes = plt.subplots(
        len(candidates), 1, figsize=(11, 2.1 * len(candidates) + 0.8), squeeze=False, constrained_layout=True
    )
    for ax, i in zip(axes[:, 0], candidates):
        _panel(ax, result, int(i), cmap, norm, min_prob)
    axes[-1, 0].set_xlabel("longitudinal [m]")
    axes[0, 0].legend(loc="upper left", fontsize=7, framealpha=0.8)
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=axes[:, 0].tolist(), shrink=0.6, label="prediction time [s]")
    kind = "conditional on each plan" if result.prediction.conditional else "one prediction for every plan"
    fig.suptitle(
        f"what-if planning, {getattr(result, 'model_name', 'predictor')} ({kind}); {result.n_candidates} candidates",
        fontsize=10,
    )
    if path is not None:
        from .._atomic import atomic_path

        with atomic_path(path) as part:
            fig.savefig(part, dpi=110, bbox_inches="tight")
        plt.close(fig)
    return fig


def animate_plan(result: PlanResult, path, candidate: "int | None" = None, fps: int = 5):
    """A GIF of candidate ``candidate`` (default: the chosen one) over its 5 s: the ego's box along the plan, each
    target's box at its most probable predicted mode, grey ghosts at the recorded futures when known."""
    matplotlib, plt = _mpl()
    from matplotlib.animation import FuncAnimation, PillowWriter

    i = result.choice if candidate is None else int(candidate)
    if i < 0:
        raise ValueError("no candidate plan to animate (the lattice kept none)")
    sc = result.scene
    plan = result.future(result.lattice.position)[i]
    heading = result.future(result.lattice.heading)[i]
    traj, prob = result.prediction.traj[i], result.prediction.mode_prob[i]
    best = prob.argmax(axis=1) if prob.size else np.zeros(0, dtype=int)
    means = traj[np.arange(traj.shape[0]), best, :, :2] + sc.target_position[:, None, :]  # (M, 25, 2)
    y0 = sc.ego_state[3]
    fig, ax = plt.subplots(figsize=(11, 2.6), constrained_layout=True)
    steps = plan.shape[0]

    def draw(s):
        ax.clear()
        centre = y0 if s == 0 else plan[s - 1, 1]
        _road(ax, sc, (centre - 40.0, centre + 70.0))
        ax.plot(plan[:, 1], plan[:, 0], color="#d62728", lw=1.0, alpha=0.5)
        if s == 0:
            ego_xy, ego_h, tg = (sc.ego_state[0], y0), np.pi / 2, sc.target_position
        else:
            ego_xy, ego_h, tg = plan[s - 1], heading[s - 1], means[:, s - 1]
        if sc.target_future is not None and s > 0:
            for p, size in zip(sc.target_future[:, s - 1], sc.target_size):
                if np.all(np.isfinite(p)):
                    _box(ax, p[0], p[1], size[0], size[1], fc="none", ec="0.6", ls="--", lw=0.8, zorder=3)
        for p, size in zip(tg, sc.target_size):
            _box(ax, p[0], p[1], size[0], size[1], fc="#9ecae1", ec="k", lw=0.8, zorder=4)
        _box(ax, ego_xy[0], ego_xy[1], sc.ego_size[0], sc.ego_size[1], ego_h, fc="#d62728", ec="k", lw=1.0, zorder=5)
        ax.set_title(
            f"t + {s * _DT:.1f} s   #{i}: {describe_candidate(result, i)} (predicted traffic: blue; recorded: dashed)",
            fontsize=9,
        )
        return []

    anim = FuncAnimation(fig, draw, frames=steps + 1, blit=False)
    from .._atomic import atomic_path

    with atomic_path(path) as part:
        anim.save(str(part), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return Path(path)
