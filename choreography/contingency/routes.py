"""Route shapes: every drone's way home (or down) from one departure configuration.

A shape starts with a *join* (the quintic of `showfile.plan` from each
drone's show state to rest), which brakes a moving drone and steps it out of
the formation at the same time, then synchronised straight legs:

- return home: to the drone's own altitude layer (vertical), over its pad
  (horizontal, at the layer), down onto the pad (vertical);
- safety landing: straight down to its *ground slot*, the point below where
  the join left it.

The step-out direction comes from the formation at the departure: a
formation drawn in a plane steps out along the plane's normal, towards the
pads' side, by `step_out` (every drone by the same vector, so the fleet moves
rigidly and keeps the formation's proven spacing); a flat (horizontal)
formation needs none (the vertical move to the layer leaves its plane at
once); any other formation steps out radially, away from its vertical axis.

Layers are altitudes `layer_step` apart. Each drone takes the layer nearest
its own altitude that (1) its vertical line reaches without passing within
`clear` of another drone of the formation, (2) is above the layers of the
drones below it in its column (drones within `clear` horizontally), so
vertical moves never cross, and (3) differs from the layer of every drone
whose horizontal leg would come within `clear` of its own (graph colouring,
lowest drones first). Ground slots are at least `ground_gap` apart, so a
whole fleet landing at once descends in separate columns; a drone whose
column below is not clear of the formation steps out further.

Design clearances are larger than the proven one (`RouteOptions`): a less
accurate autopilot has room.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..separation import check_lines
from ..showfile.plan import RouteLeg, RouteShape, quintic_join
from ..source import VehicleLimits
from ..trajectories import plan_progress

_U = np.linspace(0.0, 1.0, 41)


@dataclass(frozen=True)
class RouteOptions:
    """Geometry of the routes; distances in m."""

    separation_m: float
    """Clearance the proof requires (`safety.contingency_separation`)."""
    min_altitude_m: float
    """Lowest layer is at least this plus `separation_m`."""
    zone_m: tuple[float, float, float]
    """The performance zone (x, y, z) every route stays in."""
    limits: VehicleLimits
    step_out_factor: float = 2.0
    """Step-out distance in separations."""
    clear_factor: float = 1.5
    """Design clearance (vertical lines, columns, layer conflicts) in separations."""
    layer_factor: float = 1.5
    """Layer spacing in separations (1.05 when the layers do not fit otherwise)."""
    ground_factor: float = 1.25
    """Ground-slot spacing in separations."""

    @property
    def step_out_m(self) -> float:
        """Step-out distance, m."""
        return self.step_out_factor * self.separation_m

    @property
    def clear_m(self) -> float:
        """Design clearance, m."""
        return self.clear_factor * self.separation_m


class ShapeError(Exception):
    """No route shape of this kind could be built from the configuration (the planner tries another)."""

    def __init__(self, message: str, drone: int):
        super().__init__(message)
        self.drone = drone
        """Drone index (from 0) that could not be placed."""


@dataclass(frozen=True)
class Departure:
    """The fleet's show state at a departure instant."""

    t_s: float
    p: np.ndarray
    """(N, 3) positions, m."""
    v: np.ndarray
    """(N, 3) velocities, m/s."""
    a: np.ndarray
    """(N, 3) accelerations, m/s^2."""

    @property
    def at_rest(self) -> bool:
        """Every drone still (a hold)."""
        return bool(np.abs(self.v).max(initial=0.0) < 1e-9 and np.abs(self.a).max(initial=0.0) < 1e-9)


