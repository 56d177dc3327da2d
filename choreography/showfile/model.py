"""The typed model of a compiled show: what onboard, gcs and the tests all read.

Trajectories are piecewise polynomials in the show frame with
`scipy.interpolate.PPoly` semantics: piece k covers [breaks[k], breaks[k+1]]
and holds coefficients highest power first in local time t - breaks[k]. They
are exact to evaluate for position and every derivative at any t. Show time
t = 0 is the instant the fleet leaves its pads.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.interpolate import PPoly

from .networks import Networks, default_networks

if TYPE_CHECKING:
    from .plan import ContingencyPlan

FORMAT_VERSION = 2
"""Version of the `.nshow` layout this code reads and writes (2: with the contingency plan)."""

POLY_ORDER = 6
"""Coefficients per piece the compiler writes (degree 5): enough for quintic splines, cubics pad with zeros.
Imported shows may hold up to 8 (Skybrush's degree-7 Bézier segments); readers take any count."""


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One drone's path over the whole show."""

    breaks: np.ndarray
    """(K+1,) float64, s of show time, strictly increasing."""
    coeffs: np.ndarray
    """(C, K, 3) float64: per piece, per axis, highest power first; metres. C is POLY_ORDER for compiled
    shows, up to 8 for imported ones."""

    def ppoly(self, derivative: int = 0) -> PPoly:
        """The trajectory (or a derivative of it) as a `scipy.interpolate.PPoly` of 3-D position.

        Built once per trajectory and derivative: the arrays are never changed after construction."""
        cache = self.__dict__.setdefault("_ppolys", {})
        pp = cache.get(derivative)
        if pp is None:
            pp = PPoly(self.coeffs, self.breaks, extrapolate=False)
            if derivative:
                pp = pp.derivative(derivative)
            cache[derivative] = pp
        return pp

    def evaluate(self, t: np.ndarray | float, derivative: int = 0) -> np.ndarray:
        """Position (or a derivative) at show times, held constant outside the show.

        Args:
            t: (T,) or scalar, s.
            derivative: 0 position, 1 velocity, 2 acceleration, 3 jerk.

        Returns:
            (T, 3) or (3,) float64 in m, m/s, m/s^2, m/s^3; show frame.
        """
        tt = np.clip(np.asarray(t, dtype=float), self.breaks[0], self.breaks[-1])
        out = self.ppoly(derivative)(tt)
        if derivative:
            outside = (np.asarray(t) < self.breaks[0]) | (np.asarray(t) > self.breaks[-1])
            out = np.where(np.asarray(outside)[..., None], 0.0, out)
        return out

    @property
    def duration_s(self) -> float:
        """Span of the trajectory, s."""
        return float(self.breaks[-1] - self.breaks[0])


def shared_breaks(trajectories) -> np.ndarray | None:
    """The breaks every trajectory has, or None when any has breaks of its own.

    A compiled show's drones share one set of breaks, so the fleet's pieces stack into one
    (C, K, N, 3) array; an imported show's drones may not.

    Args:
        trajectories: non-empty sequence of `Trajectory`.

    Returns:
        The shared (K+1,) breaks, or None.
    """
    trs = list(trajectories)
    b0 = trs[0].breaks
    return b0 if all(t.breaks.shape == b0.shape and np.array_equal(t.breaks, b0) for t in trs) else None


@dataclass(frozen=True, eq=False)
class LightTrack:
    """One drone's colour over the show: keys with linear fades.

    Key k means: from t_s[k], fade linearly over fade_s[k] seconds from the
    colour shown just before t_s[k] to rgb[k]; hold rgb[k] until the next key.
    Before the first key the lights are off.
    """

    t_s: np.ndarray
    """(M,) float64, s of show time, non-decreasing."""
    rgb: np.ndarray
    """(M, 3) uint8, 0-255."""
    fade_s: np.ndarray
    """(M,) float64, s, >= 0."""

    def evaluate(self, t: np.ndarray | float) -> np.ndarray:
        """Colour at show times.

        Args:
            t: (T,) or scalar, s.

        Returns:
            (T, 3) or (3,) float64, 0-255.
        """
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((len(tt), 3))
        prev = np.zeros(3)
        for k in range(len(self.t_s)):
            target = self.rgb[k].astype(float)
            start, fade = self.t_s[k], self.fade_s[k]
            if fade > 0:
                f = np.clip((tt - start) / fade, 0.0, 1.0)[:, None]
            else:
                f = (tt >= start).astype(float)[:, None]
            active = tt >= start
            blended = prev + f * (target - prev)
            out = np.where(active[:, None], blended, out)
            prev = target
        return out if np.ndim(t) else out[0]


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of the show frame."""

    lat_deg: float
    lon_deg: float
    amsl_m: float


@dataclass(frozen=True)
class Limits:
    """Vehicle limits the show was compiled against."""

    max_speed_xy_mps: float
    max_speed_up_mps: float
    max_speed_down_mps: float
    max_accel_mps2: float
    max_jerk_mps3: float
    endurance_s: float


@dataclass(frozen=True)
class Geofence:
    """Boxes (x length, y width, z height) in m, centred on the origin in x, y, z from the ground."""

    performance_m: tuple[float, float, float]
    soft_m: tuple[float, float, float]
    hard_m: tuple[float, float, float]
    safety_m: tuple[float, float, float] | None = None
    """Declared safety boundary, or None when the show declares none."""


@dataclass(frozen=True)
class Environment:
    """Conditions the show was validated for."""

    max_wind_mps: float
    """Strongest wind, m/s."""
    breach_speed_mps: float
    """Ground speed of a drone crossing the soft fence, m/s."""


@dataclass(frozen=True)
class Segments:
    """Phase boundaries in show time, s."""

    takeoff_end_s: float
    """Every drone hovers at the take-off altitude above its pad."""
    show_start_s: float
    """First formation reached."""
    show_end_s: float
    """Last formation's hold ends."""
    landing_start_s: float
    """Every drone hovers above its own pad at the take-off altitude."""
    end_s: float
    """Every drone is on its pad."""

    def show_time(self, utc: np.ndarray | float, t1_utc: float, t2_utc: float) -> np.ndarray:
        """Show time under takeoff(h, t1, n, t2): the compiled take-off from t1, the path from t2.

        Between the end of the take-off and t2 the show time stays at the take-off's end (the hold).

        Args:
            utc: (T,) or scalar UTC, s.
            t1_utc: take-off UTC, s.
            t2_utc: path-start UTC, s.

        Returns:
            Show time, s, same shape as `utc`.
        """
        utc = np.asarray(utc, dtype=float)
        te = self.takeoff_end_s
        return np.where(utc >= t2_utc, te + (utc - t2_utc), np.minimum(utc - t1_utc, te))


@dataclass(frozen=True)
class FormationTiming:
    """When a formation is reached and left, and how many drones are parked."""

    name: str
    at_s: float
    hold_s: float
    n_parked: int


@dataclass(frozen=True)
class Encounter:
    """A closest approach between two drones."""

    drone_a: int
    """Drone number, from 1."""
    drone_b: int
    """Drone number, from 1, > drone_a."""
    t_s: float
    """Show time of the closest approach, s."""
    distance_m: float
    """Centre-to-centre distance, m."""
    phase: str
    """Name of the show phase it happens in."""


@dataclass(frozen=True)
class Validation:
    """What the compiler proved about the show."""

    passed: bool
    """Every hard check passed."""
    min_separation_m: float
    """Required centre-to-centre distance, m."""
    closest: tuple[Encounter, ...]
    """The closest encounters of the show, closest first (up to ten)."""
    peak_speed_xy_mps: float
    peak_speed_up_mps: float
    peak_speed_down_mps: float
    peak_accel_mps2: float
    peak_jerk_mps3: float
    min_altitude_m: float
    """Lowest altitude between take-off end and landing start, m."""
    bounds_min_m: tuple[float, float, float]
    """Lowest x, y, z any drone reaches, m."""
    bounds_max_m: tuple[float, float, float]
    """Highest x, y, z any drone reaches, m."""
    flight_time_s: float
    """Longest airborne time of any drone, s."""
    failures: tuple[str, ...] = ()
    """One line per failed check (empty when `passed`)."""
    notes: tuple[str, ...] = ()
    """Informational lines (detours taken, CAPT condition, parked drones)."""


@dataclass(frozen=True)
class Cue:
    """A named instant of the show (a beat of the music, a change of scene)."""

    name: str
    t_s: float
    """Show time, s."""


@dataclass(frozen=True, eq=False)
class Music:
    """The show's soundtrack, carried inside the compiled show."""

    file_name: str
    """Name of the audio file (no directory), e.g. `score.mp3`."""
    offset_s: float
    """Show time at which the audio file's start plays, s (negative: the show starts into the music)."""
    data: bytes
    """The audio file's bytes."""
    media_type: str = "audio/mpeg"
    """MIME type the browser plays it as."""

    def audio_time(self, show_t: np.ndarray | float) -> np.ndarray | float:
        """Position in the audio file at show times, s (negative before the music starts)."""
        return np.asarray(show_t) - self.offset_s if np.ndim(show_t) else float(show_t) - self.offset_s


@dataclass(frozen=True, eq=False)
class Show:
    """A compiled show."""

    name: str
    source_sha256: str
    origin: Origin
    heading_deg: float
    """Show x axis, degrees clockwise from north."""
    rate_hz: float
    """Export sample rate, Hz."""
    limits: Limits
    geofence: Geofence
    environment: Environment
    min_separation_m: float
    min_altitude_m: float
    takeoff_altitude_m: float
    home: np.ndarray
    """(N, 3) float64: each drone's pad (take-off and landing), m, show frame; row i is drone i+1."""
    segments: Segments
    formations: tuple[FormationTiming, ...]
    trajectories: tuple[Trajectory, ...]
    """One per drone, drone i+1 at index i."""
    lights: tuple[LightTrack, ...]
    """One per drone."""
    validation: Validation
    contingency: "ContingencyPlan | None" = None
    """The compiled contingency plan (`showfile.plan`); None only while the compiler builds the show."""
    format_version: int = FORMAT_VERSION
    cues: tuple[Cue, ...] = ()
    """Named instants, in time order."""
    music: Music | None = None
    """The soundtrack, or None."""
    placement_error_m: float = 0.3
    """Standard deviation of where a drone is put down around its pad, m (`takeoff.placement_error`)."""
    networks: Networks | None = None
    """Which link network each drone is on (`showfile.networks`); None given means the default blocks of 254."""

    def __post_init__(self) -> None:
        if self.networks is None:
            object.__setattr__(self, "networks", default_networks(len(self.trajectories)))

    @property
    def n_drones(self) -> int:
        """Number of drones."""
        return len(self.trajectories)

    @property
    def duration_s(self) -> float:
        """Show time from leaving the pads to the last landing, s."""
        return self.segments.end_s

    def positions_at(self, t: float) -> np.ndarray:
        """Every drone's position at one show time.

        Args:
            t: show time, s.

        Returns:
            (N, 3) float64, m, show frame.
        """
        return np.array([tr.evaluate(t) for tr in self.trajectories])
