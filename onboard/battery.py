"""A 6S LiPo pack: state of charge, open-circuit voltage, sag under load.

Power drawn scales with thrust as P = P_hover (T / g)^1.5 (momentum theory:
induced power goes as thrust to the 3/2); current I solves
P = (V_oc - I R) I; the terminal voltage is V_oc - I R.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from .params import G, BatteryParams

# Per-cell open-circuit voltage against state of charge (a typical LiPo curve).
_SOC = np.array([0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9, 1.0])
_OCV = np.array([3.30, 3.50, 3.60, 3.70, 3.75, 3.82, 3.95, 4.10, 4.20])


def open_circuit_voltage(soc: np.ndarray, params: BatteryParams) -> np.ndarray:
    """Pack open-circuit voltage.

    Args:
        soc: (N,) state of charge in [0, 1].
        params: pack parameters (number of cells).

    Returns:
        (N,) volts.
    """
    return params.cells * np.interp(soc, _SOC, _OCV)


def step_battery(soc: np.ndarray, thrust: np.ndarray, dt: float, params: BatteryParams) -> tuple[np.ndarray, np.ndarray]:
    """Discharge over dt.

    Args:
        soc: (N,) state of charge, 0..1.
        thrust: (N,) thrust per unit mass, m/s^2 (0 with motors off).
        dt: s.
        params: pack parameters.

    Returns:
        (new soc (N,), loaded terminal voltage (N,) V).
    """
    if len(soc) == 1:                 # one drone (a live process): the same on floats
        return _step_one(float(soc[0]), float(thrust[0]), dt, params)
    v_oc = open_circuit_voltage(soc, params)
    power = params.hover_power_w * np.maximum(thrust / G, 0.0) ** 1.5
    disc = np.maximum(v_oc ** 2 - 4 * params.internal_ohm * power, 0.0)
    current = (v_oc - np.sqrt(disc)) / (2 * params.internal_ohm)
    soc = np.minimum(np.maximum(soc - current * dt / 3600.0 / params.capacity_ah, 0.0), 1.0)
    return soc, v_oc - current * params.internal_ohm


_SOC_L, _OCV_L = _SOC.tolist(), _OCV.tolist()


def _step_one(soc: float, thrust: float, dt: float, params: BatteryParams) -> tuple[np.ndarray, np.ndarray]:
    # np.interp's formula (slope times offset plus left value), clamped at the table's ends.
    if soc <= _SOC_L[0]:
        ocv = _OCV_L[0]
    elif soc >= _SOC_L[-1]:
        ocv = _OCV_L[-1]
    else:
        j = bisect.bisect_right(_SOC_L, soc) - 1              # _SOC_L[j] <= soc < _SOC_L[j + 1]
        ocv = (_OCV_L[j + 1] - _OCV_L[j]) / (_SOC_L[j + 1] - _SOC_L[j]) * (soc - _SOC_L[j]) + _OCV_L[j]
    v_oc = params.cells * ocv
    power = params.hover_power_w * max(thrust / G, 0.0) ** 1.5
    current = (v_oc - math.sqrt(max(v_oc ** 2 - 4 * params.internal_ohm * power, 0.0))) / (2 * params.internal_ohm)
    soc = min(max(soc - current * dt / 3600.0 / params.capacity_ah, 0.0), 1.0)
    return np.array([soc]), np.array([v_oc - current * params.internal_ohm])
