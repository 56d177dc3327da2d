"""Formation shapes: turn a :class:`~choreography.source.Shape` into slot positions.

Every 2-D shape is drawn in its own (u, v) coordinates centred on zero, mapped
into the show frame by `plane` (`xy`: u->x, v->y; `xz`: u->x, v->z; `yz`:
u->y, v->z), then rotated by `orientation` (extrinsic x, y, z, degrees) and
moved to `center`. Sphere and points are 3-D and skip the plane step.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .source import Shape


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


def _polyline_samples(vertices: np.ndarray, count: int) -> np.ndarray:
    """`count` points spaced evenly by arc length along a closed polygon, from vertex 0."""
    closed = np.vstack([vertices, vertices[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(count) * cum[-1] / count
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    f = (s - cum[k]) / seg[k]
    return closed[k] + f[:, None] * (closed[k + 1] - closed[k])


def _star(count: int, tips: int, outer: float, inner: float) -> np.ndarray:
    ang = math.pi / 2 + math.pi * np.arange(2 * tips) / tips
    rad = np.where(np.arange(2 * tips) % 2 == 0, outer, inner)
    vertices = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    return _polyline_samples(vertices, count)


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
    pts = _polyline_samples(outline, count)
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
