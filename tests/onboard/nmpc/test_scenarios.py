"""The paper's scenarios as references: waypoints at shared knots, smooth quintic legs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.nmpc.scenarios import PAPER_WAYPOINTS, intersecting_scenario, paper_scenario, waypoint_scenario


def test_the_paper_table():
    assert PAPER_WAYPOINTS.shape == (2, 8, 3)
    assert PAPER_WAYPOINTS[0, 0].tolist() == [0, 0, 0] and PAPER_WAYPOINTS[1, 0].tolist() == [0.5, 0.5, 0]
    assert PAPER_WAYPOINTS[0, 4].tolist() == [3, 1, 3] and PAPER_WAYPOINTS[1, 4].tolist() == [3, 2, 3]
    assert PAPER_WAYPOINTS[0, -1].tolist() == [0, 0, 0] and PAPER_WAYPOINTS[1, -1].tolist() == [0, 0.5, 0]


def test_references_pass_the_waypoints_at_rest_at_the_knots():
    sc = paper_scenario()
    y = sc.reference(sc.knots_s)
    assert np.allclose(y[:, :, 0:3], sc.waypoints, atol=1e-12)
    assert np.allclose(y[:, :, 3:6], 0.0, atol=1e-12)
    assert sc.priority == (0, 1)                       # UAV 2 has the right of way
    # The finish points are inside d_s: the references themselves conflict at the end.
    end = sc.reference(np.array([sc.duration_s]))[:, 0, 0:3]
    assert np.linalg.norm(end[0] - end[1]) == pytest.approx(0.5)
    # Before the first leg and after the last the reference holds.
    assert np.allclose(sc.reference(np.array([0.0, 0.5]))[:, :, 0:3], sc.waypoints[:, [0, 0]])


def test_the_intersecting_paths_meet_half_way_at_the_same_instant():
    sc = intersecting_scenario()
    mid = sc.reference(np.array([(sc.knots_s[0] + sc.knots_s[1]) / 2]))[:, 0, 0:3]
    assert np.allclose(mid, [[2, 2, 3], [2, 2, 3]])


@settings(max_examples=40, deadline=None)
@given(t=st.floats(0.0, 40.0))
def test_velocity_is_the_derivative_of_position(t):
    sc = paper_scenario()
    h = 1e-5
    y0, y1, y2 = sc.reference(np.array([t - h, t, t + h])).transpose(1, 0, 2)
    assert np.allclose((y2[:, 0:3] - y0[:, 0:3]) / (2 * h), y1[:, 3:6], atol=1e-4)
    assert np.abs(y1[:, 3:6]).max() <= 1.875 * 0.5 * 1.0001        # a quintic peaks at 1.875 x its mean


def test_legs_are_timed_by_the_longest_path():
    sc = waypoint_scenario(np.array([[[0, 0, 0], [4, 0, 0]], [[0, 1, 0], [1, 1, 0]]]), "t", mean_speed_mps=2.0,
                           hold_start_s=0.0)
    assert sc.knots_s.tolist() == [0.0, 2.0]
    with pytest.raises(ValueError, match="waypoints must have shape"):
        waypoint_scenario(np.zeros((2, 1, 3)), "bad")
    with pytest.raises(ValueError, match="mean_speed_mps"):
        waypoint_scenario(np.zeros((2, 2, 3)), "bad", mean_speed_mps=0.0)
