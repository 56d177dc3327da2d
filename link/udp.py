"""Asyncio UDP endpoints over one or two independent links (the paper's radio pair).

A sender seals each datagram once and sends the same bytes on every link;
the receiver accepts the first copy and counts the others as duplicates, so
pulling one radio out loses nothing. Per link it keeps packets, loss (gaps in
a sender's counters as seen on that link), duplicates, rejections by reason
and the time last heard.

Everything received goes through :class:`Receiver`, which never raises on
input: each datagram is accepted or dropped with a reason (`truncated`,
`oversized`, `bad_version`, `unknown_sender`, `wrong_key`, `bad_tag`,
`replayed`, then per MAVLink frame `bad_crc`, `unknown_message`,
`malformed`), and nothing else changes when it is dropped.

:class:`GroundEndpoint` serves a whole fleet (system ids 1..254) from one
socket per link; :class:`DroneEndpoint` is one drone. Broadcast commands are
sealed for each drone under its own key.
"""

from __future__ import annotations

import asyncio
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from .channel import GROUND_ID, MAX_DATAGRAM, WINDOW, SecureChannel, SendCounter, parse_header
from .clock import Clock
from .errors import AuthenticationError, FrameError, ReplayError
from .keys import DroneKeys, MasterKey
from .mavlink import MavCodec

MessageHandler = Callable[[int, object, int], None]
"""Called as (sender system id, MAVLink message, link index) for every accepted message."""

GCS_SYSTEM_ID = 255
"""MAVLink system id the ground station uses inside frames."""


@dataclass
class LinkStats:
    """Health of one link as seen by a receiver."""

    packets: int = 0
    """Datagrams accepted on this link first (not duplicates)."""
    duplicates: int = 0
    """Copies of datagrams already accepted from the other link."""
    lost: int = 0
    """Counter gaps seen on this link (datagrams that never arrived here)."""
    rejected: dict[str, int] = field(default_factory=dict)
    """Dropped datagrams and frames, by reason."""
    last_heard: float | None = None
    """Clock time of the last accepted or duplicate datagram."""

    def reject(self, reason: str, n: int = 1) -> None:
        """Count `n` rejections for `reason`."""
        self.rejected[reason] = self.rejected.get(reason, 0) + n

    @property
    def rejected_total(self) -> int:
        """All rejections."""
        return sum(self.rejected.values())


@dataclass(frozen=True)
class Delivery:
    """What became of one datagram."""

    status: str
    """`accepted`, `duplicate` or `rejected`."""
    sender: int | None
    """Sender id from the header, when it could be read."""
    messages: list
    """The messages it carried (only when accepted)."""


class Receiver:
    """The receive pipeline shared by both sides.

    Args:
        channel_for: maps a sender id to its channel, or None for an unknown sender.
        clock: for `last_heard`.
        n_links: number of links.
        on_message: called for every accepted message.
    """

    def __init__(self, channel_for: Callable[[int], SecureChannel | None], clock: Clock, n_links: int,
                 on_message: MessageHandler | None = None):
        self._channel_for = channel_for
        self.clock = clock
        self.stats = [LinkStats() for _ in range(n_links)]
        self.on_message = on_message
        self._codec = MavCodec(GCS_SYSTEM_ID)
        self._accepted_on: dict[tuple[int, int], int] = {}
        self._highest: dict[tuple[int, int], int] = {}
        self.last_heard_from: dict[int, float] = {}
        """Sender id -> clock time of its last accepted datagram."""

    def handle(self, datagram: bytes, link: int) -> Delivery:
        """Process one datagram that arrived on `link`.

        Args:
            datagram: the bytes.
            link: index of the link it came in on.

        Returns:
            What became of it; its messages when accepted.
        """
        st = self.stats[link]
        try:
            header = parse_header(datagram)
        except FrameError as exc:
            st.reject("oversized" if len(datagram) > MAX_DATAGRAM else
                      "bad_version" if "version" in str(exc) else "truncated")
            return Delivery("rejected", None, [])
        channel = self._channel_for(header.sender)
        if channel is None:
            st.reject("unknown_sender")
            return Delivery("rejected", header.sender, [])
        if header.key_id != channel.key_id:
            st.reject("wrong_key")
            return Delivery("rejected", header.sender, [])
        key = (header.sender, header.counter)
        try:
            _, plain = channel.open(datagram, header)
        except AuthenticationError:
            st.reject("bad_tag")
            return Delivery("rejected", header.sender, [])
        except ReplayError:
            first = self._accepted_on.get(key)
            if first is not None and first != link:
                st.duplicates += 1
                st.last_heard = self.clock.now()
                self._note_counter(link, header.sender, header.counter)
                return Delivery("duplicate", header.sender, [])
            st.reject("replayed")
            return Delivery("rejected", header.sender, [])
        st.packets += 1
        now = self.clock.now()
        st.last_heard = now
        self.last_heard_from[header.sender] = now
        self._accepted_on[key] = link
        if len(self._accepted_on) > 4 * WINDOW * max(1, len(self.last_heard_from)):
            self._accepted_on = dict(list(self._accepted_on.items())[-WINDOW:])
        self._note_counter(link, header.sender, header.counter)
        result = self._codec.parse(plain)
        for reason, n in result.rejected.items():
            st.reject(reason, n)
        if self.on_message is not None:
            for m in result.messages:
                self.on_message(header.sender, m, link)
        return Delivery("accepted", header.sender, result.messages)

    def _note_counter(self, link: int, sender: int, counter: int) -> None:
        k = (link, sender)
        prev = self._highest.get(k)
        if prev is not None and counter >> 32 == prev >> 32 and counter > prev + 1:
            self.stats[link].lost += counter - prev - 1
        if prev is None or counter > prev:
            self._highest[k] = counter


