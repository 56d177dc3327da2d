"""Building the plan: departure instants, a pair of route shapes for each, proven, or the next instant.

Departure instants are the end of the take-off, every instant the whole
fleet is at rest between phases, the instants that cut the rest into stretches
of at most `window_s`, and the start of the landing. An abort instant flies
the show until the next departure instant whose routes are proven; so
windows are (previous departure, departure]. Where the fleet is at rest in
one place (a held formation) every departure shares the same pair of shapes.

For each departure: build the return and landing shapes (`routes`), prove
them (`proof`); where a scenario refutes a drone's route, that drone steps out
further or takes another layer (up to `_REPAIRS` rounds); where that fails
too, the departure is dropped and its abort instants wait for the next one.
A window whose wait would exceed `max_delay_s` fails the compile, naming the
drone, the window and the closest pair. The landing's start always works
(every drone hovers over its own pad) so the plan always ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import ContingencyError
from ..showfile.model import Show
from ..showfile.plan import ROUTE_KINDS, ContingencyPlan, PlanWindow, RouteShape
from ..source import VehicleLimits
from .descent import descent_risk
from .proof import SCENARIOS, Nominal, WindowProof, failure_message, merge_closest, prove_window
from .routes import Departure, RouteOptions, ShapeError, landing_shape, return_shape

_REPAIRS = 3
"""Rounds of per-drone repair before a departure is dropped."""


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
    descent_drift_mps: float = 0.5
    """`safety.descent_drift`: horizontal drift speed assumed for it, m/s."""
    descent_resolution_s: float = 2.5
    """Spacing of the abort instants the descent check covers, s."""


def plan_contingency(show: Show, options: PlanOptions, on_progress: Callable[[float], None] | None = None,
                     trace: list[tuple[str, float, str]] | None = None) -> ContingencyPlan:
    """Compile and prove the contingency plan of a show.

    Args:
        show: the compiled show (its `contingency` is ignored).
        options: what the plan must achieve.
        on_progress: optional callback with the fraction done.
        trace: optional list that receives (kind, departure instant, `proven` or why it was dropped).

    Returns:
        The plan.

    Raises:
        ContingencyError: some abort instant has no proven route within `max_delay_s`.
    """
    seg = show.segments
    lim = show.limits
    opt = RouteOptions(options.separation_m, show.min_altitude_m, show.geofence.performance_m,
                       VehicleLimits(lim.max_speed_xy_mps, lim.max_speed_up_mps, lim.max_speed_down_mps,
                                     lim.max_accel_mps2, lim.max_jerk_mps3, lim.endurance_s))
    _check_pads(show, options.separation_m)
    nominal = Nominal(show)
    departures = departure_instants(nominal, seg.takeoff_end_s, seg.landing_start_s, options.window_s)
    shapes: list[RouteShape] = []
    tables: dict[str, list[PlanWindow]] = {}
    proofs: list[WindowProof] = []
    steps = 2 * len(departures)
    for kk, kind in enumerate(ROUTE_KINDS):
        cache: dict[bytes, list[int]] = {}
        windows: list[PlanWindow] = []
        opened = 0.0
        for k, d in enumerate(departures):
            if on_progress is not None:
                on_progress((kk * len(departures) + k) / steps)
            window = PlanWindow(opened, d, d, -1)
            got = _depart(nominal, show, opt, kind, window, len(windows), shapes, cache)
            if trace is not None:
                trace.append((kind, d, "proven" if isinstance(got, WindowProof) else got))
            if isinstance(got, WindowProof):
                windows.append(PlanWindow(opened, d, d, got.shape))
                proofs.append(got)
                opened = d
                continue
            if d - opened > options.max_delay_s or k == len(departures) - 1:
                raise ContingencyError(
                    f"contingency plan: {got}; no {kind} route within {options.max_delay_s:g} s of waiting clears "
                    f"it (safety.contingency_separation = {options.separation_m:g} m): space the formation out, "
                    "give the transition more time or raise safety.contingency_delay")
        tables[kind] = windows
    if on_progress is not None:
        on_progress(1.0)
    risk = descent_risk(show, nominal, options.separation_m, options.descent_speed_mps, options.descent_drift_mps,
                        options.descent_resolution_s)
    closest = merge_closest(proofs)
    return ContingencyPlan(options.separation_m, options.window_s, options.descent_speed_mps,
                           options.descent_drift_mps, tuple(tables["return"]), tuple(tables["landing"]),
                           tuple(shapes), tuple(closest[s] for s in SCENARIOS), tuple(risk),
                           options.descent_resolution_s)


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


def _depart(nominal: Nominal, show: Show, opt: RouteOptions, kind: str, window: PlanWindow, index: int,
            shapes: list[RouteShape], cache: dict[bytes, list[int]]) -> WindowProof | str:
    """Find a proven shape of one kind for one departure; the proof (its `shape` set), or why not."""
    d = window.depart_s
    p, v, a = nominal.state(d)
    dep = Departure(d, p, v, a, lambda t: nominal.state(t, 4))
    key = np.round(np.concatenate([p, v, a]), 9).tobytes()
    last = "no route shape could be built"
    for s_i in cache.get(key, []):                              # the same formation at rest: its shapes
        pr = prove_window(nominal, kind, index, window, shapes[s_i], opt.separation_m, fleet=False, limits=False)
        if pr.passed:
            pr.shape = s_i
            return pr
        last = failure_message(pr.failures[0], index, window) if pr.failures else last
    n = show.n_drones
    extra = np.zeros(n)
    bias = np.zeros(n, dtype=int)
    step = None                                                 # the default layer spacing
    what = "return home" if kind == "return" else "safety landing"
    for attempt in range(_REPAIRS + 1):
        try:
            shape = _build(kind, dep, show.home, opt, extra, bias, step)
        except ShapeError as exc:
            last = f"window {index} (departure {d:.1f} s): {what}: {exc}"
            break
        pr = prove_window(nominal, kind, index, window, shape, opt.separation_m)
        if pr.passed:
            shapes.append(shape)
            pr.shape = len(shapes) - 1
            if dep.at_rest:
                cache.setdefault(key, []).append(pr.shape)
            return pr
        if pr.limit_failures:
            last = pr.limit_failures[0]
        if pr.failures:
            last = failure_message(pr.failures[0], index, window)
        if len({f.drone for f in pr.failures}) > max(3, n // 4):
            break                                               # not a few drones to repair: a high route
        for f in pr.failures:
            if kind == "landing" or f.where == "join":
                extra[f.drone] += 1
                if f.scenario.startswith("fleet"):
                    extra[f.other] += 1
            elif f.scenario.startswith("fleet"):
                bias[max(f.drone, f.other)] += 1 if attempt % 2 == 0 else -1
            else:
                bias[f.drone] += 2 if attempt % 2 == 0 else -2
                extra[f.drone] += 0.5
    if kind == "return":
        # Slower variants, clear of the show's traffic by construction: above everything the show flies
        # from here to its end, holding over the pad until every other drone has landed; or out on the
        # far side from the pads, waiting at a layer until the show has landed, then home.
        for variant in ("high", "wait"):
            got = _late_route(nominal, show, opt, dep, index, window, shapes, variant)
            if isinstance(got, WindowProof):
                return got
            last = got or last
    return last


def _late_route(nominal: Nominal, show: Show, opt: RouteOptions, dep: Departure, index: int, window: PlanWindow,
                shapes: list[RouteShape], variant: str) -> WindowProof | str | None:
    """A slow return-home variant (`high` or `wait`) that keeps out of the show's way, or why not."""
    seg = show.segments
    try:
        if variant == "high":
            g = nominal.global_set
            _, hi = g.boxes()
            busy = (g.t[1:] > dep.t_s) & (g.t[:-1] < seg.end_s)
            floor = float(hi[busy][..., 2].max()) + opt.clear_m if busy.any() else opt.min_altitude_m
            if floor > opt.zone_m[2] - 0.5 * opt.separation_m:
                return None
            shape = return_shape(dep, show.home, opt, floor_m=floor, descend_at_s=seg.end_s,
                                 layer_step_m=1.05 * opt.separation_m)
        else:
            shape = return_shape(dep, show.home, opt, away=True, cross_at_s=seg.end_s,
                                 layer_step_m=1.05 * opt.separation_m)
    except ShapeError as exc:
        return f"window {index} (departure {dep.t_s:.1f} s): return home ({variant} route): {exc}"
    pr = prove_window(nominal, "return", index, window, shape, opt.separation_m)
    if not pr.passed:
        return (failure_message(pr.failures[0], index, window) if pr.failures else
                pr.limit_failures[0] if pr.limit_failures else None)
    shapes.append(shape)
    pr.shape = len(shapes) - 1
    return pr


def _build(kind: str, dep: Departure, pads: np.ndarray, opt: RouteOptions, extra: np.ndarray, bias: np.ndarray,
           step: float | None) -> RouteShape:
    if kind == "return":
        return return_shape(dep, pads, opt, extra_step=extra, layer_bias=bias, layer_step_m=step)
    return landing_shape(dep, pads, opt, extra_step=extra)
