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

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import ContingencyError
from ..showfile.model import Show
from ..showfile.plan import ROUTE_KINDS, ContingencyPlan, PlanWindow, RouteDeparture, RouteShape
from ..source import VehicleLimits
from .descent import descent_risk
from .clearance import GROUND_Z_M
from .proof import (SCENARIOS, DepartureProof, Failure, Nominal, WindowProof, failure_message, merge_closest,
                    prove_departure, prove_fleet, window_single)
from .routes import (BACKUP_GPS_ERROR_M, Departure, RouteOptions, ShapeError, StepOutError, landing_shape,
                     return_shape)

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
    gps_error_m: float = BACKUP_GPS_ERROR_M
    """Backup-GPS error a return home allows for (it is what an RTK-lost drone flies on), m."""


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
                                     lim.max_accel_mps2, lim.max_jerk_mps3, lim.endurance_s),
                       gps_error_m=options.gps_error_m)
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
                                       "safety.contingency_delay", span_s=(opened, d))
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
    """Two consecutive windows with the same picks as one: the later one's proof, under the earlier's index.

    The merged window's fleet scenario starts at its last abort instant, which is where the later window's
    proof starts (the earlier one's also covers show time every drone spends on the show, which the show's
    own proof covers); the single scenario is the picks' and so the same. This is exactly what `validate`
    computes for the merged window, so both print the same closest approaches.
    """
    out = WindowProof(a.window)
    out.closest = {name: dataclasses.replace(r, window=a.window) for name, r in b.closest.items()}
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
        except StepOutError as exc:
            raise ContingencyError(_rtk_message(show, d, p, exc, opt), span_s=(d, d)) from None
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
        # Slower variants, out of the show's way by construction (module docstring): each holds (over the
        # pad, or beside the formation) only until the rest of its route is clear of the show, and
        # until the show has landed only where it never is.
        for variant in ("high", "wait"):
            try:
                shape = _late(nominal, show, opt, dep, variant)
            except ShapeError as exc:
                last = f"return route ({variant}): {exc}"
                continue
            if shape is None:
                continue
            for at_s in _hold_ends(nominal, shape, d, _HELD_LEG[variant], ~covered, opt.separation_m):
                try:
                    early = _late(nominal, show, opt, dep, variant, until_s=at_s)
                except ShapeError:
                    continue
                if early is None:
                    continue
                shapes.append(early)
                add(len(shapes) - 1, limits=True)
                if covered.all():
                    break
            if covered.all():
                break
            shapes.append(shape)
            add(len(shapes) - 1, limits=True)
            if covered.all():
                break
    note("proven" if covered.all() else f"{int(covered.sum())} of {n} drones can leave here; {last}")
    return out


def _rtk_message(show: Show, t_s: float, p: np.ndarray, exc: StepOutError, opt: RouteOptions) -> str:
    """Why the show cannot survive RTK loss at `t_s`: the formation, the step-out short of what is needed,
    and the spacing that would survive it without one."""
    where = "the show"
    for f in show.formations:
        if f.at_s - 1e-9 <= t_s <= f.at_s + f.hold_s + 1e-9:
            where = f"formation {f.name!r}"
            break
        if t_s < f.at_s:
            where = f"the transition to formation {f.name!r}"
            break
    from scipy.spatial import cKDTree

    spacing = float(cKDTree(p).query(p, k=2)[0][:, 1].min()) if len(p) > 1 else math.inf
    return (f"contingency plan: {where} at t={t_s:.1f} s cannot survive RTK loss: {exc} (separation "
            f"{opt.separation_m:g} m + backup GPS error {opt.gps_error_m:g} m) and the performance zone "
            f"{list(opt.zone_m)} m leaves no more room; drones {spacing:.2f} m apart there would need "
            f"{opt.separation_m + opt.gps_error_m:.2f} m spacing to survive it in place: space the formation out "
            "or move it away from the zone's edge")


def _build(kind: str, dep: Departure, pads: np.ndarray, opt: RouteOptions, extra: np.ndarray,
           bias: np.ndarray) -> RouteShape:
    if kind == "return":
        return return_shape(dep, pads, opt, extra_step=extra, layer_bias=bias)
    return landing_shape(dep, pads, opt, extra_step=extra)


