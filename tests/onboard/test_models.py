"""Vehicle model, battery, Kalman filter, controller gains, pre-flight checks, geofence, faults, log."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.battery import step_battery
from onboard.dynamics import dynamics, integrate, rk4_step, rotation, specific_force_body
from onboard.ekf import kf_init, kf_predict, kf_update, R_DIAG
from onboard.errors import FaultSpecError
from onboard.faults import parse_fault
from onboard.geofence import outside, update_counts
from onboard.params import G, BatteryParams, ControlParams, VehicleParams
from onboard.preflight import preflight_check
from onboard.rpt import invert, rpt_control, rpt_gains
from tests.conftest import ROOT

VP = VehicleParams()


def test_hover_is_an_equilibrium_and_tilt_accelerates_the_right_way():
    x = np.zeros((2, 8))
    x[:, 2] = 10.0
    u = np.array([[G, 0.0, 0.0], [G, 0.0, 0.0]])
    wind = np.zeros((2, 3))
    x1 = x
    for _ in range(200):
        x1 = rk4_step(0.0, x1, u, 0.005, VP, np.ones(2), wind)
    assert np.allclose(x1, x, atol=1e-12)
    tilt = invert(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), VP)   # ask for +x and +y acceleration
    x2 = x
    for _ in range(400):
        x2 = rk4_step(0.0, x2, tilt, 0.005, VP, np.ones(2), wind)
    assert x2[0, 0] > 0.5 and abs(x2[0, 1]) < 1e-9
    assert x2[1, 1] > 0.5 and abs(x2[1, 0]) < 1e-9


def test_rk4_converges_at_fourth_order():
    x0 = np.zeros((1, 8))
    x0[0, 6:8] = [0.3, -0.2]
    u = np.array([[G * 1.1, 0.1, 0.05]])
    wind = np.array([[3.0, -1.0, 0.0]])

    def run(dt):
        x = x0.copy()
        for _ in range(int(round(2.0 / dt))):
            x = rk4_step(0.0, x, u, dt, VP, np.ones(1), wind)
        return x

    e1 = np.abs(run(0.02) - run(0.0025)).max()
    e2 = np.abs(run(0.01) - run(0.0025)).max()
    assert e1 / e2 > 12                                      # halving dt cuts the error ~16x


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=8, max_size=8), st.floats(0, 2 * G), st.floats(-0.5, 0.5),
       st.floats(-0.5, 0.5), st.floats(0.8, 1.0), st.lists(st.floats(-8, 8), min_size=3, max_size=3))
def test_one_drone_scalar_path_matches_the_vectorised_model(x, thrust, phi_ref, theta_ref, alpha, wind):
    x0 = np.array([x])
    x0[0, 6:8] *= 0.1                                        # attitudes within +-0.5 rad
    u = np.array([[thrust, phi_ref, theta_ref]])
    w = np.array([wind])
    one = integrate(x0, u, 0.005, 4, VP, np.array([alpha]), w)
    ref = x0
    for _ in range(4):
        ref = rk4_step(0.0, ref, u, 0.005, VP, np.array([alpha]), w)
    assert np.allclose(one, ref, rtol=0, atol=1e-12)
    two = integrate(np.vstack([x0, x0]), np.vstack([u, u]), 0.005, 4, VP, np.array([alpha, alpha]),
                    np.vstack([w, w]))                       # the vectorised path, two rows
    assert np.allclose(two[1], ref[0], rtol=0, atol=1e-12)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(-6, 6), min_size=8, max_size=8), st.lists(st.floats(-30, 30), min_size=3, max_size=3),
       st.floats(0, 3 * G), st.floats(0.8, 1.0), st.lists(st.floats(-8, 8), min_size=3, max_size=3),
       st.floats(-0.2, 1.2), st.floats(0.001, 1.0))
def test_every_one_drone_float_path_matches_its_vectorised_rows(x, u_v, thrust, alpha, wind, soc, dt):
    """A live process (one drone) takes float paths; each must give what a fleet's row gets."""
    x1 = np.array([x])
    x1[0, 6:8] *= 0.1
    two = lambda a: np.concatenate([a, a * 0.5])               # noqa: E731 - a fleet of two, ours first
    u = np.array([[thrust, 0.1, -0.05]])
    w, al = np.array([wind]), np.array([alpha])
    assert np.allclose(rotation(x1[:, 6], x1[:, 7]), rotation(two(x1)[:, 6], two(x1)[:, 7])[:1], rtol=0, atol=1e-14)
    fleet_row = specific_force_body(two(x1), two(u), VP, two(al), two(w))[:1]
    assert np.allclose(specific_force_body(x1, u, VP, al, w), fleet_row, rtol=1e-12, atol=1e-12)
    uv = np.array([u_v])
    assert np.allclose(invert(uv, VP), invert(two(uv), VP)[:1], rtol=1e-12, atol=1e-12)
    soc1, th1 = np.array([min(max(soc, 0.0), 1.0)]), np.array([thrust])
    got, want = step_battery(soc1, th1, dt, BatteryParams()), step_battery(two(soc1), two(th1), dt, BatteryParams())
    for g, wv in zip(got, want):
        assert g.shape == (1,) and np.allclose(g, wv[:1], rtol=1e-13, atol=1e-13)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-30, 30), min_size=9, max_size=9), st.lists(st.floats(-20, 20), min_size=3, max_size=3),
       st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.lists(st.floats(-3, 3), min_size=9, max_size=9),
       st.floats(1, 60), st.floats(0, 15), st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_the_estimator_controller_and_turbulence_float_paths_match_their_vectorised_rows(x, f, phi, theta, e, h,
                                                                                         air, z):
    """kf_predict, rpt_control, dryden_step and world_to_body take float paths for one drone."""
    from onboard.dynamics import world_to_body
    from onboard.ekf import Q_DIAG
    from onboard.turbulence import dryden_step

    two = lambda a: np.concatenate([a, a * 0.5 + 0.1])         # noqa: E731 - a fleet of two, ours first
    x1, f1 = np.array([x]), np.array([f])
    ph, th = np.array([phi]), np.array([theta])
    rot = rotation(ph, th)
    m = np.diag(np.linspace(0.5, 2.0, 9)) + 0.05                 # a positive definite covariance
    p1 = (m @ m.T)[None]
    got = kf_predict(x1, p1, f1, rot, 0.02, Q_DIAG)
    want = kf_predict(two(x1), two(p1), two(f1), rotation(two(ph), two(th)), 0.02, Q_DIAG)
    for g, w in zip(got, want):
        assert g.shape == w[:1].shape and np.allclose(g, w[:1], rtol=1e-12, atol=1e-12)
    ref = np.array([e[0:3]]), np.array([e[3:6]]), np.array([e[6:9]])
    est, integ = np.array([e[3:6]]) * 0.3, np.array([e[0:3]]) * 0.2
    got = rpt_control(*ref, x1[:, 0:3] * 0.1, est, integ, 0.02, ControlParams())
    want = rpt_control(*(two(r) for r in ref), two(x1[:, 0:3] * 0.1), two(est), two(integ), 0.02, ControlParams())
    for g, w in zip(got, want):
        assert g.shape == (1, 3) and np.allclose(g, w[:1], rtol=1e-12, atol=1e-12)
    state, noise = np.array([e[0:5]]) * 0.2, np.array([z])
    got = dryden_step(state, np.array([h]), np.array([air]), 4.0, 0.1, noise)
    want = dryden_step(two(state), two(np.array([h])), two(np.array([air])), 4.0, 0.1, two(noise))
    for g, w in zip(got, want):
        assert g.shape == w[:1].shape and np.allclose(g, w[:1], rtol=1e-12, atol=1e-12)
    got = world_to_body(ph, th, f1)
    assert np.allclose(got, (rot[0].T @ f1[0])[None], rtol=1e-12, atol=1e-12)
    assert np.allclose(got, world_to_body(two(ph), two(th), two(f1))[:1], rtol=1e-12, atol=1e-12)


