"""The sensor models: RTK latency, fix types, outliers and dropouts; the IMU's hardware states."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from onboard.params import G, SensorParams
from onboard.sensors import FIX_3D, FIX_NONE, FIX_RTK, IMU_BIASED, IMU_SILENT, IMU_STUCK, SensorSuite

DT = 0.02


def _suite(n=4, **kw):
    p = dataclasses.replace(SensorParams(rtk_fix_after_s=(0.0, 0.0), rtk_dropout=0.0, rtk_multipath_rate_hz=0.0),
                            **kw)
    return SensorSuite(n, p, np.random.default_rng(3), DT)


def _run(s, steps, speed=5.0):
    fixes = []
    for k in range(steps):
        t = k * DT
        p = np.column_stack([np.full(s.n, speed * t), np.zeros(s.n), np.zeros(s.n)])
        s.advance(t, p, np.tile([speed, 0.0, 0.0], (s.n, 1)))
        f = s.rtk()
        if f.has.any():
            fixes.append((t, f))
    return fixes


def test_rtk_fixes_at_10_hz_describe_the_vehicle_a_latency_ago():
    s = _suite(rtk_latency_jitter_s=0.0, rtk_pos_noise=1e-9, rtk_pos_noise_z=1e-9)
    fixes = _run(s, 200)
    assert len(fixes) == 40 and all(f.fix_type.tolist() == [FIX_RTK] * 4 for _, f in fixes)
    for t, f in fixes[5:]:
        assert f.p[:, 0] == pytest.approx(5.0 * (t - 0.1), abs=1e-6)       # 0.1 s old: 0.5 m behind at 5 m/s
    assert (fixes[-1][1].eph < 0.05).all() and (fixes[-1][1].epv < 0.05).all()


def test_latency_jitter_spreads_the_age_of_fixes():
    s = _suite(rtk_pos_noise=1e-9, rtk_pos_noise_z=1e-9)
    lags = np.concatenate([(5.0 * t - f.p[:, 0]) / 5.0 for t, f in _run(s, 500)[5:]])
    assert lags.min() == pytest.approx(0.06, abs=1e-6) and lags.max() == pytest.approx(0.14, abs=1e-6)


def test_without_corrections_a_3d_fix_metres_off_and_the_receiver_says_so():
    s = _suite()
    s.corrections[1] = False
    _, f = _run(s, 60, speed=0.0)[-1]
    assert f.fix_type.tolist() == [FIX_RTK, FIX_3D, FIX_RTK, FIX_RTK]
    assert f.eph[1] > 1.0 and f.eph[0] < 0.05
    s.rtk_powered[2] = False
    _, f = _run(s, 60, speed=0.0)[-1]
    assert not f.has[2] and f.fix_type[2] == FIX_NONE


def test_before_the_first_fixed_solution_only_3d():
    s = SensorSuite(2, SensorParams(rtk_fix_after_s=(2.0, 2.0), rtk_dropout=0.0), np.random.default_rng(1), DT)
    fixes = _run(s, 150, speed=0.0)
    assert all(f.fix_type.tolist() == [FIX_3D, FIX_3D] for t, f in fixes if t < 1.99)
    assert all(f.fix_type.tolist() == [FIX_RTK, FIX_RTK] for t, f in fixes if t > 2.01)


def test_multipath_jumps_are_outliers_the_receiver_does_not_flag():
    s = _suite(n=200, rtk_multipath_rate_hz=0.2, rtk_multipath_m=2.0)
    fixes = _run(s, 1000, speed=0.0)
    err = np.concatenate([np.linalg.norm(f.p, axis=1) for _, f in fixes])
    eph = np.concatenate([f.eph for _, f in fixes])
    assert (err > 1.0).mean() > 0.01 and (eph < 0.05).all()


def test_dropouts():
    s = _suite(n=500, rtk_dropout=0.2)
    has = np.concatenate([f.has for _, f in _run(s, 100, speed=0.0)])
    assert 0.15 < 1 - has.mean() < 0.25


def test_imu_states_silent_stuck_biased():
    s = _suite(n=4)
    f = np.tile([0.0, 0.0, G], (4, 1))
    first = s.imu(f)
    s.imu_state[0, 1], s.imu_state[0, 2], s.imu_state[0, 3] = IMU_SILENT, IMU_STUCK, IMU_BIASED
    s.imu_step_bias[0, 3] = [3.0, 0.0, 0.0]
    a, b = s.imu(f), s.imu(f)
    assert (a[0, 1] == 0).all() and np.array_equal(a[0, 2], first[0, 2]) and np.array_equal(b[0, 2], first[0, 2])
    assert a[0, 3, 0] == pytest.approx(3.0, abs=0.5) and not np.array_equal(a[0, 3], b[0, 3])
    assert not np.array_equal(a[1], b[1])                       # the secondaries are all alive
    assert np.abs(a[1] - f).max() < 0.5


def test_the_backup_offset_learnt_against_rtk_removes_its_bias():
    # The autopilot compares each backup fix with its RTK-held estimate (here the truth): after 20 s the
    # offset estimate is within decimetres of the receiver's bias, so the corrected fixes are too, where the
    # raw ones are off by the bias (metres, up to backup_error_bound_m).
    from onboard.sensors import (BACKUP_CAL_MIN_FIXES, BACKUP_WHITE_M, backup_error_bound_m, calibrate_backup,
                                 calibrated_backup_var)

    n = 200
    s = SensorSuite(n, SensorParams(), np.random.default_rng(5), DT)
    offset, count = np.zeros((n, 3)), np.zeros(n, dtype=int)
    p = np.tile([3.0, -4.0, 20.0], (n, 1))
    for k in range(int(20.0 / DT)):
        s.advance(k * DT, p, np.zeros((n, 3)))
        f = s.backup()
        if f.has.any():
            offset, count = calibrate_backup(offset, count, f.p, p, f.has)
    assert (count == 100).all()
    err = np.linalg.norm((offset - s.backup_bias)[:, :2], axis=1)
    raw = np.linalg.norm(s.backup_bias[:, :2], axis=1)
    assert np.percentile(err, 95) < 0.25 < 1.0 < np.percentile(raw, 50)
    assert raw.max() < 1.5 * backup_error_bound_m(SensorParams())
    var = calibrated_backup_var(SensorParams(), count, np.zeros(n))
    assert (var > BACKUP_WHITE_M ** 2).all() and (var < 0.2).all()
    # Worth nothing before enough fixes, or long after the last comparison: the raw receiver's figure.
    raw_var = SensorParams().backup_pos_noise ** 2
    assert calibrated_backup_var(SensorParams(), np.array([BACKUP_CAL_MIN_FIXES - 1]), np.zeros(1))[0] == raw_var
    assert calibrated_backup_var(SensorParams(), np.array([100]), np.array([3600.0]))[0] == raw_var
    # Drones without a fix, or masked out, keep their estimate.
    o2, c2 = calibrate_backup(offset, count, np.zeros((n, 3)), p, np.zeros(n, dtype=bool))
    assert np.array_equal(o2, offset) and np.array_equal(c2, count)
