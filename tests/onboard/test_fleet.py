"""The emulated fleet on the bundled show: accuracy, the fault matrix, the emulate command."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from onboard.batch import run_batch
from onboard.faults import parse_fault
from onboard.vehicle import MODES, M, Fleet, FleetConfig
from tests.conftest import ROOT, _compiled_once

# The two whole-fleet runs each built once, on one worker, with the tests that read them; every other test
# here goes to whichever worker is free (tests/conftest.py).
WORKER_FIXTURES = ("faulty", "healthy")

# The safety matrix, one drone per row of a short 16-drone show, each fault at show time 14 + 1.5 * drone
# (in 2 m/s wind):
# (fault spec, final state, [(precaution mode, cause, earliest s after the fault, latest s after)]).
# The windows are the detection times of `ControlParams` (and `detection`): a break of any rule, a
# changed timeout or a check that no longer runs moves a precaution out of its window or removes it.
MATRIX = {
    # RTK fixes come at 10 Hz and backup fixes at 5 Hz: the last one before the fault is up to 0.1 / 0.2 s
    # old, so the 0.5 s and 1.5 s fix-age limits trip that much sooner.
    1: ("gps_loss", "safety_descending", [("return_home", "RTK lost: backup GPS took over", 0.4, 0.62),
                                          ("safety_descending", "all GPS lost", 1.3, 1.72)]),
    2: ("rtk_loss", "landed", [("return_home", "RTK lost: backup GPS took over", 0.4, 0.62)]),
    3: ("imu1_fail", "landed", []),
    4: ("imu_both_fail", "terminated", [("terminated", "both IMUs failed", 0.06, 0.12)]),
    5: ("imu_stuck", "landed", []),
    6: ("battery_low", "safety_landing", [("safety_landing", "battery low", 1.0, 1.06)]),
    7: ("battery_critical", "safety_landing", [("safety_landing", "battery critical", 1.0, 1.06)]),
    8: ("link_loss", "landed", [("return_home", "GCS link silent over 10 s", 10.0, 10.04)]),
    9: ("rc_loss", "safety_landing", [("safety_landing", "RC link lost", 1.0, 1.04)]),
    10: ("highlevel_crash", "safety_landing", [("safety_landing", "high-level autopilot crashed (watchdog)", 0.5,
                                                0.54)]),
    11: ("gust=[6,0,0]", "landed", []),
    12: ("thrust_loss=0.8", "landed", []),
    13: ("clock_offset=100", "landed", []),
    14: ("lowlevel_lockup", "terminated", [("terminated", "low-level autopilot locked up (watchdog)", 0.3, 0.34)]),
    # Stuck: the step the fault strikes (0-0.02 s after its time) repeats the last input; 5 equal readings
    # (4 repeats) 3 steps later.
    15: ("hl_sensor_stuck", "safety_landing", [("safety_landing", "high-level sensor reading stuck", 0.06, 0.08)]),
    16: ("rtk_jump", "landed", [("return_home", "RTK lost: backup GPS took over", 1.85, 2.12)]),
}
T_BIAS = 44.0
PRECAUTIONS = ("return_home", "safety_landing", "safety_descending", "terminated")
T_FAULT = {d: 14.0 + 1.5 * d for d in MATRIX}
MATRIX_SHOW = """
[[formation]]
name = "wall"
at = 22.0
hold = 10.0
shape = { kind = "grid", rows = 4, cols = 4, spacing = 4.0, center = [0, 0, 18], plane = "xz" }
lights = { color = "#ff0000" }

