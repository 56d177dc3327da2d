#!/usr/bin/env python3
"""Emulator benchmark: batch speed for 16 and 100 drones, and the CPU of one live drone process.

    python bench/emulate.py [--seconds 60] [--live-seconds 8]
    python bench/emulate.py --trace FILE.npz


Batch: `shows/singapore16.toml` (16 drones) and `shows/grid100.toml` (100
drones), compiled here, flown for `--seconds` of simulated time in 4 m/s wind
on one core, from the path's start (take-off untimed; every drone airborne:
the mid-show cost); prints simulated seconds per wall
second (targets 20x and 5x) and per CPU second of the process (steadier on a busy machine)
against a naive per-drone loop (the same code with one drone at a time) run
in this process. Live: one `nightshow emulate --live` process at real time
against a ground endpoint here, its CPU share from the kernel's accounting.

`--trace FILE.npz`: a speed-up must not change what the fleet flies. This
flies a short seeded 16-drone run (take-off, 30 s of the path, faults that
send drones home, down and onto the backup GPS) and writes every drone's true
state at 10 Hz to FILE, or, when FILE exists (written before the change),
prints the largest difference against it and exits 1 if the runs differ in
shape, events or more than 1e-9 m.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from choreography.compile import compile_show  # noqa: E402
from choreography.showfile import write_show  # noqa: E402
from choreography.source import parse_show  # noqa: E402
from link.clock import SystemClock  # noqa: E402
from link.keys import init_master, load_master, provision_drone  # noqa: E402
from link.udp import GroundEndpoint  # noqa: E402
from onboard.vehicle import MODES, Fleet, FleetConfig  # noqa: E402


def batch(show, seconds: float, drones: list[int]) -> tuple[float, float]:
    """(simulated s per wall s, simulated s per CPU s of this process) over `seconds` from the path's start.

    The fleet starts in standby before t1 (first fixes, pre-flight) and takes off untimed; the timed part
    is the show itself, every drone airborne on its path (a parked or landing fleet is much cheaper).
    """
    t1 = 1.8e9
    fleet = Fleet(show, drones, FleetConfig(wind_mps=4.0, seed=1), t1, t1 + show.segments.takeoff_end_s)
    while fleet.t < t1 + show.segments.takeoff_end_s + 0.5:
        fleet.step()
    if not (fleet.mode == MODES.index("path")).all():
        raise SystemExit(f"{show.name}: not every drone is on its path after take-off (bench invalid)")
    steps = int(seconds / fleet.dt_ctrl)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        fleet.step()
    sim = steps * fleet.dt_ctrl
    return sim / (time.perf_counter() - t0), sim / (time.process_time() - c0)


TRACE_FAULTS = ("3:rtk_loss@20", "5:gust@22", "7:imu1_fail@21", "9:link_loss@18", "11:battery_low@25", "2:stuck@24",
                "13:rtk_jump@23", "4:gps_loss@26")
"""Faults of the trace run (show times, s): each precaution's route and the backup paths get flown."""


def trace(show, path: Path) -> int:
    """Fly the trace run and write it to `path`, or compare it with `path` (module docstring)."""
    from onboard.faults import parse_fault

    t1 = 1.8e9
    t2 = t1 + show.segments.takeoff_end_s
    config = FleetConfig(wind_mps=4.0, seed=2, faults=tuple(parse_fault(f) for f in TRACE_FAULTS))
    fleet = Fleet(show, list(range(1, show.n_drones + 1)), config, t1, t2)
    states, steps = [], 0
    while fleet.t < t2 + 30.0:
        if steps % 5 == 0:
            states.append(fleet.x.copy())
        fleet.step()
        steps += 1
    got = {"x": np.array(states), "kf_x": fleet.kf_x, "events": np.array(repr(fleet.events))}
    if not path.exists():
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **got)
        tmp.replace(path)
        print(f"trace: {got['x'].shape[0]} samples of {show.n_drones} drones written to {path}")
        return 0
    with np.load(path) as ref:
        if ref["x"].shape != got["x"].shape:
            print(f"trace: {got['x'].shape} samples here, {ref['x'].shape} in {path}")
            return 1
        diff = float(np.abs(ref["x"] - got["x"]).max())
        same_events = str(ref["events"]) == str(got["events"])
    print(f"trace: largest difference of the true states against {path}: {diff:.3g} "
          f"(events {'the same' if same_events else 'DIFFERENT'})")
    return 0 if diff <= 1e-9 and same_events else 1


def live_cpu(nshow: Path, seconds: float) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as tmp:
        init_master(Path(tmp) / "keys")
        key = provision_drone(Path(tmp) / "keys", 1)
        master = load_master(Path(tmp) / "keys")

        async def main():
            got = []
            ground = GroundEndpoint(master, SystemClock(), [("127.0.0.1", 0)], drones=[1],
                                    on_message=lambda s, m, link: got.append(m))
            (host, port), = await ground.start()
            proc = subprocess.Popen([sys.executable, "-m", "choreography.cli", "emulate", str(nshow), "--live",
                                     "--gcs", f"{host}:{port}", "--bind", "127.0.0.1", "--drone", "1", "--keys", str(key)],
                                    cwd=ROOT)
            while not got:                                 # start-up (imports) is not part of the steady state
                await asyncio.sleep(0.05)
            t0 = time.perf_counter()
            usage0 = _cpu(proc.pid)
            await asyncio.sleep(seconds)
            cpu = _cpu(proc.pid) - usage0
            wall = time.perf_counter() - t0
            n = len(got)
            proc.terminate()
            proc.wait()
            ground.close()
            return cpu / wall, n

        return asyncio.run(main())


def _cpu(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--live-seconds", type=float, default=8.0)
    parser.add_argument("--trace", type=Path, metavar="FILE.npz",
                        help="write a seeded 16-drone run's true states, or compare with them (no timing)")
    args = parser.parse_args()
    if args.trace is not None:
        return trace(compile_show(parse_show(ROOT / "shows" / "singapore16.toml")), args.trace)
    for name in ("singapore16", "grid100"):
        show = compile_show(parse_show(ROOT / "shows" / f"{name}.toml"))
        drones = list(range(1, show.n_drones + 1))
        fast, fast_cpu = batch(show, args.seconds, drones)
        naive_each, naive_cpu = batch(show, args.seconds / 4, [1])     # one drone at a time: N runs of this
        naive = naive_each / show.n_drones
        print(f"{name}: {show.n_drones} drones batch {fast:.1f}x real time ({fast_cpu:.1f}x per CPU second; "
              f"vectorised); one drone at a time {naive:.2f}x for the fleet ({naive_cpu / show.n_drones:.2f}x per CPU "
              f"second); ratio {fast / naive:.1f}x")
    with tempfile.TemporaryDirectory() as tmp:
        nshow = Path(tmp) / "s.nshow"
        write_show(compile_show(parse_show(ROOT / "shows" / "singapore16.toml")), nshow)
        share, n = live_cpu(nshow, args.live_seconds)
    print(f"live drone process at real time: {100 * share:.1f}% of one core ({n} messages received by the ground "
          f"in {args.live_seconds:g} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
