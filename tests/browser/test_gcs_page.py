"""The ground station in headless Chromium: tiles, alarms, tiered commands, selection (from a tile and by a
click on a drone in the 3-D view), a dead station;
no dashboard for a hostile page or a visit without the token.

Live tests fly `onboard.live.LiveDrone`s over the real encrypted link; the board tests feed a
scripted fleet (statuses from the plan, faults on demand) into the same station.
"""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
import pytest

from choreography.compile import compile_show
from choreography.source import parse_show
from gcs.app import GroundStation
from link import _dialect as d
from link.clock import ScaledClock
from link.keys import MasterKey, init_master, load_master, provision_drone
from onboard.live import LiveDrone
from onboard.vehicle import M, FleetConfig
from tests.browser.conftest import free_port, serving, wait
from tests.browser.scripted import Override, ScriptedFleet
from tests.conftest import ROOT, show_text

THIRTY_TWO = """\
[[formation]]
name = "wall"
at = 25.0
hold = 30.0
shape = { kind = "grid", rows = 4, cols = 8, spacing = 4.0, center = [0, 0, 20], plane = "xz" }
lights = { color = "#2060ff" }
"""


LIVE = 8
"""Live drones flown in one test process (the rest of the 16-drone show stays unheard): eight keep a
loaded 2-core machine from starving their loops."""


def payload(page) -> dict:
    return json.loads(page.locator("#ns-data").text_content())


@pytest.fixture(scope="module")
def show16(singapore16):
    return singapore16


