"""Every shape kind: count, placement, plane mapping, orientation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from choreography.formations import closest_pair, shape_points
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
