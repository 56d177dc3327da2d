#!/usr/bin/env python3
"""Write a valid show source of N drones lasting about MINUTES minutes.

    python bench/make_show.py N MINUTES [-o FILE] [--formations K] [--seed S]

The show cycles through shapes sized so that neighbouring slots stay at least
2.5 x min_separation apart at any N: a vertical grid, a sphere, a horizontal
disc of concentric rings, a cube lattice, a torus and a twisted tower (the
last four as inline `points`). Transition windows leave comfortable room at
the vehicle limits; the zone grows with N. Output goes to stdout unless -o.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

MIN_SEP = 1.5
SPACING = 2.5 * MIN_SEP
V_XY = 6.0
V_Z = 2.0


def _grid_dims(n: int) -> tuple[int, int]:
    """rows x cols == n, as square as possible; else the smallest square-ish grid holding n."""
    for rows in range(int(math.isqrt(n)), 0, -1):
        if n % rows == 0 and n // rows <= 3 * rows:
            return rows, n // rows
    cols = math.ceil(math.sqrt(n))
    return math.ceil(n / cols), cols


def _disc(n: int) -> np.ndarray:
    pts = [(0.0, 0.0)]
    ring = 1
    while len(pts) < n:
        r = ring * SPACING
        k = int(2 * math.pi * r / SPACING)
        ang = 2 * math.pi * (np.arange(k) + 0.5 * (ring % 2)) / k
        pts.extend(zip(r * np.cos(ang), r * np.sin(ang)))
        ring += 1
    xy = np.array(pts[:n])
    return np.column_stack([xy, np.zeros(n)])


def _cube(n: int) -> np.ndarray:
    side = math.ceil(n ** (1 / 3))
    g = (np.arange(side) - (side - 1) / 2) * SPACING
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    return np.column_stack([x.ravel(), y.ravel(), z.ravel()])[:n]


def _torus(n: int) -> np.ndarray:
    minor_k = max(3, math.ceil(math.sqrt(n / 6)))
    r_minor = SPACING * minor_k / (2 * math.pi) * 1.05
    major_k = math.ceil(n / minor_k)
    r_major = max(SPACING * major_k / (2 * math.pi) * 1.05 + r_minor, 2 * r_minor + SPACING)
    i = np.arange(major_k * minor_k)
    u = 2 * math.pi * (i // minor_k) / major_k
    v = 2 * math.pi * (i % minor_k) / minor_k
    rr = r_major + r_minor * np.cos(v)
    pts = np.column_stack([rr * np.cos(u), rr * np.sin(u), r_minor * np.sin(v)])
    return pts[:n]


def _tower(n: int) -> np.ndarray:
    """Stacked rings, each turned half a step from the one below, about as tall as wide."""
    layers = max(1, round(math.sqrt(n / math.pi)))
    per_ring = math.ceil(n / layers)
    radius = max(SPACING * per_ring / (2 * math.pi) * 1.05, SPACING)
    pts = []
    for layer in range(layers):
        ang = 2 * math.pi * (np.arange(per_ring) + 0.5 * (layer % 2)) / per_ring
        pts.append(np.column_stack([radius * np.cos(ang), radius * np.sin(ang),
                                    np.full(per_ring, layer * SPACING)]))
    pts = np.vstack(pts)[:n]
    pts[:, 2] -= (layers - 1) * SPACING / 2
    return pts


def _sphere_radius(n: int) -> float:
    return SPACING * math.sqrt(n / (4 * math.pi)) * 1.1


def formation_points(n: int) -> dict[str, np.ndarray]:
    """The show's six shapes of n slots each, centred on the origin: name -> (n, 3) m."""
    from choreography.formations import shape_points
    from choreography.source import Shape

    rows, cols = _grid_dims(n)
    gu = (np.arange(cols) - (cols - 1) / 2) * SPACING
    gv = (np.arange(rows) - (rows - 1) / 2) * SPACING
    uu, vv = np.meshgrid(gu, gv)
    return {
        "grid": np.column_stack([uu.ravel(), np.zeros(uu.size), vv.ravel()])[:n],
        "sphere": shape_points(Shape("sphere", (0.0, 0.0, 0.0), radius=_sphere_radius(n), count=n)),
        "disc": _disc(n), "cube": _cube(n), "torus": _torus(n), "tower": _tower(n),
    }


def _points_toml(pts: np.ndarray) -> str:
    rows = ", ".join(f"[{x:.3f}, {y:.3f}, {z:.3f}]" for x, y, z in pts)
    return f"[{rows}]"


