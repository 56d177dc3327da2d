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
"""

from .channel import SecureChannel as SecureChannel
from .channel import SendCounter as SendCounter
from .clock import Clock as Clock
from .clock import ManualClock as ManualClock
from .clock import ScaledClock as ScaledClock
from .clock import SystemClock as SystemClock
from .errors import AuthenticationError as AuthenticationError
from .errors import FrameError as FrameError
from .errors import KeyFileError as KeyFileError
from .errors import LinkError as LinkError
from .errors import ReplayError as ReplayError
from .handshake import DroneSessions as DroneSessions
from .handshake import GroundSessions as GroundSessions
from .keys import DroneKeys as DroneKeys
from .keys import MasterKey as MasterKey
from .keys import load_drone as load_drone
from .keys import load_master as load_master
from .keys import lock_key as lock_key
from .mavlink import MavCodec as MavCodec
from .udp import DroneEndpoint as DroneEndpoint
from .udp import GroundEndpoint as GroundEndpoint
from .udp import LinkStats as LinkStats
from .udp import Receiver as Receiver
