"""The ground side of a fleet on several networks: one `GroundEndpoint` per network, drones by show number.

One MAVLink network holds at most 254 drones (system ids 1..254; 255 is the
ground station's). A larger fleet flies on several networks, each with its
own sockets (one UDP port per radio) and its own keys per (network, system
id) (`keys`). `FleetGround` runs one `GroundEndpoint` per network and speaks
to the rest of the ground station in show drone numbers (1..N): what it
receives is handed on with the sender's drone number, what it sends goes to
the drone's network under that drone's session. A command to every drone
is one send per drone, so it reaches every network.

The mapping itself is the show's (`choreography.showfile.networks.address`);
this module is given it as data (`members[k]`: the drones of network k+1
in system-id order) and imports nothing from the rest of the project.

Radio statistics are kept per network and per radio (`stats_by_network`);
`receiver.stats` merges them per radio for the health monitor: counts add
up, and a radio counts as last heard when its stalest heard network was, so
one network's dead radio is not hidden by another network's live one.
"""

from __future__ import annotations

from typing import Sequence

from .clock import Clock
from .keys import MasterKey
from .udp import GroundEndpoint, LinkStats, MessageHandler

PORT_STEP = 100
"""A fixed port P for a radio is network 1's; network K listens on P + (K - 1) * PORT_STEP (port 0: any)."""


def network_binds(binds: list[tuple[str, int]], n_networks: int) -> list[list[tuple[str, int]]]:
    """Per network, the (host, port) per radio it listens on.

    Args:
        binds: network 1's (host, port) per radio.
        n_networks: how many networks.

    Returns:
        `n_networks` lists; network K's ports are network 1's plus (K - 1) * PORT_STEP (0 stays 0).
    """
    return [[(h, p + k * PORT_STEP if p else 0) for h, p in binds] for k in range(n_networks)]


class _MergedReceiver:
    """What the ground station reads of the receivers, merged over the networks."""

    def __init__(self, fleet: "FleetGround"):
        self._fleet = fleet

    @property
    def stats(self) -> list[LinkStats]:
        """Per radio, every network's counts together (see the module docstring for `last_heard`)."""
        eps = self._fleet.endpoints
        out = []
        for i in range(len(eps[0].receiver.stats)):
            per = [ep.receiver.stats[i] for ep in eps]
            if len(per) == 1:
                out.append(per[0])
                continue
            merged = LinkStats(sum(s.packets for s in per), sum(s.duplicates for s in per), sum(s.lost for s in per),
                               sum(s.handshakes for s in per))
            for s in per:
                for reason, n in s.rejected.items():
                    merged.reject(reason, n)
            heard = [s.last_heard for s, ep in zip(per, eps) if ep.receiver.last_heard_from]
            heard = [h for h in heard if h is not None]
            merged.last_heard = min(heard) if heard else None
            out.append(merged)
        return out

    @property
    def session_id(self) -> str | None:
        """The session of the datagram whose messages are being handed on."""
        ep = self._fleet._current
        return ep.receiver.session_id if ep is not None else None

    @property
    def peer_run(self) -> str:
        ep = self._fleet._current
        return ep.receiver.peer_run if ep is not None else ""


