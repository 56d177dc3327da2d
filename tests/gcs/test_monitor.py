"""The health monitor on scripted fleets: alarms that mean something, and none that do not."""

from __future__ import annotations

import types

import numpy as np
import pytest

from gcs.fleet import BLUE, GREEN, GREY, RED, YELLOW, FleetRegistry, HealthConfig
from gcs.monitor import FleetMonitor
from link import _dialect as d
from link.clock import ManualClock
from link.udp import LinkStats
from tests.browser.scripted import Override, ScriptedFleet


@pytest.fixture(scope="module")
def show(singapore16):
    return singapore16


class Rig:
    """A registry, a monitor and a scripted fleet on a manual clock; radios that hear every step."""

    def __init__(self, show, started_s: float | None = 60.0):
        self.clock = ManualClock()
        self.registry = FleetRegistry(self.clock, bytes.fromhex(show.source_sha256)[:8], show.n_drones)
        self.monitor = FleetMonitor(self.registry, show, 2)
        gs = types.SimpleNamespace(show=show, clock=self.clock, registry=self.registry, monitor=self.monitor)
        self.fleet = ScriptedFleet(gs)
        self.links = [LinkStats(), LinkStats()]
        if started_s is not None:
            t1 = self.clock.utc() - started_s
            self.registry.schedule = (t1, t1 + show.segments.takeoff_end_s + 2.0)

    def step(self, n: int = 1, dt: float = 0.1):
        for _ in range(n):
            self.clock.advance(dt)
            self.fleet.step()
            for s in self.links:
                s.packets += 16
                s.last_heard = self.clock.now()
            snap = self.monitor.update(self.links)
        return snap

    def alarms(self):
        return [a.text for a in self.monitor.alarms.active()]


def test_a_nominal_show_raises_nothing_and_is_green(show):
    rig = Rig(show)
    snap = rig.step(20)
    assert (snap.colour == GREEN).all() and rig.alarms() == [] and np.nanmax(snap.deviation_m) < 0.01   # mm and ms on the wire


def test_the_planned_return_and_landing_are_blue_and_silent(show):
    rig = Rig(show, started_s=show.segments.show_end_s + 2.0 + 2.0)       # in the planned return home
    snap = rig.step(5)
    assert (snap.colour == BLUE).all() and {h.word for h in snap.health} == {"home"}
    assert rig.alarms() == [] and not snap.raised


def test_a_precaution_is_one_red_alarm_with_its_cause(show):
    rig = Rig(show)
    rig.step(3)
    rig.fleet.override[3] = Override(mode=d.NS_MODE_SAFETY_DESCENDING,
                                     flags=d.NS_LL_GPS_BAD | d.NS_LL_RTK_LOST | d.NS_LL_FAILSAFE)
    snap = rig.step()
    assert rig.alarms() == ["drone 3: GPS lost: safety descending"]
    assert snap.raised[0].severity == RED and snap.colour[2] == RED


def test_the_operators_return_home_all_is_no_alarm(show):
    rig = Rig(show)
    rig.step(3)
    rig.registry.new_command("return_home", tuple(range(1, 17)))
    for n in range(1, 17):
        rig.fleet.override[n] = Override(mode=d.NS_MODE_RETURN_HOME, flags=d.NS_LL_FAILSAFE)
    snap = rig.step(5)
    assert rig.alarms() == [] and (snap.colour == BLUE).all()
    assert [e.kind for e in rig.registry.events if "-> return_home" in e.text] == ["mode"] * 16


def test_separation_below_the_minimum_from_the_telemetry(show):
    rig = Rig(show)
    rig.step(3)
    snap = rig.monitor.last
    # Put drone 9 next to drone 4 (1.03 m apart, 3 m required).
    k4 = int(np.nonzero(snap.drone == 4)[0][0])
    k9 = int(np.nonzero(snap.drone == 9)[0][0])
    plan4 = rig.monitor.plan.positions(np.array([float(snap.show_time_s[k4])]), np.array([4]))[0]
    plan9 = rig.monitor.plan.positions(np.array([float(snap.show_time_s[k9])]), np.array([9]))[0]
    rig.fleet.override[9] = Override(offset_m=tuple(plan4 + np.array([1.03, 0.0, 0.0]) - plan9))
    snap = rig.step()
    sep = [a for a in rig.monitor.alarms.active() if a.key[0] == "separation"]
    assert len(sep) == 1 and sep[0].severity == RED and sep[0].key == ("separation", 4, 9)
    apart = float(sep[0].text.split(" m apart")[0].rsplit(" ", 1)[1])
    assert apart < 1.5 and "m apart, 3.00 m required" in sep[0].text
    assert snap.colour[k4] == YELLOW and snap.health[k4].word == "sep"
    # Once raised, it holds until the pair is back above the minimum, then clears.
    rig.step(15)
    assert [a for a in rig.monitor.alarms.active() if a.key[0] == "separation"]
    rig.fleet.override.pop(9)
    rig.step(15)
    assert not [a for a in rig.monitor.alarms.active() if a.key[0] == "separation"]
    assert f"closest {apart:.2f} m" in rig.monitor.alarms.listing()[-1].text   # the worst is kept


