"""Bernstein-bounded clearance: exact re-expansion, sound bounds, rigid pairs proven, violations found."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import PPoly

from choreography.contingency.clearance import (bernstein_matrix, bound_pairs, check_clearance, expand_per_path,
                                                expand_pieces, make_grid, narrow, split_matrices)


def _pieces(rng, n_paths, n_pieces, scale=1.0, spread=6.0):
    breaks = np.cumsum(np.r_[0.0, rng.uniform(0.5, 3.0, n_pieces)])
    c = rng.normal(0, 1, (6, n_pieces, n_paths, 3)) * (np.array([0.002, 0.01, 0.05, 0.3, 1, 0])[:, None, None, None])
    c *= scale
    c[-1] = rng.normal(0, spread, (n_pieces, n_paths, 3)) + np.array([0, 0, 20.0])
    # Make the pieces continuous (not needed for the bounds, but realistic).
    for k in range(1, n_pieces):
        h = breaks[k] - breaks[k - 1]
        c[-1, k] = sum(c[m, k - 1] * h ** (5 - m) for m in range(6))
    return breaks, c


def _dense(breaks, c, t):
    return np.stack([PPoly(c[:, :, i], breaks)(t) for i in range(c.shape[2])], axis=1)     # (T, N, 3)


@given(st.integers(0, 10_000))
@settings(max_examples=40, deadline=None)
def test_expansion_on_a_grid_is_exact(seed):
    rng = np.random.default_rng(seed)
    breaks, c = _pieces(rng, 3, 4)
    grid = make_grid(breaks[0], breaks[-1], [breaks], 0.7)
    ps = expand_pieces(breaks, c, grid)
    k = rng.integers(0, len(grid) - 1, 50)
    n = rng.integers(0, 3, 50)
    u = rng.uniform(0, 1, 50)
    t = grid[k] + u * np.diff(grid)[k]
    want = _dense(breaks, c, t)[np.arange(50), n]
    assert np.allclose(ps.evaluate(k, n, u), want, atol=1e-9)
    # Restricting to a finer grid and halving steps change nothing either.
    finer = make_grid(grid[0], grid[-1], [grid], 0.3)
    assert np.allclose(ps.restrict(finer).coef[:1].sum(), expand_pieces(breaks, c, finer).coef[:1].sum())
    nar = narrow(ps, 0.05)
    kk = rng.integers(0, len(nar.t) - 1, 20)
    t2 = nar.t[kk] + 0.3 * np.diff(nar.t)[kk]
    assert np.allclose(nar.evaluate(kk, np.zeros(20, int), np.full(20, 0.3)), _dense(breaks, c, t2)[:, 0], atol=1e-9)


def test_grid_keeps_breaks_and_step_limit():
    g = make_grid(0.0, 10.0, [np.array([-1.0, 2.5, 2.5, 7.25, 12.0])], 1.0)
    assert g[0] == 0.0 and g[-1] == 10.0 and np.all(np.diff(g) > 0) and np.diff(g).max() <= 1.0 + 1e-12
    assert 2.5 in g and 7.25 in g


def test_per_path_breaks_expand_exactly():
    rng = np.random.default_rng(3)
    b = np.array([[0.0, 1.0, 3.0], [0.0, 2.0, 3.0]])
    c = rng.normal(0, 1, (6, 2, 2, 3))
    grid = make_grid(0.0, 3.0, [b.ravel()], 0.5)
    ps = expand_per_path(b, c, grid)
    for i in range(2):
        t = np.linspace(0.01, 2.99, 17)
        k = np.searchsorted(grid, t, side="right") - 1
        u = (t - grid[k]) / np.diff(grid)[k]
        assert np.allclose(ps.evaluate(k, np.full(len(t), i), u), PPoly(c[:, :, i], b[i])(t), atol=1e-9)


@given(st.integers(0, 10_000))
@settings(max_examples=60, deadline=None)
def test_bernstein_coefficients_bound_the_polynomial(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(0, 1, 11)
    b = bernstein_matrix(10) @ a
    u = np.linspace(0, 1, 401)
    vals = np.polynomial.polynomial.polyval(u, a)
    assert vals.min() >= b.min() - 1e-9 and vals.max() <= b.max() + 1e-9
    assert np.isclose(b[0], vals[0]) and np.isclose(b[-1], vals[-1])
    left, right = split_matrices(10)
    # The halves' coefficients describe the same polynomial on [0, 1/2] and [1/2, 1].
    bl, br = left @ b, right @ b
    assert np.isclose(bl[-1], np.polynomial.polynomial.polyval(0.5, a)) and np.isclose(br[0], bl[-1])


@given(st.integers(0, 10_000), st.floats(0.5, 4.0))
@settings(max_examples=60, deadline=None)
def test_clearance_is_sound_and_locates_the_minimum(seed, radius):
    rng = np.random.default_rng(seed)
    breaks, c = _pieces(rng, 2, 3, spread=3.0)
    grid = make_grid(breaks[0], breaks[-1], [breaks], 1.0)
    cl = check_clearance(expand_pieces(breaks, c, grid), None, radius, tol_m=1e-4)
    t = np.linspace(breaks[0], breaks[-1], 40001)
    p = _dense(breaks, c, t)
    d = np.linalg.norm(p[:, 0] - p[:, 1], axis=1)
    # Samples miss the true minimum by up to ~1e-6 m: sample again finely around the closest one.
    k = int(d.argmin())
    near = np.linspace(t[max(k - 1, 0)], t[min(k + 1, len(t) - 1)], 20001)
    pn = _dense(breaks, c, near)
    d_min = min(float(d.min()), float(np.linalg.norm(pn[:, 0] - pn[:, 1], axis=1).min()))
    violated = d_min < radius - 1e-6
    # Never a false proof; a refutation is always real (its distance was attained).
    if violated:
        assert cl.violations and cl.violations[0][3] < radius
    if cl.violations:
        assert cl.violations[0][3] >= d_min - 1e-6
        assert cl.violations[0][3] < radius + 1e-6
    if d_min < radius:
        assert cl.closest_m == pytest.approx(d_min, abs=2e-3)


def test_a_rigid_pair_at_exactly_the_radius_is_proven():
    # Two drones moving together 1.5 m apart along a curve: the distance never changes.
    breaks = np.array([0.0, 4.0])
    c = np.zeros((6, 1, 2, 3))
    c[:, 0, 0] = c[:, 0, 1] = np.array([[0.01, 0.02, -0.03], [0.0, -0.1, 0.2], [0.3, 0.0, 0.1],
                                        [-0.5, 1.0, 0.0], [2.0, -1.0, 0.5], [0.0, 0.0, 20.0]])
    c[-1, 0, 1] += [1.5, 0.0, 0.0]
    grid = make_grid(0.0, 4.0, [breaks], 1.0)
    cl = check_clearance(expand_pieces(breaks, c, grid), None, 1.5)
    assert not cl.violations and cl.closest_m == pytest.approx(1.5, abs=1e-9)
    # A Lipschitz margin could never prove it; nudged 1 mm closer it is refuted.
    c[-1, 0, 1, 0] -= 1e-3
    cl = check_clearance(expand_pieces(breaks, c, grid), None, 1.5)
    assert cl.violations and cl.violations[0][3] == pytest.approx(1.499, abs=1e-6)


def test_a_crossing_is_refuted_at_its_closest_point():
    breaks = np.array([0.0, 10.0])
    c = np.zeros((6, 1, 2, 3))
    c[-1, 0, 0] = [0.0, 0.0, 10.0]
    c[-1, 0, 1] = [-5.0, 1.2, 10.0]
    c[-2, 0, 1] = [1.0, 0.0, 0.0]                  # 1 m/s along x, passing 1.2 m from the other at t = 5 s
    grid = make_grid(0.0, 10.0, [breaks], 1.0)
    cl = check_clearance(expand_pieces(breaks, c, grid), None, 1.5)
    (i, j, t, dist, margin), = cl.violations
    assert {i, j} == {0, 1} and t == pytest.approx(5.0, abs=1e-3) and dist == pytest.approx(1.2, abs=1e-6)
    assert margin == pytest.approx(-0.3, abs=1e-6)
    assert not check_clearance(expand_pieces(breaks, c, grid), None, 1.1).violations


def test_pairs_both_proven_over_a_step_are_skipped_and_no_other():
    # The same crossing: marked proven for both drones over every step it is not checked again (the
    # fleet proof leaves two drones still on the show to the show's proof); marked for one drone only,
    # or for both but not over the step of the approach, it is still refuted there.
    breaks = np.array([0.0, 10.0])
    c = np.zeros((6, 1, 2, 3))
    c[-1, 0, 0] = [0.0, 0.0, 10.0]
    c[-1, 0, 1] = [-5.0, 1.2, 10.0]
    c[-2, 0, 1] = [1.0, 0.0, 0.0]
    grid = make_grid(0.0, 10.0, [breaks], 1.0)
    ps = expand_pieces(breaks, c, grid)
    both = np.ones((len(grid) - 1, 2), dtype=bool)
    assert not check_clearance(ps, None, 1.5, width_cap_m=np.inf, proven_a=both).violations
    one = both.copy()
    one[:, 1] = False
    assert check_clearance(ps, None, 1.5, width_cap_m=np.inf, proven_a=one).violations
    before = both & (grid[1:, None] <= 4.0)                     # both on the show until t = 4 s only
    (_, _, t, _, _), = check_clearance(ps, None, 1.5, width_cap_m=np.inf, proven_a=before).violations
    assert t == pytest.approx(5.0, abs=1e-3)


def test_against_another_set_skips_the_same_drone_and_the_ground():
    breaks = np.array([0.0, 5.0])
    a = np.zeros((6, 1, 2, 3))
    a[-1, 0, 0] = [0.0, 0.0, 10.0]
    a[-1, 0, 1] = [30.0, 0.0, 10.0]
    b = a.copy()                                   # drone 0's own show path is where it is: not an obstacle
    b[-1, 0, 1] = [0.5, 0.0, 0.0]                  # drone 1 stands on the ground under drone 0 (0.5 m aside)
    grid = make_grid(0.0, 5.0, [breaks], 1.0)
    cl = check_clearance(expand_pieces(breaks, a, grid), expand_pieces(breaks, b, grid), 1.5)
    assert not cl.violations


def test_a_growing_radius_catches_what_a_fixed_one_does_not():
    breaks = np.array([0.0, 10.0])
    c = np.zeros((6, 1, 2, 3))
    c[-1, 0, 0] = [0.0, 0.0, 10.0]
    c[-1, 0, 1] = [3.0, 0.0, 10.0]
    grid = make_grid(0.0, 10.0, [breaks], 1.0)
    ps = expand_pieces(breaks, c, grid)
    assert not check_clearance(ps, None, 1.5).violations
    h = np.diff(grid)
    grow = np.zeros((len(h), 2, 2))
    grow[:, :, 0] = 0.2 * (grid[:-1, None] - 0.0)
    grow[:, :, 1] = 0.2 * h[:, None]               # the radius grows 0.2 m/s: 1.5 + 2 = 3.5 > 3 by the end
    cl = check_clearance(ps, None, 1.5, radius_a=grow, first_only=True)
    assert cl.violations


def test_bound_pairs_never_proves_a_pair_that_dips_inside():
    # Relative position r(u) = (u - 0.5, 0, 0) * 4: distance 2 at the ends, 0 in the middle.
    rel = np.zeros((1, 6, 3))
    rel[0, 0, 0], rel[0, 1, 0] = -2.0, 4.0
    res = bound_pairs(rel, np.array([[1.0]]))
    assert res.violated[0] and res.distance_m[0] == pytest.approx(0.0, abs=2e-3)


def _narrow_dip(radius: float, at: float, depth_m: float, curvature: float) -> np.ndarray:
    """Relative position r(u) = (radius - depth + curvature (u - at)^2, 0, 0): inside the radius only on a
    narrow stretch around `at`, far outside everywhere else (ascending coefficients, (1, 6, 3))."""
    rel = np.zeros((1, 6, 3))
    rel[0, 0, 0] = radius - depth_m + curvature * at * at
    rel[0, 1, 0] = -2.0 * curvature * at
    rel[0, 2, 0] = curvature
    return rel


def test_settling_the_sign_alone_still_finds_a_narrow_dip():
    # Inside the radius only for |u - 0.3| < 0.005: the ends and the average say clear, the smallest
    # Bernstein coefficient does not; the halving must go on until it finds the dip.
    res = bound_pairs(_narrow_dip(1.5, 0.3, 0.01, 400.0), np.array([[1.5]]), tol_m=np.inf)
    assert res.violated[0] and res.distance_m[0] < 1.5


def test_a_pair_undecided_at_the_finest_step_counts_as_violated():
    # Two halvings cannot reach the dip: not proven, so violated (never a proof by running out of depth).
    res = bound_pairs(_narrow_dip(1.5, 0.3, 0.01, 400.0), np.array([[1.5]]), tol_m=np.inf, max_depth=2)
    assert res.violated[0]


def test_a_large_fleet_broad_phase_keeps_every_pair_within_the_radius():
    # 90 drones in a row 2.5 m apart (over 64 x 64 pairs: the k-d tree path): every neighbour pair is
    # inside 3 m, none beyond the next neighbour.
    breaks = np.array([0.0, 4.0])
    c = np.zeros((6, 1, 90, 3))
    c[-1, 0, :, 0] = 2.5 * np.arange(90)
    c[-1, 0, :, 2] = 20.0
    c[-2, 0, :, 1] = 0.5                          # all drifting together at 0.5 m/s
    grid = make_grid(0.0, 4.0, [breaks], 1.0)
    cl = check_clearance(expand_pieces(breaks, c, grid), None, 3.0)
    pairs = {(min(i, j), max(i, j)) for i, j, _t, _d, _ in cl.violations}
    assert pairs == {(i, i + 1) for i in range(89)}


@given(st.integers(0, 10_000), st.booleans(), st.sampled_from(["self", "self-some", "cross", "cross-same"]))
@settings(max_examples=30, deadline=None)
def test_the_k_d_tree_broad_phase_finds_exactly_the_all_pairs_candidates(seed, grounded, mode):
    # The broad phase of large sets (trees over many steps at once, each step scaled by its own reach)
    # must keep exactly the (step, A, B) triples the all-pairs box test keeps.
    from choreography.contingency import clearance as cl_mod

    rng = np.random.default_rng(seed)
    n_k, n_a = int(rng.integers(1, 7)), int(rng.integers(70, 110))
    n_b = n_a if mode != "cross" else int(rng.integers(70, 110))
    lo_a = rng.uniform(-12, 12, (n_k, n_a, 3)) + np.array([0, 0, 20.0])
    hi_a = lo_a + rng.uniform(0, rng.choice([0.2, 3.0]), (n_k, n_a, 3))
    if mode in ("self", "self-some"):
        lo_b, hi_b = lo_a, hi_a
    else:
        lo_b = rng.uniform(-12, 12, (n_k, n_b, 3)) + np.array([0, 0, 20.0])
        hi_b = lo_b + rng.uniform(0, 1.5, (n_k, n_b, 3))
    if grounded:                                   # some paths on the ground over some steps
        down = rng.random((n_k, n_a)) < 0.2
        lo_a[down, 2], hi_a[down, 2] = 0.0, 0.0
    grow = rng.uniform(0, 0.8, (n_k, n_a)) * rng.integers(0, 2)
    use = rng.random(n_a) < 0.7 if mode == "self-some" else np.ones(n_a, dtype=bool)
    # At least one candidate: path 1 (of B) just beside path 0 (of A) over step 0, both airborne.
    use[:2] = True
    for lo, hi in ((lo_a, hi_a), (lo_b, hi_b)):
        hi[0, 0] = hi[0, 0] - lo[0, 0] + [0.0, 0.0, 20.0]
        lo[0, 0] = [0.0, 0.0, 20.0]
    lo_b[0, 1], hi_b[0, 1] = lo_a[0, 0] + 0.1, hi_a[0, 0] + 0.1
    self_check = mode.startswith("self")
    radius = float(rng.uniform(0.5, 3.0))
    got = cl_mod.box_candidates(lo_a, hi_a, lo_b, hi_b, radius, grow, self_check, mode == "cross-same", use)
    assert n_a * n_b > cl_mod._DENSE_PAIRS                        # the tree path was the one taken
    c_a, w_a, c_b, w_b = (lo_a + hi_a) / 2, (hi_a - lo_a) / 2, (lo_b + hi_b) / 2, (hi_b - lo_b) / 2
    air_a = (hi_a[..., 2] > cl_mod.GROUND_Z_M) & use[None]
    air_b = hi_b[..., 2] > cl_mod.GROUND_Z_M
    want = cl_mod._box_candidates_dense(c_a, w_a, c_b, w_b, air_a, air_b, radius, grow, self_check,
                                        mode == "cross-same")
    assert sorted(zip(*map(np.ndarray.tolist, got))) == sorted(zip(*map(np.ndarray.tolist, want)))
    assert len(got[0]) > 0
