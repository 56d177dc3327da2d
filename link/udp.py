"""Asyncio UDP endpoints over one or two independent links (the paper's radio pair).

A sender seals each datagram once and sends the same bytes on every link;
the receiver accepts the first copy and counts the others as duplicates
(each only after its own tag verified), so pulling one radio out loses
nothing. Per link it keeps packets, loss (gaps in a session's counters as
seen on that link), duplicates, handshake messages, rejections by reason
and the time last heard; per link each endpoint counts what it sent and the
errors the socket reported (a bad bind address, an unreachable network),
never swallowing them.

Everything received goes through :class:`Receiver`, which never raises on
input: each datagram is accepted or dropped with a reason (`truncated`,
`oversized`, `bad_version`, `wrong_key`, `unknown_sender`, `unknown_type`,
`unknown_session`, `replayed`, `bad_tag`, and for the handshake
`bad_handshake`, `stale_handshake`, `cookie_required`,
`handshake_limited`; then per MAVLink frame `bad_crc`, `unknown_message`,
`malformed`, `truncated`), and nothing else changes when it is dropped.

:class:`GroundEndpoint` serves a whole fleet (system ids 1..254) from one
socket per link, answering handshakes (`handshake.GroundSessions`);
:class:`DroneEndpoint` is one drone, which starts a session as soon as it
starts and whenever the ground asks (`handshake.DroneSessions`). Either
side may restart at any time: nothing is kept on disk.
"""

from __future__ import annotations

import asyncio
import socket
from dataclasses import dataclass, field
from typing import Callable, Iterable

from ._aead import TAG_BYTES
from .channel import (DATA_HEADER_BYTES, DUPLICATE, MAX_DATAGRAM, PREFIX_BYTES, TYPE_COOKIE, TYPE_DATA,
                      TYPE_HINT, TYPE_INIT, TYPE_RESPONSE, VERSION)
from .clock import Clock
from .errors import AuthenticationError, LinkError, ReplayError
from .handshake import DroneSessions, GroundSessions
from .keys import DroneKeys, MasterKey
from .mavlink import MavCodec

MessageHandler = Callable[[int, object, int], None]
"""Called as (sender system id, MAVLink message, link index) for every accepted message."""

GCS_SYSTEM_ID = 255
"""MAVLink system id the ground station uses inside frames."""

_HANDSHAKE_TYPES = (TYPE_INIT, TYPE_RESPONSE, TYPE_COOKIE, TYPE_HINT)
POLL_MIN_S, POLL_MAX_S = 0.01, 1.0
"""A drone endpoint sleeps until its next handshake timer is due, within these wall seconds (a datagram
that moves the timer later only makes a wake-up find nothing to do)."""


@dataclass
class LinkStats:
    """Health of one link as seen by a receiver."""

    packets: int = 0
    """Data datagrams accepted on this link first (not duplicates)."""
    duplicates: int = 0
    """Authenticated copies of datagrams already accepted from another link."""
    lost: int = 0
    """Counter gaps seen on this link (datagrams that never arrived here)."""
    handshakes: int = 0
    """Authentic handshake messages taken on this link."""
    rejected: dict[str, int] = field(default_factory=dict)
    """Dropped datagrams and frames, by reason."""
    last_heard: float | None = None
    """Clock time of the last authenticated data datagram (accepted or duplicate)."""

    def reject(self, reason: str, n: int = 1) -> None:
        """Count `n` rejections for `reason`."""
        self.rejected[reason] = self.rejected.get(reason, 0) + n

    @property
    def rejected_total(self) -> int:
        """All rejections."""
        return sum(self.rejected.values())


@dataclass
class SendStats:
    """What one endpoint sent on one link."""

    sent: int = 0
    """Data datagrams the socket took."""
    handshakes: int = 0
    """Handshake datagrams the socket took."""
    errors: int = 0
    """Errors the socket reported (a send refused, an ICMP error for an earlier one)."""
    last_error: str | None = None
    """The last such error, as the OS said it."""


@dataclass(frozen=True)
class Delivery:
    """What became of one datagram."""

    status: str
    """`accepted`, `duplicate`, `handshake` or `rejected`."""
    sender: int | None
    """Sender id from the header, when it could be read."""
    messages: list
    """The messages it carried (only when accepted)."""
    reason: str | None = None
    """Why it was rejected."""


