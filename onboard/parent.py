"""A drone process started by another (a rehearsal) exits when that process dies, even by SIGKILL.

Two mechanisms, because neither is enough alone:

- Linux `prctl(PR_SET_PDEATHSIG, SIGTERM)` (through ctypes): the kernel signals the child the moment
  its parent exits. It is tied to the parent *thread* that forked the child (a rehearsal starts its
  drones from its event-loop thread, which lives as long as the process) and does not exist elsewhere.
- A watch of the parent pid: `os.getppid()` changes when the parent dies and the child is re-parented
  (to init or a sub-reaper). It also covers a parent that died before the prctl call took effect.

SIGTERM is the drone's ordinary stop: it lands nothing (there is no ground station any more), closes its
sockets, releases its key lock and writes its report and flight log.
"""

from __future__ import annotations

import asyncio
import ctypes
import os
import signal
import sys

PR_SET_PDEATHSIG = 1
PR_GET_PDEATHSIG = 2
WATCH_S = 0.5
"""Wall time between two looks at the parent pid (the fallback's delay)."""


def _prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.prctl
    except (OSError, AttributeError):
        return None
    fn.restype = ctypes.c_int
    return fn


def set_parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send `sig` to this process when its parent exits.

    Returns:
        True if it was set (Linux), False where there is no such call.
    """
    fn = _prctl()
    if fn is None:
        return False
    return fn(PR_SET_PDEATHSIG, ctypes.c_ulong(int(sig)), ctypes.c_ulong(0), ctypes.c_ulong(0),
              ctypes.c_ulong(0)) == 0


def parent_death_signal() -> int:
    """The signal this process receives when its parent exits (0: none, or not Linux)."""
    fn = _prctl()
    if fn is None:
        return 0
    out = ctypes.c_int(0)
    if fn(PR_GET_PDEATHSIG, ctypes.byref(out), ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0)) != 0:
        return 0
    return out.value


def parent_gone(parent_pid: int) -> bool:
    """Whether `parent_pid` is no longer this process's parent (it died; we were re-parented)."""
    return os.getppid() != parent_pid


async def watch_parent(parent_pid: int, stop: asyncio.Event, every_s: float = WATCH_S) -> None:
    """Set `stop` as soon as `parent_pid` is no longer our parent; return when `stop` is set.

    Args:
        parent_pid: the process that started this one.
        stop: the drone's stop event.
        every_s: wall seconds between two looks.
    """
    while not stop.is_set():
        if parent_gone(parent_pid):
            stop.set()
            return
        try:
            await asyncio.wait_for(stop.wait(), every_s)
        except asyncio.TimeoutError:
            pass
