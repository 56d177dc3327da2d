"""Transitions the designer shapes: staggered departures, kept mappings, fly-through joins.

Pure functions over numpy arrays; `compile` plans with them and checks
every result with `separation`.

- *Staggered departures* (:func:`departure_delays`, :func:`staggered_pieces`):
  every drone flies its own straight leg on one shared jerk-limited progress
  s(t) (`trajectories.plan_progress`, limits scaled by the longest legs so
  the 3-D norms hold), but drone i starts it `delay_i` later:
  p_i(t) = a_i + d_i s(t - t0 - delay_i). Drones leave in groups ranked by
  an order key; the last group arrives exactly at the keyframe, earlier ones
  wait on their slot. The motion of one drone is the synchronised one shifted
  in time, so its speed, acceleration and jerk are those of the CAPT leg.
- *Kept mapping* (:func:`keep_assignment`): slot k of a formation goes to the
  drone on slot k of the previous one; drones without such a slot (spares,
  or slots beyond the previous formation's) are assigned optimally.
- *Fly-through* (:func:`hermite5`): a formation
  with `hold = 0` is passed at speed. Each leg into and out of it becomes one
  quintic per drone matching position, velocity and acceleration at both
  ends (the quintic Hermite interpolant; acceleration zero at every keyframe,
  so consecutive legs join C2). The velocity at the keyframe is the mean of
  the drone's chord velocities either side, scaled by a factor the compiler
  lowers until every limit holds as a norm (:func:`quintic_limit_use`).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from .assignment import assign_slots, assign_with_parking
from .showfile.model import POLY_ORDER
from .trajectories import Progress

MAX_GROUPS = 64
"""Staggered departures use at most this many departure instants (larger fleets leave in groups)."""
_KEY_RESOLUTION_M = 0.01
"""Order keys within this many metres tie: those drones leave together."""


def order_keys(start: np.ndarray, goals: np.ndarray, order: str, centre: np.ndarray | None = None) -> np.ndarray:
    """The sort key of each drone for a departure order (smaller leaves first).

    Args:
        start: (N, 3) float64, positions before the transition, m.
        goals: (N, 3) float64, positions after it, m.
        order: `inner_first` / `outer_first` (distance from `centre`, by default
            the centroid of `start`), `bottom_first` / `top_first` (altitude at
            the start), `nearest_first` / `farthest_first` (length of the leg).
        centre: (3,) centre for the inner/outer orders, m.

    Returns:
        (N,) float64 keys, m.
    """
    if order in ("inner_first", "outer_first"):
        c = start.mean(axis=0) if centre is None else np.asarray(centre, dtype=float)
        key = np.linalg.norm(start - c, axis=1)
    elif order in ("bottom_first", "top_first"):
        key = start[:, 2].copy()
    elif order in ("nearest_first", "farthest_first"):
        key = np.linalg.norm(goals - start, axis=1)
    else:
        raise ValueError(f"unknown order {order!r}")
    return key if order in ("inner_first", "bottom_first", "nearest_first") else -key


def departure_groups(keys: np.ndarray, max_groups: int = MAX_GROUPS) -> np.ndarray:
    """Rank of each drone's departure: equal keys (to 1 cm) share a rank, at most `max_groups` ranks.

    Args:
        keys: (N,) float64 order keys (smaller first), m.
        max_groups: cap on the number of ranks; more distinct keys are merged
            into consecutive runs of nearly equal size.

    Returns:
        (N,) int ranks from 0.
    """
    q = np.round(np.asarray(keys, dtype=float) / _KEY_RESOLUTION_M).astype(np.int64)
    _, rank = np.unique(q, return_inverse=True)
    rank = rank.ravel()
    g = int(rank.max()) + 1 if len(rank) else 0
    if g > max_groups:
        rank = (rank * max_groups) // g
    return rank.astype(int)


def departure_delays(start: np.ndarray, goals: np.ndarray, order: str, delay_s: float,
                     centre: np.ndarray | None = None, max_groups: int = MAX_GROUPS) -> np.ndarray:
    """Each drone's departure delay for a staggered transition, s (the first group 0).

    Args:
        start, goals: (N, 3) float64, m.
        order: see :func:`order_keys`.
        delay_s: gap between consecutive departure groups, s.
        centre: optional centre for the inner/outer orders.
        max_groups: see :func:`departure_groups`.

    Returns:
        (N,) float64 delays, s.
    """
    return departure_groups(order_keys(start, goals, order, centre), max_groups) * float(delay_s)


def staggered_positions(start: np.ndarray, delta: np.ndarray, progress: Progress, t0: float,
                        delays: np.ndarray, t: float) -> np.ndarray:
    """Every drone's position at show time t on a staggered transition.

    Args:
        start, delta: (N, 3) float64, m.
        progress: the shared progress.
        t0: start of the transition, s.
        delays: (N,) float64 departure delays, s.
        t: show time, s.

    Returns:
        (N, 3) float64, m.
    """
    s = progress.evaluate(t - t0 - delays)
    return start + delta * s[:, None]


BREAK_MERGE_S = 1e-9
"""Candidate breaks of a re-cut transition less than this after the last break kept are merged into it, s."""
PAST_BREAK_S = 1.5 * BREAK_MERGE_S
"""How far into an interval a drone's own break merged into the interval's start surely lies behind, s."""


def merged_breaks(cand: np.ndarray) -> np.ndarray:
    """Sorted candidate breaks without those within BREAK_MERGE_S after the last one kept.

    Each dropped break is then at most BREAK_MERGE_S after the kept break that stands for it (merging each
    into its predecessor instead lets a run of close breaks drift further than that).
    """
    keep = np.r_[True, np.diff(cand) > BREAK_MERGE_S]
    if keep[1:].all() or len(cand) < 3:
        return cand[keep]
    out = [float(cand[0])]
    for c in cand[1:]:
        if c - out[-1] > BREAK_MERGE_S:
            out.append(float(c))
    return np.array(out)


def staggered_pieces(start: np.ndarray, delta: np.ndarray, progress: Progress, t0: float, t1: float,
                     delays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The staggered transition as exact pieces on one set of show-time breaks.

    Args:
        start: (N, 3) float64, m.
        delta: (N, 3) float64, m.
        progress: the shared progress (duration <= t1 - t0 - max(delays)).
        t0, t1: the transition's window in show time, s.
        delays: (N,) float64 departure delays, s.

    Returns:
        (breaks (P+1,) show time s from t0 to t1, coeffs (POLY_ORDER, P, N, 3)).
    """
    n = len(start)
    dur = progress.duration_s
    cand = np.concatenate([t0 + d + progress.breaks for d in np.unique(delays)] + [[t0, t1]])
    breaks = merged_breaks(np.sort(cand[(cand >= t0) & (cand <= t1)]))
    breaks[-1] = t1
    if breaks[0] != t0:  # pragma: no cover - t0 is always a candidate
        breaks = np.r_[t0, breaks]
    k = len(breaks) - 1
    u = breaks[:-1, None] - t0 - delays[None, :]                      # (P, N) local progress time
    # Every interval starts on one of each drone's own breaks, or up to BREAK_MERGE_S before it: nudge past
    # it into the piece it opens.
    j = np.clip(np.searchsorted(progress.breaks, u + PAST_BREAK_S, side="right") - 1, 0, progress.coeffs.shape[1] - 1)
    c = progress.coeffs[:, j]                                        # (4, P, N)
    d = u - progress.breaks[j]
    a3 = c[0]
    a2 = 3 * c[0] * d + c[1]
    a1 = (3 * c[0] * d + 2 * c[1]) * d + c[2]
    a0 = ((c[0] * d + c[1]) * d + c[2]) * d + c[3]
    # A drone whose start or end was merged into the interval's start is on that side of it (a stricter cut
    # here, or merging each break into the one before it, once left a drone on a piece it had left).
    before = u < -PAST_BREAK_S
    after = u > dur - PAST_BREAK_S
    for arr in (a3, a2, a1):
        arr[before | after] = 0.0
    a0 = np.where(before, 0.0, np.where(after, 1.0, a0))
    out = np.zeros((POLY_ORDER, k, n, 3))
    for m, a in zip(range(POLY_ORDER - 4, POLY_ORDER), (a3, a2, a1, a0)):
        out[m] = a[:, :, None] * delta[None]
    out[-1] += start[None]
    return breaks, out


