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
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from ..separation import check_lines
from ..showfile.plan import RouteLeg, RouteShape, quintic_join
from ..source import VehicleLimits
from ..trajectories import plan_progress

_U = np.linspace(0.0, 1.0, 41)
_BAND_HORIZON_S = 15.0
"""How far ahead the step-out looks at where the show goes, s."""
_BAND_MAX_FACTOR = 5.0
"""A step-out goes at most this many default step-outs far, however wide the show's band."""
_GLIDE_MAX_S = 8.0
"""Longest glide: riding the show longer than this is no longer leaving it, s."""
BACKUP_GPS_ERROR_M = 3.0
"""Horizontal error bound of the backup GPS a return home allows for, m: `onboard.sensors`'s
`backup_error_bound_m` of the default sensors (twice `SensorParams.backup_pos_noise`; a test keeps the two
equal). The compiler does not import the emulator, so the figure is repeated here."""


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
    gps_error_m: float = 0.0
    """Navigation error a return home must allow for, m: a return flown after the RTK fix is lost
    navigates on the backup GPS, up to this far off (`BACKUP_GPS_ERROR_M`); 0: none."""

    @property
    def rtk_step_m(self) -> float:
        """Step-out a return home needs to survive RTK loss, m: clear of the formation by the separation
        even when off by `gps_error_m` (0 when no error is allowed for)."""
        return self.separation_m + self.gps_error_m if self.gps_error_m > 0 else 0.0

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


class StepOutError(ShapeError):
    """A return home cannot step out far enough to survive RTK loss (the zone leaves no room)."""

    def __init__(self, drone: int, got_m: float, need_m: float):
        super().__init__(f"drone {drone + 1} can step out only {got_m:.2f} m of the {need_m:.2f} m a return "
                         "on the backup GPS needs", drone)
        self.got_m = got_m
        """How far it can step out, m."""
        self.need_m = need_m
        """How far it must, m (`RouteOptions.rtk_step_m`)."""


@dataclass(frozen=True, eq=False)
class Departure:
    """The fleet's show state at a departure instant, and its show paths from there."""

    t_s: float
    p: np.ndarray
    """(N, 3) positions, m."""
    v: np.ndarray
    """(N, 3) velocities, m/s."""
    a: np.ndarray
    """(N, 3) accelerations, m/s^2."""
    show: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
    """Show time (s) -> every drone's (p, v, a, jerk) on its show path, each (N, 3)."""
    shows: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] | None = None
    """Show times (T,) -> the same at each, each (T, N, 3) (vectorised; default: `show` in a loop)."""
    _glide_memo: dict = field(default_factory=dict, repr=False, compare=False)
    """Glide duration -> the show's own values over it (`_glide_show`): the join's searches try the same
    durations again and again with other offsets."""

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every drone's (p, v, a, jerk) at several show times, each (T, N, 3).

        Args:
            times: (T,) s.
        """
        if self.shows is not None:
            return self.shows(times)
        states = [self.show(float(t)) for t in times]
        return tuple(np.stack([st[k] for st in states]) for k in range(4))

    @property
    def at_rest(self) -> bool:
        """Every drone still (a hold)."""
        return bool(np.abs(self.v).max(initial=0.0) < 1e-9 and np.abs(self.a).max(initial=0.0) < 1e-9)


@dataclass(frozen=True)
class Join:
    """How the fleet leaves the show: a glide (stepping out on top of the show), then a brake to rest."""

    glide_s: float
    offsets: np.ndarray
    """(N, 3) step-out per drone, m."""
    join_s: float
    """Duration of the brake, s."""
    rest: np.ndarray
    """(N, 3) where each drone comes to rest, m."""
    base: np.ndarray
    """(N, 3) where it would come to rest without the step-out, m (`rest` - `offsets`)."""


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


def brake_duration(v: np.ndarray, limits: VehicleLimits) -> float:
    """How long the fleet's brake from velocities v takes: 1.5 |v| / (0.9 A) for the fastest drone, at least
    1 s, in quarter seconds (the quintic stop from speed v over T peaks at 1.5 v / T of deceleration); 0 at rest.

    Args:
        v: (N, 3) velocities, m/s.
        limits: vehicle limits.
    """
    speed = float(np.linalg.norm(v, axis=1).max(initial=0.0))
    if speed < 1e-9:
        return 0.0
    return math.ceil(max(1.0, 1.5 * speed / (0.9 * limits.max_accel)) / 0.25) * 0.25


def stop_points(p: np.ndarray, v: np.ndarray, a: np.ndarray, duration_s: float) -> np.ndarray:
    """Where each drone comes to rest braking over `duration_s`: p + v T / 2 + a T^2 / 12 (m).

    With this end point the brake's acceleration is linear in u (a smooth stop).

    Args:
        p, v, a: (N, 3) state, m, m/s, m/s^2.
        duration_s: the brake's duration, s.
    """
    return p + v * duration_s / 2 + a * duration_s ** 2 / 12


def _search(ok_many: Callable[[np.ndarray], np.ndarray], lo: float, step_s: float = 0.25,
            longest_s: float = 60.0) -> float:
    """The shortest multiple of step_s >= lo for which the duration is good (whole seconds up, then back in steps).

    `ok_many` answers for several durations at once ((M,) -> (M,) bool): the upward candidates are tried
    in growing batches, then the (at most three) steps back together.
    """
    t = max(step_s, math.ceil(lo / step_s - 1e-9) * step_s)
    first = t
    up = [t]
    while up[-1] + 4 * step_s <= longest_s + 1e-9:
        up.append(up[-1] + 4 * step_s)
    up = [x for x in up if x <= longest_s + 1e-9]
    found, k0, size = None, 0, 8                                # in growing batches: most succeed early
    while k0 < len(up) and found is None:
        batch = up[k0:k0 + size]
        hit = np.nonzero(ok_many(np.asarray(batch)))[0]
        if len(hit):
            found = batch[int(hit[0])]
        k0, size = k0 + size, 2 * size
    if found is None:
        raise ShapeError(f"no join within the vehicle limits in {longest_s:g} s", -1)
    t = found
    back = []
    while t - (len(back) + 1) * step_s >= first - 1e-9 and len(back) < 3:
        back.append(t - (len(back) + 1) * step_s)
    if back:
        for good, x in zip(ok_many(np.asarray(back)), back):
            if not good:
                break
            t = x
    return t


def _within(values: np.ndarray, own: np.ndarray, limit: float, margin: float) -> np.ndarray:
    """(M,) whether values (M, S, N) keep the limit, where the show's own values `own` (M, S, N) may use it all."""
    bound = np.minimum(np.maximum(margin * limit, own + 1e-9), limit * (1 + 1e-9))
    return (values <= bound).all(axis=(1, 2))


