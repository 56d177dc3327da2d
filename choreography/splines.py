"""Minimum-jerk smoothing B-splines (paper section 4.2, eqs. 24-36).

A clamped B-spline S(t) = sum_i c_i B_i(t) of degree k on uniform knots over
[t_0, t_end] minimises (eq. 34)

    J = w_g * integral (S'''(t))^2 dt + sum_i w_i |S(t_i) - d_i|^2,

which is the quadratic programme of eq. 36: (w_g G + H^T W H) c = H^T W d,
with G_ij = integral B_i''' B_j''' and H_ij = B_j(t_i). Both matrices have
bandwidth k, so they are assembled straight into banded storage and solved
with a banded Cholesky factorisation (`scipy.linalg.cholesky_banded`); every
right-hand side that shares the knots and times (every axis of every drone of
a formation) reuses that one factorisation.

Degree: the paper uses a cubic (its NUBS, eq. 24). A cubic's jerk is
piecewise constant, so the best cubic only approximates the minimiser; over
all functions the minimiser of eq. 34 is a quintic spline (the smoothing
spline of order 2m - 1 for a penalty on the m-th derivative, m = 3), with
continuous jerk. **The default is quintic**; `degree=3` gives the paper's.

`rest_ends` fixes the first three and last three control points to the end
waypoints, so the curve starts and ends exactly there at rest (zero velocity
and acceleration): the joints with held formations are then C2.

Derivative limits enter as constraints (the paper's ref. 17) on the
spline's derivative control points: a B-spline lies in the convex hull of its
control points, and its derivative is a B-spline whose control points are
scaled differences of c, so bounding those bounds the derivative everywhere
(conservatively). The bounds are the vehicle's as vector norms (horizontal
speed in a disc, climb and descent on z, acceleration and jerk in balls), one
per derivative control point, which holds the norms at every instant; they are
solved as a QP by ADMM with the banded factorisation (:func:`fit_limited`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, PPoly
from scipy.linalg import cho_solve_banded, cholesky_banded

from .showfile.model import POLY_ORDER

_GAUSS = np.polynomial.legendre.leggauss(4)
"""4-point Gauss-Legendre: exact for the degree-4 integrand of a quintic's jerk squared."""


class SplineError(ValueError):
    """The smoothing problem is ill-posed or its limits cannot be met."""


@dataclass(frozen=True)
class SplineBasis:
    """Knots and the factorised normal equations shared by every right-hand side."""

    knots: np.ndarray
    """(n_ctrl + degree + 1,) float64, s."""
    degree: int
    times: np.ndarray
    """(n_pts,) waypoint times, s."""
    weights: np.ndarray
    """(n_pts,) waypoint weights."""
    w_g: float
    """Jerk weight of eq. 34 as given (scaled internally by knot spacing^5)."""
    rest_ends: bool
    band: np.ndarray
    """(degree + 1, n_ctrl) upper banded normal matrix w_g G + H^T W H."""
    chol: np.ndarray
    """Banded Cholesky factor of the free block."""
    free: slice
    """Control points that are unknowns (the rest are pinned by `rest_ends`)."""
    design: np.ndarray
    """(n_pts, n_ctrl) H, dense (small)."""

    @property
    def n_ctrl(self) -> int:
        """Number of control points."""
        return len(self.knots) - self.degree - 1


