"""Transitions through waypoints: the `via` key of a formation.

The formation's centre flies through the `via` points (show frame) on the
way in; each drone keeps its slot's offset from the centre at every via
point, so drone i's waypoints are

    start_i,  via_1 + o_i,  ...,  via_m + o_i,  goal_i        (o_i = goal_i - centre)

(the reshaping from the previous formation happens on the first leg). Every
drone's path is a minimum-jerk spline through its waypoints, at rest at both
ends, all on one time vector (`timing.time_paths`: the time-vector search on
the mean path, scaled so that every drone keeps every limit, stretched to
the window, norm-bounded by `splines.fit_limited` where the derivative
control points would exceed the limits).

The compiler treats such a transition like a straight one: its assignment is
optimal (or kept), a conflict is cleared by re-assignment and then by
staggered departures (:func:`delayed_pieces`: drone i flies its own timed
path `delay_i` later, waiting at its start before and at its slot after),
and a formation before or after it with `hold = 0` is joined at speed
(:func:`with_end_velocities`: a quintic correction with zero position,
velocity and acceleration where it starts, added over the first or last
stretch of the path, so the path keeps C2 and reaches the junction velocity
with zero acceleration, as the straight fly-through legs do).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .source import VehicleLimits
from .timing import time_paths
from .transitions import PAST_BREAK_S, hermite5, merged_breaks


@dataclass(frozen=True)
class ViaPlan:
    """Every drone's pieces through the via points, on shared breaks."""

    breaks: np.ndarray
    """(P+1,) float64, show time s."""
    coeffs: np.ndarray
    """(POLY_ORDER, P, N, 3) float64, m."""
    proven: int
    """Drones whose limits hold at every instant by the spline's control points (the rest: on dense samples)."""
    min_duration_s: float = 0.0
    """Shortest window in which these paths keep every limit, s."""


def via_waypoints(start: np.ndarray, goals: np.ndarray, centre: np.ndarray, via: np.ndarray) -> np.ndarray:
    """Each drone's waypoints through the via points.

    Args:
        start: (N, 3) positions at the start, m.
        goals: (N, 3) slots at the end, m.
        centre: (3,) the formation's centre, m.
        via: (M, 3) points the centre flies through, m.

    Returns:
        (N, M + 2, 3) float64.
    """
    offsets = goals - centre
    inner = via[None, :, :] + offsets[:, None, :]
    return np.concatenate([start[:, None], inner, goals[:, None]], axis=1)


def plan_via(start: np.ndarray, goals: np.ndarray, centre: np.ndarray, via: np.ndarray, limits: VehicleLimits,
             t0: float, window: float | None) -> ViaPlan:
    """Plan a transition through via points lasting exactly `window` (None: the shortest).

    Args:
        start: (N, 3) positions at t0 (at rest), m.
        goals: (N, 3) slots reached at t0 + window (at rest), m.
        centre: (3,) the formation's centre, m.
        via: (M, 3) via points of the centre, m.
        limits: vehicle limits.
        t0: show time the transition starts, s.
        window: its duration, s; None for the shortest that keeps the limits.

    Returns:
        The plan.

    Raises:
        timing.PathsTooShort: the window is below the shortest feasible one.
    """
    timed = time_paths(via_waypoints(start, goals, centre, via), limits, window)
    return ViaPlan(t0 + timed.breaks, timed.coeffs, int(timed.proven.sum()), timed.min_duration_s)


def taylor_shift(c: np.ndarray, d: np.ndarray | float) -> np.ndarray:
    """Coefficients of q(tau) = p(tau + d), both highest power first.

    Args:
        c: (C, ...) coefficients of p, highest power first.
        d: offset, broadcastable to c.shape[1:] (per drone, per axis, ...).

    Returns:
        (C, ...) coefficients of q, highest power first.
    """
    a = np.asarray(c, dtype=float)[::-1]                # ascending powers
    d = np.broadcast_to(np.asarray(d, dtype=float), a.shape[1:])
    out = np.zeros_like(a)
    for k in range(a.shape[0]):
        for j in range(k + 1):
            out[j] += a[k] * (math.comb(k, j) * d ** (k - j))
    return out[::-1]


