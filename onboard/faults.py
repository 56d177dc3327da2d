"""Faults injectable by name and show time: `--fault DRONE:NAME@T` (T in s of show time).

Names: gps_loss, rtk_loss, imu1_fail, imu_both_fail, imu_stuck, battery_low,
battery_critical, link_loss, rc_loss, highlevel_crash, gust, thrust_loss,
clock_offset. Three take a value after `=`: `gust=[vx,vy,vz]` (m/s of extra
wind for 5 s), `thrust_loss=ALPHA` (thrust efficiency from then on, default
0.7), `clock_offset=MS` (added to the drone's UTC, default 50).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

from .errors import FaultSpecError

FAULT_NAMES = ("gps_loss", "rtk_loss", "imu1_fail", "imu_both_fail", "imu_stuck", "battery_low",
               "battery_critical", "link_loss", "rc_loss", "highlevel_crash", "gust", "thrust_loss",
               "clock_offset")


@dataclass(frozen=True)
class Fault:
    """One injected fault."""

    drone: int
    """Drone number, from 1."""
    name: str
    t_s: float
    """Show time it strikes, s."""
    value: tuple[float, ...] = ()
    """Parameter: the gust vector, the thrust efficiency or the clock offset in ms."""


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
    defaults = {"gust": (3.0, 0.0, 0.0), "thrust_loss": (0.7,), "clock_offset": (50.0,)}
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
        if name == "gust" and len(vals) != 3:
            raise FaultSpecError(f"--fault {text!r}: gust takes a vector [vx,vy,vz] in m/s")
        if name == "thrust_loss" and not 0.0 < vals[0] <= 1.0:
            raise FaultSpecError(f"--fault {text!r}: thrust_loss takes an efficiency in (0, 1]")
    return Fault(drone, name, t_s, vals)
