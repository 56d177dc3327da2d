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

A ninth state, when x has nine columns, is the thrust the motors actually
produce: the commanded thrust through a first-order motor response,

    T_m'   = (T - T_m) / tau_motor,

and T_m replaces T in v'. With eight columns the thrust is instant (the
NMPC paper's model as written). The drag A, the inner-loop gains K and time
constants tau may be tuples (one airframe) or (N, 3) / (N, 2) arrays (each
drone its own, for the emulator's airframe spread).
"""

from __future__ import annotations

import math

import numpy as np

from .params import G, VehicleParams


def dynamics(t: float, x: np.ndarray, u: np.ndarray, params: VehicleParams, alpha: np.ndarray,
             wind: np.ndarray) -> np.ndarray:
    """Time derivative of the fleet state.

    Args:
        t: time, s (unused: the model is time-invariant; kept for the f(t, x, u, params) shape).
        x: (N, 8) state, or (N, 9) with the motors' thrust (m/s^2) last.
        u: (N, 3) input [T m/s^2, phi_ref rad, theta_ref rad].
        params: vehicle parameters (`VehicleParams`, or a `params.Airframe` of per-drone arrays).
        alpha: (N,) thrust efficiency.
        wind: (N, 3) air velocity, m/s.

    Returns:
        (N, 8) or (N, 9) derivative, like x.
    """
    v = x[:, 3:6]
    phi, theta = x[:, 6], x[:, 7]
    motor = x.shape[1] == 9
    thrust = alpha * (x[:, 8] if motor else u[:, 0])
    tc = thrust * np.cos(phi)
    gain, tau = np.asarray(params.attitude_gain), np.asarray(params.attitude_tau_s)
    out = np.empty_like(x)
    out[:, 0:3] = v
    out[:, 3] = tc * np.sin(theta)
    out[:, 4] = -thrust * np.sin(phi)
    out[:, 5] = tc * np.cos(theta) - G
    out[:, 3:6] -= np.asarray(params.drag_per_s) * (v - wind)
    out[:, 6] = (gain[..., 0] * u[:, 1] - phi) / tau[..., 0]
    out[:, 7] = (gain[..., 1] * u[:, 2] - theta) / tau[..., 1]
    if motor:
        out[:, 8] = (u[:, 0] - x[:, 8]) / params.motor_tau_s
    return out


def rk4_step(t: float, x: np.ndarray, u: np.ndarray, dt: float, params: VehicleParams, alpha: np.ndarray,
             wind: np.ndarray) -> np.ndarray:
    """One fixed-step fourth-order Runge-Kutta step (input held over the step).

    Args:
        t: time, s.
        x: (N, 8) or (N, 9) state.
        u: (N, 3) input.
        dt: step, s.
        params: vehicle parameters.
        alpha: (N,) thrust efficiency.
        wind: (N, 3) air velocity, m/s.

    Returns:
        State at t + dt, like x.
    """
    k1 = dynamics(t, x, u, params, alpha, wind)
    k2 = dynamics(t + dt / 2, x + dt / 2 * k1, u, params, alpha, wind)
    k3 = dynamics(t + dt / 2, x + dt / 2 * k2, u, params, alpha, wind)
    k4 = dynamics(t + dt, x + dt * k3, u, params, alpha, wind)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def integrate(x: np.ndarray, u: np.ndarray, dt: float, steps: int, params: VehicleParams, alpha: np.ndarray,
              wind: np.ndarray) -> np.ndarray:
    """`steps` RK4 steps of `dt` with the input and wind held (one control period of physics).

    One drone (a live process) takes a scalar path: the same arithmetic on
    Python floats, 12 us for a control period's four steps against 270 us
    on one-element arrays (tests hold the two paths to 1e-12).

    Args:
        x: (N, 8) or (N, 9) state.
        u: (N, 3) input.
        dt: physics step, s.
        steps: how many.
        params: vehicle parameters.
        alpha: (N,) thrust efficiency.
        wind: (N, 3) air velocity, m/s.

    Returns:
        State after steps * dt, like x.
    """
    if len(x) != 1:
        return FleetIntegrator(params, *x.shape)(x, u, dt, steps, alpha, wind)
    return np.array([_integrate_one(x[0].tolist(), u[0].tolist(), dt, steps, params, float(alpha[0]),
                                    wind[0].tolist())])


def _rows(values, n: int) -> np.ndarray:
    """Per-drone parameters as rows: (N, k) arrays transposed to contiguous (k, N), a (k,) tuple as (k, 1)."""
    a = np.asarray(values, dtype=float)
    return a.T.copy() if a.ndim == 2 else a[:, None]


class FleetIntegrator:
    """`integrate` for a fleet (N > 1) with its work arrays made once: a fleet advances through it every period.

    `rk4_step` of `dynamics` in fewer and cheaper array operations. The state is held transposed,
    (cols, N), so that every state's row is contiguous; what a period holds constant (the attitude and
    motor commands, the thrust without a motor state) is computed once per call; every stage reads and
    writes preallocated arrays through views made here, and the scalars are 0-d arrays (a Python float
    costs a conversion per operation). The arithmetic is `dynamics`' and `rk4_step`'s own, term by term
    and in the same order, so the result is the same to the last bit (tests/onboard/test_integrate.py).

    Args:
        params: vehicle parameters (`VehicleParams`, or a `params.Airframe` of per-drone arrays).
        n: drones (rows of the state).
        cols: 8, or 9 with the motors' thrust.
    """

    def __init__(self, params: VehicleParams, n: int, cols: int):
        self.n, self.cols, self.motor = n, cols, cols == 9
        self.drag = _rows(params.drag_per_s, n)
        lags = 3 if self.motor else 2                                # rows 6.. : phi, theta (, motor thrust)
        self.gain = _rows(params.attitude_gain, n)
        self.cmd, self.tau = np.empty((lags, n)), np.empty((lags, n))
        self.tau[0:2] = _rows(params.attitude_tau_s, n)
        if self.motor:
            self.tau[2] = params.motor_tau_s
        self.g, self.two = np.array(G), np.array(2.0)
        self._dt = None
        # Rows [cos phi, sin phi, cos phi, sin theta, -1, cos theta]: thrust times rows 0:3 and then times
        # rows 3:6 is [T cos phi sin theta, -(T sin phi), T cos phi cos theta], `dynamics`' products in order.
        self.trig = trig = np.empty((6, n))
        trig[4] = -1.0
        self.cos_rows, self.sin_rows = trig[0:6:5], trig[1:4:2]       # [cos phi, cos theta], [sin phi, sin theta]
        self.thrust = np.empty(n)
        self.drag_v, self.lag_d = np.empty((3, n)), np.empty((lags, n))
        self.air = np.empty((3, n))
        self.ys = [np.empty((cols, n)) for _ in range(4)]            # the state and the stages' inputs
        self.ks = [np.empty((cols, n)) for _ in range(4)]
        self.stages = [(yi[3:6], yi[6:8], yi[6:], yi[8] if self.motor else None, ki[0:3], ki[3:6], ki[5], ki[6:])
                       for yi, ki in zip(self.ys, self.ks)]
        self.step_k, self.total = np.empty((cols, n)), np.empty((cols, n))

    def __call__(self, x: np.ndarray, u: np.ndarray, dt: float, steps: int, alpha: np.ndarray,
                 wind: np.ndarray) -> np.ndarray:
        """`integrate(x, u, dt, steps, params, alpha, wind)` with this integrator's parameters: the new state."""
        if x.shape != (self.n, self.cols):
            raise ValueError(f"state of shape {x.shape}: this integrator is for {(self.n, self.cols)}")
        if dt != self._dt:
            self._dt = dt
            self.h2, self.hdt, self.h6 = np.array(dt / 2), np.array(dt), np.array(dt / 6)
        np.multiply(self.gain, u[:, 1:3].T, out=self.cmd[0:2])     # K_phi phi_ref, K_theta theta_ref
        if self.motor:
            self.cmd[2] = u[:, 0]
            thrust = self.thrust
        else:
            thrust = alpha * u[:, 0]
        self.air[:] = wind.T
        trig, cos_rows, sin_rows, drag, air = self.trig, self.cos_rows, self.sin_rows, self.drag, self.air
        cos_phi, cos_phi2, thrust_dir, thrust_tilt = trig[0], trig[2], trig[0:3], trig[3:6]
        cmd, tau, drag_v, lag_d, g, motor = self.cmd, self.tau, self.drag_v, self.lag_d, self.g, self.motor
        stages = self.stages

        def rates(i: int) -> None:
            v, att, lag, f, k_p, k_v, k_vz, k_lag = stages[i]
            np.cos(att, out=cos_rows)
            np.sin(att, out=sin_rows)
            np.copyto(cos_phi2, cos_phi)
            if motor:
                np.multiply(alpha, f, out=thrust)
            np.multiply(thrust, thrust_dir, out=k_v)
            np.multiply(k_v, thrust_tilt, out=k_v)
            np.subtract(k_vz, g, out=k_vz)
            np.subtract(v, air, out=drag_v)
            np.multiply(drag, drag_v, out=drag_v)
            np.subtract(k_v, drag_v, out=k_v)
            np.copyto(k_p, v)
            np.subtract(cmd, lag, out=lag_d)
            np.divide(lag_d, tau, out=k_lag)

        y, ys, step_k, total, two, h2, hdt, h6 = self.ys[0], self.ys, self.step_k, self.total, self.two, \
            self.h2, self.hdt, self.h6
        k1, k2, k3, k4 = self.ks
        y[:] = x.T
        for _ in range(steps):
            rates(0)
            np.add(y, np.multiply(h2, k1, out=step_k), out=ys[1])
            rates(1)
            np.add(y, np.multiply(h2, k2, out=step_k), out=ys[2])
            rates(2)
            np.add(y, np.multiply(hdt, k3, out=step_k), out=ys[3])
            rates(3)
            np.add(k1, np.multiply(two, k2, out=step_k), out=total)  # k1 + 2 k2 + 2 k3 + k4, left to right
            np.add(total, np.multiply(two, k3, out=step_k), out=total)
            np.add(total, k4, out=total)
            np.add(y, np.multiply(h6, total, out=total), out=y)
        return y.T.copy()


