"""The plan's proof: four scenarios per window, in continuous time, from the compiled file alone.

Every abort instant of a window flies the show until its drone's pick of a
departure (which the show's own proof covers), then that departure's route:

- *single return* / *single landing*: each drone on its route while every
  other drone keeps flying the show, then its landing (proven once per
  departure, for every drone, by `prove_departure`; a window takes each
  drone's result from its pick);
- *fleet return* / *fleet landing*: every drone aborting in the window at
  once, each flying the show until its own pick and then its route
  (`prove_fleet`), so that any number of drones aborting together stay clear.

Each is a `clearance.check_clearance` over the routes' span: polynomial
bounds, no sampling gaps. The routes are rebuilt from the plan's data with
`showfile.plan.shape_pieces`, exactly as the autopilot flies them, and also
checked against the vehicle limits and the performance zone.
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from ..showfile.model import POLY_ORDER, Show, shared_breaks
from ..showfile.plan import (ROUTE_KINDS, ContingencyPlan, PlanWindow, RouteShape, ScenarioResult, cut_pieces,
                             shape_pieces)
from ..validation import limit_excesses, measure_dynamics
from .clearance import Clearance, PathSet, check_clearance, expand_pieces, make_grid, narrow

SCENARIOS = ("single return", "single landing", "fleet return", "fleet landing")
"""The proof scenarios, in report order."""
MAX_STEP_S = 1.0
"""Longest grid step of a proof, s (steps are halved further where paths move fast)."""
WIDTH_CAP_M = 2.0
"""Steps are halved until no path's box over a step is more than twice this wide, m (large fleets)."""
DENSE_FLEET = 64
_MEMO_BYTES = 192e6
"""Most bytes of route and show pieces a `Nominal` keeps for reuse."""
"""Up to this many drones the proofs test all pairs per step (no step narrowing)."""
_DYN_TOL = 1e-6


@dataclass(frozen=True)
class Failure:
    """One drone's route that a scenario refutes."""

    scenario: str
    drone: int
    """Drone index on its route, from 0."""
    other: int
    """The other drone, from 0."""
    t_s: float
    distance_m: float
    where: str
    """Part of the route: `join`, a leg name."""


@dataclass
class WindowProof:
    """The outcome of proving one window."""

    window: int
    closest: dict[str, ScenarioResult] = field(default_factory=dict)
    failures: list[Failure] = field(default_factory=list)
    limit_failures: list[str] = field(default_factory=list)
    """Vehicle-limit or zone problems of the routes, one line each."""

    @property
    def passed(self) -> bool:
        """No scenario refuted and every route within the limits."""
        return not self.failures and not self.limit_failures


