"""Errors of the link package.

Authentication failures carry no detail (which check failed would help an
attacker); malformed input says where it broke.
"""

from __future__ import annotations


class LinkError(Exception):
    """Base of every link error."""


class AuthenticationError(LinkError):
    """A datagram failed authentication (wrong key, bad tag). No detail, on purpose."""

    def __init__(self) -> None:
        super().__init__("authentication failed")


class ReplayError(LinkError):
    """A datagram's counter was already seen or is too old for the replay window."""


class FrameError(LinkError, ValueError):
    """A datagram or MAVLink frame is malformed.

    Args:
        message: what is wrong.
        offset: byte offset at which it went wrong.
    """

    def __init__(self, message: str, offset: int):
        super().__init__(f"{message} (at byte {offset})")
        self.offset = offset


class KeyFileError(LinkError, ValueError):
    """A key file is missing, unreadable, malformed or readable by others. Never shows key bytes."""