def test_rotation_matches_the_thrust_direction_and_is_orthonormal():
    phi, theta = np.array([0.3]), np.array([-0.4])
    r = rotation(phi, theta)[0]
    assert np.allclose(r @ r.T, np.eye(3))
    assert np.allclose(r[:, 2], [math.cos(0.3) * math.sin(-0.4), -math.sin(0.3), math.cos(0.3) * math.cos(-0.4)])
    x = np.zeros((1, 8))
    x[0, 6:8] = [0.3, -0.4]
    f = specific_force_body(x, np.array([[G, 0, 0]]), VP, np.ones(1), np.zeros((1, 3)))
    assert np.allclose(f[0], [0, 0, G], atol=1e-9)           # thrust along body z, no drag at rest


def test_specific_force_is_the_models_acceleration_plus_gravity_in_the_body_frame():
    rng = np.random.default_rng(4)
    x = rng.normal(0, 1, (5, 8))
    x[:, 6:8] *= 0.3
    u = np.column_stack([rng.uniform(5, 15, 5), rng.normal(0, 0.2, (5, 2))])
    alpha, wind = rng.uniform(0.85, 1, 5), rng.normal(0, 4, (5, 3))
    acc = dynamics(0.0, x, u, VP, alpha, wind)[:, 3:6] + [0.0, 0.0, G]
    expect = np.einsum("nji,nj->ni", rotation(x[:, 6], x[:, 7]), acc)
    assert np.allclose(specific_force_body(x, u, VP, alpha, wind), expect, atol=1e-12)