def make_show(n: int, minutes: float, n_formations: int | None = None) -> str:
    """The TOML text of a generated show.

    Each transition window is the exact time-optimal duration of that
    transition (optimal assignment, shared jerk-limited progress) plus 15% and
    a second; holds share what is left of the requested length.

    Args:
        n: number of drones.
        minutes: approximate length of the formation part, minutes.
        n_formations: number of formations; default two per minute.

    Returns:
        TOML text.
    """
    from choreography.assignment import assign_slots
    from choreography.source import VehicleLimits
    from choreography.trajectories import plan_progress

    limits = VehicleLimits(V_XY, 2.5, V_Z, 3.0, 10.0, 1e5)
    k = n_formations or max(1, int(round(2 * minutes)))
    rows, cols = _grid_dims(n)
    sphere_r = _sphere_radius(n)
    local = formation_points(n)
    height = max(np.ptp(p[:, 2]) for p in local.values())
    extent = max(np.ptp(p[:, :2], axis=0).max() for p in local.values())
    centre_z = 10.0 + height / 2
    pad_rows, pad_cols = _grid_dims(n)
    pad_spacing = 2.0 * MIN_SEP
    zone_xy = max(80.0, math.ceil((max(extent, pad_rows * pad_spacing) * 2.4 + 10) / 10) * 10)
    zone_z = max(60.0, math.ceil((centre_z + height / 2 + 15) / 10) * 10)
    pad_y = -(zone_xy / 2 - pad_rows * pad_spacing / 2 - 2)
    gx = (np.arange(pad_cols) - (pad_cols - 1) / 2) * pad_spacing
    gy = (np.arange(pad_rows) - (pad_rows - 1) / 2) * pad_spacing
    px, py = np.meshgrid(gx, gy)
    pads = np.column_stack([px.ravel(), py.ravel(), np.zeros(px.size)])[:n]
    takeoff_alt = 10.0

    kinds = ["grid", "sphere", "disc", "cube", "torus", "tower"]
    sequence = [kinds[i % len(kinds)] for i in range(k)]
    centre = np.array([0.0, 0.0, centre_z])
    pos = pads + np.array([0.0, pad_y, takeoff_alt])
    windows = []
    for kind in sequence:
        goal = local[kind] + centre
        goal = goal[assign_slots(pos, goal)]
        windows.append(1.15 * plan_progress(goal - pos, limits).duration_s + 1.0)
        pos = goal
    takeoff_s = plan_progress(np.tile([0.0, 0.0, takeoff_alt], (n, 1)), limits).duration_s
    hold = max(3.0, (minutes * 60.0 - sum(windows)) / k)
    out = [f"# Generated by bench/make_show.py: {n} drones, {k} formations, about {minutes:g} minutes.",
           "", "[show]", f'name = "generated {n} x {minutes:g} min"', f"drones = {n}",
           "origin = { lat = 1.2793553, lon = 103.8622635, amsl = 5.0 }", "rate = 50", "",
           "[vehicle]", f"max_speed_xy = {V_XY}", "max_speed_up = 2.5", f"max_speed_down = {V_Z}",
           "max_accel = 3.0", "max_jerk = 10.0", "endurance = 100000", "",
           "[safety]", f"min_separation = {MIN_SEP}", "min_altitude = 2.5", "",
           "[geofence]", f"performance = [{zone_xy:g}, {zone_xy:g}, {zone_z:g}]",
           f"soft = [{zone_xy + 20:g}, {zone_xy + 20:g}, {zone_z + 10:g}]",
           f"hard = [{zone_xy + 70:g}, {zone_xy + 70:g}, {zone_z + 20:g}]", "",
           "[takeoff]", f"altitude = {takeoff_alt}",
           f'home = {{ kind = "points", center = [0, {pad_y:.2f}, 0], points = {_points_toml(pads)} }}', ""]
    colors = ["#ff2000", "#ffd000", "#00a0ff", "#ffffff", "#ff00c0", "#40ff40"]
    t = takeoff_s
    for i, (kind, window) in enumerate(zip(sequence, windows)):
        t += window
        out += ["[[formation]]", f'name = "{kind} {i + 1}"', f"at = {t:.2f}", f"hold = {hold:.2f}"]
        if kind == "grid" and rows * cols == n:
            out.append(f'shape = {{ kind = "grid", rows = {rows}, cols = {cols}, spacing = {SPACING}, '
                       f'center = [0, 0, {centre_z:.2f}], plane = "xz" }}')
        elif kind == "sphere":
            out.append(f'shape = {{ kind = "sphere", radius = {sphere_r:.4f}, center = [0, 0, {centre_z:.2f}] }}')
        else:
            out.append(f'shape = {{ kind = "points", center = [0, 0, {centre_z:.2f}], '
                       f"points = {_points_toml(local[kind])} }}")
        out += [f'lights = {{ color = "{colors[i % len(colors)]}", fade = 1.0 }}', ""]
        t += hold
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("drones", type=int)
    parser.add_argument("minutes", type=float)
    parser.add_argument("-o", "--output", help="file to write (default stdout)")
    parser.add_argument("--formations", type=int, help="number of formations (default 2 per minute)")
    args = parser.parse_args(argv)
    if args.drones < 1 or args.minutes <= 0:
        parser.error("drones must be >= 1 and minutes > 0")
    text = make_show(args.drones, args.minutes, args.formations)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
