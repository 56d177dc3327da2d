"""Fleet registry and health: one meaning per colour, causes in words, lost drones, show-hash and firmware checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.fleet import (AIRBORNE, BLUE, CLOCK_OFF, GREEN, GREY, LANDING_UNPLANNED, OFF_PAD, OFF_PLAN, ORDERED,
                       PREFLIGHT_LATE, RED, SEPARATION, SILENT, YELLOW, FleetRegistry, HealthConfig, classify,
                       decode_flags, sync_offset)
from link import _dialect as d
from link.clock import ManualClock

HASH = bytes(range(8))
FLYING = d.NS_LL_ARMED | d.NS_LL_PREFLIGHT_OK


def status(mode=d.NS_MODE_PATH, flags=FLYING, fw=0xABCDEF01, dirty=0, show=HASH, v_cms=(0, 0, 0), utc_ms=0):
    return d.MAVLink_ns_fleet_status_message(utc_ms, 1000, 2000, 30000, 0, fw, flags, 0, 24000, 20, mode, 18, 6, dirty,
                                             list(show), *v_cms)


def key(mode, flags=FLYING, bits=0):
    return flags | (mode << 16) | bits


def state(mode, flags=FLYING, bits=0):
    h = classify(key(mode, flags, bits))
    return h.colour, h.word


def test_history_keeps_position_and_estimated_velocity():
    from link.mavlink import MavCodec

    codec = MavCodec(4)
    wire = codec.parse(codec.pack(status(v_cms=(125, -340, 7)))).messages[0]    # through the wire format
    reg = FleetRegistry(ManualClock(), HASH, 4)
    reg.on_status(4, wire)
    assert reg.drones[4].samples()[-1].tolist() == pytest.approx([0.0, 1.0, 2.0, 30.0, 1.25, -3.4, 0.07])
    reg.on_status(4, codec.parse(codec.pack(status())).messages[0])      # zero extensions: MAVLink 2 trims them
    assert reg.drones[4].samples()[-1][4:].tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("mode, expected", [
    (d.NS_MODE_STANDBY, (GREEN, "ready")), (d.NS_MODE_TAKEOFF, (BLUE, "takeoff")), (d.NS_MODE_HOLD, (BLUE, "wait")),
    (d.NS_MODE_PATH, (GREEN, "show")), (d.NS_MODE_RETURN_HOME, (BLUE, "home")), (d.NS_MODE_LAND, (BLUE, "land")),
    (d.NS_MODE_LANDED, (GREEN, "landed")), (d.NS_MODE_POSITION_HOLD, (BLUE, "hold")),
    (d.NS_MODE_SAFETY_LANDING, (RED, "S-LAND")), (d.NS_MODE_SAFETY_DESCENDING, (RED, "S-DESC")),
    (d.NS_MODE_TERMINATED, (RED, "KILLED"))])
def test_each_mode_has_one_colour_and_one_word(mode, expected):
    assert state(mode) == expected


def test_the_planned_landing_is_blue_and_a_precaution_return_is_red():
    # After the show the drones go home on the plan: no failsafe bit, blue, no reason to alarm.
    assert state(d.NS_MODE_RETURN_HOME) == (BLUE, "home") and not classify(key(d.NS_MODE_RETURN_HOME)).reasons
    assert state(d.NS_MODE_LAND) == (BLUE, "land")
    # A precaution's return (the failsafe bit) is red and names its cause.
    h = classify(key(d.NS_MODE_RETURN_HOME, FLYING | d.NS_LL_FAILSAFE | d.NS_LL_RTK_LOST))
    assert (h.colour, h.word) == (RED, "RTH") and h.reasons[0].text == "RTK lost: return home"
    assert state(d.NS_MODE_LAND, FLYING | d.NS_LL_FAILSAFE) == (RED, "RTH")
    # The operator's order is blue, whatever the failsafe bit says.
    h = classify(key(d.NS_MODE_RETURN_HOME, FLYING | d.NS_LL_FAILSAFE, ORDERED))
    assert (h.colour, h.word) == (BLUE, "home") and h.reasons[0].text == "return home (operator)"
    assert state(d.NS_MODE_LANDED, d.NS_LL_FAILSAFE) == (YELLOW, "RTH'd")       # home after a precaution


@pytest.mark.parametrize("flags, cause", [
    (d.NS_LL_GPS_BAD | d.NS_LL_RTK_LOST, "GPS lost: safety descending"),
])
def test_a_precaution_says_its_cause_in_words(flags, cause):
    h = classify(key(d.NS_MODE_SAFETY_DESCENDING, FLYING | d.NS_LL_FAILSAFE | flags))
    assert h.reasons[0].text == cause and h.reasons[0].kind == "precaution"


@pytest.mark.parametrize("flags, text", [
    (d.NS_LL_BATTERY_CRITICAL | d.NS_LL_BATTERY_LOW, "battery critical: safety landing"),
    (d.NS_LL_RC_LOST, "RC link lost: safety landing"), (d.NS_LL_ATTITUDE_LIMIT, "attitude beyond 45 deg: safety landing"),
    (d.NS_LL_TRACKING_ERROR, "tracking error over the limit: safety landing"), (0, "safety landing")])
def test_safety_landing_causes(flags, text):
    assert classify(key(d.NS_MODE_SAFETY_LANDING, FLYING | flags)).reasons[0].text == text


def test_termination_causes_and_the_operators_kill():
    assert classify(key(d.NS_MODE_TERMINATED, d.NS_LL_GEOFENCE_HARD)).reasons[0].text == "hard geofence breached: motors cut"
    both = d.NS_LL_IMU1_BAD | d.NS_LL_IMU2_BAD
    assert classify(key(d.NS_MODE_TERMINATED, both)).reasons[0].text == "both IMUs failed: motors cut"
    h = classify(key(d.NS_MODE_TERMINATED, 0, ORDERED))
    assert (h.colour, h.word) == (RED, "KILLED") and h.reasons[0].kind == "ordered"   # red, but no alarm


RED_BITS = [d.NS_LL_GEOFENCE_HARD, d.NS_LL_GPS_BAD, d.NS_LL_BATTERY_CRITICAL, d.NS_LL_HIGHLEVEL_FAULT, d.NS_LL_RC_LOST,
            d.NS_LL_ATTITUDE_LIMIT, d.NS_LL_TRACKING_ERROR]
YELLOW_BITS = [d.NS_LL_GEOFENCE_SOFT, d.NS_LL_RTK_LOST, d.NS_LL_BATTERY_LOW, d.NS_LL_GCS_LOST, d.NS_LL_IMU1_BAD,
               d.NS_LL_IMU2_BAD]
NEUTRAL = [d.NS_LL_ARMED, d.NS_LL_PREFLIGHT_OK]


@pytest.mark.parametrize("bit", RED_BITS + YELLOW_BITS + NEUTRAL)
def test_every_status_bit_has_its_colour(bit):
    colour, word = state(d.NS_MODE_PATH, d.NS_LL_PREFLIGHT_OK | bit)
    assert colour == (RED if bit in RED_BITS else YELLOW if bit in YELLOW_BITS else GREEN), decode_flags(bit)
    if colour != GREEN:
        assert decode_flags(bit)[0] in [r.kind for r in classify(key(d.NS_MODE_PATH, d.NS_LL_PREFLIGHT_OK | bit)).reasons]


@pytest.mark.parametrize("bit, word", [(SEPARATION, "sep"), (OFF_PLAN, "off-plan"), (LANDING_UNPLANNED, "land?"),
                                       (OFF_PAD, "off pad"), (CLOCK_OFF, "clock")])
def test_ground_side_warnings_are_yellow(bit, word):
    assert state(d.NS_MODE_PATH, FLYING, bit) == (YELLOW, word)


def test_silent_is_grey_and_outranks_everything():
    assert state(d.NS_MODE_SAFETY_LANDING, FLYING, SILENT | AIRBORNE) == (GREY, "silent")
    assert classify(key(d.NS_MODE_PATH, FLYING, SILENT | AIRBORNE)).reasons[0].severity == RED
    assert classify(key(d.NS_MODE_STANDBY, 0, SILENT)).reasons[0].severity == YELLOW    # on the ground


def test_preflight_in_progress_is_blue_then_a_warning():
    assert state(d.NS_MODE_STANDBY, 0) == (BLUE, "check")
    assert state(d.NS_MODE_STANDBY, 0, PREFLIGHT_LATE) == (YELLOW, "check")
    assert state(d.NS_MODE_STANDBY, d.NS_LL_PREFLIGHT_OK) == (GREEN, "ready")


def test_words_fit_a_tile():
    # Every word the board can show fits a 48 px tile at 9 px (about 8 characters).
    from gcs import fleet

    words = {w for _, w in fleet._MODE_WORD.values()} | {w for _, w, _ in fleet._RED_FLAGS + fleet._YELLOW_FLAGS}
    words |= set(fleet._PRECAUTION_WORD.values())
    assert max(len(w) for w in words) <= 8, words


def test_lost_after_two_seconds_and_back():
    clock = ManualClock()
    reg = FleetRegistry(clock, HASH, 4)
    reg.on_status(2, status())
    clock.advance(HealthConfig().lost_after_s + 0.1)
    reg.tick(0)
    assert any("lost" in e.text for e in reg.events)
    reg.on_status(2, status())
    assert "heard again" in reg.events[-1].text


def test_a_drone_outside_the_show_is_ignored():
    reg = FleetRegistry(ManualClock(), HASH, 4)
    reg.on_status(5, status())
    reg.on_status(0, status())
    assert not reg.drones


@settings(max_examples=200, deadline=None)
@given(st.floats(1e9, 2e9), st.floats(-1.0, 1.0), st.floats(0.0, 0.5), st.floats(0.0, 0.5))
def test_time_sync_offset_is_within_half_the_round_trip(t1, theta, d_up, d_down):
    # The drone's clock is the ground's plus theta; the request takes d_up, the reply d_down.
    offset, rtt = sync_offset(t1, t1 + d_up + theta, t1 + d_up + d_down)
    assert rtt == pytest.approx(d_up + d_down, abs=1e-6)
    assert abs(offset - theta) <= rtt / 2 + 1e-6


def _keys(reg):
    a = reg.arrays()
    return dict(zip(a["drone"].tolist(), reg.health_keys(a, np.zeros(len(a["drone"]), np.int64)).tolist()))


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
    reg.on_timesync(2, t, t + 0.001 + 2 * HealthConfig().clock_limit_s, t + 0.002)
    reg.on_status(3, status())
    reg.on_timesync(3, t, t + 0.003 + 0.0055, t + 0.006)       # 5.5 ms off, but to within 3 ms: not surely
    keys = _keys(reg)
    assert not keys[1] & CLOCK_OFF and keys[2] & CLOCK_OFF and not keys[3] & CLOCK_OFF


def test_a_clock_found_off_after_the_fleet_was_classified_is_flagged_at_the_next_update():
    reg = FleetRegistry(ManualClock(), HASH, 4)
    reg.on_status(1, status())
    t = 1_800_000_000.0
    reg.on_timesync(1, t, t + 0.0005, t + 0.001)                # on time
    assert not _keys(reg)[1] & CLOCK_OFF
    reg.on_timesync(1, t, t + 0.0001 + 2 * HealthConfig().clock_limit_s, t + 0.0002)   # a better exchange: off
    assert _keys(reg)[1] & CLOCK_OFF


def test_show_hash_and_firmware_warnings():
    reg = FleetRegistry(ManualClock(), HASH, 4)
    reg.on_status(1, status())
    reg.on_status(2, status())
    reg.on_status(3, status(fw=0x12345678))
    reg.on_status(4, status(show=bytes(8)))
    words = {n: classify(k).word for n, k in _keys(reg).items()}
    assert words == {1: "show", 2: "show", 3: "fw", 4: "show?"}
    reg.on_status(4, status())                                   # the right show loaded: the warning goes
    reg.on_status(1, status(dirty=1))
    words = {n: classify(k).word for n, k in _keys(reg).items()}
    assert words[4] == "show" and words[1] == "fw"


def test_preflight_late_after_the_grace():
    clock = ManualClock()
    reg = FleetRegistry(clock, HASH, 4)
    reg.on_status(1, status(mode=d.NS_MODE_STANDBY, flags=0))
    assert not _keys(reg)[1] & PREFLIGHT_LATE
    clock.advance(HealthConfig().preflight_grace_s + 0.5)
    reg.on_status(1, status(mode=d.NS_MODE_STANDBY, flags=0))
    assert _keys(reg)[1] & PREFLIGHT_LATE


def test_health_is_classified_once_per_distinct_state():
    reg = FleetRegistry(ManualClock(), HASH, 1000)
    for n in range(1, 1001):
        reg.on_status(n, status(flags=FLYING | (d.NS_LL_RTK_LOST if n % 100 == 0 else 0)))
    a = reg.arrays()
    colours, health = reg.health(reg.health_keys(a, np.zeros(1000, np.int64)))
    assert len(reg._health_cache) == 2 and (colours == YELLOW).sum() == 10
    assert health[99].word == "RTK" and health[0].word == "show"


@settings(max_examples=20, deadline=None)
@given(st.lists(st.integers(1, 100), min_size=1, max_size=100, unique=True), st.integers(0, 2**31))
def test_the_fleet_arrays_hold_each_drone_s_last_status_however_many_came_in_at_once(again, seed):
    # 100 statuses then a few: a batch written a column at a time and one written as rows give the same table.
    rng = np.random.default_rng(seed)
    reg = FleetRegistry(ManualClock(), HASH, 100)

    def heard(n):
        x, y, z, err = (int(v) for v in rng.integers(-10**6, 10**6, 4))
        return d.MAVLink_ns_fleet_status_message(int(rng.integers(0, 10**9)), x, y, z, 0, int(rng.integers(1, 9)),
                                                 int(rng.integers(0, 2**16)), 0, int(rng.integers(20000, 26000)),
                                                 abs(err), int(rng.integers(0, 12)), 18, 6, 0, list(HASH))

    last = {n: heard(n) for n in range(1, 101)}
    for n, m in last.items():
        reg.on_status(n, m)
    for batch in (None, again):
        if batch is not None:
            for n in batch:
                last[n] = heard(n)
                reg.on_status(n, last[n])
        a = reg.arrays()
        want = np.array([[m.mode, m.ll_flags, m.x_mm, m.y_mm, m.z_mm, m.battery_mv, m.utc_ms, m.tracking_error_mm,
                          m.firmware_commit] for m in last.values()])
        got = np.column_stack([a["mode"], a["flags"], np.round(a["p"] * 1000), np.round(a["battery_v"] * 1000),
                               np.round(a["utc_s"] * 1000), np.round(a["error_m"] * 1000), a["fw"]])
        assert (a["drone"] == np.arange(1, 101)).all() and (got == want).all()


def test_plans_are_relayed_to_the_drones_near_the_sender_only():
    reg = FleetRegistry(ManualClock(), HASH, 4)
    for n, x_mm in ((1, 0), (2, 30_000), (3, 65_000)):
        msg = status()
        msg.x_mm = x_mm
        reg.on_status(n, msg)
    assert reg.near(1, (0.0, 2.0, 30.0)) == [2]           # 3 is 65 m away; never back to the sender
    assert reg.near(2, (30.0, 2.0, 30.0)) == [1, 3]
    assert reg.near(4, (0.0, 2.0, 30.0), radius_m=1.0) == [1]


def test_the_ground_station_relays_a_drones_own_plan_and_nothing_else(tmp_path):
    from choreography.compile import compile_show
    from choreography.source import parse_show
    from gcs.app import GroundStation
    from link.keys import init_master, load_master
    from tests.conftest import SIMPLE_FORMATIONS, show_text

    src = tmp_path / "s.toml"
    src.write_text(show_text(SIMPLE_FORMATIONS))
    init_master(tmp_path / "keys")
    gs = GroundStation(compile_show(parse_show(src)), load_master(tmp_path / "keys"), ManualClock(),
                       [("127.0.0.1", 0)], gui=False)
    sent = []
    gs.endpoint.send = lambda n, msgs: sent.append((n, [m.get_type() for m in msgs]))
    for n in (1, 2, 3):
        gs._on_message(n, status(), 1)
    plan = d.MAVLink_ns_plan_message(1000, 1000, 2000, 30000, [0] * 57, 2, 20, 10, 3)
    gs._on_message(2, plan, 1)
    assert sent == [(1, ["NS_PLAN"]), (3, ["NS_PLAN"])]
    sent.clear()
    gs._on_message(3, plan, 1)                             # drone 3 sending drone 2's plan: dropped
    assert sent == []


def _wire(msgs):
    """The messages as the link hands them over: packed into MAVLink 2 frames and parsed back."""
    from link.mavlink import MavCodec

    codec = MavCodec(1)
    return codec.parse(b"".join(codec.pack(m) for m in msgs)).messages


_FIELDS = st.fixed_dictionaries({
    "utc_ms": st.integers(0, 2**64 - 1), "x_mm": st.integers(-2**31, 2**31 - 1), "y_mm": st.integers(-2**31, 2**31 - 1),
    "z_mm": st.integers(-2**31, 2**31 - 1), "utc_offset_us": st.integers(-2**31, 2**31 - 1),
    "firmware_commit": st.integers(0, 2**32 - 1), "ll_flags": st.integers(0, 2**16 - 1),
    "heading_cdeg": st.integers(0, 2**16 - 1), "battery_mv": st.integers(0, 2**16 - 1),
    "tracking_error_mm": st.integers(0, 2**16 - 1), "mode": st.integers(0, 255), "satellites": st.integers(0, 255),
    "fix_type": st.integers(0, 255), "firmware_dirty": st.integers(0, 255),
    "show_hash": st.lists(st.integers(0, 255), min_size=8, max_size=8),
    "vx_cms": st.integers(-2**15, 2**15 - 1), "vy_cms": st.integers(-2**15, 2**15 - 1),
    "vz_cms": st.integers(-2**15, 2**15 - 1)})


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(_FIELDS, st.just(None)), min_size=1, max_size=40))
def test_status_records_read_every_field_of_every_frame_as_pymavlink_does(fields):
    from gcs.fleet import status_records

    # None: a status of zeros but its first field, which MAVLink 2 trims to one byte of payload.
    msgs = [d.MAVLink_ns_fleet_status_message(**f) if f else status(mode=0, flags=0, fw=0, show=bytes(8), utc_ms=7)
            for f in fields]
    for m in msgs:
        if not fields[0]:
            m.x_mm = m.y_mm = m.z_mm = m.battery_mv = m.tracking_error_mm = m.satellites = m.fix_type = 0
    got = _wire(msgs)
    rec = status_records(got)
    assert rec is not None and len(rec) == len(got)
    for r, m in zip(rec, got):
        for name in m.fieldnames:
            want = getattr(m, name)
            assert (list(r[name]) if name == "show_hash" else int(r[name])) == want, name
    assert status_records([status()]) is None                  # built here, never framed: nothing to read


def _registry_state(reg):
    a = reg.arrays()
    return ({n: (v.mode, v.flags, v.last_heard, v.status.utc_ms, len(v.history), [m.utc_ms for m in v.history],
                 sorted(v.awaiting), v.ordered) for n, v in reg.drones.items()},
            sorted((e.drone or 0, e.kind, e.text) for e in reg.events), sorted(reg._lost),
            {k: a[k].tolist() for k in a}, reg._static_bits().tolist(), reg.mode_changes)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 3))
def test_a_batch_of_statuses_leaves_the_registry_as_the_same_statuses_one_at_a_time(seed, repeats):
    from gcs.fleet import BATCH_AT_LEAST

    rng = np.random.default_rng(seed)
    n = 160
    clocks = [ManualClock(), ManualClock()]
    one, batch = (FleetRegistry(c, HASH, n) for c in clocks)
    modes = [d.NS_MODE_STANDBY, d.NS_MODE_PATH, d.NS_MODE_LAND, d.NS_MODE_RETURN_HOME, d.NS_MODE_SAFETY_LANDING]
    flag_bits = [FLYING, FLYING | d.NS_LL_GEOFENCE_SOFT, FLYING | d.NS_LL_GEOFENCE_HARD, FLYING | d.NS_LL_RTK_LOST]

    def statuses(k, every=False):
        # Some drones twice (two statuses between updates), some not of the show, some new; or the whole
        # fleet once, in order (the usual batch).
        who = list(range(1, n + 1)) if every else rng.choice(np.arange(-2, n + 4), size=k).tolist()
        msgs = _wire([status(mode=int(rng.choice(modes)), flags=int(rng.choice(flag_bits)),
                             fw=int(rng.choice([0xABCDEF01, 0xABCDEF01, 0x1234])), dirty=int(rng.random() < 0.1),
                             show=HASH if rng.random() < 0.9 else bytes(8), v_cms=tuple(rng.integers(-3, 3, 3).tolist()),
                             utc_ms=int(rng.integers(0, 10**9))) for _ in who])
        return who, msgs

    for step in range(2 + repeats):
        who, msgs = statuses(int(rng.integers(BATCH_AT_LEAST, 3 * BATCH_AT_LEAST)), every=step in (1, 2))
        if step == 1:
            # A command accepted by some: its effect awaited in their next statuses; some drones lost.
            for reg in (one, batch):
                cmd = reg.new_command("land", tuple(range(1, 40)))
                for k in range(1, 40, 2):
                    reg.on_ack(k, d.MAVLink_ns_command_ack_message(cmd.seq, d.NS_CMD_LAND, d.NS_RESULT_ACCEPTED, b""))
            for c in clocks:
                c.advance(HealthConfig().lost_after_s + 0.5)
            for reg in (one, batch):
                reg.tick(0)
        for k, m in zip(who, msgs):
            one.on_status(k, m)
        batch.on_statuses(who, msgs)
        assert _registry_state(batch) == _registry_state(one)
        for c in clocks:
            c.advance(0.1)
    for reg in (one, batch):
        reg.tick(0)
    assert _registry_state(batch) == _registry_state(one)
    assert [c.executed for c in batch.commands.values()] == [c.executed for c in one.commands.values()]
