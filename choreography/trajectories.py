"""Jerk-limited motion primitives (ruckig) as exact polynomial pieces.

Two primitives, each behind one function:

- :func:`plan_progress`: one shared progress s(t) from 0 to 1 (a 1-DoF ruckig
  trajectory) that drives every drone of a transition along its own straight
  line, p_i(t) = a_i + d_i s(t). Limits on s are the vehicle limits divided by
  the longest leg, per kind: horizontal speed by the longest horizontal leg,
  climb and descent by the longest vertical legs, acceleration and jerk by the
  longest 3-D leg. The true 3-D speed, acceleration and jerk of every drone
  then hold exactly (per-axis limits would let the 3-D speed reach sqrt(3) x
  the limit). This is the CAPT synchronisation (Turpin, Michael & Kumar, IJRR
  2014): all drones start and arrive together.
- :func:`plan_point_to_point`: per-drone 3-DoF ruckig from a moving state to a
  moving target (the jerk-limited TPBVP of paper eq. 37 with a_f = 0), its
  per-axis limits scaled by direction so that the norms hold.

A ruckig profile is piecewise constant jerk, so position is exactly cubic per
phase; we convert its phases (paper eq. 38: p + v t + a t^2/2 + j t^3/6)
straight into PPoly coefficients, padded to `POLY_ORDER`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory as _RTrajectory

from .errors import InfeasibleShowError
from .showfile.model import POLY_ORDER
from .source import VehicleLimits

_TINY_S = 1e-9
"""Phases shorter than this are dropped (their effect on position is below 1e-24 m)."""


class TransitionTooShort(InfeasibleShowError):
    """A transition cannot fit its time window.

    Attributes:
        min_duration_s: the shortest window in which it is feasible, s.
    """

    def __init__(self, message: str, min_duration_s: float):
        super().__init__(message)
        self.min_duration_s = min_duration_s


@dataclass(frozen=True)
class Progress:
    """A shared progress s(t), 0 -> 1, as cubic pieces in local time from 0."""

    breaks: np.ndarray
    """(P+1,) float64, s from the start of the transition."""
    coeffs: np.ndarray
    """(4, P) float64, highest power first."""
    s_dot_max: float
    """Velocity limit on s it was planned with, 1/s."""

    @property
    def duration_s(self) -> float:
        """Length of the transition, s."""
        return float(self.breaks[-1])

    def evaluate(self, t: np.ndarray, derivative: int = 0) -> np.ndarray:
        """s (or a derivative) at local times, clamped to [0, duration]."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration_s)
        k = np.clip(np.searchsorted(self.breaks, t, side="right") - 1, 0, self.coeffs.shape[1] - 1)
        c = self.coeffs[:, k]
        tau = t - self.breaks[k]
        if derivative == 0:
            return ((c[0] * tau + c[1]) * tau + c[2]) * tau + c[3]
        if derivative == 1:
            return (3 * c[0] * tau + 2 * c[1]) * tau + c[2]
        if derivative == 2:
            return 6 * c[0] * tau + 2 * c[1]
        return 6 * c[0] + 0 * tau

    def time_at(self, s: np.ndarray) -> np.ndarray:
        """First local time at which progress reaches s (s is non-decreasing in t).

        Args:
            s: (M,) values in [0, 1].

        Returns:
            (M,) float64, s.
        """
        s = np.asarray(s, dtype=float)
        lo = np.zeros_like(s)
        hi = np.full_like(s, self.duration_s)
        for _ in range(60):  # bisection to ~1e-18 relative: s(t) is monotone
            mid = 0.5 * (lo + hi)
            below = self.evaluate(mid) < s
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
        return hi


def progress_limits(delta: np.ndarray, limits: VehicleLimits) -> tuple[float, float, float]:
    """Velocity, acceleration and jerk limits on s for a set of straight legs.

    Args:
        delta: (N, 3) float64, each drone's displacement, m.
        limits: vehicle limits.

    Returns:
        (s_dot, s_ddot, s_dddot) limits in 1/s, 1/s^2, 1/s^3; inf where no leg moves.
    """
    horiz = float(np.max(np.hypot(delta[:, 0], delta[:, 1]), initial=0.0))
    up = float(np.max(delta[:, 2], initial=0.0))
    down = float(np.max(-delta[:, 2], initial=0.0))
    norm = float(np.max(np.linalg.norm(delta, axis=1), initial=0.0))

    def ratio(limit: float, length: float) -> float:
        return limit / length if length > 0 else math.inf

    v = min(ratio(limits.max_speed_xy, horiz), ratio(limits.max_speed_up, up),
            ratio(limits.max_speed_down, down))
    return v, ratio(limits.max_accel, norm), ratio(limits.max_jerk, norm)