def keep_assignment(start: np.ndarray, candidates: np.ndarray, n_slots: int, previous: np.ndarray
                    ) -> np.ndarray:
    """Slot k to the drone that held slot k before; the others optimally.

    Args:
        start: (N, 3) float64, m.
        candidates: (K + P, 3) float64: K formation slots, then P park slots, m.
        n_slots: K.
        previous: (N,) int, each drone's slot index in the previous formation
            (-1: it was parked; the pads count as slots 0..N-1 before the first).

    Returns:
        (N,) int: drone i goes to candidates[cols[i]] (>= K: parked).
    """
    n = len(start)
    cols = np.full(n, -1, dtype=int)
    kept = (previous >= 0) & (previous < n_slots)
    cols[kept] = previous[kept]
    rest = np.nonzero(~kept)[0]
    if len(rest):
        free_slots = np.setdiff1d(np.arange(n_slots), cols[kept])
        park = np.arange(n_slots, len(candidates))
        pool = np.r_[free_slots, park]
        sub = candidates[pool]
        if len(pool) == len(rest):
            pick = assign_slots(start[rest], sub)
        elif len(free_slots):
            pick = assign_with_parking(start[rest], sub, len(free_slots))
        else:  # only park slots left: nearest on squared distance
            rows, pick_cols = linear_sum_assignment(cdist(start[rest], sub, "sqeuclidean"))
            pick = np.empty(len(rest), dtype=int)
            pick[rows] = pick_cols
        cols[rest] = pool[pick]
    return cols


