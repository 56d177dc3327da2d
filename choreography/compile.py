"""The show compiler: a validated show source in, a checked :class:`Show` out.

Timeline (show time t = 0 when the fleet leaves its pads):

1. Take-off: every drone climbs straight up from its pad to
   `takeoff.altitude`, all on one shared jerk-limited progress (time-optimal).
2. For each formation: a transition that arrives exactly at `at`, then a hold
   of `hold` seconds. The first transition starts from the take-off hover.
   A formation with `hold = 0` (and a next formation) is flown through at
   speed: the legs either side become quintics joined C2 at the keyframe
   (`transitions`), each checked for the limits as norms and for separation
   with the bounded check; where no speed passes, the drones stop there.
3. Landing: from the last formation (or `landing.at`) back over each drone's
   own pad at the take-off altitude (time-optimal), then down in the
   `landing.style`: together, ring by ring or one drone after another.

A transition is a synchronised straight-line move (CAPT, see `assignment`),
or, when the formation's `transition` says so, staggered departures on the
same legs and/or the previous formation's slot mapping kept. Its
drone-to-slot assignment is optimal on squared distances; the exact
separation check then runs on it. Where it finds a conflict the conflicting
pairs' choices are penalised and the assignment re-run (the paper's
re-assignment loop, section 4.5); where that fails, staggered departures in
each order are tried (timing before space); then the transition is flown as
a layer detour (climb or descend to a layer, cross, settle, three
synchronised sub-phases, each checked exactly) that takes no drone farther
than `safety.detour_spread` beyond the span of its straight path along the
layer axis, listed in the notes
(which drones, how far); only then does the compile fail, naming the
transition, the two drones, the time and the distance.

A transition through `via` points (`waypoints`) is assigned, re-assigned
and staggered the same way (no layer detour: it keeps its path through the
via points), and joins a fly-through formation either side at speed.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

import numpy as np
from scipy.spatial import cKDTree

from .assignment import CAPT_FACTOR, assign_slots, assign_with_parking, capt_condition
from .effects import compile_lights
from .errors import (ContingencyError, InfeasibleShowError, SeparationError, ShowSourceError,
                     ShowSourceErrors)
from .formations import closest_pair, shape_points, spacing_advice
from .motions import MotionError, fountain_min_period, plan_motion
from .separation import (SEPARATION_TOLERANCE_M, Approach, PhaseCheck, check_lines, check_pieces, check_staggered_lines,
                           check_static, staggered_samples_conflict, tie_first)
from .showfile.model import (POLY_ORDER, Encounter, Environment, FormationTiming, Geofence, LightTrack, Limits, Origin,
                             Segments, Show, Trajectory, Validation)
from .source import TRANSITION_ORDERS, Formation, ShowSource, Transition
from .splines import SplineError
from .timing import PathsTooShort
from .trajectories import Progress, TransitionTooShort, line_pieces, plan_progress
from .transitions import (departure_delays, departure_groups, drone_list, hermite5,
                          keep_assignment, layer_overshoot, leg_pairs_within, limit_use, order_keys,
                          quintic_limit_use, staggered_pieces)
from .waypoints import chord_velocity, delayed_pieces, plan_via, with_end_velocities
from .validation import limit_excesses, measure_dynamics

ProgressCallback = Callable[[str, float], None]
"""Called as (stage description, fraction done in [0, 1])."""

_MAX_REASSIGN = 8
_LAYER_FACTOR = 1.05
"""Altitude layers are this many min_separations apart."""
_STAGGER_FRACTIONS = (1.0, 0.5)
"""Automatic staggering tries departures spread over these fractions of the spare time."""
_FLY_SCALES = (1.0, 0.7, 0.45, 0.25)
"""Fly-through: factors on the keyframe velocity tried, fastest first."""
_FLY_USE = 0.98
"""Fly-through legs use at most this fraction of any limit (the validation samples more coarsely)."""
_CHECK_DT = 0.1
"""Coarse sampling step of the bounded separation check on staggered and fly-through legs, s."""
_SCREEN_DT = 0.05
"""Sampling step of the cheap rejection of a staggered try before its proof, s."""
_NEAR_FACTOR = 1.5
"""Staggered proofs look at the pairs whose legs come within this many min_separations (the rest are clear)."""
"""Sampling step of the cheap rejection of a staggered try before its proof, s."""


@dataclass
class StageTimes:
    """Wall time spent per compile stage, s (filled in when passed to `compile_show`)."""

    seconds: dict[str, float] = field(default_factory=dict)
    clock: Callable[[], float] = time.perf_counter

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Add the time spent inside the block to stage `name`."""
        t0 = self.clock()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + self.clock() - t0


@dataclass(frozen=True)
class _Phase:
    """One stretch of show time in which every drone moves on a straight leg together."""

    name: str
    t0: float
    t1: float
    start: np.ndarray
    """(N, 3) positions at t0, m."""
    delta: np.ndarray
    """(N, 3) displacement over the phase, m (zero for a hold)."""
    progress: Progress | None
    """Shared progress; None for a hold or a motion."""
    pieces: tuple[np.ndarray, np.ndarray] | None = None
    """A moving hold: (breaks (P+1,) show time s, coeffs (POLY_ORDER, P, N, 3)); else None."""
    via_span: float = 0.0
    """A synchronised via transition: the stretch at either end where a fly-through join is blended in, s; else 0."""


@dataclass
class _Context:
    src: ShowSource
    n: int
    phases: list[_Phase]
    checks: list[tuple[str, PhaseCheck]]
    notes: list[str]
    times: StageTimes


def compile_show(src: ShowSource, on_progress: ProgressCallback | None = None,
                 times: StageTimes | None = None, *, force: bool = False) -> Show:
    """Compile a show source into a checked show.

    Args:
        src: a validated show source.
        on_progress: optional progress callback.
        times: optional; receives the wall time of each stage (shapes,
            assignment, trajectories, separation, assembly, validation).
        force: return the show even when a hard check fails, with
            `validation.passed` False and the failures listed (for
            `nightshow compile --force`); separation errors raised while
            planning are never forced.

    Returns:
        The compiled show; its `validation.passed` is True (a failed hard
        check raises instead).

    Raises:
        ShowSourceError: a formation or the pads are inconsistent with the
            safety settings (too dense, outside the zone, too many points).
        TransitionTooShort: a transition cannot fit its window.
        SeparationError: two drones would come too close, even after
            re-assignment and detours.
        InfeasibleShowError: a dynamic or spatial limit is violated.
    """
    report = on_progress or (lambda stage, frac: None)
    n = src.show.n_drones
    times = times or StageTimes()
    ctx = _Context(src, n, [], [], [], times)
    with times.stage("shapes"):
        pads, slots = _static_checks(src, force)
    h = src.takeoff.altitude_m
    lim = src.vehicle

    # 1. Take-off.
    up = np.tile([0.0, 0.0, h], (n, 1))
    prog = plan_progress(up, lim, what="take-off")
    _add_line(ctx, "take-off", 0.0, pads, up, prog)
    pos = pads + up
    t = prog.duration_s
    takeoff_end = t

    parked_by_formation = []
    timings = []
    arrivals: list[int | None] = []
    previous = np.arange(n)          # each drone's slot in the previous formation; the pads before the first
    n_steps = len(src.formations) + 2
    for k, f in enumerate(src.formations):
        report(f"formation {k + 1}/{len(src.formations)}: {f.name}", (k + 1) / n_steps)
        label = _formation_label(f)
        window = f.at_s - t
        with times.stage("shapes"):
            park = _park_slots(src, f, pads, slots[k]) if len(slots[k]) < n else np.zeros((0, 3))
        what = (f"{label}: transition from {'take-off' if k == 0 else _formation_label(src.formations[k - 1])}")
        n_before = len(ctx.phases)
        try:
            if f.via:
                goals, parked, cols = _via_transition(ctx, f, what, pos, slots[k], park, t, window, previous)
            else:
                goals, parked, cols = _transition(ctx, what, pos, slots[k], park, t, window, free=True,
                                                  spec=f.transition, previous=previous, key=f"{f.key}.transition")
        except SeparationError as exc:
            if f.via:
                raise                           # located at the via key, with its own fixes
            prev = f"the one before it ({src.location(src.formations[k - 1].key)})" if k else "the pads"
            raise SeparationError(
                f"{src.location(f.key)}: {f.key}: {_located(src, exc)}; move or reshape this formation or {prev}, "
                f"or set {f.key}.at later than {f.at_s:g} so that a layer detour fits") from exc
        except TransitionTooShort as exc:
            earliest = f.at_s + (exc.min_duration_s - window)
            hint = getattr(exc, "hint", "")
            raise TransitionTooShort(
                f"{src.location(f'{f.key}.at')}: {f.key}.at: {what} needs at least {exc.min_duration_s:.2f} s "
                f"but has {window:.2f} s; set at >= {math.ceil(earliest * 100) / 100:.2f}{hint}",
                exc.min_duration_s) from exc
        # The arrival can be flown through at speed only when it is one synchronised straight phase.
        plain = len(ctx.phases) == n_before + 1 and (ctx.phases[-1].progress is not None
                                                     or ctx.phases[-1].via_span > 0)
        arrivals.append(n_before if plain else None)
        previous = np.where(parked, -1, cols)
        pos = goals
        t = f.at_s
        parked_by_formation.append(parked)
        if f.motion is not None:
            pos = _add_motion(ctx, f, pos, t)
            t += f.hold_s
        elif f.hold_s > 0:
            _add_hold(ctx, f"{label}: hold", t, t + f.hold_s, pos)
            t += f.hold_s
        timings.append(FormationTiming(f.name, f.at_s, f.hold_s, int(parked.sum())))
        if parked.any():
            ctx.notes.append(f"{label}: {int(parked.sum())} spare drone(s) parked with lights off")
    show_start = src.formations[0].at_s
    show_end = t
    with times.stage("fly-through"):
        _fly_through(ctx, arrivals)

    # 3. Landing: back over the own pad, then down.
    report("landing", (n_steps - 1) / n_steps)
    land = src.landing
    if land.at_s is not None and land.at_s > t + 1e-9:
        _add_hold(ctx, "landing: wait", t, land.at_s, pos)
        t = land.at_s
    hover = pads + up
    try:
        _transition(ctx, "landing: return over the pads", pos, hover, np.zeros((0, 3)), t, None, free=False,
                    key="landing")
    except SeparationError as exc:
        last = src.formations[-1]
        raise SeparationError(
            f"{src.location(last.key)}: {last.key}: {_located(src, exc)}; the landing flies every drone straight "
            f"back over its own pad and takes the time it needs ([landing].at only sets when it starts): move or "
            f"reshape this last formation, {_formation_label(last)}, or spread the pads (takeoff.home, "
            f"{src.location('takeoff.home')}) so that those paths do not cross") from exc
    t = ctx.phases[-1].t1
    landing_start = t
    end = _add_descent(ctx, hover, up, t)

    report("checking", 1.0)
    with times.stage("assembly"):
        breaks, coeffs = _assemble(ctx.phases)
        trajectories = tuple(Trajectory(breaks, np.ascontiguousarray(coeffs[:, :, i, :])) for i in range(n))
        lights = compile_lights(src, lambda tt: _eval_pieces(breaks, coeffs, tt), parked_by_formation, show_end)
    segments = Segments(takeoff_end, show_start, show_end, landing_start, end)
    with times.stage("validation"):
        validation = _validate(ctx, breaks, coeffs, segments)
    if not validation.passed and not force:
        raise InfeasibleShowError("\n".join(_locate_failure(src, f) for f in validation.failures))
    show = Show(
        name=src.show.name,
        source_sha256=src.sha256,
        origin=Origin(src.show.origin.lat_deg, src.show.origin.lon_deg, src.show.origin.amsl_m),
        heading_deg=src.show.heading_deg,
        rate_hz=src.show.rate_hz,
        limits=Limits(lim.max_speed_xy, lim.max_speed_up, lim.max_speed_down, lim.max_accel, lim.max_jerk,
                      lim.endurance_s),
        geofence=Geofence(src.geofence.performance, src.geofence.soft, src.geofence.hard, src.geofence.safety),
        environment=Environment(src.environment.max_wind, src.environment.breach_speed),
        min_separation_m=src.safety.min_separation,
        min_altitude_m=src.safety.min_altitude,
        takeoff_altitude_m=h,
        placement_error_m=src.takeoff.placement_error_m,
        home=pads,
        segments=segments,
        formations=tuple(timings),
        trajectories=trajectories,
        lights=lights,
        validation=validation,
        cues=tuple(sorted(src.cues, key=lambda c: c.t_s)),
        music=src.music,
        networks=src.networks,
    )
    with times.stage("contingency"):
        plan = _contingency(src, show, report)
    return dataclasses.replace(show, contingency=plan)


