"""Golden outputs of every C++ kernel, computed by the NumPy twins (pip_native.reference) for small deterministic
inputs, for the C++ test driver (cpp/tests/driver.cpp): a build on another CPU (aarch64 under qemu, a portable
x86-64 build; tools/cross_aarch64.sh) is checked against an independent implementation, not against itself.

    python tools/golden_fixture.py            # (re)writes tests/data/golden/kernels.txt
    python tools/golden_fixture.py --check    # exit 3 if the committed file differs from what the twins give now

The file is text, one case per block: ``case KERNEL LABEL``, then one array per line, ``NAME TYPE ROWS COLS
VALUES...`` (TYPE ``f`` float64 written with repr, which round-trips exactly, or ``i`` int64; row-major, the C++
kernels' layout), then ``end``. Inputs are named as the C++ arguments; expected outputs start with ``want_``;
``tol`` (rtol, atol) is the float tolerance of the case, that of the parity test in tests/ (0 0: bit for bit).
"""

from __future__ import annotations

import argparse
import io
import math
import sys
from pathlib import Path

import numpy as np

from pip_native import reference as R
from pip_native.kernels.grid import GRID_KINDS
from pip_native.kernels.lattice import LatticeOptions
from pip_native.kernels.lattice import prepare as prepare_lattice
from pip_native.spec import SPEC

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "data" / "golden" / "kernels.txt"
OUT_OF_DATE = 3  # the exit status of --check when the file differs (other failures exit 1)
UNDECIDED = -2  # first_collision: a pair whose result a last-bit difference of cos/sin could flip; not compared


def short(a, decimals=3):
    """Random inputs rounded to a few decimals: the same coverage, a fixture a third of the size."""
    return np.round(a, decimals)


class Writer:
    def __init__(self):
        self.out = io.StringIO()
        self.out.write("# pip_native golden kernel outputs of the NumPy twins: written by tools/golden_fixture.py\n")

    def case(self, kernel: str, label: str, tol=(0.0, 0.0), **arrays):
        self.out.write(f"case {kernel} {label}\n")
        self.array("tol", np.array(tol, dtype=np.float64))
        for name, a in arrays.items():
            self.array(name, a)
        self.out.write("end\n")

    def array(self, name: str, a):
        a = np.asarray(a)
        if a.dtype == np.bool_:
            a = a.astype(np.int64)
        kind = "f" if np.issubdtype(a.dtype, np.floating) else "i"
        a = a.astype(np.float64 if kind == "f" else np.int64)
        if a.ndim == 0:
            a = a.reshape(1, 1)
        elif a.ndim == 1:
            a = a.reshape(-1, 1)
        elif a.ndim > 2:
            a = a.reshape(a.shape[0], -1)
        rows, cols = a.shape
        values = " ".join(repr(float(v)) if kind == "f" else str(int(v)) for v in a.ravel())
        self.out.write(f"{name} {kind} {rows} {cols}{' ' if values else ''}{values}\n")


