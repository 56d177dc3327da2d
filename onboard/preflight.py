"""Pre-flight checks (paper 7.2.1) over the samples collected on the ground.

1. System horizon: the mean of 60 accelerometer samples must show a level
   vehicle (tilt below `max_tilt_deg`).
2. Accelerometer variance per axis below `max_accel_var`.
3. Magnetometer variance per axis below `max_mag_var`.
4. GPS: only once locked, EPH and EPV below their limits.
5. IMU stuck: any axis with its last 5 readings exactly equal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

HORIZON_SAMPLES = 60
STUCK_SAMPLES = 5


@dataclass(frozen=True)
class PreflightLimits:
    """Thresholds of the checks."""

    max_tilt_deg: float = 5.0
    max_accel_var: float = 0.05
    max_mag_var: float = 0.01
    max_eph_m: float = 0.1
    max_epv_m: float = 0.2


def preflight_check(accel: np.ndarray, mag: np.ndarray, gps_locked: bool, eph_m: float, epv_m: float,
                    limits: PreflightLimits = PreflightLimits()) -> tuple[bool, str]:
    """Run the checks.

    Args:
        accel: (M, 3) recent accelerometer samples, m/s^2, M >= 60.
        mag: (M, 3) recent magnetometer samples (unit field).
        gps_locked: whether the receiver has a fix.
        eph_m: horizontal position error estimate, m.
        epv_m: vertical position error estimate, m.
        limits: thresholds.

    Returns:
        (passed, reason): reason names the first failed check, or "ok".
    """
    if len(accel) < HORIZON_SAMPLES:
        return False, f"horizon: {len(accel)} of {HORIZON_SAMPLES} samples collected"
    recent = accel[-HORIZON_SAMPLES:]
    if np.any(np.all(accel[-STUCK_SAMPLES:] == accel[-1], axis=0)):
        return False, "imu stuck: identical readings over 5 samples"
    mean = recent.mean(axis=0)
    tilt = math.degrees(math.atan2(math.hypot(mean[0], mean[1]), mean[2]))
    if tilt > limits.max_tilt_deg:
        return False, f"horizon: mean tilt {tilt:.1f} deg exceeds {limits.max_tilt_deg:g} deg"
    var = recent.var(axis=0)
    if var.max() > limits.max_accel_var:
        return False, f"accelerometer: variance {var.max():.3f} exceeds {limits.max_accel_var:g}"
    mvar = mag[-HORIZON_SAMPLES:].var(axis=0)
    if mvar.max() > limits.max_mag_var:
        return False, f"magnetometer: variance {mvar.max():.4f} exceeds {limits.max_mag_var:g}"
    if not gps_locked:
        return False, "gps: no lock yet"
    if eph_m > limits.max_eph_m or epv_m > limits.max_epv_m:
        return False, f"gps: EPH {eph_m:.2f} m / EPV {epv_m:.2f} m exceed {limits.max_eph_m:g} / {limits.max_epv_m:g} m"
    return True, "ok"