def test_battery_gives_about_25_minutes_of_hover():
    p = BatteryParams()
    soc, v = np.ones(1), None
    t = 0.0
    while True:
        soc, v = step_battery(soc, np.array([G]), 1.0, p)
        t += 1.0
        if v[0] < p.critical_v:
            break
    assert 22 * 60 < t < 28 * 60
    _, v_hi = step_battery(np.ones(1), np.array([1.5 * G]), 1.0, p)
    _, v_lo = step_battery(np.ones(1), np.array([0.5 * G]), 1.0, p)
    assert v_hi[0] < v_lo[0]                                 # sag under load


def _filter_run(seed, bias, seconds=60.0):
    rng = np.random.default_rng(seed)
    ts = 0.02
    n = 1
    p_true = np.zeros((n, 3))
    v_true = np.zeros((n, 3))
    x, p = kf_init(p_true, v_true, ts)
    errs, sig = [], []
    for k in range(int(seconds / ts)):
        t = k * ts
        a_true = np.array([[math.sin(0.3 * t), math.cos(0.2 * t), 0.1 * math.sin(t)]])
        v_true = v_true + a_true * ts
        p_true = p_true + v_true * ts
        # Level vehicle: body = show frame; the accelerometer reads a + g e_z - b - noise (eq. 2).
        reading = a_true + [0, 0, G] - bias - rng.normal(0, 0.05, (n, 3))
        x, p = kf_predict(x, p, reading, np.eye(3)[None], ts)
        if k % 5 == 0:
            y = np.column_stack([p_true + rng.normal(0, 0.02, (n, 3)), v_true + rng.normal(0, 0.05, (n, 3))])
            x, p = kf_update(x, p, y, np.arange(6), R_DIAG, np.ones(n, dtype=bool))
        errs.append(np.r_[x[0, :6] - np.r_[p_true[0], v_true[0]]])
        sig.append(np.sqrt(np.diag(p[0])[:6]))
        assert np.allclose(p[0], p[0].T) and np.linalg.eigvalsh(p[0]).min() > 0
    return x, np.array(errs), np.array(sig)


def test_kalman_bias_converges_to_the_injected_bias():
    bias = np.array([[0.08, -0.05, 0.12]])
    x, _, _ = _filter_run(1, bias, seconds=120.0)
    assert np.allclose(x[0, 6:9], bias[0], atol=0.03)