def test_live_fleet_select_land_rejected_takeoff_and_two_step_terminate(browser, artifacts, tmp_path, show16):
    show = show16
    init_master(tmp_path / "keys")
    keys = [provision_drone(tmp_path / "keys", n) for n in range(1, LIVE + 1)]
    master = load_master(tmp_path / "keys")
    port = free_port()
    now = time.time()
    clock = ScaledClock(1.0, now, now)   # live drones share one process here: real time keeps them fed
    state: dict = {}

    async def fleet(stop):
        gs = GroundStation(show, master, clock, [("127.0.0.1", 0), ("127.0.0.1", 0)], http_port=port,
                           log_path=tmp_path / "events.log")
        await gs.start()
        drones = [LiveDrone(show, n, keys[n - 1], gs.link_addrs, FleetConfig(seed=n), clock, bind_host="127.0.0.1")
                  for n in range(1, LIVE + 1)]
        for dr in drones:
            dr.dirty = False          # a checkout with edits reports dirty firmware: not what this test is about
        tasks = [asyncio.create_task(dr.run(stop)) for dr in drones] + [asyncio.create_task(gs.run(stop))]
        state.update(gs=gs, drones=drones, loop=asyncio.get_running_loop())
        await asyncio.gather(*tasks)

    with serving(fleet):
        wait(lambda: "gs" in state and len(state["gs"].registry.drones) == LIVE, "the drones heard")
        wait(lambda: all(dr.fleet.preflight_ok.all() for dr in state["drones"]), "pre-flight checks")
        gs, loop, drones = state["gs"], state["loop"], state["drones"]
        t1 = clock.utc() + 2.0
        loop.call_soon_threadsafe(gs.send_takeoff, t1, t1 + show.segments.takeoff_end_s + 30.0)
        wait(lambda: gs.registry.schedule is not None, "the take-off accepted")
        schedule = gs.registry.schedule
        wait(lambda: drones[4].fleet.x[0, 2] > 4.0 and drones[6].fleet.x[0, 2] > 4.0, "drones 5 and 7 climbing")

        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(state["gs"].url)                        # the printed URL, with this run's token
        page.wait_for_function("document.querySelectorAll('.ns-tile').length === 16", timeout=30000)
        assert page.locator(".ns-tile.unheard").count() == 16 - LIVE
        # Selecting a drone from its tile.
        page.locator(".ns-tile[data-drone='5']").click()
        wait(lambda: gs.selected() == 5, "drone 5 selected from its tile")
        page.get_by_text("drone 5", exact=True).first.wait_for(timeout=10000)
        page.locator(".ns-tile.sel[data-drone='5']").wait_for(timeout=10000)     # the board's next redraw
        # The 3-D view draws where drone 5 would go if it aborted now: the compiled return route to its pad.
        wait(lambda: gs.scene.h_route.visible, "the abort route of drone 5")
        assert np.allclose(gs.scene.h_route.points[-1], show.home[4], atol=1e-3)

        # A flight command on one drone: a confirmation naming it, then the drone's own answer.
        page.get_by_role("button", name="land this drone", exact=True).click()
        dialog = page.get_by_role("dialog")
        dialog.get_by_text("drone 5", exact=False).first.wait_for(timeout=10000)
        dialog.get_by_role("button", name="land", exact=True).click()
        wait(lambda: drones[4].fleet.mode[0] == M["land"], "drone 5 landing")
        assert any(e["cause"] == "operator command" for e in drones[4].fleet.events[0])
        others = [dr.fleet.mode[0] for k, dr in enumerate(drones) if k != 4]
        assert M["land"] not in others
        page.get_by_text("land to drone 5: 1 accepted, 1 executed").wait_for(timeout=30000)
        # The operator's land is blue (an order), never an alarm or a toast.
        wait(lambda: page.locator(".ns-tile[data-drone='5']").get_attribute("data-health") == "blue", "a blue tile", 40)
        assert not [a for a in gs.monitor.alarms.active() if a.drone == 5]

        # A second take-off while flying: every drone refuses; the station's clock stays as it was.
        page.get_by_role("tab", name="Fleet").click()
        page.get_by_role("button", name="take-off", exact=True).click()
        page.get_by_role("dialog").get_by_role("button", name="take-off", exact=True).click()
        page.get_by_text(f"{LIVE} rejected (not in standby: drones 1-{LIVE})", exact=False).wait_for(timeout=15000)
        assert gs.registry.schedule == schedule
        p = payload(page)
        assert abs(p["clock"]["utc"] + p["clock"]["t1"] - schedule[0]) < 1e-3 and p["clock"]["show"] > 0

        # Terminate: two deliberate steps; a wrong confirmation sends nothing.
        page.get_by_role("tab", name="Drone").click()
        page.locator(".ns-tile[data-drone='7']").click()
        wait(lambda: gs.selected() == 7, "drone 7 selected")
        page.get_by_role("button", name="terminate this drone...", exact=True).click()
        dialog = page.get_by_role("dialog")
        dialog.get_by_text("Type 7 to confirm").wait_for(timeout=10000)
        dialog.locator("input").fill("8")
        page.wait_for_timeout(600)
        dialog.get_by_role("button", name="cut motors", exact=True).click()
        dialog.get_by_text("type 7 exactly: nothing was sent").wait_for(timeout=10000)
        assert not any(c.command == "terminate" for c in gs.registry.commands.values())
        assert drones[6].fleet.mode[0] != M["terminated"]
        dialog.locator("input").fill("7")
        page.wait_for_timeout(600)
        dialog.get_by_role("button", name="cut motors", exact=True).click()
        wait(lambda: drones[6].fleet.mode[0] == M["terminated"], "drone 7 terminated")
        assert [c.drones for c in gs.registry.commands.values() if c.command == "terminate"] == [(7,)]
        page.wait_for_timeout(1500)                       # WebGL renders in software: give the scene a moment
        page.screenshot(path=str(artifacts / "gcs-live.png"))
        page.close()
    log = (tmp_path / "events.log").read_text()
    assert f"takeoff sent to {LIVE} drone(s)" in log and "take-off scheduled" in log


