"""The rehearsal's air: link fault specs, the loss models, forgeries, the relay over loopback."""

from __future__ import annotations

import asyncio
import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from link import _dialect as d
from link.air import FORGERIES, Air, LinkFault, LinkFaultError, RadioChannel, forge, link_fault, parse_link_fault
from link.channel import TYPE_DATA
from link.clock import ManualClock
from link.udp import DroneEndpoint, GroundEndpoint
from tests.link.test_udp import MASTER, _status, _until
from tests.link.wire import Fleet


@pytest.mark.parametrize("text, expect", [
    ("radio_down:radio=2@60-120", LinkFault("radio_down", 2, 60.0, 120.0)),
    ("loss:percent=20", LinkFault("loss", None, -math.inf, math.inf, percent=20.0)),
    ("loss:percent=7.5%,radio=1@10", LinkFault("loss", 1, 10.0, math.inf, percent=7.5)),
    ("burst:percent=5,mean_ms=400@30", LinkFault("burst", None, 30.0, math.inf, percent=5.0, mean_ms=400.0)),
    ("forge:rate_hz=10@40-80", LinkFault("forge", None, 40.0, 80.0, rate_hz=10.0)),
])
def test_link_fault_specs_parse(text, expect):
    assert parse_link_fault(text) == expect


@pytest.mark.parametrize("text, says", [
    ("drop", "unknown link fault 'drop'"),
    ("loss", "loss needs percent"),
    ("loss:percent=120", "percent must be in [0, 100]"),
    ("burst:percent=5", "needs mean_ms"),
    ("radio_down:radio=0", "radio must be a radio number from 1"),
    ("radio_down:speed=3", "radio_down takes radio, not speed"),
    ("forge:rate_hz=x", "'rate_hz=x' is not KEY=NUMBER"),
    ("radio_down@50-20", "the window must end after it starts"),
    ("radio_down@later", "window 'later' is not T0 or T0-T1"),
])
def test_bad_link_fault_specs_say_what_to_change(text, says):
    with pytest.raises(LinkFaultError) as exc:
        parse_link_fault(text)
    assert says in str(exc.value) and text in str(exc.value)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=40))
def test_any_text_is_a_fault_or_a_link_fault_error(text):
    try:
        parse_link_fault(text)
    except LinkFaultError:
        pass


def test_bernoulli_loss_matches_its_percentage_only_inside_its_window():
    ch = RadioChannel([link_fault("loss", "t", percent=20.0, radio=1, start_s=10.0, end_s=20.0)], 2,
                      random.Random(1))
    inside = [ch.passes(0, 10.0 + k * 4.9e-4) for k in range(20000)]
    lost = 1 - np.mean(inside)
    assert abs(lost - 0.20) < 4 * math.sqrt(0.2 * 0.8 / 20000)             # four binomial sigmas
    assert all(ch.passes(0, t) for t in (9.99, 20.0, 30.0))                  # outside the window
    assert all(ch.passes(1, 15.0) for _ in range(1000))                      # the other radio
    assert all(ch.passes(0, None) for _ in range(100))                       # before take-off


def test_burst_loss_has_its_long_run_fraction_and_mean_fade_length():
    ch = RadioChannel([link_fault("burst", "t", percent=10.0, mean_ms=400.0)], 1, random.Random(2))
    dt = 0.01
    ok = np.array([ch.passes(0, k * dt) for k in range(400_000)])        # 4000 s at 100 Hz
    assert abs((1 - ok.mean()) - 0.10) < 0.015
    edges = np.diff(np.concatenate([[1], ok.astype(int), [1]]))
    fades = (np.nonzero(edges == 1)[0] - np.nonzero(edges == -1)[0]) * dt
    assert len(fades) > 500
    assert abs(fades.mean() - 0.4) < 0.05                                    # exponential, mean 400 ms
    # Losses cluster: after a lost datagram the next one 10 ms later is usually lost too.
    lost_after_lost = np.mean(~ok[1:][~ok[:-1]])
    assert lost_after_lost > 0.9


def test_radio_down_drops_everything_on_that_radio_only():
    ch = RadioChannel([link_fault("radio_down", "t", radio=2, start_s=5.0)], 2, random.Random(0))
    assert ch.passes(1, 4.9) and not ch.passes(1, 5.0) and not ch.passes(1, 1e6) and ch.passes(0, 6.0)


