"""The NMPC paper's scenarios as reference trajectories: the mapping waypoints and intersecting paths.

Both UAVs pass their waypoints at shared instants (a mapping mission's
synchronised legs). Each leg is a rest-to-rest quintic (minimum jerk on a
straight line), so the reference [p, v] is smooth and flyable; a leg lasts
its longest UAV's length over the mean speed (at least `min_leg_s`).

The waypoint table is the paper's (section 5, "Reference waypoints"); its
finish points are 0.5 m apart, inside d_s = 0.55 m, so the references
themselves conflict during the last metre of the descent: the avoiding UAV
has to leave its reference there, and a corridor of beta = 0.3 m cannot keep
d_s. The intersecting case (not tabulated in the paper) crosses two straight
paths at right angles at the same instant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PAPER_WAYPOINTS = np.array([
    # start, 1..6, finish (m), paper section 5.
    [[0.0, 0.0, 0.0], [1, 0, 3], [2, 0, 3], [3, 0, 3], [3, 1, 3], [2, 1, 3], [1, 1, 3], [0, 0, 0]],
    [[0.5, 0.5, 0.0], [1, 3, 3], [2, 3, 3], [3, 3, 3], [3, 2, 3], [2, 2, 3], [1, 2, 3], [0, 0.5, 0]],
], dtype=float)
"""(2, 8, 3): UAV 1 and UAV 2's waypoints, show frame (z up)."""

INTERSECTING_WAYPOINTS = np.array([
    [[0.0, 2.0, 3.0], [4.0, 2.0, 3.0]],
    [[2.0, 0.0, 3.0], [2.0, 4.0, 3.0]],
])
"""(2, 2, 3): two 4 m legs crossing at (2, 2, 3) half-way, at the same instant."""


@dataclass(frozen=True)
class Scenario:
    """Reference trajectories for a group of UAVs: waypoints passed at shared knot times."""

    name: str
    waypoints: np.ndarray
    """(n_uav, K+1, 3) waypoints, m, show frame."""
    knots_s: np.ndarray
    """(K+1,) time of each waypoint, s (the first at `hold_start_s`)."""
    hold_start_s: float
    hold_end_s: float
    priority: tuple[int, ...]
    """Passing priority per UAV, higher wins (the paper: UAV 2 above UAV 1)."""

    @property
    def n_uav(self) -> int:
        """How many UAVs."""
        return int(self.waypoints.shape[0])

    @property
    def duration_s(self) -> float:
        """From t = 0 to the end of the final hold."""
        return float(self.knots_s[-1] + self.hold_end_s)

    def reference(self, t: np.ndarray) -> np.ndarray:
        """Every UAV's reference output y_ref = [p, v] at times t.

        Args:
            t: (T,) times, s (clamped to the scenario).

        Returns:
            (n_uav, T, 6) positions (m) and velocities (m/s), show frame.
        """
        t = np.asarray(t, dtype=float)
        k = np.clip(np.searchsorted(self.knots_s, t, side="right") - 1, 0, len(self.knots_s) - 2)
        dur = self.knots_s[k + 1] - self.knots_s[k]
        s = np.clip((t - self.knots_s[k]) / dur, 0.0, 1.0)
        sig = s ** 3 * (10 - 15 * s + 6 * s * s)
        dsig = 30 * s * s * (1 - s) ** 2 / dur
        d = self.waypoints[:, k + 1] - self.waypoints[:, k]              # (n_uav, T, 3)
        p = self.waypoints[:, k] + sig[None, :, None] * d
        v = dsig[None, :, None] * d
        return np.concatenate([p, v], axis=2)


def waypoint_scenario(waypoints: np.ndarray, name: str, *, mean_speed_mps: float = 0.5, min_leg_s: float = 1.5,
                      hold_start_s: float = 1.0, hold_end_s: float = 3.0,
                      priority: tuple[int, ...] | None = None) -> Scenario:
    """Time waypoints: each leg lasts its longest UAV's length over `mean_speed_mps`.

    Args:
        waypoints: (n_uav, K+1, 3) waypoints, m.
        name: for reports.
        mean_speed_mps: mean speed of the longest leg (a quintic's peak is 1.875 times it).
        min_leg_s: shortest leg duration.
        hold_start_s: time at the start point before the first leg.
        hold_end_s: time at the finish after the last leg.
        priority: passing priority per UAV (default: the last UAV highest, as in the paper).

    Returns:
        The scenario.

    Raises:
        ValueError: waypoints not of shape (n_uav, K+1, 3) with K >= 1, or a non-positive speed.
    """
    wp = np.asarray(waypoints, dtype=float)
    if wp.ndim != 3 or wp.shape[2] != 3 or wp.shape[1] < 2:
        raise ValueError(f"waypoints must have shape (n_uav, K+1, 3) with K >= 1; got {wp.shape}")
    if not mean_speed_mps > 0:
        raise ValueError(f"mean_speed_mps must be > 0; got {mean_speed_mps}")
    legs = np.linalg.norm(np.diff(wp, axis=1), axis=2).max(axis=0)
    knots = hold_start_s + np.concatenate([[0.0], np.cumsum(np.maximum(legs / mean_speed_mps, min_leg_s))])
    return Scenario(name, wp, knots, hold_start_s, hold_end_s,
                    tuple(range(wp.shape[0])) if priority is None else tuple(priority))


def paper_scenario(mean_speed_mps: float = 0.5) -> Scenario:
    """The paper's mapping waypoints (UAV 2 has the right of way).

    Args:
        mean_speed_mps: mean speed of each leg's longest path.
    """
    return waypoint_scenario(PAPER_WAYPOINTS, "waypoints", mean_speed_mps=mean_speed_mps)


def intersecting_scenario(mean_speed_mps: float = 0.5) -> Scenario:
    """Two paths crossing at the same instant (UAV 2 has the right of way).

    Args:
        mean_speed_mps: mean speed along the paths.
    """
    return waypoint_scenario(INTERSECTING_WAYPOINTS, "intersecting", mean_speed_mps=mean_speed_mps)