def test_fleet_wide_commands_name_the_drones_and_cancel_sends_nothing(browser, tmp_path, show16):
    port = free_port()
    now = time.time()
    clock = ScaledClock(1.0, now, now)
    state: dict = {}

    async def ground(stop):
        gs = GroundStation(show16, MasterKey(1, bytes(32)), clock, [("127.0.0.1", 0)], http_port=port)
        await gs.start()
        fleet = ScriptedFleet(gs, drones=6)
        fleet.step()
        state["gs"] = gs
        await gs.run(stop)

    with serving(ground):
        wait(lambda: "gs" in state, "the ground station")
        gs = state["gs"]
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(state["gs"].url)                        # the printed URL, with this run's token
        page.get_by_role("tab", name="Fleet").click()
        page.get_by_role("button", name="land all", exact=True).click()
        page.get_by_role("dialog").get_by_text("Land drones 1-6?").wait_for(timeout=10000)
        page.get_by_role("button", name="cancel", exact=True).click()
        page.wait_for_timeout(500)
        assert not gs.registry.commands
        page.get_by_role("button", name="arm", exact=True).click()         # routine: one confirmation
        page.get_by_role("dialog").get_by_role("button", name="send", exact=True).click()
        wait(lambda: any(c.command == "arm" for c in gs.registry.commands.values()), "the command")
        page.close()


def _screen(camera, canvas: dict, p: np.ndarray) -> np.ndarray:
    """Page coordinates (px) of world points as this client's camera draws them (viser's camera pose is
    OpenCV's: P_world = R p_camera + t, x right, y down, z forward; `fov` vertical)."""
    from viser import transforms as tf

    r = tf.SO3(np.asarray(camera.wxyz)).as_matrix()
    c = (np.asarray(p, float) - np.asarray(camera.position)) @ r           # rows: R^T (P - t)
    f = (canvas["height"] / 2) / np.tan(camera.fov / 2)
    return np.column_stack([canvas["x"] + canvas["width"] / 2 + f * c[:, 0] / c[:, 2],
                            canvas["y"] + canvas["height"] / 2 + f * c[:, 1] / c[:, 2]])


def _on_canvas(page, xy: np.ndarray) -> list[bool]:
    """Whether a click at each page point (px) lands on the 3-D view's canvas (not on a panel over it)."""
    return page.evaluate("""(pts) => pts.map(([x, y]) => {
        const e = document.elementFromPoint(x, y); return e !== null && e.tagName === 'CANVAS'; })""",
                         [[float(x), float(y)] for x, y in xy])


