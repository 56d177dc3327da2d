"""Several networks: keys per (network, system id), handshakes per network, one ground endpoint per network
over loopback, and sends by drone number reaching each drone on its own network."""

from __future__ import annotations

import asyncio

import pytest
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.kdf.hkdf import HKDF
from hypothesis import given, settings
from hypothesis import strategies as st

from link import _dialect as d
from link.clock import ManualClock
from link.errors import KeyFileError
from link.handshake import DroneSessions, GroundSessions, handshake_keys
from link.keys import MasterKey, drone_key_name, init_master, load_drone, load_master, provision_drone
from link.networks import PORT_STEP, FleetGround, network_binds
from link.udp import DroneEndpoint

MASTER = MasterKey(1, bytes(range(32)))


@given(st.integers(1, 254), st.integers(1, 8), st.integers(1, 254), st.integers(1, 8))
@settings(max_examples=40)
def test_keys_are_per_network_and_system_id(a, na, b, nb):
    ka, kb = MASTER.derive(a, na), MASTER.derive(b, nb)
    assert (ka.up.key == kb.up.key) == ((a, na) == (b, nb))
    assert (handshake_keys(ka).mac_key == handshake_keys(kb).mac_key) == ((a, na) == (b, nb))
    assert ka.network == na and ka.drone == a


def test_network_1_keys_are_the_one_network_fleet_keys():
    # Network 1 derives exactly as before networks existed: its key files stay valid.
    want = HKDF(algorithm=hashes.SHA256(), length=20, salt=b"nightshow-link-v1",
                info=b"drone 7 up 1").derive(MASTER.secret)
    assert MASTER.derive(7).up.key + MASTER.derive(7).up.salt == want
    assert MASTER.derive(7, 1) == MASTER.derive(7)


def test_system_id_255_is_refused_naming_networks():
    with pytest.raises(KeyFileError, match="1..254, got 255: a fleet of more than 254 drones flies on several"):
        MASTER.derive(255)
    with pytest.raises(KeyFileError, match="network must be"):
        MASTER.derive(1, 0)


def test_key_files_per_network(tmp_path):
    keys = tmp_path / "keys"
    init_master(keys)
    master = load_master(keys)
    one = provision_drone(keys, 5)
    two = provision_drone(keys, 5, network=2)
    assert one.name == "drone_005.key" == drone_key_name(5)
    assert two.name == "net_02_drone_005.key" == drone_key_name(5, 2)
    assert one.read_text().startswith("nightshow-drone-key 1\n5\n")
    assert two.read_text().startswith("nightshow-drone-key 2\n2\n5\n")
    assert load_drone(one) == master.derive(5, 1)
    assert load_drone(two) == master.derive(5, 2) and load_drone(two).network == 2
    bad = tmp_path / "keys" / "bad.key"
    bad.write_text(two.read_text().replace("key 2\n2\n", "key 2\n1\n", 1))
    bad.chmod(0o600)
    with pytest.raises(KeyFileError, match="not a valid"):
        load_drone(bad)                                  # version 2 is for networks 2 and up


def _handshake(drone_keys, ground: GroundSessions) -> str | None:
    ds = DroneSessions(drone_keys, 1)
    ds.start(0.0)
    init, _, _ = ds.outbox.pop()
    reason = ground.on_handshake(init, 0, ("drone", 0), 0.0)
    if reason is None:
        response, _, _ = ground.outbox.pop()
        assert ds.on_handshake(response, 0, None, 0.0) is None
        assert ds.current is not None
    return reason


def test_a_handshake_succeeds_only_on_the_drones_own_network():
    k2 = MASTER.derive(5, 2)
    assert _handshake(k2, GroundSessions(MASTER, {5}, 1, network=1)) == "bad_handshake"
    assert _handshake(k2, GroundSessions(MASTER, {5}, 1, network=2)) is None
    assert _handshake(MASTER.derive(5, 1), GroundSessions(MASTER, {5}, 1, network=2)) == "bad_handshake"
    assert _handshake(MASTER.derive(5, 1), GroundSessions(MASTER, {5}, 1)) is None


