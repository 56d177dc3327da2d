"""The quadrotor model of the NMPC paper (section 5), vectorised over a fleet, with RK4.

State x = [p (3), v (3), phi, theta] per drone, show frame (z up, heading held
at the show x axis), input u = [T, phi_ref, theta_ref] with T the thrust per
unit mass:

    p'     = v
    v'     = R(phi, theta) [0, 0, alpha T] - g e_z - A (v - w)
    phi'   = (K_phi phi_ref - phi) / tau_phi
    theta' = (K_theta theta_ref - theta) / tau_theta

with R's third column [cos phi sin theta, -sin phi, cos phi cos theta] for
yaw 0 and w the wind (the disturbance W = A w plus gust forces).
"""

from __future__ import annotations

import numpy as np

from .params import G, VehicleParams


def dynamics(t: float, x: np.ndarray, u: np.ndarray, params: VehicleParams, alpha: np.ndarray,
             wind: np.ndarray) -> np.ndarray:
    """Time derivative of the fleet state.

    Args:
        t: time, s (unused: the model is time-invariant; kept for the f(t, x, u, params) shape).
        x: (N, 8) state.
        u: (N, 3) input [T m/s^2, phi_ref rad, theta_ref rad].
        params: vehicle parameters.
        alpha: (N,) thrust efficiency.
        wind: (N, 3) air velocity, m/s.

    Returns:
        (N, 8) derivative.
    """
    v = x[:, 3:6]
    phi, theta = x[:, 6], x[:, 7]
    thrust = alpha * u[:, 0]
    tc = thrust * np.cos(phi)
    out = np.empty_like(x)
    out[:, 0:3] = v
    out[:, 3] = tc * np.sin(theta)
    out[:, 4] = -thrust * np.sin(phi)
    out[:, 5] = tc * np.cos(theta) - G
    out[:, 3:6] -= params.drag_per_s * (v - wind)
    out[:, 6] = (params.attitude_gain[0] * u[:, 1] - phi) / params.attitude_tau_s[0]
    out[:, 7] = (params.attitude_gain[1] * u[:, 2] - theta) / params.attitude_tau_s[1]
    return out


def rk4_step(t: float, x: np.ndarray, u: np.ndarray, dt: float, params: VehicleParams, alpha: np.ndarray,
             wind: np.ndarray) -> np.ndarray:
    """One fixed-step fourth-order Runge-Kutta step (input held over the step).

    Args:
        t: time, s.
        x: (N, 8) state.
        u: (N, 3) input.
        dt: step, s.
        params: vehicle parameters.
        alpha: (N,) thrust efficiency.
        wind: (N, 3) air velocity, m/s.

    Returns:
        (N, 8) state at t + dt.
    """
    k1 = dynamics(t, x, u, params, alpha, wind)
    k2 = dynamics(t + dt / 2, x + dt / 2 * k1, u, params, alpha, wind)
    k3 = dynamics(t + dt / 2, x + dt / 2 * k2, u, params, alpha, wind)
    k4 = dynamics(t + dt, x + dt * k3, u, params, alpha, wind)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def specific_force_body(x: np.ndarray, u: np.ndarray, params: VehicleParams, alpha: np.ndarray,
                        wind: np.ndarray) -> np.ndarray:
    """What an ideal accelerometer reads: specific force in the body frame (thrust and drag), m/s^2.

    Args:
        x: (N, 8) state.
        u: (N, 3) input.
        params: vehicle parameters.
        alpha: (N,) thrust efficiency.
        wind: (N, 3) air velocity.

    Returns:
        (N, 3) body-frame specific force.
    """
    acc_world = dynamics(0.0, x, u, params, alpha, wind)[:, 3:6]
    f_world = acc_world + np.array([0.0, 0.0, G])
    return np.einsum("nji,nj->ni", rotation(x[:, 6], x[:, 7]), f_world)


def rotation(phi: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Body-to-show-frame rotations for yaw 0, R = R_y(theta) R_x(phi): (N, 3, 3).

    Its third column [cos phi sin theta, -sin phi, cos phi cos theta] is the
    thrust direction of `dynamics`.
    """
    cp, sp, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    r = np.zeros(np.shape(phi) + (3, 3))
    r[..., 0, 0], r[..., 0, 1], r[..., 0, 2] = ct, st * sp, st * cp
    r[..., 1, 0], r[..., 1, 1], r[..., 1, 2] = 0.0, cp, -sp
    r[..., 2, 0], r[..., 2, 1], r[..., 2, 2] = -st, ct * sp, ct * cp
    return r
