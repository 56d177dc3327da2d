"""The ground station and `nightshow command` on a fleet of two networks: every drone heard under its show
number, commands to "all" reaching every network, per-drone commands only the drone's, over loopback."""

from __future__ import annotations

import asyncio
import dataclasses

from choreography.showfile import Networks
from gcs.app import GroundStation
from gcs.command import send_command
from gcs.panels.board import _networks_of
from link import _dialect as d
from link.clock import ManualClock
from link.keys import MasterKey
from link.udp import DroneEndpoint
from tests.link.wire import status

MASTER = MasterKey(1, bytes(range(32)))
TWO = Networks((tuple(range(1, 9)), tuple(range(9, 17))))
"""Drones 1-8 on network 1, 9-16 on network 2 (system ids 1-8 on each)."""


async def _until(cond, timeout=10.0):
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not cond():
        if loop.time() > end:
            raise AssertionError("timed out waiting for the link")
        await asyncio.sleep(0.005)


async def _drones(addrs, heard):
    out = {}
    for k, members in enumerate(TWO.members, 1):
        for sysid, n in enumerate(members, 1):
            heard[n] = []
            ep = DroneEndpoint(MASTER.derive(sysid, k), ManualClock(), addrs[k - 1], bind_host="127.0.0.1",
                               on_message=lambda s, m, link, n=n: heard[n].append(m))
            await ep.start()
            out[n] = ep
    return out


def test_commands_fan_out_to_every_network_and_per_drone_to_its_own(singapore16):
    show = dataclasses.replace(singapore16, networks=TWO)

    async def main():
        gs = GroundStation(show, MASTER, ManualClock(), [("127.0.0.1", 0)] * 2, gui=False)
        await gs.start()
        assert len(gs.network_addrs) == 2 and gs.link_addrs == gs.network_addrs[0]
        heard: dict[int, list] = {}
        drones = await _drones(gs.network_addrs, heard)
        await _until(lambda: all(gs.endpoint.session_of(n) is not None for n in drones))
        for n, ep in drones.items():
            ep.send([status(n)])
        # The station takes the statuses it heard at its next update (`run` does at 10 Hz; not running here).
        await _until(lambda: gs.take_statuses() or len(gs.registry.drones) == 16)
        assert sorted(gs.registry.drones) == list(range(1, 17))            # show numbers, both networks
        gs.send_command("land")                                              # every drone heard
        await _until(lambda: all(any(m.get_type() == "NS_FLEET_COMMAND" for m in heard[n]) for n in drones))
        for n in drones:
            (m,) = [m for m in heard[n] if m.get_type() == "NS_FLEET_COMMAND"]
            assert m.target_system == TWO.address(n).system_id and m.command == d.NS_CMD_LAND
        land = max(gs.registry.commands)
        assert set(gs.registry.commands[land].drones) == set(range(1, 17))
        for h in heard.values():
            h.clear()
        gs.send_command("hold", (12,))                                      # network 2, system id 4
        await _until(lambda: heard[12])
        await asyncio.sleep(0.05)
        assert [n for n, h in heard.items() if h] == [12] and heard[12][0].target_system == 4
        # An answer from network 2's system id 4 is drone 12's.
        drones[12].send([d.MAVLink_ns_command_ack_message(max(gs.registry.commands), d.NS_CMD_HOLD,
                                                          d.NS_RESULT_ACCEPTED, b"")])
        await _until(lambda: 12 in gs.registry.commands[max(gs.registry.commands)].acks)
        gs.send_takeoff_in(60.0, 2.0)
        await _until(lambda: all(any(m.get_type() == "NS_TAKEOFF" for m in heard[n]) for n in drones))
        # The board's network column is the show's mapping.
        assert _networks_of(show, [1, 8, 9, 16]).tolist() == [1, 1, 2, 2]
        for ep in drones.values():
            ep.close()
        gs.close()

    asyncio.run(main())


def test_nightshow_command_reaches_drones_on_both_networks(singapore16):
    show = dataclasses.replace(singapore16, networks=TWO)

    async def main():
        ready = asyncio.get_running_loop().create_future()
        heard: dict[int, list] = {}
        drones: dict[int, DroneEndpoint] = {}

        async def fleet():
            addrs = await ready
            drones.update(await _drones(addrs, heard))
            await _until(lambda: all(any(m.get_type() == "NS_FLEET_COMMAND" for m in heard[n])
                                     for n in (3, 11)))
            for n in (3, 11):
                m = next(m for m in heard[n] if m.get_type() == "NS_FLEET_COMMAND")
                drones[n].send([d.MAVLink_ns_command_ack_message(m.seq, m.command, d.NS_RESULT_ACCEPTED, b"")])

        task = asyncio.create_task(fleet())
        answers = await send_command(MASTER, ManualClock(), [("127.0.0.1", 0)], (3, 11), "land", timeout_s=1e9,
                                     on_ready=ready.set_result, networks=show.networks)
        await task
        assert {n: a.state for n, a in answers.items()} == {3: "accepted", 11: "accepted"}
        assert next(m for m in heard[11] if m.get_type() == "NS_FLEET_COMMAND").target_system == 3
        for ep in drones.values():
            ep.close()

    asyncio.run(main())


