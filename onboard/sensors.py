"""The drone's sensors as its autopilot sees them: readings made from the true state, never the truth itself.

One `SensorSuite` serves a fleet (rows of arrays). Each sensor has the error
sources of `params.SensorParams` (noise, bias and its drift, latency,
outliers, dropouts, start-up time) and the hardware faults of `faults`
(a receiver that stops, an IMU that goes silent or sticks or reads wrong).
Everything the autopilot decides is made from these outputs:

- two accelerometers (IMU 1 primary, IMU 2 secondary): body-frame specific
  force with a turn-on bias, a random-walk drift and white noise (paper
  eq. 2, a_IMU = a - b - w);
- the attitude estimate: true roll and pitch plus a constant calibration
  error and white noise;
- the RTK receiver at 10 Hz: position and Doppler velocity of `rtk_latency_s`
  ago, with fix type (MAVLink GPS_FIX_TYPE: 0 none, 3 3-D, 6 RTK fixed),
  EPH and EPV as a receiver reports them; before its first fix and without
  corrections it gives a 3-D fix metres off; multipath jumps add an error the
  receiver does not know of (its EPH stays small: an outlier the filter must
  catch);
- the backup GPS (uBlox) at 5 Hz: a wandering bias of metres (which the autopilot learns against RTK
  while RTK holds: `calibrate_backup`);
- barometer, magnetometer and the battery voltage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._masks import all_, any_
from .params import SensorParams

FIX_NONE, FIX_3D, FIX_RTK = 0, 3, 6
"""Fix types as MAVLink's GPS_FIX_TYPE numbers them (no fix, 3-D fix, RTK fixed)."""
IMU_OK, IMU_SILENT, IMU_STUCK, IMU_BIASED = 0, 1, 2, 3
"""Hardware states of an IMU: working, no reading (zeros), reading frozen, reading wrong by a step bias."""
BACKUP_HZ = 5.0
BACKUP_ERROR_FACTOR = 2.0
"""The backup GPS's error bound in `SensorParams.backup_pos_noise`s (see `backup_error_bound_m`)."""
BACKUP_WHITE_M = 0.3
"""White noise of a backup-GPS fix per axis, m (on top of its wandering bias)."""
BACKUP_WALK_M = 0.02
"""Random-walk step of the backup GPS's bias per fix and axis, m (it wanders by this at each 5 Hz fix)."""
BACKUP_CAL_TAU_S = 10.0
"""Time constant of the autopilot's running estimate of the backup GPS's offset while RTK holds, s."""
BACKUP_CAL_MIN_FIXES = 10
"""Backup fixes compared with an RTK-held estimate before the offset estimate is used (2 s at 5 Hz)."""
BLOCK_DRAWS = 256
"""Draws of a sensor's noise made at once (one generator call per block, not per reading)."""
_EPH_RTK, _EPV_RTK = 0.014, 0.025
_EPH_3D, _EPV_3D = 1.8, 3.0


def backup_error_bound_m(params: SensorParams) -> float:
    """How far off (horizontally) a drone navigating on the backup GPS may be, m: the bound the compiled
    contingency plan allows for (`choreography.contingency.routes.BACKUP_GPS_ERROR_M`, which a test keeps
    equal to this for the default sensors).

    The receiver's error is a bias drawn per axis with standard deviation `backup_pos_noise` / sqrt(2)
    (`backup_pos_noise` horizontally in all), wandering slowly, plus white noise the filter averages out;
    twice `backup_pos_noise` holds the bias with probability 1 - exp(-4), about 98%. That is the raw
    receiver's bound: the autopilot also learns the bias against RTK while RTK holds (`calibrate_backup`)
    and, once RTK is lost, flies on fixes decimetres off (`calibrated_backup_var`), so the plan's bound is a
    margin for a receiver whose bias was never learnt or has walked away since.

    Args:
        params: the sensors' parameters.
    """
    return BACKUP_ERROR_FACTOR * params.backup_pos_noise