def make_basis(times: np.ndarray, *, degree: int = 5, segments: int | None = None, w_g: float = 1e-6,
               weights: np.ndarray | None = None, rest_ends: bool = True) -> SplineBasis:
    """Assemble and factorise the banded normal equations of eq. 36.

    Args:
        times: (n_pts,) strictly increasing waypoint times, s.
        degree: 3 (the paper's cubic) or 5 (quintic, the true minimiser; default).
        segments: number of uniform knot intervals; default 2 per waypoint gap
            (enough control points to interpolate).
        w_g: jerk weight of eq. 34, relative: it is multiplied by the knot
            spacing^5 so that the same value smooths a short and a long path
            alike (the jerk integral scales as time^-5) and the jerk and data
            terms of the normal matrix stay of one order (its conditioning).
        weights: (n_pts,) weight of each waypoint's error (default 1).
        rest_ends: pin the curve to rest at the first and last waypoint.

    Returns:
        The factorised basis.

    Raises:
        SplineError: bad times or degree.
    """
    times = np.asarray(times, dtype=float)
    if degree not in (3, 5):
        raise SplineError(f"degree must be 3 or 5; got {degree}")
    if times.ndim != 1 or len(times) < 2 or np.any(np.diff(times) <= 0):
        raise SplineError("times must be a strictly increasing sequence of two or more values")
    k = degree
    m = segments or max(2 * (len(times) - 1), 2)
    t0, t1 = float(times[0]), float(times[-1])
    duration = t1 - t0
    interior = np.linspace(t0, t1, m + 1)[1:-1]
    knots = np.concatenate([np.full(k + 1, t0), interior, np.full(k + 1, t1)])
    n = m + k
    weights = np.ones(len(times)) if weights is None else np.asarray(weights, dtype=float)
    band = np.zeros((k + 1, n))

    # w_g G: integrate B_i''' B_j''' over each knot interval with Gauss-Legendre.
    xg, wg = _GAUSS
    edges = np.linspace(t0, t1, m + 1)
    half = np.diff(edges) / 2
    x = (edges[:-1, None] + half[:, None] * (xg[None] + 1)).ravel()
    w = (half[:, None] * wg[None]).ravel()
    jerk_basis = BSpline(knots, np.eye(n), k).derivative(3)(x)          # (m * 4, n)
    scale = w_g * (duration / m) ** 5
    for seg in range(m):
        rows = slice(4 * seg, 4 * seg + 4)
        idx = np.arange(seg, seg + k + 1)
        local = jerk_basis[rows][:, idx]
        block = scale * (local.T * w[rows]) @ local
        _add_block(band, idx, block)

    # H^T W H: each waypoint touches k + 1 consecutive basis functions.
    design = BSpline.design_matrix(np.clip(times, t0, t1), knots, k).toarray()
    for i in range(len(times)):
        nz = np.nonzero(design[i])[0]
        idx = np.arange(nz.min(), nz.max() + 1)
        _add_block(band, idx, weights[i] * np.outer(design[i, idx], design[i, idx]))

    free = slice(3, n - 3) if rest_ends else slice(0, n)
    if rest_ends and n < 7:
        raise SplineError("too few control points to pin both ends at rest; add segments")
    sub = _sub_band(band, free)
    try:
        chol = cholesky_banded(sub)
    except np.linalg.LinAlgError as exc:
        raise SplineError("the smoothing system is singular: add waypoints or raise w_g") from exc
    return SplineBasis(knots, k, times, weights, w_g, rest_ends, band, chol, free, design)


def fit(basis: SplineBasis, data: np.ndarray) -> np.ndarray:
    """Control points minimising eq. 34 for many right-hand sides at once.

    Args:
        basis: from :func:`make_basis`.
        data: (n_pts, R) float64 waypoint values (e.g. R = 3 x n_drones), m.

    Returns:
        (n_ctrl, R) float64 control points.
    """
    data = np.asarray(data, dtype=float)
    if data.ndim == 1:
        data = data[:, None]
    rhs = basis.design.T @ (basis.weights[:, None] * data)
    c = np.zeros((basis.n_ctrl, data.shape[1]))
    if basis.rest_ends:
        c[:3] = data[0]
        c[-3:] = data[-1]
        rhs = rhs - _band_matvec(basis.band, c, exclude=basis.free)
    c[basis.free] = cho_solve_banded((basis.chol, False), rhs[basis.free])
    return c


def fit_dense(basis: SplineBasis, data: np.ndarray) -> np.ndarray:
    """The same solution as :func:`fit` through a dense solve (a reference for tests and benchmarks).

    Args:
        basis: from :func:`make_basis`.
        data: (n_pts, R) float64 waypoint values.

    Returns:
        (n_ctrl, R) float64 control points.
    """
    data = np.asarray(data, dtype=float).reshape(len(basis.times), -1)
    full = _dense_from_band(basis.band)
    rhs = basis.design.T @ (basis.weights[:, None] * data)
    c = np.zeros((basis.n_ctrl, data.shape[1]))
    f = np.arange(basis.n_ctrl)[basis.free]
    if basis.rest_ends:
        c[:3] = data[0]
        c[-3:] = data[-1]
        fixed = np.setdiff1d(np.arange(basis.n_ctrl), f)
        rhs = rhs - full[:, fixed] @ c[fixed]
    c[f] = np.linalg.solve(full[np.ix_(f, f)], rhs[f])
    return c


