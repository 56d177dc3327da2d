#!/usr/bin/env python3
"""Link benchmark: what sessions and encryption add to MAVLink, a ground endpoint's CPU at 254 drones x 10 Hz,
and how long a handshake plus the first command take on loopback.

    python bench/link.py [--n 20000] [--handshakes 30]

1. Per status message: pack + seal + open + parse, three ways in this process:
   plain pymavlink (no link at all), the version-1 datagram (one static key
   per drone and direction, an 11-byte header: the format before sessions,
   rebuilt here as the baseline) and ours (a session's keys, the 16-byte
   header, the per-link window). Prints each cost and the ratio of ours to
   the version-1 datagram.
2. A ground endpoint's receive pipeline (`Receiver.handle`: header, session
   lookup, replay window, AES-GCM open, MAVLink parse, per-link stats) fed 254
   drones' datagrams, against the version-1 pipeline rebuilt here (header
   dataclass, channel by sender, window, open, the duplicate-by-link map,
   stats, parse) on the same datagrams' contents: the time per datagram
   times 2540 per second is its CPU share of one core. Then ours over real
   loopback sockets for 3 s (the drones' timers stopped once their sessions
   are up, so that the CPU measured is the receiving side's, as before).
3. The handshake's CPU on each side (X25519, HKDF, HMAC), and over real
   loopback sockets the wall time from a drone endpoint's start to the
   ground's receipt of the acknowledgement of its first command (INIT,
   RESPONSE, the confirming datagram, the command, the ack).
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from link import _dialect as d  # noqa: E402
from link._aead import Aead  # noqa: E402
from link.channel import ReplayWindow  # noqa: E402
from link.clock import ManualClock, SystemClock  # noqa: E402
from link.handshake import DroneSessions, GroundSessions  # noqa: E402
from link.keys import MasterKey  # noqa: E402
from link.mavlink import MavCodec  # noqa: E402
from link.udp import Delivery, DroneEndpoint, GroundEndpoint, LinkStats, Receiver  # noqa: E402
from tests.link.wire import Fleet  # noqa: E402

MASTER = MasterKey(1, bytes(range(32)))


def status(k: int):
    return d.MAVLink_ns_fleet_status_message(1_800_000_000_000 + k, 1234, -5678, 30123, -250, 0xDEADBEEF,
                                             0x2001, 9000, 24100, 35, 4, 17, 6, 0, [1, 2, 3, 4, 5, 6, 7, 8])


class V1Channel:
    """The version-1 datagram, as it was: header (version, key id, sender, 64-bit counter) as associated
    data, AES-128-GCM under the drone's static direction key, a 1024-counter window shifted by the jump."""

    HEADER = struct.Struct(">BBBQ")

    def __init__(self, sender: int, send_key, recv_key):
        self.sender = sender
        self._send = Aead(send_key.key, send_key.salt)
        self._recv = Aead(recv_key.key, recv_key.salt)
        self._seq = 0
        self.highest, self.bits = 0, 0

    def seal(self, frames: bytes) -> bytes:
        self._seq += 1
        counter = (1 << 32) | self._seq
        header = self.HEADER.pack(1, 1, self.sender, counter)
        return header + self._send.seal(counter, frames, header)

    def open(self, datagram: bytes) -> bytes:
        version, key_id, sender, counter = self.HEADER.unpack_from(datagram)
        age = self.highest - counter
        if counter <= self.highest and (age >= 1024 or (self.bits >> age) & 1):
            raise ValueError("replay")
        plain = self._recv.open(counter, datagram[11:], datagram[:11])
        if counter > self.highest:
            self.bits = ((self.bits << (counter - self.highest)) | 1) & ((1 << 1024) - 1)
            self.highest = counter
        else:
            self.bits |= 1 << age
        return plain


@dataclass(frozen=True)
class _V1Header:
    version: int
    key_id: int
    sender: int
    counter: int


class V1Receiver:
    """The version-1 receive pipeline, as it was (one static-key channel per sender)."""

    def __init__(self, channels: dict, n_links: int):
        self.channels = channels
        self.stats = [LinkStats() for _ in range(n_links)]
        self._codec = MavCodec(255)
        self.clock = SystemClock()
        self._accepted_on: dict = {}
        self._highest: dict = {}
        self.last_heard_from: dict = {}

    def handle(self, datagram: bytes, link: int):
        st = self.stats[link]
        if len(datagram) > 1400 or len(datagram) < 27:
            st.reject("truncated")
            return None
        header = _V1Header(*V1Channel.HEADER.unpack_from(datagram))
        if header.version != 1:
            st.reject("bad_version")
            return None
        channel = self.channels.get(header.sender)
        if channel is None or header.key_id != 1:
            st.reject("unknown_sender")
            return None
        key = (header.sender, header.counter)
        try:
            plain = channel.open(datagram)
        except ValueError:
            st.reject("replayed")
            return None
        st.packets += 1
        now = self.clock.now()
        st.last_heard = now
        self.last_heard_from[header.sender] = now
        self._accepted_on[key] = link
        if len(self._accepted_on) > 4 * 1024 * max(1, len(self.last_heard_from)):
            self._accepted_on = dict(list(self._accepted_on.items())[-1024:])
        k = (link, header.sender)
        prev = self._highest.get(k)
        if prev is not None and header.counter >> 32 == prev >> 32 and header.counter > prev + 1:
            st.lost += header.counter - prev - 1
        if prev is None or header.counter > prev:
            self._highest[k] = header.counter
        result = self._codec.parse(plain)
        for reason, n in result.rejected.items():
            st.reject(reason, n)
        return Delivery("accepted", header.sender, result.messages)


