"""Validation of a compiled show: every check a show director signs off on.

Each check reads only the compiled show (`choreography.showfile`), so
`nightshow validate FILE` re-proves a file it did not compile. Hard checks
fail the show (the compiler refuses to write it, `validate` exits 1); advisory
checks are reported but do not fail it.

Hard: separation (re-proved on the stored polynomials, below), dynamics
against the vehicle limits, the performance zone, the minimum altitude, the
geofence margins, the energy estimate and the contingency plan (every
scenario re-proved from the file by `choreography.contingency.proof`).
Informational: the safety-descending residual risk (`contingency.descent`).

**Separation from the file.** Frames every `dt`; on each, every pair within
reach (a k-d tree query) gets a margin from its drones' speed bounds over the
frame, |v(t)| <= |v(t_k)| + A dt / 2 (A the acceleration limit, itself
checked), so a pair whose sampled distance minus that margin stays above the
minimum is proved clear between frames. The rest are bisected on the pair's
own two polynomials until proved clear or found closer (branch and bound).

**Geofence margins** (paper 7.3.1). A drone breaching the soft fence is
confirmed out after `CONFIRM_SAMPLES` samples at `GEOFENCE_RATE_HZ` (0.5 s);
meanwhile it runs on at its breach speed plus the wind, then brakes at the
acceleration limit: drift = (v + w) t_c + (v + w)^2 / (2 A). That must fit
between the soft and the hard fence. Past the hard fence the flight is
terminated; the drone falls from at most the hard fence's height H at up to
the horizontal speed limit: drift = V sqrt(2 H / g), rounded up to 5 m. The
safety boundary is the hard fence grown by that on every side (the paper's
model, which leaves wind out of the fall: with 6 m/s and 80 m it gives the
paper's 170 x 170 x 80 m).

**Energy** (an estimate, not a battery model). Power relative to hover is
1 + 0.15 (|v_xy| / V_xy)^2 + 0.25 max(v_z, 0) / V_up + 0.1 |a| / A: faster
flight, climbing and manoeuvring cost more. Its integral over the flight, in
hover-seconds, must stay within `vehicle.endurance` (the hover endurance).

**Contingency** (paper 7.2.2). The plan stored in the file is proven again:
for every window, each drone's return-home and safety-landing route against
every other drone flying the show (single departure), and every drone's route
against every other's (the whole fleet aborting together), in continuous
time; the routes against the vehicle limits and the zone; the windows tiling
the show. The columns below each drone (a descent without GPS) are checked
again and the stretches not proven clear listed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .separation import CLOSEST_TIE_M, SEPARATION_TOLERANCE_M, bisect_pairs, tie_first
from .showfile.model import Show, Trajectory

GEOFENCE_RATE_HZ = 10.0
"""Geofence evaluation rate (paper 7.3.1)."""
CONFIRM_SAMPLES = 5
"""Consecutive outside samples that confirm a breach."""
G = 9.80665
_ROUND_M = 5.0


@dataclass(frozen=True)
class Check:
    """One check's outcome."""

    name: str
    passed: bool
    hard: bool
    """A failed hard check fails the show."""
    summary: str
    """One line: what was measured against what."""
    info: bool = False
    """Informational (a residual risk listed, not a pass or a fail)."""


@dataclass(frozen=True)
class GeofenceMargins:
    """Paper 7.3.1's drift computation."""

    confirm_s: float
    breach_speed_mps: float
    wind_mps: float
    decel_mps2: float
    confirm_drift_m: float
    """Distance covered while the breach is being confirmed, m."""
    braking_drift_m: float
    """Distance to stop afterwards, m."""
    soft_drift_m: float
    """Their sum: how far past the soft fence a drone can get, horizontally, m."""
    soft_drift_vertical_m: float
    soft_to_hard_m: tuple[float, float]
    """Margin between soft and hard fence, (horizontal, vertical), m."""
    termination_drift_m: float
    """Horizontal fall distance after termination, m (before rounding)."""
    safety_box_m: tuple[float, float, float]
    """Computed safety boundary, m."""


