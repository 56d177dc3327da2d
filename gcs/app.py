"""The ground station: a viser dashboard over the encrypted fleet link.

viser serves the page from its own thread; the link runs on this process's asyncio loop. GUI
callbacks stay thin: they hand the operator's intent to the loop (`call_soon_threadsafe`), which
sends the commands; a redraw task updates the panels at 10 Hz (the telemetry rate) from the
registry through the health monitor.

Layout (dark, for a night show; fits 1280x800 without scrolling the board):
- right, the board (`panels.board`): the show clock (UTC, show time, phase and what comes next,
  t1 / t2 countdowns), every drone at a glance (tiles up to 32, a virtualised sortable, filterable
  table beyond), the alarm list, the commands' outcomes;
- left, the selected drone (`panels.drone`: details, its commands) and tabs for the fleet
  commands in tiers (`panels.commands`), the plots and the radios and event log;
- centre, the 3-D view (`scene`): the fleet in its lights, halos on precautions, the selected
  drone's path and the route it would fly if it aborted now (`abort_route`: the show on to its
  window's departure, then the compiled plan's return-home route, in orange); a click selects.

The dashboard is served through `access.DashboardAccess`: only a browser given this run's token,
on the dashboard's own page, gets anything (refusals go to the event log), and every command
control asks `may_command(client)`, which by default re-checks that client's own WebSocket
handshake against the same gate.
"""

from __future__ import annotations

import asyncio
import html
import time
from pathlib import Path

import numpy as np

from choreography.showfile import Show, route_trajectory
from link import _dialect as d
from link.clock import Clock
from link.keys import MasterKey
from link.networks import FleetGround, network_binds

from .access import DashboardAccess, new_token
from .alarms import toasts
from .audio import AudioPanel
from .fleet import COLOURS, COMMAND_NAMES, RED, Event, FleetRegistry, HealthConfig
from .monitor import FleetMonitor, Snapshot

_TOAST_COLOUR = {RED: "red"}
_STATUS_ID = d.MAVLINK_MSG_ID_NS_FLEET_STATUS
RED_TOAST_S = 30.0
YELLOW_TOAST_S = 12.0
"""How long toasts stay (the alarm list keeps every alarm; a toast only draws the eye to it)."""
PLOT_EVERY = 10
"""Redraws between plot updates (1 Hz: the plots are for trends, and each costs viser a cast and a
comparison of its arrays)."""
ROUTE_STEP_S = 0.5
"""Sampling step of the drawn abort route, s."""


