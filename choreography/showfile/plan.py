"""The contingency plan of a compiled show: every drone's way home and way down, for every abort instant.

For each kind of route, *return* (home to the drone's own pad) and *landing*
(to the ground as soon as it safely can), abort instants from the start of
the show to the start of the landing are cut into *windows*. A *departure*
is a route shape flown from one instant of the show. For each drone, a
window picks one departure at or after the window's end: a drone that aborts
(a precaution, or an operator command) at an instant of the window keeps
flying the show until its pick's ``depart_s`` (the show's own path: proven,
and the glide below joins it exactly whatever the instant), then flies the
stored route. Most drones of a window pick the window's own departure; one
whose route from there could not be proven waits for a later one. An abort
before the first window opens flies the show to its pick; one after the last
closes (the landing itself) flies the show's landing.

A route *shape* is every drone's route of one kind from one departure
configuration; windows whose fleet is at rest in the same place share one.
A shape is, for each drone, a *glide*, a *brake* and then legs:

- the glide, ``[depart_s, depart_s + glide_s]``: the drone keeps flying its
  show trajectory p_show(t) and steps out of the formation on top of it:
  p(t) = p_show(t) + o H3(u), u = (t - depart_s) / glide_s, with the drone's
  step-out ``offsets[i]`` = o and H3 = 10u^3 - 15u^4 + 6u^5 (which starts and
  ends with zero slope and curvature). Position, velocity and acceleration are
  those of the show where it begins (the C2 join); every drone of the fleet
  stepping out by the same vector keeps the formation's proven spacing, and a
  drone stepping out of its plane only moves away from its neighbours.
  ``glide_s`` 0 means none;
- the brake, ``[depart_s + glide_s, depart_s + glide_s + join_s]``: the
  quintic from the drone's state at the glide's end (position p0, velocity
  v0, acceleration a0: its show state plus the offset) to rest at
  ``waypoints[i, 0]``. In the quintic Hermite basis of u = (t - t_b) / T,
  T = join_s: p(u) = p0 H0(u) + v0 T H1(u) + a0 T^2 H2(u) + w0 H3(u), with
  H0 = 1 - 10u^3 + 15u^4 - 6u^5, H1 = u - 6u^3 + 8u^4 - 3u^5,
  H2 = (u^2 - 3u^3 + 3u^4 - u^5) / 2. ``join_s`` 0 means none (the drone is at
  rest on its first waypoint: a held formation);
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
import math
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
    glide_s: float
    """Duration of the glide, s (0: none)."""
    offsets: np.ndarray
    """(N, 3) float64, m: each drone's step-out during the glide."""
    join_s: float
    """Duration of the brake after it, s (0: none)."""
    legs: tuple[RouteLeg, ...]
    """The legs in time order; they do not overlap."""
    waypoints: np.ndarray
    """(N, L+1, 3) float64, m, show frame: per drone the brake's end (where it comes to rest), then each
    leg's end."""
    land_leg: int
    """Index of the leg that descends to the ground (the route's last), or -1 when there is none."""

    @property
    def duration_s(self) -> float:
        """From the departure to the end of the last leg, s."""
        return self.legs[-1].t0_s + self.legs[-1].duration_s if self.legs else self.glide_s + self.join_s


@dataclass(frozen=True)
class RouteDeparture:
    """A route shape flown from one instant of the show."""

    kind: str
    """`return` or `landing`."""
    depart_s: float
    """Show time the routes leave the show, s."""
    shape: int
    """Index into `ContingencyPlan.shapes`."""


