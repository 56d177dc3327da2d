"""Proof-grade clearance between sets of piecewise-polynomial paths, in continuous time.

The show's own check (`choreography.separation`) is exact on straight legs and
bounded elsewhere by a speed (Lipschitz) margin. A route leaves the show from
a formation whose neighbours may sit at exactly the required distance and, in
a fleet return, stay there while the whole fleet moves together: a Lipschitz
margin can never prove such a pair. This module bounds the distance with the
polynomial itself instead:

1. Every path of both sets is re-expanded on one time grid (the union of all
   breaks, split so no step is long) as a polynomial of degree <= 5 in the
   local variable u in [0, 1] of each step.
2. Broad phase: the Bernstein control points of a polynomial hold its curve
   in their convex hull, so their bounding box holds the path over the step.
   Pairs whose boxes, grown by the required distance, do not overlap are
   clear; the rest are found with a k-d tree per step (L-infinity metric).
3. For each remaining pair the squared distance |r(u)|^2 (degree <= 10) and
   the required radius squared are put in the Bernstein basis of degree 10:
   every value of the polynomial on [0, 1] lies between its smallest and
   largest coefficient, and the end coefficients are its end values. If the
   smallest coefficient of |r|^2 - radius^2 is >= 0 the pair is clear over
   the whole step; if an end value is < 0 the pair violates; otherwise the
   step is split at u = 1/2 (de Casteljau) and both halves are bounded again.
   The bounds close quadratically, and a distance that is constant (a rigid
   motion) is proven at once, which a Lipschitz margin never does.

A pair is declared clear when the bound is within `EPS_M` (1 um) of the
required distance; the closest approach is located to within `tol_m`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from ..showfile.model import shared_breaks

EPS_M = 1e-6
"""Rounding allowance of the proof, m: a clearance proven to within this of the requirement counts as met."""
GROUND_Z_M = 0.01
"""A path whose box stays below this height over a step is on the ground there (not airborne), m."""


@dataclass(frozen=True, eq=False)
class PathSet:
    """Paths re-expanded on a shared grid.

    Step k covers [t[k], t[k+1]]; path n's position there is
    sum_j coef[k, n, j] u^j with u = (time - t[k]) / (t[k+1] - t[k]).
    """

    t: np.ndarray
    """(K+1,) float64 grid, s, strictly increasing."""
    coef: np.ndarray
    """(K, N, C, 3) float64 ascending power coefficients in u, m."""
    _boxes: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    """The boxes, when already known (computed once; the set is immutable)."""

    @property
    def n_paths(self) -> int:
        """Number of paths."""
        return self.coef.shape[1]

    def boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned boxes holding each path over each step: (lo, hi), each (K, N, 3), m (read-only)."""
        if self._boxes is None:
            lo, hi = _control_boxes(self.coef)
            lo.setflags(write=False)
            hi.setflags(write=False)
            object.__setattr__(self, "_boxes", (lo, hi))
        return self._boxes

    def speed_bound(self) -> np.ndarray:
        """(K, N) an upper bound on each path's speed over each step, m/s (hull of the derivative)."""
        c = self.coef.shape[2]
        if c < 2:
            return np.zeros(self.coef.shape[:2])
        d = self.coef[:, :, 1:] * np.arange(1, c)[None, None, :, None]
        ctrl = np.matmul(bernstein_matrix(c - 2), d)
        h = np.diff(self.t)[:, None]
        return np.linalg.norm(ctrl, axis=-1).max(axis=2) / h

    def restrict(self, grid: np.ndarray) -> "PathSet":
        """The same paths on a grid inside this one whose every step lies within one step of it (exact).

        Args:
            grid: (K'+1,) s, within [t[0], t[-1]].

        Returns:
            The path set on `grid`.
        """
        lo, hi = grid[:-1], grid[1:]
        k = np.clip(np.searchsorted(self.t, 0.5 * (lo + hi), side="right") - 1, 0, len(self.t) - 2)
        h = self.t[k + 1] - self.t[k]
        shift = _shift_matrices((lo - self.t[k]) / h, (hi - lo) / h, self.coef.shape[2])      # (K', C, C)
        coef = np.einsum("kjm,knmx->knjx", shift, self.coef[k])
        return PathSet(np.asarray(grid, dtype=float), coef)

    def evaluate(self, k: np.ndarray, n: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Positions of paths n in steps k at local u: (M, 3), m.

        Args:
            k: (M,) step indices.
            n: (M,) path indices.
            u: (M,) local times in [0, 1].
        """
        c = self.coef[k, n]                                     # (M, C, 3)
        out = c[:, -1]
        for j in range(c.shape[1] - 2, -1, -1):
            out = out * u[:, None] + c[:, j]
        return out


def _control_boxes(coef: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (K, N, 3) of the Bernstein control points of ascending coefficients (K, N, C, 3)."""
    k, n, c, _ = coef.shape
    # One (C, C) @ (C, K N 3) product, then reductions over the leading axis (contiguous: much faster
    # than reducing the small middle axis of (K, N, C, 3)).
    ctrl = bernstein_matrix(c - 1) @ np.moveaxis(coef, 2, 0).reshape(c, -1)
    return ctrl.min(axis=0).reshape(k, n, 3), ctrl.max(axis=0).reshape(k, n, 3)


def make_grid(t0: float, t1: float, breaks: list[np.ndarray], max_step_s: float) -> np.ndarray:
    """A time grid over [t0, t1] containing every break inside it, no step longer than `max_step_s`.

    Args:
        t0, t1: the interval, s (t1 > t0).
        breaks: arrays of break times, s (any inside (t0, t1) become grid points).
        max_step_s: longest step, s.

    Returns:
        (K+1,) float64, strictly increasing, from t0 to t1.
    """
    pts = [np.array([t0, t1])]
    for b in breaks:
        b = np.asarray(b, dtype=float)
        pts.append(b[(b > t0) & (b < t1)])
    g = np.unique(np.concatenate(pts))
    g = g[np.concatenate([[True], np.diff(g) > 1e-9])]
    if g[-1] < t1:
        g[-1] = t1
    steps = np.maximum(1, np.ceil(np.diff(g) / max_step_s - 1e-9).astype(int))
    start = np.repeat(g[:-1], steps)
    width = np.repeat(np.diff(g) / steps, steps)
    within = np.arange(int(steps.sum())) - np.repeat(np.cumsum(steps) - steps, steps)
    return np.concatenate([start + within * width, g[-1:]])


def expand_pieces(breaks: np.ndarray, coeffs: np.ndarray, grid: np.ndarray) -> PathSet:
    """Paths sharing one set of breaks, re-expanded on a grid.

    Outside [breaks[0], breaks[-1]] a path holds its end position.

    Args:
        breaks: (P+1,) float64 breaks, s.
        coeffs: (C, P, N, 3) float64, highest power first in local time (PPoly order), m.
        grid: (K+1,) float64 grid, s.

    Returns:
        The path set on the grid.
    """
    c_asc = coeffs[::-1]                                        # (C, P, N, 3), c_asc[m] multiplies tau^m
    n_coef = c_asc.shape[0]
    lo, hi = grid[:-1], grid[1:]
    mid = 0.5 * (lo + hi)
    p = np.clip(np.searchsorted(breaks, mid, side="right") - 1, 0, len(breaks) - 2)
    tau0 = lo - breaks[p]
    h = hi - lo
    before = hi <= breaks[0] + 1e-12
    after = lo >= breaks[-1] - 1e-12
    # Outside the span: the end value, held (tau fixed at the span's end, h = 0).
    tau0 = np.where(before, 0.0, np.where(after, breaks[p + 1] - breaks[p], tau0))
    h = np.where(before | after, 0.0, h)
    shift = _shift_matrices(tau0, h, n_coef)                    # (K, C, C)
    sel = c_asc[:, p]                                           # (C, K, N, 3)
    coef = np.einsum("kjm,mknx->knjx", shift, sel)
    return PathSet(np.asarray(grid, dtype=float), coef)


def expand_per_path(breaks: np.ndarray, coeffs: np.ndarray, grid: np.ndarray) -> PathSet:
    """Paths each with their own breaks (the same number of pieces), re-expanded on a grid.

    A grid step must not straddle a path's break for the result to be exact: pass the breaks to
    `make_grid`. Outside its span a path holds its end position.

    Args:
        breaks: (N, P+1) float64 breaks per path, s.
        coeffs: (C, P, N, 3) float64, highest power first in local time, m.
        grid: (K+1,) float64 grid, s.

    Returns:
        The path set on the grid.
    """
    c_asc = coeffs[::-1]
    n_coef, n_pieces, n_paths, _ = c_asc.shape
    lo, hi = grid[:-1], grid[1:]
    mid = 0.5 * (lo + hi)
    p = np.clip((mid[:, None, None] >= breaks[None, :, 1:-1]).sum(axis=2), 0, n_pieces - 1)     # (K, N)
    rows = np.arange(n_paths)[None, :]
    start = breaks[rows, p]
    end = breaks[rows, p + 1]
    tau0 = lo[:, None] - start
    h = np.broadcast_to((hi - lo)[:, None], tau0.shape).copy()
    before = hi[:, None] <= breaks[None, :, 0] + 1e-12
    after = lo[:, None] >= breaks[None, :, -1] - 1e-12
    tau0 = np.where(before, 0.0, np.where(after, end - start, tau0))
    h = np.where(before | after, 0.0, h)
    shift = _shift_matrices(tau0.ravel(), h.ravel(), n_coef).reshape(len(lo), n_paths, n_coef, n_coef)
    sel = c_asc[:, p, rows]                                     # (C, K, N, 3)
    coef = np.einsum("knjm,mknx->knjx", shift, sel)
    return PathSet(np.asarray(grid, dtype=float), coef)


def expand_trajectories(trajectories, grid: np.ndarray) -> PathSet:
    """Several trajectories (`showfile.Trajectory`) re-expanded on one grid.

    Args:
        trajectories: sequence of trajectories, one path each.
        grid: (K+1,) float64 grid, s.

    Returns:
        The path set (paths in the order given).
    """
    trs = list(trajectories)
    b0 = shared_breaks(trs)
    if b0 is not None:
        return expand_pieces(b0, np.stack([t.coeffs for t in trs], axis=2), grid)
    parts = [expand_pieces(t.breaks, t.coeffs[:, :, None, :], grid).coef for t in trs]
    return PathSet(np.asarray(grid, dtype=float), np.concatenate(parts, axis=1))


def _shift_matrices(tau0: np.ndarray, h: np.ndarray, n_coef: int) -> np.ndarray:
    """S[k, j, m] = C(m, j) tau0^(m - j) h^j for m >= j: tau^m coefficients -> u^j coefficients."""
    m = np.arange(n_coef)
    j = m[:, None]
    binom = _binomials(n_coef)                                  # (C, C): binom[m, j]
    e = (m[None, :] - j)                                        # m - j
    # Each power once per step, then gathered (the same powers, to the last bit, as one per entry).
    with np.errstate(invalid="ignore"):
        pow_t = (tau0[:, None] ** m[None, :])[:, np.maximum(e, 0)]          # (K, C, C): tau0^(m - j)
    pow_h = (h[:, None] ** m[None, :])[:, :, None]                        # (K, C, 1): h^j
    return np.where(e >= 0, binom.T[None] * pow_t * pow_h, 0.0)


@lru_cache(maxsize=None)
def _binomials(n: int) -> np.ndarray:
    out = np.zeros((n, n))
    for a in range(n):
        for b in range(a + 1):
            out[a, b] = math.comb(a, b)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=None)