def step_out_directions(x: np.ndarray, pads: np.ndarray) -> tuple[np.ndarray, str]:
    """Per drone, the unit direction it steps out of the formation in (zero: no step-out needed).

    Args:
        x: (N, 3) the formation, m.
        pads: (N, 3) the pads, m.

    Returns:
        ((N, 3) unit vectors or zeros, the formation kind: `single`, `flat`, `plane` or `volume`).
    """
    n = len(x)
    if n < 2:
        return np.zeros((n, 3)), "single"
    c = x.mean(axis=0)
    _, s, vt = np.linalg.svd(x - c, full_matrices=False)
    towards = pads.mean(axis=0) - c
    if len(s) < 3 or s[2] < 0.08 * max(s[1], 1e-9) or s[1] < 0.08 * max(s[0], 1e-9):
        if len(s) >= 2 and s[1] < 0.08 * max(s[0], 1e-9):
            # A line: step out across it, horizontally, towards the pads.
            d = vt[0]
            normal = np.cross(d, [0.0, 0.0, 1.0])
            if np.linalg.norm(normal) < 1e-6:                    # a vertical line
                normal = np.array([towards[0], towards[1], 0.0])
        else:
            normal = vt[2]
        if abs(normal[2]) > 0.8 * np.linalg.norm(normal):
            return np.zeros((n, 3)), "flat"
        normal = normal / np.linalg.norm(normal)
        side = float(normal @ towards)
        if abs(side) < 1.0:                                    # pads in the plane: the far side from the audience
            side = normal[1] if abs(normal[1]) > 1e-6 else 1.0
        return np.tile(normal * math.copysign(1.0, side), (n, 1)), "plane"
    radial = x - c
    radial[:, 2] = 0.0
    r = np.linalg.norm(radial, axis=1)
    toward_pad = pads - x
    toward_pad[:, 2] = 0.0
    tp = np.linalg.norm(toward_pad, axis=1)
    out = np.where((r > 1e-6)[:, None], radial / np.maximum(r, 1e-9)[:, None], 0.0)
    inner = r < 0.5
    out[inner] = np.where((tp[inner] > 1e-6)[:, None], toward_pad[inner] / np.maximum(tp[inner], 1e-9)[:, None],
                          np.array([0.0, 1.0, 0.0]))
    return out, "volume"


def brake_duration(dep: Departure, limits: VehicleLimits) -> float:
    """How long the fleet's brake takes: 1.5 |v| / (0.9 A) for the fastest drone, at least 1 s, in quarters.

    The quintic stop from speed v over T peaks at 1.5 v / T of deceleration.

    Args:
        dep: the departure state.
        limits: vehicle limits.
    """
    if dep.at_rest:
        return 0.0
    v = float(np.linalg.norm(dep.v, axis=1).max(initial=0.0))
    t = max(1.0, 1.5 * v / (0.9 * limits.max_accel))
    return math.ceil(t / 0.25) * 0.25


def join_duration(dep: Departure, w0: np.ndarray, limits: VehicleLimits, *, margin: float = 0.97,
                  step_s: float = 0.25, shortest_s: float = 0.0, longest_s: float = 60.0) -> float:
    """Shortest join (a multiple of `step_s`) from the departure state to rest at w0 within the limits.

    Args:
        dep: the departure state.
        w0: (N, 3) the join's end points, m.
        limits: vehicle limits.
        margin: fraction of each limit the join may use (or the show's own value at the start, if higher).
        step_s: duration resolution, s.
        shortest_s: not shorter than this (the brake), s.
        longest_s: give up beyond this, s.

    Returns:
        The duration, s (0 when no drone moves).

    Raises:
        ShapeError: no duration up to `longest_s` keeps the limits.
    """
    if dep.at_rest and not np.any(np.abs(w0 - dep.p) > 1e-12):
        return 0.0
    lo = max(step_s, math.ceil(shortest_s / step_s - 1e-9) * step_s)
    # Whole seconds first, then back down in steps: the limits ease as the join lengthens.
    t = lo
    coarse = 4 * step_s
    while t <= longest_s + 1e-9 and not _join_within_limits(dep, w0, t, limits, margin):
        t += coarse
    if t > longest_s + 1e-9:
        raise ShapeError(f"no join within the vehicle limits in {longest_s:g} s", -1)
    while t - step_s >= lo - 1e-9 and _join_within_limits(dep, w0, t - step_s, limits, margin):
        t -= step_s
    return t


def stop_points(dep: Departure, duration_s: float) -> np.ndarray:
    """Where each drone comes to rest braking over `duration_s`: p + v T / 2 + a T^2 / 12 (m).

    With this end point the join's acceleration is linear in u (a smooth brake) when there is no step-out.

    Args:
        dep: the departure state.
        duration_s: the brake's duration, s.
    """
    return dep.p + dep.v * duration_s / 2 + dep.a * duration_s ** 2 / 12