def _glide_ok(dep: Departure, offsets: np.ndarray, duration_s: float, limits: VehicleLimits, margin: float) -> bool:
    """Whether the show plus the step-out ramp over `duration_s` keeps the limits."""
    return bool(_glides_ok(dep, offsets, np.array([duration_s]), limits, margin)[0])


def _glides_ok(dep: Departure, offsets: np.ndarray, durations_s: np.ndarray, limits: VehicleLimits,
               margin: float) -> np.ndarray:
    """`_glide_ok` for several durations at once: (M,) -> (M,) bool (one evaluation of the show)."""
    v_s, a_s, j_s, h1, h2, h3, bound = _glide_show(dep, np.asarray(durations_s, dtype=float), limits, margin)
    v = v_s + h1[..., None, None] * offsets                               # (M, S, N, 3)
    a = a_s + h2[..., None, None] * offsets
    j = j_s + h3[..., None, None] * offsets
    return ((np.hypot(v[..., 0], v[..., 1]) <= bound[0]).all(axis=(1, 2))
            & (v[..., 2] <= bound[1]).all(axis=(1, 2))
            & (-v[..., 2] <= bound[2]).all(axis=(1, 2))
            & (np.linalg.norm(a, axis=-1) <= bound[3]).all(axis=(1, 2))
            & (np.linalg.norm(j, axis=-1) <= bound[4]).all(axis=(1, 2)))


_GLIDE_MEMO = 48
"""Most glide durations a departure keeps the show's values of (each (S, N, 3) x 3 and (5, S, N))..."""
_GLIDE_MEMO_BYTES = 64e6
"""... and at most about this many bytes of them (but always 16 durations: a search asks for 11 at once)."""