class Receiver:
    """The receive pipeline shared by both sides.

    Args:
        sessions: the endpoint's `DroneSessions` or `GroundSessions`.
        key_id: the fleet key id every datagram must carry.
        clock: for `last_heard` and the handshake timers.
        n_links: number of links.
        on_message: called for every accepted message.
    """

    def __init__(self, sessions: DroneSessions | GroundSessions, key_id: int, clock: Clock, n_links: int,
                 on_message: MessageHandler | None = None):
        self.sessions = sessions
        self.key_id = key_id
        self.clock = clock
        self.stats = [LinkStats() for _ in range(n_links)]
        self.on_message = on_message
        self._codec = MavCodec(GCS_SYSTEM_ID)
        self.last_heard_from: dict[int, float] = {}
        """Sender id -> clock time of its last accepted datagram."""
        self.session_id: str | None = None
        """The session of the datagram whose messages `on_message` is being given (for an audit)."""
        self.peer_run: str = ""
        """On a drone, the run id of the ground process that sent them (see `handshake`)."""

    def _reject(self, st: LinkStats, reason: str, sender: int | None) -> Delivery:
        st.reject(reason)
        return Delivery("rejected", sender, [], reason)

    def handle(self, datagram: bytes, link: int, addr=None) -> Delivery:
        """Process one datagram that arrived on `link` from `addr`.

        Args:
            datagram: the bytes.
            link: index of the link it came in on.
            addr: the source address (only an authenticated datagram may teach it).

        Returns:
            What became of it; its messages when accepted.
        """
        st = self.stats[link]
        n = len(datagram)
        if n > MAX_DATAGRAM:
            return self._reject(st, "oversized", None)
        if n < PREFIX_BYTES:
            return self._reject(st, "truncated", None)
        version, kind, key_id, sender = datagram[0], datagram[1], datagram[2], datagram[3]
        if version != VERSION:
            return self._reject(st, "bad_version", None)
        if key_id != self.key_id:
            return self._reject(st, "wrong_key", sender)
        sessions = self.sessions
        if sender not in sessions.senders:
            return self._reject(st, "unknown_sender", sender)
        now = self.clock.now()
        if kind == TYPE_DATA:
            if n < DATA_HEADER_BYTES + TAG_BYTES:
                return self._reject(st, "truncated", sender)
            index = int.from_bytes(datagram[4:8], "big")
            ch = sessions.by_index.get(index)                   # sessions.lookup, inlined: the hot path
            if ch is not None and now > ch.expires:
                ch = sessions.expire(ch)
            if ch is None or ch.peer != sender:
                sessions.on_unknown_session(sender, index, int.from_bytes(datagram[8:16], "big"), link, addr, now)
                return self._reject(st, "unknown_session", sender)
            try:
                status, counter, plain = ch.open(datagram, link)
            except ReplayError:
                return self._reject(st, "replayed", sender)
            except AuthenticationError:
                return self._reject(st, "bad_tag", sender)
            # Authenticated (a duplicate too): it may teach where the peer is on this link.
            st.last_heard = ch.last_rx = now
            if addr is not None:
                ch.addrs[link] = addr
            st.lost += ch.note_link(counter, link)
            if ch.pending:
                sessions.confirm(ch, now)
            if status == DUPLICATE:
                st.duplicates += 1
                return Delivery("duplicate", sender, [])
            st.packets += 1
            self.last_heard_from[sender] = now
            if not plain:
                return Delivery("accepted", sender, [])        # a keep-alive
            result = self._codec.parse(plain)
            for reason, n in result.rejected.items():
                st.reject(reason, n)
            if self.on_message is not None:
                self.session_id, self.peer_run = ch.session_id, ch.peer_run
                for m in result.messages:
                    self.on_message(sender, m, link)
            return Delivery("accepted", sender, result.messages)
        if kind in _HANDSHAKE_TYPES:
            reason = sessions.on_handshake(datagram, link, addr, now)
            if reason is not None:
                return self._reject(st, reason, sender)
            st.handshakes += 1
            return Delivery("handshake", sender, [])
        return self._reject(st, "unknown_type", sender)


DRAIN_DATAGRAMS = 512
"""Most datagrams one wake of a socket reads. asyncio's datagram transport reads one datagram per turn of
the event loop: a loop that also runs other work (the dashboard, or drones stepping in the same process)
then reads a fleet's telemetry slower than it arrives, and every message, acknowledgements included,
waits behind a queue that grows as long as the socket's buffer allows (tens of seconds at 4 MiB)."""