@pytest.mark.parametrize("gap, alarm", [(0.0, False), (0.05, False), (0.15, True)])
def test_the_separation_allowance(show, gap, alarm):
    # Drones on pads exactly the minimum apart, with centimetres of noise, must not flap.
    clock = ManualClock()
    reg = FleetRegistry(clock, bytes.fromhex(show.source_sha256)[:8], show.n_drones)
    mon = FleetMonitor(reg, show, 1)
    for n, x in ((1, 0.0), (2, show.min_separation_m - gap)):
        reg.on_status(n, d.MAVLink_ns_fleet_status_message(0, int(x * 1000), 0, 20000, 0, 1, d.NS_LL_ARMED, 0, 24000, 0,
                                                           d.NS_MODE_PATH, 18, 6, 0, [0] * 8))
    mon.update([LinkStats()])
    assert bool([a for a in mon.alarms.active() if a.key[0] == "separation"]) == alarm


def test_a_stale_position_takes_no_part_in_the_separation_check(show):
    # Drone 2 last reported 1 s ago (not silent yet) where drone 1 is now: no separation alarm.
    clock = ManualClock()
    reg = FleetRegistry(clock, bytes.fromhex(show.source_sha256)[:8], show.n_drones)
    mon = FleetMonitor(reg, show, 1)
    at = lambda x: d.MAVLink_ns_fleet_status_message(0, int(x * 1000), 0, 20000, 0, 1, d.NS_LL_ARMED, 0, 24000, 0,  # noqa: E731
                                                    d.NS_MODE_PATH, 18, 6, 0, [0] * 8)
    reg.on_status(2, at(0.5))
    clock.advance(1.0)
    reg.on_status(1, at(0.0))
    mon.update([LinkStats()])
    assert not [a for a in mon.alarms.active() if a.key[0] == "separation"]


def test_off_plan_after_it_holds_for_a_second(show):
    rig = Rig(show)
    rig.fleet.override[5] = Override(offset_m=(0.0, 2.0, 0.0))
    rig.step(5)
    assert rig.alarms() == []                                   # half a second: not yet
    rig.step(6)
    assert rig.alarms() == ["drone 5: 2.0 m off its planned position"]
    rig.fleet.override[5] = Override(offset_m=(0.0, 1.0, 0.0))
    rig.step(12)
    assert rig.alarms() == []


def test_a_drone_gone_silent_in_the_air_is_grey_and_a_red_alarm(show):
    rig = Rig(show)
    rig.step(3)
    rig.fleet.override[12] = Override(silent=True)
    snap = rig.step(25)
    k = int(np.nonzero(snap.drone == 12)[0][0])
    assert snap.colour[k] == GREY
    text = rig.monitor.alarms.active()[0].text
    assert text.startswith("drone 12: silent for ") and text.endswith("(in the air when last heard)")


def test_landing_off_plan_and_off_the_pad(show):
    rig = Rig(show)
    rig.step(3)
    rig.fleet.override[6] = Override(mode=d.NS_MODE_LAND)         # nobody here ordered it, no precaution
    snap = rig.step()
    assert "drone 6: landing off-plan" in rig.alarms()
    rig.fleet.override[6] = Override(mode=d.NS_MODE_LANDED)
    snap = rig.step()
    k = int(np.nonzero(snap.drone == 6)[0][0])
    assert snap.colour[k] == YELLOW and any("m off its pad" in a for a in rig.alarms())