def _glide_show(dep: Departure, durations_s: np.ndarray, limits: VehicleLimits,
                margin: float) -> tuple[np.ndarray, ...]:
    """What `_glides_ok` needs of the show for each glide duration T, each stacked over the durations:
    the show's velocity, acceleration and jerk at the glide's samples `dep.t_s + _U T` ((M, S, N, 3) each),
    the ramp's first three derivatives there ((M, S) each) and the bound each value may reach (`_within`
    of the show's own xy speed, climb, sink, |a| and |j|: (5, M, S, N)).

    Each duration's values are computed once per departure (the show is evaluated at each time on its own,
    so they are the same to the last bit as evaluated together with other durations).
    """
    memo = dep._glide_memo
    lim = (limits.max_speed_xy, limits.max_speed_up, limits.max_speed_down, limits.max_accel, limits.max_jerk)
    keys = [(float(T), float(margin), lim) for T in durations_s]
    missing = sorted({k for k in keys if k not in memo})
    most = max(16, min(_GLIDE_MEMO, int(_GLIDE_MEMO_BYTES // (len(_U) * len(dep.p) * 14 * 8 + 1))))
    if missing and len(memo) + len(missing) > most:
        memo.clear()
        missing = sorted(set(keys))
    if missing:
        m, n_s = len(missing), len(_U)
        T = np.array([k[0] for k in missing])[:, None]                    # (m, 1)
        u = _U
        h1 = (30 * u ** 2 - 60 * u ** 3 + 30 * u ** 4) / T                   # (m, S)
        h2 = (60 * u - 180 * u ** 2 + 120 * u ** 3) / T ** 2
        h3 = (60 - 360 * u + 360 * u ** 2) / T ** 3
        times = (dep.t_s + u * T).ravel()
        _p, v_s, a_s, j_s = (x.reshape(m, n_s, *x.shape[1:]) for x in dep.at(times))   # (m, S, N, 3)
        own = (np.hypot(v_s[..., 0], v_s[..., 1]), v_s[..., 2], -v_s[..., 2], np.linalg.norm(a_s, axis=-1),
               np.linalg.norm(j_s, axis=-1))
        bound = np.stack([np.minimum(np.maximum(margin * limit, o + 1e-9), limit * (1 + 1e-9))
                          for o, limit in zip(own, lim)])                # (5, m, S, N) as `_within` has it
        for k, key in enumerate(missing):
            memo[key] = (v_s[k], a_s[k], j_s[k], h1[k], h2[k], h3[k], bound[:, k])
    got = [memo[k] for k in keys]
    out = tuple(np.stack([g[q] for g in got]) for q in range(6))
    return out + (np.stack([g[6] for g in got], axis=1),)


def _brake_ok(p0, v0, a0, w0, duration_s: float, limits: VehicleLimits, margin: float) -> bool:
    """Whether the quintic from (p0, v0, a0) to rest at w0 over `duration_s` keeps the limits."""
    return bool(_brakes_ok(p0, v0, a0, w0, np.array([duration_s]), limits, margin)[0])


def _brakes_ok(p0, v0, a0, w0, durations_s: np.ndarray, limits: VehicleLimits, margin: float) -> np.ndarray:
    """`_brake_ok` for several durations at once: (M,) -> (M,) bool."""
    T = np.asarray(durations_s, dtype=float)
    shape = (len(T),) + np.shape(p0)
    c = quintic_join(*(np.broadcast_to(x, shape) for x in (p0, v0, a0, w0)),
                     np.broadcast_to(T[:, None], shape[:-1]))                # (6, M, N, 3) highest first
    t = (_U[None, :] * T[:, None])[:, :, None, None]                       # (M, S, 1, 1)
    c = c[:, :, None]                                                      # (6, M, 1, N, 3)
    powers = np.arange(5, -1, -1)
    v = sum(c[m] * (powers[m] * t ** max(powers[m] - 1, 0)) for m in range(5))
    a = sum(c[m] * (powers[m] * (powers[m] - 1) * t ** max(powers[m] - 2, 0)) for m in range(4))
    j = sum(c[m] * (powers[m] * (powers[m] - 1) * (powers[m] - 2) * t ** max(powers[m] - 3, 0))
            for m in range(3))
    # The start is the show's state, which may sit at a limit: the bound there is its own value.
    first = lambda x: np.broadcast_to(x[:, :1], x.shape)                   # noqa: E731

    sxy = np.hypot(v[..., 0], v[..., 1])
    acc = np.linalg.norm(a, axis=-1)
    return (_within(sxy, first(sxy), limits.max_speed_xy, margin)
            & _within(v[..., 2], first(v[..., 2]), limits.max_speed_up, margin)
            & _within(-v[..., 2], first(-v[..., 2]), limits.max_speed_down, margin)
            & _within(acc, first(acc), limits.max_accel, margin)
            & _within(np.linalg.norm(j, axis=-1), np.zeros(j.shape[:3]), limits.max_jerk, margin))


def plan_join(dep: Departure, offsets_for: Callable[[np.ndarray], np.ndarray], limits: VehicleLimits, *,
              margin: float = 0.97) -> Join:
    """The glide and the brake for step-out offsets that may depend on where the drones come to rest.

    Args:
        dep: the departure.
        offsets_for: (N, 3) rest points without the step-out -> (N, 3) step-out offsets.
        limits: vehicle limits.
        margin: fraction of each limit the join may add to (the show's own values may use it all).

    Returns:
        The join.

    Raises:
        ShapeError: no glide or brake within the limits.
    """
    if dep.at_rest:
        off = offsets_for(dep.p)
        if not np.any(off):
            return Join(0.0, off, 0.0, dep.p.copy(), dep.p.copy())
        # Ride the show while stepping out: if the show starts moving meanwhile (a hold's last instant)
        # the drone keeps its proven place among its neighbours as it leaves. Where the show's own
        # motion leaves no room within the limits, step out from rest instead.
        try:
            g = _search(lambda ts: _glides_ok(dep, off, ts, limits, margin), 0.5, longest_s=_GLIDE_MAX_S)
            p, v, a, _j = dep.show(dep.t_s + g)
            if np.abs(v).max() < 1e-9 and np.abs(a).max() < 1e-9 and np.allclose(p, dep.p):
                return Join(g, off, 0.0, p + off, p.copy())
            return _moving_join(dep, offsets_for, limits, margin, g)
        except ShapeError:
            zero = np.zeros_like(dep.p)
            brake = _search(lambda ts: _brakes_ok(dep.p, zero, zero, dep.p + off, ts, limits, margin), 0.5)
            return Join(0.0, np.zeros_like(off), brake, dep.p + off, dep.p.copy())
    return _moving_join(dep, offsets_for, limits, margin, 2.0)


def _moving_join(dep: Departure, offsets_for, limits: VehicleLimits, margin: float, g: float) -> Join:
    """Glide then brake when the show moves during the glide: the offsets depend on where the drones
    stop, which depends on the glide's length (a few rounds until it repeats)."""
    settled = False
    for _ in range(4):
        p, v, a, _j = dep.show(dep.t_s + g)
        off = offsets_for(stop_points(p, v, a, brake_duration(v, limits)))
        g_new = (_search(lambda ts: _glides_ok(dep, off, ts, limits, margin), 0.5, longest_s=_GLIDE_MAX_S)
                 if np.any(off) else 0.0)
        if abs(g_new - g) < 1e-9:
            settled = True                                      # g is what the search found for these offsets
            break
        g = g_new
    p, v, a, _j = dep.show(dep.t_s + g)
    off = offsets_for(stop_points(p, v, a, brake_duration(v, limits)))
    if np.any(off) and not settled and not _glide_ok(dep, off, g, limits, margin):
        g = _search(lambda ts: _glides_ok(dep, off, ts, limits, margin), g, longest_s=_GLIDE_MAX_S)
    return _brake_after(dep, off, g, limits, margin)


def _brake_after(dep: Departure, off: np.ndarray, g: float, limits: VehicleLimits, margin: float) -> Join:
    """The brake from the state at the glide's end (the show's plus the offset) to rest."""
    p, v, a, _j = dep.show(dep.t_s + g)
    t_b = brake_duration(v, limits)
    base = stop_points(p, v, a, t_b)
    rest = base + off
    if t_b == 0:
        return Join(g, off, 0.0, rest, base)
    brake = _search(lambda ts: _brakes_ok(p + off, v, a, rest, ts, limits, margin), t_b)
    if brake > t_b + 1e-9:
        # A longer brake comes to rest further on; keep the stop point of the brake actually flown.
        base = stop_points(p, v, a, brake)
        rest = base + off
        if not _brake_ok(p + off, v, a, rest, brake, limits, 0.999):
            raise ShapeError("the brake does not keep the vehicle limits", -1)
    return Join(g, off, brake, rest, base)


def _legs(starts: list[np.ndarray], names: list[str], t0: float, limits: VehicleLimits,
          earliest: dict[str, float] | None = None) -> tuple[list[RouteLeg], list[np.ndarray]]:
    """Synchronised legs through the waypoint lists (each (N, 3)); legs nobody moves on are dropped.

    `earliest` holds a leg back (by name) until that many seconds after the departure.
    """
    legs, points = [], [starts[0]]
    t = t0
    for k in range(1, len(starts)):
        delta = starts[k] - points[-1]
        if not np.any(np.abs(delta) > 1e-9):
            continue
        if earliest and names[k - 1] in earliest:
            t = max(t, earliest[names[k - 1]])
        prog = plan_progress(delta, limits, what=names[k - 1])
        legs.append(RouteLeg(names[k - 1], t, prog.breaks.copy(), prog.coeffs.copy()))
        points.append(starts[k])
        t += prog.duration_s
    return legs, points


def _fits_zone(p: np.ndarray, zone: tuple[float, float, float], slack: float) -> np.ndarray:
    half = np.asarray(zone[:2]) / 2 - slack
    return (np.abs(p[:, 0]) <= half[0]) & (np.abs(p[:, 1]) <= half[1]) & (p[:, 2] <= zone[2] - slack)


def return_shape(dep: Departure, pads: np.ndarray, opt: RouteOptions, *, extra_step: np.ndarray | None = None,
                 layer_bias: np.ndarray | None = None, layer_step_m: float | None = None,
                 floor_m: float | None = None, descend_at_s: float | None = None,
                 away: bool = False, cross_at_s: float | None = None) -> RouteShape:
    """Return-home routes for every drone from one departure.

    Args:
        dep: the fleet's show state at the departure.
        pads: (N, 3) pads, m.
        opt: route geometry.
        extra_step: optional (N,) extra step-out per drone, in step-outs (a repair after a failed proof).
        layer_bias: optional (N,) int: layers each drone's choice is pushed up (positive) or down.
        layer_step_m: layer spacing, m (default `opt.layer_factor` separations).
        floor_m: optional lowest layer (a route kept above the show's traffic), m.
        descend_at_s: optional show time before which the descent onto the pad does not start (it holds
            over the pad at its layer until then), s.
        away: step out away from the pads' side (to wait beside the show where it does not go).
        cross_at_s: optional show time before which the crossing over to the pad does not start (it
            holds at its layer beside the formation until then), s.

    Returns:
        The shape.

    Raises:
        ShapeError: no layer assignment exists, or no join within the limits.
    """
    n = len(pads)
    lim = opt.limits
    stepped: dict[str, np.ndarray] = {}

    def offsets(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u, kind = step_out_directions(x, pads)
        if away:
            u = -u
        # A return may be flown on the backup GPS (RTK lost): stepped out by the separation plus its error,
        # the drone clears the formation it leaves even that far off its route.
        dist = np.full(n, max(opt.step_out_m, opt.rtk_step_m) if kind in ("plane", "volume") else 0.0)
        if kind == "flat" and not dep.at_rest:
            u, dist = _vertical_step(x, opt)                    # leave a moving flat formation's plane
        if kind == "plane":
            dist = np.maximum(dist, _band(dep, x, u[0], opt))   # clear of where the show goes next
        if extra_step is not None:
            dist = dist + extra_step * opt.step_out_m
            if kind == "flat":                                  # a flat formation steps out towards the pads
                u = _towards_pads(x, pads, u, extra_step > 0)
        return _inside_zone(x, u, dist, opt), np.full(n, opt.rtk_step_m if kind in ("plane", "volume") else 0.0)

    memo: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def offsets_for(x: np.ndarray) -> np.ndarray:
        # The join asks again for rest points it asked for already (its rounds repeat until they agree).
        key = np.ascontiguousarray(x).tobytes()
        if key not in memo:
            memo[key] = offsets(x)
        off, stepped["need"] = memo[key]
        return off.copy()

    join = plan_join(dep, offsets_for, lim)
    if opt.rtk_step_m > 0:
        offsets_for(join.base)                                  # the step-out wanted where the join came to rest
        got = np.linalg.norm(join.rest - join.base, axis=1)          # stepped out in the glide or the brake
        short = got < stepped["need"] - 1e-6
        if short.any():
            i = int(np.argmin(np.where(short, got - stepped["need"], np.inf)))
            raise StepOutError(i, float(got[i]), float(stepped["need"][i]))
    w0 = join.rest
    # A drone that stepped out vertically (down out of a moving flat formation) keeps going that way.
    side = np.sign(np.round(join.offsets[:, 2], 9))
    layer_z = _assign_layers(w0, join.base, pads, opt, layer_bias, layer_step_m, side, floor_m)
    up = w0.copy()
    up[:, 2] = layer_z
    over = np.column_stack([pads[:, :2], layer_z])
    hold = {}
    if descend_at_s is not None:
        hold["descent"] = descend_at_s - dep.t_s
    if cross_at_s is not None:
        hold["over the pad"] = cross_at_s - dep.t_s
    legs, points = _legs([w0, up, over, pads.astype(float)], ["to layer", "over the pad", "descent"],
                         join.glide_s + join.join_s, lim, hold)
    land = next((k for k, leg in enumerate(legs) if leg.name == "descent"), -1)
    return RouteShape("return", join.glide_s, join.offsets, join.join_s, tuple(legs), np.stack(points, axis=1), land)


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
        ShapeError: a drone finds no ground slot inside the zone, or no join within the limits.
    """
    n = len(pads)
    lim = opt.limits

    def offsets_for(x: np.ndarray) -> np.ndarray:
        u, kind = step_out_directions(x, pads)
        if kind == "flat" and not dep.at_rest:
            u, dist = _vertical_step(x, opt)                    # leave a moving flat formation's plane
            down = u * dist[:, None]
            return down + _ground_slots(x + down, np.zeros_like(u), np.zeros(n), opt)
        u = u.copy()
        u[:, 2] = 0.0
        norm = np.linalg.norm(u, axis=1)
        u = np.where((norm > 1e-6)[:, None], u / np.maximum(norm, 1e-9)[:, None], 0.0)
        u = _towards_pads(x, pads, u, norm <= 1e-6)
        base = np.full(n, opt.step_out_m if kind in ("plane", "volume") else 0.0)
        if kind == "plane":
            base = np.maximum(base, _band(dep, x, u[0], opt))   # clear of where the show goes next
        if extra_step is not None:
            base = base + extra_step * opt.step_out_m
        return _ground_slots(x, u, base, opt)

    memo: dict[bytes, np.ndarray] = {}

    def offsets_memo(x: np.ndarray) -> np.ndarray:
        # The join asks again for rest points it asked for already (its rounds repeat until they agree).
        key = np.ascontiguousarray(x).tobytes()
        if key not in memo:
            memo[key] = offsets_for(x)
        return memo[key].copy()

    join = plan_join(dep, offsets_memo, lim)
    w0 = join.rest
    ground = w0.copy()
    ground[:, 2] = 0.0
    legs, points = _legs([w0, ground], ["descent"], join.glide_s + join.join_s, lim)
    return RouteShape("landing", join.glide_s, join.offsets, join.join_s, tuple(legs), np.stack(points, axis=1),
                      len(legs) - 1 if legs else -1)


def _band(dep: Departure, x: np.ndarray, u: np.ndarray, opt: RouteOptions) -> float:
    """How far to step out along u (m) to be `clear` beyond everywhere the show's drones go over the next
    `_BAND_HORIZON_S` (a transition that detours through depth layers sweeps the space beside the plane)."""
    u = np.array([u[0], u[1], 0.0])
    norm = np.linalg.norm(u)
    if norm < 1e-9:
        return 0.0
    u = u / norm
    plane = float((x @ u).max())
    ahead = float((dep.at(dep.t_s + np.arange(0.0, _BAND_HORIZON_S + 1e-9, 1.0))[0] @ u).max())
    reach = ahead - plane + opt.clear_m
    # Not beyond what the zone allows (the zone check then shortens it per drone) nor absurdly far.
    return float(min(max(reach, 0.0), _BAND_MAX_FACTOR * opt.step_out_m))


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
                   bias: np.ndarray | None, step_m: float | None, side: np.ndarray,
                   floor_m: float | None = None) -> np.ndarray:
    """Each drone's crossing altitude (module docstring); drones already over their pads keep theirs.

    Layers nearest each drone's altitude first; when that runs out of layers, the lowest free ones
    (which always packs tightest).
    """
    tight = 1.05 * opt.separation_m
    # Lowest layers first: the space below the formations is what a show uses least (only the take-off
    # and the landing pass there), and a low crossing is a short descent.
    tries = [(step_m, opt.clear_m, True), (tight, tight, True)]
    for k, (step, clear, lowest) in enumerate(tries):
        try:
            return _assign_layers_once(w0, x, pads, opt, bias, step, side, floor_m, lowest=lowest, clear=clear)
        except ShapeError:
            if k == len(tries) - 1:
                raise
    raise AssertionError("unreachable")


def _assign_layers_once(w0: np.ndarray, x: np.ndarray, pads: np.ndarray, opt: RouteOptions,
                        bias: np.ndarray | None, step_m: float | None, side: np.ndarray,
                        floor_m: float | None, *, lowest: bool, clear: float) -> np.ndarray:
    n = len(w0)
    sep = opt.separation_m
    step = step_m if step_m is not None else opt.layer_factor * sep
    z_lo = opt.min_altitude_m + sep if floor_m is None else max(opt.min_altitude_m + sep, floor_m)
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
    crowded = _static_layer_blocks(w0, pads, x, layers, clear, over)          # (N, L) soft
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
        free = np.arange(max(floor, 0), n_layers)
        if used or blocked:
            free = free[~np.isin(free, list(used | blocked))]
        if not len(free):
            raise ShapeError(f"drone {v + 1} finds no free altitude layer (of {n_layers}, {step:.2f} m apart)", v)
        target = w0[v, 2] + bias[v] * step
        # A layer the drone's vertical line reaches clear of the formation first; then the nearest to
        # its altitude (or, packing, the lowest); then the lowest index (keys from last to first).
        lz = layers[free]
        level[v] = free[np.lexsort((free, free if lowest else np.abs(lz - target), crowded[v, free],
                                    ~((lo_z <= lz) & (lz <= hi_z))))[0]]
    out[moving] = layers[level[moving]]
    return out


def _static_layer_blocks(w0: np.ndarray, pads: np.ndarray, x: np.ndarray, layers: np.ndarray, clear: float,
                         over: np.ndarray) -> np.ndarray:
    """(N, L) layers in which a drone's horizontal leg, or its descent from the layer onto its pad,
    would pass within `clear` of another drone of the formation `x` (as it stands at the departure)."""
    n = len(w0)
    if n > _SPARSE_LAYER_BLOCKS:
        return _static_layer_blocks_near(w0, pads, x, layers, clear, over)
    a = w0[:, :2]
    d = pads[:, :2] - a                                                     # (N, 2) the horizontal legs
    dd = np.einsum("nx,nx->n", d, d)
    out = np.zeros((n, len(layers)), dtype=bool)
    for r0 in range(0, n, 128):
        r = slice(r0, min(n, r0 + 128))
        rel = x[None, :, :2] - a[r, None]                                   # (R, N, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.clip(np.einsum("rnx,rx->rn", rel, d[r]) / dd[r, None], 0.0, 1.0)
        s = np.where(dd[r, None] > 0, s, 0.0)
        h_leg = np.linalg.norm(rel - s[..., None] * d[r, None], axis=-1)   # (R, N)
        h_pad = np.linalg.norm(x[None, :, :2] - pads[r, None, :2], axis=-1)
        idx = np.arange(r0, min(n, r0 + 128))
        h_leg[np.arange(len(idx)), idx] = np.inf
        h_pad[np.arange(len(idx)), idx] = np.inf
        band = np.sqrt(np.maximum(clear * clear - h_leg ** 2, 0.0))          # (R, N)
        dz = np.abs(layers[None, None, :] - x[None, :, 2, None])           # (1, N, L)
        out[r] |= ((h_leg < clear)[..., None] & (dz < band[..., None])).any(axis=1)
        pad_band = np.sqrt(np.maximum(clear * clear - h_pad ** 2, 0.0))
        out[r] |= ((h_pad < clear)[..., None] & (layers[None, None, :] > (x[None, :, 2] - pad_band)[..., None])
                   ).any(axis=1)
    out[over] = False
    return out


_SPARSE_LAYER_BLOCKS = 256
"""Above this many drones the layer blocks look only at formation drones near each leg (a k-d tree)."""


def _static_layer_blocks_near(w0: np.ndarray, pads: np.ndarray, x: np.ndarray, layers: np.ndarray, clear: float,
                              over: np.ndarray) -> np.ndarray:
    """`_static_layer_blocks` over the pairs that can matter: a formation drone within `clear` of a leg (or
    of its pad, the leg's end) lies within half the leg's length plus `clear` of its middle. Same answer,
    without the N x N pairs."""
    n = len(w0)
    a = w0[:, :2]
    d = pads[:, :2] - a
    dd = np.einsum("nx,nx->n", d, d)
    out = np.zeros((n, len(layers)), dtype=bool)
    near = cKDTree(x[:, :2]).query_ball_point(a + d / 2, np.sqrt(dd) / 2 + clear * (1 + 1e-9))
    counts = np.array([len(c) for c in near])
    if not counts.sum():
        return out
    r = np.repeat(np.arange(n), counts)
    j = np.concatenate([np.asarray(c, dtype=int) for c in near])
    keep = r != j
    r, j = r[keep], j[keep]
    rel = x[j, :2] - a[r]                                                   # (P, 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.clip(np.einsum("px,px->p", rel, d[r]) / dd[r], 0.0, 1.0)
    s = np.where(dd[r] > 0, s, 0.0)
    h_leg = np.linalg.norm(rel - s[:, None] * d[r], axis=-1)               # (P,)
    h_pad = np.linalg.norm(x[j, :2] - pads[r, :2], axis=-1)
    band = np.sqrt(np.maximum(clear * clear - h_leg ** 2, 0.0))
    dz = np.abs(layers[None, :] - x[j, 2, None])                            # (P, L)
    hit = (h_leg < clear)[:, None] & (dz < band[:, None])
    pad_band = np.sqrt(np.maximum(clear * clear - h_pad ** 2, 0.0))
    hit |= (h_pad < clear)[:, None] & (layers[None, :] > (x[j, 2] - pad_band)[:, None])
    rows = np.nonzero(hit.any(axis=1))[0]
    if len(rows):
        np.logical_or.at(out, r[rows], hit[rows])
    out[over] = False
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

    What does not depend on the slots taken (the near candidates, whether they are inside the zone,
    their columns and steps) is worked out for every drone at once before the drones are placed.
    """
    n = len(x)
    sep = opt.separation_m
    gap = opt.ground_factor * sep
    clear = opt.clear_m
    half = np.asarray(opt.zone_m[:2]) / 2 - 0.5 * sep
    compass = np.array([[math.cos(a), math.sin(a)] for a in np.arange(8) * math.pi / 4])
    tree_x = cKDTree(x[:, :2]) if n > 256 else None
    tree_3 = cKDTree(x) if n > 256 else None
    level_sets = (np.arange(0, 6), np.arange(6, _SLOT_LEVELS))        # near candidates first
    near = _slot_candidates(x, u, base, level_sets[0], gap, compass, half)
    near_good = _slots_good(x, near[0], near[2], near[4], clear) if tree_x is None else None
    taken = np.zeros((n, 2))
    n_taken = 0
    tree_taken: cKDTree | None = None
    n_tree = 0
    out = np.zeros((n, 3))
    for v in np.lexsort((np.arange(n), x[:, 2])):
        chosen = None
        fallback = None
        for li, levels in enumerate(level_sets):
            if li == 0:
                g, dirs, dist, cost, ok = (a[v] for a in near)
                ok = ok.copy()
            else:
                g, dirs, dist, cost, ok = (a[0] for a in _slot_candidates(x[v:v + 1], u[v:v + 1], base[v:v + 1],
                                                                     levels, gap, compass, half))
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
            if li == 0 and near_good is not None:
                good = near_good[v, cand]
            else:
                good = _column_clear(x, v, g[cand], clear, tree_x) & ~_crosses_many(x, v, g[cand], dist[cand], clear,
                                                                                    tree_3)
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


def _slot_candidates(x: np.ndarray, u: np.ndarray, base: np.ndarray, levels: np.ndarray, gap: float,
                     compass: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every drone's ground-slot candidates at some levels (`_ground_slots`), padded to one width.

    Columns: the step-out direction at each level, then back (or, without a step-out direction, where
    the drone is, at level 0 only), then the eight compass directions at each level.

    Returns:
        (points (N, M, 2), unit directions (N, M, 2), step lengths (N, M), costs (N, M), candidate and
        inside the zone (N, M) bool).
    """
    n, n_l = len(x), len(levels)
    own = np.any(u[:, :2] != 0, axis=1)
    d_own = base[:, None] + levels[None, :] * gap                               # (N, L)
    d_own = np.concatenate([d_own, d_own], axis=1)
    u_own = np.concatenate([np.repeat(u[:, None, :2], n_l, axis=1), np.repeat(-u[:, None, :2], n_l, axis=1)],
                           axis=1)                                              # (N, 2L, 2)
    valid_own = np.repeat(own[:, None], 2 * n_l, axis=1)
    if levels[0] == 0:                                                          # no direction: where it is
        valid_own[~own, 0] = True
        u_own[~own, 0] = 0.0
    d_cmp = np.repeat(np.maximum(base, gap)[:, None] + levels[None, :] * gap, 8, axis=1)     # (N, 8L)
    u_cmp = np.broadcast_to(np.tile(compass, (n_l, 1)), (n, 8 * n_l, 2))
    dist = np.concatenate([d_own, d_cmp], axis=1)
    dirs = np.concatenate([u_own, u_cmp], axis=1)
    cost = dist + np.concatenate([np.zeros(2 * n_l), np.full(8 * n_l, 0.5 * gap)])[None, :]
    g = x[:, None, :2] + dirs * dist[..., None]
    ok = np.concatenate([valid_own, np.ones((n, 8 * n_l), dtype=bool)], axis=1) & np.all(np.abs(g) <= half, axis=-1)
    return g, dirs, dist, cost, ok


def _slots_good(x: np.ndarray, g: np.ndarray, dist: np.ndarray, ok: np.ndarray, clear: float) -> np.ndarray:
    """(N, M) `_column_clear` and not `_crosses_many` for every drone v's candidates g[v] (N, M, 2) at once
    (all pairs; False where not `ok`), in chunks of drones."""
    n, m = dist.shape
    out = np.zeros((n, m), dtype=bool)
    chunk = max(1, 200_000 // max(1, m * n))
    for r0 in range(0, n, chunk):
        vs = np.arange(r0, min(n, r0 + chunk))
        gv = g[vs]                                                              # (V, M, 2)
        # The column down from v's height at g: nobody else within `clear` horizontally below v + clear.
        h = np.linalg.norm(x[None, None, :, :2] - gv[:, :, None], axis=-1)     # (V, M, N)
        hit = (h < clear) & (x[None, None, :, 2] < x[vs, 2][:, None, None] + clear)
        hit[np.arange(len(vs)), :, vs] = False
        col = ~hit.any(axis=-1)
        # The horizontal step from x[v] to g: nobody else within `clear` of it (closer than at the start).
        a = x[vs]                                                               # (V, 3)
        d = np.concatenate([gv - a[:, None, :2], np.zeros(gv.shape[:2] + (1,))], axis=-1)       # (V, M, 3)
        dd = np.einsum("vmx,vmx->vm", d, d)
        rel = x[None] - a[:, None]                                              # (V, N, 3)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.clip(np.einsum("vmx,vnx->vmn", d, rel) / dd[..., None], 0.0, 1.0)
        s = np.where(dd[..., None] > 0, s, 0.0)
        gap = np.linalg.norm(rel[:, None] - s[..., None] * d[:, :, None], axis=-1)             # (V, M, N)
        start = np.linalg.norm(rel, axis=-1)                                   # (V, N)
        gap[np.arange(len(vs)), :, vs] = np.inf
        start[np.arange(len(vs)), vs] = np.inf
        cross = ((gap < clear) & (gap < start[:, None] - 1e-9)).any(axis=-1) & (dist[vs] > 0)
        out[vs] = col & ~cross & ok[vs]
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


def _crosses_many(x: np.ndarray, v: int, g: np.ndarray, dist: np.ndarray, clear: float,
                  tree: cKDTree | None = None) -> np.ndarray:
    """(M,) whether drone v's horizontal step to each ground point comes within `clear` of another drone
    (closer than that drone is to the start: neighbours beside it are the join's business).

    With `tree` (a k-d tree over x) only the drones within the longest step plus `clear` of the start are
    looked at: no other can come within `clear` of a step (the same answer, without the N of them).
    """
    a = x[v]
    d = np.column_stack([g - a[:2], np.zeros(len(g))])                      # (M, 3)
    dd = np.einsum("mx,mx->m", d, d)
    if tree is not None:
        near = np.asarray(tree.query_ball_point(a, math.sqrt(float(dd.max(initial=0.0))) + clear), dtype=int)
        x = x[near]
        v = int(np.nonzero(near == v)[0][0])
    rel = x - a                                                             # (N, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.clip((d @ rel.T) / dd[:, None], 0.0, 1.0)                     # (M, N)
    s = np.where(dd[:, None] > 0, s, 0.0)
    gap = np.linalg.norm(rel[None] - s[..., None] * d[:, None], axis=-1)
    start = np.linalg.norm(rel, axis=1)
    gap[:, v] = np.inf
    start[v] = np.inf
    return ((gap < clear) & (gap < start[None] - 1e-9)).any(axis=1) & (dist > 0)
