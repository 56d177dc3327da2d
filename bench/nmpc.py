#!/usr/bin/env python3
"""NMPC benchmark: solve time per step of the paper's 2-UAV scenario, and what the show's fleet option costs.

    python bench/nmpc.py [--mean-speed 0.5]

2 UAVs: the waypoint scenario flown closed loop with each strategy (UAV 1
avoiding, UAV 2 the classical NMPC); CPU per step is both UAVs' solves, on
one core (BLAS held to one thread), against the 0.1 s sampling time. Naive
baselines in this process, on the constraint strategy: every solve started
cold (no warm start), and the solver rebuilt every step (no reuse).

The show: `shows/line6-shift.toml` with drone 5 stuck in the path of a
transition, emulated in batch with and without `--avoid nmpc` (the CPU it adds,
per NMPC solve); then `shows/singapore16.toml` with every drone flying its NMPC
plan at every tick (`AvoidanceParams.always`), which gives the drones per core
the fleet option sustains at real time.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from choreography.compile import compile_show  # noqa: E402
from choreography.source import parse_show  # noqa: E402
from onboard.batch import run_batch  # noqa: E402
from onboard.faults import parse_fault  # noqa: E402
from onboard.nmpc import Nmpc, NmpcParams  # noqa: E402
from onboard.params import AvoidanceParams  # noqa: E402
from onboard.vehicle import Fleet, FleetConfig  # noqa: E402
from onboard.nmpc.scenarios import paper_scenario  # noqa: E402
from onboard.nmpc.study import StudyConfig, simulate  # noqa: E402


class ColdNmpc(Nmpc):
    """Naive: forgets the previous solution before every solve."""

    def solve(self, *args, **kw):
        self.reset()
        return super().solve(*args, **kw)


class RebuiltNmpc:
    """Naive: builds the NLP and its solver again at every step."""

    def __init__(self, *args, **kw):
        self.args, self.kw = args, kw

    def solve(self, *args, **kw):
        cpu0 = time.process_time()
        plan = Nmpc(*self.args, **self.kw).solve(*args, **kw)
        return type(plan)(plan.u, plan.x, plan.inputs, plan.success, plan.status, plan.iterations,
                          time.process_time() - cpu0, plan.violation)


def two_uav(strategy: str, cfg: StudyConfig, make=Nmpc) -> dict:
    r = simulate(paper_scenario(cfg.mean_speed_mps), strategy, cfg, make_nmpc=make)
    step = r["trace"]["cpu_ms"].sum(axis=1)                         # both UAVs' solves per step
    return {"step_ms": step, "solve_ms": np.asarray(r["cpu_ms"]), "it": np.mean(r["iterations"]),
            "dmin": r["min_distance_m"]}


def show_demo() -> None:
    show = compile_show(parse_show(ROOT / "shows" / "line6-shift.toml"))
    faults = (parse_fault("5:stuck=15@19"),)
    out = {}
    for avoid in ("none", "nmpc"):
        rep = run_batch(show, list(range(1, 7)), FleetConfig(faults=faults, avoid=avoid))
        out[avoid] = rep
        av = rep.get("avoidance")
        extra = (f"; {av['solves']} solves at {av['cpu_per_solve_ms']:.2f} ms CPU (max {av['cpu_max_ms']:.1f}), "
                 f"{av['solver_failures']} failed" if av else "")
        print(f"line6-shift, drone 5 stuck 15 s, --avoid {avoid}: {rep['timing']['cpu_s']:.2f} s CPU for "
              f"{rep['timing']['simulated_s']:.0f} s ({rep['timing']['simulated_s'] / rep['timing']['cpu_s']:.1f}x "
              f"real time), flown separation {rep['min_separation_flown_m']:.2f} m{extra}")
    print(f"  avoidance costs {out['nmpc']['timing']['cpu_s'] / out['none']['timing']['cpu_s']:.2f}x the CPU of the "
          f"same run without it")


def fleet_always(seconds: float) -> None:
    show = compile_show(parse_show(ROOT / "shows" / "singapore16.toml"))
    t1 = 1.8e9
    cfg = FleetConfig(wind_mps=4.0, seed=1, avoid="nmpc", avoidance=AvoidanceParams(always=True))
    rows = {}
    for name, config in (("RPT only", FleetConfig(wind_mps=4.0, seed=1)), ("every drone on its NMPC", cfg)):
        fleet = Fleet(show, list(range(1, 17)), config, t1, t1 + show.segments.takeoff_end_s)
        while fleet.show_time_of(fleet.t) < 20.0:      # take-off, then on the way to the first formation
            fleet.step()
        cpu0 = time.process_time()
        steps = int(seconds / fleet.dt_ctrl)
        av0 = (fleet.avoidance.solves, fleet.avoidance.cpu_s, fleet.avoidance.failures) if fleet.avoidance else None
        for _ in range(steps):
            fleet.step()
        cpu = time.process_time() - cpu0
        rows[name] = cpu
        line = f"singapore16, 16 drones, {name}, show time 20-{20 + seconds:.0f} s: {seconds / cpu:.1f}x real time"
        if fleet.avoidance:
            solves = fleet.avoidance.solves - av0[0]
            per = (fleet.avoidance.cpu_s - av0[1]) / solves
            per_drone = cpu / seconds / 16
            line += (f"; {solves} solves at {per * 1e3:.2f} ms ({fleet.avoidance.failures - av0[2]} failed); "
                     f"{per_drone * 100:.1f}% of a core per drone: {1 / per_drone:.0f} drones per core at real time")
        print(line)
    print(f"  every drone on its NMPC costs {rows['every drone on its NMPC'] / rows['RPT only']:.1f}x the RPT-only fleet")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mean-speed", type=float, default=0.5)
    ap.add_argument("--fleet-seconds", type=float, default=10.0)
    args = ap.parse_args()
    cfg = StudyConfig(mean_speed_mps=args.mean_speed)
    dt_ms = cfg.params.dt_s * 1e3
    print(f"2 UAVs, waypoint scenario, horizon {cfg.params.horizon} x {cfg.params.dt_s} s, IPOPT, one core")
    print(f"{'strategy':<11}{'UAV 1 solve ms: mean':>22}{'median':>8}{'max':>8}{'iter':>6}"
          f"{'step ms (both) mean':>21}{'max':>8}{'x real time':>13}")
    results = {}
    for s in ("constraint", "cost", "corridor"):
        r = two_uav(s, cfg)
        results[s] = r
        print(f"{s:<11}{r['solve_ms'].mean():22.2f}{np.median(r['solve_ms']):8.2f}{r['solve_ms'].max():8.1f}"
              f"{r['it']:6.1f}{r['step_ms'].mean():21.2f}{r['step_ms'].max():8.1f}"
              f"{dt_ms / r['step_ms'].mean():12.1f}x")
    base = results["constraint"]["solve_ms"].mean()
    for name, make in (("cold start every solve", ColdNmpc), ("solver rebuilt every step", RebuiltNmpc)):
        r = two_uav("constraint", cfg, make)
        print(f"naive, {name}: constraint solve {r['solve_ms'].mean():.2f} ms mean "
              f"({r['solve_ms'].mean() / base:.2f}x the warm-started, reused solver), min distance {r['dmin']:.3f} m")
    worst = results["constraint"]["step_ms"].max()
    print(f"the 2-UAV constraint strategy: {dt_ms / results['constraint']['step_ms'].mean():.1f}x faster than real "
          f"time on average, slowest step {worst:.1f} ms of the {dt_ms:.0f} ms sampling time")
    show_demo()
    fleet_always(args.fleet_seconds)


if __name__ == "__main__":
    main()
