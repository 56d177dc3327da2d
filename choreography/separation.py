"""Proof-grade separation checks over continuous time.

Four cases, none of them O(frames x N^2):

- :func:`check_lines`: every drone on a straight leg p_i(s) = a_i + d_i s with
  one shared progress s in [0, 1]. The relative position of any pair is linear
  in s, so its closest approach is exact in closed form:
  s* = clip(-(da . dd) / |dd|^2, 0, 1). Vectorised over all pairs in blocks.
- :func:`check_static`: a held formation; nearest neighbours with a k-d tree.
- :func:`check_sampled`: any other motion, given as a function of time. Frames
  are sampled every `dt`; between samples two drones' distance changes by at
  most `v_rel * dt / 2` (v_rel = twice the largest 3-D speed), so pairs found
  by `cKDTree.query_pairs` within min_separation + that margin are the only
  candidates. Candidate intervals are then bisected until each is proved
  clear (distance minus the bound on the interval stays above the minimum) or a
  violation is found.
- :func:`check_pieces`: motion given as polynomial pieces (motions, via paths,
  fly-through legs). As `check_sampled`, but with a relative speed bound per
  pair: |v_a - v_b| at the interval's middle plus both drones' acceleration
  bounds over half the interval (:func:`accel_bounds`, from the coefficients).
- :func:`check_staggered_lines`: straight legs on one progress with per-drone
  departure delays. The caller names the pairs whose legs come close as
  segments (the others cannot meet whatever the timing); each is sampled and
  bisected like `check_sampled`, with its own speed bound, zero while both
  drones wait.

The three bisect with one breadth-first branch and bound over all their open
intervals at once (:func:`bisect_pairs`), each with its own speed bound.

Every check compares with a tolerance of `SEPARATION_TOLERANCE_M` (1 micrometre): two drones exactly
`min_separation` apart, such as neighbours of a grid whose spacing is the minimum, pass although rounding may
put them a few nanometres closer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree


SEPARATION_TOLERANCE_M = 1e-6
"""A pair counts as too close only below min_separation minus this, m (floating-point rounding of exact gaps)."""


CLOSEST_TIE_M = 1e-3
"""Closest approaches within this of the smallest are a tie, m: the lowest pair among them is the one named
(`tie_first`), so the compiler and `validate`, computing the same distance by different means, name the same
pair (a formation at its spacing has many pairs exactly that far apart)."""


def tie_first(items, key: Callable) -> list:
    """Items in order of distance, except that those within `CLOSEST_TIE_M` of the smallest come first in
    order of their pair, then of their time (the rule every closest-approach figure is named by).

    Args:
        items: any iterable.
        key: item -> (distance m, drone a, drone b, time s), a < b.
    """
    out = sorted(items, key=lambda x: key(x)[0])
    if not out:
        return out
    top = key(out[0])[0] + CLOSEST_TIE_M
    n_tied = next((k for k, x in enumerate(out) if key(x)[0] > top), len(out))
    return sorted(out[:n_tied], key=lambda x: tuple(key(x)[1:])) + out[n_tied:]


@dataclass(frozen=True)
class Approach:
    """A closest approach of one pair in one phase (drone indices from 0)."""

    a: int
    b: int
    t_s: float
    """Show time, s."""
    distance_m: float


@dataclass(frozen=True)
class PhaseCheck:
    """Result of checking one phase."""

    violations: tuple[Approach, ...]
    """Pairs closer than the minimum, closest first."""
    closest: tuple[Approach, ...]
    """The phase's closest pairs (up to `keep`), closest first."""


