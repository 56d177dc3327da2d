"""The compiled show as a fleet reference: every drone's p, v, a at its own show time, at once."""

from __future__ import annotations

import bisect

import numpy as np

from choreography.showfile import Show, shared_breaks

from ._masks import all_


class FleetReference:
    """Evaluate several drones' trajectories at per-drone times, vectorised when breaks are shared.

    Args:
        show: the compiled show.
        drones: (N,) drone indices (from 0) to evaluate.
    """

    def __init__(self, show: Show, drones: np.ndarray):
        self.show = show
        self.drones = np.asarray(drones, dtype=int)
        trs = [show.trajectories[i] for i in self.drones]
        b0 = shared_breaks(trs)
        self.shared = b0 is not None
        if self.shared:
            self.breaks = b0
            # (C, K, N, 3) and its two derivatives, padded with leading zeros to C rows and
            # stacked as (C, K, N, 9): p, v and a come from one gather and one Horner loop.
            c = np.stack([t.coeffs for t in trs], axis=2)
            stack = [c]
            for _ in range(2):
                prev = stack[-1]
                powers = np.arange(prev.shape[0] - 1, 0, -1).reshape(-1, 1, 1, 1)
                stack.append(prev[:-1] * powers)
            rows = c.shape[0]
            self.coeffs = np.concatenate(
                [np.concatenate([np.zeros((rows - len(s),) + s.shape[1:]), s]) for s in stack], axis=3)
            self._breaks = b0.tolist()
            self._one = np.ascontiguousarray(self.coeffs[:, :, 0, :].transpose(1, 0, 2)) if len(trs) == 1 else None
            """One drone: (K, C, 9), each interval's rows contiguous."""
            self._lo = self._hi = np.full(len(trs), np.nan)      # no interval cached yet: every test fails
            """(N,) the cached intervals' start and end (inf for the last: its end is the clamp's)."""
            self._cc = None
            """(C, N, 9) the cached intervals' coefficients, one gather of `coeffs`."""
            self._cols = np.arange(len(trs))
        else:
            self._one = None
            self.pps = [t.ppoly() for t in trs]
            self.dpps = [[pp.derivative(1), pp.derivative(2)] for pp in self.pps]

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration of each drone at its own show time.

        Args:
            t: (N,) show times, s (clamped to the show).

        Returns:
            (p, v, a), each (N, 3), show frame.
        """
        if not self.shared:
            out = []
            for k, (pp, (d1, d2)) in enumerate(zip(self.pps, self.dpps)):
                tk = np.clip(t[k], pp.x[0], pp.x[-1])
                out.append((pp(tk), d1(tk), d2(tk)))
            return tuple(np.array(x) for x in zip(*out))
        if self._one is not None:
            return self._evaluate_one(float(t[0]))
        b0, b1 = self._breaks[0], self._breaks[-1]
        tt = np.minimum(np.maximum(t, b0), b1)
        # Each drone's interval (breaks[k] <= tt < breaks[k + 1], the last one closed) stays the same for
        # seconds: keep the last lookup and its gathered coefficients while every time is still inside.
        if not all_((tt >= self._lo) & (tt < self._hi)):
            k = np.minimum(np.maximum(np.searchsorted(self.breaks, tt, side="right") - 1, 0), len(self.breaks) - 2)
            self._lo = self.breaks[k]
            self._hi = np.where(k == len(self.breaks) - 2, np.inf, self.breaks[k + 1])
            self._cc = self.coeffs[:, k, self._cols, :]   # (C, N, 9)
        cc = self._cc
        tau = (tt - self._lo)[:, None]
        val = cc[0] * tau                                 # Horner, in place: ((c0 tau + c1) tau + c2) ...
        for m in range(1, cc.shape[0] - 1):
            val += cc[m]
            val *= tau
        val += cc[-1]
        if all_((t >= b0) & (t <= b1)):
            return val[:, 0:3], val[:, 3:6], val[:, 6:9]
        inside = ((t >= b0) & (t <= b1))[:, None]
        return val[:, 0:3], np.where(inside, val[:, 3:6], 0.0), np.where(inside, val[:, 6:9], 0.0)


    def _evaluate_one(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # One drone (a live process): the same clamp, interval and Horner steps on floats.
        b = self._breaks
        tt = min(max(t, b[0]), b[-1])
        k = min(max(bisect.bisect_right(b, tt) - 1, 0), len(b) - 2)
        tau = tt - b[k]
        rows = self._one[k].tolist()
        val = rows[0]
        for row in rows[1:]:
            val = [v * tau + c for v, c in zip(val, row)]
        if not b[0] <= t <= b[-1]:
            val[3:9] = [0.0] * 6
        return np.array([val[0:3]]), np.array([val[3:6]]), np.array([val[6:9]])


class RouteTable:
    """Each drone's stored contingency route (if it has one), evaluated for all drones at once.

    A route is a piecewise polynomial in show time (`choreography.showfile.route_trajectory`); rows hold
    its pieces with their first two derivatives, padded to the longest route loaded so far.

    Args:
        n: number of drones (rows).
    """

    def __init__(self, n: int):
        self.n = n
        self.breaks = np.full((n, 2), np.inf)
        """(N, K+1) breaks per drone, s of show time; inf pads."""
        self.coeffs = np.zeros((n, 1, 6, 9))
        """(N, K, C, 9) per piece: position, velocity, acceleration coefficients, highest power first."""

    def load(self, row: int, breaks: np.ndarray, coeffs: np.ndarray) -> None:
        """Store a route for one drone.

        Args:
            row: the drone's row.
            breaks: (K+1,) s.
            coeffs: (C, K, 3) position coefficients, highest power first (C <= 6).
        """
        k = coeffs.shape[1]
        if k > self.coeffs.shape[1]:
            grow = k - self.coeffs.shape[1]
            self.coeffs = np.concatenate([self.coeffs, np.zeros((self.n, grow, 6, 9))], axis=1)
            self.breaks = np.concatenate([self.breaks, np.full((self.n, grow), np.inf)], axis=1)
        c = np.zeros((6, k, 3))
        c[6 - coeffs.shape[0]:] = coeffs
        stack = [c]
        for _ in range(2):
            prev = stack[-1]
            powers = np.arange(prev.shape[0] - 1, 0, -1).reshape(-1, 1, 1)
            stack.append(prev[:-1] * powers)
        full = np.concatenate([np.concatenate([np.zeros((6 - len(s),) + s.shape[1:]), s]) for s in stack], axis=2)
        self.coeffs[row] = 0.0
        self.coeffs[row, :k] = full.transpose(1, 0, 2)
        self.breaks[row] = np.inf
        self.breaks[row, :k + 1] = breaks

    def evaluate(self, rows: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration of some drones' routes at their own show times.

        Before a route starts the first piece is extrapolated (callers fly the show there); after its
        end the drone holds the end position at rest.

        Args:
            rows: (M,) drone rows with a route.
            t: (M,) show times, s.

        Returns:
            (p, v, a), each (M, 3).
        """
        b = self.breaks[rows]
        pieces = np.isfinite(b).sum(axis=1) - 1
        end = b[np.arange(len(rows)), pieces]
        tt = np.minimum(t, end)
        k = np.clip((tt[:, None] >= b[:, 1:]).sum(axis=1), 0, pieces - 1)
        tau = tt - b[np.arange(len(rows)), k]
        cc = self.coeffs[rows, k]                                       # (M, C, 9)
        val = cc[:, 0]
        for m in range(1, cc.shape[1]):
            val = val * tau[:, None] + cc[:, m]
        after = (t > end)[:, None]
        return val[:, 0:3], np.where(after, 0.0, val[:, 3:6]), np.where(after, 0.0, val[:, 6:9])
