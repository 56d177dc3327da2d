"""The emulated autopilots of a fleet, vectorised: the one place that wires and advances them.

Per drone: the quadrotor model (`dynamics`, RK4 at 200 Hz), two IMUs, RTK and
backup GPS, barometer and compass (`SensorParams`), the paper's Kalman filter
(`ekf`, 50 Hz process, 10 Hz RTK), the RPT + dynamic-inversion cascade
(`rpt`, 50 Hz), the battery (`battery`), the mission state machine (paper
6.4, Fig. 20, Table 1) and the safety matrix (Table 2, 7.2.1-7.2.3, 7.3.1).
Every drone is one row of the state arrays, so one step advances the whole
fleet at numpy speed.

Timeline: `takeoff(h, t1, n, t2)` with UTC t1 and t2 per drone clock. At t1
the drone follows the compiled take-off (blending its actual start position
into its pad's: the automatic offset adjustment of 6.1.1); when the take-off
ends it holds at the rendezvous point until t2; then it flies the compiled
path at show time take-off end + (utc - t2), back over its pad (return home)
and down (land, landed).

Safety matrix: precautions are not recoverable and the higher one wins
(terminated > safety landing / safety descending > return home):

| cause | precaution |
|---|---|
| RC lost; battery low or critical; attitude beyond 45 deg; tracking error over the limit; high-level crash; IMU reading stuck | safety landing |
| all GPS lost (RTK and backup) | safety descending (IMU + barometer) |
| GCS link silent over 10 s; soft geofence; RTK lost (backup GPS takes over) | return home on the stored route |
| both IMUs failed; hard geofence | terminated |
| primary IMU failed | the secondary takes over, the show goes on |

(battery low is taken as a safety landing, as in paper Table 2.)

Routes (paper 7.2.2): return home and safety landing fly the show's compiled
contingency plan (`choreography.showfile.plan`): from the abort the drone
keeps flying the show until its window's departure, then the stored route
(a piecewise polynomial, the same the compiler proved), on a route clock
that starts at the abort's show time and runs with true time (so an abort
during the rendezvous hold, where the show clock stands still, still moves).
A return home enters `land` when its route's final descent starts. A safety
landing taken before the drone has left the show takes the landing route of
the instant; one taken after it left on a return route keeps that route (the
only path proven from there) and only the mode changes. After the landing
has started the show's own landing is the way down. Safety descending (no
GPS) cannot navigate: it brakes on its IMU and descends where it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from choreography.showfile import POLY_ORDER, Show, route_trajectory

from ._masks import all_ as _all, any_ as _any
from .battery import step_battery
from .detection import STUCK_SAMPLES, GpsMonitor, ImuMonitor, count_repeats, silent
from .dynamics import FleetIntegrator, integrate, rotation, world_to_body
from .ekf import (CHI2_GATE, ZUPT_STD_MPS, filter_noise, fix_steps, kf_init, kf_predict, kf_update,
                  kf_update_gated, nis)
from .faults import Fault
from .flown import FlownSeparation
from .geofence import CONFIRM_SAMPLES, outside, update_counts
from .params import (G, AirframeSpread, AvoidanceParams, BatteryParams, ControlParams, SensorParams, VehicleParams,
                     draw_airframes)
from .preflight import HORIZON_SAMPLES, preflight_check
from .reference import FleetReference, RouteTable
from .rpt import invert, rpt_control
from .sensors import (FIX_RTK, IMU_BIASED, IMU_SILENT, IMU_STUCK, SensorSuite, calibrate_backup,
                      calibrated_backup_var)
from .turbulence import dryden_step, wind_axes

ORIGIN_TOLERANCE_M = 0.5
"""Largest distance (horizontal, and in height) between a received origin and the show's, m."""
HEADING_TOLERANCE_DEG = 0.5
"""Largest difference between a received heading and the show's, deg."""

MODES = ("standby", "takeoff", "rendezvous", "hold", "path", "return_home", "land", "landed",
         "safety_landing", "safety_descending", "terminated", "position_hold")
M = {name: i for i, name in enumerate(MODES)}
JUMP_FLOOR_M = 0.02
"""The estimate's own motion error between two RTK fixes (0.1 s of IMU propagation), m: the floor of the
multipath step test's noise."""
RANK = {"return_home": 1, "safety_landing": 2, "safety_descending": 2, "terminated": 3}
_AIRBORNE = {M["takeoff"], M["rendezvous"], M["hold"], M["path"], M["return_home"], M["land"],
             M["safety_landing"], M["safety_descending"], M["terminated"], M["position_hold"]}


WATCHDOGS = ("gcs", "rc", "highlevel", "lowlevel")
"""The heartbeats watched, in the order of `Fleet.beats` rows."""
CAUSE_GROUPS = ("imu", "gps", "battery", "link", "rc", "highlevel", "lowlevel", "geofence", "control")
"""Roots of precaution causes: a second cause escalates to termination only from another root (7.2.2)."""
_G = {name: i for i, name in enumerate(CAUSE_GROUPS)}
LAND_SPEED_MPS = 0.25
"""Estimated speed under which a landing drone may be down, m/s."""
LAND_THRUST_G = 0.7
"""Commanded thrust (in g) under which a landing drone may be down: it pushes down and does not move."""
LAND_DETECT_S = 0.5
"""How long both must hold for the land detector to stop the motors, s."""
TURBULENCE_EVERY = 5
"""Control periods per turbulence update (10 Hz: the Dryden filters' time constants L / V are over 0.7 s)."""
_NORM_BLOCKS = np.array([0, 3, 6])
"""Column blocks of the (N, 9) tracking difference: true position, true velocity, estimated position."""
_G_UP = np.array([0.0, 0.0, G])
_BRAKE_GAIN = 1.0
"""1/s: the horizontal velocity damping of a safety descent (no GPS: the IMU's velocity estimate)."""
_FLAG_WEIGHTS = 2.0 ** np.arange(16)
"""Bit values of the status word's 16 flags (a float matmul with booleans is exact here)."""


def _table(*names: str) -> np.ndarray:
    """Boolean lookup by mode index (`_table(...)[mode]`): much cheaper than np.isin per step."""
    t = np.zeros(len(MODES), dtype=bool)
    t[[M[n] for n in names]] = True
    return t


_T_AIRBORNE = _table(*(MODES[i] for i in _AIRBORNE))
_T_FLYING = _table(*(MODES[i] for i in _AIRBORNE - {M["terminated"]}))
_T_COMPILED = _table("takeoff", "hold", "path")
_T_HOMEWARD = _table("return_home", "land")
_T_LEGS = _table("return_home", "land", "safety_landing", "safety_descending", "position_hold")
_T_LANDING = _table("land", "safety_landing", "safety_descending")
_T_TO_HOLD = _table("takeoff", "hold")
_T_COMPILED_FLIGHT = _table("takeoff", "rendezvous", "hold", "path")
_T_WATCHED = _table("hold", "path", "return_home")
_T_MOTORS_OFF = ~_T_AIRBORNE | _table("terminated")
_LEG_MODES = set(np.nonzero(_T_LEGS)[0].tolist())


@dataclass(frozen=True)
class FleetConfig:
    """Everything a fleet run depends on besides the show."""

    wind_mps: float = 0.0
    """Constant wind speed; its direction is drawn from the seed."""
    wind_vector: tuple[float, float, float] | None = None
    """Constant wind as a vector, m/s (overrides wind_mps and its drawn direction)."""
    turbulence: bool = True
    """Dryden low-altitude turbulence around the mean wind (`turbulence`), its intensity from the wind speed."""
    seed: int = 0
    faults: tuple[Fault, ...] = ()
    vehicle: VehicleParams = VehicleParams()
    battery: BatteryParams = BatteryParams()
    sensors: SensorParams = SensorParams()
    control: ControlParams = ControlParams()
    airframe: AirframeSpread = AirframeSpread()
    placement_error_m: float | None = None
    """Standard deviation of where a drone is put down around its pad, m (corrected during take-off from
    the estimate); None: the show's `takeoff.placement_error`."""
    clock_error_ms: float = 1.0
    """Standard deviation of each drone's disciplined UTC error."""
    avoid: str = "none"
    """Online avoidance: "none", or "nmpc" (drones give way to a drone off its plan, `onboard.nmpc.fleet`)."""
    avoidance: AvoidanceParams = AvoidanceParams()


