"""Safety descending: the column below each drone, proven clear where it can be; the rest is residual risk.

With no GPS at all the drone cannot navigate: it brakes on its IMU
(dead reckoning), holds level and descends where it is at
`safety.descent_speed` (a quintic from its altitude to the ground whose mean
speed is that, as the autopilot flies it). Its horizontal position is then
only known to grow in uncertainty: the column it may occupy at time tau after
the abort is a disc of radius `_SLACK_M + drift * tau` around its braking
point. The check asks, for abort instants every `resolution` seconds, whether
every other drone's show path stays `separation` outside that growing column
at the descending drone's height (the clearance machinery of `clearance`
with a radius that grows linearly in time). Each instant covers half the
resolution either side: the radius also grows by how far either drone can
move in that half.

Instants where that is not proven are listed per drone as stretches: the
show's residual risk. A vertical formation always has some (a drone above
another cannot descend through it without GPS).
"""

from __future__ import annotations

import numpy as np

from ..showfile.model import POLY_ORDER, Show
from ..showfile.plan import DescentRisk
from ..showfile.plan import quintic_join
from .clearance import check_clearance, expand_per_path, make_grid

_SLACK_M = 0.5
"""Initial uncertainty of the descending drone's horizontal position (braking on the IMU), m."""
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
    n_samples = max(1, int(np.ceil((seg.landing_start_s - seg.takeoff_end_s) / resolution_s)) + 1)
    samples = np.linspace(seg.takeoff_end_s, seg.landing_start_s, n_samples)
    half = (samples[1] - samples[0]) / 2 if n_samples > 1 else 0.0
    flagged: dict[int, list[tuple[float, float, int]]] = {}
    for t_a in samples:
        p, v, a = nominal.state(float(t_a))
        rel_breaks, coeffs = descent_pieces(p, v, a, speed_mps, accel)
        breaks = t_a + rel_breaks
        grid = make_grid(float(t_a), float(breaks.max()), [np.unique(breaks), nominal.breaks], 1.0)
        desc = expand_per_path(breaks, coeffs, grid)
        others = nominal.expand(grid)
        h = np.diff(grid)
        tau0 = grid[:-1] - t_a
        # Radius growth per step (linear in u): drift, plus how far either drone moves in half a resolution.
        move = (np.linalg.norm(v, axis=1) + accel * half) * half             # (N,) the descender's start
        others_speed = others.speed_bound().max(axis=1) * half               # (K,) any other drone
        extra = np.zeros((len(h), len(p), 2))
        extra[..., 0] = _SLACK_M + drift_mps * tau0[:, None] + move[None] + others_speed[:, None]
        extra[..., 1] = drift_mps * h[:, None]
        cl = check_clearance(desc, others, separation_m, radius_a=extra, exclude_same=True, first_only=True)
        for i, j, _, _, margin in cl.violations:
            flagged.setdefault(i, []).append((float(t_a), margin, j))
    out = []
    for i in sorted(flagged):
        runs = _runs(flagged[i], samples, half)
        for t0, t1, margin, other in runs:
            out.append(DescentRisk(i + 1, max(seg.takeoff_end_s, t0), min(seg.landing_start_s, t1), margin,
                                   other + 1))
    return out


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
