"""The contingency plan of a compiled show: every drone's way home and way down, for every abort instant.

For each kind of route, *return* (home to the drone's own pad) and *landing*
(to the ground as soon as it safely can), abort instants from the start of
the show to the start of the landing are cut into *windows*. A drone that
aborts (a precaution, or an operator command) at an instant of window w keeps
flying the show until the window's *departure* instant ``depart_s`` (the
show's own path: proven, and the join below is exact whatever the instant),
then flies the window's stored route. Every drone of a window shares its
departure, so a whole fleet aborting together departs together. An abort
before the first window opens flies the show to the first departure; one
after the last closes (the landing itself) flies the show's landing.

A route *shape* is every drone's route of one kind from one departure
configuration; windows whose fleet is at rest in the same place share one.
A shape is, for each drone, one *join* and then legs:

- the join, ``[depart_s, depart_s + join_s]``: the quintic from the drone's
  show state at ``depart_s`` (position p0, velocity v0, acceleration a0, read
  from its trajectory) to rest at ``waypoints[i, 0]``. In the quintic Hermite
  basis of u = (t - depart_s) / join_s:
  p(u) = p0 H0(u) + v0 T H1(u) + a0 T^2 H2(u) + w0 H3(u), with
  H0 = 1 - 10u^3 + 15u^4 - 6u^5, H1 = u - 6u^3 + 8u^4 - 3u^5,
  H2 = (u^2 - 3u^3 + 3u^4 - u^5) / 2, H3 = 10u^3 - 15u^4 + 6u^5, T = join_s.
  Position, velocity and acceleration are continuous where it meets the
  show (the C2 join) and it ends at rest. ``join_s`` 0 means no join (the
  drone is already at rest on its first waypoint);
- legs, each ``[depart_s + t0_s, depart_s + t0_s + duration]``: every drone
  moves on its own straight line from the previous waypoint to the next on one
  shared progress s(t) from 0 to 1 (rest to rest, cubic pieces: `breaks`,
  `coeffs` highest power first), p = w_k + (w_{k+1} - w_k) s(t). A drone
  whose two waypoints coincide holds still through the leg. Between legs, and
  after the last, the drone holds still.

A route is therefore a piecewise polynomial of degree at most 5 in show time,
like the show's trajectories; :func:`route_trajectory` builds it exactly.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .model import POLY_ORDER, Trajectory

ROUTE_KINDS = ("return", "landing")
"""The two kinds of route: home to the own pad, and down to the ground as soon as it safely can."""


@dataclass(frozen=True, eq=False)
class RouteLeg:
    """One leg of a route shape: every drone on its own straight line, one shared progress."""

    name: str
    """What the leg does (`to layer`, `over the pad`, `descent`), for messages and reports."""
    t0_s: float
    """Start of the leg, s after the departure."""
    breaks: np.ndarray
    """(P+1,) float64, s from the leg's start; breaks[0] = 0."""
    coeffs: np.ndarray
    """(4, P) float64: the progress s(t), 0 -> 1, per piece, highest power first in local time."""

    @property
    def duration_s(self) -> float:
        """Length of the leg, s."""
        return float(self.breaks[-1])


@dataclass(frozen=True, eq=False)
class RouteShape:
    """Every drone's route of one kind from one departure configuration."""

    kind: str
    """One of `ROUTE_KINDS`."""
    join_s: float
    """Duration of the join, s (0: no join)."""
    legs: tuple[RouteLeg, ...]
    """The legs in time order; they do not overlap."""
    waypoints: np.ndarray
    """(N, L+1, 3) float64, m, show frame: per drone the join's end, then each leg's end."""
    land_leg: int
    """Index of the leg that descends to the ground (the route's last), or -1 when there is none."""

    @property
    def duration_s(self) -> float:
        """From the departure to the end of the last leg, s."""
        return self.legs[-1].t0_s + self.legs[-1].duration_s if self.legs else self.join_s


@dataclass(frozen=True)
class PlanWindow:
    """Abort instants that share a departure and a route shape."""

    abort_from_s: float
    """Show time the window opens, s (exclusive, except for the first window)."""
    abort_to_s: float
    """Show time the window closes, s (inclusive)."""
    depart_s: float
    """Show time the routes leave the show, s (>= abort_to_s)."""
    shape: int
    """Index into `ContingencyPlan.shapes` of the routes."""