@dataclass(frozen=True)
class NormLimits:
    """Bounds on a 3-D curve's derivatives as vector norms (the vehicle limits' form)."""

    speed_xy: float
    """Norm of the horizontal velocity (x, y), m/s."""
    speed_up: float
    """Largest vertical velocity (z), m/s."""
    speed_down: float
    """Largest descent rate (-z), m/s."""
    accel: float
    """Norm of the 3-D acceleration, m/s^2."""
    jerk: float
    """Norm of the 3-D jerk, m/s^3."""


def fit_limited(basis: SplineBasis, data: np.ndarray, limits: NormLimits, max_iter: int = 20000) -> np.ndarray:
    """Control points for one 3-D curve whose speed, acceleration and jerk norms keep the limits everywhere.

    The derivative of order m of the spline is a B-spline whose control
    points are D_m c (scaled differences of c); the curve's derivative is a
    convex combination of them, so its norm is at most the largest of their
    norms. Bounding each derivative control point as a vector (its (x, y) part
    in a disc of radius `speed_xy` and its z in [-speed_down, speed_up] for
    velocity, in a ball of radius `accel` / `jerk` for acceleration / jerk)
    therefore bounds the vector norms at every instant. Per-axis boxes would
    let a diagonal motion reach sqrt(2) (sqrt(3)) times the norm limit.

    Args:
        basis: from :func:`make_basis` (degree 5 or 3; the jerk of a cubic is
            bounded by its piecewise-constant values, a degree-0 spline).
        data: (n_pts, 3) float64 waypoint values, m.
        limits: the norm bounds.
        max_iter: ADMM iterations at most.

    Returns:
        (n_ctrl, 3) float64 control points minimising eq. 34 subject to the
        bounds (the unconstrained optimum when it already keeps them).

    Raises:
        SplineError: the bounds cannot be met within `max_iter` (e.g. the
            pinned ends are too far apart for the time given).
    """
    data = np.asarray(data, dtype=float)
    if data.ndim != 2 or data.shape[1] != 3:
        raise SplineError(f"fit_limited takes (n_pts, 3) waypoints; got shape {data.shape}")
    c0 = fit(basis, data)
    d1, d2, d3 = _derivative_operators(basis.knots, basis.degree)
    ops = np.vstack([d1, d2, d3])
    sizes = (len(d1), len(d2), len(d3))
    return _admm_qp(basis, c0, ops, sizes, limits, max_iter)


def hull_ratio(basis: SplineBasis, ctrl: np.ndarray, limits: NormLimits) -> float:
    """How far the derivative control points use the norm limits (<= 1: the curve keeps them everywhere).

    Args:
        basis: the spline's basis.
        ctrl: (n_ctrl, 3) control points.
        limits: the norm bounds.

    Returns:
        max over derivative control points of (norm / limit), per kind.
    """
    d1, d2, d3 = _derivative_operators(basis.knots, basis.degree)
    v, a, j = d1 @ ctrl, d2 @ ctrl, d3 @ ctrl
    return float(max(np.hypot(v[:, 0], v[:, 1]).max(initial=0.0) / limits.speed_xy,
                     max(v[:, 2].max(initial=0.0), 0.0) / limits.speed_up,
                     max((-v[:, 2]).max(initial=0.0), 0.0) / limits.speed_down,
                     np.linalg.norm(a, axis=1).max(initial=0.0) / limits.accel,
                     np.linalg.norm(j, axis=1).max(initial=0.0) / limits.jerk))


def to_ppoly(basis: SplineBasis, ctrl: np.ndarray) -> PPoly:
    """Exact piecewise-polynomial form of a spline (no resampling).

    Args:
        basis: from :func:`make_basis`.
        ctrl: (n_ctrl, R) control points.

    Returns:
        PPoly with coefficients (POLY_ORDER, K, R), highest power first, padded
        with leading zeros for a cubic.
    """
    k = basis.degree
    spline = BSpline(basis.knots, ctrl, k)
    x = np.unique(basis.knots)
    left = x[:-1]
    # On each knot interval the spline is one polynomial: its Taylor coefficients at the
    # left end, S^(m)(x_left) / m!, are its power-basis coefficients (exact).
    c = np.zeros((POLY_ORDER, len(left)) + ctrl.shape[1:])
    for m in range(k + 1):
        c[POLY_ORDER - 1 - m] = spline.derivative(m)(left) / math.factorial(m) if m else spline(left)
    return PPoly(c, x)


