"""Safety descending: the column below each drone, proven clear where it can be; the rest is residual risk.

With no GPS at all the drone cannot navigate: it brakes on its IMU
(dead reckoning), holds level and descends where it is at
`safety.descent_speed` (a quintic from its altitude to the ground whose mean
speed is that, as the autopilot flies it). Its horizontal position is then
only known to grow in uncertainty: the column it may occupy at time tau after
the abort is a disc of radius `_SLACK_M + drift * tau` around its braking
point, at its height (known to the barometer's `_BARO_M`). The check asks,
for abort instants every `resolution` seconds, whether every other drone's
show path stays either `separation` (plus the barometer's error) above or
below the descending drone, or `separation` outside that growing disc: each
a polynomial inequality, bounded in the Bernstein basis as in `clearance`.
Each instant covers half the resolution either side: both clearances also
grow by how far either drone can move in that half.

Instants where that is not proven are listed per drone as stretches: the
show's residual risk. A vertical formation always has some (a drone above
another cannot descend through it without GPS).
"""

from __future__ import annotations

import math

import numpy as np

from ..showfile.model import POLY_ORDER, Show
from ..showfile.plan import DescentRisk
from ..showfile.plan import quintic_join
from .clearance import PathSet, box_candidates, bernstein_matrix, expand_per_path, split_matrices, square_tensor

_SLACK_M = 0.5
"""Initial uncertainty of the descending drone's horizontal position (braking on the IMU), m."""
_BARO_M = 0.5
"""Height uncertainty of the descending drone (barometer), added to the vertical clearance, m."""
_FAST_M = 3.0
"""Above this much motion within half a resolution (either drone), a column is not tried: listed unproven, m."""
_DEPTH = 6
"""Halvings per step the descent check spends before it lists a column as not proven (conservative)."""
_QUANTUM_S = 0.25
"""The brake's and the descent's durations are rounded up to multiples of this, s."""


