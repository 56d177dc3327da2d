"""UDP endpoints: sessions over real loopback sockets, two links, de-duplication, a pulled radio, rejection
by reason, send errors counted, never a crash."""

from __future__ import annotations

import asyncio

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from link import _dialect as d
from link.clock import ManualClock
from link.keys import MasterKey
from link.udp import DroneEndpoint, GroundEndpoint
from tests.link.wire import Fleet, status

MASTER = MasterKey(1, bytes(range(32)))


def _status(n: int):
    return status(n)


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
        drone = DroneEndpoint(MASTER.derive(3), clock, addrs, bind_host="127.0.0.1",
                              on_message=lambda s, m, link: drone_got.append((m.get_type(), link)))
        await drone.start()
        await _until(lambda: ground.session_of(3) is not None and ground.session_of(3) == drone.session_id)
        base = sum(s.packets + s.duplicates for s in ground.receiver.stats)     # the empty confirmation
        for k in range(5):
            drone.send([_status(k)])
        await _until(lambda: sum(s.packets + s.duplicates for s in ground.receiver.stats) == base + 10)
        assert sorted(u for _, u, _ in got) == [0, 1, 2, 3, 4]        # each message once
        st0, st1 = ground.receiver.stats
        assert st0.packets + st1.packets == 5 + base // 2 and st0.duplicates + st1.duplicates == 5 + base // 2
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
        assert all(s["errors"] == 0 for s in ground.send_report() + drone.send_report())
        ground.close()
        drone.close()

    asyncio.run(main())


def test_send_errors_are_counted_not_swallowed():
    # A socket that cannot reach the ground (here an IPv4 socket told to send to an IPv6 address: the
    # kernel refuses before anything leaves) must not count its datagrams as sent.
    async def main():
        clock = ManualClock()
        drone = DroneEndpoint(MASTER.derive(3), clock, [("::1", 9), ("::1", 9)], bind_host="127.0.0.1")
        await drone.start()
        drone.poll()
        report = drone.send_report()
        assert all(r["errors"] >= 1 and r["handshakes"] == 0 and r["last_error"] for r in report)
        assert drone.send([_status(1)]) == 0 and drone.unsent == 1      # no session could start
        drone.close()

    asyncio.run(main())


def test_a_bind_address_not_on_this_machine_is_one_line():
    from link.errors import LinkError

    async def main():
        drone = DroneEndpoint(MASTER.derive(3), ManualClock(), [("127.0.0.1", 9)], bind_host="192.0.2.1")
        try:
            await drone.start()
        except LinkError as exc:
            return str(exc)
        raise AssertionError("bound an address this machine does not have")

    text = asyncio.run(main())
    assert "192.0.2.1" in text and "--bind" in text


def test_loss_is_counted_per_link():
    f = Fleet()
    f.air.drop = lambda r: r.link == 1 and r.src[0].startswith("drone") and drop_next.pop(0)
    drop_next = [k % 3 != 0 for k in range(10)]                       # link 1 only gets every third
    for k in range(10):
        f.drone.send([_status(k)])
    f.air.deliver()
    a, b = f.ground.receiver.stats
    assert a.lost == 0 and a.packets == 11                           # the confirmation and ten statuses
    assert b.duplicates == 1 + 4 and b.lost == 6


def _fleet_and_good():
    f = Fleet(n_links=1)
    f.drone.send([_status(7)])
    good = f.air.queue[-1].data
    return f, good