[[formation]]
name = "ring"
at = 42.0
hold = 10.0
shape = { kind = "circle", radius = 10.0, center = [0, 0, 18], plane = "xz" }
lights = { color = "#00ff00" }
"""


@pytest.fixture(scope="module")
def show(singapore16):
    return singapore16


@pytest.fixture(scope="module")
def matrix_show(tmp_path_factory):
    from tests.conftest import show_text

    path = tmp_path_factory.mktemp("matrix") / "matrix.toml"
    path.write_text(show_text(MATRIX_SHOW, drones=16, rows=4, cols=4))
    return _compiled_once(tmp_path_factory, "matrix16", path)


@pytest.fixture(scope="module")
def faulty(matrix_show):
    faults = tuple(parse_fault(f"{d}:{spec}@{T_FAULT[d]:g}") for d, (spec, _, _) in MATRIX.items())
    faults += (parse_fault(f"12:imu1_bias@{T_BIAS:g}"),)       # a second fault that must change nothing
    return run_batch(matrix_show, list(range(1, 17)), FleetConfig(wind_mps=2.0, seed=5, faults=faults))


@pytest.fixture(scope="module")
def healthy(show):
    # Seed 12: one of the six seeds of 11-18 without a multipath episode (README, "Calibration": on seeds 11
    # and 13 a multipath jump taken at speed, or one long enough to make RTK invalid, moves a drone further).
    return run_batch(show, list(range(1, 17)), FleetConfig(wind_mps=4.0, seed=12))


def test_accuracy_in_4_mps_wind_is_in_the_papers_band(healthy):
    # Paper section 8: maximum position error under 1 m, velocity error within 0.5 m/s. The twin is
    # calibrated to land in that band (README, "Calibration"), not ten times better.
    d = healthy["drones"]
    assert all(v["final_state"] == "landed" and v["landed_on_pad"] for v in d.values())
    worst = max(v["max_error_m"] for v in d.values())
    assert 0.3 <= worst <= 1.0
    assert 0.2 <= max(v["max_velocity_error_mps"] for v in d.values()) <= 0.5
    modes = [e["mode"] for e in d["1"]["events"]]
    assert modes == ["takeoff", "path", "return_home", "land", "landed"]
    assert healthy["failures"] == [] and healthy["min_separation_flown_m"] > 3.0 - 1.0


@pytest.mark.parametrize("drone", sorted(MATRIX))
def test_fault_matrix(faulty, drone):
    spec, final, expected = MATRIX[drone]
    d = faulty["drones"][str(drone)]
    t_fault = T_FAULT[drone]
    assert d["final_state"] == final, d["events"]
    injected = [e for e in d["events"] if e["cause"].startswith("fault ")]
    assert injected and injected[0]["t"] == pytest.approx(t_fault)
    precautions = [e for e in d["events"] if e["mode"] in PRECAUTIONS and e["cause"] != "show complete"]
    assert [(e["mode"], e["cause"]) for e in precautions] == [(m, c) for m, c, _, _ in expected], d["events"]
    for e, (_, _, lo, hi) in zip(precautions, expected):
        assert lo - 1e-6 <= e["t"] - t_fault <= hi + 1e-6, (e, lo, hi)
    if precautions:                          # precautions are not recoverable: never back to the show
        assert "path" not in [e["mode"] for e in d["events"] if e["t"] > precautions[0]["t"]]
    else:
        assert d["landed_on_pad"]


@pytest.mark.parametrize("drone", [3, 5])
def test_a_failed_primary_imu_hands_over_to_the_secondary_within_five_readings(faulty, drone):
    d = faulty["drones"][str(drone)]
    swap = [e for e in d["events"] if "secondary IMU took over" in e["cause"]]
    assert len(swap) == 1 and 0.06 <= swap[0]["t"] - T_FAULT[drone] <= 0.12 and "zero variance" in swap[0]["cause"]
    assert d["active_imu"] == 2


def test_a_wrong_primary_imu_is_found_by_disagreement(faulty):
    d = faulty["drones"]["12"]
    swap = [e for e in d["events"] if "secondary IMU took over" in e["cause"]]
    assert len(swap) == 1 and 0.16 <= swap[0]["t"] - T_BIAS <= 0.24 and "disagrees" in swap[0]["cause"]
    assert d["active_imu"] == 2 and d["final_state"] == "landed"


def test_faults_that_change_no_decision_still_had_their_effect(faulty, matrix_show):
    d = faulty["drones"]
    # The gust pushed its drone: the same drone, seed and wind without it flies the same until the gust,
    # then stays where the gusty one is blown downwind (0.39 m on this seed: the cascade fights it).
    cfg = FleetConfig(wind_mps=2.0, seed=5)
    t1 = 1000.0
    calm, gusty = (Fleet(matrix_show, [11], c, t1, t1 + matrix_show.segments.takeoff_end_s)
                   for c in (cfg, dataclasses.replace(cfg, faults=(parse_fault("11:gust=[8,0,0]@36"),))))
    apart = []
    while calm.show_time_of(calm.t) < 42.0:
        calm.step()
        gusty.step()
        apart.append((calm.show_time_of(calm.t), gusty.x[0, 0] - calm.x[0, 0]))
    assert all(dx == 0.0 for t, dx in apart if t < 35.99)
    assert max(dx for t, dx in apart) > 0.25
    # Lost thrust is made up by commanding more: that drone's battery ends lowest.
    assert d["12"]["battery_v"] < min(d[k]["battery_v"] for k in ("3", "5", "11", "13")) - 0.05
    # A clock 100 ms fast flies everything 100 ms early, the landing too (events are in true show time).
    land = {k: next(e["t"] for e in v["events"] if e["mode"] == "land") for k, v in d.items()
            if v["final_state"] == "landed" and MATRIX[int(k)][2] == []}
    others = [t for k, t in land.items() if k != "13"]
    assert land["13"] == pytest.approx(min(others) - 0.1, abs=0.021)


def test_two_faults_together_terminate_one_root_does_not(show):
    faults = tuple(parse_fault(s) for s in ("1:rc_loss@100", "1:battery_low@102", "2:rc_loss@100",
                                            "2:battery_low@110", "3:battery_low@100", "3:battery_critical@101"))
    rep = run_batch(show, [1, 2, 3], FleetConfig(seed=3, faults=faults))
    d = rep["drones"]
    one = [e for e in d["1"]["events"] if e["mode"] == "terminated"]
    assert d["1"]["final_state"] == "terminated" and one and 103.0 <= one[0]["t"] <= 103.1
    assert one[0]["cause"].startswith("several faults together: battery low")
    assert d["2"]["final_state"] == "safety_landing"            # the second came after the 5 s window
    assert d["3"]["final_state"] == "safety_landing"            # low then critical: one root


def test_origin_sync_mismatch_refuses_takeoff(show):
    f = Fleet(show, [1, 2], FleetConfig(seed=1), math.inf, math.inf, start_utc=1000.0)
    for _ in range(400):
        f.step()
    o = show.origin
    assert f.origin_sync(o.lat_deg, o.lon_deg, o.amsl_m, show.heading_deg) is None
    assert f.schedule(1010.0, 1010.0 + show.segments.takeoff_end_s) is None
    why = f.origin_sync(o.lat_deg + 1e-5, o.lon_deg, o.amsl_m, show.heading_deg)      # 1.1 m north
    assert why is not None and "origin 1.1 m off" in why
    assert f.schedule(1010.0, 1010.0 + show.segments.takeoff_end_s) == why
    assert "heading" in f.origin_sync(o.lat_deg, o.lon_deg, o.amsl_m, show.heading_deg + 2.0)
    assert "height" in f.origin_sync(o.lat_deg, o.lon_deg, o.amsl_m + 3.0, show.heading_deg)
    assert f.origin_sync(o.lat_deg, o.lon_deg, o.amsl_m + 0.2, show.heading_deg + 0.3) is None


def test_nothing_onboard_starts_from_the_truth(show):
    t1 = 1000.0
    f = Fleet(show, [1, 2, 3], FleetConfig(seed=4), t1, t1 + show.segments.takeoff_end_s)
    assert not f.kf_valid.any() and not f.preflight_ok.any()
    f.step()
    assert not f.kf_valid.any()                       # no estimate before the first RTK fix (eq. 10)
    while not f.kf_valid.all():
        f.step()
    # It starts from a fix: near the truth, never equal to it.
    err = np.linalg.norm(f.kf_x[:, 0:3] - f.x[:, 0:3], axis=1)
    assert (err > 0).all() and (err < 0.2).all()
    for _ in range(int(1.5 / f.dt_ctrl)):
        f.step()
    assert f.preflight_ok.all()
    # Parked: the zero-velocity update holds the estimate still, and the truth never overwrites it.
    assert np.abs(f.kf_x[:, 3:6]).max() < 0.1 and not np.array_equal(f.kf_x[:, 0:3], f.x[:, 0:3])
    # The take-off starts from the estimate, not the true placement.
    while (f.mode == 0).any():
        f.step()
    assert np.array_equal(f.start_est, f.start_est) and not np.allclose(f.start_est, f.start)
    assert np.abs(f.start_est - f.start).max() < 0.2


def test_preflight_waits_for_the_receivers_own_eph(show):
    t1 = 1000.0
    f = Fleet(show, [1], FleetConfig(seed=4), t1, t1 + show.segments.takeoff_end_s, start_utc=t1 - 30.0)
    f.sensors.corrections[:] = False                  # no RTK corrections: a 3-D fix, EPH ~1.8 m
    for _ in range(int(32 / f.dt_ctrl)):
        f.step()
    assert not f.preflight_ok[0] and f.mode[0] == 0
    assert any("pre-flight check failed: gps" in e["cause"] for e in f.events[0])


def test_emulate_command_writes_the_report(tmp_path, simple4):
    from choreography.showfile import write_show

    nshow = tmp_path / "s.nshow"
    write_show(simple4, nshow)                   # a short show: the command, not the show, is tested
    out = tmp_path / "emu.json"
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "emulate", str(nshow), "--batch", "--drones",
                          "1-3", "--wind", "3", "--seed", "2", "--fault", "2:rc_loss@25", "--report", str(out)],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    report = json.loads(out.read_text())
    assert set(report["drones"]) == {"1", "2", "3"}
    two = report["drones"]["2"]
    assert two["final_state"] == "safety_landing"
    assert {"rms_error_m", "max_error_m", "max_velocity_error_mps", "events", "final_state"} <= set(two)
    assert all({"t", "mode", "cause"} <= set(e) for e in two["events"])
    assert "safety_landing (RC link lost)" in res.stdout
    for bad, match in ((["--fault", "2:nope@1"], "unknown fault"), (["--drones", "1-40"], "not in the show")):
        res = subprocess.run([sys.executable, "-m", "choreography.cli", "emulate", str(nshow), "--batch", *bad],
                             capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert res.returncode == 2 and match in res.stderr and "Traceback" not in res.stderr


def test_fleet_reference_matches_each_drones_piecewise_polynomial(show):
    from onboard.reference import FleetReference

    drones = np.array([0, 5, 15])
    ref = FleetReference(show, drones)
    assert ref.shared
    end = show.segments.end_s
    t = np.array([0.37 * end, 0.81 * end, end + 5.0])             # the last one past the end
    p, v, a = ref.evaluate(t)
    for row, i in enumerate(drones):
        pp = show.trajectories[i].ppoly()
        tk = min(t[row], pp.x[-1])
        assert np.allclose(p[row], pp(tk), atol=1e-9)
        inside = t[row] <= pp.x[-1]
        assert np.allclose(v[row], pp.derivative(1)(tk) if inside else 0.0, atol=1e-9)
        assert np.allclose(a[row], pp.derivative(2)(tk) if inside else 0.0, atol=1e-9)


def test_one_drone_reference_takes_the_float_path_with_the_same_values(show):
    from onboard.reference import FleetReference

    end = show.segments.end_s
    for i in (0, 7, 15):
        one, two = FleetReference(show, np.array([i])), FleetReference(show, np.array([i, (i + 1) % 16]))
        for t in (-3.0, 0.0, 0.123, 0.5 * end, end - 1e-9, end, end + 4.0):
            got = one.evaluate(np.array([t]))
            want = two.evaluate(np.array([t, 0.0]))
            for g, w in zip(got, want):
                assert g.shape == (1, 3)
                assert np.array_equal(g[0], w[0])                 # the same Horner steps, bit for bit


def test_status_word_sets_each_flag_on_its_ns_ll_bit(show):
    from link import _dialect as d

    t1 = 1000.0
    f = Fleet(show, [1, 2, 3], FleetConfig(seed=1), t1, t1 + show.segments.takeoff_end_s + 2)
    for _ in range(int(6 / f.dt_ctrl)):             # every drone has its RTK fix and its pre-flight
        f.step()
    base = f.status_flags()
    assert base.dtype == np.uint16 and (base == base[0]).all()
    bat, ctl = f.cfg.battery, f.cfg.control
    cases = {
        "NS_LL_GEOFENCE_SOFT": lambda: f.soft_count.__setitem__(1, 1),
        "NS_LL_GEOFENCE_HARD": lambda: f.hard_count.__setitem__(1, 2),
        "NS_LL_FAILSAFE": lambda: f.rank.__setitem__(1, 1),
        "NS_LL_HIGHLEVEL_FAULT": lambda: f.highlevel_ok.__setitem__(1, False),
        "NS_LL_RTK_LOST": lambda: f.rtk_ok.__setitem__(1, False),
        "NS_LL_IMU1_BAD": lambda: f.imu_mon.failed.__setitem__((0, 1), True),
        "NS_LL_IMU2_BAD": lambda: f.imu_mon.failed.__setitem__((1, 1), True),
        "NS_LL_RC_LOST": lambda: f.rc_ok.__setitem__(1, False),
        "NS_LL_GCS_LOST": lambda: f.gcs_heard.__setitem__(1, f.t - ctl.gcs_timeout_s - 1),
        "NS_LL_TRACKING_ERROR": lambda: f.track_err.__setitem__(1, ctl.tracking_error_limit_m + 0.1),
        "NS_LL_ATTITUDE_LIMIT": lambda: f.att_est.__setitem__((1, 1), -math.radians(ctl.attitude_limit_deg + 1)),
    }
    saved = {k: (getattr(f, k).copy() if hasattr(getattr(f, k), "copy") else getattr(f, k))
             for k in ("soft_count", "hard_count", "rank", "highlevel_ok", "rtk_ok", "rc_ok",
                       "gcs_heard", "track_err", "att_est")}
    failed = f.imu_mon.failed.copy()
    for name, change in cases.items():
        change()
        got = f.status_flags()
        assert got[1] == base[1] | getattr(d, name), name
        assert (got[[0, 2]] == base[[0, 2]]).all(), name
        for k, v in saved.items():
            setattr(f, k, v.copy())
        f.imu_mon.failed[:] = failed
    f.v_meas[1] = (bat.low_v + bat.critical_v) / 2
    assert f.status_flags()[1] == base[1] | d.NS_LL_BATTERY_LOW
    f.v_meas[1] = bat.critical_v - 0.1
    assert f.status_flags()[1] == base[1] | d.NS_LL_BATTERY_LOW | d.NS_LL_BATTERY_CRITICAL
    f.v_meas[1] = f.v_meas[0]
    f.backup_ok[1] = f.rtk_ok[1] = False
    assert f.status_flags()[1] == base[1] | d.NS_LL_GPS_BAD | d.NS_LL_RTK_LOST


def test_a_landing_on_backup_gps_goes_on_down_until_it_touches(show):
    # RTK lost at 200 s: home on the backup GPS, whose height drifts. This drone's landing leg used to
    # end 2 m above the ground (the estimate said 0) and hover there to the end of the run.
    rep = run_batch(show, [14], FleetConfig(wind_mps=4.0, seed=2, faults=(parse_fault("14:rtk_loss@200"),)))
    d = rep["drones"]["14"]
    assert d["final_state"] == "landed" and d["final_position_m"][2] == 0.0, d["events"]
    land = next(e["t"] for e in d["events"] if e["mode"] == "land")
    down = next(e["t"] for e in d["events"] if e["mode"] == "landed")
    assert down - land < 120                       # about 25 m at 1 m/s, then 0.5 m/s to the ground


def _fly_until(f: Fleet, cond, limit_s: float) -> None:
    for _ in range(int(limit_s * f.cfg.control.control_hz)):
        if cond():
            return
        f.step()
    raise AssertionError("condition not reached")


def test_the_operators_hold_stops_the_drone_and_hovers_until_land_or_return_home(show):
    from onboard.vehicle import M

    t1 = 1000.0
    f = Fleet(show, [1, 2, 3], FleetConfig(seed=3), t1, t1 + show.segments.takeoff_end_s + 2)
    assert f.command_hold(np.array([True, False, False])) == "not flying the show"     # on its pad
    _fly_until(f, lambda: (f.mode == M["path"]).all() and f.t > t1 + show.segments.takeoff_end_s + 12, 60)
    speed = float(np.linalg.norm(f.kf_x[0, 3:6]))
    assert speed > 0.5                                                   # moving when the hold comes
    assert f.command_hold(np.array([True, False, False])) is None
    assert f.mode[0] == M["position_hold"] and f.events[0][-1]["cause"] == "operator command"
    stop = f.leg_p1[0].copy()
    # Stopped within the braking distance at the show's acceleration (plus a little for the controller).
    assert np.linalg.norm(stop - f.kf_x[0, 0:3]) <= speed ** 2 / (2 * show.limits.max_accel_mps2) + 1e-6
    for _ in range(int(8 * f.cfg.control.control_hz)):
        f.step()
    assert f.mode[0] == M["position_hold"] and np.linalg.norm(f.x[0, 0:3] - stop) < 0.5
    assert np.linalg.norm(f.x[0, 3:6]) < 0.3                            # hovering
    assert (f.mode[1:] == M["path"]).all()                               # the others fly on
    assert f.command_hold(np.array([True, False, False])) == "already holding"
    # Return home from the hold is still possible (no precaution rank taken), and then land.
    f._precaution(np.array([True, False, False]), "return_home", "operator command")
    assert f.mode[0] == M["return_home"]
    assert f.command_hold(np.array([True, False, False])) == "precaution active"
    assert f.command_hold(np.array([False, True, False])) is None
    assert f.command_land(np.array([False, True, False])) is None and f.mode[1] == M["land"]
    _fly_until(f, lambda: f.mode[1] == M["landed"], 120)


def test_separation_failure_limits():
    from onboard.flown import TRACKING_ALLOWANCE_M, separation_failure

    assert TRACKING_ALLOWANCE_M == 1.0
    assert separation_failure(3.0, 2.01, (1, 2), 5.0) is None
    assert "drones 1 and 2 flew 1.99 m apart at t=5.0 s, below 2.00 m" in separation_failure(3.0, 1.99, (1, 2), 5.0)
    assert separation_failure(1.5, 0.76, (3, 4), 1.0) is None          # half of 1.5 is above 1.5 - 1
    assert "below 0.75 m" in separation_failure(1.5, 0.74, (3, 4), 1.0)
    assert separation_failure(1.5, None, (0, 0), 0.0) is None


def test_an_unsafe_run_exits_1_naming_the_pair(tmp_path, simple4):
    from choreography.showfile import write_show

    nshow = tmp_path / "tight.nshow"
    write_show(dataclasses.replace(simple4, min_separation_m=8.0), nshow)   # asks for more than its 3 m pads give
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "emulate", str(nshow), "--batch", "--drones",
                          "1-4", "--seed", "1"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 1, res.stdout + res.stderr
    assert "flown separation: " in res.stdout
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("UNSAFE: drones "))
    assert "below 7.00 m" in line and " at t=" in line


@pytest.mark.parametrize("drone", [d for d in sorted(MATRIX) if MATRIX[d][2]])
def test_each_cause_alone_in_a_healthy_fleet(matrix_show, drone):
    # The same rows, each fault alone: a check must not rely on another drone's alarm to run.
    spec, _, expected = MATRIX[drone]
    t_fault = T_FAULT[drone]
    t1 = 1000.0
    f = Fleet(matrix_show, [drone, 1 if drone != 1 else 2], FleetConfig(wind_mps=2.0, seed=5,
                                                                         faults=(parse_fault(f"{drone}:{spec}@{t_fault:g}"),)),
              t1, t1 + matrix_show.segments.takeoff_end_s)
    while f.show_time_of(f.t) < t_fault + expected[-1][3] + 0.1:
        f.step()
    got = [e for e in f.events[0] if e["mode"] in PRECAUTIONS]
    assert [(e["mode"], e["cause"]) for e in got] == [(m, c) for m, c, _, _ in expected], f.events[0]
    for e, (_, _, lo, hi) in zip(got, expected):
        assert lo - 1e-6 <= e["t"] - t_fault <= hi + 1e-6, (e, lo, hi)
    assert not any(e["mode"] in PRECAUTIONS for e in f.events[1])      # the healthy one flies on
    # The status word the ground sees names the cause on the faulted drone, and only there (the
    # detection feeds the flags, not only the precaution).
    from link import _dialect as dl

    flags = f.status_flags()
    for name in STATUS_BITS.get(spec, ()):
        bit = getattr(dl, "NS_LL_" + name)
        assert flags[0] & bit and not flags[1] & bit, (name, flags)
    assert flags[0] & dl.NS_LL_FAILSAFE and not flags[1] & dl.NS_LL_FAILSAFE


@pytest.mark.parametrize("drone", [2, 10, 15])
def test_a_one_drone_fleet_catches_its_own_fault(matrix_show, drone):
    # The checks run only when some drone of the fleet has an alarm: a drone alone whose only alarm is
    # its RTK or its high-level autopilot must raise it itself (with a healthy drone beside it, that
    # one's state could mask a missing or inverted term of the alarm).
    spec, _, expected = MATRIX[drone]
    t_fault = T_FAULT[drone]
    t1 = 1000.0
    f = Fleet(matrix_show, [drone], FleetConfig(wind_mps=2.0, seed=5, faults=(parse_fault(f"{drone}:{spec}@{t_fault:g}"),)),
              t1, t1 + matrix_show.segments.takeoff_end_s)
    while f.show_time_of(f.t) < t_fault + expected[-1][3] + 0.1:
        f.step()
    got = [e for e in f.events[0] if e["mode"] in PRECAUTIONS]
    assert [(e["mode"], e["cause"]) for e in got] == [(m, c) for m, c, _, _ in expected], f.events[0]
    lo, hi = expected[0][2:]
    assert lo - 1e-6 <= got[0]["t"] - t_fault <= hi + 1e-6


# The status-word bits each row's cause sets on its drone (paper 7.2.5(4)).
STATUS_BITS = {
    "gps_loss": ("GPS_BAD", "RTK_LOST"), "rtk_loss": ("RTK_LOST",), "rtk_jump": ("RTK_LOST",),
    "imu_both_fail": ("IMU1_BAD", "IMU2_BAD"), "battery_low": ("BATTERY_LOW",),
    "battery_critical": ("BATTERY_LOW", "BATTERY_CRITICAL"), "link_loss": ("GCS_LOST",), "rc_loss": ("RC_LOST",),
    "highlevel_crash": ("HIGHLEVEL_FAULT",), "hl_sensor_stuck": ("HIGHLEVEL_FAULT",),
}


def test_a_drone_that_cannot_follow_its_path_lands(matrix_show):
    # 40 % of its thrust left: it sinks away from its path; 5 m of error on 5 samples of the 10 Hz check
    # lands it. The error of a control step is checked at the next 10 Hz step (1 to 5 steps later), the
    # fifth sample 4 checks after that: 0.42-0.50 s after the error first exceeded the limit.
    t1 = 1000.0
    f = Fleet(matrix_show, [6], FleetConfig(seed=5, faults=(parse_fault("6:thrust_loss=0.4@20"),)), t1,
              t1 + matrix_show.segments.takeoff_end_s)
    first_over = None
    while f.show_time_of(f.t) < 30.0 and MODES[f.mode[0]] != "safety_landing":
        t = f.show_time_of(f.t)
        f.step()
        if first_over is None and MODES[f.mode[0]] == "path" and f.track_err[0] > f.cfg.control.tracking_error_limit_m:
            first_over = t
    got = [e for e in f.events[0] if e["mode"] == "safety_landing"]
    assert got and got[0]["cause"] == "tracking error over the limit", f.events[0]
    assert first_over is not None and 20.0 < first_over
    assert 0.42 - 1e-6 <= got[0]["t"] - first_over <= 0.50 + 1e-6, (got[0], first_over)


@pytest.mark.parametrize("deg", [60.0, 20.0])
def test_an_attitude_upset_beyond_45_deg_lands_the_drone_at_once(matrix_show, deg):
    # A blow rolls the airframe: beyond the 45 deg attitude limit the check of that same control step
    # lands it (7.2.2); an upset the limit allows changes nothing, but it did tilt the drone.
    t1, t_fault = 1000.0, 25.0
    f = Fleet(matrix_show, [6], FleetConfig(seed=5, faults=(parse_fault(f"6:attitude_upset={deg:g}@{t_fault:g}"),)),
              t1, t1 + matrix_show.segments.takeoff_end_s)
    tilt = 0.0
    while f.show_time_of(f.t) < t_fault + 1.0:
        f.step()
        if f.show_time_of(f.t) > t_fault - 1.0:
            tilt = max(tilt, float(np.degrees(np.abs(f.x[0, 6:8])).max()))
    got = [e for e in f.events[0] if e["mode"] in PRECAUTIONS]
    assert any(e["cause"] == "fault attitude_upset" for e in f.events[0])
    if deg > 45.0:
        assert [(e["mode"], e["cause"]) for e in got] == [("safety_landing", "attitude beyond 45 deg")], f.events[0]
        assert 0.0 <= got[0]["t"] - t_fault <= 0.02 + 1e-6
    else:
        assert got == [], f.events[0]
        assert deg - 10.0 < tilt < 45.0              # the upset happened, within the limit


@pytest.mark.parametrize("kind", ["return_home", "land"])
def test_leaving_a_hold_flies_from_where_it_hovers_not_back_into_the_show(show, kind):
    # The show went on without the held drone: its way home (or down) starts at the hold, not at its show
    # reference, and it is continuous even while it is still braking into the hold.
    t1 = 1000.0
    f = Fleet(show, [1], FleetConfig(seed=3), t1, t1 + show.segments.takeoff_end_s + 2)
    _fly_until(f, lambda: f.mode[0] == M["path"] and f.t > t1 + show.segments.takeoff_end_s + 12, 60)
    one = np.ones(1, dtype=bool)
    assert f.command_hold(one) is None
    f.step()
    lp, lv, _ = f._leg_ref(f.t)                                     # the hold's reference, mid-brake
    if kind == "land":
        assert f.command_land(one) is None
    else:
        f._precaution(one, "return_home", "GCS link silent over 10 s")
    assert f.route_kind[0] == (0 if kind == "return_home" else 1)
    rp, rv, _ = f.routes.evaluate(np.arange(1), f.route_clock())
    assert np.allclose(rp[0], lp[0], atol=1e-6) and np.allclose(rv[0], lv[0], atol=1e-6)
    stop = f.leg_p1[0].copy()
    far = 0.0
    for _ in range(int(150 * f.cfg.control.control_hz)):
        f.step()
        if kind == "land":
            far = max(far, float(np.hypot(*(f.x[0, 0:2] - stop[0:2]))))
        if f.landed_final[0] or (f.x[0, 2] == 0.0 and f.on_ground[0]):
            break
    assert f.x[0, 2] == pytest.approx(0.0, abs=1e-9)
    if kind == "land":
        assert far < 0.5                                        # straight down from the hold
    else:
        assert np.linalg.norm(f.x[0, 0:2] - show.home[0, 0:2]) < 0.5     # on its pad


def test_route_table_plays_back_the_stored_route_exactly(show):
    from choreography.showfile import route_trajectory
    from onboard.reference import RouteTable

    table = RouteTable(3)
    routes = []
    for row, (kind, drone, t) in enumerate((("return", 2, 55.0), ("landing", 7, 150.0), ("return", 12, 230.0))):
        dep, tr = route_trajectory(show, kind, drone, t)
        table.load(row, tr.breaks, tr.coeffs)
        routes.append(tr)
    rng = np.random.default_rng(4)
    for _ in range(20):
        t = np.array([rng.uniform(tr.breaks[0], tr.breaks[-1] + 5) for tr in routes])
        p, v, a = table.evaluate(np.arange(3), t)
        for row, tr in enumerate(routes):
            tt = min(t[row], tr.breaks[-1])
            assert np.allclose(p[row], tr.evaluate(tt), atol=1e-9)
            assert np.allclose(v[row], tr.evaluate(tt, 1) if t[row] <= tr.breaks[-1] else 0.0, atol=1e-9)
            assert np.allclose(a[row], tr.evaluate(tt, 2) if t[row] <= tr.breaks[-1] else 0.0, atol=1e-9)


def test_a_return_home_flies_the_stored_route_to_its_pad(show):
    from choreography.showfile import route_trajectory

    # The GCS link goes silent at 60 s: the precaution strikes 10 s later and the stored route takes it home.
    fleet_rep = run_batch(show, [4], FleetConfig(wind_mps=0.0, seed=1, faults=(parse_fault("4:link_loss@60"),)))
    d = fleet_rep["drones"]["4"]
    assert d["final_state"] == "landed" and d["landed_on_pad"], d["events"]
    causes = [e["cause"] for e in d["events"]]
    assert "GCS link silent over 10 s" in causes and "over the pad (own route)" in causes
    t_abort = next(e["t"] for e in d["events"] if e["cause"] == "GCS link silent over 10 s")
    dep, tr = route_trajectory(show, "return", 3, t_abort)
    land = next(e["t"] for e in d["events"] if e["cause"] == "over the pad (own route)")
    shape = show.contingency.shapes[dep.shape]
    assert land == pytest.approx(dep.depart_s + shape.legs[shape.land_leg].t0_s, abs=0.1)


def test_a_second_fault_keeps_the_route_once_left_and_switches_before(show):
    t1 = 1000.0
    f = Fleet(show, [5, 6], FleetConfig(seed=2), t1, t1 + show.segments.takeoff_end_s)
    while f.show_time_of(f.t) < 41.0:                             # the ferris wheel turning
        f.step()
    both = np.ones(2, dtype=bool)
    f._precaution(both, "return_home", "test")
    depart = f.route_depart.copy()
    while f.route_clock()[0] < depart[0] + 1.0:                   # drone 5 has left the show on its route
        f.step()
    assert f._departed()[0]
    before = f.routes.breaks[0].copy()
    f._precaution(np.array([True, False]), "safety_landing", "battery critical")
    assert f.mode[0] == M["safety_landing"] and f.route_kind[0] == 0           # the return route, kept
    assert np.array_equal(f.routes.breaks[0], before)
    # A drone still on the show when the second fault comes takes the landing route of the instant.
    g = Fleet(show, [5], FleetConfig(seed=2), t1, t1 + show.segments.takeoff_end_s)
    while g.show_time_of(g.t) < 16.0:                             # in the first transition: it waits
        g.step()
    g._precaution(np.ones(1, dtype=bool), "return_home", "test")
    assert g.route_depart[0] > g.route_clock()[0] + 0.1
    g._precaution(np.ones(1, dtype=bool), "safety_landing", "battery critical")
    assert g.route_kind[0] == 1 and g.mode[0] == M["safety_landing"]


def test_the_operators_land_flies_the_landing_route(show):
    t1 = 1000.0
    f = Fleet(show, [9], FleetConfig(seed=3), t1, t1 + show.segments.takeoff_end_s)
    while f.show_time_of(f.t) < 75.0:
        f.step()
    assert f.command_land(np.ones(1, dtype=bool)) is None
    assert f.mode[0] == M["land"] and f.route_kind[0] == 1
    for _ in range(int(80 / f.dt_ctrl)):
        f.step()
        if f.landed_final[0]:
            break
    assert f.landed_final[0] and f.x[0, 2] == 0.0


@pytest.mark.parametrize("scenario", ["fleet link loss in the wall", "link loss, then batteries in the tower",
                                      "rtk loss in the side wall"])
def test_tight_show_in_4_mps_wind_keeps_three_quarters_of_the_separation(walls_tight, scenario):
    # The check, on a show at exactly min_separation: routes flown on the emulated twin keep more
    # than 3/4 of it; faulted drones end on their pads (return home) or on the ground (safety landing).
    n = walls_tight.n_drones
    off_pad: dict[int, float] = {}     # drone -> how far from its pad it may land, m
    if scenario.startswith("fleet"):
        faults = [f"{d}:link_loss@25" for d in range(1, n + 1)]
        home = set(range(1, n + 1))
        down = set()
    elif scenario.startswith("rtk"):
        # RTK lost in the side wall, 1.5 m from its neighbours, seconds before the drone's departure: it
        # waits in the formation on the backup GPS less the bias learnt while RTK held (decimetres off,
        # not the receiver's metres).
        faults = ["14:rtk_loss@75"]
        home, down = {14}, set()
        off_pad = {14: 1.0}            # landed on the backup GPS: the bias walks on for the route's 75 s
    else:
        # One drone's link goes silent in the held wall (it leaves at 26 s); later four drones of the
        # tower's columns hit a critical battery at the same instant.
        faults = ["5:link_loss@16", "3:battery_critical@99", "9:battery_critical@99", "15:battery_critical@99",
                  "21:battery_critical@99"]
        home, down = {5}, {3, 9, 15, 21}
    rep = run_batch(walls_tight, list(range(1, n + 1)),
                    FleetConfig(wind_mps=4.0, seed=7, faults=tuple(parse_fault(f) for f in faults)))
    assert rep["min_separation_flown_m"] > 0.75 * walls_tight.min_separation_m, rep["min_separation_pair"]
    for k, v in rep["drones"].items():
        if int(k) in down:
            assert v["final_state"] == "safety_landing" and v["final_position_m"][2] == 0.0, (k, v["events"])
        elif int(k) in off_pad:
            miss = np.linalg.norm(np.asarray(v["final_position_m"][:2]) - walls_tight.home[int(k) - 1, :2])
            assert v["final_state"] == "landed" and miss < off_pad[int(k)], (k, miss, v["events"])
        else:
            assert v["final_state"] == "landed" and v["landed_on_pad"], (k, v["events"])
        if int(k) in home:
            assert any(e["mode"] == "return_home" for e in v["events"])


def test_a_multipath_jump_at_speed_is_rejected_not_taken(show):
    # The fix of a drone climbing at 2.5 m/s is 0.1 s old: 0.25 m behind it, a bias the gate must not
    # excuse as noise on every axis (it once let a 0.6 m jump through at that speed). A 0.6 m jump that
    # stays is rejected fix after fix: RTK invalid after 20 of them (2 s), return home.
    t = np.arange(0.0, 60.0, 0.1)
    speed = np.linalg.norm(show.trajectories[10].evaluate(t, 1), axis=1)
    fast = next(i for i in range(len(t)) if (speed[i:i + 25] >= 2.0).all())
    t_fault = round(float(t[fast]) + 0.2, 1)
    t1 = 1000.0
    f = Fleet(show, [11], FleetConfig(seed=5, faults=(parse_fault(f"11:rtk_jump=[0.6,0,0]@{t_fault:g}"),)), t1,
              t1 + show.segments.takeoff_end_s)
    while f.show_time_of(f.t) < t_fault + 2.5:
        f.step()
    got = [e for e in f.events[0] if e["mode"] in PRECAUTIONS]
    assert [(e["mode"], e["cause"]) for e in got] == [("return_home", "RTK lost: backup GPS took over")], f.events[0]
    assert 1.85 <= got[0]["t"] - t_fault <= 2.12