@settings(max_examples=5, deadline=None)
@given(st.integers(0, 1000))
def test_kalman_error_stays_within_three_sigma(seed):
    _, errs, sig = _filter_run(seed, np.array([[0.05, 0.02, -0.04]]), seconds=30.0)
    inside = np.abs(errs[250:]) <= 3 * sig[250:]
    assert inside.mean() > 0.99


def test_rpt_gains_place_the_designed_poles():
    c = ControlParams()
    kp, kd, ki = rpt_gains(c)
    roots = np.roots([1.0, kd, kp, ki])                     # s^3 + kd s^2 + kp s + ki
    w = c.omega_n / c.epsilon
    expected = np.roots(np.polymul([1.0, c.integral_ratio * w], [1.0, 2 * c.zeta * w, w * w]))
    assert np.allclose(np.sort_complex(roots), np.sort_complex(expected))
    assert max(abs(r) for r in roots) < 1.0 / VP.attitude_tau_s[0] / 2   # well below the inner loop


def test_rpt_tracks_a_ramp_without_steady_error():
    c = ControlParams()
    p, v, integ = np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3))
    dt = 0.02
    for k in range(2000):
        t = k * dt
        ref = np.array([[t, 0.0, 0.0]])
        u, integ = rpt_control(ref, np.array([[1.0, 0, 0]]), np.zeros((1, 3)), p, v, integ, dt, c)
        u = u + np.array([[-0.3, 0, 0]])                      # a constant disturbance (wind drag)
        v = v + u * dt
        p = p + v * dt
    assert abs(p[0, 0] - 2000 * dt) < 0.01                   # on the ramp despite the disturbance


def test_inversion_saturates_tilt_and_thrust():
    u = invert(np.array([[50.0, 0.0, 0.0], [0.0, 0.0, -50.0]]), VP)
    assert abs(u[0, 2]) <= math.radians(VP.max_tilt_deg) + 1e-9
    assert u[1, 0] >= 0.0 and u[0, 0] <= VP.max_thrust_g * G + 1e-9


def test_preflight_reasons():
    rng = np.random.default_rng(0)
    good = np.array([0, 0, G]) + rng.normal(0, 0.02, (60, 3))
    mag = np.array([1.0, 0, 0]) + rng.normal(0, 0.01, (60, 3))
    assert preflight_check(good, mag, True, 0.02, 0.03) == (True, "ok")
    tilted = good + [2.0, 0, 0]
    assert preflight_check(tilted, mag, True, 0.02, 0.03)[1].startswith("horizon")
    stuck = good.copy()
    stuck[-5:] = stuck[-1]
    assert preflight_check(stuck, mag, True, 0.02, 0.03)[1].startswith("imu stuck")
    assert preflight_check(good + rng.normal(0, 1.0, (60, 3)), mag, True, 0.02, 0.03)[1].startswith("accelerometer")
    assert preflight_check(good, mag + rng.normal(0, 0.5, (60, 3)), True, 0.02, 0.03)[1].startswith("magnetometer")
    assert preflight_check(good, mag, False, 0.02, 0.03)[1] == "gps: no lock yet"
    assert preflight_check(good, mag, True, 1.5, 2.0)[1].startswith("gps: EPH")


def test_geofence_confirms_after_five_samples():
    counts = np.zeros(2, dtype=int)
    p_out = np.array([[60.0, 0, 10], [0, 0, 10]])
    fired = []
    for _ in range(6):
        counts, conf = update_counts(counts, outside(p_out, (100, 100, 70)))
        fired.append(conf.copy())
    assert [f[0] for f in fired] == [False, False, False, False, True, False]
    assert not any(f[1] for f in fired)


