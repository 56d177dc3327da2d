#!/usr/bin/env python3
"""NMPC benchmark: solve time per step of the paper's 2-UAV scenario, and what the show's fleet option costs.

    python bench/nmpc.py [--mean-speed 0.5]

2 UAVs: the waypoint scenario flown closed loop with each strategy (UAV 1
avoiding, UAV 2 the classical NMPC); CPU per step is both UAVs' solves, on
one core (BLAS held to one thread), against the 0.1 s sampling time. Naive
baselines in this process, on the constraint strategy: every solve started
cold (no warm start), and the solver rebuilt every step (no reuse).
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

from onboard.nmpc import Nmpc, NmpcParams  # noqa: E402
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mean-speed", type=float, default=0.5)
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


if __name__ == "__main__":
    main()