@pytest.mark.parametrize("captured_kind", ["data", "handshake"])
def test_every_forgery_is_rejected_for_the_reason_it_was_made_for(captured_kind):
    f = Fleet(n_links=1)
    f.drone.send([_status(1)])
    f.air.deliver()
    from_drone = [r.data for r in f.air.log if r.src[0].startswith("drone")]
    captured = next(dg for dg in from_drone if (dg[1] == TYPE_DATA) == (captured_kind == "data"))
    rx = f.ground.receiver
    packets = rx.stats[0].packets
    rng = random.Random(5)
    data = {"bit_flip": {"bad_tag", "replayed", "unknown_session"}, "replay": {"replayed"},
            "moved_counter": {"bad_tag"}}
    shake = {"bit_flip": {"bad_handshake", "stale_handshake"}, "replay": {"stale_handshake"},
             "moved_counter": {"bad_handshake"}}
    expected = {**(data if captured_kind == "data" else shake),
                "unknown_sender": {"unknown_sender"}, "wrong_key": {"wrong_key"}, "oversized": {"oversized"},
                "forged_handshake": {"bad_handshake"},
                "random": {"truncated", "bad_version", "unknown_sender", "wrong_key", "unknown_type",
                           "unknown_session", "bad_tag", "bad_handshake"}}
    assert set(expected) == set(FORGERIES)
    session = f.ground.session_of(3)
    for kind in FORGERIES:
        for _ in range(50):
            before = dict(rx.stats[0].rejected)
            out = f.ground.datagram_received(forge(kind, captured, rng), ("forger", 0), 0)
            assert out.status == "rejected", kind
            grew = {r for r, n in rx.stats[0].rejected.items() if n > before.get(r, 0)}
            assert grew <= expected[kind], (kind, grew)
    assert rx.stats[0].packets == packets and f.ground.session_of(3) == session
    # The window did not move: the drone's next real datagram is still accepted.
    f.drone.send([_status(2)])
    f.air.deliver()
    assert rx.stats[0].packets == packets + 1


def test_the_relay_carries_both_ways_drops_a_pulled_radio_and_rejects_forgeries():
    async def main():
        got = []
        clock = ManualClock()
        ground = GroundEndpoint(MASTER, clock, [("127.0.0.1", 0), ("127.0.0.1", 0)], drones=[3],
                                on_message=lambda s, m, link: got.append((m.utc_ms, link)))
        addrs = await ground.start()
        show_t = {"t": 0.0}
        sim = {"t": 0.0}
        air = Air(addrs, [link_fault("radio_down", "t", radio=2, start_s=10.0),
                          link_fault("forge", "t", rate_hz=200.0, start_s=0.0)],
                  show_time=lambda: show_t["t"], sim_now=lambda: sim["t"], speed=1.0, seed=3)
        front = await air.start()
        assert front != addrs
        drone_got = []
        drone = DroneEndpoint(MASTER.derive(3), clock, front, bind_host="127.0.0.1",
                              on_message=lambda s, m, link: drone_got.append((m.get_type(), link)))
        await drone.start()
        await _until(lambda: ground.session_of(3) is not None)          # the handshake crosses the relay
        base = sum(s.packets + s.duplicates for s in ground.receiver.stats)
        for k in range(5):
            drone.send([_status(k)])
        await _until(lambda: sum(s.packets + s.duplicates for s in ground.receiver.stats) == base + 10)
        ground.send(3, [d.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)])   # replies go back through the relay
        await _until(lambda: len(drone_got) == 1)
        show_t["t"] = 10.0                                                  # radio 2 goes down
        for k in range(5, 10):
            drone.send([_status(k)])
        await _until(lambda: len(got) == 10)
        assert sorted(u for u, _ in got) == list(range(10))
        assert all(link == 0 for u, link in got if u >= 5)
        # Radio 1's copies can arrive before radio 2's reach the relay: wait for those to be counted.
        await _until(lambda: air.stats[1].dropped_up >= 5, timeout=10.0)
        assert air.stats[1].dropped_up == 5 and air.stats[0].dropped_up == 0
        for _ in range(40):                                                 # let the forgers run
            sim["t"] += 0.01
            await asyncio.sleep(0.01)
        air.close()
        forged = sum(sum(s.forged.values()) for s in air.stats)
        assert forged >= 20
        rejected = (sum(s.rejected_total for s in ground.receiver.stats)
                    + sum(s.rejected_total for s in drone.receiver.stats))
        assert rejected >= 0.8 * forged       # replays of a copy first taken on the other link count as duplicates
        assert sorted(u for u, _ in got) == list(range(10))               # nothing forged was accepted
        assert len(drone_got) == 1
        ground.close()
        drone.close()

    asyncio.run(main())