def _contingency(src: ShowSource, show: Show, report: ProgressCallback):
    """The show's contingency plan (`choreography.contingency`), its errors naming the source."""
    from .contingency.plan import PlanOptions, plan_contingency

    sf = src.safety
    options = PlanOptions(sf.contingency_separation, sf.contingency_window, sf.contingency_delay, sf.descent_speed,
                          sf.descent_drift)
    try:
        return plan_contingency(show, options, lambda frac: report("contingency plan", frac))
    except ContingencyError as exc:
        if exc.span_s is None:
            raise ContingencyError(f"{src.path}: {exc}") from exc
        # Name the part of the show the abort instants fall in, at the line that sets it.
        t0, t1 = exc.span_s
        key, phase = _phase_at(src, show.segments, t0)
        key1, phase1 = _phase_at(src, show.segments, t1)
        during = f"during {phase}" if key1 == key else f"from {phase} to {phase1}"
        raise ContingencyError(f"{src.location(key)}: {key}: {exc} ({during})", exc.span_s) from exc


def _static_checks(src: ShowSource, force: bool) -> tuple[np.ndarray, list[np.ndarray]]:
    """Every check that needs no transition (:func:`static_errors`); their errors are raised together.

    Returns:
        (pads (N, 3), the slots of every formation).
    """
    pads, slots, found = static_errors(src, force)
    if len(found) == 1:
        raise found[0]
    if found:
        raise ShowSourceErrors([as_source_error(src, e) for e in found])
    return pads, slots


def as_source_error(src: ShowSource, exc: Exception) -> ShowSourceError:
    """A located one-line error as a source error, for a list of them.

    Args:
        src: the source `exc` is about.
        exc: e.g. a motion's `TransitionTooShort`, its text starting `file:line: key: `.

    Returns:
        `exc` itself when it is a source error, else one with the same file, key, line and text.
    """
    if isinstance(exc, ShowSourceError):
        return exc
    text = re.sub(rf"^{re.escape(src.path)}(:\d+)?: ", "", str(exc))
    m = _FAILURE_KEY.match(text)
    return src.error(m.group(1), text[m.end():]) if m else ShowSourceError(src.path, "", text)


STATIC_TABLES = ("show", "vehicle", "safety", "geofence", "environment", "takeoff")
"""The tables the static checks read besides the formations (`static_errors`' `broken`)."""


def static_errors(src: ShowSource, force: bool = False, broken: frozenset[str] = frozenset()
                  ) -> tuple[np.ndarray | None, list[np.ndarray | None], list[Exception]]:
    """Every check that needs no transition, all run before any is planned; their errors collected, not raised.

    The pads, each formation's points (spacing, zone, altitude, count, park slots for spare drones), each
    rotation's, spiral's and fountain's shortest hold and period, planned on the formation's own points
    (their needs depend on the shape, not on which drone flies which slot; a few ms each) and, unless
    `force`, the geofence margins. A `path` motion's hold is checked when it is planned: its time-vector
    search costs as much as the motion.

    Args:
        src: the source; it may be one whose reading found errors (`source.parse_show_data` runs these
            checks on what it could read, so that every static error comes in one round).
        force: skip the geofence margins.
        broken: tables of `STATIC_TABLES` with a reading error: the checks that read them are skipped
            (their values are defaults standing in for what the file meant).

    Returns:
        (pads (N, 3) or None, the slots of every formation (None where refused), the errors in file order).
    """
    found: list[Exception] = []

    def attempt(check, *args):
        try:
            return check(*args)
        except (ShowSourceError, TransitionTooShort) as exc:
            found.extend(exc.errors if isinstance(exc, ShowSourceErrors) else (exc,))
            return None

    def readable(*tables: str) -> bool:
        return not broken.intersection(tables)

    shapes_ok = readable("show", "safety", "geofence")
    pads = attempt(_pads, src) if shapes_ok and readable("takeoff") else None
    slots: list[np.ndarray | None] = []
    for f in src.formations:                    # in file order, each formation's shape then its motion
        pts = attempt(_formation_slots, src, f) if shapes_ok else None
        if pts is not None and pads is not None and len(pts) < src.show.n_drones:
            attempt(_park_slots, src, f, pads, pts)          # spare drones need clear park slots
        if f.motion is not None and f.motion.kind != "path" and pts is not None and readable("vehicle"):
            attempt(_motion_precheck, src, f, pts)
        slots.append(pts)
    if not force and readable("vehicle", "geofence", "environment"):
        for text in _margin_failures(src):
            m = _FAILURE_KEY.match(text)
            found.append(src.error(m.group(1), text[m.end():]) if m else ShowSourceError(src.path, "", text))
    return pads, slots, found


def _motion_precheck(src: ShowSource, f: Formation, pts: np.ndarray) -> None:
    """Plan `f`'s motion on its own points, for its shortest hold (raises as `_add_motion` would)."""
    _plan_motion(src, f, pts, f.at_s if f.at_s is not None else 0.0)


def _plan_motion(src: ShowSource, f: Formation, pos: np.ndarray, t0: float):
    """`motions.plan_motion` for formation `f`, its errors located at the formation's keys."""
    label = _formation_label(f)
    try:
        return plan_motion(f.motion, pos, np.asarray(f.shape.center, dtype=float), t0, f.hold_s, src.vehicle,
                           f"{label}: {f.motion.kind}")
    except TransitionTooShort as exc:
        raise TransitionTooShort(f"{src.location(f'{f.key}.hold')}: {f.key}.hold: {exc}; set hold >= "
                                 f"{math.ceil(exc.min_duration_s * 100) / 100:.2f}", exc.min_duration_s) from exc
    except (MotionError, SplineError) as exc:
        m = f.motion
        if isinstance(exc, MotionError) and m.kind == "fountain" and m.period == 0:
            # The period fills the hold when it is not set: the hold is what to change.
            need = m.cycles * fountain_min_period(m.height, m.spread, src.vehicle) + m.stagger
            raise src.error(f"{f.key}.motion", f"{exc}; with period unset (it fills the hold), set "
                            f"{f.key}.hold >= {math.ceil(need * 100) / 100:.2f}") from exc
        raise src.error(f"{f.key}.motion", str(exc)) from exc


