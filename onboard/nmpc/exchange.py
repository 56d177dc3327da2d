"""Passing priorities and the information exchange of the distributed NMPC (the NMPC paper, section 3).

Priorities: a predetermined hierarchy. The UAV with the higher passing
priority runs the classical NMPC and keeps its path; the lower one avoids it.
In a show the hierarchy is: a drone off its plan (in a precaution, stuck, or
held by the operator) has the right of way, then the show's drone order (drone 1 first).

Exchange: every UAV solves at the same instant, so what UAV i knows of UAV j
at step k is j's trajectory predicted at step k - 1, one sampling interval
old. Its states x_1..x_N were for t_k .. t_{k+N-1}; the NMPC of step k needs
t_{k+1} .. t_{k+N}, so the prediction is shifted by one and its last point
extended at its last predicted velocity.
"""

from __future__ import annotations

import numpy as np


def passing_rank(off_plan: np.ndarray, numbers: np.ndarray) -> np.ndarray:
    """A rank per UAV, higher passes first: off its plan first, then the lower number.

    Args:
        off_plan: (n,) bool, the UAV is in a precaution or otherwise not flying its plan.
        numbers: (n,) int, the show's drone numbers (distinct).

    Returns:
        (n,) int64 ranks, distinct.
    """
    numbers = np.asarray(numbers, dtype=np.int64)
    return np.asarray(off_plan, dtype=np.int64) * (int(numbers.max(initial=0)) + 1) - numbers


def gives_way(rank: np.ndarray) -> np.ndarray:
    """Who avoids whom: entry [i, j] is True when UAV i gives way to UAV j (j ranks higher).

    Args:
        rank: (n,) distinct passing ranks (the paper's hierarchy; a tuple of priorities works too).

    Returns:
        (n, n) bool.
    """
    r = np.asarray(rank)
    return r[None, :] > r[:, None]


def shifted_prediction(x_plan: np.ndarray, dt: float) -> np.ndarray:
    """What the others use at step k of a plan made at step k - 1: its positions one step on.

    Args:
        x_plan: (..., N+1, 8) predicted states of the previous step (x_plan[..., 0] its start).
        dt: sampling time, s.

    Returns:
        (..., N, 3) positions at t_{k+1} .. t_{k+N}, m, show frame.
    """
    x = np.asarray(x_plan, dtype=float)
    last = x[..., -1:, 0:3] + dt * x[..., -1:, 3:6]
    return np.concatenate([x[..., 2:, 0:3], last], axis=-2)


def constant_velocity_prediction(x: np.ndarray, horizon: int, dt: float) -> np.ndarray:
    """A prediction for a UAV that has sent no plan yet: straight on at its current velocity.

    Args:
        x: (..., >= 6) state [p, v, ...], show frame.
        horizon: N.
        dt: sampling time, s.

    Returns:
        (..., N, 3) positions at t + dt .. t + N dt.
    """
    x = np.asarray(x, dtype=float)
    tau = dt * np.arange(1, horizon + 1)
    return x[..., None, 0:3] + tau[:, None] * x[..., None, 3:6]
