"""Flown separation: the closest two airborne drones come, measured on true positions.

One function for one instant (`closest_airborne_pair`) and one accumulator over
a run (`FlownSeparation`): the batch emulator samples the fleet's true state
with them at 10 Hz, and anything else that has true positions (a rehearsal,
a Monte Carlo case) does the same. `separation_failure` is the rule that fails a
run flown too close (`emulate --batch` and `rehearse` alike).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

AIRBORNE_Z_M = 0.5
"""A drone counts as airborne above this height (one on or near the ground is not in the way), m."""
TRACKING_ALLOWANCE_M = 1.0
"""How far below `safety.min_separation` a flown pair may come before the run fails, m: the paper's largest
position error in flight (section 8: "less than 1 m"). Below half the minimum a run fails whatever this is."""

BRUTE_FORCE_MAX = 48
"""Up to this many airborne drones the closest pair comes from all pairs' distances (cheaper than a k-d tree)."""


def closest_airborne_pair(positions: np.ndarray, airborne: np.ndarray) -> tuple[float, int, int] | None:
    """The closest pair among the airborne drones at one instant.

    Args:
        positions: (N, 3) float64 true positions, m, show frame.
        airborne: (N,) bool: drones that count.

    Returns:
        (distance m, row, row) with the first row smaller, or None when fewer than two count.
    """
    rows = np.nonzero(airborne)[0]
    if len(rows) < 2:
        return None
    p = positions[rows]
    if len(rows) <= BRUTE_FORCE_MAX:
        # Every pair's squared distance, summed over x, y, z in that order as the tree does: the same
        # distances to the bit (tests/onboard/test_flown.py), without building a tree for a few drones.
        d = p[:, None, :] - p[None, :, :]
        d *= d
        d2 = d[:, :, 0] + d[:, :, 1] + d[:, :, 2]
        np.fill_diagonal(d2, np.inf)
        nearest = d2.argmin(axis=1)
        j = int(np.argmin(d2[np.arange(len(rows)), nearest]))
        a, b = int(rows[j]), int(rows[nearest[j]])
        return float(np.sqrt(d2[j, nearest[j]])), min(a, b), max(a, b)
    dist, idx = cKDTree(p).query(p, k=2)
    j = int(np.argmin(dist[:, 1]))
    a, b = int(rows[j]), int(rows[idx[j, 1]])
    return float(dist[j, 1]), min(a, b), max(a, b)


@dataclass
class FlownSeparation:
    """The closest approach of a run so far."""

    distance_m: float = math.inf
    """Smallest distance seen, m (inf: never two airborne at once)."""
    pair: tuple[int, int] = (0, 0)
    """The two drones (numbers from 1, smaller first)."""
    t_s: float = 0.0
    """Show time it was seen at, s."""

    def update(self, positions: np.ndarray, ids: np.ndarray, t_s: float, airborne: np.ndarray | None = None) -> None:
        """Take one instant into account.

        Args:
            positions: (N, 3) true positions, m.
            ids: (N,) drone numbers of the rows.
            t_s: show time of the instant, s.
            airborne: (N,) bool, default: above `AIRBORNE_Z_M`.
        """
        up = positions[:, 2] > AIRBORNE_Z_M if airborne is None else airborne
        got = closest_airborne_pair(positions, up)
        if got is not None and got[0] < self.distance_m:
            a, b = int(ids[got[1]]), int(ids[got[2]])
            self.distance_m, self.pair, self.t_s = got[0], (min(a, b), max(a, b)), float(t_s)

    def report(self) -> dict:
        """The three report fields: `min_separation_flown_m`, `min_separation_pair`, `min_separation_t` (None when
        never measured)."""
        if not math.isfinite(self.distance_m):
            return {"min_separation_flown_m": None, "min_separation_pair": None, "min_separation_t": None}
        return {"min_separation_flown_m": round(self.distance_m, 4), "min_separation_pair": list(self.pair),
                "min_separation_t": round(self.t_s, 2)}

    def failure(self, required_m: float, t_s: float | None = None) -> str | None:
        """`separation_failure` of this run's closest approach (at show time `t_s`, default `self.t_s`)."""
        if not math.isfinite(self.distance_m):
            return None
        return separation_failure(required_m, self.distance_m, self.pair, self.t_s if t_s is None else t_s)


def separation_failure(required_m: float, flown_m: float | None, pair: tuple[int, int], t_s: float) -> str | None:
    """Why a run's flown separation makes it fail, or None when it is safe.

    Args:
        required_m: the show's `safety.min_separation`, m.
        flown_m: closest approach of two airborne drones as flown (None: never two in the air).
        pair: the two drones.
        t_s: show time of the closest approach, s.

    Returns:
        One line naming the pair, the time, the distance and the limit, or None.
    """
    if flown_m is None:
        return None
    limit = max(required_m - TRACKING_ALLOWANCE_M, required_m / 2)
    if flown_m >= limit:
        return None
    return (f"drones {pair[0]} and {pair[1]} flew {flown_m:.2f} m apart at t={t_s:.1f} s, below "
            f"{limit:.2f} m (safety.min_separation {required_m:g} m less the {TRACKING_ALLOWANCE_M:g} m tracking "
            f"allowance, at least half of it)")


def separation_line(flown_m: float, pair: tuple[int, int], t_s: float | None, planned_m: float | None,
                    required_m: float) -> str:
    """The summary line of a run's flown separation, one wording for `emulate --batch` and `rehearse`.

    Args:
        flown_m: closest approach flown, m (true positions).
        pair: the two drones.
        t_s: show time of it, s (None: unknown).
        planned_m: the compiled show's closest approach, m (None: not known).
        required_m: the show's `safety.min_separation`, m.
    """
    at = f" at t={t_s:.2f} s" if t_s is not None else ""
    planned = f"planned minimum {planned_m:.2f} m, " if planned_m is not None else ""
    return (f"flown separation: {flown_m:.2f} m between drones {pair[0]} and {pair[1]}{at} "
            f"(true positions; {planned}safety.min_separation {required_m:g} m)")
