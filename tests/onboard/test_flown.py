"""Flown separation: the closest airborne pair, measured on true positions."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.flown import FlownSeparation, closest_airborne_pair


@given(st.integers(0, 10_000), st.integers(2, 30))
@settings(max_examples=50, deadline=None)
def test_closest_pair_matches_brute_force(seed, n):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-20, 20, (n, 3))
    up = rng.random(n) > 0.3
    got = closest_airborne_pair(p, up)
    rows = np.nonzero(up)[0]
    if len(rows) < 2:
        assert got is None
        return
    d = np.linalg.norm(p[rows, None] - p[None, rows], axis=-1) + np.eye(len(rows)) * 1e9
    a, b = np.unravel_index(np.argmin(d), d.shape)
    assert math.isclose(got[0], d[a, b], rel_tol=1e-12)
    assert got[1] < got[2] and up[got[1]] and up[got[2]]


def test_the_run_keeps_the_closest_with_its_pair_and_time():
    fs = FlownSeparation()
    assert fs.report() == {"min_separation_flown_m": None, "min_separation_pair": None, "min_separation_t": None}
    ids = np.array([3, 7, 9])
    fs.update(np.array([[0.0, 0, 5], [2.0, 0, 5], [10.0, 0, 5]]), ids, 10.0)
    fs.update(np.array([[0.0, 0, 5], [4.0, 0, 5], [1.0, 0, 5]]), ids, 11.0)
    fs.update(np.array([[0.0, 0, 0.2], [0.1, 0, 0.2], [9.0, 0, 5]]), ids, 12.0)   # on the ground: not counted
    assert fs.report() == {"min_separation_flown_m": 1.0, "min_separation_pair": [3, 9], "min_separation_t": 11.0}