_FAILURE_KEY = re.compile(r"^([a-z_]+(?:\[\d+\])?(?:\.[a-z_]+(?:\[\d+\])?)*): ")


def _locate_failure(src: ShowSource, text: str) -> str:
    """A validation failure as printed: `file:line: ` before it, the line that of the key it starts with."""
    m = _FAILURE_KEY.match(text)
    return f"{src.location(m.group(1)) if m else src.path}: {text}"


def _located(src: ShowSource, exc: Exception) -> str:
    """The message of `exc` without the leading source path (a caller adds its own location)."""
    text = str(exc)
    return text[len(src.path) + 2:] if text.startswith(f"{src.path}: ") else text


def _formation_label(f: Formation) -> str:
    return f"{f.key} {f.name!r}"


def _pads(src: ShowSource) -> np.ndarray:
    pads = shape_points(src.takeoff.home)
    n = src.show.n_drones
    if len(pads) != n:
        raise src.error("takeoff.home", f"defines {len(pads)} pads but show.drones is {n}; "
                              "every drone needs its own pad")
    i, j, d = closest_pair(pads)
    if d < src.safety.min_separation - SEPARATION_TOLERANCE_M:
        raise src.error("takeoff.home",
                              f"pads {i + 1} and {j + 1} are {d:.2f} m apart, closer than "
                              f"safety.min_separation = {src.safety.min_separation:g} m")
    half = np.asarray(src.geofence.performance[:2]) / 2.0
    out = np.nonzero(np.any(np.abs(pads[:, :2]) > half + 1e-9, axis=1))[0]
    if len(out):
        p = pads[out[0]]
        raise src.error("takeoff.home", f"pad {out[0] + 1} at ({p[0]:.2f}, {p[1]:.2f}) lies "
                              f"outside the performance zone (+-{half[0]:g} m, +-{half[1]:g} m)")
    return pads


def _formation_slots(src: ShowSource, f: Formation) -> np.ndarray:
    pts = shape_points(f.shape)
    key = f"{f.key}.shape"
    n = src.show.n_drones
    if len(pts) > n:
        raise src.error(key, f"{_formation_label(f)} has {len(pts)} points but the show has "
                              f"only {n} drones; remove points or raise show.drones")
    i, j, d = closest_pair(pts)
    if d < src.safety.min_separation - SEPARATION_TOLERANCE_M:
        raise src.error(
            key,
            f"{_formation_label(f)}: points {i + 1} {_fmt(pts[i])} and {j + 1} {_fmt(pts[j])} are {d:.2f} m apart, "
            f"closer than safety.min_separation = {src.safety.min_separation:g} m; "
            f"{spacing_advice(f.shape, src.safety.min_separation, key)}")
    half = np.asarray(src.geofence.performance) / 2.0
    outside = (np.abs(pts[:, 0]) > half[0] + 1e-9) | (np.abs(pts[:, 1]) > half[1] + 1e-9) | \
        (pts[:, 2] > src.geofence.performance[2] + 1e-9)
    if outside.any():
        k = int(np.argmax(outside))
        need = [math.ceil(2 * np.abs(pts[:, 0]).max()), math.ceil(2 * np.abs(pts[:, 1]).max()),
                math.ceil(pts[:, 2].max())]
        need = [max(a, math.ceil(b)) for a, b in zip(need, src.geofence.performance)]
        raise src.error(key, f"{_formation_label(f)}: point {k + 1} {_fmt(pts[k])} lies outside the "
                              f"performance zone {list(src.geofence.performance)} m; move or shrink the shape, "
                              f"or set geofence.performance = {need} (soft and hard larger still)")
    low = pts[:, 2] < src.safety.min_altitude - 1e-9
    if low.any():
        k = int(np.argmax(low))
        up = math.ceil((src.safety.min_altitude - pts[:, 2].min()) * 100) / 100
        raise src.error(key, f"{_formation_label(f)}: point {k + 1} {_fmt(pts[k])} is below "
                              f"safety.min_altitude = {src.safety.min_altitude:g} m; raise the centre by "
                              f"{up:.2f} m (center z >= {f.shape.center[2] + up:.2f})")
    return pts


def _fmt(p: np.ndarray) -> str:
    return f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"


