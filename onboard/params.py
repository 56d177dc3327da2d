"""Parameters of the emulated drone: frozen dataclasses, passed in (no module defaults dicts).

Vehicle numbers follow the NMPC paper's quadrotor model (section 5) sized
for the Singapore paper's T-Lion (about 4 kg with a 1.5 kg payload, 6S
battery, 25 minutes of hover).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G = 9.80665


@dataclass(frozen=True)
class VehicleParams:
    """The quadrotor model: v' = R [0, 0, alpha T] - g e_z - A v + W; phi' = (K phi_ref - phi) / tau."""

    mass_kg: float = 4.0
    drag_per_s: tuple[float, float, float] = (0.40, 0.40, 0.50)
    """Linear damping A_x, A_y, A_z, 1/s (drag on air-relative velocity)."""
    attitude_gain: tuple[float, float] = (1.0, 1.0)
    """K_phi, K_theta of the inner attitude loop (nominal: what the controller inverts with)."""
    attitude_tau_s: tuple[float, float] = (0.15, 0.15)
    """tau_phi, tau_theta, s: the closed inner loop's time constant, bandwidth about 6.7 rad/s, 2.7 times the
    outer loop's 2.5 rad/s (paper section 3, step 4). The NMPC paper's model reference (Kamel et al. 2017)
    identified 0.25-0.27 s on a hexacopter; 0.15 s is the value the calibration against the paper's
    flight results chose (README, "Calibration")."""
    motor_tau_s: float = 0.04
    """Time constant of the motors' thrust response to a command, s ("tens of ms": a 15-inch propeller on
    a 6S ESC spins up in 30-60 ms)."""
    thrust_efficiency: float = 1.0
    """alpha (1 nominal; the thrust_loss fault lowers it)."""
    max_thrust_g: float = 2.0
    """Largest thrust per unit mass, in g."""
    max_tilt_deg: float = 35.0
    """Tilt the controller commands at most."""
    physics_hz: float = 100.0
    """RK4 rate of the model: 10 ms steps, a quarter of the fastest time constant (the motors' 40 ms), where
    RK4 is accurate to well under a millimetre per control period."""


@dataclass(frozen=True)
class AirframeSpread:
    """How much each emulated airframe differs from the nominal one the controller assumes (seeded draws).

    Each is the standard deviation of a per-drone factor around 1 (or an offset around 0).
    """

    mass_fraction: float = 0.05
    """Mass: 5 % (payload, battery and harness differences across a fleet of 4 kg drones). The controller
    assumes the nominal mass, so a heavier drone gets less acceleration per commanded thrust."""
    drag_fraction: float = 0.2
    """Linear drag coefficients: 20 % (a linear fit of quadratic drag depends on speed and airframe)."""
    attitude_gain_fraction: float = 0.05
    """Inner-loop gains K_phi, K_theta: 5 % (Kamel et al. identify 1.10 and 1.097, not 1)."""
    attitude_tau_fraction: float = 0.1
    """Inner-loop time constants: 10 % (tuning and battery voltage)."""


@dataclass(frozen=True)
class Airframe:
    """Per-drone model parameters (a drawn `AirframeSpread` around `VehicleParams`), as `dynamics` takes them."""

    drag_per_s: np.ndarray
    """(N, 3) linear damping, 1/s."""
    attitude_gain: np.ndarray
    """(N, 2) K_phi, K_theta."""
    attitude_tau_s: np.ndarray
    """(N, 2) tau_phi, tau_theta, s."""
    motor_tau_s: float
    """Motor time constant, s."""
    mass_ratio: np.ndarray
    """(N,) nominal mass over actual mass: the thrust efficiency a mass difference amounts to."""


def draw_airframes(n: int, vehicle: VehicleParams, spread: AirframeSpread, rng: np.random.Generator) -> Airframe:
    """Draw `n` airframes around the nominal vehicle.

    Args:
        n: number of drones.
        vehicle: the nominal vehicle.
        spread: standard deviations of the per-drone factors.
        rng: the run's generator.

    Returns:
        The airframes (factors clipped to +-3 standard deviations).
    """
    def factor(sigma: float, shape) -> np.ndarray:
        return 1.0 + np.clip(rng.standard_normal(shape), -3, 3) * sigma

    mass = factor(spread.mass_fraction, n)
    return Airframe(drag_per_s=np.asarray(vehicle.drag_per_s) * factor(spread.drag_fraction, (n, 3)),
                    attitude_gain=np.asarray(vehicle.attitude_gain) * factor(spread.attitude_gain_fraction, (n, 2)),
                    attitude_tau_s=np.asarray(vehicle.attitude_tau_s) * factor(spread.attitude_tau_fraction, (n, 2)),
                    motor_tau_s=vehicle.motor_tau_s, mass_ratio=1.0 / mass)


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
    """Noise, rates, latency and outliers of the sensors (all drawn from the run's seed).

    Values are those of the class of sensor the paper's T-Lion carries (section 5: an RTK receiver, a
    uBlox backup, two MEMS IMUs): data-sheet figures for RTK-fixed and standard-GPS accuracy, MEMS
    accelerometer noise and bias stability, and the paper's 10 Hz RTK rate.
    """

    accel_noise: float = 0.05
    """White noise per 50 Hz sample, m/s^2 (MEMS accelerometer, about 300 ug/sqrt(Hz) after filtering)."""
    accel_bias: float = 0.05
    """Standard deviation of each IMU's turn-on bias, m/s^2 (about 5 mg)."""
    accel_bias_walk: float = 0.002
    """Bias random walk, m/s^2/sqrt(s) (bias drift: 0.04 m/s^2 over a 400 s flight)."""
    attitude_noise_deg: float = 0.3
    """White noise of the attitude estimate per sample, deg."""
    attitude_bias_deg: float = 0.5
    """Standard deviation of each drone's constant attitude error (IMU mounting and level calibration), deg."""
    rtk_hz: float = 10.0
    """RTK fix rate (paper section 2: T_v = 0.1 s)."""
    rtk_latency_s: float = 0.1
    """Age of a fix when it reaches the filter: the receiver's solution time plus the serial link, s (the
    filter compensates this nominal latency)."""
    rtk_latency_compensated: bool = False
    """Whether the filter takes each fix against its estimate of `rtk_latency_s` ago (the paper's eqs. 5-10
    have no delay: False flies the paper's filter as written)."""
    rtk_latency_jitter_s: float = 0.04
    """Half-width of the uniform spread of each fix's actual latency around the nominal, s (solution time
    varies with the satellites tracked; the filter does not know it)."""
    rtk_pos_noise: float = 0.015
    """Horizontal noise of an RTK-fixed position, m (1 cm + 1 ppm class receiver; the paper's 'centimetre')."""
    rtk_pos_noise_z: float = 0.03
    """Vertical noise of an RTK-fixed position, m (about twice the horizontal)."""
    rtk_vel_noise: float = 0.05
    """Doppler velocity noise, m/s."""
    rtk_dropout: float = 0.005
    """Probability that one fix is missing."""
    rtk_multipath_rate_hz: float = 0.002
    """Rate at which a multipath jump starts, per drone (one every 500 s on average: an open site)."""
    rtk_multipath_m: float = 0.5
    """Standard deviation of a multipath jump's horizontal size, m (half that vertically)."""
    rtk_multipath_s: float = 0.4
    """Mean duration of a multipath jump, s (exponential)."""
    rtk_fix_after_s: tuple[float, float] = (1.0, 4.0)
    """Range (uniform) of the time from the emulation's start to the first RTK-fixed solution, s (the
    receiver is warm: the paper's minute of satellite lock happens during the 60 s boot, before)."""
    backup_pos_noise: float = 1.5
    """Standard GPS (uBlox) horizontal error, m: a slowly wandering bias of this size plus white noise."""
    baro_noise: float = 0.3
    """Barometer altitude noise, m."""
    mag_noise_deg: float = 1.0
    """Magnetometer direction noise, deg."""
    voltage_noise_v: float = 0.05
    """Battery voltage measurement noise, V."""


@dataclass(frozen=True)
class ControlParams:
    """RPT outer loop (paper eqs. 20-22) and the safety thresholds.

    Design (paper section 3, steps 1-4): (1) the inner-loop outputs are
    roll, pitch and thrust; (2) the attitude loop is first order with
    tau = 0.15 s, a bandwidth near 6.7 rad/s; (3) dynamic inversion (eqs.
    13-15) turns the translational dynamics into a double integrator per axis;
    (4) the outer RPT loop with error integral places its poles at
    (s + omega_i)(s^2 + 2 zeta w s + w^2) with w = omega_n / epsilon: with
    omega_n = 1, epsilon = 0.4, zeta = 0.9, w = 2.5 rad/s, 2.7 times below the
    inner loop's bandwidth, and omega_i = w / 5.

    The safety timings (7.2.2) are the detection windows the tests hold the
    emulator to: a cause becomes a precaution within its window, no sooner.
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
    """GCS link silence before return home (paper 7.2.2: 'remote radio link loss more than 10 sec')."""
    rc_timeout_s: float = 1.0
    """RC receiver silence before safety landing (Table 2), s: 20 missed frames of a 50 Hz receiver."""
    highlevel_timeout_s: float = 0.5
    """The low-level autopilot's watchdog on the high-level heartbeat (50 Hz): silence before safety landing
    (Table 2, 'high-level autopilot software crash'), s."""
    lowlevel_timeout_s: float = 0.3
    """The high-level autopilot's watchdog on the low-level heartbeat (50 Hz): silence before flight
    termination (7.2.2, 'the low-level auto-pilot locks up'), s."""
    escalation_window_s: float = 5.0
    """A second, independent precaution cause within this long of the first terminates the flight (7.2.2:
    'several conditions happen together'), s. Causes of one root (battery low then critical, RTK then all
    GPS) count once."""
    rtk_max_age_s: float = 0.5
    """Age of the last usable RTK fix beyond which RTK counts as lost, s (five missed 10 Hz fixes)."""
    rtk_reject_limit: int = 20
    """RTK fixes rejected by the filter's innovation gate in a row that make RTK invalid (2 s at 10 Hz:
    longer than all but one multipath jump in 150 at `rtk_multipath_s`)."""
    backup_max_age_s: float = 1.5
    """Age of the last backup-GPS fix beyond which every GPS counts as lost, s (the uBlox runs at 5 Hz)."""
    battery_confirm_s: float = 1.0
    """Time the measured voltage must stay below a threshold to confirm it (load transients sag briefly), s."""
    landing_speed_mps: float = 1.0
    """Descent rate of safety landing and safety descending."""
    control_hz: float = 50.0


@dataclass(frozen=True)
class AvoidanceParams:
    """`--avoid nmpc`: when drones give way and how (`onboard.nmpc.fleet`; reasons per field)."""

    horizon: int = 20
    """NMPC steps: 2 s, enough to stop from the show's 6 m/s at 3 m/s^2 (6 m) within the horizon."""
    dt_s: float = 0.1
    """NMPC sampling time: every fifth 50 Hz control step, on a UTC grid shared by the fleet."""
    margin_m: float = 0.3
    """Added to `safety.min_separation` for the constraint: the cascade follows a plan to about 0.1 m
    in 4 m/s wind, the rest is for gusts and the one-tick-old neighbour plans."""
    sampling_margin_m: float = 0.05
    """The chord between samples: (v dt)^2 / (8 d) is 0.015 m at 6 m/s closing speed and d = 3 m."""
    activation_m: float = 2.0
    """A drone considers a neighbour whose predicted path comes within the constraint distance plus
    this; further ones take no neighbour slot."""
    off_plan_m: float = 0.5
    """A drone further than this from its reference is off its plan (it broadcasts, and keeps clear of
    the others' compiled paths): five times the emulator's worst tracking error in 4 m/s wind."""
    tracking_time_s: float = 0.44
    """How fast an on-plan drone's tracking error fades in the predictions: 1 / (zeta w) of the
    RPT loop (zeta 0.9, w 2.5 rad/s)."""
    slots: int = 4
    """Neighbours one NMPC avoids at once (the nearest); more cost solve time, rarely matter."""
    release_s: float = 1.0
    """An engaged drone with nobody near for this long and back on its path disengages."""
    rejoin_m: float = 0.05
    """Back on its path: plan within this of the reference, in m and m/s."""
    replan_m: float = 0.5
    """A plan restarts from the estimate when the drone is further than this from it."""
    floor_m: float = 0.0
    """Lowest predicted height."""
    solver: str = "ipopt"
    """NMPC solver ("ipopt" or "sqpmethod"). SQP with CasADi's qrqp solves the study's steps in 2.4-3.5 ms
    against IPOPT's 4.5-7, but failed on 27 of the crossing's steps and let the UAVs collide (qrqp is
    an active-set method for convex QPs; the distance constraint is not convex): IPOPT it is."""
    max_iter: int = 150
    """IPOPT iterations per solve: a cold start far from the solution (a drone rejoining its path
    after a stall) can need 30-80; a warm-started tick 1-5."""
    penalty: float = 100.0
    """Exact penalty of the soft constraint, per m^2 per step (the constraint's multiplier is about
    20 per step when a drone is held 3 m off its reference)."""
    always: bool = False
    """Every drone on its path flies its NMPC plan all the time, not only near a drone off its plan
    (the paper's architecture; costs one solve per drone per tick). Whom it avoids is the same: drones
    on their plans keep to the compiled separation, which is below the constraint's distance (3.15 m
    against 3.35 m in the bundled show), so holding them to it fought every formation: 34 ms a solve
    and 39 of 1600 solves failed when tried."""