@dataclass(frozen=True, eq=False)
class PlanWindow:
    """Abort instants that share their picks of departures."""

    abort_from_s: float
    """Show time the window opens, s (exclusive, except for the first window)."""
    abort_to_s: float
    """Show time the window closes, s (inclusive)."""
    picks: np.ndarray
    """(N,) int: per drone, the index into `ContingencyPlan.departures` it flies (at or after abort_to_s)."""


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
    """Window index (from 0) in the scenario's kind's table (shown from 1)."""
    where: str
    """Which part of drone_a's route: `join`, a leg name, or `show`."""

    def summary(self, required_m: float) -> str:
        """One line for the closest approach, as `compile`, `inspect` and `validate` all print it.

        Args:
            required_m: the clearance required, m.
        """
        if not math.isfinite(self.distance_m):
            return f"no pair ever within reach, required {required_m:g} m"
        return (f"closest {self.distance_m:.2f} m (drone {self.drone_a} on its route ({self.where}), drone "
                f"{self.drone_b}, t={self.t_s:.2f} s, window {self.window + 1}), required {required_m:g} m")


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
    """The drone that comes closest to the column, from 1 (0: the fleet moved too fast around those
    instants for the check to try: a transition)."""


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
    departures: tuple[RouteDeparture, ...]
    """Every departure any window picks, both kinds."""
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
        return max(max(self.departures[k].depart_s for k in set(w.picks.tolist())) - w.abort_from_s
                   for w in self.windows(kind))

    def pick(self, kind: str, drone_index: int, abort_s: float) -> tuple[int, RouteDeparture]:
        """The departure a drone flies after aborting at `abort_s`: (window index, departure).

        Args:
            kind: `return` or `landing`.
            drone_index: drone number minus one.
            abort_s: show time of the abort, s.
        """
        k = self.window_index(kind, abort_s)
        return k, self.departures[int(self.windows(kind)[k].picks[drone_index])]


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


