"""Commands in tiers, as show tools have them, and what became of each.

- routine (origin sync, pre-flight check, arm): one confirmation;
- flight-changing (take-off, hold, land, return home, abort): a confirmation naming the drones;
- terminate: two deliberate steps, the second typing the drone number (or ALL).

Callbacks stay thin: each turns the click into a call on the station (`Station` below), which
registers the command (`gcs.orders`) and sends it. `allowed(client)` is asked before any command
is sent: the seam for a per-run token (a panel built only for clients that may command, and a
check on every click). The acknowledgement lines report accepted, rejected (with the reasons),
executed (the mode really changed) and not executed separately.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from ..fleet import FleetRegistry
from ..orders import COMMANDS, _drones_text

SHOWN = 4
"""Most recent commands whose outcome is shown."""


class Station(Protocol):
    """What the panel needs of the ground station."""

    registry: FleetRegistry

    def send_command(self, command: str, drones: tuple[int, ...] | None = None) -> None: ...

    def send_takeoff_in(self, in_s: float, hold_s: float) -> None: ...

    def send_origin_sync(self) -> None: ...

    def in_loop(self, fn, *args) -> None: ...

    def selected(self) -> int | None: ...


class CommandsPanel:
    """Fleet and per-drone commands with their confirmations, and the acknowledgement lines.

    Args:
        gui: where to add the fleet commands (a container context is entered by the caller).
        station: the ground station.
        allowed: whether a client may command (default: every client).
    """

    def __init__(self, gui, station: Station, allowed: Callable[[object], bool] = lambda client: True):
        self.gui, self.station, self.allowed = gui, station, allowed
        self.h_acks = None
        self._lines: dict[int, tuple] = {}
        """seq -> (answers, effects and mode changes seen, the command, valid until, its line)."""

    # ------------------------------------------------------------------ building

    def add_acks(self, gui) -> None:
        """The acknowledgement lines (where the caller puts them)."""
        self.h_acks = gui.add_markdown("**Commands**: none sent yet")

    def add_fleet(self, gui) -> None:
        """Fleet-wide commands by tier."""
        gui.add_markdown("**Routine** (one confirmation)")
        for name, send in (("origin_sync", lambda: self.station.send_origin_sync()),
                           ("preflight_check", lambda: self.station.send_command("preflight_check")),
                           ("arm", lambda: self.station.send_command("arm"))):
            b = gui.add_button(COMMANDS[name].label)
            b.on_click(lambda e, name=name, send=send: self._routine(e.client, name, send))
        gui.add_markdown("**Flight** (confirm the drones named)")
        self.h_t1 = gui.add_number("take-off in (s)", 30.0, min=1.0, step=1.0)
        self.h_t2 = gui.add_number("hold after (s)", 10.0, min=0.0, step=1.0)
        b = gui.add_button("take-off")
        b.on_click(lambda e: self._flight(e.client, "takeoff", None))
        for name, colour in (("hold", "yellow"), ("land", "orange"), ("return_home", "orange"), ("abort", None)):
            b = gui.add_button(f"{COMMANDS[name].label} all", color=colour)
            b.on_click(lambda e, name=name: self._flight(e.client, name, None))
        gui.add_markdown("**Terminate** (two steps)")
        b = gui.add_button("terminate all...", color="red")
        b.on_click(lambda e: self._terminate(e.client, None))

    def add_drone_buttons(self, gui) -> None:
        """Per-drone flight commands (confirmed) and terminate (two steps), for the selected drone."""
        for name, colour in (("hold", "yellow"), ("land", "orange"), ("return_home", "orange")):
            b = gui.add_button(f"{COMMANDS[name].label} this drone", color=colour)
            b.on_click(lambda e, name=name: self._flight(e.client, name, "selected"))
        b = gui.add_button("terminate this drone...", color="red")
        b.on_click(lambda e: self._terminate(e.client, "selected"))

    # ------------------------------------------------------------------ confirmations

    def _targets(self, which) -> tuple[int, ...]:
        if which == "selected":
            n = self.station.selected()
            return (n,) if n is not None else ()
        return tuple(sorted(self.station.registry.drones))

    def _routine(self, client, name: str, send) -> None:
        if not self.allowed(client):
            return
        targets = self._targets(None)
        if not targets:
            client.add_notification("nothing to command", "no drone has been heard yet", color="yellow",
                                    auto_close_seconds=5.0)
            return
        self._modal(client, f"{COMMANDS[name].label}", f"Send **{COMMANDS[name].label}** to {_drones_text(targets)}?",
                    "send", None, send)

    def _flight(self, client, name: str, which) -> None:
        if not self.allowed(client):
            return
        targets = self._targets(which)
        if not targets:
            client.add_notification("no drone", "select a drone first" if which else "no drone has been heard yet",
                                    color="yellow", auto_close_seconds=5.0)
            return
        reg = self.station.registry
        states: dict[str, list[int]] = {}
        for n in targets:
            states.setdefault(reg.drones[n].mode if n in reg.drones else "not heard", []).append(n)
        now_in = ", ".join(f"{len(v)} {k}" for k, v in sorted(states.items(), key=lambda kv: -len(kv[1])))
        label = COMMANDS[name].label
        if name == "takeoff":
            t1_in, hold = float(self.h_t1.value), float(self.h_t2.value)
            text = (f"**Take off** {_drones_text(targets)} in {t1_in:g} s (path {hold:g} s after the climb)?"
                    f"  \nnow: {now_in}")
            action = lambda: self.station.send_takeoff_in(t1_in, hold)  # noqa: E731
        else:
            text = f"**{label.capitalize()}** {_drones_text(targets)}?  \nnow: {now_in}"
            action = lambda: self.station.send_command(name, targets)  # noqa: E731
        self._modal(client, label, text, label, "orange", action)

    def _terminate(self, client, which) -> None:
        """Step one: a modal that says what happens and asks for the drone number typed in."""
        if not self.allowed(client):
            return
        targets = self._targets(which)
        if not targets:
            client.add_notification("no drone", "select a drone first", color="yellow", auto_close_seconds=5.0)
            return
        token = str(targets[0]) if which == "selected" else "ALL"
        with client.gui.add_modal("Terminate") as modal:
            client.gui.add_markdown(f"**Cut the motors** of {_drones_text(targets)}: "
                                    f"{'it falls' if len(targets) == 1 else 'they fall'} where "
                                    f"{'it is' if len(targets) == 1 else 'they are'}.  \nType **{token}** to confirm.")
            field = client.gui.add_text("confirm", "")
            note = client.gui.add_markdown("")
            go = client.gui.add_button("cut motors", color="red")
            no = client.gui.add_button("cancel")

            @go.on_click
            def _(_):
                # Step two: only the exact token sends it; anything else sends nothing.
                if field.value.strip() != token or not self.allowed(client):
                    note.content = f"type {token} exactly: nothing was sent"
                    return
                modal.close()
                self.station.in_loop(self.station.send_command, "terminate", targets)

            @no.on_click
            def _(_):
                modal.close()

    def _modal(self, client, title: str, text: str, yes: str, colour, action) -> None:
        with client.gui.add_modal(title.capitalize()) as modal:
            client.gui.add_markdown(text)
            ok = client.gui.add_button(yes, color=colour)
            no = client.gui.add_button("cancel")

            @ok.on_click
            def _(_):
                modal.close()
                if self.allowed(client):
                    self.station.in_loop(action)

            @no.on_click
            def _(_):
                modal.close()

    # ------------------------------------------------------------------ acknowledgements

    def update(self, now: float) -> None:
        """Redraw the acknowledgement lines."""
        if self.h_acks is None:
            return
        reg = self.station.registry
        cmds = sorted(reg.commands.values(), key=lambda c: -c.sent_at)[:SHOWN]
        lines = [f"- {self._summary(c, now)}" for c in cmds]
        text = "**Commands**\n\n" + ("\n".join(lines) if lines else "none sent yet")
        if text != self.h_acks.content:
            self.h_acks.content = text

    def _summary(self, c, now: float) -> str:
        """A command's line, worked out again only when an answer, an effect, a mode change or a repeat came
        in or a deadline passed (a 1000-drone command's outcome is a walk over 1000 drones)."""
        reg = self.station.registry
        key = (len(c.acks), len(c.executed), reg.mode_changes, c.resent)
        got = self._lines.get(c.seq)
        if got is not None and got[0] == key and got[1] is c and now <= got[2]:
            return got[3]
        timeout = reg.config.execute_timeout_s
        text = c.summary(now, reg.drones, timeout)
        self._lines[c.seq] = (key, c, c.next_change(now, timeout), text)
        if len(self._lines) > 4 * SHOWN:
            shown = {x.seq for x in sorted(reg.commands.values(), key=lambda x: -x.sent_at)[:SHOWN]}
            self._lines = {seq: v for seq, v in self._lines.items() if seq in shown}
        return text