def geofence_margins(soft: tuple[float, float, float], hard: tuple[float, float, float], breach_speed: float,
                     wind: float, decel: float, climb: float, max_speed_xy: float) -> GeofenceMargins:
    """The geofence drift and safety-boundary computation of paper 7.3.1.

    Args:
        soft: soft fence box (x, y, z), m.
        hard: hard fence box, m.
        breach_speed: ground speed when crossing the soft fence, m/s.
        wind: strongest wind, m/s (assumed to blow the drone outward).
        decel: braking deceleration (the acceleration limit), m/s^2.
        climb: fastest climb, m/s (the vertical breach speed).
        max_speed_xy: horizontal speed limit (the speed at a hard breach), m/s.

    Returns:
        The margins.
    """
    t_c = CONFIRM_SAMPLES / GEOFENCE_RATE_HZ
    v = breach_speed + wind
    confirm = v * t_c
    braking = v * v / (2 * decel)
    vertical = climb * t_c + climb * climb / (2 * decel)
    fall = max_speed_xy * math.sqrt(2 * hard[2] / G)
    grow = math.ceil(fall / _ROUND_M - 1e-9) * _ROUND_M
    box = (hard[0] + 2 * grow, hard[1] + 2 * grow, hard[2])
    margin_h = min(hard[0] - soft[0], hard[1] - soft[1]) / 2
    return GeofenceMargins(t_c, breach_speed, wind, decel, confirm, braking, confirm + braking, vertical,
                           (margin_h, hard[2] - soft[2]), fall, box)


@dataclass(frozen=True)
class DroneDynamics:
    """Per-drone peaks, (N,) arrays."""

    speed_xy: np.ndarray
    climb: np.ndarray
    descent: np.ndarray
    accel: np.ndarray
    jerk: np.ndarray


@dataclass(frozen=True)
class ShowReport:
    """Everything `nightshow report` shows."""

    checks: tuple[Check, ...]
    times_s: np.ndarray
    """(T,) frame times, s."""
    min_distance_m: np.ndarray
    """(T,) fleet-wide nearest-neighbour distance at each frame (airborne drones), m."""
    closest_m: float
    """Proved minimum separation over the whole show, m."""
    closest_at: tuple[int, int, float]
    """(drone, drone, t) of it."""
    dynamics: DroneDynamics
    margins: GeofenceMargins
    flight_s: np.ndarray
    """(N,) airborne time per drone, s."""
    energy_s: np.ndarray
    """(N,) energy estimate per drone, hover-seconds."""
    contingency: "PlanProof"
    """The contingency plan proven again (`contingency.proof.PlanProof`)."""
    descent_risk: tuple
    """The safety-descending stretches not proven clear (`showfile.DescentRisk`), recomputed."""
    positions: np.ndarray
    """(T, N, 3) positions at the frames, m (for the plots)."""
    colors: np.ndarray
    """(T, N, 3) colours 0-255 at the frames."""

    @property
    def passed(self) -> bool:
        """Every hard check passed."""
        return all(c.passed for c in self.checks if c.hard)

    def failures(self) -> list[str]:
        """One line per failed hard check."""
        return [f"{c.name}: {c.summary}" for c in self.checks if c.hard and not c.passed]


def sample_fleet(show: Show, times: np.ndarray, derivative: int = 0) -> np.ndarray:
    """Every drone at every time: (T, N, 3).

    Args:
        show: the show.
        times: (T,) show times, s.
        derivative: 0 position, 1 velocity, 2 acceleration, 3 jerk.

    Returns:
        (T, N, 3) float64.
    """
    return np.stack([tr.evaluate(times, derivative) for tr in show.trajectories], axis=1)


