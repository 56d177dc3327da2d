"""The board and the selected drone's panel: a change of state is sent at once, numbers at most twice a second."""

from __future__ import annotations

import types

from gcs.fleet import FleetRegistry
from gcs.monitor import FleetMonitor
from gcs.panels.board import NUMBERS_EVERY_S, BoardPanel
from gcs.panels.drone import DETAILS_EVERY_S, DronePanel
from link import _dialect as d
from link.clock import ManualClock
from link.udp import LinkStats
from tests.browser.scripted import Override, ScriptedFleet


class Element:
    """A GUI element that counts the contents assigned to it."""

    def __init__(self, log, name, content=""):
        object.__setattr__(self, "_log", log)
        object.__setattr__(self, "_name", name)
        object.__setattr__(self, "content", content)
        object.__setattr__(self, "value", "")

    def __setattr__(self, key, value):
        self._log.append((self._name, key))
        object.__setattr__(self, key, value)


class Gui:
    def __init__(self):
        self.log: list[tuple[str, str]] = []
        self.made = 0
        self._websock_interface = types.SimpleNamespace(queue_message=lambda m: None)

    def _add(self, content=""):
        self.made += 1
        return Element(self.log, f"e{self.made}", content)

    def add_html(self, content):
        return self._add(content)

    def add_text(self, label, value, hint=""):
        return self._add()


class Rig:
    def __init__(self, show):
        self.clock = ManualClock()
        self.registry = FleetRegistry(self.clock, bytes.fromhex(show.source_sha256)[:8], show.n_drones)
        self.monitor = FleetMonitor(self.registry, show, 1)
        self.show = show
        self.fleet = ScriptedFleet(types.SimpleNamespace(show=show, clock=self.clock, registry=self.registry,
                                                         monitor=self.monitor))
        t1 = self.clock.utc() - 60.0
        self.registry.schedule = (t1, t1 + show.segments.takeoff_end_s + 2.0)
        self.links = [LinkStats()]

    def step(self, dt=0.1):
        self.clock.advance(dt)
        self.fleet.step()
        self.links[0].packets += 16
        self.links[0].last_heard = self.clock.now()
        return self.monitor.update(self.links)


def test_the_board_sends_a_new_state_at_once_and_battery_bars_twice_a_second(singapore16):
    rig, gui = Rig(singapore16), Gui()
    board = BoardPanel(gui, types.SimpleNamespace(gui=gui))
    fleet = board.h_fleet._name
    sent = lambda: sum(1 for name, key in gui.log if name == fleet and key == "content")   # noqa: E731
    rig.step()
    board.update(singapore16, rig.step(), rig.monitor.alarms, rig.registry.schedule, None)
    assert sent() == 1
    rig.fleet.override[2] = Override(battery_mv=22000)              # drone 2's bar drops, its state does not
    board.update(singapore16, rig.step(), rig.monitor.alarms, rig.registry.schedule, None)
    assert sent() == 1                                               # a number: it waits
    for _ in range(int(NUMBERS_EVERY_S / 0.1)):
        board.update(singapore16, rig.step(), rig.monitor.alarms, rig.registry.schedule, None)
    assert sent() == 2                                               # ...at most half a second
    rig.fleet.override[5] = Override(flags=d.NS_LL_RTK_LOST)
    board.update(singapore16, rig.step(), rig.monitor.alarms, rig.registry.schedule, None)
    assert sent() == 3 and '"RTK"' in board.h_fleet.content          # a new state: at this update


def test_the_selected_drone_s_numbers_at_most_twice_a_second_and_its_state_at_once(singapore16):
    rig, gui = Rig(singapore16), Gui()
    panel = DronePanel(gui, singapore16)
    panel.h_select.value = "4"
    details = panel.h_details._name
    sent = lambda: sum(1 for name, key in gui.log if name == details and key == "content")   # noqa: E731
    rig.step()
    panel.update(rig.registry, rig.step(), plots=False)
    assert sent() == 1 and "<b>drone 4</b>" in panel.h_details.content
    rig.fleet.override[4] = Override(offset_m=(0.0, 0.0, 0.5))      # it moves: its position is a number
    panel.update(rig.registry, rig.step(), plots=False)
    assert sent() == 1
    for _ in range(int(DETAILS_EVERY_S / 0.1)):
        panel.update(rig.registry, rig.step(), plots=False)
    assert sent() == 2
    rig.fleet.override[4] = Override(flags=d.NS_LL_BATTERY_LOW)
    panel.update(rig.registry, rig.step(), plots=False)
    assert sent() == 3 and "battery low" in panel.h_details.content
    panel.h_select.value = "7"
    panel.update(rig.registry, rig.step(), plots=False)
    assert sent() == 4 and "<b>drone 7</b>" in panel.h_details.content