def _join_within_limits(dep: Departure, w0: np.ndarray, duration_s: float, limits: VehicleLimits,
                        margin: float) -> bool:
    c = quintic_join(dep.p, dep.v, dep.a, w0, duration_s)           # (6, N, 3) highest first
    t = _U * duration_s
    powers = np.arange(5, -1, -1)
    v = sum(c[m] * (powers[m] * t[:, None, None] ** max(powers[m] - 1, 0)) for m in range(5))
    a = sum(c[m] * (powers[m] * (powers[m] - 1) * t[:, None, None] ** max(powers[m] - 2, 0)) for m in range(4))
    j = sum(c[m] * (powers[m] * (powers[m] - 1) * (powers[m] - 2) * t[:, None, None] ** max(powers[m] - 3, 0))
            for m in range(3))
    # The join starts in the show's state, which may sit at a limit: the bound is the larger of the
    # margin and the start value (never above the limit itself).
    def within(values: np.ndarray, limit: float) -> bool:
        start = values[0]
        bound = np.minimum(np.maximum(margin * limit, start + 1e-9), limit * (1 + 1e-9))
        return bool((values <= bound[None]).all())

    return (within(np.hypot(v[..., 0], v[..., 1]), limits.max_speed_xy)
            and within(v[..., 2], limits.max_speed_up)
            and within(-v[..., 2], limits.max_speed_down)
            and within(np.linalg.norm(a, axis=-1), limits.max_accel)
            and within(np.linalg.norm(j, axis=-1), limits.max_jerk))


def _legs(starts: list[np.ndarray], names: list[str], t0: float, limits: VehicleLimits
          ) -> tuple[list[RouteLeg], list[np.ndarray]]:
    """Synchronised legs through the waypoint lists (each (N, 3)); legs nobody moves on are dropped."""
    legs, points = [], [starts[0]]
    t = t0
    for k in range(1, len(starts)):
        delta = starts[k] - points[-1]
        if not np.any(np.abs(delta) > 1e-9):
            continue
        prog = plan_progress(delta, limits, what=names[k - 1])
        legs.append(RouteLeg(names[k - 1], t, prog.breaks.copy(), prog.coeffs.copy()))
        points.append(starts[k])
        t += prog.duration_s
    return legs, points


def _fits_zone(p: np.ndarray, zone: tuple[float, float, float], slack: float) -> np.ndarray:
    half = np.asarray(zone[:2]) / 2 - slack
    return (np.abs(p[:, 0]) <= half[0]) & (np.abs(p[:, 1]) <= half[1]) & (p[:, 2] <= zone[2] - slack)


def return_shape(dep: Departure, pads: np.ndarray, opt: RouteOptions, *, extra_step: np.ndarray | None = None,
                 layer_bias: np.ndarray | None = None, layer_step_m: float | None = None) -> RouteShape:
    """Return-home routes for every drone from one departure.

    Args:
        dep: the fleet's show state at the departure.
        pads: (N, 3) pads, m.
        opt: route geometry.
        extra_step: optional (N,) extra step-out per drone, in step-outs (a repair after a failed proof).
        layer_bias: optional (N,) int: layers each drone's choice is pushed up (positive) or down.
        layer_step_m: layer spacing, m (default `opt.layer_factor` separations).

    Returns:
        The shape.

    Raises:
        ShapeError: no layer assignment exists.
    """
    n = len(pads)
    lim = opt.limits

    def offsets_for(x: np.ndarray) -> np.ndarray:
        u, kind = step_out_directions(x, pads)
        dist = np.full(n, opt.step_out_m if kind in ("plane", "volume") else 0.0)
        if kind == "flat" and not dep.at_rest:
            u, dist = _vertical_step(x, opt)                    # leave a moving flat formation's plane
        if extra_step is not None:
            dist = dist + extra_step * opt.step_out_m
            if kind == "flat":                                  # a flat formation steps out towards the pads
                u = _towards_pads(x, pads, u, extra_step > 0)
        return _inside_zone(x, u, dist, opt)

    t_join, x, offsets = _settle_join(dep, offsets_for, lim)
    w0 = x + offsets
    # A drone that stepped out vertically (down out of a moving flat formation) keeps going that way.
    side = np.sign(np.round(offsets[:, 2], 9))
    layer_z = _assign_layers(w0, x, pads, opt, layer_bias, layer_step_m, side)
    up = w0.copy()
    up[:, 2] = layer_z
    over = np.column_stack([pads[:, :2], layer_z])
    legs, points = _legs([w0, up, over, pads.astype(float)], ["to layer", "over the pad", "descent"], t_join, lim)
    land = next((k for k, leg in enumerate(legs) if leg.name == "descent"), -1)
    return RouteShape("return", t_join, tuple(legs), np.stack(points, axis=1), land)