def analyse_show(show: Show, *, dt: float = 0.1) -> ShowReport:
    """Run every check on a compiled show.

    Args:
        show: the show.
        dt: frame step for the separation proof and the plots, s.

    Returns:
        The report.
    """
    lim = show.limits
    seg = show.segments
    times = np.arange(0.0, seg.end_s + dt / 2, dt)
    pos = sample_fleet(show, times)
    vel = sample_fleet(show, times, 1)
    checks = []

    sep_min, sep_at, series = _separation(show, times, pos, vel, dt)
    checks.append(Check("separation", sep_min >= show.min_separation_m - SEPARATION_TOLERANCE_M, True,
                        f"closest {sep_min:.2f} m (drones {sep_at[0]} and {sep_at[1]} at t={sep_at[2]:.2f} s), "
                        f"required {show.min_separation_m:g} m"))

    dyn = _dynamics(show)
    for label, arr, limit, unit in (("horizontal speed", dyn.speed_xy, lim.max_speed_xy_mps, "m/s"),
                                    ("climb rate", dyn.climb, lim.max_speed_up_mps, "m/s"),
                                    ("descent rate", dyn.descent, lim.max_speed_down_mps, "m/s"),
                                    ("acceleration", dyn.accel, lim.max_accel_mps2, "m/s^2"),
                                    ("jerk", dyn.jerk, lim.max_jerk_mps3, "m/s^3")):
        worst = int(np.argmax(arr))
        ok = arr[worst] <= limit * (1 + 1e-6) + 1e-9
        checks.append(Check(label, ok, True, f"peak {arr[worst]:.3f} {unit} (drone {worst + 1}) against the "
                                             f"limit {limit:g} {unit}"))

    half = np.asarray(show.geofence.performance_m) / 2
    xy_out = np.abs(pos[..., :2]) > half[:2] + 1e-6
    z_out = pos[..., 2] > show.geofence.performance_m[2] + 1e-6
    outside = xy_out.any(axis=-1) | z_out
    if outside.any():
        k, i = np.argwhere(outside)[0]
        p = pos[k, i]
        checks.append(Check("performance zone", False, True, f"drone {i + 1} at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) "
                                                            f"at t={times[k]:.2f} s is outside "
                                                            f"{list(show.geofence.performance_m)} m"))
    else:
        checks.append(Check("performance zone", True, True,
                            f"every path inside {list(show.geofence.performance_m)} m"))
    air = (times >= seg.takeoff_end_s - 1e-9) & (times <= seg.landing_start_s + 1e-9)
    zmin = pos[air, :, 2]
    k, i = np.unravel_index(int(np.argmin(zmin)), zmin.shape)
    checks.append(Check("minimum altitude", zmin[k, i] >= show.min_altitude_m - 1e-6, True,
                        f"lowest {zmin[k, i]:.2f} m (drone {i + 1} at t={times[air][k]:.2f} s) between take-off "
                        f"and landing, required {show.min_altitude_m:g} m"))

    env = show.environment
    m = geofence_margins(show.geofence.soft_m, show.geofence.hard_m, env.breach_speed_mps, env.max_wind_mps,
                         lim.max_accel_mps2, lim.max_speed_up_mps, lim.max_speed_xy_mps)
    ok_soft = m.soft_drift_m <= m.soft_to_hard_m[0] + 1e-9 and m.soft_drift_vertical_m <= m.soft_to_hard_m[1] + 1e-9
    checks.append(Check("soft -> hard geofence margin", ok_soft, True,
                        f"drift after a soft breach {m.soft_drift_m:.1f} m horizontal ({m.confirm_drift_m:.1f} m "
                        f"while confirming + {m.braking_drift_m:.1f} m braking), {m.soft_drift_vertical_m:.1f} m "
                        f"vertical; margins {m.soft_to_hard_m[0]:g} m and {m.soft_to_hard_m[1]:g} m"))
    box = m.safety_box_m
    if show.geofence.safety_m is not None:
        given = show.geofence.safety_m
        ok = all(g >= c - 1e-9 for g, c in zip(given, box))
        checks.append(Check("hard -> safety boundary margin", ok, True,
                            f"termination drift {m.termination_drift_m:.1f} m needs a safety boundary of "
                            f"{box[0]:g} x {box[1]:g} x {box[2]:g} m; declared {given[0]:g} x {given[1]:g} x "
                            f"{given[2]:g} m"))
    else:
        checks.append(Check("hard -> safety boundary margin", True, False,
                            f"termination drift {m.termination_drift_m:.1f} m: keep the public outside "
                            f"{box[0]:g} x {box[1]:g} x {box[2]:g} m (no safety box declared)"))

    flight, energy = _endurance(show, times, pos, vel, dt)
    worst = int(np.argmax(energy))
    checks.append(Check("endurance", energy[worst] <= lim.endurance_s, True,
                        f"drone {worst + 1} uses {energy[worst]:.0f} hover-s of energy in {flight[worst]:.0f} s of "
                        f"flight ({100 * energy[worst] / lim.endurance_s:.0f}% of {lim.endurance_s:g} s)"))

    proof, risk = _contingency(show)
    checks += contingency_checks(show, proof, risk)
    colors = np.stack([lt.evaluate(times) for lt in show.lights], axis=1)
    return ShowReport(tuple(checks), times, series, sep_min, sep_at, dyn, m, flight, energy, proof, tuple(risk),
                      pos, colors)


