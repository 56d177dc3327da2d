"""Assignment: optimal against brute force, centroid shift, parking, the CAPT guarantee."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from choreography.assignment import CAPT_FACTOR, assign_slots, assign_with_parking, capt_condition
from choreography.separation import closest_approach_lines

coords = st.floats(-50, 50, allow_nan=False, allow_infinity=False)


def _cost(a, b, perm):
    return float(np.sum((a - b[perm]) ** 2))


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 6).flatmap(lambda n: st.tuples(arrays(float, (n, 3), elements=coords),
                                                      arrays(float, (n, 3), elements=coords))))
def test_optimal_against_brute_force(sets):
    a, b = sets
    perm = assign_slots(a, b)
    assert sorted(perm) == list(range(len(a)))  # a permutation
    best = min(_cost(a, b, np.array(p)) for p in itertools.permutations(range(len(a))))
    assert _cost(a, b, perm) <= best + 1e-6 * (1 + best)


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 30).flatmap(lambda n: st.tuples(arrays(float, (n, 3), elements=coords),
                                                       arrays(float, (n, 3), elements=coords))))
def test_centroid_shift_keeps_the_optimum(sets):
    a, b = sets
    shifted = _cost(a, b, assign_slots(a, b, centroid_shift=True))
    raw = _cost(a, b, assign_slots(a, b, centroid_shift=False))
    assert abs(shifted - raw) <= 1e-6 * (1 + raw)


def test_parking_fills_every_formation_slot():
    rng = np.random.default_rng(3)
    starts = rng.uniform(-20, 20, (10, 3))
    slots = rng.uniform(-20, 20, (6, 3))
    park = rng.uniform(-20, 20, (10, 3)) + [100, 0, 0]   # far away: costly, still used for the spares
    cols = assign_with_parking(starts, np.vstack([slots, park]), 6)
    assert sorted(set(cols)) == sorted(cols) and len(cols) == 10
    assert set(range(6)) <= set(cols)
    assert np.sum(cols >= 6) == 4


def _spaced_points(rng, n, spacing, size):
    """Random points pairwise at least `spacing` apart (rejection sampling)."""
    pts = []
    while len(pts) < n:
        p = rng.uniform(-size, size, 3)
        if all(np.linalg.norm(p - q) >= spacing for q in pts):
            pts.append(p)
    return np.array(pts)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10**6), st.integers(2, 25))
def test_capt_guarantee(seed, n):
    """Turpin et al.: starts and goals >= 2*sqrt(2)*R apart => synchronised lines keep >= 2R."""
    rng = np.random.default_rng(seed)
    min_sep = 1.5
    starts = _spaced_points(rng, n, CAPT_FACTOR * min_sep, 12.0)
    goals = _spaced_points(rng, n, CAPT_FACTOR * min_sep, 12.0) + rng.uniform(-10, 10, 3)
    holds, spacing = capt_condition(starts, goals, min_sep)
    assert holds and spacing >= CAPT_FACTOR * min_sep
    perm = assign_slots(starts, goals)
    i, j = np.triu_indices(n, 1)
    d, _ = closest_approach_lines(starts, goals[perm] - starts, i, j)
    assert d.min() >= min_sep - 1e-9


def test_capt_can_fail_without_the_optimal_assignment():
    # Two drones swapping places head-on: the identity is not optimal, the swap crosses.
    starts = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    goals = np.array([[10.0, 0, 0], [0.0, 0, 0]])
    perm = assign_slots(starts, goals)
    assert list(perm) == [1, 0]
    d, _ = closest_approach_lines(starts, goals - starts, np.array([0]), np.array([1]))
    assert d[0] == 0.0  # the forced crossing meets head-on
