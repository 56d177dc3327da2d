"""Fault detection from the drone's own data: IMU variance and disagreement, GPS fix age and rejections."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.detection import (DISAGREE_MPS2, DISAGREE_SAMPLES, STUCK_SAMPLES, GpsMonitor, ImuMonitor, silent,
                               zero_variance)
from onboard.params import G
from onboard.sensors import FIX_3D, FIX_NONE, FIX_RTK

REST = np.array([0.0, 0.0, G])


def _pair(rng, n=3, noise=0.05):
    base = REST + rng.normal(0, noise, (n, 3))
    return np.stack([base + rng.normal(0, noise, (n, 3)), base + rng.normal(0, noise, (n, 3))])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.floats(1e-6, 1.0))
def test_zero_variance_only_for_identical_readings(seed, noise):
    rng = np.random.default_rng(seed)
    live = REST + rng.normal(0, noise, (STUCK_SAMPLES, 2, 3))
    assert not zero_variance(live).any()
    frozen = np.repeat(live[:1], STUCK_SAMPLES, axis=0)
    assert zero_variance(frozen).all()
    one_axis = frozen.copy()
    one_axis[-1, 0, 2] += noise                          # one axis of one drone moved: that drone is alive
    assert zero_variance(one_axis).tolist() == [False, True]


def test_a_silent_primary_fails_after_five_readings_and_the_secondary_takes_over():
    rng = np.random.default_rng(1)
    mon = ImuMonitor(3)
    for _ in range(10):
        mon.update(_pair(rng), np.tile(REST, (3, 1)))
    assert not mon.failed.any() and (mon.active == 0).all()
    for i in range(STUCK_SAMPLES):
        r = _pair(rng)
        r[0, 1] = 0.0                                     # drone 1's primary reads nothing
        used = mon.update(r, np.tile(REST, (3, 1)))
        assert mon.failed[0, 1] == (i == STUCK_SAMPLES - 1)
    assert mon.active.tolist() == [0, 1, 0] and np.array_equal(used[1], r[1, 1])
    assert "zero variance" in mon.why[0][1]
    for _ in range(20):                                   # latched: a failed IMU is not trusted again
        mon.update(_pair(rng), np.tile(REST, (3, 1)))
    assert mon.failed[0, 1] and mon.active[1] == 1 and not mon.both_failed.any()


def test_both_silent_is_no_imu_left():
    rng = np.random.default_rng(2)
    mon = ImuMonitor(2)
    for _ in range(6):
        mon.update(_pair(rng, 2), np.tile(REST, (2, 1)))
    for _ in range(STUCK_SAMPLES):
        r = _pair(rng, 2)
        r[:, 0] = 0.0
        mon.update(r, np.tile(REST, (2, 1)))
    assert mon.both_failed.tolist() == [True, False]


def test_disagreement_fails_the_imu_further_from_the_thrust():
    rng = np.random.default_rng(3)
    mon = ImuMonitor(2)
    for i in range(DISAGREE_SAMPLES + 5):
        r = _pair(rng, 2)
        r[0, 0, 0] += 2 * DISAGREE_MPS2                   # drone 1's primary reads wrong
        r[1, 1, 1] -= 2 * DISAGREE_MPS2                   # drone 2's secondary reads wrong
        mon.update(r, np.tile(REST, (2, 1)))
        if i == DISAGREE_SAMPLES - 2:
            assert not mon.failed.any()                   # one reading short of the count
    assert mon.failed.tolist() == [[True, False], [False, True]]
    assert mon.active.tolist() == [1, 0] and "disagrees" in mon.why[0][0]


def test_a_brief_disagreement_is_forgiven():
    rng = np.random.default_rng(4)
    mon = ImuMonitor(1)
    for _ in range(3):
        for i in range(DISAGREE_SAMPLES - 1):
            r = _pair(rng, 1)
            r[0, 0, 0] += 2 * DISAGREE_MPS2
            mon.update(r, np.tile(REST, (1, 1)))
        mon.update(_pair(rng, 1), np.tile(REST, (1, 1)))
    assert not mon.failed.any()


def test_gps_monitor_from_fix_age_type_and_rejections():
    g = GpsMonitor(3, 0.0)
    yes, no = np.ones(3, dtype=bool), np.zeros(3, dtype=bool)
    rtk = np.full(3, FIX_RTK)
    assert not g.rtk_ok(0.0, 0.5, 5).any() and not g.backup_ok(0.0, 1.5).any()
    g.rtk_fix(1.0, yes, np.array([FIX_RTK, FIX_3D, FIX_RTK]), np.full(3, 0.01), np.full(3, 0.02), yes)
    g.backup_fix(1.0, yes, np.full(3, FIX_3D))
    assert g.rtk_ok(1.5, 0.5, 5).tolist() == [True, False, True]         # a 3-D fix is not RTK
    assert g.rtk_ok(1.51, 0.5, 5).tolist() == [False, False, False]      # too old
    assert g.backup_ok(2.5, 1.5).all() and not g.backup_ok(2.51, 1.5).any()
    for k in range(5):
        g.rtk_fix(2.0 + 0.1 * k, yes, rtk, np.full(3, 0.01), np.full(3, 0.02), np.array([True, False, False]))
        assert g.rtk_ok(2.0 + 0.1 * k, 0.5, 5).tolist() == [True, k < 4, k < 4]
    assert g.rejected.tolist() == [0, 5, 5]
    g.rtk_fix(2.5, yes, rtk, np.full(3, 0.01), np.full(3, 0.02), np.array([False, True, False]))
    assert g.rejected.tolist() == [1, 0, 6]               # an accepted fix clears the count
    g.rtk_fix(2.6, no, rtk, np.full(3, 9.0), np.full(3, 9.0), yes)     # nothing arrived: nothing changes
    assert g.rejected.tolist() == [1, 0, 6] and (g.eph == 0.01).all()
    # The backup receiver: only a solution that arrived, and at least a 3-D fix, refreshes it.
    g.backup_fix(3.0, np.array([False, True, True]), np.array([FIX_3D, FIX_3D, FIX_NONE]))
    assert g.backup_at.tolist() == [1.0, 3.0, 1.0]


def test_watchdog_boundary():
    beats = np.array([0.0, 0.0])
    assert silent(beats, 0.5, 0.5).tolist() == [False, False]
    assert silent(beats, 0.5001, 0.5).tolist() == [True, True]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.lists(st.sampled_from(["ok", "repeat_a", "repeat_b", "apart", "zero_a"]),
                                             min_size=5, max_size=60))
def test_one_drone_monitor_decides_as_a_fleets_row(seed, script):
    """The live process's float path of ImuMonitor against row 0 of a two-drone monitor, reading for reading."""
    rng = np.random.default_rng(seed)
    one, fleet = ImuMonitor(1), ImuMonitor(2)
    last = rng.normal(0, 0.05, (2, 1, 3)) + [0.0, 0.0, G]
    for what in script:
        r = rng.normal(0, 0.05, (2, 1, 3)) + [0.0, 0.0, G]
        if what == "repeat_a":
            r[0] = last[0]
        elif what == "repeat_b":
            r[1] = last[1]
        elif what == "apart":
            r[1] += [0.0, 0.0, 2 * DISAGREE_MPS2]
        elif what == "zero_a":
            r[0] = 0.0
        last = r
        predicted = np.array([[0.0, 0.0, G]])
        other = r * 0.5 + 1.0                                   # the second drone: something else entirely
        got = one.update(r.copy(), predicted)
        want = fleet.update(np.concatenate([r, other], axis=1), np.vstack([predicted, predicted]))
        assert np.array_equal(got, want[:1])
        assert np.array_equal(one.failed[:, 0], fleet.failed[:, 0]) and one.active[0] == fleet.active[0]
        assert list(one.why[:, 0]) == list(fleet.why[:, 0]) and one.disagree[0] == fleet.disagree[0]


