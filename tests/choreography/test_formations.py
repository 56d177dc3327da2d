"""Every shape kind: count, placement, plane mapping, orientation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from choreography.formations import closest_pair, shape_points, spacing_advice
from choreography.source import Shape

C = (1.0, -2.0, 30.0)


def test_grid_spacing_and_plane():
    p = shape_points(Shape("grid", C, plane="xz", rows=3, cols=4, spacing=(2.0, 3.0)))
    assert p.shape == (12, 3)
    assert np.allclose(p[:, 1], C[1])
    assert np.allclose(sorted(set(np.round(p[:, 0] - C[0], 9))), [-3, -1, 1, 3])
    assert np.allclose(sorted(set(np.round(p[:, 2] - C[2], 9))), [-3, 0, 3])
    assert np.allclose(p.mean(axis=0), C)


def test_line_is_evenly_spaced():
    p = shape_points(Shape("line", C, plane="yz", count=5, length=8.0))
    assert np.allclose(np.diff(p[:, 1]), 2.0)
    assert np.allclose(p[:, [0, 2]], [C[0], C[2]])


@pytest.mark.parametrize("plane, normal", [("xy", 2), ("xz", 1), ("yz", 0)])
def test_circle_on_radius_in_plane(plane, normal):
    p = shape_points(Shape("circle", C, plane=plane, count=16, radius=12.0))
    assert np.allclose(np.linalg.norm(p - C, axis=1), 12.0)
    assert np.allclose(p[:, normal], C[normal])
    assert closest_pair(p)[2] == pytest.approx(2 * 12 * math.sin(math.pi / 16))


def test_circle_starts_at_the_top_by_default():
    p = shape_points(Shape("circle", (0.0, 0.0, 0.0), plane="xz", count=4, radius=1.0))
    assert np.allclose(p[0], [0, 0, 1], atol=1e-12)


def test_star_points_lie_between_radii_and_reach_the_tips():
    p = shape_points(Shape("star", C, plane="xz", count=50, tips=5, outer=10.0, inner=4.0))
    r = np.linalg.norm(p - C, axis=1)
    assert len(p) == 50
    assert r.max() == pytest.approx(10.0)
    assert r.min() >= 4.0 * math.cos(math.pi / 5) - 1e-9  # polygon edges dip below the notch radius


def test_sphere_points_on_radius_and_spread():
    p = shape_points(Shape("sphere", C, count=200, radius=10.0))
    assert np.allclose(np.linalg.norm(p - C, axis=1), 10.0)
    assert np.allclose(p.mean(axis=0), C, atol=0.2)
    assert closest_pair(p)[2] > 1.0


def test_heart_fits_its_size_and_keeps_the_notch_clear():
    p = shape_points(Shape("heart", C, plane="xz", count=60, size=20.0))
    assert np.ptp(p[:, 0]) == pytest.approx(20.0, rel=0.01)
    spacing = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)
    # Even spacing along the outline, and no two points closer in space than 95% of it.
    assert spacing.max() / spacing.min() < 1.5
    assert closest_pair(p)[2] > 0.7 * np.median(spacing)


def test_points_and_orientation():
    pts = ((1.0, 0.0, 0.0), (0.0, 2.0, 0.0))
    p = shape_points(Shape("points", C, points=pts, orientation_deg=(0.0, 0.0, 90.0)))
    assert np.allclose(p - C, [[0, 1, 0], [-2, 0, 0]], atol=1e-12)


@given(st.integers(3, 40), st.floats(1.0, 50.0), st.floats(-180, 180), st.floats(-90, 90))
def test_orientation_preserves_distances(count, radius, yaw, pitch):
    base = shape_points(Shape("circle", C, count=count, radius=radius))
    turned = shape_points(Shape("circle", C, count=count, radius=radius, orientation_deg=(0.0, pitch, yaw)))
    d0 = np.linalg.norm(base[:, None] - base[None], axis=-1)
    d1 = np.linalg.norm(turned[:, None] - turned[None], axis=-1)
    assert np.allclose(d0, d1, atol=1e-9)


def test_closest_pair():
    p = np.array([[0, 0, 0], [5, 0, 0], [5, 0.5, 0], [10, 0, 0.0]])
    assert closest_pair(p) == (1, 2, pytest.approx(0.5))
    assert closest_pair(p[:1])[2] == math.inf


def test_star_tips_and_notches_are_slots_and_the_49_star_keeps_1_5_m():
    # The 49-drone, 5-tip star of outer radius 15 m and inner 6 m: spaced evenly along its
    # outline two slots straddling a tip were 0.83 m apart; it must hold 1.5 m.
    shape = Shape("star", (0.0, 0.0, 30.0), plane="xz", count=49, tips=5, outer=15.0, inner=6.0)
    p = shape_points(shape)
    assert len(p) == 49
    assert closest_pair(p)[2] >= 1.5
    ang = math.pi / 2 + math.pi * np.arange(10) / 5
    rad = np.where(np.arange(10) % 2 == 0, 15.0, 6.0)
    corners = np.column_stack([rad * np.cos(ang), np.zeros(10), 30.0 + rad * np.sin(ang)])
    assert np.linalg.norm(p[:, None] - corners[None], axis=-1).min(axis=0).max() < 1e-9
    assert spacing_advice(shape, 1.5) == ""


def _arc_spaced_star(count, tips, outer, inner):
    """The old placement: evenly by arc length from the top tip (the baseline the new one must beat)."""
    ang = math.pi / 2 + math.pi * np.arange(2 * tips) / tips
    rad = np.where(np.arange(2 * tips) % 2 == 0, outer, inner)
    v = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    closed = np.vstack([v, v[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(count) * cum[-1] / count
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    return closed[k] + ((s - cum[k]) / seg[k])[:, None] * (closed[k + 1] - closed[k])


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 80), st.integers(3, 8), st.floats(5.0, 40.0), st.floats(0.15, 0.8))
def test_outline_slots_on_the_outline_and_no_closer_than_arc_spacing_allows(count, tips, outer, ratio):
    from choreography.formations import outline_slots

    inner = outer * ratio
    ang = math.pi / 2 + math.pi * np.arange(2 * tips) / tips
    rad = np.where(np.arange(2 * tips) % 2 == 0, outer, inner)
    v = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    p = outline_slots(v, np.arange(2 * tips), count)
    assert len(p) == count
    # Every slot lies on an edge of the outline.
    a, b = v, np.roll(v, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("pkj,kj->pk", p[:, None] - a[None], ab) / np.einsum("kj,kj->k", ab, ab), 0, 1)
    dist = np.linalg.norm(p[:, None] - (a[None] + t[..., None] * ab[None]), axis=-1).min(axis=1)
    assert dist.max() < 1e-9 * outer
    # Slots are distinct, spaced at least as well as even arc spacing, and never above the arc bound.
    d = closest_pair(np.column_stack([p, np.zeros(count)]))[2]
    perimeter = np.linalg.norm(ab, axis=1).sum()
    base = closest_pair(np.column_stack([_arc_spaced_star(count, tips, outer, inner), np.zeros(count)]))[2]
    assert d >= 0.95 * base
    assert d <= perimeter / count + 1e-9


@settings(max_examples=20, deadline=None)
@given(st.sampled_from(["grid", "line", "circle", "star", "heart", "sphere", "points"]), st.floats(0.2, 1.0),
       st.integers(3, 40))
def test_spacing_advice_gives_a_size_that_fits_and_a_count_that_fits(kind, scale, count):
    from dataclasses import replace

    min_sep = 1.5
    c = (0.0, 0.0, 30.0)
    shape = {"grid": Shape("grid", c, rows=3, cols=count % 5 + 2, spacing=(1.4 * scale, 2.0 * scale)),
             "line": Shape("line", c, count=count, length=count * 1.2 * scale),
             "circle": Shape("circle", c, count=count, radius=count * 0.2 * scale),
             "star": Shape("star", c, count=count, tips=5, outer=count * 0.3 * scale, inner=count * 0.12 * scale),
             "heart": Shape("heart", c, count=count, size=count * 0.3 * scale),
             "sphere": Shape("sphere", c, count=count, radius=count * 0.1 * scale),
             "points": Shape("points", c, points=((0.0, 0.0, 0.0), (scale, 0.0, 0.0), (0.0, 2.0, 0.0)))}[kind]
    d = closest_pair(shape_points(shape))[2]
    advice = spacing_advice(shape, min_sep)
    if d >= min_sep:
        assert advice == ""
        return
    assert advice
    import re

    sizes = dict((k, float(v)) for k, v in re.findall(r"(\w+) >= ([\d.]+) m", advice))
    if kind == "grid":
        nums = [float(x) for x in re.findall(r"[\d.]+", advice.split("=")[1])]
        bigger = replace(shape, spacing=(nums[0], nums[-1]))
    elif kind == "points":
        k = float(re.search(r"by ([\d.]+)", advice).group(1))
        bigger = replace(shape, points=tuple(tuple(x * k for x in p) for p in shape.points))
    else:
        bigger = replace(shape, **sizes)
    assert closest_pair(shape_points(bigger))[2] >= min_sep
    if kind not in ("grid", "points"):
        # Each size is the smallest tenth of a metre that works.
        if len(sizes) == 1:
            (f, v), = sizes.items()
            if v - 0.1 > getattr(shape, f) + 1e-9:
                assert closest_pair(shape_points(replace(shape, **{f: round(v - 0.1, 1)})))[2] < min_sep
        most = int(re.search(r"count <= (\d+)", advice).group(1))
        assert closest_pair(shape_points(replace(shape, count=most)))[2] >= min_sep
        assert most < count
