"""onboard: the emulated autopilot of every drone (paper sections 2, 3, 6, 7; NMPC paper section 5).

Owns the quadrotor model with its motor lag and RK4 integration (`dynamics`,
with the fleet's integrator that keeps its work arrays),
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
`montecarlo` and `study nmpc` commands; `_masks` holds the cheap mask tests
its per-step code uses. It reads shows through
`choreography.showfile` and talks through `link`; it never imports the
compiler.

Public names load lazily, on first use, so that importing one module of
the package (`nightshow --help` imports the command modules) does not
import all of them.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "run_batch": "batch",
    "Fault": "faults",
    "parse_fault": "faults",
    "MODES": "vehicle",
    "Fleet": "vehicle",
    "FleetConfig": "vehicle",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
