"""Cascaded control: RPT outer loop per axis (paper eqs. 20-22) and dynamic inversion (eqs. 13-15).

After inversion each axis is a double integrator p'' = u_v (eq. 16). The RPT
law with an error integral tracks p_ref with feed-forward of a_ref:

    u_v = a_ref + k_p (p_ref - p) + k_d (v_ref - v) + k_i int (p_ref - p) dt

whose closed-loop error dynamics have the characteristic polynomial
(s + w_i)(s^2 + 2 zeta w s + w^2), w = omega_n / epsilon (eq. 22 with the
bandwidth scaled by epsilon as in eq. 21), w_i = integral_ratio * w. The
inversion (eq. 15) turns u_v into thrust and roll/pitch references with the
heading preset: f = u_v + g e_z, T = |f|, phi = asin(-f_y / T),
theta = atan2(f_x, f_z) (show frame, z up), with thrust and tilt saturated.
"""

from __future__ import annotations

import math

import numpy as np

from .params import G, ControlParams, VehicleParams

_G_UP = np.array([0.0, 0.0, G])


def rpt_gains(params: ControlParams) -> tuple[float, float, float]:
    """(k_p, k_d, k_i) from omega_n, zeta, epsilon and the integral ratio."""
    w = params.omega_n / params.epsilon
    wi = params.integral_ratio * w
    return w * w + 2 * params.zeta * w * wi, 2 * params.zeta * w + wi, w * w * wi


def rpt_control(p_ref, v_ref, a_ref, p, v, integral, dt, params: ControlParams):
    """Virtual acceleration per axis and the updated error integral.

    Args:
        p_ref, v_ref, a_ref: (N, 3) reference.
        p, v: (N, 3) estimate.
        integral: (N, 3) error integral, m s.
        dt: control period, s.
        params: control parameters.

    Returns:
        (u_v (N, 3) m/s^2, new integral (N, 3)).
    """
    kp, kd, ki = rpt_gains(params)
    lim = params.integral_limit
    if len(p) == 1:                   # one drone (a live process): the same law on floats
        u, i_new = [], []
        for pr, vr, ar, pe, ve, ie in zip(p_ref[0].tolist(), v_ref[0].tolist(), a_ref[0].tolist(), p[0].tolist(),
                                          v[0].tolist(), integral[0].tolist()):
            e = pr - pe
            ie = min(max(ie + e * dt, -lim), lim)
            i_new.append(ie)
            u.append(ar + kp * e + kd * (vr - ve) + ki * ie)
        return np.array([u]), np.array([i_new])
    e = p_ref - p
    integral = np.minimum(np.maximum(integral + e * dt, -lim), lim)
    return a_ref + kp * e + kd * (v_ref - v) + ki * integral, integral


def invert(u_v: np.ndarray, vehicle: VehicleParams) -> np.ndarray:
    """Thrust and attitude references for a virtual acceleration (eq. 15), saturated.

    Args:
        u_v: (N, 3) desired acceleration, show frame, m/s^2.
        vehicle: for the thrust and tilt limits and the inner-loop gains.

    Returns:
        (N, 3) [T, phi_ref, theta_ref].
    """
    tilt_max = math.radians(vehicle.max_tilt_deg)
    k_phi, k_theta = vehicle.attitude_gain
    if len(u_v) == 1:                 # one drone (a live process): the same steps on floats
        fx, fy, fz = u_v[0].tolist()
        fz = max(fz + G, 0.2 * G)
        horiz, limit = math.hypot(fx, fy), fz * math.tan(tilt_max)
        if horiz > limit:
            scale = limit / max(horiz, 1e-12)
            fx, fy = fx * scale, fy * scale
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        phi = math.asin(min(max(-fy / max(norm, 1e-9), -1.0), 1.0))
        return np.array([[min(norm, vehicle.max_thrust_g * G), phi / k_phi, math.atan2(fx, fz) / k_theta]])
    f = u_v + _G_UP
    np.maximum(f[:, 2], 0.2 * G, out=f[:, 2])
    horiz = np.hypot(f[:, 0], f[:, 1])
    limit = f[:, 2] * math.tan(tilt_max)
    over = horiz > limit
    if np.count_nonzero(over):                    # tilt saturated somewhere (elsewhere the scale is 1)
        scale = np.where(over, limit / np.maximum(horiz, 1e-12), 1.0)
        f[:, 0:2] *= scale[:, None]
    sq = f * f                                    # x ** 2 is x * x
    norm = np.sqrt(sq[:, 0] + sq[:, 1] + sq[:, 2])
    out = np.empty((len(f), 3))
    np.minimum(norm, vehicle.max_thrust_g * G, out=out[:, 0])
    phi = np.arcsin(np.minimum(np.maximum(-f[:, 1] / np.maximum(norm, 1e-9), -1.0), 1.0))
    np.divide(phi, k_phi, out=out[:, 1])
    np.divide(np.arctan2(f[:, 0], f[:, 2]), k_theta, out=out[:, 2])
    return out