def jerk_integral(pp: PPoly) -> float:
    """Integral of the squared jerk norm of a PPoly curve, exact (polynomial arithmetic).

    Args:
        pp: PPoly of shape (..., R) values.

    Returns:
        Sum over components of the integral of (d^3/dt^3)^2, m^2/s^5.
    """
    j = pp.derivative(3)
    total = 0.0
    for k in range(len(j.x) - 1):
        h = j.x[k + 1] - j.x[k]
        coeffs = j.c[:, k].reshape(j.c.shape[0], -1)
        for r in range(coeffs.shape[1]):
            p = np.poly1d(coeffs[:, r])
            total += float(np.polyint(p * p)(h))
    return total


def _add_block(band: np.ndarray, idx: np.ndarray, block: np.ndarray) -> None:
    u = band.shape[0] - 1
    for a, i in enumerate(idx):
        for b, j in enumerate(idx):
            if i <= j:
                band[u + i - j, j] += block[a, b]


def _sub_band(band: np.ndarray, sl: slice) -> np.ndarray:
    """Upper band of the principal submatrix on rows/columns `sl` (contiguous)."""
    u = band.shape[0] - 1
    n = band.shape[1]
    start, stop, _ = sl.indices(n)
    sub = band[:, start:stop].copy()
    for jj in range(stop - start):
        j = start + jj
        for r in range(u + 1):
            i = j - (u - r)
            if i < start:
                sub[r, jj] = 0.0
    return sub


def _band_matvec(band: np.ndarray, x: np.ndarray, exclude: slice) -> np.ndarray:
    """A @ x for a symmetric upper-banded A, using only the entries of x outside `exclude`."""
    u = band.shape[0] - 1
    n = band.shape[1]
    start, stop, _ = exclude.indices(n)
    xm = x.copy()
    xm[start:stop] = 0.0
    out = np.zeros_like(x)
    for r in range(u + 1):
        off = u - r
        vals = band[r, off:, None]            # A[j - off, j] for j = off .. n-1
        out[:n - off] += vals * xm[off:]      # upper triangle (and the diagonal)
        if off:
            out[off:] += vals * xm[:n - off]  # its mirror below the diagonal
    return out


def _dense_from_band(band: np.ndarray) -> np.ndarray:
    u = band.shape[0] - 1
    n = band.shape[1]
    full = np.zeros((n, n))
    for r in range(u + 1):
        off = u - r
        for j in range(off, n):
            full[j - off, j] = full[j, j - off] = band[r, j]
    return full