def delayed_pieces(breaks: np.ndarray, coeffs: np.ndarray, t0: float, t1: float, delays: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Every drone's own pieces started `delay_i` later, re-cut onto one set of show-time breaks.

    Drone i is at its first position until t0 + delay_i, flies its pieces (local
    time from 0), then stays at its last position until t1.

    Args:
        breaks: (K+1,) local breaks from 0, s.
        coeffs: (C, K, N, 3) pieces, highest power first, m.
        t0, t1: the window in show time (t1 >= t0 + breaks[-1] + max(delays)), s.
        delays: (N,) float64, s.

    Returns:
        (breaks (P+1,) show time from t0 to t1, coeffs (C, P, N, 3)).
    """
    breaks = np.asarray(breaks, dtype=float) - float(breaks[0])
    c_all = np.asarray(coeffs, dtype=float)
    n = c_all.shape[2]
    dur = float(breaks[-1])
    cand = np.concatenate([t0 + d + breaks for d in np.unique(delays)] + [[t0, t1]])
    out_breaks = merged_breaks(np.sort(cand[(cand >= t0 - 1e-12) & (cand <= t1 + 1e-12)]))
    out_breaks[0], out_breaks[-1] = t0, t1
    u = out_breaks[:-1, None] - t0 - np.asarray(delays, dtype=float)[None, :]        # (P, N) local time
    j = np.clip(np.searchsorted(breaks, u + PAST_BREAK_S, side="right") - 1, 0, len(breaks) - 2)
    drone = np.broadcast_to(np.arange(n), u.shape)
    c = c_all[:, j, drone, :]                                                           # (C, P, N, 3)
    shifted = taylor_shift(c, (u - breaks[j])[..., None])
    first = c_all[-1, 0]                                                                # (N, 3) positions
    last = _position(breaks, c_all, dur)
    # As in transitions.staggered_pieces: a break merged into the interval's start lies behind PAST_BREAK_S.
    before = u < -PAST_BREAK_S
    after = u > dur - PAST_BREAK_S
    shifted[:, before | after] = 0.0
    shifted[-1][before] = np.broadcast_to(first, u.shape + (3,))[before]
    shifted[-1][after] = np.broadcast_to(last, u.shape + (3,))[after]
    return out_breaks, shifted


def with_end_velocities(breaks: np.ndarray, coeffs: np.ndarray, v0: np.ndarray, v1: np.ndarray, span: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The pieces with a start velocity v0 and an end velocity v1 (zero acceleration there), C2 throughout.

    Adds the quintic Hermite correction from (0, v0, 0) to (0, 0, 0) over the
    first `span` seconds and from (0, 0, 0) to (0, v1, 0) over the last `span`
    (`transitions.hermite5`, position unchanged at both ends): each has zero
    position, velocity and acceleration where it joins the rest of the path.

    Args:
        breaks: (K+1,) show time, s.
        coeffs: (C >= 6, K, N, 3) pieces at rest at both ends, highest power first, m.
        v0, v1: (N, 3) velocities at the start and the end, m/s.
        span: s, at most half the duration.

    Returns:
        (breaks, coeffs) with the breaks t0 + span and t1 - span added.
    """
    breaks = np.asarray(breaks, dtype=float)
    t0, t1 = float(breaks[0]), float(breaks[-1])
    span = min(float(span), (t1 - t0) / 2.0)
    new = np.sort(np.r_[breaks, t0 + span, t1 - span])
    new = new[np.r_[True, np.diff(new) > 1e-9]]
    new[-1] = t1
    k = np.clip(np.searchsorted(breaks, new[:-1] + 1e-12, side="right") - 1, 0, len(breaks) - 2)
    c = taylor_shift(coeffs[:, k], (new[:-1] - breaks[k])[:, None, None])               # (C, P, N, 3)
    zero = np.zeros_like(v0)
    for v, a, b, first in ((v0, t0, t0 + span, True), (v1, t1 - span, t1, False)):
        if not np.any(v):
            continue
        h = hermite5(zero, v, zero, zero, span) if first else hermite5(zero, zero, zero, v, span)
        inside = np.nonzero((new[:-1] >= a - 1e-9) & (new[:-1] < b - 1e-9))[0]
        for p in inside:
            c[-h.shape[0]:, p] += taylor_shift(h, new[p] - a)
    return new, c


def chord_velocity(breaks: np.ndarray, coeffs: np.ndarray, span: float, at_end: bool) -> np.ndarray:
    """Each drone's mean velocity over the first (or last) `span` seconds of its pieces.

    Args:
        breaks: (K+1,) show time, s.
        coeffs: (C, K, N, 3) pieces, highest power first, m.
        span: s (at most the duration).
        at_end: the last `span` seconds; else the first.

    Returns:
        (N, 3) float64, m/s.
    """
    t0, t1 = float(breaks[0]), float(breaks[-1])
    span = min(float(span), t1 - t0)
    a, b = (t1 - span, t1) if at_end else (t0, t0 + span)
    return (_position(breaks, coeffs, b) - _position(breaks, coeffs, a)) / span


def _position(breaks: np.ndarray, coeffs: np.ndarray, t: float) -> np.ndarray:
    k = int(np.clip(np.searchsorted(breaks, t, side="right") - 1, 0, len(breaks) - 2))
    tau = t - breaks[k]
    c = coeffs[:, k]
    out = c[0]
    for m in range(1, c.shape[0]):
        out = out * tau + c[m]
    return out
