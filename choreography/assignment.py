"""Drone-to-slot assignment (paper section 4.5) with the CAPT improvement.

The paper assigns drones to waypoints with the Munkres (Hungarian) method on
distances and re-runs it when an inter-drone distance constraint is violated.
We minimise the sum of *squared* distances: with synchronised straight-line
motion that is the CAPT assignment (Turpin, Michael & Kumar, "CAPT:
Concurrent assignment and planning of trajectories for multiple robots",
IJRR 2014), collision-free whenever starts and goals are each pairwise at
least 2*sqrt(2)*R apart (R the vehicle radius; here 2R = min_separation).

The solver is scipy's `linear_sum_assignment` (a shortest augmenting path
method), which runs far faster on costs whose optimal entries are already
near their rows' and columns' minima. Two exact rewrites give it such costs.
Adding any u_i to row i and any v_j to column j of a square cost matrix adds
sum(u) + sum(v) to every permutation's cost, so the optimum does not move:

1. Subtracting each formation's centroid (row and column terms that are
   linear in the points) makes the costs far less degenerate when the two
   formations lie apart (DESIGN, "Numbers measured here").
2. On formations sharing a centre, the costs are rewritten once more with
   the optimal transport map between the two sets' covariances (the
   Gaussian, or Bures, map T = A^-1/2 (A^1/2 B A^1/2)^1/2 A^-1/2 of start
   covariance A and goal covariance B; T is symmetric positive definite):
   |x - y|^2 = |T^1/2 x - T^-1/2 y|^2 + x'(I - T)x + y'(I - T^-1)y, a row
   term plus a column term (Fenchel-Young: the last two are Kantorovich
   potentials of a quadratic Brenier potential). Drones then go to slots
   close to where T carries them, which is where the optimum mostly sends
   them, and the solver takes 4-5x less time on 1000 drones (`bench/compile.py`).

With spare drones (more drones than formation slots) only the formation
slots are always used, so column terms are no longer free: which park slots
are used changes with the assignment. The parking assignment therefore uses
the raw squared distances (a translation common to both sets only), so that
its optimum is the true one.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from .formations import closest_pair

CAPT_FACTOR = 2.0 * math.sqrt(2.0) / 2.0
"""Start/goal spacing needed by CAPT, in units of min_separation (2*sqrt(2)*R with 2R = min_sep)."""


def bures_map(a: np.ndarray, b: np.ndarray, regularisation: float = 1e-2) -> np.ndarray:
    """Optimal transport map between the covariances of two centred point sets.

    Args:
        a: (N, 3) float64, centred starts, m.
        b: (M, 3) float64, centred goals, m.
        regularisation: added to each covariance as this fraction of its mean
            variance (flat formations have a singular covariance).

    Returns:
        (3, 3) symmetric positive definite T with T A T = B for the
        regularised covariances A of `a` and B of `b`.
    """
    def sqrtm(m: np.ndarray) -> np.ndarray:
        w, vec = np.linalg.eigh(m)
        return (vec * np.sqrt(np.maximum(w, 0.0))) @ vec.T

    def cov(p: np.ndarray) -> np.ndarray:
        c = p.T @ p / max(len(p), 1)
        return c + (regularisation * np.trace(c) / 3.0 + 1e-12) * np.eye(3)

    ca, cb = cov(a), cov(b)
    ra = sqrtm(ca)
    ra_inv = np.linalg.inv(ra)
    t = ra_inv @ sqrtm(ra @ cb @ ra) @ ra_inv
    return (t + t.T) / 2.0


def transport_costs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared-distance costs rewritten with the Bures map: same optimum as cdist(a, b)**2, easier to solve.

    Args:
        a: (N, 3) float64, centred starts, m.
        b: (N, 3) float64, centred goals, m.

    Returns:
        (N, N) float64 |T^1/2 a_i - T^-1/2 b_j|^2, which differs from
        |a_i - b_j|^2 by a term of row i plus a term of column j (module
        docstring), minus each column's then each row's minimum (also row
        and column terms). Every entry is >= 0.
    """
    t = bures_map(a, b)
    w, vec = np.linalg.eigh(t)
    w = np.maximum(w, 1e-12)
    half = (vec * np.sqrt(w)) @ vec.T
    half_inv = (vec / np.sqrt(w)) @ vec.T
    cost = cdist(a @ half, b @ half_inv, "sqeuclidean")
    cost -= cost.min(axis=0)
    cost -= cost.min(axis=1)[:, None]
    return cost


TRANSPORT_MIN_DRONES = 64
"""Fleets from this size on are solved on the Bures-rewritten costs by default: below it every variant takes a
few milliseconds, and the raw costs keep the choice among equally optimal assignments that shows and tests
were built on."""


def assign_slots(starts: np.ndarray, goals: np.ndarray, penalty: np.ndarray | None = None,
                 *, centroid_shift: bool = True, transport: bool | None = None) -> np.ndarray:
    """Optimal assignment of drones to goal slots on squared distances.

    Args:
        starts: (N, 3) float64, current drone positions, m.
        goals: (N, 3) float64, goal slots, m.
        penalty: optional (N, N) float64 added to the costs (m^2), used by the
            re-assignment loop to steer away from conflicting choices.
        centroid_shift: subtract each set's centroid first (same optimum, faster).
        transport: with the centroid shift, rewrite the costs with the Bures
            map (`transport_costs`; same optimum, faster on formations sharing
            a centre); the penalty is added to the rewritten costs. None: from
            `TRANSPORT_MIN_DRONES` drones on.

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
    if transport is None:
        transport = len(a) >= TRANSPORT_MIN_DRONES
    if centroid_shift and transport and len(a) > 1:
        cost = transport_costs(a, b)
    else:
        cost = cdist(a, b, "sqeuclidean")
    if penalty is not None:
        cost = cost + penalty
    rows, cols = linear_sum_assignment(cost)
    perm = np.empty(len(starts), dtype=int)
    perm[rows] = cols
    return perm


def assign_with_parking(starts: np.ndarray, candidates: np.ndarray, n_slots: int,
                        penalty: np.ndarray | None = None) -> np.ndarray:
    """Assign drones so that every formation slot is filled and the spares park, at the least total cost.

    Minimises the sum of squared distances (plus `penalty`) over the
    assignments that fill every formation slot and put each spare drone on
    its own park slot.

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
    candidates = np.asarray(candidates, dtype=float)
    n = len(starts)
    if not 0 <= n_slots <= n <= len(candidates):
        raise ValueError(f"need n_slots <= drones <= candidates; got {n_slots}, {n}, {len(candidates)}")
    # One translation for both sets changes no distance (module docstring: a column term would).
    centre = starts.mean(axis=0)
    cost = cdist(starts - centre, candidates - centre, "sqeuclidean")
    if penalty is not None:
        cost = cost + penalty
    # A bonus on the formation slots larger than any cost difference: an assignment leaving a
    # formation slot empty has a spare drone, whose move to that slot would gain the bonus and
    # lose less than it. Among the assignments filling every slot the bonus is a constant.
    cost[:, :n_slots] -= 1.0 + 2.0 * float(np.abs(cost).max())
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(n, dtype=int)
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