def test_a_precaution_landing_on_a_cleared_condition_keeps_its_alarm_in_the_list(show):
    rig = Rig(show)
    rig.step(2)
    rig.fleet.override[2] = Override(mode=d.NS_MODE_RETURN_HOME, flags=d.NS_LL_FAILSAFE | d.NS_LL_RTK_LOST)
    rig.step(2)
    assert rig.alarms() == ["drone 2: RTK lost: return home"]
    rig.fleet.override.pop(2)
    rig.step(15)
    assert rig.alarms() == [] and rig.monitor.alarms.listing()[0].text == "drone 2: RTK lost: return home"


def test_radio_down_while_the_other_hears(show):
    rig = Rig(show)
    rig.step(2)
    for _ in range(30):
        rig.clock.advance(0.1)
        rig.fleet.step()
        rig.links[1].packets += 16
        rig.links[1].last_heard = rig.clock.now()
        rig.monitor.update(rig.links)
    assert rig.alarms() == ["radio 1 down: nothing received for 3 s+"]


def test_config_defaults_are_documented():
    import dataclasses

    for f in dataclasses.fields(HealthConfig):
        assert f.default is not dataclasses.MISSING


def test_a_fleet_wide_warning_follows_each_drone(show):
    """Every drone warns at once (one distinct state: its conditions are reused while its drones stay the
    same); one recovers and warns again, and the list follows each drone."""
    rig = Rig(show)
    rig.step(3)
    for n in range(1, 17):
        rig.fleet.override[n] = Override(flags=d.NS_LL_RTK_LOST)
    rig.step(3)
    assert sorted(rig.alarms()) == sorted(f"drone {n}: RTK lost" for n in range(1, 17))
    del rig.fleet.override[5]
    rig.step(15)                                           # past the clearing delay
    assert "drone 5: RTK lost" not in rig.alarms() and len(rig.alarms()) == 15
    rig.fleet.override[5] = Override(flags=d.NS_LL_RTK_LOST)
    snap = rig.step()
    assert "drone 5: RTK lost" in rig.alarms() and [a.drone for a in snap.raised] == [5]
    for n in (1, 2):
        rig.fleet.override[n] = Override(flags=d.NS_LL_RTK_LOST | d.NS_LL_BATTERY_LOW)
    rig.step(15)
    assert len([t for t in rig.alarms() if t.endswith("RTK lost")]) == 16
    assert sorted(t for t in rig.alarms() if t.endswith("battery low")) == ["drone 1: battery low", "drone 2: battery low"]


def test_an_unchanged_fleet_keeps_its_classification_and_a_change_is_classified_at_once(show):
    rig = Rig(show)
    rig.step(3)
    a = rig.step()
    b = rig.step()
    assert b.states is a.states and b.health is a.health           # every drone as it was: not classified again
    rig.fleet.override[3] = Override(flags=d.NS_LL_RTK_LOST)
    c = rig.step()
    assert c.states is not b.states and c.colour[2] == YELLOW and c.health[2].word == "RTK"
    assert any(t.startswith("drone 3: RTK lost") for t in rig.alarms())
    rig.step()                                                      # the alarm holds on the kept classification
    assert any(t.startswith("drone 3: RTK lost") for t in rig.alarms())
    del rig.fleet.override[3]
    rig.step(15)
    assert rig.alarms() == []


def test_between_looks_at_the_closest_pair_a_pair_coming_too_close_is_found_at_once(show, monkeypatch):
    import gcs.monitor as monitor

    monkeypatch.setattr(monitor, "BRUTE_FORCE_MAX", 4)          # the shortcut of a large fleet, on 16 drones
    rig = Rig(show)
    looked = rig.step()
    held = rig.step()
    assert looked.closest is not None and held.closest is None  # between looks, a fleet holding: no search
    k4 = int(np.nonzero(held.drone == 4)[0][0])
    k9 = int(np.nonzero(held.drone == 9)[0][0])
    st = held.show_time_s
    plan4 = rig.monitor.plan.positions(np.array([float(st[k4])]), np.array([4]))[0]
    plan9 = rig.monitor.plan.positions(np.array([float(st[k9])]), np.array([9]))[0]
    rig.fleet.override[9] = Override(offset_m=tuple(plan4 + np.array([1.03, 0.0, 0.0]) - plan9))
    rig.step()                                                  # still between looks
    assert [a.key for a in rig.monitor.alarms.active() if a.key[0] == "separation"] == [("separation", 4, 9)]
