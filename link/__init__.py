"""link: the fleet data link, used by both `onboard` and `gcs`.

Owns the MAVLink dialect (`nightshow.xml`, generated into `_dialect` by
`make dialect`), MAVLink 2 framing and interop signing (`mavlink`),
AES-128-GCM datagrams with a persisted nonce counter and a replay window
(`channel`, `_aead`), key files (`keys`), the asyncio UDP endpoints over one
or two redundant links (`udp`), plain-MAVLink interop telemetry (`interop`),
the clock abstraction (`clock`) and, for rehearsals, a relay that plays
the air between the two sides with link faults and a forger (`air`). It
does not own what the messages mean to either side. Imports nothing from the rest of the project.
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
from .keys import DroneKeys as DroneKeys
from .keys import MasterKey as MasterKey
from .keys import load_drone as load_drone
from .keys import load_master as load_master
from .mavlink import MavCodec as MavCodec
from .udp import DroneEndpoint as DroneEndpoint
from .udp import GroundEndpoint as GroundEndpoint
from .udp import LinkStats as LinkStats
from .udp import Receiver as Receiver