def _row(values, n_cols: int) -> list[float]:
    """One drone's parameter row: a tuple as given, or row 0 of an (1, n_cols) array."""
    a = np.asarray(values, dtype=float)
    return (a.reshape(-1, n_cols)[0] if a.ndim == 2 else a).tolist()


def _integrate_one(x: list[float], u: list[float], dt: float, steps: int, params: VehicleParams, alpha: float,
                   wind: list[float]) -> list[float]:
    # `dynamics` for one drone on floats, then RK4 on its stages (the motor state, when present, included).
    ax, ay, az = _row(params.drag_per_s, 3)
    wx, wy, wz = wind
    tp, tt = _row(params.attitude_tau_s, 2)
    kp, kt = _row(params.attitude_gain, 2)
    phi_ref, theta_ref = kp * u[1], kt * u[2]
    motor = len(x) == 9
    t_cmd = u[0]
    tm = params.motor_tau_s
    cos, sin = math.cos, math.sin

    def rates(vx: float, vy: float, vz: float, phi: float, th: float, f: float) -> tuple[float, ...]:
        thrust = alpha * f
        tc = thrust * cos(phi)
        return (tc * sin(th) - ax * (vx - wx), -thrust * sin(phi) - ay * (vy - wy), tc * cos(th) - G - az * (vz - wz),
                (phi_ref - phi) / tp, (theta_ref - th) / tt, (t_cmd - f) / tm if motor else 0.0)

    px, py, pz, vx, vy, vz, phi, th = x[:8]
    f = x[8] if motor else t_cmd
    h2, h6 = dt / 2, dt / 6
    for _ in range(steps):
        a1x, a1y, a1z, r1, q1, m1 = rates(vx, vy, vz, phi, th, f)
        vx2, vy2, vz2 = vx + h2 * a1x, vy + h2 * a1y, vz + h2 * a1z
        a2x, a2y, a2z, r2, q2, m2 = rates(vx2, vy2, vz2, phi + h2 * r1, th + h2 * q1, f + h2 * m1)
        vx3, vy3, vz3 = vx + h2 * a2x, vy + h2 * a2y, vz + h2 * a2z
        a3x, a3y, a3z, r3, q3, m3 = rates(vx3, vy3, vz3, phi + h2 * r2, th + h2 * q2, f + h2 * m2)
        vx4, vy4, vz4 = vx + dt * a3x, vy + dt * a3y, vz + dt * a3z
        a4x, a4y, a4z, r4, q4, m4 = rates(vx4, vy4, vz4, phi + dt * r3, th + dt * q3, f + dt * m3)
        px += h6 * (vx + 2 * vx2 + 2 * vx3 + vx4)
        py += h6 * (vy + 2 * vy2 + 2 * vy3 + vy4)
        pz += h6 * (vz + 2 * vz2 + 2 * vz3 + vz4)
        vx += h6 * (a1x + 2 * a2x + 2 * a3x + a4x)
        vy += h6 * (a1y + 2 * a2y + 2 * a3y + a4y)
        vz += h6 * (a1z + 2 * a2z + 2 * a3z + a4z)
        phi += h6 * (r1 + 2 * r2 + 2 * r3 + r4)
        th += h6 * (q1 + 2 * q2 + 2 * q3 + q4)
        f += h6 * (m1 + 2 * m2 + 2 * m3 + m4)
    return [px, py, pz, vx, vy, vz, phi, th] + ([f] if motor else [])


