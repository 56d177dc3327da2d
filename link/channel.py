"""One session's secure channel: its two keys, its send counter and its replay window.

Every datagram starts with the same 4-byte prefix (all integers big-endian):

    offset 0   version   u8   = 2
    offset 1   type      u8   1 init, 2 response, 3 cookie, 4 hint (the handshake, `handshake`), 5 data
    offset 2   key id    u8   the fleet key's id
    offset 3   sender    u8   MAVLink system id (0 = the ground station)

A data datagram then carries

    offset 4   receiver  u32  the receiver's index of the session (it picked it in the handshake)
    offset 8   counter   u64  1, 2, 3, ... per session and direction
    offset 16  AES-128-GCM ciphertext of zero or more MAVLink 2 frames || 16-byte tag

with the 16-byte header as associated data and the nonce = the session's
4-byte salt || counter (`_aead`). Session keys are fresh for every session
(both sides' randomness, `handshake`), so a counter that starts at 1 again
in the next session never repeats a nonce under any key, whatever happened
to files on disk.

Replay protection is a sliding window (RFC 4303 section 3.4.3) of the last
`WINDOW` counters, kept per link, updated only after the tag verifies, so a
forged datagram cannot move it (pymavlink 2.4.50's signing check updates
its timestamp state before verifying, so one forged frame can lock a drone
out). A jump of any size costs O(WINDOW): the bitmap is cleared, not shifted
by the jump. A copy of an accepted datagram arriving on another link is a
duplicate only once its own tag has verified.
"""

from __future__ import annotations

import math
import struct

from ._aead import TAG_BYTES, Aead
from .errors import FrameError, ReplayError
from .keys import DirectionKey

VERSION = 2
TYPE_INIT = 1
TYPE_RESPONSE = 2
TYPE_COOKIE = 3
TYPE_HINT = 4
TYPE_DATA = 5
PREFIX = struct.Struct(">BBBB")
PREFIX_BYTES = PREFIX.size
DATA_HEADER = struct.Struct(">BBBBIQ")
DATA_HEADER_BYTES = DATA_HEADER.size
MAX_DATAGRAM = 1400
"""Largest datagram accepted or sent, bytes (fits an Ethernet MTU with IP/UDP headers)."""
WINDOW = 1024
"""Counters below the highest one seen that the replay window remembers."""
GROUND_ID = 0
MAX_COUNTER = (1 << 64) - 1
_MAX_FRAMES = MAX_DATAGRAM - DATA_HEADER_BYTES - TAG_BYTES

FRESH, DUPLICATE = 0, 1
"""What `ReplayWindow.classify` says of a counter not yet seen on a link: never seen, or seen on another link."""


class SendCounter:
    """A session's send counter: 1, 2, 3, ...; never repeats, refuses to wrap."""

    __slots__ = ("value",)

    def __init__(self) -> None:
        self.value = 0
        """The last counter handed out (0: none yet)."""

    def next(self) -> int:
        """The next counter value.

        Raises:
            OverflowError: all 2**64 - 1 counters of the session are used (a new session is needed).
        """
        if self.value >= MAX_COUNTER:
            raise OverflowError("session counter exhausted: a new session is needed")
        self.value += 1
        return self.value


class ReplayWindow:
    """Counters one receiver accepted in one session, per link.

    One integer holds every link's bits, interleaved: bit `n_links * k + l`
    says counter `highest - k` was accepted on link l, for k below `WINDOW`.
    So a new counter costs one shift whatever the number of links, and the
    window stays `WINDOW * n_links` bits whatever the jumps: a counter
    `WINDOW` or more beyond the highest clears it instead of shifting.

    Args:
        n_links: links the datagrams may arrive on.
    """

    __slots__ = ("highest", "bits", "_n", "_mask", "_any")

    def __init__(self, n_links: int):
        self.highest = 0
        self.bits = 0
        self._n = n_links
        self._mask = (1 << (WINDOW * n_links)) - 1
        self._any = (1 << n_links) - 1

    def classify(self, counter: int, link: int) -> int:
        """FRESH, DUPLICATE (accepted on another link only), or raise; changes nothing.

        Args:
            counter: the datagram's counter.
            link: the link it arrived on.

        Raises:
            ReplayError: already accepted on this link, too old for the window, or 0.
        """
        if counter > self.highest:
            return FRESH
        age = self.highest - counter
        if age >= WINDOW or counter <= 0:
            raise ReplayError(f"counter {counter} is too old for the window (highest {self.highest})")
        here = self.bits >> (age * self._n)
        if (here >> link) & 1:
            raise ReplayError(f"counter {counter} already seen on link {link}")
        return DUPLICATE if here & self._any else FRESH

    def commit(self, counter: int, link: int) -> None:
        """Record `counter` as accepted on `link` (call only after its tag verified)."""
        shift = counter - self.highest
        if shift > 0:
            self.bits = 0 if shift >= WINDOW else (self.bits << (shift * self._n)) & self._mask
            self.highest = counter
            self.bits |= 1 << link
        else:
            self.bits |= 1 << (-shift * self._n + link)


