"""The ground station: a viser dashboard over the encrypted fleet link.

viser serves the page from its own thread; the link runs on this process's
asyncio loop. GUI callbacks stay thin: they hand the operator's intent to the
loop (`call_soon_threadsafe`), which sends the commands; a redraw task
updates the panels at 10 Hz (the telemetry rate) from `FleetRegistry`.

Panels: health tiles (one box per drone up to 32, a compact table sorted by
severity beyond), the clock (UTC to the millisecond, time to t1 / t2, each
drone's offset), fleet commands (origin sync, pre-flight check, arm,
takeoff(h, t1, n, t2), land all, return home all) and per-drone commands
(land, return home, terminate) with acknowledgements and visible timeouts,
the event log (also written to a file) and the 3-D view: the fleet as one
batched point cloud coloured by each drone's show colour, the planned paths,
the geofence boxes and the pads.
"""

from __future__ import annotations

import asyncio
import html
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from choreography.showfile import Show
from link import _dialect as d
from link.clock import Clock
from link.keys import MasterKey
from link.udp import GroundEndpoint

from .audio import AudioPanel
from .fleet import COMMAND_NAMES, FleetRegistry, decode_flags

_COLOURS = {"green": "#2f9e44", "yellow": "#f08c00", "red": "#e03131", "grey": "#868e96"}


@dataclass
class Schedule:
    """The take-off the operator scheduled (UTC seconds), if any."""

    t1: float | None = None
    t2: float | None = None