def specific_force_body(x: np.ndarray, u: np.ndarray, params: VehicleParams, alpha: np.ndarray,
                        wind: np.ndarray) -> np.ndarray:
    """What an ideal accelerometer reads: specific force in the body frame (thrust and drag), m/s^2.

    Args:
        x: (N, 8) state, or (N, 9) with the motors' thrust.
        u: (N, 3) input (its thrust counts when x has no motor state).
        params: vehicle parameters.
        alpha: (N,) thrust efficiency.
        wind: (N, 3) air velocity.

    Returns:
        (N, 3) body-frame specific force.
    """
    # R^T (R [0, 0, alpha T] - A (v - w)) = [0, 0, alpha T] - R^T A (v - w).
    thrust = x[:, 8] if x.shape[1] == 9 else u[:, 0]
    if len(x) == 1:                   # one drone: the same on floats (R's entries written out as in `rotation`)
        _, _, _, vx, vy, vz, phi, th = x[0, :8].tolist()
        wx, wy, wz = wind[0].tolist()
        ax, ay, az = _row(params.drag_per_s, 3)
        dx, dy, dz = ax * (vx - wx), ay * (vy - wy), az * (vz - wz)
        cp, sp, ct, st = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th)
        return np.array([[st * dz - ct * dx, -(st * sp * dx + cp * dy + ct * sp * dz),
                          float(alpha[0]) * float(thrust[0]) - (st * cp * dx - sp * dy + ct * cp * dz)]])
    drag = np.asarray(params.drag_per_s) * (x[:, 3:6] - wind)
    f = -np.einsum("nji,nj->ni", rotation(x[:, 6], x[:, 7]), drag)
    f[:, 2] += alpha * thrust
    return f


