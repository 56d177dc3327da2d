"""Drone-to-slot assignment (paper section 4.5) with the CAPT improvement.

The paper assigns drones to waypoints with the Munkres (Hungarian) method on
distances and re-runs it when an inter-drone distance constraint is violated.
We minimise the sum of *squared* distances: with synchronised straight-line
motion that is the CAPT assignment (Turpin, Michael & Kumar, "CAPT:
Concurrent assignment and planning of trajectories for multiple robots",
IJRR 2014), collision-free whenever starts and goals are each pairwise at
least 2*sqrt(2)*R apart (R the vehicle radius; here 2R = min_separation).

Subtracting each formation's centroid before building the cost matrix leaves
the optimum unchanged, since sum |x_i - y_p(i)|^2 differs from
sum |(x_i - cx) - (y_p(i) - cy)|^2 by a term that does not depend on the
permutation p, but it makes the costs far less degenerate and the solver
10-500x faster on real formations (DESIGN, "Numbers measured here").
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from .formations import closest_pair

CAPT_FACTOR = 2.0 * math.sqrt(2.0) / 2.0
"""Start/goal spacing needed by CAPT, in units of min_separation (2*sqrt(2)*R with 2R = min_sep)."""


def assign_slots(starts: np.ndarray, goals: np.ndarray, penalty: np.ndarray | None = None,
                 *, centroid_shift: bool = True) -> np.ndarray:
    """Optimal assignment of drones to goal slots on squared distances.

    Args:
        starts: (N, 3) float64, current drone positions, m.
        goals: (N, 3) float64, goal slots, m.
        penalty: optional (N, N) float64 added to the costs (m^2), used by the
            re-assignment loop to steer away from conflicting choices.
        centroid_shift: subtract each set's centroid first (same optimum, faster).

    Returns:
        (N,) int permutation: drone i goes to goals[perm[i]].
    """
    starts = np.asarray(starts, dtype=float)
    goals = np.asarray(goals, dtype=float)
    if starts.shape != goals.shape or starts.ndim != 2 or starts.shape[1] != 3:
        raise ValueError(f"starts and goals must both have shape (N, 3); got {starts.shape} and {goals.shape}")
    if centroid_shift:
        a = starts - starts.mean(axis=0)
        b = goals - goals.mean(axis=0)
    else:
        a, b = starts, goals
    cost = cdist(a, b, "sqeuclidean")
    if penalty is not None:
        cost = cost + penalty
    rows, cols = linear_sum_assignment(cost)
    perm = np.empty(len(starts), dtype=int)
    perm[rows] = cols
    return perm


def assign_with_parking(starts: np.ndarray, candidates: np.ndarray, n_slots: int,
                        penalty: np.ndarray | None = None) -> np.ndarray:
    """Assign drones so that every formation slot is filled and the spares park.

    Args:
        starts: (N, 3) float64, m.
        candidates: (K + P, 3) float64: the K formation slots first, then P >= N - K
            candidate park slots, m.
        n_slots: K.
        penalty: optional (N, K + P) float64 added to the costs, m^2.

    Returns:
        (N,) int: drone i goes to candidates[cols[i]]; cols[i] >= K means parked.
    """
    starts = np.asarray(starts, dtype=float)
    # Centroid shift as in assign_slots, about the formation's own centroid.
    cost = cdist(starts - starts.mean(axis=0), candidates - candidates[:n_slots].mean(axis=0), "sqeuclidean")
    if penalty is not None:
        cost = cost + penalty
    # A bonus larger than any cost difference makes every formation slot filled.
    cost[:, :n_slots] -= 1.0 + 2.0 * float(cost.max())
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(len(starts), dtype=int)
    out[rows] = cols
    return out


def capt_condition(starts: np.ndarray, goals: np.ndarray, min_separation: float) -> tuple[bool, float]:
    """Whether the CAPT collision-free condition holds.

    Args:
        starts: (N, 3) float64, m.
        goals: (N, 3) float64, m.
        min_separation: required centre-to-centre distance, m.

    Returns:
        (holds, spacing): spacing is the smaller of the two sets' closest-pair
        distances, m; holds when spacing >= sqrt(2) * min_separation.
    """
    spacing = min(closest_pair(starts)[2], closest_pair(goals)[2])
    return spacing >= CAPT_FACTOR * min_separation, spacing