class Nominal:
    """The show's trajectories as one fleet: vectorised state and re-expansion on proof grids, and the
    route and show pieces the proofs ask for again and again, each computed once (bounded memo).

    Args:
        show: the compiled show.
    """

    def __init__(self, show: Show):
        self.show = show
        trs = show.trajectories
        b0 = trs[0].breaks
        self.shared = shared_breaks(trs) is not None
        if self.shared:
            self.breaks = b0
            self.coeffs = np.stack([t.coeffs for t in trs], axis=2)      # (C, P, N, 3)
        elif all(t.breaks[0] == b0[0] and t.breaks[-1] == b0[-1] for t in trs):
            # Breaks of their own over one span (an imported show): every drone re-expanded exactly on the
            # union of the breaks, so the fleet is evaluated vectorised like a compiled one.
            self.breaks = np.unique(np.concatenate([t.breaks for t in trs]))
            self.coeffs = np.concatenate([cut_pieces_on(t.breaks, t.coeffs[:, :, None, :], self.breaks)
                                          for t in trs], axis=2)
            self.shared = True
        else:
            self.breaks = np.unique(np.concatenate([t.breaks for t in trs]))
        self._global: PathSet | None = None
        self._speeds: np.ndarray | None = None
        self._memo: OrderedDict = OrderedDict()
        self._memo_bytes = 0
        self._shapes: dict[int, RouteShape] = {}

    def _remember(self, key, make):
        """A bounded memo of the fleet's pieces (least recently used out first, at most `_MEMO_BYTES`)."""
        if key in self._memo:
            self._memo.move_to_end(key)
            return self._memo[key][0]
        value = make()
        for arr in value:
            arr.setflags(write=False)
        size = sum(arr.nbytes for arr in value)
        self._memo[key] = (value, size)
        self._memo_bytes += size
        while self._memo_bytes > _MEMO_BYTES and len(self._memo) > 1:
            _, (_, old) = self._memo.popitem(last=False)
            self._memo_bytes -= old
        return value

    def route_pieces(self, shape: RouteShape, depart_s: float) -> tuple[np.ndarray, np.ndarray]:
        """`showfile.plan.shape_pieces` of every drone (shared breaks only), computed once per shape and
        departure: a departure's proof and every fleet proof that picks it fly the same pieces.

        Returns:
            (breaks (K+1,) s, coeffs (C, K, N, 3)), read-only.
        """
        # The shape is kept with its key (an id is unique only while the object lives).
        self._shapes[id(shape)] = shape
        return self._remember(("route", id(shape), float(depart_s)),
                              lambda: shape_pieces(shape, depart_s, self.breaks, self.coeffs))

    def show_cut(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """`showfile.plan.cut_pieces` of every drone's show over [t0, t1] (shared breaks only), memoised.

        Returns:
            (breaks (K+1,) s, coeffs (C, K, N, 3)), read-only.
        """
        return self._remember(("cut", float(t0), float(t1)), lambda: cut_pieces(self.breaks, self.coeffs, t0, t1))

    def states(self, times: np.ndarray, derivatives: int = 3) -> tuple[np.ndarray, ...]:
        """(p, v, a) (or as many derivatives as asked), each (T, N, 3), of every drone at several show times.

        Args:
            times: (T,) show times, s.
            derivatives: how many: 3 gives (p, v, a), 4 adds the jerk.
        """
        times = np.asarray(times, dtype=float)
        if not self.shared:
            return tuple(np.stack([self.state(float(t), derivatives)[k] for t in times]) for k in range(derivatives))
        b = self.breaks
        tt = np.clip(times, b[0], b[-1])
        k = np.clip(np.searchsorted(b, tt, side="right") - 1, 0, len(b) - 2)
        tau = (tt - b[k])[:, None, None]
        c = self.coeffs[:, k]                                              # (C, T, N, 3)
        n_c = c.shape[0]
        out = []
        for der in range(derivatives):
            val = np.zeros(c.shape[1:])
            for m in range(n_c - der):
                power = n_c - 1 - m
                val = val * tau + c[m] * (math.factorial(power) / math.factorial(power - der))
            out.append(val)
        outside = (times < b[0]) | (times > b[-1])
        for der in range(1, derivatives):
            out[der][outside] = 0.0
        return tuple(out)

    def state(self, t_s: float, derivatives: int = 3) -> tuple[np.ndarray, ...]:
        """(p, v, a) (or as many derivatives as asked), each (N, 3), of every drone at show time t_s.

        Args:
            t_s: show time, s.
            derivatives: how many: 3 gives (p, v, a), 4 adds the jerk.
        """
        if not self.shared:
            return tuple(np.array([tr.evaluate(t_s, k) for tr in self.show.trajectories])
                         for k in range(derivatives))
        b = self.breaks
        tt = min(max(t_s, b[0]), b[-1])
        k = min(max(int(np.searchsorted(b, tt, side="right")) - 1, 0), len(b) - 2)
        tau = tt - b[k]
        c = self.coeffs[:, k]                                              # (C, N, 3)
        out = [_horner_derivative(c, tau, der) for der in range(derivatives)]
        if not b[0] <= t_s <= b[-1]:
            out[1:] = [np.zeros_like(x) for x in out[1:]]
        return tuple(out)

    def expand(self, grid: np.ndarray) -> PathSet:
        """Every drone's show path on a proof grid.

        Args:
            grid: (K+1,) s.
        """
        if self.shared:
            return expand_pieces(self.breaks, self.coeffs, grid)
        from .clearance import expand_trajectories

        return expand_trajectories(self.show.trajectories, grid)

    @property
    def width_cap_m(self) -> float:
        """Half-width the proofs' steps are narrowed to, m: a large fleet's broad phase needs tight boxes;
        a small one tests all pairs and is faster on long steps (inf)."""
        return WIDTH_CAP_M if self.show.n_drones > DENSE_FLEET else math.inf

    @property
    def global_set(self) -> PathSet:
        """The whole show on one grid (its breaks, steps of at most `MAX_STEP_S`, narrowed where the fleet
        moves fast for a large fleet), built once."""
        if self._global is None:
            grid = make_grid(0.0, self.show.segments.end_s + 1.0, [self.breaks], MAX_STEP_S)
            self._global = narrow(self.expand(grid), self.width_cap_m)
        return self._global

    def speed_within(self, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        """A bound on each drone's speed over each interval [t0[m], t1[m]] (from the global grid's hulls).

        Args:
            t0, t1: (M,) interval ends, s.

        Returns:
            (M, N) m/s.
        """
        if self._speeds is None:
            self._speeds = self.global_set.speed_bound()                # (Kg, N)
        g = self.global_set.t
        k0 = np.clip(np.searchsorted(g, t0, side="right") - 1, 0, len(g) - 2)
        k1 = np.clip(np.searchsorted(g, t1, side="left"), k0 + 1, len(g) - 1)
        if not len(t0):
            return np.empty((0, self._speeds.shape[1]))
        # The maximum over rows [k0, k1) of each interval in one reduceat: the bounds interleaved, every
        # other result kept (a padding row lets k1 reach the end).
        padded = np.concatenate([self._speeds, np.zeros((1, self._speeds.shape[1]))])
        return np.maximum.reduceat(padded, np.column_stack([k0, k1]).ravel(), axis=0)[::2]

    def on_grid(self, t0: float, t1: float, extra: list[np.ndarray]) -> PathSet:
        """The show on the global grid cut to [t0, t1], with the `extra` break times added (exact).

        Args:
            t0, t1: the span, s.
            extra: more times to split at, s.
        """
        g = self.global_set.t
        inside = g[(g > t0) & (g < t1)]
        grid = make_grid(t0, t1, [inside] + extra, MAX_STEP_S)
        if t1 > g[-1]:                                      # past the show's end everyone stands on the pads
            return self.expand(grid)
        return self.global_set.restrict(grid)


def _horner_derivative(c: np.ndarray, tau: float, der: int) -> np.ndarray:
    """The der-th derivative at tau of pieces c (C, N, 3), highest power first."""
    n_c = c.shape[0]
    val = np.zeros(c.shape[1:])
    for m in range(n_c - der):
        power = n_c - 1 - m
        coef = math.factorial(power) / math.factorial(power - der)
        val = val * tau + c[m] * coef
    return val


def route_set(nominal: Nominal, shape: RouteShape, depart_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A shape's routes as shared pieces from its departure (see `showfile.plan.shape_pieces`).

    Args:
        nominal: the show as a fleet.
        shape: the shape.
        depart_s: departure, s.

    Returns:
        (breaks (K+1,) s, coeffs (C, K, N, 3)).
    """
    if nominal.shared:
        return nominal.route_pieces(shape, depart_s)
    # Drones with breaks of their own: each drone's glide copies its own pieces; put them on one grid.
    parts = [shape_pieces(dataclasses.replace(shape, waypoints=shape.waypoints[i:i + 1],
                                              offsets=shape.offsets[i:i + 1]),
                          depart_s, tr.breaks, tr.coeffs[:, :, None, :])
             for i, tr in enumerate(nominal.show.trajectories)]
    breaks = np.unique(np.concatenate([b for b, _ in parts]))
    coeffs = np.concatenate([cut_pieces_on(b, c, breaks) for b, c in parts], axis=2)
    return breaks, coeffs


def cut_pieces_on(breaks: np.ndarray, coeffs: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Pieces (C, P, M, 3) re-expanded on a finer set of breaks `grid` containing `breaks`: (C, K, M, 3).

    Args:
        breaks: (P+1,) s.
        coeffs: (C, P, M, 3) highest power first.
        grid: (K+1,) s.
    """
    from ..showfile.plan import cut_pieces

    out = []
    for a, b in zip(grid[:-1], grid[1:]):
        out.append(cut_pieces(breaks, coeffs, float(a), float(b))[1][:, :1])
    return np.concatenate(out, axis=1)


@dataclass
class DepartureProof:
    """A departure's routes proven one at a time against the show (the single scenario)."""

    kind: str
    depart_s: float
    ok: np.ndarray
    """(N,) bool: drone i's route is clear of every other drone flying the show."""
    closest_m: np.ndarray
    """(N,) each route's closest approach to another drone (inf: none within reach), m."""
    other: np.ndarray
    """(N,) the drone of it, from 0 (-1: none)."""
    t_s: np.ndarray
    """(N,) show time of it, s."""
    where: list[str]
    """(N,) the part of each route it happens on."""
    failures: list[Failure]
    limit_failures: list[str]


def prove_departure(nominal: Nominal, kind: str, depart_s: float, shape: RouteShape, separation_m: float, *,
                    limits: bool = True) -> DepartureProof:
    """Each drone's route of one departure, alone among the others flying the show (single scenario).

    Args:
        nominal: the show as a fleet.
        kind: `return` or `landing`.
        depart_s: the departure, s.
        shape: its route shape.
        separation_m: the clearance required, m.
        limits: also check the routes against the vehicle limits and the zone.

    Returns:
        The proof, per drone.
    """
    n = shape.waypoints.shape[0]
    breaks, coeffs = route_set(nominal, shape, depart_s)
    end = float(breaks[-1])
    none = np.full(n, np.inf)
    if end <= depart_s + 1e-9:
        return DepartureProof(kind, depart_s, np.ones(n, dtype=bool), none, np.full(n, -1), np.zeros(n),
                              [""] * n, [], [])
    others = nominal.on_grid(depart_s, end, [breaks])
    routes = narrow(expand_pieces(breaks, coeffs, others.t), nominal.width_cap_m)
    if len(routes.t) != len(others.t):
        others = others.restrict(routes.t)
    cl = check_clearance(routes, others, separation_m, exclude_same=True, width_cap_m=math.inf)
    scenario = f"single {kind}"
    failures = [Failure(scenario, i, j, t, dist, route_part(shape, t - depart_s)) for i, j, t, dist, _ in cl.violations]
    ok = np.ones(n, dtype=bool)
    ok[[f.drone for f in failures]] = False
    lim = _limit_failures(nominal.show, kind, breaks, coeffs, depart_s) if limits else []
    if lim:
        ok[:] = False
    where = [route_part(shape, t - depart_s) if np.isfinite(m) else "" for m, t in zip(cl.per_path_m, cl.per_path_t)]
    return DepartureProof(kind, depart_s, ok, cl.per_path_m, cl.per_path_other, cl.per_path_t, where, failures, lim)


def composite_pieces(nominal: Nominal, drones: np.ndarray, t0: float, depart_s: float,
                     shape: RouteShape) -> tuple[np.ndarray, np.ndarray]:
    """Some drones' paths from t0: the show until `depart_s`, then their routes of `shape`.

    Args:
        nominal: the show as a fleet.
        drones: (M,) drone indices (from 0).
        t0: start, s (<= depart_s).
        depart_s: their departure, s.
        shape: the shape they fly (rows for every drone; `drones` are taken from it).

    Returns:
        (breaks (K+1,) s, coeffs (C, K, M, 3)).
    """
    if nominal.shared:
        # Every drone's pieces (memoised: the rounds of a window and its neighbours pick the same
        # departures), then these drones' (the pieces are computed drone by drone, so the same).
        rb, rc = nominal.route_pieces(shape, depart_s)
        rc = rc[:, :, drones]
        if depart_s <= t0 + 1e-9:
            return rb, rc
        nb, nc = nominal.show_cut(t0, depart_s)
        return np.concatenate([nb[:-1], rb]), np.concatenate([nc[:, :, drones], rc], axis=1)
    sub = dataclasses.replace(shape, waypoints=shape.waypoints[drones], offsets=shape.offsets[drones])
    parts = []
    for row, i in enumerate(drones):
        tr = nominal.show.trajectories[i]
        one = dataclasses.replace(sub, waypoints=sub.waypoints[row:row + 1], offsets=sub.offsets[row:row + 1])
        rb, rc = shape_pieces(one, depart_s, tr.breaks, tr.coeffs[:, :, None, :])
        if depart_s > t0 + 1e-9:
            nb, nc = cut_pieces(tr.breaks, tr.coeffs[:, :, None, :], t0, depart_s)
            rb, rc = np.concatenate([nb[:-1], rb]), np.concatenate([nc, rc], axis=1)
        parts.append((rb, rc))
    breaks = np.unique(np.concatenate([b for b, _ in parts]))
    return breaks, np.concatenate([cut_pieces_on(b, c, breaks) for b, c in parts], axis=2)


def prove_fleet(nominal: Nominal, kind: str, index: int, window: PlanWindow, departures, shapes,
                separation_m: float) -> WindowProof:
    """Every drone aborting in one window at once, each on its pick (the fleet scenario).

    Args:
        nominal: the show as a fleet.
        kind: `return` or `landing`.
        index: the window's index in its table.
        window: the window (its picks).
        departures: the plan's departures (`RouteDeparture`).
        shapes: the plan's shapes.
        separation_m: the clearance required, m.

    Returns:
        The window's proof (its fleet scenario; the caller adds the single one).
    """
    proof = WindowProof(index)
    t0 = window.abort_to_s
    groups = {}
    for i, k in enumerate(window.picks.tolist()):
        groups.setdefault(k, []).append(i)
    parts = []
    for k, drones in groups.items():
        dep = departures[k]
        parts.append((np.asarray(drones), *composite_pieces(nominal, np.asarray(drones), t0, dep.depart_s,
                                                            shapes[dep.shape])))
    end = max(float(b[-1]) for _, b, _ in parts)
    grid = make_grid(t0, end, [b for _, b, _ in parts], MAX_STEP_S)
    n = len(window.picks)
    coef = np.zeros((len(grid) - 1, n, POLY_ORDER, 3))
    for drones, b, c in parts:
        coef[:, drones] = expand_pieces(b, c, grid).coef
    paths = narrow(PathSet(grid, coef), nominal.width_cap_m)
    # Two drones both still on the show over a step keep the show's separation there (its own proof): when
    # that is at least the plan's, the pair needs no proof again.
    proven = None
    if separation_m <= nominal.show.min_separation_m + 1e-12:
        depart = np.array([departures[int(k)].depart_s for k in window.picks])
        proven = paths.t[1:, None] <= depart[None, :] + 1e-9
    cl = check_clearance(paths, None, separation_m, width_cap_m=math.inf, proven_a=proven)
    scenario = f"fleet {kind}"
    a, b, t = cl.closest
    where = _where(window, departures, shapes, a, t) if a >= 0 else ""
    proof.closest[scenario] = ScenarioResult(scenario, cl.closest_m, a + 1, b + 1, t, index, where)
    for i, j, tv, dist, _ in cl.violations:
        proof.failures.append(Failure(scenario, i, j, tv, dist, _where(window, departures, shapes, i, tv)))
    return proof


def _where(window: PlanWindow, departures, shapes, drone: int, t: float) -> str:
    dep = departures[int(window.picks[drone])]
    return "show" if t < dep.depart_s else route_part(shapes[dep.shape], t - dep.depart_s)


def route_part(shape: RouteShape, t_rel: float) -> str:
    """Name of the part of a shape's route at t_rel s after its departure (`join` or a leg's name).

    Args:
        shape: the shape.
        t_rel: time after the departure, s.
    """
    name = "join"
    for leg in shape.legs:
        if t_rel >= leg.t0_s - 1e-9:
            name = leg.name
    return name


def _limit_failures(show: Show, kind: str, breaks: np.ndarray, coeffs: np.ndarray, depart_s: float) -> list[str]:
    lim = show.limits
    dyn = measure_dynamics(breaks, coeffs, airborne=(breaks[0], breaks[0]), samples_per_piece=33)
    out = [f"departure {depart_s:.1f} s: drone {drone + 1}'s {kind} route: {label} {value:.3f} at "
           f"t={t:.2f} s exceeds the limit {limit:g}"
           for label, value, limit, drone, t in limit_excesses(
               dyn, (lim.max_speed_xy_mps, lim.max_speed_up_mps, lim.max_speed_down_mps, lim.max_accel_mps2,
                     lim.max_jerk_mps3), _DYN_TOL)]
    half = np.asarray(show.geofence.performance_m) / 2
    lo, hi = np.asarray(dyn.bounds_min), np.asarray(dyn.bounds_max)
    if np.any(np.abs(lo[:2]) > half[:2] + 1e-6) or np.any(np.abs(hi[:2]) > half[:2] + 1e-6) or \
            hi[2] > show.geofence.performance_m[2] + 1e-6:
        out.append(f"departure {depart_s:.1f} s: {kind} routes reach ({lo[0]:.1f}, {lo[1]:.1f}, {lo[2]:.1f}) .. "
                   f"({hi[0]:.1f}, {hi[1]:.1f}, {hi[2]:.1f}) m, outside the performance zone "
                   f"{list(show.geofence.performance_m)} m")
    return out


def window_single(index: int, window: PlanWindow, departures, proofs: dict[int, DepartureProof],
                  kind: str, proof: WindowProof) -> None:
    """Add a window's single scenario to its proof from its picks' departure proofs.

    Args:
        index: window index.
        window: the window.
        departures: the plan's departures.
        proofs: departure index -> its proof.
        kind: `return` or `landing`.
        proof: the window's proof to complete.
    """
    scenario = f"single {kind}"
    best = ScenarioResult(scenario, math.inf, 0, 0, 0.0, index, "")
    for i, k in enumerate(window.picks.tolist()):
        dp = proofs[k]
        if dp.closest_m[i] < best.distance_m:
            best = ScenarioResult(scenario, float(dp.closest_m[i]), i + 1, int(dp.other[i]) + 1, float(dp.t_s[i]),
                                  index, dp.where[i])
        proof.failures += [f for f in dp.failures if f.drone == i]
    if any(proofs[k].limit_failures for k in set(window.picks.tolist())):
        proof.limit_failures += sorted({x for k in set(window.picks.tolist()) for x in proofs[k].limit_failures})
    proof.closest[scenario] = best


@dataclass
class PlanProof:
    """The whole plan proven again from a file."""

    windows: dict[str, list[WindowProof]]
    """Per kind, one proof per window."""
    closest: dict[str, ScenarioResult]
    """Per scenario, the closest approach over every window."""
    problems: list[str]
    """Structural problems (windows that do not tile the show, departures before their window ends, ...)."""

    @property
    def passed(self) -> bool:
        """Every window proven and the plan well formed."""
        return not self.problems and all(w.passed for ws in self.windows.values() for w in ws)

    def failure_lines(self, plan: ContingencyPlan | None = None, limit: int = 3) -> list[str]:
        """Up to `limit` failures as one-line messages.

        Args:
            plan: the plan (for the windows' abort instants in the messages).
            limit: most lines.
        """
        lines = list(self.problems)
        for kind, ws in self.windows.items():
            for w in ws:
                pw = plan.windows(kind)[w.window] if plan is not None else None
                lines += [failure_message(f, w.window, pw) for f in w.failures]
                lines += w.limit_failures
        return lines[:limit]

    def count_failures(self) -> int:
        """How many refuted routes and limit problems in all."""
        return len(self.problems) + sum(len(w.failures) + len(w.limit_failures)
                                        for ws in self.windows.values() for w in ws)


def failure_message(f: Failure, window: int, plan_window: PlanWindow | None) -> str:
    """One line for a refuted route.

    Args:
        f: the failure.
        window: window index (from 0; shown from 1, like every index a user sees), or -1 for none.
        plan_window: the window (for its abort instants), if known.
    """
    span = (f" (abort instants {plan_window.abort_from_s:.1f}-{plan_window.abort_to_s:.1f} s)"
            if plan_window is not None else "")
    which = f": window {window + 1}{span}" if window >= 0 else span
    return (f"{f.scenario}{which}: drone {f.drone + 1} on its route ({f.where}) comes within "
            f"{f.distance_m:.2f} m of drone {f.other + 1} at t={f.t_s:.2f} s")


def prove_plan(show: Show, plan: ContingencyPlan | None = None) -> PlanProof:
    """Prove a show's contingency plan again from its data (what `nightshow validate` runs).

    Args:
        show: the compiled show.
        plan: the plan (default: the show's own).

    Returns:
        The proof.
    """
    plan = plan or show.contingency
    if plan is None:
        return PlanProof({}, merge_closest([]), ["the file carries no contingency plan"])
    problems = plan_structure_problems(show, plan)
    if problems:
        return PlanProof({}, merge_closest([]), problems)
    nominal = Nominal(show)
    used = sorted({int(k) for kind in ROUTE_KINDS for w in plan.windows(kind) for k in w.picks})
    single = {}
    for k in used:
        dep = plan.departures[k]
        single[k] = prove_departure(nominal, dep.kind, dep.depart_s, plan.shapes[dep.shape], plan.separation_m)
    tables: dict[str, list[WindowProof]] = {}
    for kind in ROUTE_KINDS:
        proofs = []
        for k, w in enumerate(plan.windows(kind)):
            pr = prove_fleet(nominal, kind, k, w, plan.departures, plan.shapes, plan.separation_m)
            window_single(k, w, plan.departures, single, kind, pr)
            proofs.append(pr)
        tables[kind] = proofs
    return PlanProof(tables, merge_closest([p for ps in tables.values() for p in ps]), problems)


def merge_closest(proofs: list[WindowProof]) -> dict[str, ScenarioResult]:
    """Per scenario, the closest result over the windows.

    Args:
        proofs: window proofs.
    """
    out: dict[str, ScenarioResult] = {}
    for pr in proofs:
        for name, r in pr.closest.items():
            if name not in out or r.distance_m < out[name].distance_m:
                out[name] = r
    return {name: out.get(name, ScenarioResult(name, math.inf, 0, 0, 0.0, 0, "")) for name in SCENARIOS}


def plan_structure_problems(show: Show, plan: ContingencyPlan) -> list[str]:
    """What is wrong with the plan's layout, one line each (empty when it tiles the show correctly).

    Args:
        show: the compiled show.
        plan: its plan.
    """
    out = []
    seg = show.segments
    for k, dep in enumerate(plan.departures):
        if not 0 <= dep.shape < len(plan.shapes):
            out.append(f"departure {k} names shape {dep.shape}, which is not there")
            continue
        sh = plan.shapes[dep.shape]
        if sh.kind != dep.kind:
            out.append(f"departure {k} ({dep.kind}) flies a shape of kind {sh.kind!r}")
        if len(sh.waypoints) != show.n_drones or len(sh.offsets) != show.n_drones:
            out.append(f"departure {k}'s routes are for {len(sh.waypoints)} drones, not {show.n_drones}")
            continue
        end = sh.waypoints[:, -1]
        if dep.kind == "return" and np.any(np.abs(end - show.home) > 1e-6):
            i = int(np.argmax(np.abs(end - show.home).max(axis=1)))
            out.append(f"departure {k}: drone {i + 1}'s return route ends off its pad")
        if np.any(np.abs(end[:, 2]) > 1e-6):
            i = int(np.argmax(np.abs(end[:, 2])))
            out.append(f"departure {k}: drone {i + 1}'s {dep.kind} route ends {end[i, 2]:.2f} m above the ground")
    if out:
        return out
    for kind in ROUTE_KINDS:
        ws = plan.windows(kind)
        if ws[0].abort_from_s > seg.takeoff_end_s + 1e-6:
            out.append(f"{kind} windows: the plan starts at {ws[0].abort_from_s:.2f} s, after the take-off ends at "
                       f"{seg.takeoff_end_s:.2f} s")
        if ws[-1].abort_to_s < seg.landing_start_s - 1e-6:
            out.append(f"{kind} windows: the plan ends at {ws[-1].abort_to_s:.2f} s, before the landing starts at "
                       f"{seg.landing_start_s:.2f} s")
        for k, w in enumerate(ws):
            if k and abs(w.abort_from_s - ws[k - 1].abort_to_s) > 1e-9:
                out.append(f"{kind} window {k + 1} opens at {w.abort_from_s:.2f} s, not where window {k} closes "
                           f"({ws[k - 1].abort_to_s:.2f} s)")
            for i, p in enumerate(w.picks.tolist()):
                dep = plan.departures[p]
                if dep.kind != kind:
                    out.append(f"{kind} window {k + 1}: drone {i + 1} picks a {dep.kind} departure")
                    break
                if dep.depart_s < w.abort_to_s - 1e-9:
                    out.append(f"{kind} window {k + 1}: drone {i + 1} departs at {dep.depart_s:.2f} s, before the "
                               f"window's last abort instant {w.abort_to_s:.2f} s")
                    break
    return out
