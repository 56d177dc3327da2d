"""Orders: the commands the station sends, their tiers, and what became of each (paper 6.4, 7.2.5).

Show tools confirm commands by what they risk: routine ones (origin sync, pre-flight check, arm)
once; flight-changing ones (take-off, land, return home, hold, abort) with the drones named; a
termination in two deliberate steps. A drone's acknowledgement says only that it accepted or
rejected (with a reason); whether it *executed* shows in its next statuses (its mode became the
one asked for), so the three are counted apart: "16/16 accepted" is not "16 landing". A drone
that does not answer is sent the command again (same sequence number) after REPEAT_AFTER_S, at
most REPEATS times; its line says which drones were retried and which never answered.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from link import _dialect as d

REPEAT_AFTER_S = 1.0
"""A drone that has not acknowledged a command this long after it was last sent it is sent it again, under
the same sequence number (`GroundStation.repeat_due`; the drone answers a repeat again and obeys once)."""
REPEATS = 2
"""...at most this many times."""
COMMAND_TIMEOUT_S = REPEAT_AFTER_S * (REPEATS + 1)
"""A drone that has not acknowledged a command this long after it was first sent (3 s: sent at 0, repeated
at 1 s and 2 s) never answered: its line says `never answered: 1 (drone 3), sent 3 times`. An answer that
comes later still counts."""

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
    repeats: dict[int, int] = field(default_factory=dict)
    """Drone -> how many times the command was sent to it again (unanswered)."""
    rounds: int = 0
    """Automatic repeats made so far (each to the drones unanswered then), at most REPEATS."""
    resent: int = 0
    """Repeats sent, all drones together (what a command's line shows may have moved)."""

    def repeat_due(self, now: float) -> tuple[int, ...]:
        """The drones to send the command to again now, and the repeat counted (empty when none is due).

        A round is due REPEAT_AFTER_S after the previous send (the first at `sent_at`), at most REPEATS
        rounds, each to the drones that have not answered by then.
        """
        if self.rounds >= REPEATS or now < self.sent_at + REPEAT_AFTER_S * (self.rounds + 1):
            return ()
        self.rounds += 1
        again = tuple(n for n in self.drones if n not in self.acks)
        self.note_repeat(again)
        return again

    def note_repeat(self, drones) -> None:
        """Count a repeat sent to these drones."""
        for n in drones:
            self.repeats[n] = self.repeats.get(n, 0) + 1
            self.resent += 1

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
        if self.rounds < REPEATS and len(self.acks) < len(self.drones):
            times.append(self.sent_at + REPEAT_AFTER_S * (self.rounds + 1))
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
            (never answered: no answer COMMAND_TIMEOUT_S after the first send, repeats included),
            `waiting` [drone] (no answer yet) and `retried` [drone] (answered, after being sent it again).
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
                "rejected": rejected, "unanswered": silent if late else [], "waiting": [] if late else silent,
                "retried": sorted(n for n in self.acks if self.repeats.get(n))}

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
        if o["retried"]:
            line += f"; retried {len(o['retried'])} ({_drones_text(o['retried'])})"
        if o["unanswered"]:
            line += (f"; never answered: {len(o['unanswered'])} ({_drones_text(o['unanswered'])}), sent "
                     + _times(max(1 + self.repeats.get(n, 0) for n in o["unanswered"])))
        elif o["waiting"]:
            line += f"; waiting for {len(o['waiting'])}" + (f" (sent {_times(1 + self.rounds)})" if self.rounds else "")
        return line


def _times(k: int) -> str:
    return {1: "once", 2: "twice"}.get(k, f"{k} times")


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