def test_every_rejection_reason():
    f, good = _fleet_and_good()
    rx = f.ground.receiver
    assert f.ground.datagram_received(good, ("drone 3.1", 0), 0).status == "accepted"
    header = bytearray(good)
    cases = {
        "replayed": good,
        "truncated": good[:20],
        "oversized": good + bytes(2000),
        "bad_version": b"\x01" + good[1:],
        "unknown_sender": good[:3] + b"\x06" + good[4:],
        "wrong_key": good[:2] + b"\x02" + good[3:],
        "unknown_type": good[:1] + b"\x09" + good[2:],
        "unknown_session": good[:4] + bytes(4) + good[8:],
        "bad_handshake": good[:1] + b"\x01" + good[2:],                    # an INIT of the wrong size
    }
    header[15] ^= 0x40                                                     # an unseen counter: only the tag fails
    cases["bad_tag"] = bytes(header)
    for reason, dg in cases.items():
        before = rx.stats[0].rejected.get(reason, 0)
        res = f.ground.datagram_received(dg, ("attacker", 0), 0)
        assert res.status == "rejected" and res.reason == reason, (reason, res)
        assert rx.stats[0].rejected[reason] == before + 1, reason
    # The size limit is exact: 1400 bytes is a datagram, 1401 is not.
    from link.channel import MAX_DATAGRAM

    largest = f.drone.sessions.current.seal(bytes(MAX_DATAGRAM - 32))
    assert len(largest) == MAX_DATAGRAM
    assert f.ground.datagram_received(largest, ("drone 3.1", 0), 0).status == "accepted"
    assert f.ground.datagram_received(largest + b"\0", ("drone 3.1", 0), 0).reason == "oversized"
    # Inside a valid datagram, a frame with a bad CRC is dropped and counted, the rest delivered.
    from link.mavlink import MavCodec

    frame = bytearray(MavCodec(3).pack(_status(1)))
    frame[12] ^= 0xFF
    dg = f.drone.sessions.current.seal(bytes(frame) + MavCodec(3).pack(_status(2)))
    res = f.ground.datagram_received(dg, ("drone 3.1", 0), 0)
    assert res.status == "accepted" and len(res.messages) == 1 and rx.stats[0].rejected["bad_crc"] == 1


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=1600))
def test_random_datagrams_never_crash(blob):
    f, _ = _fleet_and_good()
    before = f.ground.receiver.stats[0].packets
    res = f.ground.datagram_received(blob, ("attacker", 0), 0)
    assert res.status == "rejected" and not res.messages
    assert f.ground.receiver.stats[0].packets == before
    res = f.drone.datagram_received(blob, ("attacker", 0), 0)
    assert res.status == "rejected" and not res.messages


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_datagrams_are_rejected_and_replays_always_refused(data):
    f, good = _fleet_and_good()
    raw = bytearray(good)
    for _ in range(data.draw(st.integers(1, 3))):
        # Draws independent of the bytes (each run's session keys are new): a position and a non-zero XOR.
        raw[data.draw(st.integers(0, len(raw) - 1))] ^= data.draw(st.integers(1, 255))
    if bytes(raw) == good:                                  # two XORs on one byte cancelled out
        return
    src = ("drone 3.1", 0)
    assert f.ground.datagram_received(bytes(raw), src, 0).status == "rejected"
    replayed = f.ground.receiver.stats[0].rejected.get("replayed", 0)
    assert f.ground.datagram_received(good, src, 0).status == "accepted"   # a forgery never locks the drone out
    assert f.ground.datagram_received(good, src, 0).status == "rejected"   # a replay never gets through
    assert f.ground.receiver.stats[0].rejected.get("replayed") == replayed + 1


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
        drone = DroneEndpoint(MASTER.derive(3), clock, addrs, bind_host="127.0.0.1")
        await drone.start()
        await _until(lambda: ground.session_of(3) is not None and ground.session_of(3) == drone.session_id)
        for k in range(200):                                  # the loop does not run while these queue
            drone.send([_status(k)])
        drone.send([d.MAVLink_ns_command_ack_message(7, d.NS_CMD_LAND, d.NS_RESULT_ACCEPTED, b"")])
        for _ in range(3):                                    # three turns of the loop, no waiting
            await asyncio.sleep(0)
        assert len(got) == 201 and got[-1] == "NS_COMMAND_ACK", len(got)
        ground.close()
        drone.close()

    asyncio.run(main())
