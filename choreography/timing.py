"""Time-vector search for a geometric path (paper section 4.2), for one path or a fleet's.

Waypoints often come without times. The smoothing spline of `splines` with a
jerk weight scaled by knot spacing^5 is exactly time-scalable: stretching every
time by a factor L stretches the curve in time by L, so velocity peaks divide
by L, acceleration by L^2 and jerk by L^3. For segment durations h the
shortest feasible total time is therefore sum(h) * r(h), with

    r(h) = max(v_xy / V_xy, v_up / V_up, v_down / V_down, sqrt(|a| / A), cbrt(|j| / J))

measured on the curve fitted with times cumsum(h). :func:`search_times`
minimises sum(h) * r(h) over the shape of h by gradient descent with a
backtracking (Armijo) line search on log h, then scales to r = 1 with a small
margin and checks the result densely, so it never returns an infeasible
time vector.

:func:`time_paths` times many drones' paths on one time vector (the
search on their mean path, scaled to the worst drone), stretches them to a
given duration and bounds each drone's speed, acceleration and jerk as norms
on the spline's derivative control points (`splines.fit_limited`); the
compiler's `path` motions and `via` transitions fly it.

TOPP-RA (time-optimal parameterisation by reachability analysis) was tried
here as a second route and dropped: it bounds neither jerk nor, exactly,
acceleration, and starts and ends with a jump in acceleration, so its result
never passed the rest-to-rest and jerk checks on show paths; the search
always won.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PPoly

from .showfile.model import POLY_ORDER
from .source import VehicleLimits
from .splines import NormLimits, SplineError, chord_times, fit, fit_limited, hull_ratio, make_basis, to_ppoly

WAYPOINT_TOLERANCE_M = 0.05
"""Largest miss of a waypoint the norm-bounded refit of :func:`time_paths` may cost, m."""

_MARGIN = 1.01
"""Final stretch beyond the measured limit: covers peaks between samples."""


@dataclass(frozen=True)
class TimedPath:
    """A path through waypoints with times, ready to fly."""

    times: np.ndarray
    """(W,) waypoint times from 0, s."""
    curve: PPoly
    """Position over [0, duration], (POLY_ORDER, K, 3) coefficients, m."""
    method: str
    """How the times were found: `gradient` (the time-vector search)."""
    ratio: float
    """Peak usage of the limits, <= 1 (1 = some limit reached)."""

    @property
    def duration_s(self) -> float:
        """Length of the path in time, s."""
        return float(self.times[-1])


def limit_ratio(curve: PPoly, limits: VehicleLimits, samples_per_piece: int = 24) -> float:
    """How far a curve uses the vehicle limits (1 = at a limit), on dense samples.

    Args:
        curve: position PPoly, m.
        limits: vehicle limits.
        samples_per_piece: evaluation points per polynomial piece.

    Returns:
        max(v_xy / V_xy, v_up / V_up, v_down / V_down, sqrt(a / A), cbrt(j / J)).
    """
    u = np.linspace(0.0, 1.0, samples_per_piece)
    t = (curve.x[:-1, None] + np.diff(curve.x)[:, None] * u[None]).ravel()
    v = curve.derivative(1)(t)
    a = curve.derivative(2)(t)
    j = curve.derivative(3)(t)
    return float(max(
        np.hypot(v[:, 0], v[:, 1]).max() / limits.max_speed_xy,
        max(v[:, 2].max(), 0.0) / limits.max_speed_up,
        max((-v[:, 2]).max(), 0.0) / limits.max_speed_down,
        math.sqrt(np.linalg.norm(a, axis=1).max() / limits.max_accel),
        np.cbrt(np.linalg.norm(j, axis=1).max() / limits.max_jerk),
    ))


def fit_through(points: np.ndarray, times: np.ndarray, *, degree: int = 5, w_g: float = 1e-9) -> PPoly:
    """Minimum-jerk curve through waypoints at given times, at rest at both ends.

    Args:
        points: (W, 3) float64, m.
        times: (W,) float64 strictly increasing from 0, s.
        degree: spline degree (5 or 3).
        w_g: relative jerk weight (small: nearly interpolating).

    Returns:
        Position PPoly over [times[0], times[-1]].
    """
    basis = make_basis(times, degree=degree, w_g=w_g, rest_ends=True)
    return to_ppoly(basis, fit(basis, points))


def search_times(points: np.ndarray, limits: VehicleLimits, *, degree: int = 5, iterations: int = 40,
                 w_g: float = 1e-9) -> TimedPath:
    """The fastest feasible waypoint times by gradient descent with backtracking.

    Args:
        points: (W, 3) float64 waypoints, W >= 2, m.
        limits: vehicle limits.
        degree: spline degree.
        iterations: gradient steps at most.
        w_g: relative jerk weight of the fit.

    Returns:
        A feasible timed path (method `gradient`).

    Raises:
        SplineError: fewer than two distinct waypoints.
    """
    points = np.asarray(points, dtype=float)
    if len(points) < 2 or not np.any(np.linalg.norm(np.diff(points, axis=0), axis=1) > 0):
        raise SplineError("a path needs at least two distinct waypoints")
    speed = min(limits.max_speed_xy, limits.max_speed_up, limits.max_speed_down)

    def total_time(log_h: np.ndarray) -> float:
        times = np.concatenate([[0.0], np.cumsum(np.exp(log_h))])
        return float(times[-1] * limit_ratio(fit_through(points, times, degree=degree, w_g=w_g), limits))

    u = np.log(np.diff(chord_times(points, speed)))
    f = total_time(u)
    eps = 1e-4
    for _ in range(iterations):
        grad = np.array([(total_time(u + eps * e) - f) / eps for e in np.eye(len(u))])
        grad -= grad.mean()  # the total scale is free (f is scale-invariant): move only the shape
        norm2 = float(grad @ grad)
        if norm2 < 1e-12:
            break
        step = 1.0 / math.sqrt(norm2)
        improved = False
        for _ in range(20):
            cand = u - step * grad
            fc = total_time(cand)
            if fc <= f - 1e-4 * step * norm2:
                u, f, improved = cand, fc, True
                break
            step /= 2
        if not improved or f <= 0:
            break
    return _finalise(points, np.concatenate([[0.0], np.cumsum(np.exp(u))]), limits, degree, w_g, "gradient")


def _finalise(points, times, limits, degree, w_g, method) -> TimedPath:
    """Scale times so the peak limit use is just below 1, checking densely."""
    curve = fit_through(points, times, degree=degree, w_g=w_g)
    ratio = limit_ratio(curve, limits)
    times = times * ratio * _MARGIN
    for _ in range(20):
        curve = fit_through(points, times, degree=degree, w_g=w_g)
        r = limit_ratio(curve, limits, samples_per_piece=96)
        if r <= 1.0:
            return TimedPath(times, curve, method, r)
        times = times * r * 1.001
    raise SplineError("could not find feasible times for this path")  # pragma: no cover


def norm_limits(limits: VehicleLimits) -> NormLimits:
    """The vehicle limits as the norm bounds of :func:`splines.fit_limited`."""
    return NormLimits(limits.max_speed_xy, limits.max_speed_up, limits.max_speed_down, limits.max_accel,
                      limits.max_jerk)


@dataclass(frozen=True)
class TimedPaths:
    """Many drones' paths through their own waypoints on one time vector, as PPoly pieces."""

    breaks: np.ndarray
    """(K+1,) float64, s from the start."""
    coeffs: np.ndarray
    """(POLY_ORDER, K, N, 3) float64, m."""
    min_duration_s: float
    """Shortest duration that keeps every limit (sampled densely, as the compiler's validation does)."""
    proven: np.ndarray
    """(N,) bool: the drone's derivative control points keep the limits as norms (so every instant does)."""

    @property
    def duration_s(self) -> float:
        """Length in time, s."""
        return float(self.breaks[-1])


