"""Where every drone should be: the compiled show evaluated for the whole fleet at once, and its phases.

The ground station compares each drone's reported position with its plan at the drone's own show
time (off-plan alarms), draws the selected drone's planned path and names the show's phase on the
clock. One `FleetPlan` stacks every drone's piecewise polynomial into padded arrays so that one
call evaluates all of them at per-drone times (a Python loop over 1000 `PPoly` objects costs
about 20 ms; this costs well under one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from choreography.showfile import Show

LIGHT_RATE_HZ = 10.0
"""Rate the lights are sampled at for drawing."""


@dataclass(frozen=True)
class Phase:
    """What the show is doing at one show time."""

    name: str
    """`before take-off`, `take-off`, `hold`, a formation's name, `to <formation>`, `landing`, `landed`."""
    ends_s: float | None
    """Show time the phase ends, s (None after the show)."""


class FleetPlan:
    """Every drone's compiled trajectory, evaluated in one vectorised call.

    Args:
        show: the compiled show.
    """

    def __init__(self, show: Show):
        self.show = show
        n = show.n_drones
        k_max = max(len(tr.breaks) - 1 for tr in show.trajectories)
        order = show.trajectories[0].coeffs.shape[0]
        self._breaks = np.full((n, k_max + 1), np.inf)
        self._coeffs = np.zeros((n, k_max, order, 3))
        self._first = np.empty(n)
        self._last = np.empty(n)
        for i, tr in enumerate(show.trajectories):
            k = len(tr.breaks) - 1
            self._breaks[i, :k + 1] = tr.breaks
            self._coeffs[i, :k] = np.moveaxis(tr.coeffs, 0, 1)          # (K, order, 3)
            self._first[i], self._last[i] = tr.breaks[0], tr.breaks[-1]
        self._rows = np.arange(n)
        self._pieces = np.array([len(tr.breaks) - 1 for tr in show.trajectories])
        self._lo = np.full(n, np.inf)
        self._hi = np.full(n, -np.inf)
        self._cur = np.zeros((n, order, 3))
        """Per drone, the piece the last evaluation found: its start and end break, its coefficients (a cache:
        the next evaluation usually falls in it; none found yet: an empty interval)."""
        # Lights sampled at LIGHT_RATE_HZ for the 3-D view (a linear fade looks the same at 10 Hz).
        t = np.arange(0.0, show.duration_s + 1.0 / LIGHT_RATE_HZ, 1.0 / LIGHT_RATE_HZ)
        self._lights = np.stack([lt.evaluate(t) for lt in show.lights], axis=0).clip(0, 255).astype(np.uint8)
        self._dark: dict[tuple[int, int, int], np.ndarray] = {}
        """Dark colour -> `_lights` with it in place of the lights off (`lights(..., dark=)`)."""

    def positions(self, t_show: np.ndarray, drones: np.ndarray | None = None) -> np.ndarray:
        """Planned positions of some drones, each at its own show time (held constant outside the show).

        Args:
            t_show: (M,) float64 show times, s.
            drones: (M,) int drone numbers from 1 (default: every drone, M = N).

        Returns:
            (M, 3) float64, m, show frame.
        """
        every = drones is None or (len(drones) == len(self._rows) and drones[0] == 1 and drones[-1] == len(self._rows)
                                   and (np.diff(drones) == 1).all())
        rows = self._rows if every else np.asarray(drones, dtype=int) - 1
        first, last = (self._first, self._last) if every else (self._first[rows], self._last[rows])
        t = np.minimum(np.maximum(np.asarray(t_show, dtype=float), first), last)
        # The piece holding t: the last break at or before it (the final break closes the last piece).
        # Show time moves on slowly between updates: the piece found last time usually still holds it,
        # and its start, end and coefficients are kept per drone (no gather for the whole fleet).
        lo, hi = (self._lo, self._hi) if every else (self._lo[rows], self._hi[rows])
        moved = ~((lo <= t) & (t < hi))
        if moved.any():
            b = self._breaks
            r = rows[moved]
            k = np.clip((b[r] <= t[moved, None]).sum(axis=1) - 1, 0, self._pieces[r] - 1)
            self._lo[r], self._hi[r], self._cur[r] = b[r, k], b[r, k + 1], self._coeffs[r, k]
            lo, hi = (self._lo, self._hi) if every else (self._lo[rows], self._hi[rows])
        c = self._cur if every else self._cur[rows]                       # (M, order, 3), highest power first
        # sum_j c_j dt^(order-1-j): the powers at once (a Vandermonde row per drone), one product.
        order = c.shape[1]
        v = np.empty((len(t), order))
        v[:, order - 1] = 1.0
        np.multiply.accumulate(np.broadcast_to((t - lo)[:, None], (len(t), order - 1)), axis=1,
                               out=v[:, order - 2::-1])
        return np.matmul(v[:, None, :], c)[:, 0]

    def lights(self, t_show: np.ndarray, drones: np.ndarray, dark: tuple[int, int, int] | None = None) -> np.ndarray:
        """Show colours of some drones, each at its own show time (off before and after the show).

        Args:
            t_show: (M,) float64 show times, s.
            drones: (M,) int drone numbers from 1.
            dark: the colour drawn for lights off (or nearly: channels summing under 40), before and after
                the show too (default black); substituted once into a copy of the sampled lights.

        Returns:
            (M, 3) uint8 (a new array).
        """
        table = self._lights if dark is None else self._dark_table(dark)
        k = np.rint(np.asarray(t_show, dtype=float) * LIGHT_RATE_HZ).astype(int)     # ufuncs: no wrapper cost
        inside = (k >= 0) & (k < table.shape[1])
        out = table[np.asarray(drones, dtype=int) - 1, np.minimum(np.maximum(k, 0), table.shape[1] - 1)]
        if not inside.all():
            out[~inside] = 0 if dark is None else dark
        return out

    def _dark_table(self, dark: tuple[int, int, int]) -> np.ndarray:
        got = self._dark.get(dark)
        if got is None:
            got = self._lights.copy()
            got[got.astype(int).sum(axis=-1) < 40] = dark
            self._dark[dark] = got
        return got

    def path(self, drone: int, step_s: float = 0.5) -> np.ndarray:
        """One drone's whole planned path, sampled.

        Args:
            drone: drone number from 1.
            step_s: sample spacing, s.

        Returns:
            (T, 3) float64, m, show frame.
        """
        tr = self.show.trajectories[drone - 1]
        return tr.evaluate(np.arange(tr.breaks[0], tr.breaks[-1] + step_s / 2, step_s))


def show_phase(show: Show, t_show: float, in_hold: bool = False) -> Phase:
    """Name the phase of the show at one show time.

    Args:
        show: the compiled show.
        t_show: show time, s (negative before take-off).
        in_hold: whether the fleet is in the hover between the take-off and t2 (show time stands still
            at the take-off's end then).

    Returns:
        The phase and the show time it ends.
    """
    seg = show.segments
    if t_show < 0:
        return Phase("before take-off", 0.0)
    if t_show < seg.takeoff_end_s:
        return Phase("take-off", seg.takeoff_end_s)
    if in_hold:
        return Phase("hold", seg.takeoff_end_s)
    if t_show >= seg.end_s:
        return Phase("landed", None)
    if t_show >= seg.landing_start_s:
        return Phase("landing", seg.end_s)
    for f in show.formations:
        if t_show < f.at_s:
            return Phase(f"to {f.name}", f.at_s)
        if t_show < f.at_s + f.hold_s:
            return Phase(f.name, f.at_s + f.hold_s)
    return Phase("return to the pads", seg.landing_start_s)