class FleetGround:
    """One ground endpoint per network, addressed by show drone number.

    Args:
        master: the fleet master key.
        clock: the clock.
        binds: per network (from 1), one (host, port) per radio (`network_binds`).
        members: per network, its drones (show numbers) in system-id order: system id s of network k+1 is
            drone `members[k][s - 1]`.
        on_message: called as (drone number, message, radio) for every accepted message.
    """

    def __init__(self, master: MasterKey, clock: Clock, binds: list[list[tuple[str, int]]],
                 members: Sequence[Sequence[int]], on_message: MessageHandler | None = None):
        if len(binds) != len(members):
            raise ValueError(f"{len(members)} networks but binds for {len(binds)}")
        self.clock = clock
        self.members = tuple(tuple(m) for m in members)
        self._address = {n: (k + 1, s + 1) for k, m in enumerate(self.members) for s, n in enumerate(m)}
        self.on_message = on_message
        self._current: GroundEndpoint | None = None
        self.endpoints = [GroundEndpoint(master, clock, b, drones=range(1, len(m) + 1),
                                         on_message=self._handler(k), network=k + 1)
                          for k, (b, m) in enumerate(zip(binds, self.members))]
        self.receiver = _MergedReceiver(self)

    def __repr__(self) -> str:
        return f"FleetGround(networks={len(self.endpoints)}, drones={len(self._address)}, <keys hidden>)"

    def _handler(self, k: int):
        drones, ep_of = self.members[k], lambda: self.endpoints[k]

        def on_message(sender: int, msg, link: int) -> None:
            if self.on_message is not None and 1 <= sender <= len(drones):
                self._current = ep_of()
                self.on_message(drones[sender - 1], msg, link)
        return on_message

    def address(self, drone: int) -> tuple[int, int] | None:
        """(network, system id) of a drone (None: not in the fleet)."""
        return self._address.get(drone)

    def system_id(self, drone: int) -> int:
        """The drone's MAVLink system id on its network (what `target_system` fields carry)."""
        return self._address[drone][1]

    async def start(self) -> list[list[tuple[str, int]]]:
        """Open every network's sockets; returns, per network, the bound (host, port) per radio.

        Raises:
            LinkError: an address cannot be bound (naming the network and radio).
        """
        out = []
        try:
            for ep in self.endpoints:
                out.append(await ep.start())
        except BaseException:
            self.close()
            raise
        return out

    def send(self, drone: int, messages: list) -> int:
        """Seal `messages` for one drone under its session on its network; returns the datagrams sent."""
        a = self._address.get(drone)
        if a is None:
            return 0
        return self.endpoints[a[0] - 1].send(a[1], messages)

    def broadcast(self, messages: list, drones=None) -> dict[int, int]:
        """Send to each drone (default: every drone heard, on every network); datagrams sent per drone."""
        targets = drones if drones is not None else sorted(self.heard)
        return {n: self.send(n, messages) for n in targets}

    def session_of(self, drone: int) -> str | None:
        """The id of the confirmed session with `drone`, if any."""
        a = self._address.get(drone)
        return None if a is None else self.endpoints[a[0] - 1].session_of(a[1])

    @property
    def heard(self) -> dict[int, float]:
        """Drone number -> clock time last heard, every network."""
        out = {}
        for k, ep in enumerate(self.endpoints):
            for s, t in ep.receiver.last_heard_from.items():
                if 1 <= s <= len(self.members[k]):
                    out[self.members[k][s - 1]] = t
        return out

    @property
    def unsent(self) -> int:
        """Sends dropped for want of a session, every network."""
        return sum(ep.unsent for ep in self.endpoints)

    @property
    def sent(self) -> list[int]:
        """Data datagrams sent per radio, every network."""
        return [sum(v) for v in zip(*(ep.sent for ep in self.endpoints))]

    @property
    def send_errors(self) -> list[int]:
        """Socket errors per radio, every network."""
        return [sum(v) for v in zip(*(ep.send_errors for ep in self.endpoints))]

    def send_report(self) -> list[dict]:
        """Per radio: sent, handshakes, errors (summed over networks) and the last error any reported."""
        reports = [ep.send_report() for ep in self.endpoints]
        out = []
        for per in zip(*reports):
            last = next((r["last_error"] for r in reversed(per) if r["last_error"]), None)
            out.append({"sent": sum(r["sent"] for r in per), "handshakes": sum(r["handshakes"] for r in per),
                        "errors": sum(r["errors"] for r in per), "last_error": last})
        return out

    def stats_by_network(self) -> list[list[LinkStats]]:
        """Per network, per radio, its receiver's stats."""
        return [ep.receiver.stats for ep in self.endpoints]

    def close(self) -> None:
        """Close every network's sockets."""
        for ep in self.endpoints:
            ep.close()