@dataclass(frozen=True)
class ScenarioResult:
    """The closest approach of one proof scenario over the whole plan."""

    scenario: str
    """`single return`, `single landing`, `fleet return` or `fleet landing`."""
    distance_m: float
    """Smallest centre-to-centre distance, m (inf when no pair ever comes near)."""
    drone_a: int
    """Drone on its route (from 1; 0 when no pair came near)."""
    drone_b: int
    """The other drone (from 1; 0 when none)."""
    t_s: float
    """Show time of the approach, s."""
    window: int
    """Window index (from 0) in the scenario's kind's table."""
    where: str
    """Which part of drone_a's route: `join`, a leg name, or `show`."""


@dataclass(frozen=True)
class DescentRisk:
    """Abort instants at which a safety descent (no GPS) is not proven clear."""

    drone: int
    """Drone number, from 1."""
    from_s: float
    """First abort instant of the stretch, s."""
    to_s: float
    """Last abort instant of the stretch, s."""
    closest_m: float
    """Smallest clearance left below the required one over the stretch (negative: inside it), m."""
    other: int
    """The drone that comes closest to the column, from 1."""


@dataclass(frozen=True, eq=False)
class ContingencyPlan:
    """The compiled contingency plan and what the compiler proved about it."""

    separation_m: float
    """Clearance the routes are proven to keep, m (`safety.contingency_separation`)."""
    window_s: float
    """Longest window, s (`safety.contingency_window`)."""
    descent_speed_mps: float
    """Descent rate of a safety descent without GPS, m/s (`safety.descent_speed`)."""
    descent_drift_mps: float
    """Horizontal drift speed assumed for a safety descent, m/s (`safety.descent_drift`)."""
    return_windows: tuple[PlanWindow, ...]
    """The return-home windows, in time order, tiling the plan's span."""
    landing_windows: tuple[PlanWindow, ...]
    """The safety-landing windows, likewise."""
    shapes: tuple[RouteShape, ...]
    results: tuple[ScenarioResult, ...]
    """Per proof scenario, the closest approach (as compiled; `validate` proves it again)."""
    descent_risk: tuple[DescentRisk, ...]
    """The show's residual risk: stretches where a safety descent is not proven clear."""
    descent_resolution_s: float
    """Spacing of the abort instants the descent check covers, s (each covers half of it either side)."""

    def windows(self, kind: str) -> tuple[PlanWindow, ...]:
        """The window table of one kind.

        Args:
            kind: `return` or `landing`.
        """
        if kind not in ROUTE_KINDS:
            raise ValueError(f"route kind must be one of {ROUTE_KINDS}, got {kind!r}")
        return self.return_windows if kind == "return" else self.landing_windows

    def window_index(self, kind: str, t_s: float) -> int:
        """Index of the window an abort at show time `t_s` falls in (the first before, the last after).

        Args:
            kind: `return` or `landing`.
            t_s: show time of the abort, s.
        """
        ws = self.windows(kind)
        ends = [w.abort_to_s for w in ws]
        k = int(np.searchsorted(ends, t_s - 1e-9, side="left"))
        return min(k, len(ws) - 1)

    def covers(self, t_s: float) -> bool:
        """Whether an abort at `t_s` has a route (False after the landing started: fly the landing).

        Args:
            t_s: show time of the abort, s.
        """
        return t_s <= self.return_windows[-1].abort_to_s + 1e-9

    @property
    def span_s(self) -> tuple[float, float]:
        """First and last abort instant the plan covers, s.

        Returns:
            (opening of the first window, close of the last), s.
        """
        return self.return_windows[0].abort_from_s, self.return_windows[-1].abort_to_s

    def max_delay_s(self, kind: str) -> float:
        """Longest wait between an abort and its departure in one kind's table, s.

        Args:
            kind: `return` or `landing`.
        """
        return max(w.depart_s - w.abort_from_s for w in self.windows(kind))


