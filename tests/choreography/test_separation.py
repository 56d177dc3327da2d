"""Separation checks: closed form against brute force, conservative sampling."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from choreography.separation import (SEPARATION_TOLERANCE_M, check_lines, check_sampled, check_static,
                                     closest_approach_lines)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10**6))
def test_closed_form_matches_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    start = rng.uniform(-10, 10, (6, 3))
    delta = rng.uniform(-10, 10, (6, 3))
    i, j = np.triu_indices(6, 1)
    d, s = closest_approach_lines(start, delta, i, j)
    u = np.linspace(0, 1, 20001)
    p = start[None] + u[:, None, None] * delta[None]
    brute = np.linalg.norm(p[:, i] - p[:, j], axis=-1).min(axis=0)
    assert np.all(d <= brute + 1e-12)          # never more optimistic than sampling
    assert np.allclose(d, brute, atol=2e-3)    # and equal up to the sampling resolution


def test_check_lines_finds_a_crossing_and_its_time():
    start = np.array([[0.0, 0, 10], [10.0, 0.5, 10], [0, 20, 10]])
    delta = np.array([[10.0, 0, 0], [-10.0, 0, 0], [0, 0, 5]])
    res = check_lines(start, delta, 1.5, lambda s: 100 + 10 * s)
    assert len(res.violations) == 1
    v = res.violations[0]
    assert (v.a, v.b) == (0, 1)
    assert v.distance_m == pytest.approx(0.5)
    assert v.t_s == pytest.approx(105.0)
    assert res.closest[0].distance_m == pytest.approx(0.5)


def test_check_lines_blocks_cover_every_pair():
    rng = np.random.default_rng(1)
    start = rng.uniform(-50, 50, (300, 3))
    delta = rng.uniform(-5, 5, (300, 3))
    small = check_lines(start, delta, 2.0, lambda s: s, block=7)
    big = check_lines(start, delta, 2.0, lambda s: s, block=1000)
    assert [(v.a, v.b) for v in small.violations] == [(v.a, v.b) for v in big.violations]
    assert small.closest[0].distance_m == pytest.approx(big.closest[0].distance_m)


def test_check_static():
    pos = np.array([[0.0, 0, 0], [3, 0, 0], [3, 1, 0]])
    res = check_static(pos, 1.5, 7.0)
    assert [(v.a, v.b) for v in res.violations] == [(1, 2)]
    assert res.closest[0].distance_m == pytest.approx(1.0) and res.closest[0].t_s == 7.0


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6), st.integers(2, 60), st.integers(1, 12), st.booleans())
def test_check_static_against_all_pairs(seed, n, keep, lattice):
    """The keep closest pairs are the keep closest of all pairs; violations are pairs below the minimum."""
    rng = np.random.default_rng(seed)
    pos = rng.integers(0, 5, (n, 3)) * 1.0 if lattice else rng.uniform(0, 8, (n, 3))
    res = check_static(pos, 1.5, 2.0, keep=keep)
    i, j = np.triu_indices(n, 1)
    d = np.linalg.norm(pos[i] - pos[j], axis=1)
    assert np.allclose([e.distance_m for e in res.closest], np.sort(d)[:keep])
    assert all(e.a < e.b and e.t_s == 2.0 for e in res.closest + res.violations)
    assert all(abs(np.linalg.norm(pos[e.a] - pos[e.b]) - e.distance_m) < 1e-12 for e in res.closest + res.violations)
    below = {(int(a), int(b)) for a, b, x in zip(i, j, d) if x < 1.5 - SEPARATION_TOLERANCE_M}
    pairs = [(e.a, e.b) for e in res.violations]
    assert len(pairs) == len(set(pairs)) and set(pairs) <= below and bool(pairs) == bool(below)
    assert [e.distance_m for e in res.violations] == sorted(e.distance_m for e in res.violations)


def test_sampled_check_agrees_with_exact_on_lines():
    start = np.array([[0.0, 0, 10], [10.0, 1.2, 10], [30, 0, 10]])
    delta = np.array([[10.0, 0, 0], [-10.0, 0, 0], [0, 0, 5]])

    def at(t):
        return start + (t / 10.0) * delta

    exact = check_lines(start, delta, 1.5, lambda s: 10 * s)
    sampled = check_sampled(at, 0.0, 10.0, max_speed=1.0, min_separation=1.5, dt=0.7)
    assert [(v.a, v.b) for v in sampled.violations] == [(v.a, v.b) for v in exact.violations]
    assert sampled.violations[0].distance_m == pytest.approx(1.2, abs=1e-3)
    clear = check_sampled(at, 0.0, 10.0, max_speed=1.0, min_separation=1.0, dt=0.7)
    assert not clear.violations
    assert clear.closest[0].distance_m >= 1.2 - 1e-9


def test_sampled_check_catches_a_brief_dip_between_samples():
    # Two drones pass within 0.2 m for an instant between coarse samples.
    def at(t):
        return np.array([[t - 5.0, 0.0, 10.0], [5.0 - t, 0.2, 10.0]])

    res = check_sampled(at, 0.0, 10.0, max_speed=1.0, min_separation=1.0, dt=3.3)
    assert res.violations and res.violations[0].distance_m < 1.0


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 7), st.integers(0, 2 ** 31 - 1), st.integers(1, 300), st.integers(1, 9),
       st.sampled_from([1, 4, 64]), st.integers(3, 500))
def test_staggered_screen_is_the_all_samples_answer(n, seed, n_times, min_sep_dm, stride, budget):
    """Coarse to fine with early exit, in blocks: the same answer as every sample at once."""
    from choreography.separation import staggered_samples_conflict

    rng = np.random.default_rng(seed)
    start = rng.uniform(-5, 5, (n, 3))
    delta = rng.uniform(-8, 8, (n, 3))
    delays = rng.integers(0, 3, n) * rng.uniform(0.0, 3.0)

    def progress(t):
        return np.clip(np.asarray(t) / 6.0, 0.0, 1.0)

    times = np.sort(rng.uniform(0.0, 12.0, n_times))
    pairs = np.argwhere(np.triu(np.ones((n, n), dtype=bool), 1))
    sep = min_sep_dm * 0.5
    p = np.stack([start + delta * progress(t - delays)[:, None] for t in times])          # (T, N, 3)
    want = bool((np.linalg.norm(p[:, pairs[:, 0]] - p[:, pairs[:, 1]], axis=-1) < sep).any())
    assert staggered_samples_conflict(start, delta, progress, 0.0, times, delays, pairs, sep, first_stride=stride,
                                      budget=budget) == want


def _random_pieces(rng, n, k):
    """Random C2-free cubic-to-quintic pieces per drone on shared breaks, within a few metres."""
    breaks = np.concatenate([[0.0], np.cumsum(rng.uniform(0.5, 3.0, k))])
    coeffs = rng.uniform(-1, 1, (6, k, n, 3)) * np.array([0.01, 0.05, 0.2, 0.5, 1.0, 4.0])[:, None, None, None]
    return breaks, coeffs


def _dense(breaks, coeffs, t, derivative=0):
    from choreography.separation import _eval_pieces

    return _eval_pieces(breaks, coeffs, t, derivative=derivative)


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 6), st.integers(1, 3), st.integers(0, 2 ** 31 - 1), st.floats(0.3, 3.0))
def test_piece_check_agrees_with_dense_sampling(n, k, seed, sep):
    """Per-pair relative speed bounds: proven clear is clear, a real conflict is found, closest is a real distance."""
    from choreography.separation import check_pieces

    rng = np.random.default_rng(seed)
    breaks, coeffs = _random_pieces(rng, n, k)
    check = check_pieces(breaks, coeffs, sep, dt=0.4)
    t = np.linspace(breaks[0], breaks[-1], 4001)
    p = _dense(breaks, coeffs, t)
    i, j = np.triu_indices(n, 1)
    d = np.linalg.norm(p[:, i] - p[:, j], axis=-1)
    if not check.violations:
        assert d.min() >= sep - 1e-6 - 1e-9
    if d.min() < sep - 1e-2:
        assert check.violations
    for e in check.violations + check.closest:
        q = _dense(breaks, coeffs, np.array([e.t_s]))[0]
        assert abs(np.linalg.norm(q[e.a] - q[e.b]) - e.distance_m) < 1e-9


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 4), st.integers(1, 4), st.integers(0, 2 ** 31 - 1))
def test_accel_bounds_bound_the_acceleration(n, k, seed):
    from choreography.separation import accel_bounds

    rng = np.random.default_rng(seed)
    breaks, coeffs = _random_pieces(rng, n, k)
    t = np.linspace(breaks[0], breaks[-1], 5001)
    acc = np.linalg.norm(_second(breaks, coeffs, t), axis=-1).max(axis=0)
    bound = accel_bounds(breaks, coeffs)
    assert np.all(bound >= acc - 1e-9) and np.all(bound <= 20 * acc + 1.0)


def _second(breaks, coeffs, t):
    from choreography.separation import _eval_pieces

    c = coeffs[:-1] * np.arange(5, 0, -1)[:, None, None, None]
    return _eval_pieces(breaks, c, t, derivative=1)


def test_piece_check_proves_a_rotating_fleet_without_bisecting(monkeypatch):
    """Drones turning together are 2 m apart at 5 m/s each: the per-pair bound needs no bisection."""
    import choreography.separation as sep

    n, r, omega, dur = 24, 7.6, 5.0 / 7.6, 4.0
    # One piece per drone: a quintic fit of the circle is not needed; a rigid rotation to first order is.
    ang = 2 * np.pi * np.arange(n) / n
    p0 = np.stack([r * np.cos(ang), r * np.sin(ang), np.full(n, 30.0)], axis=-1)
    v0 = omega * np.stack([-p0[:, 1], p0[:, 0], np.zeros(n)], axis=-1)
    a0 = -omega ** 2 * np.stack([p0[:, 0], p0[:, 1], np.zeros(n)], axis=-1)
    coeffs = np.zeros((6, 1, n, 3))
    coeffs[3, 0], coeffs[4, 0], coeffs[5, 0] = a0 / 2, v0, p0
    breaks = np.array([0.0, dur])
    calls = []
    real = sep.bisect_pairs

    def spy(distance, speed, a, b, pair, lo, hi, *args, **kw):
        calls.append(len(pair))
        return real(distance, speed, a, b, pair, lo, hi, *args, **kw)

    monkeypatch.setattr(sep, "bisect_pairs", spy)
    check = sep.check_pieces(breaks, coeffs, 1.5, dt=0.1)
    assert not check.violations and calls == [0]
    assert check.closest[0].distance_m == pytest.approx(2 * r * np.sin(np.pi / n), rel=1e-3)
    # The fleet-wide bound (twice the fastest drone) leaves every neighbour pair to bisect.
    fleet = sep.check_sampled(lambda t: sep._eval_pieces(breaks, coeffs, np.array([t]))[0], 0.0, dur,
                              float(np.linalg.norm(v0, axis=1).max() + np.linalg.norm(a0, axis=1).max() * dur),
                              1.5, dt=0.1)
    assert not fleet.violations and calls[-1] > 0


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 40), st.integers(1, 50), st.integers(0, 2 ** 31 - 1), st.integers(1, 12))
def test_check_lines_is_every_pair_closed_form(n, block, seed, keep):
    """Dense blocks: the violations and the keep closest are those of the closed form on every pair."""
    rng = np.random.default_rng(seed)
    start = rng.integers(-4, 5, (n, 3)) * 1.0
    delta = rng.integers(-4, 5, (n, 3)) * 1.0
    res = check_lines(start, delta, 1.5, lambda s: 10 * s, keep=keep, block=block)
    i, j = np.triu_indices(n, 1)
    d, s = closest_approach_lines(start, delta, i, j)
    assert np.allclose([e.distance_m for e in res.closest], np.sort(d)[:keep])
    want = {(int(a), int(b)) for a, b, x in zip(i, j, d) if x < 1.5 - SEPARATION_TOLERANCE_M}
    assert {(e.a, e.b) for e in res.violations} == want and len(res.violations) == len(want)
    for e in res.violations + res.closest:
        k = np.flatnonzero((i == e.a) & (j == e.b))[0]
        assert e.a < e.b and e.distance_m == pytest.approx(d[k]) and e.t_s == pytest.approx(10 * s[k])


def test_bisection_does_not_drop_a_dip_behind_a_closest_just_above_the_minimum():
    """A pair whose closest so far is 0.2 mm above the minimum and which dips 0.3 mm below it is a violation."""
    from choreography.separation import bisect_pairs

    min_sep = 1.5

    def distance(t, a, b):
        return np.abs(t - 8e-4) + min_sep - 3e-4

    def speed(t, lo, hi, a, b):
        return np.ones(len(t))

    res = bisect_pairs(distance, speed, np.array([0]), np.array([1]), np.array([0]), np.array([0.0]),
                       np.array([8e-4]), min_sep, closest_m=np.array([min_sep + 2e-4]), closest_t=np.array([0.0]),
                       resolution=1e-7)
    assert res.violated[0] and res.violation_m[0] < min_sep - 5e-5


@pytest.mark.parametrize("gap", [0.5, 0.99])
def test_sampled_check_catches_a_pass_half_way_between_samples(gap):
    """Closest at t = 5 s, half-way between the samples at 4 and 6 s, where the pair is 2.06 m apart: only the
    full half-frame margin (2 m/s x 1 s) brings it in and the whole frame's bisection finds the pass."""
    def at(t):
        return np.array([[t - 5.0, 0.0, 10.0], [5.0 - t, gap, 10.0]])

    res = check_sampled(at, 0.0, 10.0, max_speed=1.0, min_separation=1.0, dt=2.0)
    assert res.violations and res.violations[0].distance_m == pytest.approx(gap, abs=2e-3)
    assert res.violations[0].t_s == pytest.approx(5.0, abs=2e-3)


def test_the_package_exports_every_separation_check():
    import choreography
    import choreography.separation as separation

    checks = {name for name in dir(separation) if name.startswith("check_")}
    assert {"check_lines", "check_static", "check_sampled", "check_pieces", "check_staggered_lines"} <= checks
    assert checks <= set(choreography.__all__)
    assert all(getattr(choreography, name) is getattr(separation, name) for name in checks)