def _late(nominal: Nominal, show: Show, opt: RouteOptions, dep: Departure, variant: str,
          until_s: float | None = None) -> RouteShape | None:
    """A slow return-home shape (`high` or `wait`) that keeps out of the show's way; None if impossible.

    Its hold (over the pad at the high layer, or beside the formation) lasts until `until_s` (default:
    the show's end).
    """
    seg = show.segments
    until = seg.end_s if until_s is None else until_s
    if variant == "high":
        g = nominal.global_set
        _, hi = g.boxes()
        busy = (g.t[1:] > dep.t_s) & (g.t[:-1] < seg.end_s)
        floor = float(hi[busy][..., 2].max()) + opt.clear_m if busy.any() else opt.min_altitude_m
        if floor > opt.zone_m[2] - 0.5 * opt.separation_m:
            return None
        return return_shape(dep, show.home, opt, floor_m=floor, descend_at_s=until,
                            layer_step_m=1.05 * opt.separation_m)
    return return_shape(dep, show.home, opt, away=True, cross_at_s=until, layer_step_m=1.05 * opt.separation_m)


_HELD_LEG = {"high": "descent", "wait": "over the pad"}
"""The leg each slow variant holds back."""
_HOLD_QUANTUM_S = 0.5
"""Hold ends are rounded up to multiples of this, s (drones whose ends round alike share a shape)."""
_HOLD_SHAPES = 3
"""Most distinct hold ends tried per slow variant and departure before the hold until the show's end."""


def _hold_ends(nominal: Nominal, shape: RouteShape, depart_s: float, leg_name: str, drones: np.ndarray,
               separation_m: float) -> list[float]:
    """Show times (ascending, at most `_HOLD_SHAPES`) at which the drones' held leg may start.

    For each drone in `drones` (bool (N,)), the earliest instant at or after its natural start from which
    the rest of its route (the held leg and those after it, flown as the shape flies them) stays
    `separation_m` clear of the boxes holding every other airborne drone's show path over each proof
    step, over the whole time the rest takes: its column (or crossing) is clear then. Only a choice of
    candidates: the departure's proof decides (a box test is conservative, never a proof of its own).
    Instants at or after the show's end are left out (the hold until the end covers them).
    """
    names = [leg.name for leg in shape.legs]
    if leg_name not in names:
        return []
    k = names.index(leg_name)
    legs = shape.legs
    natural = legs[k - 1].t0_s + legs[k - 1].duration_s if k else shape.glide_s + shape.join_s
    rest_s = shape.duration_s - legs[k].t0_s                    # the held leg and the ones after it
    g = nominal.global_set
    lo, hi = g.boxes()
    t0 = depart_s + natural
    end = float(nominal.show.segments.end_s)
    steps = np.nonzero((g.t[1:] > t0) & (g.t[:-1] < end))[0]
    out = set()
    blo, bhi = lo[steps], hi[steps]                              # (S, N, 3)
    airborne = bhi[..., 2] > GROUND_Z_M
    lo_axes, hi_axes = np.moveaxis(blo, -1, 0).copy(), np.moveaxis(bhi, -1, 0).copy()     # (3, S, N) each
    for i in np.nonzero(drones)[0]:
        pts = _polyline_points(shape.waypoints[i, k:], 0.5)
        half = 0.25                                             # the points are at most 0.5 m apart
        plo, phi = pts.min(axis=0) - separation_m - half, pts.max(axis=0) + separation_m + half
        near = airborne.copy()                                  # boxes overlapping the route's, axis by axis
        for x in range(3):
            near &= (hi_axes[x] >= plo[x]) & (lo_axes[x] <= phi[x])
        near[:, i] = False
        blocked = np.zeros(len(steps), dtype=bool)
        ss, jj = np.nonzero(near)
        for c0 in range(0, len(ss), 1024):
            sl = slice(c0, c0 + 1024)
            b_lo, b_hi = blo[ss[sl], jj[sl]][:, None], bhi[ss[sl], jj[sl]][:, None]        # (M, 1, 3)
            gap = np.maximum(0.0, np.maximum(b_lo - pts[None], pts[None] - b_hi))          # (M, P, 3)
            hit = np.einsum("mpx,mpx->mp", gap, gap).min(axis=1) < (separation_m + half) ** 2
            blocked[ss[sl][hit]] = True
        tc = t0
        for s_idx in np.nonzero(blocked)[0]:
            a, b = g.t[steps[s_idx]], g.t[steps[s_idx] + 1]
            if b > tc and a < tc + rest_s:
                tc = float(b)
        if tc < end - 1e-9:
            out.add(math.ceil((tc - 1e-9) / _HOLD_QUANTUM_S) * _HOLD_QUANTUM_S)
    return sorted(out)[:_HOLD_SHAPES]


