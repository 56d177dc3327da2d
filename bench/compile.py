#!/usr/bin/env python3
"""Compile-time benchmark: 16, 100 and 1000 drones, 10-minute shows, 20 formations.

    python bench/compile.py [--sizes 16,100,1000] [--minutes 10] [--formations 20]

Prints, per size: parse and compile wall time with each stage's share, the
show alone and its contingency plan side by side; then, on the same show's
transitions, the centroid-shifted assignment against the raw-cost one, and
the exact closed-form separation check against the naive check (all pairs at
every frame of `show.rate`); and, on some of the plan's departures, its
Bernstein-bounded route proof against the naive one (every route against
every drone at every frame of `show.rate`), all run here. Targets: 16 drones
under 1 s, 1000 drones under 30 s on 2 cores, and the plan under 30 s more.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from choreography.assignment import assign_slots  # noqa: E402
from choreography.compile import StageTimes, compile_show  # noqa: E402
from choreography.formations import shape_points  # noqa: E402
from choreography.separation import check_lines  # noqa: E402
from choreography.showfile import encode_show  # noqa: E402
from choreography.source import parse_show  # noqa: E402
from choreography.trajectories import plan_progress  # noqa: E402
from make_show import make_show  # noqa: E402


def naive_separation(start: np.ndarray, delta: np.ndarray, prog, rate_hz: float, max_frames: int) -> tuple[float, int]:
    """All pairs at every frame. Returns (seconds for the whole transition, frames), timing at most max_frames."""
    n = len(start)
    i, j = np.triu_indices(n, 1)
    frames = max(1, int(prog.duration_s * rate_hz))
    timed = min(frames, max_frames)
    t = np.linspace(0.0, prog.duration_s, frames)[:timed]
    s = prog.evaluate(t)
    t0 = time.perf_counter()
    worst = np.inf
    for sk in s:
        p = start + sk * delta
        d = np.linalg.norm(p[i] - p[j], axis=1)
        worst = min(worst, float(d.min()))
    elapsed = time.perf_counter() - t0
    return elapsed * frames / timed, frames


def bench_size(n: int, minutes: float, n_form: int, workdir: Path) -> None:
    src_path = workdir / f"gen{n}.toml"
    src_path.write_text(make_show(n, minutes, n_form))
    t0 = time.perf_counter()
    src = parse_show(src_path)
    t_parse = time.perf_counter() - t0
    # Stages in CPU seconds of this process: on a shared machine its wall time mostly measures the others.
    times = StageTimes(clock=time.process_time)
    t0, c0 = time.perf_counter(), time.process_time()
    show = compile_show(src, times=times)
    t_compile, c_compile = time.perf_counter() - t0, time.process_time() - c0
    t0 = time.perf_counter()
    data = encode_show(show)
    t_write = time.perf_counter() - t0
    total = t_parse + t_compile + t_write
    print(f"\n{n} drones, {len(src.formations)} formations, {show.duration_s:.0f} s show: "
          f"{total:.2f} s total (parse {t_parse:.2f} s, compile {t_compile:.2f} s, "
          f"encode {t_write:.2f} s, {len(data) / 1e6:.1f} MB)")
    stages = dict(sorted(times.seconds.items(), key=lambda kv: -kv[1]))
    other = c_compile - sum(stages.values())
    print(f"  compile: {c_compile:.2f} s of CPU")
    for name, sec in list(stages.items()) + [("other", other)]:
        print(f"  {name:<12} {sec:7.3f} s  {100 * sec / c_compile:5.1f}% of compile CPU")
    plan_s = times.seconds.get("contingency", 0.0)
    plan = show.contingency
    print(f"  CPU: show alone {c_compile - plan_s:.2f} s, contingency plan {plan_s:.2f} s more "
          f"({len(plan.return_windows)} + {len(plan.landing_windows)} windows, {len(plan.departures)} departures, "
          f"{len(plan.shapes)} route shapes, {len(plan.descent_risk)} descent-risk stretches)")
    _bench_plan_proof(show)

    # Assignment, both ways of building the costs: the take-off transition (pad grid off to one
    # side -> first formation: centroids far apart) and the formation-to-formation transitions
    # (all centred on the same point here, so the shift has little to remove).
    pairs = []
    for a, b in zip(src.formations, src.formations[1:]):
        start = show.positions_at(a.at_s)
        goals = shape_points(b.shape)
        if len(goals) == n:
            pairs.append((start, goals))
    first = (show.positions_at(show.segments.takeoff_end_s), shape_points(src.formations[0].shape))
    cols = int(np.ceil(np.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(cols) * 3.0, np.arange(cols) * 3.0, [0.0]), -1).reshape(-1, 3)[:n]
    moved = (grid, grid + np.array([50.0, -30.0, 20.0]))
    for label, group in (("take-off -> first formation", [first]), (f"{len(pairs)} formation transitions", pairs),
                         ("grid -> translated grid", [moved])):
        fast = slow = 0.0
        for start, goals in group:
            if len(goals) != n:
                continue
            t0 = time.perf_counter()
            p1 = assign_slots(start, goals, centroid_shift=True)
            fast += time.perf_counter() - t0
            t0 = time.perf_counter()
            p2 = assign_slots(start, goals, centroid_shift=False)
            slow += time.perf_counter() - t0
            c1 = np.sum((start - goals[p1]) ** 2)
            c2 = np.sum((start - goals[p2]) ** 2)
            assert abs(c1 - c2) <= 1e-6 * (1 + c2), "centroid shift changed the optimum"
        if fast > 0:
            print(f"  assignment, {label}: centroid-shifted {fast * 1e3:.1f} ms, raw costs {slow * 1e3:.1f} ms, "
                  f"ratio {slow / fast:.1f}x (same optimum)")

    # Separation: exact closed form vs every pair at every frame, on the same transitions.
    exact = naive = 0.0
    frames_total = 0
    for start, goals in pairs:
        goals = goals[assign_slots(start, goals)]
        delta = goals - start
        prog = plan_progress(delta, src.vehicle)
        t0 = time.perf_counter()
        check_lines(start, delta, src.safety.min_separation, prog.time_at)
        exact += time.perf_counter() - t0
        sec, frames = naive_separation(start, delta, prog, src.show.rate_hz, max_frames=40 if n > 200 else 400)
        naive += sec
        frames_total += frames
    if pairs:
        note = " (naive timed on up to 40 frames per transition, scaled)" if n > 200 else ""
        print(f"  separation over {len(pairs)} transitions: exact {exact:.3f} s, naive all-pairs at "
              f"{src.show.rate_hz:g} Hz ({frames_total} frames) {naive:.2f} s, ratio {naive / exact:.0f}x{note}")


def _bench_plan_proof(show, n_departures: int = 3) -> None:
    """The plan's route proof against naive sampling, on a few of its departures."""
    from choreography.contingency.proof import Nominal, prove_departure, route_set

    nominal = Nominal(show)
    plan = show.contingency
    picked = plan.departures[:: max(1, len(plan.departures) // n_departures)][:n_departures]
    fast = naive = 0.0
    for dep in picked:
        shape = plan.shapes[dep.shape]
        t0 = time.perf_counter()
        prove_departure(nominal, dep.kind, dep.depart_s, shape, plan.separation_m)
        fast += time.perf_counter() - t0
        breaks, coeffs = route_set(nominal, shape, dep.depart_s)
        t = np.arange(breaks[0], breaks[-1], 1.0 / show.rate_hz)
        t0 = time.perf_counter()
        k = np.clip(np.searchsorted(breaks, t, side="right") - 1, 0, len(breaks) - 2)
        timed = t[: min(len(t), 200)]
        for tk, kk in zip(timed, k):
            tau = tk - breaks[kk]
            r = sum(coeffs[m, kk] * tau ** (5 - m) for m in range(6))                     # (N, 3) routes
            p = nominal.state(float(tk), 1)[0]                                             # (N, 3) the show
            d = np.linalg.norm(r[:, None] - p[None], axis=-1)
            np.fill_diagonal(d, np.inf)
            d.min()
        naive += (time.perf_counter() - t0) * len(t) / max(len(timed), 1)
    print(f"  plan proof on {len(picked)} departures: Bernstein-bounded {fast:.2f} s (continuous time), naive "
          f"every route against every drone at {show.rate_hz:g} Hz {naive:.2f} s (frames only, proves nothing "
          f"between them), ratio {naive / fast:.1f}x")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="16,100,1000")
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--formations", type=int, default=20)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.sizes.split(",")):
            bench_size(n, args.minutes, args.formations, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
