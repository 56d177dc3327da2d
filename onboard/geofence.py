"""Geofence evaluated at 10 Hz; a breach is confirmed after 5 consecutive samples outside (paper 7.3.1)."""

from __future__ import annotations

import numpy as np

CONFIRM_SAMPLES = 5
RATE_HZ = 10.0


def outside(p: np.ndarray, box: tuple[float, float, float]) -> np.ndarray:
    """(N,) bool: positions (N, 3) outside a box centred on the origin in x, y, z from the ground."""
    half = np.asarray(box[:2]) / 2
    return (np.abs(p[:, 0]) > half[0]) | (np.abs(p[:, 1]) > half[1]) | (p[:, 2] > box[2])


def update_counts(counts: np.ndarray, is_outside: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Advance the consecutive-outside counters by one sample.

    Args:
        counts: (N,) int, consecutive samples outside so far.
        is_outside: (N,) bool, this sample.

    Returns:
        (new counts, confirmed (N,) bool: reached CONFIRM_SAMPLES on this sample).
    """
    new = np.where(is_outside, counts + 1, 0)
    return new, new == CONFIRM_SAMPLES
