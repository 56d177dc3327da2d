"""Between Skybrush shows and the compiled show model: import a `.skyc`, export `.skyc` and `.skyb`.

**Import.** Each drone's Bézier segments become exact polynomial pieces
(degree up to 7). Skybrush leaves the take-off to the autopilot, so a
trajectory may start above its home: the import then adds a climb from the
pad that arrives at the first point with the trajectory's own velocity and
acceleration (a quintic, as slow as the vehicle limits need), and likewise a
descent from the last point straight down to the ground. Show time 0 is the
moment the first drone leaves its pad; cues, music and lights move with it.
The lights' bytecode is decoded into colour keys. `settings.validation`
gives the limits it names (minimum distance, speeds, altitude); the others
are the show format's defaults. Geofence polygons give the performance box
(the polygons' bounding box; soft and hard 10 m and 20 m beyond) and are
checked themselves on the paths. The result then goes through the same
validation as a compiled show (`choreography.report`): a show that breaks a
hard check is refused with one line naming the check, the drones and the
time.

**Export.** Trajectories are fitted with C1 cubic Béziers whose deviation
from the compiled polynomials is certified (`bezier.deviation_bound`) after
rounding to what the file stores (1 mm in `.skyc`; the block's scale in
`.skyb`); the bound is reported and must stay within `EXPORT_TOLERANCE_M`.
Lights become bytecode on the 20 ms grid. A `.skyb` gets the trajectory, the
light program and a return-home plan with one entry per return window of
the compiled contingency plan (`rth`): go to the pad at the layer of the
drone's pick, timed as its route. Skybrush's player flies its own straight
lines there, so this plan is not the proven one.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path as _PolygonPath

from ..errors import InfeasibleShowError
from ..showfile.model import (POLY_ORDER, Cue, Encounter, Environment, Geofence, Limits, LightTrack, Music, Origin,
                              Segments, Show, Trajectory, Validation)
from .bezier import MAX_DEGREE, bezier_to_ppoly_coeffs, deviation_bound, fit_cubic
from .bytecode import encode_track, run_program
from .errors import SkybrushExportError, SkybrushFormatError
from .rth import rth_entries
from .skyb import (BLOCK_COMMENT, BLOCK_LIGHTS, BLOCK_RTH, BLOCK_TRAJECTORY, Segments as SkybSegments, decode_skyb,
                   encode_rth_block, encode_skyb, encode_trajectory_block)
from .skyc import SkycAudio, SkycCue, SkycDrone, SkycPolygon, SkycShow, SkycTrajectory

EXPORT_TOLERANCE_M = 0.01
"""Largest deviation an exported trajectory may have from the compiled one, m."""
FIT_TOLERANCE_M = 0.006
"""Tolerance of the cubic fit itself, leaving room for the rounding of what the file stores, m."""
SKYC_MERGE_TOLERANCE_M = 1e-6
"""A `.skyc` segment spans several compiled pieces only where it reproduces them to this, m."""
MAX_SEGMENT_S = 60.0
"""Longest exported segment, s (a `.skyb` segment holds at most 65.535 s)."""

DEFAULT_LIMITS = Limits(6.0, 2.5, 2.0, 3.0, 10.0, 1500.0)
"""Vehicle limits of an imported show where the `.skyc` names none (the show format's defaults)."""
DEFAULT_MIN_SEPARATION_M = 1.5
DEFAULT_MIN_ALTITUDE_M = 2.5
DEFAULT_ENVIRONMENT = Environment(max_wind_mps=4.0, breach_speed_mps=2.0)
"""Conditions an imported show is checked for (the paper's 2 m/s at the fence, 4 m/s wind)."""
_ORDER = MAX_DEGREE + 1
_ON_PAD_M = 0.01


@dataclass(frozen=True)
class ImportResult:
    """An imported show and what the import did to it."""

    show: Show
    notes: tuple[str, ...]
    """One line each: what was added, what was left out and why."""
    failures: tuple[str, ...]
    """Hard checks that failed (empty unless forced)."""


def _quintic(p0, v0, a0, p1, v1, a1, T: float) -> np.ndarray:
    """PPoly coefficients (6, 3), highest power first, of the quintic meeting both ends' p, v, a over [0, T]."""
    p0, v0, a0, p1, v1, a1 = (np.asarray(x, dtype=float) for x in (p0, v0, a0, p1, v1, a1))
    c0, c1, c2 = p0, v0, a0 / 2.0
    d = p1 - (c0 + c1 * T + c2 * T ** 2)
    e = v1 - (c1 + 2 * c2 * T)
    f = a1 - 2 * c2
    c3 = (10 * d - 4 * e * T + 0.5 * f * T ** 2) / T ** 3
    c4 = (-15 * d + 7 * e * T - f * T ** 2) / T ** 4
    c5 = (6 * d - 3 * e * T + 0.5 * f * T ** 2) / T ** 5
    return np.stack([c5, c4, c3, c2, c1, c0])


def _within_limits(c: np.ndarray, T: float, lim: Limits) -> bool:
    t = np.linspace(0.0, T, 65)
    powers = np.arange(5, -1, -1)
    vel = sum(c[i] * (powers[i] * t[:, None] ** max(powers[i] - 1, 0)) for i in range(5))
    acc = sum(c[i] * (powers[i] * (powers[i] - 1) * t[:, None] ** max(powers[i] - 2, 0)) for i in range(4))
    jer = sum(c[i] * (powers[i] * (powers[i] - 1) * (powers[i] - 2) * t[:, None] ** max(powers[i] - 3, 0))
              for i in range(3))
    return bool(np.hypot(vel[:, 0], vel[:, 1]).max() <= lim.max_speed_xy_mps and vel[:, 2].max() <= lim.max_speed_up_mps
                and (-vel[:, 2]).max() <= lim.max_speed_down_mps and np.linalg.norm(acc, axis=1).max() <= lim.max_accel_mps2
                and np.linalg.norm(jer, axis=1).max() <= lim.max_jerk_mps3)


def _join(p0, v0, a0, p1, v1, a1, lim: Limits) -> tuple[np.ndarray, float]:
    """The shortest quintic (on a 1 ms grid, growing 5 % a step) between two states within the limits."""
    dist = float(np.linalg.norm(np.asarray(p1) - np.asarray(p0)))
    T = max(0.2, dist / max(lim.max_speed_xy_mps, lim.max_speed_up_mps, lim.max_speed_down_mps))
    for _ in range(200):
        T = math.ceil(T * 1000.0) / 1000.0
        c = _quintic(p0, v0, a0, p1, v1, a1, T)
        if _within_limits(c, T, lim):
            return c, T
        T *= 1.05
    raise InfeasibleShowError(f"cannot join {np.round(p0, 2).tolist()} to {np.round(p1, 2).tolist()} within the "
                              "vehicle limits")


def _pieces(tr: SkycTrajectory) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory's segments as (breaks (K+1,), coeffs (8, K, 3)), zero-length segments dropped."""
    t = tr.times_s
    keep = [k for k in range(len(tr.segments)) if t[k + 1] - t[k] > 1e-9]
    if not keep:
        c = np.zeros((_ORDER, 1, 3))
        c[-1, 0] = tr.first_point
        return np.array([t[0], t[0] + 1e-3]), c
    coeffs = np.stack([bezier_to_ppoly_coeffs(tr.segments[k], t[k + 1] - t[k], _ORDER) for k in keep], axis=1)
    br = [t[keep[0]]]
    for k in keep:
        br.append(t[k + 1])
    return np.array(br), coeffs


def _pad(c: np.ndarray) -> np.ndarray:
    out = np.zeros((_ORDER,) + c.shape[1:])
    out[_ORDER - len(c):] = c
    return out


def _eval(breaks: np.ndarray, coeffs: np.ndarray, t: float, derivative: int, side: str) -> np.ndarray:
    """One-sided value of a piecewise polynomial at t (side 'right': the piece starting at t)."""
    k = int(np.searchsorted(breaks, t, side="right") - 1) if side == "right" else int(
        np.searchsorted(breaks, t, side="left") - 1)
    k = min(max(k, 0), coeffs.shape[1] - 1)
    c = coeffs[:, k, :]
    tau = t - breaks[k]
    for _ in range(derivative):
        c = c[:-1] * np.arange(len(c) - 1, 0, -1)[:, None]
    out = c[0].copy()
    for row in c[1:]:
        out = out * tau + row
    return out


def import_skyc(sky: SkycShow, path: str, sha256: str, *, force: bool = False) -> ImportResult:
    """Turn a decoded `.skyc` into a validated compiled show.

    Args:
        sky: the decoded file.
        path: its path, for messages.
        sha256: hash of its bytes, recorded as the show's source hash.
        force: return the show even when a hard check fails (marked invalid).

    Returns:
        The show, the import notes and the failures (empty unless `force`).

    Raises:
        SkybrushFormatError: a drone without a trajectory.
        InfeasibleShowError: a hard check fails (separation, dynamics, zone,
            altitude, geofence polygons, endurance) and `force` is not set.
    """
    from ..report import analyse_show

    notes: list[str] = []
    val = sky.validation
    lim = Limits(
        max_speed_xy_mps=val.get("maxVelocityXY", DEFAULT_LIMITS.max_speed_xy_mps),
        max_speed_up_mps=val.get("maxVelocityZUp", val.get("maxVelocityZ", DEFAULT_LIMITS.max_speed_up_mps)),
        max_speed_down_mps=val.get("maxVelocityZ", DEFAULT_LIMITS.max_speed_down_mps),
        max_accel_mps2=DEFAULT_LIMITS.max_accel_mps2, max_jerk_mps3=DEFAULT_LIMITS.max_jerk_mps3,
        endurance_s=DEFAULT_LIMITS.endurance_s)
    min_sep = val.get("minDistance", DEFAULT_MIN_SEPARATION_M)
    named = [k for k in ("minDistance", "maxVelocityXY", "maxVelocityZ", "maxVelocityZUp", "maxAltitude") if k in val]
    notes.append("limits from settings.validation: " + (", ".join(f"{k} = {val[k]:g}" for k in named) or "none") +
                 f"; acceleration {lim.max_accel_mps2:g} m/s^2, jerk {lim.max_jerk_mps3:g} m/s^3 and the rest are "
                 "nightshow's defaults")

    n = len(sky.drones)
    raw = []
    for i, d in enumerate(sky.drones):
        if d.trajectory is None:
            raise SkybrushFormatError(f"{path}: swarm.drones[{i}]: drone {i + 1} has no trajectory")
        raw.append(_pieces(d.trajectory))
    # Climbs from the pads and descents to the ground, where the trajectory does not begin or end there.
    starts, climbs, descents = [], [], []
    for i, (d, (br, co)) in enumerate(zip(sky.drones, raw)):
        p0 = _eval(br, co, br[0], 0, "right")
        home = d.home_m
        climb = None
        if np.linalg.norm(p0 - home) > _ON_PAD_M:
            v0, a0 = _eval(br, co, br[0], 1, "right"), _eval(br, co, br[0], 2, "right")
            climb = _join(home, np.zeros(3), np.zeros(3), p0, v0, a0, lim)
        climbs.append(climb)
        starts.append(br[0] - (climb[1] if climb else 0.0))
        p1 = _eval(br, co, br[-1], 0, "left")
        descent = None
        if p1[2] - home[2] > _ON_PAD_M:
            v1, a1 = _eval(br, co, br[-1], 1, "left"), _eval(br, co, br[-1], 2, "left")
            ground = np.array([p1[0], p1[1], home[2]])
            descent = _join(p1, v1, a1, ground, np.zeros(3), np.zeros(3), lim)
        descents.append(descent)
    t0 = float(min(starts))
    n_climb = sum(c is not None for c in climbs)
    if n_climb:
        gap = max(np.linalg.norm(_eval(br, co, br[0], 0, "right") - d.home_m)
                  for d, (br, co), c in zip(sky.drones, raw, climbs) if c is not None)
        notes.append(f"{n_climb} drone(s) start their trajectory off their home (up to {gap:.2f} m): a climb from the "
                     "pad was added before each (Skybrush leaves the take-off to the autopilot)")
    n_desc = sum(c is not None for c in descents)
    if n_desc:
        notes.append(f"{n_desc} drone(s) end their trajectory in the air: a descent straight down to the ground was "
                     "added after each")
    if abs(t0) > 1e-9:
        notes.append(f"show time 0 is Skybrush time {t0:.3f} s (the first drone leaves its pad); cues, music and "
                     "lights are shifted with it")
    trajs = []
    ends = []
    for i, ((br, co), climb, descent) in enumerate(zip(raw, climbs, descents)):
        b_list = [br - t0]
        c_list = [co]
        if climb is not None:
            c, T = climb
            b_list.insert(0, np.array([br[0] - t0 - T]))
            c_list.insert(0, _pad(c[:, None, :]))
        if descent is not None:
            c, T = descent
            b_list.append(np.array([br[-1] - t0 + T]))
            c_list.append(_pad(c[:, None, :]))
        breaks = np.concatenate(b_list)
        coeffs = np.concatenate(c_list, axis=1)
        if breaks[0] > 1e-9:                        # wait on the pad until this drone's take-off
            hold = np.zeros((_ORDER, 1, 3))
            hold[-1, 0] = sky.drones[i].home_m
            breaks = np.concatenate([[0.0], breaks])
            coeffs = np.concatenate([hold, coeffs], axis=1)
        breaks[0] = 0.0
        trajs.append((breaks, coeffs))
        ends.append(breaks[-1])
    end = float(max(ends))
    out_trajs = []
    for breaks, coeffs in trajs:
        if breaks[-1] < end - 1e-9:                # stay where it landed until the last drone lands
            hold = np.zeros((_ORDER, 1, 3))
            hold[-1, 0] = _eval(breaks, coeffs, breaks[-1], 0, "left")
            breaks = np.append(breaks, end)
            coeffs = np.concatenate([coeffs, hold], axis=1)
        out_trajs.append(Trajectory(breaks, coeffs))
    if all(not tr.coeffs[:_ORDER - POLY_ORDER].any() for tr in out_trajs):
        # Quintic or lower everywhere (a cubic Bezier show): stored as a compiled show's pieces, which changes
        # no value and lets the contingency plan, planned on quintics, fly from them.
        out_trajs = [Trajectory(tr.breaks, tr.coeffs[_ORDER - POLY_ORDER:].copy()) for tr in out_trajs]
    home = np.stack([d.home_m for d in sky.drones])
    landed = np.stack([tr.evaluate(end) for tr in out_trajs])
    off_pad = np.linalg.norm(landed[:, :2] - home[:, :2], axis=1)
    if np.any(off_pad > 0.5):
        k = int(np.argmax(off_pad))
        notes.append(f"{int((off_pad > 0.5).sum())} drone(s) land away from their home (drone {k + 1}: "
                     f"{off_pad[k]:.1f} m): Skybrush lands below the last point")

    # Lights: the program's 0 is Skybrush time 0.
    lights = []
    light_notes: set[str] = set()
    for i, d in enumerate(sky.drones):
        tl = run_program(d.lights, horizon_ms=int(math.ceil((end + t0) * 1000)) + 1, name=f"drone {i + 1} lights")
        for nt in tl.notes:
            light_notes.add(nt.split(": ", 1)[1])
        lights.append(_clip_track(tl.to_track(offset_s=-t0)))
    for nt in sorted(light_notes):
        notes.append(f"light programs: {nt}")
    if not any(d.has_lights for d in sky.drones):
        notes.append("no light programs: every drone is white, as in Skybrush")
    kept_out = []
    if any(d.has_yaw for d in sky.drones):
        kept_out.append("yaw control (nightshow flies a fixed heading)")
    if any(d.has_pyro for d in sky.drones):
        kept_out.append("pyro programs (nightshow flies lights only)")
    kept_out += list(sky.ignored)
    for k in kept_out:
        notes.append(f"kept out: {k}")

    # Phases from the paths: airborne once every drone is above the minimum altitude.
    min_alt = DEFAULT_MIN_ALTITUDE_M
    t = np.arange(0.0, end + 0.05, 0.05)
    z = np.stack([tr.evaluate(t)[:, 2] for tr in out_trajs], axis=1) - home[None, :, 2]
    up = z >= min_alt
    flying = up.any(axis=0)
    if not flying.any():
        raise InfeasibleShowError(f"{path}: no drone climbs above {min_alt:g} m; nothing to fly")
    first = np.array([t[np.argmax(up[:, i])] for i in range(n) if flying[i]])
    last = np.array([t[len(t) - 1 - np.argmax(up[::-1, i])] for i in range(n) if flying[i]])
    takeoff_end = float(first.max())
    landing_start = float(max(last.min(), takeoff_end))
    segments = Segments(takeoff_end, takeoff_end, landing_start, landing_start, end)

    # Geofence boxes.
    all_pts = np.concatenate([tr.evaluate(t) for tr in out_trajs])
    if sky.geofence and any(p.is_inclusion for p in sky.geofence):
        inc = np.concatenate([p.points_m for p in sky.geofence if p.is_inclusion])
        half = np.abs(inc[:, :2]).max(axis=0)
        height = val.get("maxAltitude", _ceil5(all_pts[:, 2].max() + 5.0))
        notes.append(f"performance zone: the geofence polygons' bounding box, {2 * half[0]:g} x {2 * half[1]:g} m, "
                     f"{height:g} m high; soft and hard fences 10 m and 20 m beyond")
    else:
        # 10 m around the paths: room for a return on the backup GPS to step out of a formation (the
        # contingency plan's separation + backup GPS error, 4.5 m at 1.5 m) wherever the paths reach the box.
        half = np.array([_ceil5(np.abs(all_pts[:, 0]).max() + 10.0), _ceil5(np.abs(all_pts[:, 1]).max() + 10.0)])
        height = val.get("maxAltitude", _ceil5(all_pts[:, 2].max() + 5.0))
        notes.append(f"no geofence in the file: performance zone {2 * half[0]:g} x {2 * half[1]:g} x {height:g} m "
                     "around the paths (10 m beyond them sideways, 5 m above); soft and hard fences 10 m and 20 m beyond")
    perf = (float(2 * half[0]), float(2 * half[1]), float(height))
    fence = Geofence(perf, (perf[0] + 20, perf[1] + 20, perf[2] + 10), (perf[0] + 40, perf[1] + 40, perf[2] + 20))

    origin = Origin(*sky.origin) if sky.origin is not None else Origin(0.0, 0.0, 0.0)
    if sky.origin is None:
        notes.append("no environment.location: the origin is 0 N, 0 E, 0 m (set it before flying)")
    cues = tuple(sorted((Cue(c.name, c.time_s - t0) for c in sky.cues), key=lambda c: c.t_s))
    music = None
    if sky.audio is not None:
        music = Music(sky.audio.filename, sky.audio.start_time_s - t0, sky.audio.data, sky.audio.media_type)
    placeholder = Validation(True, min_sep, (), 0, 0, 0, 0, 0, 0, (0, 0, 0), (0, 0, 0), 0)
    show = Show(name=sky.title, source_sha256=sha256, origin=origin, heading_deg=sky.orientation_deg, rate_hz=50.0,
                limits=lim, geofence=fence, environment=DEFAULT_ENVIRONMENT, min_separation_m=min_sep,
                min_altitude_m=min_alt, takeoff_altitude_m=min_alt, home=home, segments=segments, formations=(),
                trajectories=tuple(out_trajs), lights=tuple(lights), validation=placeholder, cues=cues, music=music)

    plan, plan_failure = _plan(show)
    show = dataclasses.replace(show, contingency=plan)
    report = analyse_show(show)
    failures = list(report.failures())
    if plan_failure is not None:
        # The show's own failures first (a plan cannot be proven around a show that is not), then why
        # there is no plan, in place of the check's "no plan".
        failures = [f for f in failures if not f.startswith("contingency plan:")] + [plan_failure]
    failures += _polygon_failures(sky.geofence, out_trajs)
    # Corners (velocity jumps at segment joins) are legal in a .skyc and Skybrush flies them; they are
    # reported, and the emulation shows how closely the controller follows them.
    notes += [f"warning: {k}" for k in _kink_failures(out_trajs, lim)]
    dyn = report.dynamics
    sep_a, sep_b, sep_t = report.closest_at
    closest = (Encounter(sep_a, sep_b, sep_t, float(report.closest_m), "show"),) if n > 1 else ()
    pos = report.positions
    air = (report.times_s >= segments.takeoff_end_s) & (report.times_s <= segments.landing_start_s)
    validation = Validation(
        passed=not failures, min_separation_m=min_sep, closest=closest,
        peak_speed_xy_mps=float(dyn.speed_xy.max()), peak_speed_up_mps=float(dyn.climb.max()),
        peak_speed_down_mps=float(dyn.descent.max()), peak_accel_mps2=float(dyn.accel.max()),
        peak_jerk_mps3=float(dyn.jerk.max()),
        min_altitude_m=float(pos[air, :, 2].min()) if air.any() else 0.0,
        bounds_min_m=tuple(float(x) for x in pos.reshape(-1, 3).min(axis=0)),
        bounds_max_m=tuple(float(x) for x in pos.reshape(-1, 3).max(axis=0)),
        flight_time_s=float(report.flight_s.max()), failures=tuple(failures), notes=tuple(notes))
    show = Show(**{**{f: getattr(show, f) for f in show.__dataclass_fields__}, "validation": validation})
    if failures and not force:
        more = len(failures) - 1
        raise InfeasibleShowError(f"{path}: {failures[0]}" + (f" (and {more} more)" if more else ""))
    return ImportResult(show, tuple(notes), tuple(failures))


def _plan(show: Show) -> tuple:
    """The imported show's contingency plan (`choreography.contingency`), at the defaults of a show source's
    `[safety]` contingency keys with the show's own separation: (plan, None), or (None, why not)."""
    from ..contingency.plan import PlanOptions, plan_contingency
    from ..errors import ContingencyError

    for i, tr in enumerate(show.trajectories):
        if tr.coeffs[:-POLY_ORDER].any():
            return None, (f"contingency plan: drone {i + 1}'s trajectory has Bezier segments of degree above 5, and "
                          "the plan is planned on quintic pieces: export the show with cubic segments")
    try:
        return plan_contingency(show, PlanOptions(show.min_separation_m), lambda frac: None), None
    except ContingencyError as exc:
        return None, f"contingency plan: {exc}"


def _ceil5(x: float) -> float:
    return 5.0 * math.ceil(x / 5.0)


def _clip_track(track: LightTrack) -> LightTrack:
    """Keys before show time 0 folded into one key at 0 (the colour the program shows then)."""
    before = track.t_s < 0
    if not before.any():
        return track
    c0 = np.rint(track.evaluate(0.0)).astype(np.uint8)
    keep = ~before
    return LightTrack(np.concatenate([[0.0], track.t_s[keep]]), np.vstack([c0[None], track.rgb[keep]]),
                      np.concatenate([[0.0], track.fade_s[keep]]))


def _polygon_failures(polygons: tuple[SkycPolygon, ...], trajs: list[Trajectory], dt: float = 0.1) -> list[str]:
    """Drones outside every inclusion polygon or inside an exclusion polygon (sampled every dt)."""
    inc = [p for p in polygons if p.is_inclusion]
    exc = [p for p in polygons if not p.is_inclusion]
    if not polygons:
        return []
    out = []
    for i, tr in enumerate(trajs):
        t = np.arange(tr.breaks[0], tr.breaks[-1] + dt / 2, dt)
        xy = tr.evaluate(t)[:, :2]
        inside = np.zeros(len(t), bool) if inc else np.ones(len(t), bool)
        for p in inc:
            inside |= _PolygonPath(p.points_m[:, :2]).contains_points(xy, radius=1e-9)
        for p in exc:
            inside &= ~_PolygonPath(p.points_m[:, :2]).contains_points(xy)
        if not inside.all():
            k = int(np.argmin(inside))
            out.append(f"drone {i + 1}: at ({xy[k, 0]:.2f}, {xy[k, 1]:.2f}) at t={t[k]:.2f} s it is outside the "
                       "geofence polygons")
    return out


def _kink_failures(trajs: list[Trajectory], lim: Limits) -> list[str]:
    """The largest velocity jump at a piece join (a corner: an instant change of velocity needs unbounded acceleration).

    A jump is tolerated up to what the acceleration limit gives in one 20 ms control period.
    """
    allowed = lim.max_accel_mps2 * 0.02
    worst = (0.0, 0, 0.0)
    for i, tr in enumerate(trajs):
        if len(tr.breaks) < 3:
            continue
        pp = tr.ppoly().derivative(1)
        inner = tr.breaks[1:-1]
        h_prev = inner - tr.breaks[:-2]
        left = np.stack([np.polyval(pp.c[:, k - 1, ax], h_prev[k - 1]) for k in range(1, len(tr.breaks) - 1)
                         for ax in range(3)]).reshape(-1, 3)
        right = pp.c[-1, 1:, :]
        jump = np.linalg.norm(left - right, axis=1)
        k = int(np.argmax(jump))
        if jump[k] > worst[0]:
            worst = (float(jump[k]), i, float(inner[k]))
    if worst[0] > allowed + 1e-9:
        return [f"drone {worst[1] + 1}: velocity jumps by {worst[0]:.2f} m/s at t={worst[2]:.2f} s (a corner in the "
                f"path; at most {allowed:.2f} m/s fits the acceleration limit {lim.max_accel_mps2:g} m/s^2 in a 20 ms "
                "control step)"]
    return []


# ----------------------------------------------------------------------------------------------- export


@dataclass(frozen=True)
class ExportReport:
    """How closely an export follows the compiled show."""

    bound_m: np.ndarray
    """(N,) certified deviation bound per drone after rounding, m."""
    n_segments: np.ndarray
    """(N,) segments per drone."""

    def summary(self) -> str:
        """One line: worst bound and segment counts."""
        w = int(np.argmax(self.bound_m))
        return (f"max deviation from the compiled trajectories {self.bound_m[w] * 1000:.2f} mm (certified bound, "
                f"drone {w + 1}; limit {EXPORT_TOLERANCE_M * 1000:g} mm); {int(self.n_segments.sum())} cubic segments, "
                f"{int(self.n_segments.min())}-{int(self.n_segments.max())} per drone")


def _groups(show: Show) -> list[list[int]]:
    """Drones sharing the same breaks (a compiled show: all of them), fitted together."""
    groups: list[list[int]] = []
    keys: list[np.ndarray] = []
    for i, tr in enumerate(show.trajectories):
        for g, b in zip(groups, keys):
            if b.shape == tr.breaks.shape and np.array_equal(b, tr.breaks):
                g.append(i)
                break
        else:
            groups.append([i])
            keys.append(tr.breaks)
    return groups


def _fleet_functions(show: Show, idx: list[int]):
    order = max(show.trajectories[i].coeffs.shape[0] for i in idx)
    breaks = show.trajectories[idx[0]].breaks
    coeffs = np.stack([_pad_to(show.trajectories[i].coeffs, order) for i in idx], axis=2)   # (C, K, N, 3)
    dcoeffs = coeffs[:-1] * np.arange(order - 1, 0, -1)[:, None, None, None]

    def ev(c: np.ndarray, t: np.ndarray, side: str = "right") -> np.ndarray:
        tt = np.clip(t, breaks[0], breaks[-1])
        k = np.searchsorted(breaks, tt, side=side) - 1
        k = np.clip(k, 0, len(breaks) - 2)
        tau = (tt - breaks[k])[:, None, None]
        cc = c[:, k]
        out = cc[0]
        for row in cc[1:]:
            out = out * tau + row
        return out

    return breaks, (lambda t: ev(coeffs, t)), (lambda t, side="right": ev(dcoeffs, t, side))


def _pad_to(c: np.ndarray, order: int) -> np.ndarray:
    if c.shape[0] == order:
        return c
    out = np.zeros((order,) + c.shape[1:])
    out[order - c.shape[0]:] = c
    return out


def fit_show(show: Show, tol_m: float = FIT_TOLERANCE_M, *, millisecond_grid: bool = True,
             merge_tol_m: float | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Cubic Bézier segments for every drone: per drone (times (S+1,), points (S, 4, 3)).

    Args:
        show: the compiled show.
        tol_m: fit tolerance, m.
        millisecond_grid: segment ends on whole milliseconds (`.skyb`), else at the show's breaks.
        merge_tol_m: tolerance for segments spanning several pieces (see `bezier.fit_cubic`).

    Returns:
        One (times, points) per drone.

    Raises:
        SkybrushExportError: a path cannot be fitted (a trajectory not on whole milliseconds at its ends).
    """
    out: list[tuple[np.ndarray, np.ndarray] | None] = [None] * show.n_drones
    for idx in _groups(show):
        breaks, pos, vel = _fleet_functions(show, idx)
        try:
            fit = fit_cubic(breaks, pos, vel, tol_m, MAX_SEGMENT_S, millisecond_grid=millisecond_grid,
                            merge_tol_m=merge_tol_m)
        except ValueError as exc:
            raise SkybrushExportError(f"drone {idx[0] + 1}: {exc}") from exc
        for j, i in enumerate(idx):
            out[i] = (fit.times_s, fit.points[:, :, j, :])
    return out  # type: ignore[return-value]


def _bound(show_tr: Trajectory, cand: Trajectory) -> float:
    ref = lambda t: show_tr.evaluate(t)[:, None, :]     # noqa: E731
    got = lambda t: cand.evaluate(t)[:, None, :]        # noqa: E731
    b = np.union1d(show_tr.breaks, cand.breaks)
    return float(deviation_bound(ref, got, float(show_tr.breaks[0]), float(show_tr.breaks[-1]), b)[0])


def _check_bound(bounds: np.ndarray, what: str) -> None:
    if bounds.max() > EXPORT_TOLERANCE_M:
        w = int(np.argmax(bounds))
        raise SkybrushExportError(f"drone {w + 1}: the {what} deviates up to {bounds[w] * 1000:.1f} mm from the "
                                  f"compiled trajectory, more than {EXPORT_TOLERANCE_M * 1000:g} mm")


def _validation_settings(show: Show) -> dict[str, float]:
    return {"minDistance": show.min_separation_m, "maxVelocityXY": show.limits.max_speed_xy_mps,
            "maxVelocityZ": show.limits.max_speed_down_mps, "maxVelocityZUp": show.limits.max_speed_up_mps,
            "maxAltitude": show.geofence.performance_m[2]}


def export_skyc(show: Show) -> tuple[SkycShow, ExportReport]:
    """The show as a Skybrush compiled show, with its certified deviation.

    Args:
        show: the compiled show.

    Returns:
        (the `.skyc` model, the deviation report).

    Raises:
        SkybrushExportError: the bound exceeds `EXPORT_TOLERANCE_M`.
    """
    from .skyc import decode_skyc, encode_skyc

    # Segments at the show's own breaks, merged only where that changes nothing (1 um): the compiler's
    # straight legs are cubic pieces and come out exact, so the file keeps the compiled derivatives.
    fits = fit_show(show, millisecond_grid=False, merge_tol_m=SKYC_MERGE_TOLERANCE_M)
    drones = []
    for i, (times, pts) in enumerate(fits):
        segs = tuple(pts[k] for k in range(len(pts)))
        tr = SkycTrajectory(times, segs, 0.0, show.segments.landing_start_s, first_point=pts[0, 0])
        drones.append(SkycDrone(show.home[i].copy(), tr, encode_track(show.lights[i])))
    gf = show.geofence
    hx, hy = gf.performance_m[0] / 2, gf.performance_m[1] / 2
    polygon = SkycPolygon(True, np.array([[hx, hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0], [hx, -hy, 0.0]]))
    audio = None
    if show.music is not None:
        audio = SkycAudio(show.music.data, show.music.file_name, show.music.media_type, show.music.offset_s)
    seg = show.segments
    sky = SkycShow(show.name, tuple(drones), (show.origin.lat_deg, show.origin.lon_deg, show.origin.amsl_m),
                   show.heading_deg, "outdoor", tuple(SkycCue(c.name, c.t_s) for c in show.cues), audio,
                   _validation_settings(show), (polygon,), "return",
                   {"takeoff": (0.0, seg.takeoff_end_s), "show": (seg.takeoff_end_s, seg.landing_start_s),
                    "landing": (seg.landing_start_s, seg.end_s)})
    # Certify what the file will hold: encode, decode, compare with the compiled polynomials.
    back = decode_skyc(encode_skyc(sky), "<export>")
    bounds = np.zeros(show.n_drones)
    for i, d in enumerate(back.drones):
        br, co = _pieces(d.trajectory)
        bounds[i] = _bound(show.trajectories[i], Trajectory(br, co))
    _check_bound(bounds, ".skyc trajectory")
    return sky, ExportReport(bounds, np.array([len(f[1]) for f in fits]))


def _scale_for(max_abs_mm: float) -> int:
    """The finest `.skyb` coordinate unit (mm) whose 16-bit range holds the largest coordinate."""
    scale = max(1, int(math.ceil(max_abs_mm / 32767.0)))
    if scale > 127:
        raise SkybrushExportError(f"a coordinate of {max_abs_mm / 1000:.1f} m is beyond what a .skyb holds "
                                  f"({127 * 32767 / 1000:.0f} m)")
    return scale


def export_skyb(show: Show) -> tuple[list[bytes], ExportReport]:
    """One `.skyb` (version 2, with CRC) per drone: trajectory, light program, return-home plan, a comment.

    Args:
        show: the compiled show.

    Returns:
        (file bytes per drone, the deviation report).

    Raises:
        SkybrushExportError: a block beyond 65535 bytes, a coordinate out of
            range, or a deviation beyond `EXPORT_TOLERANCE_M`.
    """
    max_abs = max(float(np.abs(tr.coeffs[-1]).max()) for tr in show.trajectories) * 1000.0
    max_abs = max(max_abs, float(np.abs(show.home).max()) * 1000.0)
    scale = _scale_for(max_abs * 1.01 + 1.0)
    # Rounding to the scale moves a control point by up to sqrt(3)/2 scale; the fit gets what is left.
    tol = min(FIT_TOLERANCE_M, EXPORT_TOLERANCE_M - 0.9e-3 * scale)
    if tol < 1e-3:
        raise SkybrushExportError(f"coordinates up to {max_abs / 1000:.0f} m need a .skyb scale of {scale} mm, too "
                                  f"coarse to stay within {EXPORT_TOLERANCE_M * 1000:g} mm of the compiled "
                                  "trajectories; move the show origin closer to the paths")
    fits = fit_show(show, tol)
    files = []
    bounds = np.zeros(show.n_drones)
    for i, (times, pts) in enumerate(fits):
        ms = np.rint(times * 1000.0).astype(np.int64)
        segs = SkybSegments(np.diff(ms), pts * 1000.0)
        try:
            traj = encode_trajectory_block(pts[0, 0] * 1000.0, segs, scale)
            lights = encode_track(show.lights[i])
            blocks = [(BLOCK_TRAJECTORY, traj), (BLOCK_LIGHTS, lights)]
            if show.contingency is not None:
                points, entries = rth_entries(show, i, scale)
                blocks.append((BLOCK_RTH, encode_rth_block(points * 1000.0, entries, scale,
                                                           show.limits.max_accel_mps2 * 1000.0)))
            comment = f"nightshow: {show.name}, drone {i + 1} of {show.n_drones}".encode()
            data = encode_skyb(blocks + [(BLOCK_COMMENT, comment)])
        except ValueError as exc:
            raise SkybrushExportError(f"drone {i + 1}: {exc}") from exc
        back = decode_skyb(data, f"drone {i + 1}")
        bounds[i] = _bound(show.trajectories[i], back.trajectory.to_trajectory())
        files.append(data)
    _check_bound(bounds, ".skyb trajectory")
    return files, ExportReport(bounds, np.array([len(f[1]) for f in fits]))