def test_fault_specs():
    f = parse_fault("3:gps_loss@120")
    assert (f.drone, f.name, f.t_s) == (3, "gps_loss", 120.0)
    assert parse_fault("2:gust=[4,0,1]@10").value == (4.0, 0.0, 1.0)
    assert parse_fault("2:thrust_loss=0.6@10").value == (0.6,)
    for bad, match in (("3gps@1", "expected DRONE:NAME"), ("3:wobble@1", "unknown fault"),
                       ("3:gps_loss=2@1", "takes no value"), ("3:thrust_loss=1.5@1", r"efficiency in \(0, 1\]")):
        with pytest.raises(FaultSpecError, match=match):
            parse_fault(bad)


def test_flight_log_loses_at_most_the_last_second_when_killed(tmp_path):
    log = tmp_path / "drone_01.log"
    code = ("import sys, time, itertools; sys.path.insert(0, %r)\n"
            "from onboard.flightlog import FlightLog\n"
            "log = FlightLog(%r, time.monotonic)\n"
            "for k in itertools.count():\n"
            "    log.write({'k': k, 't': time.monotonic()})\n"
            "    if k == 50: print('ready', flush=True)\n"
            "    time.sleep(0.002)\n") % (str(ROOT), str(log))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(1.5)
    killed_at = time.monotonic()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    import json
    lines = log.read_text().splitlines()
    records = [json.loads(line) for line in lines if line.endswith("}")]
    assert records and [r["k"] for r in records] == list(range(len(records)))   # append-only, in order
    assert killed_at - records[-1]["t"] < 1.0


def _sensor_filter(steps=600, jump_at=None, jump_m=0.0, seed=3):
    """The filter on the emulator's Q and R (`filter_noise`), RTK at 10 Hz, a level hovering vehicle."""
    from onboard.ekf import CHI2_GATE, filter_noise, kf_update_gated

    rng = np.random.default_rng(seed)
    ts = 0.02
    q, r = filter_noise(0.05, math.radians(0.3), 0.002, (0.015, 0.03), 0.05, ts)
    x, p = kf_init(np.zeros((1, 3)), np.zeros((1, 3)), ts, np.r_[r, np.full(3, 0.05 ** 2)])
    verdicts = []
    for k in range(steps):
        x, p = kf_predict(x, p, np.array([[0, 0, G]]) - rng.normal(0, 0.05, (1, 3)), np.eye(3)[None], ts, q)
        if k % 5 == 0:
            y = np.column_stack([rng.normal(0, 0.015, (1, 3)), rng.normal(0, 0.05, (1, 3))])
            if jump_at is not None and k >= jump_at:
                y[0, 0] += jump_m
            x, p, taken = kf_update_gated(x, p, y, np.arange(6), r, np.ones(1, dtype=bool), gate=CHI2_GATE[6])
            verdicts.append(bool(taken[0]))
    return x, p, verdicts, q, r


def test_sensor_noise_filter_averages_rtk_instead_of_passing_it_through():
    x, p, verdicts, _, r = _sensor_filter()
    gain = p[0, 0, 0] / (p[0, 0, 0] + r[0])
    assert gain < 0.5                                   # the paper's Q and R give about 0.98
    assert sum(verdicts) >= 0.99 * len(verdicts)        # good fixes pass the gate
    assert abs(x[0, 0]) < 0.03


def test_the_gate_rejects_a_multipath_jump_and_keeps_the_estimate():
    x, _, verdicts, _, _ = _sensor_filter(steps=500, jump_at=400, jump_m=1.0)
    # 2 s of a 1 m jump: all rejected (the gate widens as the covariance grows without updates, so a jump
    # that stays is taken in the end: `rtk_reject_limit` makes RTK invalid before that).
    assert sum(verdicts[:80]) >= 79 and not any(verdicts[80:100])
    assert abs(x[0, 0]) < 0.2                           # not dragged a metre by the outlier


