"""Parameters of the emulated drone: frozen dataclasses, passed in (no module defaults dicts).

Vehicle numbers follow the NMPC paper's quadrotor model (section 5) sized
for the Singapore paper's T-Lion (about 4 kg with a 1.5 kg payload, 6S
battery, 25 minutes of hover).
"""

from __future__ import annotations

from dataclasses import dataclass

G = 9.80665


@dataclass(frozen=True)
class VehicleParams:
    """The quadrotor model: v' = R [0, 0, alpha T] - g e_z - A v + W; phi' = (K phi_ref - phi) / tau."""

    mass_kg: float = 4.0
    drag_per_s: tuple[float, float, float] = (0.12, 0.12, 0.20)
    """Linear damping A_x, A_y, A_z, 1/s (drag on air-relative velocity)."""
    attitude_gain: tuple[float, float] = (1.0, 1.0)
    """K_phi, K_theta of the inner attitude loop."""
    attitude_tau_s: tuple[float, float] = (0.08, 0.08)
    """tau_phi, tau_theta, s: the inner loop's bandwidth is about 1 / tau = 12.5 rad/s."""
    thrust_efficiency: float = 1.0
    """alpha (1 nominal; the thrust_loss fault lowers it)."""
    max_thrust_g: float = 2.0
    """Largest thrust per unit mass, in g."""
    max_tilt_deg: float = 35.0
    """Tilt the controller commands at most."""
    physics_hz: float = 200.0


@dataclass(frozen=True)
class BatteryParams:
    """A 6S LiPo: open-circuit voltage from a cell curve, internal resistance, capacity."""

    cells: int = 6
    capacity_ah: float = 8.0
    """Gives about 25 min of hover at `hover_power_w` (8 Ah x 22.2 V / 420 W)."""
    internal_ohm: float = 0.025
    hover_power_w: float = 420.0
    low_v: float = 21.6
    """Loaded voltage for the low warning (3.6 V per cell)."""
    critical_v: float = 21.0
    """Loaded voltage for critical (3.5 V per cell)."""


@dataclass(frozen=True)
class SensorParams:
    """Noise and rates of the sensors."""

    accel_noise: float = 0.05
    """White noise per sample, m/s^2."""
    accel_bias: float = 0.05
    """Standard deviation of each IMU's constant bias, m/s^2."""
    attitude_noise_deg: float = 0.3
    rtk_hz: float = 10.0
    rtk_pos_noise: float = 0.02
    rtk_vel_noise: float = 0.05
    rtk_dropout: float = 0.005
    """Probability that one RTK sample is missing."""
    backup_pos_noise: float = 1.5
    """Standard GPS, m."""
    baro_noise: float = 0.3
    mag_noise_deg: float = 1.0


@dataclass(frozen=True)
class ControlParams:
    """RPT outer loop (paper eqs. 20-22) and the safety thresholds.

    Design (paper section 3, steps 1-4): (1) the inner-loop outputs are
    roll, pitch and thrust; (2) the attitude loop is first order with
    tau = 0.08 s, a bandwidth near 12.5 rad/s; (3) dynamic inversion (eqs.
    13-15) turns the translational dynamics into a double integrator per axis;
    (4) the outer RPT loop with error integral places its poles at
    (s + omega_i)(s^2 + 2 zeta w s + w^2) with w = omega_n / epsilon: with
    omega_n = 1, epsilon = 0.4, zeta = 0.9, w = 2.5 rad/s, five times below the
    inner loop's bandwidth, and omega_i = w / 5.
    """

    omega_n: float = 1.0
    zeta: float = 0.9
    epsilon: float = 0.4
    integral_ratio: float = 0.2
    integral_limit: float = 2.0
    """Bound on each axis's error integral, m s."""
    tracking_error_limit_m: float = 5.0
    attitude_limit_deg: float = 45.0
    gcs_timeout_s: float = 10.0
    landing_speed_mps: float = 1.0
    """Descent rate of safety landing and safety descending."""
    control_hz: float = 50.0