def bench_codec(n: int) -> None:
    keys = MASTER.derive(7)
    v1_tx, v1_rx = V1Channel(7, keys.up, keys.down), V1Channel(0, keys.down, keys.up)
    f = Fleet(n_links=1)
    tx_ch, rx_ch = f.drone.sessions.current, f.ground.sessions.sending(3)
    codec = MavCodec(7)
    plain_tx = d.MAVLink(None, srcSystem=7, srcComponent=1)

    def run_plain(msgs):
        for m in msgs:
            d.MAVLink(None).parse_buffer(m.pack(plain_tx))

    def run_v1(msgs):
        for m in msgs:
            codec.parse(v1_rx.open(v1_tx.seal(codec.pack(m))))

    def run_ours(msgs):
        for m in msgs:
            codec.parse(rx_ch.open(tx_ch.seal(codec.pack(m)))[2])

    def seal_open_v1(blobs):
        for b in blobs:
            v1_rx.open(v1_tx.seal(b))

    def seal_open_ours(blobs):
        for b in blobs:
            rx_ch.open(tx_ch.seal(b))

    msgs = [status(k) for k in range(n // 10)]
    blobs = [codec.pack(m) for m in msgs]
    runs = {"plain": (run_plain, msgs), "v1": (run_v1, msgs), "ours": (run_ours, msgs),
            "crypto_v1": (seal_open_v1, blobs), "crypto": (seal_open_ours, blobs)}
    took: dict[str, list[float]] = {k: [] for k in runs}
    for r in range(10):                      # ten rounds of n/10 each, the order rotating: the machine is shared
        order = list(runs)[r % 5:] + list(runs)[:r % 5]
        for k in order:
            fn, arg = runs[k]
            t0 = time.process_time()
            fn(arg)
            took[k].append((time.process_time() - t0) / len(arg))
    med = {k: statistics.median(v) for k, v in took.items()}
    plain, v1, ours = med["plain"], med["v1"], med["ours"]
    print(f"status message, {n} times (median of 10 rounds, CPU time):")
    print(f"  plain pymavlink pack+parse           {1 / plain:9.0f} msg/s ({plain * 1e6:.1f} us each)")
    print(f"  version-1 datagram (static keys)     {1 / v1:9.0f} msg/s ({v1 * 1e6:.1f} us each), "
          f"{v1 / plain:.2f}x plain")
    print(f"  session datagram (ours)              {1 / ours:9.0f} msg/s ({ours * 1e6:.1f} us each), "
          f"{ours / plain:.2f}x plain; {ours / v1:.3f}x the version-1 datagram")
    print(f"  of which seal+open: {med['crypto'] * 1e6:.2f} us (version 1: {med['crypto_v1'] * 1e6:.2f} us), "
          f"{100 * med['crypto'] / plain:.0f}% of the plain MAVLink cost")


def bench_ground(seconds: float = 3.0) -> None:
    n_drones = 254
    # Sessions for every drone, made through the real handshake (in memory).
    ground = GroundSessions(MASTER, set(range(1, n_drones + 1)), 2)
    rx = Receiver(ground, 1, ManualClock(), 2)
    drones = {}
    for i in range(1, n_drones + 1):
        ds = DroneSessions(MASTER.derive(i), 2)
        ds.start(0.0)
        rx.handle(ds.outbox.pop()[0], 0, ("drone", i))
        ds.on_handshake(ground.outbox.pop()[0], 0, None, 0.0)
        rx.handle(ds.outbox.pop()[0], 0, ("drone", i))          # the confirmation
        drones[i] = ds
    rx.stats[0].packets = 0
    codecs = {i: MavCodec(i) for i in drones}
    frames = [(codecs[i].pack(status(k)), i) for k in range(2) for i in drones]
    v1_tx = {i: V1Channel(i, MASTER.derive(i).up, MASTER.derive(i).down) for i in drones}
    v1_rx = V1Receiver({i: V1Channel(0, MASTER.derive(i).down, MASTER.derive(i).up) for i in drones}, 2)
    ours, v1, ratios = [], [], []
    rounds = 40
    for r in range(rounds):                  # short interleaved rounds, alternating which goes first: the
        dgs = [(drones[i].current.seal(f), i) for f, i in frames]              # machine is shared
        v1_dgs = [v1_tx[i].seal(f) for f, i in frames]
        times = {}
        for which in (("v1", "ours") if r % 2 else ("ours", "v1")):
            t0 = time.process_time()         # CPU time: another process's turn on the core is not counted
            if which == "v1":
                for dg in v1_dgs:
                    v1_rx.handle(dg, 0)
            else:
                for dg, i in dgs:
                    rx.handle(dg, 0, ("drone", i))
            times[which] = time.process_time() - t0
        v1.append(times["v1"] / len(dgs))
        ours.append(times["ours"] / len(dgs))
        ratios.append(times["ours"] / times["v1"])
    assert rx.stats[0].packets == rounds * len(frames) == v1_rx.stats[0].packets
    per, per_v1 = statistics.median(ours), statistics.median(v1)
    print(f"ground receive pipeline: {per * 1e6:.1f} us per datagram -> {100 * per * 2540:.1f}% of one core "
          f"for 254 drones x 10 Hz; the version-1 pipeline {per_v1 * 1e6:.1f} us; median ratio of {rounds} "
          f"interleaved rounds {statistics.median(ratios):.3f}x (CPU time)")

    async def sockets():
        clock = SystemClock()
        ground = GroundEndpoint(MASTER, clock, [("127.0.0.1", 0)])
        addrs = await ground.start()
        eps = [DroneEndpoint(MASTER.derive(i), clock, addrs, bind_host="127.0.0.1") for i in range(1, n_drones + 1)]
        for dr in eps:
            await dr.start()
        while sum(ground.session_of(i) is not None for i in range(1, n_drones + 1)) < n_drones:
            await asyncio.sleep(0.01)
        for dr in eps:                       # from here on the drones only send what was sealed up front
            dr._poller.cancel()
        packed = [[dr.codec.pack(status(k)) for k in range(int(seconds * 10))] for dr in eps]
        # Senders' sealing is done up front so the measured CPU is the receiving side's.
        sealed = [[dr.sessions.current.seal(p) for p in ps] for dr, ps in zip(eps, packed)]
        before = ground.receiver.stats[0].packets
        cpu0, wall0 = time.process_time(), time.perf_counter()
        for k in range(int(seconds * 10)):
            for dr, s in zip(eps, sealed):
                dr._protocols[0].transport.sendto(s[k], addrs[0])
            await asyncio.sleep(0.1)
        await asyncio.sleep(0.2)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        got = ground.receiver.stats[0].packets - before
        print(f"over loopback sockets: {got} of {n_drones * int(seconds * 10)} datagrams in {wall:.1f} s, "
              f"process CPU {100 * cpu / wall:.1f}% of one core (includes the senders' sendto calls)")
        ground.close()
        for dr in eps:
            dr.close()

    asyncio.run(sockets())


def bench_handshake(n: int) -> None:
    t_ground, t_drone, t_init = [], [], []
    ground = GroundSessions(MASTER, {7}, 2)
    for k in range(n):
        ds = DroneSessions(MASTER.derive(7), 2)
        t0 = time.perf_counter()
        ds.start(float(k))
        t1 = time.perf_counter()
        init = ds.outbox.pop()[0]
        ground.on_handshake(init, 0, ("d", 7), 10.0 * k)
        t2 = time.perf_counter()
        ds.on_handshake(ground.outbox.pop()[0], 0, None, float(k))
        t3 = time.perf_counter()
        t_init.append(t1 - t0)
        t_ground.append(t2 - t1)
        t_drone.append(t3 - t2)
    med = lambda xs: statistics.median(xs) * 1e6  # noqa: E731
    print(f"handshake CPU, median of {n}: drone INIT {med(t_init):.0f} us, ground INIT -> RESPONSE "
          f"{med(t_ground):.0f} us, drone RESPONSE -> session {med(t_drone):.0f} us")

    async def one() -> float:
        clock = SystemClock()
        done = asyncio.Event()
        ground = GroundEndpoint(MASTER, clock, [("127.0.0.1", 0), ("127.0.0.1", 0)], drones=[7],
                                on_message=lambda s, m, link: m.get_type() == "NS_COMMAND_ACK" and done.set())
        addrs = await ground.start()

        def on_drone(sender, msg, link):
            if msg.get_type() == "NS_FLEET_COMMAND":
                drone.send([d.MAVLink_ns_command_ack_message(msg.seq, msg.command, 0, b"")])

        drone = DroneEndpoint(MASTER.derive(7), clock, addrs, bind_host="127.0.0.1", on_message=on_drone)
        t0 = time.perf_counter()
        await drone.start()
        while ground.session_of(7) is None:
            await asyncio.sleep(0)
        ground.send(7, [d.MAVLink_ns_fleet_command_message(1, 7, d.NS_CMD_LAND)])
        await done.wait()
        took = time.perf_counter() - t0
        ground.close()
        drone.close()
        return took

    async def many() -> list[float]:
        return [await one() for _ in range(n)]

    times = sorted(asyncio.run(many()))
    print(f"over loopback sockets, two links: a drone's start to the ack of its first command: median "
          f"{statistics.median(times) * 1e3:.2f} ms, max {times[-1] * 1e3:.2f} ms of {n} (target 20 ms)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20000)
    parser.add_argument("--handshakes", type=int, default=30)
    args = parser.parse_args()
    bench_codec(args.n)
    bench_ground()
    bench_handshake(args.handshakes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