DRAIN_DATAGRAMS = 512
"""Most datagrams one wake of a socket reads. asyncio's datagram transport reads one datagram per turn of
the event loop: a loop that also runs other work (the dashboard, or drones stepping in the same process)
then reads a fleet's telemetry slower than it arrives, and every message, acknowledgements included,
waits behind a queue that grows as long as the socket's buffer allows (tens of seconds at 4 MiB)."""


class _Protocol(asyncio.DatagramProtocol):
    """A UDP socket's callbacks; `sendto` before the socket is open is held and sent when it opens.

    Opened with `open`, it keeps its socket and reads every datagram queued on it (up to
    `DRAIN_DATAGRAMS`) when the loop wakes it, not one per turn of the loop.
    """

    def __init__(self, on_datagram: Callable[[bytes, tuple], None]):
        self.on_datagram = on_datagram
        self.transport: asyncio.DatagramTransport | None = None
        self.pending: list[tuple[bytes, tuple]] = []
        self._sock: socket.socket | None = None

    async def open(self, host: str, port: int = 0) -> tuple[str, int]:
        """Bind a socket at (host, port) and serve it on the running loop; returns the bound (host, port)."""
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

    def sendto(self, data: bytes, to: tuple) -> None:
        if self.transport is None:
            self.pending.append((data, to))
        else:
            self.transport.sendto(data, to)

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

    def error_received(self, exc) -> None:  # ICMP unreachable and the like: the link is lossy, carry on
        pass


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