def landing_shape(dep: Departure, pads: np.ndarray, opt: RouteOptions, *,
                  extra_step: np.ndarray | None = None) -> RouteShape:
    """Safety-landing routes for every drone from one departure: step out, straight down to a ground slot.

    Args:
        dep: the fleet's show state at the departure.
        pads: (N, 3) pads (only their side matters: flat formations step out towards them when needed), m.
        opt: route geometry.
        extra_step: optional (N,) extra step-out per drone, in step-outs.

    Returns:
        The shape.

    Raises:
        ShapeError: a drone finds no clear ground slot inside the zone.
    """
    n = len(pads)
    lim = opt.limits

    def offsets_for(x: np.ndarray) -> np.ndarray:
        u, kind = step_out_directions(x, pads)
        if kind == "flat" and not dep.at_rest:
            u, dist = _vertical_step(x, opt)                    # leave a moving flat formation's plane
            return u * dist[:, None] + _ground_slots(x + u * dist[:, None], np.zeros_like(u),
                                                     np.zeros(n), opt)
        u = u.copy()
        u[:, 2] = 0.0
        norm = np.linalg.norm(u, axis=1)
        u = np.where((norm > 1e-6)[:, None], u / np.maximum(norm, 1e-9)[:, None], 0.0)
        u = _towards_pads(x, pads, u, norm <= 1e-6)
        base = np.full(n, opt.step_out_m if kind in ("plane", "volume") else 0.0)
        if extra_step is not None:
            base = base + extra_step * opt.step_out_m
        return _ground_slots(x, u, base, opt)

    t_join, x, offsets = _settle_join(dep, offsets_for, lim)
    w0 = x + offsets
    ground = w0.copy()
    ground[:, 2] = 0.0
    legs, points = _legs([w0, ground], ["descent"], t_join, lim)
    return RouteShape("landing", t_join, tuple(legs), np.stack(points, axis=1), len(legs) - 1 if legs else -1)


def _settle_join(dep: Departure, offsets_for, lim: VehicleLimits) -> tuple[float, np.ndarray, np.ndarray]:
    """Join duration, stop points (after the fleet's brake) and the step-out offsets from them."""
    t_brake = brake_duration(dep, lim)
    x = stop_points(dep, t_brake) if t_brake > 0 else dep.p.copy()
    off = offsets_for(x)
    return join_duration(dep, x + off, lim, shortest_s=t_brake), x, off


def _vertical_step(x: np.ndarray, opt: RouteOptions) -> tuple[np.ndarray, np.ndarray]:
    """Straight down out of a flat formation by a step-out (up where there is no room below)."""
    n = len(x)
    room = x[:, 2].min() - opt.step_out_m >= opt.min_altitude_m + opt.separation_m
    u = np.tile([0.0, 0.0, -1.0 if room else 1.0], (n, 1))
    return u, np.full(n, opt.step_out_m)


