"""onboard: the emulated autopilot of every drone (paper sections 2, 3, 6, 7; NMPC paper section 5).

Owns the quadrotor model with its motor lag and RK4 integration (`dynamics`),
low-altitude Dryden turbulence (`turbulence`), the battery (`battery`), sensor,
airframe and vehicle parameters with their sources (`params`), the sensors'
readings with their error sources (`sensors`), fault detection from the drone's
own data (`detection`), the 9-state Kalman filter with its innovation gate
(`ekf`), the NDI + RPT cascade (`rpt`), the geofence (`geofence`), pre-flight
checks (`preflight`), injectable hardware and world faults (`faults`), the flight log
(`flightlog`), the compiled show as a fleet reference (`reference`), the
fleet of autopilots with its mission state machine and safety matrix
(`vehicle`), batch runs (`batch`), Monte Carlo robustness runs
(`montecarlo`), the live drone process (`live`: one drone on the link, its
status with the estimated velocity, TIMESYNC answers, NS_PLAN predictions,
the audit of every command it obeys), the NMPC paper's distributed NMPC, its
study and the fleet's online avoidance (`nmpc`), and the `emulate`,
`montecarlo` and `study nmpc` commands. It reads shows through
`choreography.showfile` and talks through `link`; it never imports the
compiler.
"""

from .batch import run_batch as run_batch
from .faults import Fault as Fault
from .faults import parse_fault as parse_fault
from .vehicle import MODES as MODES
from .vehicle import Fleet as Fleet
from .vehicle import FleetConfig as FleetConfig