class _Protocol(asyncio.DatagramProtocol):
    """A UDP socket's callbacks; `sendto` before the socket is open is held and sent when it opens.

    Opened with `open`, it keeps its socket and reads every datagram queued on it (up to
    `DRAIN_DATAGRAMS`) when the loop wakes it, not one per turn of the loop.

    Errors the socket reports (asyncio hands a failed `sendto` and ICMP errors to `error_received`)
    are counted, with the last one kept: a drone bound to the wrong address must show it.
    """

    def __init__(self, on_datagram: Callable[[bytes, tuple], None]):
        self.on_datagram = on_datagram
        self.transport: asyncio.DatagramTransport | None = None
        self.pending: list[tuple[bytes, tuple]] = []
        self.errors = 0
        self.last_error: str | None = None
        self._sock: socket.socket | None = None

    async def open(self, host: str, port: int = 0) -> tuple[str, int]:
        """Bind a socket at (host, port) and serve it on the running loop; returns the bound (host, port).

        Raises:
            OSError: the address cannot be bound.
        """
        family, kind, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        sock = socket.socket(family, kind, proto)
        try:
            sock.setblocking(False)
            sock.bind(addr)
            await asyncio.get_running_loop().create_datagram_endpoint(lambda: self, sock=sock)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        return sock.getsockname()[:2]

    def connection_made(self, transport) -> None:
        self.transport = transport
        for data, to in self.pending:
            transport.sendto(data, to)
        self.pending.clear()

    def sendto(self, data: bytes, to: tuple) -> bool:
        """Send (or hold until open); False when the socket refused it."""
        if self.transport is None:
            self.pending.append((data, to))
            return True
        before = self.errors
        self.transport.sendto(data, to)
        return self.errors == before

    def datagram_received(self, data: bytes, addr) -> None:
        self.on_datagram(data, addr)
        sock = self._sock
        for _ in range(DRAIN_DATAGRAMS if sock is not None else 0):   # what else is queued, now
            if self.transport is None or self.transport.is_closing():
                return
            try:
                data, addr = sock.recvfrom(1 << 16)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.error_received(exc)
                return
            self.on_datagram(data, addr)

    def error_received(self, exc) -> None:
        self.errors += 1
        self.last_error = str(exc)


RECEIVE_BUFFER_BYTES = 4 << 20
"""Asked-for socket receive buffer of the ground station (the kernel caps it at net.core.rmem_max): a
fleet's telemetry keeps arriving while the event loop is busy for a moment (a browser connecting)."""


def _large_receive_buffer(transport) -> None:
    sock = transport.get_extra_info("socket")
    if sock is not None:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        except OSError:
            pass


class _Endpoint:
    """What both endpoints share: sockets per link, the receiver, send accounting."""

    def __init__(self, clock: Clock, n_links: int):
        self.clock = clock
        self._protocols: list[_Protocol] = []
        self.send_stats = [SendStats() for _ in range(n_links)]
        self.unsent = 0
        """Sends dropped because no session was up (a drone before its first handshake; the ground for a
        drone it has no session with)."""
        self.receiver: Receiver

    @property
    def sent(self) -> list[int]:
        """Data datagrams the socket took, per link."""
        return [s.sent for s in self.send_stats]

    @property
    def send_errors(self) -> list[int]:
        """Errors the socket reported, per link."""
        return [s.errors for s in self.send_stats]

    def attach(self, protocols: list) -> None:
        """Use these socket-like objects (one per link, each with `sendto(data, addr) -> bool`).

        `start` attaches real sockets; tests attach in-memory wires and call `datagram_received`.
        """
        self._protocols = list(protocols)

    def _transmit(self, link: int, data: bytes, to, handshake: bool = False) -> bool:
        st = self.send_stats[link]
        proto = self._protocols[link]
        ok = proto.sendto(data, to)
        if ok:
            if handshake:
                st.handshakes += 1
            else:
                st.sent += 1
        else:
            st.errors += 1
            st.last_error = getattr(proto, "last_error", None)
        return ok

    def _sync_errors(self) -> None:
        """Errors the socket reported later (ICMP) count too."""
        for st, proto in zip(self.send_stats, self._protocols):
            errors = getattr(proto, "errors", 0)
            if errors > st.errors:
                st.errors, st.last_error = errors, proto.last_error

    def send_report(self) -> list[dict]:
        """Per link: sent, handshakes, errors, the last error."""
        self._sync_errors()
        return [{"sent": s.sent, "handshakes": s.handshakes, "errors": s.errors, "last_error": s.last_error}
                for s in self.send_stats]

    def close(self) -> None:
        """Close every socket."""
        for p in self._protocols:
            if getattr(p, "transport", None) is not None:
                p.transport.close()


