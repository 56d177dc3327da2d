"""Assignment: optimal against brute force and dense scipy, centroid shift, transport rewrite, parking, CAPT."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from choreography.assignment import (CAPT_FACTOR, assign_slots, assign_with_parking, bures_map, capt_condition,
                                     transport_costs)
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


def _parking_cost(starts, cand, cols):
    return float(np.sum((starts - cand[cols]) ** 2))


def _brute_parking(starts, cand, k):
    """Least cost over every injective drone -> candidate map that uses all of the first k candidates."""
    n = len(starts)
    best = np.inf
    for cols in itertools.permutations(range(len(cand)), n):
        if set(range(k)) <= set(cols):
            best = min(best, _parking_cost(starts, cand, np.array(cols)))
    return best


def _check_parking(starts, cand, k, cols):
    n = len(starts)
    assert len(set(cols)) == n and set(range(k)) <= set(cols.tolist())   # injective, every slot filled
    assert np.all((cols >= 0) & (cols < len(cand)))


parking_case = st.integers(1, 5).flatmap(lambda n: st.integers(0, n).flatmap(lambda k: st.integers(n - k, n - k + 2).flatmap(
    lambda p: st.tuples(arrays(float, (n, 3), elements=coords), arrays(float, (k + p, 3), elements=coords),
                        st.just(k)))))


@settings(max_examples=80, deadline=None)
@given(parking_case)
def test_parking_optimal_against_brute_force(case):
    starts, cand, k = case
    cols = assign_with_parking(starts, cand, k)
    _check_parking(starts, cand, k, cols)
    best = _brute_parking(starts, cand, k)
    assert _parking_cost(starts, cand, cols) <= best + 1e-6 * (1 + best)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6), st.integers(2, 40), st.integers(0, 15), st.floats(0.0, 60.0))
def test_parking_optimal_against_dense_scipy(seed, n, spare, offset):
    """Against an independent formulation: a square problem whose dummy rows take the unused park slots."""
    rng = np.random.default_rng(seed)
    k = max(0, n - spare)
    p = n - k + int(rng.integers(0, 6))
    starts = rng.uniform(-20, 20, (n, 3))
    slots = rng.uniform(-15, 15, (k, 3)) + [0.0, 0.0, 20.0]
    park = rng.uniform(-20, 20, (p, 3)) + [offset, -offset, 0.0]   # park slots off to one side, as over pads
    cand = np.vstack([slots, park])
    cols = assign_with_parking(starts, cand, k)
    _check_parking(starts, cand, k, cols)
    m = k + p
    full = np.zeros((m, m))
    full[:n] = cdist(starts, cand, "sqeuclidean")
    full[n:, :k] = np.inf                       # a dummy row never takes a formation slot
    r, c = linear_sum_assignment(full)
    best = float(full[r[:n], c[:n]].sum())
    assert _parking_cost(starts, cand, cols) <= best + 1e-9 * (1 + best)


def test_parking_does_not_shift_the_park_slots():
    """The formation's centroid is not the spares' one: shifting each set by its own centroid is not exact."""
    starts = np.array([[0.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0]])
    slots = np.array([[0.0, 0, 0]])
    park = np.array([[10.0, 0, 0], [20.0, 0, 0], [30.0, 0, 0], [-10.0, 0, 0]])
    cols = assign_with_parking(starts, np.vstack([slots, park]), 1)
    assert list(cols) == [0, 1, 2]              # every drone stays put: cost 0 (the shifted costs gave [4, 0, 1])


shapes = st.sampled_from(["sphere", "disc", "grid", "line", "cube", "random"])


def _shape(kind, n, rng):
    if kind == "sphere":
        v = rng.normal(size=(n, 3))
        return 10 * v / np.linalg.norm(v, axis=1, keepdims=True)
    if kind == "disc":
        r, a = 12 * np.sqrt(rng.uniform(size=n)), rng.uniform(0, 2 * np.pi, n)
        return np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(n)])
    if kind == "grid":
        side = int(np.ceil(np.sqrt(n)))
        g = np.stack(np.meshgrid(np.arange(side), [0.0], np.arange(side)), -1).reshape(-1, 3)[:n] * 3.0
        return g
    if kind == "line":
        return np.column_stack([np.arange(n) * 2.0, np.zeros(n), np.zeros(n)])
    if kind == "cube":
        return rng.uniform(-8, 8, (n, 3))
    return rng.normal(size=(n, 3)) * rng.uniform(0.1, 10, 3)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6), st.integers(2, 120), shapes, shapes, st.booleans())
def test_transport_rewrite_keeps_the_dense_optimum(seed, n, ka, kb, penalised):
    """Formations sharing a centre (and not): the rewritten costs give the dense optimum on the raw costs."""
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-5, 5, 3) + [0, 0, 30]
    a = _shape(ka, n, rng) + centre
    b = _shape(kb, n, rng) + centre + rng.normal(0, 1, 3)
    raw = cdist(a, b, "sqeuclidean")
    penalty = None
    if penalised:
        penalty = np.zeros((n, n))
        penalty[rng.integers(0, n, 5), rng.integers(0, n, 5)] = rng.uniform(1, 500, 5)
        raw = raw + penalty
    r, c = linear_sum_assignment(raw)
    best = float(raw[r, c].sum())
    perm = assign_slots(a, b, penalty, transport=True)
    assert sorted(perm) == list(range(n))
    got = float(raw[np.arange(n), perm].sum())
    assert got <= best + 1e-9 * (1 + best)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6), st.integers(2, 30), shapes, shapes)
def test_transport_costs_are_the_squared_distances_plus_row_and_column_terms(seed, n, ka, kb):
    rng = np.random.default_rng(seed)
    a = _shape(ka, n, rng)
    b = _shape(kb, n, rng)
    a, b = a - a.mean(axis=0), b - b.mean(axis=0)
    t = bures_map(a, b)
    assert np.allclose(t, t.T) and np.linalg.eigvalsh(t).min() > 0
    diff = cdist(a, b, "sqeuclidean") - transport_costs(a, b)
    # diff[i, j] = r[i] + c[j]: every 2x2 minor's alternating sum vanishes.
    scale = 1 + np.abs(diff).max()
    assert np.allclose(diff - diff[:, :1] - diff[:1, :] + diff[0, 0], 0.0, atol=1e-9 * scale)
    assert transport_costs(a, b).min() >= 0.0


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
