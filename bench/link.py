#!/usr/bin/env python3
"""Link benchmark: what encryption adds to MAVLink, and a ground endpoint's CPU at 254 drones x 10 Hz.

    python bench/link.py [--n 20000]

1. Per status message: pack + encrypt + decrypt + parse (our path: MavCodec
   and SecureChannel) against plain pymavlink pack + parse, in this process;
   prints messages per second for both, the ratio, and the crypto's share.
2. A ground endpoint's receive pipeline (header, replay window, AES-GCM open,
   MAVLink parse, per-link stats) fed 254 drones' datagrams: the time per
   datagram times 2540 per second is its CPU share of one core. Then the same
   over real loopback sockets for 3 s, measuring this process's CPU time.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from link import _dialect as d  # noqa: E402
from link.channel import SecureChannel, SendCounter  # noqa: E402
from link.clock import SystemClock  # noqa: E402
from link.keys import MasterKey  # noqa: E402
from link.mavlink import MavCodec  # noqa: E402
from link.udp import DroneEndpoint, GroundEndpoint, Receiver  # noqa: E402

MASTER = MasterKey(1, bytes(range(32)))


def status(k: int):
    return d.MAVLink_ns_fleet_status_message(1_800_000_000_000 + k, 1234, -5678, 30123, -250, 0xDEADBEEF,
                                             0x2001, 9000, 24100, 35, 4, 17, 6, 0, [1, 2, 3, 4, 5, 6, 7, 8])


def bench_codec(n: int) -> None:
    keys = MASTER.derive(7)
    tx_ch = SecureChannel(7, 1, keys.up, keys.down, SendCounter())
    rx_ch = SecureChannel(0, 1, keys.down, keys.up, SendCounter())
    codec = MavCodec(7)
    msgs = [status(k) for k in range(n)]

    plain_tx = d.MAVLink(None, srcSystem=7, srcComponent=1)
    t0 = time.perf_counter()
    for m in msgs:
        plain_rx = d.MAVLink(None)
        plain_rx.parse_buffer(m.pack(plain_tx))
    plain = time.perf_counter() - t0

    t0 = time.perf_counter()
    for m in msgs:
        _, frames = rx_ch.open(tx_ch.seal(codec.pack(m)))
        codec.parse(frames)
    ours = time.perf_counter() - t0

    t0 = time.perf_counter()
    blobs = [codec.pack(m) for m in msgs]
    t_pack = time.perf_counter() - t0
    t0 = time.perf_counter()
    for b in blobs:
        rx_ch.open(tx_ch.seal(b))
    crypto = time.perf_counter() - t0
    print(f"status message, {n} times:")
    print(f"  plain pymavlink pack+parse      {n / plain:9.0f} msg/s ({plain / n * 1e6:.1f} us each)")
    print(f"  pack+encrypt+decrypt+parse      {n / ours:9.0f} msg/s ({ours / n * 1e6:.1f} us each), "
          f"ratio {ours / plain:.2f}x the plain cost")
    print(f"  of which seal+open (AES-128-GCM, header, replay window) {crypto / n * 1e6:.1f} us: "
          f"{100 * crypto / plain:.0f}% of the plain MAVLink cost (pack alone {t_pack / n * 1e6:.1f} us)")


def bench_ground(seconds: float = 3.0) -> None:
    n_drones = 254
    channels = {i: SecureChannel(0, 1, MASTER.derive(i).down, MASTER.derive(i).up, SendCounter())
                for i in range(1, n_drones + 1)}
    senders = {i: SecureChannel(i, 1, MASTER.derive(i).up, MASTER.derive(i).down, SendCounter())
               for i in range(1, n_drones + 1)}
    codecs = {i: MavCodec(i) for i in senders}
    dgs = [senders[i].seal(codecs[i].pack(status(k))) for k in range(10) for i in senders]
    rx = Receiver(channels.get, SystemClock(), 2)
    t0 = time.perf_counter()
    for dg in dgs:
        rx.handle(dg, 0)
    per = (time.perf_counter() - t0) / len(dgs)
    print(f"ground receive pipeline: {per * 1e6:.1f} us per datagram -> {100 * per * 2540:.1f}% of one core "
          f"for 254 drones x 10 Hz")

    async def sockets():
        clock = SystemClock()
        ground = GroundEndpoint(MASTER, clock, [("127.0.0.1", 0)])
        addrs = await ground.start()
        drones = [DroneEndpoint(MASTER.derive(i), clock, addrs) for i in range(1, n_drones + 1)]
        for dr in drones:
            await dr.start()
        packed = [[dr.codec.pack(status(k)) for k in range(int(seconds * 10))] for dr in drones]
        # Senders' sealing is done up front so the measured CPU is the receiving side's.
        sealed = [[dr._channel.seal(p) for p in ps] for dr, ps in zip(drones, packed)]
        cpu0, wall0 = time.process_time(), time.perf_counter()
        for k in range(int(seconds * 10)):
            for dr, s in zip(drones, sealed):
                dr._protocols[0].transport.sendto(s[k], addrs[0])
            await asyncio.sleep(0.1)
        await asyncio.sleep(0.2)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        got = ground.receiver.stats[0].packets
        print(f"over loopback sockets: {got} of {n_drones * int(seconds * 10)} datagrams in {wall:.1f} s, "
              f"process CPU {100 * cpu / wall:.1f}% of one core (includes the senders' sendto calls)")
        ground.close()
        for dr in drones:
            dr.close()

    asyncio.run(sockets())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20000)
    args = parser.parse_args()
    bench_codec(args.n)
    bench_ground()
    return 0


if __name__ == "__main__":
    sys.exit(main())
