"""An append-only flight log per drone that loses at most the last second when the process is killed.

One JSON object per line, written through immediately (the OS has it even if
the process dies); `os.fsync` at most once per second of the given clock
bounds what a power cut can take. The log is private: its directory is
0700 and the file 0600, both ours (`link.files`), since it holds the
drone's command audit.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable

from link.files import open_private_append, private_dir


class FlightLog:
    """Append records to `path`.

    Args:
        path: the log file (appended to; created 0600 if missing, in a 0700 directory).
        clock: monotonic seconds, for the sync cadence.
        sync_every_s: longest time between fsyncs.
    """

    def __init__(self, path: str | Path, clock: Callable[[], float], sync_every_s: float = 1.0):
        self.path = Path(path)
        private_dir(self.path.parent)
        self._fh = open_private_append(self.path)
        self._clock = clock
        self._every = sync_every_s
        self._last_sync = clock()

    def write(self, record: dict) -> None:
        """Append one record (a JSON-serialisable dict)."""
        self._fh.write(json.dumps(record, separators=(",", ":")) + "\n")
        now = self._clock()
        if now - self._last_sync >= self._every:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._last_sync = now

    def close(self) -> None:
        """Flush, sync and close."""
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()
