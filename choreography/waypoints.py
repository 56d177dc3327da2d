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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .source import VehicleLimits
from .timing import time_paths


@dataclass(frozen=True)
class ViaPlan:
    """Every drone's pieces through the via points, on shared breaks."""

    breaks: np.ndarray
    """(P+1,) float64, show time s."""
    coeffs: np.ndarray
    """(POLY_ORDER, P, N, 3) float64, m."""
    proven: int
    """Drones whose limits hold at every instant by the spline's control points (the rest: on dense samples)."""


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
             t0: float, window: float) -> ViaPlan:
    """Plan a transition through via points lasting exactly `window`.

    Args:
        start: (N, 3) positions at t0 (at rest), m.
        goals: (N, 3) slots reached at t0 + window (at rest), m.
        centre: (3,) the formation's centre, m.
        via: (M, 3) via points of the centre, m.
        limits: vehicle limits.
        t0: show time the transition starts, s.
        window: its duration, s.

    Returns:
        The plan.

    Raises:
        timing.PathsTooShort: the window is below the shortest feasible one.
    """
    timed = time_paths(via_waypoints(start, goals, centre, via), limits, window)
    return ViaPlan(t0 + timed.breaks, timed.coeffs, int(timed.proven.sum()))
