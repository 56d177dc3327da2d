"""`nightshow command`: one fleet command from a terminal, without the dashboard.

The operator's fallback when the browser is unavailable, and a tool for
scripts. It listens on the ground station's links as `nightshow gcs` does
(so it runs instead of it, on the same addresses, holding the master key's
lock), lets each addressed drone start a session with it (a drone talking
to a ground station that is gone gets a HINT and shakes hands again),
sends the command on each session, repeats it every `RETRY_S` until the
drone answers (a repeat has the same sequence number, so the drone obeys
once and answers again), and reports every drone's answer.

Exit status: 0 when every addressed drone accepted, 1 otherwise (the
report says which did not and why), 2 on bad input (the CLI's rule).
"""

from __future__ import annotations

import asyncio
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from link import _dialect as d
from link.clock import Clock
from link.keys import MasterKey
from link.networks import FleetGround, network_binds
from link.udp import GroundEndpoint

from .errors import GcsError

ACTIONS = {
    "land": d.NS_CMD_LAND,
    "return_home": d.NS_CMD_RETURN_HOME,
    "abort": d.NS_CMD_ABORT,
    "terminate": d.NS_CMD_TERMINATE,
    "preflight_check": d.NS_CMD_PREFLIGHT_CHECK,
    "arm": d.NS_CMD_ARM,
    "takeoff": d.NS_CMD_TAKEOFF,
    "origin_sync": d.NS_CMD_ORIGIN_SYNC,
}
"""What the tool can send: the dashboard's commands."""
NEEDS_CONFIRM = {"terminate"}
"""Actions refused without --confirm (cutting the motors drops the drone)."""
NEEDS_SHOW = {"takeoff", "origin_sync"}
"""Actions whose content comes from the compiled show (the take-off height and timing, the origin)."""
RETRY_S = 0.5
"""A drone that has not answered is sent the command again this often."""
HEARTBEAT_S = 1.0
"""GCS heartbeats to every drone with a session, as the dashboard sends them."""
MIN_TAKEOFF_IN_S = 5.0


@dataclass
class Answer:
    """What became of the command at one drone."""

    drone: int
    state: str = "not heard"
    """`accepted`, `refused`, `failed`, `no answer` (a session but no acknowledgement) or `not heard`."""
    reason: str = ""
    session: str | None = None
    after_s: float | None = None
    """Clock seconds from the start to the acknowledgement."""
    sent: int = 0
    """Times the command was sent."""


def parse_drones(text: str, keys_dir: str | Path, show_drones: int | None) -> tuple[int, ...]:
    """Drone numbers from `N`, `1-4,7` or `all`.

    Args:
        text: the --drone value.
        keys_dir: the key directory (`all` without a show means every drone provisioned there).
        show_drones: drones in the show given with --show, if any.

    Raises:
        GcsError: malformed, out of 1..254 without a show (below 1 with one), or `all` with nothing to enumerate.
    """
    if text == "all":
        if show_drones is not None:
            return tuple(range(1, show_drones + 1))
        found = sorted(int(m.group(1)) for p in Path(keys_dir).glob("drone_*.key")
                       if (m := re.fullmatch(r"drone_(\d{3})\.key", p.name)))
        if not found:
            raise GcsError(f"--drone all: no drone key files (drone_NNN.key) in {keys_dir}; give --show FILE or "
                           "the drone numbers")
        return tuple(found)
    out: set[int] = set()
    try:
        for part in text.split(","):
            a, dash, b = part.partition("-")
            out.update(range(int(a), int(b) + 1) if dash else (int(a),))
    except ValueError:
        raise GcsError(f"--drone {text!r}: expected N, a list such as 1-4,7, or all") from None
    # With a show, drones are its numbers (the caller names one beyond the show); without, system ids.
    bad = sorted(n for n in out if n < 1 or show_drones is None and n > 254)
    if bad or not out:
        raise GcsError(f"--drone {text!r}: drone numbers are " + (
            "from 1" if show_drones is not None else
            "1..254 (MAVLink system ids of one network; give --show FILE.nshow to address a fleet on several "
            "networks)"))
    return tuple(sorted(out))


def build_message(action: str, drone: int, seq: int, *, utc_now: float, show=None, takeoff_in_s: float = 30.0,
                  hold_s: float = 10.0):
    """The MAVLink message that carries `action` to `drone`.

    Args:
        action: one of ACTIONS.
        drone: the target.
        seq: the command's sequence number.
        utc_now: UTC now, s (takeoff times are counted from it).
        show: the compiled show (takeoff, origin_sync).
        takeoff_in_s: takeoff: t1 is this long from now.
        hold_s: takeoff: hover between the end of the climb and the path (t2 - t1 - climb).
    """
    if action == "takeoff":
        t1 = utc_now + takeoff_in_s
        t2 = t1 + show.segments.takeoff_end_s + hold_s
        return d.MAVLink_ns_takeoff_message(int(t1 * 1000), int(t2 * 1000), seq,
                                            int(round(show.takeoff_altitude_m * 100)), drone, 1)
    if action == "origin_sync":
        o = show.origin
        return d.MAVLink_ns_origin_sync_message(int(o.lat_deg * 1e7), int(o.lon_deg * 1e7), int(o.amsl_m * 1000),
                                                seq, int(round(show.heading_deg * 100)) % 36000, drone)
    return d.MAVLink_ns_fleet_command_message(seq, drone, ACTIONS[action])