class GroundStation:
    """Dashboard, registry and link together.

    Args:
        show: the compiled show the fleet flies.
        master: fleet master key.
        clock: UTC clock (real or scaled).
        links: (host, port) per radio link to bind.
        http_host: address the dashboard binds (loopback by default).
        http_port: its port.
        log_path: event log file.
        gui: serve the dashboard (False: headless, the link and registry only).
    """

    def __init__(self, show: Show, master: MasterKey, clock: Clock, links: list[tuple[str, int]],
                 http_host: str = "127.0.0.1", http_port: int = 8080, log_path: str | Path | None = None,
                 gui: bool = True):
        self.show = show
        self.clock = clock
        self.registry = FleetRegistry(clock, bytes.fromhex(show.source_sha256)[:8], show.n_drones)
        self.endpoint = GroundEndpoint(master, clock, links, drones=range(1, show.n_drones + 1),
                                       on_message=self._on_message)
        self.schedule = Schedule()
        self.http_host, self.http_port = http_host, http_port
        self.log_path = Path(log_path) if log_path else None
        self._logged = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self.server = None
        self.gui = gui
        self.link_addrs: list[tuple[str, int]] = []
        self.audio: AudioPanel | None = None

    # ------------------------------------------------------------------ link side (asyncio thread)

    def _on_message(self, sender: int, msg, link: int) -> None:
        kind = msg.get_type()
        if kind == "NS_FLEET_STATUS":
            self.registry.on_status(sender, msg)
        elif kind == "NS_COMMAND_ACK":
            self.registry.on_ack(sender, msg)
        elif kind == "TIMESYNC" and msg.tc1 != 0:                 # a drone's reply to our request
            self.registry.on_timesync(sender, msg.ts1 / 1e9, msg.tc1 / 1e9, self.clock.utc())

    def send_command(self, command: int, drones: tuple[int, ...] | None = None) -> None:
        """Send a fleet command to some drones (default: all heard), each under its own key."""
        targets = drones or tuple(sorted(self.registry.drones))
        pending = self.registry.new_command(COMMAND_NAMES.get(command, str(command)), targets)
        for n in targets:
            self.endpoint.send(n, [d.MAVLink_ns_fleet_command_message(pending.seq, n, command)])

    def send_takeoff(self, t1: float, t2: float, path_id: int = 1) -> None:
        """takeoff(h, t1, n, t2) to every drone heard; h is the compiled take-off altitude."""
        targets = tuple(sorted(self.registry.drones))
        pending = self.registry.new_command("takeoff", targets)
        self.schedule = Schedule(t1, t2)
        msg = d.MAVLink_ns_takeoff_message(int(t1 * 1000), int(t2 * 1000), pending.seq,
                                           int(round(self.show.takeoff_altitude_m * 100)), 0, path_id)
        for n in targets:
            self.endpoint.send(n, [msg])

    def send_origin_sync(self) -> None:
        """Broadcast the leader's position and heading: the show origin (paper 6.1.1)."""
        targets = tuple(sorted(self.registry.drones))
        pending = self.registry.new_command("origin_sync", targets)
        o = self.show.origin
        msg = d.MAVLink_ns_origin_sync_message(int(o.lat_deg * 1e7), int(o.lon_deg * 1e7), int(o.amsl_m * 1000),
                                               pending.seq, int(round(self.show.heading_deg * 100)) % 36000, 0)
        for n in targets:
            self.endpoint.send(n, [msg])

    def _in_loop(self, fn, *args) -> None:
        """Run fn on the link's loop (GUI callbacks come from viser's thread)."""
        assert self._loop is not None
        self._loop.call_soon_threadsafe(fn, *args)

    async def start(self) -> None:
        """Open the link sockets and the dashboard."""
        self._loop = asyncio.get_running_loop()
        self.link_addrs = await self.endpoint.start()
        if self.gui:
            self._build_gui()

    async def run(self, stop: asyncio.Event) -> None:
        """Heartbeat the fleet at 1 Hz, redraw at 10 Hz and run the registry's checks until `stop` is set.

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
                self.registry.tick(sum(s.rejected_total for s in self.endpoint.receiver.stats))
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
        import viser

        self.server = viser.ViserServer(host=self.http_host, port=self.http_port, verbose=False)
        gui, scene = self.server.gui, self.server.scene
        zone = self.show.geofence.performance_m
        self.server.initial_camera.position = (0.0, -1.6 * zone[1], 0.8 * zone[2])
        self.server.initial_camera.look_at = (0.0, 0.0, 0.4 * zone[2])
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self.h_clock = gui.add_markdown("")
        self.h_tiles = gui.add_html("")
        with gui.add_folder("Fleet commands"):
            # Every fleet-wide command asks for confirmation first.
            b = gui.add_button("origin sync")
            b.on_click(lambda e: self._confirm(e.client, "send the show origin to every drone?", self.send_origin_sync))
            b = gui.add_button("pre-flight check")
            b.on_click(lambda e: self._confirm(e.client, "run the pre-flight checks on every drone?",
                                               lambda: self.send_command(d.NS_CMD_PREFLIGHT_CHECK)))
            b = gui.add_button("arm")
            b.on_click(lambda e: self._confirm(e.client, "arm every drone?", lambda: self.send_command(d.NS_CMD_ARM)))
            self.h_t1 = gui.add_number("take-off in (s)", 30.0, min=1.0, step=1.0)
            self.h_t2 = gui.add_number("path after take-off (s)", 10.0, min=0.0, step=1.0)
            b = gui.add_button("takeoff")
            b.on_click(lambda e: self._confirm(e.client, "take off every drone?", self._takeoff_from_gui))
            b = gui.add_button("land all", color="orange")
            b.on_click(lambda e: self._confirm(e.client, "land every drone?",
                                               lambda: self.send_command(d.NS_CMD_LAND)))
            b = gui.add_button("return home all", color="orange")
            b.on_click(lambda e: self._confirm(e.client, "send every drone home?",
                                               lambda: self.send_command(d.NS_CMD_RETURN_HOME)))
        with gui.add_folder("Drone"):
            self.h_drone = gui.add_number("drone", 1, min=1, max=max(1, self.show.n_drones), step=1)
            b = gui.add_button("land")
            b.on_click(lambda _: self._in_loop(self.send_command, d.NS_CMD_LAND, (int(self.h_drone.value),)))
            b = gui.add_button("return home")
            b.on_click(lambda _: self._in_loop(self.send_command, d.NS_CMD_RETURN_HOME, (int(self.h_drone.value),)))
            b = gui.add_button("terminate", color="red")
            b.on_click(lambda e: self._confirm(e.client, f"cut the motors of drone {int(self.h_drone.value)}?",
                                               lambda: self.send_command(d.NS_CMD_TERMINATE, (int(self.h_drone.value),))))
        self.h_commands = gui.add_markdown("")
        self.h_links = gui.add_markdown("")
        self.h_events = gui.add_markdown("")
        from viser import uplot

        empty = (np.zeros(2), np.zeros(2), np.zeros(2))
        seconds = {"x": uplot.Scale(time=False)}          # x is seconds before now, not a date
        self.h_plots = []                              # x, y, z, then vx, vy, vz
        for name, unit in [(a, "m") for a in "xyz"] + [(f"v{a}", "m/s") for a in "xyz"]:
            self.h_plots.append(gui.add_uplot(
                data=empty, series=(uplot.Series(label="t (s)"), uplot.Series(label=f"{name} reference", stroke="gray"),
                                    uplot.Series(label=f"{name} estimate", stroke="blue")),
                title=f"selected drone: {name} ({unit})", aspect=2.5, scales=seconds))
        self.h_sep = gui.add_uplot(data=(np.zeros(2), np.zeros(2), np.full(2, self.show.min_separation_m)),
                                   series=(uplot.Series(label="t (s)"), uplot.Series(label="closest pair", stroke="blue"),
                                           uplot.Series(label="required", stroke="red")),
                                   title="fleet minimum separation (m)", aspect=2.5, scales=seconds)
        self._sep_hist: list[tuple[float, float]] = []
        self.h_paths = gui.add_checkbox("planned paths", True)
        self.h_paths.on_update(lambda _: setattr(self.h_path_lines, "visible", self.h_paths.value))
        # 3-D: the fleet is one batched node (one node per drone does not scale).
        scene.add_grid("ground", width=max(self.show.geofence.hard_m[:2]), height=max(self.show.geofence.hard_m[:2]),
                       cell_size=10.0)
        scene.add_point_cloud("pads", self.show.home.astype(np.float32), (120, 120, 120), point_size=0.8)
        segs, cols = [], []
        for box, colour in ((self.show.geofence.performance_m, (60, 110, 220)), (self.show.geofence.soft_m, (40, 160, 70)),
                            (self.show.geofence.hard_m, (220, 50, 50))):
            s = _box_segments(box)
            segs.append(s)
            cols.append(np.tile(colour, (len(s), 2, 1)))
        scene.add_line_segments("geofence", np.concatenate(segs).astype(np.float32),
                                np.concatenate(cols).astype(np.uint8), thickness=2.0, thickness_units="screen")
        t = np.arange(0.0, self.show.duration_s, 1.0)
        pts = np.stack([tr.evaluate(t) for tr in self.show.trajectories], axis=0)     # (N, T, 3)
        lines = np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 2, 3)
        self.h_path_lines = scene.add_line_segments("paths", lines.astype(np.float32),
                                                    np.full((len(lines), 2, 3), 90, np.uint8), thickness=1.0,
                                                    thickness_units="screen")
        self.h_fleet = scene.add_point_cloud("fleet", np.zeros((1, 3), np.float32), (0, 0, 0), point_size=1.2,
                                             point_shape="circle")
        self.h_label = scene.add_label("selected", "")
        # The music follows the show clock once the take-off is scheduled (rehearsals: the simulated clock).
        self.audio = AudioPanel(gui, self.show.music) if self.show.music is not None else None

    def _confirm(self, client, question: str, action) -> None:
        with client.gui.add_modal("Confirm") as modal:
            client.gui.add_markdown(question)
            yes = client.gui.add_button("confirm", color="red")
            no = client.gui.add_button("cancel")

            @yes.on_click
            def _(_):
                self._in_loop(action)
                modal.close()

            @no.on_click
            def _(_):
                modal.close()

    def _takeoff_from_gui(self) -> None:
        now = self.clock.utc()
        t1 = now + float(self.h_t1.value)
        self.send_takeoff(t1, t1 + self.show.segments.takeoff_end_s + float(self.h_t2.value))

    def show_time(self) -> float | None:
        """Show time now by the scheduled take-off, or None."""
        s = self.schedule
        if s.t1 is None:
            return None
        return float(self.show.segments.show_time(self.clock.utc(), s.t1, s.t2))

    def redraw(self) -> None:
        """Update every panel from the registry (and write the event log, headless too)."""
        if self.server is None:
            self._notify_and_log()
            return
        reg = self.registry
        now_utc = self.clock.utc()
        clock = [f"**UTC** {time.strftime('%H:%M:%S', time.gmtime(now_utc))}.{int(now_utc * 1000) % 1000:03d}"]
        if self.schedule.t1 is not None:
            clock.append(", ".join(f"{name} in {t - now_utc:.1f} s" if t > now_utc else f"{name} {now_utc - t:.1f} s ago"
                                   for name, t in (("t1", self.schedule.t1), ("t2", self.schedule.t2))))
        self.h_clock.content = "  \n".join(clock)
        self.h_tiles.content = self._tiles_html()
        lines = []
        for cmd in sorted(reg.commands.values(), key=lambda c: -c.seq)[:4]:
            state = cmd.state(self.clock.now())
            ok = sum(1 for r, _ in cmd.acks.values() if r == "accepted")
            lines.append(f"- **{cmd.command}** #{cmd.seq}: {state}, {ok}/{len(cmd.drones)} accepted"
                         + "".join(f"; {n}: {r}{' (' + why + ')' if why else ''}"
                                   for n, (r, why) in sorted(cmd.acks.items()) if r != "accepted"))
        self.h_commands.content = "**Commands**\n\n" + ("\n".join(lines) or "none yet")
        ev = reg.events[-12:]
        self.h_links.content = "**Links**\n\n" + "\n".join(
            f"- radio {i + 1}: {st.packets} packets, {st.duplicates} duplicates, {st.lost} lost, "
            f"{st.rejected_total} rejected, last heard "
            + (f"{self.clock.now() - st.last_heard:.1f} s ago" if st.last_heard is not None else "never")
            for i, st in enumerate(self.endpoint.receiver.stats))
        self._draw_plots()
        self.h_events.content = "**Events**\n\n" + "\n".join(
            f"- {time.strftime('%H:%M:%S', time.gmtime(e.utc_s))}.{int(e.utc_s * 1000) % 1000:03d} {html.escape(e.text)}"
            for e in reversed(ev))
        self._notify_and_log()
        self._draw_fleet()
        if self.audio is not None:
            st = self.show_time()
            rate = float(getattr(self.clock, "speed", 1.0))
            waiting = (self.schedule.t2 is not None and self.clock.utc() < self.schedule.t2
                       and st is not None and st >= self.show.segments.takeoff_end_s - 1e-6)   # the hold before t2
            running = st is not None and 0.0 <= st < self.show.duration_s and not waiting
            self.audio.update(st if st is not None else 0.0, running, rate, self.clock.now() / rate)

    def _draw_plots(self) -> None:
        reg = self.registry
        sel = reg.drones.get(int(self.h_drone.value))
        if sel is not None and len(sel.history) >= 2 and self.schedule.t1 is not None:
            h = np.array(sel.history)
            utc = h[:, 0]
            st = self.show.segments.show_time(utc, self.schedule.t1, self.schedule.t2)
            traj, st = self.show.trajectories[sel.drone - 1], np.maximum(st, 0.0)
            ref = np.hstack([traj.evaluate(st), traj.evaluate(st, derivative=1)])     # at rest in the hold
            t = utc - utc[-1]
            for k, plot in enumerate(self.h_plots):
                plot.data = (t, ref[:, k], h[:, 1 + k])
        sep = reg.min_separation()
        if sep is not None:
            self._sep_hist.append((self.clock.utc(), sep[0]))
            del self._sep_hist[:-300]
            a = np.array(self._sep_hist)
            self.h_sep.data = (a[:, 0] - a[-1, 0], a[:, 1], np.full(len(a), self.show.min_separation_m))

    def _tiles_html(self) -> str:
        reg = self.registry
        rows = reg.tiles()
        heard = {n: reg.drones[n] for n, _, _ in rows}
        if len(rows) > 32:
            body = "".join(
                f"<tr data-drone='{n}'><td style='color:{_COLOURS[c]}'>&#9632;</td><td>{n}</td><td>{heard[n].mode}</td>"
                f"<td>{heard[n].status.battery_mv / 1000:.1f} V</td><td>{html.escape(', '.join(why))}</td></tr>"
                for n, c, why in rows)
            return f"<table class='ns-table' style='font-size:11px'>{body}</table>"
        cells = []
        for n in sorted(heard):
            colour, why = next((c, w) for m, c, w in rows if m == n)
            s = heard[n].status
            cells.append(
                f"<div class='ns-tile' data-drone='{n}' data-health='{colour}' style='border:2px solid "
                f"{_COLOURS[colour]};border-radius:6px;padding:4px;font:11px monospace'>"
                f"<b>{n}</b> {heard[n].mode}<br>x {s.x_mm / 1000:.1f} y {s.y_mm / 1000:.1f} z {s.z_mm / 1000:.1f}"
                f" hdg {s.heading_cdeg / 100:.0f}<br>"
                f"{s.battery_mv / 1000:.1f} V sat {s.satellites} fix {s.fix_type}<br>"
                f"err {s.tracking_error_mm / 1000:.2f} m off {_offset_text(heard[n])}<br>"
                f"fw {s.firmware_commit:08x}{'+' if s.firmware_dirty else ''}"
                f"{'' if bytes(s.show_hash) == reg.show_hash else ' SHOW?'}<br>"
                f"<span style='color:{_COLOURS[colour]}'>{html.escape(', '.join(why) or 'ok')}</span>"
                f"<br><small>{html.escape(' '.join(decode_flags(s.ll_flags)))}</small></div>")
        return ("<div style='display:grid;grid-template-columns:repeat(4,1fr);gap:4px'>" + "".join(cells) + "</div>")

    def _notify_and_log(self) -> None:
        new = self.registry.events[self._logged:]
        self._logged = len(self.registry.events)
        if not new:
            return
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.log_path, "a") as fh:
                for e in new:
                    fh.write(f"{e.utc_s:.3f} {e.kind} {e.text}\n")
        for e in new:
            if self.server is not None and e.kind in ("failsafe", "geofence", "link", "rejected"):
                for client in self.server.get_clients().values():
                    client.add_notification(e.kind, e.text, auto_close_seconds=8.0)

    def _draw_fleet(self) -> None:
        reg = self.registry
        if not reg.drones:
            return
        nums = sorted(reg.drones)
        pos = np.array([[reg.drones[n].status.x_mm, reg.drones[n].status.y_mm, reg.drones[n].status.z_mm]
                        for n in nums], dtype=np.float32) / 1000.0
        st = self.show_time()
        if st is None:
            colours = np.full((len(nums), 3), 200, np.uint8)
        else:
            colours = np.array([self.show.lights[n - 1].evaluate(st) for n in nums]).clip(0, 255).astype(np.uint8)
            colours[colours.sum(axis=1) < 30] = 60          # lights off: still visible
        self.h_fleet.points = pos
        self.h_fleet.colors = colours
        sel = int(self.h_drone.value)
        if sel in reg.drones:
            self.h_label.text = f"drone {sel}"
            self.h_label.position = tuple(pos[nums.index(sel)] + np.array([0, 0, 1.5], np.float32))


def _box_segments(box) -> np.ndarray:
    hx, hy, h = box[0] / 2, box[1] / 2, box[2]
    c = np.array([[x, y, z] for z in (0.0, h) for x, y in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))])
    edges = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.array([[c[a], c[b]] for a, b in edges])


def _offset_text(view) -> str:
    """The tile's clock offset: measured by time sync, with its bound (half the round trip)."""
    off = view.clock_offset()
    return "-" if off is None else f"{off[0] * 1000:+.1f}&plusmn;{off[1] * 500:.1f} ms"
