"""The secure channel: one peer's keys, the send counter and the replay window.

Datagram layout (all integers big-endian):

    offset 0   version   u8   = 1
    offset 1   key id    u8
    offset 2   sender    u8   MAVLink system id (0 = the ground station)
    offset 3   counter   u64  = epoch << 32 | sequence
    offset 11  AES-128-GCM(ciphertext of one or more MAVLink 2 frames) || 16-byte tag

The 11-byte header is the associated data. Counters never repeat under a key:
the epoch is read from a file, incremented and written (fsync) before the
first datagram of a run, and bumped again if the 32-bit sequence wraps.

Replay protection is a sliding window (RFC 4303 section 3.4.3 style) of the
last `WINDOW` counters per sender, updated only after the tag verifies, so a
forged datagram cannot move it (pymavlink 2.4.50's signing check updates its
timestamp state before verifying, so one forged frame can lock a drone out).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

from ._aead import TAG_BYTES, Aead
from .errors import AuthenticationError, FrameError, ReplayError
from .keys import DirectionKey

VERSION = 1
HEADER = struct.Struct(">BBBQ")
HEADER_BYTES = HEADER.size
MAX_DATAGRAM = 1400
"""Largest datagram accepted or sent, bytes (fits an Ethernet MTU with IP/UDP headers)."""
WINDOW = 1024
GROUND_ID = 0


@dataclass(frozen=True)
class Header:
    """The clear header of a datagram."""

    version: int
    key_id: int
    sender: int
    counter: int


def parse_header(datagram: bytes) -> Header:
    """Read the clear header.

    Raises:
        FrameError: too short, too long, or an unknown version.
    """
    if len(datagram) > MAX_DATAGRAM:
        raise FrameError(f"datagram of {len(datagram)} bytes exceeds {MAX_DATAGRAM}", MAX_DATAGRAM)
    if len(datagram) < HEADER_BYTES + TAG_BYTES:
        raise FrameError(f"datagram of {len(datagram)} bytes is truncated", len(datagram))
    version, key_id, sender, counter = HEADER.unpack_from(datagram)
    if version != VERSION:
        raise FrameError(f"unknown datagram version {version}", 0)
    return Header(version, key_id, sender, counter)


class SendCounter:
    """Datagram counters that never repeat, across restarts.

    Args:
        epoch_file: where the last epoch is kept; None keeps it in memory
            (tests, and a process whose key is used once).
    """

    def __init__(self, epoch_file: str | Path | None = None):
        self._file = Path(epoch_file) if epoch_file is not None else None
        self._epoch = self._load() if self._file else 0
        self._seq = 0
        self._bump()

    def _load(self) -> int:
        try:
            return int(self._file.read_text().strip() or 0)
        except FileNotFoundError:
            return 0
        except ValueError:
            raise FrameError(f"{self._file}: corrupt counter epoch file", 0) from None

    def _bump(self) -> None:
        self._epoch += 1
        if self._epoch >= 1 << 32:
            raise OverflowError("counter epochs exhausted: provision a new key")
        if self._file is not None:
            self._file.parent.mkdir(parents=True, exist_ok=True)
            tmp = self._file.with_suffix(".tmp")
            with open(tmp, "w") as fh:
                fh.write(f"{self._epoch}\n")
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self._file)
        self._seq = 0

    @property
    def epoch(self) -> int:
        """The current epoch."""
        return self._epoch

    def next(self) -> int:
        """The next counter value."""
        if self._seq >= (1 << 32) - 1:
            self._bump()
        self._seq += 1
        return (self._epoch << 32) | self._seq


class ReplayWindow:
    """Counters seen from one sender: the highest, and a bitmap of the `WINDOW` below it."""

    __slots__ = ("highest", "_bits")

    def __init__(self) -> None:
        self.highest = 0
        self._bits = 0

    def is_fresh(self, counter: int) -> bool:
        """True when `counter` was not seen and is not too old. Does not change the window."""
        if counter > self.highest:
            return True
        age = self.highest - counter
        return age < WINDOW and counter > 0 and not (self._bits >> age) & 1

    def commit(self, counter: int) -> None:
        """Record `counter` as seen (call only after the tag verified)."""
        if counter > self.highest:
            shift = counter - self.highest
            self._bits = ((self._bits << shift) | 1) & ((1 << WINDOW) - 1)
            self.highest = counter
        else:
            self._bits |= 1 << (self.highest - counter)


class SecureChannel:
    """Seal outgoing and open incoming datagrams for one peer.

    Args:
        sender_id: our MAVLink system id in headers we send (0 for the ground).
        key_id: key identifier in headers.
        send_key: the direction we send in.
        recv_key: the direction we receive in.
        counter: our send counter.
    """

    def __init__(self, sender_id: int, key_id: int, send_key: DirectionKey, recv_key: DirectionKey,
                 counter: SendCounter):
        self.sender_id = sender_id
        self.key_id = key_id
        self._send = Aead(send_key.key, send_key.salt)
        self._recv = Aead(recv_key.key, recv_key.salt)
        self._counter = counter
        self.window = ReplayWindow()

    def __repr__(self) -> str:
        return f"SecureChannel(sender={self.sender_id}, key_id={self.key_id}, <keys hidden>)"

    def seal(self, frames: bytes) -> bytes:
        """One datagram carrying `frames` (one or more MAVLink 2 frames)."""
        counter = self._counter.next()
        header = HEADER.pack(VERSION, self.key_id, self.sender_id, counter)
        datagram = header + self._send.seal(counter, frames, header)
        if len(datagram) > MAX_DATAGRAM:
            raise FrameError(f"datagram of {len(datagram)} bytes exceeds {MAX_DATAGRAM}", MAX_DATAGRAM)
        return datagram

    def open(self, datagram: bytes, header: Header | None = None) -> tuple[int, bytes]:
        """Verify, check freshness, decrypt; the window moves only on success.

        Args:
            datagram: the bytes received.
            header: the already parsed header, if any.

        Returns:
            (counter, plaintext frames).

        Raises:
            FrameError: malformed.
            AuthenticationError: wrong key or tampered.
            ReplayError: counter already seen or too old.
        """
        h = header or parse_header(datagram)
        if h.key_id != self.key_id:
            raise AuthenticationError()
        if not self.window.is_fresh(h.counter):
            raise ReplayError(f"counter {h.counter} already seen or too old")
        plain = self._recv.open(h.counter, datagram[HEADER_BYTES:], datagram[:HEADER_BYTES])
        self.window.commit(h.counter)
        return h.counter, plain