def hermite5(p0: np.ndarray, v0: np.ndarray, p1: np.ndarray, v1: np.ndarray, duration: float) -> np.ndarray:
    """Quintic from (p0, v0, a = 0) to (p1, v1, a = 0) over `duration`, local time from 0.

    Args:
        p0, v0, p1, v1: (N, 3) float64 positions m and velocities m/s.
        duration: s (> 0).

    Returns:
        (POLY_ORDER, N, 3) coefficients, highest power first.
    """
    T = float(duration)
    dp = p1 - p0
    c3 = (20 * dp - (8 * v1 + 12 * v0) * T) / (2 * T ** 3)
    c4 = (-30 * dp + (14 * v1 + 16 * v0) * T) / (2 * T ** 4)
    c5 = (12 * dp - 6 * (v1 + v0) * T) / (2 * T ** 5)
    out = np.zeros((POLY_ORDER,) + p0.shape)
    out[-6:] = [c5, c4, c3, np.zeros_like(p0), v0, p0]
    return out


def _derive(c: np.ndarray, k: int) -> np.ndarray:
    for _ in range(k):
        powers = np.arange(c.shape[0] - 1, 0, -1).reshape((-1,) + (1,) * (c.ndim - 1))
        c = c[:-1] * powers
    return c


def _horner(c: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """c: (C, N, 3) highest first; tau (T,) -> (T, N, 3)."""
    out = np.broadcast_to(c[0], (len(tau),) + c.shape[1:]).copy()
    for m in range(1, c.shape[0]):
        out = out * tau[:, None, None] + c[m]
    return out


def quintic_limit_use(coeffs: np.ndarray, duration: float, limits, samples: int = 129) -> float:
    """How far one quintic leg per drone uses the vehicle limits (1 = at a limit), on dense samples.

    Args:
        coeffs: (POLY_ORDER, N, 3), local time from 0.
        duration: s.
        limits: `source.VehicleLimits`.
        samples: evaluation points, ends included.

    Returns:
        max(v_xy / V_xy, v_up / V_up, v_down / V_down, |a| / A, |j| / J).
    """
    tau = np.linspace(0.0, duration, samples)
    return limit_use(_horner(_derive(coeffs, 1), tau), _horner(_derive(coeffs, 2), tau),
                     _horner(_derive(coeffs, 3), tau), limits)


def limit_use(v: np.ndarray, a: np.ndarray, j: np.ndarray, limits) -> float:
    """How far sampled velocities, accelerations and jerks use the vehicle limits (1 = at a limit).

    Args:
        v, a, j: (..., 3) samples, SI units.
        limits: `source.VehicleLimits`.

    Returns:
        max(v_xy / V_xy, v_up / V_up, v_down / V_down, |a| / A, |j| / J).
    """
    return float(max(
        np.hypot(v[..., 0], v[..., 1]).max() / limits.max_speed_xy,
        max(float(v[..., 2].max()), 0.0) / limits.max_speed_up,
        max(float((-v[..., 2]).max()), 0.0) / limits.max_speed_down,
        np.linalg.norm(a, axis=-1).max() / limits.max_accel,
        np.linalg.norm(j, axis=-1).max() / limits.max_jerk,
    ))


def leg_pairs_within(start: np.ndarray, delta: np.ndarray, distance: float, block: int = 256) -> np.ndarray:
    """Pairs of drones whose straight legs, as segments in space, come within `distance`.

    Each drone of a transition on straight legs stays on its own segment
    whatever its timing, so a pair whose segments are at least `distance`
    apart can never conflict, staggered or not: only these pairs need a look.
    The segment distance is the closest-point computation of two segments
    (the closest s for the lines, clamped; t for that s, clamped; s again).

    Args:
        start: (N, 3) float64, m.
        delta: (N, 3) float64, m.
        distance: m.
        block: rows per vectorised block.

    Returns:
        (P, 2) int pairs i < j.
    """
    n = len(start)
    out = []
    for r0 in range(0, max(n - 1, 0), block):
        r1 = min(r0 + block, n - 1)
        ii, jj = np.nonzero(np.triu(np.ones((r1 - r0, n), dtype=bool), k=r0 + 1))
        ii = ii + r0
        u, v = delta[ii], delta[jj]
        w = start[ii] - start[jj]
        a = np.einsum("ij,ij->i", u, u)
        b = np.einsum("ij,ij->i", u, v)
        c = np.einsum("ij,ij->i", v, v)
        d = np.einsum("ij,ij->i", u, w)
        e = np.einsum("ij,ij->i", v, w)
        den = a * c - b * b
        with np.errstate(invalid="ignore", divide="ignore"):
            sc = np.where(den > 1e-12 * np.maximum(a * c, 1e-300), np.clip((b * e - c * d) / den, 0.0, 1.0), 0.0)
            tc = np.where(c > 1e-15, np.clip((b * sc + e) / c, 0.0, 1.0), 0.0)
            sc = np.where(a > 1e-15, np.clip((b * tc - d) / a, 0.0, 1.0), 0.0)
        r = w + sc[:, None] * u - tc[:, None] * v
        m = np.einsum("ij,ij->i", r, r) < distance * distance
        out.append(np.column_stack([ii[m], jj[m]]))
    return np.concatenate(out) if out else np.zeros((0, 2), dtype=int)


def layer_overshoot(start: np.ndarray, goals: np.ndarray, layer: np.ndarray, axis: int) -> np.ndarray:
    """How far each drone's detour layer lies outside the span its straight leg covers along `axis`, m.

    A drone flying from z = 30 to z = 10 through a layer at 16 m stays within
    its own span (0); a drone of a vertical wall at y = 0 sent to a depth
    layer at y = 12 overshoots by 12 m.

    Args:
        start, goals: (N, 3) float64, m.
        layer: (N,) float64, each drone's layer coordinate along `axis`, m.
        axis: 0, 1 or 2.

    Returns:
        (N,) float64, m (0 inside the span).
    """
    lo = np.minimum(start[:, axis], goals[:, axis])
    hi = np.maximum(start[:, axis], goals[:, axis])
    return np.maximum(0.0, np.maximum(layer - hi, lo - layer))


def drone_list(indices: np.ndarray, values: np.ndarray | None = None, limit: int = 12) -> str:
    """Drones for a message: `3 (4.2 m), 7 (2.1 m), ... and 5 more` (numbered from 1), largest values first.

    Args:
        indices: drone indices from 0.
        values: optional (N,) per-drone distances, m, shown and sorted by.
        limit: how many to name.
    """
    idx = np.asarray(indices, dtype=int)
    if values is not None:
        o = np.argsort(-np.asarray(values)[idx], kind="stable")
        idx = idx[o]
    parts = [f"{i + 1}" + (f" ({values[i]:.1f} m)" if values is not None else "") for i in idx[:limit]]
    more = len(idx) - limit
    return ", ".join(parts) + (f" and {more} more" if more > 0 else "")