def descent_pieces(p: np.ndarray, v: np.ndarray, a: np.ndarray, descent_speed: float, accel: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Each drone's safety descent from (p, v, a) as pieces in time from the abort.

    Horizontally: a brake to rest over T_b = max(1.5 |v_xy| / accel, 0.5) s (the quintic stop of
    `routes.stop_points`); vertically: the quintic from the altitude to the ground over
    T_d = z / speed, starting at rest. Each drone's pieces end at T_b and T_d (sorted).

    Args:
        p, v, a: (N, 3) state at the abort, m, m/s, m/s^2.
        descent_speed: mean descent rate, m/s.
        accel: braking acceleration, m/s^2.

    Returns:
        (breaks (N, 3) s from the abort per drone, coeffs (POLY_ORDER, 2, N, 3) highest power first).
    """
    n = len(p)
    vh = np.hypot(v[:, 0], v[:, 1])
    # Durations rounded up to a quarter second: few distinct breaks for the proof grid.
    t_b = np.ceil(np.maximum(1.5 * vh / accel, 0.5) / _QUANTUM_S) * _QUANTUM_S
    t_d = np.ceil(np.maximum(p[:, 2] / descent_speed, 0.5) / _QUANTUM_S) * _QUANTUM_S
    first = np.minimum(t_b, t_d)
    last = np.maximum(t_b, t_d)
    pxy, vxy, axy = p.copy(), v.copy(), a.copy()
    pxy[:, 2] = vxy[:, 2] = axy[:, 2] = 0.0
    stop = pxy + vxy * t_b[:, None] / 2 + axy * t_b[:, None] ** 2 / 12
    horiz = quintic_join(pxy, vxy, axy, stop, t_b)
    zero = np.zeros((n, 3))
    vert = quintic_join(p * np.array([0.0, 0.0, 1.0]), zero, zero, zero, t_d)
    both = horiz + vert                                                  # (6, N, 3): valid before `first`
    out = np.zeros((POLY_ORDER, 2, n, 3))
    out[:, 0] = both
    # Second piece, from `first` to `last`: whichever quintic is still running, the other held at its end.
    asc_h = _taylor_shift(horiz, first)
    asc_v = _taylor_shift(vert, first)
    held_h = np.zeros_like(horiz)
    held_h[-1] = stop
    held_v = np.zeros_like(vert)
    out[:, 1] = np.where((t_b > t_d)[None, :, None], asc_h + held_v, held_h + asc_v)
    breaks = np.column_stack([np.zeros(n), first, last])
    return breaks, out


def _taylor_shift(c: np.ndarray, t0: np.ndarray) -> np.ndarray:
    """Coefficients (6, N, 3), highest first, re-expanded about local time t0 (N,)."""
    from math import comb

    asc = c[::-1]
    out = np.zeros_like(asc)
    for m in range(asc.shape[0]):
        for j in range(m + 1):
            out[j] += asc[m] * comb(m, j) * (t0[:, None] ** (m - j))
    return out[::-1]


def descent_risk(show: Show, nominal, separation_m: float, speed_mps: float, drift_mps: float,
                 resolution_s: float) -> list[DescentRisk]:
    """Stretches of abort instants per drone where a safety descent is not proven clear.

    Args:
        show: the compiled show.
        nominal: `proof.Nominal` of the show.
        separation_m: clearance required, m.
        speed_mps: descent rate, m/s.
        drift_mps: horizontal drift speed assumed, m/s.
        resolution_s: spacing of the abort instants checked, s.

    Returns:
        The stretches, by drone then time.
    """
    seg = show.segments
    accel = show.limits.max_accel_mps2
    n_samples = max(1, int(np.ceil((seg.landing_start_s - seg.takeoff_end_s) / resolution_s - 1e-9)) + 1)
    samples = np.linspace(seg.takeoff_end_s, seg.landing_start_s, n_samples)
    half = (samples[1] - samples[0]) / 2 if n_samples > 1 else 0.0
    flagged: dict[int, list[tuple[float, float, int]]] = {}
    for t_a in samples:
        t_a = float(t_a)
        p, v, a = nominal.state(t_a)
        rel_breaks, coeffs = descent_pieces(p, v, a, speed_mps, accel)
        breaks = t_a + rel_breaks
        others = nominal.on_grid(t_a, float(breaks.max()), [np.unique(breaks)])
        grid = others.t
        desc = expand_per_path(breaks, coeffs, grid)
        h = np.diff(grid)
        tau0 = grid[:-1] - t_a
        # Horizontal radius per step (linear in u): drift, plus how far either drone moves in half a
        # resolution (each instant stands for its neighbours): the descent starts up to that far off,
        # and every other drone is up to that far from where it is at the same time.
        move = nominal.speed_within(np.array([t_a - half]), np.array([t_a + half]))[0] * half     # (N,)
        others_speed = nominal.speed_within(grid[:-1] - half, grid[1:] + half).max(axis=1) * half  # (K,)
        # Where the fleet moves too fast around an instant to prove a column at this resolution (a
        # transition), that drone's descent from it is listed as not proven without trying.
        ends = breaks.max(axis=1)                                            # (N,) each descent's end
        during = grid[:-1][None, :] < ends[:, None]                          # (N, K) steps it is descending
        fast = (move + np.where(during, others_speed[None, :], 0.0).max(axis=1)) > _FAST_M
        for i in np.nonzero(fast)[0]:
            flagged.setdefault(int(i), []).append((t_a, -float(move[i] + others_speed.max()), -1))
        if fast.all():
            continue
        grow0 = _SLACK_M + drift_mps * tau0[:, None] + move[None] + others_speed[:, None]
        grow1 = np.broadcast_to((drift_mps * h)[:, None], grow0.shape)
        vert = separation_m + _BARO_M + move[None] + others_speed[:, None]
        for i, j, margin in _columns(desc, others, separation_m, grow0, grow1, vert, ~fast):
            flagged.setdefault(i, []).append((t_a, margin, j))
    out = []
    for i in sorted(flagged):
        for t0, t1, margin, other in _runs(flagged[i], samples, half):
            out.append(DescentRisk(i + 1, float(max(seg.takeoff_end_s, t0)), float(min(seg.landing_start_s, t1)),
                                   float(margin), other + 1))
    return out


def _columns(desc: PathSet, others: PathSet, sep: float, grow0: np.ndarray, grow1: np.ndarray,
             vert: np.ndarray, use: np.ndarray) -> list[tuple[int, int, float]]:
    """Descending drones whose column some other drone may enter: (drone, other, margin) once per drone.

    A pair is clear over a step where the other stays `vert` above or below the descending drone, or
    `sep + grow` outside its column horizontally (grow = grow0 + grow1 u), for the drones in `use`. Each
    is a polynomial
    inequality bounded in the Bernstein basis; undecided steps are halved up to `_DEPTH` times and
    then count as not proven.
    """
    lo_a, hi_a = desc.boxes()
    lo_b, hi_b = others.boxes()
    n_k, n_a, _ = lo_a.shape
    reach = sep + np.maximum(grow0, grow0 + grow1)                           # (K, N) horizontal
    # Broad phase: pairs whose boxes come within the larger of the two clearances (a superset), then
    # the cylinder: within `vert` vertically and `reach` horizontally.
    wide = np.maximum(reach, vert)
    k, i, j = box_candidates(lo_a, hi_a, lo_b, hi_b, 0.0, wide, False, True, use)
    if not len(k):
        return []
    gz = np.maximum(0.0, np.maximum(lo_b[k, j, 2] - hi_a[k, i, 2], lo_a[k, i, 2] - hi_b[k, j, 2]))
    gxy = np.maximum(0.0, np.maximum(lo_b[k, j, :2] - hi_a[k, i, :2], lo_a[k, i, :2] - hi_b[k, j, :2]))
    near = (gz < vert[k, i]) & (np.hypot(gxy[:, 0], gxy[:, 1]) < reach[k, i])
    k, i, j = k[near], i[near], j[near]
    if not len(k):
        return []
    rel = desc.coef[k, i] - others.coef[k, j]                               # (M, C, 3)
    n_coef = rel.shape[1]
    deg = 2 * n_coef - 2
    sq = square_tensor(n_coef)
    bm = bernstein_matrix(deg)
    z2 = (rel[:, :, 2, None] * rel[:, None, :, 2]).reshape(len(k), -1) @ sq
    xy2 = np.einsum("max,mbx->mab", rel[..., :2], rel[..., :2]).reshape(len(k), -1) @ sq
    rad = np.zeros((len(k), n_coef))
    rad[:, 0] = sep + grow0[k, i]
    rad[:, 1] = grow1[k, i]
    r2 = np.einsum("ma,mb->mab", rad, rad).reshape(len(k), -1) @ sq
    fz = (z2 - np.pad(vert[k, i][:, None] ** 2, ((0, 0), (0, deg)))) @ bm.T   # Bernstein of dz^2 - V^2
    fh = (xy2 - r2) @ bm.T                                                  # of h^2 - R^2
    left, right = split_matrices(deg)
    ids = np.arange(len(k))
    worst = np.full(n_a, np.inf)                                            # per drone: margin, other
    other = np.full(n_a, -1)
    for depth in range(_DEPTH + 1):
        clear = (fz.min(axis=1) >= 0) | (fh.min(axis=1) >= 0)
        # Refuted where both fail at an end of the interval (an instant inside the column).
        hit = ((fz[:, 0] < 0) & (fh[:, 0] < 0)) | ((fz[:, -1] < 0) & (fh[:, -1] < 0))
        undecided = ~clear & ~hit
        if depth == _DEPTH:
            hit |= undecided
        q = np.nonzero(hit)[0]
        if len(q):
            margin = -np.sqrt(np.maximum(-np.maximum(fh[q, 0], fh[q, -1]), 0.0))
            drones = i[ids[q]]
            order = np.lexsort((margin, drones))
            first = np.ones(len(order), dtype=bool)
            first[1:] = drones[order][1:] != drones[order][:-1]
            sel = order[first]
            better = margin[sel] < worst[drones[sel]]
            worst[drones[sel][better]] = margin[sel][better]
            other[drones[sel][better]] = j[ids[q][sel][better]]
        keep = undecided & ~np.isfinite(worst[i[ids]])
        if not keep.any() or depth == _DEPTH:
            break
        ids, fz, fh = ids[keep], fz[keep], fh[keep]
        ids = np.concatenate([ids, ids])
        fz = np.concatenate([fz @ left.T, fz @ right.T])
        fh = np.concatenate([fh @ left.T, fh @ right.T])
    bad = np.nonzero(np.isfinite(worst))[0]
    return [(int(d), int(other[d]), float(worst[d])) for d in bad]


def _runs(hits: list[tuple[float, float, int]], samples: np.ndarray, half: float) -> list[tuple[float, float, float, int]]:
    """Consecutive flagged samples merged into stretches (each sample covers half the spacing either side)."""
    hits.sort()
    out = []
    index = {float(t): k for k, t in enumerate(samples)}
    cur = None
    for t, margin, other in hits:
        k = index[t]
        if cur is not None and k == cur[4] + 1:
            worst = margin < cur[2]
            cur = (cur[0], t + half, min(cur[2], margin), other if worst else cur[3], k)
        else:
            if cur is not None:
                out.append(cur[:4])
            cur = (t - half, t + half, margin, other, k)
    if cur is not None:
        out.append(cur[:4])
    return out
