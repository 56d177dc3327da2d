"""The one clock abstraction: monotonic seconds, plus UTC with an offset and a rate.

Everything that times out, schedules or stamps takes a `Clock`; only entry
points build a `SystemClock`. `ManualClock` drives tests and batch runs;
`ScaledClock` runs a shared simulated UTC K times faster than real time.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """A source of time."""

    def now(self) -> float:
        """Monotonic seconds."""

    def utc(self) -> float:
        """UTC seconds since the Unix epoch, as this clock believes it."""


class SystemClock:
    """The machine's clocks, optionally with a fixed UTC offset error (s)."""

    def __init__(self, utc_offset_s: float = 0.0):
        self.utc_offset_s = utc_offset_s

    def now(self) -> float:
        """Monotonic seconds."""
        return time.monotonic()

    def utc(self) -> float:
        """UTC seconds, plus the offset error."""
        return time.time() + self.utc_offset_s


class ManualClock:
    """A clock that moves only when told to.

    Args:
        start: initial monotonic time, s.
        utc_start: UTC at that instant, s since the epoch.
    """

    def __init__(self, start: float = 0.0, utc_start: float = 1_800_000_000.0):
        self._t = start
        self._utc0 = utc_start - start

    def now(self) -> float:
        """Monotonic seconds."""
        return self._t

    def utc(self) -> float:
        """UTC seconds."""
        return self._utc0 + self._t

    def advance(self, dt: float) -> None:
        """Move time forward by `dt` seconds (>= 0)."""
        if dt < 0:
            raise ValueError(f"time cannot go backwards (dt = {dt})")
        self._t += dt


def paired_reading(tries: int = 8) -> tuple[float, float]:
    """(monotonic s, wall s) read at one instant, as nearly as the machine allows.

    Reading the two clocks one after the other lets a loaded machine preempt the process in between: the
    pair is then off by the preemption (tens of ms under load), and a `ScaledClock` built on it runs that
    far (times its speed) from every other process's. The pair kept is the one whose bracketing monotonic
    reads are closest together.
    """
    best = (float("inf"), 0.0, 0.0)
    for _ in range(tries):
        m0 = time.monotonic()
        w = time.time()
        m1 = time.monotonic()
        if m1 - m0 < best[0]:
            best = (m1 - m0, (m0 + m1) / 2, w)
    return best[1], best[2]


class ScaledClock:
    """Simulated UTC running `speed` times faster than the wall clock, from a shared anchor.

    Every process given the same (anchor_wall_s, anchor_utc_s, speed) agrees on
    the simulated time; `utc_offset_s` adds a per-process clock error.

    Args:
        speed: simulated seconds per wall second (> 0).
        anchor_wall_s: wall `time.time()` at which simulated UTC equals `anchor_utc_s`.
        anchor_utc_s: simulated UTC at the anchor.
        utc_offset_s: this process's clock error, simulated seconds.
    """

    def __init__(self, speed: float, anchor_wall_s: float, anchor_utc_s: float, utc_offset_s: float = 0.0):
        if speed <= 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.speed = speed
        self.anchor_wall_s = anchor_wall_s
        self.anchor_utc_s = anchor_utc_s
        self.utc_offset_s = utc_offset_s
        self._mono0, self._wall0 = paired_reading()

    def now(self) -> float:
        """Simulated monotonic seconds."""
        return (time.monotonic() - self._mono0) * self.speed

    def utc(self) -> float:
        """Simulated UTC seconds (with this process's offset error)."""
        wall = self._wall0 + (time.monotonic() - self._mono0)
        return self.anchor_utc_s + (wall - self.anchor_wall_s) * self.speed + self.utc_offset_s
