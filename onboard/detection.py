"""Fault detection from the drone's own data (paper 7.2.1 (5), 7.2.2, 7.2.3): no fault flag is read here.

- IMU failure: a reading whose variance over the last `STUCK_SAMPLES` (the
  paper's current and four previous readings) is exactly zero on every axis
  is no reading (a silent or unpowered IMU reads constant zeros; a stuck one
  repeats itself; a live MEMS sensor never repeats to the last bit). Zero
  variance over five readings is four repeats in a row (`count_repeats`),
  which is what is kept: one comparison a reading, not a window. Two
  IMUs that disagree by more than `DISAGREE_MPS2` for `DISAGREE_SAMPLES`
  readings have one failed: the one further from what the commanded thrust
  predicts is declared failed (the only reference a drone has, 7.2.3). A
  failed primary hands the attitude loop and the filter to the secondary.
- RTK: lost when its last RTK-fixed solution is older than
  `rtk_max_age_s` (the receiver stopped, or fell back to a 3-D fix), or
  when `rtk_reject_limit` fixes in a row were rejected by the filter's
  innovation gate (a fix that is there but wrong).
- Every GPS lost: the backup receiver's last 3-D fix is older than
  `backup_max_age_s` as well.
- Watchdogs: a heartbeat not seen within its timeout.
"""

from __future__ import annotations

import math

import numpy as np

from .sensors import FIX_3D, FIX_RTK

STUCK_SAMPLES = 5
"""Readings whose variance is checked (paper 7.2.1 (5): the current and the four previous)."""
DISAGREE_MPS2 = 1.5
"""Disagreement between the two accelerometers that counts, m/s^2 (their noise and bias differ by ~0.2)."""
DISAGREE_SAMPLES = 10
"""Consecutive disagreeing readings (0.2 s at 50 Hz) before one IMU is declared failed."""


def zero_variance(window: np.ndarray) -> np.ndarray:
    """Whether each drone's readings are identical over the window on every axis (the definition that
    `count_repeats` keeps incrementally).

    Args:
        window: (S, N, 3) the last S readings.

    Returns:
        (N,) bool.
    """
    return np.all(window == window[:1], axis=(0, 2))


def count_repeats(count: np.ndarray, last: np.ndarray, reading: np.ndarray) -> np.ndarray:
    """Readings in a row identical to the one before, to the last bit on every axis.

    The last `STUCK_SAMPLES` readings have zero variance exactly when this count is at least
    `STUCK_SAMPLES - 1`.

    Args:
        count: (..., N) int, the count so far.
        last: (..., N, 3) the previous reading (NaN where there is none: no repeat).
        reading: (..., N, 3) the reading now.

    Returns:
        (..., N) int: count + 1 where the reading repeats the last one, else 0.
    """
    same = reading == last
    if not np.count_nonzero(same):                # a live sensor: no value repeats, every count starts again
        return np.zeros(np.shape(count), dtype=np.result_type(count, 1))
    return np.where(np.all(same, axis=-1), count + 1, 0)


