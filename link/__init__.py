"""link: the fleet data link, used by both `onboard` and `gcs`.

Owns the MAVLink dialect (`nightshow.xml`, generated into `_dialect` by
`make dialect`), MAVLink 2 framing and interop signing (`mavlink`), sessions
(`handshake`: every run of every endpoint shakes hands for fresh AES-128-GCM
keys, so restarts never reuse a nonce, never lock the other side out, and
nothing recorded earlier replays later), each session's datagrams with its
counter and replay window (`channel`, `_aead`), key files (`keys`) and the
hygiene of private files and locks (`files`), the asyncio UDP endpoints
over one or two redundant links (`udp`), the ground side of a fleet on
several networks of at most 254 drones each, one endpoint per network with
keys per (network, system id) (`networks`), plain-MAVLink interop telemetry
(`interop`), the clock abstraction (`clock`) and, for rehearsals, a relay
that plays the air between the two sides with link faults and a forger
(`air`). The protocol, message by message, is in docs/link-protocol.md. It
does not own what the messages mean to either side. Imports nothing from
the rest of the project.

Public names load lazily, on first use, so that importing one module of
the package (`nightshow --help` imports the command modules) does not
import all of them.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "SecureChannel": "channel",
    "SendCounter": "channel",
    "Clock": "clock",
    "ManualClock": "clock",
    "ScaledClock": "clock",
    "SystemClock": "clock",
    "AuthenticationError": "errors",
    "FrameError": "errors",
    "KeyFileError": "errors",
    "LinkError": "errors",
    "ReplayError": "errors",
    "DroneSessions": "handshake",
    "GroundSessions": "handshake",
    "DroneKeys": "keys",
    "MasterKey": "keys",
    "load_drone": "keys",
    "load_master": "keys",
    "lock_key": "keys",
    "MavCodec": "mavlink",
    "DroneEndpoint": "udp",
    "GroundEndpoint": "udp",
    "LinkStats": "udp",
    "Receiver": "udp",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