class GroundEndpoint:
    """The ground side: one socket per link serving every drone.

    Args:
        master: the fleet master key.
        clock: the clock.
        binds: one (host, port) per link; port 0 picks a free one.
        drones: system ids allowed to talk (default 1..254).
        state_dir: where send-counter epochs are kept (default: in memory).
        on_message: called for every accepted message.
    """

    def __init__(self, master: MasterKey, clock: Clock, binds: list[tuple[str, int]],
                 drones: Iterable[int] | None = None, state_dir: str | Path | None = None,
                 on_message: MessageHandler | None = None):
        self._master = master
        self.clock = clock
        self._binds = binds
        self._allowed = set(drones) if drones is not None else set(range(1, 255))
        self._state_dir = Path(state_dir) if state_dir is not None else None
        self._channels: dict[int, SecureChannel] = {}
        self._addrs: dict[int, list[tuple | None]] = {}
        self._protocols: list[_Protocol] = []
        self.codec = MavCodec(GCS_SYSTEM_ID)
        self.receiver = Receiver(self._channel, clock, len(binds), on_message)
        self.sent = [0] * len(binds)

    def __repr__(self) -> str:
        return f"GroundEndpoint(links={len(self._binds)}, drones={len(self._allowed)}, <keys hidden>)"

    def _channel(self, sender: int) -> SecureChannel | None:
        if sender not in self._allowed:
            return None
        ch = self._channels.get(sender)
        if ch is None:
            keys = self._master.derive(sender)
            epoch = self._state_dir / f"ground_to_{sender:03d}.epoch" if self._state_dir else None
            ch = SecureChannel(GROUND_ID, keys.key_id, keys.down, keys.up, SendCounter(epoch))
            self._channels[sender] = ch
        return ch

    async def start(self) -> list[tuple[str, int]]:
        """Open the sockets; returns the bound (host, port) per link."""
        out = []
        for i, bind in enumerate(self._binds):
            proto = _Protocol(lambda data, addr, i=i: self._received(data, addr, i))
            out.append(await proto.open(*bind))
            _large_receive_buffer(proto.transport)
            self._protocols.append(proto)
        return out

    def _received(self, data: bytes, addr, link: int) -> None:
        d = self.receiver.handle(data, link)
        if d.status != "rejected":  # authenticated: the drone is reachable at this address on this link
            self._addrs.setdefault(d.sender, [None] * len(self._binds))[link] = addr

    def send(self, drone: int, messages: list) -> int:
        """Seal `messages` for one drone and send them on every link it was heard on.

        Returns:
            Number of datagrams sent (0 when the drone was never heard).
        """
        ch = self._channel(drone)
        addrs = self._addrs.get(drone)
        if ch is None or not addrs:
            return 0
        datagram = ch.seal(b"".join(self.codec.pack(m) for m in messages))
        n = 0
        for i, addr in enumerate(addrs):
            if addr is not None and self._protocols[i].transport is not None:
                self._protocols[i].transport.sendto(datagram, addr)
                self.sent[i] += 1
                n += 1
        return n

    def broadcast(self, messages: list, drones: Iterable[int] | None = None) -> dict[int, int]:
        """Send to each drone under its own key; returns datagrams sent per drone."""
        targets = drones if drones is not None else list(self._addrs)
        return {d: self.send(d, messages) for d in targets}

    @property
    def heard(self) -> dict[int, float]:
        """Drone id -> clock time last heard."""
        return dict(self.receiver.last_heard_from)

    def close(self) -> None:
        """Close every socket."""
        for p in self._protocols:
            if p.transport is not None:
                p.transport.close()


class DroneEndpoint:
    """One drone's side: one socket per link, each sending to the ground on that link.

    Args:
        keys: this drone's keys.
        clock: the clock.
        ground: the ground station's (host, port) per link.
        state_dir: where the send-counter epoch is kept (default: in memory).
        on_message: called for every accepted message.
        bind_host: local address to bind (loopback by default).
    """

    def __init__(self, keys: DroneKeys, clock: Clock, ground: list[tuple[str, int]],
                 state_dir: str | Path | None = None, on_message: MessageHandler | None = None,
                 bind_host: str = "127.0.0.1"):
        self.keys = keys
        self.clock = clock
        self._ground = list(ground)
        epoch = Path(state_dir) / f"drone_{keys.drone:03d}.epoch" if state_dir is not None else None
        self._channel = SecureChannel(keys.drone, keys.key_id, keys.up, keys.down, SendCounter(epoch))
        self.codec = MavCodec(keys.drone)
        self.receiver = Receiver(lambda s: self._channel if s == GROUND_ID else None, clock, len(ground), on_message)
        self._protocols: list[_Protocol] = []
        self._bind_host = bind_host
        self.sent = [0] * len(ground)
        self.enabled = [True] * len(ground)
        """Per link: False simulates a pulled radio (nothing sent or received on it)."""

    def __repr__(self) -> str:
        return f"DroneEndpoint(drone={self.keys.drone}, links={len(self._ground)}, <keys hidden>)"

    async def start(self) -> None:
        """Open one socket per link."""
        for i in range(len(self._ground)):
            proto = _Protocol(lambda data, addr, i=i: self.enabled[i] and self.receiver.handle(data, i))
            await proto.open(self._bind_host, 0)
            self._protocols.append(proto)

    def send(self, messages: list) -> int:
        """Seal `messages` once and send the datagram on every enabled link; returns the count sent."""
        datagram = self._channel.seal(b"".join(self.codec.pack(m) for m in messages))
        n = 0
        for i, proto in enumerate(self._protocols):
            if self.enabled[i] and proto.transport is not None:
                proto.transport.sendto(datagram, self._ground[i])
                self.sent[i] += 1
                n += 1
        return n

    def close(self) -> None:
        """Close every socket."""
        for p in self._protocols:
            if p.transport is not None:
                p.transport.close()
