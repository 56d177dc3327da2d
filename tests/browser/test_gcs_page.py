"""The ground station in headless Chromium with 16 emulated drones: tiles, and a per-drone land command."""

from __future__ import annotations

import asyncio
import time

from choreography.compile import compile_show
from choreography.source import parse_show
from gcs.app import GroundStation
from link.clock import ScaledClock
from link.keys import init_master, load_master, provision_drone
from onboard.live import LiveDrone
from onboard.vehicle import M, FleetConfig
from tests.browser.conftest import free_port, serving, wait
from tests.conftest import ROOT


def test_dashboard_shows_16_tiles_and_lands_one_drone(browser, artifacts, tmp_path):
    show = compile_show(parse_show(ROOT / "shows" / "singapore16.toml"))
    init_master(tmp_path / "keys")
    keys = [provision_drone(tmp_path / "keys", n) for n in range(1, 17)]
    master = load_master(tmp_path / "keys")
    port = free_port()
    now = time.time()
    clock = ScaledClock(1.0, now, now)   # 16 live drones share one process here: real time keeps them fed
    state: dict = {}

    async def fleet(stop):
        gs = GroundStation(show, master, clock, [("127.0.0.1", 0), ("127.0.0.1", 0)], http_port=port,
                           log_path=tmp_path / "events.log")
        await gs.start()
        drones = [LiveDrone(show, n, keys[n - 1], gs.link_addrs, FleetConfig(seed=n), clock) for n in range(1, 17)]
        tasks = [asyncio.create_task(dr.run(stop)) for dr in drones] + [asyncio.create_task(gs.run(stop))]
        state.update(gs=gs, drones=drones, loop=asyncio.get_running_loop())
        await asyncio.gather(*tasks)

    with serving(fleet):
        wait(lambda: "gs" in state and len(state["gs"].registry.drones) == 16, "16 drones heard")
        wait(lambda: all(dr.fleet.preflight_ok.all() for dr in state["drones"]), "pre-flight checks")
        gs, loop = state["gs"], state["loop"]
        t1 = clock.utc() + 2.0
        loop.call_soon_threadsafe(gs.send_takeoff, t1, t1 + show.segments.takeoff_end_s + 30.0)
        five = state["drones"][4]
        wait(lambda: five.fleet.x[0, 2] > 4.0, "drone 5 climbing")

        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.goto(f"http://127.0.0.1:{port}")
        page.wait_for_function("document.querySelectorAll('.ns-tile').length === 16", timeout=30000)
        assert page.locator(".ns-tile[data-drone='5']").count() == 1
        field = page.get_by_label("drone", exact=True)
        field.fill("5")
        field.press("Enter")
        wait(lambda: int(gs.h_drone.value) == 5, "the drone field")
        page.get_by_role("button", name="land", exact=True).click()
        # The drone itself reports the command: its own mode, and its acknowledgement at the GCS.
        wait(lambda: five.fleet.mode[0] == M["land"], "drone 5 landing")
        assert any(e["cause"] == "operator command" for e in five.fleet.events[0]), five.fleet.events[0]
        wait(lambda: any(c.command == "land" and 5 in c.acks for c in gs.registry.commands.values()), "the ack")
        others = [dr.fleet.mode[0] for k, dr in enumerate(state["drones"]) if k != 4]
        assert M["land"] not in others
        page.wait_for_timeout(1500)                       # WebGL renders in software: give the scene a moment
        page.screenshot(path=str(artifacts / "gcs.png"))
        assert "land" in page.inner_text("body")
        page.close()
    assert "takeoff sent to 16 drone(s)" in (tmp_path / "events.log").read_text()


def test_fleet_wide_commands_ask_first(browser, tmp_path):
    """A fleet-wide command opens a confirmation; cancel sends nothing, confirm sends it."""
    show = compile_show(parse_show(ROOT / "shows" / "singapore16.toml"))
    init_master(tmp_path / "keys")
    master = load_master(tmp_path / "keys")
    port = free_port()
    now = time.time()
    clock = ScaledClock(1.0, now, now)
    state: dict = {}

    async def ground(stop):
        gs = GroundStation(show, master, clock, [("127.0.0.1", 0)], http_port=port)
        await gs.start()
        state["gs"] = gs
        await gs.run(stop)

    with serving(ground):
        wait(lambda: "gs" in state, "the ground station")
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{port}")
        page.get_by_role("button", name="land all", exact=True).click()
        page.get_by_text("land every drone?").wait_for(timeout=10000)
        page.get_by_role("button", name="cancel", exact=True).click()
        page.wait_for_timeout(500)
        assert not state["gs"].registry.commands
        page.get_by_role("button", name="land all", exact=True).click()
        page.get_by_role("button", name="confirm", exact=True).click()
        wait(lambda: any(c.command == "land" for c in state["gs"].registry.commands.values()), "the command")
        page.close()