def test_a_click_on_a_drone_in_the_3d_view_selects_it(browser, tmp_path, show16):
    port = free_port()
    now = time.time()
    clock = ScaledClock(1.0, now, now)
    state: dict = {}

    async def ground(stop):
        gs = GroundStation(show16, MasterKey(1, bytes(32)), clock, [("127.0.0.1", 0)], http_port=port)
        await gs.start()
        t1 = clock.utc() - 60.0                          # a minute into the show: the fleet in the air
        gs.registry.schedule = (t1, t1 + show16.segments.takeoff_end_s + 2.0)
        fleet = ScriptedFleet(gs)
        state["gs"] = gs
        while not stop.is_set():
            fleet.step()
            gs.redraw()
            await asyncio.sleep(0.1)
        gs.close()

    with serving(ground):
        wait(lambda: "gs" in state, "the ground station")
        gs = state["gs"]
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(gs.url)
        wait(lambda: any(c.camera._state.update_timestamp for c in gs.server.get_clients().values()),
             "the page's camera", timeout=60.0)
        camera = next(iter(gs.server.get_clients().values())).camera
        # The canvas is first laid out across the whole window, then beside the panels: project with the
        # camera the page reports once it is the settled canvas's.
        settled: dict = {}

        def laid_out() -> bool:
            canvas = page.evaluate("""() => { const c = Array.from(document.querySelectorAll('canvas'))
                .sort((a, b) => b.clientWidth * b.clientHeight - a.clientWidth * a.clientHeight)[0];
                const r = c.getBoundingClientRect();
                return {x: r.x, y: r.y, width: r.width, height: r.height, window: window.innerWidth}; }""")
            same = settled.get("canvas") == canvas
            settled["canvas"] = canvas
            return (same and canvas["x"] + canvas["width"] <= canvas["window"] + 1
                    and camera.aspect == pytest.approx(canvas["width"] / canvas["height"], rel=0.02))

        wait(laid_out, "the 3-D view laid out beside the panels, its camera reported", timeout=60.0)
        canvas = settled["canvas"]
        picked = []
        for tries in range(3):
            drawn = np.asarray(gs.scene._drawn, float)
            order = gs.scene._order.tolist()
            xy = _screen(camera, canvas, drawn)
            # The drone drawn farthest, on screen, from every other one and well inside the view: on the
            # canvas, not under a panel over it.
            inside = ((xy[:, 0] > canvas["x"] + 60) & (xy[:, 0] < canvas["x"] + canvas["width"] - 60)
                      & (xy[:, 1] > canvas["y"] + 160) & (xy[:, 1] < canvas["y"] + canvas["height"] - 60))
            inside &= np.array(_on_canvas(page, xy))
            gap = np.linalg.norm(xy[:, None] - xy[None], axis=2) + np.eye(len(xy)) * 1e9
            k = int(np.argmax(np.where(inside, gap.min(axis=1), -1.0)))
            n = order[k]
            if n == gs.selected():
                continue
            page.mouse.click(float(xy[k, 0]), float(xy[k, 1]))
            wait(lambda: gs.selected() == n, f"drone {n} selected by its click in the 3-D view", timeout=20.0)
            page.get_by_text(f"drone {n}", exact=True).first.wait_for(timeout=10000)   # its details and label
            picked.append(n)
            break
        assert picked
        # A click far from every drone selects nothing else.
        xy = _screen(camera, canvas, np.asarray(gs.scene._drawn, float))
        spots = [(canvas["x"] + fx * canvas["width"], canvas["y"] + fy * canvas["height"])
                 for fx, fy in ((0.1, 0.9), (0.9, 0.9), (0.5, 0.9), (0.1, 0.5), (0.9, 0.5))]
        spots = [q for q, hit in zip(spots, _on_canvas(page, np.array(spots))) if hit]
        spot = max(spots, key=lambda q: np.linalg.norm(xy - q, axis=1).min())
        assert np.linalg.norm(xy - spot, axis=1).min() > 80
        page.mouse.click(*spot)
        page.wait_for_timeout(1500)
        assert gs.selected() == picked[0]
        page.close()


def test_every_tile_word_fits_its_tile(browser, artifacts):
    """Each word the health rules can give, in a tile as the board draws it (the page's stylesheet,
    1280x800): none wider than the tile."""
    from gcs.fleet import tile_words
    from gcs.panels.board import script

    words = tile_words()
    assert "S-DESC" in words and "m255" in words
    css = json.loads(script().split("css.textContent = ", 1)[1].split(";\n", 1)[0])
    tiles = "".join(f"<div class='ns-tile ns-c{k % 5}'><span class='n'>{k + 1}</span><span class='w'>{w}</span>"
                    "<span class='b'><i style='width:60%'></i></span></div>" for k, w in enumerate(words))
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.set_content(f"<style>{css}</style><div class='ns-board'><div class='ns-tiles'>{tiles}</div></div>")
    shown = page.evaluate("() => Array.from(document.querySelectorAll('.ns-tile .w')).map("
                          "e => [e.textContent, e.scrollWidth, e.clientWidth])")
    page.screenshot(path=str(artifacts / "gcs-tile-words.png"))
    page.close()
    assert [w for w, _, _ in shown] == words
    assert not [(w, sw, cw) for w, sw, cw in shown if sw > cw]


def _board_show(tmp_path):
    src = tmp_path / "thirty_two.toml"
    src.write_text(show_text(THIRTY_TWO, drones=32, rows=4, cols=8))
    return compile_show(parse_show(src))


