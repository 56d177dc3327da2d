"""Formation motion during a hold: rotate, spiral, path, fountain.

Every motion starts and ends at rest (zero velocity and acceleration), so it
joins the straight-line transitions before and after it with continuous
position, velocity and acceleration, and those transitions stay rest-to-rest
(exact separation check, no moving-state joins).

- `rotate` / `spiral`: the formation turns about `axis` through its centre
  (paper 4.4, polar coordinates): the angle follows a jerk-limited 1-DoF
  ruckig profile lasting exactly the hold, with the angular limits of
  :func:`projection.polar_rate_limits` for the largest radius; a spiral also
  rises `rise` metres along the axis and moves every drone `expand` metres
  away from it.
- `path`: the whole formation translates along a path through `waypoints`
  (offsets of its centre, the first [0, 0, 0]). `style = "smooth"` (default):
  a minimum-jerk spline, timed by the time-vector search and stretched to the
  hold, its speed, acceleration and jerk bounded as norms on the spline's
  derivative control points (`timing.time_paths`). `style = "segments"`: the
  paper's line-segment following (`projection.follow_polyline`), straight
  legs stopping at each waypoint or passing it at `pass_speed`, stretched to
  the hold.
- `fountain`: each drone rises `height` (and moves `spread` outward) and falls
  back along an arc shaped sin^4(pi phi) (zero velocity, acceleration and
  jerk at both ends), `cycles` times, each drone `stagger` x (its distance
  from the centre / the largest) seconds after the centre ones.

Trajectories that are not polynomial in time (rotations, the fountain's
arcs) are stored as quintic Hermite pieces every `HERMITE_STEP_S` matching
position, velocity and acceleration exactly at each knot (C2 by
construction); their error is below 1e-6 m for show-sized motions (measured
in the tests). Paths are exact B-splines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .projection import follow_polyline, polar_rate_limits
from .showfile.model import POLY_ORDER
from .source import Motion, VehicleLimits
from .timing import PathsTooShort, time_paths
from .trajectories import TransitionTooShort, plan_1dof

HERMITE_STEP_S = 0.25
"""Knot spacing of the Hermite pieces, s."""

_POLAR_MARGIN = 0.999
"""Fraction of the polar rate limits planned with: the Hermite pieces match the true motion at
their knots and overshoot its peaks between them by a few 1e-5 (relative) at most."""


class MotionError(ValueError):
    """A motion cannot be flown within the vehicle limits or the hold."""


@dataclass(frozen=True)
class MotionPlan:
    """Every drone's pieces during one moving hold, on shared breaks."""

    breaks: np.ndarray
    """(P+1,) float64, show time s."""
    coeffs: np.ndarray
    """(POLY_ORDER, P, N, 3) float64, m."""
    end: np.ndarray
    """(N, 3) float64 positions at the end of the hold (at rest), m."""
    rigid: bool
    """True when pairwise distances stay constant (up to the Hermite error)."""


def plan_motion(motion: Motion, slots: np.ndarray, center: np.ndarray, t0: float, hold_s: float,
                limits: VehicleLimits, what: str) -> MotionPlan:
    """Plan a formation's motion over its hold.

    Args:
        motion: the validated motion.
        slots: (N, 3) float64 positions at the start of the hold, m.
        center: (3,) float64 centre the formation turns about, m.
        t0: show time the hold starts, s.
        hold_s: hold duration, s.
        limits: vehicle limits.
        what: name for messages.

    Returns:
        The plan.

    Raises:
        TransitionTooShort: the hold is shorter than the motion needs.
        MotionError: the motion cannot respect the limits.
    """
    if motion.kind in ("rotate", "spiral"):
        return _polar(motion, slots, center, t0, hold_s, limits, what)
    if motion.kind == "path":
        return _path(motion, slots, t0, hold_s, limits, what)
    return _fountain(motion, slots, center, t0, hold_s, limits, what)


def _up(seconds: float) -> float:
    """A duration rounded up to 0.01 s, so that the value a message suggests is enough."""
    return math.ceil(seconds * 100.0 - 1e-7) / 100.0  # within the 1e-9 s a plan accepts