def _separation(show: Show, times, pos, vel, dt) -> tuple[float, tuple[int, int, float], np.ndarray]:
    """Proved fleet minimum and the per-frame nearest-neighbour series."""
    n = show.n_drones
    a_lim = show.limits.max_accel_mps2
    min_sep = show.min_separation_m
    series = np.full(len(times), np.inf)
    best = (math.inf, (0, 0, 0.0))
    if n < 2:
        return math.inf, (0, 0, 0.0), series
    ties: list[tuple[float, int, int, float]] = []                    # (d, a, b, t) near the minimum
    speed = np.linalg.norm(vel, axis=-1) + a_lim * dt / 2           # (T, N) bound over each frame
    candidates: list[tuple[float, int, int, int]] = []                # (frame's lower bound, frame, a, b)
    for k, t in enumerate(times):
        p = pos[k]
        tree = cKDTree(p)
        d, idx = tree.query(p, k=2)
        a = int(np.argmin(d[:, 1]))
        series[k] = d[a, 1]
        if d[a, 1] <= best[0] + CLOSEST_TIE_M:  # the frame's closest pairs, whether or not they need refining
            if d[a, 1] < best[0]:
                best = (float(d[a, 1]), (min(a, int(idx[a, 1])), max(a, int(idx[a, 1])), float(t)))
            near = tree.query_pairs(float(d[a, 1]) + CLOSEST_TIE_M, output_type="ndarray")
            gaps = np.linalg.norm(p[near[:, 0]] - p[near[:, 1]], axis=1)
            ties += [(float(g), int(x), int(y), float(t)) for (x, y), g in zip(near, gaps)]
        reach = min_sep + speed[k].max() * dt
        pairs = tree.query_pairs(reach, output_type="ndarray")
        if not len(pairs):
            continue
        dist = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1)
        margin = (speed[k, pairs[:, 0]] + speed[k, pairs[:, 1]]) * dt / 2
        for (a, b), lower in zip(pairs, dist - margin):
            if lower < min_sep:
                candidates.append((float(lower), k, int(a), int(b)))
    # Branch and bound per pair over every frame of it that needs refining, all intervals of one level
    # evaluated at once. The relative speed over a frame is bounded by its value at the frame plus both
    # drones' acceleration limit over half a frame each way. A frame is done once its bound cannot beat
    # the fleet's minimum found so far by `tol`, so a pair that meets along the whole show costs a few
    # levels per frame, not a bisection to the resolution.
    tol = 1e-3
    by_pair: dict[tuple[int, int], list[tuple[float, int]]] = {}
    for lower, k, a, b in candidates:
        by_pair.setdefault((a, b), []).append((lower, k))
    for (a, b), frames in sorted(by_pair.items(), key=lambda item: min(item[1])[0]):
        if min(frames)[0] >= _threshold(min_sep, best[0], tol):
            continue
        ks = np.array([k for _, k in frames])
        v_rel = np.linalg.norm(vel[ks, a] - vel[ks, b], axis=-1) + a_lim * dt
        lo = np.maximum(times[ks] - dt / 2, 0.0)
        hi = np.minimum(times[ks] + dt / 2, times[-1])
        d, tt = _refine(show.trajectories[a], show.trajectories[b], lo, hi, v_rel, min_sep, best[0], tol)
        if d < best[0]:
            best = (d, (a, b, tt))
        if d <= best[0] + CLOSEST_TIE_M:
            ties.append((d, a, b, tt))
    # Ties named by the lowest pair (`separation.tie_first`), as the compiler names them: among the pairs
    # within CLOSEST_TIE_M of the minimum, the lowest, at its own closest.
    ties.append((best[0], *best[1]))
    tied = tie_first(ties, lambda e: e)
    a, b = tied[0][1], tied[0][2]
    own = min((e for e in tied if e[1] == a and e[2] == b and e[0] <= best[0] + CLOSEST_TIE_M),
              key=lambda e: (e[0], e[3]))
    return best[0], (a + 1, b + 1, own[3]), series


