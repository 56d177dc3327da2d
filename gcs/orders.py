"""Orders: the commands the station sends, their tiers, and what became of each (paper 6.4, 7.2.5).

Show tools confirm commands by what they risk: routine ones (origin sync, pre-flight check, arm)
once; flight-changing ones (take-off, land, return home, hold, abort) with the drones named; a
termination in two deliberate steps. A drone's acknowledgement says only that it accepted or
rejected (with a reason); whether it *executed* shows in its next statuses (its mode became the
one asked for), so the three are counted apart: "16/16 accepted" is not "16 landing".
"""

from __future__ import annotations

from dataclasses import dataclass, field

from link import _dialect as d

COMMAND_TIMEOUT_S = 3.0
"""A drone that has not acknowledged a command this long after it was sent has timed out: its line says
`no answer in 3 s from ...`. The dashboard does not repeat a command on its own
(`GroundStation.repeat_unanswered` does, on request); an answer that comes later still counts."""

_MODE = {getattr(d, n): n[len("NS_MODE_"):].lower() for n in dir(d) if n.startswith("NS_MODE_")
         and n != "NS_MODE_ENUM_END" and isinstance(getattr(d, n), int)}
_M = {name: code for code, name in _MODE.items()}


@dataclass(frozen=True)
class CommandSpec:
    """How a command is confirmed and how its effect shows in a drone's status."""

    label: str
    tier: str
    """`routine` (one confirmation), `flight` (a confirmation naming the drones), `terminate` (two steps)."""
    modes: frozenset = frozenset()
    """Mode codes that show the command executed (empty: see `flag`, or not observable)."""
    flag: int = 0
    """A status bit that shows it executed instead."""
    ordered: bool = False
    """Whether the modes it leads to are the operator's order (blue, never a toast)."""


COMMANDS = {
    "origin_sync": CommandSpec("origin sync", "routine"),
    "preflight_check": CommandSpec("pre-flight check", "routine", flag=d.NS_LL_PREFLIGHT_OK),
    "arm": CommandSpec("arm", "routine"),
    "takeoff": CommandSpec("take-off", "flight", frozenset({_M["takeoff"], _M["hold"], _M["path"]})),
    "land": CommandSpec("land", "flight", frozenset({_M["land"], _M["landed"]}), ordered=True),
    "return_home": CommandSpec("return home", "flight", frozenset({_M["return_home"], _M["land"], _M["landed"]}),
                               ordered=True),
    "hold": CommandSpec("hold", "flight", frozenset({_M["position_hold"]}), ordered=True),
    "abort": CommandSpec("abort take-off", "flight"),
    "terminate": CommandSpec("terminate", "terminate", frozenset({_M["terminated"]}), ordered=True),
}
"""Every command the station sends, by name."""