class Fleet:
    """Emulated autopilots for some drones of a show.

    Args:
        show: the compiled show.
        drones: drone numbers (from 1) to fly.
        config: run configuration.
        t1_utc: UTC (s, true time) of take-off; inf: none scheduled yet (see `schedule`).
        t2_utc: UTC of the path start (>= t1 + the show's take-off time).
        start_utc: UTC the emulation starts at (default three seconds before t1).
    """

    def __init__(self, show: Show, drones: list[int], config: FleetConfig, t1_utc: float, t2_utc: float,
                 start_utc: float | None = None):
        if math.isfinite(t1_utc) and t2_utc < t1_utc + show.segments.takeoff_end_s - 1e-9:
            raise ValueError(f"t2 must leave the take-off its {show.segments.takeoff_end_s:.1f} s after t1")
        self.show = show
        self.cfg = config
        self.ids = np.asarray(drones, dtype=int)
        self.idx = self.ids - 1
        n = len(self.ids)
        self.n = n
        rng = np.random.default_rng(config.seed)
        self.rng = rng
        self.ref = FleetReference(show, self.idx)
        self.pads = show.home[self.idx].astype(float)
        self.t1, self.t2 = t1_utc, t2_utc
        seg = show.segments
        self.seg = seg
        self.dt_phys = 1.0 / config.vehicle.physics_hz
        self.dt_ctrl = 1.0 / config.control.control_hz
        # By default ten seconds of standby before t1: the receivers' first RTK fix (up to 4 s) and the
        # pre-flight samples (1.2 s).
        self.t = start_utc if start_utc is not None else t1_utc - 10.0
        # Truth.
        # Truth (the emulator's side: nothing onboard reads these).
        self.x = np.zeros((n, 9))
        """(N, 9) true state: position, velocity, roll, pitch, the motors' thrust (`dynamics`)."""
        placement = config.placement_error_m if config.placement_error_m is not None else show.placement_error_m
        self.start = self.pads + np.column_stack([rng.normal(0, placement, (n, 2)), np.zeros(n)])
        self.x[:, 0:3] = self.start
        self.on_ground = np.ones(n, dtype=bool)
        self.airframe = draw_airframes(n, config.vehicle, config.airframe, rng)
        self._integrator = FleetIntegrator(self.airframe, n, 9) if n > 1 else None
        """`dynamics.integrate` for this fleet's airframes with its work arrays kept (one drone: the float path)."""
        self.alpha = config.vehicle.thrust_efficiency * self.airframe.mass_ratio
        """(N,) thrust efficiency as flown: the nominal one over the drone's mass difference (and any fault)."""
        self.soc = np.full(n, 1.0)
        self.voltage = np.full(n, 25.2)
        wind_dir = rng.uniform(0, 2 * math.pi)
        self.wind_const = (np.asarray(config.wind_vector, dtype=float) if config.wind_vector is not None
                           else config.wind_mps * np.array([math.cos(wind_dir), math.sin(wind_dir), 0.0]))
        self.w20 = float(np.linalg.norm(self.wind_const)) if config.turbulence else 0.0
        """Mean wind speed taken as the Dryden model's W20, m/s (0: no turbulence)."""
        self.turb = np.zeros((n, 5))
        self.turb_axes = wind_axes(self.wind_const)
        self.flown = FlownSeparation()
        """Closest approach of two airborne drones as flown (true positions, 10 Hz)."""
        self.gust = np.zeros((n, 3))
        self._air = self.wind_const + self.gust
        """(N, 3) the air's velocity at each drone (mean wind and turbulence; held between updates), m/s."""
        self.gust_fault_until = np.full(n, -np.inf)
        self.gust_fault = np.zeros((n, 3))
        self.clock_off = rng.normal(0, config.clock_error_ms / 1000.0, n)
        # Sensors and what is made of them onboard.
        s = config.sensors
        self.t0 = self.t
        self.sensors = SensorSuite(n, s, rng, self.dt_ctrl)
        self.imu_mon = ImuMonitor(n)
        self.gps_mon = GpsMonitor(n, self.t)
        self.accel_hist: list[np.ndarray] = []
        self.mag_hist: list[np.ndarray] = []
        self.rtk_ok = np.zeros(n, dtype=bool)
        """(N,) RTK usable, as detected (fix type, fix age, the gate's verdicts)."""
        self.backup_ok = np.zeros(n, dtype=bool)
        """(N,) backup GPS usable, as detected (fix age)."""
        self.att_est = np.zeros((n, 2))
        self.v_meas = np.full(n, 25.2)
        """(N,) measured battery voltage, V."""
        self.v_below_since = np.full((2, n), np.inf)
        """(2, N) since when the measured voltage has been below the low / the critical threshold, s."""
        self._v_limits = np.array([[config.battery.low_v], [config.battery.critical_v]])
        # Estimation and control: no estimate until the first RTK-fixed solution (eq. 10's x(-1)).
        self.kf_q, self.kf_r = filter_noise(s.accel_noise, math.radians(s.attitude_noise_deg), s.accel_bias_walk,
                                            (s.rtk_pos_noise, s.rtk_pos_noise_z), s.rtk_vel_noise, self.dt_ctrl)
        self.kf_p0 = np.concatenate([self.kf_r[0:3], self.kf_r[3:6], np.full(3, s.accel_bias ** 2)])
        self.kf_valid = np.zeros(n, dtype=bool)
        self.kf_x = np.zeros((n, 9))
        self.kf_p = np.repeat(np.diag(self.kf_p0)[None], n, axis=0)
        self._kf_lag = max(0, int(round(s.rtk_latency_s / self.dt_ctrl))) if s.rtk_latency_compensated else 0
        self._kf_hist: list[np.ndarray] = []
        self.fix_prev_y = np.zeros((n, 3))
        """(N, 3) the last RTK fix's position, m, and the estimate just after it (`fix_prev_x`)."""
        self.fix_prev_x = np.zeros((n, 3))
        self.fix_prev_ok = np.zeros(n, dtype=bool)
        self.jump_offset = np.zeros((n, 3))
        """(N, 3) the multipath offset the fix sequence has stepped by and not stepped back from, m."""
        self.backup_offset = np.zeros((n, 3))
        """(N, 3) the backup GPS's offset (bias) as learnt against the RTK-held estimate, m (`calibrate_backup`)."""
        self.backup_cal_n = np.zeros(n, dtype=int)
        """(N,) backup fixes the offset estimate is made of."""
        self.backup_cal_at = np.full(n, -np.inf)
        """(N,) when the offset estimate was last compared with RTK, s."""
        self.start_est = np.zeros((n, 3))
        """(N, 3) estimated position at t1: where the take-off's offset adjustment starts from."""
        self.integral = np.zeros((n, 3))
        self.u = np.zeros((n, 3))
        self.u_frozen = np.zeros((n, 3))
        # Mission and safety.
        self.mode = np.full(n, M["standby"])
        self.rank = np.zeros(n, dtype=int)
        self.preflight_ok = np.zeros(n, dtype=bool)
        self.preflight_why = [f"horizon: 0 of {HORIZON_SAMPLES} samples collected"] * n
        """The first failed pre-flight check of each drone ("ok" once passed)."""
        self.origin_error: list[str | None] = [None] * n
        """Why each drone's origin sync did not match its show (None: matched, or none received)."""
        # The watchdogs, one row each: the GCS link, the RC receiver's frames, the high-level autopilot's
        # 50 Hz heartbeat (watched by the low level) and the low-level's (watched by the high level).
        self.beats = np.full((len(WATCHDOGS), n), self.t)
        """(4, N) when each watchdog last heard its source, s (rows `WATCHDOGS`)."""
        self.beating = np.ones((len(WATCHDOGS), n), dtype=bool)
        """(4, N) whether each source reaches its watchdog this step (the world's side: faults clear it)."""
        self._timeouts = np.array([[config.control.gcs_timeout_s], [config.control.rc_timeout_s],
                                   [config.control.highlevel_timeout_s], [config.control.lowlevel_timeout_s]])
        self.link_ok = self.beating[0]
        """(N,) batch runs: the GCS heartbeat reaches the drone (live drones hear it through the link)."""
        self.rc_signal = self.beating[1]
        self.hl_running = self.beating[2]
        self.ll_running = self.beating[3]
        self.link_cut = np.zeros(n, dtype=bool)
        """(N,) link_loss: the drone's radios hear nothing, whatever the ground sends."""
        self.hl_input_stuck = np.zeros(n, dtype=bool)
        self.hl_last = np.full((n, 3), np.nan)
        """(N, 3) the high-level's last input (the position estimate; NaN while there is none)."""
        self.hl_repeats = np.zeros(n, dtype=int)
        self.rc_ok = np.ones(n, dtype=bool)
        """(N,) RC frames heard within the timeout, as detected."""
        self.highlevel_ok = np.ones(n, dtype=bool)
        """(N,) the high-level autopilot's heartbeat and input healthy, as detected."""
        self.cause_t = np.full((n, len(CAUSE_GROUPS)), np.inf)
        """(N, groups) when each root of a precaution cause was first seen, s."""
        self.soft_count = np.zeros(n, dtype=int)
        self.hard_count = np.zeros(n, dtype=int)
        self.track_count = np.zeros(n, dtype=int)
        self.leg_p0 = np.zeros((n, 3))
        self.leg_p1 = np.zeros((n, 3))
        self.leg_t0 = np.zeros(n)
        self.leg_T = np.ones(n)
        # Contingency routes (module docstring): kind -1 none, 0 return, 1 landing, 2 the show's own landing.
        self.routes = RouteTable(n)
        self.route_kind = np.full(n, -1)
        self.route_abort_show = np.zeros(n)
        """Show time of the abort: the route clock's origin, s."""
        self.route_abort_true = np.zeros(n)
        """True time of the abort, s."""
        self.route_depart = np.full(n, np.inf)
        """Route clock at which the route leaves the show, s."""
        self.route_land = np.full(n, np.inf)
        """Route clock at which its final descent starts, s."""
        self.route_end = np.full(n, np.inf)
        """Route clock at which it ends (on the ground), s."""
        self.landed_final = np.zeros(n, dtype=bool)
        self.land_since = np.full(n, np.inf)
        self.f_body = np.tile([0.0, 0.0, G], (n, 1))
        """(N, 3) true specific force over the last control period, body frame, m/s^2 (what the IMUs sense)."""
        self.events = [[] for _ in range(n)]
        # Tracking statistics over the path phase.
        self.err_sq = np.zeros(n)
        self.err_n = np.zeros(n)
        self.err_max = np.zeros(n)
        self.verr_max = np.zeros(n)
        self.track_err = np.zeros(n)
        self.stuck_until = np.full(n, -np.inf)
        """True time until which a stuck drone holds where it was (the `stuck` fault), s."""
        self.stuck_at = np.zeros((n, 3))
        self._faults = sorted(config.faults, key=lambda f: f.t_s)
        self._next_fault = 0
        self._gusts = False
        self._step = 0
        self.avoidance = None
        """The online avoidance (`onboard.nmpc.fleet.FleetAvoidance`) when `config.avoid` is "nmpc"."""
        if config.avoid == "nmpc":
            from .nmpc.fleet import FleetAvoidance

            self.avoidance = FleetAvoidance(self.ids, show.min_separation_m, config.avoidance, config.vehicle)
        elif config.avoid != "none":
            raise ValueError(f"avoid {config.avoid!r}: expected 'none' or 'nmpc'")

    @property
    def gcs_heard(self) -> np.ndarray:
        """(N,) when the GCS was last heard, s (a view of `beats`)."""
        return self.beats[0]

    @gcs_heard.setter
    def gcs_heard(self, value) -> None:
        self.beats[0] = value

    @property
    def imu_ok(self) -> list[np.ndarray]:
        """[(N,), (N,)] IMU 1 and IMU 2 healthy, as detected."""
        return [~self.imu_mon.failed[0], ~self.imu_mon.failed[1]]

    @property
    def active_imu(self) -> np.ndarray:
        """(N,) the IMU in use: 0 primary, 1 secondary."""
        return self.imu_mon.active

    # ------------------------------------------------------------------ time

    def utc(self) -> np.ndarray:
        """Each drone's own UTC (true time plus its clock error), s."""
        return self.t + self.clock_off

    def show_time(self, utc: np.ndarray) -> np.ndarray:
        """Show time for per-drone UTC: the compiled take-off from t1, the path from t2."""
        return self.seg.show_time(utc, self.t1, self.t2)

    def show_time_of(self, t_true: float) -> float:
        """Show time of a true time (the nominal clock), for events and faults."""
        return float(self.show_time(np.array([t_true]))[0])

    def _utc_of_show_time(self, t_show: float) -> float:
        te = self.seg.takeoff_end_s
        return self.t1 + t_show if t_show <= te else self.t2 + (t_show - te)

    def schedule(self, t1_utc: float, t2_utc: float) -> str | None:
        """Accept takeoff(h, t1, n, t2) times; returns why not, or None when accepted."""
        if not _all(self.mode == M["standby"]):
            return "not in standby"
        if not _all(self.preflight_ok):
            return "pre-flight checks have not passed"
        mismatch = next((why for why in self.origin_error if why), None)
        if mismatch:
            return mismatch
        if t2_utc < t1_utc + self.seg.takeoff_end_s - 1e-6:
            return f"t2 must be at least {self.seg.takeoff_end_s:.1f} s after t1"
        self.t1, self.t2 = t1_utc, t2_utc
        return None

    def origin_sync(self, lat_deg: float, lon_deg: float, amsl_m: float, heading_deg: float) -> str | None:
        """Compare a received origin and heading with the show's (paper 6.1.1); returns why not, or None.

        A mismatch is remembered: the drone refuses to arm and to take off until a matching origin arrives.
        Tolerances are `ORIGIN_TOLERANCE_M` on the ground and in height and `HEADING_TOLERANCE_DEG`.
        """
        import pymap3d

        o = self.show.origin
        e, nn, u = pymap3d.geodetic2enu(lat_deg, lon_deg, amsl_m, o.lat_deg, o.lon_deg, o.amsl_m)
        dh = (heading_deg - self.show.heading_deg + 180.0) % 360.0 - 180.0
        why = None
        if math.hypot(e, nn) > ORIGIN_TOLERANCE_M:
            why = f"origin {math.hypot(e, nn):.1f} m off the show's"
        elif abs(u) > ORIGIN_TOLERANCE_M:
            why = f"origin height {u:+.1f} m off the show's"
        elif abs(dh) > HEADING_TOLERANCE_DEG:
            why = f"heading {heading_deg:.1f} deg, show {self.show.heading_deg:.1f}"
        self.origin_error = [why] * self.n
        if why:
            for k in range(self.n):
                self.events[k].append({"t": round(self.show_time_of(self.t), 3), "mode": MODES[self.mode[k]],
                                       "cause": f"origin sync refused: {why}"})
        return why

    def command_land(self, mask: np.ndarray) -> str | None:
        """The operator's land command: down by the plan's landing route (not a failsafe); why not, or None.

        A drone already on its way down (a route it left the show on, or a descent) keeps it.
        """
        flying = mask & _T_FLYING[self.mode] & ~self.landed_final
        if not _any(flying):
            return "not flying"
        self.rank[flying] = np.maximum(self.rank[flying], 1)     # leave the compiled path for good
        self._take_route(flying & ~self._departed() & (self.mode != M["safety_descending"]), "landing")
        self._set_mode(flying & (self.mode != M["safety_descending"]), "land", "operator command")
        return None

    def command_hold(self, mask: np.ndarray) -> str | None:
        """The operator's hold: leave the show, brake to a stop and hover there; returns why not, or None.

        Only a drone flying its compiled mission (take-off, rendezvous, hold, path) with no precaution
        holds: a precaution is never undone, and a drone already landing or holding stays as it is. The
        stop point is the braking distance |v|^2 / (2 a_max) ahead along the estimated velocity; the
        hover stays until the operator's land or return home, or a precaution (rank 0: a link loss
        still sends it home). Below 1 m (the start of the take-off) it is refused: land or abort.
        """
        p, v = self.kf_x[:, 0:3], self.kf_x[:, 3:6]
        ok = mask & _T_COMPILED_FLIGHT[self.mode] & (self.rank == 0) & ~self.landed_final & (p[:, 2] > 1.0)
        if not _any(ok):
            if _any(mask & (self.rank > 0)):
                return "precaution active"
            if _any(mask & (self.mode == M["position_hold"])):
                return "already holding"
            return "too low to hold" if _any(mask & _T_COMPILED_FLIGHT[self.mode]) else "not flying the show"
        speed = np.linalg.norm(v, axis=1)
        stop = p + v * (speed / (2.0 * self.show.limits.max_accel_mps2))[:, None]
        # The quintic's peak speed is the drone's speed: about the braking time at the show's acceleration.
        self._leg(ok, p, stop, np.maximum(speed, 0.1))
        self._set_mode(ok, "position_hold", "operator command")
        return None

    # ------------------------------------------------------------------ events

    def _set_mode(self, mask: np.ndarray, mode: str, cause: str) -> bool:
        """Put drones in mask into `mode` (an event for each that changes); whether any was in mask."""
        if not _any(mask):
            return False
        t_show = round(self.show_time_of(self.t), 3) + 0.0
        for k in np.nonzero(mask)[0]:
            if self.mode[k] != M[mode]:
                self.events[k].append({"t": t_show, "mode": mode, "cause": cause})
        self.mode[mask] = M[mode]
        return True

    def _precaution(self, mask: np.ndarray, kind: str, cause: str) -> None:
        """Take precaution `kind` on drones in mask where it outranks the current one."""
        if not _any(mask):
            return
        mask = mask & (self.rank < RANK[kind]) & ~self.landed_final & _T_AIRBORNE[self.mode]
        if not _any(mask):
            return
        self.rank[mask] = RANK[kind]
        if kind == "return_home":
            self._take_route(mask & (self.route_kind < 0), "return")
        elif kind == "safety_landing":
            # Not yet left the show: the landing route of the instant. Already on a route: keep it.
            self._take_route(mask & ~self._departed(), "landing")
        elif kind == "safety_descending":
            self.route_kind[mask] = -1                            # no position: no route to fly
            p = self.kf_x[:, 0:3]
            ground = p.copy()
            ground[:, 2] = 0.0
            # The leg's average speed is the plan's descent speed (its quintic peak is 1.875 times that).
            self._leg(mask, p, ground, 1.875 * self._descent_speed())
        self._set_mode(mask, kind, cause)

    def _descent_speed(self) -> float:
        plan = self.show.contingency
        return plan.descent_speed_mps if plan is not None else self.cfg.control.landing_speed_mps

    def route_clock(self, t: float | None = None) -> np.ndarray:
        """(N,) each drone's route clock at true time t (default now): the abort's show time plus the time since, s."""
        return self.route_abort_show + ((self.t if t is None else t) - self.route_abort_true)

    def _departed(self) -> np.ndarray:
        """(N,) drones flying a stored route (past its departure)."""
        return (self.route_kind >= 0) & (self.route_clock() >= self.route_depart)

    def _take_route(self, mask: np.ndarray, kind: str) -> None:
        """Load the plan's `kind` route for the drones in mask, aborting at their route clock (or show time)."""
        if not _any(mask):
            return
        plan = self.show.contingency
        if plan is None:
            raise ValueError(f"{self.show.name!r} has no contingency plan: compile the show again")
        now = np.where(self.route_kind >= 0, self.route_clock(), self.show_time(self.utc()))
        seg = self.seg
        for k in np.nonzero(mask)[0]:
            t_abort = float(now[k])
            self.route_abort_show[k] = t_abort
            self.route_abort_true[k] = self.t
            if self.mode[k] == M["position_hold"]:
                self._route_from_hold(int(k), kind, t_abort)
                continue
            if not plan.covers(t_abort):
                # The landing has started: the show's own landing is the way home and down.
                self.route_kind[k] = 2
                self.route_depart[k] = np.inf
                self.route_land[k] = seg.landing_start_s
                self.route_end[k] = seg.end_s
                continue
            window, tr = route_trajectory(self.show, kind, int(self.idx[k]), t_abort)
            shape = plan.shapes[window.shape]
            self.routes.load(int(k), tr.breaks, tr.coeffs)
            self.route_kind[k] = 0 if kind == "return" else 1
            self.route_depart[k] = window.depart_s
            self.route_end[k] = float(tr.breaks[-1])
            self.route_land[k] = (window.depart_s + shape.legs[shape.land_leg].t0_s if shape.land_leg >= 0
                                  else self.route_end[k])

    def _route_from_hold(self, k: int, kind: str, t_abort: float) -> None:
        """Drone k leaves the operator's hold: the show went on without it, so no stored route starts where
        it hovers. Return home: to its altitude layer of the plan's return route of the instant (clamped to
        the show's lowest altitude), over its pad, down; landing: straight down. Rest-to-rest quintics
        within the show's limits from the hold's stop point (after the rest of the brake into it, if it
        is still braking), starting now; unproven (the hold itself was the operator's call).
        """
        p = self.leg_p1[k].copy()                                  # the hold's stop point
        lim = self.show.limits
        if kind == "return":
            plan, i = self.show.contingency, int(self.idx[k])
            layer = self.show.takeoff_altitude_m
            if plan.covers(t_abort):
                dep = plan.pick("return", i, t_abort)[1]
                shape = plan.shapes[dep.shape]
                if shape.land_leg >= 0:
                    layer = float(shape.waypoints[i, shape.land_leg, 2])
            layer = max(layer, self.show.min_altitude_m)
            pad = self.pads[k]
            points = [p, np.array([p[0], p[1], layer]), np.array([pad[0], pad[1], layer]), pad.copy()]
        else:
            points = [p, np.array([p[0], p[1], 0.0])]
        breaks, coeffs = [t_abort], []
        left = float(self.leg_t0[k] + self.leg_T[k] - self.t)
        if left > 1e-6:
            # Still braking into the hold: the rest of that quintic first, shifted to start now.
            T, gone = float(self.leg_T[k]), float(self.t - self.leg_t0[k])
            sig = np.poly1d([6.0, -15.0, 10.0, 0.0, 0.0, 0.0])(np.poly1d([1.0 / T, gone / T])).coeffs
            c = np.outer(np.concatenate([np.zeros(POLY_ORDER - len(sig)), sig]), self.leg_p1[k] - self.leg_p0[k])
            c[-1] += self.leg_p0[k]
            coeffs.append(c)
            breaks.append(t_abort + left)
        for a, b in zip(points[:-1], points[1:]):
            d = b - a
            dz, dxy = d[2], float(np.hypot(d[0], d[1]))
            if dxy < 1e-6 and abs(dz) < 1e-6:
                continue
            v = lim.max_speed_up_mps if dz > 0 else lim.max_speed_down_mps
            # A rest-to-rest quintic over T peaks at 1.875 |d| / T in speed and 5.774 |d| / T^2 in acceleration.
            T = max(1.875 * max(dxy / lim.max_speed_xy_mps, abs(dz) / v),
                    math.sqrt(5.774 * float(np.linalg.norm(d)) / lim.max_accel_mps2), 0.5)
            c = np.zeros((POLY_ORDER, 3))
            c[0], c[1], c[2], c[-1] = 6 * d / T ** 5, -15 * d / T ** 4, 10 * d / T ** 3, a
            coeffs.append(c)
            breaks.append(breaks[-1] + T)
        if not coeffs:                                            # already on the ground point: hold it
            coeffs.append(np.zeros((POLY_ORDER, 3)))
            coeffs[-1][-1] = points[-1]
            breaks.append(t_abort + 0.5)
        self.routes.load(k, np.array(breaks), np.stack(coeffs, axis=1))
        self.route_kind[k] = 0 if kind == "return" else 1
        self.route_depart[k] = t_abort
        self.route_end[k] = breaks[-1]
        self.route_land[k] = breaks[-2]

    def _leg(self, mask, p0, p1, speed) -> None:
        """Quintic rest-to-rest legs (safety descending): duration 1.875 |d| / speed (its peak speed is `speed`)."""
        dist = np.linalg.norm(p1 - p0, axis=1)
        self.leg_p0[mask] = p0[mask]
        self.leg_p1[mask] = p1[mask]
        self.leg_t0[mask] = self.t
        self.leg_T[mask] = np.maximum(1.875 * dist / np.broadcast_to(speed, dist.shape), 0.5)[mask]

    def _leg_ref(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = np.clip((t - self.leg_t0) / self.leg_T, 0.0, 1.0)
        d = self.leg_p1 - self.leg_p0
        sig = s ** 3 * (10 - 15 * s + 6 * s * s)
        sig1 = 30 * s * s * (1 - s) ** 2 / self.leg_T
        sig2 = 60 * s * (1 - s) * (1 - 2 * s) / self.leg_T ** 2
        return self.leg_p0 + sig[:, None] * d, sig1[:, None] * d, sig2[:, None] * d

    # ------------------------------------------------------------------ faults

    def _apply_faults(self) -> None:
        while self._next_fault < len(self._faults):
            f = self._faults[self._next_fault]
            if self._utc_of_show_time(f.t_s) > self.t:
                break
            self._next_fault += 1
            hit = self.ids == f.drone
            if not _any(hit):
                continue
            k = int(np.argmax(hit))
            # Each fault changes the hardware or the world; the autopilot notices it only through its data.
            sen = self.sensors
            if f.name == "gps_loss":
                sen.rtk_powered[k] = sen.backup_powered[k] = False
            elif f.name == "rtk_loss":
                sen.corrections[k] = False                  # the base station's corrections stop arriving
            elif f.name == "rtk_jump":
                sen.multipath[k] = f.value                  # a multipath error that does not go away
                sen.multipath_until[k] = np.inf
            elif f.name == "imu1_fail":
                sen.imu_state[0, k] = IMU_SILENT
            elif f.name == "imu1_bias":
                sen.imu_state[0, k] = IMU_BIASED
                sen.imu_step_bias[0, k] = [f.value[0], 0.0, 0.0]
            elif f.name == "imu_both_fail":
                sen.imu_state[:, k] = IMU_SILENT
            elif f.name == "imu_stuck":
                sen.imu_state[0, k] = IMU_STUCK
            elif f.name == "battery_low":
                self.soc[k] = min(self.soc[k], 0.12)   # loaded ~21.3 V: below low (21.6), above critical (21.0)
            elif f.name == "battery_critical":
                self.soc[k] = min(self.soc[k], 0.01)
            elif f.name == "link_loss":
                self.link_cut[k] = True
                self.link_ok[k] = False
            elif f.name == "rc_loss":
                self.rc_signal[k] = False
            elif f.name == "highlevel_crash":
                self.hl_running[k] = False
            elif f.name == "hl_sensor_stuck":
                self.hl_input_stuck[k] = True
            elif f.name == "lowlevel_lockup":
                self.ll_running[k] = False
                self.u_frozen[k] = self.u[k]
            elif f.name == "gust":
                self.gust_fault[k] = f.value
                self.gust_fault_until[k] = self.t + 5.0
                self._gusts = True
            elif f.name == "thrust_loss":
                self.alpha[k] = f.value[0] * self.airframe.mass_ratio[k]
            elif f.name == "clock_offset":
                self.clock_off[k] += f.value[0] / 1000.0
            elif f.name == "attitude_upset":
                # An impulse the first-order attitude loop (NMPC paper, section 5: phi' = (K phi_ref - phi) /
                # tau) has no rate state for: the roll angle itself jumps, then decays back to the command.
                self.x[k, 6] += math.radians(f.value[0])
            elif f.name == "stuck":
                self.stuck_at[k] = self.kf_x[k, 0:3]
                self.stuck_until[k] = self.t + f.value[0]
            self.events[k].append({"t": round(f.t_s, 3), "mode": MODES[self.mode[k]], "cause": f"fault {f.name}"})

    # ------------------------------------------------------------------ one control period

    def step(self) -> None:
        """Advance the fleet by one control period (50 Hz): sensors, filter, mission, control, physics."""
        cfg, s = self.cfg, self.cfg.sensors
        n = self.n
        self._apply_faults()
        utc = self.utc()
        grounded = (self.mode == M["standby"]) | self.landed_final
        """The drone's own knowledge that it is parked: motors off on its pad, before or after the flight."""

        # Sensors: readings of the true state (eq. 2, a_IMU = a - b - w).
        wind = self._wind()
        # What the accelerometers felt over the last control period: the true velocity change plus g, in the
        # body frame (thrust, drag, wind and the ground's push alike; a parked drone feels g).
        f_true = self.f_body
        sen = self.sensors
        readings = sen.imu(f_true)
        u_thrust = self.u[:, 0]

        def predicted() -> np.ndarray:
            # The reference for arbitrating a disagreement: what the commanded thrust gives (g at rest).
            f = np.zeros((n, 3))
            f[:, 2] = np.where(grounded, G, u_thrust * cfg.vehicle.thrust_efficiency)
            return f

        # A fleet's monitor replaces its `active` array when a drone changes IMU (one drone's changes it in place).
        was_active = self.imu_mon.active
        was = was_active.copy() if n == 1 else was_active
        reading = self.imu_mon.update(readings, predicted)
        swapped = (self.imu_mon.active != was) if n == 1 or self.imu_mon.active is not was_active else ()
        for k in np.nonzero(swapped)[0] if len(swapped) else ():
            self.events[k].append({"t": round(self.show_time_of(self.t), 3), "mode": MODES[self.mode[k]],
                                   "cause": f"primary IMU failed ({self.imu_mon.why[0][k]}): secondary IMU took over"})
        att = sen.attitude(self.x[:, 6:8])
        self.att_est = att
        if M["standby"] in set(self.mode.tolist()):
            self.accel_hist.append(reading.copy())
            self.mag_hist.append(sen.magnetometer())
            self.accel_hist = self.accel_hist[-HORIZON_SAMPLES:]
            self.mag_hist = self.mag_hist[-HORIZON_SAMPLES:]
        sen.advance(self.t - self.t0, self.x[:, 0:3], self.x[:, 3:6])
        self.v_meas = sen.voltage(self.voltage)

        # Kalman filter (eqs. 7-10): process at 50 Hz from the IMU in use, a zero-velocity update while
        # parked, RTK at 10 Hz (gated, latency-compensated), else the backup GPS, else the barometer.
        kx, kp = kf_predict(self.kf_x, self.kf_p, reading, rotation(att[:, 0], att[:, 1]), self.dt_ctrl, self.kf_q)
        zupt = grounded & self.kf_valid
        if _any(zupt):
            kx, kp = kf_update(kx, kp, np.zeros((n, 3)), np.arange(3, 6), np.full(3, ZUPT_STD_MPS ** 2), zupt)
        rtk = sen.rtk()
        now = self.t
        if _any(rtk.has):
            fixed = rtk.has & (rtk.fix_type == FIX_RTK)
            new = fixed & ~self.kf_valid
            then = self._kf_hist[0] if len(self._kf_hist) >= self._kf_lag and self._kf_lag else kx
            y = np.concatenate([rtk.p, rtk.v], axis=1)
            # The fix's timing is known to +-jitter only: its position is uncertain by the distance flown in
            # that time (and its velocity by the speed change), added to R per drone.
            dt_fix = s.rtk_latency_jitter_s / math.sqrt(3.0) + (0.0 if self._kf_lag else s.rtk_latency_s)
            speed2 = np.sum(kx[:, 3:6] ** 2, axis=1, keepdims=True)
            r = self.kf_r + np.concatenate([speed2 * dt_fix ** 2 * np.ones((1, 3)),
                                            np.full((n, 3), (3.0 * dt_fix) ** 2)], axis=1)
            cand = fixed & self.kf_valid
            # Multipath (`ekf.fix_steps`): a step in the fix sequence that the estimate did not make opens
            # an offset; a step back closes it. While an offset is open the fixes are rejected (and count
            # towards `rtk_reject_limit`). The steps' noise: both fixes' noise, the latency jitter along the
            # velocity (rank one), the estimate's own motion error over the interval.
            seq = cand & self.fix_prev_ok
            if _any(seq):
                v = kx[seq, 3:6]
                cov = np.zeros((len(v), 3, 3))
                cov[:] = np.diag(2.0 * self.kf_r[0:3] + JUMP_FLOOR_M ** 2)
                jitter2 = 2.0 * (s.rtk_latency_jitter_s + self.dt_ctrl / 2) ** 2 / 3.0
                cov += jitter2 * v[:, :, None] * v[:, None, :]
                step = fix_steps(rtk.p[seq], self.fix_prev_y[seq], kx[seq, 0:3], self.fix_prev_x[seq])
                jumped = nis(step, cov) > CHI2_GATE[3]
                off = self.jump_offset[seq] + np.where(jumped[:, None], step, 0.0)
                closed = nis(off, 2.0 * cov) <= CHI2_GATE[3]
                self.jump_offset[seq] = np.where(closed[:, None], 0.0, off)
                still = np.zeros(n, dtype=bool)
                still[seq] = ~closed
                cand = cand & ~still
            kx, kp, taken = kf_update_gated(kx, kp, y, np.arange(6), r, cand, gate=CHI2_GATE[6], x_then=then)
            seen = fixed & self.kf_valid
            self.fix_prev_y[seen], self.fix_prev_x[seen] = rtk.p[seen], kx[seen, 0:3]
            self.fix_prev_ok |= seen
            if _any(new):                                      # eq. 10: x(-1) from the first fix
                x0, p0 = kf_init(rtk.p[new], rtk.v[new], self.dt_ctrl, self.kf_p0)
                kx[new], kp[new] = x0, p0
                for h in self._kf_hist:
                    h[new] = x0
                self.kf_valid |= new
                self.fix_prev_y[new], self.fix_prev_x[new] = rtk.p[new], x0[:, 0:3]
                self.jump_offset[new] = 0.0
                self.fix_prev_ok |= new
            self.gps_mon.rtk_fix(now, rtk.has, rtk.fix_type, rtk.eph, rtk.epv, taken | new)
            # A parked drone whose filter keeps rejecting fixes (it landed with its estimate off, and the
            # zero-velocity updates keep the covariance small) starts again from the next fix (eq. 10).
            reset = grounded & (self.gps_mon.rejected >= cfg.control.rtk_reject_limit)
            if _any(reset):
                self.kf_valid[reset] = False
                self.fix_prev_ok[reset] = False
                self.gps_mon.rejected[reset] = 0
        backup = sen.backup()
        backup_now = _any(backup.has)                          # a backup fix comes at 5 Hz, not every step
        if backup_now:
            self.gps_mon.backup_fix(now, backup.has, backup.fix_type)
        self.rtk_ok = self.gps_mon.rtk_ok(now, cfg.control.rtk_max_age_s, cfg.control.rtk_reject_limit)
        self.backup_ok = self.gps_mon.backup_ok(now, cfg.control.backup_max_age_s)
        if backup_now:
            # While RTK holds, learn the backup receiver's bias; without RTK, fly on its fixes less that bias
            # (a drone whose RTK is lost in the formation keeps its place to decimetres, not metres).
            # Only against an estimate an RTK fix has just corrected (not one coasting while a loss is confirmed).
            fresh = (now - self.gps_mon.rtk_at <= 1.5 / s.rtk_hz) & (self.gps_mon.rejected == 0)
            learn = backup.has & self.rtk_ok & fresh & self.kf_valid
            if _any(learn):
                self.backup_offset, self.backup_cal_n = calibrate_backup(self.backup_offset, self.backup_cal_n,
                                                                         backup.p, kx[:, 0:3], learn)
                self.backup_cal_at[learn] = now
            use_backup = backup.has & ~self.rtk_ok & self.kf_valid
            if _any(use_backup):
                var = calibrated_backup_var(s, self.backup_cal_n, now - self.backup_cal_at)
                cal = var < s.backup_pos_noise ** 2
                y = backup.p - np.where(cal[:, None], self.backup_offset, 0.0)
                kx, kp = kf_update(kx, kp, y, np.arange(3), np.repeat(var[:, None], 3, axis=1), use_backup)
        if self._step % 5 == 0:
            baro = ~self.rtk_ok & ~self.backup_ok & self.kf_valid
            if _any(baro):
                yz = sen.barometer(self.x[:, 2])[:, None]
                kx, kp = kf_update(kx, kp, yz, np.array([2]), np.array([s.baro_noise ** 2]), baro)
        self.kf_x, self.kf_p = kx, kp
        if self._kf_lag:
            self._kf_hist.append(kx.copy())
            del self._kf_hist[:-self._kf_lag]

        st = self.show_time(utc)
        self._mission(utc, st)
        self._safety(utc)
        self._control(utc, st)
        self._physics(wind)
        if self._step % 5 == 0 and self.n > 1:            # flown separation at 10 Hz
            self._track_separation()
        self._step += 1
        self.t += self.dt_ctrl

    def _track_separation(self) -> None:
        self.flown.update(self.x[:, 0:3], self.ids, self.show_time_of(self.t), ~self.on_ground & (self.x[:, 2] > 0.5))

    def _wind(self) -> np.ndarray:
        # Dryden turbulence (low altitude) around the mean wind, plus any injected gust.
        # The filters' time constants are seconds (L / V): updated at 10 Hz, the gust held in between.
        if self.w20 > 0.0 and self._step % TURBULENCE_EVERY == 0:
            rel = self.x[:, 3:6] - self.wind_const
            airspeed = np.sqrt(np.einsum("ij,ij->i", rel, rel))
            self.turb, g = dryden_step(self.turb, self.x[:, 2], airspeed, self.w20, TURBULENCE_EVERY * self.dt_ctrl,
                                       self.rng.standard_normal((self.n, 3)))
            self.gust = g @ self.turb_axes.T
            self._air = self.wind_const + self.gust
        w = self._air
        if self._gusts:
            w = w + np.where((self.t < self.gust_fault_until)[:, None], self.gust_fault, 0.0)
        return w

    def _mission(self, utc: np.ndarray, st: np.ndarray) -> None:
        seg = self.seg
        # Transitions are checked only from modes some drone is in (most steps change nothing).
        present = set(self.mode.tolist())
        if M["standby"] in present:
            self._mission_standby(utc)
            present = set(self.mode.tolist())
        if M["takeoff"] in present:
            done_to = (self.mode == M["takeoff"]) & (utc - self.t1 >= seg.takeoff_end_s)
            if self._set_mode(done_to & (utc < self.t2), "hold", "take-off complete: holding at the rendezvous point"):
                present = set(self.mode.tolist())
        if M["takeoff"] in present or M["hold"] in present:
            if self._set_mode(_T_TO_HOLD[self.mode] & (utc >= self.t2), "path", "t2 reached"):
                present = set(self.mode.tolist())
        if M["path"] in present:
            if self._set_mode((self.mode == M["path"]) & (st >= seg.show_end_s), "return_home", "show complete"):
                present = set(self.mode.tolist())
        if M["return_home"] in present:
            self._mission_home(st)

    def _mission_standby(self, utc: np.ndarray) -> None:
        # S0 -> S1 at t1, once the pre-flight checks passed.
        standby = self.mode == M["standby"]
        if not _all(self.preflight_ok) and len(self.accel_hist) >= HORIZON_SAMPLES:
            acc = np.stack(self.accel_hist, axis=0)
            mag = np.stack(self.mag_hist, axis=0)
            gm = self.gps_mon
            for k in np.nonzero(standby & ~self.preflight_ok)[0]:
                # The receiver's own EPH / EPV, and a lock only once the filter runs on an RTK fix.
                locked = bool(self.kf_valid[k] and self.rtk_ok[k])
                ok, reason = preflight_check(acc[:, k], mag[:, k], locked, float(gm.eph[k]), float(gm.epv[k]))
                if ok and _any(self.imu_mon.failed[:, k]):
                    ok, reason = False, f"imu {1 + int(np.argmax(self.imu_mon.failed[:, k]))} failed"
                self.preflight_ok[k] = ok
                self.preflight_why[k] = reason
        # A drone still failing its checks when t1 comes stays on the ground and says why (once).
        late = standby & ~self.preflight_ok & (utc >= self.t1)
        for k in np.nonzero(late)[0]:
            if not any(e["cause"].startswith("pre-flight") for e in self.events[k]):
                self.events[k].append({"t": round(self.show_time_of(self.t), 3), "mode": "standby",
                                       "cause": f"pre-flight check failed: {self.preflight_why[k]}"})
        go = standby & (utc >= self.t1) & self.preflight_ok
        if _any(go):
            self.start_est[go] = self.kf_x[go, 0:3]           # the offset adjustment starts from the estimate
            self._set_mode(go, "takeoff", f"takeoff({self.show.takeoff_altitude_m:g}, t1, 1, t2)")
            self.on_ground[go] = False

    def _mission_home(self, st: np.ndarray) -> None:
        home = (self.mode == M["return_home"]) & (self.rank == 0)
        self._set_mode(home & (st >= self.seg.landing_start_s), "land", "over the pad")
        # A return home on a route: its final descent is the landing.
        routed = (self.mode == M["return_home"]) & (self.route_kind >= 0)
        if _any(routed):
            down = routed & (self.route_clock() >= self.route_land)
            for k in np.nonzero(down)[0]:
                self.events[k].append({"t": round(self.show_time_of(self.t), 3), "mode": "land",
                                       "cause": "over the pad (own route)" if self.route_kind[k] == 0
                                       else "over the pad (the show's landing)"})
            self.mode[down] = M["land"]

    def _safety(self, utc: np.ndarray) -> None:
        """The in-flight checks (7.2.2, Table 2) on what the drone itself sees, and its watchdogs."""
        cfg = self.cfg.control
        now = self.t
        flying = _T_FLYING[self.mode] & ~self.landed_final
        # Heartbeats: the GCS (batch runs; live drones note it per datagram), the RC receiver's frames, the
        # two autopilot layers' 50 Hz heartbeats to each other, and the high-level's view of its input.
        np.copyto(self.beats, now, where=self.beating)
        beats_silent = silent(self.beats, now, self._timeouts)
        gcs_silent, rc_silent, hl_silent, ll_silent = beats_silent
        # The high-level's input stuck: zero variance over STUCK_SAMPLES readings of a running filter.
        hl_in = self.kf_x[:, 0:3]
        if _any(self.hl_input_stuck):                    # a stuck input repeats its last value
            held = self.hl_input_stuck & ~np.isnan(self.hl_last[:, 0])
            hl_in = np.where(held[:, None], self.hl_last, hl_in)
        self.hl_repeats = count_repeats(self.hl_repeats, self.hl_last, hl_in)
        self.hl_last = hl_in.copy()
        if not _all(self.kf_valid):                      # no estimate, no input: nothing repeats
            self.hl_repeats[~self.kf_valid] = 0
            self.hl_last = np.where(self.kf_valid[:, None], hl_in, np.nan)
        hl_stuck = self.hl_repeats >= STUCK_SAMPLES - 1
        self.rc_ok = ~rc_silent
        self.highlevel_ok = ~(hl_silent | hl_stuck)
        tilt = np.abs(self.att_est)
        over_tilt = np.maximum(tilt[:, 0], tilt[:, 1]) > math.radians(cfg.attitude_limit_deg)   # max(axis=1)
        # Battery: the measured voltage below a threshold (low, critical) for battery_confirm_s.
        self.v_below_since = np.where(self.v_meas < self._v_limits, np.minimum(self.v_below_since, now), np.inf)
        low_v, crit_v = now - self.v_below_since >= cfg.battery_confirm_s
        no_imu = self.imu_mon.both_failed
        # Any cause on a flying drone (a silent watchdog, or the rest: ~highlevel_ok is hl_silent | hl_stuck)?
        alarm = no_imu | hl_stuck | ~self.rtk_ok | over_tilt | low_v
        if _any(beats_silent & flying) or _any(flying & alarm):          # the common case: nothing to do
            no_gps = ~self.rtk_ok & ~self.backup_ok
            react = self._react
            react(flying & ll_silent, "terminated", "low-level autopilot locked up (watchdog)", "lowlevel")
            react(flying & no_imu, "terminated", "both IMUs failed", "imu")
            react(flying & ~self.rc_ok, "safety_landing", "RC link lost", "rc")
            react(flying & hl_silent, "safety_landing", "high-level autopilot crashed (watchdog)", "highlevel")
            react(flying & hl_stuck, "safety_landing", "high-level sensor reading stuck", "highlevel")
            react(flying & no_gps, "safety_descending", "all GPS lost", "gps")
            react(flying & ~self.rtk_ok & self.backup_ok, "return_home", "RTK lost: backup GPS took over", "gps")
            react(flying & gcs_silent, "return_home", "GCS link silent over 10 s", "link")
            react(flying & over_tilt, "safety_landing", "attitude beyond 45 deg", "control")
            react(flying & crit_v, "safety_landing", "battery critical", "battery")
            react(flying & low_v, "safety_landing", "battery low", "battery")
        if self._step % int(self.cfg.control.control_hz / 10) == 0:       # 10 Hz geofence and tracking checks
            p = self.kf_x[:, 0:3]
            gf = self.show.geofence
            # The geofence needs a position fix: without any GPS the IMU-only estimate drifts.
            fixed = flying & (self.rtk_ok | self.backup_ok)
            self.hard_count, hard = update_counts(self.hard_count, outside(p, gf.hard_m) & fixed)
            self.soft_count, soft = update_counts(self.soft_count, outside(p, gf.soft_m) & fixed)
            self._react(hard, "terminated", "hard geofence breached", "geofence")
            self._react(soft, "return_home", "soft geofence breached", "geofence")
            over = (self.mode == M["path"]) & (self.track_err > cfg.tracking_error_limit_m)
            self.track_count = np.where(over, self.track_count + 1, 0)
            self._react(self.track_count >= CONFIRM_SAMPLES, "safety_landing", "tracking error over the limit",
                        "control")

    def _react(self, mask: np.ndarray, kind: str, cause: str, group: str) -> None:
        """Take a precaution for a cause; a cause of another root within the escalation window terminates.

        Paper 7.2.2: termination is triggered when "several conditions happen together". A cause counts
        from the first step it is seen; causes of one root (`CAUSE_GROUPS`) count once.
        """
        if not _any(mask):
            return
        g = _G[group]
        new = mask & ~np.isfinite(self.cause_t[:, g])
        if _any(new):
            self.cause_t[new, g] = self.t
        self._precaution(mask, kind, cause)
        if _any(new):
            others = np.delete(self.cause_t, g, axis=1)
            together = new & (np.isfinite(others) & (self.t - others <= self.cfg.control.escalation_window_s)).any(axis=1)
            if _any(together):
                w = self.cfg.control.escalation_window_s
                self._precaution(together, "terminated", f"several faults together: {cause} within {w:g} s of another")

    def _reference(self, t: float, utc: np.ndarray, st: np.ndarray, present: set[int]
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every drone's reference at true time t (utc, st: its clock and show time then), in its mode now.

        The compiled trajectory (held at the rendezvous point in hold), with the take-off blend, or
        its precaution's leg. Returns (p, v, a), each (N, 3), show frame.
        """
        cfg = self.cfg
        mode = self.mode
        hold = M["hold"] in present
        ref_t = np.where(mode == M["hold"], self.seg.takeoff_end_s, st) if hold else st
        routed = self.route_kind >= 0
        any_route = _any(routed)
        if any_route:
            clock = self.route_clock(t)
            ref_t = np.where(routed, clock, ref_t)       # before its departure a routed drone flies the show
        p_ref, v_ref, a_ref = self.ref.evaluate(ref_t)
        # Take-off: blend the drone's actual start into its pad position (offset adjustment, 6.1.1).
        to = mode == M["takeoff"] if M["takeoff"] in present or any_route else None
        blend = to | (routed & (ref_t < self.seg.takeoff_end_s)) if any_route else to
        if blend is not None and _any(blend):
            s = np.clip((utc - self.t1) / max(self.seg.takeoff_end_s, 1e-6), 0.0, 1.0)
            if any_route:
                s = np.where(routed, np.clip(ref_t / max(self.seg.takeoff_end_s, 1e-6), 0.0, 1.0), s)
            off = self.start_est - self.pads
            sig = s ** 3 * (10 - 15 * s + 6 * s * s)
            p_ref = np.where(blend[:, None], p_ref + (1 - sig)[:, None] * off, p_ref)
        if any_route:
            on = np.nonzero(routed & (self.route_kind < 2) & (clock >= self.route_depart))[0]
            if len(on):
                rp, rv, ra = self.routes.evaluate(on, clock[on])
                p_ref[on], v_ref[on], a_ref[on] = rp, rv, ra
            # A route that ended in the air (the estimate on backup GPS, or none, can be metres off in
            # height) goes on down at half the landing speed until the drone touches, as an
            # autopilot's land detector would have it.
            late = np.nonzero(routed & _T_LANDING[mode] & (clock > self.route_end))[0]
            if len(late):
                rate = cfg.control.landing_speed_mps / 2
                p_ref[late, 2] = -rate * (clock[late] - self.route_end[late])
                v_ref[late] = 0.0
                v_ref[late, 2] = -rate
                a_ref[late] = 0.0
        legs = (_T_LEGS[mode] & ~routed & ~(_T_HOMEWARD[mode] & (self.rank == 0))
                if not present.isdisjoint(_LEG_MODES) else None)
        if legs is not None and _any(legs):
            lp, lv, la = self._leg_ref(t)
            # A descent leg that ended in the air goes on down the same way.
            late = legs & _T_LANDING[mode] & (t > self.leg_t0 + self.leg_T)
            if _any(late):
                rate = cfg.control.landing_speed_mps / 2
                lp[late, 2] = self.leg_p1[late, 2] - rate * (t - self.leg_t0 - self.leg_T)[late]
                lv[late, 2] = -rate
            p_ref = np.where(legs[:, None], lp, p_ref)
            v_ref = np.where(legs[:, None], lv, v_ref)
            a_ref = np.where(legs[:, None], la, a_ref)
        if M["land"] in present:
            # After the compiled landing ends (at the estimated ground) the drone goes on down at half the
            # landing speed, so a land detector sees it push against the ground if the estimate was high.
            over = (mode == M["land"]) & (self.rank == 0) & (st > self.seg.end_s)
            if _any(over):
                rate = cfg.control.landing_speed_mps / 2
                p_ref = p_ref.copy()
                v_ref = v_ref.copy()
                p_ref[over, 2] -= rate * (st[over] - self.seg.end_s)
                v_ref[over, 2] = -rate
        return p_ref, v_ref, a_ref

    def _hold_stuck(self, t: float, p_ref: np.ndarray, v_ref: np.ndarray, a_ref: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A stuck drone's reference at true time t: where it stopped, at rest (the others as given)."""
        stuck = self.stuck_until > t
        if not _any(stuck):
            return p_ref, v_ref, a_ref
        m = stuck[:, None]
        return np.where(m, self.stuck_at, p_ref), np.where(m, 0.0, v_ref), np.where(m, 0.0, a_ref)

    def _control(self, utc: np.ndarray, st: np.ndarray) -> None:
        cfg = self.cfg
        mode = self.mode
        present = set(mode.tolist())
        p_ref, v_ref, a_ref = self._reference(self.t, utc, st, present)
        p_est, v_est = self.kf_x[:, 0:3], self.kf_x[:, 3:6]
        if M["path"] in present:
            path = mode == M["path"]
            # True position and velocity errors and the estimate's position error: one (N, 9) difference,
            # squared norms summed per block of three (fewest array operations, for one drone).
            d = (np.concatenate([self.x[:, 0:6], self.kf_x[:, 0:3]], axis=1)
                 - np.concatenate([p_ref, v_ref, p_ref], axis=1))
            sq = np.add.reduceat(d * d, _NORM_BLOCKS, axis=1) * path[:, None]     # 0 off the path
            self.err_sq += sq[:, 0]
            self.err_n += path
            err = np.sqrt(sq)
            self.track_err = err[:, 2]
            np.maximum(self.err_max, err[:, 0], out=self.err_max)
            np.maximum(self.verr_max, err[:, 1], out=self.verr_max)
        # What the drone flies: a stuck drone holds (its errors above are against the show), and under
        # `--avoid nmpc` an engaged drone its plan (its tracking error for the safety check against that).
        p_ref, v_ref, a_ref = self._hold_stuck(self.t, p_ref, v_ref, a_ref)
        if self.avoidance is not None:
            p_ref, v_ref, a_ref = self._avoid(utc, st, present, p_ref, v_ref, a_ref)
            engaged = self.avoidance.engaged
            if _any(engaged):
                self.track_err = np.where(engaged, np.linalg.norm(p_est - p_ref, axis=1), self.track_err)
        u_v, self.integral = rpt_control(p_ref, v_ref, a_ref, p_est, v_est, self.integral, self.dt_ctrl,
                                         cfg.control)
        if M["safety_descending"] in present:
            # No GPS: brake on the IMU-propagated velocity estimate and hold level (dead reckoning); the
            # position then drifts as that estimate does (the plan's descent check assumes a drift speed).
            sd = mode == M["safety_descending"]
            u_v[sd, 0:2] = np.clip(-_BRAKE_GAIN * v_est[sd, 0:2], -cfg.vehicle.max_thrust_g * G * 0.3,
                                   cfg.vehicle.max_thrust_g * G * 0.3)
        u = invert(u_v, cfg.vehicle)
        if not _all(self.ll_running):                      # a locked-up low level holds its last outputs
            u[~self.ll_running] = self.u_frozen[~self.ll_running]
        off = _T_MOTORS_OFF[mode] | self.landed_final
        u[off] = 0.0
        self.u = u

    def _avoid(self, utc: np.ndarray, st: np.ndarray, present: set[int], p_ref: np.ndarray, v_ref: np.ndarray,
               a_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`--avoid nmpc`: the avoidance's tick on its 0.1 s UTC grid, then the references it sets."""
        av = self.avoidance
        per = int(round(av.params.dt_s / self.dt_ctrl))
        if int(round(self.t / self.dt_ctrl)) % per == 0:
            stuck = self.stuck_until > self.t
            airborne = _T_AIRBORNE[self.mode] & ~self.landed_final & ~self.on_ground
            eligible = (_T_COMPILED[self.mode] | _T_HOMEWARD[self.mode]) & (self.rank == 0) & ~stuck

            def ahead() -> np.ndarray:
                # Each drone's own reference over the horizon, in its mode now (a stuck one holds while it is).
                tau = av.params.dt_s * np.arange(1, av.params.horizon + 1)
                out = np.empty((self.n, len(tau), 6))
                for i, dt in enumerate(tau):
                    t_i, u_i = self.t + dt, utc + dt
                    p, v, a = self._hold_stuck(t_i, *self._reference(t_i, u_i, self.show_time(u_i), present))
                    out[:, i, 0:3], out[:, i, 3:6] = p, v
                return out

            att = self.u[:, 1:3] * np.asarray(self.cfg.vehicle.attitude_gain)
            # Off its plan by its tracking error only in formation flight: a take-off climbs in its own
            # column from the ground, a landing descends in its own onto the pad.
            watch = eligible & _T_WATCHED[self.mode]
            # The right of way: a precaution or a stuck drone, and a drone the operator ordered to hold
            # (it has left the show and hovers where it stopped, like a stuck one).
            way = stuck | (self.rank > 0) | (self.mode == M["position_hold"])
            av.tick(self.t, self.kf_x[:, 0:3], self.kf_x[:, 3:6], att, ahead, (p_ref, v_ref, a_ref), eligible,
                    way, airborne, watch, show_time_s=float(st[0]))
            av.end_tick()
        return av.reference(self.t, p_ref, v_ref, a_ref)

    def _physics(self, wind: np.ndarray) -> None:
        # The world: every drone whose motors may run moves; the ground stops what reaches it.
        parked = self.landed_final | (self.mode == M["standby"])
        free = ~parked
        steps = int(round(self.dt_ctrl / self.dt_phys))
        v_before = self.x[:, 3:6].copy()
        if _any(free):
            xn = (self._integrator(self.x, self.u, self.dt_phys, steps, self.alpha, wind) if self._integrator
                  else integrate(self.x, self.u, self.dt_phys, steps, self.airframe, self.alpha, wind))
            if _all(free):
                self.x = xn
            else:
                self.x[free] = xn[free]
        self.soc, self.voltage = step_battery(self.soc, self.u[:, 0], self.dt_ctrl, self.cfg.battery)
        contact = free & (self.x[:, 2] <= 0.0)
        if _any(contact):
            self.x[contact, 2] = 0.0
            self.x[contact, 3:5] = 0.0
            self.x[contact, 5] = np.maximum(self.x[contact, 5], 0.0)
            # A terminated drone is down where it hit the ground (no decision: the flight is over).
            down = contact & (self.mode == M["terminated"])
            self.landed_final[down] = True
        self.on_ground = parked | contact
        f_world = (self.x[:, 3:6] - v_before) * (1.0 / self.dt_ctrl) + _G_UP
        self.f_body = world_to_body(self.x[:, 6], self.x[:, 7], f_world)
        # The land detector (onboard): in a landing mode, the estimate still (|v| < LAND_SPEED_MPS) while
        # the controller asks for well under hover thrust, for LAND_DETECT_S: the drone is down; motors off.
        cand = _T_LANDING[self.mode] & ~self.landed_final
        if _any(cand):
            cand &= (np.linalg.norm(self.kf_x[:, 3:6], axis=1) < LAND_SPEED_MPS) & (self.u[:, 0] < LAND_THRUST_G * G)
            self.land_since = np.where(cand, np.minimum(self.land_since, self.t), np.inf)
            done = cand & (self.t - self.land_since >= LAND_DETECT_S)
            if _any(done):
                self.landed_final[done] = True
                self._set_mode(done & (self.mode == M["land"]), "landed", "touched down")
                self.u[done] = 0.0
                self.on_ground |= done

    # ------------------------------------------------------------------ results

    def final_state(self) -> list[str]:
        """How each drone's flight ended."""
        # The mode is the answer: landed after a normal or return-home landing, else the precaution
        # that ended the flight (precautions are never undone, so they stay the mode).
        return [MODES[m] for m in self.mode]

    def tilt_deg(self) -> np.ndarray:
        """(N,) the larger of roll and pitch as the drone estimates them, degrees (the attitude limit's measure)."""
        return np.degrees(np.maximum.reduce(np.abs(self.att_est), axis=1))

    def status_flags(self) -> np.ndarray:
        """The 16-bit low-level status word per drone (paper 7.2.5(4); bits of the NS_LL_FLAG enum)."""
        airborne = _T_AIRBORNE[self.mode] & ~self.landed_final
        bat, ctl = self.cfg.battery, self.cfg.control
        flags = np.array([                                         # row i is bit 1 << i
            airborne & (self.mode != M["terminated"]),            # armed
            self.soft_count > 0, self.hard_count > 0,             # soft and hard geofence
            self.rank > 0,                                        # on its own route home
            ~self.highlevel_ok,
            self.v_meas < bat.low_v, self.v_meas < bat.critical_v,
            ~self.rtk_ok & ~self.backup_ok, ~self.rtk_ok,         # no GPS at all, no RTK
            ~self.imu_ok[0], ~self.imu_ok[1],
            ~self.rc_ok,
            self.t - self.gcs_heard > ctl.gcs_timeout_s,          # GCS silent
            self.preflight_ok,
            self.track_err > ctl.tracking_error_limit_m,
            self.tilt_deg() > ctl.attitude_limit_deg,
        ])
        return (_FLAG_WEIGHTS @ flags).astype(np.uint16)
