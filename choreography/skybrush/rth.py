"""A drone's `.skyb` return-home plan read off the compiled contingency plan's return windows.

The `.skyb` plan (libskybrush `src/rth_plan/rth_plan.c`) is a list of
entries at whole seconds of show time; a drone triggering return home at t
takes the first entry whose time is >= t, holds where it is until that time
plus the entry's pre-delay, climbs or descends by the pre-neck (relative to
where it holds) in the pre-neck's duration, flies a straight line to the
target's x, y at the arrival altitude in the entry's duration, and lands
where that leaves it (the landing speed is the autopilot's, not in the file).

The compiled plan (`choreography.contingency`, `docs/show-format.md`) has,
per return window (from, to], every drone's pick of a departure at or after
`to`, whose route glides out of the show, brakes to rest, climbs or descends
to the drone's layer (`to layer`), flies over its pad at that layer
(`over the pad`) and descends. One entry per window, at its end rounded up
to the second (the library's "first entry at or after the trigger" then
serves the window's triggers, give or take the fraction of a second
rounded over), says: go to the pad at the pick's layer (`RTH_GO_TO`, point
0 the pad), the pre-neck the move from the window end's show altitude to the
layer, the pre-delay the wait until the pick's vertical leg starts, the
pre-neck's duration until its horizontal leg starts, the duration until it
is over the pad (each to the second, never faster than the vehicle's speed
limits allow). What the format cannot carry is in `docs/skybrush.md`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..showfile.model import Show
from ..showfile.plan import RouteDeparture, RouteShape
from .skyb import RTH_GO_TO, RthEntry

TO_LAYER, OVER_THE_PAD = "to layer", "over the pad"
"""Names of the return route's legs the entries follow (`choreography.contingency.routes`)."""


@dataclass(frozen=True)
class WindowEntry:
    """One exported entry and the part of the compiled plan it stands for."""

    window: int
    """Index in the plan's return windows."""
    departure: RouteDeparture
    """The drone's pick in that window."""
    layer_m: float
    """The pick's layer: z of the final descent's start, over the pad, m."""
    entry: RthEntry
    """As written to the `.skyb` (lengths already on the block's scale)."""


def _legs(shape: RouteShape) -> tuple[float, float, float]:
    """(vertical leg start, horizontal leg start, horizontal leg end), s after the departure."""
    t = {leg.name: leg for leg in shape.legs}
    land = shape.legs[shape.land_leg].t0_s if shape.land_leg >= 0 else shape.duration_s
    over = t.get(OVER_THE_PAD)
    b = over.t0_s if over is not None else land
    c = over.t0_s + over.duration_s if over is not None else land
    up = t.get(TO_LAYER)
    a = up.t0_s if up is not None else b
    return a, b, c


def window_entries(show: Show, i: int, scale: int) -> list[WindowEntry]:
    """Drone i's return-home entries, one per return window of the compiled plan.

    Args:
        show: the compiled show, with its contingency plan.
        i: drone index from 0.
        scale: the block's coordinate unit, mm (altitudes and necks are
            rounded to it, so the file holds exactly these entries).

    Returns:
        The entries in time order, strictly increasing times (of windows
        ending within the same second, the last one's). Empty without a plan.
    """
    plan = show.contingency
    if plan is None:
        return []
    lim = show.limits
    pad = show.home[i]
    tr = show.trajectories[i]
    out: dict[int, WindowEntry] = {}
    for w, win in enumerate(plan.return_windows):
        dep = plan.departures[int(win.picks[i])]
        shape = plan.shapes[dep.shape]
        layer = float(shape.waypoints[i, shape.land_leg if shape.land_leg >= 0 else -1, 2])
        at = int(math.ceil(win.abort_to_s - 1e-6))
        p = tr.evaluate(float(win.abort_to_s))
        arrival_mm = round(layer * 1000.0 / scale) * scale
        neck_mm = round((layer - float(p[2])) * 1000.0 / scale) * scale
        a, b, c = (int(round(dep.depart_s + x)) for x in _legs(shape))
        neck_v = lim.max_speed_up_mps if neck_mm > 0 else lim.max_speed_down_mps
        start_v = max(a, at)
        neck_s = max(int(math.ceil(abs(neck_mm) / 1000.0 / neck_v - 1e-9)), b - start_v, 0)
        dist = float(np.hypot(*(pad[:2] - p[:2])))
        move_s = max(int(math.ceil(dist / lim.max_speed_xy_mps - 1e-9)), c - (start_v + neck_s), 1)
        entry = RthEntry(time_s=at, action=RTH_GO_TO, target=0, duration_s=move_s, arrival_altitude_mm=arrival_mm,
                         pre_neck_mm=neck_mm, pre_neck_s=neck_s, pre_delay_s=start_v - at)
        out[at] = WindowEntry(w, dep, layer, entry)
    return [out[k] for k in sorted(out)]


def rth_entries(show: Show, i: int, scale: int) -> tuple[np.ndarray, list[RthEntry]]:
    """Drone i's `.skyb` return-home plan: (points (1, 3) m: its pad, entries).

    Args:
        show: the compiled show.
        i: drone index from 0.
        scale: the block's coordinate unit, mm.

    Returns:
        The pad as the plan's one point, and `window_entries`' entries.
    """
    return show.home[i][None, :].copy(), [we.entry for we in window_entries(show, i, scale)]