def rotation(phi: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Body-to-show-frame rotations for yaw 0, R = R_y(theta) R_x(phi): (N, 3, 3).

    Its third column [cos phi sin theta, -sin phi, cos phi cos theta] is the
    thrust direction of `dynamics`.
    """
    if np.shape(phi) == (1,):         # one drone: its nine entries on floats
        phi_, theta_ = float(phi[0]), float(theta[0])
        cp, sp, ct, st = math.cos(phi_), math.sin(phi_), math.cos(theta_), math.sin(theta_)
        return np.array([[[ct, st * sp, st * cp], [0.0, cp, -sp], [-st, ct * sp, ct * cp]]])
    cp, sp, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    r = np.zeros(np.shape(phi) + (3, 3))
    r[..., 0, 0], r[..., 0, 1], r[..., 0, 2] = ct, st * sp, st * cp
    r[..., 1, 0], r[..., 1, 1], r[..., 1, 2] = 0.0, cp, -sp
    r[..., 2, 0], r[..., 2, 1], r[..., 2, 2] = -st, ct * sp, ct * cp
    return r


def world_to_body(phi: np.ndarray, theta: np.ndarray, f_world: np.ndarray) -> np.ndarray:
    """Vectors in the show frame seen in the body frame: R(phi, theta)^T f (yaw 0, `rotation`'s R).

    Args:
        phi, theta: (N,) roll and pitch, rad.
        f_world: (N, 3) vectors, show frame.

    Returns:
        (N, 3) the same vectors, body frame.
    """
    if np.shape(phi) == (1,):         # one drone: R^T's entries written out on floats
        cp, sp, ct, st = math.cos(phi[0]), math.sin(phi[0]), math.cos(theta[0]), math.sin(theta[0])
        fx, fy, fz = f_world[0].tolist()
        return np.array([[ct * fx - st * fz, st * sp * fx + cp * fy + ct * sp * fz,
                          st * cp * fx - sp * fy + ct * cp * fz]])
    # R^T f written out: the sums `einsum("nji,nj->ni", rotation(phi, theta), f)` makes, in its order
    # (R's zero entry left out, which changes at most the sign of a zero).
    cp, sp, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    fx, fy, fz = f_world[:, 0], f_world[:, 1], f_world[:, 2]
    out = np.empty(np.shape(f_world))
    np.subtract(ct * fx, st * fz, out=out[:, 0])
    np.add(st * sp * fx + cp * fy, ct * sp * fz, out=out[:, 1])
    np.add(st * cp * fx - sp * fy, ct * cp * fz, out=out[:, 2])
    return out
