"""Fleet registry and health: every flag's colour, lost-link timing, show-hash and firmware checks."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.fleet import CLOCK_LIMIT_S, LOST_AFTER_S, FleetRegistry, decode_flags, health, sync_offset
from link import _dialect as d
from link.clock import ManualClock

HASH = bytes(range(8))


def status(mode=d.NS_MODE_PATH, flags=d.NS_LL_ARMED | d.NS_LL_PREFLIGHT_OK, fw=0xABCDEF01, dirty=0, show=HASH,
           v_cms=(0, 0, 0)):
    return d.MAVLink_ns_fleet_status_message(0, 1000, 2000, 30000, 0, fw, flags, 0, 24000, 20, mode, 18, 6, dirty,
                                             list(show), *v_cms)


def test_history_keeps_position_and_estimated_velocity():
    from link.mavlink import MavCodec

    codec = MavCodec(4)
    wire = codec.parse(codec.pack(status(v_cms=(125, -340, 7)))).messages[0]    # through the wire format
    reg = FleetRegistry(ManualClock(), HASH, 4)
    reg.on_status(4, wire)
    assert reg.drones[4].history[-1] == (0.0, 1.0, 2.0, 30.0, 1.25, -3.4, 0.07)
    reg.on_status(4, codec.parse(codec.pack(status())).messages[0])      # zero extensions: MAVLink 2 trims them
    assert reg.drones[4].history[-1][4:] == (0.0, 0.0, 0.0)


RED = [d.NS_LL_GEOFENCE_HARD, d.NS_LL_GPS_BAD, d.NS_LL_BATTERY_CRITICAL, d.NS_LL_HIGHLEVEL_FAULT, d.NS_LL_IMU1_BAD,
       d.NS_LL_IMU2_BAD, d.NS_LL_RC_LOST, d.NS_LL_ATTITUDE_LIMIT, d.NS_LL_TRACKING_ERROR]
YELLOW = [d.NS_LL_GEOFENCE_SOFT, d.NS_LL_RTK_LOST, d.NS_LL_BATTERY_LOW, d.NS_LL_GCS_LOST]
NEUTRAL = [d.NS_LL_ARMED, d.NS_LL_FAILSAFE, d.NS_LL_PREFLIGHT_OK]


@pytest.mark.parametrize("bit", RED + YELLOW + NEUTRAL)
def test_every_flag_has_its_colour(bit):
    reg = FleetRegistry(ManualClock(), HASH, 16)
    reg.on_status(3, status(flags=d.NS_LL_PREFLIGHT_OK | bit))
    colour, reasons = health(reg.drones[3], 0.0, HASH, 0xABCDEF01)
    expected = "red" if bit in RED else "yellow" if bit in YELLOW else "green"
    assert colour == expected, (bit, reasons)
    if expected != "green":
        assert decode_flags(bit)[0] in reasons


@pytest.mark.parametrize("mode, colour", [(d.NS_MODE_TERMINATED, "red"), (d.NS_MODE_SAFETY_LANDING, "red"),
                                          (d.NS_MODE_SAFETY_DESCENDING, "red"), (d.NS_MODE_RETURN_HOME, "yellow"),
                                          (d.NS_MODE_PATH, "green"), (d.NS_MODE_LANDED, "green")])
def test_modes(mode, colour):
    reg = FleetRegistry(ManualClock(), HASH, 4)
    reg.on_status(1, status(mode=mode))
    assert health(reg.drones[1], 0.0, HASH, 0xABCDEF01)[0] == colour


def test_lost_after_two_seconds_and_back():
    clock = ManualClock()
    reg = FleetRegistry(clock, HASH, 4)
    reg.on_status(2, status())
    clock.advance(LOST_AFTER_S - 0.1)
    reg.tick(0)
    assert reg.tiles()[0][1] == "green"
    clock.advance(0.2)
    reg.tick(0)
    assert reg.tiles()[0][1] == "grey"
    assert any("lost" in e.text for e in reg.events)
    reg.on_status(2, status())
    assert reg.tiles()[0][1] == "green" and "heard again" in reg.events[-1].text


@settings(max_examples=200, deadline=None)
@given(st.floats(1e9, 2e9), st.floats(-1.0, 1.0), st.floats(0.0, 0.5), st.floats(0.0, 0.5))
def test_time_sync_offset_is_within_half_the_round_trip(t1, theta, d_up, d_down):
    # The drone's clock is the ground's plus theta; the request takes d_up, the reply d_down.
    offset, rtt = sync_offset(t1, t1 + d_up + theta, t1 + d_up + d_down)
    assert rtt == pytest.approx(d_up + d_down, abs=1e-6)
    assert abs(offset - theta) <= rtt / 2 + 1e-6


def test_registry_keeps_the_shortest_round_trip_and_flags_a_clock_surely_off():
    clock = ManualClock()
    reg = FleetRegistry(clock, HASH, 4)
    reg.on_status(1, status())
    reg.on_status(2, status())
    assert reg.drones[1].clock_offset() is None
    t = 1_800_000_000.0
    reg.on_timesync(1, t, t + 0.004 + 0.001, t + 0.008)         # 8 ms round trip, offset +1 ms
    reg.on_timesync(1, t, t + 0.0005 + 0.0012, t + 0.001)       # 1 ms round trip: the better one
    reg.on_timesync(1, t, t - 1.0, t - 0.5)                     # a reply before its request: ignored
    off, rtt = reg.drones[1].clock_offset()
    assert rtt == pytest.approx(0.001, abs=1e-6) and off == pytest.approx(0.0012, abs=1e-6)   # UTC-sized floats
    assert not any("clock" in w for n, _, w in reg.tiles() if n == 1)
    reg.on_timesync(2, t, t + 0.001 + 2 * CLOCK_LIMIT_S, t + 0.002)
    assert ["clock +10.0 ms off"] == [r for n, c, w in reg.tiles() if n == 2 for r in w if "clock" in r]
    assert dict((n, c) for n, c, _ in reg.tiles())[2] == "yellow"


def test_show_hash_and_firmware_warnings():
    reg = FleetRegistry(ManualClock(), HASH, 4)
    reg.on_status(1, status())
    reg.on_status(2, status())
    reg.on_status(3, status(fw=0x12345678))
    reg.on_status(4, status(show=bytes(8)))
    tiles = {n: (c, why) for n, c, why in reg.tiles()}
    assert tiles[1][0] == "green"
    assert tiles[3] == ("yellow", ["firmware differs from the fleet"])
    assert tiles[4] == ("yellow", ["loaded show differs"])
    reg.on_status(1, status(dirty=1))
    assert "firmware dirty" in dict((n, w) for n, _, w in reg.tiles())[1]


def test_events_commands_and_timeouts():
    clock = ManualClock()
    reg = FleetRegistry(clock, HASH, 4)
    reg.on_status(1, status(mode=d.NS_MODE_PATH))
    reg.on_status(1, status(mode=d.NS_MODE_SAFETY_LANDING, flags=d.NS_LL_GEOFENCE_SOFT))
    kinds = [e.kind for e in reg.events]
    assert "failsafe" in kinds and "geofence" in kinds
    reg.on_status(2, status(mode=d.NS_MODE_PATH))
    reg.on_status(2, status(mode=d.NS_MODE_RETURN_HOME))                      # the show is over: the plan
    reg.on_status(3, status(mode=d.NS_MODE_PATH))
    reg.on_status(3, status(mode=d.NS_MODE_RETURN_HOME, flags=d.NS_LL_ARMED | d.NS_LL_FAILSAFE))   # a precaution
    assert [e.kind for e in reg.events if "-> return_home" in e.text] == ["mode", "failsafe"]
    cmd = reg.new_command("land", (1, 2))
    reg.on_ack(1, d.MAVLink_ns_command_ack_message(cmd.seq, d.NS_CMD_LAND, d.NS_RESULT_ACCEPTED, b""))
    assert cmd.state(clock.now()) == "waiting"
    clock.advance(3.5)
    assert cmd.state(clock.now()) == "timed out"
    reg.on_ack(2, d.MAVLink_ns_command_ack_message(cmd.seq, d.NS_CMD_LAND, d.NS_RESULT_REJECTED, b"not flying"))
    assert cmd.state(clock.now()) == "done" and cmd.acks[2] == ("rejected", "not flying")
    reg.tick(25)
    assert reg.events[-1].kind == "rejected"


def test_severity_sorting():
    reg = FleetRegistry(ManualClock(), HASH, 4)
    reg.on_status(1, status())
    reg.on_status(2, status(flags=d.NS_LL_RC_LOST))
    reg.on_status(3, status(flags=d.NS_LL_BATTERY_LOW))
    assert [n for n, _, _ in reg.tiles()] == [2, 3, 1]