def _changing(n: int, i: int) -> np.ndarray:
    """Both IMUs of n drones reading the same, different every step, exactly representable values."""
    r = np.zeros((2, n, 3))
    r[:, :, 2] = 9.75 + 0.25 * i
    return r


def test_disagreement_counts_exactly_and_the_limit_itself_is_agreement():
    """DISAGREE_SAMPLES readings more than DISAGREE_MPS2 apart decide, not one more; exactly the limit apart
    (on any axis) is agreement, a little more is not. The fleet's arrays (two drones) and the one-drone float
    path alike."""
    for n in (1, 2):
        for axis in (0, 1, 2):
            mon = ImuMonitor(n)
            for i in range(DISAGREE_SAMPLES):
                r = _changing(n, i)
                r[0, :, axis] += 2 * DISAGREE_MPS2
                mon.update(r, np.tile(REST, (n, 1)))
                assert mon.failed[0].all() == (i == DISAGREE_SAMPLES - 1), (n, axis, i)
            assert not mon.failed[1].any() and (mon.active == 1).all()
            edge, near = ImuMonitor(n), ImuMonitor(n)
            for i in range(3 * DISAGREE_SAMPLES):
                r = _changing(n, i)
                r[0, :, axis] += DISAGREE_MPS2                # exactly the limit apart (1.5 is exact)
                edge.update(r, np.tile(REST, (n, 1)))
                r = _changing(n, i)
                r[0, :, axis] += DISAGREE_MPS2 + 0.25         # just beyond it
                near.update(r, np.tile(REST, (n, 1)))
            assert not edge.failed.any(), (n, axis)
            assert near.failed[0].all() and not near.failed[1].any(), (n, axis)


def test_each_imu_stuck_fails_after_exactly_its_readings_and_the_other_takes_or_keeps_the_lead():
    for n in (1, 2):
        for which in (0, 1):
            mon = ImuMonitor(n)
            for i in range(3):
                mon.update(_changing(n, i), np.tile(REST, (n, 1)))
            frozen = _changing(n, 3)[which].copy()
            for k in range(STUCK_SAMPLES):
                r = _changing(n, 4 + k)
                r[which] = frozen                              # the same reading, to the last bit
                mon.update(r, np.tile(REST, (n, 1)))
                assert mon.failed[which].all() == (k == STUCK_SAMPLES - 1), (n, which, k)   # 5 identical readings
                if mon.failed[which].all():
                    break
            assert not mon.failed[1 - which].any()
            assert (mon.active == (1 if which == 0 else 0)).all(), (n, which)
            assert "zero variance" in mon.why[which][0]
