"""nmpc: prioritised distributed NMPC with collision avoidance (the NMPC paper, sections 3-5).

Owns the prediction model (`model`), one UAV's NMPC with the paper's three
avoidance strategies on CasADi (`controller`).
"""

from .controller import AVOIDING as AVOIDING
from .controller import STRATEGIES as STRATEGIES
from .controller import Nmpc as Nmpc
from .controller import Plan as Plan
from .model import NmpcParams as NmpcParams