class ImuMonitor:
    """Health of both IMUs of every drone and which one is in use.

    Args:
        n: drones.
    """

    def __init__(self, n: int):
        self.last = np.full((2, n, 3), np.nan)
        """(2, N, 3) the previous readings (NaN: none yet)."""
        self.repeats = np.zeros((2, n), dtype=int)
        """(2, N) readings in a row that repeated the one before (`count_repeats`)."""
        self.failed = np.zeros((2, n), dtype=bool)
        """(2, N) IMU 1 / IMU 2 declared failed (latched: an IMU that failed is not trusted again)."""
        self.why = np.full((2, n), "", dtype=object)
        self.disagree = np.zeros(n, dtype=int)
        self.active = np.zeros(n, dtype=int)
        """(N,) 0 for IMU 1, 1 for IMU 2."""
        self._rows = np.arange(n)
        self._one = [None, None, 0, 0, 0] if n == 1 else None
        """One drone: the last readings (lists), both repeat counts and the disagreement count, on floats."""

    def update(self, readings: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        """Take one pair of readings; returns the (N, 3) reading the drone uses.

        Args:
            readings: (2, N, 3) both IMUs, m/s^2 (kept as the next step's `last`: not to be changed after).
            predicted: (N, 3) specific force the commanded thrust predicts, body frame, m/s^2, or a function
                returning it (called only when a disagreement is to be decided).
        """
        if self._one is not None:
            return self._update_one(readings, predicted)
        self.repeats = count_repeats(self.repeats, self.last, readings)
        self.last = readings
        changed = False
        stuck = (self.repeats >= STUCK_SAMPLES - 1) & ~self.failed if np.count_nonzero(self.repeats) else None
        if stuck is not None and np.count_nonzero(stuck):
            self.failed |= stuck
            self.why[stuck] = f"no reading: zero variance over {STUCK_SAMPLES} samples"
            changed = True
        diff = readings[0] - readings[1]
        apart = np.einsum("ij,ij->i", diff, diff) > DISAGREE_MPS2 ** 2
        if not np.count_nonzero(apart):          # the common case: the two agree, every count starts again
            self.disagree = np.zeros(len(apart), dtype=self.disagree.dtype)
            decide = None
        else:
            both = ~(self.failed[0] | self.failed[1])
            self.disagree = np.where(both & apart, self.disagree + 1, 0)
            decide = self.disagree >= DISAGREE_SAMPLES
        if decide is not None and np.count_nonzero(decide):
            if callable(predicted):
                predicted = predicted()
            off = np.linalg.norm(readings - predicted[None], axis=2)          # (2, N)
            worse = np.where(off[0] >= off[1], 0, 1)
            for i in (0, 1):
                hit = decide & (worse == i)
                self.failed[i] |= hit
                self.why[i][hit] = "disagrees with the other IMU and the thrust"
            self.disagree[decide] = 0
            changed = True
        if changed:
            self.active = np.where(self.failed[0] & ~self.failed[1], 1, np.where(self.failed[1], 0, self.active))
        if not np.count_nonzero(self.active):
            return readings[0]
        return readings[self.active, self._rows]

    def _update_one(self, readings: np.ndarray, predicted) -> np.ndarray:
        # `update` for one drone (a live process): the same counts and decisions on Python floats.
        (a,), (b,) = readings.tolist()
        last_a, last_b, rep_a, rep_b, dis = self._one
        rep_a = rep_a + 1 if a == last_a else 0
        rep_b = rep_b + 1 if b == last_b else 0
        failed = self.failed
        changed = False
        for i, rep in ((0, rep_a), (1, rep_b)):
            if rep >= STUCK_SAMPLES - 1 and not failed[i, 0]:
                failed[i, 0] = True
                self.why[i, 0] = f"no reading: zero variance over {STUCK_SAMPLES} samples"
                changed = True
        if failed[0, 0] or failed[1, 0]:
            dis = 0
        else:
            d2 = (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2
            dis = dis + 1 if d2 > DISAGREE_MPS2 ** 2 else 0
            if dis >= DISAGREE_SAMPLES:
                f = (predicted() if callable(predicted) else predicted)[0].tolist()
                off_a = math.dist(a, f)
                worse = 0 if off_a >= math.dist(b, f) else 1
                failed[worse, 0] = True
                self.why[worse, 0] = "disagrees with the other IMU and the thrust"
                dis = 0
                changed = True
        self._one = [a, b, rep_a, rep_b, dis]
        self.disagree[0] = dis
        if changed:
            self.active[0] = 1 if failed[0, 0] and not failed[1, 0] else (0 if failed[1, 0] else self.active[0])
        return readings[int(self.active[0])]

    @property
    def both_failed(self) -> np.ndarray:
        """(N,) bool: no IMU left."""
        return self.failed[0] & self.failed[1]


class GpsMonitor:
    """Which position source is usable, from fix types, fix ages and the filter's verdicts.

    Args:
        n: drones.
        t0: time of the start, s.
    """

    def __init__(self, n: int, t0: float):
        self.rtk_at = np.full(n, -np.inf)
        """Time of the last RTK-fixed solution received, s (the fix age's origin)."""
        self.backup_at = np.full(n, -np.inf)
        self.rejected = np.zeros(n, dtype=int)
        """RTK fixes rejected by the innovation gate in a row."""
        self.fix_type = np.zeros(n, dtype=int)
        self.eph = np.full(n, np.inf)
        self.epv = np.full(n, np.inf)

    def rtk_fix(self, t: float, has: np.ndarray, fix_type: np.ndarray, eph: np.ndarray, epv: np.ndarray,
                accepted: np.ndarray) -> None:
        """Note an RTK solution and whether the filter took it.

        Args:
            t: now, s.
            has: (N,) a solution arrived.
            fix_type: (N,) its fix type.
            eph, epv: (N,) its error estimates, m.
            accepted: (N,) it passed the filter's gate (meaningful where has and RTK fixed).
        """
        self.fix_type = np.where(has, fix_type, self.fix_type)
        self.eph = np.where(has, eph, self.eph)
        self.epv = np.where(has, epv, self.epv)
        rtk = has & (fix_type == FIX_RTK)
        self.rtk_at = np.where(rtk, t, self.rtk_at)
        self.rejected = np.where(rtk, np.where(accepted, 0, self.rejected + 1), self.rejected)

    def backup_fix(self, t: float, has: np.ndarray, fix_type: np.ndarray) -> None:
        """Note a backup-GPS solution."""
        self.backup_at = np.where(has & (fix_type >= FIX_3D), t, self.backup_at)

    def rtk_ok(self, t: float, max_age_s: float, reject_limit: int) -> np.ndarray:
        """(N,) bool: RTK is fresh, fixed, and the filter has not rejected it `reject_limit` times in a row."""
        return (t - self.rtk_at <= max_age_s) & (self.rejected < reject_limit)

    def backup_ok(self, t: float, max_age_s: float) -> np.ndarray:
        """(N,) bool: the backup receiver's last fix is fresh."""
        return t - self.backup_at <= max_age_s


def silent(last_beat: np.ndarray, now: float, timeout_s) -> np.ndarray:
    """Whether each watchdog's heartbeat was last seen more than its timeout before `now`.

    Args:
        last_beat: (N,) or (W, N) time of the last heartbeat, s.
        now: the time now, s.
        timeout_s: the watchdogs' timeout, s: a float, or (W, 1) one per row of `last_beat`.

    Returns:
        Like last_beat, bool.
    """
    return now - last_beat > timeout_s
