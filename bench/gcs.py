#!/usr/bin/env python3
"""Ground-station benchmark: one dashboard update at 32, 254 and 1000 drones; telemetry-to-scene latency.

    python bench/gcs.py [--sizes 32,254,1000]

1. Server-side cost of one full redraw (tiles or table, clock, commands,
   links, events, plots, the batched fleet point cloud) with N drones in the
   registry, against the naive scene (one node per drone, each moved), in
   this process. No browser is connected: this is the server's share.
2. 32 drones sending status at 10 Hz over loopback sockets to a running
   ground station: the time from a status being sent to the redraw that puts
   it in the scene (median and 95th percentile).
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# This file's own folder comes first on sys.path, where `gcs` would be this script: put the project first.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(ROOT))

from choreography.compile import compile_show  # noqa: E402
from choreography.source import parse_show  # noqa: E402
from gcs.app import GroundStation  # noqa: E402
from link import _dialect as d  # noqa: E402
from link.clock import SystemClock  # noqa: E402
from link.keys import MasterKey  # noqa: E402
from link.udp import DroneEndpoint  # noqa: E402

def _load_make_show():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_show", ROOT / "bench" / "make_show.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.make_show


make_show = _load_make_show()

MASTER = MasterKey(1, bytes(range(32)))


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _status(n: int, t: float, p) -> object:
    return d.MAVLink_ns_fleet_status_message(int(t * 1000), int(p[0] * 1000), int(p[1] * 1000), int(p[2] * 1000),
                                             0, 0xABCDEF01, d.NS_LL_ARMED | d.NS_LL_PREFLIGHT_OK, 0, 24000, 30,
                                             d.NS_MODE_PATH, 18, 6, 0, [0] * 8)


def update_cost(n: int, show) -> None:
    async def main():
        gs = GroundStation(show, MASTER, SystemClock(), [("127.0.0.1", 0)], http_port=_port())
        await gs.start()
        rng = np.random.default_rng(0)
        for k in range(1, n + 1):
            gs.registry.on_status(k, _status(k, time.time(), rng.uniform(-30, 30, 3)))
        gs.redraw()
        t0 = time.perf_counter()
        for _ in range(20):
            for k in range(1, n + 1):
                gs.registry.on_status(k, _status(k, time.time(), rng.uniform(-30, 30, 3)))
            gs.redraw()
        ours = (time.perf_counter() - t0) / 20
        # Naive scene: one node per drone, each moved on every update.
        nodes = [gs.server.scene.add_icosphere(f"naive/{k}", radius=0.3, position=(0.0, 0.0, 0.0))
                 for k in range(n)]
        t0 = time.perf_counter()
        for _ in range(5):
            for node in nodes:
                node.position = tuple(rng.uniform(-30, 30, 3))
        naive = (time.perf_counter() - t0) / 5
        t0 = time.perf_counter()
        for _ in range(20):
            gs._draw_fleet()
        batched = (time.perf_counter() - t0) / 20
        gs.close()
        print(f"{n} drones: one full dashboard update {ours * 1e3:.1f} ms; fleet scene alone {batched * 1e3:.2f} ms "
              f"as one batched node vs {naive * 1e3:.1f} ms as {n} nodes ({naive / batched:.0f}x)")

    asyncio.run(main())


def latency(show) -> None:
    async def main():
        clock = SystemClock()
        gs = GroundStation(show, MASTER, clock, [("127.0.0.1", 0)], http_port=_port())
        await gs.start()
        samples: list[float] = []
        original = gs._draw_fleet

        def measured():
            original()
            now = time.time()
            for n, v in gs.registry.drones.items():
                if v.history and (n, v.history[-1][0]) not in seen:
                    seen.add((n, v.history[-1][0]))
                    samples.append(now - v.history[-1][0])

        seen: set = set()
        gs._draw_fleet = measured
        stop = asyncio.Event()
        task = asyncio.create_task(gs.run(stop))
        drones = [DroneEndpoint(MASTER.derive(k), clock, gs.link_addrs) for k in range(1, 33)]
        for dr in drones:
            await dr.start()
        for step in range(50):                       # 5 s at 10 Hz
            for k, dr in enumerate(drones, 1):
                dr.send([_status(k, time.time(), (k, 0.0, 20.0))])
            await asyncio.sleep(0.1)
        stop.set()
        await task
        for dr in drones:
            dr.close()
        a = np.array(samples) * 1e3
        print(f"32 drones x 10 Hz: telemetry-to-scene latency median {np.median(a):.0f} ms, "
              f"95th percentile {np.percentile(a, 95):.0f} ms, max {a.max():.0f} ms over {len(a)} statuses "
              "(redraw every 100 ms: a status waits for the next one)")

    asyncio.run(main())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="32,254,1000")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.sizes.split(",")):
            path = Path(tmp) / f"g{n}.toml"
            path.write_text(make_show(n, 2.0, 3))
            show = compile_show(parse_show(path))
            update_cost(n, show)
            if n == 32:
                latency(show)
    return 0


if __name__ == "__main__":
    sys.exit(main())
