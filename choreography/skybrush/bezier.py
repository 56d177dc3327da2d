"""Bézier curves and piecewise polynomials: conversions, evaluation and a certified fit.

A Skybrush trajectory segment is a Bézier curve in the segment's normalised
time u = (t - t0) / h in [0, 1]; the show model holds the same curve as a
polynomial in local time t - t0 (`scipy.interpolate.PPoly`). Conversions
between the two are exact up to rounding (Bernstein to monomial basis).

**The deviation bound** between two piecewise polynomials is certified, not
sampled: on every interval where both are single polynomials, their
difference e(u) (degree <= 7) is written in the Bernstein basis of that
interval, from 8 exact samples (a polynomial of degree 7 is determined by
them); by the convex-hull property |e(u)| <= max_j |b_j| (each b_j a 3-vector,
the Bernstein weights summing to one). The bound is therefore always at
least the true maximum, and close to it once intervals are short.

**The cubic fit** (for `.skyc` and `.skyb` export) places segment ends at
the show's own breaks (`.skyc`) or on the millisecond grid nearest them (a
`.skyb` stores integer milliseconds), and on each segment takes the cubic Hermite curve through the
show's position and velocity at both ends, so the fitted path is C1 where
the show is. Segments are grown greedily across breaks while the certified
bound stays within the tolerance and the segment under `max_segment_s`;
where even one interval is too curved it is split evenly until it fits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MAX_DEGREE = 7
"""Highest Bézier degree a Skybrush trajectory holds (8 control points)."""

_N_SAMPLES = MAX_DEGREE + 1


def _binom(n: int, k: int) -> float:
    return float(math.comb(n, k))


def bernstein_to_monomial(degree: int) -> np.ndarray:
    """Matrix M with a = M @ b: Bernstein coefficients b_j to monomial a_k (ascending powers of u).

    Args:
        degree: curve degree n.

    Returns:
        (n+1, n+1) float64.
    """
    n = degree
    m = np.zeros((n + 1, n + 1))
    for j in range(n + 1):
        for k in range(j, n + 1):
            m[k, j] = _binom(n, k) * _binom(k, j) * (-1.0) ** (k - j)
    return m


def monomial_to_bernstein(degree: int) -> np.ndarray:
    """Matrix L with b = L @ a (the inverse of :func:`bernstein_to_monomial`).

    Args:
        degree: curve degree n.

    Returns:
        (n+1, n+1) float64.
    """
    n = degree
    m = np.zeros((n + 1, n + 1))
    for j in range(n + 1):
        for k in range(j + 1):
            m[j, k] = _binom(j, k) / _binom(n, k)
    return m


def bezier_to_ppoly_coeffs(points: np.ndarray, duration_s: float, order: int) -> np.ndarray:
    """PPoly coefficients (highest power of local time first) of one Bézier segment.

    Args:
        points: (n+1, 3) control points, m (n <= order - 1).
        duration_s: segment duration h > 0, s.
        order: number of coefficient rows to return (leading zeros pad).

    Returns:
        (order, 3) float64: p(s) = sum c[order-1-k] s^k for local time s in [0, h].
    """
    n = len(points) - 1
    a = bernstein_to_monomial(n) @ points                 # ascending powers of u
    scale = duration_s ** -np.arange(n + 1, dtype=float)  # u = s / h
    a = a * scale[:, None]
    out = np.zeros((order, 3))
    out[order - 1 - np.arange(n + 1)] = a
    return out


def ppoly_coeffs_to_bezier(coeffs: np.ndarray, duration_s: float, degree: int) -> np.ndarray:
    """Bézier control points of one polynomial piece over [0, h] (the inverse of the above).

    Args:
        coeffs: (C, 3) highest power first, in local time, m.
        duration_s: piece duration h, s.
        degree: Bézier degree n >= C - 1 - (leading zero rows).

    Returns:
        (n+1, 3) control points, m.
    """
    c = np.asarray(coeffs, dtype=float)
    asc = c[::-1]                                          # ascending powers of s
    if len(asc) > degree + 1:
        if np.any(asc[degree + 1:] != 0):
            raise ValueError(f"piece has degree {len(asc) - 1} > {degree}")
        asc = asc[:degree + 1]
    a = np.zeros((degree + 1, 3))
    a[:len(asc)] = asc * (duration_s ** np.arange(len(asc), dtype=float))[:, None]
    return monomial_to_bernstein(degree) @ a


def elevate(points: np.ndarray, degree: int) -> np.ndarray:
    """Raise a Bézier curve to a higher degree without changing it.

    Args:
        points: (n+1, ...) control points.
        degree: target degree >= n.

    Returns:
        (degree+1, ...) control points.
    """
    p = np.asarray(points, dtype=float)
    while len(p) - 1 < degree:
        n = len(p) - 1
        i = np.arange(1, n + 1, dtype=float).reshape((-1,) + (1,) * (p.ndim - 1))
        mid = (i / (n + 1)) * p[:-1] + (1 - i / (n + 1)) * p[1:]
        p = np.concatenate([p[:1], mid, p[-1:]], axis=0)
    return p


def bezier_eval(points: np.ndarray, u: np.ndarray, derivative: int = 0) -> np.ndarray:
    """Evaluate Bézier curves (or their derivatives with respect to u) at parameters u.

    Args:
        points: (n+1, ..., 3) control points (leading axis: control point).
        u: (...) parameters in [0, 1], broadcast against points[0, ..., 0].
        derivative: 0, 1 or 2.

    Returns:
        (..., 3) values per unit u^derivative.
    """
    p = np.asarray(points, dtype=float)
    n = len(p) - 1
    for _ in range(derivative):
        p = n * (p[1:] - p[:-1]) if n > 0 else np.zeros_like(p[:1])
        n = max(n - 1, 0)
    u = np.asarray(u, dtype=float)[..., None]
    # de Casteljau: stable for the degrees used here.
    work = p
    while len(work) > 1:
        work = (1.0 - u) * work[:-1] + u * work[1:]
    return work[0]


def _sample_basis_inverse() -> np.ndarray:
    """(8, 8) matrix mapping samples at u_i = i/7 of a degree-7 polynomial to its Bernstein coefficients."""
    u = np.arange(_N_SAMPLES) / MAX_DEGREE
    basis = np.array([[_binom(MAX_DEGREE, j) * ui ** j * (1 - ui) ** (MAX_DEGREE - j) for j in range(_N_SAMPLES)]
                      for ui in u])
    return np.linalg.inv(basis)


_SAMPLES_TO_BERNSTEIN = _sample_basis_inverse()


def deviation_bound(reference, candidate, t0: float, t1: float, extra_breaks: np.ndarray) -> np.ndarray:
    """Certified bound of |reference(t) - candidate(t)| over [t0, t1], per drone.

    Both functions must be polynomials of degree <= 7 between consecutive
    breaks of `extra_breaks` (the union of both functions' breaks inside
    [t0, t1]).

    Args:
        reference: callable (T,) s -> (T, N, 3) positions, m.
        candidate: callable (T,) s -> (T, N, 3) positions, m.
        t0: start, s.
        t1: end, s.
        extra_breaks: (B,) breaks of either function, s (those outside (t0, t1) are ignored).

    Returns:
        (N,) float64, m.
    """
    b = np.asarray(extra_breaks, dtype=float)
    edges = np.unique(np.concatenate([[t0, t1], b[(b > t0) & (b < t1)]]))
    lo, hi = edges[:-1], edges[1:]
    u = np.arange(_N_SAMPLES) / MAX_DEGREE
    t = (lo[:, None] + (hi - lo)[:, None] * u[None, :]).ravel()
    e = reference(t) - candidate(t)                      # (I*8, N, 3)
    e = e.reshape(len(lo), _N_SAMPLES, *e.shape[1:])
    coef = np.einsum("jk,ik...->ij...", _SAMPLES_TO_BERNSTEIN, e)
    return np.linalg.norm(coef, axis=-1).max(axis=(0, 1))


@dataclass(frozen=True, eq=False)
class CubicFit:
    """Cubic Bézier segments fitted to a group of drones sharing segment times."""

    times_s: np.ndarray
    """(S+1,) segment boundaries, s, on the millisecond grid."""
    points: np.ndarray
    """(S, 4, N, 3) control points per segment, m."""
    bound_m: np.ndarray
    """(N,) certified deviation bound of the fit from the source, m."""

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """Positions of every drone on the fitted curves.

        Args:
            t: (T,) show times, s (clamped to the fit's span).

        Returns:
            (T, N, 3) m.
        """
        return _eval_cubics(self.times_s, self.points, t)


def _eval_cubics(times: np.ndarray, points: np.ndarray, t: np.ndarray, derivative: int = 0) -> np.ndarray:
    tt = np.clip(np.asarray(t, dtype=float), times[0], times[-1])
    k = np.clip(np.searchsorted(times, tt, side="right") - 1, 0, len(times) - 2)
    h = times[k + 1] - times[k]
    u = (tt - times[k]) / h
    p = points[k]                                         # (T, 4, N, 3)
    p = np.moveaxis(p, 1, 0)                              # (4, T, N, 3)
    val = bezier_eval(p, u[:, None], derivative)
    return val / (h ** derivative)[:, None, None] if derivative else val


def fit_cubic(breaks: np.ndarray, position, velocity, tol_m: float, max_segment_s: float = 60.0, *,
              millisecond_grid: bool = True, merge_tol_m: float | None = None) -> CubicFit:
    """Fit C1 cubic Bézier segments to piecewise polynomial paths within a certified tolerance.

    Args:
        breaks: (K+1,) the source's breaks, s, strictly increasing; the fit spans [breaks[0], breaks[-1]]
            widened to whole milliseconds (the source must hold its end values outside its span).
        position: callable (T,) s -> (T, N, 3) source positions, m (polynomial of degree <= 7 between breaks).
        velocity: callable (T,) s, side -> (T, N, 3) source velocities, m/s; side "left" or "right" gives the
            one-sided derivative at a break.
        tol_m: largest allowed deviation, m.
        max_segment_s: longest segment, s.
        millisecond_grid: put segment ends on whole milliseconds (a `.skyb` needs it); otherwise at the
            source's own breaks, where a cubic source piece is reproduced exactly.
        merge_tol_m: largest deviation allowed for a segment that spans several source pieces (default
            `tol_m`); a small value keeps the source's pieces (and so its derivatives) where they are cubic.

    Returns:
        The fit; `bound_m` <= tol_m for every drone.

    Raises:
        ValueError: the tolerance cannot be met with 1 ms segments.
    """
    b = np.asarray(breaks, dtype=float)
    merge_tol = tol_m if merge_tol_m is None else merge_tol_m
    if millisecond_grid:
        grid = np.unique(np.rint(b * 1000.0)) / 1000.0       # candidate ends on the millisecond grid
        # The ends go outward to whole milliseconds; the source holds its end values beyond its span.
        grid = grid[(grid > b[0]) & (grid < b[-1])]
        grid = np.unique(np.concatenate([[math.floor(b[0] * 1000.0 + 1e-6) / 1000.0], grid,
                                         [math.ceil(b[-1] * 1000.0 - 1e-6) / 1000.0]]))
    else:
        grid = b.copy()

    def hermite(t0: float, t1: float) -> np.ndarray:
        p0 = position(np.array([t0]))[0]
        p3 = position(np.array([t1]))[0]
        v0 = velocity(np.array([t0]), "right")[0]
        v3 = velocity(np.array([t1]), "left")[0]
        h = t1 - t0
        return np.stack([p0, p0 + v0 * h / 3.0, p3 - v3 * h / 3.0, p3])   # (4, N, 3)

    def bound(t0: float, t1: float, pts: np.ndarray) -> np.ndarray:
        cand = lambda t: _eval_cubics(np.array([t0, t1]), pts[None], t)   # noqa: E731
        return deviation_bound(position, cand, t0, t1, b)

    def fits(t0: float, t1: float, spans: int = 1) -> tuple[bool, np.ndarray, np.ndarray]:
        pts = hermite(t0, t1)
        bd = bound(t0, t1, pts)
        return bool(bd.max() <= (tol_m if spans <= 1 else merge_tol)), pts, bd

    times = [float(grid[0])]
    segs: list[np.ndarray] = []
    worst = None
    i = 0
    n_grid = len(grid)
    while i < n_grid - 1:
        t0 = grid[i]
        reach = int(np.searchsorted(grid, t0 + max_segment_s + 1e-9, side="right")) - 1   # last end in reach
        ok_j, ok_pts, ok_bd = None, None, None
        # Grow: doubling, then bisection on the number of grid intervals covered.
        step, fail = 1, reach - i + 1
        while i + step <= reach:
            good, pts, bd = fits(t0, grid[i + step], step)
            if not good:
                fail = step
                break
            ok_j, ok_pts, ok_bd = i + step, pts, bd
            step *= 2
        if ok_j is not None:
            lo, hi = ok_j - i, fail
            while hi - lo > 1:
                mid = (lo + hi) // 2
                good, pts, bd = fits(t0, grid[i + mid], mid)
                if good:
                    lo, ok_j, ok_pts, ok_bd = mid, i + mid, pts, bd
                else:
                    hi = mid
        if ok_j is None:
            # One interval does not fit (too curved or too long): split it evenly on the ms grid.
            t1 = grid[i + 1]
            n_ms = int(round((t1 - t0) * 1000))
            parts = max(2, int(math.ceil((t1 - t0) / max_segment_s)))
            while True:
                if parts > n_ms:
                    raise ValueError(f"cannot fit the path within {tol_m * 1000:g} mm near t={t0:.3f} s "
                                     "even with 1 ms segments")
                cuts = t0 + np.rint(np.linspace(0, n_ms, parts + 1)) / 1000.0
                cuts[-1] = t1
                trial = [fits(cuts[q], cuts[q + 1]) for q in range(parts)]
                if all(tr[0] for tr in trial) and all(cuts[q + 1] - cuts[q] <= max_segment_s + 1e-9
                                                      for q in range(parts)):
                    break
                parts *= 2
            for q, (_, pts, bd) in enumerate(trial):
                segs.append(pts)
                times.append(float(cuts[q + 1]))
                worst = bd if worst is None else np.maximum(worst, bd)
            i += 1
            continue
        segs.append(ok_pts)
        times.append(float(grid[ok_j]))
        worst = ok_bd if worst is None else np.maximum(worst, ok_bd)
        i = ok_j
    return CubicFit(np.array(times), np.stack(segs), worst)