def test_gated_update_uses_the_estimate_of_the_measurements_instant_and_per_drone_r():
    from onboard.ekf import kf_update_gated

    x = np.zeros((2, 9))
    x[:, 0] = [1.0, 1.0]
    p = np.repeat(np.eye(9)[None] * 0.01, 2, axis=0)
    then = np.zeros((2, 9))                             # the estimate when the fix was taken: at 0
    y = np.zeros((2, 3))
    r = np.array([[1e-4] * 3, [1e6] * 3])               # drone 2's fix is worthless
    x2, _, taken = kf_update_gated(x, p, y, np.arange(3), r, np.ones(2, dtype=bool), gate=16.27, x_then=then)
    assert taken.all()
    assert x2[0, 0] == pytest.approx(1.0, abs=1e-2)     # innovation 0 against `then`: no pull towards y
    assert x2[1, 0] == pytest.approx(1.0, abs=1e-6)
    x3, _, taken = kf_update_gated(x, p, y, np.arange(3), r, np.array([True, False]), gate=16.27)
    assert taken.tolist() == [False, False] and np.array_equal(x3, x)     # innovation 1 m at sigma 0.1: rejected
    # One call, three drones: one taken, one rejected, one without a fix; each gets only its own verdict.
    x = np.zeros((3, 9))
    p = np.repeat(np.eye(9)[None] * 0.01, 3, axis=0)
    y = np.array([[0.05, 0.0, 0.0], [2.0, 0.0, 0.0], [0.05, 0.0, 0.0]])
    x4, p4, taken = kf_update_gated(x, p, y, np.arange(3), np.full(3, 0.01), np.array([True, True, False]),
                                    gate=16.27)
    assert taken.tolist() == [True, False, False]
    assert 0.0 < x4[0, 0] < 0.05 and p4[0, 0, 0] < 0.01           # pulled towards its fix, more certain
    assert np.array_equal(x4[1:], x[1:]) and np.array_equal(p4[1:], p[1:])


def test_paper_initial_covariance_and_a_given_one():
    x, p = kf_init(np.ones((2, 3)), np.zeros((2, 3)), 0.02)
    assert np.allclose(x[:, 0:3], 1.0) and np.allclose(np.diag(p[0])[0:3], 0.0)     # eq. 10 as written
    _, p = kf_init(np.ones((1, 3)), np.zeros((1, 3)), 0.02, np.arange(1.0, 10.0))
    assert np.allclose(np.diag(p[0]), np.arange(1.0, 10.0))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.floats(0.0, 6.0), st.floats(0.3, 2.0))
def test_the_fix_step_cancels_the_latency_bias_and_shows_a_jump(seed, speed, jump):
    from onboard.ekf import fix_steps, nis

    rng = np.random.default_rng(seed)
    y_prev, x_prev = rng.normal(0, 10, (4, 3)), rng.normal(0, 10, (4, 3))
    motion = rng.normal(0, 1, (4, 3))
    # Both fixes sit v L behind the drone (0.1 s at `speed`): the step does not see it.
    bias = rng.normal(0, 1, (4, 3))
    bias *= speed * 0.1 / np.linalg.norm(bias, axis=1, keepdims=True)
    clean = fix_steps(y_prev + motion + bias, y_prev + bias, x_prev + motion, x_prev)
    assert np.allclose(clean, 0.0, atol=1e-9)
    # A multipath jump on this fix only: the whole jump, whatever the speed.
    j = rng.normal(0, 1, (4, 3))
    j *= jump / np.linalg.norm(j, axis=1, keepdims=True)
    step = fix_steps(y_prev + motion + bias + j, y_prev + bias, x_prev + motion, x_prev)
    assert np.allclose(step, j)
    cov = np.repeat((0.05 ** 2 * np.eye(3))[None], 4, axis=0)
    assert np.allclose(nis(step, cov), jump ** 2 / 0.05 ** 2)
    full = rng.normal(0, 1, (4, 3, 3))
    full = full @ np.swapaxes(full, 1, 2) + np.eye(3)
    want = [float(step[k] @ np.linalg.inv(full[k]) @ step[k]) for k in range(4)]
    assert np.allclose(nis(step, full), want)