def _park_slots(src: ShowSource, f: Formation, pads: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """Candidate park slots for spare drones: the pad grid lifted to a clear altitude."""
    need = src.show.n_drones - len(slots)
    clear = CAPT_FACTOR * src.safety.min_separation
    tree = cKDTree(slots)
    heights = [src.takeoff.altitude_m, src.safety.min_altitude + clear,
               float(slots[:, 2].min()) - 2 * clear, float(slots[:, 2].max()) + 2 * clear]
    for z in heights:
        if z < src.safety.min_altitude or z > src.geofence.performance[2]:
            continue
        cand = np.column_stack([pads[:, :2], np.full(len(pads), z)])
        d, _ = tree.query(cand)
        ok = cand[d >= clear]
        if len(ok) >= need:
            return ok
    raise src.error(f"{f.key}.shape",
                          f"{_formation_label(f)} leaves {need} drone(s) spare but no clear park slots were found "
                          "above the pads; add points so every drone has a slot")


def _transition(ctx: _Context, what: str, start: np.ndarray, slots: np.ndarray, park: np.ndarray, t0: float,
                window: float | None, *, free: bool, spec: Transition = Transition(),
                previous: np.ndarray | None = None, key: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plan one transition; append its phases.

    A designed staggered transition is flown as written (or refused). A
    straight one is tried synchronised; on a conflict the assignment is
    re-run with the conflicting choices penalised (not with a kept mapping),
    then staggered departures are tried (timing before space), then layer
    detours within `safety.detour_spread`.

    Returns:
        (goals (N, 3), parked (N,) bool, cols (N,) int: each drone's index in slots then park).
    """
    src = ctx.src
    n = ctx.n
    min_sep = src.safety.min_separation
    cand = np.vstack([slots, park]) if len(park) else slots
    k = len(slots)
    penalty = np.zeros((n, len(cand)))
    keep = free and spec.assignment == "keep"
    reassign = free and not keep

    def solve() -> np.ndarray:
        if not free:
            return np.arange(n)
        return _assign(ctx, start, cand, k, keep, previous if previous is not None else np.arange(n), penalty)

    cols = solve()
    optimal = cols.copy()
    if spec.style == "staggered":
        _designed_stagger(ctx, what, start, cand[cols], t0, window, spec, key)
        return cand[cols], cols >= k, cols
    first_violation: Approach | None = None
    for attempt in range(_MAX_REASSIGN + 1):
        goals = cand[cols]
        delta = goals - start
        if not np.any(delta):
            if window:
                _add_hold(ctx, f"{what} (no motion)", t0, t0 + window, start)
            return goals, cols >= k, cols
        with ctx.times.stage("trajectories"):
            prog = plan_progress(delta, src.vehicle, window, what=what)
        with ctx.times.stage("separation"):
            check = check_lines(start, delta, min_sep, lambda s, p=prog: t0 + p.time_at(s))
        if attempt == 0 and reassign:
            holds, spacing = capt_condition(start, goals, min_sep)
            if not holds:
                ctx.notes.append(f"{what}: CAPT spacing condition not met ({spacing:.2f} m < "
                                 f"{CAPT_FACTOR * min_sep:.2f} m); relying on the exact check")
        if not check.violations:
            if attempt:
                ctx.notes.append(f"{what}: re-assigned {attempt} time(s) to clear conflicts")
            _add_line(ctx, what, t0, start, delta, prog, check)
            return goals, cols >= k, cols
        if first_violation is None:
            first_violation = check.violations[0]
        if not reassign:
            break
        _penalise(penalty, cols, check.violations, delta)
        cols = solve()
    v = first_violation
    assert v is not None
    # Timing first: staggered departures on the optimal (unpenalised) assignment.
    goals = cand[optimal]
    with ctx.times.stage("staggering"):
        staggered = _auto_stagger(ctx, what, start, goals, t0, window, v)
    if staggered:
        return goals, optimal >= k, optimal
    # Then space: layer detours, within the spread.
    with ctx.times.stage("detours"):
        detoured, needed = _layered_detour(ctx, what, start, goals, t0, window)
    if detoured:
        return goals, optimal >= k, optimal
    spread = src.safety.detour_spread
    if needed is not None:
        fix = (f"; a layer detour would take drones up to {needed:.1f} m beyond their own paths' span, beyond "
               f"safety.detour_spread = {spread:g} m: raise it to {math.ceil(needed * 10) / 10:g}, "
               "or move the formations apart")
    else:
        fix = ""  # the caller names the keys to change
    raise SeparationError(
        f"{src.path}: {what}: drones {v.a + 1} and {v.b + 1} come within {v.distance_m:.2f} m at "
        f"t={v.t_s:.2f} s (safety.min_separation = {min_sep:g} m), and neither re-assignment, staggered "
        f"departures nor a layer detour clears it{fix}")


def _assign(ctx: _Context, start: np.ndarray, cand: np.ndarray, k: int, keep: bool, previous: np.ndarray,
            penalty: np.ndarray) -> np.ndarray:
    """Each drone's column of `cand` (the k slots, then park slots).

    The previous mapping kept (`transitions.keep_assignment`) when `keep`; else optimal on squared
    distances plus `penalty` (N, len(cand)), spare drones parked when `cand` has more columns than drones.
    """
    with ctx.times.stage("assignment"):
        if keep:
            return keep_assignment(start, cand, k, previous)
        if len(cand) == ctx.n:
            return assign_slots(start, cand, penalty if penalty.any() else None)
        return assign_with_parking(start, cand, k, penalty)


def _penalise(penalty: np.ndarray, cols: np.ndarray, violations: Iterable[Approach], delta: np.ndarray) -> None:
    """Make each conflicting drone's present choice dearer than any squared leg, for the next assignment."""
    scale = float(np.max(np.sum(delta ** 2, axis=1))) + 1.0
    for v in violations:
        penalty[v.a, cols[v.a]] += scale
        penalty[v.b, cols[v.b]] += scale


def _via_transition(ctx: _Context, f: Formation, what: str, start: np.ndarray, slots: np.ndarray, park: np.ndarray,
                    t0: float, window: float, previous: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A transition through the formation's `via` points (`choreography.waypoints`); appends its phase.

    As a straight transition: the assignment is optimal on squared distances
    (or the previous mapping kept, `transition.assignment = "keep"`); a
    designed `style = "staggered"` is flown as written; otherwise a conflict
    is cleared by re-assignment with the conflicting choices penalised, then
    by staggered departures in each order (every drone flies its own timed
    path, later). Each plan's separation is proven with the bounded check on
    its pieces (`separation.check_pieces`: each pair's relative speed bounded
    from its velocities and the coefficients' acceleration bounds). Layer detours
    are not tried: a via transition keeps its path through the via points.

    Returns the goals, the parked mask and the column of `slots` + `park` each drone took.
    """
    src = ctx.src
    n = ctx.n
    spec = f.transition
    cand = np.vstack([slots, park]) if len(park) else slots
    k = len(slots)
    keep = spec.assignment == "keep"
    penalty = np.zeros((n, len(cand)))
    centre = np.asarray(f.shape.center, dtype=float)
    via = np.asarray(f.via, dtype=float)
    name = f"{what} via {len(f.via)} point(s)"
    key = f"{f.key}.via"
    min_sep = src.safety.min_separation
    span = window / (len(f.via) + 1)           # the mean leg: where a fly-through join is blended in

    def solve() -> np.ndarray:
        return _assign(ctx, start, cand, k, keep, previous, penalty)

    def plan(goals: np.ndarray, duration: float | None):
        with ctx.times.stage("trajectories"):
            try:
                return plan_via(start, goals, centre, via, src.vehicle, t0, duration)
            except PathsTooShort as exc:
                raise TransitionTooShort(f"{what} through {key}: {exc}", exc.min_duration_s) from exc

    def add(label: str, pieces: tuple[np.ndarray, np.ndarray], check: PhaseCheck, proven: int,
            joinable: bool) -> None:
        ctx.phases.append(_Phase(label, t0, t0 + window, start.copy(), np.zeros_like(start), None, pieces,
                                 span if joinable else 0.0))
        ctx.checks.append((label, check))
        if proven < n:
            ctx.notes.append(f"{label}: limits of {n - proven} drone(s) checked on dense samples "
                             "(their spline control points exceed them)")

    cols = solve()
    goals = cand[cols]
    if spec.style == "staggered":
        tkey = f"{f.key}.transition"
        delays, spread, groups = _designed_delays(start, goals, spec)
        t_min = plan(goals, None).min_duration_s
        if t_min + spread > window + 1e-9:
            raise _designed_too_short(f"{what} through {key}", tkey, spec, groups, spread, t_min, window)
        p = plan(goals, window - spread)
        pieces = delayed_pieces(p.breaks - t0, p.coeffs, t0, t0 + window, delays)
        check = _check_pieces(ctx, *pieces)
        if check.violations:
            raise _designed_conflict(src, tkey, name, spec, check.violations[0])
        add(f"{name} (staggered)", pieces, check, p.proven, False)
        ctx.notes.append(_designed_note(name, spec, groups))
        return goals, cols >= k, cols

    optimal = cols.copy()
    first: Approach | None = None
    t_min = None
    for attempt in range(_MAX_REASSIGN + 1):
        goals = cand[cols]
        p = plan(goals, window)
        t_min = p.min_duration_s if t_min is None else t_min
        check = _check_pieces(ctx, p.breaks, p.coeffs)
        if not check.violations:
            if attempt:
                ctx.notes.append(f"{name}: re-assigned {attempt} time(s) to clear conflicts")
            add(name, (p.breaks, p.coeffs), check, p.proven, True)
            return goals, cols >= k, cols
        if first is None:
            first = check.violations[0]
        if keep:
            break
        _penalise(penalty, cols, check.violations, goals - start)
        cols = solve()
    assert first is not None and t_min is not None
    # Timing next: staggered departures on the first (optimal or kept) assignment.
    goals = cand[optimal]
    plans: dict[float, object] = {}

    def stagger(win: float):
        """(pieces, check, plan, order, groups, delay) of the first staggering that clears it in `win`, or None."""
        spare = win - t_min
        if spare <= 1e-3:
            return None
        for order, g, delay, delays in _stagger_candidates(start, goals, spare):
            duration = win - float(delays.max())
            if duration not in plans:
                plans[duration] = plan(goals, duration)
            p = plans[duration]
            pieces = delayed_pieces(p.breaks - t0, p.coeffs, t0, t0 + win, delays)
            check = _check_pieces(ctx, *pieces)
            if not check.violations:
                return pieces, check, p, order, g, delay
        return None

    with ctx.times.stage("staggering"):
        found = stagger(window)
        if found is not None:
            pieces, check, p, order, g, delay = found
            add(f"{name} (staggered)", pieces, check, p.proven, False)
            ctx.notes.append(
                f"{name}: staggered departures ({order}, {g} group(s) {delay:.2f} s apart) clear the "
                f"conflict of drones {first.a + 1} and {first.b + 1} ({first.distance_m:.2f} m at "
                f"t={first.t_s:.2f} s)")
            return goals, optimal >= k, optimal
        # The fix to name: a later `at` only when staggering over twice the time is checked to clear it.
        longer = 2.0 * max(window, t_min)
        later_ok = stagger(longer) is not None
    v = first
    spare = window - t_min
    idle = "" if spare > 1e-3 else f" (it has no spare time: {window:.2f} s for a {t_min:.2f} s flight)"
    at_fix = (f"set {f.key}.at >= {math.ceil((t0 + longer) * 100) / 100:.2f} (staggered departures then clear it), "
              if later_ok else "")
    raise SeparationError(
        f"{src.location(key)}: {key}: {name}: drones {v.a + 1} and {v.b + 1} come within {v.distance_m:.2f} m at "
        f"t={v.t_s:.2f} s (safety.min_separation = {min_sep:g} m), and "
        f"{'neither re-assignment nor staggered departures clear it' if not keep else 'staggered departures do not clear it (a kept assignment is never re-assigned)'}"
        f"{idle}; {at_fix}move the via points, or remove {key}")


def _check_pieces(ctx: _Context, breaks: np.ndarray, coeffs: np.ndarray) -> PhaseCheck:
    """Separation proof of arbitrary shared pieces: `separation.check_pieces`, relative speed bounded per pair.

    A cheap look first: pairs already too close at instants `_SCREEN_DT` apart are returned as the
    violations (each pair at its closest sampled instant) without the proof, which is for a clear result.
    """
    min_sep = ctx.src.safety.min_separation
    t = np.linspace(float(breaks[0]), float(breaks[-1]), max(2, math.ceil((breaks[-1] - breaks[0]) / _SCREEN_DT) + 1))
    found: dict[tuple[int, int], Approach] = {}
    with ctx.times.stage("separation"):
        for lo in range(0, len(t), 64):
            pos = _eval_pieces(breaks, coeffs, t[lo:lo + 64])
            for tt, p in zip(t[lo:lo + 64], pos):
                for a, b in cKDTree(p).query_pairs(min_sep - SEPARATION_TOLERANCE_M, output_type="ndarray"):
                    d = float(np.linalg.norm(p[a] - p[b]))
                    if (a, b) not in found or d < found[(a, b)].distance_m:
                        found[(int(a), int(b))] = Approach(int(a), int(b), float(tt), d)
    if found:
        close = tuple(sorted(found.values(), key=lambda x: x.distance_m))
        return PhaseCheck(close, close[:10])
    with ctx.times.stage("separation"):
        return check_pieces(breaks, coeffs, ctx.src.safety.min_separation, dt=_CHECK_DT)


def _check_staggered(ctx: _Context, start: np.ndarray, delta: np.ndarray, prog: Progress, t0: float, t1: float,
                     delays: np.ndarray, pairs: np.ndarray | None = None) -> PhaseCheck:
    """Proof of a staggered transition (`separation.check_staggered_lines`).

    Pairs whose legs, as segments, stay `_NEAR_FACTOR` x min_separation apart
    are clear whatever the timing; the others are checked in time with each
    drone's speed bounded by the progress's speed limit times its leg.
    """
    min_sep = ctx.src.safety.min_separation
    with ctx.times.stage("separation"):
        if pairs is None:
            pairs = leg_pairs_within(start, delta, _NEAR_FACTOR * min_sep)
        return check_staggered_lines(start, delta, prog.evaluate, prog.duration_s, prog.s_dot_max * (1 + 1e-9), t0,
                                     t1, delays, pairs, min_sep, dt=_CHECK_DT)


def _sampled_conflict(ctx: _Context, start: np.ndarray, delta: np.ndarray, prog: Progress, t0: float, t1: float,
                      delays: np.ndarray, pairs: np.ndarray) -> bool:
    """Whether a pair whose legs come close is too close at one of the sampled instants (a cheap rejection).

    Args:
        pairs: (P, 2) the only pairs that can conflict (`transitions.leg_pairs_within`).
    """
    t = np.linspace(t0, t1, max(2, math.ceil((t1 - t0) / _SCREEN_DT) + 1))
    with ctx.times.stage("separation"):
        return staggered_samples_conflict(start, delta, prog.evaluate, t0, t, delays, pairs,
                                          ctx.src.safety.min_separation)


def _add_staggered(ctx: _Context, name: str, start: np.ndarray, delta: np.ndarray, prog: Progress, t0: float,
                   t1: float, delays: np.ndarray, check: PhaseCheck) -> None:
    pieces = staggered_pieces(start, delta, prog, t0, t1, delays)
    ctx.phases.append(_Phase(name, t0, t1, start.copy(), delta.copy(), None, pieces))
    ctx.checks.append((name, check))


def _designed_stagger(ctx: _Context, what: str, start: np.ndarray, goals: np.ndarray, t0: float, window: float,
                      spec: Transition, key: str) -> None:
    """A transition written as `style = "staggered"`: flown as written, or refused with the fix."""
    src = ctx.src
    delta = goals - start
    if not np.any(delta):
        _add_hold(ctx, f"{what} (no motion)", t0, t0 + window, start)
        return
    delays, spread, groups = _designed_delays(start, goals, spec)
    with ctx.times.stage("trajectories"):
        t_min = plan_progress(delta, src.vehicle, what=what).duration_s
    if t_min + spread > window + 1e-9:
        raise _designed_too_short(what, key, spec, groups, spread, t_min, window)
    with ctx.times.stage("trajectories"):
        prog = plan_progress(delta, src.vehicle, window - spread, what=what)
    check = _check_staggered(ctx, start, delta, prog, t0, t0 + window, delays)
    if check.violations:
        raise _designed_conflict(src, key, what, spec, check.violations[0])
    _add_staggered(ctx, what, start, delta, prog, t0, t0 + window, delays, check)
    ctx.notes.append(_designed_note(what, spec, groups))


def _designed_delays(start: np.ndarray, goals: np.ndarray, spec: Transition) -> tuple[np.ndarray, float, int]:
    """A designed stagger's departure delays (N,) s (`transitions.departure_delays`), their spread s, its groups."""
    delays = departure_delays(start, goals, spec.order, spec.delay_per_drone_s)
    spread = float(delays.max())
    return delays, spread, int(round(spread / spec.delay_per_drone_s)) + 1


def _designed_too_short(label: str, tkey: str, spec: Transition, groups: int, spread: float, t_min: float,
                        window: float) -> TransitionTooShort:
    """A designed stagger that does not fit its window; the hint names the largest `delay_per_drone` that does."""
    exc = TransitionTooShort(f"{label}: {groups} staggered departures {spec.delay_per_drone_s:g} s apart "
                             f"({spread:.2f} s) and a {t_min:.2f} s flight", t_min + spread)
    if groups > 1 and window > t_min:
        most = math.floor((window - t_min) / (groups - 1) * 1000) / 1000
        exc.hint = f", or set {tkey}.delay_per_drone <= {most:g}"  # type: ignore[attr-defined]
    return exc


def _designed_conflict(src: ShowSource, tkey: str, label: str, spec: Transition, v: Approach) -> SeparationError:
    """A designed stagger that comes too close, located at its `transition` key, with the fixes."""
    return SeparationError(
        f"{src.location(tkey)}: {tkey}: {label}: staggered {spec.order}, {spec.delay_per_drone_s:g} s per "
        f"drone: drones {v.a + 1} and {v.b + 1} come within {v.distance_m:.2f} m at t={v.t_s:.2f} s "
        f"(safety.min_separation = {src.safety.min_separation:g} m); try another order, a different "
        "delay_per_drone, or style = \"straight\" (the compiler then clears conflicts itself)")


def _designed_note(label: str, spec: Transition, groups: int) -> str:
    return f"{label}: staggered {spec.order}, {groups} departure group(s) {spec.delay_per_drone_s:g} s apart"


def _auto_stagger(ctx: _Context, what: str, start: np.ndarray, goals: np.ndarray, t0: float,
                  window: float | None, conflict: Approach) -> bool:
    """Clear a straight transition's conflict by staggered departures, if some order does. False if none."""
    src = ctx.src
    delta = goals - start
    t_min = plan_progress(delta, src.vehicle, what=what).duration_s
    total = window if window is not None else 2.0 * t_min
    spare = total - t_min
    if spare <= 1e-3:
        return False
    pairs = leg_pairs_within(start, delta, _NEAR_FACTOR * src.safety.min_separation)
    for order, g, delay, delays in _stagger_candidates(start, goals, spare):
        with ctx.times.stage("trajectories"):
            prog = plan_progress(delta, src.vehicle, total - float(delays.max()), what=what)
        if _sampled_conflict(ctx, start, delta, prog, t0, t0 + total, delays, pairs):
            continue   # a sampled instant already too close: no proof needed to reject it
        check = _check_staggered(ctx, start, delta, prog, t0, t0 + total, delays, pairs)
        if not check.violations:
            _add_staggered(ctx, f"{what} (staggered)", start, delta, prog, t0, t0 + total, delays, check)
            ctx.notes.append(
                f"{what}: staggered departures ({order}, {g} group(s) {delay:.2f} s apart) clear the conflict "
                f"of drones {conflict.a + 1} and {conflict.b + 1} ({conflict.distance_m:.2f} m at "
                f"t={conflict.t_s:.2f} s) without a detour")
            return True
    return False


def _stagger_candidates(start: np.ndarray, goals: np.ndarray, spare: float
                        ) -> Iterator[tuple[str, int, float, np.ndarray]]:
    """The staggered departures to try, in order, to clear a conflict with `spare` seconds to spend.

    Each distinct departure grouping of `TRANSITION_ORDERS` (two or more groups), at each of
    `_STAGGER_FRACTIONS` of the spare time spread over its groups.

    Yields:
        (order, groups, delay between groups s, delays (N,) s).
    """
    tried: set[bytes] = set()
    for order in TRANSITION_ORDERS:
        ranks = departure_groups(order_keys(start, goals, order))
        g = int(ranks.max()) + 1
        if g < 2 or ranks.tobytes() in tried:
            continue
        tried.add(ranks.tobytes())
        for frac in _STAGGER_FRACTIONS:
            delay = frac * spare / (g - 1)
            yield order, g, delay, ranks * delay


def _layered_detour(ctx: _Context, what: str, start: np.ndarray, goals: np.ndarray, t0: float,
                    window: float | None) -> tuple[bool, float | None]:
    """Fly the transition through layers: move to a layer, cross, settle.

    Layers are planes across one axis: altitude first (the paper's unique
    return routes), then depth (y) and width (x), which suit formations drawn
    in a vertical plane, where every drone shares one altitude range. A
    layering that takes any drone farther than `safety.detour_spread` from its
    own path's span along the layer axis (`transitions.layer_overshoot`) is
    not used.

    Returns:
        (flown, needed): needed is the smallest spread among layerings refused
        for their spread alone (None when none was).
    """
    needed: list[float] = []
    for axis in (2, 1, 0):
        if _layered_on_axis(ctx, what, start, goals, t0, window, axis, needed):
            return True, None
    return False, (min(needed) if needed else None)


def _layered_on_axis(ctx: _Context, what: str, start: np.ndarray, goals: np.ndarray, t0: float,
                     window: float | None, axis: int, needed: list[float] | None = None) -> bool:
    src = ctx.src
    min_sep = src.safety.min_separation
    flat0 = start.copy()
    flat0[:, axis] = 0.0
    flatd = goals - start
    flatd[:, axis] = 0.0
    edges = check_lines(flat0, flatd, min_sep * _LAYER_FACTOR, lambda s: s, keep=1).violations
    level = _layer_levels(start, [(e.a, e.b) for e in edges], min_sep, axis)
    n_layers = int(level.max()) + 1
    step = _LAYER_FACTOR * min_sep
    if axis == 2:
        lo, hi = max(src.safety.min_altitude, 0.0), src.geofence.performance[2]
    else:
        hi = src.geofence.performance[axis] / 2.0
        lo = -hi
    height = (n_layers - 1) * step
    if height > hi - lo:
        return False
    centre = float(np.median(np.r_[start[:, axis], goals[:, axis]]))
    bases = [min(max(centre - height / 2, lo), hi - height), lo, hi - height]
    for base in bases:
        layer = base + level * step
        a = start.copy()
        a[:, axis] = layer
        b = goals.copy()
        b[:, axis] = layer
        legs = [(start, a - start), (a, b - a), (b, goals - b)]
        t_min = [plan_progress(d, src.vehicle).duration_s if np.any(d) else 0.0 for _, d in legs]
        total = sum(t_min)
        if window is not None and total > window + 1e-9:
            continue
        off = layer_overshoot(start, goals, layer, axis)
        if float(off.max()) > src.safety.detour_spread + 1e-9:
            if needed is not None:
                needed.append(float(off.max()))
            continue
        scale = window / total if window is not None else 1.0
        planned = []
        t = t0
        for part, ((s0, d), tm) in enumerate(zip(legs, t_min)):
            if tm == 0.0:
                continue
            dur = tm * scale
            prog = plan_progress(d, src.vehicle, dur, what=what)
            check = check_lines(s0, d, min_sep, lambda s, p=prog, tt=t: tt + p.time_at(s))
            if check.violations:
                break
            planned.append((f"{what} (layer detour {part + 1}/3)", t, s0, d, prog, check))
            t += dur
        else:
            for args in planned:
                _add_line(ctx, *args)
            name = {2: "altitude", 1: "depth (y)", 0: "width (x)"}[axis]
            moved = np.nonzero(off > 0.01)[0]
            ctx.notes.append(f"{what}: detoured through {n_layers} {name} layer(s) {step:.2f} m apart from "
                             f"{base:.1f} m; drones beyond their own paths' span by up to {off.max():.1f} m "
                             f"(safety.detour_spread = {src.safety.detour_spread:g} m): "
                             f"{drone_list(moved, off) if len(moved) else 'none'}")
            return True
    return False


def _layer_levels(start: np.ndarray, edges: list[tuple[int, int]], min_sep: float, axis: int = 2) -> np.ndarray:
    """Layer index per drone: conflicting drones differ; stacked drones keep their order.

    Drones whose legs across the layers conflict must use different layers
    (graph colouring, first fit). Drones within `min_sep` of each other across
    the layer axis at the start (a column of a vertical formation, for
    altitude layers) must also keep their order along the axis on the way to
    their layers, or those legs would cross: a drone's layer is beyond those of
    every such drone before it. Drones are taken in order along the axis, so
    the order constraints never conflict.
    """
    n = len(start)
    across = [k for k in range(3) if k != axis]
    adj: list[set[int]] = [set() for _ in range(n)]
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    before: list[list[int]] = [[] for _ in range(n)]
    tree = cKDTree(start[:, across])
    for a, b in tree.query_pairs(min_sep, output_type="ndarray"):
        lo, hi = (a, b) if start[a, axis] <= start[b, axis] else (b, a)
        before[hi].append(lo)
    level = np.full(n, -1, dtype=int)
    for v in np.lexsort((np.arange(n), start[:, axis])):
        floor = max((level[u] + 1 for u in before[v]), default=0)
        used = {level[u] for u in adj[v] if level[u] >= 0}
        c = floor
        while c in used:
            c += 1
        level[v] = c
    return level


def _add_line(ctx: _Context, name: str, t0: float, start: np.ndarray, delta: np.ndarray, prog: Progress,
              check: PhaseCheck | None = None) -> None:
    if check is None:
        with ctx.times.stage("separation"):
            check = check_lines(start, delta, ctx.src.safety.min_separation, lambda s: t0 + prog.time_at(s))
        if check.violations:
            v = check.violations[0]
            raise SeparationError(f"{ctx.src.path}: {name}: drones {v.a + 1} and {v.b + 1} come within "
                                  f"{v.distance_m:.2f} m at t={v.t_s:.2f} s")
    ctx.phases.append(_Phase(name, t0, t0 + prog.duration_s, start.copy(), delta.copy(), prog))
    ctx.checks.append((name, check))


def _add_hold(ctx: _Context, name: str, t0: float, t1: float, pos: np.ndarray) -> None:
    ctx.phases.append(_Phase(name, t0, t1, pos.copy(), np.zeros_like(pos), None))
    with ctx.times.stage("separation"):
        ctx.checks.append((name, check_static(pos, ctx.src.safety.min_separation, t0)))


def _add_motion(ctx: _Context, f: Formation, pos: np.ndarray, t0: float) -> np.ndarray:
    """Plan a formation's motion, check it, append it; returns the positions at the hold's end."""
    src = ctx.src
    label = _formation_label(f)
    key = f"{f.key}.motion"
    with ctx.times.stage("trajectories"):
        plan = _plan_motion(src, f, pos, t0)
    breaks, coeffs = plan.breaks, plan.coeffs

    # Zone and altitude, on the pieces at every knot and between them.
    u = np.linspace(0.0, 1.0, 9)
    samples = (breaks[:-1, None] + np.diff(breaks)[:, None] * u[None]).ravel()
    pts = _eval_pieces(breaks, coeffs, samples).reshape(-1, 3)
    half = np.asarray(src.geofence.performance) / 2.0
    if np.any(np.abs(pts[:, :2]) > half[:2] + 1e-6) or pts[:, 2].max() > src.geofence.performance[2] + 1e-6:
        raise src.error(key, f"{label}: the {f.motion.kind} leaves the performance zone "
                        f"{list(src.geofence.performance)} m (reaches {_fmt(pts.min(axis=0))} .. "
                        f"{_fmt(pts.max(axis=0))}); make it smaller or move the formation")
    if pts[:, 2].min() < src.safety.min_altitude - 1e-6:
        raise src.error(key, f"{label}: the {f.motion.kind} goes down to {pts[:, 2].min():.2f} m, below "
                        f"safety.min_altitude = {src.safety.min_altitude:g} m")
    name = f"{label}: {f.motion.kind}"
    with ctx.times.stage("separation"):
        check = check_pieces(breaks, coeffs, src.safety.min_separation, dt=0.1)
    if check.violations:
        v = check.violations[0]
        raise SeparationError(f"{src.location(key)}: {key}: {name}: drones {v.a + 1} and {v.b + 1} come within "
                              f"{v.distance_m:.2f} m at t={v.t_s:.2f} s (safety.min_separation = "
                              f"{src.safety.min_separation:g} m); slow or shrink the motion")
    ctx.phases.append(_Phase(name, float(breaks[0]), float(breaks[-1]), pos.copy(), np.zeros_like(pos), None,
                             (breaks, coeffs)))
    ctx.checks.append((name, check))
    return plan.end


def _fly_through(ctx: _Context, arrivals: list[int | None]) -> None:
    """Replace the stops at formations with `hold = 0` by joins at speed (`transitions`, fly-through).

    Junctions are taken in time order. At each, the keyframe velocity (the
    mean of each drone's chord velocities either side) is scaled by the first
    factor of `_FLY_SCALES` for which both legs, as quintics, keep every limit
    as a norm, stay in the zone and above `safety.min_altitude`, and pass the
    bounded separation check; the leg after it ends at rest for now (the
    next junction may raise that). When no factor works the drones stop there.
    """
    src = ctx.src
    forms = src.formations
    start_v: dict[int, np.ndarray] = {}
    # A via phase is re-flown from its own pieces (with end velocities blended in); a straight one as a quintic.
    via_base = {i: ph.pieces for i, ph in enumerate(ctx.phases) if ph.via_span > 0}

    def chord(idx: int, ph: _Phase, at_end: bool) -> np.ndarray:
        """Phase `idx`'s chord velocities at the junction: a straight leg's, or its via path's over the join span."""
        if idx in via_base:
            return chord_velocity(*via_base[idx], ph.via_span, at_end=at_end)
        return ph.delta / (ph.t1 - ph.t0)

    def leg(idx: int, ph: _Phase, v0: np.ndarray, v1: np.ndarray):
        if idx in via_base:
            return _via_leg(ctx, ph, via_base[idx], v0, v1)
        return _quintic_leg(ctx, ph, v0, v1)

    for k in range(len(forms) - 1):
        f = forms[k]
        if f.hold_s > 0 or f.motion is not None:
            continue
        label = _formation_label(f)
        a, b = arrivals[k], arrivals[k + 1]
        if a is None or b is None or b != a + 1:
            ctx.notes.append(f"{label}: hold = 0, but the drones stop there: flying through needs a synchronised "
                             "transition (straight or through via points) on both sides (no stagger, detour or "
                             "still drones)")
            continue
        p, q = ctx.phases[a], ctx.phases[b]
        base = 0.5 * (chord(a, p, True) + chord(b, q, False))
        v_in = start_v.get(a, np.zeros_like(base))
        zero = np.zeros_like(base)
        for scale in _FLY_SCALES:
            v = scale * base
            leg_p = leg(a, p, v_in, v)
            leg_q = leg(b, q, v, zero) if leg_p is not None else None
            if leg_q is None:
                continue
            for idx, ph, (pieces, check) in ((a, p, leg_p), (b, q, leg_q)):
                ctx.phases[idx] = dataclasses.replace(ph, progress=None, pieces=pieces)
                ctx.checks[idx] = (ph.name, check)
            start_v[b] = v
            ctx.notes.append(f"{label}: flown through at up to {float(np.linalg.norm(v, axis=1).max()):.1f} m/s "
                             f"({scale:g} x the mean chord speed)")
            break
        else:
            ctx.notes.append(f"{label}: hold = 0, but the drones stop there: no speed through it kept the limits, "
                             "the zone and the separation; give the transitions either side more time")


def _via_leg(ctx: _Context, ph: _Phase, base: tuple[np.ndarray, np.ndarray], v0: np.ndarray, v1: np.ndarray
             ) -> tuple[tuple[np.ndarray, np.ndarray], PhaseCheck] | None:
    """A via phase re-flown with start velocity v0 and end velocity v1 (`waypoints.with_end_velocities`).

    None when the result uses more than `_FLY_USE` of a limit (as norms, on dense samples), leaves the zone,
    goes below `safety.min_altitude` or fails the bounded separation check.
    """
    src = ctx.src
    breaks, coeffs = with_end_velocities(base[0], base[1], v0, v1, ph.via_span)
    u = np.linspace(0.0, 1.0, 33)
    t = (breaks[:-1, None] + np.diff(breaks)[:, None] * u[None]).ravel()
    if limit_use(*(_eval_pieces(breaks, coeffs, t, d) for d in (1, 2, 3)), src.vehicle) > _FLY_USE:
        return None
    if not _well_inside(src, _eval_pieces(breaks, coeffs, t).reshape(-1, 3)):
        return None
    check = _check_pieces(ctx, breaks, coeffs)
    if check.violations:
        return None
    return (breaks, coeffs), check


def _quintic_leg(ctx: _Context, ph: _Phase, v0: np.ndarray, v1: np.ndarray
                 ) -> tuple[tuple[np.ndarray, np.ndarray], PhaseCheck] | None:
    """One straight phase re-flown as a quintic per drone from velocity v0 to v1; None if it fails a check."""
    src = ctx.src
    dur = ph.t1 - ph.t0
    c = hermite5(ph.start, v0, ph.start + ph.delta, v1, dur)          # (POLY_ORDER, N, 3)
    if quintic_limit_use(c, dur, src.vehicle) > _FLY_USE:
        return None
    breaks = np.array([ph.t0, ph.t1])
    coeffs = c[:, None]
    if not _well_inside(src, _eval_pieces(breaks, coeffs, np.linspace(ph.t0, ph.t1, 65)).reshape(-1, 3)):
        return None
    with ctx.times.stage("separation"):
        check = check_pieces(breaks, coeffs, src.safety.min_separation, dt=_CHECK_DT)
    if check.violations:
        return None
    return (breaks, coeffs), check


def _well_inside(src: ShowSource, pts: np.ndarray) -> bool:
    """Whether points (M, 3) keep 1 mm inside the performance zone and above `safety.min_altitude`."""
    half = np.asarray(src.geofence.performance) / 2.0
    return not (np.any(np.abs(pts[:, :2]) > half[:2] - 1e-3) or pts[:, 2].max() > src.geofence.performance[2] - 1e-3
                or pts[:, 2].min() < src.safety.min_altitude + 1e-3)


def _add_descent(ctx: _Context, hover: np.ndarray, up: np.ndarray, t0: float) -> float:
    """The final descent from over the pads in the `[landing]` style; returns when the last drone lands, s."""
    src = ctx.src
    land = src.landing
    prog = plan_progress(-up, src.vehicle, what="landing")
    if land.style == "together":
        _add_line(ctx, "landing: descent", t0, hover, -up, prog)
        return t0 + prog.duration_s
    centre = hover.mean(axis=0)
    r = np.hypot(hover[:, 0] - centre[0], hover[:, 1] - centre[1])
    if land.style == "rings":
        width = land.ring_width or closest_pair(hover)[2]
        ring = np.floor(r / width + 1e-9)
        keys = ring if land.order == "inner_first" else -ring
        ranks = departure_groups(keys)   # one rank per ring
    else:
        keys = r if land.order == "inner_first" else -r
        ranks = np.empty(len(r), dtype=int)
        ranks[np.lexsort((np.arange(len(r)), keys))] = np.arange(len(r))   # one drone at a time, ties by number
        ranks = departure_groups(ranks.astype(float))
    delays = ranks * land.delay_s
    t1 = t0 + prog.duration_s + float(delays.max())
    name = f"landing: descent ({land.style})"
    check = _check_staggered(ctx, hover, -up, prog, t0, t1, delays)
    if check.violations:
        v = check.violations[0]
        raise SeparationError(f"{src.location('landing')}: landing.style: {name}: drones {v.a + 1} and {v.b + 1} "
                              f"come within {v.distance_m:.2f} m at t={v.t_s:.2f} s")
    _add_staggered(ctx, name, hover, -up, prog, t0, t1, delays, check)
    groups = int(ranks.max()) + 1
    ctx.notes.append(f"landing: {land.style} descent, {land.order.replace('_', ' ')}, {groups} group(s) "
                     f"{land.delay_s:g} s apart")
    return t1


def _eval_pieces(breaks: np.ndarray, coeffs: np.ndarray, t: np.ndarray, derivative: int = 0) -> np.ndarray:
    """Every drone's position (or a derivative) at times t from shared pieces: (T, N, 3).

    The times falling in one piece are evaluated together as one product of their powers of the local time
    with that piece's coefficients (the d-th derivative of tau^p is p!/(p - d)! tau^(p - d)), so no (C, T, N, 3)
    gather of coefficients is made.
    """
    t = np.asarray(t, dtype=float)
    order, n_pieces, n, _ = coeffs.shape
    k = np.clip(np.searchsorted(breaks, t, side="right") - 1, 0, len(breaks) - 2)
    power = np.arange(order - 1, -1, -1)[: order - derivative]          # of each coefficient left
    falling = np.ones(len(power))
    for q in range(derivative):
        falling = falling * (power - q)
    basis = falling * (t - breaks[k])[:, None] ** (power - derivative)  # (T, C - d)
    flat = coeffs[: order - derivative].reshape(order - derivative, n_pieces, n * 3)
    out = np.empty((len(t), n * 3))
    by_piece = np.argsort(k, kind="stable")
    cuts = np.flatnonzero(np.diff(k[by_piece])) + 1
    for rows in np.split(by_piece, cuts):
        if len(rows):
            out[rows] = np.einsum("tc,cx->tx", basis[rows], flat[:, k[rows[0]]])
    return out.reshape(len(t), n, 3)


def _assemble(phases: list[_Phase]) -> tuple[np.ndarray, np.ndarray]:
    """Every drone's pieces on one shared set of breaks: (breaks (K+1,), coeffs (6, K, N, 3))."""
    breaks = []
    blocks = []
    for ph in phases:
        if ph.pieces is not None:
            breaks.append(ph.pieces[0][:-1])
            blocks.append(ph.pieces[1])
            continue
        if ph.progress is None:
            c = np.zeros((POLY_ORDER, 1, len(ph.start), 3))
            c[-1, 0] = ph.start
            breaks.append(np.array([ph.t0]))
        else:
            c = line_pieces(ph.start, ph.delta, ph.progress)
            breaks.append(ph.t0 + ph.progress.breaks[:-1])
        blocks.append(c)
    breaks.append(np.array([phases[-1].t1]))
    return np.concatenate(breaks), np.concatenate(blocks, axis=1)


def _margin_failures(src: ShowSource) -> list[str]:
    """The geofence-margin checks of `report` (paper 7.3.1): they need only the source's settings."""
    from .report import geofence_margins

    out = []
    lim, gf, env = src.vehicle, src.geofence, src.environment
    m = geofence_margins(gf.soft, gf.hard, env.breach_speed, env.max_wind, lim.max_accel, lim.max_speed_up,
                         lim.max_speed_xy)
    if m.soft_drift_m > m.soft_to_hard_m[0] + 1e-9 or m.soft_drift_vertical_m > m.soft_to_hard_m[1] + 1e-9:
        out.append(f"geofence.hard: a drone breaching the soft fence at "
                   f"{env.breach_speed:g} m/s in {env.max_wind:g} m/s wind drifts {m.soft_drift_m:.1f} m horizontally "
                   f"({m.soft_drift_vertical_m:.1f} m vertically), more than the soft -> hard margin of "
                   f"{m.soft_to_hard_m[0]:g} m ({m.soft_to_hard_m[1]:g} m); {_margin_fix(src, m)}")
    if gf.safety is not None and any(g < c - 1e-9 for g, c in zip(gf.safety, m.safety_box_m)):
        out.append(f"geofence.safety: {list(gf.safety)} m is smaller than the {list(m.safety_box_m)} m a terminated "
                   f"drone may reach ({m.termination_drift_m:.1f} m fall drift past the hard fence); set "
                   f"geofence.safety = {[math.ceil(x) for x in m.safety_box_m]}")
    return out


def _margin_and_energy_failures(src: ShowSource, breaks: np.ndarray, coeffs: np.ndarray, seg: Segments) -> list[str]:
    """The geofence-margin and energy checks of `report`, on the compiler's own pieces."""
    from .report import energy_ratio

    out = _margin_failures(src)
    lim = src.vehicle
    step = 0.5
    t = np.arange(0.0, seg.end_s, step)
    vel = _eval_pieces(breaks, coeffs, t, 1)
    acc = _eval_pieces(breaks, coeffs, t, 2)
    energy = energy_ratio(vel, acc, lim.max_speed_xy, lim.max_speed_up, lim.max_accel).sum(axis=0) * step
    worst = int(np.argmax(energy))
    if energy[worst] > lim.endurance_s:
        out.append(f"vehicle.endurance: drone {worst + 1}: energy estimate {energy[worst]:.0f} hover-s exceeds "
                   f"vehicle.endurance = {lim.endurance_s:g} s; set vehicle.endurance >= {math.ceil(energy[worst])} "
                   "or shorten the show")
    return out


def _margin_fix(src: ShowSource, m) -> str:
    """What would make the soft -> hard margins hold: the hard fence needed, or the breach speed that fits."""
    from .report import CONFIRM_SAMPLES, GEOFENCE_RATE_HZ

    gf, env, lim = src.geofence, src.environment, src.vehicle
    need_h = max(m.soft_drift_m, m.soft_to_hard_m[0])
    need_v = max(m.soft_drift_vertical_m, m.soft_to_hard_m[1])
    # Smallest hard box (rounded up to 1 m) whose margins cover the drift (paper 7.3.1).
    hard = [math.ceil(gf.soft[0] + 2 * need_h - 1e-9), math.ceil(gf.soft[1] + 2 * need_h - 1e-9),
            math.ceil(gf.soft[2] + need_v - 1e-9)]
    hard = [max(h, int(math.ceil(o))) for h, o in zip(hard, gf.hard)]
    fix = f"set geofence.hard = {hard}"
    if m.soft_drift_m > m.soft_to_hard_m[0] + 1e-9:
        # Fastest ground speed v + wind whose drift v t_c + v^2 / (2 a) fits the horizontal margin.
        t_c, a = CONFIRM_SAMPLES / GEOFENCE_RATE_HZ, lim.max_accel
        v = a * (math.sqrt(t_c * t_c + 2 * m.soft_to_hard_m[0] / a) - t_c)
        breach = math.floor((v - env.max_wind) * 100) / 100
        if breach > 0 and m.soft_drift_vertical_m <= m.soft_to_hard_m[1] + 1e-9:
            fix += f" or environment.breach_speed <= {breach:.2f} (m/s)"
    return fix


_LIMIT_KEYS = {"horizontal speed": ("max_speed_xy", 1), "climb rate": ("max_speed_up", 1),
               "descent rate": ("max_speed_down", 1), "acceleration": ("max_accel", 2), "jerk": ("max_jerk", 3)}
"""Per `validation.limit_excesses` label: the `[vehicle]` key and the power of 1 / time the peak scales with."""


def _limit_failure(src: ShowSource, seg: Segments, breaks: np.ndarray, coeffs: np.ndarray, label: str, value: float,
                   limit: float, drone: int, t: float) -> str:
    """A vehicle-limit excess as a failure line: the key to change first, the phase active at `t`, the fix."""
    key, power = _LIMIT_KEYS[label]
    raise_limit = f"vehicle.{key} >= {math.ceil(value * 100) / 100:.2f}"
    what = f"drone {drone + 1}: {label} {value:.3f} at t={t:.2f} s exceeds the limit {limit:g}"
    at_key, phase = _phase_at(src, seg, t)
    fix = raise_limit
    k = next((k for k, f in enumerate(src.formations) if at_key.startswith(f"{f.key}.")), None)
    if k is not None and at_key.endswith(".hold") and src.formations[k].motion is not None:
        f = src.formations[k]
        hold = _hold_for_limits(src, f, _eval_pieces(breaks, coeffs, np.array([f.at_s]))[0],
                                (value / limit) ** (1.0 / power))
        if hold is not None:
            fix = f"{f.key}.hold >= {hold:.1f}"
            if k + 1 < len(src.formations):
                nxt = src.formations[k + 1]
                fix += f" (and {nxt.key}.at >= {nxt.at_s + hold - f.hold_s:.1f}, keeping its transition)"
            fix += f", or {raise_limit}"
    return f"{at_key}: {what} during {phase}; set {fix}"


def _phase_at(src: ShowSource, seg: Segments, t: float) -> tuple[str, str]:
    """(the key that sets it, a description) of the part of the show flown at show time `t`.

    Take-off (`takeoff.altitude`), the transition to formation K (`formation[K].at`), its hold or motion
    (`formation[K].hold`), the landing (`takeoff.home`); times from the source and the segments.
    """
    if t <= seg.takeoff_end_s + 1e-9:
        return "takeoff.altitude", f"the take-off (0.00-{seg.takeoff_end_s:.2f} s)"
    prev_end = seg.takeoff_end_s
    for f in src.formations:
        label = _formation_label(f)
        if t <= f.at_s + 1e-9:
            return f"{f.key}.at", f"the transition to {label} ({prev_end:.2f}-{f.at_s:.2f} s)"
        if t <= f.at_s + f.hold_s + 1e-9:
            kind = f.motion.kind if f.motion is not None else "hold"
            return f"{f.key}.hold", f"the {kind} of {label} ({f.at_s:.2f}-{f.at_s + f.hold_s:.2f} s)"
        prev_end = f.at_s + f.hold_s
    return "takeoff.home", f"the landing (from {prev_end:.2f} s)"


def _hold_for_limits(src: ShowSource, f: Formation, pos: np.ndarray, ratio: float) -> float | None:
    """The shortest hold, to 0.1 s, at which `f`'s motion keeps every vehicle limit (replanned and checked).

    A hold stretched by `ratio` (exact when the motion's profile scales uniformly in time), lengthened by 5 %
    steps until it passes, bounds it from above; bisection between the given hold and that bound finds it.
    None when no hold up to 40 such steps passes.
    """
    lim = src.vehicle
    limits = (lim.max_speed_xy, lim.max_speed_up, lim.max_speed_down, lim.max_accel, lim.max_jerk)

    def passes(hold: float) -> bool:
        try:
            p = plan_motion(f.motion, pos, np.asarray(f.shape.center, dtype=float), 0.0, hold, lim, "check")
        except (TransitionTooShort, MotionError, SplineError):
            return False
        return not limit_excesses(measure_dynamics(p.breaks, p.coeffs, airborne=(0.0, hold)), limits, 1e-6)

    hi = math.ceil(f.hold_s * max(ratio, 1.0) * 10) / 10
    for _ in range(40):
        if passes(hi):
            break
        hi = math.ceil(hi * 1.05 * 10) / 10
    else:
        return None
    lo = math.floor(f.hold_s * 10) / 10                 # refused as it is
    while hi - lo > 0.1 + 1e-9:
        mid = math.ceil((lo + hi) / 2 * 10) / 10
        if mid >= hi:
            break
        if passes(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _validate(ctx: _Context, breaks: np.ndarray, coeffs: np.ndarray, seg: Segments) -> Validation:
    src = ctx.src
    lim = src.vehicle
    dyn = measure_dynamics(breaks, coeffs, airborne=(seg.takeoff_end_s, seg.landing_start_s))
    failures = [_limit_failure(src, seg, breaks, coeffs, *excess) for excess in limit_excesses(
                    dyn, (lim.max_speed_xy, lim.max_speed_up, lim.max_speed_down, lim.max_accel, lim.max_jerk), 1e-6)]
    if dyn.min_altitude < src.safety.min_altitude - 1e-6:
        drone, t = dyn.where_min_altitude
        key, phase = _phase_at(src, seg, t)
        failures.append(f"{key}: drone {drone + 1}: altitude {dyn.min_altitude:.2f} m at t={t:.2f} s is below "
                        f"safety.min_altitude = {src.safety.min_altitude:g} m during {phase}; set "
                        f"safety.min_altitude <= {math.floor(dyn.min_altitude * 100) / 100:.2f} or fly higher there")
    half = np.asarray(src.geofence.performance) / 2.0
    lo, hi = np.asarray(dyn.bounds_min), np.asarray(dyn.bounds_max)
    if np.any(np.abs(lo[:2]) > half[:2] + 1e-6) or np.any(np.abs(hi[:2]) > half[:2] + 1e-6) or \
            hi[2] > src.geofence.performance[2] + 1e-6:
        need = [max(math.ceil(2 * max(abs(lo[k]), abs(hi[k]))), math.ceil(src.geofence.performance[k]))
                for k in range(2)] + [max(math.ceil(hi[2]), math.ceil(src.geofence.performance[2]))]
        failures.append(f"geofence.performance: paths reach {_fmt(lo)} .. {_fmt(hi)} m, outside the performance zone "
                        f"{list(src.geofence.performance)} m; set geofence.performance = {need} (soft and hard "
                        "larger still) or keep the formations further in")
    if seg.end_s > lim.endurance_s:
        failures.append(f"vehicle.endurance: flight time {seg.end_s:.1f} s exceeds vehicle.endurance = "
                        f"{lim.endurance_s:g} s; shorten the show by {seg.end_s - lim.endurance_s:.1f} s or set "
                        f"vehicle.endurance >= {math.ceil(seg.end_s)}")
    failures += _margin_and_energy_failures(src, breaks, coeffs, seg)
    encounters = []
    for name, check in ctx.checks:
        for a in check.closest:
            encounters.append(Encounter(a.a + 1, a.b + 1, a.t_s, a.distance_m, name))
        for v in check.violations:
            failures.append(f"{name}: drones {v.a + 1} and {v.b + 1} are {v.distance_m:.2f} m apart at "
                            f"t={v.t_s:.2f} s")
    encounters.sort(key=lambda e: (e.distance_m, e.t_s))
    seen: set[tuple[int, int]] = set()
    distinct = []
    for e in encounters:  # each pair once, at its closest
        if (e.drone_a, e.drone_b) not in seen:
            seen.add((e.drone_a, e.drone_b))
            distinct.append(e)
    # Ties named by the lowest pair, as `validate` names them.
    encounters = tie_first(distinct, lambda e: (e.distance_m, e.drone_a, e.drone_b, e.t_s))
    return Validation(
        passed=not failures,
        min_separation_m=src.safety.min_separation,
        closest=tuple(encounters[:10]),
        peak_speed_xy_mps=dyn.speed_xy,
        peak_speed_up_mps=dyn.speed_up,
        peak_speed_down_mps=dyn.speed_down,
        peak_accel_mps2=dyn.accel,
        peak_jerk_mps3=dyn.jerk,
        min_altitude_m=dyn.min_altitude,
        bounds_min_m=tuple(float(x) for x in lo),
        bounds_max_m=tuple(float(x) for x in hi),
        flight_time_s=seg.end_s,
        failures=tuple(failures),
        notes=tuple(ctx.notes),
    )
