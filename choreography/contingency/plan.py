"""Building the plan: departures with their routes proven one drone at a time, then windows that pick them.

*Departures.* Candidate instants are the end of the take-off, every instant
the whole fleet is at rest between phases, instants cutting the rest into
stretches of at most `window_s`, and the start of the landing. At each, for
each kind, the route shape of `routes` is built and every drone's route
proven alone among the others flying the show (`proof.prove_departure`).
Where some drones' routes fail, those drones step out further or take another
layer (up to `_REPAIRS` rounds, each a new shape), and for return home two
slow variants are tried as well: above everything the show flies from there
on, landing after the show; and waiting beside the formation on its far side
until the show has landed. Each proven (shape, instant) is an option for the
drones it works for.

*Windows.* The abort instants between two candidate instants form a window.
Each drone picks the earliest option at or after the window's end that works
for it (a drone that cannot leave yet keeps flying the show: proven), within
`max_delay_s` of the window's start. Then every drone aborting in the window
at once, each on its pick, is proven (`proof.prove_fleet`); a pair that comes
too close sends one of its drones to its next option, a few rounds. A drone
with no option in reach fails the compile, naming it, the window and the
closest pair. The landing's start always works (every drone hovers over its
own pad) so each drone's options end there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import ContingencyError
from ..showfile.model import Show
from ..showfile.plan import ROUTE_KINDS, ContingencyPlan, PlanWindow, RouteDeparture, RouteShape
from ..source import VehicleLimits
from .descent import descent_risk
from .proof import (SCENARIOS, DepartureProof, Failure, Nominal, WindowProof, failure_message, merge_closest,
                    prove_departure, prove_fleet, window_single)
from .routes import Departure, RouteOptions, ShapeError, landing_shape, return_shape

_REPAIRS = 2
"""Rounds of per-drone repair of a departure's shape."""
_FLEET_ROUNDS = 8
"""Rounds of sending a drone of a too-close pair to its next option, per window."""


@dataclass(frozen=True)
class PlanOptions:
    """What the plan must achieve (the show source's `[safety]` contingency keys)."""

    separation_m: float
    """`safety.contingency_separation`: clearance every route keeps, m."""
    window_s: float = 5.0
    """`safety.contingency_window`: longest window, s (the longest wait before a departure where routes
    prove at once)."""
    max_delay_s: float = 60.0
    """`safety.contingency_delay`: longest wait any abort instant may have, s."""
    descent_speed_mps: float = 1.0
    """`safety.descent_speed`: descent rate of a safety descent without GPS, m/s."""
    descent_drift_mps: float = 0.2
    """`safety.descent_drift`: horizontal drift speed assumed for it, m/s."""
    descent_resolution_s: float = 2.5
    """Spacing of the abort instants the descent check covers, s."""


@dataclass
class _Option:
    """A proven departure: a shape flown from an instant, and which drones it works for."""

    index: int
    """Index in the plan's departures."""
    proof: DepartureProof


