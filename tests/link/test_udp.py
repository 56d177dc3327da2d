"""UDP endpoints: two links, de-duplication, a pulled radio, rejection by reason, never a crash."""

from __future__ import annotations

import asyncio

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from link import _dialect as d
from link.channel import SecureChannel, SendCounter
from link.clock import ManualClock
from link.keys import MasterKey
from link.mavlink import MavCodec
from link.udp import DroneEndpoint, GroundEndpoint, Receiver

MASTER = MasterKey(1, bytes(range(32)))


def _status(n: int):
    return d.MAVLink_ns_fleet_status_message(n, 1, 2, 3, 0, 0, 0, 0, 24000, 0, 4, 15, 6, 0, [0] * 8)


async def _until(cond, timeout=3.0):
    """Wait for a condition driven by socket I/O (event-driven; bounded)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not cond():
        if loop.time() > end:
            raise AssertionError("timed out waiting for the link")
        await asyncio.sleep(0.005)


def test_two_links_deduplicate_and_survive_a_pulled_radio():
    async def main():
        got = []
        clock = ManualClock()
        ground = GroundEndpoint(MASTER, clock, [("127.0.0.1", 0), ("127.0.0.1", 0)], drones=[3],
                                on_message=lambda s, m, link: got.append((s, m.utc_ms, link)))
        addrs = await ground.start()
        drone_got = []
        drone = DroneEndpoint(MASTER.derive(3), clock, addrs,
                              on_message=lambda s, m, link: drone_got.append((m.get_type(), link)))
        await drone.start()
        for k in range(5):
            drone.send([_status(k)])
        await _until(lambda: sum(s.packets + s.duplicates for s in ground.receiver.stats) == 10)
        assert sorted(u for _, u, _ in got) == [0, 1, 2, 3, 4]        # each message once
        st0, st1 = ground.receiver.stats
        assert st0.packets + st1.packets == 5 and st0.duplicates + st1.duplicates == 5
        drone.enabled[0] = False                                      # pull radio 0 mid-flight
        for k in range(5, 10):
            drone.send([_status(k)])
        await _until(lambda: len(got) == 10)
        assert sorted(u for _, u, _ in got) == list(range(10))        # nothing lost
        # Commands flow back on whichever links the drone was heard on.
        assert ground.send(3, [d.MAVLink_ns_fleet_command_message(1, 3, d.NS_CMD_LAND)]) == 2
        await _until(lambda: drone_got)
        assert drone_got[0][0] == "NS_FLEET_COMMAND"
        assert ground.send(9, [d.MAVLink_ns_fleet_command_message(1, 9, d.NS_CMD_LAND)]) == 0
        ground.close()
        drone.close()

    asyncio.run(main())


def test_loss_is_counted_per_link():
    clock = ManualClock()
    ch = SecureChannel(4, 1, MASTER.derive(4).up, MASTER.derive(4).down, SendCounter())
    ground_ch = SecureChannel(0, 1, MASTER.derive(4).down, MASTER.derive(4).up, SendCounter())
    rx = Receiver(lambda s: ground_ch if s == 4 else None, clock, 2)
    codec = MavCodec(4)
    dgs = [ch.seal(codec.pack(_status(k))) for k in range(10)]
    for k, dg in enumerate(dgs):
        rx.handle(dg, 0)
        if k % 3 == 0:
            rx.handle(dg, 1)                                         # link 1 only gets every third
    a, b = rx.stats
    assert a.packets == 10 and a.lost == 0
    assert b.duplicates == 4 and b.lost == 6


def _receiver():
    ground_ch = {5: SecureChannel(0, 1, MASTER.derive(5).down, MASTER.derive(5).up, SendCounter())}
    return Receiver(ground_ch.get, ManualClock(), 1)


def _valid(k: int = 0) -> bytes:
    ch = SecureChannel(5, 1, MASTER.derive(5).up, MASTER.derive(5).down, SendCounter())
    for _ in range(k):
        ch.seal(b"")
    return ch.seal(MavCodec(5).pack(_status(7)))


def test_every_rejection_reason():
    rx = _receiver()
    good = _valid()
    assert rx.handle(good, 0).status == "accepted"
    cases = {
        "replayed": good,
        "truncated": good[:20],
        "oversized": good + bytes(2000),
        "bad_version": b"\x09" + good[1:],
        "unknown_sender": good[:2] + b"\x06" + good[3:],
        "wrong_key": good[:1] + b"\x02" + good[2:],
    }
    fresh = _valid(1)                                               # an unseen counter: only the tag can fail
    cases["bad_tag"] = fresh[:-1] + bytes([fresh[-1] ^ 1])
    for reason, dg in cases.items():
        before = rx.stats[0].rejected.get(reason, 0)
        assert rx.handle(dg, 0).status == "rejected"
        assert rx.stats[0].rejected[reason] == before + 1, reason
    other = SecureChannel(5, 1, MasterKey(1, bytes(32)).derive(5).up, MASTER.derive(5).down, SendCounter())
    assert rx.handle(other.seal(b"x"), 0).status == "rejected"      # another fleet's key: a bad tag
    # Inside a valid datagram, a frame with a bad CRC is dropped and counted, the rest delivered.
    ch = SecureChannel(5, 1, MASTER.derive(5).up, MASTER.derive(5).down, SendCounter())
    for _ in range(3):
        ch.seal(b"")
    frame = bytearray(MavCodec(5).pack(_status(1)))
    frame[12] ^= 0xFF
    res = rx.handle(ch.seal(bytes(frame) + MavCodec(5).pack(_status(2))), 0)
    assert res.status == "accepted" and len(res.messages) == 1 and rx.stats[0].rejected["bad_crc"] == 1


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=1600))
def test_random_datagrams_never_crash(blob):
    rx = _receiver()
    res = rx.handle(blob, 0)
    assert res.status == "rejected" and not res.messages
    assert rx.stats[0].packets == 0


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_mutated_datagrams_are_rejected_and_replays_always_refused(data):
    rx = _receiver()
    good = _valid()
    raw = bytearray(good)
    for _ in range(data.draw(st.integers(1, 3))):
        k = data.draw(st.integers(0, len(raw) - 1))
        raw[k] = data.draw(st.integers(0, 255).filter(lambda v, k=k: v != raw[k]))
    assert rx.handle(bytes(raw), 0).status == "rejected"
    assert rx.handle(good, 0).status == "accepted"                  # a forgery never locks the drone out
    assert rx.handle(good, 0).status == "rejected"                  # a replay never gets through
    assert rx.stats[0].rejected.get("replayed") == 1


def test_one_wake_reads_everything_queued():
    """A busy loop must not fall behind a fleet's telemetry: one wake of the socket reads every datagram
    queued on it (asyncio's transport alone reads one per turn of the loop, so an acknowledgement would
    wait behind the whole queue)."""
    async def main():
        got = []
        clock = ManualClock()
        ground = GroundEndpoint(MASTER, clock, [("127.0.0.1", 0)], drones=[3],
                                on_message=lambda s, m, link: got.append(m.get_type()))
        addrs = await ground.start()
        drone = DroneEndpoint(MASTER.derive(3), clock, addrs)
        await drone.start()
        for k in range(200):                                  # the loop does not run while these queue
            drone.send([_status(k)])
        drone.send([d.MAVLink_ns_command_ack_message(7, d.NS_CMD_LAND, d.NS_RESULT_ACCEPTED, b"")])
        for _ in range(3):                                    # three turns of the loop, no waiting
            await asyncio.sleep(0)
        assert len(got) == 201 and got[-1] == "NS_COMMAND_ACK", len(got)
        ground.close()
        drone.close()

    asyncio.run(main())