def calibrate_backup(offset: np.ndarray, count: np.ndarray, fix_p: np.ndarray, est_p: np.ndarray,
                     mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One step of the autopilot's estimate of the backup GPS's offset (its bias) while RTK holds.

    While the estimate rides on RTK (centimetres), each backup fix minus the estimate is the receiver's
    bias plus its white noise: a running mean over the first fixes, then an exponential average of time
    constant `BACKUP_CAL_TAU_S`, follows the slowly wandering bias to a few centimetres (the white noise
    averaged over 2 tau x 5 Hz fixes, the walk over tau). When RTK is lost, the backup fixes minus this
    offset carry only the white noise and the walk since (`calibrated_backup_var`), not the metres of
    bias that `backup_error_bound_m` allows for.

    Args:
        offset: (N, 3) the offset estimate so far, m.
        count: (N,) fixes it is made of.
        fix_p: (N, 3) the backup fixes, m (rows outside `mask` are ignored).
        est_p: (N, 3) the estimate's positions at the fixes, m.
        mask: (N,) bool: drones with a fix now and an estimate on RTK.

    Returns:
        (offset, count) updated.
    """
    k = count + mask.astype(count.dtype)
    gain = np.where(mask, np.maximum(1.0 / np.maximum(k, 1), 1.0 / (BACKUP_CAL_TAU_S * BACKUP_HZ)), 0.0)
    return offset + gain[:, None] * np.where(mask[:, None], fix_p - est_p - offset, 0.0), k


def calibrated_backup_var(params: SensorParams, count: np.ndarray, since_s: np.ndarray) -> np.ndarray:
    """(N,) variance per axis of a backup fix corrected by the offset estimate (`calibrate_backup`), m^2.

    The fix's white noise, the estimate's own error (the white noise averaged over its fixes, the walk
    over its time constant) and the bias's walk since the last comparison; an estimate of fewer than
    `BACKUP_CAL_MIN_FIXES` fixes, or one that has walked as far as the bias itself, is worth nothing and
    the raw receiver's `backup_pos_noise` ** 2 is returned.

    Args:
        params: the sensors' parameters.
        count: (N,) fixes the offset estimate is made of.
        since_s: (N,) time since the last comparison (RTK lost that long ago), s.
    """
    fixes = np.maximum(count, 1)
    n_avg = np.minimum(fixes, 2.0 * BACKUP_CAL_TAU_S * BACKUP_HZ)
    own = BACKUP_WHITE_M ** 2 / n_avg + BACKUP_WALK_M ** 2 * BACKUP_CAL_TAU_S * BACKUP_HZ / 2
    var = BACKUP_WHITE_M ** 2 + own + BACKUP_WALK_M ** 2 * np.maximum(since_s, 0.0) * BACKUP_HZ
    raw = params.backup_pos_noise ** 2
    return np.where((count >= BACKUP_CAL_MIN_FIXES) & (var < raw), var, raw)


class _Draws:
    """Random draws of a fixed shape made `BLOCK_DRAWS` at a time; `next()` gives the next one.

    Args:
        draw: the generator's method, called with a size (`standard_normal`, `random`).
        shape: one draw's shape.
    """

    def __init__(self, draw, shape: tuple[int, ...]):
        self.draw, self.shape = draw, shape
        self._k = BLOCK_DRAWS
        self._block = np.empty((0,) + shape)

    def next(self) -> np.ndarray:
        """The next draw, of `shape` (a view into the block: read it, do not keep it)."""
        if self._k == BLOCK_DRAWS:
            self._block = self.draw((BLOCK_DRAWS,) + self.shape)
            self._k = 0
        self._k += 1
        return self._block[self._k - 1]


@dataclass(frozen=True)
class GpsFix:
    """What a GPS receiver delivered this control step (rows without `has` carry no data)."""

    has: np.ndarray
    """(N,) bool: a solution arrived now."""
    p: np.ndarray
    """(N, 3) position, m, show frame."""
    v: np.ndarray
    """(N, 3) velocity, m/s (zeros where the receiver gives none)."""
    fix_type: np.ndarray
    """(N,) int, FIX_* (of the last solution, or FIX_NONE)."""
    eph: np.ndarray
    """(N,) the receiver's own horizontal error estimate, m (1 sigma)."""
    epv: np.ndarray
    """(N,) the receiver's own vertical error estimate, m."""


class SensorSuite:
    """The sensors of a fleet.

    Args:
        n: drones.
        params: sensor parameters.
        rng: the run's generator (the suite draws its own stream from it).
        dt: control period, s (the rate readings are made at).
    """

    def __init__(self, n: int, params: SensorParams, rng: np.random.Generator, dt: float):
        self.n, self.p, self.dt = n, params, dt
        self.rng = np.random.default_rng(rng.integers(2 ** 63))
        r = self.rng
        self.imu_bias = r.normal(0, params.accel_bias, (2, n, 3))
        self.imu_state = np.zeros((2, n), dtype=int)
        self.imu_step_bias = np.zeros((2, n, 3))
        self.imu_last = np.zeros((2, n, 3))
        self.att_bias = np.radians(r.normal(0, params.attitude_bias_deg, (n, 2)))
        self.t = 0.0
        self.rtk_ready_at = r.uniform(*params.rtk_fix_after_s, n)
        self.rtk_powered = np.ones(n, dtype=bool)
        self.corrections = np.ones(n, dtype=bool)
        self.multipath = np.zeros((n, 3))
        self.multipath_until = np.full(n, -np.inf)
        self.standalone_bias = r.normal(0, params.backup_pos_noise / math.sqrt(2), (n, 3)) * [1, 1, 1.5]
        self.backup_powered = np.ones(n, dtype=bool)
        self.backup_bias = r.normal(0, params.backup_pos_noise / math.sqrt(2), (n, 3)) * [1, 1, 1.5]
        self.baro_bias = r.normal(0, 0.5, n)
        self._lag_max = max(0, int(round((params.rtk_latency_s + params.rtk_latency_jitter_s) / dt)))
        self._lag_min = max(0, int(round((params.rtk_latency_s - params.rtk_latency_jitter_s) / dt)))
        self._ring = np.zeros((self._lag_max + 1, 2, n, 3))
        """The true position and velocity of the last lag_max + 1 steps, a ring indexed by step."""
        self._step = 0
        self._rtk_every = max(1, int(round(1.0 / (params.rtk_hz * dt))))
        self._backup_every = max(1, int(round(1.0 / (BACKUP_HZ * dt))))
        zeros = np.zeros((n, 3))
        zeros.flags.writeable = False
        self._imu_z = _Draws(r.standard_normal, (4, n, 3))  # both IMUs' bias walk, then their white noise
        self._att_z = _Draws(r.standard_normal, (n, 2))
        self._volt_z = _Draws(r.standard_normal, (n,))
        self._rtk_z = _Draws(r.standard_normal, (5, n, 3))  # standalone walk, fixed noise, standalone noise, velocity,
        self._rtk_u = _Draws(r.random, (3, n))              # EPH jitter; uniforms: latency, dropout, multipath start
        self._rtk_scale = np.array([params.rtk_pos_noise, params.rtk_pos_noise, params.rtk_pos_noise_z])
        self._rows = np.arange(n)
        self._nothing = GpsFix(np.zeros(n, dtype=bool), zeros, zeros, np.zeros(n, dtype=int), np.full(n, np.inf),
                               np.full(n, np.inf))
        """What a receiver delivers between its solutions (read-only, shared)."""

    # ------------------------------------------------------------------ inertial

    def imu(self, f_body: np.ndarray) -> np.ndarray:
        """Both accelerometers' readings of the true specific force.

        Args:
            f_body: (N, 3) true specific force, body frame, m/s^2.

        Returns:
            (2, N, 3) readings of IMU 1 and IMU 2, m/s^2.
        """
        p = self.p
        z = self._imu_z.next()
        self.imu_bias += (p.accel_bias_walk * math.sqrt(self.dt)) * z[0:2]
        out = f_body[None] - self.imu_bias - p.accel_noise * z[2:4]
        if any_(self.imu_state):
            st = self.imu_state[:, :, None]
            out = np.where(st == IMU_SILENT, 0.0, out)
            out = np.where(st == IMU_STUCK, self.imu_last, out)
            out = np.where(st == IMU_BIASED, out + self.imu_step_bias, out)
        self.imu_last = out
        return out

    def attitude(self, att: np.ndarray) -> np.ndarray:
        """(N, 2) roll and pitch estimates, rad, of the true (N, 2) attitude."""
        return att + self.att_bias + math.radians(self.p.attitude_noise_deg) * self._att_z.next()

    def magnetometer(self) -> np.ndarray:
        """(N, 3) unit-field readings with direction noise (the vehicle points along the show x axis)."""
        return np.array([1.0, 0.0, 0.0]) + self.rng.normal(0, math.radians(self.p.mag_noise_deg), (self.n, 3))

    def barometer(self, z: np.ndarray) -> np.ndarray:
        """(N,) altitude readings of the true (N,) altitude, m."""
        return z + self.baro_bias + self.rng.normal(0, self.p.baro_noise, self.n)

    def voltage(self, v: np.ndarray) -> np.ndarray:
        """(N,) measured battery voltage of the true (N,) loaded voltage, V."""
        return v + self.p.voltage_noise_v * self._volt_z.next()

    # ------------------------------------------------------------------ satellite

    def advance(self, t: float, p: np.ndarray, v: np.ndarray) -> None:
        """Note the true state at emulation time t (s since the start), for the receivers' latency.

        Args:
            t: time since the emulation started, s.
            p: (N, 3) true position, m.
            v: (N, 3) true velocity, m/s.
        """
        self.t = t
        slot = self._step % len(self._ring)
        self._ring[slot, 0], self._ring[slot, 1] = p, v
        self._step += 1

    def rtk(self) -> GpsFix:
        """The RTK receiver's output this step (a solution every 1 / rtk_hz, `rtk_latency_s` old)."""
        p, r, n = self.p, self.rng, self.n
        if (self._step - 1) % self._rtk_every or not self._step:
            return self._nothing
        # Each drone's fix describes it some latency ago: the nominal one plus this fix's jitter.
        u, z = self._rtk_u.next(), self._rtk_z.next()
        lag = np.minimum(self._lag_min + (u[0] * (self._lag_max - self._lag_min + 1)).astype(int), self._step - 1)
        slots = (self._step - 1 - lag) % len(self._ring)
        p_true, v_true = self._ring[slots, 0, self._rows], self._ring[slots, 1, self._rows]
        fixed = self.corrections & (self.t >= self.rtk_ready_at)
        has = self.rtk_powered & (u[1] > p.rtk_dropout)
        # Multipath: jumps start at random, last an exponential time, and the receiver does not flag them.
        start = (u[2] < p.rtk_multipath_rate_hz / p.rtk_hz) & (self.t >= self.multipath_until)
        if any_(start):
            k = np.nonzero(start)[0]
            self.multipath[k] = r.normal(0, p.rtk_multipath_m, (len(k), 3)) * [1, 1, 0.5]
            self.multipath_until[k] = self.t + r.exponential(p.rtk_multipath_s, len(k))
        self.standalone_bias += 0.02 * z[0]
        if all_(fixed):
            pos = p_true + z[1] * self._rtk_scale
            if any_(self.t < self.multipath_until):
                pos += np.where((self.t < self.multipath_until)[:, None], self.multipath, 0.0)
            vel = v_true + p.rtk_vel_noise * z[3]
        else:
            jump = np.where((self.t < self.multipath_until)[:, None], self.multipath, 0.0)
            pos = np.where(fixed[:, None], p_true + z[1] * self._rtk_scale + jump,
                           p_true + self.standalone_bias + 0.3 * z[2])
            vel = v_true + p.rtk_vel_noise * z[3] * np.where(fixed, 1.0, 3.0)[:, None]
        fix_type = np.where(has, np.where(fixed, FIX_RTK, FIX_3D), FIX_NONE)
        jitter = 1 + 0.1 * z[4, :, 0]
        eph = np.where(has, np.where(fixed, _EPH_RTK, _EPH_3D) * jitter, np.inf)
        epv = np.where(has, np.where(fixed, _EPV_RTK, _EPV_3D) * jitter, np.inf)
        return GpsFix(has, pos, vel, fix_type, eph, epv)

    def backup(self) -> GpsFix:
        """The backup receiver's output this step (5 Hz, metres off, no velocity)."""
        n = self.n
        if (self._step - 1) % self._backup_every or not self._step:
            return self._nothing
        zeros = np.zeros((n, 3))
        self.backup_bias += self.rng.normal(0, BACKUP_WALK_M, (n, 3))
        pos = (self._ring[(self._step - 1) % len(self._ring), 0] + self.backup_bias
               + self.rng.normal(0, BACKUP_WHITE_M, (n, 3)))
        has = self.backup_powered.copy()
        return GpsFix(has, pos, zeros, np.where(has, FIX_3D, FIX_NONE), np.where(has, _EPH_3D, np.inf),
                      np.where(has, _EPV_3D, np.inf))