def plan_contingency(show: Show, options: PlanOptions, on_progress: Callable[[float], None] | None = None,
                     trace: list[tuple[str, float, str]] | None = None) -> ContingencyPlan:
    """Compile and prove the contingency plan of a show.

    Args:
        show: the compiled show (its `contingency` is ignored).
        options: what the plan must achieve.
        on_progress: optional callback with the fraction done.
        trace: optional list that receives (kind, instant, what happened there).

    Returns:
        The plan.

    Raises:
        ContingencyError: some drone has no proven route within `max_delay_s` of some abort instant.
    """
    seg = show.segments
    lim = show.limits
    opt = RouteOptions(options.separation_m, show.min_altitude_m, show.geofence.performance_m,
                       VehicleLimits(lim.max_speed_xy_mps, lim.max_speed_up_mps, lim.max_speed_down_mps,
                                     lim.max_accel_mps2, lim.max_jerk_mps3, lim.endurance_s))
    _check_pads(show, options.separation_m)
    nominal = Nominal(show)
    instants = departure_instants(nominal, seg.takeoff_end_s, seg.landing_start_s, options.window_s)
    shapes: list[RouteShape] = []
    departures: list[RouteDeparture] = []
    tables: dict[str, list[PlanWindow]] = {}
    proofs: list[WindowProof] = []
    progress = on_progress or (lambda frac: None)
    for kk, kind in enumerate(ROUTE_KINDS):
        cache: dict[bytes, list[int]] = {}
        at: list[list[_Option]] = []
        for k, d in enumerate(instants):
            progress((kk + 0.7 * k / len(instants)) / 2)
            found = _options(nominal, show, opt, kind, d, shapes, departures, cache, trace)
            at.append(found)
        windows = []
        opened = 0.0
        for k, d in enumerate(instants):
            progress((kk + 0.7 + 0.3 * k / len(instants)) / 2)
            got = _window(nominal, kind, len(windows), opened, d, instants, at, k, departures, shapes, options)
            if isinstance(got, str):
                if trace is not None:
                    trace.append((kind, d, f"window: {got}"))
                if k + 1 < len(instants) and instants[k + 1] - opened <= options.max_delay_s + 1e-9:
                    continue                                    # these abort instants wait for the next one
                raise ContingencyError(f"contingency plan: {got} (safety.contingency_separation = "
                                       f"{options.separation_m:g} m, contingency_delay = {options.max_delay_s:g} s): "
                                       "space the formation out, give the transition more time or raise "
                                       "safety.contingency_delay")
            window, proof = got
            if windows and np.array_equal(windows[-1].picks, window.picks) and not proof.failures:
                windows[-1] = PlanWindow(windows[-1].abort_from_s, d, window.picks)     # same picks: one window
                proofs[-1] = _merged(proofs[-1], proof)
            else:
                windows.append(window)
                proofs.append(proof)
            opened = d
        tables[kind] = windows
    progress(1.0)
    risk = descent_risk(show, nominal, options.separation_m, options.descent_speed_mps, options.descent_drift_mps,
                        options.descent_resolution_s)
    closest = merge_closest(proofs)
    used = sorted({int(p) for ws in tables.values() for w in ws for p in w.picks})
    remap = {old: new for new, old in enumerate(used)}
    keep_shapes = sorted({departures[k].shape for k in used})
    shape_map = {old: new for new, old in enumerate(keep_shapes)}
    final_deps = tuple(RouteDeparture(departures[k].kind, departures[k].depart_s, shape_map[departures[k].shape])
                       for k in used)
    final = {kind: tuple(PlanWindow(w.abort_from_s, w.abort_to_s, np.array([remap[int(p)] for p in w.picks]))
                         for w in ws) for kind, ws in tables.items()}
    return ContingencyPlan(options.separation_m, options.window_s, options.descent_speed_mps,
                           options.descent_drift_mps, final_deps, final["return"], final["landing"],
                           tuple(shapes[s] for s in keep_shapes), tuple(closest[s] for s in SCENARIOS), tuple(risk),
                           options.descent_resolution_s)


def _merged(a: WindowProof, b: WindowProof) -> WindowProof:
    """Two consecutive windows' proofs as one (the closest of each scenario)."""
    out = WindowProof(a.window)
    for name in set(a.closest) | set(b.closest):
        ra, rb = a.closest.get(name), b.closest.get(name)
        best = min((r for r in (ra, rb) if r is not None), key=lambda r: r.distance_m)
        out.closest[name] = best
    return out


def _check_pads(show: Show, separation_m: float) -> None:
    from scipy.spatial import cKDTree

    if show.n_drones < 2:
        return
    d, idx = cKDTree(show.home[:, :2]).query(show.home[:, :2], k=2)
    i = int(np.argmin(d[:, 1]))
    if d[i, 1] < separation_m - 1e-9:
        j = int(idx[i, 1])
        raise ContingencyError(f"contingency plan: pads {min(i, j) + 1} and {max(i, j) + 1} are {d[i, 1]:.2f} m "
                               f"apart, closer than safety.contingency_separation = {separation_m:g} m: drones "
                               "landing on them together would come too close; space the pads out")


def departure_instants(nominal: Nominal, takeoff_end_s: float, landing_start_s: float, window_s: float) -> list[float]:
    """The candidate departure instants, sorted (module docstring).

    Args:
        nominal: the show as a fleet.
        takeoff_end_s: end of the take-off, s.
        landing_start_s: start of the landing, s.
        window_s: longest window, s.
    """
    rest = _rest_instants(nominal, takeoff_end_s, landing_start_s)
    anchors = sorted({takeoff_end_s, landing_start_s, *rest})
    out = [anchors[0]]
    for a, b in zip(anchors[:-1], anchors[1:]):
        n = max(1, math.ceil((b - a) / window_s - 1e-9))
        out += [a + (b - a) * m / n for m in range(1, n + 1)]
    return out


def _rest_instants(nominal: Nominal, t0: float, t1: float) -> list[float]:
    """Breaks inside (t0, t1) at which every drone is at rest (phase boundaries, holds' ends)."""
    if not nominal.shared:
        return []
    b = nominal.breaks
    c = nominal.coeffs                                          # (C, P, N, 3)
    moving = np.any(np.abs(c[:-1]) > 0.0, axis=(0, 2, 3))       # (P,) pieces in which something moves
    out = []
    for k in range(1, len(b) - 1):
        if not (t0 < b[k] < t1):
            continue
        if not moving[k - 1] or not moving[k]:
            out.append(float(b[k]))
            continue
        _, v, a = nominal.state(float(b[k]))
        if np.abs(v).max() < 1e-9 and np.abs(a).max() < 1e-9:
            out.append(float(b[k]))
    return out