class SecureChannel:
    """One session with one peer: seal outgoing and open incoming data datagrams.

    Args:
        sender_id: our MAVLink system id in headers we send (0 for the ground).
        peer: the peer's system id.
        key_id: the fleet key id in headers.
        local_index: our index of this session (the peer writes it in datagrams to us).
        peer_index: the peer's index (we write it in datagrams to the peer).
        send_key: this session's key for what we send.
        recv_key: this session's key for what we receive.
        session_id: a short public name of the session (for logs and the audit).
        n_links: links datagrams may arrive on.
        created_at: clock time the session was made, s.
    """

    __slots__ = ("sender_id", "peer", "local_index", "peer_index", "session_id", "_send", "_recv",
                 "counter", "window", "link_highest", "created_at", "peer_run", "last_rx", "addrs", "pending",
                 "expires", "_header")

    def __init__(self, sender_id: int, peer: int, key_id: int, local_index: int, peer_index: int,
                 send_key: DirectionKey, recv_key: DirectionKey, session_id: str, n_links: int, created_at: float):
        self.sender_id = sender_id
        self.peer = peer
        self.local_index = local_index
        self.peer_index = peer_index
        self.session_id = session_id
        self._send = Aead(send_key.key, send_key.salt)
        self._recv = Aead(recv_key.key, recv_key.salt)
        self.counter = SendCounter()
        self.window = ReplayWindow(n_links)
        self.link_highest = [0] * n_links
        """Per link, the highest counter authenticated on it (for loss counting)."""
        self.created_at = created_at
        self.peer_run = ""
        """The ground process's run id (hex) on a drone's sessions; sessions with one process share it."""
        self.last_rx: float | None = None
        """Clock time of the last datagram authenticated under this session."""
        self.addrs: list = [None] * n_links
        """Per link, where the last datagram authenticated under this session came from (None: not yet)."""
        self.pending = False
        """True while the ground waits for the drone's first datagram under it (then it takes over)."""
        self.expires = math.inf
        """Clock time after which it is no longer accepted (set when a newer session replaces it)."""
        self._header = PREFIX.pack(VERSION, TYPE_DATA, key_id, sender_id) + struct.pack(">I", peer_index)

    def __repr__(self) -> str:
        return (f"SecureChannel(sender={self.sender_id}, peer={self.peer}, session={self.session_id}, "
                "<keys hidden>)")

    def seal(self, frames: bytes) -> bytes:
        """One data datagram carrying `frames` (zero or more MAVLink 2 frames).

        Raises:
            FrameError: the datagram would exceed MAX_DATAGRAM.
            OverflowError: the session's counters are used up.
        """
        if len(frames) > _MAX_FRAMES:
            raise FrameError(f"datagram of {len(frames) + DATA_HEADER_BYTES + TAG_BYTES} bytes exceeds "
                             f"{MAX_DATAGRAM}", MAX_DATAGRAM)
        cb = self.counter.next().to_bytes(8, "big")
        header = self._header + cb
        return header + self._send.seal_raw(cb, frames, header)

    def open(self, datagram: bytes, link: int = 0) -> tuple[int, int, bytes]:
        """Check freshness, verify, decrypt; the window moves only when the tag verified.

        Args:
            datagram: a data datagram addressed to this session (its header already read).
            link: the link it arrived on.

        Returns:
            (FRESH or DUPLICATE, counter, plaintext frames).

        Raises:
            ReplayError: already accepted on this link, or too old.
            AuthenticationError: tampered, forged, or under other keys.
        """
        cb = datagram[8:16]
        counter = int.from_bytes(cb, "big")
        window = self.window
        status = FRESH if counter > window.highest else window.classify(counter, link)
        plain = self._recv.open_raw(cb, datagram[DATA_HEADER_BYTES:], datagram[:DATA_HEADER_BYTES])
        window.commit(counter, link)
        return status, counter, plain

    def note_link(self, counter: int, link: int) -> int:
        """Record an authenticated `counter` on `link`; returns how many counters this link skipped before it."""
        prev = self.link_highest[link]
        if counter <= prev:
            return 0
        self.link_highest[link] = counter
        return counter - prev - 1