def closest_approach_lines(start: np.ndarray, delta: np.ndarray, i: np.ndarray, j: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Exact closest approach of given pairs on synchronised straight legs.

    Args:
        start: (N, 3) float64, m.
        delta: (N, 3) float64, m.
        i, j: (M,) int pair indices.

    Returns:
        (distance (M,) m, s_star (M,) progress in [0, 1] where it occurs).
    """
    da = start[i] - start[j]
    dd = delta[i] - delta[j]
    dd2 = np.einsum("...k,...k->...", dd, dd)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(dd2 > 0, -np.einsum("...k,...k->...", da, dd) / dd2, 0.0)
    s = np.clip(s, 0.0, 1.0)
    r = da + s[..., None] * dd
    return np.sqrt(np.einsum("...k,...k->...", r, r)), s


def check_lines(start: np.ndarray, delta: np.ndarray, min_separation: float,
                time_at: Callable[[np.ndarray], np.ndarray], *, keep: int = 10,
                block: int = 128) -> PhaseCheck:
    """Check a synchronised straight-line transition exactly.

    Args:
        start: (N, 3) float64, positions at s = 0, m.
        delta: (N, 3) float64, displacements, m.
        min_separation: required distance, m.
        time_at: maps progress values (M,) to show times (M,), s.
        keep: how many closest pairs to report.
        block: rows per vectorised block (memory ~ block x N x 3 x 8 bytes).

    Returns:
        Violations and the closest pairs.
    """
    n = len(start)
    best_d: list[np.ndarray] = []
    best_i: list[np.ndarray] = []
    best_j: list[np.ndarray] = []
    best_s: list[np.ndarray] = []
    bad: list[tuple[np.ndarray, ...]] = []
    limit = min_separation - SEPARATION_TOLERANCE_M
    # Axis-major copies, so that each axis's differences are taken between contiguous rows.
    start_t = np.ascontiguousarray(np.asarray(start, dtype=float).T)
    delta_t = np.ascontiguousarray(np.asarray(delta, dtype=float).T)
    below = np.tril(np.ones((block, block), dtype=bool), -1)
    for r0 in range(0, n - 1, block):
        r1 = min(r0 + block, n - 1)
        # Rows r0..r1-1 against the columns after r0, dense (the gathers of index pairs cost more than the
        # few lower-triangle entries computed and masked out). In place where a temporary can be reused.
        da = [start_t[k, r0:r1, None] - start_t[k, None, r0 + 1:] for k in range(3)]
        dd = [delta_t[k, r0:r1, None] - delta_t[k, None, r0 + 1:] for k in range(3)]
        dd2 = dd[0] * dd[0]
        dd2 += dd[1] * dd[1]
        dd2 += dd[2] * dd[2]
        dot = da[0] * dd[0]
        dot += da[1] * dd[1]
        dot += da[2] * dd[2]
        sb = np.divide(dot, dd2, out=np.zeros_like(dot), where=dd2 > 0)
        np.negative(sb, out=sb)
        np.clip(sb, 0.0, 1.0, out=sb)
        d2 = None
        for k in range(3):                                   # |da + s dd|^2, axis by axis
            r = dd[k]
            r *= sb
            r += da[k]
            r *= r
            d2 = r if d2 is None else np.add(d2, r, out=d2)
        # Column r0 + 1 + c is a pair of row r0 + a only for c >= a: only the leading square has others.
        lead = d2[:, :r1 - r0]
        lead[below[:r1 - r0, :r1 - r0]] = np.inf
        d2 = d2.ravel()
        sb = sb.ravel()
        m = np.flatnonzero(d2 < (limit * limit if limit > 0 else -1.0))
        if m.size:
            bad.append((r0 + m // (n - r0 - 1), r0 + 1 + m % (n - r0 - 1), np.sqrt(d2[m]), sb[m]))
        valid = (r1 - r0) * (n - r0 - 1)
        sel = np.argpartition(d2, keep)[:keep] if valid > keep else np.arange(valid)
        sel = sel[np.isfinite(d2[sel])]
        if valid > keep and len(sel):                                       # and every tie
            sel = np.union1d(sel, np.flatnonzero(d2 <= (math.sqrt(d2[sel].min()) + CLOSEST_TIE_M) ** 2))
        best_d.append(np.sqrt(d2[sel]))
        best_i.append(r0 + sel // (n - r0 - 1))
        best_j.append(r0 + 1 + sel % (n - r0 - 1))
        best_s.append(sb[sel])
    if not best_d:
        return PhaseCheck((), ())
    closest = _top(best_i, best_j, best_d, best_s, keep, time_at)
    violations: tuple[Approach, ...] = ()
    if bad:
        vi, vj, vd, vs = (np.concatenate(x) for x in zip(*bad))
        violations = _top([vi], [vj], [vd], [vs], len(vd), time_at)
    return PhaseCheck(violations, closest)


def check_static(positions: np.ndarray, min_separation: float, t_s: float, *, keep: int = 10) -> PhaseCheck:
    """Check a formation held still.

    Args:
        positions: (N, 3) float64, m.
        min_separation: required distance, m.
        t_s: show time to report encounters at (the hold's start), s.
        keep: how many closest pairs to report.

    Returns:
        Violations and the closest pairs.
    """
    n = len(positions)
    if n < 2:
        return PhaseCheck((), ())
    k = min(n, keep + 1)
    dist, idx = cKDTree(positions).query(positions, k=k)
    # Each point's nearest neighbours other than itself (coincident points may list it anywhere among
    # the zero distances) as pairs, lower index first, each pair once, in order of distance and then
    # of first appearance (row by row).
    a = np.repeat(np.arange(n), k)
    b = idx.ravel()
    d = dist.ravel()
    other = b != a
    a, b, d = a[other], b[other], d[other]
    key = np.minimum(a, b) * n + np.maximum(a, b)
    _, first = np.unique(key, return_index=True)
    order = first[np.lexsort((first, d[first]))]
    lo, hi, dd = np.minimum(a, b)[order], np.maximum(a, b)[order], d[order]
    if len(dd):                                        # ties first by pair (`tie_first`)
        n_tied = int(np.searchsorted(dd, dd[0] + CLOSEST_TIE_M, side="right"))
        tied = np.lexsort((hi[:n_tied], lo[:n_tied]))
        lo[:n_tied], hi[:n_tied], dd[:n_tied] = lo[:n_tied][tied], hi[:n_tied][tied], dd[:n_tied][tied]
    closest = tuple(Approach(int(x), int(y), t_s, float(z)) for x, y, z in zip(lo[:keep], hi[:keep], dd[:keep]))
    bad = dd < min_separation - SEPARATION_TOLERANCE_M
    violations = tuple(Approach(int(x), int(y), t_s, float(z)) for x, y, z in zip(lo[bad], hi[bad], dd[bad]))
    return PhaseCheck(violations, closest)


def check_sampled(positions_at: Callable[[float], np.ndarray], t0: float, t1: float, max_speed: float,
                  min_separation: float, *, dt: float = 0.1, keep: int = 10,
                  resolution_s: float = 1e-4) -> PhaseCheck:
    """Conservative check of arbitrary motion over [t0, t1].

    Args:
        positions_at: show time (s) -> (N, 3) float64 positions, m.
        t0, t1: the interval, s.
        max_speed: bound on every drone's 3-D speed over the interval, m/s.
        min_separation: required distance, m.
        dt: coarse sampling step, s.
        keep: how many closest pairs to report.
        resolution_s: finest bisection step; an interval still unproven at this
            width is reported as a violation (conservative).

    Returns:
        Violations and the closest pairs (found on the samples and refinements).
    """
    v_rel = 2.0 * max_speed
    n_steps = max(1, math.ceil((t1 - t0) / dt))
    times = np.linspace(t0, t1, n_steps + 1)
    h = (t1 - t0) / n_steps / 2.0
    radius = min_separation + v_rel * h
    cand: list[np.ndarray] = []
    cand_t: list[np.ndarray] = []
    for t in times:
        pos = positions_at(float(t))
        pairs = cKDTree(pos).query_pairs(radius, output_type="ndarray")
        cand.append(pairs.reshape(-1, 2))
        cand_t.append(np.full(len(pairs), float(t)))
    pairs_all = np.concatenate(cand) if cand else np.zeros((0, 2), dtype=int)
    if not len(pairs_all):
        return PhaseCheck((), ())
    tc = np.concatenate(cand_t)
    uniq, which = np.unique(pairs_all, axis=0, return_inverse=True)
    which = which.ravel()

    def distance(t: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        out = np.empty(len(t))
        ts, inv = np.unique(t, return_inverse=True)
        for k, tk in enumerate(ts):          # positions_at gives the whole fleet at one time
            sel = inv == k
            p = positions_at(float(tk))
            out[sel] = np.linalg.norm(p[a[sel]] - p[b[sel]], axis=-1)
        return out

    def speed(t: np.ndarray, lo: np.ndarray, hi: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.full(len(t), v_rel)

    res = bisect_pairs(distance, speed, uniq[:, 0], uniq[:, 1], which, np.maximum(t0, tc - h),
                       np.minimum(t1, tc + h), min_separation - SEPARATION_TOLERANCE_M, resolution=resolution_s)
    return res.phase_check(keep)


def _eval_pieces(breaks: np.ndarray, coeffs: np.ndarray, t: np.ndarray, drones: np.ndarray | None = None,
                 derivative: int = 0) -> np.ndarray:
    """Positions (or velocities) from shared pieces: (T, N, 3) for every drone, or (M, 3) for drones[m] at t[m]."""
    k = np.clip(np.searchsorted(breaks, t, side="right") - 1, 0, len(breaks) - 2)
    tau = t - breaks[k]
    c = coeffs[:, k] if drones is None else coeffs[:, k, drones]     # (C, T, N, 3) or (C, M, 3)
    if derivative:
        c = c[:-1] * np.arange(c.shape[0] - 1, 0, -1).reshape((-1,) + (1,) * (c.ndim - 1))
    tau = tau.reshape(tau.shape + (1,) * (c.ndim - 2))
    out = c[0]
    for m in range(1, c.shape[0]):
        out = out * tau + c[m]
    return out


def accel_bounds(breaks: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """A bound on each drone's acceleration norm over shared pieces, m/s^2.

    On a piece of length h the second derivative is sum_m c_m tau^m with tau in [0, h], so its norm is at
    most sum_m |c_m| h^m (triangle inequality).

    Args:
        breaks: (K+1,) float64, s.
        coeffs: (C, K, N, 3) float64, highest power first.

    Returns:
        (N,) float64.
    """
    order = coeffs.shape[0]
    if order < 3:
        return np.zeros(coeffs.shape[2])
    h = np.diff(breaks)                                            # (K,)
    power = np.arange(order - 1, -1, -1)                           # of each coefficient
    factor = power * (power - 1)                                   # d^2/dt^2 of tau^p is p (p-1) tau^(p-2)
    mags = np.linalg.norm(coeffs[:-2], axis=-1) * factor[:-2, None, None]          # (C-2, K, N)
    reach = h[None, :] ** (power[:-2, None] - 2)                                   # (C-2, K)
    return (mags * reach[..., None]).sum(axis=0).max(axis=0)


def check_pieces(breaks: np.ndarray, coeffs: np.ndarray, min_separation: float, *, dt: float = 0.1,
                 keep: int = 10, resolution_s: float = 1e-4) -> PhaseCheck:
    """Conservative check of motion given as polynomial pieces, with a relative speed bound per pair.

    Frames every `dt` (at most); around a frame's time t_k, within half a frame w, the relative speed of a
    pair is at most |v_a(t_k) - v_b(t_k)| + (A_a + A_b) w, with A each drone's acceleration bound on its
    pieces (:func:`accel_bounds`), so its distance stays above d(t_k) minus that times w. Pairs within reach
    of the frame's fastest drones (a k-d tree query) whose bound falls short of the minimum are bisected
    (:func:`bisect_pairs`) with the same bound at each interval's middle. A fleet moving together (a
    rotating formation) has small relative speeds, so few pairs get that far.

    Args:
        breaks: (K+1,) float64 shared breaks, s; the check spans breaks[0]..breaks[-1].
        coeffs: (C, K, N, 3) float64, highest power first, m.
        min_separation: required distance, m.
        dt: coarse sampling step, s.
        keep: how many closest pairs to report.
        resolution_s: finest bisection step (an interval unproven at this width is a violation).

    Returns:
        Violations and the closest pairs (among those within reach at a frame).
    """
    t0, t1 = float(breaks[0]), float(breaks[-1])
    n = coeffs.shape[2]
    if n < 2:
        return PhaseCheck((), ())
    acc = accel_bounds(breaks, coeffs)
    n_steps = max(1, math.ceil((t1 - t0) / dt))
    times = np.linspace(t0, t1, n_steps + 1)
    h = (t1 - t0) / n_steps / 2.0
    pos = _eval_pieces(breaks, coeffs, times)                      # (T, N, 3)
    vel = _eval_pieces(breaks, coeffs, times, derivative=1)
    speed = np.linalg.norm(vel, axis=-1)                           # (T, N)
    min_sep = min_separation - SEPARATION_TOLERANCE_M
    near: list[np.ndarray] = []
    near_k: list[np.ndarray] = []
    near_d: list[np.ndarray] = []
    need: list[np.ndarray] = []
    for k in range(len(times)):
        reach = min_separation + 2.0 * (speed[k].max() + acc.max() * h) * h
        pairs = cKDTree(pos[k]).query_pairs(reach, output_type="ndarray").reshape(-1, 2)
        if not len(pairs):
            continue
        a, b = pairs[:, 0], pairs[:, 1]
        d = np.linalg.norm(pos[k, a] - pos[k, b], axis=-1)
        v_rel = np.linalg.norm(vel[k, a] - vel[k, b], axis=-1) + (acc[a] + acc[b]) * h
        near.append(pairs)
        near_k.append(np.full(len(pairs), k))
        near_d.append(d)
        need.append(d - v_rel * h < min_sep)
    if not near:
        return PhaseCheck((), ())
    pairs_all = np.concatenate(near)
    ks = np.concatenate(near_k)
    ds = np.concatenate(near_d)
    uniq, which = np.unique(pairs_all, axis=0, return_inverse=True)
    which = which.ravel()
    # Each pair's closest frame seeds its record (every pair has one, so they come in pair order).
    first = _first_per_pair(np.arange(len(ds)), ds, which)
    best_m = ds[first]
    best_t = times[ks[first]]
    sel = np.concatenate(need)

    def distance(t: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.linalg.norm(_eval_pieces(breaks, coeffs, t, a) - _eval_pieces(breaks, coeffs, t, b), axis=-1)

    def pair_speed(t: np.ndarray, lo: np.ndarray, hi: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        rel = _eval_pieces(breaks, coeffs, t, a, 1) - _eval_pieces(breaks, coeffs, t, b, 1)
        return np.linalg.norm(rel, axis=-1) + (acc[a] + acc[b]) * (hi - lo) / 2.0

    tk = times[ks[sel]]
    res = bisect_pairs(distance, pair_speed, uniq[:, 0], uniq[:, 1], which[sel], np.maximum(t0, tk - h),
                       np.minimum(t1, tk + h), min_sep, closest_m=best_m, closest_t=best_t, resolution=resolution_s)
    return res.phase_check(keep)


@dataclass(frozen=True)
class PairBisection:
    """Outcome of :func:`bisect_pairs`, per pair (arrays of length P)."""

    a: np.ndarray
    b: np.ndarray
    closest_m: np.ndarray
    """The pair's smallest distance found, m (inf when none was evaluated)."""
    closest_t: np.ndarray
    """Where, s."""
    violated: np.ndarray
    """bool: the pair came closer than the minimum, or an interval of it stayed unproven at the resolution."""
    violation_m: np.ndarray
    violation_t: np.ndarray

    def phase_check(self, keep: int) -> PhaseCheck:
        """As a PhaseCheck: every violation, closest first, and the `keep` closest pairs found."""
        seen = np.isfinite(self.closest_m)
        order = np.flatnonzero(seen)[np.argsort(self.closest_m[seen], kind="stable")][:keep]
        closest = tuple(Approach(int(self.a[k]), int(self.b[k]), float(self.closest_t[k]), float(self.closest_m[k]))
                        for k in order)
        bad = np.flatnonzero(self.violated)
        bad = bad[np.argsort(self.violation_m[bad], kind="stable")]
        violations = tuple(Approach(int(self.a[k]), int(self.b[k]), float(self.violation_t[k]),
                                    float(self.violation_m[k])) for k in bad)
        return PhaseCheck(violations, closest)


def bisect_pairs(distance: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
                 speed: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray],
                 a: np.ndarray, b: np.ndarray, pair: np.ndarray, lo: np.ndarray, hi: np.ndarray, min_sep: float, *,
                 closest_m: np.ndarray | None = None, closest_t: np.ndarray | None = None,
                 resolution: float = 1e-4, tol_m: float = 1e-3, floor_m: float = math.inf) -> PairBisection:
    """Branch and bound on pairs over time intervals, breadth first: every open interval of one level at once.

    Each interval [lo, hi] of pair p = (a[p], b[p]) is evaluated at its middle, at distance d; over the
    interval the pair's distance is at least d - V (hi - lo) / 2, V = `speed`'s bound on the pair's relative
    speed there. An interval is closed when that bound reaches `min_sep` (proven clear) or, once the pair has
    come closer than `min_sep` (a violation, recorded), when it cannot beat the pair's closest distance by more
    than `tol_m`, so a violation is reported near its minimum. Otherwise it is halved; an interval still open
    at width `resolution` makes its pair a violation (conservative). With `floor_m`, a closest distance
    known elsewhere (another pair's), an interval also closes once it cannot beat that by more than `tol_m`
    (the pair's record is kept apart: it is only what this pair reaches).

    Args:
        distance: (times (M,), a (M,), b (M,)) -> (M,) distances of those pairs at those times, m.
        speed: (times, lo, hi, a, b), all (M,) -> (M,) bounds on each pair's relative speed over [lo, hi]
            (times are the middles), m/s.
        a, b: (P,) int drones of each pair.
        pair: (M,) int index into a/b of each starting interval.
        lo, hi: (M,) float64 starting intervals, s.
        min_sep: the distance to prove, m (tolerance already applied).
        closest_m, closest_t: (P,) the pairs' closest distances known before (e.g. on samples), m and s.
        resolution: finest interval width, s.
        tol_m: how close to its minimum a violation is reported, m.
        floor_m: a closest distance found elsewhere, m, counted with each pair's own in the closing rule.

    Returns:
        Per pair: the closest distance found and the violation, if any.
    """
    n_pairs = len(a)
    best = np.full(n_pairs, np.inf) if closest_m is None else np.array(closest_m, dtype=float)
    best_t = np.zeros(n_pairs) if closest_t is None else np.array(closest_t, dtype=float)
    open_m = np.full(n_pairs, np.inf)          # unresolved intervals at the resolution: their smallest distance
    open_t = np.zeros(n_pairs)
    pair = np.asarray(pair, dtype=int)
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    while pair.size:
        mid = 0.5 * (lo + hi)
        width = hi - lo
        pa, pb = a[pair], b[pair]
        d = distance(mid, pa, pb)
        # Each pair's closest at this level (smallest distance, then first listed) improves its record.
        k = _first_per_pair(np.flatnonzero(d < best[pair]), d, pair)
        best[pair[k]] = d[k]
        best_t[pair[k]] = mid[k]
        bound = d - speed(mid, lo, hi, pa, pb) * width / 2.0
        # Per pair, what an interval's bound must reach to close: min_sep, or once the pair (or floor_m) is
        # below it, that closest minus tol_m (below min_sep too).
        beat = np.minimum(best, floor_m)
        still = bound < np.where(beat >= min_sep, min_sep, beat - tol_m)[pair]
        coarse = width > resolution
        split = np.flatnonzero(still & coarse)          # one index for the five gathers (a mask costs each)
        if not coarse.all():
            k = _first_per_pair(np.flatnonzero(still & ~coarse), d, pair)
            take = d[k] < open_m[pair[k]]
            open_m[pair[k[take]]] = d[k[take]]
            open_t[pair[k[take]]] = mid[k[take]]
        pair, lo, hi, mid = pair[split], lo[split], hi[split], mid[split]
        pair = np.concatenate([pair, pair])
        lo, hi = np.concatenate([lo, mid]), np.concatenate([mid, hi])
    below = best < min_sep
    violated = below | np.isfinite(open_m)
    return PairBisection(np.asarray(a), np.asarray(b), best, best_t, violated,
                         np.where(below, best, open_m), np.where(below, best_t, open_t))