def bernstein_matrix(degree: int) -> np.ndarray:
    """M with Bernstein coefficients b = M @ a of ascending power coefficients a on [0, 1].

    b_j = sum_{k <= j} C(j, k) / C(n, k) a_k.

    Args:
        degree: polynomial degree n.

    Returns:
        (n+1, n+1) float64, read-only.
    """
    n = degree
    out = np.zeros((n + 1, n + 1))
    for jj in range(n + 1):
        for k in range(jj + 1):
            out[jj, k] = math.comb(jj, k) / math.comb(n, k)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=None)
def split_matrices(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """De Casteljau at u = 1/2: matrices giving the Bernstein coefficients of the left and right halves.

    Args:
        degree: polynomial degree n.

    Returns:
        (left, right), each (n+1, n+1), read-only.
    """
    n = degree
    left = np.zeros((n + 1, n + 1))
    right = np.zeros((n + 1, n + 1))
    for i in range(n + 1):
        for k in range(i + 1):
            left[i, k] = math.comb(i, k) / 2.0 ** i
        for k in range(i, n + 1):
            right[i, k] = math.comb(n - i, k - i) / 2.0 ** (n - i)
    left.setflags(write=False)
    right.setflags(write=False)
    return left, right


@lru_cache(maxsize=None)
def square_tensor(n_coef: int) -> np.ndarray:
    """T[(a, b), m] = 1 where a + b = m: multiplies two polynomials' coefficients (outer product, flattened).

    Args:
        n_coef: coefficients per factor.

    Returns:
        (n_coef^2, 2 n_coef - 1).
    """
    out = np.zeros((n_coef, n_coef, 2 * n_coef - 1))
    for a in range(n_coef):
        for b in range(n_coef):
            out[a, b, a + b] = 1.0
    return out.reshape(n_coef * n_coef, 2 * n_coef - 1)


@dataclass(frozen=True)
class PairBounds:
    """Branch-and-bound outcome for a list of candidate (step, path, path) triples."""

    distance_m: np.ndarray
    """(M,) smallest distance found (a true distance at some instant: an upper bound of the minimum), m."""
    u: np.ndarray
    """(M,) local time in the step where it was found."""
    violated: np.ndarray
    """(M,) bool: the pair comes closer than its required radius somewhere in the step."""
    margin_m: np.ndarray
    """(M,) distance minus required radius at the found instant, m (negative when violated)."""


def bound_pairs(rel: np.ndarray, radius: np.ndarray, *, tol_m: float = 1e-3, max_depth: int = 48,
                groups: np.ndarray | None = None) -> PairBounds:
    """Prove or refute |r(u)| >= radius(u) on [0, 1] for each pair, and find its closest approach.

    Args:
        rel: (M, C, 3) float64 ascending power coefficients of the relative position r(u), m.
        radius: (M, D) float64 ascending power coefficients of the required radius (D <= C), m.
        tol_m: the closest approach is located to within this, m (only where it can matter: pairs whose
            distance could be the smallest found so far); inf: only settle the sign.
        max_depth: most halvings of a step; an interval still undecided there counts as violated.
        groups: optional (M,) int: once one pair of a group is refuted, the group's other pairs are
            not refined further (their `violated` may then stay False).

    Returns:
        Per pair: the smallest distance found, where, whether violated, and the margin there.
    """
    m_pairs, n_coef, _ = rel.shape
    deg = 2 * n_coef - 2
    sq_t = square_tensor(n_coef)
    outer = np.einsum("max,mbx->mab", rel, rel).reshape(m_pairs, -1)
    g = outer @ sq_t                                            # (M, 2C-1) |r|^2
    rad = np.zeros((m_pairs, n_coef))
    rad[:, :radius.shape[1]] = radius
    r2 = (np.einsum("ma,mb->mab", rad, rad).reshape(m_pairs, -1)) @ sq_t
    bm = bernstein_matrix(deg)
    bg = g @ bm.T                                               # Bernstein of |r|^2
    bf = bg - r2 @ bm.T                                         # Bernstein of |r|^2 - radius^2
    left, right = split_matrices(deg)
    eps = 2.0 * np.maximum(np.abs(rad[:, 0]), 1.0) * EPS_M      # on squares: 2 R dR
    best = np.full(m_pairs, np.inf)                             # smallest |r|^2 at an end point
    best_u = np.zeros(m_pairs)
    margin2 = np.full(m_pairs, np.inf)                          # f at that point
    violated = np.zeros(m_pairs, dtype=bool)
    ids = np.arange(m_pairs)
    u0 = np.zeros(m_pairs)
    width = np.ones(m_pairs)
    for depth in range(max_depth + 1):
        if not len(ids):
            break
        # End values are exact: the smallest one is a distance attained at that instant.
        for end, uu in ((0, u0), (-1, u0 + width)):
            v = bg[:, end]
            better = v < best[ids]
            if better.any():
                idx = ids[better]
                best[idx] = v[better]
                best_u[idx] = uu[better]
                margin2[idx] = bf[better, end]
            bad = bf[:, end] < -eps[ids]
            violated[ids[bad]] = True
        lb_f = bf.min(axis=1)
        lb_g = np.maximum(bg.min(axis=1), 0.0)
        # Keep halving where the sign of |r|^2 - R^2 is not settled yet, or where an approach closer
        # than the closest found so far (by more than tol) might hide.
        unsettled = (lb_f < -eps[ids]) & ~violated[ids]
        if groups is not None:
            hit = np.zeros(int(groups.max()) + 1, dtype=bool)
            hit[groups[violated]] = True
            unsettled &= ~hit[groups[ids]]
        keep = unsettled if not math.isfinite(tol_m) else (
            unsettled | (np.sqrt(lb_g) < math.sqrt(max(float(best.min()), 0.0)) - tol_m))
        if depth == max_depth:
            violated[ids[unsettled]] = True               # undecided at the finest step: not proven
            break
        if not keep.any():
            break
        ids, u0, width, bg, bf = ids[keep], u0[keep], width[keep], bg[keep], bf[keep]
        half = width / 2
        ids = np.concatenate([ids, ids])
        u0 = np.concatenate([u0, u0 + half])
        width = np.concatenate([half, half])
        bg = np.concatenate([bg @ left.T, bg @ right.T])
        bf = np.concatenate([bf @ left.T, bf @ right.T])
    dist = np.sqrt(np.maximum(best, 0.0))
    rad_at = np.polynomial.polynomial.polyval(best_u, radius.T, tensor=False) if radius.shape[1] > 1 else radius[:, 0]
    return PairBounds(dist, best_u, violated, dist - rad_at)


@dataclass(frozen=True)
class Clearance:
    """The clearance of one path set against another (or against itself)."""

    closest_m: float
    """Smallest distance found between an A path and a B path (inf: none ever near), m."""
    closest: tuple[int, int, float]
    """(A path, B path, show time s) of it (indices from 0)."""
    per_path_m: np.ndarray
    """(N_a,) smallest distance of each A path to any B path (inf when none near), m."""
    per_path_other: np.ndarray
    """(N_a,) the B path of it (-1 when none)."""
    per_path_t: np.ndarray
    """(N_a,) show time of it, s."""
    violations: tuple[tuple[int, int, float, float, float], ...]
    """(A path, B path, show time s, distance m, margin m) of each pair closer than required, worst
    margin first (one entry per A path)."""


def check_clearance(a: PathSet, b: PathSet | None, radius_m: float, *, radius_a: np.ndarray | None = None,
                    exclude_same: bool = True, tol_m: float = 1e-3, width_cap_m: float = 1.0,
                    airborne_a: np.ndarray | None = None, first_only: bool = False,
                    max_depth: int = 48, proven_a: np.ndarray | None = None) -> Clearance:
    """Prove that every A path keeps `radius_m` (plus any per-path growth) from every B path.

    Args:
        a: the paths to prove (routes), on the same grid as `b`.
        b: the paths they must clear; None: A against itself (each pair once).
        radius_m: required centre-to-centre distance, m.
        radius_a: optional (K, N_a, 2) ascending linear coefficients in u of extra radius per A path and
            step, m (a growing uncertainty, e.g. drift), added to `radius_m`.
        exclude_same: against B, skip the pair (n, n) (a route and the same drone's show path).
        tol_m: the closest approach is located to within this, m.
        width_cap_m: steps where a box's half-width exceeds this are halved first (keeps the broad
            phase tight), m; inf: the caller's grid is used as it is.
        airborne_a: optional (N_a,) bool: A paths to check at all (default all).
        first_only: settle only whether each A path is clear (stop at its first refutation; no search
            for the closest approach): the distances reported are then only upper bounds.
        max_depth: most halvings of a step; a pair still undecided there counts as refuted (a coarser,
            still conservative, answer).
        proven_a: optional (K, N_a) bool, A against itself only: steps over which a path is known to keep
            the radius from every other path so marked (both flying the show, whose own proof covers
            them when the radius is no more than the show's separation); such pairs are left out. Only
            with `width_cap_m` inf (the caller's grid).

    Returns:
        The clearance.
    """
    self_check = b is None
    if b is None:
        b = a
    if not np.array_equal(a.t, b.t):
        raise ValueError("both path sets must be on the same grid")
    a, b, radius_a = _refine_widths(a, None if self_check else b, radius_a, width_cap_m)
    if self_check:
        b = a
    lo_a, hi_a = a.boxes()
    lo_b, hi_b = (lo_a, hi_a) if self_check else b.boxes()
    n_a = a.n_paths
    extra = radius_a if radius_a is not None else np.zeros((len(a.t) - 1, n_a, 2))
    grow = np.maximum(extra[..., 0], extra[..., 0] + extra[..., 1])   # (K, N_a) the most a radius grows to
    use_a = np.ones(n_a, dtype=bool) if airborne_a is None else np.asarray(airborne_a, dtype=bool)
    cand_k, cand_i, cand_j = box_candidates(lo_a, hi_a, lo_b, hi_b, radius_m, grow, self_check, exclude_same, use_a)
    if proven_a is not None:
        if not self_check or proven_a.shape != (len(a.t) - 1, n_a):
            raise ValueError("proven_a needs A against itself on the caller's grid")
        keep = ~(proven_a[cand_k, cand_i] & proven_a[cand_k, cand_j])
        cand_k, cand_i, cand_j = cand_k[keep], cand_i[keep], cand_j[keep]
    per_m = np.full(n_a, np.inf)
    per_o = np.full(n_a, -1)
    per_t = np.zeros(n_a)
    if not len(cand_k):
        return Clearance(math.inf, (-1, -1, 0.0), per_m, per_o, per_t, ())
    rel = a.coef[cand_k, cand_i] - b.coef[cand_k, cand_j]
    rad = np.zeros((len(cand_k), 2))
    rad[:, 0] = radius_m + extra[cand_k, cand_i, 0]
    rad[:, 1] = extra[cand_k, cand_i, 1]
    res = bound_pairs(rel, rad, tol_m=math.inf if first_only else tol_m, groups=cand_i if first_only else None,
                      max_depth=max_depth)
    t_at = a.t[cand_k] + res.u * np.diff(a.t)[cand_k]
    order = np.lexsort((res.distance_m, cand_i))
    first = np.ones(len(order), dtype=bool)
    first[1:] = cand_i[order][1:] != cand_i[order][:-1]
    sel = order[first]
    per_m[cand_i[sel]] = res.distance_m[sel]
    per_o[cand_i[sel]] = cand_j[sel]
    per_t[cand_i[sel]] = t_at[sel]
    if self_check:                                              # each pair once: credit both drones
        order = np.lexsort((res.distance_m, cand_j))
        first = np.ones(len(order), dtype=bool)
        first[1:] = cand_j[order][1:] != cand_j[order][:-1]
        sel = order[first]
        better = res.distance_m[sel] < per_m[cand_j[sel]]
        per_m[cand_j[sel][better]] = res.distance_m[sel][better]
        per_o[cand_j[sel][better]] = cand_i[sel][better]
        per_t[cand_j[sel][better]] = t_at[sel][better]
    k = int(np.argmin(res.distance_m))
    closest = (int(cand_i[k]), int(cand_j[k]), float(t_at[k]))
    bad = np.nonzero(res.violated)[0]
    violations = []
    if len(bad):
        order = bad[np.lexsort((res.margin_m[bad], cand_i[bad]))]
        seen = set()
        for q in order:
            i = int(cand_i[q])
            if i in seen:
                continue
            seen.add(i)
            violations.append((i, int(cand_j[q]), float(t_at[q]), float(res.distance_m[q]), float(res.margin_m[q])))
        violations.sort(key=lambda v: v[4])
    return Clearance(float(res.distance_m[k]), closest, per_m, per_o, per_t, tuple(violations))


def narrow(ps: PathSet, cap_m: float, rounds: int = 6) -> PathSet:
    """Halve the steps in which some path's box is wider than 2 cap_m, a few rounds at most.

    Only the halves of a split step have their boxes computed again; the result carries its boxes.

    Args:
        ps: the path set.
        cap_m: the half-width wanted, m.
        rounds: most halvings.
    """
    if not math.isfinite(cap_m):
        return ps
    t, coef = ps.t, ps.coef
    lo, hi = ps.boxes()
    for _ in range(rounds):
        wide = (hi - lo).max(axis=(1, 2)) > 2 * cap_m
        if not wide.any():
            break
        t, coef, (lo, hi) = _split_steps(t, coef, wide, (lo, hi))
    if len(t) == len(ps.t):
        return ps
    lo.setflags(write=False)
    hi.setflags(write=False)
    return PathSet(t, coef, (lo, hi))


def _split_steps(t: np.ndarray, coef: np.ndarray, wide: np.ndarray,
                 boxes: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Split the marked steps at u = 1/2 (exact re-expansion); the halves' boxes computed, the others kept."""
    idx = np.nonzero(wide)[0]
    n_c = coef.shape[2]
    half = np.full(1, 0.5)
    left = _shift_matrices(np.zeros(1), half, n_c)[0]                # (C, C): u -> u/2
    right = _shift_matrices(half, half, n_c)[0]                      # u -> (1 + u)/2
    sub = coef[idx]
    halves = np.stack([np.einsum("jm,knmx->knjx", left, sub), np.einsum("jm,knmx->knjx", right, sub)], axis=1)
    halves = halves.reshape(2 * len(idx), *coef.shape[1:])          # left, right of each split step in turn
    h_lo, h_hi = _control_boxes(halves)
    reps = np.where(wide, 2, 1)
    dest = np.cumsum(reps) - reps                                    # new index of each old step's first part
    n_new = int(reps.sum())
    split_pos = np.concatenate([dest[idx], dest[idx] + 1]).reshape(2, -1).T.ravel()
    keep_pos = dest[~wide]
    out_coef = np.empty((n_new, *coef.shape[1:]))
    out_coef[keep_pos] = coef[~wide]
    out_coef[split_pos] = halves
    lo, hi = boxes
    out_lo = np.empty((n_new, *lo.shape[1:]))
    out_hi = np.empty_like(out_lo)
    out_lo[keep_pos], out_hi[keep_pos] = lo[~wide], hi[~wide]
    out_lo[split_pos], out_hi[split_pos] = h_lo, h_hi
    mids = 0.5 * (t[:-1] + t[1:])[wide]
    return np.sort(np.concatenate([t, mids])), out_coef, (out_lo, out_hi)


def _refine_widths(a: PathSet, b: PathSet | None, radius_a: np.ndarray | None,
                   cap: float) -> tuple[PathSet, PathSet | None, np.ndarray | None]:
    """Halve steps in which some box is wider than 2 cap (both sets, same grid), a few times at most."""
    if not math.isfinite(cap):
        return a, b, radius_a
    for _ in range(6):
        lo, hi = a.boxes()
        w = (hi - lo).max(axis=(1, 2))
        if b is not None:
            lo_b, hi_b = b.boxes()
            w = np.maximum(w, (hi_b - lo_b).max(axis=(1, 2)))
        wide = w > 2 * cap
        if not wide.any():
            break
        a = _halve(a, wide)
        if b is not None:
            b = _halve(b, wide)
        if radius_a is not None:
            radius_a = _halve_linear(radius_a, wide)
    return a, b, radius_a


def _halve(ps: PathSet, wide: np.ndarray) -> PathSet:
    """Split the marked steps at their middle (exact re-expansion)."""
    t = ps.t
    mids = 0.5 * (t[:-1] + t[1:])[wide]
    return ps.restrict(np.sort(np.concatenate([t, mids])))


def _halve_linear(extra: np.ndarray, wide: np.ndarray) -> np.ndarray:
    out = []
    for k in range(len(extra)):
        if wide[k]:
            c0, c1 = extra[k, :, 0], extra[k, :, 1]
            out += [np.stack([c0, c1 / 2], -1), np.stack([c0 + c1 / 2, c1 / 2], -1)]
        else:
            out.append(extra[k])
    return np.stack(out)


def box_candidates(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray, radius: float,
                   grow: np.ndarray, self_check: bool, exclude_same: bool,
                   use_a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(step, A path, B path) triples whose boxes come within the required radius of each other.

    Small sets are tested all against all, many steps at once; large ones with k-d trees over many steps
    at once (`_box_candidates_tree`).
    Paths on the ground over a step (box top below `GROUND_Z_M`) are left out.

    Args:
        lo_a, hi_a: (K, N_a, 3) boxes of the A paths per step, m.
        lo_b, hi_b: (K, N_b, 3) boxes of the B paths, m.
        radius: required distance, m.
        grow: (K, N_a) extra radius per A path and step, m.
        self_check: A against itself (each pair once, i < j).
        exclude_same: against B, leave out the pairs (n, n).
        use_a: (N_a,) bool: A paths to consider.

    Returns:
        (steps, A paths, B paths), each (M,) int.
    """
    c_a = (lo_a + hi_a) / 2
    w_a = (hi_a - lo_a) / 2
    c_b = (lo_b + hi_b) / 2
    w_b = (hi_b - lo_b) / 2
    air_a = (hi_a[..., 2] > GROUND_Z_M) & use_a[None]
    air_b = hi_b[..., 2] > GROUND_Z_M
    n_k, n_a = air_a.shape
    n_b = air_b.shape[1]
    if n_a * n_b <= _DENSE_PAIRS:
        return _box_candidates_dense(c_a, w_a, c_b, w_b, air_a, air_b, radius, grow, self_check, exclude_same)
    return _box_candidates_tree(c_a, w_a, c_b, w_b, air_a, air_b, radius, grow, self_check, exclude_same)


_TREE_POINTS = 200_000
"""Most (step, path) points per k-d tree of the broad phase (steps are taken in chunks of about this many)."""


def _box_candidates_tree(c_a, w_a, c_b, w_b, air_a, air_b, radius, grow, self_check, exclude_same):
    """The broad phase of `box_candidates` for large sets: one k-d tree over many steps at once.

    Step k's box centres are scaled by its reach r_k (the radius plus the largest growth and box
    half-widths of the airborne paths there), so that "centres within r_k in the L-infinity metric"
    (a necessary condition for the boxes to come within the radius) becomes "within 1" for every step;
    a fourth coordinate 3 k keeps the steps apart. The exact box test then decides each candidate.
    """
    n_k, n_a = air_a.shape
    n_b = air_b.shape[1]
    neg = -np.inf
    reach = (radius + np.where(air_a, grow, neg).max(axis=1, initial=neg)
             + np.where(air_a, w_a.max(axis=2), neg).max(axis=1, initial=neg)
             + np.where(air_b, w_b.max(axis=2), neg).max(axis=1, initial=neg))           # (K,)
    live = np.isfinite(reach)                                    # steps with airborne paths on both sides
    scale = np.where(live, 1.0 / np.maximum(np.where(live, reach, 1.0), 1e-12), 0.0)
    within = 1.0 + 1e-9                                          # a superset: the exact test follows
    chunk = max(1, _TREE_POINTS // max(n_a, n_b, 1))
    same_air = self_check and np.array_equal(air_a, air_b)      # else: A's paths against all, i < j
    ks, iis, jjs = [], [], []
    for k0 in range(0, n_k, chunk):
        sl = slice(k0, min(n_k, k0 + chunk))
        ka, ia = np.nonzero(air_a[sl] & live[sl, None])
        if not len(ka):
            continue
        pa = np.concatenate([c_a[sl][ka, ia] * scale[sl][ka, None], 3.0 * ka[:, None]], axis=1)
        if self_check and same_air:
            pairs = cKDTree(pa).query_pairs(within, p=np.inf, output_type="ndarray")
            if not len(pairs):
                continue
            q, r = pairs[:, 0], pairs[:, 1]
            pk, pi, pj = ka[q], ia[q], ia[r]
            swap = pi > pj                                       # each pair once, i < j
            pi, pj = np.where(swap, pj, pi), np.where(swap, pi, pj)
        else:
            kb, jb = np.nonzero(air_b[sl] & live[sl, None])
            if not len(kb):
                continue
            pb = np.concatenate([c_b[sl][kb, jb] * scale[sl][kb, None], 3.0 * kb[:, None]], axis=1)
            q, r = _neighbours(cKDTree(pb), pa, within)
            if not len(q):
                continue
            pk, pi, pj = ka[q], ia[q], jb[r]
            if self_check or exclude_same:
                keep = (pi < pj) if self_check else (pi != pj)
                pk, pi, pj = pk[keep], pi[keep], pj[keep]
        pk = pk + k0
        # Exact box test: the gap between the boxes (L2) must be below the radius.
        gap = np.maximum(0.0, np.abs(c_a[pk, pi] - c_b[pk, pj]) - w_a[pk, pi] - w_b[pk, pj])
        near = np.einsum("mx,mx->m", gap, gap) < (radius + grow[pk, pi]) ** 2
        ks.append(pk[near])
        iis.append(pi[near])
        jjs.append(pj[near])
    if not ks:
        z = np.zeros(0, dtype=int)
        return z, z, z
    k, i, j = np.concatenate(ks), np.concatenate(iis), np.concatenate(jjs)
    order = np.lexsort((j, i, k))                                # by step, then path: a stable order
    return k[order], i[order], j[order]


def _neighbours(tree: cKDTree, points: np.ndarray, within: float) -> tuple[np.ndarray, np.ndarray]:
    """Every (point, tree point) pair within `within` (L-infinity): (rows of `points`, indices in the tree).

    Nearest-neighbour queries of a few at a time, asked again with more for the rows that filled up.
    """
    n_tree = tree.n
    kq = min(n_tree, 8)
    rows = np.arange(len(points))
    out_q, out_r = [], []
    while len(rows):
        d, idx = tree.query(points[rows], k=kq, distance_upper_bound=within, p=np.inf)
        d = d.reshape(len(rows), -1)
        idx = idx.reshape(len(rows), -1)
        hit = np.isfinite(d)
        full = hit[:, -1] if kq < n_tree else np.zeros(len(rows), dtype=bool)
        ri, ci = np.nonzero(hit & ~full[:, None])                # saturated rows: ask again for more
        out_q.append(rows[ri])
        out_r.append(idx[ri, ci])
        rows = rows[full]
        kq = min(n_tree, kq * 4)
    return np.concatenate(out_q), np.concatenate(out_r)


_DENSE_PAIRS = 64 * 64
"""Up to this many (A, B) path pairs the broad phase tests all pairs at once instead of building trees."""


def _box_candidates_dense(c_a, w_a, c_b, w_b, air_a, air_b, radius, grow, self_check, exclude_same):
    n_k, n_a = air_a.shape
    n_b = air_b.shape[1]
    chunk = max(1, int(4e6 // max(n_a * n_b, 1)))
    ks, iis, jjs = [], [], []
    allowed = np.ones((n_a, n_b), dtype=bool)
    if self_check:
        allowed = np.triu(allowed, 1)
    elif exclude_same:
        np.fill_diagonal(allowed, False)
    # One axis at a time on (K, N) planes (the squared gap summed in the same order as over the last axis).
    ca, wa, cb, wb = (np.moveaxis(x, -1, 0) for x in (c_a, w_a, c_b, w_b))     # (3, K, N)
    for k0 in range(0, n_k, chunk):
        sl = slice(k0, min(n_k, k0 + chunk))
        d2 = None
        for x in range(3):
            gap = np.maximum(0.0, np.abs(ca[x, sl, :, None] - cb[x, sl, None, :]) - wa[x, sl, :, None]
                             - wb[x, sl, None, :])
            d2 = gap * gap if d2 is None else d2 + gap * gap
        near = d2 < (radius + grow[sl, :, None]) ** 2
        near &= air_a[sl, :, None] & air_b[sl, None, :] & allowed[None]
        k, i, j = np.nonzero(near)
        ks.append(k + k0)
        iis.append(i)
        jjs.append(j)
    return np.concatenate(ks), np.concatenate(iis), np.concatenate(jjs)
