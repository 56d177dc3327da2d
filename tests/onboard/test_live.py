"""Live mode: a drone on a manual clock talks to a ground endpoint over the encrypted link.

The test moves the clock itself, 0.1 s (simulated) at a time, and waits for the drone to have stepped
to it: the outcome does not depend on how fast this machine is or how loaded."""

from __future__ import annotations

import asyncio
import json
import stat
import time

import pytest

from link import _dialect as d
from link.clock import ManualClock
from link.errors import KeyFileError
from link.keys import init_master, load_master, provision_drone
from link.udp import GroundEndpoint
from onboard.live import LiveDrone
from onboard.vehicle import FleetConfig


@pytest.fixture(scope="module")
def show(singapore16):
    return singapore16


def test_live_drone_takes_off_on_command_and_lands_when_told(show, tmp_path):
    init_master(tmp_path / "keys")
    key_file = provision_drone(tmp_path / "keys", 3)
    master = load_master(tmp_path / "keys")

    async def main():
        clock = ManualClock(0.0, time.time())
        status: list = []
        acks: list = []

        def on_msg(sender, msg, link):
            if msg.get_type() == "NS_FLEET_STATUS":
                status.append(msg)
            elif msg.get_type() == "NS_COMMAND_ACK":
                acks.append(msg)

        ground = GroundEndpoint(master, clock, [("127.0.0.1", 0), ("127.0.0.1", 0)], drones=[3], on_message=on_msg)
        addrs = await ground.start()
        live = LiveDrone(show, 3, key_file, addrs, FleetConfig(seed=1), clock, state_dir=tmp_path / "state",
                         bind_host="127.0.0.1")
        with pytest.raises(KeyFileError, match="in use by another running process"):
            LiveDrone(show, 3, key_file, addrs, FleetConfig(seed=1), clock, bind_host="127.0.0.1")
        stop = asyncio.Event()
        task = asyncio.create_task(live.run(stop))

        beat = d.MAVLink_heartbeat_message(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE, 3)
        next_beat = [clock.utc()]

        async def settle():
            # As a ground station does, a heartbeat each (simulated) second; then let the drone step to the
            # clock and the datagrams of both sides arrive.
            if clock.utc() >= next_beat[0]:
                ground.send(3, [beat])
                next_beat[0] = clock.utc() + 1.0
            while live.fleet.t + live.fleet.dt_ctrl <= clock.utc() and not task.done():
                await asyncio.sleep(0.001)
            for _ in range(3):
                await asyncio.sleep(0.001)

        async def until(cond, what, sim_s=20.0):
            end = clock.utc() + sim_s
            while not cond():
                assert not task.done(), task.exception()
                if clock.utc() > end:
                    raise AssertionError(f"no {what} within {sim_s:g} s (simulated)")
                clock.advance(0.1)
                await settle()

        try:
            await until(lambda: status and status[-1].ll_flags & d.NS_LL_PREFLIGHT_OK, "pre-flight checks")
            s = status[-1]
            assert s.mode == d.NS_MODE_STANDBY and bytes(s.show_hash) == bytes.fromhex(show.source_sha256)[:8]
            t1 = clock.utc() + 2.0
            t2 = t1 + show.segments.takeoff_end_s + 5.0
            ground.send(3, [d.MAVLink_ns_takeoff_message(int(t1 * 1000), int(t2 * 1000), 7,
                                                          int(show.takeoff_altitude_m * 100), 0, 1)])
            await settle()
            await until(lambda: any(a.seq == 7 for a in acks), "the takeoff ack")
            assert [a for a in acks if a.seq == 7][0].result == d.NS_RESULT_ACCEPTED
            await until(lambda: status[-1].mode == d.NS_MODE_TAKEOFF, "take-off")
            await until(lambda: status[-1].z_mm > 5000, "climbing above 5 m")
            climbing = [m for m in status if m.mode == d.NS_MODE_TAKEOFF and m.z_mm > 1000]
            assert climbing and all(m.vz_cms > 10 for m in climbing)            # the estimated climb rate, cm/s
            assert all(abs(m.vx_cms) < 300 and abs(m.vy_cms) < 300 for m in climbing)
            ground.send(3, [d.MAVLink_ns_fleet_command_message(8, 3, d.NS_CMD_LAND)])
            await until(lambda: any(a.seq == 8 for a in acks), "the land ack")
            assert [a for a in acks if a.seq == 8][0].result == d.NS_RESULT_ACCEPTED
            # A retransmission (its ack was lost, say) is answered again but obeyed once.
            ground.send(3, [d.MAVLink_ns_fleet_command_message(8, 3, d.NS_CMD_LAND)])
            await until(lambda: sum(a.seq == 8 for a in acks) == 2, "the second land ack")
            await until(lambda: status[-1].mode == d.NS_MODE_LANDED, "touch-down", sim_s=60.0)
            # A takeoff for someone else is ignored; one that is too early for the take-off is refused.
            ground.send(3, [d.MAVLink_ns_takeoff_message(0, 0, 9, 2500, 5, 1)])
            ground.send(3, [d.MAVLink_ns_fleet_command_message(10, 0, d.NS_CMD_ABORT)])
            await until(lambda: any(a.seq == 10 for a in acks), "the abort ack")
            assert not any(a.seq == 9 for a in acks)
            assert ground.receiver.stats[0].packets > 10 and ground.receiver.stats[1].duplicates > 10
            session = ground.session_of(3)
        finally:
            stop.set()
            await task
            ground.close()
        return live, session

    live, session = asyncio.run(main())
    audit = live.report()["commands_accepted"]
    assert [(c["command"], c["seq"]) for c in audit] == [("takeoff", 7), ("land", 8)]
    refused = live.report()["commands_refused"]
    assert [(c["command"], c["seq"], c["reason"]) for c in refused] == [("abort", 10, "already flying")]
    # Each command names the session it came in, one the drone established; the ground's last is the drone's
    # last. (The heartbeat keeps one session; the count is not asserted.)
    sessions = live.report()["sessions"]
    assert sessions[-1] == session and all(c["session"] in sessions for c in audit)
    assert all(abs(c["utc"] - time.time()) < 3600 * 20 for c in audit)
    assert live.report()["send"][0]["errors"] == 0
    log_file = tmp_path / "state" / "drone_003.log"
    log = log_file.read_text()
    assert '"mode":"takeoff"' in log and '"operator command"' in log
    logged = [json.loads(line) for line in log.splitlines() if '"command"' in line]
    assert [(e["command"], e["seq"], e["result"]) for e in logged] == [
        ("takeoff", 7, "accepted"), ("land", 8, "accepted"), ("abort", 10, "refused")]
    assert stat.S_IMODE(log_file.stat().st_mode) == 0o600 and stat.S_IMODE(log_file.parent.stat().st_mode) == 0o700
    # The lock went with the drone: the key can be used again.
    LiveDrone(show, 3, key_file, [("127.0.0.1", 9)], FleetConfig(seed=1), ManualClock(0.0, time.time()),
              bind_host="127.0.0.1")._key_lock.release()
