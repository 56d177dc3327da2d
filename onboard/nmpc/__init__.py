"""nmpc: the prioritised distributed NMPC with collision avoidance of the NMPC paper (sections 3-5).

Owns the prediction model and the parameters chosen where the paper is silent
(`model`), one UAV's NMPC on CasADi/IPOPT with the classical tracking and the
paper's three avoidance strategies (`controller`), passing priorities and the
one-step-late exchange of predicted trajectories (`exchange`), the paper's
scenarios (`scenarios`), the reproduced study and its runner (`study`, the
`nightshow study nmpc` command) with its HTML report and `study.json`
(`report`), and the avoidance the show's fleet flies with `--avoid nmpc`
(`fleet`: who gives way, their plans as the cascade's reference, the
broadcasts). Only `onboard.vehicle` (the hook) and `onboard.live` (the link)
import `fleet`; nothing here imports the compiler.
"""

from .controller import AVOIDING as AVOIDING
from .controller import STRATEGIES as STRATEGIES
from .controller import Nmpc as Nmpc
from .controller import Plan as Plan
from .model import NmpcParams as NmpcParams
