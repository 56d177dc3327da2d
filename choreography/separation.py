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
- :func:`check_staggered_lines`: straight legs on one progress with per-drone
  departure delays. The caller names the pairs whose legs come close as
  segments (the others cannot meet whatever the timing); each is sampled and
  bisected like `check_sampled`, with its own speed bound, zero while both
  drones wait.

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
                block: int = 256) -> PhaseCheck:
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
    for r0 in range(0, n - 1, block):
        r1 = min(r0 + block, n - 1)
        ii, jj = np.nonzero(np.triu(np.ones((r1 - r0, n), dtype=bool), k=r0 + 1))
        ii = ii + r0
        d, s = closest_approach_lines(start, delta, ii, jj)
        m = d < min_separation - SEPARATION_TOLERANCE_M
        if m.any():
            bad.append((ii[m], jj[m], d[m], s[m]))
        if len(d) > keep:
            sel = np.argpartition(d, keep)[:keep]
            sel = np.union1d(sel, np.nonzero(d <= d[sel].min() + CLOSEST_TIE_M)[0])   # and every tie
        else:
            sel = np.arange(len(d))
        best_d.append(d[sel])
        best_i.append(ii[sel])
        best_j.append(jj[sel])
        best_s.append(s[sel])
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
    candidates: dict[tuple[int, int], list[float]] = {}
    for t in times:
        pos = positions_at(float(t))
        for a, b in cKDTree(pos).query_pairs(radius, output_type="ndarray"):
            candidates.setdefault((int(a), int(b)), []).append(float(t))
    found: dict[tuple[int, int], Approach] = {}
    violations: dict[tuple[int, int], Approach] = {}
    for (a, b), ts in candidates.items():
        for tc in ts:
            _refine_pair(positions_at, a, b, max(t0, tc - h), min(t1, tc + h), v_rel,
                         min_separation - SEPARATION_TOLERANCE_M,
                         resolution_s, found, violations)
    closest = tuple(sorted(found.values(), key=lambda e: e.distance_m)[:keep])
    return PhaseCheck(tuple(sorted(violations.values(), key=lambda e: e.distance_m)), closest)


def _refine_pair(positions_at, a, b, lo, hi, v_rel, min_sep, resolution, found, violations,
                 tol_m: float = 1e-3) -> None:
    """Branch and bound on one pair over [lo, hi].

    On an interval of half-width w around a sample at distance d, the distance
    is at least d - v_rel * w. An interval is dropped once that bound proves it
    clear (>= min_sep) or, after a violation was found, once it cannot beat the
    closest distance by more than `tol_m`; so a violation is reported at its
    minimum. An interval still open at `resolution` is a violation
    (conservative).
    """
    key = (a, b)
    stack = [(lo, hi)]
    while stack:
        lo, hi = stack.pop()
        mid = 0.5 * (lo + hi)
        p = positions_at(mid)
        d = float(np.linalg.norm(p[a] - p[b]))
        if key not in found or d < found[key].distance_m:
            found[key] = Approach(a, b, mid, d)
        best = found[key].distance_m
        if d < min_sep and (key not in violations or d < violations[key].distance_m):
            violations[key] = Approach(a, b, mid, d)
        bound = d - v_rel * (hi - lo) / 2.0
        if bound >= min(min_sep, best - tol_m):
            continue
        if hi - lo <= resolution:
            if key not in violations:
                violations[key] = Approach(a, b, mid, d)
            continue
        stack.append((lo, mid))
        stack.append((mid, hi))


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
    found = {(int(i[p]), int(j[p])): Approach(int(i[p]), int(j[p]), float(times[best_k[p]]), float(d[best_k[p], p]))
             for p in range(len(i))}
    violations: dict[tuple[int, int], Approach] = {}
    lo_t, hi_t = times[:, None] - h, times[:, None] + h
    v = speed[i][None] * moving(i[None], lo_t, hi_t) + speed[j][None] * moving(j[None], lo_t, hi_t)
    open_k, open_p = np.nonzero(d - v * h < min_separation)
    for k, p in zip(open_k.tolist(), open_p.tolist()):
        a, b = int(i[p]), int(j[p])
        key = (a, b)
        stack = [(max(t0, times[k] - h), min(t1, times[k] + h))]
        while stack:
            lo, hi = stack.pop()
            mid = 0.5 * (lo + hi)
            dm = float(dist(np.array(mid), np.array(a), np.array(b)))
            if dm < found[key].distance_m:
                found[key] = Approach(a, b, mid, dm)
            if dm < min_separation and (key not in violations or dm < violations[key].distance_m):
                violations[key] = Approach(a, b, mid, dm)
            vab = speed[a] * bool(moving(np.array(a), np.array(lo), np.array(hi))) + \
                speed[b] * bool(moving(np.array(b), np.array(lo), np.array(hi)))
            bound = dm - vab * (hi - lo) / 2.0
            if bound >= min(min_separation, found[key].distance_m - 1e-3):
                continue
            if hi - lo <= resolution_s:
                if key not in violations:
                    violations[key] = Approach(a, b, mid, dm)
                continue
            stack.append((lo, mid))
            stack.append((mid, hi))
    closest = tuple(sorted(found.values(), key=lambda e: e.distance_m)[:keep])
    return PhaseCheck(tuple(sorted(violations.values(), key=lambda e: e.distance_m)), closest)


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
            si = progress_at(t[:, None] - t0 - delays[i][None])                 # (T', P)
            sj = progress_at(t[:, None] - t0 - delays[j][None])
            rel = da[None] + di[None] * si[..., None] - dj[None] * sj[..., None]
            if np.einsum("tpk,tpk->tp", rel, rel).min() < limit:
                return True
    return False
