"""The NMPC's prediction model: the quadrotor of the NMPC paper (section 5) in CasADi, and its parameters.

The same equations as `onboard.dynamics` (the emulator's plant), written
symbolically so IPOPT gets exact derivatives:

    p'     = v
    v'     = R(phi, theta) [0, 0, alpha T] - g e_z - A v + W
    phi'   = (K_phi phi_ref - phi) / tau_phi
    theta' = (K_theta theta_ref - theta) / tau_theta

with x = [p, v, phi, theta] (show frame, z up, yaw 0), u = [T, phi_ref,
theta_ref] and y = [p, v]. The prediction uses the nominal thrust efficiency
and a disturbance W given per solve (zero in the paper's study: the
controller does not know the Monte Carlo's disturbance), discretised with
`substeps` RK4 steps per sampling interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..params import G, VehicleParams

N_STATES = 8
N_INPUTS = 3


@dataclass(frozen=True)
class NmpcParams:
    """What the NMPC paper leaves open, chosen here (reasons in each field's docstring).

    The paper (slides) gives the model, the cost's structure, d_s = 0.55 m,
    S = 10 % and beta = 0.3 m, and nothing else: the horizon, the sampling
    time, the weights, gamma, G and the input limits below are ours.
    """

    dt_s: float = 0.1
    """Sampling time. 10 Hz is five control periods of the emulator's 50 Hz cascade and fast enough
    for the translational dynamics (their bandwidth is near 2.5 rad/s); the attitude lag (tau = 0.08 s)
    is resolved by the RK4 substeps instead of a faster rate, which would cost horizon length."""
    horizon: int = 20
    """N_p prediction steps: 2 s, long enough to brake from 2 m/s closing speed with margin (the
    stopping distance at 3 m/s^2 is 0.67 m) and to see a conflict before it binds."""
    substeps: int = 2
    """RK4 steps per sampling interval (h = 0.05 s, h / tau = 0.6). Against the emulator's 200 Hz
    integration over 2 s of random tilting inputs, the predicted position is 40 mm off with one step,
    1.6 mm with two (the tests hold it under 2 mm) and 0.08 mm with four, at twice the model's cost."""
    q_position: float = 20.0
    """Q on each position axis, 1/m^2: the tracking error dominates the cost (the paper's priority)."""
    q_velocity: float = 2.0
    """Q on each velocity axis, s^2/m^2: a tenth of the position weight, enough to damp the tracking."""
    r_thrust: float = 0.02
    """R on the thrust rate, per (m/s^2)^2 per step: a 1 m/s^2 step costs as much as 3 cm of error."""
    r_attitude: float = 2.0
    """R on each attitude-reference rate, per rad^2 per step (a 5 deg step costs as much as 3 cm)."""
    thrust_range_g: tuple[float, float] = (0.3, 2.0)
    """Bounds of T in g: never below 0.3 g (motors keep spinning), at most the vehicle's 2 g."""
    max_tilt_deg: float = 35.0
    """Bound on |phi_ref| and |theta_ref|: the emulator's tilt limit (`VehicleParams.max_tilt_deg`)."""
    safety_distance_m: float = 0.55
    """d_s of the paper."""
    security_factor: float = 0.10
    """S of the paper: d_min = d_s (1 + S) is where the cost strategy's weight A_ij is one half."""
    gamma_d_min: float = 10.0
    """gamma d_min, dimensionless (gamma = 16.5 /m for d_min = 0.605 m): A_ij is 0.71 at d_s, 0.5 at
    d_min and 0.04 at 0.8 m, so the term acts within about 0.2 m of d_min and leaves the paper's 1 m
    parallel legs alone. (With A on the predicted distance, gamma d_min = 4 puts the minimum of
    -A(d) ||d||^2 at d_min: that function's one stationary point is where gamma d (1 - A) = 2.)"""
    avoidance_weight: str = "current"
    """How the cost strategy evaluates A_ij. "current": once per solve, from the distance between the UAVs
    now (the paper's cost writes A_ij without the prediction index k+n that d_ij,k+n carries), so the
    term -A ||d||^2 only pushes the UAV away. "predicted": on each predicted distance inside the
    optimisation, which makes -A(d) ||d||^2 a well around its minimum that also pulls UAVs in."""
    collision_weight: float = 10.0
    """G_ij = g I of the cost strategy, per m^2 per step: half of Q on position, so the stage cost
    Q ||p - p_ref||^2 - A g ||p - p_j||^2 stays convex in p (Hessian 2 (Q - A g) >= Q). Measured on the
    waypoint scenario (finish points 0.5 m apart): the UAVs keep 0.63 m; g = 15 keeps 0.65 m at a
    higher RMSE (0.066 against 0.055 m)."""
    constraint_margin_m: float = 0.01
    """Added to d_s in the constraint strategy. The constraint binds at the sampling instants; between
    two, a relative motion at v_rel cuts a chord of the d_s sphere whose sagitta is (v_rel dt)^2 / (8 d_s):
    9 mm at 2 m/s (the scenarios' largest closing speed), so the flown distance stays >= d_s."""
    disturbance_gain: float = 0.3
    """kappa of the disturbance estimate W_hat += kappa (v - v_pred) / dt (`update_disturbance`): the
    one-step velocity prediction error, filtered over about three steps. The paper's model has the term W;
    estimating it makes the NMPC offset-free under the Monte Carlo's constant disturbance and thrust
    efficiency (measured: at alpha = 0.85 the nominal model sags 0.1 m and lets the constraint strategy
    fly 6 mm inside d_s). 0 gives the plain nominal model."""
    corridor_m: float = 0.3
    """beta of the paper: the flight corridor's half-width on every axis."""
    floor_m: float = 0.0
    """Lowest predicted height (the ground)."""
    max_iter: int = 60
    """IPOPT iterations per solve; a warm-started step needs 3-10."""
    tol: float = 1e-5
    """IPOPT's convergence tolerance (scaled NLP error)."""
    mu_strategy: str = "monotone"
    """IPOPT's barrier update. "monotone" from mu = 1e-3 suits warm starts (the study: 2.9 iterations a
    solve on the corridor, 3.2 on the cost, 4.7 on the constraint strategy); "adaptive" converges from
    cold starts far from the solution that monotone does not within 60 iterations (a drone rejoining
    its path 12 m away: 28 iterations), the show's case (`AvoidanceParams`)."""

    @property
    def d_min_m(self) -> float:
        """d_min = d_s (1 + S) of the cost strategy."""
        return self.safety_distance_m * (1.0 + self.security_factor)

    @property
    def gamma_per_m(self) -> float:
        """gamma of A_ij, 1/m."""
        return self.gamma_d_min / self.d_min_m


def continuous_dynamics(vehicle: VehicleParams) -> ca.Function:
    """f(x, u, W, alpha) -> x' of the paper's model (section 5), symbolic.

    Args:
        vehicle: drag A, attitude gains K and time constants tau.

    Returns:
        A CasADi function of x (8), u (3), W (3, m/s^2, show frame) and alpha (1).
    """
    x = ca.SX.sym("x", N_STATES)
    u = ca.SX.sym("u", N_INPUTS)
    w = ca.SX.sym("W", 3)
    alpha = ca.SX.sym("alpha")
    phi, theta = x[6], x[7]
    thrust = alpha * u[0]
    # R [0, 0, alpha T] for yaw 0: the third column of R (section 5) times the thrust.
    acc = ca.vertcat(thrust * ca.cos(phi) * ca.sin(theta), -thrust * ca.sin(phi),
                     thrust * ca.cos(phi) * ca.cos(theta) - G)
    drag = ca.vertcat(*vehicle.drag_per_s)
    kp, kt = vehicle.attitude_gain
    tp, tt = vehicle.attitude_tau_s
    xdot = ca.vertcat(x[3:6], acc - drag * x[3:6] + w, (kp * u[1] - phi) / tp, (kt * u[2] - theta) / tt)
    return ca.Function("f", [x, u, w, alpha], [xdot], ["x", "u", "W", "alpha"], ["xdot"])


def discrete_dynamics(vehicle: VehicleParams, params: NmpcParams) -> ca.Function:
    """F(x, u, W, alpha) -> x after one sampling interval (RK4, `substeps` steps, u held).

    Args:
        vehicle: the model's parameters.
        params: sampling time and substeps.

    Returns:
        A CasADi function of the same arguments as `continuous_dynamics`.
    """
    f = continuous_dynamics(vehicle)
    x = ca.SX.sym("x", N_STATES)
    u = ca.SX.sym("u", N_INPUTS)
    w = ca.SX.sym("W", 3)
    alpha = ca.SX.sym("alpha")
    h = params.dt_s / params.substeps
    xk = x
    for _ in range(params.substeps):
        k1 = f(xk, u, w, alpha)
        k2 = f(xk + h / 2 * k1, u, w, alpha)
        k3 = f(xk + h / 2 * k2, u, w, alpha)
        k4 = f(xk + h * k3, u, w, alpha)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("F", [x, u, w, alpha], [xk], ["x", "u", "W", "alpha"], ["xnext"])


def update_disturbance(w_hat: np.ndarray, v_measured: np.ndarray, v_predicted: np.ndarray, dt: float,
                       gain: float) -> np.ndarray:
    """The disturbance estimate after one step: W_hat + gain (v - v_pred) / dt.

    v_pred is the velocity the last plan predicted for now (computed with W_hat), so (v - v_pred) / dt
    is the acceleration the model missed over the step; a constant W (or a constant thrust deficit near
    hover) is learnt at the rate `gain` per step.

    Args:
        w_hat: (..., 3) current estimate, m/s^2, show frame.
        v_measured: (..., 3) velocity now, m/s.
        v_predicted: (..., 3) the last plan's velocity for now, m/s.
        dt: sampling time, s.
        gain: in [0, 1]; 0 leaves the estimate unchanged.

    Returns:
        (..., 3) the new estimate.
    """
    return np.asarray(w_hat) + gain * (np.asarray(v_measured) - np.asarray(v_predicted)) / dt


def input_bounds(params: NmpcParams) -> tuple[list[float], list[float]]:
    """(lower, upper) bounds of u = [T m/s^2, phi_ref rad, theta_ref rad].

    Args:
        params: thrust range and tilt limit.
    """
    tilt = math.radians(params.max_tilt_deg)
    lo, hi = params.thrust_range_g
    return [lo * G, -tilt, -tilt], [hi * G, tilt, tilt]