def plan_progress(delta: np.ndarray, limits: VehicleLimits, duration_s: float | None = None,
                  *, what: str = "transition") -> Progress:
    """Plan the shared progress of a synchronised straight-line transition.

    Args:
        delta: (N, 3) float64, each drone's displacement, m; at least one non-zero.
        limits: vehicle limits.
        duration_s: exact duration wanted, s; None for the time-optimal one.
        what: name of the transition for messages.

    Returns:
        The progress profile; its duration equals `duration_s` when given.

    Raises:
        TransitionTooShort: `duration_s` is below the time-optimal duration.
    """
    v, a, j = progress_limits(delta, limits)
    if not math.isfinite(v):
        raise ValueError("plan_progress needs at least one drone that moves")
    return plan_1dof(1.0, v, a, j, duration_s, what=what)


def plan_1dof(distance: float, v_max: float, a_max: float, j_max: float, duration_s: float | None = None,
              *, what: str = "motion") -> Progress:
    """A jerk-limited rest-to-rest motion of one coordinate from 0 to `distance` (> 0).

    Args:
        distance: length of the motion, in its own unit (m, rad, or 1 for a progress).
        v_max, a_max, j_max: limits in that unit per s, s^2, s^3.
        duration_s: exact duration, s; None for the time-optimal one.
        what: name for messages.

    Returns:
        The profile (its `evaluate` gives the coordinate; `s_dot_max` holds `v_max`).

    Raises:
        TransitionTooShort: `duration_s` is below the time-optimal duration.
    """
    inp = _input(1, [0.0], [0.0], [0.0], [distance], [0.0], [v_max], [a_max], [j_max])
    t_min = _calculate(inp).duration
    if duration_s is not None:
        if duration_s < t_min - 1e-9:
            raise TransitionTooShort(
                f"{what}: needs at least {t_min:.2f} s within the vehicle limits, "
                f"has {duration_s:.2f} s", t_min)
        if duration_s > t_min:
            inp.minimum_duration = float(duration_s)
    traj = _calculate(inp)
    if duration_s is not None:
        # Arrival exactly at the keyframe time is what makes the show synchronous.
        assert abs(traj.duration - max(duration_s, t_min)) < 1e-6, (traj.duration, duration_s)
    segs = _profile_segments(traj.profiles[0][0])
    breaks = np.array([s[0] for s in segs] + [traj.duration])
    coeffs = np.array([[s[4] / 6.0, s[3] / 2.0, s[2], s[1]] for s in segs]).T
    return Progress(breaks, coeffs, v_max)


def line_pieces(start: np.ndarray, delta: np.ndarray, progress: Progress) -> np.ndarray:
    """Coefficients of every drone's straight leg driven by a shared progress.

    Args:
        start: (N, 3) float64, m.
        delta: (N, 3) float64, m.
        progress: the shared progress.

    Returns:
        (POLY_ORDER, P, N, 3) float64 coefficients on `progress.breaks`.
    """
    c = progress.coeffs  # (4, P)
    out = np.zeros((POLY_ORDER, c.shape[1], len(start), 3))
    out[POLY_ORDER - 4:] = c[:, :, None, None] * delta[None, None]
    out[-1] += start[None]
    return out