def hermite_coeffs(h: np.ndarray, p0, v0, a0, p1, v1, a1) -> np.ndarray:
    """Quintic pieces matching position, velocity and acceleration at both ends.

    Args:
        h: (P,) piece durations, s.
        p0, v0, a0, p1, v1, a1: (P, ...) end states.

    Returns:
        (POLY_ORDER, P, ...) coefficients, highest power first.
    """
    h = h.reshape((-1,) + (1,) * (np.ndim(p0) - 1))
    c0, c1, c2 = p0, v0, a0 / 2.0
    dp = p1 - (c0 + c1 * h + c2 * h * h)
    dv = v1 - (c1 + 2 * c2 * h)
    da = a1 - 2 * c2
    c3 = (10 * dp - 4 * dv * h + 0.5 * da * h * h) / h ** 3
    c4 = (-15 * dp + 7 * dv * h - da * h * h) / h ** 4
    c5 = (6 * dp - 3 * dv * h + 0.5 * da * h * h) / h ** 5
    return np.stack([c5, c4, c3, c2, c1, c0])


def _knots(t0: float, hold_s: float) -> np.ndarray:
    n = max(1, math.ceil(hold_s / HERMITE_STEP_S))
    return t0 + np.linspace(0.0, hold_s, n + 1)


def _polar(motion: Motion, slots, center, t0, hold_s, limits, what) -> MotionPlan:
    axis = np.asarray(motion.axis, dtype=float)
    theta_end = 2.0 * math.pi * motion.turns
    sign = 1.0 if theta_end >= 0 else -1.0
    span = abs(theta_end)
    rel = slots - center
    along = rel @ axis
    perp = rel - along[:, None] * axis
    rho = np.linalg.norm(perp, axis=1)
    e_r = np.where(rho[:, None] > 1e-12, perp / np.maximum(rho, 1e-12)[:, None], 0.0)
    e_t = np.cross(axis, e_r)
    expand = np.where(rho > 1e-12, motion.expand, 0.0)       # drones on the axis stay on it
    b = expand / span                                        # radial growth per radian of |theta|
    c = motion.rise / span
    r_max = float(np.max(rho + np.maximum(expand, 0.0), initial=0.0))
    if np.any(rho + np.minimum(expand, 0.0) < -1e-9):
        raise MotionError(f"{what}: expand = {motion.expand:g} m would pull drones through the axis")
    omega, alpha, zeta = (_POLAR_MARGIN * x for x in
                          polar_rate_limits(r_max, float(np.max(np.abs(b), initial=0.0)), c, limits, axis))
    try:
        prof = plan_1dof(span, omega, alpha, zeta, hold_s, what=f"{what} ({motion.kind})")
    except TransitionTooShort as exc:
        raise TransitionTooShort(f"{what}: the {motion.kind} needs a hold of at least "
                                 f"{_up(exc.min_duration_s):.2f} s within the vehicle limits, has {hold_s:.2f} s",
                                 exc.min_duration_s) from exc
    knots = _knots(t0, hold_s)
    tl = knots - t0
    phi, phi_d, phi_dd = prof.evaluate(tl), prof.evaluate(tl, 1), prof.evaluate(tl, 2)
    theta, th_d, th_dd = sign * phi, sign * phi_d, sign * phi_dd
    cos, sin = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    radial = cos * e_r[None] + sin * e_t[None]               # (K, N, 3)
    tangent = -sin * e_r[None] + cos * e_t[None]
    r = rho[None, :, None] + (b[None, :, None] * phi[:, None, None])
    # q(theta) = centre + (h + c |theta|) axis + r(|theta|) radial(theta); chain rule in t.
    pos = center + (along[None, :, None] + c * phi[:, None, None]) * axis + r * radial
    dq = sign * b[None, :, None] * radial + r * tangent + sign * c * axis  # dq/dtheta
    d2q = 2 * sign * b[None, :, None] * tangent - r * radial              # d2q/dtheta2
    vel = dq * th_d[:, None, None]
    acc = d2q * (th_d ** 2)[:, None, None] + dq * th_dd[:, None, None]
    coeffs = hermite_coeffs(np.diff(knots), pos[:-1], vel[:-1], acc[:-1], pos[1:], vel[1:], acc[1:])
    rigid = not np.any(np.abs(expand) > 0)
    return MotionPlan(knots, coeffs, pos[-1], rigid)


