"""Formation shapes: turn a :class:`~choreography.source.Shape` into slot positions.

Every 2-D shape is drawn in its own (u, v) coordinates centred on zero, mapped
into the show frame by `plane` (`xy`: u->x, v->y; `xz`: u->x, v->z; `yz`:
u->y, v->z), then rotated by `orientation` (extrinsic x, y, z, degrees) and
moved to `center`. Sphere and points are 3-D and skip the plane step.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .separation import SEPARATION_TOLERANCE_M
from .source import Shape

_CORNER_COST = 1.1
"""Outline slots leave the corners only when that makes the closest two slots this much farther apart."""

_ARC_FLOOR = 0.95
"""Nor when keeping them leaves the closest two slots below this fraction of what even arc spacing gives."""

_OUTLINE_RESOLUTION = 32
"""Candidate points per slot along an outline (the slots' placement resolution, ~3 % of their spacing)."""


def shape_points(shape: Shape) -> np.ndarray:
    """Slot positions of a shape.

    Args:
        shape: a validated shape.

    Returns:
        (K, 3) float64, metres, show frame.
    """
    kind = shape.kind
    if kind == "grid":
        uv = _grid(shape.rows, shape.cols, shape.spacing)
    elif kind == "line":
        uv = _line(shape.count, shape.length)
    elif kind == "circle":
        uv = _circle(shape.count, shape.radius, math.radians(shape.start_angle_deg))
    elif kind == "star":
        uv = _star(shape.count, shape.tips, shape.outer, shape.inner)
    elif kind == "heart":
        uv = _heart(shape.count, shape.size)
    elif kind == "sphere":
        local = _fibonacci_sphere(shape.count, shape.radius)
    elif kind == "points":
        local = np.asarray(shape.points, dtype=float).reshape(-1, 3)
    else:  # pragma: no cover - the parser only lets the kinds above through
        raise ValueError(f"unknown shape kind {kind!r}")
    if kind not in ("sphere", "points"):
        local = _to_plane(uv, shape.plane)
    if any(shape.orientation_deg):
        local = Rotation.from_euler("xyz", shape.orientation_deg, degrees=True).apply(local)
    return local + np.asarray(shape.center, dtype=float)


def closest_pair(points: np.ndarray) -> tuple[int, int, float]:
    """The two closest points of a set.

    Args:
        points: (K, 3) float64, metres.

    Returns:
        (i, j, distance) with i < j; (-1, -1, inf) for fewer than two points.
    """
    if len(points) < 2:
        return -1, -1, math.inf
    dist, idx = cKDTree(points).query(points, k=2)
    i = int(np.argmin(dist[:, 1]))
    j = int(idx[i, 1])
    return min(i, j), max(i, j), float(dist[i, 1])


def _to_plane(uv: np.ndarray, plane: str) -> np.ndarray:
    out = np.zeros((len(uv), 3))
    a, b = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[plane]
    out[:, a] = uv[:, 0]
    out[:, b] = uv[:, 1]
    return out


def _grid(rows: int, cols: int, spacing: tuple[float, float]) -> np.ndarray:
    u = (np.arange(cols) - (cols - 1) / 2.0) * spacing[0]
    v = (np.arange(rows) - (rows - 1) / 2.0) * spacing[1]
    uu, vv = np.meshgrid(u, v)
    return np.column_stack([uu.ravel(), vv.ravel()])


def _line(count: int, length: float) -> np.ndarray:
    u = np.linspace(-length / 2.0, length / 2.0, count) if count > 1 else np.zeros(1)
    return np.column_stack([u, np.zeros(count)])


def _circle(count: int, radius: float, start_rad: float) -> np.ndarray:
    ang = start_rad + 2.0 * math.pi * np.arange(count) / count
    return radius * np.column_stack([np.cos(ang), np.sin(ang)])


def outline_slots(outline: np.ndarray, corners: np.ndarray, count: int) -> np.ndarray:
    """`count` slots on a closed outline, as far apart as the outline allows.

    Corners get a slot each (unless leaving them makes the closest two slots
    more than `_CORNER_COST` times farther apart, as when there are barely
    more slots than corners, or farther apart at all when with the corners
    they would be closer than `_ARC_FLOOR` times the gap of even arc
    spacing); the others are placed to maximise the smallest chord distance
    between any two slots, measured in space (not along the outline: two slots
    either side of a sharp tip are much closer than their arc spacing):

    1. bisection on the target distance d: a greedy walk along the outline from
       corner 0 puts a slot at the first point at least d (straight line) from
       every corner and every slot placed so far; d is feasible when the walk
       places `count` slots or more. The largest feasible d is found to 0.1 %;
       the walk's extra slots (from the placement resolution) are dropped
       evenly round the outline.
    2. relaxation: each slot in turn moves, between its neighbours along the
       outline, to the point farthest from every other slot; the smallest
       distance never decreases, and the slack of the walk (bunched at the end
       of each edge) spreads out.

    With no more slots than corners, the best (largest smallest distance) of
    corners picked evenly, corners picked farthest-first, and the walk with
    only the first corner fixed.

    Args:
        outline: (M, 2) vertices of the closed outline (the last joins the
            first), densely sampled where it is curved.
        corners: indices into `outline` of its corners (slots fixed there).
        count: number of slots, >= 1.

    Returns:
        (count, 2) float64 slots in outline order, starting at the first corner.
    """
    cand, arc, length, corner_idx = _outline_candidates(outline, corners, count)
    if count <= len(corner_idx):
        # Fewer slots than corners: the best of corners picked evenly round the outline,
        # corners picked farthest-first, and the walk with only the first corner fixed.
        options = [corner_idx[np.round(np.linspace(0, len(corner_idx), count, endpoint=False)).astype(int)],
                   _spread_corners(cand, corner_idx, count)]
        if count > 1:
            options.append(_place(cand, arc, length, corner_idx[:1], count))
        return cand[np.sort(max(options, key=lambda o: closest_pair(cand[o])[2]))]
    fixed = _place(cand, arc, length, corner_idx, count)
    # Corners are where a shape reads best, so they keep their slots unless that costs much:
    # with barely more slots than corners (an edge split once) the walk from one corner does better.
    free = _place(cand, arc, length, corner_idx[:1], count)
    d_fixed, d_free = closest_pair(cand[fixed])[2], closest_pair(cand[free])[2]
    # Nor when they leave the slots closer than even arc spacing would (by more than _ARC_FLOOR).
    if d_free > _CORNER_COST * d_fixed or (d_free > d_fixed and d_fixed < _ARC_FLOOR * _arc_spaced_gap(outline, count)):
        fixed = free
    return cand[np.sort(fixed)]


def _arc_spaced_gap(outline: np.ndarray, count: int) -> float:
    """Closest distance of `count` slots spaced evenly by arc length round the outline from its first vertex."""
    closed = np.vstack([outline, outline[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(count) * cum[-1] / count
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    f = np.where(seg[k] > 0, (s - cum[k]) / np.where(seg[k] > 0, seg[k], 1.0), 0.0)
    pts = closed[k] + f[:, None] * (closed[k + 1] - closed[k])
    return closest_pair(np.column_stack([pts, np.zeros(count)]))[2]


def _place(cand: np.ndarray, arc: np.ndarray, length: float, corner_idx: np.ndarray, count: int) -> np.ndarray:
    """Candidate indices of `count` slots: the fixed corners, then bisection on the walk's distance, relaxed."""
    tree = cKDTree(cand)
    lo, hi = 0.0, length / count
    chosen = _greedy_walk(cand, tree, corner_idx, lo, count)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        got = _greedy_walk(cand, tree, corner_idx, mid, count)
        if len(got) >= count:
            lo, chosen = mid, got
        else:
            hi = mid
        if hi - lo < 1e-3 * hi:
            break
    chosen = np.sort(_drop_extra(chosen, corner_idx, count))
    relaxed = _relax(cand, arc, length, chosen.copy(), set(int(c) for c in corner_idx))
    if closest_pair(cand[relaxed])[2] >= closest_pair(cand[chosen])[2]:
        chosen = relaxed
    return chosen


def _outline_candidates(outline: np.ndarray, corners: np.ndarray, count: int):
    """Candidate slot positions: the outline resampled finely by arc length, corners included exactly."""
    closed = np.vstack([outline, outline[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(cum[-1])
    step = length / (count * _OUTLINE_RESOLUTION)
    s = np.arange(0.0, length, step)
    s = np.union1d(s, cum[np.asarray(corners, dtype=int)])
    s = s[s < length - 1e-12 * length]
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    f = np.where(seg[k] > 0, (s - cum[k]) / np.where(seg[k] > 0, seg[k], 1.0), 0.0)
    pts = closed[k] + f[:, None] * (closed[k + 1] - closed[k])
    corner_idx = np.searchsorted(s, cum[np.asarray(corners, dtype=int)])
    return pts, s, length, np.unique(corner_idx)


def _greedy_walk(cand: np.ndarray, tree: cKDTree, corner_idx: np.ndarray, d: float, count: int) -> np.ndarray:
    """Candidate indices of the corners, then of the slots a greedy walk at distance d places.

    The walk goes round the whole outline (so its slack is spread by
    :func:`_drop_extra`, not left as an empty tail), stopping early only once
    it has a quarter more slots than needed (d is then far too small).
    """
    m = len(cand)
    blocked = np.zeros(m, dtype=bool)
    placed = [int(c) for c in corner_idx]
    for c in placed:
        blocked[tree.query_ball_point(cand[c], d * (1 - 1e-12))] = True
    first = placed[0] if placed else 0
    order = np.r_[np.arange(first, m), np.arange(0, first)]   # round the outline from the first corner
    pos = 0
    chunk = 4 * _OUTLINE_RESOLUTION
    while len(placed) <= count + count // 4 + 2 and pos < m:
        window = blocked[order[pos:pos + chunk]]
        free = np.flatnonzero(~window)
        if not len(free):
            pos += chunk
            continue
        pos += int(free[0])
        j = int(order[pos])
        placed.append(j)
        blocked[tree.query_ball_point(cand[j], d * (1 - 1e-12))] = True
    return np.array(placed, dtype=int)


def _drop_extra(chosen: np.ndarray, corner_idx: np.ndarray, count: int) -> np.ndarray:
    """Keep `count` slots: every corner and evenly picked walk slots."""
    free = np.sort(chosen[len(corner_idx):])
    keep = count - len(corner_idx)
    if len(free) > keep:
        free = free[np.round(np.linspace(0, len(free) - 1, keep)).astype(int)] if keep > 0 else free[:0]
    return np.r_[corner_idx, free].astype(int)


def _relax(cand: np.ndarray, arc: np.ndarray, length: float, chosen: np.ndarray, fixed: set[int],
           sweeps: int = 8) -> np.ndarray:
    """Move each free slot, between its outline neighbours, to the candidate farthest from all other slots.

    A slot's candidates lie within the arc to its two neighbours, so only
    slots within that arc plus the larger of the two gaps of it can be its
    nearest (its neighbours are at most that far); the search uses a k-d
    tree of the slots, rebuilt each sweep, with that reach padded by the
    largest move a sweep allows (one gap).
    """
    chosen = np.sort(chosen)
    m = len(cand)
    for _ in range(sweeps):
        moved = 0
        tree = cKDTree(cand[chosen])
        gaps = np.diff(np.r_[arc[chosen], arc[chosen[0]] + length])    # gap k: slot k to slot k + 1
        pad = float(gaps.max())
        for k in range(len(chosen)):
            j = int(chosen[k])
            if j in fixed:
                continue
            prev, nxt = int(chosen[k - 1]), int(chosen[(k + 1) % len(chosen)])
            span = np.arange(prev + 1, nxt if nxt > prev else nxt + m) % m
            if not len(span):
                continue
            g0, g1 = gaps[k - 1], gaps[k]
            near = tree.query_ball_point(cand[j], g0 + g1 + max(g0, g1) + 2 * pad)
            near = np.array([x for x in near if x != k], dtype=int)
            if not len(near):
                continue
            others = cand[chosen[near]]
            dist = np.sqrt(((cand[span][:, None] - others[None]) ** 2).sum(axis=-1)).min(axis=1)
            best = int(np.argmax(dist))
            here = float(np.sqrt(((cand[j] - others) ** 2).sum(axis=-1)).min())
            if dist[best] > here * (1 + 1e-9) and span[best] != j:
                chosen[k] = int(span[best])
                moved += 1
        if not moved:
            break
    return chosen


def _spread_corners(cand: np.ndarray, corner_idx: np.ndarray, count: int) -> np.ndarray:
    """`count` of the corners, chosen farthest-first from corner 0."""
    pick = [int(corner_idx[0])]
    nearest = np.linalg.norm(cand[corner_idx] - cand[pick[0]], axis=1)
    while len(pick) < count:
        k = int(np.argmax(nearest))
        pick.append(int(corner_idx[k]))
        nearest = np.minimum(nearest, np.linalg.norm(cand[corner_idx] - cand[corner_idx[k]], axis=1))
    return np.sort(np.array(pick))


def _star(count: int, tips: int, outer: float, inner: float) -> np.ndarray:
    ang = math.pi / 2 + math.pi * np.arange(2 * tips) / tips
    rad = np.where(np.arange(2 * tips) % 2 == 0, outer, inner)
    vertices = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    return outline_slots(vertices, np.arange(2 * tips), count)


def _heart(count: int, size: float) -> np.ndarray:
    # A square turned 45 degrees with a semicircle on each upper side. Unlike the
    # classic parametric heart, whose lobes meet in a tangent cusp (points on
    # either side of the notch crowd together), its notch is a right angle, so
    # slots spaced along the outline stay spaced in space too.
    h = size / (2.0 * (0.5 + math.sqrt(0.5)))  # half-diagonal of the square; width is 2.414 h
    r = h / math.sqrt(2.0)
    arc = np.linspace(0.0, math.pi, 256, endpoint=False)
    # Right lobe: centre (h/2, h/2), from the notch (0, h) clockwise to (h, 0).
    a0 = math.atan2(h / 2, -h / 2)
    right = np.column_stack([h / 2 + r * np.cos(a0 - arc), h / 2 + r * np.sin(a0 - arc)])
    # Left lobe: centre (-h/2, h/2), from (-h, 0) clockwise to the notch.
    a1 = math.atan2(-h / 2, -h / 2)
    left = np.column_stack([-h / 2 + r * np.cos(a1 - arc), h / 2 + r * np.sin(a1 - arc)])
    outline = np.vstack([right, [[h, 0.0], [0.0, -h]], left])
    # Corners: the notch (0, h) and the bottom tip (0, -h); the lobes join the lower sides tangentially.
    pts = outline_slots(outline, np.array([0, len(right) + 1]), count)
    pts[:, 1] -= (h / 2 + r - h) / 2.0  # centre the height (top h/2 + r, bottom -h)
    return pts


def _fibonacci_sphere(count: int, radius: float) -> np.ndarray:
    if count == 1:
        return np.zeros((1, 3))
    k = np.arange(count) + 0.5
    z = 1.0 - 2.0 * k / count
    r = np.sqrt(1.0 - z * z)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    return radius * np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def spacing_advice(shape: Shape, min_separation: float, key: str = "") -> str:
    """What would make a shape's slots at least `min_separation` apart: the size that fits, and the count that fits.

    Every shape scales with its size (spacing, length, radius, outer/inner,
    size, the points' offsets), and so does its closest pair, so the size
    needed is the size times min_separation / (closest distance), rounded up
    to 0.1 m and checked by placing the slots again. Shapes with a `count`
    also get the largest count that fits at the given size. Two slots count
    as too close only below min_separation - `SEPARATION_TOLERANCE_M`, as in
    every separation check.

    Args:
        shape: a validated shape.
        min_separation: m.
        key: the shape's key path (``formation[2].shape``), written before each key
            named; empty: bare keys.

    Returns:
        A clause such as "set formation[2].shape.outer >= 11.8 m and formation[2].shape.inner
        >= 4.7 m (scaled together), or formation[2].shape.count <= 40"; empty when the slots are
        already apart.
    """
    floor = min_separation - SEPARATION_TOLERANCE_M
    d = closest_pair(shape_points(shape))[2]
    if not (math.isfinite(d) and d < floor):
        return ""
    k_ = f"{key}." if key else ""
    if d <= 0:
        return f"two slots coincide; move them apart ({k_}points)" if shape.kind == "points" else \
            "two slots coincide; move them apart"

    def fits(candidate: Shape) -> bool:
        return closest_pair(shape_points(candidate))[2] >= floor

    kind = shape.kind
    if kind == "grid":
        sx, sy = shape.spacing
        need = [sx, sy]
        for axis, used in ((0, shape.cols > 1), (1, shape.rows > 1)):
            if used and need[axis] < min_separation:
                need[axis] = _round_up(min_separation)
        while not fits(replace(shape, spacing=(need[0], need[1]))):
            need = [round(v + 0.1, 1) if v < min_separation + 1.0 else v for v in need]
        value = f"{need[0]:g}" if need[0] == need[1] else f"[{need[0]:g}, {need[1]:g}]"
        return f"set {k_}spacing = {value}"
    if kind == "points":
        k = math.ceil(min_separation / d * 100 - 1e-6) / 100
        while not fits(replace(shape, points=tuple(tuple(c * k for c in p) for p in shape.points))):
            k += 0.01
        return f"scale {k_}points by {k:.2f} about the centre"
    fields = {"line": ("length",), "circle": ("radius",), "sphere": ("radius",), "star": ("outer", "inner"),
              "heart": ("size",)}[kind]
    k = min_separation / d
    sizes = {f: _round_up(getattr(shape, f) * k) for f in fields}
    for _ in range(100):
        if fits(replace(shape, **sizes)):
            break
        sizes = {f: round(v + 0.1, 1) for f, v in sizes.items()}
    advice = "set " + " and ".join(f"{k_}{f} >= {v:g} m" for f, v in sizes.items())
    if len(fields) > 1:
        advice += " (scaled together)"
    most = _most_slots(shape, floor)
    if most is not None and most >= 1:
        advice += f", or {k_}count <= {most} (the rest parked)"
    return advice


def _round_up(x: float) -> float:
    """x rounded up to 0.1 (rounding noise just above a tenth stays on it; callers check the result)."""
    return math.ceil(x * 10.0 - 1e-6) / 10.0


def _most_slots(shape: Shape, min_separation: float) -> int | None:
    """Largest count that keeps the slots apart at the shape's size; None for shapes without a count."""
    if shape.kind not in ("line", "circle", "sphere", "star", "heart"):
        return None
    if shape.kind == "line":
        return int(math.floor(shape.length / min_separation * (1 + 1e-12))) + 1
    if shape.kind == "circle":
        if min_separation > 2 * shape.radius:
            return 1
        return max(int(math.floor(math.pi / math.asin(min_separation / (2 * shape.radius)) * (1 + 1e-12))), 1)

    def fits(n: int) -> bool:
        return closest_pair(shape_points(replace(shape, count=n)))[2] >= min_separation

    lo, hi = 1, shape.count      # fits(lo); not fits(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if fits(mid):
            lo = mid
        else:
            hi = mid
    return lo