def plan_point_to_point(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, p1: np.ndarray, v1: np.ndarray,
                        limits: VehicleLimits, duration_s: float | None = None, *,
                        what: str = "segment", straight: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Jerk-limited time-optimal motion between two 3-D states (paper eq. 37).

    The final acceleration is zero. Per-axis limits come from the vehicle's
    norm limits by :func:`_scaled_limits` (horizontal speed over x, y; climb
    and descent on z; acceleration and jerk over all three), so that if each
    axis keeps its limit the norm keeps the vehicle's.

    Args:
        p0, v0, a0: (3,) start position m, velocity m/s, acceleration m/s^2.
        p1, v1: (3,) target position m and velocity m/s.
        limits: vehicle limits.
        duration_s: exact duration, s; None for time-optimal.
        what: name for messages.
        straight: phase-synchronise the axes (ruckig `Synchronization.Phase`):
            with start and target velocities along the displacement, the path
            is the straight line between the points (paper 4.3's multi-axis
            case); otherwise axes are only time-synchronised.

    Returns:
        (breaks (K+1,) local s from 0, coeffs (POLY_ORDER, K, 3)).

    Raises:
        TransitionTooShort: the duration is below the time-optimal one.
    """
    p0, v0, a0, p1, v1 = (np.asarray(x, dtype=float) for x in (p0, v0, a0, p1, v1))
    d = p1 - p0
    bv = np.maximum(np.abs(v0), np.abs(v1))
    vxy = _scaled_limits(d[:2], bv[:2], limits.max_speed_xy)
    acc = _scaled_limits(d, np.abs(a0), limits.max_accel)
    jerk = _scaled_limits(d, np.zeros(3), limits.max_jerk)
    vel = [vxy[0], vxy[1], max(limits.max_speed_up, v0[2], v1[2])]
    inp = _input(3, p0, v0, a0, p1, v1, vel, acc, jerk)
    inp.min_velocity = [-vxy[0], -vxy[1], -max(limits.max_speed_down, -v0[2], -v1[2])]
    inp.synchronization = Synchronization.Phase if straight else Synchronization.Time
    t_min = _calculate(inp).duration
    if duration_s is not None:
        if duration_s < t_min - 1e-9:
            raise TransitionTooShort(f"{what}: needs at least {t_min:.2f} s, has {duration_s:.2f} s", t_min)
        if duration_s > t_min:
            inp.minimum_duration = float(duration_s)
    traj = _calculate(inp)
    per_axis = [_profile_segments(traj.profiles[0][k]) for k in range(3)]
    return _merge_axes(per_axis, traj.duration)


def _scaled_limits(direction: np.ndarray, boundary: np.ndarray, norm_limit: float) -> np.ndarray:
    """Per-axis limits whose squares sum to norm_limit^2, each at least the boundary value.

    lim_k = sqrt(b_k^2 + (L^2 - sum b^2) u_k^2) with u the unit direction: if
    every axis stays within its limit, the vector norm stays within L. Where
    the boundary values alone exceed the norm (sum b^2 > L^2) no such box
    exists; the limits are then the boundary values, and the caller's limit
    check reports the excess.
    """
    norm = np.linalg.norm(direction)
    u = np.abs(direction) / norm if norm > 0 else np.full(len(direction), 1.0 / np.sqrt(len(direction)))
    spare = norm_limit ** 2 - float(np.sum(boundary ** 2))
    if spare <= 0:
        return np.maximum(boundary, 1e-6)
    # A floor keeps every axis able to move a little (ruckig needs room to brake).
    u = np.maximum(u, 0.02)
    u /= np.linalg.norm(u)
    return np.sqrt(boundary ** 2 + spare * u ** 2)


def _input(dofs, p0, v0, a0, p1, v1, vmax, amax, jmax) -> InputParameter:
    inp = InputParameter(dofs)
    inp.current_position = list(map(float, p0))
    inp.current_velocity = list(map(float, v0))
    inp.current_acceleration = list(map(float, a0))
    inp.target_position = list(map(float, p1))
    inp.target_velocity = list(map(float, v1))
    inp.target_acceleration = [0.0] * dofs
    inp.max_velocity = list(map(float, vmax))
    inp.max_acceleration = list(map(float, amax))
    inp.max_jerk = list(map(float, jmax))
    return inp


def _calculate(inp: InputParameter) -> _RTrajectory:
    otg = Ruckig(inp.degrees_of_freedom)
    traj = _RTrajectory(inp.degrees_of_freedom)
    try:
        result = otg.calculate(inp, traj)
    except (RuntimeError, ValueError) as exc:  # ruckig reports some failures as unknown result codes
        raise InfeasibleShowError(f"no jerk-limited trajectory exists for these states and limits ({exc})") from exc
    if result not in (Result.Working, Result.Finished):
        raise InfeasibleShowError(f"no jerk-limited trajectory exists for these states and limits ({result})")
    return traj


def _profile_segments(profile) -> list[tuple[float, float, float, float, float]]:
    """(t_start, p, v, a, j) of every constant-jerk phase of one ruckig DoF, brake phase first."""
    segs = []
    t = 0.0
    brake = profile.brake
    if brake.duration > 0:
        for k in range(2):
            if brake.t[k] > _TINY_S:
                segs.append((t, brake.p[k], brake.v[k], brake.a[k], brake.j[k]))
            t += brake.t[k]
    for k in range(7):
        if profile.t[k] > _TINY_S:
            segs.append((t, profile.p[k], profile.v[k], profile.a[k], profile.j[k]))
        t += profile.t[k]
    if not segs:
        segs.append((0.0, profile.p[7], profile.v[7], profile.a[7], 0.0))
    return segs


def _merge_axes(per_axis: list[list[tuple]], duration: float) -> tuple[np.ndarray, np.ndarray]:
    starts = sorted({round(s[0], 12) for axis in per_axis for s in axis} | {0.0})
    starts = [t for t in starts if t < duration - _TINY_S] or [0.0]
    breaks = np.array(starts + [duration])
    coeffs = np.zeros((POLY_ORDER, len(starts), 3))
    for ax, segs in enumerate(per_axis):
        seg_t = np.array([s[0] for s in segs])
        for k, t in enumerate(starts):
            i = max(int(np.searchsorted(seg_t, t + 1e-12, side="right")) - 1, 0)
            t0, p, v, a, j = segs[i]
            dt = t - t0
            # Re-expand the constant-jerk phase about the new break (eq. 38).
            pk = p + v * dt + a * dt * dt / 2 + j * dt ** 3 / 6
            vk = v + a * dt + j * dt * dt / 2
            ak = a + j * dt
            coeffs[POLY_ORDER - 4:, k, ax] = [j / 6.0, ak / 2.0, vk, pk]
    return breaks, coeffs