def _first_per_pair(k: np.ndarray, d: np.ndarray, pair: np.ndarray) -> np.ndarray:
    """Of the intervals `k`, each pair's closest (smallest `d`, then first listed), ordered by pair."""
    if not k.size:
        return k
    k = k[np.lexsort((d[k], pair[k]))]
    return k[np.r_[True, pair[k][1:] != pair[k][:-1]]]


def _top(iis, jjs, dds, sss, keep, time_at) -> tuple[Approach, ...]:
    i = np.concatenate(iis)
    j = np.concatenate(jjs)
    d = np.concatenate(dds)
    s = np.concatenate(sss)
    order = np.argsort(d, kind="stable")
    if len(order):                                     # ties first by pair (`tie_first`)
        n_tied = int(np.searchsorted(d[order], d[order[0]] + CLOSEST_TIE_M, side="right"))
        tied = order[:n_tied]
        order = np.concatenate([tied[np.lexsort((s[tied], j[tied], i[tied]))], order[n_tied:]])
    order = order[:keep]
    t = time_at(s[order]) if len(order) else np.zeros(0)
    return tuple(Approach(int(i[k]), int(j[k]), float(tk), float(d[k])) for k, tk in zip(order, t))


def check_staggered_lines(start: np.ndarray, delta: np.ndarray, progress_at: Callable[[np.ndarray], np.ndarray],
                          duration_s: float, s_dot_max: float, t0: float, t1: float, delays: np.ndarray,
                          pairs: np.ndarray, min_separation: float, *, dt: float = 0.1, keep: int = 10,
                          resolution_s: float = 1e-4) -> PhaseCheck:
    """Proof of a staggered straight-line transition: p_i(t) = a_i + d_i s(t - t0 - delay_i).

    Only `pairs` are examined: the caller proves every other pair clear by
    the distance between the legs as segments in space (each drone stays on
    its own segment whatever its timing). Per pair, on an interval of
    half-width w around a sample at distance d, the distance is at least
    d - (|d_i| + |d_j|) s_dot_max w, counting only the drones that move in
    that interval (s is constant outside [0, duration]); intervals not proven
    clear are bisected, as in :func:`check_sampled`.

    Args:
        start, delta: (N, 3) float64, m.
        progress_at: local progress time (any shape) -> s, clamped to [0, 1].
        duration_s: length of the progress, s.
        s_dot_max: bound on ds/dt, 1/s.
        t0, t1: the transition's window, s.
        delays: (N,) float64 departure delays, s.
        pairs: (P, 2) int pairs to examine.
        min_separation: m.
        dt: sampling step, s.
        keep: how many closest pairs to report.
        resolution_s: finest bisection step (an interval unproven at this width is a violation).

    Returns:
        Violations and the closest pairs among `pairs`.
    """
    if not len(pairs):
        return PhaseCheck((), ())
    i, j = pairs[:, 0], pairs[:, 1]
    speed = np.linalg.norm(delta, axis=1) * s_dot_max
    n_steps = max(1, math.ceil((t1 - t0) / dt))
    times = np.linspace(t0, t1, n_steps + 1)
    h = (t1 - t0) / n_steps / 2.0

    def dist(ts: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        sa = progress_at(ts - t0 - delays[a])
        sb = progress_at(ts - t0 - delays[b])
        r = start[a] - start[b] + delta[a] * sa[..., None] - delta[b] * sb[..., None]
        return np.sqrt(np.einsum("...k,...k->...", r, r))

    def moving(a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        s0 = t0 + delays[a]
        return (hi > s0) & (lo < s0 + duration_s)

    d = dist(times[:, None], i[None], j[None])                         # (T, P)
    best_k = np.argmin(d, axis=0)
    cols = np.arange(len(i))
    lo_t, hi_t = times[:, None] - h, times[:, None] + h
    v = speed[i][None] * moving(i[None], lo_t, hi_t) + speed[j][None] * moving(j[None], lo_t, hi_t)
    open_k, open_p = np.nonzero(d - v * h < min_separation)

    def pair_speed(t: np.ndarray, lo: np.ndarray, hi: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return speed[a] * moving(a, lo, hi) + speed[b] * moving(b, lo, hi)

    res = bisect_pairs(dist, pair_speed, i, j, open_p, np.maximum(t0, times[open_k] - h),
                       np.minimum(t1, times[open_k] + h), min_separation, closest_m=d[best_k, cols],
                       closest_t=times[best_k], resolution=resolution_s)
    return res.phase_check(keep)


def staggered_samples_conflict(start: np.ndarray, delta: np.ndarray, progress_at: Callable[[np.ndarray], np.ndarray],
                               t0: float, times: np.ndarray, delays: np.ndarray, pairs: np.ndarray,
                               min_separation: float, *, first_stride: int = 64, budget: int = 2_000_000) -> bool:
    """Whether some pair of a staggered straight-line transition is closer than `min_separation` at some of `times`.

    A cheap rejection before :func:`check_staggered_lines` (it proves nothing). Every sample is looked at
    once, coarse to fine: every `first_stride`-th sample first, then the ones half-way between, and so on,
    in blocks of at most `budget` pair-samples, stopping at the first too-close one; so a conflict that
    lasts a while costs a small share of the samples, and the answer is that of checking them all.

    Args:
        start, delta: (N, 3) float64, m.
        progress_at: local progress time (any shape) -> s, clamped to [0, 1].
        t0: the transition's start, s.
        times: (T,) show times to look at, s.
        delays: (N,) float64 departure delays, s.
        pairs: (P, 2) int pairs to look at.
        min_separation: m.

    Returns:
        True when a pair is closer than `min_separation` at one of the times.
    """
    if not len(pairs) or not len(times):
        return False
    i, j = pairs[:, 0], pairs[:, 1]
    da = start[i] - start[j]
    di, dj = delta[i], delta[j]
    limit = min_separation * min_separation
    # Departures come in a few groups: the progress is evaluated once per distinct delay and time, and
    # each pair's drones pick theirs (the same values as evaluated per pair).
    uniq, group = np.unique(delays, return_inverse=True)
    by_group = len(uniq) < len(pairs)
    gi, gj = group.ravel()[i], group.ravel()[j]
    stride = 1
    while stride < min(first_stride, len(times)):
        stride *= 2
    order = [np.arange(0, len(times), stride)]
    while stride > 1:
        order.append(np.arange(stride // 2, len(times), stride))
        stride //= 2
    rows = max(1, budget // len(pairs))
    for idx in order:
        for c0 in range(0, len(idx), rows):
            t = times[idx[c0:c0 + rows]]
            if by_group:
                sg = progress_at(t[:, None] - t0 - uniq[None])                    # (T', G)
                si, sj = sg[:, gi], sg[:, gj]                                     # (T', P)
            else:
                si = progress_at(t[:, None] - t0 - delays[i][None])
                sj = progress_at(t[:, None] - t0 - delays[j][None])
            rel = da[None] + di[None] * si[..., None] - dj[None] * sj[..., None]
            if np.einsum("tpk,tpk->tp", rel, rel).min() < limit:
                return True
    return False