def test_board_32_tiles_at_1280x800_during_alarms_separation_and_a_dead_station(browser, artifacts, tmp_path):
    show = _board_show(tmp_path)
    port = free_port()
    now = time.time()
    clock = ScaledClock(1.0, now, now)
    state: dict = {}

    async def ground(stop):
        gs = GroundStation(show, MasterKey(1, bytes(32)), clock, [("127.0.0.1", 0), ("127.0.0.1", 0)], http_port=port)
        await gs.start()
        fleet = ScriptedFleet(gs)
        t1 = clock.utc() - 40.0                               # the wall, mid-show
        gs.registry.schedule = (t1, t1 + show.segments.takeoff_end_s + 2.0)
        state.update(gs=gs, fleet=fleet)

        async def feed():
            while not stop.is_set() and not state.get("kill"):
                fleet.step()
                for s in gs.endpoint.receiver.stats:
                    s.packets += 32
                    s.last_heard = clock.now()
                await asyncio.sleep(0.1)

        task = asyncio.create_task(feed())
        await gs.run(stop)
        await task

    with serving(ground):
        wait(lambda: "gs" in state, "the ground station")
        gs, fleet = state["gs"], state["fleet"]
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(state["gs"].url)                        # the printed URL, with this run's token
        page.wait_for_function("document.querySelectorAll('.ns-tile[data-health=green]').length === 32", timeout=30000)
        # Alarms: a precaution with a long cause, a warning, and drones 4 and 9 at 1.0 m (1.5 m required).
        fleet.override[3] = Override(mode=d.NS_MODE_SAFETY_DESCENDING,
                                     flags=d.NS_LL_GPS_BAD | d.NS_LL_RTK_LOST | d.NS_LL_FAILSAFE)
        fleet.override[7] = Override(flags=d.NS_LL_RTK_LOST | d.NS_LL_BATTERY_LOW)
        # Drone 9 flies 1 m from drone 4's plan whatever the time (an offset taken from one snapshot drifts
        # away as the plan moves on, and a loaded machine makes the gap long).
        fleet.override[9] = Override(near=4, offset_m=(0.0, 1.0, 0.0))
        alarms = page.locator("#ns-alarms")
        alarms.get_by_text("drone 3: GPS lost: safety descending").wait_for(timeout=30000)
        alarms.get_by_text("drones 4 and 9", exact=False).wait_for(timeout=30000)
        page.locator("[class*='Notification']", has_text="GPS lost: safety descending").first.wait_for(timeout=30000)
        # Every tile readable without scrolling, none covered (by a toast or anything else).
        boxes = page.evaluate("""() => Array.from(document.querySelectorAll('.ns-tile')).map(t => {
            const r = t.getBoundingClientRect();
            const top = document.elementFromPoint(r.x + r.width / 2, r.y + r.height / 2);
            return [r.x, r.y, r.width, r.height, t.contains(top)]; })""")
        assert len(boxes) == 32
        for x, y, w, h, on_top in boxes:
            assert 0 <= x and x + w <= 1280 and 0 <= y and y + h <= 800 and w >= 44 and h >= 36 and on_top
        assert page.locator(".ns-tile[data-drone='3']").get_attribute("data-health") == "red"
        assert page.locator(".ns-tile[data-drone='3'] .w").text_content() == "S-DESC"
        assert page.evaluate("() => Array.from(document.querySelectorAll('.ns-tile .w')).every("
                             "e => e.scrollWidth <= e.clientWidth)")          # no word cut off
        assert page.locator(".ns-tile[data-drone='7']").get_attribute("data-health") == "yellow"
        widths = {round(b[2]) for b in boxes}
        assert len(widths) == 1                              # fixed columns, whatever the words
        page.wait_for_timeout(1500)
        page.screenshot(path=str(artifacts / "gcs-board-32.png"))
        # The alarm selects its drone.
        alarms.get_by_text("drone 3: GPS lost: safety descending").click()
        wait(lambda: gs.selected() == 3, "drone 3 selected from its alarm")
        # The station dies: the page says so in red at once, and greys what it shows.
        assert not page.locator("#ns-lost").is_visible()
        state["kill"] = True
        gs._loop.call_soon_threadsafe(gs.close)
        page.wait_for_function("document.body.classList.contains('ns-stale')", timeout=10000)
        assert "CONNECTION LOST" in page.locator("#ns-lost").text_content()
        assert page.locator("#ns-lost").is_visible()
        page.close()


