"""The emulated fleet on the bundled show: accuracy, the fault matrix, the emulate command."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from onboard.batch import run_batch
from onboard.faults import parse_fault
from onboard.vehicle import M, Fleet, FleetConfig
from tests.conftest import ROOT

# (fault spec, expected final state, expected cause of the precaution, or None for "the show goes on").
MATRIX = {
    1: ("gps_loss", "safety_descending", "all GPS lost"),
    2: ("rtk_loss", "landed", "RTK lost: backup GPS took over"),
    3: ("imu1_fail", "landed", None),
    4: ("imu_both_fail", "terminated", "both IMUs failed"),
    5: ("imu_stuck", "safety_landing", "IMU reading stuck over 5 samples"),
    6: ("battery_low", "safety_landing", "battery low"),
    7: ("battery_critical", "safety_landing", "battery critical"),
    8: ("link_loss", "landed", "GCS link silent over 10 s"),
    9: ("rc_loss", "safety_landing", "RC link lost"),
    10: ("highlevel_crash", "safety_landing", "high-level autopilot crashed"),
    11: ("gust=[6,0,0]", "landed", None),
    12: ("thrust_loss=0.8", "landed", None),
    13: ("clock_offset=20", "landed", None),
}
PRECAUTION = {"safety_descending": "safety_descending", "terminated": "terminated", "safety_landing": "safety_landing"}


@pytest.fixture(scope="module")
def show(singapore16):
    return singapore16


@pytest.fixture(scope="module")
def faulty(show):
    faults = tuple(parse_fault(f"{d}:{spec.split('=')[0] if '=' not in spec else spec}@{100 + 4 * d}")
                   for d, (spec, _, _) in MATRIX.items())
    return run_batch(show, list(range(1, 17)), FleetConfig(wind_mps=2.0, seed=5, faults=faults))


def test_accuracy_in_4_mps_wind_meets_the_papers_numbers(show):
    report = run_batch(show, list(range(1, 17)), FleetConfig(wind_mps=4.0, seed=11))
    d = report["drones"]
    assert all(v["final_state"] == "landed" and v["landed_on_pad"] for v in d.values())
    assert max(v["max_error_m"] for v in d.values()) < 1.0
    assert max(v["rms_error_m"] for v in d.values()) < 0.15
    assert max(v["max_velocity_error_mps"] for v in d.values()) < 0.5
    modes = [e["mode"] for e in d["1"]["events"]]
    assert modes == ["takeoff", "path", "return_home", "land", "landed"]


@pytest.mark.parametrize("drone", sorted(MATRIX))
def test_fault_matrix(faulty, drone):
    spec, final, cause = MATRIX[drone]
    d = faulty["drones"][str(drone)]
    t_fault = 100 + 4 * drone
    assert d["final_state"] == final, d["events"]
    injected = [e for e in d["events"] if e["cause"].startswith("fault ")]
    assert injected and injected[0]["t"] == pytest.approx(t_fault)
    precautions = [e for e in d["events"] if e["mode"] in ("return_home", "safety_landing", "safety_descending",
                                                           "terminated") and e["t"] < 270.0]
    if cause is None:
        assert not precautions, precautions                 # the show goes on
        assert d["landed_on_pad"]
    else:
        first = precautions[0]
        assert first["cause"] == cause
        delay = 10.0 if drone == 8 else 0.2                   # the GCS timeout is 10 s; the rest act at once
        assert t_fault <= first["t"] <= t_fault + delay + 0.2
        # Precautions are not recoverable: nothing after the first goes back to the show.
        later = [e["mode"] for e in d["events"] if e["t"] > first["t"]]
        assert "path" not in later


def test_the_others_finish_the_show(faulty):
    for drone in (14, 15, 16):
        d = faulty["drones"][str(drone)]
        assert d["final_state"] == "landed" and d["landed_on_pad"]
        assert [e["mode"] for e in d["events"]][-1] == "landed"


def test_emulate_command_writes_the_report(tmp_path, show):
    from choreography.showfile import write_show

    nshow = tmp_path / "s.nshow"
    write_show(show, nshow)
    out = tmp_path / "emu.json"
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "emulate", str(nshow), "--batch", "--drones",
                          "1-3", "--wind", "3", "--seed", "2", "--fault", "2:rc_loss@60", "--report", str(out)],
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
    base = f.status_flags()
    assert base.dtype == np.uint16 and (base == base[0]).all()
    bat, ctl = f.cfg.battery, f.cfg.control
    cases = {
        "NS_LL_GEOFENCE_SOFT": lambda: f.soft_count.__setitem__(1, 1),
        "NS_LL_GEOFENCE_HARD": lambda: f.hard_count.__setitem__(1, 2),
        "NS_LL_FAILSAFE": lambda: f.rank.__setitem__(1, 1),
        "NS_LL_HIGHLEVEL_FAULT": lambda: f.highlevel_ok.__setitem__(1, False),
        "NS_LL_RTK_LOST": lambda: f.rtk_ok.__setitem__(1, False),
        "NS_LL_IMU1_BAD": lambda: f.imu_stuck.__setitem__(1, True),
        "NS_LL_IMU2_BAD": lambda: f.imu_ok[1].__setitem__(1, False),
        "NS_LL_RC_LOST": lambda: f.rc_ok.__setitem__(1, False),
        "NS_LL_GCS_LOST": lambda: f.gcs_heard.__setitem__(1, f.t - ctl.gcs_timeout_s - 1),
        "NS_LL_TRACKING_ERROR": lambda: f.track_err.__setitem__(1, ctl.tracking_error_limit_m + 0.1),
        "NS_LL_ATTITUDE_LIMIT": lambda: f.x.__setitem__((1, 7), -math.radians(ctl.attitude_limit_deg + 1)),
    }
    saved = {k: (getattr(f, k).copy() if hasattr(getattr(f, k), "copy") else getattr(f, k))
             for k in ("soft_count", "hard_count", "rank", "highlevel_ok", "rtk_ok", "imu_stuck", "rc_ok",
                       "gcs_heard", "track_err", "x")}
    imu2 = f.imu_ok[1].copy()
    for name, change in cases.items():
        change()
        got = f.status_flags()
        assert got[1] == base[1] | getattr(d, name), name
        assert (got[[0, 2]] == base[[0, 2]]).all(), name
        for k, v in saved.items():
            setattr(f, k, v.copy())
        f.imu_ok[1][:] = imu2
    f.voltage[1] = (bat.low_v + bat.critical_v) / 2
    assert f.status_flags()[1] == base[1] | d.NS_LL_BATTERY_LOW
    f.voltage[1] = bat.critical_v - 0.1
    assert f.status_flags()[1] == base[1] | d.NS_LL_BATTERY_LOW | d.NS_LL_BATTERY_CRITICAL
    f.voltage[1] = f.voltage[0]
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
    lp, lv, _ = f._leg_ref()                                     # the hold's reference, mid-brake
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


@pytest.mark.parametrize("scenario", ["fleet link loss in the wall", "link loss, then batteries in the tower"])
def test_tight_show_in_4_mps_wind_keeps_three_quarters_of_the_separation(walls_tight, scenario):
    # The check, on a show at exactly min_separation: routes flown on the emulated twin keep more
    # than 3/4 of it; faulted drones end on their pads (return home) or on the ground (safety landing).
    n = walls_tight.n_drones
    if scenario.startswith("fleet"):
        faults = [f"{d}:link_loss@25" for d in range(1, n + 1)]
        home = set(range(1, n + 1))
        down = set()
    else:
        # One drone's link goes silent in the held wall (it leaves at 26 s); later four drones of the
        # tower's columns hit a critical battery at the same instant. (An RTK loss here would put the drone
        # on a backup GPS of metres of error inside a wall 1.5 m apart: no route can help that.)
        faults = ["5:link_loss@16", "3:battery_critical@99", "9:battery_critical@99", "15:battery_critical@99",
                  "21:battery_critical@99"]
        home, down = {5}, {3, 9, 15, 21}
    rep = run_batch(walls_tight, list(range(1, n + 1)),
                    FleetConfig(wind_mps=4.0, seed=7, faults=tuple(parse_fault(f) for f in faults)))
    assert rep["min_separation_flown_m"] > 0.75 * walls_tight.min_separation_m, rep["min_separation_pair"]
    for k, v in rep["drones"].items():
        if int(k) in down:
            assert v["final_state"] == "safety_landing" and v["final_position_m"][2] == 0.0, (k, v["events"])
        else:
            assert v["final_state"] == "landed" and v["landed_on_pad"], (k, v["events"])
        if int(k) in home:
            assert any(e["mode"] == "return_home" for e in v["events"])
