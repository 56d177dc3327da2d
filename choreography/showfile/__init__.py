"""The compiled show file (`.nshow`): its typed model (the show, its contingency plan and which link network
each drone is on, `networks`), reader and writer.

This subpackage imports only numpy, scipy and the standard library, so the
emulator and the ground station can read shows without the compiler.
"""

from .archive import decode_show as decode_show
from .archive import deterministic_zip as deterministic_zip
from .archive import encode_show as encode_show
from .archive import read_show as read_show
from .archive import write_atomic as write_atomic
from .archive import write_show as write_show
from .model import FORMAT_VERSION as FORMAT_VERSION
from .model import POLY_ORDER as POLY_ORDER
from .model import Cue as Cue
from .model import Encounter as Encounter
from .model import Environment as Environment
from .model import FormationTiming as FormationTiming
from .model import Geofence as Geofence
from .model import LightTrack as LightTrack
from .model import Limits as Limits
from .model import Music as Music
from .model import Origin as Origin
from .model import Segments as Segments
from .model import Show as Show
from .model import Trajectory as Trajectory
from .model import shared_breaks as shared_breaks
from .model import Validation as Validation
from .networks import MAX_SYSTEM_IDS as MAX_SYSTEM_IDS
from .networks import Address as Address
from .networks import Networks as Networks
from .networks import address as address
from .networks import default_networks as default_networks
from .plan import ROUTE_KINDS as ROUTE_KINDS
from .plan import ContingencyPlan as ContingencyPlan
from .plan import DescentRisk as DescentRisk
from .plan import PlanWindow as PlanWindow
from .plan import RouteDeparture as RouteDeparture
from .plan import departure_trajectory as departure_trajectory
from .plan import RouteLeg as RouteLeg
from .plan import RouteShape as RouteShape
from .plan import ScenarioResult as ScenarioResult
from .plan import route_trajectory as route_trajectory
from .plan import shape_pieces as shape_pieces