def test_network_binds_step_fixed_ports_and_keep_any_port():
    assert network_binds([("h", 14550), ("h", 14551)], 3) == [
        [("h", 14550), ("h", 14551)], [("h", 14550 + PORT_STEP), ("h", 14551 + PORT_STEP)],
        [("h", 14550 + 2 * PORT_STEP), ("h", 14551 + 2 * PORT_STEP)]]
    assert network_binds([("h", 0)], 2) == [[("h", 0)], [("h", 0)]]


async def _until(cond, timeout=5.0):
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not cond():
        if loop.time() > end:
            raise AssertionError("timed out waiting for the link")
        await asyncio.sleep(0.005)


def test_two_networks_over_loopback_by_drone_number():
    # Drones 1, 3, 5 on network 1 and 2, 4, 6 on network 2: system ids 1..3 on each.
    members = ((1, 3, 5), (2, 4, 6))

    async def main():
        clock = ManualClock()
        got: list[tuple[int, str]] = []
        ground = FleetGround(MASTER, clock, network_binds([("127.0.0.1", 0)] * 2, 2), members,
                             on_message=lambda n, m, link: got.append((n, m.get_type())))
        addrs = await ground.start()
        assert len(addrs) == 2 and addrs[0] != addrs[1]
        drones, heard = {}, {}
        for k, m in enumerate(members, 1):
            for sysid, n in enumerate(m, 1):
                heard[n] = []
                drones[n] = DroneEndpoint(MASTER.derive(sysid, k), clock, addrs[k - 1], bind_host="127.0.0.1",
                                          on_message=lambda s, msg, link, n=n: heard[n].append(msg))
                await drones[n].start()
        # A drone given the other network's address never gets a session there (its keys are its network's).
        stray = DroneEndpoint(MASTER.derive(1, 2), clock, addrs[0], bind_host="127.0.0.1")
        await stray.start()
        await _until(lambda: all(ground.session_of(n) is not None for n in drones))
        for n, ep in drones.items():
            assert ground.session_of(n) == ep.session_id
        for n, ep in drones.items():
            ep.send([d.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)])
        await _until(lambda: {n for n, kind in got if kind == "HEARTBEAT"} == set(drones))
        assert set(ground.heard) == set(drones)
        # Every drone: each gets its own copy on its own network, addressed by its system id there.
        sent = ground.broadcast([d.MAVLink_ns_fleet_command_message(7, 0, d.NS_CMD_LAND)])
        assert set(sent) == set(drones) and all(v == 2 for v in sent.values())
        await _until(lambda: all(any(m.get_type() == "NS_FLEET_COMMAND" for m in heard[n]) for n in drones))
        # One drone: only it hears.
        for h in heard.values():
            h.clear()
        assert ground.send(4, [d.MAVLink_ns_fleet_command_message(8, ground.system_id(4), d.NS_CMD_HOLD)]) == 2
        await _until(lambda: heard[4])
        await asyncio.sleep(0.05)
        assert [n for n, h in heard.items() if h] == [4] and heard[4][0].target_system == 2
        assert ground.address(4) == (2, 2) and ground.send(99, []) == 0
        # The stray drone was refused by network 1's endpoint, and counted.
        assert stray.session_id is None
        assert ground.endpoints[0].receiver.stats[0].rejected.get("bad_handshake", 0) >= 1
        merged = ground.receiver.stats
        assert merged[0].packets == sum(ep.receiver.stats[0].packets for ep in ground.endpoints) > 0
        assert [r["sent"] for r in ground.send_report()] == ground.sent
        for ep in [*drones.values(), stray]:
            ep.close()
        ground.close()

    asyncio.run(main())
