"""The fleet's plan evaluated at once: the same positions as each drone's own trajectory, whatever the
order of the times asked (the piece found last time is only a guess)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.plan import FleetPlan


@pytest.fixture(scope="module")
def plan(singapore16):
    return FleetPlan(singapore16)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-20.0, 400.0), st.integers(1, 16)), min_size=1, max_size=12))
def test_positions_match_each_trajectory_in_any_order(plan, asks):
    show = plan.show
    for t, first in asks:                     # times jump back and forth; subsets of the fleet too
        drones = np.arange(first, show.n_drones + 1)
        times = np.full(len(drones), t) + np.linspace(0.0, 3.0, len(drones))
        got = plan.positions(times, drones)
        for k, n in enumerate(drones):
            tr = show.trajectories[n - 1]
            want = tr.evaluate(np.clip(times[k:k + 1], tr.breaks[0], tr.breaks[-1]))[0]
            assert np.allclose(got[k], want, atol=1e-9), (n, times[k])


def test_the_whole_fleet_at_the_end_and_before_the_start(plan):
    show = plan.show
    for t in (show.duration_s + 50.0, -5.0, show.duration_s + 50.0):
        got = plan.positions(np.full(show.n_drones, t))
        want = [tr.evaluate(np.array([np.clip(t, tr.breaks[0], tr.breaks[-1])]))[0] for tr in show.trajectories]
        assert np.allclose(got, want, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-20.0, 400.0), st.integers(1, 16)), min_size=1, max_size=16),
       st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255)))
def test_lights_with_a_dark_colour_put_it_where_the_lights_are_off(plan, asks, dark):
    t = np.array([a[0] for a in asks])
    drones = np.array([a[1] for a in asks])
    plain = plan.lights(t, drones)
    want = plain.copy()
    want[plain.astype(int).sum(axis=1) < 40] = dark                 # off (or nearly), before and after the show too
    got = plan.lights(t, drones, dark=dark)
    assert got.dtype == np.uint8 and (got == want).all()
    got[:] = 7                                                       # a new array: the plan's table is untouched
    assert (plan.lights(t, drones, dark=dark) == want).all()