def time_paths(paths: np.ndarray, limits: VehicleLimits, duration_s: float | None = None, *,
               w_g: float = 1e-9, limited_iter: int = 2000) -> TimedPaths:
    """Minimum-jerk paths through waypoints for many drones at once, timed within the limits.

    1. The time-vector search (:func:`search_times`) on the mean path gives the
       shape of the time vector (the relative durations of the legs).
    2. Every drone's spline is fitted on those times in one factorisation;
       since the fit is exactly time-scalable, scaling the times by the worst
       drone's limit ratio (a 1 % margin, checked) gives the shortest duration
       at which every drone keeps every limit.
    3. With `duration_s` the times are stretched to it (velocity / L,
       acceleration / L^2, jerk / L^3). A drone whose derivative control
       points still exceed the norm limits is refitted by
       :func:`splines.fit_limited`, which bounds them (a proof for every
       instant, not only the samples); if that QP cannot meet them, or its
       curve misses a waypoint by more than `WAYPOINT_TOLERANCE_M`, the
       sampled-feasible fit is kept (the compiler's validation samples it).

    Args:
        paths: (N, W, 3) float64 waypoints per drone (W >= 2), m; every drone
            starts and ends at rest.
        limits: vehicle limits.
        duration_s: exact duration wanted, s; None for the shortest.
        w_g: relative jerk weight.
        limited_iter: ADMM iterations per drone for the norm-bounded refit.

    Returns:
        The timed paths.

    Raises:
        SplineError: the mean path has fewer than two distinct waypoints.
        ValueError: `duration_s` is below the shortest duration (see
            `min_duration_s` on :class:`PathsTooShort`).
    """
    paths = np.asarray(paths, dtype=float)
    n, w, _ = paths.shape
    data = paths.transpose(1, 0, 2).reshape(w, 3 * n)
    times = search_times(paths.mean(axis=0), limits, w_g=w_g).times

    def fitted(ts: np.ndarray):
        basis = make_basis(ts, w_g=w_g, rest_ends=True)
        ctrl = fit(basis, data)
        return basis, ctrl

    basis, ctrl = fitted(times)
    ratio = _ratio_many(to_ppoly(basis, ctrl), limits, n)
    times = times * ratio * _MARGIN
    for _ in range(20):
        basis, ctrl = fitted(times)
        r = _ratio_many(to_ppoly(basis, ctrl), limits, n, samples_per_piece=96)
        if r <= 1.0:
            break
        times = times * r * 1.001
    t_min = float(times[-1])
    if duration_s is not None:
        if duration_s < t_min - 1e-9:
            raise PathsTooShort(f"needs at least {t_min:.2f} s within the vehicle limits, has {duration_s:.2f} s",
                                t_min)
        times = times * (duration_s / t_min)
        basis, ctrl = fitted(times)
    lim = norm_limits(limits)
    per = ctrl.reshape(len(ctrl), n, 3)
    proven = np.zeros(n, dtype=bool)
    for i in range(n):
        if hull_ratio(basis, per[:, i], lim) <= 1.0:
            proven[i] = True
            continue
        try:
            bounded = fit_limited(basis, paths[i], lim, max_iter=limited_iter)
        except SplineError:
            continue                               # keep the sampled-feasible fit
        # The bounded fit trades waypoint accuracy for the bounds: keep it only while it still
        # flies through every waypoint (within WAYPOINT_TOLERANCE_M).
        if np.abs(basis.design @ bounded - paths[i]).max() <= WAYPOINT_TOLERANCE_M:
            per[:, i] = bounded
            proven[i] = True
    pp = to_ppoly(basis, per.reshape(len(ctrl), 3 * n))
    coeffs = pp.c.reshape(pp.c.shape[0], pp.c.shape[1], n, 3)
    return TimedPaths(pp.x - pp.x[0], coeffs, t_min, proven)


class PathsTooShort(ValueError):
    """The time given is below the shortest one that keeps the limits.

    Attributes:
        min_duration_s: the shortest feasible duration, s.
    """

    def __init__(self, message: str, min_duration_s: float):
        super().__init__(message)
        self.min_duration_s = min_duration_s


def _ratio_many(curve: PPoly, limits: VehicleLimits, n: int, samples_per_piece: int = 24) -> float:
    """:func:`limit_ratio` of the worst of n drones whose curves are stacked (3 columns each)."""
    u = np.linspace(0.0, 1.0, samples_per_piece)
    t = (curve.x[:-1, None] + np.diff(curve.x)[:, None] * u[None]).ravel()
    v, a, j = (curve.derivative(k)(t).reshape(len(t), n, 3) for k in (1, 2, 3))
    return float(max(
        np.hypot(v[..., 0], v[..., 1]).max() / limits.max_speed_xy,
        max(v[..., 2].max(), 0.0) / limits.max_speed_up,
        max((-v[..., 2]).max(), 0.0) / limits.max_speed_down,
        math.sqrt(np.linalg.norm(a, axis=-1).max() / limits.max_accel),
        np.cbrt(np.linalg.norm(j, axis=-1).max() / limits.max_jerk),
    ))
