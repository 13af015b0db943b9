"""What-if figures of a planning cycle, in the style of the PiP paper's figures 4 and 5 (:data:`CAPTION` says
what is drawn how); and an animation of a plan against the predicted traffic. Where a lane ends, a black bar
across it and the lane beyond shaded.

The road runs left to right (longitudinal position on the horizontal axis); the lateral axis points down, so the
leftmost lane is on top, as seen from above when driving to the right.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..spec import SPEC
from .cost import first_past_lane_end
from .fallback import is_fallback
from .planner import PlanResult

__all__ = [
    "pick_candidates",
    "describe_candidate",
    "risk_label",
    "lane_end_time",
    "lane_edges",
    "what_if_figure",
    "animate_plan",
    "CAPTION",
]

_DT = SPEC.dt
#: below these the ego counts as centred in its lane [m], at a constant speed [m/s] / acceleration [m/s^2] (labels)
_STILL_LATERAL, _STILL_SPEED, _STILL_ACCEL = 0.05, 0.05, 0.05
#: what the what-if figures show, in words (for a report's caption)
CAPTION = (
    "the ego a red box (its history dark grey, its recorded future blue dashed), the candidate plan orange, the "
    "targets grey boxes with grey histories, other vehicles white boxes, the targets' predicted futures coloured "
    "by time (PiP predicts them anew for every candidate), a predicted collision as a gold star (ego) and a black "
    "cross (target) (modes below 5 % probability not drawn; P: the probability of the colliding modes of the "
    "target most likely hit), the end of a lane as a black bar with the lane beyond shaded; each panel's risk is split "
    "into its collision part and its lane-end part (driving past the end of the ego's lane counts like a "
    "collision then)"
)
#: colours: the ego's box, the candidate plan, the recorded ego future, predicted target boxes in the GIF
EGO_COLOUR, PLAN_COLOUR, RECORDED_COLOUR, PREDICTED_COLOUR = "#d62728", "#ff7f0e", "#1f77b4", "#9ecae1"


def _mpl():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return matplotlib, plt


def describe_candidate(result: PlanResult, i: int) -> str:
    """A short label of candidate ``i``: its lateral move and its speed change, with every parameter that makes
    it differ from its neighbours in the lattice (a re-centring's duration when the ego is off its lane's centre
    or moving sideways, a speed hold's duration when the ego accelerates), so that different plans get different
    labels. The braking fallback (:func:`~pip_native.planning.fallback.is_fallback`) is "brake to a stop
    (fallback)"."""
    lat = result.lattice
    off = int(lat.lane_offset[i])
    state = lat.states[lat.state[i]]
    x0, vx0, ax0, v0, a0 = (float(state[j]) for j in (0, 1, 2, 4, 5))
    if is_fallback(lat)[i]:
        return "brake to a stop (fallback)"
    if off != 0:
        move = f"change {'left' if off < 0 else 'right'} in {lat.lateral_duration[i]:.0f} s"
    elif abs(float(lat.target_lateral[i]) - x0) > _STILL_LATERAL or abs(vx0) > _STILL_SPEED or abs(ax0) > _STILL_ACCEL:
        move = f"keep lane, re-centre in {lat.lateral_duration[i]:.0f} s"
    else:
        move = "keep lane"
    dv = float(lat.target_speed[i]) - v0
    if abs(dv) < _STILL_SPEED:
        speed = "hold speed" + (f" in {lat.longitudinal_duration[i]:.0f} s" if abs(a0) > _STILL_ACCEL else "")
    else:
        speed = f"{'+' if dv > 0 else ''}{dv:.1f} m/s in {lat.longitudinal_duration[i]:.0f} s"
    return f"{move}, {speed}"


def pick_candidates(result: PlanResult, n: int = 4) -> list:
    """Up to ``n`` telling candidates: the chosen one, keeping lane and speed, the cheapest move to the left and
    to the right, and the cheapest hard brake (in that order of preference), then the next cheapest; no two with
    the same label (:func:`describe_candidate`)."""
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
    labels: set = set()

    def fresh(i) -> bool:  # not picked, and not a twin (the same label) of one picked
        return int(i) not in out and describe_candidate(result, int(i)) not in labels

    for g in groups:
        g = [int(i) for i in g if fresh(i)]
        if g:
            out.append(min(g, key=lambda i: cost[i]))
            labels.add(describe_candidate(result, out[-1]))
        if len(out) == n:
            break
    for i in np.argsort(cost, kind="stable"):  # fill with the next cheapest
        if len(out) >= n:
            break
        if fresh(i):
            out.append(int(i))
            labels.add(describe_candidate(result, int(i)))
    return out


def lane_edges(scene) -> np.ndarray:
    """(L, 2) each lane's (left, right) edge [m]: halfway to the next lane's centre, the road's bounds outside."""
    lanes = np.asarray(scene.lanes, dtype=np.float64)
    mids = 0.5 * (lanes[1:] + lanes[:-1])
    left, right = scene.road_bounds
    return np.stack((np.concatenate([[left], mids]), np.concatenate([mids, [right]])), axis=-1)


def _road(ax, scene, x_range, label_ends: bool = True):
    """The road (lanes dashed, bounds solid) over the longitudinal ``x_range``; where a lane ends
    (``scene.lane_ends``) a black bar across it and the lane beyond shaded, labelled "lane ends"."""
    left, right = scene.road_bounds
    edges = lane_edges(scene)
    ax.axhspan(left, right, color="#f2f2f2", zorder=0)
    for b in edges[1:, 0]:
        ax.axhline(b, color="0.6", lw=0.8, ls=(0, (6, 6)), zorder=1)
    for b in (left, right):
        ax.axhline(b, color="0.3", lw=1.2, zorder=1)
    ends = scene.lane_ends if scene.lane_ends is not None else np.full(edges.shape[0], np.inf)
    for (lo, hi), end in zip(edges, ends):
        if not np.isfinite(end) or end > x_range[1]:
            continue
        ax.fill_between([end, max(x_range[1], end)], lo, hi, color="0.8", zorder=1)
        ax.plot([end, end], [lo, hi], color="k", lw=3.0, zorder=2, solid_capstyle="butt")
        if label_ends:
            ax.annotate(
                f"lane ends ({end:.0f} m)" if end >= x_range[0] else f"lane ended ({end:.0f} m)",
                (max(end, x_range[0]), 0.5 * (lo + hi)),
                xytext=(4, 0),
                textcoords="offset points",
                va="center",
                ha="left",
                fontsize=7,
                zorder=9,
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
            )
    ax.set_xlim(*x_range)
    ax.set_ylim(right + 1.0, left - 1.0)


def lane_end_time(result: PlanResult, i: int) -> "float | None":
    """[s] when candidate ``i``'s front first passes the end of the lane its centre is in (the planner's lane-end
    rule, :func:`~pip_native.planning.score_plans`), None if it never does or the lane ends are unknown."""
    sc = result.scene
    if sc.lane_ends is None:
        return None
    plan = result.future(result.lattice.position)[i : i + 1]
    lanes = np.asarray(result.lattice.lanes, dtype=np.float64)
    first = int(first_past_lane_end(plan, lanes, np.asarray(sc.lane_ends, dtype=np.float64), float(sc.ego_size[0]))[0])
    return float(_DT * (first + 1)) if first >= 0 else None


def risk_label(result: PlanResult, i: int) -> str:
    """Candidate ``i``'s risk with its parts named: "risk 0.50 = collision 0.00 + lane end 0.50 (passes it at
    2.8 s)"; "collision risk 0.12" when it does not pass the end of a lane."""
    terms = result.candidate(i)["terms"]
    total, end = terms["risk"], terms.get("lane_end", 0.0)
    if end <= 0.0:
        return f"collision risk {total:.2f}"
    at = lane_end_time(result, i)
    when = f" at {at:.1f} s" if at is not None else ""
    return f"risk {total:.2f} = collision {total - end:.2f} + lane end {end:.2f} (passes it{when})"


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
    _box(ax, sc.ego_state[0], y0, sc.ego_size[0], sc.ego_size[1], fc=EGO_COLOUR, ec="k", lw=1.0, zorder=4)
    if sc.ego_future is not None:
        ax.plot(
            sc.ego_future[:, 1],
            sc.ego_future[:, 0],
            color=RECORDED_COLOUR,
            lw=1.0,
            ls="--",
            zorder=3,
            label="recorded ego future",
        )
    ax.plot(plan[:, 1], plan[:, 0], color=PLAN_COLOUR, lw=2.0, marker="o", ms=2.5, zorder=5, label="candidate plan")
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
    if c["collides"]:
        p_hit = float(np.max(np.where(first >= 0, prob, 0.0).sum(axis=1)))  # the likeliest target to be hit
        hit = f"collision predicted at {c['first_collision_s']:.1f} s (P {p_hit:.2f})"
    else:
        hit = "no predicted collision"
    ax.set_title(
        f"#{i}: {describe_candidate(result, i)}{chosen}\ncost {c['cost']:.2f} | {risk_label(result, i)} | "
        f"progress {c['terms']['progress']:.0f} m | {hit}",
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
        ax.plot(plan[:, 1], plan[:, 0], color=PLAN_COLOUR, lw=1.5, alpha=0.8)
        if s == 0:
            ego_xy, ego_h, tg = (sc.ego_state[0], y0), np.pi / 2, sc.target_position
        else:
            ego_xy, ego_h, tg = plan[s - 1], heading[s - 1], means[:, s - 1]
        if sc.target_future is not None and s > 0:
            for p, size in zip(sc.target_future[:, s - 1], sc.target_size):
                if np.all(np.isfinite(p)):
                    _box(ax, p[0], p[1], size[0], size[1], fc="none", ec="0.6", ls="--", lw=0.8, zorder=3)
        for p, size in zip(tg, sc.target_size):
            _box(ax, p[0], p[1], size[0], size[1], fc=PREDICTED_COLOUR, ec="k", lw=0.8, zorder=4)
        _box(ax, ego_xy[0], ego_xy[1], sc.ego_size[0], sc.ego_size[1], ego_h, fc=EGO_COLOUR, ec="k", lw=1.0, zorder=5)
        ax.set_title(
            f"t + {s * _DT:.1f} s   #{i}: {describe_candidate(result, i)}   ego red, its plan orange; targets at "
            "their most probable predicted mode blue, recorded dashed",
            fontsize=9,
        )
        ax.set_xlabel("longitudinal [m]")
        ax.set_ylabel("lateral [m]")
        return []

    anim = FuncAnimation(fig, draw, frames=steps + 1, blit=False)
    from .._atomic import atomic_path

    with atomic_path(path) as part:
        anim.save(str(part), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return Path(path)