@dataclass
class PendingCommand:
    """A command sent, its acknowledgements and whether it took effect."""

    seq: int
    command: str
    drones: tuple[int, ...]
    sent_at: float
    """Clock time, s."""
    acks: dict[int, tuple[str, str]] = field(default_factory=dict)
    """Drone -> (result, reason): result accepted, rejected or failed."""
    executed: dict[int, float] = field(default_factory=dict)
    """Drone -> clock time its status first showed the effect."""
    accepted_at: dict[int, float] = field(default_factory=dict)
    effect_after: float = 0.0
    """Clock time from which the effect is due (the take-off's t1; else when accepted)."""
    schedule: tuple[float, float] | None = None
    """(t1, t2) UTC a take-off proposes; adopted when the first drone accepts it."""

    @property
    def spec(self) -> CommandSpec:
        """How this command's effect shows."""
        return COMMANDS.get(self.command, CommandSpec(self.command, "routine"))

    @property
    def observable(self) -> bool:
        """Whether its effect shows in the status (else accepted is as far as it can be known)."""
        return bool(self.spec.modes or self.spec.flag)

    def state(self, now: float) -> str:
        """`done` when every drone answered, `timed out` after COMMAND_TIMEOUT_S, else `waiting`."""
        if len(self.acks) == len(self.drones):
            return "done"
        return "timed out" if now - self.sent_at > COMMAND_TIMEOUT_S else "waiting"

    def next_change(self, now: float, execute_timeout_s: float) -> float:
        """The clock time after which `outcome` changes with time alone (an answer or an effect overdue),
        inf when nothing more is due: until then, and with no new answer, effect or mode change, its
        line stays as it was."""
        times = [self.sent_at + COMMAND_TIMEOUT_S] if len(self.acks) < len(self.drones) else []
        if self.observable:
            due = max(self.effect_after, 0.0)
            times += [max(due, t) + execute_timeout_s for n, t in self.accepted_at.items() if n not in self.executed]
        return min((t for t in times if t >= now), default=float("inf"))

    def outcome(self, now: float, views: dict, execute_timeout_s: float) -> dict:
        """Accepted, rejected (with reasons), executed and not executed, counted apart.

        Args:
            now: clock time, s.
            views: drone -> DroneView, for the mode a drone is in instead.
            execute_timeout_s: how long after its due time an effect may take.

        Returns:
            dict with `accepted`, `executed`, `pending` (accepted, effect not due or not seen yet),
            `not_executed` [(drone, mode now)], `rejected` [(drone, reason)], `unanswered` [drone]
            (timed out) and `waiting` [drone] (no answer yet).
        """
        acc = [n for n, (r, _) in self.acks.items() if r == "accepted"]
        rejected = sorted((n, why or r) for n, (r, why) in self.acks.items() if r != "accepted")
        silent = [n for n in self.drones if n not in self.acks]
        late = now - self.sent_at > COMMAND_TIMEOUT_S
        executed = sorted(n for n in acc if n in self.executed)
        missing = [n for n in acc if n not in self.executed]
        due = max(self.effect_after, 0.0)
        not_exec = sorted((n, views[n].mode if n in views else "?") for n in missing
                          if self.observable and now > max(due, self.accepted_at.get(n, due)) + execute_timeout_s)
        pending = sorted(n for n in missing if self.observable and n not in dict(not_exec))
        return {"accepted": sorted(acc), "executed": executed, "pending": pending, "not_executed": not_exec,
                "rejected": rejected, "unanswered": silent if late else [], "waiting": [] if late else silent}

    def summary(self, now: float, views: dict, execute_timeout_s: float) -> str:
        """One line for the operator, e.g. `land to 16: 13 accepted, 13 executed; 3 rejected (not flying: 4, 7, 9)`."""
        o = self.outcome(now, views, execute_timeout_s)
        parts = [f"{len(o['accepted'])} accepted"]
        if self.observable:
            parts.append(f"{len(o['executed'])} executed")
            if o["pending"]:
                parts.append(f"{len(o['pending'])} " + ("scheduled" if self.command == "takeoff" else "pending"))
        line = f"{self.spec.label} to {_drones_text(self.drones)}: " + ", ".join(parts)
        if o["not_executed"]:
            by: dict[str, list[int]] = {}
            for n, mode in o["not_executed"]:
                by.setdefault(mode, []).append(n)
            line += "; NOT executed " + "; ".join(f"(still {m}: {_drones_text(ns)})" for m, ns in by.items())
        if o["rejected"]:
            by = {}
            for n, why in o["rejected"]:
                by.setdefault(why, []).append(n)
            line += f"; {len(o['rejected'])} rejected " + "; ".join(f"({w}: {_drones_text(ns)})" for w, ns in by.items())
        if o["unanswered"]:
            line += f"; no answer in {COMMAND_TIMEOUT_S:g} s from {len(o['unanswered'])} ({_drones_text(o['unanswered'])})"
        elif o["waiting"]:
            line += f"; waiting for {len(o['waiting'])}"
        return line


def _drones_text(drones) -> str:
    """`4, 7, 9`, or `1-16` for a run, or the count past twelve: short enough for one line."""
    ns = sorted(drones)
    if not ns:
        return "none"
    if ns == list(range(ns[0], ns[-1] + 1)) and len(ns) > 2:
        return f"drones {ns[0]}-{ns[-1]}"
    if len(ns) > 12:
        return f"{len(ns)} drones ({', '.join(map(str, ns[:8]))}, ...)"
    return ("drone " if len(ns) == 1 else "drones ") + ", ".join(map(str, ns))
