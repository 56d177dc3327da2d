"""The selected drone in one panel: its state and causes, its numbers, and its plots.

Details (paper 7.2.5's box, in full): state and every reason, mode, position and heading,
battery, GPS, tracking error and distance from the plan, clock offset, firmware and show; plots of
x, y, z and vx, vy, vz (reference from the plan at the drone's show time, against its estimate)
and the fleet's closest pair against the required separation.
"""

from __future__ import annotations

import html

import numpy as np

from .._viser import put
from ..fleet import COLOURS, FleetRegistry, decode_flags
from ..monitor import Snapshot

DETAILS_EVERY_S = 0.5
"""The selected drone's numbers are rewritten at most this often (2 Hz: faster than an operator reads
them); a new selection, or a change of its state, mode or status bits, is drawn at once."""
_DOT = {"green": "#40c057", "blue": "#4dabf7", "yellow": "#fcc419", "red": "#fa5252", "grey": "#868e96"}


class DronePanel:
    """Details and plots of the selected drone.

    Args:
        gui: the GUI API (inside the caller's container).
        show: the compiled show.
    """

    def __init__(self, gui, show):
        from viser import uplot

        self.show = show
        self.h_select = gui.add_text("drone #", "", hint="type a drone number, or click a tile, a row or a drone")
        self.h_details = gui.add_html("<p style='color:#adb5bd;font-size:13px'>no drone selected</p>")
        self.uplot = uplot
        self._plots_gui = None
        self._sep_hist: list[tuple[float, float]] = []
        self.h_plots: list = []
        self.h_sep = None
        self._details_key: tuple | None = None
        self._details_at = -1e18

    def add_plots(self, gui) -> None:
        """The plots (where the caller puts them)."""
        uplot = self.uplot
        empty = (np.zeros(2), np.zeros(2), np.zeros(2))
        seconds = {"x": uplot.Scale(time=False)}          # x is seconds before now, not a date
        for name, unit in [(a, "m") for a in "xyz"] + [(f"v{a}", "m/s") for a in "xyz"]:
            self.h_plots.append(gui.add_uplot(
                data=empty, series=(uplot.Series(label="t (s)"), uplot.Series(label="plan", stroke="#868e96"),
                                    uplot.Series(label="estimate", stroke="#4dabf7")),
                title=f"{name} ({unit})", aspect=3.0, scales=seconds))
        self.h_sep = gui.add_uplot(data=(np.zeros(2), np.zeros(2), np.full(2, self.show.min_separation_m)),
                                   series=(uplot.Series(label="t (s)"), uplot.Series(label="closest pair", stroke="#4dabf7"),
                                           uplot.Series(label="required", stroke="#fa5252")),
                                   title="fleet closest pair (m)", aspect=3.0, scales=seconds)

    def selected(self) -> int | None:
        """The drone number in the field, or None."""
        text = str(self.h_select.value).strip()
        return int(text) if text.isdigit() and 1 <= int(text) <= self.show.n_drones else None

    def update(self, reg: FleetRegistry, snap: Snapshot, plots: bool) -> None:
        """Redraw the details (and the plots when they are in view)."""
        n = self.selected()
        view = reg.drones.get(n) if n is not None else None
        k = np.nonzero(snap.drone == n)[0] if view is not None else ()
        key = (n, view is None, len(k) and snap.health[k[0]], view and view.status.mode, view and view.flags)
        if key != self._details_key or snap.utc_s - self._details_at >= DETAILS_EVERY_S:
            self._details_key, self._details_at = key, snap.utc_s
            content = self._details(reg, snap, n)
            if content != self.h_details.content:
                put(self.h_details, "content", content)
        if snap.closest is not None:
            self._sep_hist.append((snap.utc_s, snap.closest[0]))
            del self._sep_hist[:-300]
        if not plots or self.h_sep is None:
            return
        view = reg.drones.get(n) if n is not None else None
        if view is not None and len(view.history) >= 2 and reg.schedule is not None:
            h = view.samples()
            t1, t2 = reg.schedule
            st = np.maximum(self.show.segments.show_time(h[:, 0], t1, t2), 0.0)
            traj = self.show.trajectories[n - 1]
            ref = np.hstack([traj.evaluate(st), traj.evaluate(st, derivative=1)])
            t = h[:, 0] - h[-1, 0]
            for k, plot in enumerate(self.h_plots):
                put(plot, "data", (t, np.ascontiguousarray(ref[:, k]), np.ascontiguousarray(h[:, 1 + k])))
        if len(self._sep_hist) >= 2:
            a = np.array(self._sep_hist)
            put(self.h_sep, "data", (a[:, 0] - a[-1, 0], np.ascontiguousarray(a[:, 1]),
                                     np.full(len(a), self.show.min_separation_m)))

    def _details(self, reg: FleetRegistry, snap: Snapshot, n: int | None) -> str:
        if n is None:
            return "<p style='color:#adb5bd;font-size:13px'>no drone selected: click a tile, a row or a drone</p>"
        view = reg.drones.get(n)
        if view is None:
            return f"<p style='font-size:13px'><b>drone {n}</b>: not heard yet</p>"
        k = int(np.nonzero(snap.drone == n)[0][0])
        h, s = snap.health[k], view.status
        colour = COLOURS[h.colour]
        reasons = "".join(f"<li style='color:{_DOT[COLOURS[r.severity]]}'>{html.escape(r.text)}</li>" for r in h.reasons)
        off = view.clock_offset()
        dev = snap.deviation_m[k]
        a = self.show.networks.address(n)
        rows = [
            ("network", f"network {a.network}, system id {a.system_id}"),
            ("mode", view.mode.replace("_", " ")),
            ("position", f"x {s.x_mm / 1000:.1f}  y {s.y_mm / 1000:.1f}  z {s.z_mm / 1000:.1f} m, hdg {s.heading_cdeg / 100:.0f}"),
            ("battery", f"{s.battery_mv / 1000:.2f} V ({snap.battery[k]:.0%})"),
            ("GPS", f"{s.satellites} sats, fix {s.fix_type}"),
            ("tracking", f"{s.tracking_error_mm / 1000:.2f} m from its reference"
             + ("" if np.isnan(dev) else f", {dev:.2f} m from the plan")),
            ("clock", "-" if off is None else f"{off[0] * 1000:+.1f} ms (+/-{off[1] * 500:.1f})"),
            ("firmware", f"{s.firmware_commit:08x}{' (dirty)' if s.firmware_dirty else ''}"),
            # "now" while statuses flow: a value that changes every update would resend the panel each time.
            ("heard", "now" if snap.age_s[k] < 0.5 else f"{snap.age_s[k]:.1f} s ago"),
            ("status bits", " ".join(decode_flags(s.ll_flags)) or "none"),
        ]
        table = "".join(f"<tr><td style='color:#adb5bd;padding-right:8px;vertical-align:top'>{a}</td>"
                        f"<td>{html.escape(b)}</td></tr>" for a, b in rows)
        return (f"<div style='font-size:12px;line-height:1.35'>"
                f"<div style='font-size:15px;margin-bottom:2px'><span style='display:inline-block;width:10px;height:10px;"
                f"border-radius:2px;background:{_DOT[colour]};margin-right:6px'></span><b>drone {n}</b> "
                f"<span style='color:{_DOT[colour]}'>{html.escape(h.word)}</span></div>"
                f"<ul style='margin:2px 0 4px 16px;padding:0'>{reasons or '<li>nominal</li>'}</ul>"
                f"<table style='border-collapse:collapse'>{table}</table></div>")
