#!/usr/bin/env python3
"""The live loop's wake period: CPU per control step of many one-drone processes sharing the cores.

    python bench/live_bursts.py [--procs 16] [--seconds 12] [--speed 4]

Starts `--procs` processes, each stepping a one-drone `Fleet` of the bundled
show (compiled here) on a `--speed` clock the way `onboard.live` does: wake,
run the steps that are due, sleep. Prints the mean process CPU per control
step for wakes every control step's worth of wall time at that speed, every
20 ms (the earlier live loop) and every `onboard.live.WAKE_S` (the live loop
now, phases spread over the period), and the ratio of the first to the last.
Woken processes step slower than a warm loop (their caches are cold), so
fewer, longer bursts cost less; the rehearsal's drone load follows from it.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from choreography.compile import compile_show  # noqa: E402
from choreography.source import parse_show  # noqa: E402
from onboard.live import WAKE_S  # noqa: E402
from onboard.vehicle import MODES, Fleet, FleetConfig  # noqa: E402


def _worker(show, drone: int, wake_s: float, phase: float, speed: float, seconds: float, out) -> None:
    t1 = 1000.0
    fleet = Fleet(show, [drone], FleetConfig(wind_mps=4.0, seed=drone), t1,
                  t1 + show.segments.takeoff_end_s + 2)   # standby from t1 - 10 s: first fix, pre-flight
    while fleet.utc()[0] < t1 + 20:                      # warm up into the path, untimed
        fleet.step()
    if MODES[fleet.mode[0]] != "path":
        raise SystemExit(f"drone {drone} is in {MODES[fleet.mode[0]]}, not on its path (bench invalid)")
    start_wall, start_sim = time.monotonic(), fleet.t
    cpu, steps = 0.0, 0
    while time.monotonic() - start_wall < seconds:
        now = start_sim + (time.monotonic() - start_wall) * speed
        c = time.process_time()
        n = 0
        while fleet.t + fleet.dt_ctrl <= now:
            fleet.step()
            n += 1
        if n:
            cpu += time.process_time() - c
            steps += n
        wall = time.monotonic()
        time.sleep(max((math.floor((wall - phase) / wake_s) + 1) * wake_s + phase - wall, 0.0))
    out.put(cpu / max(steps, 1))


def run(show, procs: int, wake_s: float, speed: float, seconds: float) -> float:
    """Mean CPU per step, ms, of `procs` processes waking every `wake_s` at spread phases."""
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    ps = [ctx.Process(target=_worker, args=(show, 1 + k % show.n_drones, wake_s, (k * 0.6180339887) % 1.0 * wake_s,
                                            speed, seconds, q)) for k in range(procs)]
    for p in ps:
        p.start()
    per_step = [q.get() for _ in ps]
    for p in ps:
        p.join()
    return 1000 * sum(per_step) / len(per_step)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--procs", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--speed", type=float, default=4.0)
    args = ap.parse_args()
    show = compile_show(parse_show(ROOT / "shows" / "singapore16.toml"))
    step_s = 0.02 / args.speed
    figures = {}
    wakes = ((f"one step ({step_s * 1000:.0f} ms)", step_s), ("20 ms", 0.02), (f"{WAKE_S * 1000:.0f} ms", WAKE_S))
    for label, wake in wakes:
        figures[label] = run(show, args.procs, wake, args.speed, args.seconds)
        print(f"{args.procs} one-drone processes at {args.speed:g}x, a wake every {label}: "
              f"{figures[label]:.3f} ms of CPU per control step "
              f"({figures[label] / 1000 * 50 * args.speed * args.procs:.2f} cores)", flush=True)
    first, last = list(figures.values())[0], list(figures.values())[-1]
    print(f"wake every {WAKE_S * 1000:.0f} ms against every step: {first / last:.2f}x less CPU per step")


if __name__ == "__main__":
    main()