REHEARSED = """\
[[formation]]
name = "wall"
at = 20.0
hold = 4.0
shape = { kind = "grid", rows = 4, cols = 4, spacing = 4.0, center = [0, 0, 15], plane = "xz" }
lights = { color = "#ff0000" }

[[network]]
drones = "1-8"

[[network]]
drones = "9-16"
"""


def test_a_16_drone_show_on_two_networks_of_8_is_rehearsed_end_to_end(tmp_path):
    """Real drone processes, each on its network's ports with its (network, system id) key."""
    from tests.conftest import show_text
    from tests.gcs.test_rehearse import _rehearse

    source = tmp_path / "two.toml"
    source.write_text(show_text(REHEARSED, drones=16, rows=4, cols=4))
    # Radio 2 dead all along, on both networks: each network's air relays its own radios. At 2x, not the
    # other rehearsals' 4x: 16 drone processes at 4x need about 3 cores, more than a 2-core machine running
    # the rest of the suite beside them has (at 4x the emulation once stalled 68 s behind the clock and a
    # drone could not complete the show).
    res, rep = _rehearse(source, tmp_path, "--link-fault", "radio_down:radio=2", "--speed", "2")
    assert res.returncode == 0, res.stdout + res.stderr
    assert rep["networks"] == ["1-8", "9-16"]
    assert len(rep["air_by_network"]) == 2
    for radio1, radio2 in rep["air_by_network"]:
        assert radio1["up"] > 100 and radio1["down"] > 0 and radio1["dropped_up"] == 0
        assert radio2["up"] == 0 and radio2["dropped_up"] > 100
    assert set(rep["drones"]) == {str(n) for n in range(1, 17)}
    for k, v in rep["drones"].items():
        assert v["final_state"] == "landed" and v["landed_on_pad"], k
        assert any(e["cause"] == "show complete" for e in v["events"]), k
        assert v["commands_accepted"], k                      # origin sync and take-off reached it
    assert rep["failures"] == []
    # Radio 1 carries both networks' traffic, through the relays: loopback UDP between starved processes on
    # a loaded machine loses some (93.8 % arrived with the CPU-bound tests beside it, 69.4 % with
    # bench/compile.py running as well), a broken relay all.
    link = rep["link"][0]
    assert link["sent"] > 100 and link["received"] >= 0.5 * link["sent"]
    assert link["downlink"]["received"] >= 0.5 * link["downlink"]["sent"] > 0
    assert rep["link"][1]["received"] == 0


def test_a_plan_is_relayed_within_its_network_and_named_by_system_id(singapore16):
    show = dataclasses.replace(singapore16, networks=TWO)
    gs = GroundStation(show, MASTER, ManualClock(), [("127.0.0.1", 0)], gui=False)
    sent = []
    gs.endpoint.send = lambda n, msgs: sent.append((n, [m.get_type() for m in msgs]))
    gs.registry.near = lambda sender, point, radius_m=0: [n for n in range(1, 17) if n != sender]
    # Drone 12 is system id 4 on network 2: its own plan names 4 and goes to network 2's others only.
    gs._on_message(12, d.MAVLink_ns_plan_message(1000, 1000, 2000, 30000, [0] * 57, 4, 20, 10, 3), 1)
    assert [n for n, _ in sent] == [9, 10, 11, 13, 14, 15, 16]
    sent.clear()
    gs._on_message(12, d.MAVLink_ns_plan_message(1000, 1000, 2000, 30000, [0] * 57, 12, 20, 10, 3), 1)
    assert sent == []                                  # naming another system id: not its own plan


def test_merged_radio_stats_add_up_and_the_stalest_heard_network_decides(singapore16):
    show = dataclasses.replace(singapore16, networks=TWO)
    gs = GroundStation(show, MASTER, ManualClock(), [("127.0.0.1", 0)] * 2, gui=False)
    (a0, a1), (b0, b1) = gs.endpoint.stats_by_network()
    a0.packets, b0.packets, a0.last_heard, b0.last_heard = 5, 7, 10.0, 4.0
    a0.reject("bad_tag", 2)
    b0.reject("bad_tag", 1)
    gs.endpoint.endpoints[0].receiver.last_heard_from[1] = 10.0
    r0, r1 = gs.endpoint.receiver.stats
    assert r0.packets == 12 and r0.rejected == {"bad_tag": 3}
    assert r0.last_heard == 10.0                      # network 2 never heard a drone: it does not count yet
    gs.endpoint.endpoints[1].receiver.last_heard_from[1] = 4.0
    assert gs.endpoint.receiver.stats[0].last_heard == 4.0    # network 2's radio 1 is the stale one
    assert gs.endpoint.receiver.stats[1].last_heard is None