def _threshold(min_sep: float, best: float, tol: float) -> float:
    """Lower bound an interval must reach to be dropped: `min_sep` while nothing closer was found (so every
    interval is proven clear), then `best` - `tol` (it cannot beat the closest found by more than `tol`)."""
    return min_sep if best >= min_sep else best - tol


def _refine(ta: Trajectory, tb: Trajectory, lo: np.ndarray, hi: np.ndarray, v_rel: np.ndarray,
            min_sep: float, best: float = math.inf, tol: float = 1e-3,
            resolution: float = 1e-5) -> tuple[float, float]:
    """Smallest distance of a pair over disjoint intervals [lo, hi] (arrays) where it is below `best` - `tol`
    and `min_sep`: `separation.bisect_pairs` on the pair's own polynomials, with `v_rel` bounding the pair's
    relative speed on each starting interval and on every part of it (`_threshold`). (inf, lo[0]) when no
    point can be that close."""
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    v_rel = np.asarray(v_rel, dtype=float)
    by_start = np.argsort(lo, kind="stable")
    starts, speeds = lo[by_start], v_rel[by_start]

    def distance(t: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.linalg.norm(ta.evaluate(t) - tb.evaluate(t), axis=-1)

    def speed(t: np.ndarray, lo_: np.ndarray, hi_: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        # An interval's middle lies inside the one starting interval it was cut from.
        return speeds[np.searchsorted(starts, t, side="right") - 1]

    one = np.zeros(1, dtype=int)
    res = bisect_pairs(distance, speed, one, one, np.zeros(len(lo), dtype=int), lo, hi, min_sep,
                       closest_m=np.array([math.inf]), closest_t=lo[:1].copy(), resolution=resolution, tol_m=tol,
                       floor_m=best)
    return float(res.closest_m[0]), float(res.closest_t[0])


def _dynamics(show: Show, samples_per_piece: int = 9) -> DroneDynamics:
    out = {k: np.zeros(show.n_drones) for k in ("xy", "up", "down", "acc", "jerk")}
    u = np.linspace(0.0, 1.0, samples_per_piece)
    for i, tr in enumerate(show.trajectories):
        t = (tr.breaks[:-1, None] + np.diff(tr.breaks)[:, None] * u[None]).ravel()
        pp = tr.ppoly()
        v, a, j = pp.derivative(1)(t), pp.derivative(2)(t), pp.derivative(3)(t)
        out["xy"][i] = np.hypot(v[:, 0], v[:, 1]).max()
        out["up"][i] = max(v[:, 2].max(), 0.0)
        out["down"][i] = max((-v[:, 2]).max(), 0.0)
        out["acc"][i] = np.linalg.norm(a, axis=1).max()
        out["jerk"][i] = np.linalg.norm(j, axis=1).max()
    return DroneDynamics(out["xy"], out["up"], out["down"], out["acc"], out["jerk"])


def energy_ratio(vel: np.ndarray, acc: np.ndarray, max_speed_xy: float, max_speed_up: float,
                 max_accel: float) -> np.ndarray:
    """Power relative to hover for velocities and accelerations (the documented estimate).

    Args:
        vel: (..., 3) m/s.
        acc: (..., 3) m/s^2.
        max_speed_xy: horizontal speed limit, m/s.
        max_speed_up: climb limit, m/s.
        max_accel: acceleration limit, m/s^2.

    Returns:
        (...) dimensionless.
    """
    vx, vy, vz = vel[..., 0], vel[..., 1], vel[..., 2]
    return (1.0 + (0.15 / (max_speed_xy * max_speed_xy)) * (vx * vx + vy * vy)
            + (0.25 / max_speed_up) * np.maximum(vz, 0.0)
            + (0.1 / max_accel) * np.sqrt(np.einsum("...k,...k->...", acc, acc)))


def _endurance(show: Show, times, pos, vel, dt) -> tuple[np.ndarray, np.ndarray]:
    acc = sample_fleet(show, times, 2)
    airborne = pos[..., 2] - show.home[None, :, 2] > 0.01          # (T, N)
    flight = airborne.sum(axis=0) * dt
    lim = show.limits
    ratio = energy_ratio(vel, acc, lim.max_speed_xy_mps, lim.max_speed_up_mps, lim.max_accel_mps2)
    energy = (ratio * airborne).sum(axis=0) * dt
    return flight, energy


def _contingency(show: Show):
    """The plan proven again from the file, and the descent columns checked again."""
    from .contingency.descent import descent_risk
    from .contingency.proof import Nominal, prove_plan

    proof = prove_plan(show)
    plan = show.contingency
    if plan is None:
        return proof, []
    risk = descent_risk(show, Nominal(show), plan.separation_m, plan.descent_speed_mps, plan.descent_drift_mps,
                        plan.descent_resolution_s)
    return proof, risk


def contingency_checks(show: Show, proof, risk) -> list[Check]:
    """The report's contingency lines: one hard check per proof scenario, and the residual risk.

    Args:
        show: the show.
        proof: `contingency.proof.PlanProof` of its plan.
        risk: the safety-descending stretches not proven clear.

    Returns:
        The checks.
    """
    plan = show.contingency
    if plan is None:
        return [Check("contingency plan", False, True, "the file carries no contingency plan; compile the show again")]
    out = []
    bad = proof.failure_lines(plan, limit=1)
    n_bad = proof.count_failures()
    out.append(Check("contingency plan", proof.passed, True,
                     (f"{len(plan.return_windows)} return-home and {len(plan.landing_windows)} safety-landing windows "
                      f"tile {plan.span_s[0]:.1f}-{plan.span_s[1]:.1f} s; longest wait before a departure "
                      f"{plan.max_delay_s('return'):.1f} s (return home), {plan.max_delay_s('landing'):.1f} s "
                      "(safety landing)") if proof.passed else
                     f"{n_bad} problem(s): {bad[0]}" + (" ..." if n_bad > 1 else "")))
    for name, r in proof.closest.items():
        failed = [f for ws in proof.windows.values() for w in ws for f in w.failures if f.scenario == name]
        if failed:
            f = min(failed, key=lambda x: x.distance_m)
            summary = (f"{len(failed)} route(s) refuted; worst: drone {f.drone + 1} ({f.where}) within "
                       f"{f.distance_m:.2f} m of drone {f.other + 1} at t={f.t_s:.2f} s, required {plan.separation_m:g} m")
        else:
            summary = r.summary(plan.separation_m)
        out.append(Check(f"contingency: {name}", not failed, True, summary))
    if risk:
        drones = sorted({r.drone for r in risk})
        span = sum(r.to_s - r.from_s for r in risk)
        out.append(Check("safety descending (no GPS)", True, False,
                         f"residual risk: {len(risk)} stretch(es) over {len(drones)} drone(s), {span:.0f} drone-s in "
                         f"all, where a descent at {plan.descent_speed_mps:g} m/s drifting up to "
                         f"{plan.descent_drift_mps:g} m/s is not proven clear of the others", info=True))
    else:
        out.append(Check("safety descending (no GPS)", True, False,
                         f"every column below every drone proven clear (descent {plan.descent_speed_mps:g} m/s, "
                         f"drift {plan.descent_drift_mps:g} m/s)", info=True))
    return out
