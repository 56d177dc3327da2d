"""Live mode: a drone on a manual clock talks to a ground endpoint over the encrypted link.

The test moves the clock itself, 0.1 s (simulated) at a time, and waits for the drone to have stepped
to it: the outcome does not depend on how fast this machine is or how loaded."""

from __future__ import annotations

import asyncio
import json
import stat
import time

import numpy as np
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


def test_plans_cross_the_link_to_the_centimetre():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from link.mavlink import MavCodec
    from onboard.live import plan_broadcast, plan_message
    from onboard.nmpc.fleet import Broadcast

    codec = MavCodec(0)

    @settings(max_examples=30, deadline=None)
    @given(start=st.tuples(*[st.floats(-200, 200)] * 3), v=st.tuples(*[st.floats(-8, 8)] * 3),
           flags=st.tuples(st.booleans(), st.booleans()), n=st.integers(2, 20))
    def check(start, v, flags, n):
        q = np.asarray(start) + 0.1 * np.arange(1, n + 1)[:, None] * np.asarray(v)
        b = Broadcast(7, 1_800_000_123.4, q, *flags)
        wire = codec.parse(codec.pack(plan_message(b, 0.1))).messages[0]
        got = plan_broadcast(wire, 20, 0.1)
        assert got.drone == 7 and got.t0_utc == pytest.approx(b.t0_utc, abs=1e-3)
        assert (got.right_of_way, got.off_plan) == flags
        assert got.positions.shape == (20, 3)
        assert np.abs(got.positions[:n] - q).max() <= 0.0055 + 1e-9      # mm first point, cm offsets
        if n < 20:                                          # a shorter plan goes on at its last velocity
            assert np.allclose(got.positions[-1] - got.positions[-2], q[-1] - q[-2], atol=0.011)
        assert plan_broadcast(wire, 20, 0.2) is None          # sampled otherwise: not used

    check()


def test_a_live_drone_takes_relayed_plans_and_sends_its_own(show, tmp_path):
    import math

    from link.clock import ManualClock
    from onboard.faults import parse_fault
    from onboard.live import plan_message
    from onboard.nmpc.fleet import Broadcast

    init_master(tmp_path / "keys")
    key_file = provision_drone(tmp_path / "keys", 3)
    clock = ManualClock(utc_start=1_800_000_000.0)
    cfg = FleetConfig(seed=1, avoid="nmpc", faults=(parse_fault("3:stuck=5@12"),))
    live = LiveDrone(show, 3, key_file, [("127.0.0.1", 9)], cfg, clock)
    sent = []
    live.endpoint.send = lambda msgs: sent.extend(msgs)
    av = live.fleet.avoidance
    assert av is not None and av.remote is not None and 3 not in av.remote([20.0])
    q = np.tile([1.0, 2.0, 30.0], (20, 1))
    live._on_message(0, plan_message(Broadcast(5, 1_800_000_000.0, q, True, True), 0.1), 1)
    live._on_message(0, plan_message(Broadcast(3, 1_800_000_000.0, q, True, True), 0.1), 1)   # its own: ignored
    assert set(av.seen) == {5} and av.seen[5].right_of_way
    # Fly it: scheduled, then stuck at 12 s of show time, it tells the others where it holds (and not before:
    # on its plan it sends nothing).
    f = live.fleet
    while not f.preflight_ok.all():
        f.step()
    assert f.schedule(f.t + 1.0, f.t + 1.0 + show.segments.takeoff_end_s) is None
    while not any(m.get_type() == "NS_PLAN" for m in sent):
        f.gcs_heard[:] = f.t                                  # the ground's heartbeats
        f.step()
        live._send_plan()
        assert f.show_time_of(f.t) < 14.0, "no plan sent while stuck"
    plan = next(m for m in sent if m.get_type() == "NS_PLAN")
    assert plan.drone == 3 and plan.flags == 3 and plan.points == 20
    assert math.dist((plan.x_mm / 1000, plan.y_mm / 1000, plan.z_mm / 1000), f.stuck_at[0]) < 0.2


@pytest.fixture(scope="module")
def line6():
    from pathlib import Path

    from choreography.compile import compile_show
    from choreography.source import parse_show

    return compile_show(parse_show(Path(__file__).resolve().parents[2] / "shows" / "line6-shift.toml"))


