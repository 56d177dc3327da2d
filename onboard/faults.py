"""Faults injectable by name and show time: `--fault DRONE:NAME@T` (T in s of show time).

Each fault changes the drone's hardware or its world, never a decision: the
autopilot finds out from its own data (`detection`), as a real one would.

| name | what breaks | what the drone sees |
|---|---|---|
| gps_loss | both receivers stop | no fix: RTK, then the backup, age out |
| rtk_loss | the base station's corrections stop | the RTK receiver falls back to a 3-D fix |
| rtk_jump=[dx,dy,dz] | a multipath error of that many metres that stays (default [3,0,0]) | fixes the filter's gate rejects |
| imu1_fail | the primary IMU goes silent (zeros) | zero variance over 5 readings |
| imu1_bias=B | the primary IMU reads B m/s^2 wrong on x (default 3) | disagreement with IMU 2 |
| imu_stuck | the primary IMU repeats its last reading | zero variance over 5 readings |
| imu_both_fail | both IMUs go silent | zero variance on both |
| battery_low, battery_critical | the pack drops to that charge | the measured voltage |
| link_loss | the drone's radios hear nothing from the ground | GCS silence |
| rc_loss | the RC receiver's frames stop | RC silence |
| highlevel_crash | the high-level autopilot stops | its heartbeat stops |
| hl_sensor_stuck | the high-level's navigation input freezes | zero variance of it |
| lowlevel_lockup | the low-level autopilot freezes, holding its outputs | its heartbeat stops |
| gust=[vx,vy,vz] | extra wind for 5 s (default [3,0,0]) | (the drone is pushed) |
| thrust_loss=ALPHA | thrust efficiency from then on (default 0.7) | (the drone sags) |
| clock_offset=MS | MS added to the drone's UTC (default 50) | (its clock is off) |
| attitude_upset=DEG | a blow (a propeller strike, a bird) rolls the airframe by DEG (default 60) at once; the attitude loop then recovers | its attitude estimate |
| stuck=S | the mission stalls: the drone stops where it is and holds S s (default 20), then flies on along its show | (it is off its plan) |
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

from .errors import FaultSpecError

FAULT_NAMES = ("gps_loss", "rtk_loss", "rtk_jump", "imu1_fail", "imu1_bias", "imu_both_fail", "imu_stuck",
               "battery_low", "battery_critical", "link_loss", "rc_loss", "highlevel_crash", "hl_sensor_stuck",
               "lowlevel_lockup", "gust", "thrust_loss", "clock_offset", "attitude_upset", "stuck")


@dataclass(frozen=True)
class Fault:
    """One injected fault."""

    drone: int
    """Drone number, from 1."""
    name: str
    t_s: float
    """Show time it strikes, s."""
    value: tuple[float, ...] = ()
    """Parameter: the gust vector, the thrust efficiency, the clock offset in ms or the upset in degrees."""


_SPEC = re.compile(r"^(\d+):([a-z0-9_]+)(?:=([^@]+))?@([-+0-9.eE]+)$")


def parse_fault(text: str) -> Fault:
    """Parse `DRONE:NAME[=VALUE]@T`.

    Raises:
        FaultSpecError: with what was wrong and the expected form.
    """
    m = _SPEC.match(text.strip())
    if not m:
        raise FaultSpecError(f"--fault {text!r}: expected DRONE:NAME@SECONDS, e.g. 3:gps_loss@120")
    drone, name, value, t = int(m.group(1)), m.group(2), m.group(3), m.group(4)
    if name not in FAULT_NAMES:
        raise FaultSpecError(f"--fault {text!r}: unknown fault {name!r}; known: {', '.join(FAULT_NAMES)}")
    try:
        t_s = float(t)
    except ValueError:
        raise FaultSpecError(f"--fault {text!r}: time {t!r} is not a number") from None
    defaults = {"gust": (3.0, 0.0, 0.0), "thrust_loss": (0.7,), "clock_offset": (50.0,), "rtk_jump": (3.0, 0.0, 0.0),
                "imu1_bias": (3.0,), "attitude_upset": (60.0,),
                "stuck": (20.0,)}
    if value is None:
        vals = defaults.get(name, ())
    elif name not in defaults:
        raise FaultSpecError(f"--fault {text!r}: {name} takes no value")
    else:
        try:
            parsed = json.loads(value)
            vals = tuple(float(x) for x in (parsed if isinstance(parsed, list) else [parsed]))
        except (ValueError, TypeError):
            raise FaultSpecError(f"--fault {text!r}: bad value {value!r}") from None
        if name in ("gust", "rtk_jump") and len(vals) != 3:
            raise FaultSpecError(f"--fault {text!r}: {name} takes a vector [x,y,z]")
        if name not in ("gust", "rtk_jump") and len(vals) != 1:
            raise FaultSpecError(f"--fault {text!r}: {name} takes one number")
        if name == "thrust_loss" and not 0.0 < vals[0] <= 1.0:
            raise FaultSpecError(f"--fault {text!r}: thrust_loss takes an efficiency in (0, 1]")
        if name == "stuck" and not 0.0 < vals[0] < 1e6:
            raise FaultSpecError(f"--fault {text!r}: stuck takes a duration in seconds > 0")
    return Fault(drone, name, t_s, vals)
