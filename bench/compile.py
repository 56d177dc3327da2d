#!/usr/bin/env python3
"""Compile-time benchmark: 16, 100 and 1000 drones, 10-minute shows, 20 formations.

    python bench/compile.py [--sizes 16,100,1000] [--minutes 10] [--formations 20]

Prints, per size: parse and compile wall time with each stage's share, the
show alone and its contingency plan side by side; then, on the same show's
transitions, the assignment on raw, centroid-shifted and Bures-rewritten
costs (the default; `--assignment-only` runs just this, on the generated
shapes sharing one centre, at 100 and 1000 drones by `--sizes 100,1000`), and
the exact closed-form separation check against the naive check (all pairs at
every frame of `show.rate`); and, on some of the plan's departures, its
Bernstein-bounded route proof against the naive one (every route against
every drone at every frame of `show.rate`), all run here. Targets: 16 drones
under 1 s, 1000 drones under 30 s on 2 cores, and the plan under 30 s more.
"""

from __future__ import annotations

import argparse
import os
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
from make_show import formation_points, make_show  # noqa: E402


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
    _bench_broad_phase(show)

    transitions = _transitions(src, show, n)
    bench_assignment(n, transitions)
    pairs = [(start, goals) for label, start, goals in transitions if label == "formation transitions"]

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


def _transitions(src, show, n: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(label, starts, goals) of the show's full-fleet transitions: take-off -> first formation, then each pair."""
    out = [("take-off -> first formation", show.positions_at(show.segments.takeoff_end_s),
            shape_points(src.formations[0].shape))]
    for a, b in zip(src.formations, src.formations[1:]):
        goals = shape_points(b.shape)
        if len(goals) == n:
            out.append(("formation transitions", show.positions_at(a.at_s), goals))
    return [t for t in out if len(t[2]) == n]


def _shared_centre_transitions(n: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The generated show's shape sequence, all on one centre, without compiling it."""
    shapes = formation_points(n)
    names = list(shapes)
    centre = np.array([0.0, 0.0, 30.0])
    return [("formation transitions", shapes[a] + centre, shapes[b] + centre)
            for a, b in zip(names, names[1:] + names[:1])]


def bench_assignment(n: int, transitions: list[tuple[str, np.ndarray, np.ndarray]]) -> None:
    """Dense scipy on raw costs, on centroid-shifted costs, and on the Bures-rewritten costs, side by side.

    All three are `linear_sum_assignment` on costs differing by row and
    column terms only, so they must reach the same optimum (asserted); CPU
    seconds, summed per group of transitions.
    """
    cols = int(np.ceil(np.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(cols) * 3.0, np.arange(cols) * 3.0, [0.0]), -1).reshape(-1, 3)[:n]
    transitions = transitions + [("grid -> translated grid", grid, grid + np.array([50.0, -30.0, 20.0]))]
    groups: dict[str, list[float]] = {}
    for label, start, goals in transitions:
        spent = []
        costs = []
        for kwargs in ({"centroid_shift": False}, {"transport": False}, {"transport": True}):
            t0 = time.process_time()
            perm = assign_slots(start, goals, **kwargs)
            spent.append(time.process_time() - t0)
            costs.append(float(np.sum((start - goals[perm]) ** 2)))
        assert max(costs) - min(costs) <= 1e-9 * (1 + min(costs)), f"{label}: optima differ: {costs}"
        g = groups.setdefault(label, [0.0, 0.0, 0.0, 0])
        for k in range(3):
            g[k] += spent[k]
        g[3] += 1
    for label, (raw, shifted, rewritten, count) in groups.items():
        print(f"  assignment, {n} drones, {count} x {label}: dense raw costs {raw * 1e3:.0f} ms, centroid-shifted "
              f"{shifted * 1e3:.0f} ms, Bures-rewritten {rewritten * 1e3:.0f} ms CPU; ratio {raw / rewritten:.1f}x "
              f"against raw, {shifted / rewritten:.1f}x against shifted (same optimum)")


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


def _broad_phase_per_step(lo, hi, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The previous broad phase, kept as the baseline: one k-d tree per step (self check, every path)."""
    from scipy.spatial import cKDTree

    from choreography.contingency.clearance import GROUND_Z_M

    c, w = (lo + hi) / 2, (hi - lo) / 2
    air = hi[..., 2] > GROUND_Z_M
    ks, iis, jjs = [], [], []
    for k in range(len(c)):
        ia = np.nonzero(air[k])[0]
        if len(ia) < 2:
            continue
        r = radius + 2 * float(w[k, ia].max())
        pairs = cKDTree(c[k, ia]).query_pairs(r, p=np.inf, output_type="ndarray")
        if not len(pairs):
            continue
        pi, pj = ia[pairs[:, 0]], ia[pairs[:, 1]]
        gap = np.maximum(0.0, np.abs(c[k, pi] - c[k, pj]) - w[k, pi] - w[k, pj])
        near = np.einsum("mx,mx->m", gap, gap) < radius ** 2
        ks.append(np.full(int(near.sum()), k))
        iis.append(np.minimum(pi, pj)[near])
        jjs.append(np.maximum(pi, pj)[near])
    return np.concatenate(ks), np.concatenate(iis), np.concatenate(jjs)


def _bench_broad_phase(show) -> None:
    """The proofs' broad phase on the whole show (every pair, every step of the plan's global grid): k-d
    trees over many steps at once against one tree per step, same candidates (asserted); CPU seconds."""
    from choreography.contingency import clearance
    from choreography.contingency.proof import Nominal

    g = Nominal(show).global_set
    lo, hi = g.boxes()
    n_k, n = lo.shape[:2]
    radius = show.contingency.separation_m
    t0 = time.process_time()
    got = clearance.box_candidates(lo, hi, lo, hi, radius, np.zeros((n_k, n)), True, False, np.ones(n, dtype=bool))
    fast = time.process_time() - t0
    t0 = time.process_time()
    want = _broad_phase_per_step(lo, hi, radius)
    slow = time.process_time() - t0
    key = lambda kij: sorted(zip(*(x.tolist() for x in kij)))                 # noqa: E731
    assert key(got) == key(want), "broad phases differ"
    path = "all pairs at once" if n * n <= clearance._DENSE_PAIRS else "k-d trees over many steps"
    print(f"  plan broad phase over the whole show ({n_k} steps, {len(got[0])} candidate pairs): {path} "
          f"{fast:.3f} s, one k-d tree per step {slow:.3f} s CPU, ratio {slow / max(fast, 1e-9):.1f}x")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="16,100,1000")
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--formations", type=int, default=20)
    parser.add_argument("--assignment-only", action="store_true",
                        help="only the assignment comparison, on the generated shapes sharing one centre, "
                             "without compiling")
    args = parser.parse_args()
    if args.assignment_only:
        print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        for n in (int(x) for x in args.sizes.split(",")):
            bench_assignment(n, _shared_centre_transitions(n))
        return 0
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.sizes.split(",")):
            bench_size(n, args.minutes, args.formations, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