def _towards_pads(x: np.ndarray, pads: np.ndarray, u: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Replace u where `which` by the horizontal direction to the fleet's pads (or +y)."""
    out = u.copy()
    d = pads.mean(axis=0) - x
    d[:, 2] = 0.0
    nd = np.linalg.norm(d, axis=1)
    fallback = np.tile([0.0, 1.0, 0.0], (len(x), 1))
    dd = np.where((nd > 1e-6)[:, None], d / np.maximum(nd, 1e-9)[:, None], fallback)
    out[which] = dd[which]
    return out


def _inside_zone(x: np.ndarray, u: np.ndarray, dist: np.ndarray, opt: RouteOptions) -> np.ndarray:
    """Step-out offsets, flipped (or shortened) where they would leave the performance zone."""
    off = u * dist[:, None]
    slack = 0.5 * opt.separation_m
    bad = ~_fits_zone(x + off, opt.zone_m, slack)
    if bad.any():
        off[bad] = -off[bad]
        still = bad & ~_fits_zone(x + off, opt.zone_m, slack)
        for k in np.nonzero(still)[0]:
            for frac in (0.75, 0.5, 0.25, 0.0):
                for sign in (-1.0, 1.0):
                    cand = sign * u[k] * dist[k] * frac
                    if _fits_zone((x[k] + cand)[None], opt.zone_m, slack)[0]:
                        off[k] = cand
                        break
                else:
                    continue
                break
    return off


def _assign_layers(w0: np.ndarray, x: np.ndarray, pads: np.ndarray, opt: RouteOptions,
                   bias: np.ndarray | None, step_m: float | None, side: np.ndarray) -> np.ndarray:
    """Each drone's crossing altitude (module docstring); drones already over their pads keep theirs.

    Layers nearest each drone's altitude first; when that runs out of layers, the lowest free ones
    (which always packs tightest).
    """
    try:
        return _assign_layers_once(w0, x, pads, opt, bias, step_m, side, lowest=False)
    except ShapeError:
        return _assign_layers_once(w0, x, pads, opt, bias, step_m, side, lowest=True)


def _assign_layers_once(w0: np.ndarray, x: np.ndarray, pads: np.ndarray, opt: RouteOptions,
                        bias: np.ndarray | None, step_m: float | None, side: np.ndarray, *,
                        lowest: bool) -> np.ndarray:
    n = len(w0)
    sep = opt.separation_m
    clear = opt.clear_m
    step = step_m if step_m is not None else opt.layer_factor * sep
    z_lo = opt.min_altitude_m + sep
    z_hi = opt.zone_m[2] - 0.5 * sep
    if z_hi < z_lo:
        raise ShapeError(f"no room for altitude layers between {z_lo:.1f} m and {z_hi:.1f} m", 0)
    layers = z_lo + step * np.arange(int((z_hi - z_lo) // step) + 1)
    n_layers = len(layers)
    over = np.hypot(*(w0[:, :2] - pads[:, :2]).T) < 0.05
    out = np.where(over, w0[:, 2], np.nan)
    moving = np.nonzero(~over)[0]
    if not len(moving):
        return out
    feasible = _vertical_intervals(w0, x, clear)
    feasible[side < 0, 1] = np.minimum(feasible[side < 0, 1], w0[side < 0, 2])
    feasible[side > 0, 0] = np.maximum(feasible[side > 0, 0], w0[side > 0, 2])
    # Conflicts of the horizontal legs (synchronised lines, flat): drones that may not share a layer.
    flat0 = w0.copy()
    flat0[:, 2] = 0.0
    flatd = np.column_stack([pads[:, :2] - w0[:, :2], np.zeros(n)])
    flatd[over] = 0.0
    edges = _line_conflicts(flat0, flatd, clear)
    adj: list[set[int]] = [set() for _ in range(n)]
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    # Columns: drones within `clear` horizontally keep their vertical order.
    tree = cKDTree(w0[:, :2])
    below: list[list[int]] = [[] for _ in range(n)]
    for a, b in tree.query_pairs(clear, output_type="ndarray"):
        lo, hi = (a, b) if w0[a, 2] <= w0[b, 2] else (b, a)
        below[hi].append(lo)
    level = np.full(n, -1)
    bias = np.zeros(n, dtype=int) if bias is None else bias
    for v in moving[np.lexsort((moving, w0[moving, 2]))]:
        floor = max((level[u] + 1 for u in below[v] if level[u] >= 0), default=0)
        # An over-pad drone below in the same column holds its altitude: stay above it.
        for u in below[v]:
            if over[u]:
                floor = max(floor, int(np.searchsorted(layers, out[u] + step - 1e-9)))
        lo_z, hi_z = feasible[v]
        used = {level[u] for u in adj[v] if level[u] >= 0}
        blocked = _blocked_by_fixed(v, w0, pads, over, out, layers, clear)
        free = [k for k in range(max(floor, 0), n_layers) if k not in used and k not in blocked]
        if not free:
            raise ShapeError(f"drone {v + 1} finds no free altitude layer (of {n_layers}, {step:.2f} m apart)", v)
        target = w0[v, 2] + bias[v] * step
        # A layer the drone's vertical line reaches clear of the formation first; then the nearest to
        # its altitude (or, packing, the lowest).
        level[v] = min(free, key=lambda k: (not lo_z <= layers[k] <= hi_z,
                                            k if lowest else abs(layers[k] - target), k))
    out[moving] = layers[level[moving]]
    return out


def _blocked_by_fixed(v, w0, pads, over, z_fixed, layers, clear) -> set[int]:
    """Layers in which drone v's horizontal leg would pass within `clear` of a drone holding over its pad."""
    fixed = np.nonzero(over)[0]
    if not len(fixed):
        return set()
    a = w0[v, :2]
    d = pads[v, :2] - a
    p = w0[fixed, :2]
    dd = float(d @ d)
    s = np.clip(((p - a) @ d) / dd, 0.0, 1.0) if dd > 0 else np.zeros(len(fixed))
    h = np.linalg.norm(a + s[:, None] * d - p, axis=1)
    out = set()
    for f, hf in zip(fixed, h):
        if hf < clear:
            dz = math.sqrt(clear * clear - hf * hf)
            out.update(np.nonzero(np.abs(layers - z_fixed[f]) < dz)[0].tolist())
    return out


def _line_conflicts(start: np.ndarray, delta: np.ndarray, clear: float) -> list[tuple[int, int]]:
    """Pairs of synchronised straight legs that come within `clear` of each other."""
    if not np.any(delta):
        return []
    res = check_lines(start, delta, clear, lambda s: s, keep=1)
    return [(v.a, v.b) for v in res.violations]


def _vertical_intervals(w0: np.ndarray, x: np.ndarray, clear: float) -> np.ndarray:
    """(N, 2) the altitudes each drone's vertical line at its step-out point reaches without passing
    within `clear` of another drone of the formation `x`."""
    n = len(w0)
    out = np.column_stack([np.full(n, -np.inf), np.full(n, np.inf)])
    tree = cKDTree(x[:, :2])
    for i, nbrs in enumerate(tree.query_ball_point(w0[:, :2], clear)):
        z = w0[i, 2]
        for j in nbrs:
            if j == i:
                continue
            h = float(np.hypot(*(x[j, :2] - w0[i, :2])))
            half = math.sqrt(max(clear * clear - h * h, 0.0))
            lo, hi = x[j, 2] - half, x[j, 2] + half
            if lo <= z <= hi:
                continue                                       # beside it already (the join's business)
            if hi < z:
                out[i, 0] = max(out[i, 0], hi)
            else:
                out[i, 1] = min(out[i, 1], lo)
    return out


def _ground_slots(x: np.ndarray, u: np.ndarray, base: np.ndarray, opt: RouteOptions) -> np.ndarray:
    """Step-out offset per drone (N, 3): ground slots `ground_gap` apart, columns clear where possible.

    Drones are placed lowest first. Candidates lie along the drone's step-out direction and back (or
    where the drone is, without one), then the eight compass directions, `ground_gap` apart; a
    candidate must be inside the zone and far enough from every slot taken. Among those, one whose
    column down is clear of the formation and whose step does not pass through it wins, the nearest
    first; failing that, the nearest (the proof decides).
    """
    n = len(x)
    sep = opt.separation_m
    gap = opt.ground_factor * sep
    clear = opt.clear_m
    half = np.asarray(opt.zone_m[:2]) / 2 - 0.5 * sep
    compass = np.array([[math.cos(a), math.sin(a)] for a in np.arange(8) * math.pi / 4])
    tree_x = cKDTree(x[:, :2]) if n > 256 else None
    taken = np.zeros((n, 2))
    n_taken = 0
    tree_taken: cKDTree | None = None
    n_tree = 0
    out = np.zeros((n, 3))
    for v in np.lexsort((np.arange(n), x[:, 2])):
        own = bool(np.any(u[v, :2]))
        chosen = None
        fallback = None
        for levels in (np.arange(0, 6), np.arange(6, _SLOT_LEVELS)):   # near candidates first
            if own:
                d_own = np.concatenate([base[v] + levels * gap, base[v] + levels * gap])
                u_own = np.concatenate([np.tile(u[v, :2], (len(levels), 1)),
                                        np.tile(-u[v, :2], (len(levels), 1))])
            elif levels[0] == 0:
                d_own, u_own = np.array([base[v]]), np.zeros((1, 2))
            else:
                d_own, u_own = np.zeros(0), np.zeros((0, 2))
            d_cmp = np.repeat(max(base[v], gap) + levels * gap, 8)
            u_cmp = np.tile(compass, (len(levels), 1))
            dist = np.concatenate([d_own, d_cmp])
            dirs = np.concatenate([u_own, u_cmp])
            cost = dist + np.concatenate([np.zeros(len(d_own)), np.full(len(d_cmp), 0.5 * gap)])
            g = x[v, :2] + dirs * dist[:, None]
            ok = np.all(np.abs(g) <= half, axis=1)
            if n_taken:
                # Slots taken: a tree over most of them, rebuilt now and then, and the latest by hand.
                if n_taken - n_tree > 64:
                    tree_taken, n_tree = cKDTree(taken[:n_taken]), n_taken
                recent = taken[n_tree:n_taken]
                if len(recent):
                    d = np.linalg.norm(g[:, None] - recent[None], axis=-1).min(axis=1)
                    ok &= d >= gap
                if tree_taken is not None:
                    d, _ = tree_taken.query(g, distance_upper_bound=gap)
                    ok &= ~np.isfinite(d)
            if not ok.any():
                continue
            cand = np.nonzero(ok)[0]
            cand = cand[np.argsort(cost[cand], kind="stable")]
            if fallback is None:
                fallback = (g[cand[0]], dirs[cand[0]] * dist[cand[0]])
            good = _column_clear(x, v, g[cand], clear, tree_x) & ~_crosses_many(x, v, g[cand], dist[cand], clear)
            if good.any():
                c = cand[np.argmax(good)]
                chosen = (g[c], dirs[c] * dist[c])
                break
        if chosen is None:
            if fallback is None:
                raise ShapeError(f"drone {v + 1} finds no ground slot inside the zone", int(v))
            chosen = fallback
        out[v, :2] = chosen[1]
        taken[n_taken] = chosen[0]
        n_taken += 1
    return out


_SLOT_LEVELS = 60
"""Ground-slot candidates per direction (each a ground gap further out)."""


def _column_clear(x: np.ndarray, v: int, g: np.ndarray, clear: float, tree: cKDTree | None) -> np.ndarray:
    """(M,) whether the column down from drone v's height at each ground point g (M, 2) is clear of the others."""
    if tree is None:
        h = np.linalg.norm(x[None, :, :2] - g[:, None], axis=-1)           # (M, N)
        hit = (h < clear) & (x[None, :, 2] < x[v, 2] + clear)
        hit[:, v] = False
        return ~hit.any(axis=1)
    out = np.ones(len(g), dtype=bool)
    for m, nb in enumerate(tree.query_ball_point(g, clear)):
        out[m] = not any(j != v and x[j, 2] < x[v, 2] + clear for j in nb)
    return out


def _crosses_many(x: np.ndarray, v: int, g: np.ndarray, dist: np.ndarray, clear: float) -> np.ndarray:
    """(M,) whether drone v's horizontal step to each ground point comes within `clear` of another drone
    (closer than that drone is to the start: neighbours beside it are the join's business)."""
    a = x[v]
    d = np.column_stack([g - a[:2], np.zeros(len(g))])                      # (M, 3)
    dd = np.einsum("mx,mx->m", d, d)
    rel = x - a                                                             # (N, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.clip((d @ rel.T) / dd[:, None], 0.0, 1.0)                     # (M, N)
    s = np.where(dd[:, None] > 0, s, 0.0)
    gap = np.linalg.norm(rel[None] - s[..., None] * d[:, None], axis=-1)
    start = np.linalg.norm(rel, axis=1)
    gap[:, v] = np.inf
    start[v] = np.inf
    return ((gap < clear) & (gap < start[None] - 1e-9)).any(axis=1) & (dist > 0)