def _options(nominal: Nominal, show: Show, opt: RouteOptions, kind: str, d: float, shapes: list[RouteShape],
             departures: list[RouteDeparture], cache: dict[bytes, list[int]],
             trace: list | None) -> list[_Option]:
    """The proven departures at one instant for one kind (possibly several shapes, each for some drones)."""
    p, v, a = nominal.state(d)
    dep = Departure(d, p, v, a, lambda t: nominal.state(t, 4), lambda ts: nominal.states(ts, 4))
    n = show.n_drones
    out: list[_Option] = []
    covered = np.zeros(n, dtype=bool)

    def add(shape_index: int, limits: bool) -> DepartureProof:
        pr = prove_departure(nominal, kind, d, shapes[shape_index], opt.separation_m, limits=limits)
        if pr.ok.any():
            departures.append(RouteDeparture(kind, d, shape_index))
            out.append(_Option(len(departures) - 1, pr))
            covered[:] |= pr.ok
        return pr

    def note(what: str) -> None:
        if trace is not None:
            trace.append((kind, d, what))

    key = np.round(np.concatenate([p, v, a]), 9).tobytes()
    for s in cache.get(key, []):                                # a held formation: its shapes again
        add(s, limits=True)                                     # (a glide may now ride the next transition)
    if covered.all():
        note("proven")
        return out
    extra = np.zeros(n)
    bias = np.zeros(n, dtype=int)
    last = ""
    for attempt in range(_REPAIRS + 1):
        try:
            shape = _build(kind, dep, show.home, opt, extra, bias)
        except ShapeError as exc:
            last = f"{kind} route: {exc}"
            break
        shapes.append(shape)
        pr = add(len(shapes) - 1, limits=True)
        if pr.ok.any() and dep.at_rest:
            cache.setdefault(key, []).append(len(shapes) - 1)
        if covered.all() or pr.limit_failures:
            last = pr.limit_failures[0] if pr.limit_failures else last
            break
        failed = [f for f in pr.failures if not covered[f.drone]]
        if not failed:
            break
        last = failure_message(failed[0], -1, None)
        if len({f.drone for f in failed}) > max(3, n // 4):
            break                                               # not a few drones to repair
        for f in failed:
            if kind == "landing" or f.where == "join":
                extra[f.drone] += 1
            else:
                bias[f.drone] += 2 if attempt % 2 == 0 else -2
                extra[f.drone] += 0.5
    if kind == "return" and not covered.all():
        # Slower variants, out of the show's way by construction (module docstring).
        for variant in ("high", "wait"):
            try:
                shape = _late(nominal, show, opt, dep, variant)
            except ShapeError as exc:
                last = f"return route ({variant}): {exc}"
                continue
            if shape is None:
                continue
            shapes.append(shape)
            add(len(shapes) - 1, limits=True)
            if covered.all():
                break
    note("proven" if covered.all() else f"{int(covered.sum())} of {n} drones can leave here; {last}")
    return out


def _build(kind: str, dep: Departure, pads: np.ndarray, opt: RouteOptions, extra: np.ndarray,
           bias: np.ndarray) -> RouteShape:
    if kind == "return":
        return return_shape(dep, pads, opt, extra_step=extra, layer_bias=bias)
    return landing_shape(dep, pads, opt, extra_step=extra)


def _late(nominal: Nominal, show: Show, opt: RouteOptions, dep: Departure, variant: str) -> RouteShape | None:
    """A slow return-home shape (`high` or `wait`) that keeps out of the show's way; None if impossible."""
    seg = show.segments
    if variant == "high":
        g = nominal.global_set
        _, hi = g.boxes()
        busy = (g.t[1:] > dep.t_s) & (g.t[:-1] < seg.end_s)
        floor = float(hi[busy][..., 2].max()) + opt.clear_m if busy.any() else opt.min_altitude_m
        if floor > opt.zone_m[2] - 0.5 * opt.separation_m:
            return None
        return return_shape(dep, show.home, opt, floor_m=floor, descend_at_s=seg.end_s,
                            layer_step_m=1.05 * opt.separation_m)
    return return_shape(dep, show.home, opt, away=True, cross_at_s=seg.end_s, layer_step_m=1.05 * opt.separation_m)


def _window(nominal: Nominal, kind: str, index: int, opened: float, closes: float, instants: list[float],
            at: list[list[_Option]], k0: int, departures: list[RouteDeparture], shapes: list[RouteShape],
            options: PlanOptions) -> tuple[PlanWindow, WindowProof] | str:
    """Each drone's pick for the abort instants (opened, closes], the fleet proven; or why it cannot be."""
    n = len(nominal.show.trajectories)
    # Per drone, the options in time order that work for it, within the delay.
    choices: list[list[_Option]] = [[] for _ in range(n)]
    reach = opened + options.max_delay_s
    for k in range(k0, len(instants)):
        if instants[k] > reach + 1e-9 and k > k0:
            break
        for o in at[k]:
            for i in np.nonzero(o.proof.ok)[0]:
                choices[i].append(o)
    missing = [i for i in range(n) if not choices[i]]
    if missing:
        i = missing[0]
        return f"{kind} window {index} (abort instants {opened:.1f}-{closes:.1f} s): drone {i + 1}: " \
               + _why(i, at, k0, instants, reach, kind)
    slot = [0] * n
    proof = None
    tried: list[np.ndarray] = []
    for _ in range(_FLEET_ROUNDS + 1):
        picks = np.array([choices[i][slot[i]].index for i in range(n)])
        got = _fleet(nominal, kind, index, opened, closes, picks, choices, departures, shapes, options)
        if not isinstance(got, WindowProof):
            return got
        proof = got
        tried.append(picks)
        if not proof.failures:
            return PlanWindow(opened, closes, picks), proof
        if not _delay_pairs(proof.failures, picks, choices, slot, departures):
            break
    # Mixed picks would not do: the whole fleet waits for the first instant every drone can leave from.
    for k in range(k0, len(instants)):
        if instants[k] > reach + 1e-9:
            break
        whole = next((o for o in at[k] if o.proof.ok.all()), None)   # one shape for every drone
        if whole is None:
            continue
        picks = np.full(n, whole.index)
        if any(np.array_equal(picks, t) for t in tried):
            continue
        got = _fleet(nominal, kind, index, opened, closes, picks, choices, departures, shapes, options)
        if isinstance(got, WindowProof) and not got.failures:
            return PlanWindow(opened, closes, picks), got
        if isinstance(got, WindowProof):
            proof = got
    f = proof.failures[0]
    return failure_message(f, index, PlanWindow(opened, closes, picks)) + \
        "; no departure in reach clears the pair"


def _fleet(nominal: Nominal, kind: str, index: int, opened: float, closes: float, picks: np.ndarray, choices,
           departures: list[RouteDeparture], shapes: list[RouteShape], options: PlanOptions) -> WindowProof:
    """The fleet scenario of one set of picks, with the single scenario taken from the picks' proofs."""
    window = PlanWindow(opened, closes, picks)
    proof = prove_fleet(nominal, kind, index, window, departures, shapes, options.separation_m)
    if not proof.failures:
        single = {o.index: o.proof for opts in choices for o in opts}
        window_single(index, window, departures, single, kind, proof)
    return proof


def _delay_pairs(failures: list[Failure], picks: np.ndarray, choices, slot: list[int],
                 departures: list[RouteDeparture]) -> bool:
    """Send a drone of each too-close pair to a later option; whether any moved.

    A drone on its route that meets one still flying the show leaves no earlier than that one (the show
    against the show is proven); two on their routes: the one that left first waits.
    """
    moved = False
    for f in failures:
        a, b = f.drone, f.other
        da, db = departures[int(picks[a])].depart_s, departures[int(picks[b])].depart_s
        on_route = {a: f.t_s >= da, b: f.t_s >= db}
        if on_route[a] != on_route[b]:
            mover, floor = (a, db) if on_route[a] else (b, da)
        else:
            mover, floor = (a, da + 1e-9) if da <= db else (b, db + 1e-9)
        for s in range(slot[mover] + 1, len(choices[mover])):
            if departures[choices[mover][s].index].depart_s >= floor - 1e-9:
                slot[mover] = s
                moved = True
                break
    return moved


def _why(i: int, at: list[list[_Option]], k0: int, instants: list[float], reach: float, kind: str) -> str:
    """Why drone i has no option in reach: its closest failure at the first instant tried."""
    for k in range(k0, len(instants)):
        if instants[k] > reach + 1e-9 and k > k0:
            break
        for o in at[k]:
            fails = [f for f in o.proof.failures if f.drone == i]
            if fails:
                f = min(fails, key=lambda x: x.distance_m)
                return (f"its {kind} route from {instants[k]:.1f} s ({f.where}) comes within {f.distance_m:.2f} m "
                        f"of drone {f.other + 1} at t={f.t_s:.2f} s, and no departure up to {reach:.1f} s clears it")
    return f"no {kind} route could be built from any instant up to {reach:.1f} s"