def test_radio_down_is_an_alarm(browser, tmp_path, show16):
    """Four live drones talk on radio 1 only: radio 2 hears nothing, and the board says so."""
    init_master(tmp_path / "keys")
    keys = [provision_drone(tmp_path / "keys", n) for n in range(1, 5)]
    master = load_master(tmp_path / "keys")
    port = free_port()
    now = time.time()
    clock = ScaledClock(1.0, now, now)
    state: dict = {}

    async def fleet(stop):
        gs = GroundStation(show16, master, clock, [("127.0.0.1", 0), ("127.0.0.1", 0)], http_port=port)
        await gs.start()
        drones = [LiveDrone(show16, n, keys[n - 1], gs.link_addrs[:1], FleetConfig(seed=n), clock,
                            bind_host="127.0.0.1") for n in range(1, 5)]
        tasks = [asyncio.create_task(dr.run(stop)) for dr in drones] + [asyncio.create_task(gs.run(stop))]
        state.update(gs=gs)
        await asyncio.gather(*tasks)

    with serving(fleet):
        wait(lambda: "gs" in state and len(state["gs"].registry.drones) == 4, "4 drones heard")
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(state["gs"].url)                        # the printed URL, with this run's token
        page.locator("#ns-alarms").get_by_text("radio 2 down", exact=False).wait_for(timeout=20000)
        assert "never received anything" in page.locator("#ns-alarms").text_content()
        page.close()


def test_a_hostile_page_and_a_tokenless_visit_get_no_dashboard(browser, tmp_path, show16):
    """A page from another origin opening the dashboard's WebSocket gets nothing; without the token neither
    the page nor its commands are served."""
    import http.server
    import threading

    port = free_port()
    now = time.time()
    clock = ScaledClock(1.0, now, now)
    state: dict = {}
    evil_port = free_port()
    (tmp_path / "evil").mkdir()
    (tmp_path / "evil" / "index.html").write_text(
        "<script>window.events = []; const ws = new WebSocket('ws://127.0.0.1:%d/', ['viser-v1.1.1']);"
        "ws.onopen = () => window.events.push('open'); ws.onmessage = () => window.events.push('message');"
        "ws.onerror = () => window.events.push('error'); ws.onclose = () => window.events.push('close');"
        "</script>" % port)
    handler = lambda *a, **k: http.server.SimpleHTTPRequestHandler(*a, directory=str(tmp_path / "evil"), **k)
    evil = http.server.ThreadingHTTPServer(("127.0.0.1", evil_port), handler)
    threading.Thread(target=evil.serve_forever, daemon=True).start()

    async def ground(stop):
        gs = GroundStation(show16, MasterKey(1, bytes(32)), clock, [("127.0.0.1", 0)], http_port=port)
        await gs.start()
        state["gs"] = gs
        await gs.run(stop)

    try:
        with serving(ground):
            wait(lambda: "gs" in state, "the ground station")
            gs = state["gs"]
            page = browser.new_page()
            page.goto(f"http://127.0.0.1:{port}/")                  # the bare URL, no token
            assert "needs its token" in page.inner_text("body")
            assert page.get_by_role("button", name="land all").count() == 0 and page.locator(".ns-tile").count() == 0
            page.goto(f"http://127.0.0.1:{evil_port}/")             # a hostile page in the same browser
            page.wait_for_function("window.events.includes('close')", timeout=10000)
            assert "open" not in page.evaluate("window.events") and "message" not in page.evaluate("window.events")
            # Even once this browser holds the dashboard's cookie, the hostile page gets nothing.
            page.goto(gs.url)
            page.get_by_role("tab", name="Fleet").click(timeout=30000)
            page.get_by_role("button", name="land all").wait_for(timeout=30000)
            page.goto(f"http://127.0.0.1:{evil_port}/")
            page.wait_for_function("window.events.includes('close')", timeout=10000)
            assert "open" not in page.evaluate("window.events")
            page.close()
            assert not gs.registry.commands and gs.access.refused >= 3
    finally:
        evil.shutdown()
