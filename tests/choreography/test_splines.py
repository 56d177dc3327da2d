"""Minimum-jerk smoothing splines: interpolation, smoothing, optimality, banded solve, limits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline, CubicSpline

from choreography.splines import (NormLimits, SplineError, fit, fit_dense, fit_limited, hull_ratio, jerk_integral, make_basis,
                                  to_ppoly)


def _waypoints(seed: int, n: int = 8, span: float = 100.0):
    """Waypoints at least 2 s apart (as a show's are), random gaps, over [0, span]."""
    rng = np.random.default_rng(seed)
    gaps = rng.uniform(1.0, 4.0, n - 1)
    t = np.concatenate([[0.0], np.cumsum(gaps)])
    t *= span / t[-1]
    return t, rng.uniform(-10, 10, (n, 3))


@pytest.mark.parametrize("degree", [3, 5])
def test_interpolates_as_the_jerk_weight_vanishes(degree):
    t, d = _waypoints(1)
    errs = []
    for w_g in (1e-3, 1e-6, 1e-9):
        b = make_basis(t, degree=degree, w_g=w_g, rest_ends=False)
        errs.append(np.abs(to_ppoly(b, fit(b, d))(t) - d).max())
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-6


def test_smooths_when_the_jerk_weight_is_large():
    t, d = _waypoints(2)
    b = make_basis(t, w_g=1e3, rest_ends=False)
    pp = to_ppoly(b, fit(b, d))
    # A heavily penalised jerk leaves (nearly) a quadratic: far from the points, tiny jerk.
    assert np.abs(pp(t) - d).max() > 3.0
    assert jerk_integral(pp) < 1e-3


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10**6))
def test_jerk_no_larger_than_the_natural_cubic_spline(seed):
    t, d = _waypoints(seed, n=7, span=30.0)
    b = make_basis(t, degree=5, w_g=1e-6, rest_ends=False, segments=12 * (len(t) - 1))
    pp = to_ppoly(b, fit(b, d))
    assert np.abs(pp(t) - d).max() < 1e-6               # through the same points
    natural = CubicSpline(t, d, bc_type="natural")
    assert jerk_integral(pp) <= jerk_integral(natural) * (1 + 1e-6)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([3, 5]), st.booleans(), st.floats(1e-7, 1.0))
def test_banded_and_dense_solves_agree(seed, degree, rest, w_g):
    # With more control points than waypoints only the jerk term regularises the null space, so
    # the condition number grows as 1/w_g; below 1e-7 any two solvers drift apart by cond * eps.
    t, d = _waypoints(seed, n=9)
    b = make_basis(t, degree=degree, w_g=w_g, rest_ends=rest)
    c = fit(b, d)
    scale = max(1.0, np.abs(c).max())
    assert np.abs(c - fit_dense(b, d)).max() <= 1e-9 * scale


def test_one_factorisation_many_drones():
    t, d = _waypoints(3)
    b = make_basis(t)
    many = np.random.default_rng(0).uniform(-20, 20, (len(t), 3 * 50))
    together = fit(b, many)
    for k in (0, 77, 149):
        assert np.allclose(together[:, k], fit(b, many[:, k:k + 1])[:, 0], atol=1e-12)


def test_rest_ends_are_exact():
    t, d = _waypoints(4)
    b = make_basis(t, rest_ends=True)
    pp = to_ppoly(b, fit(b, d))
    ends = [t[0], t[-1]]
    assert np.allclose(pp(ends), d[[0, -1]], atol=1e-12)
    assert np.allclose(pp.derivative(1)(ends), 0.0, atol=1e-10)
    assert np.allclose(pp.derivative(2)(ends), 0.0, atol=1e-9)