def quintic_join(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, w0: np.ndarray,
                 duration_s: float | np.ndarray) -> np.ndarray:
    """Coefficients of the join from (p0, v0, a0) to rest at w0 (module docstring).

    Args:
        p0, v0, a0: (..., 3) float64 start position m, velocity m/s, acceleration m/s^2.
        w0: (..., 3) float64 end position, m.
        duration_s: T > 0, s: a number, or an array of the leading shape (...) (one T per path).

    Returns:
        (POLY_ORDER, ..., 3) float64, highest power first in local time t (0..T), m.
    """
    T = np.asarray(duration_s, dtype=float)
    if T.ndim:
        T = T[..., None]
    d = w0 - p0
    # Expanded in t (not u): p0 + v0 t + a0 t^2 / 2 + c3 t^3 + c4 t^4 + c5 t^5.
    c3 = (10 * d - 6 * v0 * T - 1.5 * a0 * T * T) / T ** 3
    c4 = (-15 * d + 8 * v0 * T + 1.5 * a0 * T * T) / T ** 4
    c5 = (6 * d - 3 * v0 * T - 0.5 * a0 * T * T) / T ** 5
    out = np.stack(np.broadcast_arrays(c5, c4, c3, 0.5 * a0, v0, p0))
    assert out.shape[0] == POLY_ORDER
    return out


def shape_pieces(shape: RouteShape, depart_s: float, p0: np.ndarray, v0: np.ndarray,
                 a0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every drone's route of one shape as pieces on shared breaks.

    Args:
        shape: the route shape.
        depart_s: the departure instant, s of show time.
        p0, v0, a0: (N, 3) float64: each drone's show state at the departure (m, m/s, m/s^2).

    Returns:
        (breaks (K+1,) show time s, coeffs (POLY_ORDER, K, N, 3) highest power first, m).
    """
    n = len(shape.waypoints)
    breaks = [depart_s]
    blocks = []
    t = depart_s
    wp = shape.waypoints
    if shape.join_s > 0:
        blocks.append(quintic_join(p0, v0, a0, wp[:, 0], shape.join_s)[:, None])
        t = depart_s + shape.join_s
        breaks.append(t)
    for k, leg in enumerate(shape.legs):
        t_leg = depart_s + leg.t0_s
        if t_leg > t + 1e-9:                                   # hold still until the leg starts
            blocks.append(_hold(wp[:, k]))
            breaks.append(t_leg)
        delta = wp[:, k + 1] - wp[:, k]
        c = np.zeros((POLY_ORDER, leg.coeffs.shape[1], n, 3))
        c[POLY_ORDER - 4:] = leg.coeffs[:, :, None, None] * delta[None, None]
        c[-1] += wp[None, :, k]
        blocks.append(c)
        breaks.extend((t_leg + leg.breaks[1:]).tolist())
        t = t_leg + leg.duration_s
    if not blocks:                                             # no join and no legs: stay where it is
        blocks.append(_hold(wp[:, 0]))
        breaks.append(depart_s + 1.0)
    return np.asarray(breaks), np.concatenate(blocks, axis=1)


def _hold(p: np.ndarray) -> np.ndarray:
    c = np.zeros((POLY_ORDER, 1) + p.shape)
    c[-1, 0] = p
    return c


def route_trajectory(show, kind: str, drone_index: int, abort_s: float) -> tuple[PlanWindow, Trajectory]:
    """The route drone `drone_index` flies after aborting at show time `abort_s`.

    Args:
        show: the compiled show (`model.Show`) with its plan.
        kind: `return` or `landing`.
        drone_index: drone number minus one.
        abort_s: show time of the abort, s.

    Returns:
        (the window, the route from its departure as a trajectory in show time). Before the
        departure the drone keeps flying its show trajectory.
    """
    plan = show.contingency
    w = plan.windows(kind)[plan.window_index(kind, abort_s)]
    shape = plan.shapes[w.shape]
    tr = show.trajectories[drone_index]
    state = [tr.evaluate(w.depart_s, k)[None] for k in range(3)]
    one = dataclasses.replace(shape, waypoints=shape.waypoints[drone_index:drone_index + 1])
    breaks, coeffs = shape_pieces(one, w.depart_s, *state)
    return w, Trajectory(breaks, np.ascontiguousarray(coeffs[:, :, 0, :]))


def land_leg_start_s(shape: RouteShape) -> float:
    """When the shape's descent to the ground starts, s after the departure (inf: none).

    Args:
        shape: the route shape.
    """
    return shape.legs[shape.land_leg].t0_s if shape.land_leg >= 0 else float("inf")