class GroundEndpoint(_Endpoint):
    """The ground side: one socket per link serving every drone, answering their handshakes.

    Args:
        master: the fleet master key.
        clock: the clock.
        binds: one (host, port) per link; port 0 picks a free one.
        drones: system ids allowed to talk (default 1..254).
        on_message: called for every accepted message.
        network: the network this endpoint serves (from 1; keys are per network and system id).
    """

    def __init__(self, master: MasterKey, clock: Clock, binds: list[tuple[str, int]],
                 drones: Iterable[int] | None = None, on_message: MessageHandler | None = None,
                 network: int = 1):
        super().__init__(clock, len(binds))
        self._binds = binds
        self.network = network
        allowed = set(drones) if drones is not None else set(range(1, 255))
        self.sessions = GroundSessions(master, allowed, len(binds), network)
        self.codec = MavCodec(GCS_SYSTEM_ID)
        self.receiver = Receiver(self.sessions, master.key_id, clock, len(binds), on_message)

    def __repr__(self) -> str:
        return (f"GroundEndpoint(network={self.network}, links={len(self._binds)}, drones={len(self.sessions.allowed)}, "
                "<keys hidden>)")

    async def start(self) -> list[tuple[str, int]]:
        """Open the sockets; returns the bound (host, port) per link.

        Raises:
            LinkError: a link's address cannot be bound (in use, not on this machine).
        """
        out, protocols = [], []
        for i, bind in enumerate(self._binds):
            proto = _Protocol(lambda data, addr, i=i: self.datagram_received(data, addr, i))
            try:
                bound = await proto.open(*bind)
            except OSError as exc:
                for p in protocols:
                    p.transport.close()
                net = f"network {self.network} " if self.network != 1 else ""
                raise LinkError(f"{net}link {i + 1}: cannot listen on {bind[0]}:{bind[1]} ({exc.strerror or exc}); "
                                "is another ground station using it?") from None
            _large_receive_buffer(proto.transport)
            protocols.append(proto)
            out.append(bound)
        self.attach(protocols)
        return out

    def datagram_received(self, data: bytes, addr, link: int) -> Delivery:
        """Take one datagram from a link; send what the handshake asks for."""
        d = self.receiver.handle(data, link, addr)
        outbox = self.sessions.outbox
        while outbox:
            datagram, lk, to = outbox.pop(0)
            self._transmit(lk, datagram, to, handshake=True)
        return d

    def session_of(self, drone: int) -> str | None:
        """The id of the confirmed session with `drone`, if any."""
        ch = self.sessions.sending(drone)
        return ch.session_id if ch is not None else None

    def send(self, drone: int, messages: list) -> int:
        """Seal `messages` for one drone and send them on every link its session was heard on.

        Returns:
            Number of datagrams the sockets took (0 when no session with the drone is up).
        """
        ch = self.sessions.sending(drone)
        addrs = self.sessions.addresses(drone)
        if ch is None or not any(a is not None for a in addrs):
            if drone in self.sessions.allowed:
                self.unsent += 1
            return 0
        datagram = ch.seal(b"".join(self.codec.pack(m) for m in messages))
        n = 0
        for i, addr in enumerate(addrs):
            if addr is not None and self._transmit(i, datagram, addr):
                n += 1
        return n

    def broadcast(self, messages: list, drones: Iterable[int] | None = None) -> dict[int, int]:
        """Send to each drone under its own session; returns datagrams sent per drone."""
        targets = drones if drones is not None else sorted(self.heard)
        return {d: self.send(d, messages) for d in targets}

    @property
    def heard(self) -> dict[int, float]:
        """Drone id -> clock time last heard."""
        return dict(self.receiver.last_heard_from)