def _polyline_points(points: np.ndarray, spacing_m: float) -> np.ndarray:
    """Points along a polyline (L, 3) no more than `spacing_m` apart, ends included: (P, 3)."""
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / spacing_m))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.concatenate(out)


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
        return f"{kind} window {index + 1} (abort instants {opened:.1f}-{closes:.1f} s): drone {i + 1}: " \
               + _why(i, at, k0, instants, reach, kind)
    proven: dict[bytes, WindowProof] = {}                   # the fleet proofs of the picks tried
    last: list = [None, None]                               # the last picks proven and their proof

    def fleet(picks: np.ndarray) -> WindowProof | str:
        got = proven.get(picks.tobytes())
        if got is None:
            got = _fleet(nominal, kind, index, opened, closes, picks, choices, departures, shapes, options)
            if isinstance(got, WindowProof):
                proven[picks.tobytes()] = got
        if isinstance(got, WindowProof):
            last[:] = [picks, got]
        return got

    def rounds(same_shape: bool) -> tuple[PlanWindow, WindowProof] | str | None:
        slot = [0] * n
        for _ in range(_FLEET_ROUNDS + 1):
            picks = np.array([choices[i][slot[i]].index for i in range(n)])
            got = fleet(picks)
            if not isinstance(got, WindowProof):
                return got
            if not got.failures:
                return PlanWindow(opened, closes, picks), got
            if not _delay_pairs(got.failures, picks, choices, slot, departures, same_shape):
                break
        return None

    # Rounds that put a same-instant pair on one shape (or delay one of them) ...
    if (done := rounds(True)) is not None:
        return done
    # ... else the whole fleet waits for the first instant every drone can leave from ...
    for k in range(k0, len(instants)):
        if instants[k] > reach + 1e-9:
            break
        whole = next((o for o in at[k] if o.proof.ok.all()), None)   # one shape for every drone
        if whole is None:
            continue
        picks = np.full(n, whole.index)
        if picks.tobytes() in proven:
            continue
        got = fleet(picks)
        if isinstance(got, WindowProof) and not got.failures:
            return PlanWindow(opened, closes, picks), got
    # ... else rounds that only delay (the one that left first waits), which clear some fleets the shape
    # sharing does not.
    if (done := rounds(False)) is not None:
        return done
    picks, proof = last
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
                 departures: list[RouteDeparture], same_shape: bool = True) -> bool:
    """Send a drone of each too-close pair to another option; whether any moved.

    A drone on its route that meets one still flying the show leaves no earlier than that one (the show
    against the show is proven). Two on their routes from different instants: the one that left first
    waits. Two on their routes from the same instant but on different shapes (a repair shape beside the
    instant's first one: their glides and legs are timed differently, so the pair keeps no proven spacing)
    share a shape where one of them can fly the other's, the one on the pick fewer drones fly moving over;
    failing that, that one waits. Drones on one shape move rigidly out of the formation, so the fleet is
    best kept on as few shapes as possible. Without `same_shape`, only the rule of different instants applies
    (the one that left first, or the lower-numbered one, waits).
    """
    moved = False
    picks = picks.astype(int)                                   # a copy: the caller keeps the round's picks
    share = np.bincount(picks, minlength=len(departures))
    done: set[int] = set()
    for f in failures:
        a, b = f.drone, f.other
        if a in done or b in done:
            continue                                            # switched shape this round already
        pa, pb = int(picks[a]), int(picks[b])
        da, db = departures[pa].depart_s, departures[pb].depart_s
        on_route = {a: f.t_s >= da, b: f.t_s >= db}
        if on_route[a] != on_route[b]:
            mover, floor = (a, db) if on_route[a] else (b, da)
        elif same_shape and abs(da - db) <= 1e-9 and pa != pb:
            # The drone on the less shared pick first (then the higher-numbered one).
            order = sorted((a, b), key=lambda i: (share[int(picks[i])], -i))
            switched = False
            for mover, other in (order, order[::-1]):
                s_same = next((s for s, o in enumerate(choices[mover]) if o.index == int(picks[other])), None)
                if s_same is not None:
                    slot[mover] = s_same
                    share[int(picks[mover])] -= 1
                    picks[mover] = picks[other]
                    share[int(picks[other])] += 1
                    done.add(mover)
                    moved = switched = True
                    break
            if switched:
                continue
            mover, floor = order[0], da + 1e-9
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