class GroundStation:
    """Dashboard, registry and link together.

    Args:
        show: the compiled show the fleet flies.
        master: fleet master key.
        clock: UTC clock (real or scaled).
        links: (host, port) per radio link to bind, for network 1; a fleet on several networks binds one
            socket per radio per network (`link.networks.network_binds`: port 0 stays any port).
        http_host: address the dashboard binds (loopback by default).
        http_port: its port.
        log_path: event log file.
        gui: serve the dashboard (False: headless, the link and registry only).
        config: the health monitor's thresholds.
        access: who may use the dashboard (default: a fresh token on `http_host`).
        may_command: whether a dashboard client may command the fleet (asked on every command and on
            acknowledging alarms; default `access.may_command`: the client's handshake passed the gate).
    """

    def __init__(self, show: Show, master: MasterKey, clock: Clock, links: list[tuple[str, int]],
                 http_host: str = "127.0.0.1", http_port: int = 8080, log_path: str | Path | None = None,
                 gui: bool = True, config: HealthConfig = HealthConfig(), access: DashboardAccess | None = None,
                 may_command=None):
        self.show = show
        self.clock = clock
        self.registry = FleetRegistry(clock, bytes.fromhex(show.source_sha256)[:8], show.n_drones, config)
        self.monitor = FleetMonitor(self.registry, show, len(links))
        self.endpoint = FleetGround(master, clock, network_binds(links, show.networks.count),
                                    show.networks.members, on_message=self._on_message)
        self.http_host, self.http_port = http_host, http_port
        self.log_path = Path(log_path) if log_path else None
        self.access = access or DashboardAccess(http_host, new_token())
        self.may_command = may_command or self.access.may_command
        self._refusals_logged = (0, -1e18)
        self._logged = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self.server = None
        self.gui = gui
        self.link_addrs: list[tuple[str, int]] = []
        """Network 1's bound (host, port) per radio."""
        self.network_addrs: list[list[tuple[str, int]]] = []
        """Per network, the bound (host, port) per radio."""
        self._redraws = 0
        self._status_from: list[int] = []
        self._statuses: list = []
        """The statuses the link handed over since the last update (drone numbers, messages), oldest first."""
        self._new_queued = False
        self._heard = self.registry.drones
        self._hoard = 4 * show.n_drones
        """Whether one of them is from a drone the registry has not heard yet (then whatever asks which
        drones are heard takes them first: the registry knows every drone heard; the last statuses of
        the others wait at most one update)."""
        self._sent: dict[int, object] = {}
        """Sequence number -> the command's messages for one drone (drone -> list), to repeat them."""
        self.audio: AudioPanel | None = None

    def take_statuses(self) -> None:
        """Hand the registry the statuses received since the last call, as one batch
        (`FleetRegistry.on_statuses`: a fleet's statuses cost a few numpy calls, not one Python call
        each); run at every update, and before an acknowledgement (which may depend on them)."""
        if self._statuses:
            drones, msgs = self._status_from, self._statuses
            self._status_from, self._statuses, self._new_queued = [], [], False
            self.registry.on_statuses(drones, msgs)

    @property
    def schedule(self) -> tuple[float, float] | None:
        """(t1, t2) UTC of the take-off the fleet accepted, or None (a rejected take-off changes nothing)."""
        return self.registry.schedule

    # ------------------------------------------------------------------ link side (asyncio thread)

    def _on_message(self, sender: int, msg, link: int) -> None:
        if msg.id == _STATUS_ID:
            # Kept for the next update, which takes them all at once (`take_statuses`): this runs for
            # every drone at 10 Hz.
            self._status_from.append(sender)
            self._statuses.append(msg)
            if sender not in self._heard:
                self._new_queued = True
            if len(self._statuses) > self._hoard:                     # no update for a while: do not hoard
                self.take_statuses()
            return
        kind = msg.get_type()
        if kind == "NS_COMMAND_ACK":
            self.take_statuses()                                  # what the drone said before it answered
            self.registry.on_ack(sender, msg)
        elif kind == "TIMESYNC" and msg.tc1 != 0:                 # a drone's reply to our request
            if self._new_queued:
                self.take_statuses()                              # the registry knows every drone heard
            self.registry.on_timesync(sender, msg.ts1 / 1e9, msg.tc1 / 1e9, self.clock.utc())
        elif kind == "NS_PLAN" and msg.drone == self.endpoint.system_id(sender):   # its own prediction only
            if self._new_queued:
                self.take_statuses()
            # The NMPC's information exchange: forwarded to the drones that could meet it, each under its key.
            # Its `drone` field is a system id, which names the drone only on its own network: it is relayed
            # to the neighbours on that network (the others still have its compiled path).
            net = self.endpoint.address(sender)[0]
            for n in self.registry.near(sender, (msg.x_mm / 1000.0, msg.y_mm / 1000.0, msg.z_mm / 1000.0)):
                if self.endpoint.address(n)[0] == net:
                    self.endpoint.send(n, [msg])

    def send_command(self, command: int | str, drones: tuple[int, ...] | None = None) -> None:
        """Send a fleet command to some drones (default: all heard), each under its own key.

        Each drone gets it on its own network (`link.networks.FleetGround`), addressed by its system id
        there: a command to every drone reaches every network.

        Args:
            command: an NS_CMD_* code or its name (`land`, `return_home`, `hold`, ...).
            drones: the drones (default every drone heard).
        """
        self.take_statuses()                                      # every drone heard so far
        name = COMMAND_NAMES.get(command, str(command)) if isinstance(command, int) else command
        code = getattr(d, f"NS_CMD_{name.upper()}")
        targets = tuple(n for n in (drones or sorted(self.registry.drones)) if self.endpoint.address(n) is not None)
        pending = self.registry.new_command(name, targets)
        sysid = self.endpoint.system_id
        self._remember(pending.seq, lambda n: [d.MAVLink_ns_fleet_command_message(pending.seq, sysid(n), code)])
        for n in targets:
            self.endpoint.send(n, self._sent[pending.seq](n))

    def send_takeoff(self, t1: float, t2: float, path_id: int = 1) -> None:
        """takeoff(h, t1, n, t2) to every drone heard; h is the compiled take-off altitude.

        The station's clock adopts (t1, t2) only when a drone accepts it.
        """
        self.take_statuses()                                      # every drone heard so far
        targets = tuple(sorted(self.registry.drones))
        pending = self.registry.new_command("takeoff", targets, schedule=(t1, t2),
                                            effect_after=self.clock.now() + (t1 - self.clock.utc()))
        msg = d.MAVLink_ns_takeoff_message(int(t1 * 1000), int(t2 * 1000), pending.seq,
                                           int(round(self.show.takeoff_altitude_m * 100)), 0, path_id)
        self._remember(pending.seq, lambda n: [msg])
        for n in targets:
            self.endpoint.send(n, [msg])

    def send_takeoff_in(self, in_s: float, hold_s: float) -> None:
        """Take off `in_s` seconds from now; the path starts `hold_s` after the climb."""
        t1 = self.clock.utc() + in_s
        self.send_takeoff(t1, t1 + self.show.segments.takeoff_end_s + hold_s)

    def send_origin_sync(self) -> None:
        """Broadcast the leader's position and heading: the show origin (paper 6.1.1)."""
        self.take_statuses()                                      # every drone heard so far
        targets = tuple(sorted(self.registry.drones))
        pending = self.registry.new_command("origin_sync", targets)
        o = self.show.origin
        msg = d.MAVLink_ns_origin_sync_message(int(o.lat_deg * 1e7), int(o.lon_deg * 1e7), int(o.amsl_m * 1000),
                                               pending.seq, int(round(self.show.heading_deg * 100)) % 36000, 0)
        self._remember(pending.seq, lambda n: [msg])
        for n in targets:
            self.endpoint.send(n, [msg])

    def _remember(self, seq: int, messages) -> None:
        self._sent[seq] = messages
        for old in [s for s in self._sent if s not in self.registry.commands]:
            del self._sent[old]                          # the registry forgot it: nothing to repeat

    def repeat_unanswered(self, seq: int) -> tuple[int, ...]:
        """Send command `seq` again, under the same sequence number, to its drones that have not answered.

        A datagram or its answer lost on every radio leaves a command unanswered; a drone answers a repeat
        again and obeys it once (`onboard.live`). Returns the drones it went to again.
        """
        cmd, messages = self.registry.commands.get(seq), self._sent.get(seq)
        if cmd is None or messages is None:
            return ()
        again = tuple(n for n in cmd.drones if n not in cmd.acks)
        cmd.note_repeat(again)
        for n in again:
            self.endpoint.send(n, messages(n))
        return again

    def repeat_due(self) -> list[tuple[int, tuple[int, ...]]]:
        """Send again every command some drone has not answered `orders.REPEAT_AFTER_S` after it was last
        sent, at most `orders.REPEATS` times (`FleetRegistry.due_repeats`); run at every update.

        Returns:
            [(sequence number, the drones it went to again)].
        """
        done = []
        for seq, drones in self.registry.due_repeats():
            messages = self._sent.get(seq)
            if messages is None:
                continue
            for n in drones:
                self.endpoint.send(n, messages(n))
            done.append((seq, drones))
        return done

    @property
    def url(self) -> str | None:
        """The dashboard's address with its token (None before `start`, or headless)."""
        if self.server is None:
            return None
        return self.access.url(self.server.get_port())

    def in_loop(self, fn, *args) -> None:
        """Run fn on the link's loop (GUI callbacks come from viser's thread)."""
        assert self._loop is not None
        self._loop.call_soon_threadsafe(fn, *args)

    def selected(self) -> int | None:
        """The drone selected on the dashboard."""
        return self.h_drone.selected() if self.server is not None else None

    def select(self, drone: int) -> None:
        """Select a drone (from the 3-D view; tiles and rows write the field in the page)."""
        if self.server is not None:
            self.h_drone.h_select.value = str(drone)

    async def start(self) -> None:
        """Open the link sockets and the dashboard."""
        self._loop = asyncio.get_running_loop()
        self.network_addrs = await self.endpoint.start()
        self.link_addrs = self.network_addrs[0]
        if self.gui:
            self._build_gui()

    async def run(self, stop: asyncio.Event) -> None:
        """Heartbeat the fleet at 1 Hz, redraw at 10 Hz, run the registry's checks and repeat the commands not
        answered (`repeat_due`) until `stop` is set.

        The heartbeat matters: a drone that hears nothing from the GCS for 10 s returns home.
        """
        beat = d.MAVLink_heartbeat_message(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE, 3)
        next_beat = 0.0
        try:
            while not stop.is_set():
                if self.clock.now() >= next_beat:
                    # With the heartbeat, a time-sync request (MAVLink TIMESYNC, tc1 = 0) stamped per drone.
                    for n in sorted(self.registry.drones):
                        self.endpoint.send(n, [beat, d.MAVLink_timesync_message(0, int(self.clock.utc() * 1e9))])
                    next_beat = self.clock.now() + 1.0
                self.take_statuses()
                self.registry.tick(sum(s.rejected_total for s in self.endpoint.receiver.stats))
                self.repeat_due()
                self.redraw()
                await asyncio.sleep(0.1)
        finally:
            self.close()

    def close(self) -> None:
        """Stop the dashboard and the link."""
        self.endpoint.close()
        if self.server is not None:
            self.server.stop()
            self.server = None

    # ------------------------------------------------------------------ dashboard (viser)

    def _build_gui(self) -> None:
        from .panels.board import BoardPanel
        from .panels.commands import CommandsPanel
        from .panels.drone import DronePanel
        from .scene import FleetScene

        self.server = server = self.access.serve(self.http_port, verbose=False)
        gui = server.gui
        gui.configure_theme(dark_mode=True, show_logo=False, show_share_button=False, control_width="large",
                            titlebar_content=None)
        gui.set_panel_label(f"{self.show.name}: {self.show.n_drones} drones")
        main = gui.main_panel
        main.dock_right()
        main.set_width(430)
        self.h_board = BoardPanel(gui, server)
        ack = gui.add_button("acknowledge alarms", color="gray")
        ack.on_click(lambda e: self.monitor.alarms.acknowledge() if self.may_command(e.client) else None)
        self.h_commands = CommandsPanel(gui, self, self.may_command)
        self.h_commands.add_acks(gui)
        left = gui.add_panel()
        with left.add_tab("Drone"):
            self.h_drone = DronePanel(gui, self.show)
            self.h_commands.add_drone_buttons(gui)
        with left.add_tab("Fleet"):
            self.h_commands.add_fleet(gui)
        with left.add_tab("Plots"):
            self.h_drone.add_plots(gui)
        with left.add_tab("Radios"):
            self.h_links = gui.add_markdown("")
            self.h_events = gui.add_markdown("")
        left.dock_left()
        left.set_width(330)
        self.scene = FleetScene(server, self.show, self.monitor.plan, self.select)
        h_paths = gui.add_checkbox("all planned paths", False)
        h_paths.on_update(lambda _: self.scene.show_all_paths(h_paths.value))
        # The music follows the show clock once the take-off is scheduled (rehearsals: the simulated clock).
        self.audio = AudioPanel(gui, self.show.music) if self.show.music is not None else None
        self._selected_drawn: int | None = None
        self._route_key: tuple[int, int] | None = None

    def redraw(self) -> None:
        """One update: the statuses received since the last, the monitor, every panel, the toasts and the
        event log (the monitor headless too)."""
        self.take_statuses()
        snap = self.monitor.update(self.endpoint.receiver.stats)
        self._log_alarms(snap)
        if self.server is None:
            self._notify_and_log([])
            return
        self._redraws += 1
        # One update, one hand-over to viser's thread: its messages are queued together and sent as one
        # window (each property write outside `atomic` wakes viser's loop on its own).
        with self.server.atomic():
            sel = self.selected()
            if sel != self._selected_drawn:
                self.scene.select(sel)
                self._selected_drawn = sel
            sched = self.registry.schedule
            self._draw_route(sel, float(self.show.segments.show_time(self.clock.utc(), *sched)) if sched else None)
            self.h_board.update(self.show, snap, self.monitor.alarms, self.registry.schedule, sel)
            self.h_commands.update(self.clock.now())
            self.h_drone.update(self.registry, snap, plots=self._redraws % PLOT_EVERY == 0)
            if self._redraws % PLOT_EVERY == 0:
                self._draw_links(snap)
            self._draw_fleet(snap)
        self._notify_and_log(snap.raised)
        if self.audio is not None:
            self._play_music()

    def _draw_route(self, sel: int | None, t_show: float | None) -> None:
        """The selected drone's return-home route if it aborted now (redrawn when it changes, at most once a
        second: the stretch of show before the departure shortens as time runs)."""
        key = None if sel is None or t_show is None else (sel, int(t_show))
        if key == self._route_key:
            return
        self._route_key = key
        got = abort_route(self.show, sel, t_show, "return") if key is not None else None
        self.scene.set_route(None if got is None else got[0])

    def _play_music(self) -> None:
        sched, utc = self.registry.schedule, self.clock.utc()
        st = float(self.show.segments.show_time(utc, *sched)) if sched is not None else None
        rate = float(getattr(self.clock, "speed", 1.0))
        waiting = (sched is not None and utc < sched[1] and st is not None
                   and st >= self.show.segments.takeoff_end_s - 1e-6)          # the hold before t2
        running = st is not None and 0.0 <= st < self.show.duration_s and not waiting
        self.audio.update(st if st is not None else 0.0, running, rate, self.clock.now() / rate)

    def _draw_fleet(self, snap: Snapshot) -> None:
        if not len(snap.drone):
            return
        if snap.show_time_s is None:
            lights = np.full((len(snap.drone), 3), 150, np.uint8)
        else:
            lights = self.monitor.plan.lights(snap.show_time_s, snap.drone, dark=(110, 110, 110))  # off: still seen
        self.scene.draw(snap, lights)

    def _draw_links(self, snap: Snapshot) -> None:
        now = self.clock.now()
        lines = []
        sends = self.endpoint.send_report()
        for i, (st, rs) in enumerate(zip(self.endpoint.receiver.stats, snap.radios)):
            heard = f"{now - st.last_heard:.1f} s ago" if st.last_heard is not None else "never"
            why = ", ".join(f"{html.escape(r)} {n}" for r, n in sorted(st.rejected.items(), key=lambda kv: -kv[1])[:4])
            errors = (f"; **{sends[i]['errors']} send errors** ({html.escape(sends[i]['last_error'] or '')})"
                      if sends[i]["errors"] else "")
            lines.append(f"- radio {rs.radio}: **{rs.state}**, {rs.loss:.0%} lost (last seconds); {st.packets} packets, "
                         f"{st.duplicates} duplicates, {st.lost} lost, {st.rejected_total} rejected"
                         + (f" ({why})" if why else "") + f"; last heard {heard}{errors}")
        text = "**Radios**\n\n" + "\n".join(lines)
        if text != self.h_links.content:
            self.h_links.content = text
        ev = self.registry.events[-15:]
        text = "**Events**\n\n" + "\n".join(
            f"- {time.strftime('%H:%M:%S', time.gmtime(e.utc_s))} {html.escape(e.text)}" for e in reversed(ev))
        if text != self.h_events.content:                 # a markdown write re-renders it: only when it moved
            self.h_events.content = text

    def _log_alarms(self, snap: Snapshot) -> None:
        for a in snap.raised:
            self.registry.events.append(Event(a.raised_utc, a.drone, "alarm", f"{COLOURS[a.severity]} alarm: {a.text}"))

    def _note_refusals(self) -> None:
        """Refused dashboard connections go to the event log (at most one line every 10 s)."""
        count, at = self._refusals_logged
        now = self.clock.now()
        if self.access.refused > count and now - at >= 10.0:
            self.registry.note("rejected", f"dashboard refused {self.access.refused - count} request(s): "
                                           f"{self.access.last_refusal}")
            self._refusals_logged = (self.access.refused, now)

    def _notify_and_log(self, raised) -> None:
        self._note_refusals()
        new = self.registry.events[self._logged:]
        self._logged = len(self.registry.events)
        if new and self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.log_path, "a") as fh:
                for e in new:
                    fh.write(f"{e.utc_s:.3f} {e.kind} {e.text}\n")
        if self.server is None or not raised:
            return
        for sev, title, body in toasts(raised):
            for client in self.server.get_clients().values():
                client.add_notification(title, body, color=_TOAST_COLOUR.get(sev, "yellow"),
                                        auto_close_seconds=RED_TOAST_S if sev >= RED else YELLOW_TOAST_S)


def abort_route(show: Show, drone: int, t_show: float, kind: str,
                step_s: float = ROUTE_STEP_S) -> tuple[np.ndarray, float, float] | None:
    """The points of the route a drone would fly if it aborted at `t_show`, for the 3-D view: the show
    on to its window's departure, then the plan's stored route to the ground.

    Args:
        show: the compiled show (with its plan).
        drone: drone number, from 1.
        t_show: show time of the abort, s.
        kind: `return` or `landing`.
        step_s: sampling step, s.

    Returns:
        (points (M, 3) m in the show frame, departure s, end s), or None when there is no such drone or
        the plan has no route there (once the landing has started, the show's own landing is the way down).
    """
    plan = show.contingency
    if plan is None or not 1 <= drone <= show.n_drones or not plan.covers(t_show):
        return None
    window, tr = route_trajectory(show, kind, drone - 1, t_show)
    before = np.arange(max(t_show, 0.0), window.depart_s, step_s)
    after = np.arange(window.depart_s, tr.breaks[-1], step_s)
    pts = np.vstack([show.trajectories[drone - 1].evaluate(np.append(before, window.depart_s)),
                     tr.evaluate(np.append(after, tr.breaks[-1]))])
    return pts, window.depart_s, float(tr.breaks[-1])