class DroneEndpoint(_Endpoint):
    """One drone's side: one socket per link, each sending to the ground on that link.

    Args:
        keys: this drone's keys.
        clock: the clock.
        ground: the ground station's (host, port) per link.
        on_message: called for every accepted message.
        bind_host: local address to bind (all interfaces by default; IPv6 when the ground is).
    """

    def __init__(self, keys: DroneKeys, clock: Clock, ground: list[tuple[str, int]],
                 on_message: MessageHandler | None = None, bind_host: str | None = None):
        super().__init__(clock, len(ground))
        self.keys = keys
        self._ground = list(ground)
        self.sessions = DroneSessions(keys, len(ground))
        self.codec = MavCodec(keys.drone)
        self.receiver = Receiver(self.sessions, keys.key_id, clock, len(ground), on_message)
        self._bind_host = bind_host
        self.enabled = [True] * len(ground)
        """Per link: False simulates a pulled radio (nothing sent or received on it)."""
        self._poller: asyncio.Task | None = None

    def __repr__(self) -> str:
        return (f"DroneEndpoint(network={self.keys.network}, drone={self.keys.drone}, links={len(self._ground)}, "
                "<keys hidden>)")

    def _bind_for(self, ground: tuple[str, int]) -> str:
        if self._bind_host is not None:
            return self._bind_host
        return "::" if ":" in ground[0] else "0.0.0.0"

    async def start(self) -> None:
        """Open one socket per link and start the first handshake.

        Raises:
            LinkError: the bind address is not on this machine.
        """
        protocols = []
        for i, ground in enumerate(self._ground):
            proto = _Protocol(lambda data, addr, i=i: self.datagram_received(data, addr, i))
            host = self._bind_for(ground)
            try:
                await proto.open(host, 0)
            except OSError as exc:
                for p in protocols + [proto]:
                    if p.transport is not None:
                        p.transport.close()
                raise LinkError(f"link {i + 1}: cannot open a socket on {host} ({exc.strerror or exc}); "
                                "give --bind an address of this machine") from None
            protocols.append(proto)
        self.attach(protocols)
        self.begin()
        self._poller = asyncio.create_task(self._poll_forever())

    def begin(self) -> None:
        """Start the first handshake (`start` does; call it after `attach` in tests)."""
        self.sessions.start(self.clock.now())
        self._flush()

    async def _poll_forever(self) -> None:
        speed = float(getattr(self.clock, "speed", 1.0))            # a scaled clock runs its timers faster
        while True:
            wait = (self.sessions.next_due() - self.clock.now()) / speed
            await asyncio.sleep(min(max(wait, POLL_MIN_S), POLL_MAX_S))
            self.poll()

    def poll(self) -> None:
        """Run the handshake timers (retry, silence, age) and send what they ask for."""
        self.sessions.poll(self.clock.now())
        self._flush()

    def datagram_received(self, data: bytes, addr, link: int) -> Delivery | None:
        """Take one datagram from a link (dropped unseen when the radio is pulled)."""
        if not self.enabled[link]:
            return None
        d = self.receiver.handle(data, link, addr)
        self._flush()
        return d

    def _flush(self) -> None:
        outbox = self.sessions.outbox
        while outbox:
            datagram, link, _ = outbox.pop(0)
            handshake = datagram[1] != TYPE_DATA
            for i in range(len(self._ground)) if link is None else (link,):
                if self.enabled[i]:
                    self._transmit(i, datagram, self._ground[i], handshake=handshake)

    @property
    def session_id(self) -> str | None:
        """The id of the session this drone sends on, if any."""
        ch = self.sessions.sending()
        return ch.session_id if ch is not None else None

    def send(self, messages: list) -> int:
        """Seal `messages` once and send the datagram on every enabled link; returns the count sent.

        Before the first session is up nothing can be sealed: the messages are dropped and counted
        as unsent (status is sent again 0.1 s later anyway).
        """
        ch = self.sessions.sending()
        if ch is None:
            self.unsent += 1
            return 0
        datagram = ch.seal(b"".join(self.codec.pack(m) for m in messages))
        n = 0
        for i in range(len(self._protocols)):
            if self.enabled[i] and self._transmit(i, datagram, self._ground[i]):
                n += 1
        return n

    def close(self) -> None:
        """Stop the handshake timers and close every socket."""
        if self._poller is not None:
            self._poller.cancel()
            self._poller = None
        super().close()