def _derivative_operators(knots: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Matrices mapping control points to velocity, acceleration and jerk control points.

    The derivative of a degree-k B-spline on knots t has degree k - 1, knots
    t[1:-1] and control points (k / (t[i+k+1] - t[i+1])) (c[i+1] - c[i]);
    applied three times.
    """
    ops = []
    mat = np.eye(len(knots) - k - 1)
    kn, deg = knots, k
    for _ in range(3):
        n = len(kn) - deg - 1
        step = np.zeros((n - 1, n))
        for i in range(n - 1):
            span = kn[i + deg + 1] - kn[i + 1]
            if span > 0:
                step[i, i], step[i, i + 1] = -deg / span, deg / span
        mat = step @ mat
        ops.append(mat)
        kn, deg = kn[1:-1], deg - 1
    return ops[0], ops[1], ops[2]


def _project(z: np.ndarray, sizes: tuple[int, int, int], limits: NormLimits, shrink: float) -> np.ndarray:
    """Project stacked (velocity, acceleration, jerk) control points onto their norm bounds (shrunk by `shrink`)."""
    out = z.copy()
    nv, na, _ = sizes
    k = 1.0 - shrink
    v = out[:nv]
    h = np.hypot(v[:, 0], v[:, 1])
    cap = k * limits.speed_xy
    over = h > cap
    v[over, :2] *= (cap / h[over])[:, None]
    v[:, 2] = np.clip(v[:, 2], -k * limits.speed_down, k * limits.speed_up)
    for block, radius in ((slice(nv, nv + na), limits.accel), (slice(nv + na, None), limits.jerk)):
        w = out[block]
        norm = np.linalg.norm(w, axis=1)
        over = norm > k * radius
        w[over] *= (k * radius / norm[over])[:, None]
    return out


def _admm_qp(basis: SplineBasis, c0: np.ndarray, ops: np.ndarray, sizes: tuple[int, int, int], limits: NormLimits,
             max_iter: int, rho: float = 1.0, sigma: float = 1e-6, alpha: float = 1.6) -> np.ndarray:
    """min 1/2 c^T A c - b^T c (every axis)  s.t.  each row of ops c in its norm set, from the optimum c0.

    ADMM on the splitting of OSQP (Stellato et al., Math. Prog. Comp. 2020):
    x-update (P + sigma I + rho G^T G) x = sigma x - q + G^T (rho z - y), z a
    projection of each derivative control point (a 3-vector) onto its disc,
    interval or ball, y the scaled dual. The x-update matrix is the same for
    the three axes (P and G act on each axis alike) and banded, so it is
    factorised once (again only when the step rho is adapted to balance the
    residuals, OSQP's rule) and solved for all three axes at once. The bounds
    are shrunk by 0.1 % while iterating and the result is checked against the
    true bounds, so a returned curve never exceeds them.
    """
    n = basis.n_ctrl
    free = np.arange(n)[basis.free]
    pinned = c0.copy()
    pinned[free] = 0.0
    g = ops[:, free]
    offset = ops @ pinned                                 # (rows, 3): the pinned ends' share
    full = _dense_from_band(basis.band)
    p_mat = full[np.ix_(free, free)]
    q = -(p_mat @ c0[free])               # the unconstrained optimum c0 minimises 1/2 x^T P x + q^T x
    shrink = 1e-3
    band_width = min(max(basis.degree, 3), max(len(free) - 1, 0))   # P has the degree's band, D3^T D3 three

    def factor(r: float) -> np.ndarray:
        return cholesky_banded(_band_from_dense(p_mat + sigma * np.eye(len(free)) + r * g.T @ g, band_width))

    x = c0[free].copy()
    if hull_ratio(basis, c0, limits) <= 1.0:
        return c0.copy()
    chol = factor(rho)
    zc = _project(g @ x + offset, sizes, limits, shrink) - offset
    y = np.zeros_like(zc)
    scale = max(1.0, limits.speed_xy, limits.speed_up, limits.speed_down, limits.accel, limits.jerk)
    for it in range(max_iter):
        x_new = cho_solve_banded((chol, False), sigma * x - q + g.T @ (rho * zc - y))
        gx = alpha * (g @ x_new) + (1 - alpha) * zc
        z_new = _project(gx + y / rho + offset, sizes, limits, shrink) - offset
        y = y + rho * (gx - z_new)
        dual = rho * np.max(np.abs(g.T @ (z_new - zc)), initial=0.0)
        x, zc = x_new, z_new
        primal = np.max(np.abs(g @ x - zc), initial=0.0)
        # The 0.1 % shrink leaves room for this residual: the final check is on the true bounds.
        if primal < 1e-7 * scale and dual < 1e-5 * scale:
            break
        # Adaptive step (as OSQP does): balance the residuals, refactor the banded matrix.
        if it % 50 == 49 and primal > 0 and dual > 0:
            ratio = (primal / scale) / (dual / scale)
            if ratio > 10 or ratio < 0.1:
                # y is the unscaled dual, so it needs no rescaling when rho changes.
                rho = float(np.clip(rho * np.sqrt(ratio), 1e-4, 1e6))
                chol = factor(rho)
    out = c0.copy()
    out[free] = x
    if hull_ratio(basis, out, limits) > 1.0 + 1e-9:
        raise SplineError("derivative limits cannot be met for these waypoints and times; "
                          "give the path more time")
    return out


def _band_from_dense(mat: np.ndarray, u: int) -> np.ndarray:
    n = len(mat)
    band = np.zeros((u + 1, n))
    for r in range(u + 1):
        off = u - r
        band[r, off:] = np.diagonal(mat, off)
    return band


def chord_times(points: np.ndarray, speed: float) -> np.ndarray:
    """Waypoint times from chord lengths at a constant speed (an initial guess).

    Args:
        points: (n_pts, 3) float64, m.
        speed: m/s.

    Returns:
        (n_pts,) float64 times from 0, s.
    """
    gaps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    gaps = np.maximum(gaps, 1e-3 * max(float(gaps.max(initial=0.0)), 1.0))
    return np.concatenate([[0.0], np.cumsum(gaps / speed)])