def shape_pieces(shape: RouteShape, depart_s: float, show_breaks: np.ndarray,
                 show_coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every drone's route of one shape as pieces on shared breaks.

    Args:
        shape: the route shape.
        depart_s: the departure instant, s of show time.
        show_breaks: (P+1,) breaks of the drones' show trajectories (shared), s.
        show_coeffs: (POLY_ORDER, P, N, 3) their coefficients, highest power first, m.

    Returns:
        (breaks (K+1,) show time s, coeffs (POLY_ORDER, K, N, 3) highest power first, m).
    """
    n = len(shape.waypoints)
    d = depart_s
    g = shape.glide_s
    breaks = [d]
    blocks = []
    if g > 0:
        b, c = cut_pieces(show_breaks, show_coeffs, d, d + g)
        for k in range(len(b) - 1):                           # the step-out on top of the show
            c[:, k] += _ramp(shape.offsets, g, b[k] - d)
        blocks.append(c)
        breaks.extend(b[1:].tolist())
    t = d + g
    wp = shape.waypoints
    if shape.join_s > 0:
        p0, v0, a0 = (eval_pieces(show_breaks, show_coeffs, t, der) for der in range(3))
        blocks.append(quintic_join(p0 + shape.offsets, v0, a0, wp[:, 0], shape.join_s)[:, None])
        t += shape.join_s
        breaks.append(t)
    for k, leg in enumerate(shape.legs):
        t_leg = d + leg.t0_s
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
    if not blocks:                                             # nothing to fly: stay where it is
        blocks.append(_hold(wp[:, 0]))
        breaks.append(d + 1.0)
    return np.asarray(breaks), np.concatenate(blocks, axis=1)


def _ramp(offsets: np.ndarray, duration: float, shift: float) -> np.ndarray:
    """o H3((tau + shift) / T) as coefficients in tau, highest first: (POLY_ORDER, N, 3)."""
    from math import comb

    # H3(u) = 10u^3 - 15u^4 + 6u^5 with u = (tau + shift) / T: expand the powers of (tau + shift).
    asc = np.zeros(POLY_ORDER)
    for power, coef in ((3, 10.0), (4, -15.0), (5, 6.0)):
        for j in range(power + 1):
            asc[j] += coef * comb(power, j) * shift ** (power - j) / duration ** power
    return asc[::-1][:, None, None] * offsets[None]


def cut_pieces(breaks: np.ndarray, coeffs: np.ndarray, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """The pieces covering [t0, t1], the first re-expanded to start at t0 (exact).

    Args:
        breaks: (P+1,) s.
        coeffs: (POLY_ORDER, P, ...) highest power first.
        t0, t1: the span, s (inside [breaks[0], breaks[-1]], or held at an end outside).

    Returns:
        (breaks (K+1,) from t0 to t1, coeffs (POLY_ORDER, K, ...)).
    """
    inner = breaks[(breaks > t0 + 1e-12) & (breaks < t1 - 1e-12)]
    b = np.concatenate([[t0], inner, [t1]])
    starts = b[:-1]
    mid = 0.5 * (starts + b[1:])
    p = np.clip(np.searchsorted(breaks, mid, side="right") - 1, 0, len(breaks) - 2)
    shift = np.clip(starts, breaks[p], breaks[p + 1]) - breaks[p]                # (K,)
    # The Taylor shift of every piece at once: new_j = sum_m asc_m C(m, j) shift^(m - j), summed over m in
    # the same order as one piece at a time (so the result is the same to the last bit).
    asc = coeffs[::-1][:, p]                                                      # (C, K, ...)
    n_c = asc.shape[0]
    lead = (slice(None),) + (None,) * (asc.ndim - 2)
    new = np.zeros_like(asc)
    for m in range(n_c):
        for j in range(m + 1):
            new[j] += asc[m] * math.comb(m, j) * (shift ** (m - j))[lead]
    out = new[::-1]
    outside = (starts < breaks[0]) | (starts > breaks[-1])
    for k in np.nonzero(outside)[0]:                            # outside: the end value, held
        out[:, k] = 0.0
        out[-1, k] = eval_pieces(breaks, coeffs, float(starts[k]), 0)
    return b, np.ascontiguousarray(out)


def eval_pieces(breaks: np.ndarray, coeffs: np.ndarray, t: float, derivative: int = 0) -> np.ndarray:
    """Value (or a derivative) at time t of pieces sharing breaks (held outside them, derivatives 0).

    Args:
        breaks: (P+1,) s.
        coeffs: (POLY_ORDER, P, ...) highest power first.
        t: time, s.
        derivative: 0 position, 1 velocity, 2 acceleration.

    Returns:
        (...) the value.
    """
    from math import factorial

    outside = t < breaks[0] or t > breaks[-1]
    tt = min(max(t, breaks[0]), breaks[-1])
    p = min(max(int(np.searchsorted(breaks, tt, side="right")) - 1, 0), len(breaks) - 2)
    c = coeffs[:, p]
    if outside and derivative:
        return np.zeros(c.shape[1:])
    tau = tt - breaks[p]
    n_c = c.shape[0]
    val = np.zeros(c.shape[1:])
    for m in range(n_c - derivative):
        power = n_c - 1 - m
        val = val * tau + c[m] * (factorial(power) / factorial(power - derivative))
    return val


def _hold(p: np.ndarray) -> np.ndarray:
    c = np.zeros((POLY_ORDER, 1) + p.shape)
    c[-1, 0] = p
    return c


def route_trajectory(show, kind: str, drone_index: int, abort_s: float) -> tuple[RouteDeparture, Trajectory]:
    """The route drone `drone_index` flies after aborting at show time `abort_s`.

    Args:
        show: the compiled show (`model.Show`) with its plan.
        kind: `return` or `landing`.
        drone_index: drone number minus one.
        abort_s: show time of the abort, s.

    Returns:
        (its departure, the route from there as a trajectory in show time). Before the departure the
        drone keeps flying its show trajectory.
    """
    _, dep = show.contingency.pick(kind, drone_index, abort_s)
    return dep, departure_trajectory(show, dep, drone_index)


def departure_trajectory(show, dep: RouteDeparture, drone_index: int) -> Trajectory:
    """One drone's route of one departure as a trajectory in show time (from the departure).

    Args:
        show: the compiled show (`model.Show`) with its plan.
        dep: the departure.
        drone_index: drone number minus one.
    """
    shape = show.contingency.shapes[dep.shape]
    tr = show.trajectories[drone_index]
    one = dataclasses.replace(shape, waypoints=shape.waypoints[drone_index:drone_index + 1],
                              offsets=shape.offsets[drone_index:drone_index + 1])
    breaks, coeffs = shape_pieces(one, dep.depart_s, tr.breaks, tr.coeffs[:, :, None, :])
    return Trajectory(breaks, np.ascontiguousarray(coeffs[:, :, 0, :]))


def land_leg_start_s(shape: RouteShape) -> float:
    """When the shape's descent to the ground starts, s after the departure (inf: none).

    Args:
        shape: the route shape.
    """
    return shape.legs[shape.land_leg].t0_s if shape.land_leg >= 0 else float("inf")