def _path(motion: Motion, slots, t0, hold_s, limits, what) -> MotionPlan:
    offsets = np.asarray(motion.waypoints, dtype=float)
    if motion.style == "segments":
        # The paper's line-segment following (Fig. 12): each leg a jerk-limited TPBVP in its own frame.
        curve = follow_polyline(offsets, limits, motion.pass_speed)
        need = float(curve.x[-1])
        if need > hold_s + 1e-9:
            raise TransitionTooShort(f"{what}: the path needs a hold of at least {_up(need):.2f} s "
                                     f"within the vehicle limits, has {hold_s:.2f} s", need)
        # Stretch in time to fill the hold: p(t / L) divides each power-k coefficient by L^k.
        stretch = hold_s / need
        powers = np.arange(POLY_ORDER - 1, -1, -1)[:, None, None]
        c = curve.c / stretch ** powers                       # (6, K, 3)
        breaks = t0 + curve.x * stretch
        end = curve(curve.x[-1])
    else:
        try:
            timed = time_paths(offsets[None], limits, hold_s)
        except PathsTooShort as exc:
            raise TransitionTooShort(f"{what}: the path needs a hold of at least {_up(exc.min_duration_s):.2f} s "
                                     f"within the vehicle limits, has {hold_s:.2f} s", exc.min_duration_s) from exc
        c = timed.coeffs[:, :, 0, :]
        breaks = t0 + timed.breaks
        end = offsets[-1]
    coeffs = np.repeat(c[:, :, None, :], len(slots), axis=2)
    coeffs[-1] += slots[None]              # every drone: its slot plus the shared offset o(t), o(0) = 0
    return MotionPlan(breaks, coeffs, slots + end, True)


def _fountain_bump(phi: np.ndarray) -> tuple[np.ndarray, ...]:
    """sin^4(pi phi) and its first three derivatives in phi (each cycle starts and ends at rest)."""
    s, c = np.sin(np.pi * phi), np.cos(np.pi * phi)
    b = s ** 4
    b1 = 4 * np.pi * s ** 3 * c
    b2 = 4 * np.pi ** 2 * (3 * s * s * c * c - s ** 4)
    b3 = 4 * np.pi ** 3 * (6 * s * c ** 3 - 10 * s ** 3 * c)
    return b, b1, b2, b3


def fountain_min_period(height: float, spread: float, limits: VehicleLimits) -> float:
    """Shortest cycle period at which a fountain arc keeps the vehicle limits, s.

    Args:
        height: rise of each arc, m.
        spread: outward travel of each arc, m.
        limits: vehicle limits.

    Returns:
        The period, s (velocity scales as 1/P, acceleration 1/P^2, jerk 1/P^3).
    """
    phi = np.linspace(0.0, 1.0, 20001)
    _, b1, b2, b3 = (np.abs(x).max() for x in _fountain_bump(phi))
    length = math.hypot(height, spread)
    return max(b1 * height / min(limits.max_speed_up, limits.max_speed_down),
               b1 * spread / limits.max_speed_xy,
               math.sqrt(b2 * length / limits.max_accel),
               (b3 * length / limits.max_jerk) ** (1 / 3))


def _fountain(motion: Motion, slots, center, t0, hold_s, limits, what) -> MotionPlan:
    rel = slots - center
    rho = np.hypot(rel[:, 0], rel[:, 1])
    e_r = np.zeros_like(rel)
    e_r[:, :2] = np.where(rho[:, None] > 1e-9, rel[:, :2] / np.maximum(rho, 1e-9)[:, None], 0.0)
    direction = motion.height * np.array([0.0, 0.0, 1.0]) + motion.spread * e_r      # (N, 3)
    delay = motion.stagger * (rho / rho.max() if rho.max() > 0 else np.zeros_like(rho))
    period = motion.period if motion.period > 0 else (hold_s - motion.stagger) / motion.cycles
    p_min = fountain_min_period(motion.height, motion.spread, limits)
    if period <= 0 or motion.cycles * period + motion.stagger > hold_s + 1e-9:
        need = motion.cycles * max(period, p_min) + motion.stagger
        raise TransitionTooShort(f"{what}: the fountain needs a hold of at least {_up(need):.2f} s "
                                 f"({motion.cycles} cycle(s) of {max(period, p_min):.2f} s plus "
                                 f"{motion.stagger:g} s stagger), has {hold_s:.2f} s", need)
    if period < p_min - 1e-9:
        raise MotionError(f"{what}: a fountain period of {period:.2f} s is too fast for the vehicle "
                          f"limits; use period >= {math.ceil(p_min * 100) / 100:.2f} s or a lower height/spread")
    knots = _knots(t0, hold_s)
    phi = np.clip((knots[:, None] - t0 - delay[None]) / period, 0.0, motion.cycles)  # (K, N)
    inside = ((knots[:, None] - t0 - delay[None]) > 0) & (phi < motion.cycles)
    b, b1, b2, _ = _fountain_bump(phi)
    b1 = np.where(inside, b1, 0.0) / period
    b2 = np.where(inside, b2, 0.0) / period ** 2
    pos = slots[None] + b[..., None] * direction[None]
    vel = b1[..., None] * direction[None]
    acc = b2[..., None] * direction[None]
    coeffs = hermite_coeffs(np.diff(knots), pos[:-1], vel[:-1], acc[:-1], pos[1:], vel[1:], acc[1:])
    return MotionPlan(knots, coeffs, slots.copy(), False)