async def send_command(master: MasterKey, clock: Clock, links: list[tuple[str, int]], drones: tuple[int, ...],
                       action: str, *, show=None, takeoff_in_s: float = 30.0, hold_s: float = 10.0,
                       timeout_s: float = 10.0, seq: int = 1,
                       on_ready: Callable[[list], None] | None = None,
                       networks=None) -> dict[int, Answer]:
    """Listen on the links, reach each drone, send `action`, collect the answers.

    Args:
        master: the fleet master key.
        clock: the clock (UTC for take-off times, monotonic for the timeout).
        links: (host, port) per link to listen on.
        drones: the drones addressed.
        action: one of ACTIONS.
        show: the compiled show, for takeoff and origin_sync.
        takeoff_in_s: takeoff: t1 from now, s.
        hold_s: takeoff: the hover before the path, s.
        timeout_s: give up on a drone after this long (clock seconds).
        seq: the command's sequence number.
        on_ready: called with the bound addresses once listening (with `networks`: per network, per link).
        networks: the show's networks (`Show.networks.members`): `drones` are then show drone numbers, each
            reached on its own network (`link.networks.FleetGround`, `links` are network 1's); None: one
            network, `drones` are system ids.

    Returns:
        Drone -> its answer.
    """
    answers = {n: Answer(n) for n in drones}
    command = ACTIONS[action]
    start = clock.now()
    message: dict = {}

    def on_message(sender: int, msg, link: int) -> None:
        a = answers.get(sender)
        if a is None or msg.get_type() != "NS_COMMAND_ACK" or msg.seq != seq or msg.command != command:
            return
        if a.state in ("accepted", "refused", "failed"):
            return
        a.state = {d.NS_RESULT_ACCEPTED: "accepted", d.NS_RESULT_REJECTED: "refused"}.get(msg.result, "failed")
        reason = msg.reason.decode(errors="replace") if isinstance(msg.reason, bytes) else str(msg.reason)
        a.reason = reason.rstrip("\0")
        a.session = endpoint.receiver.session_id
        a.after_s = clock.now() - start

    if networks is None:
        endpoint = GroundEndpoint(master, clock, links, drones=drones, on_message=on_message)
        sysid = int
    else:
        members = getattr(networks, "members", networks)           # a `Networks`, or its members
        endpoint = FleetGround(master, clock, network_binds(links, len(members)), members, on_message=on_message)
        sysid = endpoint.system_id
    message.update({n: build_message(action, sysid(n), seq, utc_now=clock.utc(), show=show,
                                     takeoff_in_s=takeoff_in_s, hold_s=hold_s) for n in drones})
    bound = await endpoint.start()
    if on_ready is not None:
        on_ready(bound)
    beat = d.MAVLink_heartbeat_message(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE, 3)
    last_sent: dict[int, float] = {}
    next_beat = start
    try:
        while clock.now() - start < timeout_s:
            now = clock.now()
            waiting = [n for n, a in answers.items() if a.state not in ("accepted", "refused", "failed")]
            if not waiting:
                break
            for n in waiting:
                if endpoint.session_of(n) is None:
                    continue
                answers[n].state = "no answer"
                if now - last_sent.get(n, -math.inf) >= RETRY_S:
                    if endpoint.send(n, [message[n]]):
                        answers[n].sent += 1
                    last_sent[n] = now
            if now >= next_beat:
                for n in drones:
                    if endpoint.session_of(n) is not None:
                        endpoint.send(n, [beat])
                next_beat = now + HEARTBEAT_S
            await asyncio.sleep(0.005)
    finally:
        endpoint.close()
    return answers


def summary(action: str, answers: dict[int, Answer]) -> tuple[list[str], bool]:
    """The lines to print and whether every drone accepted.

    Args:
        action: the action sent.
        answers: from `send_command`.
    """
    lines = []
    for n, a in sorted(answers.items()):
        when = f", {a.after_s * 1000:.0f} ms" if a.after_s is not None else ""
        if a.state == "accepted":
            lines.append(f"drone {n}: {action} accepted (session {a.session}{when})")
        elif a.state in ("refused", "failed"):
            lines.append(f"drone {n}: {action} {a.state}: {a.reason or 'no reason given'} (session {a.session}{when})")
        elif a.state == "no answer":
            lines.append(f"drone {n}: no acknowledgement (session up, command sent {a.sent} times)")
        else:
            lines.append(f"drone {n}: not heard on any link")
    bad = [n for n, a in sorted(answers.items()) if a.state != "accepted"]
    ok = len(answers) - len(bad)
    tail = f"{action}: {ok} of {len(answers)} drone(s) accepted"
    if bad:
        tail += "; not accepted: " + ", ".join(
            f"{n} ({answers[n].state}{': ' + answers[n].reason if answers[n].reason else ''})" for n in bad)
    lines.append(tail)
    return lines, not bad