def resample_cases(w: Writer, rng):
    for label, n_veh, rate in (("10hz", 4, 0.1), ("irregular", 3, None)):
        vehicle, time = [], []
        for v in range(n_veh):
            n = int(rng.integers(8, 30))
            if rate is None:
                t = np.cumsum(short(rng.uniform(0.03, 0.35, n))) + short(rng.uniform(0, 3))
                t[n // 2 :] += 0.8  # a gap longer than max_gap: the track splits
            else:
                t = rng.integers(0, 50) * rate + rate * np.arange(n)
            vehicle += [3 * v + 1] * n
            time += list(t)
        vehicle = np.array(vehicle, dtype=np.int64)
        time = np.array(time)
        values = short(rng.normal(0, 10, (vehicle.shape[0], 3)))
        discrete = rng.integers(1, 6, (vehicle.shape[0], 2))
        r = R.resample_tracks(vehicle, time, values, discrete, dt=SPEC.dt, max_gap=0.5)
        w.case(
            "resample_tracks",
            label,
            vehicle=vehicle,
            time=time,
            values=values,
            discrete=discrete,
            dt=SPEC.dt,
            max_gap=0.5,
            want_track=r.track,
            want_vehicle=r.vehicle,
            want_frame=r.frame,
            want_values=r.values,
            want_discrete=r.discrete,
        )


def track_table(rng, n_tracks=6):
    track, frame, lane, lon = [], [], [], []
    for k in range(n_tracks):
        n = int(rng.integers(5, 70))
        f0 = int(rng.integers(0, 40))
        track += [k] * n
        frame += list(range(f0, f0 + n))
        ln = np.full(n, int(rng.integers(2, 5)))
        for _ in range(int(rng.integers(0, 3))):  # lane changes both ways
            ln[int(rng.integers(0, n)) :] += int(rng.choice([-1, 1]))
        lane += list(ln)
        speed = np.clip(rng.uniform(5, 30) + np.cumsum(rng.normal(0, 1.5, n)), 0, None)
        if k % 2:
            speed[n // 2 :] *= 0.3  # a hard brake
        lon += list(short(np.cumsum(speed * SPEC.dt)))
    return (np.array(a, dtype=t) for a, t in ((track, np.int64), (frame, np.int64), (lane, np.int64), (lon, float)))


def sample_cases(w: Writer, rng):
    track, frame, lane, lon = track_table(rng)
    ext = R.track_extent(track, frame)
    w.case("track_extent", "six_tracks", track=track, frame=frame, want_before=ext.before, want_after=ext.after)
    for history, future, stride in ((SPEC.history_back, SPEC.future_steps, 1), (3, 4, 2)):
        rows = R.sample_index(track, frame, history, future, stride)
        w.case(
            "sample_index",
            f"h{history}_f{future}_s{stride}",
            track=track,
            frame=frame,
            history=history,
            future=future,
            stride=stride,
            want_rows=rows,
        )
    rows = np.arange(track.shape[0], dtype=np.int64)  # every row, track ends included
    for window, history, future in ((SPEC.lateral_window_steps, SPEC.history_back, SPEC.future_steps), (2, 3, 5)):
        lab = R.maneuver_labels(track, frame, lane, lon, rows, window, history, future, SPEC.brake_ratio)
        w.case(
            "maneuver_labels",
            f"w{window}_h{history}_f{future}",
            track=track,
            frame=frame,
            lane=lane,
            lon=lon,
            rows=rows,
            lateral_window=window,
            history=history,
            future=future,
            brake_ratio=SPEC.brake_ratio,
            want_lateral=lab.lateral,
            want_longitudinal=lab.longitudinal,
        )


def polynomial_cases(w: Writer, rng):
    future = SPEC.future_times()
    pip_knots = np.concatenate(([0.0], future[SPEC.plan_knots()]))  # the PiP plan: 6 knots, 25 steps
    odd_knots = np.sort(short(rng.uniform(0, 4, 9)))
    for derivative in (0, 1, 2):
        m = R.quintic_fit_matrix(odd_knots, future, derivative)
        w.case(
            "quintic_fit_matrix",
            f"d{derivative}",
            (1e-9, 1e-10),
            knots=odd_knots,
            eval=future,
            derivative=derivative,
            want=m,
        )
    for label, knots, dims, b, derivative in (
        ("pip_plan", pip_knots, 2, 7, 0),  # the fixed-size kernel (6 knots, 25 x 2 outputs)
        ("pip_plan_d1", pip_knots, 2, 3, 1),
        ("d1", odd_knots, 1, 4, 0),
        ("d3", odd_knots, 3, 3, 2),  # the generic loop
        ("d4", odd_knots, 4, 2, 1),
    ):
        wp = short(rng.normal(0, 20, (b, knots.shape[0], dims)))
        out = R.quintic_fit(knots, wp, future, derivative)
        out32 = R.quintic_fit(knots, wp, future, derivative, dtype=np.float32)
        w.case(
            "quintic_fit",
            label,
            (1e-9, 1e-9),
            knots=knots,
            waypoints=wp.reshape(b, -1),
            dims=dims,
            eval=future,
            derivative=derivative,
            want=out.reshape(b, -1),
            want_f32=out32.reshape(b, -1),
        )
    b = 6
    start = short(np.column_stack([rng.normal(0, 5, b), rng.normal(10, 5, b), rng.normal(0, 1, b)]))
    end = short(np.column_stack([rng.normal(30, 5, b), rng.normal(10, 5, b), rng.normal(0, 1, b)]))
    duration = short(rng.uniform(1, 6, b))
    q5 = R.quintic_bvp(start, end, duration)
    q4 = R.quartic_bvp(start, end[:, 1:], duration)
    w.case("quintic_bvp", "six", (1e-8, 1e-8), start=start, end=end, duration=duration, want=q5)
    w.case("quartic_bvp", "six", (1e-8, 1e-8), start=start, end=end[:, 1:], duration=duration, want=q4)
    times = np.linspace(0, 6, 13)
    for coeffs, name in ((q5, "quintic"), (q4, "quartic")):
        for derivative in (0, 1, 2):
            for held in (False, True):
                d = duration if held else np.zeros(0)
                w.case(
                    "poly_eval",
                    f"{name}_d{derivative}{'_held' if held else ''}",
                    (1e-9, 1e-9),
                    coeffs=coeffs,
                    times=times,
                    derivative=derivative,
                    duration=d,
                    want=R.poly_eval(coeffs, times, derivative, d if held else None),
                )


def collision_case(w: Writer, label, a, a_size, b, b_size, inflate, exact=False):
    want = R.first_collision(a, a_size, b, b_size, inflate)
    if not exact:
        # Pairs that a relative change of 1e-9 in the sizes flips: libm's cos/sin may differ in the last bit
        # between CPUs, so these are not compared (exact=True: headings whose cos/sin are exact, 0 here).
        for f in (1 - 1e-9, 1 + 1e-9):
            grown = None if inflate is None else np.asarray(inflate) * f
            other = R.first_collision(a, np.asarray(a_size) * f, b, np.asarray(b_size) * f, grown)
            want = np.where(other == want, want, UNDECIDED)
    p, t = a.shape[:2]
    per_plan = b.ndim == 4
    rows = p * b.shape[1] if per_plan else b.shape[0]
    if inflate is None:
        inf2 = np.zeros((0, 0))
    else:
        inf2 = np.asarray(inflate, dtype=np.float64).reshape(rows, -1)
    w.case(
        "first_collision",
        label,
        a_poses=a.reshape(p, -1),
        a_size=np.asarray(a_size, dtype=np.float64).reshape(-1, 2),
        b_poses=b.reshape(rows, -1),
        b_size=b_size,
        b_inflate=inf2,
        steps=t,
        per_plan=per_plan,
        want=want,
    )


def traffic(rng, n, t, spread):
    """n boxes driving along +y for t steps, headings near pi/2, starting within `spread` metres."""
    x0 = rng.uniform(-6, 6, n)
    y0 = rng.uniform(0, spread, n)
    v = rng.uniform(5, 25, n)
    steps = np.arange(t) * SPEC.dt
    heading = math.pi / 2 + rng.normal(0, 0.15, (n, t))
    x = x0[:, None] + rng.normal(0, 0.3, (n, 1)) * steps
    y = y0[:, None] + v[:, None] * steps
    return short(np.stack([x, y, heading], axis=-1), 4)


def collision_cases(w: Writer, rng):
    t = SPEC.future_steps  # several chunks of the shared-others bounding boxes, the last one partial
    a = traffic(rng, 10, t, 40.0)
    b = traffic(rng, 12, t, 60.0)
    b_size = short(np.column_stack([rng.uniform(3.5, 12, 12), rng.uniform(1.6, 2.6, 12)]))
    collision_case(w, "shared", a, [4.5, 1.8], b, b_size, None)
    collision_case(w, "shared_inflate", a, [4.5, 1.8], b, b_size, short(rng.uniform(0, 0.6, (12, t))))
    collision_case(w, "shared_inflate_lw", a, [4.5, 1.8], b, b_size, short(rng.uniform(0, 0.6, (12, t, 2))))
    a_size = short(np.column_stack([rng.uniform(3.5, 5, 10), rng.uniform(1.6, 2.0, 10)]))
    per = traffic(rng, 10 * 4, t, 60.0).reshape(10, 4, t, 3)
    collision_case(w, "per_plan", a, a_size, per, b_size[:4], short(rng.uniform(0, 0.4, (10, 4, t))))
    # Boxes that exactly touch (heading 0: exact cos/sin): closed boxes collide.
    ea = np.zeros((1, 3, 3))
    ea[0, :, 1] = [0.0, 1.0, 2.0]
    eb = np.zeros((3, 3, 3))
    eb[:, :, 0] = [[4.0], [4.0 + 1e-9], [2.0]]  # touching at x = 2 (half lengths 2 + 2), a hair apart, overlapping
    eb[:, :, 1] = [0.0, 1.0, 2.0]
    collision_case(w, "touching", ea, [4.0, 2.0], eb, np.array([[4.0, 2.0]] * 3), None, exact=True)


def probability_case(w: Writer, label, a, a_size, b, b_size, cov):
    p, t = a.shape[:2]
    per_plan = b.ndim == 4
    rows = p * b.shape[1] if per_plan else b.shape[0]
    want = R.collision_probability(a, a_size, b, b_size, cov)
    assert ((want > 0) & (want < 1)).any(), label  # the quadrature, not only the rejects
    w.case(
        "collision_probability",
        label,
        # libm's cos/sin may differ in the last bit between CPUs; a 6-sigma reject then changes a value by < 1e-8
        (1e-9, 1e-8),
        a_poses=a.reshape(p, -1),
        a_size=np.asarray(a_size, dtype=np.float64).reshape(-1, 2),
        b_poses=b.reshape(rows, -1),
        b_size=b_size,
        b_cov=cov.reshape(rows, -1),
        steps=t,
        per_plan=per_plan,
        want=want.reshape(p, -1),
    )


def probability_cases(w: Writer, rng):
    t = SPEC.future_steps
    a = traffic(rng, 6, t, 30.0)
    b = traffic(rng, 8, t, 40.0)
    b_size = short(np.column_stack([rng.uniform(3.5, 12, 8), rng.uniform(1.6, 2.6, 8)]))

    def cov(lead):
        grow = np.linspace(0.2, 1.0, t)
        return short(
            np.stack(
                [
                    rng.uniform(0.1, 1.0, lead + (1,)) * grow,
                    rng.uniform(0.3, 3.0, lead + (1,)) * grow,
                    np.broadcast_to(rng.uniform(-0.8, 0.8, lead + (1,)), lead + (t,)),
                ],
                axis=-1,
            )
        )

    probability_case(w, "shared", a, [4.5, 1.8], b, b_size, cov((8,)))
    a_size = short(np.column_stack([rng.uniform(3.5, 5, 6), rng.uniform(1.6, 2.0, 6)]))
    per = traffic(rng, 6 * 3, t, 40.0).reshape(6, 3, t, 3)
    probability_case(w, "per_plan", a, a_size, per, b_size[:3], cov((6, 3)))


def grid_cases(w: Writer, rng):
    _, _, cell_lon, cell_lat = GRID_KINDS["pip"]
    n = 400
    frame = rng.integers(0, 5, n)
    lane = rng.integers(1, 5, n)
    x = short((lane - 0.5) * 3.7 + rng.normal(0.0, 0.6, n))
    y = short(rng.uniform(0.0, 150.0, n))
    k = rng.integers(0, n, n // 4)  # rows exactly on cell borders relative to others
    y[k] = np.round(y[k] / cell_lon) * cell_lon
    k = rng.integers(0, n, n // 4)
    x[k] = np.round(x[k] / cell_lat) * cell_lat
    k = rng.integers(0, n, n // 8)
    j = rng.integers(0, n, k.shape[0])  # duplicates: same frame, same position (ties broken by row)
    frame[k], x[k], y[k] = frame[j], x[j], y[j]
    centres = rng.choice(n, 80, replace=False).astype(np.int64)
    wide = lane.copy()
    wide[lane == 4] = 2**40  # lane ids spanning more than int32: the 64-bit lane path
    for label, kind, ln, exclude, unique in (
        ("pip", "pip", None, True, True),
        ("pip_all", "pip", None, False, False),
        ("lane", "lane", lane, True, True),
        ("lane_all", "lane", lane, False, False),
        ("lane_wide", "lane", wide, True, True),
    ):
        n_lon, n_lat, c_lon, c_lat = GRID_KINDS[kind]
        g = R.place_on_grid(frame, x, y, centres, ln, kind=kind, exclude_centre_cell=exclude, unique=unique)
        w.case(
            "place_on_grid",
            label,
            frame=frame,
            x=x,
            y=y,
            lane=np.zeros(0, dtype=np.int64) if ln is None else ln,
            centres=centres,
            n_lon=n_lon,
            n_lat=n_lat,
            cell_lon=c_lon,
            cell_lat=c_lat,
            lane_mode=kind == "lane",
            exclude_centre_cell=exclude,
            unique=unique,
            want_query=g.query,
            want_other=g.other,
            want_cell=g.cell,
        )


def lattice_cases(w: Writer, rng):
    lanes = np.array([-3.7, 0.0, 3.7])
    road = (-5.55, 5.55)
    states = np.array(
        [
            [0.0, 0.0, 0.0, 0.0, 20.0, 0.0],  # still in the middle lane: duplicates
            [-3.2, 0.4, 0.1, 10.0, 4.0, -1.0],  # slow, left lane: negative speeds, off-road
            [3.0, -0.8, 0.3, 5.0, 31.0, 0.5],
        ]
    )
    for label, opts in (
        (
            "small",
            LatticeOptions(
                lateral_durations=(2.0, 4.0),
                speed_offsets=(-10.0, 0.0, 5.0),
                longitudinal_durations=(1.0, 3.0),
                steps=8,
            ),
        ),
        (
            "t0",
            LatticeOptions(
                lane_offsets=(0, 1),
                lateral_durations=(3.0,),
                speed_offsets=(-2.5, 2.5),
                steps=6,
                longitudinal_durations=(2.0,),
                include_t0=True,
            ),
        ),
    ):
        args, _ = prepare_lattice(states, lanes, None, road, opts)
        lat = R.plan_lattice(states, lanes, args.current_lane, road, opts)
        n = lat.heading.shape[0]
        w.case(
            "plan_lattice",
            label,
            (1e-12, 1e-12),
            state=states,
            current_lane=args.current_lane,
            lanes=lanes,
            road_left=road[0],
            road_right=road[1],
            lane_offsets=np.array(opts.lane_offsets, dtype=np.int64),
            lateral_durations=np.array(opts.lateral_durations),
            speed_offsets=np.array(opts.speed_offsets),
            longitudinal_durations=np.array(opts.longitudinal_durations),
            limits=np.array(
                [
                    opts.speed_max,
                    opts.lon_accel_min,
                    opts.lon_accel_max,
                    opts.lat_accel_max,
                    opts.lon_jerk_max,
                    opts.lat_jerk_max,
                    opts.road_margin,
                    opts.dt,
                ]
            ),
            steps=opts.steps,
            include_t0=opts.include_t0,
            want_times=lat.times,
            want_position=lat.position.reshape(n, -1),
            want_velocity=lat.velocity.reshape(n, -1),
            want_acceleration=lat.acceleration.reshape(n, -1),
            want_jerk=lat.jerk.reshape(n, -1),
            want_heading=lat.heading,
            want_state=lat.state,
            want_lane_offset=lat.lane_offset,
            want_target_lane=lat.target_lane,
            want_target_lateral=lat.target_lateral,
            want_lateral_duration=lat.lateral_duration,
            want_target_speed=lat.target_speed,
            want_longitudinal_duration=lat.longitudinal_duration,
            want_rejected=lat.rejected_per_state,
        )


def fixture() -> str:
    """The fixture's text: the same on every run (fixed seeds)."""
    w = Writer()
    rng = np.random.default_rng(20200816)
    resample_cases(w, rng)
    sample_cases(w, rng)
    polynomial_cases(w, rng)
    collision_cases(w, rng)
    grid_cases(w, rng)
    lattice_cases(w, rng)
    probability_cases(w, rng)  # last: the cases before it keep their random draws
    return w.out.getvalue()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="compare with the committed file instead of writing it")
    p.add_argument("--out", type=Path, default=FIXTURE)
    a = p.parse_args(argv)
    text = fixture()
    if a.check:
        if a.out.read_text() != text:
            print(f"{a.out} is out of date: run python tools/golden_fixture.py", file=sys.stderr)
            return OUT_OF_DATE
        return 0
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(f"wrote {a.out} ({len(text):,} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
