#!/usr/bin/env python3
"""Outline shapes: closest two slots and placement time, against even arc spacing.

    python bench/shapes.py

For stars and hearts of several sizes, places the slots with
`formations.outline_slots` (corners fixed, bisection on the smallest chord
distance, relaxation) and with even spacing along the outline (the naive
way, what the compiler did before), in this process, and prints the closest
distance of each, their ratio, and the CPU time of the placement.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from choreography.formations import closest_pair, shape_points  # noqa: E402
from choreography.source import Shape  # noqa: E402


def arc_spaced(vertices: np.ndarray, count: int) -> np.ndarray:
    """`count` points spaced evenly by arc length along a closed polygon (the naive placement)."""
    closed = np.vstack([vertices, vertices[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(count) * cum[-1] / count
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    return closed[k] + ((s - cum[k]) / seg[k])[:, None] * (closed[k + 1] - closed[k])


def star_vertices(tips: int, outer: float, inner: float) -> np.ndarray:
    ang = math.pi / 2 + math.pi * np.arange(2 * tips) / tips
    rad = np.where(np.arange(2 * tips) % 2 == 0, outer, inner)
    return np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])


def main() -> int:
    print(f"{'shape':32s} {'naive m':>8s} {'placed m':>9s} {'ratio':>6s} {'cpu s':>7s}")
    for count, tips, outer, inner in [(49, 5, 15.0, 6.0), (49, 5, 22.0, 8.8), (100, 5, 25.0, 10.0),
                                      (200, 6, 40.0, 20.0), (300, 5, 40.0, 16.0)]:
        naive = closest_pair(np.column_stack([arc_spaced(star_vertices(tips, outer, inner), count),
                                              np.zeros(count)]))[2]
        t0 = time.process_time()
        pts = shape_points(Shape("star", (0.0, 0.0, 30.0), count=count, tips=tips, outer=outer, inner=inner))
        cpu = time.process_time() - t0
        d = closest_pair(pts)[2]
        print(f"{f'star {count} x {tips} tips {outer:g}/{inner:g} m':32s} {naive:8.3f} {d:9.3f} "
              f"{d / naive:6.2f} {cpu:7.3f}")
    for count, size in [(60, 20.0), (200, 40.0)]:
        t0 = time.process_time()
        pts = shape_points(Shape("heart", (0.0, 0.0, 30.0), count=count, size=size))
        cpu = time.process_time() - t0
        print(f"{f'heart {count} size {size:g} m':32s} {'':8s} {closest_pair(pts)[2]:9.3f} {'':6s} {cpu:7.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