def _fly_live(show, avoid, tmp_path, numbers=(1, 4, 5), until_s=None):
    """Live drones in lockstep on one ManualClock; their NS_PLANs go through the ground station's relay.

    Drone 5 stops where drone 1 is going; drone 4 follows drone 1. Returns the smallest distance between
    any two of them (true positions, every control step) and the drones.
    """
    from gcs.app import GroundStation
    from link.clock import ManualClock
    from onboard.faults import parse_fault

    init_master(tmp_path / "keys")
    clock = ManualClock(utc_start=1_800_000_000.0)
    cfg = FleetConfig(seed=2, avoid=avoid, faults=(parse_fault("5:stuck=15@19"),))
    drones = {n: LiveDrone(show, n, provision_drone(tmp_path / "keys", n), [("127.0.0.1", 9)], cfg, clock)
              for n in numbers}
    gs = GroundStation(show, load_master(tmp_path / "keys"), clock, [("127.0.0.1", 0)], gui=False)
    gs.endpoint.send = lambda n, msgs: [drones[n]._on_message(0, m, 1) for m in msgs]   # relayed to drone n
    for n, live in drones.items():
        live.endpoint.send = (lambda n: lambda msgs: [gs._on_message(n, m, 1) for m in msgs])(n)
    fleets = [live.fleet for live in drones.values()]
    for _ in range(200):                                      # pre-flight samples
        for f in fleets:
            f.step()
    t1 = fleets[0].t + 1.0
    for f in fleets:
        assert f.schedule(t1, t1 + show.segments.takeoff_end_s + 1.0) is None
    closest = np.inf
    while fleets[0].t < t1 + (show.segments.end_s + 8.0 if until_s is None else until_s):
        for n, live in drones.items():
            live.fleet.gcs_heard[:] = live.fleet.t            # the ground's heartbeats
            gs.registry.on_status(n, live.status())
            live.fleet.step()
            if live.fleet.avoidance is not None:
                live._send_plan()
        up = [f.x[0, 0:3] for f in fleets if f.x[0, 2] > 0.5]
        for i in range(len(up)):
            for j in range(i + 1, len(up)):
                closest = min(closest, float(np.linalg.norm(up[i] - up[j])))
        clock.advance(fleets[0].dt_ctrl)
    return closest, drones


def test_live_drones_give_way_through_the_ground_stations_relay(line6, tmp_path):
    closest, drones = _fly_live(line6, "nmpc", tmp_path / "a")
    # The drones fly on their own estimates (0.3 m errors and more in the twin): the avoidance keeps the
    # flown distance above three quarters of min_separation, the contingency routes' criterion (1.96 m of
    # 2 m here); without it drone 1 flies into the stopped drone (below).
    assert closest >= 0.75 * line6.min_separation_m
    assert all(live.fleet.final_state()[0] == "landed" for live in drones.values())
    av = drones[1].fleet.avoidance.report()
    assert av["engaged_s"].get("1", 0) > 3.0 and av["solver_failures"] == 0
    assert any("gives way to drone(s) 5" in e["what"] for e in av["events"])
    without, _ = _fly_live(line6, "none", tmp_path / "b", until_s=30.0)
    assert without < 0.5


def test_a_live_drone_on_network_2_uses_its_system_id_and_its_networks_plans(show, tmp_path):
    import dataclasses

    from choreography.showfile import Networks
    from link.clock import ManualClock
    from link.errors import KeyFileError
    from onboard.live import plan_message
    from onboard.nmpc.fleet import Broadcast

    n = show.n_drones
    two = dataclasses.replace(show, networks=Networks((tuple(range(1, 3)), tuple(range(3, n + 1)))))
    init_master(tmp_path / "keys")
    clock = ManualClock(utc_start=1_800_000_000.0)
    cfg = FleetConfig(seed=1, avoid="nmpc")
    with pytest.raises(KeyFileError, match="give it net_02_drone_002.key"):
        LiveDrone(two, 4, provision_drone(tmp_path / "keys", 4), [("127.0.0.1", 9)], FleetConfig(seed=1), clock)
    live = LiveDrone(two, 4, provision_drone(tmp_path / "keys", 2, network=2), [("127.0.0.1", 9)], cfg, clock)
    assert (live.network, live.system_id) == (2, 2)
    q = np.tile([1.0, 2.0, 30.0], (20, 1))
    # System id 1 of network 2 is drone 3; system id 2 is this drone itself.
    live._on_message(0, plan_message(Broadcast(3, 1_800_000_000.0, q, True, True), 0.1, system_id=1), 1)
    live._on_message(0, plan_message(Broadcast(4, 1_800_000_000.0, q, True, True), 0.1, system_id=2), 1)
    assert set(live.fleet.avoidance.seen) == {3}
    # A command addressed to system id 2 is its own; system id 4 (drone 4's number) is not.
    acks = []
    live._send_ack = lambda *a: acks.append(a)
    live._on_message(0, d.MAVLink_ns_fleet_command_message(1, 4, d.NS_CMD_ABORT), 1)
    assert acks == []
    live._on_message(0, d.MAVLink_ns_fleet_command_message(2, 2, d.NS_CMD_ABORT), 1)
    assert [a[0] for a in acks] == [2]