@pytest.mark.parametrize("degree", [3, 5])
def test_ppoly_conversion_is_exact_and_c2(degree):
    t, d = _waypoints(5)
    b = make_basis(t, degree=degree)
    c = fit(b, d)
    pp = to_ppoly(b, c)
    tt = np.linspace(t[0], t[-1], 3001)
    for k in range(4):
        assert np.allclose(pp.derivative(k)(tt) if k else pp(tt), BSpline(b.knots, c, degree).derivative(k)(tt)
                           if k else BSpline(b.knots, c, degree)(tt), atol=1e-9)
    inner = pp.x[1:-1]
    for k in range(3):
        f = pp.derivative(k) if k else pp
        assert np.allclose(f(inner - 1e-10), f(inner + 1e-10), atol=1e-6)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10**6), st.floats(0.8, 3.0), st.floats(0.15, 0.6), st.floats(0.05, 0.5), st.sampled_from([3, 5]))
def test_limits_hold_as_vector_norms_on_a_dense_sampling(seed, vmax, amax, jmax, degree):
    t, d = _waypoints(seed, n=7, span=120.0)
    d[-1] = d[0] + np.clip(d[-1] - d[0], -15, 15)       # keep the pinned ends reachable
    b = make_basis(t, degree=degree, rest_ends=True)
    lim = NormLimits(vmax, 0.6 * vmax, 0.5 * vmax, amax, jmax)
    try:
        c = fit_limited(b, d, lim, max_iter=3000)
    except SplineError:
        return                                          # refused is fine; exceeding is not
    pp = to_ppoly(b, c)
    tt = np.linspace(0, t[-1], 20001)
    v, a, j = (pp.derivative(k)(tt) for k in (1, 2, 3))
    assert np.hypot(v[:, 0], v[:, 1]).max() <= vmax + 1e-9
    assert v[:, 2].max() <= 0.6 * vmax + 1e-9 and (-v[:, 2]).max() <= 0.5 * vmax + 1e-9
    assert np.linalg.norm(a, axis=1).max() <= amax + 1e-9
    assert np.linalg.norm(j, axis=1).max() <= jmax + 1e-9
    assert np.allclose(pp([0, t[-1]]), d[[0, -1]], atol=1e-9)
    assert hull_ratio(b, c, lim) <= 1 + 1e-9


def test_a_diagonal_path_keeps_the_norm_not_just_each_axis():
    # Along the diagonal of x, y, z every axis moves alike: the plain fit keeps 1.7 m/s on each
    # axis but not as a horizontal norm (per-axis bounds would accept it); the norm bounds do.
    t = np.linspace(0.0, 10.0, 5)
    d = np.outer(np.linspace(0.0, 1.0, 5), [8.0, 8.0, 8.0])
    b = make_basis(t)
    lim = NormLimits(1.7, 1.7, 1.7, 1.5, 3.0)
    tt = np.linspace(0, 10.0, 20001)
    v0 = to_ppoly(b, fit(b, d)).derivative(1)(tt)
    assert np.abs(v0).max() < 1.7 < np.hypot(v0[:, 0], v0[:, 1]).max()
    pp = to_ppoly(b, fit_limited(b, d, lim))
    v = pp.derivative(1)(tt)
    assert np.hypot(v[:, 0], v[:, 1]).max() <= 1.7 + 1e-9
    assert np.linalg.norm(pp.derivative(2)(tt), axis=1).max() <= 1.5 + 1e-9
    assert np.linalg.norm(pp.derivative(3)(tt), axis=1).max() <= 3.0 + 1e-9


def test_impossible_limits_are_refused():
    t = np.array([0.0, 1.0, 2.0])
    d = np.array([[0.0, 0, 0], [5, 0, 0], [10, 0, 0]])
    b = make_basis(t)
    with pytest.raises(SplineError, match="cannot be met"):
        fit_limited(b, d, NormLimits(1.0, 1.0, 1.0, 1.0, 10.0), max_iter=3000)


def test_bad_inputs():
    with pytest.raises(SplineError, match="strictly increasing"):
        make_basis(np.array([0.0, 0.0, 1.0]))
    with pytest.raises(SplineError, match="degree"):
        make_basis(np.array([0.0, 1.0]), degree=4)
